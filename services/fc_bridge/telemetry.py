"""Telemetry aggregation: autopilot MAVLink messages -> one consistent ENU vehicle view.

:class:`Telemetry` is fed every decoded message (pymavlink ``MAVLink_message`` objects) by
the receive thread and answers snapshots and waits (``wait_for(predicate, timeout)``) to
the publisher and the command sequencer.  It knows no sockets: tests feed it messages built
with pymavlink's encoder.  Only messages from the locked autopilot (first HEARTBEAT with a
real autopilot type, or the configured system id) are used; the rest are counted.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from zenav.services.fc_bridge.frames import ned_to_enu, wrap_pi, yaw_ned_to_enu, yaw_rate_ned_to_enu
from zenav.services.fc_bridge.modes import (
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_SAFETY_ARMED,
    Autopilot,
    detect,
    mode_name,
)

LANDED = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}
NON_AUTOPILOT_TYPES = {6, 18, 26, 27}   # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB
SENSOR_GPS = 32                          # MAV_SYS_STATUS_SENSOR_GPS
EKF_NEEDED = 1 | 2 | 4 | 16 | 32         # attitude, horiz/vert velocity, horiz/vert absolute position
EKF_CONST_POS_MODE = 128                 # ArduPilot: EKF without position (bad)
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
STALE_S = 2.0                            # estimator / GPS reports older than this do not count


@dataclass(frozen=True)
class StatusText:
    stamp: float
    severity: int
    text: str


@dataclass(frozen=True)
class Ack:
    stamp: float
    command: int
    result: int
    result_param2: int = 0


@dataclass(frozen=True)
class Snapshot:
    """The vehicle as the bridge knows it (ENU relative to the EKF origin)."""

    stamp: float = 0.0                     # monotonic time of the newest message
    system: int | None = None
    component: int | None = None
    autopilot: Autopilot = Autopilot.UNKNOWN
    heartbeat_stamp: float | None = None
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    mode: str = "UNKNOWN"
    system_status: int = 0
    landed: str = "undefined"
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_stamp: float | None = None
    yaw: float = 0.0
    yaw_rate: float = 0.0
    roll: float = 0.0             # aeronautical: right side down positive (as MAVLink)
    pitch: float = 0.0            # aeronautical: nose up positive (as MAVLink)
    attitude_stamp: float | None = None
    battery_v: float = 0.0
    battery_pct: float = -1.0
    gps_fix: int | None = None
    gps_stamp: float | None = None
    gps_health_bit: bool | None = None
    estimator_flags: int | None = None
    estimator_stamp: float | None = None
    home_amsl_m: float | None = None
    statustext: str = ""

    @property
    def on_ground(self) -> bool:
        if self.landed in ("on_ground",):
            return True
        if self.landed == "undefined":  # no EXTENDED_SYS_STATE: disarmed means on the ground
            return not self.armed
        return False

    @property
    def airborne(self) -> bool:
        """Flying and not in a takeoff or landing transition."""
        if self.landed == "undefined":
            return self.armed and self.position[2] > 0.3
        return self.landed == "in_air"

    def gps_ok(self, now: float) -> bool:
        if self.gps_fix is not None and self.gps_stamp is not None and now - self.gps_stamp < STALE_S:
            return self.gps_fix >= 3
        return bool(self.gps_health_bit)

    def ekf_ok(self, now: float) -> bool:
        if self.estimator_flags is not None and self.estimator_stamp is not None and now - self.estimator_stamp < STALE_S:
            f = self.estimator_flags
            return (f & EKF_NEEDED) == EKF_NEEDED and not f & EKF_CONST_POS_MODE
        fresh_pos = self.position_stamp is not None and now - self.position_stamp < STALE_S
        return fresh_pos and self.system_status in (MAV_STATE_STANDBY, MAV_STATE_ACTIVE)


def _text(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("utf-8", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()[:200]


def _finite(*vals: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


class Telemetry:
    """Thread-safe aggregation of autopilot telemetry with waits on change."""

    def __init__(self, target_system: int | None = None, clock: Callable[[], float] = time.monotonic,
                 history: int = 32, own_system: int = 255):
        self._clock = clock
        self.own_system = own_system
        self._cond = threading.Condition()
        self._s = Snapshot(system=target_system)
        self.statustexts: collections.deque[StatusText] = collections.deque(maxlen=history)
        self.acks: collections.deque[Ack] = collections.deque(maxlen=history)
        self.counters: collections.Counter[str] = collections.Counter()
        self._heartbeat_listeners: list[Callable[[Snapshot], None]] = []

    # ------------------------------------------------------------------ queries
    def snapshot(self) -> Snapshot:
        with self._cond:
            return self._s

    def wait_for(self, pred: Callable[[Snapshot], bool], timeout_s: float,
                 stop: threading.Event | None = None) -> Snapshot | None:
        """Block until ``pred(snapshot)`` holds (returns it) or the timeout (returns None)."""
        deadline = self._clock() + timeout_s
        with self._cond:
            while True:
                if pred(self._s):
                    return self._s
                left = deadline - self._clock()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.1))

    def wait_ack(self, command: int, since: float, timeout_s: float,
                 stop: threading.Event | None = None) -> Ack | None:
        """The first COMMAND_ACK for ``command`` received after ``since`` (monotonic)."""
        deadline = self._clock() + timeout_s
        with self._cond:
            while True:
                for a in self.acks:
                    if a.command == command and a.stamp >= since:
                        return a
                left = deadline - self._clock()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.1))

    def texts_since(self, since: float) -> list[StatusText]:
        with self._cond:
            return [t for t in self.statustexts if t.stamp >= since]

    def on_heartbeat(self, fn: Callable[[Snapshot], None]) -> None:
        self._heartbeat_listeners.append(fn)

    # ------------------------------------------------------------------ intake
    def handle(self, msg: Any) -> str | None:
        """Fold one message in; returns its type if used, None if ignored."""
        kind = msg.get_type()
        now = self._clock()
        if kind == "HEARTBEAT":
            return self._heartbeat(msg, now)
        s = self._s
        if s.system is None or msg.get_srcSystem() != s.system or (
                s.component is not None and msg.get_srcComponent() != s.component and kind != "STATUSTEXT"):
            self.counters["rx_before_heartbeat" if s.system is None else "rx_other_source"] += 1
            return None
        self.counters[f"msg.{kind}"] += 1
        handler = _HANDLERS.get(kind)
        if handler is None:
            return None
        try:
            with self._cond:
                new = handler(self, msg, now)
                if new is not None:
                    self._s = replace(new, stamp=now)
                self._cond.notify_all()
        except (TypeError, ValueError, OverflowError) as exc:
            self.counters[f"rx_bad_content.{kind}"] += 1
            raise ValueError(f"{kind}: {exc}") from None
        return kind

    def _heartbeat(self, msg: Any, now: float) -> str | None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type in NON_AUTOPILOT_TYPES:
            return None  # a GCS, companion computer or peripheral
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        with self._cond:
            s = self._s
            if s.system is not None and src != s.system:
                self.counters["rx_other_system"] += 1
                return None
            if s.component is not None and comp != s.component:
                return None
            ap = detect(msg.autopilot)
            armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            self._s = replace(s, stamp=now, system=src, component=comp, autopilot=ap, heartbeat_stamp=now,
                              armed=armed, base_mode=msg.base_mode, custom_mode=msg.custom_mode,
                              mode=mode_name(ap, msg.custom_mode, msg.base_mode), system_status=msg.system_status)
            snap = self._s
            self._cond.notify_all()
        for fn in self._heartbeat_listeners:
            fn(snap)
        return "HEARTBEAT"

    def _local_position(self, m: Any, now: float) -> Snapshot | None:
        if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
            raise ValueError("non-finite local position")
        p, v = ned_to_enu((m.x, m.y, m.z)), ned_to_enu((m.vx, m.vy, m.vz))
        return replace(self._s, position=tuple(p.tolist()), velocity=tuple(v.tolist()), position_stamp=now)

    def _attitude(self, m: Any, now: float) -> Snapshot | None:
        if not _finite(m.yaw, m.yawspeed, m.roll, m.pitch):
            raise ValueError("non-finite attitude")
        return replace(self._s, yaw=yaw_ned_to_enu(m.yaw), yaw_rate=yaw_rate_ned_to_enu(m.yawspeed),
                       roll=wrap_pi(m.roll), pitch=wrap_pi(m.pitch), attitude_stamp=now)

    def _ext_state(self, m: Any, now: float) -> Snapshot | None:
        return replace(self._s, landed=LANDED.get(int(m.landed_state), "undefined"))

    def _sys_status(self, m: Any, now: float) -> Snapshot | None:
        volts = m.voltage_battery / 1000.0 if m.voltage_battery not in (0xFFFF, -1) else 0.0
        pct = float(m.battery_remaining) if 0 <= m.battery_remaining <= 100 else -1.0
        gps_bit = None
        if m.onboard_control_sensors_present & SENSOR_GPS:
            gps_bit = bool(m.onboard_control_sensors_enabled & SENSOR_GPS and m.onboard_control_sensors_health & SENSOR_GPS)
        return replace(self._s, battery_v=min(max(volts, 0.0), 100.0), battery_pct=pct, gps_health_bit=gps_bit)

    def _gps_raw(self, m: Any, now: float) -> Snapshot | None:
        return replace(self._s, gps_fix=int(m.fix_type), gps_stamp=now)

    def _estimator(self, m: Any, now: float) -> Snapshot | None:
        return replace(self._s, estimator_flags=int(m.flags), estimator_stamp=now)

    def _global_position(self, m: Any, now: float) -> Snapshot | None:
        return replace(self._s, home_amsl_m=(m.alt - m.relative_alt) / 1000.0)

    def _home(self, m: Any, now: float) -> Snapshot | None:
        return replace(self._s, home_amsl_m=m.altitude / 1000.0)

    def _statustext(self, m: Any, now: float) -> Snapshot | None:
        text = _text(m.text)
        if not text:
            return None
        self.statustexts.append(StatusText(now, int(m.severity), text))
        return replace(self._s, statustext=text)

    def _ack(self, m: Any, now: float) -> Snapshot | None:
        if getattr(m, "target_system", 0) not in (0, self.own_system):
            self.counters["rx_ack_for_other"] += 1  # another GCS's command
            return None
        self.acks.append(Ack(now, int(m.command), int(m.result), int(getattr(m, "result_param2", 0) or 0)))
        return None


_HANDLERS: dict[str, Callable[[Telemetry, Any, float], Snapshot | None]] = {
    "LOCAL_POSITION_NED": Telemetry._local_position, "ATTITUDE": Telemetry._attitude,
    "EXTENDED_SYS_STATE": Telemetry._ext_state, "SYS_STATUS": Telemetry._sys_status,
    "GPS_RAW_INT": Telemetry._gps_raw, "EKF_STATUS_REPORT": Telemetry._estimator,
    "ESTIMATOR_STATUS": Telemetry._estimator, "GLOBAL_POSITION_INT": Telemetry._global_position,
    "HOME_POSITION": Telemetry._home, "STATUSTEXT": Telemetry._statustext, "COMMAND_ACK": Telemetry._ack,
}
