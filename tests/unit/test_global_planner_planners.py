"""RRT*, RRT*-Smart and Modified RRT*-Smart behind the planner protocol."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from zenav.services.global_planner.optimal import optimal_path
from zenav.services.global_planner.planners import FastChecker, RRTConfig, make_planner, planner_names
from zenav.services.global_planner.problem import (
    Budget,
    PlanCode,
    Planner,
    PlanningProblem,
    ValidityChecker,
    path_length,
)

RES = 0.05
NAMES = ["rrt_star", "rrt_star_smart", "modified_rrt_star_smart"]


def field_problem(seed: int = 0, budget: Budget = Budget(max_time_s=2.0)) -> PlanningProblem:
    """12 m x 10 m field with three blocks between start and goal."""
    g = np.zeros((200, 240), np.int8)
    g[40:140, 70:90] = 100    # x 3.5..4.5, y 2..7
    g[80:200, 130:145] = 100  # x 6.5..7.25, y 4..10
    g[0:90, 180:190] = 100    # x 9..9.5, y 0..4.5
    return PlanningProblem(g, RES, (0.0, 0.0), (1.0, 5.0), (11.0, 6.0), inflation_radius_m=0.4,
                           budget=budget, seed=seed)


def test_registry():
    assert planner_names() == NAMES
    for name in NAMES:
        p = make_planner(name)
        assert isinstance(p, Planner) and p.name == name
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("dijkstra")
    with pytest.raises(ValueError):
        RRTConfig(step_range=(5.0, 1.0))


@pytest.mark.parametrize("name", NAMES)
def test_paths_are_collision_free_and_join_start_to_goal(name):
    prob = field_problem()
    chk = ValidityChecker(prob)
    for seed in range(3):
        r = make_planner(name).plan(prob.with_seed(seed), chk)
        assert r.success, r.reason
        assert r.path[0] == pytest.approx(prob.start) and r.path[-1] == pytest.approx(prob.goal)
        assert chk.path_valid(r.path)
        assert r.cost == pytest.approx(path_length(r.path))
        assert r.nodes >= 1 and r.iterations >= 1 and r.time_s > 0


@pytest.mark.parametrize("name", NAMES)
def test_deterministic_for_a_seed(name):
    prob = field_problem(seed=7, budget=Budget(max_time_s=None, max_iterations=400))
    a = make_planner(name).plan(prob)
    b = make_planner(name).plan(prob)
    assert a.success and np.array_equal(a.path, b.path) and a.nodes == b.nodes


def test_modified_finds_open_corridor_path_with_very_few_nodes():
    g = np.zeros((60, 600), np.int8)
    g[:5, :] = 100
    g[-5:, :] = 100  # a straight 30 m x 3 m corridor
    prob = PlanningProblem(g, RES, (0.0, 0.0), (1.0, 1.5), (29.0, 1.5), inflation_radius_m=0.5)
    r = make_planner("modified_rrt_star_smart").plan(prob)
    assert r.success and r.nodes <= 3 and r.first_solution_iteration == 0
    assert r.cost == pytest.approx(28.0)
    plain = make_planner("rrt_star").plan(prob)
    assert plain.success and plain.nodes > 10 * r.nodes


def paper_like():
    """The benchmark's paper-like case (the seed's world: start and goal ~15 m apart, a few
    obstacles), its checker and its optimal cost."""
    from zenav.services.global_planner.bench import DEFAULT_CASES, load_cases

    case = next(c for c in load_cases(DEFAULT_CASES, budget_s=2.0) if c.name == "paper-like")
    return case.problem, case.fast, optimal_path(case.problem, case.checker)[0]


def test_modified_beats_rrt_star_smart_on_cost_and_nodes():
    """The seed's Table 1 ranking on its kind of world, on the algorithms' own paths (no final
    pass): Modified's converged paths are shorter, and it reaches a near-optimal path (within
    5 %) from fewer nodes."""
    prob, chk, opt = paper_like()
    raw = {n: [make_planner(n, smoothing=False).plan(prob.with_seed(s), chk) for s in range(10)] for n in NAMES[1:]}
    cost = {n: np.median([r.cost for r in rs]) for n, rs in raw.items()}
    assert cost["modified_rrt_star_smart"] < cost["rrt_star_smart"]
    assert all(r.success and r.cost >= opt - 1e-6 for rs in raw.values() for r in rs)
    near = replace(prob, budget=Budget(max_time_s=None, max_iterations=5000, target_cost_m=1.05 * opt))
    nodes = {}
    for n in NAMES[1:]:
        rs = [make_planner(n, patience=None).plan(near.with_seed(s), chk) for s in range(10)]
        assert all(r.success and r.cost <= 1.05 * opt + 1e-9 for r in rs), n
        nodes[n] = np.mean([r.nodes for r in rs])
    assert nodes["modified_rrt_star_smart"] < 0.5 * nodes["rrt_star_smart"]


def test_modified_as_flown_is_within_two_percent_of_the_optimum():
    """With the family's final pass (what the service flies), on the paper-like case and on a
    slalom field where its greedy goal connection buys nothing."""
    prob, chk, opt = paper_like()
    assert np.median([make_planner("modified_rrt_star_smart").plan(prob.with_seed(s), chk).cost
                      for s in range(10)]) <= 1.02 * opt
    prob = field_problem()
    chk = ValidityChecker(prob)
    opt, _ = optimal_path(prob, chk)
    assert np.median([make_planner("modified_rrt_star_smart").plan(prob.with_seed(s), chk).cost
                      for s in range(6)]) <= 1.02 * opt


@pytest.mark.parametrize("name", NAMES)
def test_unreachable_goal_fails_cleanly_within_budget(name):
    prob = field_problem()
    g = prob.grid.copy()
    g[100:, 200:205] = 100
    g[100:105, 200:] = 100  # seal the goal's corner
    sealed = PlanningProblem(g, RES, (0.0, 0.0), (1.0, 5.0), (11.0, 8.0), inflation_radius_m=0.4,
                             budget=Budget(max_time_s=0.5))
    r = make_planner(name).plan(sealed)
    assert not r.success and r.code is PlanCode.UNREACHABLE
    assert r.path.shape == (0, 2) and r.cost == np.inf and r.time_s < 0.5
    outside = make_planner(name).plan(prob.with_goal((20.0, 3.0)))
    assert outside.code is PlanCode.GOAL_OUTSIDE_GRID
    inside = make_planner(name).plan(prob.with_goal((4.0, 4.0)))
    assert inside.code is PlanCode.GOAL_BLOCKED


def test_budget_exhausted_reason():
    prob = field_problem(budget=Budget(max_time_s=None, max_iterations=3))
    r = make_planner("rrt_star").plan(prob)
    assert not r.success and r.code is PlanCode.TIMEOUT and r.iterations == 3


def test_time_budget_is_honoured():
    prob = field_problem(budget=Budget(max_time_s=0.05))
    r = make_planner("rrt_star", patience=None).plan(prob)
    # anytime: it keeps improving until the budget runs out, then returns the best (or fails)
    assert r.time_s >= 0.05
    assert r.time_s < 5.0  # stops at the budget (bound generous for a busy machine)
    assert r.success or r.code is PlanCode.TIMEOUT


# -- termination: one rule, same parameters, for all three planners ------------------------
def test_one_termination_rule_for_every_planner():
    """No planner of the registry sets its own stop parameters: all use RRTConfig's defaults."""
    defaults = RRTConfig()
    for name in NAMES:
        cfg = make_planner(name).config
        assert (cfg.patience, cfg.min_improvement, cfg.iterations_after_solution) == (
            defaults.patience, defaults.min_improvement, defaults.iterations_after_solution), name
    assert defaults.patience is not None and defaults.iterations_after_solution is None


