"""Missions at real scale, on the core (no Zenoh): goals far beyond the mapped area are planned
through unknown space and re-planned as the map grows; only a goal in a known obstacle, a
non-finite goal or one beyond the mission radius is refused, each with its code; the planning
window and its resolution; the cost of unknown space; the one place of every setting."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from zenav import config as zconfig
from zenav import messages as m
from zenav import settings as zsettings
from zenav.services.global_planner import smoothing
from zenav.services.global_planner.core import GlobalPlannerCore, PlanCode, nearest_free
from zenav.services.global_planner.planners import FastChecker
from zenav.services.global_planner.problem import PlanningProblem, ValidityChecker, obstacle_distance, path_length
from zenav.services.global_planner.replan import Reason
from zenav.services.global_planner.settings import INFLATION_RADIUS_M, PlannerSettings, ReplanConfig
from zenav.services.global_planner.window import (
    DenseMap,
    Window,
    build_window,
    cells_at,
    choose_factor,
    downsample_max,
    inflation_at,
    obstacle_clearance,
)

RES = 0.05
R = INFLATION_RADIUS_M


def take_off_map(half: float = 10.0) -> tuple[np.ndarray, tuple[float, float]]:
    """What the lidar has seen right after take-off: a mapped free square around the origin."""
    n = int(2 * half / RES)
    return np.zeros((n, n), np.int8), (-half, -half)


def core_at(goal: tuple[float, float], cells: np.ndarray, origin: tuple[float, float],
            vehicle: tuple[float, float] = (0.0, 0.0), **settings) -> GlobalPlannerCore:
    core = GlobalPlannerCore(PlannerSettings(**settings))
    core.set_pose(vehicle, 0.0)
    core.set_map(cells, RES, origin, 0.0)
    core.set_goal(goal, 0.0)
    return core


def grown(cells: np.ndarray, origin: tuple[float, float], x1: float, y0: float, y1: float) -> tuple[np.ndarray,
                                                                                                  tuple[float, float]]:
    """The map grown east to ``x1`` and to ``y0..y1`` (the new part unknown), as the mapper would."""
    ox, oy = min(origin[0], -10.0), min(origin[1], y0)
    h, w = int(round((y1 - oy) / RES)), int(round((x1 - ox) / RES))
    out = np.full((h, w), -1, np.int8)
    r0, c0 = int(round((origin[1] - oy) / RES)), int(round((origin[0] - ox) / RES))
    out[r0:r0 + cells.shape[0], c0:c0 + cells.shape[1]] = cells
    return out, (ox, oy)


def put(cells: np.ndarray, origin: tuple[float, float], x0: float, x1: float, y0: float, y1: float,
        value: int) -> None:
    cells[int(round((y0 - origin[1]) / RES)):int(round((y1 - origin[1]) / RES)),
          int(round((x0 - origin[0]) / RES)):int(round((x1 - origin[0]) / RES))] = value


def min_distance(path: np.ndarray, cells: np.ndarray, origin: tuple[float, float]) -> float:
    """Smallest distance (m) from the densely sampled path to an occupied cell centre."""
    from scipy.spatial import cKDTree

    rows, cols = np.nonzero(cells >= 50)
    if len(rows) == 0:
        return math.inf
    occ = np.c_[origin[0] + (cols + 0.5) * RES, origin[1] + (rows + 0.5) * RES]
    pts = np.vstack([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.02))) for a, b in zip(path[:-1], path[1:])])
    return float(cKDTree(occ).query(pts)[0].min())


# -- the goal in unknown space: planned, then re-planned as obstacles appear ------------------
def test_a_goal_in_unknown_space_is_planned_then_replanned_as_obstacles_appear():
    cells, origin = take_off_map()
    core = core_at((120.0, 0.0), cells, origin)
    out = core.plan(0.0)
    assert out.success and out.code is PlanCode.OK and out.trigger == "new_goal"
    path = out.result.path
    assert path[0] == pytest.approx([0.0, 0.0]) and path[-1] == pytest.approx([120.0, 0.0])
    assert path_length(path) == pytest.approx(120.0, rel=1e-3)       # straight through unknown space
    assert core.window is not None and core.window.covers((120.0, 0.0), 10.0)

    # the vehicle flies on; the lidar maps 40 m further: free space, and a wall across the path
    core.set_pose((8.0, 0.0), 1.0)
    big, gorigin = grown(cells, origin, 50.0, -20.0, 20.0)
    put(big, gorigin, 10.0, 50.0, -20.0, 20.0, 0)
    put(big, gorigin, 30.0, 30.5, -12.0, 12.0, 100)
    d = core.set_map(big, RES, gorigin, 2.0, changed_region=(10.0, -20.0, 50.0, 20.0))
    assert d.replan and d.reason is Reason.PATH_BLOCKED
    out2 = core.plan(2.0)
    assert out2.success and out2.seq == out.seq + 1 and out2.trigger == "path_blocked"
    p2 = out2.result.path
    assert p2[0] == pytest.approx([8.0, 0.0]) and p2[-1] == pytest.approx([120.0, 0.0])
    assert core.checker is not None and core.checker.path_valid(p2)
    assert min_distance(p2, big, gorigin) >= R - 0.08                # around the wall, with its clearance
    assert np.abs(p2[:, 1]).max() > 12.0

    # more map: the way around the wall's north end closes too; the path is blocked again
    more = big.copy()
    put(more, gorigin, 30.0, 30.5, -20.0, 20.0, 100)
    put(more, gorigin, 20.0, 50.0, 19.5, 20.0, 100)
    put(more, gorigin, 20.0, 50.0, -20.0, -19.5, 100)     # a wall with a gap only beyond the map edge
    d = core.set_map(more, RES, gorigin, 4.0, changed_region=(20.0, -20.0, 50.0, 20.0))
    assert d.replan and d.reason is Reason.PATH_BLOCKED
    out3 = core.plan(4.0)
    assert out3.success and core.checker.path_valid(out3.result.path)
    assert min_distance(out3.result.path, more, gorigin) >= R - 0.08
    assert np.abs(out3.result.path[:, 1]).max() > 20.0                # out through unknown space


def test_an_unchanged_part_of_the_map_does_not_replan_and_the_vehicle_off_the_map_is_no_error():
    cells, origin = take_off_map()
    core = core_at((-200.0, 150.0), cells, origin, vehicle=(-40.0, 30.0))   # the vehicle beyond the map
    out = core.plan(0.0)
    assert out.success and out.result.path[0] == pytest.approx([-40.0, 30.0])
    d = core.set_map(cells, RES, origin, 3.0, changed_region=(-10.0, -10.0, -9.0, -9.0))
    assert not d.replan


# -- refusals: each with its code ----------------------------------------------------------
def refusal_map() -> tuple[np.ndarray, tuple[float, float]]:
    cells, origin = take_off_map()
    put(cells, origin, 5.0, 6.0, -2.0, 2.0, 100)          # a known obstacle 1 m thick
    return cells, origin


@pytest.mark.parametrize(("goal", "code", "words"), [
    ((5.5, 0.0), PlanCode.GOAL_BLOCKED, "inside a known obstacle"),
    ((6.5, 0.0), PlanCode.GOAL_BLOCKED, "from a known obstacle"),     # within its 1.05 m inflation
    ((math.nan, 0.0), PlanCode.GOAL_NOT_FINITE, "not two finite numbers"),
    ((0.0, math.inf), PlanCode.GOAL_NOT_FINITE, "not two finite numbers"),
    ((400.0, 400.0), PlanCode.GOAL_BEYOND_RADIUS, "mission radius of 500 m"),
])
def test_only_unservable_goals_are_refused_each_with_its_code(goal, code, words):
    cells, origin = refusal_map()
    core = core_at(goal, cells, origin)
    out = core.plan(0.0)
    assert not out.success and out.code is code and out.code.state == "refused" and words in out.result.reason
    assert not core.set_pose((0.1, 0.0), 0.5).replan                   # not retried in a loop


@pytest.mark.parametrize("goal", [(7.2, 0.0), (60.0, 0.0), (0.0, -499.0), (300.0, 300.0)])
def test_every_other_goal_is_planned(goal):
    cells, origin = refusal_map()
    out = core_at(goal, cells, origin).plan(0.0)
    assert out.success, out.result.reason
    assert out.result.path[-1] == pytest.approx(goal)


def test_a_goal_refused_on_receipt_leaves_the_goal_in_flight_and_its_replans():
    cells, origin = take_off_map()
    core = GlobalPlannerCore(PlannerSettings())
    core.set_pose((0.0, 0.0), 0.0)
    core.set_map(cells, RES, origin, 0.0)
    core.set_goal((60.0, 0.0), 0.0, tag="goal A")
    a = core.plan(0.0)
    assert a.success and a.tag == "goal A"
    d = core.set_goal((900.0, 0.0), 1.0, tag="goal B")
    assert d.replan
    b = core.plan(1.0)
    assert b.code is PlanCode.GOAL_BEYOND_RADIUS and b.tag == "goal B" and b.goal == (900.0, 0.0)
    big, gorigin = grown(cells, origin, 40.0, -20.0, 20.0)
    put(big, gorigin, 30.0, 30.5, -10.0, 10.0, 100)
    d = core.set_map(big, RES, gorigin, 3.0, changed_region=(30.0, -10.0, 30.5, 10.0))
    assert d.replan and d.reason is Reason.PATH_BLOCKED                # goal A is still watched
    c = core.plan(3.0)
    assert c.success and c.tag == "goal A" and c.result.path[-1] == pytest.approx([60.0, 0.0])


def test_unknown_as_occupied_still_refuses_a_goal_in_unknown_space():
    cells, origin = take_off_map()
    out = core_at((60.0, 0.0), cells, origin, unknown_as="occupied").plan(0.0)
    assert out.code is PlanCode.GOAL_BLOCKED and "in unknown space" in out.result.reason
    assert "unknown_as = occupied" in out.result.reason
    out = core_at((6.0, 3.0), cells, origin, unknown_as="occupied").plan(0.0)
    assert out.success


def test_start_blocked_and_too_far_are_failures_not_refusals():
    cells, origin = refusal_map()
    out = core_at((-8.0, 0.0), cells, origin, vehicle=(5.5, 0.0)).plan(0.0)   # inside the obstacle
    assert out.code is PlanCode.START_BLOCKED and out.code.state == "failed"
    out = core_at((100.0, 0.0), cells, origin, vehicle=(-9000.0, 9000.0)).plan(0.0)
    assert out.code is PlanCode.TOO_FAR and out.code.state == "failed"


def test_the_codes_are_the_messages_codes_and_travel_validated():
    assert {c.value for c in PlanCode} == set(m.PLAN_CODES) - {""}
    assert {c.state for c in PlanCode} <= set(m.PLAN_STATES)
    st = m.PlanStatus(goal_id=3, state="refused", code="goal_beyond_radius", reason="beyond 500 m")
    back = m.decode(st.encode(), m.PlanStatus)
    assert back.code == "goal_beyond_radius" and back.reason == "beyond 500 m"
    with pytest.raises(m.MessageError, match="code"):
        m.PlanStatus(goal_id=3, state="refused", code="goal_outside_map").encode()
    with pytest.raises(m.MessageError, match="does not go with"):
        m.PlanStatus(goal_id=3, state="refused", code="ok").encode()
    from zenav.services.ground_station.view import VehicleView
    (ev,) = VehicleView("uav1").on_message(back)
    assert ev["code"] == "goal_beyond_radius" and ev["state"] == "refused"


# -- the planning window and its resolution ------------------------------------------------
def test_window_and_resolution_for_a_far_goal():
    cells, origin = take_off_map()
    near = core_at((15.0, 0.0), cells, origin)
    assert near.plan(0.0).success and near.window.resolution == pytest.approx(RES)   # the map's own
    far = core_at((300.0, 0.0), cells, origin)
    assert far.plan(0.0).success
    w = far.window
    s = far.settings
    assert w.resolution > RES and w.factor == round(w.resolution / RES)
    assert w.cells.size <= s.window_max_cells
    x0, y0, x1, y1 = w.bounds
    assert x0 <= -s.window_margin_m + 1 and x1 >= 300.0 + s.window_margin_m - 1
    assert y1 - y0 <= 2 * s.window_margin_m + 2 * w.resolution        # the corridor, not a square
    assert x0 / w.resolution == pytest.approx(round(x0 / w.resolution))   # on the world lattice
    diag = core_at((350.0, 350.0), cells, origin)
    assert diag.plan(0.0).success
    assert w.resolution < diag.window.resolution <= s.window_max_resolution_m + 1e-9
    assert diag.window.cells.size <= s.window_max_cells
    # the mapped part is in the window, the rest unknown
    wc = far.window.cells
    assert (wc[:, int((0 - x0) / w.resolution)] >= 0).any() and (wc[:, -1] == -1).all()


def test_coarse_windows_keep_the_map_resolution_clearance():
    """A known obstacle next to the route of a far goal: the coarse plan keeps the clearance a
    plan at the map's 0.05 m would (the inflation grows with the coarsening)."""
    cells, origin = take_off_map(20.0)
    put(cells, origin, 8.0, 8.4, -20.0, 3.0, 100)         # a fence with a gap at its north end
    put(cells, origin, 8.0, 8.4, 6.0, 20.0, 100)
    core = core_at((400.0, 300.0), cells, origin)
    out = core.plan(0.0)
    assert out.success and core.window.resolution >= 0.2
    assert min_distance(out.result.path, cells, origin) >= R - math.sqrt(2) * RES - 1e-6


