"""When to replan: a pure decision core, so the global planner's Zenoh shell stays thin.

:func:`decide` looks at the current path, the goal, the vehicle position, the (possibly changed)
map and the link events, and returns a :class:`Decision`: replan or not, and why.  Triggers, in
priority order (docs/architecture.md, "Data flow"): a new goal, no path yet, the link to the vehicle returned,
a map change blocks the remaining path, the vehicle strayed more than ``deviation_m`` from the
path.  A goal already reached never triggers.  :class:`ReplanMonitor` adds the little state a
shell needs: the path it published, and a minimum interval between replans for the
"strayed"/"blocked" triggers (the vehicle keeps reporting while the new plan is computed).
All times are caller-supplied stamps (seconds), so the logic is deterministic and testable.

A block far ahead.  Flying along a wall, the lidar sees the wall only so far ahead (at a
grazing angle the returns thin out): the path rounds the wall's known end, and as the vehicle
advances the known end advances with it and blocks the path again, every second.  A path
blocked more than ``blocked_horizon_m`` ahead is therefore re-planned but not necessarily
re-published: when the new plan agrees with the one being flown over the horizon
(:func:`near_term_same`), the flown one is kept (:meth:`ReplanMonitor.keep_path`: the vehicle
flies the same way either way, and the map ahead will change again before it gets there), and
the new plan is published once the block comes within the horizon (:meth:`ReplanMonitor.on_pose`)
or a plan turns away from the flown one within it.  This is the receding-horizon collision check
of fast UAV planners (replan when the trajectory collides within a safety horizon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from .settings import ReplanConfig

if TYPE_CHECKING:      # annotations only: the policy imports without the checker's scipy and numba
    from .problem import ValidityChecker

__all__ = ["Bounds", "Decision", "Reason", "ReplanConfig", "ReplanMonitor", "blocked_distance", "decide",
           "near_term_same", "path_blocked", "project_on_path", "remaining_path"]

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (ENU metres)


class Reason(str, Enum):
    """Why a replan is (or is not) needed."""

    NONE = "none"
    NO_GOAL = "no_goal"
    GOAL_REACHED = "goal_reached"
    NEW_GOAL = "new_goal"
    NO_PATH = "no_path"
    LINK_RETURNED = "link_returned"
    PATH_BLOCKED = "path_blocked"
    STRAYED = "strayed"
    STALLED = "stalled"          # the local planner made no progress (GlobalPlannerCore.set_stalled)
    MAP_CORRECTED = "map_corrected"  # a loop closure moved the map under the remaining path
    RATE_LIMITED = "rate_limited"


@dataclass(frozen=True)
class Decision:
    """Outcome of :func:`decide`: ``replan`` and a ``reason`` with a human-readable ``detail``;
    for ``path_blocked``, ``ahead_m`` is how far along the remaining path the block is."""

    replan: bool
    reason: Reason
    detail: str = ""
    ahead_m: float = math.inf


def project_on_path(path: np.ndarray, xy: np.ndarray) -> tuple[float, int, np.ndarray]:
    """Closest point of a polyline to ``xy``: (distance m, segment index, point)."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    q = np.asarray(xy, dtype=float).reshape(2)
    if len(p) == 1:
        return float(np.hypot(*(q - p[0]))), 0, p[0].copy()
    a, b = p[:-1], p[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("ij,ij->i", q - a, ab) / denom, 0.0, 1.0)
    closest = a + t[:, None] * ab
    d = np.hypot(*(closest - q).T)
    i = int(np.argmin(d))
    return float(d[i]), i, closest[i]


def remaining_path(path: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The part of ``path`` still ahead of the vehicle: its projection, then later vertices."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    _, i, point = project_on_path(p, xy)
    return np.vstack([point, p[i + 1:]])


def arc_length(path: np.ndarray) -> np.ndarray:
    """Cumulative length (N,) of a polyline at its vertices (0 at the first)."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return np.zeros(len(p))
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])


def position_on_path(path: np.ndarray, xy: np.ndarray) -> float:
    """Arc length (m) along ``path`` of the point of it closest to ``xy``."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    _, i, point = project_on_path(p, xy)
    return float(arc_length(p)[i] + np.hypot(*(point - p[i])))


def resample(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (len(s), 2) of ``path`` at arc lengths ``s`` (clipped to the path's ends)."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    cum = arc_length(p)
    if len(p) == 1 or cum[-1] <= 0.0:
        return np.repeat(p[:1], len(s), axis=0)
    s = np.clip(np.asarray(s, dtype=float), 0.0, cum[-1])
    return np.stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])], axis=-1)


