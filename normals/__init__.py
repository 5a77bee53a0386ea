"""vbake's normals: smooth vertex normals from shared triangles (geometry only, no lighting).

Examples
--------
>>> import numpy as np, normals
>>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
>>> n, valid = normals.vertex_normals(v, [[0, 1, 2]])
>>> n[0].tolist(), bool(valid.all())
([0.0, 0.0, 1.0], True)
"""
from .vertex import (DEFAULT_WEIGHTING, NormalsInfo, check_mesh, face_normals, release_workspace,
                     vertex_normals, weld_groups)
from .crease import SplitMesh, flat_normals, split_creases
from .winding import WindingReport, fix_winding, inside_out, winding_number, winding_report
from .transform import is_singular, normal_matrix, transform_mesh, transform_normals, transform_points

__all__ = [
    "DEFAULT_WEIGHTING", "NormalsInfo", "check_mesh", "face_normals", "release_workspace", "vertex_normals",
    "weld_groups", "is_singular", "normal_matrix", "transform_mesh", "transform_normals",
    "transform_points", "SplitMesh", "flat_normals", "split_creases", "WindingReport",
    "fix_winding", "inside_out", "winding_number", "winding_report",
]
