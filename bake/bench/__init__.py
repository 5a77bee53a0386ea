"""``vbake bench``: speed against error beside the peer libraries, one module per section.

=================  ==========================================================================
module             what it measures
=================  ==========================================================================
normals            1. each weighting and the peer libraries against analytic normals
precision          2. float32 against float64 shading (time, worst 8-bit error)
gouraud            3. Gouraud error against mesh density
shadows            4. shadow rays per second against raw embreex and Open3D
shadow_quality     4. false shadows and leaks at scale; soft-shadow noise against samples
room               5. the room end to end: time and peak memory per stage
occlusion          6. ambient occlusion: error against samples, adaptive sampling, rays/s
shading            throughput of the lighting kernel (``python -m bake.bench.shading``)
end_to_end         the whole ``vbake bake`` command on a 1M-vertex scene
first_run          9. whole commands vs Blender's whole script; the first run's compile
surfaces           analytic surfaces with exact normals (shared with the tests)
common             interleaved timing, the 8-bit error unit, Markdown tables
runner             :func:`run_bench`: all sections as one Markdown document
=================  ==========================================================================

Each section module has ``run(quick=False) -> dict`` and runs alone as
``python -m bake.bench.NAME [--quick]`` from a clone (the sections read ``samples/``).
Install the peers with ``pip install -e '.[bench]'``.
"""
from .runner import SECTIONS, run_bench

__all__ = ["SECTIONS", "run_bench"]
