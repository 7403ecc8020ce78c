"""Every setting of the global planner, each with its one default, unit, range and help.

``[services.global_planner]`` maps 1:1 onto :class:`PlannerSettings` (its field names are the
config keys, ``replan`` is the nested :class:`ReplanConfig` table ``[services.global_planner.replan]``),
loaded and checked by :func:`zenav.settings.load` (unknown keys refused); nothing else in the
package carries a default for these.  This module imports nothing of Zenoh and nothing of the
global planner, so the planning protocol (:mod:`.problem`) and the core take their defaults from
here too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Literal

from zenav.config import ConfigError
from zenav.settings import Settings, setting

UnknownPolicy = Literal["free", "occupied"]
UNKNOWN_POLICIES = ("free", "occupied")
POSE_SOURCES = ("fc_state", "slam")

#: The one inflation decision: vehicle radius (Tarot S1000 class, 0.55 m) + the 0.5 m clearance
#: the mission requires = 1.05 m, what the service flies.  (problem.py, core.py and service.py
#: used to say 0.5, 0.6 and 1.05 m.)  The local planner's VFH keeps its own, larger margin
#: (radius + 0.6 m); ``plan_slack_m`` adds 0.3 m more where the map allows it.
INFLATION_RADIUS_M = 0.55 + 0.5


def _finite(obj: Any) -> None:
    """Every number of ``obj`` is finite (the ranges already refuse NaN; this refuses inf)."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{f.name} = {v!r}: must be finite")


@dataclass(frozen=True)
class ReplanConfig(Settings):
    """Thresholds of the replanning policy (``[services.global_planner.replan]``), see :mod:`.replan`.

    ``blocked_horizon_m``: a path blocked farther ahead than this (along the path) is re-planned,
    but the new plan is published only if it leaves the flown path within this distance (by more
    than ``same_path_m``); otherwise the flown path is kept until the block is this close (see
    :mod:`.replan`, "A block far ahead").  0: publish every replan.  The default is three times
    the local planner's 2 m carrot look-ahead: 2.4 s at 2.5 m/s.
    """

    deviation_m: float = setting(2.0, "replan when the vehicle is farther than this from the path", unit="m", ge=0)
    goal_tolerance_m: float = setting(0.5, "within this distance of the goal, nothing triggers a replan",
                                      unit="m", ge=0)
    same_goal_m: float = setting(0.05, "goals closer than this to the path's goal are the same goal (no new plan)",
                                 unit="m", ge=0)
    min_interval_s: float = setting(1.0, "least time between two replans caused by the map, a stray or a "
                                    "loop closure (a new goal or the link's return is never held back)",
                                    unit="s", ge=0)
    correction_m: float = setting(0.3, "replan when a loop closure (slam/correction) moved the map by at least "
                                  "this much within this distance of the remaining path", unit="m", ge=0)
    blocked_horizon_m: float = setting(6.0, "a path blocked farther ahead than this is kept while the new plan "
                                       "goes the same way over this distance (0: publish every replan)",
                                       unit="m", ge=0)
    same_path_m: float = setting(0.5, "how far a new plan may run from the flown path over the horizon and "
                                 "still count as the same way", unit="m", ge=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self)


