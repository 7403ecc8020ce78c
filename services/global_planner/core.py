"""The global planner service's logic without Zenoh: map, goal, pose and link in; plans out.

:class:`GlobalPlannerCore` is what the Zenoh shell drives.  The shell decodes messages and
calls ``set_map`` / ``set_goal`` / ``set_pose`` / ``link_returned`` / ``set_stalled``; each
returns a :class:`~.replan.Decision`, and when ``decision.replan`` is true the shell calls
:meth:`plan` and publishes the :class:`PlanOutcome`: a path with its sequence number, or a
:class:`~.problem.PlanCode` with a human-readable reason (``code.state`` says whether that is a
refusal, a failure or a wait).  Nothing here raises on bad input from the bus: a bad map is
refused and counted, a non-finite pose ignored, an unservable goal refused.

Mission scale.  The core plans on a window of the map (:mod:`.window`): vehicle, goal, the path
being flown and the corridor between them plus ``window_margin_m``, unknown beyond the mapped
area, at the map's resolution or as coarse as the cell budget needs.  It accepts any finite goal
within ``mission_radius_m`` of the map origin that is not in a known obstacle (or its inflation,
tested at the map's resolution): everything else is planned, through unknown space at
``unknown_cost``, and re-planned as the map grows (a new obstacle on the path blocks it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .planners import make_planner
from .problem import Budget, PlanCode, PlanningProblem, PlanResult, ValidityChecker, obstacle_distance
from .replan import Bounds, Decision, Reason, ReplanMonitor, near_term_same, remaining_path
from .settings import PlannerSettings
from .window import (
    DenseMap,
    MapSource,
    Window,
    build_window,
    choose_factor,
    inflation_at,
    obstacle_clearance,
    window_bounds,
)

__all__ = ["GlobalPlannerCore", "PlanCode", "PlanOutcome", "PlannerSettings", "nearest_free"]


@dataclass(frozen=True)
class PlanOutcome:
    """One published planning answer: a path (success) or a refusal / failure (``result.code``).

    ``tag`` is what the shell passed with the goal this answer is for (its goal message): after a
    goal refused on receipt, re-plans for the goal still being flown carry that goal's tag.
    """

    seq: int
    stamp: float
    goal: tuple[float, float]
    trigger: str
    result: PlanResult
    tag: Any = None
    kept: bool = False      # planned, not to be published: the flown path was kept (see .replan)

    @property
    def success(self) -> bool:
        return self.result.success

    @property
    def code(self) -> PlanCode:
        return self.result.code


class GlobalPlannerCore:
    """State of the global planner service: latest map, goal, pose; planning window; replanning;
    sequence numbers."""

    def __init__(self, settings: PlannerSettings = PlannerSettings()) -> None:
        self.settings = settings
        # the service's stop rule: within stop_margin of the lower bound, or the budget (no
        # convergence window: on a large map a hundred idle iterations are a few milliseconds)
        self.planner = make_planner(settings.planner, patience=None)  # raises early on a bad configuration
        self.monitor = ReplanMonitor(settings.replan)
        self.budget = Budget(max_time_s=settings.budget_s, bound_margin=settings.stop_margin)
        self.improve_budget = Budget(max_time_s=settings.improve_budget_s, bound_margin=settings.stop_margin)
        self.window: Window | None = None        # the planning grid in use
        self.checker: ValidityChecker | None = None   # its base-margin checker
        self.seq = 0
        self.bad_maps = 0
        self.slack_fallbacks = 0
        self.wide_windows = 0
        self.window_builds = 0
        self._source: MapSource | None = None            # the map windows are cut from
        self._distance: np.ndarray | None = None          # obstacle distance field of the window
        self._slack_checker: ValidityChecker | None = None   # built lazily, per window
        self._pending = Reason.NONE
        self._keep_ahead: float | None = None     # the pending replan may keep the flown path
        self.kept_paths = 0
        self.improved_paths = 0          # published by improve()
        self.improve_runs = 0            # improvement rounds run to their end
        self._improve_left = 0           # rounds still to try on the path last published
        self._improvable = False         # that path was ended by the budget, not the margin
        self._armed_at = -math.inf       # when its rounds were last (re-)armed
        self.improve_detail = ""         # what the last improvement round did, for the log
        self._goal_tag: Any = None
        self._refusal: tuple[PlanResult, tuple[float, float], Any] | None = None
        self._waiting_pose = False
        self._stall_asked = False
        self._stale = False

    # -- inputs ------------------------------------------------------------------------
    def set_map(self, grid: np.ndarray, resolution: float, origin: tuple[float, float], stamp: float,
                changed_region: Bounds | None = None) -> Decision:
        """New dense map (the mapper's whole grid, or any part of it that holds the planning window:
        int8 cells, -1 unknown), or the map after a delta whose bounding box is ``changed_region``."""
        try:
            cells, res, o = _checked_map(grid, resolution, origin)
        except (ValueError, TypeError) as exc:
            self.bad_maps += 1
            return Decision(False, Reason.NONE, f"map refused ({exc}); keeping the previous map")
        return self.set_map_source(DenseMap(cells, o, res), stamp, changed_region)

    def set_map_source(self, source: MapSource, stamp: float, changed_region: Bounds | None = None) -> Decision:
        """The map as a :class:`~.window.MapSource` (the shell's sparse map copy: the core cuts only
        its window out of it, now and whenever it re-plans), changed in ``changed_region`` (None:
        anywhere).  The source is read again at every re-plan, so the caller calls this after
        every change and changes the source only on the thread that calls the core."""
        res = getattr(source, "resolution", None)
        if not (isinstance(res, (int, float)) and math.isfinite(res) and res > 0):
            self.bad_maps += 1
            return Decision(False, Reason.NONE, f"map refused (resolution {res!r}); keeping the previous map")
        self._source = source
        previous = self.window
        self._build()
        region = changed_region if self.window is not None and self.window.same_lattice(previous) else None
        d = self._remember(self.monitor.on_map(self.checker, stamp, region))  # type: ignore[arg-type]
        # the map changed: a shorter way may have opened (a door seen open, unknown space mapped
        # free); the rounds of a path ended by the budget are armed again, at most every
        # improve_rearm_s (mapping changes the map every second: a planner always busy is not)
        if self._improvable and self._improve_left == 0 and stamp - self._armed_at >= self.settings.improve_rearm_s:
            self._improve_left = self.settings.improve_rounds
            self._armed_at = stamp
        return d

    def set_goal(self, goal: tuple[float, float], stamp: float, tag: Any = None) -> Decision:
        """The operator's goal.  A goal no planner could serve whatever the map (not finite, beyond
        the mission radius) is refused at once: the next :meth:`plan` answers with the refusal and
        the goal in flight, if any, stays the one planned for.  ``tag`` comes back with every
        outcome for this goal."""
        g = np.asarray(goal, dtype=float).reshape(-1)
        xy = (float(g[0]), float(g[1])) if g.shape == (2,) else (math.nan, math.nan)
        refusal = self.vet_goal(g)
        if refusal is not None:   # answered by the next plan(), before (not instead of) any other
            self._refusal = (refusal, xy, tag)
            return Decision(True, Reason.NEW_GOAL, f"goal refused: {refusal.reason}")
        self._goal_tag = tag
        self._stall_asked = False
        d = self.monitor.set_goal(xy, stamp)
        if d.reason is Reason.NEW_GOAL:
            self._stale = True                  # the window follows the goal (at plan time)
        return self._remember(d)

    def vet_goal(self, goal: Any) -> PlanResult | None:
        """The refusal of a goal that is wrong whatever the map, or None."""
        g = np.asarray(goal, dtype=float).reshape(-1)
        if g.shape != (2,) or not np.isfinite(g).all():
            return PlanResult.failure(PlanCode.GOAL_NOT_FINITE, f"goal {tuple(g.tolist())} is not two finite numbers")
        r, limit = float(np.hypot(*g)), self.settings.mission_radius_m
        if r > limit:
            return PlanResult.failure(PlanCode.GOAL_BEYOND_RADIUS,
                                      f"goal ({g[0]:.2f}, {g[1]:.2f}) is {r:.1f} m from the map origin, "
                                      f"beyond the mission radius of {limit:.0f} m (mission_radius_m)")
        return None

    def set_pose(self, xy: tuple[float, float], stamp: float) -> Decision:
        """Vehicle position from ``slam/pose`` or ``fc/state``."""
        d = self.monitor.on_pose(xy, stamp)
        if not d.replan and self._waiting_pose and self.monitor.vehicle_xy is not None:
            self._waiting_pose = False
            d = Decision(True, Reason.NO_PATH, "vehicle position known: plan the waiting goal")
        return self._remember(d)

    def map_corrected(self, region: Bounds, shift_m: float, stamp: float) -> Decision:
        """A loop closure moved the map (``slam/correction``, its corrected map already handed
        over by :meth:`set_map_source`): replan if it moved the map under the remaining path."""
        return self._remember(self.monitor.on_correction(region, shift_m, stamp))

    def link_returned(self, stamp: float) -> Decision:
        """The onboard-ground link came back."""
        return self._remember(self.monitor.on_link_returned(stamp))

    def set_stalled(self, stalled_s: float, stamp: float) -> Decision:
        """The local planner follows without progress for ``stalled_s`` (a VFH trap): once it has
        been ``stalled_replan_s``, replan once per stall."""
        if not stalled_s >= self.settings.stalled_replan_s:
            self._stall_asked = False
            return Decision(False, Reason.NONE, "")
        if self._stall_asked or self.monitor.goal is None:
            return Decision(False, Reason.NONE, "stall already answered" if self._stall_asked else "no goal")
        self._stall_asked = True
        return self._remember(Decision(True, Reason.STALLED, f"local planner stalled for {stalled_s:.1f} s"))

    # -- planning ------------------------------------------------------------------------
    @property
    def wants_plan(self) -> bool:
        """Another :meth:`plan` is due: the last one answered a goal refused on receipt while a
        replan of the goal in flight (or a newer goal) was also pending."""
        return self._refusal is not None or self._pending is not Reason.NONE

    def plan(self, stamp: float) -> PlanOutcome:
        """Plan from the vehicle to the goal now; returns the outcome to publish, or one marked
        ``kept`` that is not (the path being flown stays: blocked beyond the horizon, and the
        new plan goes the same way or finds none yet; see :mod:`.replan`).  A goal refused on
        receipt is answered first (see :attr:`wants_plan`)."""
        if self._refusal is not None:
            self.seq += 1
            result, xy, tag = self._refusal
            self._refusal = None
            return PlanOutcome(self.seq, stamp, xy, Reason.NEW_GOAL.value, result, tag)
        trigger = self._pending.value
        keep_ahead = self._keep_ahead
        flown = self.monitor.flown_path() if keep_ahead is not None else None
        self._pending, self._keep_ahead = Reason.NONE, None
        goal = self.monitor.goal
        goal_xy = (math.nan, math.nan) if goal is None else (float(goal[0]), float(goal[1]))
        result = self._precondition()
        watched = None
        if result is None:
            result, watched = self._plan_to(goal_xy)
        # a block beyond the horizon: keep flying the flown path while the new plan goes the same
        # way, or while no way is found (the map ahead changes again before the vehicle is there)
        r = self.settings.replan
        if flown is not None and (result.code is PlanCode.UNREACHABLE or (
                result.success and near_term_same(flown, result.path, r.blocked_horizon_m, r.same_path_m))):
            self.monitor.keep_path(keep_ahead)
            self.kept_paths += 1
            return PlanOutcome(self.seq, stamp, goal_xy, trigger, result, self._goal_tag, kept=True)
        self.seq += 1
        self._arm(stamp, watched is not None and not self._near_bound(result.path, result.cost))
        if watched is not None:
            self.monitor.path_published(watched, goal_xy)
        if result.code is PlanCode.NO_POSE:
            self._waiting_pose = True           # set_pose plans when the position arrives
        elif not result.success and goal is not None:
            self.monitor.plan_failed(goal_xy)   # retried on a map change, not in a loop
        return PlanOutcome(self.seq, stamp, goal_xy, trigger, result, self._goal_tag)

    # -- anytime: improving the path being flown ---------------------------------------
    @property
    def wants_improvement(self) -> bool:
        """A background improvement round is due: the last path was ended by the budget, not by
        the stop margin, no plan is pending and the path is neither kept past a far block nor
        already improved ``improve_rounds`` times without gain."""
        m = self.monitor
        return (self._improve_left > 0 and not self.wants_plan and m.path is not None and len(m.path) > 1
                and m.block_s is None and m.vehicle_xy is not None and m.goal is not None)

    def improve(self, stamp: float, cancel: Callable[[], bool] | None = None) -> PlanOutcome | None:
        """One improvement round (:attr:`wants_improvement`): plan again from the vehicle with the
        ``improve_budget_s`` budget and a new seed; the outcome to publish (trigger ``improved``)
        if the new path beats the rest of the path being flown by ``improve_margin``, else None.
        ``cancel`` (polled during the search) abandons the round: the shell passes "a goal, the
        link's return or a loop closure arrived", so the planner answers those first; an
        abandoned round is tried again later."""
        if not self.wants_improvement:
            return None
        m, s = self.monitor, self.settings
        assert m.path is not None and m.vehicle_xy is not None and m.goal is not None
        goal_xy = (float(m.goal[0]), float(m.goal[1]))
        if float(np.hypot(*(m.goal - m.vehicle_xy))) <= s.replan.goal_tolerance_m:
            self._improve_left, self._improvable = 0, False
            return None
        ahead = remaining_path(m.path, m.vehicle_xy)
        rest = np.vstack([m.vehicle_xy, ahead])
        round_no = s.improve_rounds - self._improve_left + 1
        result, watched = self._plan_to(goal_xy, self.improve_budget, cancel, seed_offset=7919 * round_no)
        if cancel is not None and cancel():
            self.improve_detail = f"round {round_no} abandoned: input waiting"
            return None                                    # abandoned: the same round runs again
        self.improve_runs += 1
        self._improve_left -= 1
        if not result.success or watched is None or self.checker is None:
            self.improve_detail = f"round {round_no}: no path ({result.code.value})"
            return None
        before = self.checker.path_cost(rest)
        after = self.checker.path_cost(result.path)
        self.improve_detail = f"round {round_no}: {after:.2f} against {before:.2f} to go"
        if not after < before * (1.0 - s.improve_margin):
            return None
        self.seq += 1
        self.improved_paths += 1
        self.monitor.path_published(watched, goal_xy)
        self._arm(stamp, not self._near_bound(result.path, result.cost))
        result.reason = f"{before:.2f} -> {after:.2f} m"
        return PlanOutcome(self.seq, stamp, goal_xy, "improved", result, self._goal_tag)

    def _arm(self, stamp: float, improvable: bool) -> None:
        """A path was published: ``improve_rounds`` rounds for it, unless it needs none."""
        self._improvable = improvable
        self._improve_left = self.settings.improve_rounds if improvable else 0
        self._armed_at = stamp

    def _near_bound(self, path: np.ndarray, cost: float) -> bool:
        """The path's cost is within the stop margin of the lower bound (the straight line)."""
        lb = float(np.hypot(*(path[-1] - path[0])))
        return cost <= lb * (1.0 + self.settings.stop_margin)

    # -- helpers -------------------------------------------------------------------------
    def _remember(self, decision: Decision) -> Decision:
        if decision.replan:
            # only a block beyond the horizon may keep the flown path; any other trigger, or a
            # nearer block, among those a plan answers at once means publishing
            h = self.settings.replan.blocked_horizon_m
            far = h > 0 and decision.reason is Reason.PATH_BLOCKED and decision.ahead_m > h
            if not far:
                self._keep_ahead = None
            elif self._pending is Reason.NONE:
                self._keep_ahead = decision.ahead_m
            elif self._keep_ahead is not None:
                self._keep_ahead = min(self._keep_ahead, decision.ahead_m)
            self._pending = decision.reason
        return decision

    def _precondition(self) -> PlanResult | None:
        if self._source is None:
            return PlanResult.failure(PlanCode.NO_MAP, "no map received yet")
        if self.monitor.goal is None:
            return PlanResult.failure(PlanCode.NO_GOAL, "no goal set")
        if self.monitor.vehicle_xy is None:
            return PlanResult.failure(PlanCode.NO_POSE, "vehicle position unknown")
        return None

    def _plan_to(self, goal_xy: tuple[float, float], budget: Budget | None = None,
                 cancel: Callable[[], bool] | None = None,
                 seed_offset: int = 0) -> tuple[PlanResult, np.ndarray | None]:
        """A plan to the goal, and the path to watch for blocks once it is published (the
        planned part: see below)."""
        run = (budget or self.budget, cancel, seed_offset)
        s = self.settings
        assert self._source is not None and self.monitor.vehicle_xy is not None
        src = self._source
        # the goal against the map at the map's resolution (the window may be coarser)
        d = obstacle_clearance(src, goal_xy, s.inflation_radius_m, s.occupied_threshold,
                               s.unknown_as == "occupied")
        if d <= s.inflation_radius_m:
            gx, gy = goal_xy
            if s.unknown_as == "occupied" and obstacle_clearance(src, goal_xy, 0.0, 101, True) == 0:
                where = "in unknown space, which counts as occupied (unknown_as = occupied)"
            elif d == 0:
                where = "inside a known obstacle"
            else:
                where = f"{d:.2f} m from a known obstacle" + (" or unknown space (unknown_as = occupied)"
                                                              if s.unknown_as == "occupied" else "")
            return PlanResult.failure(PlanCode.GOAL_BLOCKED,
                                      f"goal ({gx:.2f}, {gy:.2f}) is {where}; the vehicle keeps "
                                      f"{s.inflation_radius_m:.2f} m from obstacles (inflation_radius_m)"), None
        vehicle = (float(self.monitor.vehicle_xy[0]), float(self.monitor.vehicle_xy[1]))
        half = 0.5 * s.window_margin_m
        if self._stale or self.window is None or not (self.window.covers(vehicle, half)
                                                      and self.window.covers(goal_xy, half)):
            failed = self._build()
            if failed is not None:
                return failed, None
        result, start, end = self._plan_in_margins(goal_xy, run)
        if result.code is PlanCode.GOAL_BLOCKED:     # free at the map's resolution, not on this grid
            result = PlanResult.failure(PlanCode.UNREACHABLE,
                                        f"goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) keeps its clearance on the map "
                                        f"but not on the {self.window.resolution:.2f} m planning grid "  # type: ignore[union-attr]
                                        f"({result.reason})", result.nodes, result.iterations, result.time_s)
        if result.code is PlanCode.UNREACHABLE:
            # no way inside the window: once, a much wider one (a long wall across the corridor)
            failed = self._build(wide=True)
            if failed is not None:
                return result, None
            self.wide_windows += 1
            result, start, end = self._plan_in_margins(goal_xy, run)
        watched = None
        if result.success:
            # watch the planned part; the lead-in from a snapped start (the vehicle's real
            # position, inside the margin by definition) and the lead-out to a goal snapped on a
            # coarse grid (free at the map's resolution) must not count as "blocked"
            watched = result.path
            path = result.path
            if not np.allclose(vehicle, start):
                path = np.vstack([vehicle, path])
            if not np.allclose(goal_xy, end):
                path = np.vstack([path, goal_xy])
            result.path = path
        return result, watched

    def _build(self, wide: bool = False) -> PlanResult | None:
        """(Re)build the planning window and its checkers from the map; a failed result when the
        window would be too large, None otherwise (no window while nothing locates it)."""
        s = self.settings
        assert self._source is not None
        res = float(self._source.resolution)
        mon = self.monitor
        self._stale = False
        if mon.vehicle_xy is None or mon.goal is None:   # nothing to plan yet: no window
            self.window, self.checker, self._slack_checker, self._distance = None, None, None, None
            return None
        pts = [mon.vehicle_xy, mon.goal]
        if mon.path is not None and len(mon.path) and mon.path_goal is not None and \
                float(np.hypot(*(mon.path_goal - mon.goal))) <= s.replan.same_goal_m:
            pts.append(mon.path)                          # the path being flown stays inside
        margin = s.window_margin_m
        if wide:
            margin = max(4.0 * margin, 0.25 * float(np.hypot(*(mon.goal - mon.vehicle_xy))))
        bounds = window_bounds(np.vstack(pts), margin)
        previous = None if wide or self.window is None else self.window.factor
        f = choose_factor(bounds, res, s.window_max_cells, s.window_max_resolution_m, previous)
        if f is None:
            self.window, self.checker, self._slack_checker, self._distance = None, None, None, None
            w, h = bounds[2] - bounds[0], bounds[3] - bounds[1]
            return PlanResult.failure(PlanCode.TOO_FAR,
                                      f"a planning window of {w:.0f} m x {h:.0f} m exceeds the cell budget "
                                      f"({s.window_max_cells} cells) at {s.window_max_resolution_m} m")
        step = f * res
        widest = inflation_at(s.inflation_radius_m + s.plan_slack_m, step, res)
        pad = int(math.ceil(widest / step)) + 1
        window, padded = build_window(self._source, bounds, f, pad)
        obstacle = padded >= s.occupied_threshold
        if s.unknown_as == "occupied":
            obstacle |= padded < 0
        dist = obstacle_distance(obstacle, exact_within=pad + 1)
        self._distance = np.ascontiguousarray(dist[pad:dist.shape[0] - pad, pad:dist.shape[1] - pad])
        self.window = window
        self.checker = self._checker(inflation_at(s.inflation_radius_m, step, res))
        self._slack_checker = None
        self.window_builds += 1
        return None

    def _checker(self, inflation_m: float) -> ValidityChecker:
        return ValidityChecker(self._problem((0.0, 0.0), (0.0, 0.0), 0, inflation_m), distance=self._distance)

    def _plan_in_margins(self, goal_xy: tuple[float, float], run: tuple[Budget, Any, int]
                         ) -> tuple[PlanResult, tuple[float, float], tuple[float, float]]:
        """Plan with the wider ``plan_slack_m`` inflation where it can work, else the base one.

        Under the wider margin the start snaps out as far as ``start_snap_m + plan_slack_m``
        and the goal must be free; any failure there (goal within the slack of an obstacle, a
        gap only the base inflation passes) is counted and planned again with the base margin.
        On a coarse window both snap distances grow by the coarsening's extra inflation, so what
        is free at the map's resolution is not refused for the coarser grid.
        """
        s = self.settings
        assert self.window is not None and self.checker is not None
        w = self.window
        base = inflation_at(s.inflation_radius_m, w.resolution, w.map_resolution)
        extra = base - s.inflation_radius_m
        if s.plan_slack_m > 0:
            wide = inflation_at(s.inflation_radius_m + s.plan_slack_m, w.resolution, w.map_resolution)
            if self._slack_checker is None:
                self._slack_checker = self._checker(wide)
            if self._slack_checker.point_valid(*goal_xy):
                out = self._attempt(self._slack_checker, wide, s.start_snap_m + s.plan_slack_m + extra, 0.0,
                                    goal_xy, run)
                if out[0].success:
                    return out
            self.slack_fallbacks += 1
        goal_snap = extra + math.sqrt(2.0) * w.resolution if extra > 0 else 0.0
        return self._attempt(self.checker, base, s.start_snap_m + extra, goal_snap, goal_xy, run)

    def _attempt(self, checker: ValidityChecker, inflation_m: float, snap_m: float, goal_snap_m: float,
                 goal_xy: tuple[float, float], run: tuple[Budget, Any, int]
                 ) -> tuple[PlanResult, tuple[float, float], tuple[float, float]]:
        """One plan from the (snapped) vehicle position to the (snapped) goal under one inflation
        (``run``: budget, cancel callback, seed offset)."""
        assert self.monitor.vehicle_xy is not None
        x, y = (float(v) for v in self.monitor.vehicle_xy)
        start = nearest_free(checker, (x, y), snap_m) or (x, y)
        end = goal_xy
        if goal_snap_m > 0:
            end = nearest_free(checker, goal_xy, goal_snap_m) or goal_xy
        budget, cancel, offset = run
        problem = replace(self._problem(start, end, self.settings.seed + self.seq + offset, inflation_m), budget=budget)
        return self.planner.plan(problem, checker, cancel=cancel), start, end

    def _problem(self, start: tuple[float, float], goal: tuple[float, float], seed: int,
                 inflation_m: float) -> PlanningProblem:
        s = self.settings
        assert self.window is not None
        w = self.window
        return PlanningProblem(w.cells, w.resolution, w.origin, start, goal, inflation_radius_m=inflation_m,
                               unknown_as=s.unknown_as, occupied_threshold=s.occupied_threshold,
                               budget=self.budget, seed=seed, unknown_cost=s.unknown_cost)


