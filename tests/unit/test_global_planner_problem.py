"""ValidityChecker and query vetting of the global planner protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav.services.global_planner.planners import FastChecker
from zenav.services.global_planner.problem import (
    Budget,
    PlanCode,
    PlanningProblem,
    ValidityChecker,
    check_query,
    path_length,
    prepare,
)

RES = 0.1


def make_problem(grid: np.ndarray, start=(0.5, 0.5), goal=(9.5, 9.5), inflate=0.0, **kw) -> PlanningProblem:
    return PlanningProblem(grid.astype(np.int8), RES, (0.0, 0.0), start, goal, inflation_radius_m=inflate, **kw)


def wall_grid() -> np.ndarray:
    g = np.zeros((100, 100), np.int8)
    g[40:60, 48:52] = 100  # a 0.4 m x 2 m block at x 4.8..5.2, y 4..6
    return g


def field_problem() -> PlanningProblem:
    """12 m x 10 m at 5 cm with three blocks (the planner tests' field)."""
    g = np.zeros((200, 240), np.int8)
    g[40:140, 70:90] = 100
    g[80:200, 130:145] = 100
    g[0:90, 180:190] = 100
    return PlanningProblem(g, 0.05, (0.0, 0.0), (1.0, 5.0), (11.0, 6.0), inflation_radius_m=0.4)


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
    assert check_query(make_problem(g, goal=(12.0, 5.0)), chk).code is PlanCode.GOAL_OUTSIDE_GRID
    assert check_query(make_problem(g, goal=(5.0, 5.0)), chk).code is PlanCode.GOAL_BLOCKED
    assert check_query(make_problem(g, start=(5.0, 5.1)), chk).code is PlanCode.START_BLOCKED
    assert check_query(make_problem(g, goal=(math.nan, 1.0)), chk).code is PlanCode.GOAL_NOT_FINITE
    assert check_query(make_problem(g, start=(math.nan, 1.0)), chk).code is PlanCode.BAD_PROBLEM
    assert check_query(make_problem(g), chk) is None
    boxed = g.copy()
    boxed[80:, 80] = 100
    boxed[80, 80:] = 100  # goal corner sealed off
    chk2 = ValidityChecker(make_problem(boxed))
    assert check_query(make_problem(boxed), chk2).code is PlanCode.UNREACHABLE


def test_bad_grids_become_reasons_not_exceptions():
    for grid in (np.zeros((0, 3), np.int8), np.zeros((4,), np.int8), np.zeros((5, 5), float)):
        _, failed = prepare(PlanningProblem(grid, 0.1, (0.0, 0.0), (0.1, 0.1), (0.2, 0.2)))
        assert failed is not None and failed.code is PlanCode.BAD_PROBLEM
    _, failed = prepare(PlanningProblem(np.zeros((5, 5), np.int8), -1.0, (0.0, 0.0), (0.1, 0.1), (0.2, 0.2)))
    assert failed is not None and failed.code is PlanCode.BAD_PROBLEM and "resolution" in failed.reason


def test_budget_validation_and_path_length():
    with pytest.raises(ValueError):
        Budget(max_time_s=None, max_iterations=None)
    with pytest.raises(ValueError):
        Budget(max_time_s=math.nan)
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])) == pytest.approx(6.0)
    with pytest.raises(ValueError):
        path_length(np.zeros((3, 3)))


