"""Setpoint intake, time-to-live and the stream decision (what to send at each tick).

Setpoints arrive from ``local/setpoint`` as ENU velocity + yaw rate with a time-to-live.
:class:`SetpointGate` validates them (finite, within the configured limits) and remembers
the newest one; :func:`decide` turns the gate, the operator's latched target (``goto`` /
``hold``) and the vehicle's state into the one target streamed at this tick:

* a fresh setpoint -> velocity + yaw-rate target;
* an operator target (goto/hold) -> position target (it wins over local setpoints);
* nothing fresh while airborne in GUIDED/OFFBOARD -> zero velocity (brake and hover);
* ArduPilot: nothing at all unless airborne in GUIDED and not taking off (a new guided
  target would cancel ArduCopter's takeoff);
* PX4: always a target while the link is up, because OFFBOARD may only be entered after the
  stream has run for more than a second and is left when it stops (COM_OF_LOSS_T).

All times are ``time.monotonic()`` seconds supplied by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from zenav.config import ConfigError
from zenav.services.fc_bridge.targets import LocalNedTarget, brake_target, position_target, velocity_target
from zenav.settings import Settings, setting


class SetpointError(ValueError):
    """A setpoint the bridge refuses (the reason is the message)."""


@dataclass(frozen=True)
class Limits(Settings):
    """What the bridge accepts from the local planner (larger is refused, not clipped): the
    ``[services.fc_bridge.limits]`` table."""

    max_speed_xy: float = setting(5.0, "a setpoint faster than this horizontally is refused (counted in "
                                  "rejected.setpoint), not clipped", unit="m/s", gt=0)
    max_speed_z: float = setting(2.0, "a setpoint climbing or descending faster than this is refused",
                                 unit="m/s", gt=0)
    max_yaw_rate: float = setting(2.0, "a setpoint turning faster than this is refused", unit="rad/s", gt=0)
    max_ttl_s: float = setting(2.0, "a longer setpoint time-to-live is shortened to this", unit="s", gt=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ConfigError(f"{f.name} = {v!r}: must be finite")


@dataclass(frozen=True)
class ActiveSetpoint:
    velocity: tuple[float, float, float]   # ENU m/s
    yaw_rate: float                        # rad/s CCW
    received: float                        # monotonic s
    expires: float                         # monotonic s
    seq: int = 0


class SetpointGate:
    """Validates and holds the newest local setpoint; tells whether it is still fresh."""

    def __init__(self, limits: Limits | None = None):
        self.limits = limits or Limits()
        self._current: ActiveSetpoint | None = None
        self.accepted = 0
        self.refused = 0

    def offer(self, velocity: object, yaw_rate: float, ttl_s: float, now: float, seq: int = 0) -> ActiveSetpoint:
        """Accept a setpoint or raise :class:`SetpointError` (counted in ``refused``)."""
        try:
            sp = self._check(velocity, yaw_rate, ttl_s, now, seq)
        except SetpointError:
            self.refused += 1
            raise
        self._current = sp
        self.accepted += 1
        return sp

    def _check(self, velocity: object, yaw_rate: float, ttl_s: float, now: float, seq: int) -> ActiveSetpoint:
        lim = self.limits
        try:
            v = np.asarray(velocity, dtype=float)
            yr, ttl = float(yaw_rate), float(ttl_s)
        except (TypeError, ValueError) as exc:
            raise SetpointError(f"not numeric: {exc}") from None
        if v.shape != (3,):
            raise SetpointError(f"velocity must have 3 components, got shape {v.shape}")
        if not (np.isfinite(v).all() and math.isfinite(yr) and math.isfinite(ttl)):
            raise SetpointError("non-finite velocity, yaw rate or ttl")
        if ttl <= 0:
            raise SetpointError(f"ttl {ttl:g} s must be > 0")
        speed_xy = float(math.hypot(v[0], v[1]))
        if speed_xy > lim.max_speed_xy:
            raise SetpointError(f"horizontal speed {speed_xy:.2f} m/s above the limit {lim.max_speed_xy:g}")
        if abs(v[2]) > lim.max_speed_z:
            raise SetpointError(f"vertical speed {v[2]:.2f} m/s above the limit {lim.max_speed_z:g}")
        if abs(yr) > lim.max_yaw_rate:
            raise SetpointError(f"yaw rate {yr:.2f} rad/s above the limit {lim.max_yaw_rate:g}")
        return ActiveSetpoint(tuple(v.tolist()), yr, now, now + min(ttl, lim.max_ttl_s), seq)

    def fresh(self, now: float) -> ActiveSetpoint | None:
        """The newest setpoint if it has not expired, else None."""
        sp = self._current
        return sp if sp is not None and now < sp.expires else None

    def clear(self) -> None:
        self._current = None


@dataclass(frozen=True)
class VehicleView:
    """What the stream decision needs to know about the vehicle."""

    link_up: bool
    armed: bool
    airborne: bool          # landed state IN_AIR (not on ground, taking off or landing)
    offboard_mode: bool     # in GUIDED (ArduPilot) / OFFBOARD (PX4)
    taking_off: bool


@dataclass(frozen=True)
class Decision:
    target: LocalNedTarget | None
    why: str                # "setpoint", "operator", "brake", "idle-stream", or why nothing is sent


def decide(px4: bool, vehicle: VehicleView, fresh: ActiveSetpoint | None,
           operator_target: np.ndarray | None, operator_yaw: float | None = None) -> Decision:
    """The target to stream at this tick (None: send nothing).

    ``operator_target`` is the ENU position of a latched ``goto`` / ``hold`` (EKF-origin frame).
    """
    if not vehicle.link_up:
        return Decision(None, "fc link down")
    if not px4:
        if not vehicle.offboard_mode:
            return Decision(None, "not in GUIDED")
        if vehicle.taking_off or not vehicle.airborne:
            return Decision(None, "taking off" if vehicle.taking_off else "not airborne")
    if operator_target is not None and (vehicle.airborne or not px4):
        return Decision(position_target(operator_target, operator_yaw), "operator")
    if fresh is not None and vehicle.airborne and vehicle.offboard_mode:
        return Decision(velocity_target(fresh.velocity, fresh.yaw_rate), "setpoint")
    if vehicle.airborne and vehicle.offboard_mode:
        return Decision(brake_target(), "brake")
    # PX4 only from here: keep the offboard stream alive (zero velocity) so OFFBOARD can be
    # entered (stream > 1 s) and is not left (COM_OF_LOSS_T).  A zero velocity never lifts off.
    return Decision(brake_target(), "idle-stream")
