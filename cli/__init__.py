"""vbake's command line (argument parsing and messages only; the work is in bake/ and normals/)."""