def _checked_map(grid: Any, resolution: Any, origin: Any) -> tuple[np.ndarray, float, tuple[float, float]]:
    g = np.asarray(grid)
    if g.ndim != 2 or g.shape[0] < 1 or g.shape[1] < 1:
        raise ValueError(f"grid must be a non-empty 2-D array, got shape {g.shape}")
    if not np.issubdtype(g.dtype, np.integer):
        raise ValueError(f"grid must be an integer (int8) array, got {g.dtype}")
    res = float(resolution)
    if not (math.isfinite(res) and res > 0):
        raise ValueError(f"resolution must be finite and > 0, got {resolution!r}")
    o = tuple(float(v) for v in origin)
    if len(o) != 2 or not all(math.isfinite(v) for v in o):
        raise ValueError(f"origin must be two finite numbers, got {origin!r}")
    if g.dtype != np.int8:
        if g.size and (g.min() < -1 or g.max() > 100):
            raise ValueError("cells must be -1 (unknown) or 0..100")
        g = g.astype(np.int8)
    return g, res, (o[0], o[1])


def nearest_free(checker: ValidityChecker, xy: tuple[float, float], max_dist_m: float) -> tuple[float, float] | None:
    """``xy`` if free, else the centre of the free cell nearest to it within ``max_dist_m``
    (None if there is none, or ``xy`` is outside the grid)."""
    x, y = xy
    if checker.point_valid(x, y):
        return (x, y)
    row, col = checker.to_cells(np.array([x, y]))
    r, c = int(row[0]), int(col[0])
    h, w = checker.shape
    if not (0 <= r < h and 0 <= c < w) or max_dist_m <= 0:
        return None
    n = int(math.ceil(max_dist_m / checker.resolution)) + 1
    r0, r1, c0, c1 = max(r - n, 0), min(r + n + 1, h), max(c - n, 0), min(c + n + 1, w)
    rows, cols = np.nonzero(checker.free[r0:r1, c0:c1])
    if len(rows) == 0:
        return None
    centres = checker.cell_center(rows + r0, cols + c0)
    d = np.hypot(centres[:, 0] - x, centres[:, 1] - y)
    i = int(np.argmin(d))
    if d[i] > max_dist_m:
        return None
    return (float(centres[i, 0]), float(centres[i, 1]))