def test_choose_factor_budget_cap_and_hysteresis():
    b = (-15.0, -15.0, 315.0, 15.0)                      # 330 m x 30 m
    assert choose_factor(b, 0.05, 1_000_000, 0.5) == 2
    assert choose_factor((-15.0, -15.0, 35.0, 15.0), 0.05, 1_000_000, 0.5) == 1
    assert choose_factor((0.0, 0.0, 2000.0, 2000.0), 0.05, 1_000_000, 0.5) is None   # > 8 x the budget
    assert choose_factor((0.0, 0.0, 1000.0, 1000.0), 0.05, 1_000_000, 0.5) == 10     # over budget, capped
    assert cells_at((0.0, 0.0, 49.0, 49.0), 0.05) == 980 * 980 and cells_at((0.1, 0.0, 49.0, 49.0), 0.05) == 978 * 980
    # refine only when the finer window fits 80 % of the budget
    edge = (0.0, 0.0, 49.0, 49.0)                        # 980 x 980 cells at 0.05 m: just fits
    assert choose_factor(edge, 0.05, 1_000_000, 0.5) == 1
    assert choose_factor(edge, 0.05, 1_000_000, 0.5, previous=2) == 2
    assert choose_factor((0.0, 0.0, 40.0, 40.0), 0.05, 1_000_000, 0.5, previous=2) == 1