def near_term_same(flown: np.ndarray, new: np.ndarray, horizon_m: float, tolerance_m: float) -> bool:
    """Whether ``new`` (a plan from the vehicle) stays within ``tolerance_m`` of ``flown`` (the
    path being flown, from the vehicle on) over its first ``horizon_m``: the vehicle would fly
    the same way for that long on either.  The first metre is left out (the new plan starts at
    the vehicle, the flown path at the vehicle's projection on it)."""
    f = np.asarray(flown, dtype=float).reshape(-1, 2)
    n = np.asarray(new, dtype=float).reshape(-1, 2)
    if len(f) == 0 or len(n) == 0:
        return False
    s = np.arange(min(1.0, horizon_m), horizon_m + 1e-9, 0.25)
    if len(f) == 1:
        f = np.vstack([f, f])
    return all(project_on_path(f, q)[0] <= tolerance_m for q in resample(n, s))


def _touches(a: np.ndarray, b: np.ndarray, region: Bounds, margin: float) -> np.ndarray:
    """Segments whose bounding box (grown by ``margin``) overlaps ``region``."""
    lo = np.minimum(a, b) - margin
    hi = np.maximum(a, b) + margin
    return (hi[:, 0] >= region[0]) & (lo[:, 0] <= region[2]) & (hi[:, 1] >= region[1]) & (lo[:, 1] <= region[3])


def path_blocked(path: np.ndarray, checker: ValidityChecker, region: Bounds | None = None) -> int:
    """Index of the first blocked segment of ``path`` (-1 if free).

    With ``region`` (the bounding box of a map delta) only segments near it are checked: a
    segment that was free and lies away from every changed cell is still free.  The margin is
    the inflation radius, since a changed cell blocks everything within it.
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return -1
    a, b = p[:-1], p[1:]
    idx = np.arange(len(a))
    if region is not None:
        idx = idx[_touches(a, b, region, checker.inflation_radius_m + checker.resolution)]
    if len(idx) == 0:
        return -1
    ok = checker.segments_valid(a[idx], b[idx])
    bad = idx[~ok]
    return int(bad[0]) if len(bad) else -1


def blocked_distance(path: np.ndarray, checker: ValidityChecker, region: Bounds | None = None) -> float:
    """Arc length (m) along ``path`` to its first blocked point (inf: free; ``region`` as in
    :func:`path_blocked`).  Found by sampling the first blocked segment at half a cell; a segment
    whose traversal clips a blocked corner the samples miss counts from its start."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    i = path_blocked(p, checker, region)
    if i < 0:
        return math.inf
    a, b = p[i], p[i + 1]
    length = float(np.hypot(*(b - a)))
    n = max(2, int(math.ceil(length / (0.5 * checker.resolution))) + 1)
    t = np.linspace(0.0, 1.0, n)
    bad = np.flatnonzero(~checker.points_valid(a + t[:, None] * (b - a)))
    return float(arc_length(p)[i] + (t[bad[0]] * length if len(bad) else 0.0))


