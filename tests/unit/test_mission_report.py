"""The mission report's map check: ghost walls in the mapper's grid against the world's truth."""

from __future__ import annotations

import numpy as np

from zenav import messages as m
from zenav.deploy.mission import map_quality
from zenav.sim.world import load_world, rasterize


def _grid(cells: np.ndarray, origin: tuple[float, float], res: float) -> m.Grid:
    return m.Grid(seq=1, resolution=res, origin=origin, cells=cells.astype(np.int8))


def test_a_true_map_has_no_ghosts_and_a_ground_strike_is_measured():
    world = load_world("paper-truck")
    res, start = 0.05, world.start_xy
    lo = (-10.0, -10.0)                                         # local frame: start at (0, 0)
    truth = rasterize(world, res, bounds=((lo[0] + start[0], lo[1] + start[1]),
                                          (lo[0] + start[0] + 40.0, lo[1] + start[1] + 20.0)))
    cells = np.where(truth.occupied, 100, -1).astype(np.int8)
    q = map_quality(_grid(cells, lo, res), world, (float(start[0]), float(start[1])))
    assert q["map_ghost_m2"] == 0.0 and q["map_occupied_m2"] > 5.0
    # the truck drawn 0.2 m off (a small pose error) is not a ghost; a ground strike 6 m away is
    shifted = np.roll(cells, 4, axis=1)
    assert map_quality(_grid(shifted, lo, res), world, tuple(start))["map_ghost_m2"] == 0.0
    ghost = cells.copy()
    ghost[100:120, 100:110] = 100                               # 1.0 m x 0.5 m at local (-5..-4.5, -5..-4)
    assert map_quality(_grid(ghost, lo, res), world, tuple(start))["map_ghost_m2"] == 0.5


def test_slam_error_against_interpolated_truth():
    from zenav.deploy.mission import slam_errors
    truth = np.array([[0.0, 0.0, 0.0, 1.8, 5.0], [10.0, 10.0, 0.0, 1.8, 5.0]])   # 1 m/s east
    slam = np.array([[5.0, 5.0, 0.3, 0.0], [8.0, 8.4, 0.0, 0.0], [12.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(slam_errors(truth, slam), [0.3, 0.4])                # outside: skipped
    assert len(slam_errors(truth[:1], slam)) == 0