def test_downsampling_occupied_wins_then_known_then_unknown():
    g = np.full((4, 6), -1, np.int8)
    g[0, 0] = 100                     # block (0, 0): one occupied cell among unknown -> occupied
    g[1, 2] = 0                       # block (0, 1): one known free cell -> known free
    g[2:, 4:] = 30                    # block (1, 2): all known, below threshold -> 30
    out = downsample_max(g, 2)
    assert out.tolist() == [[100, 0, -1], [-1, -1, 30]]
    w, padded = build_window(DenseMap(g, (0.0, 0.0), 1.0), (0.0, 0.0, 6.0, 4.0), 2, pad_cells=1)
    assert w.cells.tolist() == out.tolist() and padded.shape == (4, 5) and (padded[0] == -1).all()
    assert w.origin == (0.0, 0.0) and w.resolution == 2.0
    # a window off the map's lattice corner: the same cells where they overlap
    w2, _ = build_window(DenseMap(g, (0.0, 0.0), 1.0), (1.5, 0.5, 6.0, 4.0), 2)
    assert w2.origin == (0.0, 0.0) and w2.cells.tolist() == out.tolist()
    assert Window(out, (0.0, 0.0), 2.0, 2, 1.0).same_lattice(w2)


def test_inflation_grows_with_the_planning_resolution():
    assert inflation_at(1.05, 0.05, 0.05) == pytest.approx(1.05)
    assert inflation_at(1.05, 0.25, 0.05) == pytest.approx(1.05 + math.sqrt(2) * 0.2)
    cells = np.zeros((40, 40), np.int8)
    cells[20, 20] = 100
    dense = DenseMap(cells, (0.0, 0.0), 0.05)
    assert obstacle_clearance(dense, (1.025, 1.025), 1.05, 50, False) == 0.0
    assert obstacle_clearance(dense, (1.525, 1.025), 1.05, 50, False) == pytest.approx(0.5)
    assert obstacle_clearance(dense, (5.0, 5.0), 1.05, 50, False) == math.inf
    assert obstacle_clearance(dense, (-5.0, 5.0), 1.05, 50, True) == 0.0   # unknown


