"""Emulated autopilot speaking MAVLink 2 over real UDP (pymavlink), ArduCopter or PX4.

It plays the flight controller at its hardware interface so that ``fc_bridge`` (or any
plain pymavlink script written for ArduCopter SITL) talks to it unchanged:

* UDP like SITL's ``--serial0 udpclient:127.0.0.1:14550``: it sends to a target address
  (default 127.0.0.1:14550; a client listens with ``udpin:127.0.0.1:14550``) from an
  ephemeral port and also answers every peer that sent it a valid message.
* ArduCopter personality: HEARTBEAT (autopilot ARDUPILOTMEGA), modes STABILIZE 0,
  ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17; arming refused with a
  STATUSTEXT until the EKF is ready, and SYS_STATUS's pre-arm-check bit healthy from then on;
  the boot-time fall-back to STABILIZE when RC comes up (checked against ArduCopter 4.7 SITL:
  zenav.sim.conformance, docs/autopilots.md);
  NAV_TAKEOFF in GUIDED; SET_POSITION_TARGET_LOCAL_NED (position / velocity / yaw /
  yaw-rate masks; LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED); GUID_TIMEOUT;
  LAND with auto-disarm; SET_MODE and MAV_CMD_DO_SET_MODE; a minimal PARAM protocol.
* PX4 personality: HEARTBEAT autopilot PX4 with ``custom_mode = main << 16 | sub << 24``,
  OFFBOARD (main 6) only with a setpoint stream at > 2 Hz running for > 1 s, offboard loss
  after COM_OF_LOSS_T triggering COM_OBL_RC_ACT, AUTO.TAKEOFF/LAND/LOITER/RTL.
* MAVLink 2 signing: with a key every outgoing message is signed and unsigned or badly
  signed incoming messages are dropped (and counted).

Frames: MAVLink LOCAL_NED is x north, y east, z down, with its origin at the vehicle's
start (the "EKF origin"); the simulator works in ENU.  All timers run on simulation time,
so the emulator keeps its behaviour under a time-scaled runner.
"""

from __future__ import annotations

import enum
import logging
import math
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from zenav.sim.control import ControlLimits, Setpoint, wrap_pi
from zenav.sim.settings import Personality, SimSettings
from zenav.sim.simulator import MotorState, Truth, VehicleCommand

log = logging.getLogger("zenav.sim.autopilot")

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_MAGIC = 21196
SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink signing timestamps count 10 us from here

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED
_POS_BITS, _VEL_BITS, _ACC_BITS = 0b111, 0b111 << 3, 0b111 << 6
_YAW_IGNORE, _YAW_RATE_IGNORE = 1 << 10, 1 << 11

