"""FcBridge: the MAVLink side of fc_bridge, without Zenoh.

Two threads and the caller's:

* ``fc-rx``: opens the link (reconnecting with back-off when it breaks or stays silent),
  decodes every message into :class:`~zenav.services.fc_bridge.telemetry.Telemetry`, feeds the
  heartbeat-based :class:`~zenav.services.fc_bridge.link.LinkMonitor`;
* ``fc-tx``: at ``rate_hz`` streams the target chosen by
  :func:`~zenav.services.fc_bridge.setpoints.decide` as SET_POSITION_TARGET_LOCAL_NED, sends the
  bridge's own HEARTBEAT at ``heartbeat_hz``, asks for telemetry streams when the link comes up, and
  re-asserts GUIDED on the ground (ArduPilot boot fall-back);
* the caller: :meth:`offer_setpoint` (from ``local/setpoint``), :meth:`vehicle_state` (for
  ``fc/state``) and :meth:`command` (blocking; the stream goes on meanwhile).

Positions leave and enter in the zenav world frame: EKF-origin ENU plus ``enu_offset``.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from zenav.services.fc_bridge import modes
from zenav.services.fc_bridge.commands import Commander, Result, Timing
from zenav.services.fc_bridge.connection import FcConnection, LinkError
from zenav.services.fc_bridge.frames import wrap_pi
from zenav.services.fc_bridge.link import LinkMonitor
from zenav.services.fc_bridge.modes import MAV_TYPE, Autopilot, ModeKeeper, ModeRequest, StreamWatch
from zenav.services.fc_bridge.setpoints import Limits, SetpointGate, VehicleView, decide
from zenav.services.fc_bridge.settings import BridgeSettings, FcBridgeSettings
from zenav.services.fc_bridge.signing import SigningClock, load_key
from zenav.services.fc_bridge.telemetry import Telemetry
from zenav.services.fc_bridge.url import FcUrl, parse

log = logging.getLogger("fc_bridge")

MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE = 8, 4
MAV_CMD_SET_MESSAGE_INTERVAL = 511

#: Telemetry the bridge asks for (message id -> Hz) each time the link comes up.
STREAMS_HZ = {30: 20.0, 32: 20.0, 33: 5.0, 1: 2.0, 245: 5.0, 24: 2.0, 193: 2.0, 230: 2.0, 242: 0.5}


#: an attitude older than this is not a measurement time worth stamping with (link trouble):
#: the state is then stamped when published, and fc_link tells its consumers the rest
MEASUREMENT_MAX_AGE_S = 0.25


def measurement_time(s: Any, now: float) -> tuple[float, np.ndarray]:
    """(monotonic time the state describes, local ENU position at that time) of a telemetry
    snapshot: the attitude's receive time if it is at most MEASUREMENT_MAX_AGE_S old, else
    ``now``; the position moved there along the velocity (by at most MEASUREMENT_MAX_AGE_S)."""
    t = s.attitude_stamp if s.attitude_stamp is not None and 0.0 <= now - s.attitude_stamp <= MEASUREMENT_MAX_AGE_S else now
    pos = np.asarray(s.position, dtype=float)
    if s.position_stamp is not None and abs(t - s.position_stamp) <= MEASUREMENT_MAX_AGE_S:
        pos = pos + np.clip(np.asarray(s.velocity, dtype=float), -50.0, 50.0) * (t - s.position_stamp)
    return t, pos


@dataclass(frozen=True)
class BridgeConfig(BridgeSettings):
    """What :class:`FcBridge` runs with: the settings it takes as they are (their defaults and
    ranges are those of :class:`~zenav.services.fc_bridge.settings.BridgeSettings`), plus the parsed
    connection URL, the signing key and the limits and command timing tables.  Built from
    ``[services.fc_bridge]`` by :meth:`from_settings`, or in code (tests, the benchmark)."""

    url: FcUrl = field(kw_only=True)
    signing_key: bytes | None = None
    signing_timestamp_file: str | None = None
    limits: Limits = field(default_factory=Limits)
    timing: Timing = field(default_factory=Timing)

    @classmethod
    def from_settings(cls, st: FcBridgeSettings, base_dir: str | Path | None = None) -> BridgeConfig:
        """From the service's settings: the URL parsed, the signing key read from its file
        (:class:`~zenav.services.fc_bridge.signing.SigningError` when it cannot be), paths
        relative to ``base_dir`` (the host file's folder; None: the working directory)."""
        def path(p: str) -> str:
            q = Path(p).expanduser()
            return str(q if q.is_absolute() or base_dir is None else Path(base_dir) / q)

        core = {f.name: getattr(st, f.name) for f in fields(BridgeSettings)}
        return cls(url=parse(st.fc), signing_key=load_key(path(st.signing_key_file)) if st.signing_key_file else None,
                   signing_timestamp_file=path(st.signing_timestamp_file) if st.signing_timestamp_file else None,
                   limits=st.limits, timing=st.commands, **core)


def _copy(counter: collections.Counter[str]) -> dict[str, int]:
    """A snapshot of a counter another thread may be adding keys to."""
    for _ in range(5):
        try:
            return dict(counter)
        except RuntimeError:  # "dictionary changed size during iteration"
            continue
    return {}


class FcBridge:
    """MAVLink bridge core (see the module doc)."""

    def __init__(self, config: BridgeConfig):
        self.cfg = config
        self.counters: collections.Counter[str] = collections.Counter()
        self.telemetry = Telemetry(config.target_system, own_system=config.source_system)
        self.monitor = LinkMonitor(config.link_timeout_s)
        self.gate = SetpointGate(config.limits)
        self.keeper = ModeKeeper()
        self.watch = StreamWatch()
        self.stopping = threading.Event()
        self.conn: FcConnection | None = None
        self._conn_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._operator: tuple[np.ndarray, float | None] | None = None
        #: set by the service: hands a goto's target to the local planner (see direct_target)
        self.on_direct_target: Any = None
        self._planner_note = ""
        self._taking_off = False
        self._streams_requested = False
        self._streams_asked_at: float | None = None
        self._pos_count_at_ask = 0
        self._last_decision = ""
        self._offset = np.asarray(config.enu_offset, float)
        self._clock = SigningClock(config.signing_timestamp_file) if config.signing_key else None
        self._threads: list[threading.Thread] = []
        self._t0 = time.monotonic()
        self.commander = Commander(self, config.timing, stop=self.stopping)
        self.telemetry.on_heartbeat(lambda _s: self._on_autopilot_heartbeat())

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FcBridge:
        for name, fn in (("fc-rx", self._rx_loop), ("fc-tx", self._tx_loop)):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self.stopping.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self._close_conn()
        if self._clock is not None:
            self._clock.save()

    def __enter__(self) -> FcBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ Ops (for the Commander)
    def link_up(self) -> bool:
        return self.monitor.up

    def link_silence_s(self) -> float:
        return self.monitor.silent_for(time.monotonic())

    def command_long(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        s = self.telemetry.snapshot()
        p = list(params) + [0.0] * (7 - len(params))
        self._send("command_long", s.system or 1, s.component or 1, command, confirmation, *p)
        self.counters[f"command.{command}"] += 1

    def stream_ready(self) -> bool:
        return self.watch.ready(time.monotonic())

    def stream_age_s(self) -> float:
        return self.watch.streaming_for(time.monotonic())

    def set_operator_target(self, position_ekf: np.ndarray | None, yaw: float | None = None) -> None:
        with self._state_lock:
            self._operator = None if position_ekf is None else (np.asarray(position_ekf, float).copy(), yaw)
        if position_ekf is None:
            return
        self.gate.clear()

    def set_taking_off(self, on: bool) -> None:
        self._taking_off = on

    def want_mode(self, request: ModeRequest | None) -> None:
        self.keeper.want(request)

    def to_ekf(self, position_world: np.ndarray) -> np.ndarray:
        return np.asarray(position_world, float) - self._offset

    def to_world(self, position_ekf: np.ndarray) -> np.ndarray:
        return np.asarray(position_ekf, float) + self._offset

    def direct_target(self, position_world: np.ndarray | None) -> bool:
        """Hand a goto's target (None: release it) to the local planner, through
        :attr:`on_direct_target` (the service's ``local/target``); False when there is none to
        fly it (no callback, or it says no local planner is alive)."""
        fn = self.on_direct_target
        return bool(fn(None if position_world is None else np.asarray(position_world, float))) if fn else False

    def planner_note(self) -> str:
        """The local planner's last setpoint, mode and reason (for a goto's reply)."""
        return self._planner_note

    # ------------------------------------------------------------------ caller API
    def offer_setpoint(self, velocity: Any, yaw_rate: float, ttl_s: float, seq: int = 0, note: str = "") -> None:
        """A local/setpoint (ENU).  Raises SetpointError (counted) when refused.  Ignored while
        an operator target (hold, or a goto without a local planner) is latched.  ``note``:
        the planner's mode and reason, quoted in a goto's reply."""
        self._planner_note = note
        with self._state_lock:
            latched = self._operator is not None
        if latched:
            self.counters["setpoint_ignored_operator"] += 1
            return
        self.gate.offer(velocity, yaw_rate, ttl_s, time.monotonic(), seq)

    def drop_setpoint(self) -> None:
        """Forget the current setpoint: the stream brakes (or idles) from the next tick, as
        when its TTL runs out."""
        self.gate.clear()
        self.counters["setpoint_dropped"] += 1

    def command(self, action: str, *, altitude: float | None = None,
                target: tuple[float, float, float] | None = None, timeout_s: float = 10.0) -> Result:
        """Run an operator command to completion (blocking the calling thread only)."""
        try:
            r = self.commander.run(action, altitude=altitude, target=target, timeout_s=timeout_s)
        except LinkError as exc:
            r = Result.refuse(f"fc link down: {exc}")
        self.counters[f"cmd.{action}.{'ok' if r.success else 'refused'}"] += 1
        log.info("command %s -> %s (%s)", action, "ok" if r.success else "REFUSED", r.reason)
        return r

    def has_state(self) -> bool:
        """Whether the autopilot has told us anything yet (a heartbeat and a position): before
        that, a VehicleState would be placeholders (position 0, 0, 0, disarmed, mode UNKNOWN),
        which a restarted bridge must not publish about a vehicle that may be in the air."""
        s = self.telemetry.snapshot()
        return s.heartbeat_stamp is not None and s.position_stamp is not None

    def vehicle_state(self) -> dict[str, Any]:
        """Fields of a zenav VehicleState (world ENU), stamped when the attitude was measured.

        The state is published at ``state_hz`` but its ATTITUDE and LOCAL_POSITION_NED arrive
        on their own 20 Hz streams, so a publish-time stamp would make every state 0-50 ms
        younger than it is: at the 46 deg/s pitch rate of a braking multirotor that is up to
        2.3 deg of attitude error in the lidar's per-beam levelling and the mapper's prior.
        The stamp is therefore the attitude's receive time (while it is fresh), and the
        position is carried to that time with the velocity (:func:`measurement_time`).
        """
        now, wall = time.monotonic(), time.time()
        s = self.telemetry.snapshot()
        t_meas, local = measurement_time(s, now)
        pos = self.to_world(local)
        vel = np.clip(np.asarray(s.velocity), -50.0, 50.0)
        return {"stamp": wall - (now - t_meas), "armed": s.armed, "mode": s.mode[:64], "landed": s.landed, "position": tuple(pos.tolist()),
                "velocity": tuple(vel.tolist()), "yaw": wrap_pi(s.yaw),
                "roll": s.roll, "pitch": s.pitch, "yaw_rate": float(np.clip(s.yaw_rate, -50, 50)),
                "battery_v": s.battery_v, "battery_pct": s.battery_pct, "gps_ok": s.gps_ok(now), "ekf_ok": s.ekf_ok(now),
                "autopilot": s.autopilot.value, "fc_link": self.monitor.state, "statustext": s.statustext[:512]}

    def health(self) -> dict[str, int]:
        """Counters (safe to call from any thread)."""
        out = _copy(self.counters)
        out.update({f"tel.{k}": v for k, v in _copy(self.telemetry.counters).items()})
        c = self.conn
        if c is not None:
            out.update({f"link.{k}": v for k, v in _copy(c.counters).items()})
        out.update({"setpoint.accepted": self.gate.accepted, "setpoint.refused": self.gate.refused,
                    "fc_link.lost": self.monitor.lost_count, "fc_link.up": self.monitor.up_count,
                    "mode.reasserted": self.keeper.reasserted})
        return out

    @property
    def last_decision(self) -> str:
        return self._last_decision

    # ------------------------------------------------------------------ link
    def _open(self) -> FcConnection:
        return FcConnection(self.cfg.url, source_system=self.cfg.source_system,
                            source_component=self.cfg.source_component, signing_key=self.cfg.signing_key,
                            signing_clock=self._clock, link_id=self.cfg.signing_link_id)

    def _close_conn(self) -> None:
        with self._conn_lock:
            c, self.conn = self.conn, None
        if c is not None:
            for k, v in c.counters.items():   # keep the totals across reconnects
                self.counters[f"link_closed.{k}"] += v
            c.close()

    def _send(self, name: str, *args: Any) -> None:
        c = self.conn
        if c is None:
            raise LinkError("no link to the autopilot")
        c.send(name, *args)

    def _on_autopilot_heartbeat(self) -> None:
        if self.monitor.beat(time.monotonic()) == "up":
            self._streams_requested = False
            self.watch.reset()
            log.info("fc link up (%s)", self.cfg.url)

    def _rx_loop(self) -> None:
        backoff = 0.2
        opened_at = time.monotonic()
        while not self.stopping.is_set():
            if self.conn is None:
                try:
                    c = self._open()
                except LinkError as exc:
                    self.counters["link.open_failed"] += 1
                    log.warning("%s; retrying in %.1f s", exc, backoff)
                    self.stopping.wait(backoff)
                    backoff = min(backoff * 2, 5.0)
                    continue
                with self._conn_lock:
                    self.conn = c
                self.counters["link.opened"] += 1
                opened_at = time.monotonic()
                backoff = 0.2
            try:
                msgs = self.conn.poll(0.05)
            except LinkError as exc:
                log.warning("%s: reconnecting", exc)
                self.counters["link.dropped"] += 1
                self._close_conn()
                continue
            for m in msgs:
                try:
                    self.telemetry.handle(m)
                except ValueError as exc:
                    self.counters["rx_bad_content"] += 1
                    log.debug("bad content: %s", exc)
            if self.conn is not None and self.conn.counters.get("rx_signed_without_key"):
                self.telemetry.counters["hint_signed_without_key"] = 1
            now = time.monotonic()
            silent = self.monitor.silent_for(now)
            since_open = now - opened_at
            if min(silent, since_open) > self.cfg.reopen_after_s and self.cfg.url.kind != "udpin":
                log.warning("no autopilot heartbeat for %.1f s: reopening %s", min(silent, since_open), self.cfg.url)
                self.counters["link.reopened_silent"] += 1
                self._close_conn()

    # ------------------------------------------------------------------ stream
    def _tx_loop(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_tick = time.monotonic()
        next_hb = next_tick
        while not self.stopping.is_set():
            now = time.monotonic()
            try:
                if now >= next_hb:
                    next_hb = now + 1.0 / self.cfg.heartbeat_hz
                    self._send("heartbeat", MAV_TYPE[self.cfg.mav_type], MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
                self._tick(now)
            except LinkError:
                self.counters["tx.no_link"] += 1
            except Exception:  # noqa: BLE001 - the stream must survive any bug in one tick
                self.counters["tx.tick_error"] += 1
                log.exception("stream tick failed")
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -0.5:
                next_tick = time.monotonic()
                self.counters["tx.overrun"] += 1
            self.stopping.wait(max(0.0, delay))

    def _tick(self, now: float) -> None:
        if self.monitor.update(now) == "lost":
            log.warning("fc link lost: no autopilot heartbeat for %.1f s", self.cfg.link_timeout_s)
            self.watch.reset()
        if not self.monitor.up:
            self._last_decision = "fc link down"
            return
        s = self.telemetry.snapshot()
        if s.system is None:
            return
        if not self._streams_requested and self.cfg.request_streams:
            self._streams_requested = True
            self._streams_asked_at = now
            self._pos_count_at_ask = self.telemetry.counters["msg.LOCAL_POSITION_NED"]
            for msg_id, hz in STREAMS_HZ.items():
                self._send("command_long", s.system, s.component or 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                           float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0)
        elif self._streams_asked_at is not None and now - self._streams_asked_at > 2.0:
            # LOCAL_POSITION_NED should now come at 20 Hz; well under 5 Hz means an older autopilot
            # that ignored SET_MESSAGE_INTERVAL: use the legacy request (all groups at 10 Hz)
            rate = (self.telemetry.counters["msg.LOCAL_POSITION_NED"] - self._pos_count_at_ask) / (now - self._streams_asked_at)
            self._streams_asked_at = None
            if rate < 5.0:
                log.info("LOCAL_POSITION_NED at %.1f Hz after SET_MESSAGE_INTERVAL: sending REQUEST_DATA_STREAM", rate)
                self.counters["streams.legacy_request"] += 1
                self._send("request_data_stream", s.system, s.component or 1, 0, 10, 1)
        ap = s.autopilot
        if ap is Autopilot.ARDUPILOT:
            action = self.keeper.observe(s.mode, s.on_ground, now)
            if action == "reassert" and self.keeper.wanted is not None:
                w = self.keeper.wanted
                log.info("re-asserting %s (autopilot shows %s)", w.name, s.mode)
                self._send("command_long", s.system, s.component or 1, 176, 0, w.param1, w.param2, w.param3, 0, 0, 0, 0)
            elif action == "released":
                log.info("mode changed to %s in flight: not re-asserting", s.mode)
        with self._state_lock:
            op = self._operator
        view = VehicleView(link_up=True, armed=s.armed, airborne=s.airborne,
                           offboard_mode=modes.is_offboard(ap, s.mode), taking_off=self._taking_off or s.landed == "takeoff")
        d = decide(ap is Autopilot.PX4, view, self.gate.fresh(now), None if op is None else op[0],
                   None if op is None else op[1])
        if d.why != self._last_decision:
            if d.why == "brake" and self._last_decision == "setpoint":
                self.counters["brake.setpoint_expired"] += 1
            log.debug("stream: %s -> %s", self._last_decision, d.why)
        self._last_decision = d.why
        if d.target is None:
            return
        self._send("set_position_target_local_ned",
                   *d.target.send_args(int((now - self._t0) * 1000), s.system, s.component or 1))
        self.watch.sent(now)
        self.counters[f"stream.{d.why}"] += 1