def supercover_free(chk: ValidityChecker, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Test oracle: the plain supercover traversal of in-grid segments, vectorised, with no
    clearance shortcuts: the parameters t where each segment crosses a vertical or horizontal cell
    border split it into pieces, and the cell under every piece's midpoint must be free."""
    ra, rb = (a - chk.origin) / chk.resolution, (b - chk.origin) / chk.resolution
    d = rb - ra
    lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
    first = np.floor(lo) + 1.0
    n_cross = np.maximum(np.ceil(hi) - first, 0.0).astype(np.int64)
    cols = [np.zeros((len(ra), 1)), np.ones((len(ra), 1))]
    for axis in (0, 1):
        k = int(n_cross[:, axis].max())
        steps = np.arange(k)
        t = (first[:, axis, None] + steps - ra[:, axis, None]) / np.where(d[:, axis, None] == 0, 1.0, d[:, axis, None])
        cols.append(np.where(steps < n_cross[:, axis, None], t, 1.0))
    t = np.sort(np.concatenate(cols, axis=1), axis=1)
    mid = 0.5 * (t[:, :-1] + t[:, 1:])
    col = np.minimum((ra[:, 0, None] + d[:, 0, None] * mid).astype(np.int64), chk.shape[1] - 1)
    row = np.minimum((ra[:, 1, None] + d[:, 1, None] * mid).astype(np.int64), chk.shape[0] - 1)
    return chk.free[row, col].all(axis=1) & chk.points_valid(a) & chk.points_valid(b)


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
    exact = supercover_free(chk, a, b)
    ends = chk.points_valid(a) & chk.points_valid(b)
    assert not (exact & ~ends).any()
    fast = np.array([chk.segment_valid(x, y) for x, y in zip(a, b)])
    assert (fast == exact).all()
    assert (chk.segments_valid(a, b) == exact).all()
    assert exact.sum() > 300 and (~exact).sum() > 300


def test_compiled_segment_checks_are_the_exact_supercover():
    """The checker's compiled segment checks (scalar, batch, first-free) give the plain supercover
    traversal's answers, out-of-map and degenerate segments included; FastChecker shares them."""
    prob = field_problem()  # 12 m x 10 m at 5 cm, three blocks
    chk = ValidityChecker(prob)
    fast = FastChecker(chk)  # the planners' wrapper shares the checker's checks
    rng = np.random.default_rng(0)
    lo, hi = chk.bounds_min - 0.3, chk.bounds_max + 0.3
    a = lo + (hi - lo) * rng.random((3000, 2))
    b = lo + (hi - lo) * rng.random((3000, 2))
    b[1500:] = a[1500:] + rng.normal(0.0, 1.0, (1500, 2))  # short ones too
    b[-5:] = a[-5:]  # and degenerate ones
    inside = chk.in_bounds(a) & chk.in_bounds(b)
    ref = np.zeros(len(a), dtype=bool)
    ref[inside] = supercover_free(chk, a[inside], b[inside])
    assert 0.2 < ref.mean() < 0.9 and (~inside).sum() > 100
    assert np.array_equal(ref, [chk.segment_valid(p, q) for p, q in zip(a, b)])
    assert np.array_equal(ref, chk.segments_valid(a, b))
    a0 = np.asarray(prob.start, dtype=float)  # one start for all ends
    from_a0 = np.zeros(len(b), dtype=bool)
    ends_in = chk.in_bounds(b)
    from_a0[ends_in] = supercover_free(chk, np.repeat(a0[None], ends_in.sum(), axis=0), b[ends_in])
    assert 0.1 < from_a0.mean() < 0.9
    assert np.array_equal(chk.segments_valid(a0, b), from_a0)
    order = rng.permutation(len(b))
    i = chk.first_free(a0, b, order)
    assert i == (int(np.flatnonzero(from_a0[order])[0]) if from_a0.any() else -1)
    assert fast.segments_valid(a, b).tolist() == ref.tolist()  # the wrapper's are the checker's
    assert fast.point_valid(*prob.start) and fast.path_valid(np.array([prob.start, prob.start]))
    assert FastChecker.of(fast) is fast and FastChecker.of(chk).checker is chk
    with pytest.raises(ValueError):
        chk.segments_valid(a[:3], b[:5])


def test_compiled_segment_checks_on_cell_borders_and_corners():
    """Segments along cell borders and through grid vertices, where a traversal is most fragile."""
    prob = field_problem()  # 12 m x 10 m at 5 cm, three blocks
    chk = ValidityChecker(prob)
    rng = np.random.default_rng(1)
    a = np.round(rng.uniform(0.0, 12.0, (2000, 2)) / 0.05) * 0.05  # grid vertices
    b = np.round(rng.uniform(0.0, 10.0, (2000, 2)) / 0.05) * 0.05
    b[:500, 0] = a[:500, 0]  # vertical, on a border
    b[500:1000, 1] = a[500:1000, 1]  # horizontal, on a border
    b[1000:1500] = a[1000:1500] + rng.integers(-40, 40, (500, 1)) * 0.05  # diagonals through vertices
    inside = chk.in_bounds(a) & chk.in_bounds(b)
    ref = np.zeros(len(a), dtype=bool)
    ref[inside] = supercover_free(chk, a[inside], b[inside])
    assert 0.1 < ref.mean() < 0.9
    assert np.array_equal([chk.segment_valid(p, q) for p, q in zip(a, b)], ref)
    assert np.array_equal(chk.segments_valid(a, b), ref)
