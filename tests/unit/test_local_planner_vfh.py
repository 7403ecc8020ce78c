"""Unit tests of the VFH+ core (services/local_planner/vfh.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.local_planner.sim2d import Box, Circle, Lidar2D, World2D
from zenav.services.local_planner.vfh import (
    VectorFieldHistogram,
    VfhConfig,
    VfhStatus,
    angle_diff,
)

CFG = VfhConfig()


def scan_of(world: World2D, n_beams: int = 720, yaw: float = 0.0, noise: float = 0.0, seed: int = 0):
    return Lidar2D(n_beams=n_beams, noise_std=noise, seed=seed).scan(world, 0.0, 0.0, yaw)


def sector_of(bearing: float) -> int:
    return int((bearing % (2 * math.pi)) / CFG.alpha) % CFG.n_sectors


def bearing_of(x: float, y: float) -> float:
    return math.atan2(y, x)


def decide(world: World2D, target: float = 0.0, yaw: float = 0.0, vfh=None, n_beams=720, **kw):
    vfh = vfh or VectorFieldHistogram()
    angles, ranges = scan_of(world, n_beams=n_beams, yaw=yaw, **kw)
    return vfh.decide(angles, ranges, (0.0, 0.0, yaw), (0.0, 0.0), target, 1.5)


def free_sector_nearest(blocked: np.ndarray, target: float) -> float:
    centres = (np.arange(blocked.size) + 0.5) * CFG.alpha
    diffs = [angle_diff(c, target) for c in centres[~blocked]]
    return min(diffs)


# ---------------------------------------------------------------- the seed paper's Fig. 5/6
def test_fig5_6_obstacle_inside_range_blocks_outside_do_not() -> None:
    """Obstacle C inside the avoidance range d_max blocks its sectors; A and B beyond it do
    not; the chosen direction is the free one closest to the path direction."""
    a = Circle(8.0 * math.cos(1.3), 8.0 * math.sin(1.3), 0.5)  # beyond d_max = 6 m
    b = Circle(9.0 * math.cos(-1.2), 9.0 * math.sin(-1.2), 0.5)  # beyond d_max
    c = Circle(3.0 * math.cos(0.15), 3.0 * math.sin(0.15), 0.4)  # inside, near the path
    d = decide(World2D((a, b, c)), target=0.0)

    assert d.blocked[sector_of(bearing_of(c.cx, c.cy))]
    assert not d.blocked[sector_of(bearing_of(a.cx, a.cy))]
    assert not d.blocked[sector_of(bearing_of(b.cx, b.cy))]
    assert d.histogram[sector_of(bearing_of(a.cx, a.cy))] == 0.0
    assert d.histogram[sector_of(bearing_of(b.cx, b.cy))] == 0.0
    assert d.blocked[sector_of(0.0)], "C (enlarged) covers the path direction"

    assert d.status is VfhStatus.AVOIDING
    assert not d.blocked[sector_of(d.direction)]
    nearest = free_sector_nearest(d.blocked, 0.0)
    # VFH+ places the border candidate wide_valley/2 sectors inside the valley.
    assert angle_diff(d.direction, 0.0) <= nearest + (CFG.wide_valley / 2 + 1) * CFG.alpha
    # C sits left of the path, so the closest free side is to the right (clockwise).
    assert d.direction < 0.0
    assert d.speed > 0.0


def test_enlargement_matches_geometry() -> None:
    """A pole's blocked arc covers at least the bearings whose ray passes within the
    enlargement radius of its surface, and not much more."""
    pole = Circle(3.0, 0.0, 0.3)
    d = decide(World2D((pole,)), target=math.pi / 2)
    needed = math.asin((CFG.enlarge_radius + pole.radius) / pole.cx)
    for k in np.flatnonzero(~d.blocked):
        centre = (k + 0.5) * CFG.alpha
        assert angle_diff(centre, 0.0) > needed - CFG.alpha / 2
    blocked_width = np.count_nonzero(d.blocked) * CFG.alpha
    assert blocked_width <= 2 * needed + 4 * CFG.alpha + 2 * math.radians(5 * CFG.smoothing_l)


def test_open_space_goes_straight_at_target() -> None:
    d = decide(World2D(()), target=1.0)
    assert d.status is VfhStatus.CLEAR
    assert d.direction == pytest.approx(1.0)
    assert d.speed == pytest.approx(1.5)
    np.testing.assert_allclose(d.velocity, 1.5 * np.array([math.cos(1.0), math.sin(1.0)]))
    assert not d.blocked.any()
    assert d.clearance == math.inf


# ---------------------------------------------------------------- wall dead ahead
@pytest.mark.parametrize("offset, side", [(1.5, -1.0), (-1.5, 1.0)])
def test_wall_dead_ahead_turns_to_nearer_free_side(offset: float, side: float) -> None:
    """A wall across the path, longer on one side: turn towards its nearer end."""
    wall = Box(3.0, offset - 3.0, 3.4, offset + 3.0)  # 6 m wide, centred `offset` to the side
    d = decide(World2D((wall,)), target=0.0)
    assert d.blocked[sector_of(0.0)]
    assert d.status is VfhStatus.AVOIDING
    assert math.copysign(1.0, d.direction) == side
    assert abs(d.direction) < math.pi / 2, "goes round the wall, not back"
    assert not d.blocked[sector_of(d.direction)]


def test_yaw_does_not_change_world_decision() -> None:
    """The histogram is in the world frame: the same world seen with another yaw gives the
    same blocked sectors and the same direction (the heading comes from the velocity)."""
    world = World2D((Box(3.0, -1.5, 3.4, 4.5),))
    lidar = Lidar2D(n_beams=1440)
    d0, d1 = (
        VectorFieldHistogram().decide(*lidar.scan(world, 0, 0, yaw), (0, 0, yaw), (1.0, 0.0), 0.0, 1.5)
        for yaw in (0.0, 1.3)
    )
    assert np.array_equal(d0.blocked, d1.blocked)
    assert d0.direction == pytest.approx(d1.direction)


# ---------------------------------------------------------------- all blocked
def test_all_blocked_gives_zero_velocity() -> None:
    """Boxed in by a ring of poles at 1.5 m: no valley, zero velocity."""
    ring = tuple(Circle(1.5 * math.cos(t), 1.5 * math.sin(t), 0.2) for t in np.linspace(0, 2 * math.pi, 24, endpoint=False))
    d = decide(World2D(ring), target=0.0)
    assert d.blocked.all()
    assert d.status is VfhStatus.BLOCKED
    assert d.speed == 0.0
    np.testing.assert_array_equal(d.velocity, [0.0, 0.0])
    assert math.isnan(d.direction)
    assert d.yaw_rate == 0.0


def test_obstacle_inside_safety_radius_blocks_its_half_plane() -> None:
    d = decide(World2D((Circle(0.8, 0.0, 0.1),)), target=0.0)
    assert d.blocked[sector_of(0.0)] and d.blocked[sector_of(1.2)] and d.blocked[sector_of(-1.2)]
    assert not d.blocked[sector_of(math.pi)]
    assert angle_diff(d.direction, 0.0) > math.pi / 2, "backs away from it"


# ---------------------------------------------------------------- hysteresis
def test_hysteresis_keeps_sector_state_between_thresholds() -> None:
    """A sector between the two thresholds keeps its previous binary state."""
    vfh = VectorFieldHistogram()
    pole_at = lambda dist: World2D((Circle(dist, 0.0, 0.05),))  # noqa: E731
    # magnitude a - b d: 3.0 m -> 0.5 (blocked), 4.0 m -> 0.33 (between), 5.0 m -> 0.17 (free)
    assert decide(pole_at(3.0), target=1.5, vfh=vfh).blocked[sector_of(0.0)]
    assert decide(pole_at(4.0), target=1.5, vfh=vfh).blocked[sector_of(0.0)]
    assert not decide(pole_at(5.0), target=1.5, vfh=vfh).blocked[sector_of(0.0)]
    assert not decide(pole_at(4.0), target=1.5, vfh=vfh).blocked[sector_of(0.0)]


def test_hysteresis_stops_flip_flopping_between_two_valleys() -> None:
    """A pole dead ahead, two symmetric valleys: over noisy scans the choice must not flip;
    a planner without memory (thresholds equal, no previous-choice cost) flips often."""
    world = World2D((Circle(3.0, 0.0, 0.5),))
    memoryless = VfhConfig(threshold_low=0.32, threshold_high=0.32, mu_previous=0.0)

    def choices(cfg: VfhConfig) -> list[float]:
        vfh = VectorFieldHistogram(cfg)
        lidar = Lidar2D(n_beams=720, noise_std=0.05, seed=7)
        out = []
        for i in range(40):
            angles, ranges = lidar.scan(world, 0.0, 0.0, 0.0)
            # a small jitter of the target around the symmetry axis, like a wobbling path
            target = 0.02 * math.sin(1.7 * i)
            out.append(vfh.decide(angles, ranges, (0.0, 0.0, 0.0), (0.0, 0.0), target, 1.5).direction)
        return out

    def switches(directions: list[float]) -> int:
        sides = np.sign(directions)
        return int(np.count_nonzero(sides[1:] != sides[:-1]))

    assert switches(choices(VfhConfig())) == 0
    assert switches(choices(memoryless)) >= 3


# ---------------------------------------------------------------- speed
def test_speed_drops_near_obstacles_and_in_turns() -> None:
    open_speed = decide(World2D(()), target=0.0).speed
    near_side = World2D((Box(0.0, 1.4, 10.0, 1.6),))  # a wall 1.4 m to the left, parallel
    assert decide(near_side, target=0.0).speed < open_speed
    vfh = VectorFieldHistogram()
    angles, ranges = scan_of(World2D(()))
    straight = vfh.decide(angles, ranges, (0, 0, 0), (1.5, 0.0), 0.0, 1.5).speed
    turning = vfh.decide(angles, ranges, (0, 0, 0), (1.5, 0.0), math.pi / 2, 1.5).speed
    assert turning < straight


def test_braking_distance_limits_speed_when_a_return_is_in_the_way() -> None:
    """Safety net behind the thresholds: with a permissive threshold a wall 1.8 m ahead is
    not blocked, yet the speed is cut to what can stop in the free travel left."""
    cfg = VfhConfig(threshold_low=0.85, threshold_high=0.9, v_min_factor=1.0)  # isolate the limit
    vfh = VectorFieldHistogram(cfg)
    angles, ranges = scan_of(World2D((Box(1.8, -3.0, 2.0, 3.0),)))
    d = vfh.decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 1.5)
    assert d.status is VfhStatus.CLEAR and d.direction == pytest.approx(0.0)
    assert d.free_travel == pytest.approx(1.8 - cfg.enlarge_radius, abs=0.02)
    expected = math.sqrt(2 * cfg.brake_decel * (d.free_travel - cfg.stop_margin))
    assert d.speed == pytest.approx(expected, rel=1e-6)
    assert d.speed < 1.5 * 0.8


def test_return_inside_the_safety_radius_behind_does_not_stop_the_vehicle() -> None:
    """Backing away from a close obstacle: it is inside the enlarged disc but behind the
    chosen direction, so it must not zero the free travel (that deadlocked the vehicle)."""
    d = decide(World2D((Circle(-0.9, 0.0, 0.1),)), target=0.0)
    assert d.status is VfhStatus.CLEAR and d.free_travel == math.inf and d.speed > 0.5


def test_wall_close_ahead_turns_away_sharply() -> None:
    d = decide(World2D((Box(1.3, -0.3, 1.5, 0.3),)), target=0.0)
    assert d.status is VfhStatus.AVOIDING
    assert angle_diff(d.direction, 0.0) > math.radians(30)


def test_zero_desired_speed_holds() -> None:
    vfh = VectorFieldHistogram()
    angles, ranges = scan_of(World2D(()))
    d = vfh.decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 0.0)
    assert d.status is VfhStatus.HOLD and d.speed == 0.0


# ---------------------------------------------------------------- bad input
def test_invalid_returns_are_counted_not_fatal() -> None:
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.full(360, 10.0)
    ranges[:10] = np.nan
    ranges[10:20] = np.inf  # no return (lidar/scan's marker): free, counted apart
    ranges[20:30] = 0.0  # below range_min
    ranges[30:40] = 99.0  # beyond range_max
    d = VectorFieldHistogram().decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 1.0)
    assert d.n_invalid == 30 and d.n_no_return == 10 and d.n_points == 320
    assert d.status is VfhStatus.CLEAR


@pytest.mark.parametrize(
    "angles, ranges, pose, velocity, target, speed",
    [
        (np.zeros(3), np.zeros(4), (0, 0, 0), (0, 0), 0.0, 1.0),
        (np.zeros((2, 2)), np.zeros((2, 2)), (0, 0, 0), (0, 0), 0.0, 1.0),
        (np.array([0.0, np.nan]), np.ones(2), (0, 0, 0), (0, 0), 0.0, 1.0),
        (np.zeros(2), np.ones(2), (0, 0, np.nan), (0, 0), 0.0, 1.0),
        (np.zeros(2), np.ones(2), (0, 0, 0), (np.nan, 0), 0.0, 1.0),
        (np.zeros(2), np.ones(2), (0, 0, 0), (0, 0), np.inf, 1.0),
        (np.zeros(2), np.ones(2), (0, 0, 0), (0, 0), 0.0, -1.0),
    ],
)
def test_malformed_input_raises_value_error(angles, ranges, pose, velocity, target, speed) -> None:
    with pytest.raises(ValueError):
        VectorFieldHistogram().decide(angles, ranges, pose, velocity, target, speed)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="threshold"):
        VfhConfig(threshold_low=0.5, threshold_high=0.4)
    with pytest.raises(ValueError, match="sector_deg"):
        VfhConfig(sector_deg=7.0)


def test_beam_density_does_not_change_the_picture() -> None:
    world = World2D((Circle(3.0, 0.5, 0.4), Box(2.0, -4.0, 6.0, -3.0)))
    d360 = decide(world, n_beams=360)
    d1600 = decide(world, n_beams=1600)
    assert np.count_nonzero(d360.blocked != d1600.blocked) <= 2
    assert angle_diff(d360.direction, d1600.direction) <= 2 * CFG.alpha


def test_blind_sectors_drop_self_returns() -> None:
    """Returns from the vehicle's own arms at 0.4 m in four directions would block every
    half plane; masked as blind sectors they are dropped and counted."""
    arms = tuple(Circle(0.4 * math.cos(a), 0.4 * math.sin(a), 0.03)
                 for a in (math.pi / 4, 3 * math.pi / 4, -3 * math.pi / 4, -math.pi / 4))
    world = World2D(arms)
    assert decide(world, target=0.0).blocked.all()
    cfg = VfhConfig(blind_sectors_deg=((40, 50), (130, 140), (-140, -130), (-50, -40)))
    d = decide(world, target=0.0, vfh=VectorFieldHistogram(cfg))
    assert not d.blocked.any() and d.status is VfhStatus.CLEAR
    assert d.n_invalid > 0
    with pytest.raises(ValueError, match="blind"):
        VfhConfig(blind_sectors_deg=((10.0,),))  # type: ignore[arg-type]


def test_blind_sector_may_wrap_past_180() -> None:
    """A blind interval from 170 to -170 deg covers the tail (a camera mast behind)."""
    mast = World2D((Circle(-0.45, 0.0, 0.05),))
    side = World2D((Circle(0.45 * math.cos(2.8), 0.45 * math.sin(2.8), 0.05),))  # 160 deg
    cfg = VfhConfig(blind_sectors_deg=((170, -170),))
    assert not decide(mast, vfh=VectorFieldHistogram(cfg)).blocked.any()
    assert decide(side, vfh=VectorFieldHistogram(cfg)).blocked.any()
