"""Replanning decisions: new goal, blocked path (near or beyond the horizon), strayed vehicle, link
returned."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.global_planner.planners import make_planner
from zenav.services.global_planner.problem import PlanningProblem, ValidityChecker
from zenav.services.global_planner.replan import (
    Decision,
    Reason,
    ReplanConfig,
    ReplanMonitor,
    blocked_distance,
    decide,
    near_term_same,
    path_blocked,
    project_on_path,
    remaining_path,
)

RES = 0.1
GOAL = np.array([18.0, 5.0])
PATH = np.array([[1.0, 5.0], [10.0, 5.0], [18.0, 5.0]])


def checker(grid: np.ndarray) -> ValidityChecker:
    return ValidityChecker(PlanningProblem(grid, RES, (0.0, 0.0), (1.0, 5.0), tuple(GOAL), inflation_radius_m=0.3))


def empty() -> np.ndarray:
    return np.zeros((100, 200), np.int8)


def with_block(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    g = empty()
    g[int(y0 / RES):int(y1 / RES), int(x0 / RES):int(x1 / RES)] = 100
    return g


def test_projection_and_remaining_path():
    d, i, p = project_on_path(PATH, np.array([12.0, 6.0]))
    assert d == pytest.approx(1.0) and i == 1 and p == pytest.approx([12.0, 5.0])
    rem = remaining_path(PATH, np.array([12.0, 6.0]))
    assert rem.tolist() == [[12.0, 5.0], [18.0, 5.0]]


def test_new_goal_and_no_path():
    assert decide(goal=None, path=None, path_goal=None, vehicle_xy=None).reason == Reason.NO_GOAL
    d = decide(goal=GOAL, path=PATH, path_goal=np.array([18.0, 8.0]), vehicle_xy=np.array([1.0, 5.0]))
    assert d.replan and d.reason == Reason.NEW_GOAL
    d = decide(goal=GOAL, path=None, path_goal=GOAL, vehicle_xy=None)
    assert d.replan and d.reason == Reason.NO_PATH


def test_map_update_that_blocks_the_path_triggers_a_replan():
    kw = dict(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([2.0, 5.0]))
    assert decide(checker=checker(empty()), **kw) == Decision(False, Reason.NONE, "path still valid")
    d = decide(checker=checker(with_block(14.0, 15.0, 3.0, 7.0)), **kw)
    assert d.replan and d.reason == Reason.PATH_BLOCKED


def test_obstacle_behind_the_vehicle_or_off_the_path_does_not_trigger():
    kw = dict(goal=GOAL, path=PATH, path_goal=GOAL)
    behind = checker(with_block(3.0, 4.0, 3.0, 7.0))
    assert not decide(vehicle_xy=np.array([12.0, 5.0]), checker=behind, **kw).replan
    aside = checker(with_block(5.0, 6.0, 7.0, 9.0))
    assert not decide(vehicle_xy=np.array([2.0, 5.0]), checker=aside, **kw).replan


def test_changed_region_limits_the_check():
    chk = checker(with_block(14.0, 15.0, 3.0, 7.0))
    assert path_blocked(PATH, chk, region=(13.5, 2.5, 15.5, 7.5)) == 1
    assert path_blocked(PATH, chk, region=(0.0, 8.0, 2.0, 9.5)) == -1  # delta far from the path
    assert path_blocked(PATH, chk) == 1


def test_strayed_vehicle_and_goal_reached():
    cfg = ReplanConfig(deviation_m=1.5)
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([6.0, 7.0]), config=cfg)
    assert d.replan and d.reason == Reason.STRAYED
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([6.0, 6.0]), config=cfg)
    assert not d.replan
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([17.8, 5.1]), link_returned=True)
    assert not d.replan and d.reason == Reason.GOAL_REACHED


def test_link_returned_and_bad_pose():
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([math.nan, 1.0]), link_returned=True)
    assert d.replan and d.reason == Reason.LINK_RETURNED
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([math.nan, 1.0]))
    assert not d.replan


def test_monitor_end_to_end_with_a_planner():
    """Plan, fly, a map update blocks the path: the monitor asks for a replan, the new path is free."""
    cfg = ReplanConfig(min_interval_s=1.0)
    mon = ReplanMonitor(cfg)
    grid = empty()
    prob = PlanningProblem(grid, RES, (0.0, 0.0), (1.0, 5.0), tuple(GOAL), inflation_radius_m=0.3)
    assert mon.set_goal(tuple(GOAL), stamp=0.0).reason == Reason.NEW_GOAL
    first = make_planner("modified_rrt_star_smart").plan(prob)
    assert first.success
    mon.path_published(first.path, tuple(GOAL))
    assert not mon.on_pose((3.0, 5.0), stamp=0.5).replan
    blocked_grid = with_block(9.0, 10.0, 2.0, 8.0)
    chk = checker(blocked_grid)
    d = mon.on_map(chk, stamp=2.0, changed_region=(9.0, 2.0, 10.0, 8.0))
    assert d.replan and d.reason == Reason.PATH_BLOCKED
    assert mon.on_map(chk, stamp=2.2).reason == Reason.RATE_LIMITED
    replanned = make_planner("modified_rrt_star_smart").plan(
        PlanningProblem(blocked_grid, RES, (0.0, 0.0), (3.0, 5.0), tuple(GOAL), inflation_radius_m=0.3))
    assert replanned.success and chk.path_valid(replanned.path)
    mon.path_published(replanned.path, tuple(GOAL))
    assert not mon.on_map(chk, stamp=4.0).replan
    assert mon.on_link_returned(stamp=4.1).reason == Reason.LINK_RETURNED  # never rate-limited


def test_monitor_refused_goal_waits_for_change():
    mon = ReplanMonitor(ReplanConfig(min_interval_s=1.0))
    mon.set_goal(tuple(GOAL), stamp=0.0)
    mon.plan_failed(tuple(GOAL))
    assert not mon.on_pose((1.0, 5.0), stamp=0.5).replan
    d = mon.on_map(checker(empty()), stamp=3.0)
    assert d.replan and d.reason == Reason.NO_PATH
    assert mon.set_goal((15.0, 2.0), stamp=3.1).reason == Reason.NEW_GOAL


def test_a_loop_closure_that_moved_the_map_under_the_path_replans_once():
    mon = ReplanMonitor(ReplanConfig(min_interval_s=1.0, correction_m=0.3))
    assert not mon.on_correction((0.0, 0.0, 20.0, 10.0), 1.0, stamp=0.0).replan        # no path yet
    mon.set_goal(tuple(GOAL), stamp=0.0)
    mon.path_published(PATH, tuple(GOAL))
    mon.on_pose((2.0, 5.0), stamp=0.1)
    assert not mon.on_correction((0.0, 0.0, 20.0, 10.0), 0.1, stamp=5.0).replan         # moved too little
    assert not mon.on_correction((0.0, 10.0, 20.0, 20.0), 2.0, stamp=5.0).replan        # away from the path
    assert not mon.on_correction((-5.0, 3.0, 1.0, 7.0), 2.0, stamp=5.0).replan          # behind the vehicle
    d = mon.on_correction((12.0, 4.0, 14.0, 6.0), 0.8, stamp=5.0)
    assert d.replan and d.reason == Reason.MAP_CORRECTED and "0.80 m" in d.detail
    assert mon.on_correction((12.0, 4.0, 14.0, 6.0), 0.8, stamp=5.5).reason == Reason.RATE_LIMITED
    mon.on_pose(tuple(GOAL), stamp=7.0)
    assert mon.on_correction((12.0, 4.0, 20.0, 6.0), 0.8, stamp=7.0).reason == Reason.GOAL_REACHED


def test_config_validation():
    with pytest.raises(ValueError):
        ReplanConfig(deviation_m=-1.0)
    with pytest.raises(ValueError):
        ReplanConfig(min_interval_s=math.inf)


def test_blocked_distance_is_the_arc_length_to_the_first_blocked_point():
    chk = checker(with_block(14.0, 15.0, 3.0, 7.0))           # inflated by 0.3 m: blocked from x = 13.7
    assert blocked_distance(PATH, chk) == pytest.approx(12.75, abs=0.1)
    assert blocked_distance(PATH, checker(empty())) == math.inf
    d = decide(goal=GOAL, path=PATH, path_goal=GOAL, vehicle_xy=np.array([5.0, 5.0]), checker=chk)
    assert d.reason == Reason.PATH_BLOCKED and d.ahead_m == pytest.approx(8.75, abs=0.1) and " m ahead" in d.detail


def test_near_term_same_compares_the_first_metres_only():
    flown = np.array([[0.0, 0.0], [20.0, 0.0]])
    later = np.array([[0.0, 0.1], [8.0, 0.0], [12.0, 6.0]])           # leaves the flown path at 8 m
    assert near_term_same(flown, later, horizon_m=6.0, tolerance_m=0.5)
    assert not near_term_same(flown, later, horizon_m=10.0, tolerance_m=0.5)
    assert not near_term_same(flown, np.array([[0.0, 0.0], [4.0, 3.0]]), horizon_m=6.0, tolerance_m=0.5)


def test_a_kept_block_replans_once_the_vehicle_is_within_the_horizon():
    mon = ReplanMonitor(ReplanConfig(min_interval_s=1.0, blocked_horizon_m=6.0))
    mon.set_goal(tuple(GOAL), stamp=0.0)
    mon.path_published(PATH, tuple(GOAL))
    assert not mon.on_pose((2.0, 5.0), stamp=1.0).replan
    mon.keep_path(ahead_m=11.0)                                   # blocked at x = 13
    assert not mon.on_pose((6.0, 5.1), stamp=2.0).replan           # 7 m ahead
    d = mon.on_pose((7.5, 5.0), stamp=3.0)                         # 5.5 m ahead
    assert d.replan and d.reason == Reason.PATH_BLOCKED and d.ahead_m == pytest.approx(5.5)
    assert not mon.on_pose((8.0, 5.0), stamp=5.0).replan           # asked once; the plan answers it
    mon.keep_path(ahead_m=20.0)
    mon.path_published(PATH, tuple(GOAL))                          # a published path clears the block
    assert not mon.on_pose((9.0, 5.0), stamp=9.0).replan
