"""Conformance of the emulated ArduCopter with the real one: the same MAVLink client steps
against both, and every difference in what they answered.

:func:`probe` plays a plain MAVLink client (pymavlink, system 255) through one flight against
an autopilot that sends to it (SITL's ``--serial0 udpclient:...``, the emulator's
``mavlink_target``): the heartbeat and its states; GUIDED right after boot and the fall-back
to the RC mode switch; SYS_STATUS sensor bits, above all the pre-arm-check bit
(``MAV_SYS_STATUS_PREARM_CHECK``, set in health once the pre-arm checks pass, which MAVSDK's
``health.is_armable`` reads); EKF_STATUS_REPORT and GPS_RAW_INT while the estimator comes up;
arming refused, then accepted; NAV_TAKEOFF; commands that must be refused; velocity targets
and GUID_TIMEOUT; LAND and the disarm after touchdown.  Every time is the autopilot's own
(``time_boot_ms``), so a faster-than-real-time run measures the same.

:func:`compare` lines two probes up against :data:`CHECKS`: each check says whether it
matters (``fc_bridge`` or a client relies on it) and what it requires.  ``python -m
zenav.sim.conformance --sitl PATH`` runs both autopilots in the pybullet world and prints
the table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

mavlink = mavutil.mavlink

GUIDED, STABILIZE, LAND = 4, 0, 9
ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
PREARM_CHECK = 0x10000000          # MAV_SYS_STATUS_PREARM_CHECK
VELOCITY_YAW_RATE = 1479           # what fc_bridge streams: velocity + yaw rate
#: the streams the probe asks for (message id -> Hz)
STREAMS = {mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
           mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 5.0,
           mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
           mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0}


def sensor_names(bits: int) -> list[str]:
    """MAV_SYS_STATUS_SENSOR names of a bit set (MAV_SYS_STATUS_ dropped)."""
    enum = mavlink.enums["MAV_SYS_STATUS_SENSOR"]
    return sorted(e.name.removeprefix("MAV_SYS_STATUS_").removeprefix("SENSOR_") for v, e in enum.items()
                  if v and v & (v - 1) == 0 and bits & v)


def ekf_names(flags: int) -> list[str]:
    enum = mavlink.enums["EKF_STATUS_FLAGS"]
    return sorted(e.name.removeprefix("EKF_") for v, e in enum.items() if v and v & (v - 1) == 0 and flags & v)


def result_name(r: int | None) -> str | None:
    return None if r is None else mavlink.enums["MAV_RESULT"][r].name.removeprefix("MAV_RESULT_")


def state_name(s: int | None) -> str | None:
    return None if s is None else mavlink.enums["MAV_STATE"][s].name.removeprefix("MAV_STATE_")


class ProbeFailed(RuntimeError):
    pass


class Client:
    """A MAVLink client that records what the autopilot said, on the autopilot's clock."""

    def __init__(self, conn: Any, wall_timeout_s: float) -> None:
        self.conn = conn
        self.deadline = time.monotonic() + wall_timeout_s
        self.t = 0.0                       # autopilot time [s] (time_boot_ms)
        self.component: int | None = None
        self.heartbeat: Any = None
        self.first_heartbeat: Any = None
        self.sys_status: Any = None
        self.ekf: Any = None
        self.gps: Any = None
        self.local: Any = None
        self.landed_state: int | None = None
        self.texts: list[tuple[float, int, str]] = []
        self.acks: list[tuple[float, int, int]] = []
        self.params: dict[str, float] = {}
        self.on_message: Callable[[Any], None] | None = None

    # -------------------------------------------------------------- receiving
    def pump(self, block_s: float = 0.02) -> None:
        if time.monotonic() > self.deadline:
            raise ProbeFailed(f"the probe ran out of wall time at autopilot time {self.t:.1f} s")
        msg = self.conn.recv_match(blocking=True, timeout=block_s)
        while msg is not None:
            self._take(msg)
            msg = self.conn.recv_match(blocking=False)

    def _take(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or msg.get_srcSystem() != 1:
            return
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self.component is None:
                self.component = msg.get_srcComponent()
                self.conn.target_system, self.conn.target_component = 1, self.component
                self.first_heartbeat = msg
            self.heartbeat = msg
        if self.component is not None and msg.get_srcComponent() != self.component:
            return
        if hasattr(msg, "time_boot_ms"):
            self.t = max(self.t, msg.time_boot_ms / 1000.0)
        if kind == "SYS_STATUS":
            self.sys_status = msg
        elif kind == "EKF_STATUS_REPORT":
            self.ekf = msg
        elif kind == "GPS_RAW_INT":
            self.gps = msg
        elif kind == "LOCAL_POSITION_NED":
            self.local = msg
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "STATUSTEXT":
            self.texts.append((self.t, msg.severity, msg.text))
        elif kind == "COMMAND_ACK":
            self.acks.append((self.t, msg.command, msg.result))
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = float(msg.param_value)
        if self.on_message is not None:
            self.on_message(msg)

    def until(self, pred: Callable[[], bool], ap_s: float) -> bool:
        """Receive until ``pred()`` or ``ap_s`` seconds of autopilot time have passed (or,
        while the autopilot sends nothing with a time in it, ``ap_s`` + 3 s of wall time)."""
        end, wall_end = self.t + ap_s, time.monotonic() + ap_s + 3.0
        while self.t < end and time.monotonic() < wall_end:
            if pred():
                return True
            self.pump()
        return pred()

    def sleep(self, ap_s: float) -> None:
        self.until(lambda: False, ap_s)

    # -------------------------------------------------------------- state
    @property
    def mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def altitude(self) -> float | None:
        return None if self.local is None else -float(self.local.z)

    @property
    def speed_xy(self) -> float:
        return 0.0 if self.local is None else math.hypot(self.local.vx, self.local.vy)

    def prearm_ok(self) -> bool:
        return self.sys_status is not None and bool(self.sys_status.onboard_control_sensors_health & PREARM_CHECK)

    # -------------------------------------------------------------- sending
    def command(self, cmd: int, *params: float, wait_s: float = 3.0) -> tuple[int | None, list[str]]:
        """COMMAND_LONG; its COMMAND_ACK's result (None: none within ``wait_s`` of autopilot
        time) and the STATUSTEXTs that came with it."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        n_acks, n_texts, t0 = len(self.acks), len(self.texts), self.t
        self.conn.mav.command_long_send(1, self.component or 1, cmd, 0, *p)
        self.until(lambda: any(c == cmd for _, c, _ in self.acks[n_acks:]), wait_s)
        ack = next((r for _, c, r in self.acks[n_acks:] if c == cmd), None)
        self.until(lambda: False, min(0.3, max(0.0, t0 + wait_s - self.t)))   # texts that follow the ack
        return ack, [tx for _, _, tx in self.texts[n_texts:]]

    def set_mode(self, mode: int) -> tuple[int | None, list[str]]:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def request_streams(self) -> list[int | None]:
        return [self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)[0] for mid, hz in STREAMS.items()]

    def velocity(self, vn: float, ve: float, vd: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.conn.mav.set_position_target_local_ned_send(int(self.t * 1000) & 0xFFFFFFFF, 1, self.component or 1,
                                                         mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_YAW_RATE,
                                                         0, 0, 0, vn, ve, vd, 0, 0, 0, 0, yaw_rate)

    def param(self, name: str) -> float | None:
        self.params.pop(name, None)
        self.conn.mav.param_request_read_send(1, self.component or 1, name.encode(), -1)
        self.until(lambda: name in self.params, 2.0)
        return self.params.get(name)


def probe(conn: Any, *, ready_timeout_s: float = 150.0, wall_timeout_s: float = 600.0,
          say: Callable[[str], None] = lambda _s: None) -> dict[str, Any]:
    """Fly the client steps against the autopilot on ``conn`` (a pymavlink connection it
    sends to) and return what it observed, key -> JSON-able value (see :data:`CHECKS`)."""
    c = Client(conn, wall_timeout_s)
    out: dict[str, Any] = {}
    end = time.monotonic() + 60.0
    while c.heartbeat is None:
        if time.monotonic() > end:
            raise ProbeFailed("no autopilot heartbeat within 60 s")
        c.pump(0.2)
    hb = c.first_heartbeat
    boot = 0.0
    out["heartbeat.autopilot"] = hb.autopilot
    out["heartbeat.type"] = hb.type
    out["heartbeat.component"] = c.component
    out["heartbeat.status_at_boot"] = state_name(hb.system_status)
    standby: dict[str, float] = {}
    c.on_message = lambda m: standby.setdefault("t", c.t) if (     # on the autopilot's clock, once it runs
        m.get_type() == "HEARTBEAT" and m.system_status == mavlink.MAV_STATE_STANDBY and c.t > 0) else None
    out["heartbeat.mode_at_boot"] = hb.custom_mode

    # at once, as a companion computer does: GUIDED (refused while there is no position?) and
    # the streams, without waiting in between (the autopilot's clock comes with the streams)
    n_acks, n_texts = len(c.acks), len(c.texts)
    c.conn.mav.command_long_send(1, c.component, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                 mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0, 0, 0, 0, 0)
    for mid, hz in STREAMS.items():
        c.conn.mav.command_long_send(1, c.component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mid, 1e6 / hz, 0, 0, 0, 0, 0)
    c.until(lambda: len(c.acks) - n_acks >= 1 + len(STREAMS), 5.0)
    acks = c.acks[n_acks:]
    ack = next((r for _, cmd, r in acks if cmd == mavlink.MAV_CMD_DO_SET_MODE), None)
    out["guided_at_boot.ack"] = result_name(ack)
    out["guided_at_boot.text"] = next((tx for _, _, tx in c.texts[n_texts:] if "mode" in tx.lower()), None)
    out["set_message_interval.ack"] = sorted({str(result_name(r)) for _, cmd, r in acks
                                              if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL})
    c.until(lambda: c.t > 0, 5.0)
    out["streams.first_time_s"] = round(c.t, 1)
    while ack != ACCEPTED and c.t < 15.0:
        c.sleep(0.25)
        ack, _ = c.set_mode(GUIDED)
    guided_at = c.t if ack == ACCEPTED else None
    out["guided_at_boot.accepted_at_s"] = None if guided_at is None else round(guided_at, 1)
    c.until(lambda: c.mode == GUIDED, 1.0)
    fell = c.until(lambda: c.mode == STABILIZE, 12.0) if guided_at is not None else False
    out["guided_fallback.at_s"] = round(c.t, 1) if fell else None
    say(f"  guided accepted at {guided_at}, fell back at {out['guided_fallback.at_s']}")
    c.until(lambda: c.sys_status is not None and c.ekf is not None and c.gps is not None, 3.0)
    c.on_message = None
    out["heartbeat.standby_at_s"] = round(standby["t"], 1) if "t" in standby else None

    st = c.sys_status
    out["sys_status.present"] = sensor_names(st.onboard_control_sensors_present) if st else None
    out["sys_status.enabled"] = sensor_names(st.onboard_control_sensors_enabled) if st else None
    out["sys_status.health_at_boot"] = sensor_names(st.onboard_control_sensors_health) if st else None
    out["prearm_bit.present"] = bool(st and st.onboard_control_sensors_present & PREARM_CHECK)
    out["prearm_bit.enabled"] = bool(st and st.onboard_control_sensors_enabled & PREARM_CHECK)
    out["prearm_bit.clear_at_boot"] = not c.prearm_ok()
    out["ekf.flags_at_boot"] = ekf_names(c.ekf.flags) if c.ekf else None
    out["gps.fix_at_boot"] = int(c.gps.fix_type) if c.gps else None

    ack, texts = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out["arm_early.ack"] = result_name(ack)
    out["arm_early.text"] = next((t for t in texts if t.startswith(("PreArm", "Arm"))), texts[0] if texts else None)

    # every 2 s: GUIDED again if the RC switch took it, then arm; note the estimator's progress
    marks: dict[str, float] = {}

    flag_sets: list[list[str]] = []

    def watch(_msg: Any) -> None:
        if c.ekf is not None and (not flag_sets or flag_sets[-1] != ekf_names(c.ekf.flags)):
            flag_sets.append(ekf_names(c.ekf.flags))
        if "prearm" not in marks and c.prearm_ok():
            marks["prearm"] = c.t
        if "gps3d" not in marks and c.gps is not None and c.gps.fix_type >= 3:
            marks["gps3d"] = c.t
        if "ekf" not in marks and c.ekf is not None and c.ekf.flags & mavlink.EKF_POS_HORIZ_ABS \
                and not c.ekf.flags & mavlink.EKF_CONST_POS_MODE:
            marks["ekf"] = c.t

    c.on_message = watch
    refusals: list[str] = []
    armed_at = None
    arm_texts: list[str] = []
    while c.t - boot < ready_timeout_s:
        if c.mode != GUIDED:
            c.set_mode(GUIDED)
        ack, texts = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if ack == ACCEPTED:
            armed_at, arm_texts = c.t, texts
            break
        for t in texts:
            if t not in refusals and t.startswith(("PreArm", "Arm")):
                refusals.append(t)
        c.sleep(2.0)
    if armed_at is None:
        raise ProbeFailed(f"not armable within {ready_timeout_s:.0f} s: {refusals[-3:]}")
    say(f"  armed at {armed_at:.1f} s; pre-arm bit at {marks.get('prearm')}; refusals {refusals}")
    out["arm.refusals"] = refusals
    out["arm.accepted_at_s"] = round(armed_at, 1)
    out["arm.text"] = arm_texts[0] if arm_texts else None
    out["prearm_bit.healthy_at_s"] = round(marks["prearm"], 1) if "prearm" in marks else None
    out["prearm_bit.set_when_armed"] = c.prearm_ok()
    out["gps.first_3d_fix_at_s"] = round(marks["gps3d"], 1) if "gps3d" in marks else None
    out["ekf.position_at_s"] = round(marks["ekf"], 1) if "ekf" in marks else None
    out["ekf.flags_when_armed"] = ekf_names(c.ekf.flags) if c.ekf else None
    out["ekf.flag_sets_until_armed"] = flag_sets
    out["gps.fix_when_armed"] = int(c.gps.fix_type) if c.gps else None
    st = c.sys_status
    out["sys_status.present_when_armed"] = sensor_names(st.onboard_control_sensors_present) if st else None
    out["sys_status.health_when_armed"] = sensor_names(st.onboard_control_sensors_health) if st else None
    out["sys_status.enabled_when_armed"] = sensor_names(st.onboard_control_sensors_enabled) if st else None
    c.sleep(0.3)
    out["heartbeat.status_armed"] = state_name(c.heartbeat.system_status)
    out["extended_sys_state.landed_when_armed"] = c.landed_state

    ack, texts = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)
    out["takeoff.ack"] = result_name(ack)
    t0 = c.t
    states = {c.landed_state}
    c.on_message = lambda _m: states.add(c.landed_state)
    reached = c.until(lambda: (c.altitude or 0.0) >= 1.9, 20.0)
    out["takeoff.reached_1_9m_after_s"] = round(c.t - t0, 1) if reached else None
    c.sleep(3.0)
    out["takeoff.altitude_m"] = None if c.altitude is None else round(c.altitude, 2)
    out["heartbeat.status_flying"] = state_name(c.heartbeat.system_status)
    out["extended_sys_state.landed_states_in_takeoff"] = sorted(s for s in states if s is not None)
    c.on_message = None

    ack, texts = c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    out["disarm_in_flight.ack"] = result_name(ack)
    out["disarm_in_flight.text"] = texts[0] if texts else None
    out["disarm_in_flight.still_armed"] = c.armed
    ack, _ = c.set_mode(99)
    out["invalid_mode.ack"] = result_name(ack)
    n = len(c.acks)
    c.conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
    c.until(lambda: len(c.acks) > n, 2.0)
    out["set_mode_message.ack_command"] = c.acks[n][1] if len(c.acks) > n else None

    out["param.GUID_TIMEOUT"] = c.param("GUID_TIMEOUT")
    # velocity targets north at 10 Hz for 4 s, then silence: when does the vehicle brake?
    t0 = c.t
    while c.t - t0 < 4.0:
        c.velocity(1.0, 0.0)
        c.sleep(0.1)
    out["velocity.speed_m_s"] = round(c.speed_xy, 2)
    v_last, t_last = c.speed_xy, c.t
    braked = c.until(lambda: c.speed_xy < 0.5 * v_last, 6.0)
    out["guid_timeout.brake_after_s"] = round(c.t - t_last, 2) if braked else None
    c.until(lambda: c.speed_xy < 0.1, 5.0)

    ack, texts = c.set_mode(LAND)
    out["land.ack"] = result_name(ack)
    t0 = c.t
    down = c.until(lambda: c.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 30.0)
    out["land.on_ground_after_s"] = round(c.t - t0, 1) if down else None
    t_ground = c.t
    n_texts = len(c.texts)
    disarmed = c.until(lambda: not c.armed, 20.0)
    out["land.disarm_after_on_ground_s"] = round(c.t - t_ground, 1) if disarmed and down else None
    out["land.disarmed"] = disarmed
    out["land.disarm_text"] = next((tx for _, _, tx in c.texts[n_texts:] if "isarm" in tx), None)
    c.sleep(1.5)
    out["heartbeat.status_after_land"] = state_name(c.heartbeat.system_status)
    out["heartbeat.mode_after_land"] = c.mode
    return out


# --------------------------------------------------------------------------- comparison

@dataclass(frozen=True)
class Check:
    """What one observation must be: ``same`` on both, within ``tolerance`` of each other,
    or satisfy ``expect`` on both; ``matters`` says whether a difference fails the test."""

    key: str
    matters: bool
    why: str
    tolerance: float | None = None
    expect: Callable[[Any], bool] | None = None
    same: bool = False


def _is(v: Any) -> Callable[[Any], bool]:
    return lambda x: x == v


CHECKS: tuple[Check, ...] = (
    Check("heartbeat.autopilot", True, "fc_bridge picks its ArduPilot personality from it", same=True),
    Check("heartbeat.component", True, "commands go to the heartbeat's component", same=True),
    Check("heartbeat.type", False, "the airframe (the emulator flies an octocopter)"),
    Check("heartbeat.status_at_boot", True, "MAV_STATE at the first heartbeat", same=True),
    Check("heartbeat.mode_at_boot", True, "the vehicle boots in STABILIZE", expect=_is(STABILIZE)),
    Check("heartbeat.standby_at_s", False, "autopilot time the state became STANDBY (initialised)"),
    Check("heartbeat.status_armed", True, "STANDBY while armed on the ground", expect=_is("STANDBY")),
    Check("heartbeat.status_flying", True, "ACTIVE in the air", expect=_is("ACTIVE")),
    Check("heartbeat.status_after_land", True, "back to STANDBY after the disarm", expect=_is("STANDBY")),
    Check("heartbeat.mode_after_land", True, "LAND stays the mode after touchdown", expect=_is(LAND)),
    Check("streams.first_time_s", False, "autopilot time of the first stream message the probe saw"),
    Check("set_message_interval.ack", True, "fc_bridge asks for its streams with SET_MESSAGE_INTERVAL",
          expect=_is(["ACCEPTED"])),
    Check("guided_at_boot.ack", False, "GUIDED asked for right after the first heartbeat"),
    Check("guided_at_boot.text", False, "why GUIDED was refused at boot"),
    Check("guided_at_boot.accepted_at_s", False, "autopilot time GUIDED was first accepted"),
    Check("guided_fallback.at_s", True, "the RC mode switch takes GUIDED back once after boot: fc_bridge "
          "re-asserts GUIDED before arming", expect=lambda v: v is not None),
    Check("sys_status.present", False, "the sensors it says it has"),
    Check("sys_status.enabled", False, "the sensors it says are enabled"),
    Check("sys_status.health_at_boot", False, "the sensors healthy at boot"),
    Check("sys_status.health_when_armed", False, "the sensors healthy once armable"),
    Check("sys_status.enabled_when_armed", False, "the sensors enabled once armed"),
    Check("sys_status.present_when_armed", False, "the sensors present once armed"),
    Check("prearm_bit.present", True, "MAV_SYS_STATUS_PREARM_CHECK in present: MAVSDK's is_armable reads it",
          expect=_is(True)),
    Check("prearm_bit.enabled", True, "MAV_SYS_STATUS_PREARM_CHECK in enabled", expect=_is(True)),
    Check("prearm_bit.clear_at_boot", True, "not armable at boot: the bit is clear in health", expect=_is(True)),
    Check("prearm_bit.set_when_armed", True, "armable: the bit is set in health when arming is accepted",
          expect=_is(True)),
    Check("prearm_bit.healthy_at_s", False, "autopilot time the bit was first set"),
    Check("arm_early.ack", True, "arming before the estimator is ready is refused with FAILED",
          expect=_is("FAILED")),
    Check("arm_early.text", True, "and a STATUSTEXT that says why (fc_bridge reports it)",
          expect=lambda v: isinstance(v, str) and v.startswith(("PreArm", "Arm"))),
    Check("arm.refusals", False, "the PreArm reasons seen until arming was accepted"),
    Check("arm.accepted_at_s", False, "autopilot time arming was first accepted (cold start)"),
    Check("arm.text", False, "STATUSTEXT on arming"),
    Check("gps.fix_at_boot", False, "GPS_RAW_INT fix type at boot"),
    Check("gps.first_3d_fix_at_s", False, "autopilot time of the first 3-D fix"),
    Check("gps.fix_when_armed", True, "a 3-D fix (or better) once armable: fc_bridge's gps_ok",
          expect=lambda v: v is not None and v >= 3),
    Check("ekf.flags_at_boot", False, "EKF_STATUS_REPORT flags at boot"),
    Check("ekf.flag_sets_until_armed", False, "the EKF_STATUS_REPORT flag sets until armed, in order"),
    Check("ekf.position_at_s", False, "autopilot time the EKF had an absolute position"),
    Check("ekf.flags_when_armed", True, "an absolute horizontal position once armable: fc_bridge's ekf_ok",
          expect=lambda v: v is not None and "POS_HORIZ_ABS" in v and "CONST_POS_MODE" not in v),
    Check("extended_sys_state.landed_when_armed", True, "ON_GROUND when armed on the ground",
          expect=_is(mavlink.MAV_LANDED_STATE_ON_GROUND)),
    Check("extended_sys_state.landed_states_in_takeoff", False, "landed states seen during the takeoff"),
    Check("takeoff.ack", True, "NAV_TAKEOFF in GUIDED, armed, on the ground", expect=_is("ACCEPTED")),
    Check("takeoff.reached_1_9m_after_s", False, "how long a takeoff to 2 m takes"),
    Check("takeoff.altitude_m", True, "it holds the takeoff altitude (fc_bridge's takeoff tolerance)",
          expect=lambda v: v is not None and abs(v - 2.0) <= 0.3),
    Check("disarm_in_flight.ack", True, "a disarm in the air is refused", expect=_is("FAILED")),
    Check("disarm_in_flight.still_armed", True, "and the vehicle stays armed", expect=_is(True)),
    Check("disarm_in_flight.text", False, "its STATUSTEXT"),
    Check("invalid_mode.ack", False, "DO_SET_MODE with a mode that does not exist"),
    Check("set_mode_message.ack_command", True, "a SET_MODE message gets no COMMAND_ACK (4.7): a client "
          "must read the mode from the HEARTBEAT", same=True),
    Check("param.GUID_TIMEOUT", True, "the parameter reads back as sim mode sets it", same=True),
    Check("velocity.speed_m_s", True, "a 1 m/s velocity target is flown", expect=lambda v: v is not None
          and abs(v - 1.0) <= 0.2),
    Check("guid_timeout.brake_after_s", True, "velocity targets expire after GUID_TIMEOUT and it brakes",
          tolerance=0.6, expect=lambda v: v is not None and 0.8 <= v <= 2.5),
    Check("land.ack", True, "LAND is accepted", expect=_is("ACCEPTED")),
    Check("land.on_ground_after_s", False, "the descent from 2 m"),
    Check("land.disarmed", True, "LAND disarms after touchdown", expect=_is(True)),
    Check("land.disarm_after_on_ground_s", False, "how long after ON_GROUND it disarms"),
    Check("land.disarm_text", False, "its STATUSTEXT"),
)


@dataclass(frozen=True)
class Row:
    key: str
    emulator: Any
    sitl: Any
    differs: bool
    matters: bool
    ok: bool
    why: str


def compare(emulator: dict[str, Any], sitl: dict[str, Any], checks: tuple[Check, ...] = CHECKS) -> list[Row]:
    """One row per check: the two values, whether they differ, and whether the check passes."""
    rows = []
    for ck in checks:
        a, b = emulator.get(ck.key), sitl.get(ck.key)
        if ck.tolerance is not None and isinstance(a, (int, float)) and isinstance(b, (int, float)):
            differs = abs(a - b) > ck.tolerance
        else:
            differs = a != b
        ok = True
        if ck.expect is not None:
            ok = bool(ck.expect(a)) and bool(ck.expect(b))
        if ck.same or ck.tolerance is not None:
            ok = ok and not differs
        rows.append(Row(ck.key, a, b, differs, ck.matters, ok or not ck.matters, ck.why))
    return rows


def _cell(v: Any) -> str:
    text = json.dumps(v) if not isinstance(v, str) else v
    return text.replace("|", "/")


def table(rows: list[Row]) -> str:
    """The comparison as a Markdown table."""
    lines = ["| check | emulator | ArduCopter SITL | differs | matters | verdict | what |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "ok" if r.ok else "FAIL"
        lines.append(f"| {r.key} | {_cell(r.emulator)} | {_cell(r.sitl)} | {'yes' if r.differs else ''} | "
                     f"{'yes' if r.matters else ''} | {verdict} | {r.why} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- running both

def listen() -> tuple[Any, int]:
    """A pymavlink client listening on a free UDP port of 127.0.0.1 (the autopilot's target)."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    return conn, conn.port.getsockname()[1]


def probe_emulator(scenario: str = "paper-truck", time_scale: float = 4.0,
                   say: Callable[[str], None] = print) -> dict[str, Any]:
    """The probe against the emulated ArduCopter as sim mode runs it (its settings' defaults)."""
    from zenav.sim.autopilot import AutopilotConfig
    from zenav.sim.runner import RunnerConfig, make_runner
    from zenav.sim.settings import SimSettings
    conn, port = listen()
    runner = make_runner(scenario, 0, autopilot=AutopilotConfig(target=("127.0.0.1", port),
                                                                 params=SimSettings().params()),
                         runner=RunnerConfig(time_scale=time_scale))
    try:
        runner.start()
        return probe(conn, say=say)
    finally:
        runner.close()
        conn.close()


def probe_sitl(binary: str, scenario: str = "paper-truck", speedup: float = 4.0,
               say: Callable[[str], None] = print) -> dict[str, Any]:
    """The probe against ArduCopter SITL flying in the pybullet world (zenav.sim.sitl)."""
    from zenav.sim.settings import SimSettings
    from zenav.sim.sitl import SitlConfig, make_sitl_runner
    from zenav.sim.world import load_world
    conn, port = listen()
    cfg = SitlConfig(binary=binary, speedup=speedup, mavlink_target=("127.0.0.1", port),
                     params=SimSettings().params())
    runner = make_sitl_runner(load_world(scenario, seed=0), 0, cfg)
    try:
        runner.start()
        return probe(conn, say=say)
    finally:
        runner.close()
        conn.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zenav.sim.conformance", description=__doc__.split("\n\n")[0])
    p.add_argument("--sitl", help="the ArduCopter SITL binary; without it only the emulator is probed")
    p.add_argument("--speedup", type=float, default=4.0, help="both autopilots' time scale")
    p.add_argument("--out", help="write the observations (JSON) and the table (Markdown) here, as OUT.json / OUT.md")
    a = p.parse_args(argv)
    print("probing the emulated ArduCopter", flush=True)
    emu = probe_emulator(time_scale=a.speedup)
    sitl: dict[str, Any] = {}
    if a.sitl:
        print("probing ArduCopter SITL", flush=True)
        sitl = probe_sitl(a.sitl, speedup=a.speedup)
    rows = compare(emu, sitl)
    text = table(rows)
    print(text)
    if a.out:
        Path(a.out + ".json").write_text(json.dumps({"emulator": emu, "sitl": sitl}, indent=2))
        Path(a.out + ".md").write_text(text + "\n")
    return 0 if all(r.ok for r in rows) or not a.sitl else 1


if __name__ == "__main__":
    sys.exit(main())
