"""Tilted scans projected into the level plane: ground hits dropped, geometry restored."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.history import StampedHistory
from zenav.services.lidar.filters import LevelConfig, beam_times, level_scan, relative_motion
from zenav.services.lidar.scan import Scan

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


def _sweep_scan(pitch_of_t, h: float, duration: float, n: int = 720) -> tuple[Scan, np.ndarray]:
    """A sweep whose beams each see the ground at the pitch of their own time (an airframe
    pitching while the head turns); open field, no wall.  Returns the scan and the pitches."""
    t = np.arange(n) * duration / (n - 1)
    pitches = pitch_of_t(t)
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    r = np.zeros(n)
    for i in range(n):                                        # one beam at a time, its own attitude
        r[i] = _ray_scan(0.0, float(pitches[i]), h, 1e9, n).ranges[i]
    return Scan(stamp=100.0, angles=a.astype(np.float32), ranges=r.astype(np.float32),
                intensities=np.zeros(n, np.float32), duration=duration), pitches


def test_per_beam_attitude_keeps_a_pitching_sweep_free_of_ground_ghosts():
    """The airframe pitches from -3 to -9 deg during one 0.1 s sweep (60 deg/s): with the
    attitude of the sweep's start for every beam (a lagging fc/state), the ground seen by the
    late beams survives as a wall at 11-20 m; with each beam's own attitude from the history
    nothing is left."""
    rate = math.radians(-60.0)
    pitch_of_t = lambda t: math.radians(-3.0) + rate * t       # noqa: E731
    s, pitches = _sweep_scan(pitch_of_t, 1.8, 0.1)
    assert (s.ranges > 0).sum() > 100                          # the ground is in view
    cfg = LevelConfig(ground_margin_m=0.3, z_band_m=5.0, mount_height_m=0.0, ground_z_m=0.0,
                      attitude_error_rad=0.0)
    one, _ = level_scan(s, 0.0, float(pitches[0]), 1.8, cfg)
    assert (one.ranges > 0).sum() > 20                         # ghosts from the single attitude
    h = StampedHistory(3, angular=(0, 1))
    for k in range(-5, 3):                                     # fc/state at 20 Hz around the sweep
        t = 0.05 * k
        h.add(100.0 + t, (0.0, pitch_of_t(t), 1.8))
    roll, pitch, z = h.at(beam_times(s)).T
    np.testing.assert_allclose(pitch, pitches, atol=1e-9)
    per_beam, dropped = level_scan(s, roll, pitch, z, cfg)
    assert (per_beam.ranges > 0).sum() == 0 and dropped == (s.ranges > 0).sum()
    with pytest.raises(ValueError):
        level_scan(s, roll[:10], pitch, z, cfg)                # one value or one per beam


def test_deskew_puts_a_sweep_taken_while_flying_and_turning_back_into_one_frame():
    """The sensor flies east at 2 m/s and yaws at 60 deg/s during a 0.1 s sweep of a square
    room (walls at x, y = +-6 m, world frame): raw, the returns smear off the walls by up to
    0.5 m; deskewed with each beam's pose, every return lies on a wall as seen from the first
    beam's pose."""
    n, dur, v, w = 720, 0.1, 2.0, math.radians(60)
    t = np.arange(n) * dur / (n - 1)
    poses = np.stack([v * t, np.zeros(n), w * t], axis=1)      # world x, y, yaw per beam
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    world = a + poses[:, 2]                                    # beam direction in the world
    c, s_ = np.cos(world), np.sin(world)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (6 - poses[:, 0]) / c, (-6 - poses[:, 0]) / c)
        ty = np.where(s_ > 0, 6 / s_, -6 / s_)
    r = np.minimum(np.abs(tx), np.abs(ty))
    scan = Scan(stamp=5.0, angles=a.astype(np.float32), ranges=r.astype(np.float32),
                intensities=np.zeros(n, np.float32), duration=dur)

    def off_wall(out: Scan) -> float:
        x = out.ranges * np.cos(out.angles)                    # first pose: origin, yaw 0
        y = out.ranges * np.sin(out.angles)
        return float(np.max(np.minimum(np.abs(np.abs(x) - 6), np.abs(np.abs(y) - 6))))

    raw, _ = level_scan(scan, 0.0, 0.0, 1.8, CFG)
    assert off_wall(raw) > 0.4
    fixed, dropped = level_scan(scan, 0.0, 0.0, 1.8, CFG, motion=relative_motion(poses))
    assert dropped == 0 and off_wall(fixed) < 0.01
    with pytest.raises(ValueError):
        level_scan(scan, 0.0, 0.0, 1.8, CFG, motion=relative_motion(poses)[:5])


