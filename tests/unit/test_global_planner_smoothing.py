"""Shortcut / tube smoothing and the visibility-graph optimum."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav.services.global_planner.optimal import optimal_path
from zenav.services.global_planner.planners import make_planner
from zenav.services.global_planner.problem import PlanningProblem, ValidityChecker, path_length
from zenav.services.global_planner.smoothing import shortcut, smooth, tube_shortest


def square_problem(inflate: float = 0.0) -> PlanningProblem:
    g = np.zeros((100, 100), np.int8)
    g[40:60, 40:60] = 100  # 2 m square centred at (5, 5)
    return PlanningProblem(g, 0.1, (0.0, 0.0), (1.0, 5.0), (9.0, 5.0), inflation_radius_m=inflate)


def test_optimum_around_a_square_is_analytic():
    prob = square_problem()
    cost, path = optimal_path(prob)
    # start (1, 5) -> corner (4, 6) -> corner (6, 6) -> goal (9, 5)
    expected = 2 * math.hypot(3.0, 1.0) + 2.0
    assert cost == pytest.approx(expected, abs=1e-3)
    assert ValidityChecker(prob).path_valid(path)


def test_optimum_straight_and_unreachable():
    prob = square_problem().with_goal((9.0, 9.0)).with_start((1.0, 9.0))
    cost, path = optimal_path(prob)
    assert cost == pytest.approx(8.0) and len(path) == 2
    g = np.zeros((50, 50), np.int8)
    g[:, 25] = 100
    cost, path = optimal_path(PlanningProblem(g, 0.1, (0.0, 0.0), (1.0, 1.0), (4.0, 1.0)))
    assert cost == math.inf and path.shape == (0, 2)


def test_shortcut_removes_redundant_nodes():
    chk = ValidityChecker(square_problem())
    zigzag = np.array([[1.0, 5.0], [2.0, 8.0], [3.0, 8.5], [5.0, 8.0], [7.0, 8.5], [9.0, 5.0]])
    out = shortcut(zigzag, chk)
    assert len(out) < len(zigzag) and chk.path_valid(out)
    assert path_length(out) < path_length(zigzag)


def test_tube_shortest_reaches_the_optimum_of_the_homotopy_class():
    prob = square_problem(inflate=0.3)
    chk = ValidityChecker(prob)
    opt, _ = optimal_path(prob, chk)
    loose = np.array([[1.0, 5.0], [3.0, 7.5], [7.0, 7.5], [9.0, 5.0]])
    assert chk.path_valid(loose)
    tight = tube_shortest(loose, chk, tube_m=2.0)
    assert chk.path_valid(tight)
    assert path_length(tight) == pytest.approx(opt, rel=1e-6)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_smoothing_never_leaves_free_space_nor_lengthens(seed):
    rng = np.random.default_rng(seed)
    g = np.zeros((80, 80), np.int8)
    for _ in range(6):
        r, c = rng.integers(5, 70, 2)
        g[r:r + rng.integers(3, 12), c:c + rng.integers(3, 12)] = 100
    g[:6, :6] = 0
    g[-6:, -6:] = 0
    prob = PlanningProblem(g, 0.1, (0.0, 0.0), (0.3, 0.3), (7.7, 7.7), inflation_radius_m=0.15, seed=seed)
    chk = ValidityChecker(prob)
    r = make_planner("rrt_star", iterations_after_solution=20).plan(prob, chk)
    if not r.success:
        return
    for out in (smooth(r.path, chk), smooth(r.path, chk, tube_m=3.0)):
        assert chk.path_valid(out)
        assert path_length(out) <= r.cost + 1e-9
        assert out[0] == pytest.approx(r.path[0]) and out[-1] == pytest.approx(r.path[-1])
    opt, _ = optimal_path(prob, chk)
    assert path_length(smooth(r.path, chk)) >= opt - 1e-6


def test_smooth_pulls_a_wide_detour_onto_the_obstacle():
    prob = square_problem(inflate=0.3)
    chk = ValidityChecker(prob)
    opt, _ = optimal_path(prob, chk)
    wide = np.array([[1.0, 5.0], [5.0, 9.5], [9.0, 5.0]])  # 2.7 m above the obstacle's top
    assert chk.path_valid(wide)
    out = smooth(wide, chk)
    assert chk.path_valid(out)
    assert path_length(out) == pytest.approx(opt, rel=1e-3)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000))
def test_bitangent_pruning_keeps_the_optimum(seed):
    rng = np.random.default_rng(seed)
    g = np.zeros((60, 60), np.int8)
    for _ in range(5):
        r, c = rng.integers(4, 52, 2)
        g[r:r + rng.integers(2, 9), c:c + rng.integers(2, 9)] = 100
    g[:4, :4] = 0
    g[-4:, -4:] = 0
    prob = PlanningProblem(g, 0.1, (0.0, 0.0), (0.2, 0.2), (5.8, 5.8), inflation_radius_m=0.12)
    chk = ValidityChecker(prob)
    full, _ = optimal_path(prob, chk, bitangent=False)
    pruned, path = optimal_path(prob, chk)
    assert pruned == pytest.approx(full, rel=1e-9, abs=1e-9)
    if math.isfinite(pruned):
        assert chk.path_valid(path)