def test_a_shared_distance_field_gives_the_same_free_space():
    rng = np.random.default_rng(3)
    g = np.zeros((120, 160), np.int8)
    g[40:80, 60:100] = np.where(rng.random((40, 40)) < 0.05, 100, 0)   # obstacles in one part only
    g[:, :30] = -1
    for inflation in (0.0, 0.3, 0.75):
        prob = PlanningProblem(g, 0.1, (0.0, 0.0), (1.0, 1.0), (2.0, 2.0), inflation_radius_m=inflation)
        plain = ValidityChecker(prob)
        for within in (None, int(inflation / 0.1) + 2):
            shared = ValidityChecker(prob, distance=obstacle_distance(plain.obstacle, within))
            assert np.array_equal(plain.free, shared.free)
            assert (shared.clearance_cells <= plain.clearance_cells + 1e-9).all()   # a lower bound
            a, b = rng.uniform((0.0, 0.0), (16.0, 12.0), (300, 2)), rng.uniform((0.0, 0.0), (16.0, 12.0), (300, 2))
            assert np.array_equal(plain.segments_valid(a, b), shared.segments_valid(a, b))


# -- the cost of unknown space -----------------------------------------------------------------
def street() -> tuple[np.ndarray, tuple[float, float]]:
    """All unknown but a mapped free U: take-off and goal areas joined by a street 6-10 m north."""
    origin = (-2.0, -4.0)
    g = np.full((int(16 / RES), int(44 / RES)), -1, np.int8)
    put(g, origin, -2.0, 4.0, -4.0, 10.0, 0)
    put(g, origin, 36.0, 42.0, -4.0, 10.0, 0)
    put(g, origin, -2.0, 42.0, 6.0, 10.0, 0)
    return g, origin


