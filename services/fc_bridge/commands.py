"""Operator commands: arm, disarm, takeoff, land, hold, goto.

Each command checks the vehicle state first (a precise local refusal costs no radio
traffic), sends the MAVLink command, waits for its COMMAND_ACK (resent with an incremented
``confirmation`` when none comes), then waits for the *effect* (armed bit, altitude, mode,
position), and returns a :class:`Result` with a reason an operator can act on:

``not armed``, ``wrong state: ...``, ``wrong mode: ...``, ``not armable yet: <STATUSTEXT>``,
``denied: <STATUSTEXT>``, ``unsupported: ...``, ``timeout: ...``, ``fc link down: ...``,
``aborted: ...`` (the mode changed, the link dropped or the vehicle disarmed while waiting).

The :class:`Commander` talks to the vehicle only through the small :class:`Ops` protocol
implemented by :class:`zenav.services.fc_bridge.bridge.FcBridge`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from zenav.config import ConfigError
from zenav.services.fc_bridge.modes import (
    Autopilot,
    ModeRequest,
    is_landing,
    is_offboard,
    land_request,
    offboard_request,
)
from zenav.services.fc_bridge.telemetry import Snapshot, StatusText, Telemetry
from zenav.settings import Settings, setting

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
CMD_NAMES = {22: "NAV_TAKEOFF", 21: "NAV_LAND", 176: "DO_SET_MODE", 400: "COMPONENT_ARM_DISARM", 511: "SET_MESSAGE_INTERVAL"}

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, IN_PROGRESS, CANCELLED = 0, 1, 2, 3, 4, 5, 6
RESULT_NAMES = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed",
                5: "in progress", 6: "cancelled"}

#: STATUSTEXT fragments meaning "try again later" (estimator / GPS / calibration not ready yet).
#: ArduCopter SITL's first seconds: "Arm: Accels inconsistent", "Arm: Gyros inconsistent" while
#: its IMUs settle, "Need Alt Estimate", "AHRS: waiting for home".
TRANSIENT_HINTS = ("prearm", "preflight", "ekf", "gps", "position estimate", "alt estimate", "not ready",
                   "calibrat", "inconsistent", "ahrs", "waiting", "initialising", "initializing",
                   "missing data", "home")


@dataclass(frozen=True)
class Result:
    success: bool
    reason: str

    @staticmethod
    def ok(reason: str) -> Result:
        return Result(True, reason)

    @staticmethod
    def refuse(reason: str) -> Result:
        return Result(False, reason)


@dataclass(frozen=True)
class Timing(Settings):
    """How operator commands wait and what counts as done: the ``[services.fc_bridge.commands]``
    table."""

    ack_timeout_s: float = setting(1.5, "how long one attempt waits for the COMMAND_ACK before the command "
                                   "is resent (with the next confirmation number)", unit="s", gt=0)
    ack_tries: int = setting(3, "attempts per command before it ends in `timeout: no COMMAND_ACK`", ge=1)
    mode_effect_s: float = setting(3.0, "how long an accepted mode change waits for a heartbeat showing the "
                                   "new mode", unit="s", gt=0)
    arm_effect_s: float = setting(3.0, "how long an accepted arm or disarm waits for a heartbeat showing the "
                                  "armed bit change", unit="s", gt=0)
    arm_backoff_s: tuple[float, ...] = setting((1.0, 2.0, 4.0), "waits between arming attempts while the "
                                               "autopilot is not armable yet; the last repeats until the "
                                               "command's timeout (never forced)", unit="s", gt=0)
    takeoff_tolerance_m: float = setting(0.15, "a takeoff counts as reached this far below its altitude (or "
                                         "takeoff_tolerance_frac of it, whichever is larger)", unit="m", ge=0)
    takeoff_tolerance_frac: float = setting(0.05, "the same as a fraction of the takeoff altitude", ge=0, lt=1)
    goto_tolerance_m: float = setting(0.5, "a goto counts as reached once the vehicle has stopped this close to "
                                      "the target", unit="m", gt=0)
    goto_max_distance_m: float = setting(500.0, "a goto target farther than this from the vehicle is refused",
                                         unit="m", gt=0)
    hold_speed_mps: float = setting(0.3, "below this speed the vehicle counts as stopped (hold, goto)",
                                    unit="m/s", gt=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.arm_backoff_s:
            raise ConfigError("arm_backoff_s = []: needs at least one wait")
        for f in fields(self):
            v = getattr(self, f.name)
            if not all(math.isfinite(x) for x in (v if isinstance(v, tuple) else (v,))):
                raise ConfigError(f"{f.name} = {v!r}: must be finite")


class Ops(Protocol):
    """What the commander needs from the bridge."""

    telemetry: Telemetry

    def link_up(self) -> bool: ...
    def link_silence_s(self) -> float: ...
    def command_long(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None: ...
    def stream_ready(self) -> bool: ...
    def stream_age_s(self) -> float: ...
    def set_operator_target(self, position_ekf: np.ndarray | None, yaw: float | None = None) -> None: ...
    def set_taking_off(self, on: bool) -> None: ...
    def want_mode(self, request: ModeRequest | None) -> None: ...
    def to_ekf(self, position_world: np.ndarray) -> np.ndarray: ...
    def to_world(self, position_ekf: np.ndarray) -> np.ndarray: ...
    def direct_target(self, position_world: np.ndarray | None) -> bool: ...
    def planner_note(self) -> str: ...


def is_transient(texts: list[StatusText]) -> bool:
    return any(h in t.text.lower() for t in texts for h in TRANSIENT_HINTS)


def ack_reason(result: int, texts: list[StatusText], what: str) -> str:
    """A refusal reason from a COMMAND_ACK result and the STATUSTEXTs that came with it."""
    said = "; ".join(dict.fromkeys(t.text for t in texts))  # unique, in order
    name = RESULT_NAMES.get(result, f"result {result}")
    if result == UNSUPPORTED:
        return f"unsupported: the autopilot does not support {what}" + (f" ({said})" if said else "")
    if result == TEMPORARILY_REJECTED or is_transient(texts):
        return f"not armable yet: {said}" if what.startswith("arm") and said else (
            f"temporarily rejected: {said or name}")
    return f"denied: {said}" if said else f"denied: {what} {name} (no STATUSTEXT reason)"


class Commander:
    """Runs operator commands.  The service serves several queries at once, so a land or a
    hold can overtake a takeoff or goto that is still waiting for its effect: the waiting
    command then ends with 'aborted: mode changed ...'."""

    def __init__(self, ops: Ops, timing: Timing | None = None, clock: Callable[[], float] = time.monotonic,
                 stop: threading.Event | None = None):
        self.ops, self.t, self.clock = ops, timing or Timing(), clock
        self.stop = stop or threading.Event()

    # ------------------------------------------------------------------ entry point
    def run(self, action: str, *, altitude: float | None = None, target: tuple[float, float, float] | None = None,
            timeout_s: float = 10.0) -> Result:
        deadline = self.clock() + max(0.1, float(timeout_s))
        fn = {"arm": self.arm, "disarm": self.disarm, "land": self.land, "hold": self.hold,
              "resume": self.resume}.get(action)
        if action == "takeoff":
            if altitude is None or not (math.isfinite(altitude) and 0.1 <= altitude <= 500.0):
                return Result.refuse(f"wrong request: takeoff altitude {altitude!r} (0.1-500 m)")
            return self._guard(lambda: self.takeoff(float(altitude), deadline))
        if action == "goto":
            if target is None or len(target) != 3 or not all(math.isfinite(v) for v in target):
                return Result.refuse(f"wrong request: goto target {target!r}")
            return self._guard(lambda: self.goto(np.asarray(target, float), deadline))
        if fn is None:
            return Result.refuse(f"wrong request: unknown action {action!r}")
        return self._guard(lambda: fn(deadline))

    def _guard(self, body: Callable[[], Result]) -> Result:
        if not self.ops.link_up():
            s = self.ops.link_silence_s()
            return Result.refuse("fc link down: " + ("no autopilot heartbeat yet" if math.isinf(s) else
                                                     f"no autopilot heartbeat for {s:.1f} s"))
        return body()

    @property
    def snap(self) -> Snapshot:
        return self.ops.telemetry.snapshot()

    @property
    def autopilot(self) -> Autopilot:
        return self.snap.autopilot

    # ------------------------------------------------------------------ building blocks
    def _left(self, deadline: float) -> float:
        return max(0.0, deadline - self.clock())

    def send_and_ack(self, command: int, params: tuple[float, ...], deadline: float) -> tuple[int | None, list[StatusText]]:
        """Send (resending on silence) until a COMMAND_ACK; returns (result or None, STATUSTEXTs)."""
        tel = self.ops.telemetry
        start = self.clock()
        for attempt in range(self.t.ack_tries):
            left = self._left(deadline)
            if left <= 0:
                break
            sent = self.clock()
            self.ops.command_long(command, params, confirmation=attempt)
            ack = tel.wait_ack(command, sent, min(self.t.ack_timeout_s, left), self.stop)
            while ack is not None and ack.result == IN_PROGRESS:  # long-running command: wait for the final ACK
                ack = tel.wait_ack(command, ack.stamp + 1e-6, self._left(deadline), self.stop)
            if ack is not None:
                time.sleep(0.05)  # a STATUSTEXT explaining a refusal often follows the ACK
                return ack.result, tel.texts_since(start)
        return None, tel.texts_since(start)

    def _no_ack(self, command: int, texts: list[StatusText]) -> Result:
        name = CMD_NAMES.get(command, str(command))
        hint = ""
        if self.ops.telemetry.counters.get("hint_signed_without_key"):
            hint = " (the autopilot signs its messages and this bridge has no signing key)"
        said = f" ({'; '.join(t.text for t in texts)})" if texts else ""
        return Result.refuse(f"timeout: no COMMAND_ACK for {name}{said}{hint}")

    def wait_effect(self, done: Callable[[Snapshot], bool], deadline: float,
                    abort: Callable[[Snapshot], str | None] | None = None) -> tuple[Snapshot | None, str | None]:
        """Wait for ``done``; stop early with the reason ``abort`` returns (or a link loss)."""
        reason: list[str] = []

        def pred(s: Snapshot) -> bool:
            if done(s):
                return True
            why = (abort(s) if abort else None) or (None if self.ops.link_up() else "fc link lost")
            if why:
                reason.append(why)
                return True
            return False

        s = self.ops.telemetry.wait_for(pred, self._left(deadline), self.stop)
        if reason:
            return None, reason[0]
        return s, None

    def ensure_mode(self, req: ModeRequest, deadline: float) -> Result | None:
        """Switch to ``req`` unless already there (None when done, else the refusal)."""
        if self.snap.mode == req.name:
            return None
        if req.name == "OFFBOARD":
            ok = self.ops.telemetry.wait_for(lambda _s: self.ops.stream_ready(), self._left(deadline), self.stop)
            if ok is None:
                return Result.refuse(f"not ready: setpoint stream up for {self.ops.stream_age_s():.1f} s "
                                     "(PX4 needs > 1 s at > 2 Hz before OFFBOARD)")
        result, texts = self.send_and_ack(MAV_CMD_DO_SET_MODE, (req.param1, req.param2, req.param3), deadline)
        if result is None:
            return self._no_ack(MAV_CMD_DO_SET_MODE, texts)
        if result != ACCEPTED:
            return Result.refuse(ack_reason(result, texts, f"mode {req.name}").replace("not armable yet", "not ready"))
        s, why = self.wait_effect(lambda s: s.mode == req.name,
                                  min(deadline, self.clock() + self.t.mode_effect_s))
        if s is None:
            return Result.refuse(f"timeout: mode {req.name} accepted but the heartbeat still shows "
                                 f"{self.snap.mode}" if why is None else f"aborted: {why}")
        return None

    # ------------------------------------------------------------------ commands
    def arm(self, deadline: float) -> Result:
        if self.snap.armed:
            return Result.ok("already armed")
        ap = self.autopilot
        backoff = list(self.t.arm_backoff_s)
        while True:
            reason = self._arm_once(ap, deadline)
            if reason is None or not reason.startswith("not armable yet"):
                return Result.ok("armed") if reason is None else Result.refuse(reason)
            wait = backoff.pop(0) if backoff else self.t.arm_backoff_s[-1]
            if self._left(deadline) < wait + 0.2 or self.stop.wait(wait):   # retry with back-off, never force
                return Result.refuse(reason)

    def _arm_once(self, ap: Autopilot, deadline: float) -> str | None:
        """One arming attempt: None when armed, else the reason ("not armable yet: ..." is retried)."""
        if ap is Autopilot.ARDUPILOT:
            # GUIDED first: ArduCopter falls back to the RC switch mode right after boot
            self.ops.want_mode(offboard_request(ap))
            refusal = self.ensure_mode(offboard_request(ap), deadline)
            if refusal is not None:
                if refusal.reason.startswith(("temporarily rejected: ", "not ready: ")):
                    return "not armable yet: " + refusal.reason.split(": ", 1)[1]
                return refusal.reason
        result, texts = self.send_and_ack(MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0), deadline)
        if result is None:
            return self._no_ack(MAV_CMD_COMPONENT_ARM_DISARM, texts).reason
        if result == ACCEPTED:
            s, why = self.wait_effect(lambda s: s.armed, min(deadline, self.clock() + self.t.arm_effect_s))
            if s is not None:
                return None
            return f"aborted: {why}" if why else "timeout: arming accepted but the armed bit never came"
        reason = ack_reason(result, texts, "arming")
        if reason.startswith("temporarily rejected: "):
            return "not armable yet: " + reason.split(": ", 1)[1]
        return reason

    def disarm(self, deadline: float) -> Result:
        s = self.snap
        if not s.armed:
            return Result.ok("already disarmed")
        if not s.on_ground:
            return Result.refuse(f"wrong state: vehicle is flying (landed state {s.landed}); land first")
        result, texts = self.send_and_ack(MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0, 0, 0, 0, 0, 0), deadline)
        if result is None:
            return self._no_ack(MAV_CMD_COMPONENT_ARM_DISARM, texts)
        if result != ACCEPTED:
            return Result.refuse(ack_reason(result, texts, "disarming"))
        s2, why = self.wait_effect(lambda s: not s.armed, min(deadline, self.clock() + self.t.arm_effect_s))
        return Result.ok("disarmed") if s2 else Result.refuse(f"aborted: {why}" if why else
                                                               "timeout: disarm accepted, still armed")

    def takeoff(self, altitude: float, deadline: float) -> Result:
        s = self.snap
        if not s.armed:
            return Result.refuse("not armed")
        if not s.on_ground:
            return Result.refuse(f"wrong state: already airborne (landed state {s.landed})")
        self.ops.direct_target(None)            # a goto of an earlier flight is over
        ap = s.autopilot
        if ap is Autopilot.ARDUPILOT:
            self.ops.want_mode(offboard_request(ap))
            refusal = self.ensure_mode(offboard_request(ap), deadline)
            if refusal is not None:
                return refusal
            param7 = altitude                                  # ArduCopter: metres above home
        elif ap is Autopilot.PX4:
            if s.home_amsl_m is None:
                return Result.refuse("not ready: no GLOBAL_POSITION_INT/HOME_POSITION yet (PX4 takes an AMSL altitude)")
            param7 = s.home_amsl_m + altitude                  # PX4: AMSL
        else:
            return Result.refuse("unsupported: unknown autopilot (neither ArduPilot nor PX4)")
        self.ops.set_operator_target(None)
        self.ops.set_taking_off(True)
        try:
            nan = math.nan
            result, texts = self.send_and_ack(MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, param7), deadline)
            if result is None:
                return self._no_ack(MAV_CMD_NAV_TAKEOFF, texts)
            if result != ACCEPTED:
                return Result.refuse(ack_reason(result, texts, "takeoff"))
            goal = altitude - max(self.t.takeoff_tolerance_m, self.t.takeoff_tolerance_frac * altitude)

            def abort(s: Snapshot) -> str | None:
                if not s.armed:
                    return "disarmed during takeoff"
                if ap is Autopilot.ARDUPILOT and s.mode != "GUIDED":
                    return f"mode changed to {s.mode} during takeoff"
                if ap is Autopilot.PX4 and (is_landing(ap, s.mode) or s.mode in ("AUTO.RTL", "MANUAL", "STABILIZED")):
                    return f"mode changed to {s.mode} during takeoff"
                return None

            # done: at altitude and the autopilot no longer reports the takeoff transition
            s2, why = self.wait_effect(lambda s: s.position[2] >= goal and s.landed != "takeoff", deadline, abort)
            if s2 is None:
                s2 = self.snap
                if why is not None or s2.position[2] < goal:
                    return Result.refuse(f"aborted: {why}" if why else
                                         f"timeout: altitude {s2.position[2]:.2f} m of {altitude:g} m")
        finally:
            self.ops.set_taking_off(False)
        if ap is Autopilot.PX4:  # PX4 ends takeoff in AUTO.LOITER: hand over to OFFBOARD (stream already up)
            self.ops.want_mode(offboard_request(ap))
            refusal = self.ensure_mode(offboard_request(ap), max(deadline, self.clock() + 3.0))
            if refusal is not None:
                return Result.refuse(f"reached {s2.position[2]:.2f} m but {refusal.reason}")
        return Result.ok(f"reached {s2.position[2]:.2f} m")

    def land(self, deadline: float) -> Result:
        s = self.snap
        if not s.armed:
            return Result.refuse("not armed")
        if s.on_ground:
            return Result.refuse("wrong state: on the ground")
        self.ops.direct_target(None)
        ap = s.autopilot
        req = land_request(ap)
        if is_landing(ap, s.mode):
            return Result.ok(f"already landing (mode {s.mode})")
        self.ops.want_mode(None)
        self.ops.set_operator_target(None)
        if ap is Autopilot.PX4:
            nan = math.nan
            result, texts = self.send_and_ack(MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), deadline)
            if result is None:
                return self._no_ack(MAV_CMD_NAV_LAND, texts)
            if result != ACCEPTED:
                return Result.refuse(ack_reason(result, texts, "landing"))
            s2, why = self.wait_effect(lambda s: is_landing(ap, s.mode) or not s.armed,
                                       min(deadline, self.clock() + self.t.mode_effect_s))
            if s2 is None:
                return Result.refuse(f"aborted: {why}" if why else "timeout: land accepted, mode unchanged")
        else:
            refusal = self.ensure_mode(req, deadline)
            if refusal is not None:
                return refusal
        return Result.ok(f"landing (mode {self.snap.mode})")

    def _airborne_or_refuse(self) -> Result | None:
        s = self.snap
        if not s.armed:
            return Result.refuse("not armed")
        if s.on_ground:
            return Result.refuse("wrong state: on the ground (take off first)")
        if s.landed == "takeoff":
            return Result.refuse("wrong state: taking off")
        return None

    def _offboard_abort(self, ap: Autopilot) -> Callable[[Snapshot], str | None]:
        def abort(s: Snapshot) -> str | None:
            if not s.armed:
                return "disarmed"
            if not is_offboard(ap, s.mode):
                return f"mode changed to {s.mode}"
            return None
        return abort

    def hold(self, deadline: float) -> Result:
        refusal = self._airborne_or_refuse()
        if refusal is not None:
            return refusal
        s = self.snap
        ap = s.autopilot
        here = np.asarray(s.position, float)
        self.ops.set_operator_target(here, s.yaw)
        self.ops.want_mode(offboard_request(ap))
        refusal = self.ensure_mode(offboard_request(ap), deadline)
        if refusal is not None:
            return refusal
        s2, why = self.wait_effect(lambda s: float(np.linalg.norm(s.velocity)) < self.t.hold_speed_mps,
                                   deadline, self._offboard_abort(ap))
        w = self.ops.to_world(here)
        if s2 is None:
            return Result.refuse(f"aborted: {why}" if why else
                                 f"timeout: still moving at {np.linalg.norm(self.snap.velocity):.2f} m/s")
        return Result.ok(f"holding at ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f})")

    def resume(self, deadline: float) -> Result:
        """Release a hold / goto: the local planner's setpoints fly the vehicle again."""
        refusal = self._airborne_or_refuse()
        if refusal is not None:
            return refusal
        ap = self.autopilot
        self.ops.set_operator_target(None)
        self.ops.direct_target(None)                # a goto's target is released too
        self.ops.want_mode(offboard_request(ap))
        refusal = self.ensure_mode(offboard_request(ap), deadline)
        if refusal is not None:
            return refusal
        return Result.ok(f"local planner setpoints resumed (mode {self.snap.mode})")

    def goto(self, target_world: np.ndarray, deadline: float) -> Result:
        refusal = self._airborne_or_refuse()
        if refusal is not None:
            return refusal
        ap = self.autopilot
        target = self.ops.to_ekf(target_world)
        dist = float(np.linalg.norm(target - np.asarray(self.snap.position)))
        if dist > self.t.goto_max_distance_m:
            return Result.refuse(f"wrong request: target {dist:.0f} m away (limit {self.t.goto_max_distance_m:g} m)")
        if target[2] < 0.3:
            return Result.refuse(f"wrong request: target altitude {target[2]:.2f} m above home is below 0.3 m "
                                 "(use land)")
        if self.ops.direct_target(target_world):
            return self._goto_avoiding(target, target_world, deadline)
        # no local planner to fly it: the autopilot flies straight there, blind
        self.ops.set_operator_target(target, None)
        self.ops.want_mode(offboard_request(ap))
        refusal = self.ensure_mode(offboard_request(ap), deadline)
        if refusal is not None:
            return refusal
        tol = self.t.goto_tolerance_m
        s2, why = self.wait_effect(lambda s: float(np.linalg.norm(np.asarray(s.position) - target)) < tol,
                                   deadline, self._offboard_abort(ap))
        if s2 is None:
            d = float(np.linalg.norm(np.asarray(self.snap.position) - target))
            return Result.refuse(f"aborted: {why}" if why else f"timeout: {d:.2f} m from the target (still going)")
        return Result.ok(f"reached ({target_world[0]:.2f}, {target_world[1]:.2f}, {target_world[2]:.2f}) "
                         "without avoidance (no local planner)")

    def _goto_avoiding(self, target: np.ndarray, target_world: np.ndarray, deadline: float) -> Result:
        """The local planner flies the goto (its avoidance in the loop, as ArduPilot's own
        proximity avoidance stays in GUIDED): the bridge streams its setpoints and waits for the
        vehicle to stop at the target.  A target it cannot reach (inside an obstacle, behind a
        wall) ends in a timeout that says where the vehicle is and what the planner is doing;
        the vehicle then hovers where the avoidance stopped it until ``resume`` or ``hold``."""
        ap = self.autopilot
        self.ops.set_operator_target(None)
        self.ops.want_mode(offboard_request(ap))
        refusal = self.ensure_mode(offboard_request(ap), deadline)
        if refusal is not None:
            return refusal
        tol = self.t.goto_tolerance_m
        s2, why = self.wait_effect(
            lambda s: float(np.linalg.norm(np.asarray(s.position) - target)) < tol
            and float(np.linalg.norm(np.asarray(s.velocity)[:2])) < self.t.hold_speed_mps,
            deadline, self._offboard_abort(ap))
        if s2 is None:
            d = float(np.linalg.norm(np.asarray(self.snap.position) - target))
            note = self.ops.planner_note()
            return Result.refuse(f"aborted: {why}" if why else
                                 f"timeout: {d:.2f} m from the target; local planner: {note or 'no setpoint'}")
        return Result.ok(f"reached ({target_world[0]:.2f}, {target_world[1]:.2f}, {target_world[2]:.2f}) "
                         "with avoidance")
