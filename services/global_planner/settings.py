"""Every setting of the global planner, each with its one default, in frozen dataclasses.

``[services.global_planner]`` maps 1:1 onto :class:`PlannerSettings` (its field names are the
config keys, ``replan`` is the nested :class:`ReplanConfig` table); nothing else in the
package carries a default for these.  :meth:`PlannerSettings.from_config` refuses unknown keys,
as the service base does, and :meth:`PlannerSettings.keys` is the service's ``setting_keys``.
This module imports nothing from the global planner, so the planning protocol
(:mod:`.problem`) takes its defaults from here too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from zenav import config as zconfig

UnknownPolicy = Literal["free", "occupied"]
POSE_SOURCES = ("fc_state", "slam")

#: The one inflation decision: vehicle radius (Tarot S1000 class, 0.55 m) + the 0.5 m clearance
#: the mission requires = 1.05 m, what the service flies.  (problem.py, core.py and service.py
#: used to say 0.5, 0.6 and 1.05 m.)  The local planner's VFH keeps its own, larger margin
#: (radius + 0.6 m); ``plan_slack_m`` adds 0.3 m more where the map allows it.
INFLATION_RADIUS_M = 0.55 + 0.5


@dataclass(frozen=True)
class ReplanConfig:
    """Thresholds of the replanning policy (``[services.global_planner.replan]``).

    Attributes:
        deviation_m: replan when the vehicle is farther than this from the path.
        goal_tolerance_m: within this distance of the goal, nothing triggers a replan.
        same_goal_m: goals closer than this to the path's goal are "the same goal".
        min_interval_s: minimum time between two replans caused by map or deviation.
        correction_m: replan when a loop closure (slam/correction) moved the map by at least
            this much within this distance of the remaining path.
        blocked_horizon_m: a path blocked farther ahead than this (along the path) is re-planned,
            but the new plan is published only if it leaves the flown path within this distance
            (by more than ``same_path_m``); otherwise the flown path is kept until the block is
            this close (see :mod:`.replan`, "A block far ahead").  0: publish every replan.  The
            default is three times the local planner's 2 m carrot look-ahead: 2.4 s at 2.5 m/s.
        same_path_m: how far a new plan may run from the flown path over the horizon and still
            count as the same way.
    """

    deviation_m: float = 2.0
    goal_tolerance_m: float = 0.5
    same_goal_m: float = 0.05
    min_interval_s: float = 1.0
    correction_m: float = 0.3
    blocked_horizon_m: float = 6.0
    same_path_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("deviation_m", "goal_tolerance_m", "same_goal_m", "min_interval_s", "correction_m",
                     "blocked_horizon_m", "same_path_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class PlannerSettings:
    """The global planner's settings (``[services.global_planner]``), with their defaults.

    Planning:
        planner: registry name (``modified_rrt_star_smart``; or ``rrt_star_smart``, ``rrt_star``).
        inflation_radius_m: vehicle radius + required clearance, metres (:data:`INFLATION_RADIUS_M`).
            Metres, so it holds at any planning resolution (see ``window_max_cells``).
        plan_slack_m: hysteresis between planning and the "blocked" test: plans keep
            ``inflation_radius_m + plan_slack_m`` from obstacles where the map allows it (the
            base inflation in narrow gaps), while a path counts as blocked only when it enters
            the base inflation.  Without it a smoothed path hugs the inflated edge, a cell of
            mapping noise on that edge "blocks" it, and each replan may pick the other side of
            the obstacle.
        start_snap_m: a vehicle inside the inflated margin (close to a wall) plans from the
            nearest free cell within this distance; its real position stays the path's first point.
        occupied_threshold: occupancy percent at or above which a cell is an obstacle.
        budget_s: time budget of one plan (the planner's search), seconds.  The stop rule: a plan
            ends when its cost is within ``stop_margin`` of the lower bound (the straight line to
            the goal) or when ``budget_s`` has run out, whichever comes first; a plan ended by the
            budget is then improved in the background (``improve_*``).
        stop_margin: relative margin to the lower bound that ends a plan (0.01: a path at most
            1 % longer than the straight line cannot be shortened by more than that).
        improve_budget_s: time budget of one background improvement round: while the vehicle
            flies, the planner plans again from the vehicle's position with a new seed, and
            publishes the result if it beats the rest of the path being flown by
            ``improve_margin``.  A round is abandoned (and repeated later) when the operator or
            the link needs the planner (a goal, the link back, a loop closure); poses and map
            deltas wait for its end, so a block found meanwhile is answered at most this late.
        improve_rounds: improvement rounds per path (each published path, improved or re-planned,
            starts the count again); 0 turns background improvement off.
        improve_rearm_s: a map change arms the rounds of the path being flown again once they
            are spent, at most this often (a shorter way may have been mapped; at most
            ``improve_rounds x improve_budget_s`` of planning per this many seconds).
        improve_margin: relative gain a round must make on the remaining path to be published
            (0.02: a better path is sent only when it is at least 2 % shorter; smaller gains are
            not worth a change of route).
        seed: base random seed; plan number k uses ``seed + k`` (reproducible logs).

    Unknown space and mission scale:
        unknown_as: ``"free"``: unknown cells are flyable, at ``unknown_cost`` (Nav2's
            ``allow_unknown``); ``"occupied"``: only mapped free space is (conservative; a goal
            in unknown space is then "blocked").
        unknown_cost: multiplier on the length of path through unknown cells (1.0: unknown is
            free; must be >= 1).  The default 1.25 prefers a mapped free route while it is at
            most 25 % longer than the unknown route it replaces, i.e. a known street heading
            within 37 deg of the direct line is followed, a wider detour is not.  Unknown space
            at these scales is mostly open but sometimes the building the lidar has not seen
            yet, and a route through it costs a replan and a detour when it turns out blocked;
            a small premium buys that risk down without the vehicle crawling along the frontier.
        mission_radius_m: goals farther than this from the map origin (the map frame's (0, 0),
            where the mapper started: the take-off point) are refused; every other goal that is
            finite and not in a known obstacle is planned, through unknown space if need be.
        window_margin_m: the planning window takes in start, goal, the path being flown and the
            straight corridor between them, plus this margin (a wider window, margin
            ``max(4 x margin, distance / 4)``, is tried once when the first finds no way).
        window_max_cells: cell budget of the planning window; the planning resolution is the
            map's, or the smallest multiple of it that keeps the window within this budget.
        window_max_resolution_m: the coarsest planning resolution; a window that would need a
            coarser one is planned at this one, over budget (up to 8 x; farther apart start and
            goal are refused as ``too_far``).

    Replanning and wiring (read by the service shell):
        replan: :class:`ReplanConfig`.
        stalled_replan_s: the local planner reports no progress (a VFH trap) this long: replan once.
        pose_source: ``"fc_state"`` (the autopilot's position) or ``"slam"`` (``slam/pose``).
        peer: the host whose link return triggers a replan (``health/router-<peer>``).
    """

    planner: str = "modified_rrt_star_smart"
    inflation_radius_m: float = INFLATION_RADIUS_M
    plan_slack_m: float = 0.3
    start_snap_m: float = 1.0
    occupied_threshold: int = 50
    budget_s: float = 0.2
    stop_margin: float = 0.01
    improve_budget_s: float = 0.5
    improve_rounds: int = 2
    improve_rearm_s: float = 5.0
    improve_margin: float = 0.02
    seed: int = 0
    unknown_as: UnknownPolicy = "free"
    unknown_cost: float = 1.25
    mission_radius_m: float = 500.0
    window_margin_m: float = 15.0
    window_max_cells: int = 1_000_000
    window_max_resolution_m: float = 0.5
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    stalled_replan_s: float = 8.0
    pose_source: str = "fc_state"
    peer: str = "onboard"

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise ValueError(f"{name} must be {what}, got {getattr(self, name)!r}")

        for name in ("inflation_radius_m", "plan_slack_m", "start_snap_m", "stop_margin", "improve_margin"):
            v = getattr(self, name)
            need(math.isfinite(v) and v >= 0, name, "finite and >= 0")
        for name in ("budget_s", "improve_budget_s", "improve_rearm_s", "mission_radius_m", "window_margin_m",
                     "window_max_resolution_m", "stalled_replan_s"):
            v = getattr(self, name)
            need(math.isfinite(v) and v > 0, name, "finite and > 0")
        need(math.isfinite(self.unknown_cost) and self.unknown_cost >= 1.0, "unknown_cost",
             "finite and >= 1 (1: unknown space is free)")
        need(1 <= self.occupied_threshold <= 100, "occupied_threshold", "in 1..100")
        need(self.improve_rounds >= 0, "improve_rounds", ">= 0")
        need(self.improve_margin < 1, "improve_margin", "< 1")
        need(self.window_max_cells >= 10_000, "window_max_cells", ">= 10000")
        need(self.unknown_as in ("free", "occupied"), "unknown_as", "'free' or 'occupied'")
        need(self.pose_source in POSE_SOURCES, "pose_source", "fc_state or slam")

    @classmethod
    def keys(cls) -> frozenset[str]:
        """The config keys (the service's ``setting_keys``)."""
        return frozenset(f.name for f in fields(cls))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], where: str = "services.global_planner") -> PlannerSettings:
        """Settings from a config table: unknown keys refused, values coerced to the field types,
        absent keys at their defaults (ValueError on any bad value, naming it)."""
        _check_keys(cfg, cls.keys(), where)
        rp = dict(cfg.get("replan", {}))
        _check_keys(rp, {f.name for f in fields(ReplanConfig)}, f"{where}.replan")
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name == "replan" or f.name not in cfg:
                continue
            kw[f.name] = zconfig.coerce(cfg[f.name], cls.__dataclass_fields__[f.name].default, f"{where}.{f.name}")
        replan = ReplanConfig(**{k: zconfig.coerce(v, 0.0, f"{where}.replan.{k}") for k, v in rp.items()})
        return cls(**kw, replan=replan)


def _check_keys(table: Mapping[str, Any], known: frozenset[str] | set[str], where: str) -> None:
    zconfig.check_keys(dict(table), known, where)   # ConfigError, a ValueError