ARDUCOPTER_MODES: dict[str, int] = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                                    "RTL": 6, "LAND": 9, "BRAKE": 17}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode encoding."""
    return (main << 16) | (sub << 24)


PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "AUTO.READY": (4, 1), "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4), "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6),
    "ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0)}

#: COM_OBL_RC_ACT values -> the PX4 mode entered on offboard loss (None: disarm).
PX4_OFFBOARD_LOSS_ACTION: dict[int, str | None] = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "AUTO.RTL",
                                                    4: "AUTO.LAND", 5: "AUTO.LOITER", 6: None, 7: None}


class Behaviour(enum.Enum):
    """What a flight mode makes the vehicle do."""

    MANUAL = "manual"     # no pilot input in the simulator: throttle low (idle)
    HOLD = "hold"         # hold position (LOITER, BRAKE, ALT_HOLD, POSCTL, AUTO.LOITER, ...)
    GUIDED = "guided"     # follow external setpoints (GUIDED, OFFBOARD)
    TAKEOFF = "takeoff"   # PX4 AUTO.TAKEOFF
    LAND = "land"
    RTL = "rtl"
    NONE = "none"         # a mode we do not emulate (AUTO without mission)


_BEHAVIOUR = {"STABILIZE": Behaviour.MANUAL, "ALT_HOLD": Behaviour.HOLD, "AUTO": Behaviour.NONE,
              "GUIDED": Behaviour.GUIDED, "LOITER": Behaviour.HOLD, "RTL": Behaviour.RTL, "LAND": Behaviour.LAND,
              "BRAKE": Behaviour.HOLD, "MANUAL": Behaviour.MANUAL, "ALTCTL": Behaviour.HOLD,
              "POSCTL": Behaviour.HOLD, "AUTO.READY": Behaviour.HOLD, "AUTO.TAKEOFF": Behaviour.TAKEOFF,
              "AUTO.LOITER": Behaviour.HOLD, "AUTO.MISSION": Behaviour.NONE, "AUTO.RTL": Behaviour.RTL,
              "AUTO.LAND": Behaviour.LAND, "ACRO": Behaviour.MANUAL, "OFFBOARD": Behaviour.GUIDED,
              "STABILIZED": Behaviour.HOLD}


@dataclass
class Param:
    """One parameter: value, MAV_PARAM_TYPE, and the accepted range (values are clamped)."""

    value: float
    type: int = mavlink.MAV_PARAM_TYPE_REAL32
    lo: float = -math.inf
    hi: float = math.inf


def arducopter_params() -> dict[str, Param]:
    r32, i8, i16, i32 = (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT8,
                         mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_INT32)
    return {"SYSID_THISMAV": Param(1, i16, 1, 255), "FRAME_CLASS": Param(3, i8, 0, 20),
            "GUID_TIMEOUT": Param(3.0, r32, 0.1, 5.0), "WPNAV_SPEED": Param(500, r32, 10, 2000),
            "WPNAV_SPEED_UP": Param(250, r32, 10, 1000), "WPNAV_SPEED_DN": Param(150, r32, 10, 500),
            "WPNAV_ACCEL": Param(250, r32, 50, 500), "LAND_SPEED": Param(50, i16, 30, 200),
            "PILOT_TKOFF_ALT": Param(0, r32, 0, 1000), "RTL_ALT": Param(1500, i32, 200, 300000),
            "DISARM_DELAY": Param(10, i8, 0, 127), "ANGLE_MAX": Param(3000, i16, 1000, 8000)}


def px4_params() -> dict[str, Param]:
    r32, i32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
    return {"MAV_SYS_ID": Param(1, i32, 1, 250), "COM_OF_LOSS_T": Param(1.0, r32, 0.0, 60.0),
            "COM_OBL_RC_ACT": Param(0, i32, 0, 7), "COM_DISARM_LAND": Param(2.0, r32, -1.0, 20.0),
            "COM_DISARM_PRFLT": Param(10.0, r32, -1.0, 20.0), "MIS_TAKEOFF_ALT": Param(2.5, r32, 0.0, 80.0),
            "MPC_TKO_SPEED": Param(1.5, r32, 1.0, 5.0), "MPC_XY_VEL_MAX": Param(12.0, r32, 0.0, 20.0),
            "MPC_Z_VEL_MAX_UP": Param(3.0, r32, 0.5, 8.0), "MPC_Z_VEL_MAX_DN": Param(1.5, r32, 0.5, 4.0),
            "MPC_ACC_HOR": Param(3.0, r32, 2.0, 15.0), "MPC_LAND_SPEED": Param(0.7, r32, 0.6, 2.0),
            "MPC_TILTMAX_AIR": Param(45.0, r32, 20.0, 89.0), "RTL_RETURN_ALT": Param(30.0, r32, 0.0, 150.0)}


@dataclass(frozen=True)
class AutopilotConfig:
    """Emulator settings.  Delays default to realistic-but-short values; tests shorten them."""

    personality: Personality = Personality(SimSettings.personality)
    system_id: int = 1
    component_id: int = 1
    mav_type: int = mavlink.MAV_TYPE_OCTOROTOR
    target: tuple[str, int] = SimSettings.mavlink_target   # where telemetry goes (SITL udpclient)
    bind: tuple[str, int] = SimSettings.mavlink_bind       # local address (port 0: ephemeral)
    signing_key: bytes | None = None                  # 32 bytes; None: no signing
    ekf_ready_s: float = SimSettings.ekf_ready_s   # arming is refused before this (real cold start: ~40 s)
    position_ready_s: float = 1.0  # modes needing a position (GUIDED, LOITER, ...) refused before this
    #                                (PX4; ArduCopter takes any mode while disarmed, as ArduCopter 4.7 SITL does)
    boot_s: float = 1.9            # ArduCopter: HEARTBEAT state BOOT until "ArduPilot Ready" (4.7 SITL: 1.9 s)
    rc_fallback_s: float | None = 2.1  # ArduCopter: at this time the RC mode switch (STABILIZE) wins (SITL: 2.1 s)
    #: ArduCopter: GPS_RAW_INT has a 3-D fix after this fraction of ``ekf_ready_s`` (4.7 SITL: the fix
    #: at 9.6 s, the EKF using GPS at 41 s)
    gps_fix_fraction: float = 0.25
    prearm_text_period_s: float = 30.0  # ArduCopter: "PreArm: ..." while not armable, this often
    land_detect_s: float = 1.0     # on the ground this long = landed
    land_disarm_s: float = 1.0     # ArduCopter LAND: disarm this long after landing is detected
    takeoff_tolerance: float = 0.1  # m: takeoff complete within this of the target altitude
    #: parameter values loaded at boot over the personality's defaults (a param file, as a
    #: real Pixhawk keeps them); unknown names are refused, values are clamped to the range
    params: dict[str, float] = field(default_factory=dict)
    #: streams at boot; EKF_STATUS is the personality's estimator report (ArduPilot
    #: EKF_STATUS_REPORT, PX4 ESTIMATOR_STATUS), both with ArduPilot's/PX4's bit meanings
    rates_hz: dict[str, float] = field(default_factory=lambda: {
        "HEARTBEAT": 1.0, "SYS_STATUS": 2.0, "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 10.0,
        "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 2.0, "EKF_STATUS": 2.0})

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key has exactly 32 bytes")
        if not (1 <= self.system_id <= 255 and 0 <= self.component_id <= 255):
            raise ValueError("system_id must be 1-255 and component_id 0-255")
        for name in ("ekf_ready_s", "position_ready_s", "boot_s", "land_detect_s", "land_disarm_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be finite and >= 0")


@dataclass
class LinkStats:
    """Counters of the UDP link (bad input is counted, never raised)."""

    rx_messages: int = 0
    rx_bad: int = 0
    rx_unsigned_rejected: int = 0  # unsigned or wrongly signed while signing is required
    tx_messages: int = 0
    tx_errors: int = 0
    ignored: int = 0  # well-formed but not for us / invalid content


class UdpLink:
    """Non-blocking MAVLink 2 UDP endpoint: one encoder (optionally signing) writing to the
    target and to every peer heard from; one parser (with signature check) per peer."""

    MAX_PEERS = 8

    def __init__(self, target: tuple[str, int], bind: tuple[str, int], system_id: int, component_id: int,
                 signing_key: bytes | None = None) -> None:
        self.target = target
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self._key = signing_key
        self._enc = mavlink.MAVLink(self, system_id, component_id)
        self._enc.robust_parsing = True
        if signing_key is not None:
            self._setup_signing(self._enc)
            self._enc.signing.sign_outgoing = True
        self._peers: dict[tuple[str, int], mavlink.MAVLink] = {}
        self.stats = LinkStats()

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) the link sends from and listens on."""
        return self._sock.getsockname()

    @property
    def mav(self) -> mavlink.MAVLink:
        """Encoder used to build messages (``link.mav.heartbeat_encode(...)``)."""
        return self._enc

    def _setup_signing(self, m: mavlink.MAVLink) -> None:
        m.signing.secret_key = self._key
        m.signing.link_id = 0
        m.signing.timestamp = int((max(time.time(), SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)
        # unsigned or badly signed -> refused ("Invalid signature"), dropped and counted
        m.signing.allow_unsigned_callback = lambda _mav, _msg_id: False

    def write(self, buf: bytes) -> None:  # called by pymavlink's encoder
        for dest in {self.target, *self._peers}:
            try:
                self._sock.sendto(buf, dest)
            except OSError:
                self.stats.tx_errors += 1

    def send(self, msg: Any) -> None:
        self._enc.send(msg)
        self.stats.tx_messages += 1

    def receive(self) -> list[Any]:
        """All complete, valid messages waiting on the socket."""
        out: list[Any] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ECONNREFUSED from an ICMP port-unreachable: nobody at the target yet
                continue
            parser = self._peers.get(addr) or self._new_parser()
            before = parser.signing.reject_count
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - malformed datagrams are counted, never fatal
                self.stats.rx_bad += 1
                continue
            self.stats.rx_unsigned_rejected += parser.signing.reject_count - before
            good = [m for m in msgs if m.get_type() != "BAD_DATA"]
            self.stats.rx_bad += len(msgs) - len(good)
            if good and addr not in self._peers and len(self._peers) < self.MAX_PEERS:
                self._peers[addr] = parser
            self.stats.rx_messages += len(good)
            out.extend(good)

    def _new_parser(self) -> mavlink.MAVLink:
        p = mavlink.MAVLink(None, 0, 0)
        p.robust_parsing = True
        if self._key is not None:
            self._setup_signing(p)
        return p

    def close(self) -> None:
        self._sock.close()


# --------------------------------------------------------------------------- frames


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v: np.ndarray) -> np.ndarray:
    return np.array([v[1], v[0], -v[2]])


def yaw_enu_to_ned(yaw: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw)


def yaw_ned_to_enu(yaw: float) -> float:
    return wrap_pi(math.pi / 2.0 - yaw)


@dataclass
class _Guided:
    """The external target in GUIDED/OFFBOARD (ENU, absolute)."""

    setpoint: Setpoint = field(default_factory=Setpoint.hold)
    stamp: float = -math.inf
    expires: bool = False   # velocity / yaw-rate targets expire (GUID_TIMEOUT)


class EmulatedAutopilot:
    """The autopilot state machine plus its MAVLink link.

    Drive it from the simulation loop::

        cmd = ap.process(sim.time, truth)   # read MAVLink, run modes -> VehicleCommand
        sim.command(cmd); truth = sim.step(dt)
        ap.send_telemetry(sim.time, truth)
    """

    def __init__(self, home: np.ndarray, origin_lla: tuple[float, float, float],
                 config: AutopilotConfig | None = None) -> None:
        """``home``: ENU position (3,) of the vehicle's centre of mass at rest on its start
        (origin of LOCAL_NED; GLOBAL_POSITION_INT altitudes are relative to it);
        ``origin_lla``: latitude, longitude (deg) and altitude AMSL (m) of the world ENU origin."""
        self.config = config or AutopilotConfig()
        self.px4 = self.config.personality is Personality.PX4
        self.home = np.asarray(home, dtype=float)
        if self.home.shape != (3,) or not np.all(np.isfinite(self.home)):
            raise ValueError(f"home must be a finite ENU point (3,), got {home!r}")
        self._origin = origin_lla
        self.params = px4_params() if self.px4 else arducopter_params()
        for name, value in self.config.params.items():
            if name not in self.params:
                raise ValueError(f"autopilot parameter {name!r} is not one of this personality's")
            p = self.params[name]
            p.value = min(max(float(value), p.lo), p.hi)
        self._param_names = list(self.params)
        self.link = UdpLink(self.config.target, self.config.bind, self.config.system_id,
                            self.config.component_id, self.config.signing_key)
        self.mode = "AUTO.LOITER" if self.px4 else "STABILIZE"
        self.armed = False
        self.landed = True
        self._now = 0.0
        self._truth: Truth | None = None
        self._ground_since: float | None = 0.0
        self._landed_at: float | None = 0.0
        self._armed_at = -math.inf
        self._took_off = False
        self._takeoff_z: float | None = None      # ENU z target of a takeoff in progress
        self._takeoff_xy = self.home[:2].copy()
        self._takeoff_yaw = 0.0
        self._px4_tko_alt: float | None = None    # PX4 takeoff altitude above home from NAV_TAKEOFF
        self._rtl_z = self.home[2]
        self._guided = _Guided()
        self._hold_sp = Setpoint.hold()
        self._rtl_phase = 0
        self._mode_set_at: float | None = None
        self._rc_fallback_done = False
        self._next_prearm_text = self.config.prearm_text_period_s
        self._sp_times: list[float] = []          # PX4: stamps of recent setpoints
        self._stream_start: float | None = None
        self._next_send: dict[str, float] = {name: 0.0 for name in self.config.rates_hz}
        self._intervals: dict[str, float] = {n: 1.0 / r for n, r in self.config.rates_hz.items() if r > 0}
        self._param_queue: list[int] = []
        self._handlers: dict[str, Callable[[Any], None]] = {
            "COMMAND_LONG": self._on_command, "COMMAND_INT": self._on_command, "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target, "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read, "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync, "REQUEST_DATA_STREAM": self._on_request_data_stream}
        log.info("MAVLink 2 (%s) on udp %s:%d, sending to %s:%d (connect with udpin:%s:%d)%s",
                 self.config.personality.value, *self.link.address, *self.config.target, *self.config.target,
                 ", signing required" if self.config.signing_key else "")

    # ------------------------------------------------------------------ public

    @property
    def address(self) -> tuple[str, int]:
        return self.link.address

    @property
    def custom_mode(self) -> int:
        if self.px4:
            return px4_custom_mode(*PX4_MODES[self.mode])
        return ARDUCOPTER_MODES[self.mode]

    @property
    def ekf_ready(self) -> bool:
        return self._now >= self.config.ekf_ready_s

    @property
    def gps_fix(self) -> bool:
        """A 3-D GPS fix: before the EKF uses it on ArduCopter (it checks the GPS for a while
        first), with the EKF on PX4."""
        return self.ekf_ready or (not self.px4 and self._now >= self.config.gps_fix_fraction * self.config.ekf_ready_s)

    def _arm_refusal(self) -> str:
        """What ArduCopter says while the estimator is not ready (4.7 SITL, in this order)."""
        return "AHRS: waiting for home" if not self.gps_fix else "Need Position Estimate"

    def process(self, now: float, truth: Truth) -> VehicleCommand:
        """Handle incoming MAVLink, run mode logic and detectors; return the airframe command."""
        self._now, self._truth = now, truth
        for msg in self.link.receive():
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                continue
            try:
                handler(msg)
            except (ValueError, TypeError, KeyError, OverflowError) as exc:  # bad content: count, go on
                self.link.stats.ignored += 1
                log.warning("ignored %s: %s", msg.get_type(), exc)
        self._rc_fallback()
        self._prearm_report()
        self._land_detector(truth)
        self._auto_disarm()
        if self.px4:
            self._px4_offboard_loss()
        return self._vehicle_command(truth)

    def send_telemetry(self, now: float, truth: Truth) -> None:
        """Send every stream that is due (rates in simulation time), and pending PARAM_VALUEs."""
        self._now, self._truth = now, truth
        for name, interval in self._intervals.items():
            if now + 1e-9 >= self._next_send.get(name, 0.0):
                self._next_send[name] = max(self._next_send.get(name, 0.0) + interval, now)
                self.link.send(self._telemetry(name, truth))
        for _ in range(min(len(self._param_queue), 20)):  # paced like a real autopilot
            self._send_param(self._param_queue.pop(0))

    def close(self) -> None:
        self.link.close()

    # Scripted control, equivalent to the MAVLink commands (benchmarks, scripted scenarios).
    # Call from the thread that runs process(); each returns the MAV_RESULT it would ACK.

    def set_mode(self, name: str) -> int:
        """Like MAV_CMD_DO_SET_MODE with the personality's mode ``name``."""
        if self.px4:
            if name not in PX4_MODES:
                return DENIED
            return self._request_mode(1, *PX4_MODES[name])
        if name not in ARDUCOPTER_MODES:
            return UNSUPPORTED
        return self._request_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_MODES[name])

    def arm(self, force: bool = False) -> int:
        """Like MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (param2 = 21196 when ``force``)."""
        return self._arm(force)

    def takeoff(self, altitude: float) -> int:
        """Like MAV_CMD_NAV_TAKEOFF with param7 = ``altitude`` (m above home; PX4: AMSL)."""
        return self._cmd_takeoff(altitude)

    def guide(self, setpoint: Setpoint) -> bool:
        """Like SET_POSITION_TARGET_LOCAL_NED, but with an ENU world-frame ``setpoint``.
        Velocity/yaw-rate targets expire after GUID_TIMEOUT as over MAVLink.  Returns False
        (and does nothing) unless in GUIDED/OFFBOARD and airborne."""
        if _BEHAVIOUR[self.mode] is not Behaviour.GUIDED or self.landed:
            return False
        self._takeoff_z = None
        self._guided = _Guided(setpoint, self._now, expires=not all(math.isfinite(v) for v in setpoint.position))
        return True

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        log.info("STATUSTEXT %s", text)
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ modes

    def _set_mode(self, name: str, reason: str = "") -> None:
        self._mode_set_at = self._now
        if name == self.mode:  # re-asserting the current mode changes nothing (as in ArduPilot)
            return
        log.info("mode %s -> %s %s", self.mode, name, reason)
        self.mode = name
        self._hold_sp = Setpoint.hold()
        self._rtl_phase = 0
        if _BEHAVIOUR[name] is Behaviour.GUIDED and not self.px4:
            self._guided = _Guided()  # entering GUIDED: hold at the stopping point
        if _BEHAVIOUR[name] is not Behaviour.TAKEOFF:  # leaving the mode a takeoff belongs to ends it
            self._takeoff_z = None

    def _mode_change_result(self, name: str) -> int:
        """Whether the autopilot would accept switching to ``name`` now."""
        behaviour = _BEHAVIOUR[name]
        if behaviour is Behaviour.NONE:
            self.statustext(f"Flight mode change failed: {name} needs a mission", mavlink.MAV_SEVERITY_WARNING)
            return FAILED if not self.px4 else DENIED
        needs_position = behaviour in (Behaviour.GUIDED, Behaviour.HOLD, Behaviour.RTL, Behaviour.TAKEOFF)
        if not self.px4 and not self.armed:
            return ACCEPTED            # ArduCopter: any mode while disarmed (it checks them on arming)
        if needs_position and (self._now < self.config.position_ready_s or (not self.px4 and not self.ekf_ready)):
            self.statustext("Flight mode change failed: need position estimate", mavlink.MAV_SEVERITY_WARNING)
            return FAILED if not self.px4 else TEMPORARILY_REJECTED
        if self.px4 and name == "OFFBOARD" and not self._px4_stream_ok():
            self.statustext("Switching to Offboard is currently not available", mavlink.MAV_SEVERITY_CRITICAL)
            return TEMPORARILY_REJECTED
        return ACCEPTED

    def _mode_from_numbers(self, base_mode: int, custom: int, sub: int = 0) -> str | None:
        if self.px4:
            if custom >= 1 << 16:  # SET_MODE carries the packed custom_mode
                custom, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
            for name, (m, s) in PX4_MODES.items():
                if m == custom and (s == sub or (m != 4 and sub == 0)):
                    return name
            return None
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        for name, number in ARDUCOPTER_MODES.items():
            if number == custom:
                return name
        return None

    def _request_mode(self, base_mode: int, custom: int, sub: int = 0) -> int:
        name = self._mode_from_numbers(base_mode, custom, sub)
        if name is None:
            return FAILED if not self.px4 else DENIED   # ArduCopter 4.7: FAILED for a mode it does not have
        result = self._mode_change_result(name)
        if result == ACCEPTED:
            self._set_mode(name, "(commanded)")
        return result

    def _prearm_report(self) -> None:
        """ArduCopter repeats its failing pre-arm check as "PreArm: ..." every 30 s while disarmed."""
        period = self.config.prearm_text_period_s
        if self.px4 or self.armed or self.ekf_ready or period <= 0 or self._now < self._next_prearm_text:
            return
        self._next_prearm_text = self._now + period
        if self._now >= self.config.boot_s:
            self.statustext(f"PreArm: {self._arm_refusal()}", mavlink.MAV_SEVERITY_CRITICAL)

    def _rc_fallback(self) -> None:
        """ArduCopter just after boot: when RC comes up, the mode switch position (STABILIZE)
        replaces a mode set before it, once, if the vehicle is still disarmed."""
        fb = self.config.rc_fallback_s
        if self.px4 or fb is None or self._rc_fallback_done or self._now < fb:
            return
        self._rc_fallback_done = True
        if not self.armed and self._mode_set_at is not None and self.mode != "STABILIZE":
            self._set_mode("STABILIZE", "(RC mode switch)")

    # ------------------------------------------------------------------ arming

    def _arm(self, force: bool) -> int:
        if self.armed:
            return ACCEPTED
        if not force:
            if not self.ekf_ready:
                self.statustext(f"Arm: {self._arm_refusal()}" if not self.px4 else
                                "Preflight Fail: ekf2 missing data", mavlink.MAV_SEVERITY_CRITICAL)
                return FAILED if not self.px4 else DENIED
            behaviour = _BEHAVIOUR[self.mode]
            if behaviour in (Behaviour.LAND, Behaviour.RTL, Behaviour.NONE) or self.mode == "BRAKE":
                self.statustext("Arm: Mode not armable", mavlink.MAV_SEVERITY_CRITICAL)
                return FAILED if not self.px4 else DENIED
            if self.px4 and self.mode == "OFFBOARD" and not self._px4_stream_ok():
                self.statustext("Arming denied: offboard signal lost", mavlink.MAV_SEVERITY_CRITICAL)
                return DENIED
        self.armed = True
        self._armed_at = self._now
        self._took_off = False
        self.statustext("Arming motors" if not self.px4 else "Armed by external command")
        return ACCEPTED

    def _disarm(self, force: bool, reason: str = "") -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed:
            if self.px4:     # ArduCopter 4.7 refuses a disarm in the air without a STATUSTEXT
                self.statustext("Disarming denied: not landed", mavlink.MAV_SEVERITY_WARNING)
            return FAILED if not self.px4 else DENIED
        self.armed = False
        self._takeoff_z = None
        log.info("disarmed%s", f" ({reason})" if reason else "")
        self.statustext("Disarming motors" if not self.px4 else
                        f"Disarming motors{(' (' + reason + ')') if reason else ''}")
        return ACCEPTED

    def _auto_disarm(self) -> None:
        if not self.armed or not self.landed or self._landed_at is None:
            return
        landed_for = self._now - self._landed_at
        if self.px4:
            delay = self.params["COM_DISARM_LAND"].value if self._took_off else self.params["COM_DISARM_PRFLT"].value
            if delay > 0 and landed_for >= delay and self._takeoff_z is None and self._now - self._armed_at >= delay:
                self._disarm(True, "auto disarm")
            return
        if _BEHAVIOUR[self.mode] in (Behaviour.LAND, Behaviour.RTL) and self._took_off:
            if landed_for >= self.config.land_disarm_s:
                self._disarm(True, "landed")
            return
        delay = self.params["DISARM_DELAY"].value
        if delay > 0 and self._takeoff_z is None and min(landed_for, self._now - self._armed_at) >= delay:
            self._disarm(True, "DISARM_DELAY")

    def _land_detector(self, truth: Truth) -> None:
        if truth.on_ground and abs(truth.velocity[2]) < 0.3:
            if self._ground_since is None:
                self._ground_since = self._now
            if not self.landed and self._now - self._ground_since >= self.config.land_detect_s:
                self.landed, self._landed_at = True, self._now
                log.info("landed at t=%.2f", self._now)
        else:
            self._ground_since = None
            if self.landed and (truth.position[2] - self.home[2] > 0.2 or not truth.on_ground) and self.armed:
                self.landed, self._landed_at = False, None
                self._took_off = True

    # ------------------------------------------------------------------ the airframe command

    def _limits(self) -> ControlLimits:
        p = self.params
        if self.px4:
            return ControlLimits(speed_xy=p["MPC_XY_VEL_MAX"].value, speed_up=p["MPC_Z_VEL_MAX_UP"].value,
                                 speed_down=p["MPC_Z_VEL_MAX_DN"].value, accel_xy=p["MPC_ACC_HOR"].value,
                                 max_tilt=math.radians(min(p["MPC_TILTMAX_AIR"].value, 35.0)))
        return ControlLimits(speed_xy=p["WPNAV_SPEED"].value / 100.0, speed_up=p["WPNAV_SPEED_UP"].value / 100.0,
                             speed_down=p["WPNAV_SPEED_DN"].value / 100.0, accel_xy=p["WPNAV_ACCEL"].value / 100.0,
                             max_tilt=math.radians(p["ANGLE_MAX"].value / 100.0))

    def _vehicle_command(self, truth: Truth) -> VehicleCommand:
        if not self.armed:
            return VehicleCommand(MotorState.OFF)
        behaviour = _BEHAVIOUR[self.mode]
        limits = self._limits()
        if behaviour is Behaviour.TAKEOFF and self._takeoff_z is None and self.landed:
            self._start_takeoff(self._px4_takeoff_alt())
        if self.landed and self._takeoff_z is None:
            if self.px4 and behaviour is Behaviour.GUIDED and self._wants_climb(self._guided.setpoint):
                return VehicleCommand(MotorState.ACTIVE, self._guided.setpoint, limits)  # offboard lift-off
            return VehicleCommand(MotorState.IDLE, limits=limits)
        if behaviour is Behaviour.MANUAL:
            return VehicleCommand(MotorState.IDLE, limits=limits)  # no pilot: throttle at minimum
        if self._takeoff_z is not None:
            return self._takeoff_command(truth, limits)
        if behaviour is Behaviour.GUIDED:
            return VehicleCommand(MotorState.ACTIVE, self._guided_setpoint(), limits)
        if behaviour is Behaviour.LAND:
            return VehicleCommand(MotorState.ACTIVE, self._land_setpoint(truth), limits)
        if behaviour is Behaviour.RTL:
            return VehicleCommand(MotorState.ACTIVE, self._rtl_setpoint(truth), limits)
        return VehicleCommand(MotorState.ACTIVE, self._hold_sp, limits)

    def _wants_climb(self, sp: Setpoint) -> bool:
        return (math.isfinite(sp.position[2]) and sp.position[2] > self.home[2] + 0.3) or (
            math.isfinite(sp.velocity[2]) and sp.velocity[2] > 0.1)

    def _start_takeoff(self, altitude: float) -> None:
        self._takeoff_z = self.home[2] + altitude
        self._takeoff_xy = self._truth.position[:2].copy() if self._truth is not None else self.home[:2].copy()
        self._takeoff_yaw = self._truth.yaw if self._truth is not None else 0.0
        self.landed, self._landed_at, self._ground_since = False, None, None
        self._took_off = True

    def _takeoff_command(self, truth: Truth, limits: ControlLimits) -> VehicleCommand:
        assert self._takeoff_z is not None
        if self.px4:
            limits = replace(limits, speed_up=self.params["MPC_TKO_SPEED"].value)
        sp = Setpoint(position=(self._takeoff_xy[0], self._takeoff_xy[1], self._takeoff_z), yaw=self._takeoff_yaw)
        if abs(truth.position[2] - self._takeoff_z) <= self.config.takeoff_tolerance:
            self._takeoff_z = None
            if self.px4:
                self._set_mode("AUTO.LOITER", "(takeoff complete)")
                self._hold_sp = sp
            else:
                self._guided = _Guided(sp, self._now, expires=False)
        return VehicleCommand(MotorState.ACTIVE, sp, limits)

    def _guided_setpoint(self) -> Setpoint:
        g = self._guided
        if not self.px4 and g.expires and self._now - g.stamp > self.params["GUID_TIMEOUT"].value:
            # GUID_TIMEOUT: velocity and yaw-rate targets expire; the vehicle stops and holds
            self._guided = _Guided()
            return Setpoint.hold()
        return g.setpoint

    def _land_setpoint(self, truth: Truth) -> Setpoint:
        if self.px4:
            speed = self.params["MPC_LAND_SPEED"].value
        elif truth.position[2] - self.home[2] > 10.0:  # ArduCopter: WPNAV_SPEED_DN above LAND_ALT_LOW
            speed = self.params["WPNAV_SPEED_DN"].value / 100.0
        else:
            speed = self.params["LAND_SPEED"].value / 100.0
        return Setpoint(velocity=(math.nan, math.nan, -speed))

    def _rtl_setpoint(self, truth: Truth) -> Setpoint:
        alt = self.params["RTL_RETURN_ALT"].value if self.px4 else self.params["RTL_ALT"].value / 100.0
        z_rtl = max(self.home[2] + alt, truth.position[2])
        dist = float(np.linalg.norm(truth.position[:2] - self.home[:2]))
        if self._rtl_phase == 0:
            self._rtl_z = z_rtl
            self._rtl_phase = 1
        if self._rtl_phase == 1:
            if abs(truth.position[2] - self._rtl_z) < 0.3:
                self._rtl_phase = 2
            return Setpoint(position=(math.nan, math.nan, self._rtl_z))
        if self._rtl_phase == 2:
            if dist < 0.5 and float(np.linalg.norm(truth.velocity[:2])) < 0.3:
                self._rtl_phase = 3
            return Setpoint(position=(self.home[0], self.home[1], self._rtl_z))
        return self._land_setpoint(truth)

    # ------------------------------------------------------------------ PX4 offboard rules

    def _px4_stream_ok(self) -> bool:
        """Setpoints arriving at > 2 Hz for more than 1 s."""
        if not self._sp_times or self._now - self._sp_times[-1] > 0.5 or self._stream_start is None:
            return False
        return self._now - self._stream_start > 1.0

    def _px4_offboard_loss(self) -> None:
        if self.mode != "OFFBOARD" or not self.armed:
            return
        last = self._sp_times[-1] if self._sp_times else -math.inf
        if self._now - last <= self.params["COM_OF_LOSS_T"].value:
            return
        action = int(self.params["COM_OBL_RC_ACT"].value)
        target = PX4_OFFBOARD_LOSS_ACTION.get(action, "POSCTL")
        self.statustext("Failsafe: offboard control lost", mavlink.MAV_SEVERITY_CRITICAL)
        if target is None:
            self._set_mode("AUTO.LOITER", "(offboard loss: disarm)")
            self._disarm(True, "offboard loss")
        else:
            self._set_mode(target, "(offboard loss)")

    def _px4_takeoff_alt(self) -> float:
        alt = self._px4_tko_alt
        return alt if alt is not None else self.params["MIS_TAKEOFF_ALT"].value

    # ------------------------------------------------------------------ message handlers

    def _for_us(self, msg: Any) -> bool:
        ts, tc = getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)
        ok = ts in (0, self.config.system_id) and tc in (0, self.config.component_id)
        if not ok:
            self.link.stats.ignored += 1
        return ok

    def _ack(self, command: int, result: int, msg: Any) -> None:
        self.link.send(self.link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                        msg.get_srcComponent()))

    def _on_command(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        c = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        result = self._run_command(c, p, msg)
        if result is not None:
            self._ack(c, result, msg)

    def _run_command(self, c: int, p: list[float], msg: Any) -> int | None:
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1:
                return self._arm(force)
            if p[0] == 0:
                return self._disarm(force)
            return DENIED
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            return self._request_mode(int(p[0]), int(p[1]), int(p[2]))
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._cmd_takeoff(p[6])
        if c == mavlink.MAV_CMD_NAV_LAND:
            return self._request_mode(1, *((4, 6) if self.px4 else (ARDUCOPTER_MODES["LAND"], 0)))
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._request_mode(1, *((4, 5) if self.px4 else (ARDUCOPTER_MODES["RTL"], 0)))
        if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1])
        if c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]))
        if c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(c, ACCEPTED, msg)
            self.link.send(self._autopilot_version())
            return None
        return UNSUPPORTED

    def _cmd_takeoff(self, param7: float) -> int:
        if self.px4:
            if math.isfinite(param7):  # PX4: AMSL altitude
                self._px4_tko_alt = max(0.5, param7 - self._origin[2])
            else:
                self._px4_tko_alt = None
            result = self._mode_change_result("AUTO.TAKEOFF")
            if result == ACCEPTED:
                self._set_mode("AUTO.TAKEOFF", "(takeoff command)")
            return result
        if self.mode != "GUIDED":
            self.statustext("Takeoff: not in GUIDED mode", mavlink.MAV_SEVERITY_WARNING)
            return FAILED
        if not self.armed:
            self.statustext("Takeoff: motors not armed", mavlink.MAV_SEVERITY_WARNING)
            return FAILED
        if not self.landed or self._takeoff_z is not None:
            return FAILED
        if not (math.isfinite(param7) and 0.0 < param7 < 1000.0):
            return DENIED
        self._start_takeoff(float(param7))
        return ACCEPTED

    def _on_set_mode(self, msg: Any) -> None:
        if msg.target_system not in (0, self.config.system_id):
            self.link.stats.ignored += 1
            return
        result = self._request_mode(msg.base_mode, msg.custom_mode)
        # PX4 answers SET_MODE with a COMMAND_ACK whose command is the message id (11); ArduCopter
        # 4.7 does not answer it at all (SITL, zenav.sim.conformance): the HEARTBEAT tells
        if self.px4:
            self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, msg)

    def _on_position_target(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        mask, frame = msg.type_mask, msg.coordinate_frame
        allowed = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED) if self.px4 else (
            mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED,
            mavlink.MAV_FRAME_BODY_OFFSET_NED)
        if frame not in allowed:
            raise ValueError(f"frame {frame} not supported")
        use_pos, use_vel = not mask & _POS_BITS, not mask & _VEL_BITS
        if (mask & _POS_BITS not in (0, _POS_BITS)) or (mask & _VEL_BITS not in (0, _VEL_BITS)):
            raise ValueError(f"partial position/velocity type_mask {mask} not supported")
        if not use_pos and not use_vel:
            raise ValueError(f"type_mask {mask}: acceleration- or yaw-only targets are not emulated")
        values = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate]
        if self.px4:
            self._note_px4_setpoint()  # PX4 keeps the latest offboard setpoint in any mode
        elif _BEHAVIOUR[self.mode] is not Behaviour.GUIDED or self.landed:
            return  # ArduCopter: guided targets only count in GUIDED and once airborne
        elif self._takeoff_z is not None:
            self._takeoff_z = None  # a new target replaces the takeoff, as in ArduCopter
        truth = self._truth
        assert truth is not None
        yaw_now = truth.yaw
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        rot = np.array([[math.cos(yaw_now), -math.sin(yaw_now), 0.0],
                        [math.sin(yaw_now), math.cos(yaw_now), 0.0], [0.0, 0.0, 1.0]])
        pos = vel = (math.nan,) * 3
        if use_pos:
            if not all(math.isfinite(v) for v in values[:3]):
                raise ValueError("non-finite position target")
            local = np.array(values[:3], float)
            if body:  # forward-right-down offsets, rotated by the heading
                off = rot @ np.array([local[0], -local[1], -local[2]])
                pos = tuple(truth.position + off)
            elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
                pos = tuple(truth.position + ned_to_enu(local))
            else:
                pos = tuple(self.home + ned_to_enu(local))
        if use_vel:
            if not all(math.isfinite(v) for v in values[3:6]):
                raise ValueError("non-finite velocity target")
            v = np.array(values[3:6], float)
            vel = tuple(rot @ np.array([v[0], -v[1], -v[2]])) if body else tuple(ned_to_enu(v))
        yaw = yaw_rate = math.nan
        if not mask & _YAW_IGNORE and math.isfinite(values[6]):
            yaw = yaw_ned_to_enu(values[6])
        elif not mask & _YAW_RATE_IGNORE and math.isfinite(values[7]):
            yaw_rate = -values[7]
        sp = Setpoint(position=pos, velocity=vel, yaw=yaw, yaw_rate=yaw_rate)  # type: ignore[arg-type]
        self._guided = _Guided(sp, self._now, expires=not use_pos)

    def _note_px4_setpoint(self) -> None:
        if not self._sp_times or self._now - self._sp_times[-1] > 0.5:
            self._stream_start = self._now
        self._sp_times = (self._sp_times + [self._now])[-20:]

    # PARAM protocol -------------------------------------------------------------

    @staticmethod
    def _param_id(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return str(raw).rstrip("\x00")

    def _encode_value(self, p: Param) -> float:
        if self.px4 and p.type == mavlink.MAV_PARAM_TYPE_INT32:  # PX4 sends ints byte-wise
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)

    def _send_param(self, index: int) -> None:
        name = self._param_names[index]
        p = self.params[name]
        self.link.send(self.link.mav.param_value_encode(name.encode(), self._encode_value(p), p.type,
                                                        len(self._param_names), index))

    def _on_param_list(self, msg: Any) -> None:
        if self._for_us(msg):
            self._param_queue = list(range(len(self._param_names)))

    def _on_param_read(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._send_param(msg.param_index)
            return
        name = self._param_id(msg.param_id)
        if name in self.params:
            self._send_param(self._param_names.index(name))

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        name = self._param_id(msg.param_id)
        p = self.params.get(name)
        if p is None:
            self.link.stats.ignored += 1
            return
        value = msg.param_value
        if self.px4 and p.type == mavlink.MAV_PARAM_TYPE_INT32 and msg.param_type == mavlink.MAV_PARAM_TYPE_INT32:
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        if not math.isfinite(value):
            raise ValueError(f"non-finite value for {name}")
        value = min(max(value, p.lo), p.hi)
        p.value = float(round(value)) if p.type != mavlink.MAV_PARAM_TYPE_REAL32 else float(value)
        log.info("param %s = %s", name, p.value)
        self._send_param(self._param_names.index(name))

    # streams ----------------------------------------------------------------------

    _MSG_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32,
                "GLOBAL_POSITION_INT": 33, "EXTENDED_SYS_STATE": 245, "HOME_POSITION": 242,
                "AUTOPILOT_VERSION": 148, "GPS_RAW_INT": 24, "EKF_STATUS": 193}

    def _msg_id(self, name: str) -> int:
        """MAVLink id of a stream name (EKF_STATUS: 193 on ArduPilot, ESTIMATOR_STATUS 230 on PX4)."""
        return 230 if name == "EKF_STATUS" and self.px4 else self._MSG_IDS[name]

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        names = [n for n in self._MSG_IDS if self._msg_id(n) == msg_id and n not in ("AUTOPILOT_VERSION",)]
        if not names:
            return UNSUPPORTED
        name = names[0]
        if interval_us < 0:
            self._intervals.pop(name, None)
        elif interval_us == 0:
            rate = self.config.rates_hz.get(name, 0.0)
            if rate > 0:
                self._intervals[name] = 1.0 / rate
        else:
            self._intervals[name] = max(interval_us * 1e-6, 0.005)
        self._next_send[name] = self._now
        return ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        if msg_id == 148:
            self.link.send(self._autopilot_version())
            return ACCEPTED
        if msg_id == 242:
            self.link.send(self._home_position())
            return ACCEPTED
        names = [n for n in self._MSG_IDS if self._msg_id(n) == msg_id]
        if not names or self._truth is None:
            return UNSUPPORTED
        self.link.send(self._telemetry(names[0], self._truth))
        return ACCEPTED

    def _on_request_data_stream(self, msg: Any) -> None:
        """Legacy REQUEST_DATA_STREAM: scale the position/attitude streams to the asked rate."""
        if not self._for_us(msg):
            return
        groups = {mavlink.MAV_DATA_STREAM_ALL: ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
                  mavlink.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
                  mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
                  mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT"),
                  mavlink.MAV_DATA_STREAM_EXTRA3: ("EKF_STATUS",)}
        for name in groups.get(msg.req_stream_id, ()):
            if msg.start_stop and msg.req_message_rate > 0:
                self._intervals[name] = 1.0 / min(float(msg.req_message_rate), 200.0)
            elif not msg.start_stop:
                self._intervals.pop(name, None)

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            self.link.send(self.link.mav.timesync_encode(int(self._now * 1e9), msg.ts1))

    def _time_boot_ms(self) -> int:
        return int(self._now * 1000) & 0xFFFFFFFF

    def _lat_lon_alt(self, p: np.ndarray) -> tuple[int, int, int]:
        lat0, lon0, alt0 = self._origin
        r = 6378137.0
        lat = lat0 + math.degrees(p[1] / r)
        lon = lon0 + math.degrees(p[0] / (r * math.cos(math.radians(lat0))))
        return int(lat * 1e7), int(lon * 1e7), int((alt0 + p[2] - self.home[2]) * 1000)

    def _telemetry(self, name: str, t: Truth) -> Any:
        mav = self.link.mav
        if name == "HEARTBEAT":
            return self._heartbeat()
        if name == "ATTITUDE":
            p, q, r = t.angular_velocity
            return mav.attitude_encode(self._time_boot_ms(), float(t.rpy[0]), float(-t.rpy[1]),
                                       yaw_enu_to_ned(t.yaw), float(p), float(-q), float(-r))
        if name == "LOCAL_POSITION_NED":
            n = enu_to_ned(t.position - self.home)
            v = enu_to_ned(t.velocity)
            return mav.local_position_ned_encode(self._time_boot_ms(), *map(float, n), *map(float, v))
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self._lat_lon_alt(t.position)
            v = enu_to_ned(t.velocity) * 100.0
            hdg = int(round(math.degrees(yaw_enu_to_ned(t.yaw)) * 100)) % 36000
            return mav.global_position_int_encode(self._time_boot_ms(), lat, lon, alt,
                                                  int((t.position[2] - self.home[2]) * 1000),
                                                  *(int(max(-32768, min(32767, x))) for x in v), hdg)
        if name == "SYS_STATUS":
            present, enabled, health = self._sensor_bits()
            flown = max(0.0, self._now - self._armed_at) if self.armed else 0.0
            remaining = max(0, 100 - int(flown / 12.0))  # ~20 min endurance
            volts = int((21.0 + 4.2 * remaining / 100.0) * 1000)
            return mav.sys_status_encode(present, enabled, health, 150, volts, 2500 if self.armed else 50,
                                         remaining, 0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            if self.landed:
                state = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif self._takeoff_z is not None:
                state = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif _BEHAVIOUR[self.mode] is Behaviour.LAND:
                state = mavlink.MAV_LANDED_STATE_LANDING
            else:
                state = mavlink.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, state)
        if name == "GPS_RAW_INT":  # no fix at first (a cold GPS), then a 3-D fix (gps_fix)
            lat, lon, alt = self._lat_lon_alt(t.position)
            fix, sats, eph = (mavlink.GPS_FIX_TYPE_3D_FIX, 14, 80) if self.gps_fix else (mavlink.GPS_FIX_TYPE_NO_FIX, 3, 9999)
            v = t.velocity
            cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000
            return mav.gps_raw_int_encode(int(self._now * 1e6), fix, lat, lon, alt, eph, eph, int(math.hypot(v[0], v[1]) * 100),
                                          cog, sats)
        if name == "EKF_STATUS":
            return self._estimator_status()
        if name == "HOME_POSITION":
            return self._home_position()
        raise KeyError(name)

    def _sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS present, enabled and health.  ArduCopter's are those 4.7 SITL reports:
        the position and altitude controllers enabled in the modes that use them, AHRS and GPS
        enabled and healthy once the EKF uses GPS, logging while armed; and on both
        personalities ``MAV_SYS_STATUS_PREARM_CHECK`` present and enabled, and healthy once the
        pre-arm checks pass (what MAVSDK's ``health.is_armable`` reads)."""
        b = mavlink
        ready = self.ekf_ready
        prearm = b.MAV_SYS_STATUS_PREARM_CHECK
        if self.px4:
            sensors = (b.MAV_SYS_STATUS_SENSOR_3D_GYRO | b.MAV_SYS_STATUS_SENSOR_3D_ACCEL | b.MAV_SYS_STATUS_SENSOR_3D_MAG
                       | b.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | b.MAV_SYS_STATUS_SENSOR_GPS | prearm)
            health = sensors if ready else sensors & ~(b.MAV_SYS_STATUS_SENSOR_GPS | prearm)
            return sensors, sensors, health
        always = (b.MAV_SYS_STATUS_SENSOR_3D_GYRO | b.MAV_SYS_STATUS_SENSOR_3D_ACCEL | b.MAV_SYS_STATUS_SENSOR_3D_MAG
                  | b.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | b.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                  | b.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | b.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                  | b.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | b.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
                  | b.MAV_SYS_STATUS_TERRAIN | b.MAV_SYS_STATUS_SENSOR_BATTERY | b.MAV_SYS_STATUS_SENSOR_PROPULSION)
        control = b.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | b.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        estimator = b.MAV_SYS_STATUS_AHRS | b.MAV_SYS_STATUS_SENSOR_GPS
        present = (always | control | estimator | b.MAV_SYS_STATUS_LOGGING | b.MAV_SYS_STATUS_GEOFENCE
                   | prearm)
        enabled = always | prearm
        if _BEHAVIOUR[self.mode] is not Behaviour.MANUAL:
            enabled |= control
        if ready:
            enabled |= estimator
        if self.armed:
            enabled |= b.MAV_SYS_STATUS_LOGGING
        # healthy: ArduPilot also sets the health of what is absent or off (logging, fence, proximity)
        health = always | b.MAV_SYS_STATUS_LOGGING | b.MAV_SYS_STATUS_GEOFENCE | b.MAV_SYS_STATUS_SENSOR_PROXIMITY
        if ready:
            health |= estimator | control | prearm
        return present, enabled, health

    def _estimator_status(self) -> Any:
        """ArduPilot EKF_STATUS_REPORT or PX4 ESTIMATOR_STATUS: attitude and velocities from
        boot, absolute position only once the EKF is ready (before that ArduPilot's EKF sits in
        constant-position mode)."""
        mav = self.link.mav
        flags = (mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
                 | mavlink.EKF_POS_VERT_ABS)
        if self.ekf_ready:
            flags |= mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_PRED_POS_HORIZ_REL \
                | mavlink.EKF_PRED_POS_HORIZ_ABS
        else:
            flags |= mavlink.EKF_CONST_POS_MODE
        if self.px4:  # ESTIMATOR_STATUS_FLAGS: the same bits (ESTIMATOR_ATTITUDE = EKF_ATTITUDE, ...)
            return mav.estimator_status_encode(int(self._now * 1e6), flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0,
                                               0.5 if self.ekf_ready else 50.0, 0.8)
        return mav.ekf_status_report_encode(flags, 0.1, 0.1 if self.ekf_ready else 1.0, 0.1, 0.1, 0.0)

    def _heartbeat(self) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        behaviour = _BEHAVIOUR[self.mode]
        if behaviour is not Behaviour.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if behaviour in (Behaviour.GUIDED, Behaviour.TAKEOFF, Behaviour.LAND, Behaviour.RTL):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.px4:
            status = mavlink.MAV_STATE_ACTIVE if self.armed else (
                mavlink.MAV_STATE_STANDBY if self.ekf_ready else mavlink.MAV_STATE_CALIBRATING)
        else:   # ArduCopter: BOOT until initialised, then STANDBY on the ground, ACTIVE in the air
            status = mavlink.MAV_STATE_BOOT if self._now < self.config.boot_s else (
                mavlink.MAV_STATE_STANDBY if self.landed else mavlink.MAV_STATE_ACTIVE)
        autopilot = mavlink.MAV_AUTOPILOT_PX4 if self.px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        return self.link.mav.heartbeat_encode(self.config.mav_type, autopilot, base, self.custom_mode, status)

    def _home_position(self) -> Any:
        lat, lon, alt = self._lat_lon_alt(self.home)
        return self.link.mav.home_position_encode(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                  0.0, 0.0, 0.0)

    def _autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        version = (1 << 24 | 14 << 16) if self.px4 else (4 << 24 | 7 << 16)
        return self.link.mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