@pytest.mark.parametrize("name", NAMES)
def test_stops_once_converged_well_before_the_budget(name):
    """Same rule for each planner: at least K iterations after the first solution, then stop as soon
    as the best cost fell by less than eps over the last K iterations; never by the budget here."""
    budget = Budget(max_time_s=None, max_iterations=20_000)
    prob = field_problem(seed=3, budget=budget)
    for k in (30, 100):
        r = make_planner(name, patience=k).plan(prob)
        assert r.success and r.first_solution_iteration >= 0
        assert r.iterations - r.first_solution_iteration >= k  # the window is full
        assert r.iterations < budget.max_iterations  # converged, not out of budget
        assert 0.0 <= r.first_solution_time_s <= r.time_s


@pytest.mark.parametrize("name", NAMES)
def test_convergence_window_is_exactly_the_documented_rule(name):
    """Replay the run iteration by iteration (max_iterations = i) and check the stop point: the
    best cost at the stop fell by less than eps over the last K iterations, and at every earlier
    iteration with a full window it had fallen by at least eps."""
    k, eps = 25, 1e-3
    prob = field_problem(seed=5, budget=Budget(max_time_s=None, max_iterations=20_000))
    # without the coarse search's first solution (iteration 0, which no budget can replay)
    planner = make_planner(name, patience=k, min_improvement=eps, smoothing=False, guide="off")
    full = planner.plan(prob)
    f, stop = full.first_solution_iteration, full.iterations
    assert full.success and stop - f >= k

    def best(i: int) -> float:  # best cost after i iterations (the search is deterministic)
        return planner.plan(PlanningProblem(
            **{**prob.__dict__, "budget": Budget(max_time_s=None, max_iterations=i)})).cost

    assert best(stop) > (1 - eps) * best(stop - k)
    for i in range(f + k, stop, max(1, (stop - f - k) // 6)):
        assert best(i) <= (1 - eps) * best(i - k), i


def test_anytime_without_convergence_stop_runs_to_the_budget():
    prob = field_problem(seed=1, budget=Budget(max_time_s=None, max_iterations=1500))
    for name in NAMES:  # the field's straight line is blocked, so the lower-bound stop never fires
        r = make_planner(name, patience=None).plan(prob)
        assert r.success and r.cost > math.dist(prob.start, prob.goal) and r.iterations == 1500, name


def test_convergence_parameters_are_validated():
    with pytest.raises(ValueError):
        RRTConfig(patience=0)
    with pytest.raises(ValueError):
        RRTConfig(min_improvement=1.0)


@pytest.mark.parametrize("name", NAMES)
def test_compiled_growth_step_matches_the_numpy_reference(name, monkeypatch):
    """_grow (compiled) and _Search._extend_reference (numpy) grow the same trees."""
    from zenav.services.global_planner import planners

    prob = field_problem(budget=Budget(max_time_s=None, max_iterations=600))
    chk = ValidityChecker(prob)
    for seed in range(3):
        for knn in (False, True):
            planner = make_planner(name, k_nearest=knn)
            fast = planner.plan(prob.with_seed(seed), chk)
            monkeypatch.setattr(planners._Search, "compiled", False)
            ref = planner.plan(prob.with_seed(seed), chk)
            monkeypatch.setattr(planners._Search, "compiled", True)
            assert fast.success and ref.success
            assert (fast.nodes, fast.iterations, fast.first_solution_iteration) == (
                ref.nodes, ref.iterations, ref.first_solution_iteration)
            assert np.array_equal(fast.path, ref.path)


def test_compiled_shortcut_and_tube_search_match_numpy():
    from zenav.services.global_planner.smoothing import (
        pull_taut,
        segment_clearance,
        segment_distances,
        shortcut,
        tube_shortest,
    )

    prob = field_problem()
    chk = ValidityChecker(prob)
    fast = FastChecker(chk)
    partial = 0
    for seed in range(4):
        raw = make_planner("rrt_star", smoothing=False).plan(prob.with_seed(seed), chk).path
        assert np.array_equal(shortcut(raw, chk), shortcut(raw, fast))
        assert np.array_equal(tube_shortest(raw, chk), tube_shortest(raw, fast))
        corners = chk.convex_corners()
        for tube in (0.0, 0.6, 2.0):  # the compiled corner selection of the tube search
            reach = tube + segment_clearance(raw, chk)
            mask = (segment_distances(corners, raw) <= reach[None, :]).any(axis=1)
            partial += 0 < mask.sum() < len(corners)
            assert np.array_equal(fast.near_corners(raw, corners, tube), mask)
        taut, taut_fast = pull_taut(raw, chk), pull_taut(raw, fast)  # numpy's 2-vector dot rounds
        assert np.allclose(taut, taut_fast, rtol=0.0, atol=1e-9) and chk.path_valid(taut_fast)  # differently
    assert partial > 0  # some tube selected some corners and not others
    opt_cost, opt_path = optimal_path(prob, chk)
    nodes = np.vstack([prob.start, prob.goal, chk.convex_corners()])
    signs = np.concatenate([[0.0, 0.0], chk.corner_signs()])
    cost, path = fast.visibility_astar(nodes, signs=signs)
    assert cost == pytest.approx(opt_cost, abs=1e-9) and np.array_equal(path, opt_path)
    assert fast.visibility_astar(nodes, bound=opt_cost * 0.99, signs=signs)[0] == math.inf


def test_target_cost_ends_the_query_once_the_path_is_short_enough():
    """Budget.target_cost_m: an anytime planner stops at the first path within the target."""
    prob = field_problem()
    opt_cost, _ = optimal_path(prob, ValidityChecker(prob))
    for name in planner_names():
        anytime = make_planner(name, patience=None)
        full = anytime.plan(replace(prob, budget=Budget(max_time_s=None, max_iterations=3000), seed=3))
        target = 1.10 * opt_cost
        early = anytime.plan(replace(prob, budget=Budget(max_time_s=None, max_iterations=3000,
                                                         target_cost_m=target), seed=3))
        assert full.success and early.success, name
        assert early.iterations < full.iterations, name
        assert early.cost <= target + 1e-9, name
    with pytest.raises(ValueError):
        Budget(max_time_s=1.0, target_cost_m=float("nan"))
    with pytest.raises(ValueError):
        Budget(max_time_s=1.0, target_cost_m=0.0)