def unknown_metres(path: np.ndarray, checker: ValidityChecker) -> float:
    pts = np.vstack([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.02))) for a, b in zip(path[:-1], path[1:])])
    row, col = checker.to_cells(pts)
    inside = (row >= 0) & (row < checker.shape[0]) & (col >= 0) & (col < checker.shape[1])
    unk = np.zeros(len(pts), bool)
    unk[inside] = checker._unknown[row[inside], col[inside]] if checker.weighted else False
    return path_length(path) * unk.mean()


def test_unknown_cost_changes_the_path_as_designed():
    g, origin = street()
    found = {}
    for k in (1.0, 1.25, 2.0):
        core = core_at((40.0, 0.0), g, origin, unknown_cost=k)
        out = core.plan(0.0)
        assert out.success
        path = out.result.path
        found[k] = (path_length(path), float(path[:, 1].max()), out.result.cost)
        probe = ValidityChecker(PlanningProblem(core.window.cells, core.window.resolution, core.window.origin,
                                                (0.0, 0.0), (40.0, 0.0), unknown_cost=2.0))
        found[k] += (unknown_metres(path, probe),)
    # unknown is free: the straight line, 32 m of it through unknown space
    assert found[1.0][0] == pytest.approx(40.0) and found[1.0][1] == pytest.approx(0.0, abs=1e-6)
    assert found[1.0][3] == pytest.approx(32.0, abs=0.5)
    # the mapped street is < 25 % longer than the straight line: preferred at the default 1.25 ...
    assert found[1.25][1] > 5.0 and found[1.25][3] < 10.0 and found[1.25][0] < 1.2 * 40.0
    # ... and, at 2.0, followed almost all the way
    assert found[2.0][1] > 5.0 and found[2.0][3] < 2.0
    assert found[1.25][3] > found[2.0][3]
    # the objective: length plus (k - 1) x the unknown part
    length, _, cost, unknown = found[1.25]
    assert cost == pytest.approx(length + 0.25 * unknown, rel=0.02)