@dataclass(frozen=True)
class PlannerSettings(Settings):
    """The global planner's settings (``[services.global_planner]``).

    What the one-line helps leave out:

    ``inflation_radius_m`` is in metres, so it holds at any planning resolution (see
    ``window_max_cells``); the decision is :data:`INFLATION_RADIUS_M`.

    ``plan_slack_m`` is hysteresis between planning and the "blocked" test: plans keep
    ``inflation_radius_m + plan_slack_m`` from obstacles where the map allows it (the base
    inflation in narrow gaps), while a path counts as blocked only when it enters the base
    inflation.  Without it a smoothed path hugs the inflated edge, a cell of mapping noise on that
    edge "blocks" it, and each replan may pick the other side of the obstacle.

    The stop rule: a plan ends when its cost is within ``stop_margin`` of the lower bound (the
    straight line to the goal: 0.01, a path at most 1 % longer than it cannot be shortened by more
    than that) or when ``budget_s`` has run out, whichever comes first; a plan ended by the budget
    is then improved in the background.  An improvement round plans again from the vehicle's
    position with a new seed, for ``improve_budget_s``, and publishes the result if it beats the
    rest of the path being flown by ``improve_margin``; it is abandoned (and repeated later) when
    the operator or the link needs the planner (a goal, the link back, a loop closure); poses and
    map deltas wait for its end, so a block found meanwhile is answered at most this late.  Each
    published path starts the ``improve_rounds`` count again; a map change arms spent rounds again
    at most every ``improve_rearm_s`` (a shorter way may have been mapped; at most
    ``improve_rounds x improve_budget_s`` of planning per this many seconds).

    ``unknown_cost``: the default 1.25 prefers a mapped free route while it is at most 25 % longer
    than the unknown route it replaces, i.e. a known street heading within 37 deg of the direct
    line is followed, a wider detour is not.  Unknown space at these scales is mostly open but
    sometimes the building the lidar has not seen yet, and a route through it costs a replan and a
    detour when it turns out blocked; a small premium buys that risk down without the vehicle
    crawling along the frontier.

    The planning window takes in start, goal, the path being flown and the straight corridor
    between them, plus ``window_margin_m`` (a wider window, margin ``max(4 x margin,
    distance / 4)``, is tried once when the first finds no way).  Its resolution is the map's, or
    the smallest multiple of it that keeps the window within ``window_max_cells``, at most
    ``window_max_resolution_m``; a window that would need a coarser one is planned at that one,
    over budget (up to 8 x; farther apart start and goal are refused as ``too_far``).
    """

    # -- planning
    planner: str = setting("modified_rrt_star_smart", "the planning algorithm, by registry name: "
                           "modified_rrt_star_smart, rrt_star_smart or rrt_star")
    inflation_radius_m: float = setting(INFLATION_RADIUS_M, "vehicle radius 0.55 m + the 0.5 m clearance the "
                                        "mission requires: paths keep this far from obstacles", unit="m", ge=0)
    plan_slack_m: float = setting(0.3, "paths keep this much more than the inflation where they can; only "
                                  "entering the inflation itself counts as blocked", unit="m", ge=0)
    start_snap_m: float = setting(1.0, "a vehicle inside the inflated margin (close to a wall) plans from the "
                                  "nearest free cell within this distance", unit="m", ge=0)
    occupied_threshold: int = setting(50, "occupancy at or above which a cell is an obstacle", unit="%",
                                      ge=1, le=100)
    budget_s: float = setting(0.2, "time budget of one plan: it ends after this or within stop_margin of the "
                              "straight line, whichever comes first", unit="s", gt=0)
    stop_margin: float = setting(0.01, "a plan ends once its cost is within this fraction of the straight line "
                                 "to the goal", ge=0)
    improve_budget_s: float = setting(0.5, "time budget of one background improvement round of a path the "
                                      "budget ended", unit="s", gt=0)
    improve_rounds: int = setting(2, "background improvement rounds per published path (0: off)", ge=0)
    improve_rearm_s: float = setting(5.0, "a map change arms the spent improvement rounds again at most this "
                                     "often", unit="s", gt=0)
    improve_margin: float = setting(0.02, "an improved path is published only when at least this fraction "
                                    "cheaper than the rest of the path being flown", ge=0, lt=1)
    seed: int = setting(0, "base random seed: plan number k uses seed + k (reproducible logs)")
    # -- unknown space and mission scale
    unknown_as: UnknownPolicy = setting("free", "how unknown cells read: free (flyable, at unknown_cost) or "
                                        "occupied (only mapped free space is flown)", choices=UNKNOWN_POLICIES)
    unknown_cost: float = setting(1.25, "multiplier on path length through unknown cells when unknown_as = free "
                                  "(1: unknown is free); 1.25 prefers a mapped route at most 25 % longer", ge=1)
    mission_radius_m: float = setting(500.0, "goals farther than this from the map origin (the take-off point) "
                                      "are refused; any other finite goal not in a known obstacle is planned",
                                      unit="m", gt=0)
    window_margin_m: float = setting(15.0, "the planning window holds vehicle, goal and the path being flown "
                                     "plus this margin", unit="m", gt=0)
    window_max_cells: int = setting(1_000_000, "cell budget of the planning window: coarser than the map's "
                                    "resolution when needed to stay within it", ge=10_000)
    window_max_resolution_m: float = setting(0.5, "the coarsest planning resolution (beyond it a window is "
                                             "planned over budget, up to 8 x, then refused as too_far)",
                                             unit="m", gt=0)
    # -- replanning and wiring (read by the service shell)
    replan: ReplanConfig = setting(help="the replanning policy", factory=ReplanConfig)
    stalled_replan_s: float = setting(8.0, "replan once when the local planner reports no progress (a VFH trap) "
                                      "this long", unit="s", gt=0)
    pose_source: str = setting("fc_state", "the vehicle position: fc_state (the autopilot's) or slam "
                               "(slam/pose)", choices=POSE_SOURCES)
    peer: str = setting("onboard", "the host whose router token is the vehicle link: its return triggers a "
                        "replan (health/router-<peer>)")

    def __post_init__(self) -> None:
        super().__post_init__()
        _finite(self)

