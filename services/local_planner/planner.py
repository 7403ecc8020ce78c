"""The local planner: VFH+ avoidance, path follower and safety policy in one step function.

:class:`LocalPlanner` is what the Zenoh service shell drives.  The shell feeds it

- paths (``set_path``: points, ``seq``, ``stamp``, mission altitude) from ``path/global``,
- the link state (``update_link``) from liveliness / heartbeat,
- scans and vehicle states (``step``) from ``lidar/scan`` and ``fc/state``,

and publishes what ``step`` returns: a :class:`LocalSetpoint` (ENU ``vx, vy, vz, yaw_rate``,
``ttl_s``, ``mode``) on ``local/setpoint`` and its histogram on ``local/histogram``.

Modes (see policy.py for when): ``follow`` = VFH+ velocity towards the carrot (``wire_mode``
``avoid`` while the path direction is blocked), ``hold`` = stay where the hold began (the path's
end at the goal) with a gentle pull back against drift, ``brake`` = zero velocity (stale inputs,
or every direction blocked), ``land`` = zero horizontal velocity and a descent.  ``vz`` holds the
mission altitude in follow / hold.

``step`` never raises on bad *data*: a malformed, repeated or out-of-order scan or state is
counted in :attr:`LocalPlanner.stats` and ignored, so the safety policy brakes once the inputs
go stale.  It does raise on a non-finite ``now`` (a programming error of the caller).
All times (scan / state stamps, ``now``) must come from one clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zenav.settings import Settings, setting

from .follower import FollowerCommand, FollowerConfig, PathFollower, validate_path
from .policy import LinkTransition, Mode, PathVerdict, PolicyConfig, SafetyPolicy
from .vfh import VectorFieldHistogram, VfhConfig, VfhDecision, VfhStatus

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class ScanData:
    """One lidar scan: beam ``angles`` (rad, vehicle frame, CCW from forward) and ``ranges``
    (m; +inf = no return: nothing within ``range_max``; NaN, 0 or out of the VFH's range =
    invalid, dropped), stamped in seconds.  A scan whose beams are all +inf is a fresh scan
    of open ground: every direction is free."""

    angles: FloatArray
    ranges: FloatArray
    stamp: float
    range_max: float = math.inf
    """How far a no-return beam saw nothing (m; ``lidar/scan``'s ``range_max``)."""


@dataclass(frozen=True)
class VehicleState:
    """Vehicle state in ENU: ``position`` ``[x, y, z]`` (m), ``velocity`` ``[vx, vy, vz]``
    (m/s), ``yaw`` (rad CCW from east), stamped in seconds."""

    position: FloatArray
    velocity: FloatArray
    yaw: float
    stamp: float


@dataclass(frozen=True)
class LocalPlannerConfig(Settings):
    """All local-planner configuration, the core's part of ``[services.local_planner]`` (the
    service's table is :class:`.settings.LocalPlannerSettings`, this plus the shell's keys)."""

    vfh: VfhConfig = setting(help="VFH+ obstacle avoidance", factory=VfhConfig)
    follower: FollowerConfig = setting(help="carrot follower of the global path", factory=FollowerConfig)
    policy: PolicyConfig = setting(help="onboard safety policy: stale inputs, link loss", factory=PolicyConfig)
    setpoint_ttl_s: float = setting(0.5, "a setpoint older than this is void: fc_bridge brakes "
                                    "(docs/architecture.md, \"Safety rules\")", unit="s", gt=0)
    land_descent_speed: float = setting(0.5, "downward speed sent in land mode, for a bridge without a LAND "
                                        "mode", unit="m/s", gt=0)
    hold_gain: float = setting(0.5, "P gain pulling the vehicle back to where hold began (the path's end once "
                               "the goal is reached), so a velocity-only setpoint does not let wind drift it "
                               "away", unit="1/s", ge=0)
    hold_speed_max: float = setting(0.5, "speed cap of that pull", unit="m/s", ge=0)
    stall_distance: float = setting(0.5, "progress along the path that counts as moving on for the stall clock "
                                    "(the setpoint's stalled_s)", unit="m", gt=0)


@dataclass(frozen=True)
class LocalSetpoint:
    """The planner's output for one step (ENU, m/s, rad/s)."""

    stamp: float
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    ttl_s: float
    mode: Mode
    reason: str
    histogram: FloatArray
    """Sector magnitudes of the last VFH decision, world frame, sector k = ``[k, k+1) *
    sector_deg`` degrees CCW from east; zeros before the first scan."""
    blocked: BoolArray
    """Binary (hysteresis) histogram of the last VFH decision."""
    sector_deg: float
    vfh_status: VfhStatus | None
    """None when no VFH decision was made this step (brake / land)."""
    direction: float
    """Chosen ENU direction (rad), NaN when not moving horizontally by choice."""
    progress: float
    """Arc length along the path (m), NaN without a path."""
    goal_reached: bool

    target_direction: float
    """The global-path (carrot) direction asked for (rad, ENU), NaN without one."""
    stalled_s: float
    """Seconds of ``follow`` without ``stall_distance`` of progress along the path (0 when not
    following).  A growing value means VFH is stuck in a local minimum (a U-shaped obstacle):
    the ground should replan; the planner itself keeps the vehicle safe meanwhile."""

    @property
    def velocity(self) -> FloatArray:
        return np.array([self.vx, self.vy, self.vz])

    @property
    def wire_mode(self) -> str:
        """Mode name for the ``local/setpoint`` message: ``avoid`` while following round an
        obstacle (the path direction is blocked), else the mode's own name."""
        if self.mode is Mode.FOLLOW and self.vfh_status is VfhStatus.AVOIDING:
            return "avoid"
        return self.mode.value


@dataclass
class PlannerStats:
    """Counters of inputs the planner refused or repaired, for health reporting."""

    rejected_scans: int = 0
    rejected_states: int = 0
    rejected_paths: int = 0
    invalid_returns: int = 0
    no_return_beams: int = 0
    """Beams with no return (free space), not counted as invalid."""
    steps: int = 0


def _clean_scan(scan: ScanData) -> ScanData:
    angles = np.asarray(scan.angles, dtype=np.float64)
    ranges = np.asarray(scan.ranges, dtype=np.float64)
    stamp = float(scan.stamp)
    if angles.ndim != 1 or angles.shape != ranges.shape or angles.size == 0:
        raise ValueError(f"scan angles/ranges shapes {angles.shape}/{ranges.shape}")
    if not (np.all(np.isfinite(angles)) and math.isfinite(stamp)):
        raise ValueError("scan angles and stamp must be finite")
    range_max = float(scan.range_max)
    if math.isnan(range_max) or range_max <= 0.0:
        raise ValueError(f"scan range_max must be > 0, got {scan.range_max!r}")
    return ScanData(angles, ranges, stamp, range_max)


def _clean_state(state: VehicleState) -> VehicleState:
    position = np.asarray(state.position, dtype=np.float64).reshape(-1)
    velocity = np.asarray(state.velocity, dtype=np.float64).reshape(-1)
    yaw, stamp = float(state.yaw), float(state.stamp)
    if position.shape != (3,) or velocity.shape != (3,):
        raise ValueError(f"state position/velocity shapes {position.shape}/{velocity.shape}")
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))
            and math.isfinite(yaw) and math.isfinite(stamp)):
        raise ValueError("state values must be finite")
    return VehicleState(position, velocity, yaw, stamp)


