"""Carrot (pure-pursuit) follower of the global path, pure core.

The follower turns the current global path (an ``(N, 2)`` ENU polyline, metres) and the vehicle
position into the *wish* of the path: a direction to the carrot, a speed and a vertical speed.
VFH then decides how much of that wish is safe.

- Progress is the arc length ``s`` of the vehicle's projection on the path.  It is searched only
  in ``[s, s + progress_window]`` and never decreases, so a detour round an obstacle, or a path
  that loops back near itself, cannot make the vehicle jump back (or far ahead) along the path.
  The first step on a new path searches the whole path (the vehicle joins it where it is).
- The carrot is the path point ``lookahead`` metres of arc beyond the progress (the end point
  near the end).  Heading for it brings the vehicle back to the path after a detour.
- The speed is the cruise speed, reduced near the end so the vehicle can stop there
  (``v = sqrt(2 a d)``); within ``goal_tolerance`` of the end the goal is reached (latched until
  the next path) and the follower asks to hold.
- The altitude is held at the mission altitude by a P controller on ``z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zenav.settings import Settings, setting

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FollowerConfig(Settings):
    """Path-follower tuning (``[services.local_planner.follower]``); defaults for a multirotor
    cruising at 1-2 m/s."""

    lookahead: float = setting(2.0, "carrot distance along the path beyond the progress point", unit="m", gt=0)
    near_lookaheads: tuple[float, ...] = setting(
        (1.0, 0.5), "nearer carrots (arc beyond the progress), tried in this order by the avoidance after the "
        "carrot when its sector is blocked (vfh.path_clearance): round a corner the line to the carrot cuts it, "
        "the line to a nearer path point does not; each < lookahead", unit="m", gt=0)
    check_ahead: float = setting(3.0, "length of the path ahead (arc from the progress) the avoidance checks "
                                 "against the scan before it flies along the path through a blocked sector",
                                 unit="m", gt=0)
    cruise_speed: float = setting(1.5, "speed asked for along the path", unit="m/s", gt=0)
    goal_tolerance: float = setting(0.5, "the goal is reached within this horizontal distance of the path's end",
                                    unit="m", gt=0)
    approach_decel: float = setting(0.8, "deceleration planned for the approach to the end of the path",
                                    unit="m/s^2", gt=0)
    min_approach_speed: float = setting(0.2, "floor of the approach speed, so the vehicle does not creep for "
                                        "ever; <= cruise_speed", unit="m/s", ge=0)
    progress_window: float = setting(5.0, "how far ahead along the path (arc) the projection may move in one "
                                     "step", unit="m", gt=0)
    kp_z: float = setting(1.0, "P gain from altitude error to vertical speed", unit="1/s", gt=0)
    vz_max: float = setting(1.0, "vertical speed cap", unit="m/s", gt=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = []
        if not all(isinstance(v, (int, float)) and 0.0 < v < self.lookahead for v in self.near_lookaheads):
            bad.append("0 < near_lookaheads < lookahead")
        if not self.min_approach_speed <= self.cruise_speed:
            bad.append("0 <= min_approach_speed <= cruise_speed")
        if bad:
            raise ValueError(f"invalid FollowerConfig: need {', '.join(bad)}")


@dataclass(frozen=True)
class FollowerCommand:
    """What the path asks for at one instant (ENU)."""

    target_direction: float
    """Direction from the vehicle to the carrot (rad, ENU); NaN once the goal is reached."""
    desired_speed: float
    """Horizontal speed asked for (m/s); 0 once the goal is reached."""
    vz: float
    """Vertical speed holding the mission altitude (m/s, up positive)."""
    carrot: FloatArray
    """The carrot point ``[x, y]`` (m)."""
    progress: float
    """Arc length of the vehicle's projection on the path (m), never decreasing."""
    cross_track: float
    """Horizontal distance from the vehicle to the path near the progress point (m)."""
    remaining: float
    """Path length left beyond the progress point (m)."""
    goal_reached: bool
    carrots: FloatArray | None = None
    """``(M, 2)``: the carrot, then the nearer carrots (``near_lookaheads``)."""
    path_ahead: FloatArray | None = None
    """``(K, 2)``: the path from the progress point over ``check_ahead`` metres of arc."""


