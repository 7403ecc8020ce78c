"""GlobalPlannerCore: the service logic the Zenoh shell drives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.global_planner.core import GlobalPlannerCore, PlannerSettings, nearest_free
from zenav.services.global_planner.problem import PlanCode, PlanningProblem, ValidityChecker
from zenav.services.global_planner.replan import Reason

RES = 0.1
SETTINGS = PlannerSettings(inflation_radius_m=0.3)


def grid(block: tuple[float, float, float, float] | None = None) -> np.ndarray:
    g = np.zeros((100, 200), np.int8)  # 20 m x 10 m
    if block:
        x0, x1, y0, y1 = block
        g[int(y0 / RES):int(y1 / RES), int(x0 / RES):int(x1 / RES)] = 100
    return g


def ready_core() -> GlobalPlannerCore:
    core = GlobalPlannerCore(SETTINGS)
    core.set_map(grid(), RES, (0.0, 0.0), stamp=0.0)
    core.set_pose((1.0, 5.0), stamp=0.0)
    return core


def test_goal_triggers_a_plan_with_sequence_numbers():
    core = ready_core()
    d = core.set_goal((18.0, 5.0), stamp=1.0)
    assert d.replan and d.reason == Reason.NEW_GOAL
    out = core.plan(stamp=1.0)
    assert out.success and out.seq == 1 and out.trigger == "new_goal"
    assert out.result.path[0] == pytest.approx([1.0, 5.0]) and out.result.path[-1] == pytest.approx([18.0, 5.0])
    assert not core.set_pose((3.0, 5.0), stamp=1.5).replan
    d = core.set_map(grid((9.0, 10.0, 2.0, 8.0)), RES, (0.0, 0.0), stamp=3.0, changed_region=(9.0, 2.0, 10.0, 8.0))
    assert d.replan and d.reason == Reason.PATH_BLOCKED
    out2 = core.plan(stamp=3.0)
    assert out2.success and out2.seq == 2 and out2.trigger == "path_blocked"
    assert core.checker is not None and core.checker.path_valid(out2.result.path)


def test_refusals_are_precise_and_not_retried_in_a_loop():
    core = ready_core()
    core.set_goal((600.0, 5.0), stamp=0.0)
    assert core.plan(stamp=0.0).code is PlanCode.GOAL_BEYOND_RADIUS
    assert not core.set_pose((1.1, 5.0), stamp=0.5).replan
    core.set_map(grid((14.0, 16.0, 4.0, 6.0)), RES, (0.0, 0.0), stamp=2.0)
    core.set_goal((15.0, 5.0), stamp=2.1)
    assert core.plan(stamp=2.1).code is PlanCode.GOAL_BLOCKED
    assert not core.set_pose((1.2, 5.0), stamp=2.5).replan
    sealed = grid()
    sealed[20:80, 140:142] = sealed[20:80, 190:192] = 100     # a closed box around the goal
    sealed[20:22, 140:192] = sealed[78:80, 140:192] = 100
    core.set_map(sealed, RES, (0.0, 0.0), stamp=5.0)
    core.set_goal((17.0, 5.0), stamp=5.1)
    out = core.plan(stamp=5.1)
    assert not out.success and out.code is PlanCode.UNREACHABLE and out.code.state == "failed"
    assert core.wide_windows == 1         # a wider window was tried before giving up


def test_missing_inputs_and_bad_messages():
    core = GlobalPlannerCore(SETTINGS)
    assert core.plan(stamp=0.0).code is PlanCode.NO_MAP
    d = core.set_map(np.zeros((4, 4), float), RES, (0.0, 0.0), stamp=0.0)
    assert not d.replan and core.bad_maps == 1 and core.checker is None
    core.set_map(grid(), RES, (0.0, 0.0), stamp=0.0)
    assert core.plan(stamp=0.1).code is PlanCode.NO_GOAL
    assert core.set_goal((math.nan, 1.0), stamp=0.2).replan       # answered: refused
    out = core.plan(stamp=0.2)
    assert out.code is PlanCode.GOAL_NOT_FINITE and out.code.state == "refused" and core.monitor.goal is None
    core.set_goal((18.0, 5.0), stamp=0.3)
    core.set_pose((math.nan, 2.0), stamp=0.3)
    out = core.plan(stamp=0.3)
    assert out.code is PlanCode.NO_POSE and out.code.state == "planning"
    d = core.set_pose((1.0, 5.0), stamp=0.4)                        # the position arrives: plan
    assert d.replan and core.plan(stamp=0.4).success


def test_link_return_replans_and_start_inside_margin_is_snapped():
    core = ready_core()
    core.set_map(grid((2.0, 3.0, 0.0, 10.0 - 1.0)), RES, (0.0, 0.0), stamp=0.0)
    core.set_pose((1.8, 5.0), stamp=0.0)  # 0.2 m from the wall: inside the 0.3 m margin
    core.set_goal((18.0, 5.0), stamp=0.0)
    out = core.plan(stamp=0.0)
    assert out.success and out.result.path[0] == pytest.approx([1.8, 5.0])
    assert core.checker is not None and core.checker.path_valid(out.result.path[1:])
    assert not core.set_map(grid((2.0, 3.0, 0.0, 9.0)), RES, (0.0, 0.0), stamp=2.0).replan
    d = core.link_returned(stamp=2.5)
    assert d.replan and d.reason == Reason.LINK_RETURNED


def test_nearest_free():
    chk = ValidityChecker(PlanningProblem(grid((5.0, 6.0, 0.0, 10.0)), RES, (0.0, 0.0), (1.0, 1.0), (9.0, 1.0),
                                          inflation_radius_m=0.3))
    assert nearest_free(chk, (1.0, 1.0), 1.0) == (1.0, 1.0)
    snapped = nearest_free(chk, (4.9, 3.0), 1.0)
    assert snapped is not None and chk.point_valid(*snapped) and snapped[0] < 4.9
    assert nearest_free(chk, (5.5, 3.0), 0.3) is None
    assert nearest_free(chk, (-3.0, 3.0), 1.0) is None


def _clearance(path: np.ndarray, g: np.ndarray) -> float:
    """Smallest distance (m) from the path's densely sampled points to an occupied cell centre."""
    rows, cols = np.nonzero(g >= 50)
    cells = np.c_[(cols + 0.5) * RES, (rows + 0.5) * RES]
    pts = np.vstack([np.linspace(a, b, 50) for a, b in zip(path[:-1], path[1:])])
    return float(np.min(np.hypot(*(pts[:, None, :] - cells[None, :, :]).transpose(2, 0, 1))))