def test_levelling_keeps_no_returns_and_never_turns_the_ground_into_free_space():
    """Pitched 12 deg nose-down over open ground: the forward beams hit the ground, the rear
    ones see nothing.  After levelling and filtering, the ground hits are gone (no measurement:
    they say nothing about the flight level, so they must not become "free"), while every beam
    that had no return is still a no-return (+inf) on its level bearing."""
    from zenav.services.lidar.filters import FilterConfig, ScanFilter
    s = _ray_scan(0.0, math.radians(-12), 1.8, 1e9)                 # no wall: ground or nothing
    ground, nothing = s.ranges > 0, s.ranges == 0
    assert ground.sum() > 100 and nothing.sum() > 100
    out, dropped = level_scan(s, 0.0, math.radians(-12), 1.8, CFG)
    assert dropped == ground.sum()
    assert np.isnan(out.ranges).sum() == ground.sum() and (out.ranges == 0).sum() == nothing.sum()
    filtered = ScanFilter(FilterConfig()).apply(out)
    assert len(filtered) == nothing.sum() and np.isposinf(filtered.ranges).all()
    # the ground is within 25 m only where cos(angle) > 1.8 / (25 sin 12 deg) = 0.35: every
    # no-return bearing lies outside that forward cone
    assert (np.cos(filtered.angles) < 0.36).all()


def test_a_no_return_tilted_out_of_the_band_is_not_free_space():
    """At 15 deg nose-down (accelerating hard) the rear beams climb 1 m above the flight level
    within 4 m: their "nothing within 16.4 m" says nothing about the level beyond that, so with
    the published range given they are dropped; the beams along the tilt axis (abeam) stay
    no-returns.  In level cruise (0.6 deg) every no-return is kept."""
    from zenav.services.lidar.filters import FilterConfig, ScanFilter
    n = 720
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    s = Scan(stamp=0.0, angles=a.astype(np.float32), ranges=np.zeros(n, np.float32),
             intensities=np.zeros(n, np.float32))
    tilted, _ = level_scan(s, 0.0, math.radians(-15), 1.8, CFG, no_return_range=16.383)
    kept = ScanFilter(FilterConfig()).apply(tilted)
    assert 0 < len(kept) < n / 4 and np.isposinf(kept.ranges).all()
    assert (np.abs(np.sin(kept.angles)) > 0.97).all()                 # abeam only: |cos| sin 15 <= 1 / 16.4
    assert len(level_scan(s, 0.0, math.radians(-15), 1.8, CFG)[0].ranges) == n   # no range: kept
    cruise, _ = level_scan(s, math.radians(0.3), math.radians(-0.5), 1.8, CFG, no_return_range=16.383)
    assert (cruise.ranges == 0).all()


def test_the_leveller_decides_when_and_how_a_scan_is_levelled():
    from dataclasses import replace as dc_replace

    from zenav.services.lidar.filters import FilterConfig, Leveller
    cfg = dc_replace(CFG, attitude_error_rad=0.08)
    lv = Leveller(cfg, FilterConfig(), attitude_timeout_s=0.5, deskew=True)
    tilted = _ray_scan(0.0, math.radians(-10), 1.8, 8.0)   # nose down: the ground 10 m ahead
    # no attitude yet: the scan passes as it is
    assert lv.level(tilted, now=10.0) is tilted and lv.counts == {"unlevelled": 1}
    lv.attitude(100.0, 0.0, math.radians(-10), (0.0, 0.0, 1.8), 0.0, airborne=True, now=10.0)
    out = lv.level(tilted, now=10.1)
    assert lv.counts["levelled"] == 1 and lv.counts["dropped_ground_or_band"] > 0
    assert np.isnan(out.ranges).sum() >= lv.counts["dropped_ground_or_band"]
    # an attitude older than attitude_timeout_s is not used
    assert lv.level(tilted, now=10.7) is tilted and lv.counts["unlevelled"] == 2
    # a scan stamped among the attitude history: each beam its own attitude, and deskewed
    lv.attitude(100.1, 0.0, math.radians(-10), (0.15, 0.0, 1.8), 0.0, airborne=True, now=10.8)
    timed = dc_replace(tilted, stamp=100.0, duration=0.1)
    lv.level(timed, now=10.85)
    assert lv.counts["levelled_per_beam"] == 1 and lv.counts["deskewed"] == 1
    # one far from it (a replayed log): the latest attitude for every beam, no deskew
    lv.level(dc_replace(tilted, stamp=5.0, duration=0.1), now=10.85)
    assert lv.counts["levelled_per_beam"] == 1 and lv.counts["levelled"] == 3
