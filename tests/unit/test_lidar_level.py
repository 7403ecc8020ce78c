"""Tilted scans projected into the level plane: ground hits dropped, geometry restored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.lidar.filters import LevelConfig, level_scan
from services.lidar.scan import Scan

CFG = LevelConfig(ground_margin_m=0.3, z_band_m=1.0, mount_height_m=0.0, ground_z_m=0.0,
                  attitude_error_rad=0.0)


def _ray_scan(roll: float, pitch: float, h: float, wall_x: float, n: int = 720) -> Scan:
    """Cast a tilted scan plane (sensor at height h) against the ground z=0 and a wall x=wall_x."""
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ca, sa = np.cos(a), np.sin(a)
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    d = np.stack([ca * cp - sa * sr * sp, sa * cr, ca * sp + sa * sr * cp], axis=1)   # level FLU
    t = np.full(n, np.inf)
    down = d[:, 2] < -1e-9
    t[down] = h / -d[down, 2]                                   # ground
    fwd = d[:, 0] > 1e-9
    t = np.where(fwd, np.minimum(t, wall_x / np.where(fwd, d[:, 0], 1)), t)
    r = np.where(np.isfinite(t) & (t < 25), t, 0.0)
    return Scan(stamp=0.0, angles=a.astype(np.float32), ranges=r.astype(np.float32),
                intensities=np.zeros(n, np.float32))


def test_level_flight_changes_nothing_but_the_frame():
    s = _ray_scan(0.0, 0.0, 1.8, 5.0)
    out, dropped = level_scan(s, 0.0, 0.0, 1.8, CFG)
    assert dropped == 0
    np.testing.assert_allclose(np.sort(out.ranges), np.sort(s.ranges), atol=1e-5)


@pytest.mark.parametrize("roll,pitch", [(0.0, math.radians(12)), (math.radians(-10), 0.0),
                                        (math.radians(8), math.radians(-9))])
def test_ground_hits_are_dropped_and_the_wall_is_where_it_is(roll, pitch):
    s = _ray_scan(roll, pitch, 1.8, 5.0)
    hits = s.ranges > 0
    assert hits.sum() > 200
    out, dropped = level_scan(s, roll, pitch, 1.8, CFG)
    keep = out.ranges > 0
    assert dropped > 0                                           # the tilt put the ground in view
    x = out.ranges[keep] * np.cos(out.angles[keep])
    # every surviving return is the wall, at its true horizontal distance (x = 5 m)
    np.testing.assert_allclose(x, 5.0, atol=1e-3)
    assert np.all(np.diff(out.angles) >= 0)


def test_bad_attitude_is_refused():
    s = _ray_scan(0.0, 0.0, 1.8, 5.0)
    with pytest.raises(ValueError):
        level_scan(s, math.nan, 0.0, 1.0)


def test_a_stale_attitude_does_not_turn_the_far_ground_into_a_wall():
    """The scan was taken at 9 deg nose-down, the attitude known is 6 deg: with no allowance the
    ground 11 m ahead looks like an obstacle 0.6 m above the ground; the range-dependent margin
    drops it, and a wall at 5 m seen with the right attitude is kept."""
    s = _ray_scan(0.0, math.radians(-9), 1.8, 40.0)          # only the ground ahead is in view
    base = dict(ground_margin_m=0.3, z_band_m=5.0, mount_height_m=0.0, ground_z_m=0.0)
    ghost, _ = level_scan(s, 0.0, math.radians(-6), 1.8, LevelConfig(**base, attitude_error_rad=0.0))
    assert (ghost.ranges > 0).sum() > 0                       # ghosts survive without the allowance
    out, _ = level_scan(s, 0.0, math.radians(-6), 1.8, LevelConfig(**base, attitude_error_rad=0.08))
    assert (out.ranges > 0).sum() == 0
    wall = _ray_scan(0.0, math.radians(-2), 1.8, 5.0)
    kept, _ = level_scan(wall, 0.0, math.radians(-2), 1.8, LevelConfig(mount_height_m=0.0, ground_z_m=0.0))
    assert (kept.ranges > 0).sum() > 100