def validate_path(points: NDArray[np.floating]) -> FloatArray:
    """Return an ``(N, 2)`` float copy without repeated consecutive points; raise ValueError on
    a wrong shape, an empty path or non-finite coordinates."""
    path = np.array(points, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] < 1:
        raise ValueError(f"path must be an (N >= 1, 2) array, got shape {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ValueError("path coordinates must be finite")
    keep = np.ones(len(path), dtype=bool)
    keep[1:] = np.any(np.diff(path, axis=0) != 0.0, axis=1)
    return path[keep]


class PathFollower:
    """Carrot follower with monotone progress.  One path at a time; see :meth:`set_path`."""

    def __init__(self, config: FollowerConfig | None = None) -> None:
        self.config = config or FollowerConfig()
        self._path: FloatArray | None = None
        self._cum: FloatArray = np.zeros(1)
        self._altitude = 0.0
        self._progress = 0.0
        self._fresh = True
        self._goal_reached = False

    # ------------------------------------------------------------------ path
    def set_path(self, points: NDArray[np.floating], altitude: float) -> None:
        """Follow a new path at the mission ``altitude`` (m, ENU z) from its start."""
        alt = float(altitude)
        if not math.isfinite(alt):
            raise ValueError(f"altitude must be finite, got {altitude!r}")
        path = validate_path(points)
        self._path = path
        seg = np.hypot(*np.diff(path, axis=0).T) if len(path) > 1 else np.zeros(0)
        self._cum = np.concatenate(([0.0], np.cumsum(seg)))
        self._altitude = alt
        self._progress = 0.0
        self._fresh = True
        self._goal_reached = False

    def clear(self) -> None:
        """Forget the path."""
        self._path = None
        self._goal_reached = False

    @property
    def has_path(self) -> bool:
        return self._path is not None

    @property
    def path(self) -> FloatArray | None:
        return None if self._path is None else self._path.copy()

    @property
    def altitude(self) -> float:
        return self._altitude

    @property
    def length(self) -> float:
        return float(self._cum[-1])

    @property
    def goal_reached(self) -> bool:
        return self._goal_reached

    # ------------------------------------------------------------------ step
    def vertical_speed(self, z: float, altitude: float | None = None) -> float:
        """P control of ``z`` towards ``altitude`` (default: the mission altitude)."""
        cfg = self.config
        ref = self._altitude if altitude is None else altitude
        return float(np.clip(cfg.kp_z * (ref - z), -cfg.vz_max, cfg.vz_max))

    def step(self, position: NDArray[np.floating]) -> FollowerCommand:
        """Advance the progress for the vehicle ``position`` ``[x, y, z]`` and return the wish.
        Raises RuntimeError without a path, ValueError on a malformed position."""
        if self._path is None:
            raise RuntimeError("PathFollower.step called without a path")
        pos = np.asarray(position, dtype=np.float64).reshape(-1)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"position must be 3 finite numbers, got {position!r}")
        xy = pos[:2]
        cross_track = self._advance(xy)
        carrot = self._point_at(self._progress + self.config.lookahead)
        remaining = max(self.length - self._progress, 0.0)
        to_goal = float(np.hypot(*(self._path[-1] - xy)))
        if to_goal <= self.config.goal_tolerance and remaining <= self.config.lookahead:
            self._goal_reached = True
        vz = self.vertical_speed(float(pos[2]))
        if self._goal_reached:
            return FollowerCommand(math.nan, 0.0, vz, carrot, self._progress, cross_track,
                                   remaining, True)
        direction = _bearing(xy, carrot)
        carrots = np.vstack([carrot] + [self._point_at(self._progress + d) for d in self.config.near_lookaheads])
        speed = self._approach_speed(max(to_goal, remaining))
        return FollowerCommand(direction, speed, vz, carrot, self._progress, cross_track,
                               remaining, False, carrots, self._stretch(self._progress, self.config.check_ahead))

    # ------------------------------------------------------------------ internals
    def _advance(self, xy: FloatArray) -> float:
        """Project ``xy`` on the path within the progress window; move the progress forward
        only.  Returns the distance to the projection (cross-track error)."""
        path, cum = self._path, self._cum
        assert path is not None
        if len(path) == 1:
            return float(np.hypot(*(path[0] - xy)))
        lo, hi = self._progress, self._progress + self.config.progress_window
        if self._fresh:
            # First step on a new path: search all of it, so a replanned or re-sent path that
            # does not start at the vehicle is joined where the vehicle is, not at its start.
            hi, self._fresh = math.inf, False
        a, b = path[:-1], path[1:]
        ab = b - a
        seg_len = cum[1:] - cum[:-1]
        t = np.einsum("ij,ij->i", xy - a, ab) / (seg_len**2)
        # Clamp each segment's projection into the window of arc length [lo, hi].
        t_lo = np.clip((lo - cum[:-1]) / seg_len, 0.0, 1.0)
        t_hi = np.clip((hi - cum[:-1]) / seg_len, 0.0, 1.0)
        in_window = (cum[1:] >= lo) & (cum[:-1] <= hi)
        t = np.clip(t, t_lo, t_hi)
        proj = a + t[:, None] * ab
        dist = np.hypot(*(proj - xy).T)
        dist = np.where(in_window, dist, np.inf)
        best = int(np.argmin(dist))
        s = float(cum[best] + t[best] * seg_len[best])
        self._progress = max(self._progress, s)
        return float(dist[best])

    def _stretch(self, s: float, length: float) -> FloatArray:
        """The path from arc length ``s`` over ``length`` metres: its points there and the
        vertices in between."""
        cum = self._cum
        inner = self._path[(cum > s) & (cum < s + length)]
        return np.vstack([self._point_at(s), inner, self._point_at(s + length)])

    def _point_at(self, s: float) -> FloatArray:
        """Path point at arc length ``s`` (clamped to the ends)."""
        path, cum = self._path, self._cum
        assert path is not None
        if s >= cum[-1] or len(path) == 1:
            return path[-1].copy()
        i = int(np.searchsorted(cum, s, side="right")) - 1
        i = min(max(i, 0), len(path) - 2)
        t = (s - cum[i]) / (cum[i + 1] - cum[i])
        return path[i] + t * (path[i + 1] - path[i])

    def _approach_speed(self, distance: float) -> float:
        cfg = self.config
        v = math.sqrt(2.0 * cfg.approach_decel * max(distance - cfg.goal_tolerance / 2.0, 0.0))
        return float(min(cfg.cruise_speed, max(cfg.min_approach_speed, v)))


def _bearing(frm: FloatArray, to: FloatArray) -> float:
    delta = to - frm
    return math.atan2(delta[1], delta[0]) if np.any(delta != 0.0) else 0.0
