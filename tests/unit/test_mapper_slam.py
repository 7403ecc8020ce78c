"""Scan matcher and SLAM front end on the synthetic office world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.mapper.matcher import MatcherConfig, ScanMatcher
from zenav.services.mapper.slam import HectorSlam, SlamConfig, compose, inverse, relative
from zenav.services.mapper.synthetic import (
    OFFICE_PLACEMENT,
    beam_angles,
    cast_scan,
    loop_trajectory,
    office_world,
    transform_poses,
)

pytestmark = pytest.mark.timeout(90)

WORLD = office_world().transformed(OFFICE_PLACEMENT)
ANGLES = beam_angles(360)


def _truth(n: int) -> np.ndarray:
    return transform_poses(OFFICE_PLACEMENT, loop_trajectory(n))


def _scan(pose: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    return cast_scan(WORLD, pose, ANGLES, max_range=30.0, noise_std=0.01 if rng else 0.0,
                     rng=rng)


def _mapped_slam(pose: np.ndarray) -> HectorSlam:
    slam = HectorSlam(SlamConfig(initial_size_m=20.0), initial_pose=tuple(pose))
    slam.process(_scan(pose), ANGLES, 0.0, max_range=30.0)
    return slam


def _well_mapped_slam(n: int = 15) -> tuple[HectorSlam, np.ndarray]:
    truth = _truth(100)
    slam = HectorSlam(SlamConfig(initial_size_m=20.0), initial_pose=tuple(truth[0]))
    for i in range(n):
        slam.process(_scan(truth[i]), ANGLES, 0.1 * i, odom_prior=truth[i], max_range=30.0)
    return slam, truth[n - 1]


def test_se2_helpers_are_consistent() -> None:
    a = np.array([1.0, -2.0, 0.7])
    b = np.array([0.3, 0.4, -2.9])
    assert np.allclose(compose(a, inverse(a)), 0.0, atol=1e-12)
    assert np.allclose(compose(a, relative(a, b)), b)


def test_matcher_recovers_a_perturbed_pose() -> None:
    p = _truth(100)[0]
    slam = _mapped_slam(p)
    pts = np.column_stack([_scan(p) * np.cos(ANGLES), _scan(p) * np.sin(ANGLES)])
    m = ScanMatcher(MatcherConfig()).match(slam.maps, pts, p + (0.12, -0.08, 0.06))
    assert m.ok, m.reason
    assert math.hypot(*(m.pose[:2] - p[:2])) < 0.02
    assert abs(m.pose[2] - p[2]) < 0.01
    assert m.score > 0.6


def test_correlative_search_recovers_a_large_heading_error() -> None:
    p = _truth(100)[0]
    slam = _mapped_slam(p)
    r = _scan(p)
    pts = np.column_stack([r * np.cos(ANGLES), r * np.sin(ANGLES)])
    gn_only = ScanMatcher(MatcherConfig(search_below_score=0.0, wide_search_below_score=0.0))
    with_search = ScanMatcher(MatcherConfig())
    prior = p + (0.05, 0.05, 0.4)
    assert abs(gn_only.match(slam.maps, pts, prior).estimate[2] - p[2]) > 0.05
    m = with_search.match(slam.maps, pts, prior)
    assert m.ok and abs(m.pose[2] - p[2]) < 0.01


def test_bad_match_is_flagged_and_falls_back_to_the_prior() -> None:
    slam, p = _well_mapped_slam()
    rng = np.random.default_rng(3)
    junk = rng.uniform(-4.0, 4.0, size=(300, 2))          # points matching nothing
    m = ScanMatcher(MatcherConfig()).match(slam.maps, junk, p)
    assert not m.ok and m.reason in ("low_score", "translation_jump", "rotation_jump")
    assert np.array_equal(m.pose, p)


@pytest.mark.parametrize("use_odometry", [False, True])
def test_pose_error_stays_below_5cm_along_a_loop(use_odometry: bool) -> None:
    truth = _truth(120)
    rng = np.random.default_rng(11)
    # odometry with a random-walk drift (about 10 cm and 3 deg over the loop)
    drift = np.column_stack([np.cumsum(rng.normal(0, 0.01, (120, 2)), axis=0),
                             np.cumsum(rng.normal(0, 0.005, 120))])
    odom = truth + drift
    slam = HectorSlam(SlamConfig(initial_size_m=20.0), initial_pose=tuple(truth[0]))
    errors = []
    for i, p in enumerate(truth):
        pose, q, _ = slam.process(_scan(p, rng), ANGLES, 0.1 * i,
                                  odom_prior=odom[i] if use_odometry else None,
                                  max_range=30.0)
        assert q.ok, (i, q.reason)
        errors.append(math.hypot(pose[0] - p[0], pose[1] - p[1]))
        assert abs(math.remainder(pose[2] - p[2], 2 * math.pi)) < 0.02
    assert max(errors) < 0.05
    assert slam.map_updates > 10
    assert not slam.rejected


def test_map_is_updated_only_after_moving_past_the_thresholds() -> None:
    p = _truth(100)[0]
    cfg = SlamConfig(initial_size_m=20.0, map_update_distance=0.3, map_update_angle=0.2)
    slam = HectorSlam(cfg, initial_pose=tuple(p))
    _, _, updated = slam.process(_scan(p), ANGLES, 0.0, max_range=30.0)
    assert updated
    small = compose(p, np.array([0.1, 0.0, 0.05]))
    _, q, updated = slam.process(_scan(small), ANGLES, 1.0, odom_prior=None, max_range=30.0)
    assert q.ok and not updated
    far = compose(p, np.array([0.4, 0.0, 0.0]))
    _, q, updated = slam.process(_scan(far), ANGLES, 2.0, max_range=30.0)
    assert q.ok and updated
    assert slam.map_updates == 2


@pytest.mark.parametrize("ranges, angles, reason", [
    (np.full(360, np.nan, dtype=np.float32), ANGLES, "nan_range"),
    (np.where(np.arange(360) == 7, -1.0, 3.0).astype(np.float32), ANGLES, "negative_range"),
    (np.full(200, 3.0, dtype=np.float32), ANGLES, "wrong_length"),
    (np.full((2, 180), 3.0, dtype=np.float32), ANGLES.reshape(2, 180), "bad_shape"),
])
def test_corrupted_scans_are_rejected_counted_and_leave_state_untouched(
        ranges: np.ndarray, angles: np.ndarray, reason: str) -> None:
    truth = _truth(100)
    slam = _mapped_slam(truth[0])
    slam.process(_scan(truth[1]), ANGLES, 1.0, odom_prior=truth[1], max_range=30.0)
    levels = [g.logodds.copy() for g in slam.maps.levels]
    pose_before = slam.pose.copy()
    pose, q, updated = slam.process(ranges, angles, 2.0, odom_prior=truth[2], max_range=30.0)
    assert not q.ok and q.reason == reason and not updated and q.refused
    assert slam.rejected[reason] == 1
    assert np.array_equal(pose, pose_before)
    for before, g in zip(levels, slam.maps.levels):
        assert np.array_equal(before, g.logodds)
    # the next good scan is still tracked (odometry reference was not advanced)
    pose, q, _ = slam.process(_scan(truth[3]), ANGLES, 3.0, odom_prior=truth[3],
                              max_range=30.0)
    assert q.ok and math.hypot(*(pose[:2] - truth[3][:2])) < 0.03


def test_bad_stamp_and_odometry_are_rejected() -> None:
    truth = _truth(100)
    slam = _mapped_slam(truth[0])
    _, q, _ = slam.process(_scan(truth[1]), ANGLES, 0.0, max_range=30.0)
    assert q.reason == "stale_stamp"
    _, q, _ = slam.process(_scan(truth[1]), ANGLES, float("nan"), max_range=30.0)
    assert q.reason == "bad_stamp"
    _, q, _ = slam.process(_scan(truth[1]), ANGLES, 1.0, odom_prior=(0.0, np.inf, 0.0),
                           max_range=30.0)
    assert q.reason == "bad_odometry"
    _, q, _ = slam.process("garbage", ANGLES, 1.0)   # type: ignore[arg-type]
    assert not q.ok
    assert sum(slam.rejected.values()) == 4


def test_a_scan_from_elsewhere_does_not_corrupt_the_map() -> None:
    slam, p = _well_mapped_slam()
    other = office_world().transformed((5.0, 3.0, 1.9))   # a different building
    ranges = cast_scan(other, p, ANGLES, max_range=30.0)
    levels = [g.logodds.copy() for g in slam.maps.levels]
    _, q, updated = slam.process(ranges, ANGLES, 10.0, odom_prior=p, max_range=30.0)
    assert not q.ok and not updated and not q.refused
    assert any(k.startswith("match_") for k in slam.rejected)
    for before, g in zip(levels, slam.maps.levels):
        assert np.array_equal(before, g.logodds)


def test_implausible_odometry_jump_is_survived() -> None:
    truth = _truth(100)
    slam = _mapped_slam(truth[0])
    slam.process(_scan(truth[1]), ANGLES, 0.1, odom_prior=(0.0, 0.0, 0.0), max_range=30.0)
    # odometry claims a 1.5 rad turn in 0.1 s; the vehicle really moved one step
    pose, q, _ = slam.process(_scan(truth[2]), ANGLES, 0.2, odom_prior=(0.0, 0.0, 1.5),
                              max_range=30.0)
    assert q.ok
    assert slam.rejected["odometry_implausible"] == 1
    assert math.hypot(*(pose[:2] - truth[2][:2])) < 0.03


def test_a_wild_reading_cannot_grow_the_map_without_bound() -> None:
    truth = _truth(100)
    cfg = SlamConfig(initial_size_m=20.0, max_map_bytes=20_000_000, max_range=1e6,
                     max_consecutive_rejects=0)
    slam = HectorSlam(cfg, initial_pose=tuple(truth[0]))
    slam.process(_scan(truth[0]), ANGLES, 0.0, max_range=30.0)
    shapes = [g.shape for g in slam.maps.levels]
    r = _scan(truth[1]).copy()
    r[::3] = 5.0e4                                   # 50 km readings on a third of the beams
    _, q, updated = slam.process(r, ANGLES, 1.0, max_range=1e6)
    assert not updated
    assert [g.shape for g in slam.maps.levels] == shapes and slam.maps.nbytes < 20_000_000
    assert slam.rejected["map_limit"] == 1
    _, q, _ = slam.process(_scan(truth[2]), ANGLES, 2.0, max_range=30.0)
    assert q.ok


def test_unexplored_space_is_mapped_after_a_run_of_rejections() -> None:
    """A vehicle carried into unexplored space (e.g. a kidnapped robot) must start
    mapping again: after max_consecutive_rejects bad matches the match is forced."""
    truth = _truth(100)
    cfg = SlamConfig(initial_size_m=20.0, max_consecutive_rejects=2)
    slam = HectorSlam(cfg, initial_pose=tuple(truth[0]))
    slam.process(_scan(truth[0]), ANGLES, 0.0, odom_prior=(0.0, 0.0, 0.0), max_range=30.0)
    # a hall 40 m east, 6 x 4 m with one pillar; odometry says the vehicle went there
    from zenav.services.mapper.synthetic import World
    hall = [(37.0, -2.0, 43.0, -2.0), (43.0, -2.0, 43.0, 2.0), (43.0, 2.0, 37.0, 2.0),
            (37.0, 2.0, 37.0, -2.0), (40.5, 0.5, 41.0, 0.5), (41.0, 0.5, 41.0, 1.0)]
    other = World(np.array(hall))
    here = np.array([39.0, -0.5, 0.3])
    odom = compose(inverse(truth[0]), here)       # increment truth[0] -> here, over 20 s
    qs = []
    for k in range(4):
        _, q, updated = slam.process(cast_scan(other, here, ANGLES, max_range=30.0), ANGLES,
                                     20.0 * (k + 1), odom_prior=odom, max_range=30.0)
        qs.append((q.ok, q.reason, updated))
    assert [ok for ok, _, _ in qs[:2]] == [False, False]
    assert qs[2] == (True, "forced", True)
    assert qs[3][0]                                          # and then it tracks there


def test_no_return_beams_clear_free_space_when_configured() -> None:
    """No-return beams clear free space; with ``no_return_max_returns`` 0.5 only in a scan where
    at most half the beams returned (open ground), not where most of them did."""
    p = _truth(100)[0]
    for no_return, clears in ((240, True), (60, False)):
        r = _scan(p).copy()
        r[:no_return] = 30.0                                 # no return on these beams
        plain = HectorSlam(SlamConfig(initial_size_m=20.0, no_return_free_range=0.0), initial_pose=tuple(p))
        plain.process(r, ANGLES, 0.0, max_range=30.0)
        clearing = HectorSlam(SlamConfig(initial_size_m=20.0, no_return_free_range=3.0,
                                         no_return_max_returns=0.5), initial_pose=tuple(p))
        clearing.process(r, ANGLES, 0.0, max_range=30.0)
        a, b = plain.maps.finest.logodds, clearing.maps.finest.logodds
        assert bool(np.count_nonzero(b < 0) > np.count_nonzero(a < 0)) is clears, no_return
        assert np.count_nonzero(b > 0) == np.count_nonzero(a > 0)   # no extra hits


def test_no_return_rays_never_erase_a_wall() -> None:
    """A wall seen before stays a wall when later no-return rays (glass, a dark surface) pass
    through it; unknown and free cells along them are cleared."""
    from zenav.services.mapper.grid import GridParams, OccupancyGrid

    g = OccupancyGrid(0.05, 10.0, (0.0, 0.0), GridParams())
    wall = np.array([[2.0, y] for y in np.arange(-1.0, 1.0, 0.05)])
    g.update((0.0, 0.0), wall)                                  # the wall, as hits
    before = g.logodds_at(wall)
    beyond = wall[np.abs(wall[:, 1]) < 0.7] + np.array([1.0, 0.0])      # where the rays below pass
    assert np.all(before > 0) and np.all(g.logodds_at(beyond) == 0)
    far = np.array([[4.0, y] for y in np.arange(-1.0, 1.0, 0.05)])
    g.update((0.0, 0.0), far, hit=np.zeros(len(far), bool), weak_from=0)   # no-return rays through it
    assert np.array_equal(g.logodds_at(wall), before)                      # the wall is untouched
    assert np.all(g.logodds_at(beyond) < 0)                                # beyond it: cleared


def _open_field_slam() -> tuple[HectorSlam, np.ndarray]:
    """A map started in the office, then the vehicle flies out of range of everything."""
    start = _truth(100)[0]
    slam = HectorSlam(SlamConfig(initial_size_m=20.0), initial_pose=tuple(start))
    slam.process(_scan(start), ANGLES, 0.0, odom_prior=(0.0, 0.0, 0.0), max_range=25.0)
    return slam, start


@pytest.mark.parametrize("no_return", [np.inf, 0.0], ids=["inf", "zero"])
def test_scans_without_returns_follow_odometry_and_clear_free_space(no_return: float) -> None:
    """Open ground: every beam comes back empty (+inf on the wire; 0 from an RPLidar or a
    CARMEN log).  Such a scan is not matched (nothing to match against), but the pose follows
    the odometry increment scan by scan, never freezing or jumping, the map is cleared along
    the beams up to the free range, and every such scan is counted."""
    slam, start = _open_field_slam()
    empty = np.full(360, no_return, dtype=np.float32)
    free_before = np.count_nonzero(slam.maps.finest.logodds < 0)
    poses = []
    for k in range(1, 41):                       # 0.5 m per scan (2.5 m/s), turning slowly
        odom = np.array([0.5 * k, 0.0, 0.01 * k])
        pose, q, _ = slam.process(empty, ANGLES, 0.2 * k, odom_prior=odom, max_range=25.0)
        assert q.ok and q.reason == "unmatched" and not q.refused
        poses.append(pose)
        np.testing.assert_allclose(pose, compose(start, odom), atol=1e-9)
    assert slam.rejected["unmatched_few_returns"] == 40 and slam.scans_processed == 41
    steps = np.hypot(*np.diff(np.array(poses)[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, 0.5, atol=1e-9)          # no freeze, no jump
    assert slam.map_updates > 30
    g = slam.maps.finest
    assert np.count_nonzero(g.logodds < 0) > free_before
    end = compose(start, np.array([20.0, 0.0, 0.4]))
    free_range = slam.config.no_return_free_range
    assert 0 < free_range < 16.0                               # below the lidar's range
    side = np.array([-math.sin(start[2]), math.cos(start[2])])  # square to the straight route
    near = end[:2] + 0.8 * free_range * side                   # beside the end point: cleared
    far = end[:2] + 1.5 * free_range * side                    # beyond the free range: unknown
    for p, cleared in ((near, True), (far, False)):
        ix, iy = g.world_to_cell(p.reshape(1, 2))[0]
        inside = 0 <= iy < g.shape[0] and 0 <= ix < g.shape[1]
        assert (inside and g.logodds[iy, ix] < 0) == cleared
    # the returns come back: the next scan of the office is matched again
    back = compose(start, np.array([0.3, 0.0, 0.0]))
    slam2, _ = _open_field_slam()
    slam2.process(empty, ANGLES, 0.1, odom_prior=(0.3, 0.0, 0.0), max_range=25.0)
    pose, q, _ = slam2.process(_scan(back), ANGLES, 0.2, odom_prior=(0.3, 0.0, 0.0), max_range=25.0)
    assert q.ok and q.reason in ("", "forced") and math.hypot(*(pose[:2] - back[:2])) < 0.05


def test_too_few_returns_are_not_matched_and_without_odometry_refused() -> None:
    slam, start = _open_field_slam()
    few = np.full(360, np.inf, dtype=np.float32)
    few[100:105] = 4.0                                          # a pole: 5 returns
    pose, q, _ = slam.process(few, ANGLES, 0.1, odom_prior=(0.2, 0.0, 0.0), max_range=25.0)
    assert q.ok and q.reason == "unmatched" and q.n_points == 5
    np.testing.assert_allclose(pose, compose(start, np.array([0.2, 0.0, 0.0])), atol=1e-9)
    levels = [g.logodds.copy() for g in slam.maps.levels]
    pose, q, updated = slam.process(few, ANGLES, 0.2, odom_prior=None, max_range=25.0)
    assert not q.ok and q.reason == "too_few_returns" and q.refused and not updated
    assert slam.rejected["too_few_returns"] == 1
    for before, g in zip(levels, slam.maps.levels):
        assert np.array_equal(before, g.logodds)


def test_dead_reckoning_through_open_ground_loses_no_odometry() -> None:
    """Odometry that stalls and then catches up (late fc/state under load) looks implausible
    for one scan.  With nothing to match, the pose still takes that increment: dead reckoning
    that dropped it would fall behind the vehicle for good.  That one scan stays out of the map."""
    slam, start = _open_field_slam()
    empty = np.full(360, np.inf, dtype=np.float32)
    odoms = [0.2 * k for k in range(1, 11)]            # 2 m/s
    odoms[4] = odoms[3]                                # stalled ...
    updates = []
    for k, x in enumerate(odoms, 1):                   # ... then 0.4 m in 0.1 s: implausible
        before = slam.map_updates
        pose, q, _ = slam.process(empty, ANGLES, 0.1 * k, odom_prior=(x, 0.0, 0.0), max_range=25.0)
        assert q.ok and q.reason == "unmatched"
        updates.append(slam.map_updates - before)
        np.testing.assert_allclose(pose, compose(start, np.array([x, 0.0, 0.0])), atol=1e-9)
    assert slam.rejected["odometry_implausible"] == 1 and updates[5] == 0


def test_odometry_glitch_over_open_ground_is_held_not_followed() -> None:
    """One odometry sample 225 m off (seen at campus scale, from an extrapolated twin fc/state)
    with nothing to match: the pose holds through the jump and its return, instead of
    publishing a pose 225 m away.  Dead reckoning goes on from where it was."""
    slam, start = _open_field_slam()
    empty = np.full(360, np.inf, dtype=np.float32)
    odoms = [0.15 * k for k in range(1, 11)]            # 1.5 m/s
    glitch = 5
    poses = []
    for k, x in enumerate(odoms, 1):
        o = (x + 225.0, 110.0, 0.0) if k == glitch else (x, 0.0, 0.0)
        pose, q, _ = slam.process(empty, ANGLES, 0.1 * k, odom_prior=o, max_range=25.0)
        assert q.ok and q.reason == "unmatched"
        poses.append(pose)
    assert slam.rejected["odometry_jump_held"] == 2         # the jump out and the jump back
    for p in poses:
        assert np.hypot(*(p[:2] - start[:2])) < 2.0         # never near the glitch
    # the two increments through the glitch are lost (0.3 m), the rest is followed
    np.testing.assert_allclose(poses[-1], compose(start, np.array([odoms[-1] - 0.3, 0.0, 0.0])), atol=1e-9)