def test_weighted_smoothing_compiled_equals_numpy_and_never_raises_the_cost():
    g, origin = street()
    prob = PlanningProblem(g, RES, origin, (0.0, 0.0), (40.0, 0.0), inflation_radius_m=0.5, unknown_cost=2.0)
    chk = ValidityChecker(prob)
    fast = FastChecker(chk)
    assert chk.weighted
    assert chk.segment_cost(np.array([0.0, 0.0]), np.array([40.0, 0.0])) == pytest.approx(8 + 2 * 32, rel=1e-3)
    rng = np.random.default_rng(1)
    for _ in range(10):
        pts = np.vstack([[0.0, 0.0], np.c_[np.sort(rng.uniform(1, 39, 6)), rng.uniform(-1, 9, 6)], [40.0, 0.0]])
        if not chk.path_valid(pts):
            continue
        for name in ("shortcut_weighted", "pull_taut_weighted"):
            ref = getattr(smoothing, name)(pts, chk)
            assert np.allclose(ref, getattr(smoothing, name)(pts, fast)), name
            assert chk.path_valid(ref) and chk.path_cost(ref) <= chk.path_cost(pts) + 1e-9
        out = smoothing.smooth(pts, fast)
        assert chk.path_valid(out) and chk.path_cost(out) <= chk.path_cost(pts) + 1e-9


# -- settings: one place, unknown keys refused ------------------------------------------------
def test_every_default_lives_in_the_settings_dataclass():
    s = PlannerSettings()
    assert s.inflation_radius_m == INFLATION_RADIUS_M == 0.55 + 0.5
    prob = PlanningProblem(np.zeros((2, 2), np.int8), 1.0, (0.0, 0.0), (0.5, 0.5), (1.5, 1.5))
    assert (prob.inflation_radius_m, prob.unknown_as, prob.occupied_threshold, prob.unknown_cost) == (
        s.inflation_radius_m, s.unknown_as, s.occupied_threshold, s.unknown_cost)
    core = GlobalPlannerCore()
    assert core.settings == s and core.budget.max_time_s == s.budget_s
    from zenav.services.global_planner.service import GlobalPlannerService
    assert GlobalPlannerService.settings_class is PlannerSettings
    assert zsettings.keys(PlannerSettings) == {f.name for f in fields(PlannerSettings)}
    assert {"mission_radius_m", "unknown_cost", "window_max_cells", "stalled_replan_s"} <= zsettings.keys(PlannerSettings)


def load(table: dict) -> PlannerSettings:
    return zsettings.load(PlannerSettings, table, "services.global_planner")


def test_settings_load_refuses_unknown_keys_and_bad_values():
    s = load({"unknown_cost": 2, "mission_radius_m": 300, "replan": {"deviation_m": 3}})
    assert s.unknown_cost == 2.0 and s.mission_radius_m == 300.0 and s.replan == ReplanConfig(deviation_m=3.0)
    assert load({}) == PlannerSettings()
    with pytest.raises(zconfig.ConfigError, match="explore_margin_m"):
        load({"explore_margin_m": 15.0})
    with pytest.raises(zconfig.ConfigError, match=r"services\.global_planner\.replan setting\(s\) deviaton_m"):
        load({"replan": {"deviaton_m": 3}})
    for bad, says in [({"unknown_cost": 0.5}, "unknown_cost = 0.5: must be >= 1"),
                      ({"mission_radius_m": -1}, "mission_radius_m = -1.0: must be > 0 m"),
                      ({"unknown_as": "maybe"}, "unknown_as = 'maybe'"),
                      ({"pose_source": "gps"}, "pose_source = 'gps': must be one of"),
                      ({"seed": 1.5}, "seed = 1.5: expected an integer"),
                      ({"budget_s": "fast"}, "budget_s = 'fast': expected a number"),
                      ({"occupied_threshold": True}, "occupied_threshold = True: expected an integer"),
                      ({"budget_s": math.inf}, "budget_s = inf: must be finite"),
                      ({"replan": {"min_interval_s": math.inf}}, "replan.min_interval_s = inf: must be finite"),
                      ({"replan": {"deviation_m": -1}}, "replan.deviation_m = -1.0: must be >= 0 m")]:
        with pytest.raises(zconfig.ConfigError) as e:
            load(bad)
        assert f"services.global_planner.{says}" in str(e.value), str(e.value)


# -- the rest of the core's decisions ----------------------------------------------------------
def test_a_stalled_local_planner_replans_once_per_stall():
    cells, origin = take_off_map()
    core = core_at((60.0, 0.0), cells, origin, stalled_replan_s=8.0)
    assert core.plan(0.0).success
    assert not core.set_stalled(3.0, 1.0).replan
    d = core.set_stalled(8.5, 2.0)
    assert d.replan and d.reason is Reason.STALLED and core.plan(2.0).trigger == "stalled"
    assert not core.set_stalled(9.5, 3.0).replan              # the same stall
    assert not core.set_stalled(0.0, 4.0).replan
    assert core.set_stalled(8.0, 5.0).replan                  # a new one


