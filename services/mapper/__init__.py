"""Mapper: Hector-style 2-D SLAM (pure cores; the Zenoh shell is ``service.py``).

Modules
-------
settings   ``MapperSettings`` (``[services.mapper]``) and the cores' configuration classes
           (GridParams, MatcherConfig, SlamConfig, SearchWindow, BackendConfig, PublishConfig)
grid       sparse tiled log-odds occupancy grids (tiles on a world-anchored lattice,
           allocated where rays pass), bilinear interpolation + gradient, ray tracing,
           int8 export, the multi-resolution pyramid, the memory limit (numba kernels)
matcher    Gauss-Newton scan-to-map matching, coarse to fine, correlative search seed,
           match-quality verdict
slam       ``HectorSlam``: scan validation, odometry prior, matching, thresholded map
           updates; SE(2) helpers
tiles      TilePublisher: changed tiles as map/grid deltas within a link budget, the
           whole published map in parts for a query
persist    atomic save / resume of the full state, map_server YAML + PGM, PNG
evaluate   Kuemmerle et al. 2009 relations metric
synthetic  ray-cast polygon world for tests and the benchmark
bench      ``zenav bench slam``
bench_link ``zenav bench maplink``: map bytes/s on the link, memory, CPU over a long flight
"""
