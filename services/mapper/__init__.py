"""Mapper: Hector-style 2-D SLAM (pure cores; the Zenoh shell is ``service.py``).

Modules
-------
grid       log-odds occupancy grids, bilinear interpolation + gradient, ray tracing,
           growth, int8 export, the multi-resolution pyramid (numba kernels)
matcher    Gauss-Newton scan-to-map matching, coarse to fine, correlative search seed,
           match-quality verdict
slam       ``HectorSlam``: scan validation, odometry prior, matching, thresholded map
           updates; SE(2) helpers
tiles      dirty-tile deltas between int8 grids (growth / origin shifts), DeltaTracker
persist    atomic save / resume of the full state, map_server YAML + PGM, PNG
evaluate   Kuemmerle et al. 2009 relations metric
synthetic  ray-cast polygon world for tests and the benchmark
bench      ``zenav bench slam``
"""