def test_plans_keep_the_slack_and_noise_inside_it_does_not_block():
    settings = PlannerSettings(inflation_radius_m=0.3, plan_slack_m=0.3)
    core = GlobalPlannerCore(settings)
    g = grid((9.0, 10.0, 0.0, 7.0))             # a wall from the bottom, a 3 m gap at the top
    core.set_map(g, RES, (0.0, 0.0), stamp=0.0)
    core.set_pose((1.0, 5.0), stamp=0.0)
    core.set_goal((18.0, 5.0), stamp=0.0)
    out = core.plan(stamp=0.0)
    assert out.success and core.slack_fallbacks == 0
    # smoothing pulls the path tight against the *wider* margin, never the base one
    assert _clearance(out.result.path, g) >= 0.6 - RES
    # mapping noise: one more row of wall cells, within the slack but outside the base margin
    noisy = g.copy()
    noisy[70:72, 90:100] = 100
    d = core.set_map(noisy, RES, (0.0, 0.0), stamp=5.0, changed_region=(9.0, 7.0, 10.0, 7.2))
    assert not d.replan and d.reason == Reason.NONE


def test_a_gap_only_the_base_inflation_passes_is_still_planned():
    # unknown space counts as occupied here: no way around the wall's ends beyond the map
    settings = PlannerSettings(inflation_radius_m=0.3, plan_slack_m=0.3, unknown_as="occupied")
    core = GlobalPlannerCore(settings)
    g = grid((9.0, 10.0, 0.0, 4.5))
    g[int(5.5 / RES):, 90:100] = 100            # a 1.0 m gap: passable with 0.3 m, not with 0.6 m
    core.set_map(g, RES, (0.0, 0.0), stamp=0.0)
    core.set_pose((1.0, 5.0), stamp=0.0)
    core.set_goal((18.0, 5.0), stamp=0.0)
    out = core.plan(stamp=0.0)
    assert out.success and core.slack_fallbacks == 1
    assert core.checker is not None and core.checker.path_valid(out.result.path)