def decide(*, goal: np.ndarray | None, path: np.ndarray | None, path_goal: np.ndarray | None,
           vehicle_xy: np.ndarray | None, checker: ValidityChecker | None = None,
           changed_region: Bounds | None = None, link_returned: bool = False,
           config: ReplanConfig = ReplanConfig()) -> Decision:
    """Whether to replan now (see the module docstring for the triggers and their order).

    Args:
        goal: the operator's current goal (x, y), or None.
        path: the path last published (N, 2), or None.
        path_goal: the goal that path was planned to.
        vehicle_xy: latest vehicle position (x, y), or None if unknown.
        checker: validity checker of the *current* map; None skips the blocked test.
        changed_region: bounding box of the map cells changed since the last check (None: the
            whole map may have changed).
        link_returned: the link to the vehicle came back since the last decision.
        config: thresholds.
    """
    if goal is None:
        return Decision(False, Reason.NO_GOAL, "no goal set")
    goal = np.asarray(goal, dtype=float).reshape(2)
    pos = None if vehicle_xy is None else np.asarray(vehicle_xy, dtype=float).reshape(2)
    if pos is not None and not np.isfinite(pos).all():
        pos = None  # a bad pose is ignored, never a crash
    if pos is not None and float(np.hypot(*(goal - pos))) <= config.goal_tolerance_m:
        return Decision(False, Reason.GOAL_REACHED, "vehicle is at the goal")
    if path_goal is None or float(np.hypot(*(goal - np.asarray(path_goal, dtype=float)))) > config.same_goal_m:
        return Decision(True, Reason.NEW_GOAL, f"goal ({goal[0]:.2f}, {goal[1]:.2f})")
    if path is None or len(path) == 0:
        return Decision(True, Reason.NO_PATH, "no path for the current goal")
    if link_returned:
        return Decision(True, Reason.LINK_RETURNED, "link to the vehicle returned")
    ahead = remaining_path(path, pos) if pos is not None else np.asarray(path, dtype=float)
    if checker is not None:
        dist = blocked_distance(ahead, checker, changed_region)
        if dist < math.inf:
            return Decision(True, Reason.PATH_BLOCKED, f"the remaining path is blocked {dist:.1f} m ahead", dist)
    if pos is not None:
        dist, _, _ = project_on_path(path, pos)
        if dist > config.deviation_m:
            return Decision(True, Reason.STRAYED, f"vehicle {dist:.2f} m from the path (> {config.deviation_m} m)")
    return Decision(False, Reason.NONE, "path still valid")