def test_nearest_free_is_the_nearest_free_cell_to_the_point():
    g = np.zeros((50, 50), np.int8)
    g[:, 25:27] = 100
    chk = ValidityChecker(PlanningProblem(g, 0.1, (0.0, 0.0), (0.5, 0.5), (4.5, 4.5), inflation_radius_m=0.3))
    snapped = nearest_free(chk, (2.4, 2.0), 1.0)
    rows, cols = np.nonzero(chk.free)
    centres = chk.cell_center(rows, cols)
    best = centres[np.argmin(np.hypot(centres[:, 0] - 2.4, centres[:, 1] - 2.0))]
    assert snapped is not None and chk.point_valid(*snapped) and snapped == pytest.approx(tuple(best))
    assert nearest_free(chk, (2.6, 2.0), 0.2) is None and nearest_free(chk, (-1.0, 2.0), 5.0) is None


def test_a_refusal_on_receipt_is_answered_before_the_other_pending_plans():
    cells, origin = take_off_map()
    core = core_at((60.0, 0.0), cells, origin)
    assert core.plan(0.0).success and not core.wants_plan
    core.set_goal((700.0, 0.0), 1.0, tag="B")                   # refused on receipt ...
    big, gorigin = grown(cells, origin, 40.0, -20.0, 20.0)
    put(big, gorigin, 30.0, 30.5, -10.0, 10.0, 100)              # ... while the path is blocked
    assert core.set_map(big, RES, gorigin, 3.0, changed_region=(30.0, -10.0, 30.5, 10.0)).replan
    first = core.plan(3.0)
    assert first.code is PlanCode.GOAL_BEYOND_RADIUS and first.tag == "B" and core.wants_plan
    second = core.plan(3.0)
    assert second.success and second.trigger == "path_blocked" and not core.wants_plan
    core.set_goal((0.0, 900.0), 4.0, tag="C")                   # refused, then a valid goal D
    core.set_goal((-30.0, 20.0), 4.0, tag="D")
    assert core.plan(4.0).tag == "C" and core.wants_plan
    d = core.plan(4.0)
    assert d.success and d.tag == "D" and d.result.path[-1] == pytest.approx([-30.0, 20.0])


def test_the_core_plans_from_a_sparse_copy_and_reads_only_its_window() -> None:
    """At campus scale the planner never builds a dense copy of the map: the core cuts its window
    from the shell's sparse MapCopy, and the result is the same as from the dense grid."""
    from zenav.occupancy import MapCopy

    tile = 64
    dense = np.full((4 * tile, 6 * tile), -1, np.int8)           # 19.2 x 12.8 m at 0.05 m
    dense[:, :4 * tile] = 0                                       # known free west of x = 12.8 m
    dense[0:3 * tile, 2 * tile:2 * tile + 4] = 100                # a wall at x = 6.4 m with a gap north
    tiles = {(ix, iy): np.ascontiguousarray(dense[iy * tile:(iy + 1) * tile, ix * tile:(ix + 1) * tile])
             for iy in range(4) for ix in range(6) if (dense[iy * tile:(iy + 1) * tile, ix * tile:(ix + 1) * tile] >= 0).any()}
    copy = MapCopy()
    copy.set_full(m.MapTiles(epoch=1, seq=1, resolution=RES, tile=tile, part=0, parts=1,
                             tiles=[(ix, iy, c) for (ix, iy), c in tiles.items()]))
    assert copy.ready
    reads = []
    window = copy.window

    def counted(*a, **k):
        out = window(*a, **k)
        reads.append(out[0].size)
        return out

    copy.window = counted                                        # type: ignore[method-assign]
    results = []
    for source in ("sparse", "dense"):
        core = GlobalPlannerCore(PlannerSettings(seed=1))
        if source == "sparse":
            core.set_map_source(copy, 0.0)
        else:
            core.set_map(dense, RES, (0.0, 0.0), 0.0)
        core.set_pose((2.0, 2.0), 0.0)
        core.set_goal((11.0, 2.0), 0.0)
        out = core.plan(0.0)
        assert out.success, out.result.reason
        results.append((core.window.bounds, core.window.cells.copy(), out.result.length_m))
    (b1, c1, l1), (b2, c2, l2) = results
    assert b1 == b2 and np.array_equal(c1, c2) and l1 == pytest.approx(l2, rel=0.02)
    assert l1 > 10.0                                             # round the wall (by its gap or unknown ground)
    assert reads and max(reads) <= c1.size * 1.5                 # the window (and pad), never the map
    far = GlobalPlannerCore(PlannerSettings(seed=1))
    far.set_map_source(copy, 0.0)
    far.set_pose((2.0, 2.0), 0.0)
    far.set_goal((300.0, 2.0), 0.0)                              # far into unknown: planned through it
    assert far.plan(0.0).success
    bad = GlobalPlannerCore(PlannerSettings(seed=1))
    assert not bad.set_map_source(MapCopy(), 0.0).replan and bad.bad_maps == 1   # no resolution yet


