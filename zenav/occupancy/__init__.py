"""The occupancy grid as every service outside the mapper holds it: one package (pure core, no
Zenoh of its own; the fetch helpers take a bus).

* :mod:`zenav.occupancy.sync`: the map on the wire (``map/grid`` tiles and deltas) and
  :class:`MapCopy`, the receiver's copy with its dense views and windows (global planner,
  ground station, recorder exports, chaos and sim reports); ``coarsen``, ``assemble``,
  ``tiles_of_dense``, ``fetch_map`` and ``fetch_copy``.
* :mod:`zenav.occupancy.files`: ROS ``map_server`` files (YAML + PGM/PNG), the one reader and
  writer (mapper export, planner benchmarks and cases, the sim mission), and ``atomic_write``.

Import from the package: ``from zenav.occupancy import MapCopy, load_map``.
"""

from zenav.occupancy.files import (
                                   GridMap,
                                   MapFormatError,
                                   atomic_write,
                                   load_map,
                                   parse_map_yaml,
                                   pixels_to_grid,
                                   read_pgm,
                                   save_map,
)
from zenav.occupancy.sync import MapCopy, assemble, coarsen, fetch_copy, fetch_map, tiles_of_dense

__all__ = ["GridMap", "MapCopy", "MapFormatError", "assemble", "atomic_write", "coarsen",
           "fetch_copy", "fetch_map", "load_map", "parse_map_yaml", "pixels_to_grid", "read_pgm",
           "save_map", "tiles_of_dense"]