class ReplanMonitor:
    """Stateful wrapper for a service shell: remembers the published path and rate-limits.

    Call :meth:`set_goal`, :meth:`path_published`, and the event methods; each event returns a
    :class:`Decision`.  New goals and link returns are never rate-limited; map and deviation
    triggers wait ``config.min_interval_s`` after the previous replan.
    """

    def __init__(self, config: ReplanConfig = ReplanConfig()) -> None:
        self.config = config
        self.goal: np.ndarray | None = None
        self.path: np.ndarray | None = None
        self.path_goal: np.ndarray | None = None
        self.vehicle_xy: np.ndarray | None = None
        self.last_replan_stamp = -math.inf
        self.block_s: float | None = None     # arc length along self.path of a block kept (keep_path)

    def set_goal(self, goal: tuple[float, float], stamp: float) -> Decision:
        """The operator's goal (mission/goal)."""
        self.goal = np.asarray(goal, dtype=float).reshape(2)
        return self._decide(stamp)

    def path_published(self, path: np.ndarray, goal: tuple[float, float]) -> None:
        """Record the path the shell published (planned to ``goal``)."""
        self.path = np.asarray(path, dtype=float).reshape(-1, 2)
        self.path_goal = np.asarray(goal, dtype=float).reshape(2)
        self.block_s = None

    def keep_path(self, ahead_m: float) -> None:
        """The path stays the one published although it is blocked ``ahead_m`` ahead of the
        vehicle (beyond the horizon, and a new plan agreed with it there): :meth:`on_pose` asks
        for a replan once the vehicle is within ``blocked_horizon_m`` of that point."""
        if self.path is None or len(self.path) == 0:
            return
        here = position_on_path(self.path, self.vehicle_xy) if self.vehicle_xy is not None else 0.0
        self.block_s = here + float(ahead_m)

    def flown_path(self) -> np.ndarray | None:
        """The published path from the vehicle's projection on (None without a path)."""
        if self.path is None or len(self.path) == 0:
            return None
        return remaining_path(self.path, self.vehicle_xy) if self.vehicle_xy is not None else self.path

    def plan_failed(self, goal: tuple[float, float]) -> None:
        """A refusal was published for ``goal``: do not retry it until something changes."""
        self.path = np.zeros((0, 2))
        self.path_goal = np.asarray(goal, dtype=float).reshape(2)
        self.block_s = None

    def on_pose(self, xy: tuple[float, float], stamp: float) -> Decision:
        """New vehicle position (slam/pose or fc/state); a non-finite pose is ignored.  A block
        kept beyond the horizon (:meth:`keep_path`) re-plans once it is within it."""
        p = np.asarray(xy, dtype=float).reshape(2)
        if np.isfinite(p).all():
            self.vehicle_xy = p
        d = self._decide(stamp, check_map=False)
        if d.replan or self.block_s is None or self.vehicle_xy is None or self.path is None:
            return d
        ahead = self.block_s - position_on_path(self.path, self.vehicle_xy)
        if ahead > self.config.blocked_horizon_m or d.reason is Reason.GOAL_REACHED:
            return d
        if stamp - self.last_replan_stamp < self.config.min_interval_s:
            return Decision(False, Reason.RATE_LIMITED, f"path_blocked within {self.config.min_interval_s} s of the last replan")
        self.last_replan_stamp = stamp
        self.block_s = None
        return Decision(True, Reason.PATH_BLOCKED, f"the path kept is blocked {max(ahead, 0.0):.1f} m ahead, "
                                                   f"within the {self.config.blocked_horizon_m:g} m horizon", ahead)

    def on_map(self, checker: ValidityChecker, stamp: float, changed_region: Bounds | None = None) -> Decision:
        """New map (full grid, or a delta whose bounding box is ``changed_region``)."""
        return self._decide(stamp, checker=checker, changed_region=changed_region)

    def on_correction(self, region: Bounds, shift_m: float, stamp: float) -> Decision:
        """A loop closure moved the map by up to ``shift_m`` within ``region`` (slam/correction,
        once the corrected map is in): replan when that is at least ``correction_m`` and the
        region (grown by ``correction_m``) meets the remaining path."""
        c = self.config
        if self.goal is None or self.path is None or len(self.path) == 0:
            return Decision(False, Reason.NONE, "no path to correct")
        if self.vehicle_xy is not None and float(np.hypot(*(self.goal - self.vehicle_xy))) <= c.goal_tolerance_m:
            return Decision(False, Reason.GOAL_REACHED, "vehicle is at the goal")
        if not shift_m >= c.correction_m:
            return Decision(False, Reason.NONE, f"map moved {shift_m:.2f} m (< {c.correction_m} m)")
        ahead = remaining_path(self.path, self.vehicle_xy) if self.vehicle_xy is not None else self.path
        if len(ahead) < 2:
            ahead = np.vstack([ahead, ahead])
        if not _touches(ahead[:-1], ahead[1:], region, c.correction_m).any():
            return Decision(False, Reason.NONE, "the map moved away from the remaining path")
        if stamp - self.last_replan_stamp < c.min_interval_s:
            return Decision(False, Reason.RATE_LIMITED, f"map_corrected within {c.min_interval_s} s of the last replan")
        self.last_replan_stamp = stamp
        return Decision(True, Reason.MAP_CORRECTED, f"a loop closure moved the map under the path by up to {shift_m:.2f} m")

    def on_link_returned(self, stamp: float) -> Decision:
        """The link to the vehicle came back (liveliness token reappeared)."""
        return self._decide(stamp, link_returned=True)

    def _decide(self, stamp: float, checker: ValidityChecker | None = None, changed_region: Bounds | None = None,
                link_returned: bool = False, check_map: bool = True) -> Decision:
        path = self.path
        refused = path is not None and len(path) == 0
        if refused:
            same_goal = self.goal is not None and self.path_goal is not None and float(
                np.hypot(*(self.goal - self.path_goal))) <= self.config.same_goal_m
            if same_goal and not link_returned:
                if not (check_map and checker is not None):
                    return Decision(False, Reason.NONE, "goal was refused; waiting for a map change or a new goal")
                if stamp - self.last_replan_stamp < self.config.min_interval_s:
                    return Decision(False, Reason.RATE_LIMITED, "refused goal: map changed too soon after the last try")
                self.last_replan_stamp = stamp
                return Decision(True, Reason.NO_PATH, "map changed: retry the refused goal")
            path = None
        d = decide(goal=self.goal, path=path, path_goal=self.path_goal, vehicle_xy=self.vehicle_xy,
                   checker=checker if check_map else None, changed_region=changed_region,
                   link_returned=link_returned, config=self.config)
        if d.replan and d.reason in (Reason.PATH_BLOCKED, Reason.STRAYED) and \
                stamp - self.last_replan_stamp < self.config.min_interval_s:
            return Decision(False, Reason.RATE_LIMITED, f"{d.reason.value} within {self.config.min_interval_s} s of the last replan")
        if d.replan:
            self.last_replan_stamp = stamp
        return d
