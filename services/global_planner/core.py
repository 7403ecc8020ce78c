"""The global planner service's logic without Zenoh: map, goal, pose and link in; plans out.

:class:`GlobalPlannerCore` is what the Zenoh shell drives.  The shell decodes messages and
calls ``set_map`` / ``set_goal`` / ``set_pose`` / ``link_returned``; each returns a
:class:`~.replan.Decision`, and when ``decision.replan`` is true the shell calls :meth:`plan`
and publishes the :class:`PlanOutcome` (a path with its sequence number, or a refusal with a
precise reason for the ground station).  Nothing here raises on bad input from the bus: a bad
map is refused and counted, a non-finite pose ignored, an unsolvable goal refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .planners import make_planner
from .problem import Budget, PlanningProblem, PlanResult, UnknownPolicy, ValidityChecker
from .replan import Bounds, Decision, Reason, ReplanConfig, ReplanMonitor

REASON_NO_MAP = "no_map"
REASON_NO_POSE = "no_pose"
REASON_NO_GOAL = "no_goal"


@dataclass(frozen=True)
class PlannerSettings:
    """Configuration of the global planner service (documented defaults).

    Attributes:
        planner: registry name of the planner (:func:`~.planners.planner_names`).
        inflation_radius_m: vehicle radius + safety margin.
        unknown_as: unknown cells are ``"free"`` (explore) or ``"occupied"`` (conservative).
        occupied_threshold: occupancy percent at or above which a cell is an obstacle.
        budget: time / iteration budget of one plan.
        replan: replanning thresholds.
        start_snap_m: a vehicle inside the inflated margin (close to a wall) plans from the
            nearest free cell within this distance; its real position stays the path's first point.
        plan_slack_m: hysteresis between planning and the "blocked" test.  Plans keep
            ``inflation_radius_m + plan_slack_m`` from obstacles where the map allows it (the
            base inflation where it does not: narrow gaps), while a path counts as blocked only
            when it enters the base inflation.  Without it a smoothed path hugs the inflated
            edge, a cell of mapping noise on that edge "blocks" it, and each replan may pick the
            other side of the obstacle (the vehicle zig-zags between homotopy classes).
        seed: base random seed; plan number k uses ``seed + k`` (reproducible logs).
    """

    planner: str = "modified_rrt_star_smart"
    inflation_radius_m: float = 0.6
    unknown_as: UnknownPolicy = "free"
    occupied_threshold: int = 50
    budget: Budget = field(default_factory=lambda: Budget(max_time_s=0.5))
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    start_snap_m: float = 1.0
    plan_slack_m: float = 0.3
    seed: int = 0


@dataclass(frozen=True)
class PlanOutcome:
    """One published planning answer: a path (success) or a refusal (reason)."""

    seq: int
    stamp: float
    goal: tuple[float, float]
    trigger: str
    result: PlanResult

    @property
    def success(self) -> bool:
        return self.result.success


class GlobalPlannerCore:
    """State of the global planner service: latest map, goal, pose; replanning; sequence numbers."""

    def __init__(self, settings: PlannerSettings = PlannerSettings()) -> None:
        self.settings = settings
        self.planner = make_planner(settings.planner)  # raises early on a bad configuration
        self.monitor = ReplanMonitor(settings.replan)
        self.checker: ValidityChecker | None = None
        self.seq = 0
        self.bad_maps = 0
        self._map: tuple[np.ndarray, float, tuple[float, float]] | None = None
        self._slack_checker: ValidityChecker | None = None   # built lazily, per map
        self.slack_fallbacks = 0
        self._pending = Reason.NONE

    # -- inputs ------------------------------------------------------------------------
    def set_map(self, grid: np.ndarray, resolution: float, origin: tuple[float, float], stamp: float,
                changed_region: Bounds | None = None) -> Decision:
        """New full grid (or the grid after applying a delta whose bounding box is given)."""
        try:
            problem = self._problem(np.asarray(grid), resolution, origin, (0.0, 0.0), (0.0, 0.0), 0)
            checker = ValidityChecker(problem)
        except (ValueError, TypeError) as exc:
            self.bad_maps += 1
            return Decision(False, Reason.NONE, f"map refused ({exc}); keeping the previous map")
        self._map = (problem.grid, float(resolution), (float(origin[0]), float(origin[1])))
        self.checker = checker
        self._slack_checker = None
        return self._remember(self.monitor.on_map(checker, stamp, changed_region))

    def set_goal(self, goal: tuple[float, float], stamp: float) -> Decision:
        """The operator's goal; a non-finite goal is refused without replacing the current one."""
        g = np.asarray(goal, dtype=float).reshape(-1)
        if g.shape != (2,) or not np.isfinite(g).all():
            return Decision(False, Reason.NONE, f"goal {goal!r} refused: need two finite numbers")
        return self._remember(self.monitor.set_goal((float(g[0]), float(g[1])), stamp))

    def set_pose(self, xy: tuple[float, float], stamp: float) -> Decision:
        """Vehicle position from ``slam/pose`` or ``fc/state``."""
        return self._remember(self.monitor.on_pose(xy, stamp))

    def link_returned(self, stamp: float) -> Decision:
        """The onboard-ground link came back."""
        return self._remember(self.monitor.on_link_returned(stamp))

    # -- planning ------------------------------------------------------------------------
    def plan(self, stamp: float) -> PlanOutcome:
        """Plan from the vehicle to the goal now; always returns an outcome to publish."""
        self.seq += 1
        trigger = self._pending.value
        self._pending = Reason.NONE
        goal = self.monitor.goal
        goal_xy = (math.nan, math.nan) if goal is None else (float(goal[0]), float(goal[1]))
        reason = self._precondition()
        if reason:
            result = PlanResult.failure(reason)
        else:
            result, start = self._plan_in_margins(goal_xy)
            if result.success:
                # watch the planned part; a snapped start's lead-in from the vehicle's real
                # position (inside the margin by definition) must not count as "blocked"
                self.monitor.path_published(result.path, goal_xy)
                actual = self.monitor.vehicle_xy
                if actual is not None and not np.allclose(actual, start):
                    result.path = np.vstack([actual, result.path])
        if not result.success and goal is not None:
            self.monitor.plan_failed(goal_xy)
        return PlanOutcome(self.seq, stamp, goal_xy, trigger, result)

    # -- helpers -------------------------------------------------------------------------
    def _remember(self, decision: Decision) -> Decision:
        if decision.replan:
            self._pending = decision.reason
        return decision

    def _precondition(self) -> str:
        if self.checker is None:
            return f"{REASON_NO_MAP}: no map received yet"
        if self.monitor.goal is None:
            return f"{REASON_NO_GOAL}: no goal set"
        if self.monitor.vehicle_xy is None:
            return f"{REASON_NO_POSE}: vehicle position unknown"
        return ""

    def _plan_in_margins(self, goal_xy: tuple[float, float]) -> tuple[PlanResult, tuple[float, float]]:
        """Plan with the wider ``plan_slack_m`` inflation where it can work, else the base one.

        Under the wider margin the start snaps out as far as ``start_snap_m + plan_slack_m``
        and the goal must be free; any failure there (goal within the slack of an obstacle, a
        gap only the base inflation passes) is counted and planned again with the base margin.
        """
        s = self.settings
        assert self._map is not None and self.checker is not None
        if s.plan_slack_m > 0:
            wide = s.inflation_radius_m + s.plan_slack_m
            if self._slack_checker is None:
                self._slack_checker = ValidityChecker(self._problem(*self._map, (0.0, 0.0), (0.0, 0.0), 0,
                                                                    inflation_m=wide))
            if self._slack_checker.point_valid(*goal_xy):
                result, start = self._attempt(self._slack_checker, wide, s.start_snap_m + s.plan_slack_m, goal_xy)
                if result.success:
                    return result, start
            self.slack_fallbacks += 1
        return self._attempt(self.checker, s.inflation_radius_m, s.start_snap_m, goal_xy)

    def _attempt(self, checker: ValidityChecker, inflation_m: float, snap_m: float,
                 goal_xy: tuple[float, float]) -> tuple[PlanResult, tuple[float, float]]:
        """One plan from the (snapped) vehicle position under one inflation."""
        assert self._map is not None
        start = self._start(checker, snap_m)
        problem = self._problem(*self._map, start, goal_xy, self.settings.seed + self.seq, inflation_m=inflation_m)
        return self.planner.plan(problem, checker), start

    def _start(self, checker: ValidityChecker, snap_m: float) -> tuple[float, float]:
        assert self.monitor.vehicle_xy is not None
        x, y = (float(v) for v in self.monitor.vehicle_xy)
        snapped = nearest_free(checker, (x, y), snap_m)
        return snapped if snapped is not None else (x, y)

    def _problem(self, grid: np.ndarray, resolution: float, origin: tuple[float, float],
                 start: tuple[float, float], goal: tuple[float, float], seed: int,
                 inflation_m: float | None = None) -> PlanningProblem:
        s = self.settings
        inflation = s.inflation_radius_m if inflation_m is None else inflation_m
        return PlanningProblem(grid, float(resolution), (float(origin[0]), float(origin[1])), start, goal,
                               inflation_radius_m=inflation, unknown_as=s.unknown_as,
                               occupied_threshold=s.occupied_threshold, budget=s.budget, seed=seed)


def nearest_free(checker: ValidityChecker, xy: tuple[float, float], max_dist_m: float) -> tuple[float, float] | None:
    """``xy`` if free, else the centre of the nearest free cell within ``max_dist_m`` (or None)."""
    x, y = xy
    if checker.point_valid(x, y):
        return (x, y)
    row, col = checker.to_cells(np.array([x, y]))
    r, c = int(row[0]), int(col[0])
    h, w = checker.shape
    if not (0 <= r < h and 0 <= c < w):
        return None
    if not hasattr(checker, "_nearest_free_idx"):
        _, idx = ndimage.distance_transform_edt(~checker.free, return_indices=True)
        checker._nearest_free_idx = idx  # type: ignore[attr-defined]
    idx = checker._nearest_free_idx  # type: ignore[attr-defined]
    fr, fc = int(idx[0][r, c]), int(idx[1][r, c])
    centre = checker.cell_center(np.array(fr), np.array(fc))
    if not checker.free[fr, fc] or math.hypot(centre[0] - x, centre[1] - y) > max_dist_m:
        return None
    return (float(centre[0]), float(centre[1]))
