"""ValidityChecker and query vetting of the global planner protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.global_planner.problem import (REASON_BAD_PROBLEM, REASON_GOAL_BLOCKED, REASON_GOAL_OUTSIDE,
                                             REASON_START_BLOCKED, REASON_UNREACHABLE, Budget, PlanningProblem,
                                             ValidityChecker, check_query, path_length, prepare)

RES = 0.1


def make_problem(grid: np.ndarray, start=(0.5, 0.5), goal=(9.5, 9.5), inflate=0.0, **kw) -> PlanningProblem:
    return PlanningProblem(grid.astype(np.int8), RES, (0.0, 0.0), start, goal, inflation_radius_m=inflate, **kw)


def wall_grid() -> np.ndarray:
    g = np.zeros((100, 100), np.int8)
    g[40:60, 48:52] = 100  # a 0.4 m x 2 m block at x 4.8..5.2, y 4..6
    return g


def dense_free(chk: ValidityChecker, a, b, n=4000) -> bool:
    t = np.linspace(0, 1, n)[:, None]
    return bool(chk.points_valid(np.asarray(a) + (np.asarray(b) - np.asarray(a)) * t).all())


def test_grid_convention_row_is_y_col_is_x():
    g = np.zeros((20, 30), np.int8)
    g[2, 7] = 100  # row 2 (y 0.2..0.3), col 7 (x 0.7..0.8)
    chk = ValidityChecker(make_problem(g, goal=(2.5, 1.5)))
    assert not chk.point_valid(0.75, 0.25)
    assert chk.point_valid(0.25, 0.75)
    assert chk.bounds_max.tolist() == pytest.approx([3.0, 2.0])


def test_inflation_blocks_within_radius_only():
    chk = ValidityChecker(make_problem(wall_grid(), inflate=0.5))
    assert not chk.point_valid(4.45, 5.0)  # 0.35 m (centre to centre) from the block's edge
    assert chk.point_valid(4.2, 5.0)  # 0.6 m away


def test_unknown_policy():
    g = np.full((50, 50), -1, np.int8)
    g[:, :10] = 0
    free = ValidityChecker(make_problem(g, goal=(4.0, 4.0), unknown_as="free"))
    occ = ValidityChecker(make_problem(g, goal=(4.0, 4.0), unknown_as="occupied"))
    assert free.point_valid(3.0, 3.0)
    assert not occ.point_valid(3.0, 3.0)
    assert occ.point_valid(0.5, 3.0)


def test_points_outside_or_nan_are_invalid():
    chk = ValidityChecker(make_problem(wall_grid()))
    pts = np.array([[-0.01, 1.0], [10.0, 1.0], [1.0, np.nan], [np.inf, 2.0], [1.0, 1.0]])
    assert chk.points_valid(pts).tolist() == [False, False, False, False, True]
    assert not chk.point_valid(math.nan, 1.0)
    assert not chk.segment_valid((1.0, 1.0), (math.nan, 2.0))
    assert chk.segments_valid(np.array([[1.0, 1.0]]), np.array([[11.0, 1.0]])).tolist() == [False]


def test_segment_through_block_is_blocked_and_around_is_free():
    chk = ValidityChecker(make_problem(wall_grid()))
    assert not chk.segment_valid((1.0, 5.0), (9.0, 5.0))
    assert chk.segment_valid((1.0, 7.0), (9.0, 7.0))
    # corner clipping: passes through cell (59, 51)'s corner region diagonally
    assert not chk.segment_valid((4.7, 6.1), (5.3, 5.9))


def test_scalar_and_batch_agree_and_are_exact():
    rng = np.random.default_rng(1)
    g = (rng.random((60, 60)) < 0.03).astype(np.int8) * 100
    chk = ValidityChecker(PlanningProblem(g, 0.1, (0.0, 0.0), (0.05, 0.05), (5.95, 5.95), inflation_radius_m=0.0))
    a = rng.uniform(0, 6, (400, 2))
    b = np.clip(a + rng.normal(0, 1.5, (400, 2)), 0, 5.999)
    batch = chk.segments_valid(a, b)
    scalar = np.array([chk.segment_valid(x, y) for x, y in zip(a, b)])
    assert (batch == scalar).all()
    dense = np.array([dense_free(chk, x, y) for x, y in zip(a, b)])
    assert not (batch & ~dense).any()  # exact check is never more permissive than dense sampling
    assert batch.any() and (~batch).any()


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 9.99), st.floats(0.0, 9.99), st.floats(0.0, 9.99), st.floats(0.0, 9.99),
       st.floats(0.05, 0.95))
def test_subsegment_of_free_segment_is_free(x0, y0, x1, y1, f):
    chk = ValidityChecker(make_problem(wall_grid(), inflate=0.3))
    a, b = np.array([x0, y0]), np.array([x1, y1])
    if chk.segment_valid(a, b):
        m = a + f * (b - a)
        assert chk.segment_valid(a, m) and chk.segment_valid(m, b)
        assert dense_free(chk, a, b)


def test_check_query_reasons():
    g = wall_grid()
    chk = ValidityChecker(make_problem(g, inflate=0.2))
    assert check_query(make_problem(g, goal=(12.0, 5.0)), chk).startswith(REASON_GOAL_OUTSIDE)
    assert check_query(make_problem(g, goal=(5.0, 5.0)), chk).startswith(REASON_GOAL_BLOCKED)
    assert check_query(make_problem(g, start=(5.0, 5.1)), chk).startswith(REASON_START_BLOCKED)
    assert check_query(make_problem(g, goal=(math.nan, 1.0)), chk).startswith(REASON_BAD_PROBLEM)
    assert check_query(make_problem(g), chk) == ""
    boxed = g.copy()
    boxed[80:, 80] = 100
    boxed[80, 80:] = 100  # goal corner sealed off
    chk2 = ValidityChecker(make_problem(boxed))
    assert check_query(make_problem(boxed), chk2).startswith(REASON_UNREACHABLE)


def test_bad_grids_become_reasons_not_exceptions():
    for grid in (np.zeros((0, 3), np.int8), np.zeros((4,), np.int8), np.zeros((5, 5), float)):
        _, reason = prepare(PlanningProblem(grid, 0.1, (0.0, 0.0), (0.1, 0.1), (0.2, 0.2)))
        assert reason.startswith(REASON_BAD_PROBLEM)
    _, reason = prepare(PlanningProblem(np.zeros((5, 5), np.int8), -1.0, (0.0, 0.0), (0.1, 0.1), (0.2, 0.2)))
    assert reason.startswith(REASON_BAD_PROBLEM)


def test_budget_validation_and_path_length():
    with pytest.raises(ValueError):
        Budget(max_time_s=None, max_iterations=None)
    with pytest.raises(ValueError):
        Budget(max_time_s=math.nan)
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == pytest.approx(6.0)
    with pytest.raises(ValueError):
        path_length(np.zeros((3, 3)))


def test_clearance_shortcuts_do_not_change_answers():
    """Quick accept and sphere tracing give the exact traversal's answers."""
    rng = np.random.default_rng(3)
    g = np.zeros((120, 160), np.int8)
    for _ in range(25):
        r, c = rng.integers(0, 115, 1)[0], rng.integers(0, 155, 1)[0]
        g[r:r + rng.integers(1, 8), c:c + rng.integers(1, 8)] = 100
    chk = ValidityChecker(PlanningProblem(g, 0.05, (-1.0, 2.0), (0.0, 3.0), (5.0, 6.0), inflation_radius_m=0.1))
    lo, hi = chk.bounds_min, chk.bounds_max - 1e-9
    a = rng.uniform(lo, hi, (1500, 2))
    b = np.where(rng.random((1500, 1)) < 0.5, rng.uniform(lo, hi, (1500, 2)),
                 np.clip(a + rng.normal(0, 0.5, (1500, 2)), lo, hi))
    ra, rb = (a - chk.origin) / chk.resolution, (b - chk.origin) / chk.resolution
    # reference: the plain padded supercover traversal, no shortcuts, no chunking
    exact = chk._pieces_free(ra, rb, np.floor(np.minimum(ra, rb)) + 1.0,
                             np.maximum(np.ceil(np.maximum(ra, rb)) - np.floor(np.minimum(ra, rb)) - 1.0, 0).astype(int))
    ends = chk.points_valid(a) & chk.points_valid(b)
    assert not (exact & ~ends).any()
    fast = np.array([chk.segment_valid(x, y) for x, y in zip(a, b)])
    assert (fast == exact).all()
    assert (chk.segments_valid(a, b) == exact).all()
    assert exact.sum() > 300 and (~exact).sum() > 300