def _along_a_wall(horizon_m: float) -> tuple[int, int, float]:
    """Fly east along a wall (y = 2) seen only 14 m ahead of the vehicle, to a goal behind it:
    published paths, kept paths, and the nearest a block ever came on the path being flown."""
    ox, oy, w, h = -10.0, -10.0, 70.0, 30.0
    core = None
    published = kept = 0
    nearest = math.inf
    for step in range(25):
        x = 1.5 * step
        cells = np.full((int(h / RES), int(w / RES)), -1, np.int8)
        put(cells, (ox, oy), -10.0, x + 10.0, -6.0, 2.0, 0)              # cleared around the vehicle
        put(cells, (ox, oy), -5.0, min(x + 14.0, 45.0), 2.0, 2.1, 100)   # the wall, as far as seen
        if core is None:
            core = core_at((50.0, 8.0), cells, (ox, oy), vehicle=(x, 0.0), replan=ReplanConfig(blocked_horizon_m=horizon_m))
            out = core.plan(0.0)
            assert out.success
            published += 1
            continue
        replan = core.set_pose((x, 0.0), float(step)).replan
        replan = core.set_map(cells, RES, (ox, oy), float(step)).replan or replan
        if replan:
            out = core.plan(float(step))
            assert out.success, out.result.reason
            kept += out.kept
            published += not out.kept
        chk = ValidityChecker(PlanningProblem(cells, RES, (ox, oy), (x, 0.0), (50.0, 8.0), inflation_radius_m=R))
        from zenav.services.global_planner.replan import blocked_distance
        nearest = min(nearest, blocked_distance(core.monitor.flown_path(), chk))
    return published, kept, nearest


def test_a_wall_revealed_as_the_vehicle_flies_along_it_keeps_the_path_until_the_block_is_near():
    """The wall's known end moves ahead with the vehicle and blocks the path that rounds it, every
    step.  Publishing each re-plan sends a new path every second; with the horizon the flown path
    is kept while the new plans agree with it, and the block never comes nearer than the horizon
    less one step."""
    every, _, _ = _along_a_wall(horizon_m=0.0)
    published, kept, nearest = _along_a_wall(horizon_m=6.0)
    assert every >= 15
    assert published <= every / 2 and kept >= every / 2, (published, kept, every)
    assert nearest > 6.0 - 1.5 - 0.5, nearest


def test_no_way_found_past_a_block_far_ahead_keeps_the_flown_path_until_the_block_is_near():
    """A wall across the whole window 20 m ahead: no way round it on this map.  The vehicle
    keeps the path it flies (the map there changes again before it arrives) and hears of the
    failure once the block is within the horizon."""
    cells, origin = take_off_map(half=30.0)
    core = core_at((25.0, 0.0), cells, origin, vehicle=(0.0, 0.0), window_margin_m=5.0)
    assert core.plan(0.0).success
    put(cells, origin, 20.0, 20.2, -30.0, 30.0, 100)
    assert core.set_map(cells, RES, origin, 2.0).reason is Reason.PATH_BLOCKED
    out = core.plan(2.0)
    assert out.kept and out.code is PlanCode.UNREACHABLE
    assert not core.set_pose((8.0, 0.0), 3.0).replan              # 11 m from the block
    d = core.set_pose((14.0, 0.0), 4.0)                            # 5 m
    assert d.replan and d.reason is Reason.PATH_BLOCKED
    out = core.plan(4.0)
    assert not out.kept and out.code is PlanCode.UNREACHABLE
