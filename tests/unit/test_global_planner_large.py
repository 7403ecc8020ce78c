"""Issue #20: near-optimal paths on large maps within the service's stop rule.

The generated 1000 x 1000 cases, how a case reads its unknown cells, the stop rule (the margin to
the lower bound, the time budget, cancellation) and the anytime improvement of the path being
flown.  Behaviour only: the timing figures are `zenav bench planners`'.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from zenav.occupancy import GridMap, save_map
from zenav.services.global_planner import guide
from zenav.services.global_planner.bench import DEFAULT_CASES, load_cases, service_budget
from zenav.services.global_planner.cases.generate import KINDS, generate
from zenav.services.global_planner.cases.make_cases import generated_entries
from zenav.services.global_planner.core import GlobalPlannerCore, PlannerSettings
from zenav.services.global_planner.optimal import optimal_path
from zenav.services.global_planner.planners import FastChecker, make_planner
from zenav.services.global_planner.problem import Budget, PlanningProblem, ValidityChecker
from zenav.testing import wall_room as _room


# -- generated maps -----------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_generated_maps_are_large_and_the_same_for_the_same_seed(kind):
    a, b, c = generate(kind, seed=7), generate(kind, seed=7), generate(kind, seed=8)
    assert a.shape == (1000, 1000) and a.dtype == np.int8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    occupied = np.count_nonzero(a == 100) / a.size
    assert 0.03 < occupied < 0.5, occupied
    keep = ((5.0, 5.0),)
    plain = generate(kind, seed=7, keep_known=keep)
    with_unknown = generate(kind, seed=7, unknown_patches=10, unknown_radius_m=3.0, keep_known=keep)
    assert np.count_nonzero(with_unknown == -1) > 0
    known = with_unknown != -1
    assert np.array_equal(with_unknown[known], plain[known]) and (plain[~known] == 0).all()  # free cells turn unknown
    assert (with_unknown[20:80, 20:80] != -1).all()     # none near the kept point
    if kind == "field":                                 # and a field keeps obstacles off it too
        assert (plain[40:60, 40:60] == 0).all()


def test_generator_refuses_what_it_cannot_draw():
    with pytest.raises(ValueError, match="unknown map kind"):
        generate("cave")
    with pytest.raises(ValueError, match="size"):
        generate("maze", size=10)


def test_the_shipped_cases_hold_the_generated_ones_each_solvable():
    cases = {c.name: c for c in load_cases(DEFAULT_CASES)}
    entries = json.loads(DEFAULT_CASES.read_text())
    assert [e for e in entries if "generate" in e] == generated_entries()   # make_cases wrote them
    large = [c for c in cases.values() if c.problem.grid.shape[0] >= 1000 and c.problem.grid.shape[1] >= 1000]
    assert {c.name.split("-")[0] for c in large} == {"maze", "rooms", "field"}
    assert any(c.problem.unknown_as == "occupied" for c in large)
    assert any(c.problem.unknown_as == "free" and (c.problem.grid == -1).any() for c in large)
    for c in large:
        assert c.checker.point_valid(*c.problem.start) and c.checker.point_valid(*c.problem.goal), c.name
        assert c.checker.connected(np.array(c.problem.start), np.array(c.problem.goal)), c.name
        assert c.problem.budget == service_budget()       # the service's rule


# -- how unknown cells read ---------------------------------------------------------------
def _unknown_band_cases(tmp_path, unknown: str | None):
    """A 20 m x 10 m map with a band of unknown cells across the middle but for a way round at the top."""
    g = np.zeros((100, 200), np.int8)
    g[:80, 95:105] = -1
    save_map(tmp_path / "band.yaml", GridMap(g, 0.1, (0.0, 0.0)))
    entry = {"name": "band", "map_yaml": "band.yaml", "start": [2.0, 3.0], "goal": [18.0, 3.0], "inflate_m": 0.3}
    if unknown is not None:
        entry["unknown"] = unknown
    (tmp_path / "cases.json").write_text(json.dumps([entry]))
    return load_cases(tmp_path / "cases.json", budget_s=0.5)[0]


def test_a_case_says_how_its_unknown_cells_read(tmp_path):
    free = _unknown_band_cases(tmp_path, None)             # the default: unknown reads free
    assert free.problem.unknown_as == "free"
    occupied = _unknown_band_cases(tmp_path, "occupied")
    planner = make_planner("modified_rrt_star_smart")
    a, b = planner.plan(free.problem, free.fast), planner.plan(occupied.problem, occupied.fast)
    assert a.success and b.success
    assert a.cost == pytest.approx(16.0)                   # straight through the unknown band
    assert b.cost > 19.0 and b.path[:, 1].max() > 8.0      # round it, over the top
    assert occupied.checker.path_valid(b.path) and not occupied.checker.segment_valid(
        np.array([2.0, 3.0]), np.array([18.0, 3.0]))
    with pytest.raises(ValueError, match="unknown must be"):
        _unknown_band_cases(tmp_path, "maybe")


# -- the stop rule ------------------------------------------------------------------------
def _wall(gap_y: tuple[float, float]) -> PlanningProblem:
    """20 m x 10 m, a wall across x = 10 m with one gap."""
    g = np.zeros((100, 200), np.int8)
    g[:, 99:101] = 100
    g[int(gap_y[0] * 10):int(gap_y[1] * 10), 99:101] = 0
    return PlanningProblem(g, 0.1, (0.0, 0.0), (2.0, 5.0), (18.0, 5.0), inflation_radius_m=0.3,
                           unknown_cost=1.0, budget=Budget(max_time_s=0.2, bound_margin=0.01))


def test_a_path_within_the_margin_of_the_lower_bound_ends_the_plan_at_once():
    prob = _wall((4.0, 6.5))       # the straight line passes the gap: cost = the lower bound
    long = PlanningProblem(**{**prob.__dict__, "budget": Budget(max_time_s=30.0, bound_margin=0.01)})
    r = make_planner("modified_rrt_star_smart").plan(long)
    assert r.success and r.cost <= 1.01 * 16.0
    assert r.iterations == 0 and r.time_s < 15.0           # stopped by the margin, not the 30 s budget


def test_a_detour_runs_to_the_budget_and_a_wider_margin_stops_it_sooner():
    prob = _wall((8.0, 9.5))       # the way is 1.08 x the straight line
    for name in ("rrt_star_smart", "modified_rrt_star_smart"):
        r = make_planner(name, patience=None).plan(prob)
        assert r.success and r.cost > 1.05 * 16.0
        assert r.time_s >= 0.2 and r.iterations > 100, name    # the margin cannot fire: the budget ended it
    wide = PlanningProblem(**{**prob.__dict__, "budget": Budget(max_time_s=30.0, bound_margin=0.1)})
    r = make_planner("modified_rrt_star_smart", patience=None).plan(wide)
    assert r.success and r.cost <= 1.1 * 16.0 and r.iterations == 0 and r.time_s < 15.0


def test_cancel_ends_a_plan_with_the_best_path_so_far():
    prob = PlanningProblem(**{**_wall((8.0, 9.5)).__dict__, "budget": Budget(max_time_s=30.0)})
    calls = []
    r = make_planner("modified_rrt_star_smart", patience=None).plan(prob, cancel=lambda: len(calls.append(1) or calls) > 2)
    assert r.success and r.iterations == 128 and len(calls) == 3 and r.time_s < 15.0   # polled at 0, 64, 128


def test_budget_validates_its_margin():
    with pytest.raises(ValueError, match="bound_margin"):
        Budget(bound_margin=-0.1)
    with pytest.raises(ValueError, match="bound_margin"):
        Budget(bound_margin=math.nan)


# -- large maps -----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["maze-1000", "rooms-1000"])
def test_large_maps_are_planned_near_optimally_under_the_service_rule(name):
    case = next(c for c in load_cases(DEFAULT_CASES) if c.name == name)
    opt, _ = optimal_path(case.problem, case.fast)
    planner = make_planner("modified_rrt_star_smart", patience=None)
    for seed in range(2):
        r = planner.plan(case.problem.with_seed(seed), case.fast)
        assert r.success and case.checker.path_valid(r.path), r.reason
        assert r.cost <= 1.05 * opt, (r.cost, opt)


def test_the_any_angle_guide_is_collision_free_and_near_the_optimum():
    case = next(c for c in load_cases(DEFAULT_CASES) if c.name == "rooms-1000")
    start, goal = np.array(case.problem.start), np.array(case.problem.goal)
    path = guide.cost_guide(case.fast, start, goal)
    assert path is not None and case.checker.path_valid(path)
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)
    opt, _ = optimal_path(case.problem, case.fast)
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    assert opt <= length <= 1.05 * opt               # any-angle: no 8-direction staircase (up to 8 % longer)


def test_a_start_against_a_wall_joins_the_guide_grid():
    g = np.zeros((100, 200), np.int8)
    g[:, 99:101] = 100
    g[80:95, 99:101] = 0
    prob = PlanningProblem(g, 0.1, (0.0, 0.0), (9.45, 5.0), (18.0, 5.0), inflation_radius_m=0.3, unknown_cost=1.0)
    chk = FastChecker(ValidityChecker(prob))
    assert chk.point_valid(9.45, 5.0)                # free, but its 0.2 m guide cell is not
    path = guide.cost_guide(chk, np.array(prob.start), np.array(prob.goal))
    assert path is not None and chk.path_valid(path) and path[:, 1].max() > 7.5


# -- anytime: improving the path being flown --------------------------------------------------
def _core_in_room(**settings) -> GlobalPlannerCore:
    """A core with the wall room (top gap only) as its map, the vehicle west of the wall and the
    goal east of it: the way round through the top gap is 1.17 x the straight line."""
    core = GlobalPlannerCore(PlannerSettings(**settings))
    core.set_map(_room(True, False), 0.1, (0.0, 0.0), 0.0)
    core.set_pose((3.0, 10.0), 0.0)
    core.set_goal((25.0, 10.0), 0.0)
    return core


def test_a_better_way_found_in_the_background_is_published_and_a_no_gain_round_is_not():
    core = _core_in_room(improve_budget_s=0.3, improve_rounds=2)
    first = core.plan(0.0)
    assert first.success and first.result.cost > 1.1 * 22.0 and first.seq == 1
    assert core.wants_improvement                              # ended by the budget, not the margin
    # a cancelled round is abandoned and does not count
    assert core.improve(0.5, cancel=lambda: True) is None and core.improve_runs == 0 and core.wants_improvement
    # nothing better exists yet: the round publishes nothing
    assert core.improve(1.0) is None and core.improve_runs == 1 and core.wants_improvement
    # a second gap opens on the straight line: the path is not blocked, so no replan is asked...
    d = core.set_map(_room(True, True), 0.1, (0.0, 0.0), 2.0)
    assert not d.replan and core.wants_improvement
    # ... but the next round finds the shorter way and publishes it
    out = core.improve(2.5)
    assert out is not None and out.success and out.trigger == "improved" and out.seq == 2
    assert out.result.cost < 0.98 * first.result.cost and np.abs(out.result.path[:, 1] - 10.0).max() < 1.0
    assert core.improved_paths == 1 and np.allclose(core.monitor.path[-1], (25.0, 10.0))
    assert not core.wants_improvement                          # within the stop margin of the straight line


def test_improvement_rounds_end_and_new_inputs_come_first():
    core = _core_in_room(improve_budget_s=0.2, improve_rounds=2)
    assert core.plan(0.0).success
    assert core.improve(1.0) is None and core.improve(2.0) is None
    assert not core.wants_improvement and core.improve(3.0) is None and core.improve_runs == 2
    # the mapper's next deltas arm them again, but not more often than improve_rearm_s (5 s)
    assert not core.set_map(_room(True, False), 0.1, (0.0, 0.0), 4.0).replan and not core.wants_improvement
    core.set_map(_room(True, False), 0.1, (0.0, 0.0), 5.5)
    assert core.wants_improvement and core.improve(6.0) is None and core.improve(6.5) is None
    core.set_map(_room(True, False), 0.1, (0.0, 0.0), 7.0)
    assert not core.wants_improvement and core.improve_runs == 4
    core.set_goal((25.0, 12.0), 8.0)                          # a new goal: a plan is due, not a round
    assert core.wants_plan and not core.wants_improvement
    assert core.plan(8.0).success and core.wants_improvement  # its path gets rounds of its own
    off = _core_in_room(improve_rounds=0)
    assert off.plan(0.0).success and not off.wants_improvement


def test_improvement_settings_are_checked():
    for bad in ({"improve_rounds": -1}, {"improve_margin": 1.0}, {"improve_budget_s": 0.0},
                {"stop_margin": -0.01}, {"improve_rearm_s": 0.0}):
        with pytest.raises(ValueError):
            PlannerSettings(**bad)