class LocalPlanner:
    """VFH+ avoidance + carrot follower + safety policy; see the module doc."""

    def __init__(self, config: LocalPlannerConfig | None = None) -> None:
        self.config = config or LocalPlannerConfig()
        self.vfh = VectorFieldHistogram(self.config.vfh)
        self.follower = PathFollower(self.config.follower)
        self.policy = SafetyPolicy(self.config.policy)
        self.stats = PlannerStats()
        self._scan: ScanData | None = None
        self._state: VehicleState | None = None
        n = self.config.vfh.n_sectors
        self._histogram: FloatArray = np.zeros(n)
        self._blocked: BoolArray = np.zeros(n, dtype=bool)
        self._last_vfh: VfhDecision | None = None
        self._hold_point: FloatArray | None = None
        self._progress_mark: tuple[float, float] | None = None  # (progress m, time s)
        self._stalled_s = 0.0
        self._global: tuple[FloatArray, float] | None = None    # the global path (while a direct target flies)
        self._direct: FloatArray | None = None                   # the operator's direct target (x, y, z)

    # ------------------------------------------------------------------ inputs
    def set_path(
        self, points: NDArray[np.floating], *, seq: int, stamp: float, altitude: float
    ) -> PathVerdict:
        """Offer a global path (``(N, 2)`` ENU) to be flown at ``altitude`` (m).  Taken only if
        valid and newer than the current one; the verdict says which and why."""
        try:
            path = validate_path(points)
            alt = float(altitude)
            if not math.isfinite(alt):
                raise ValueError(f"altitude must be finite, got {altitude!r}")
            if not math.isfinite(float(stamp)):
                raise ValueError(f"stamp must be finite, got {stamp!r}")
        except (TypeError, ValueError) as exc:
            self.stats.rejected_paths += 1
            return PathVerdict(False, f"invalid path: {exc}")
        verdict = self.policy.offer_path(int(seq), float(stamp))
        if verdict.accepted:
            self._global = (path, alt)
            if self._direct is None:          # an operator's direct target flies first
                self.follower.set_path(path, alt)
                self._progress_mark = None
        else:
            self.stats.rejected_paths += 1
        return verdict

    def set_direct_target(self, target: NDArray[np.floating] | None) -> str:
        """The operator's direct target (x, y, z ENU; a ``goto``): flown straight from where the
        vehicle is, with the same avoidance as a path, to a stop there; global paths that come
        meanwhile wait.  None: back to the global path (or a hover without one).  Raises
        ValueError for a target that is not three finite numbers."""
        if target is None:
            if self._direct is None:
                return "no direct target"          # nothing to release: the path flies on as it was
            self._direct = None
            if self._global is not None:
                self.follower.set_path(*self._global)
            else:
                self.follower.clear()
            self._progress_mark = None
            return "back to the global path" if self._global is not None else "no global path: hovering"
        t = np.asarray(target, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"direct target must be three finite numbers, got {target!r}")
        here = t[:2] if self._state is None else np.asarray(self._state.position[:2], float)
        start = here if float(np.hypot(*(t[:2] - here))) > 1e-3 else here - np.array([1e-3, 0.0])
        self._direct = t.copy()
        self.follower.set_path(np.vstack([start, t[:2]]), float(t[2]))
        self._progress_mark = None
        return f"direct to ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f})"

    @property
    def direct_target(self) -> FloatArray | None:
        return None if self._direct is None else self._direct.copy()

    def update_link(self, up: bool, now: float) -> LinkTransition | None:
        """Report the ground link state; returns the transition to log, if any."""
        return self.policy.link_update(up, now)

    def cancel_landing(self) -> None:
        """Clear a link-loss landing latch (ground command)."""
        self.policy.cancel_landing()

    # ------------------------------------------------------------------ step
    def step(self, scan: ScanData | None, state: VehicleState | None, now: float) -> LocalSetpoint:
        """Take the newest inputs (either may be None) and return the setpoint for ``now``."""
        now = float(now)
        if not math.isfinite(now):
            raise ValueError(f"now must be finite, got {now!r}")
        self.stats.steps += 1
        fresh_scan = self._take(scan, state)

        follow: FollowerCommand | None = None
        if self.follower.has_path and self._state is not None:
            follow = self.follower.step(self._state.position)
        decision = self.policy.evaluate(
            now,
            scan_stamp=None if self._scan is None else self._scan.stamp,
            state_stamp=None if self._state is None else self._state.stamp,
            has_path=self.follower.has_path,
            goal_reached=follow is not None and follow.goal_reached,
        )
        if decision.mode is not Mode.HOLD:
            self._hold_point = None
        self._stalled_s = self._stall_clock(now, follow if decision.mode is Mode.FOLLOW else None)
        if decision.mode is Mode.FOLLOW and follow is not None:
            return self._follow(now, follow, decision.reason, fresh_scan)
        if decision.mode is Mode.HOLD:
            vfh = self._run_vfh(0.0, 0.0) if fresh_scan else None
            return self._hold(now, follow, decision.reason, vfh)
        if decision.mode is Mode.LAND:
            return self._output(now, (0.0, 0.0, -self.config.land_descent_speed), 0.0,
                                Mode.LAND, decision.reason, None, follow)
        return self._output(now, (0.0, 0.0, 0.0), 0.0, Mode.BRAKE, decision.reason, None, follow)

    # ------------------------------------------------------------------ internals
    def _take(self, scan: ScanData | None, state: VehicleState | None) -> bool:
        """Store valid inputs; returns whether a new scan was taken."""
        if state is not None:
            try:
                self._state = _clean_state(state)
            except (TypeError, ValueError):
                self.stats.rejected_states += 1
        if scan is None:
            return False
        try:
            cleaned = _clean_scan(scan)
        except (TypeError, ValueError):
            self.stats.rejected_scans += 1
            return False
        previous = self._scan
        if previous is not None and cleaned.stamp <= previous.stamp:
            self.stats.rejected_scans += 1  # out of order or repeated: the newer one stands
            return False
        if previous is not None and cleaned.stamp - previous.stamp > self.config.policy.scan_timeout_s:
            # After a gap the hysteresis memory and the previous choice describe another place.
            self.vfh.reset()
            self._last_vfh = None
        self._scan = cleaned
        return True

    def _run_vfh(self, target: float, speed: float, follow: FollowerCommand | None = None) -> VfhDecision:
        scan, state = self._scan, self._state
        assert scan is not None and state is not None
        pose = (state.position[0], state.position[1], state.yaw)
        decision = self.vfh.decide(scan.angles, scan.ranges, pose, state.velocity[:2], target, speed,
                                   no_return_range=scan.range_max,
                                   path_ahead=None if follow is None else follow.path_ahead,
                                   carrots=None if follow is None else follow.carrots)
        self.stats.invalid_returns += decision.n_invalid
        self.stats.no_return_beams += decision.n_no_return
        self._histogram, self._blocked = decision.histogram, decision.blocked
        self._last_vfh = decision
        return decision

    def _follow(self, now: float, follow: FollowerCommand, reason: str,
                fresh_scan: bool) -> LocalSetpoint:
        """VFH on a new scan; between scans (a timer tick) the last decision stands, since the
        old scan no longer matches the vehicle's pose.  The policy brakes once it is stale."""
        if fresh_scan or self._last_vfh is None:
            vfh = self._run_vfh(follow.target_direction, follow.desired_speed, follow)
        else:
            vfh = self._last_vfh
            reason += "; no new scan, last avoidance decision kept"
        if vfh.status is VfhStatus.BLOCKED:
            return self._output(now, (0.0, 0.0, follow.vz), 0.0, Mode.BRAKE,
                                f"avoidance: {vfh.reason}", vfh, follow)
        velocity = (float(vfh.velocity[0]), float(vfh.velocity[1]), follow.vz)
        return self._output(now, velocity, vfh.yaw_rate, Mode.FOLLOW,
                            f"{reason}; avoidance: {vfh.reason}", vfh, follow)

    def _hold(self, now: float, follow: FollowerCommand | None, reason: str,
              vfh: VfhDecision | None) -> LocalSetpoint:
        """Hold where the hold began (at the path's end once the goal is reached), with a gentle
        P pull back against drift, and at the mission altitude when there is a path."""
        state = self._state
        if state is None:
            return self._output(now, (0.0, 0.0, 0.0), 0.0, Mode.HOLD, reason, vfh, follow)
        here = state.position[:2]
        if self._hold_point is None:
            path = self.follower.path
            at_goal = follow is not None and follow.goal_reached and path is not None
            self._hold_point = path[-1].copy() if at_goal else here.copy()
        pull = self.config.hold_gain * (self._hold_point - here)
        norm = float(np.hypot(pull[0], pull[1]))
        if norm > self.config.hold_speed_max:
            pull *= self.config.hold_speed_max / norm
        vz = self.follower.vertical_speed(float(state.position[2])) if self.follower.has_path else 0.0
        return self._output(now, (float(pull[0]), float(pull[1]), vz), 0.0, Mode.HOLD, reason,
                            vfh, follow)

    def _output(self, now: float, velocity: tuple[float, float, float], yaw_rate: float,
                mode: Mode, reason: str, vfh: VfhDecision | None,
                follow: FollowerCommand | None) -> LocalSetpoint:
        moving = vfh is not None and vfh.speed > 0.0 and mode is Mode.FOLLOW
        return LocalSetpoint(
            stalled_s=self._stalled_s,
            stamp=now,
            vx=float(velocity[0]),
            vy=float(velocity[1]),
            vz=float(velocity[2]),
            yaw_rate=float(yaw_rate),
            ttl_s=self.config.setpoint_ttl_s,
            mode=mode,
            reason=reason,
            histogram=self._histogram,
            blocked=self._blocked,
            sector_deg=self.config.vfh.sector_deg,
            vfh_status=None if vfh is None else vfh.status,
            direction=vfh.direction if moving and vfh is not None else math.nan,
            progress=math.nan if follow is None else follow.progress,
            goal_reached=follow is not None and follow.goal_reached,
            target_direction=math.nan if follow is None else follow.target_direction,
        )

    def _stall_clock(self, now: float, follow: FollowerCommand | None) -> float:
        """Seconds since the progress last advanced by ``stall_distance`` while following;
        ``follow`` is None when not following (the clock resets)."""
        if follow is None:
            self._progress_mark = None
            return 0.0
        mark = self._progress_mark
        if mark is None or follow.progress >= mark[0] + self.config.stall_distance:
            self._progress_mark = mark = (follow.progress, now)
        return max(now - mark[1], 0.0)

    def histogram_fields(self, out: LocalSetpoint) -> dict[str, Any]:
        """The fields of a ``local/histogram`` message for ``out`` (alpha in rad, magnitudes,
        blocked as 0/1, chosen / target directions or None, the two thresholds)."""
        cfg = self.config.vfh

        def angle_or_none(a: float) -> float | None:
            return None if math.isnan(a) else math.remainder(a, 2.0 * math.pi)

        return {
            "alpha": cfg.alpha,
            "magnitudes": out.histogram.astype(np.float32),
            "blocked": out.blocked.astype(np.uint8),
            "chosen": angle_or_none(out.direction),
            "target": angle_or_none(out.target_direction),
            "threshold_low": cfg.threshold_low,
            "threshold_high": cfg.threshold_high,
        }
