"""fc_bridge service shell: Zenoh <-> FcBridge (MAVLink to ArduPilot / PX4).

Keys: ``FcBridgeService.interface`` (``zenav status --all`` and docs/architecture.md list it).
The local planner's token gone (crashed, killed) brakes at once instead of after the
setpoint's TTL; ``local/target`` carries a goto's target for the local planner to fly with its
avoidance (docs/autopilots.md, "goto"), released by resume.

``zenav run fc_bridge --fc URL [--signing-key-file FILE]``; the rest is ``[services.fc_bridge]``,
:class:`.settings.FcBridgeSettings`.  The MAVLink work runs on the bridge's own threads, so a
command waiting for its effect never stops the setpoint stream or the telemetry.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time

from zenav import messages as msg
from zenav.config import HostConfig
from zenav.interface import LinkTo, Publishes, Serves, Subscribes, Watches
from zenav.service import Service
from zenav.services.fc_bridge.bridge import BridgeConfig, FcBridge
from zenav.services.fc_bridge.modes import is_landing
from zenav.services.fc_bridge.setpoints import SetpointError
from zenav.services.fc_bridge.settings import FcBridgeSettings


class FcBridgeService(Service):
    name = "fc_bridge"
    settings_class = FcBridgeSettings
    interface = (
        # Recoverable: the ground gets every sample published while the link was down (60 s
        # at 20 Hz): telemetry that must not be lost (docs/architecture.md, "Key expressions").
        Publishes("fc_state", msg.VehicleState, attr="state_pub", cache=1200, doc="at state_hz"),
        Publishes("local_target", msg.LocalTarget, attr="target_pub", cache=1),
        Subscribes("setpoint", msg.Setpoint, handler="on_setpoint"),
        # Several workers: a land or hold must not wait behind a takeoff that waits for altitude.
        Serves("fc_command", msg.Command, handler="on_command", name="fc_command", workers=4),
        Watches("health_all", handler="on_planner_alive", service="local_planner",
                doc="the local planner gone brakes at once"),
        LinkTo(attr="ground", doc="fc/state ground_link"),
    )

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--fc", help="flight-controller URL, e.g. serial:/dev/ttyACM0:921600, "
                                    "/dev/ttyACM0,921600, udpin:127.0.0.1:14550, udpout:HOST:PORT, tcp:HOST:PORT")
        p.add_argument("--signing-key-file", help="MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase)")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        out = []
        if a.fc:
            out.append(f"services.fc_bridge.fc={json.dumps(a.fc)}")
        if a.signing_key_file:
            out.append(f"services.fc_bridge.signing_key_file={json.dumps(a.signing_key_file)}")
        return out

    @classmethod
    def check_settings(cls, cfg: HostConfig) -> None:
        """The settings, and the signing key file read, before the bus opens: a missing key
        file is reported whether or not a router answers."""
        super().check_settings(cfg)
        BridgeConfig.from_settings(cls.load_settings(cfg), cfg.base_dir)

    def configure(self) -> None:
        st: FcBridgeSettings = self.settings
        self.bridge_cfg = BridgeConfig.from_settings(st, self.host_cfg.base_dir)
        self.bridge = FcBridge(self.bridge_cfg)
        self._planner_alive = False
        self.bridge.on_direct_target = self.direct_target
        self._landing_thread: threading.Thread | None = None
        self.log.info("fc_bridge: %s, setpoints at %g Hz, state at %g Hz%s", self.bridge_cfg.url,
                      self.bridge_cfg.rate_hz, st.state_hz, ", MAVLink 2 signing" if self.bridge_cfg.signing_key else "")
        self.bridge.start()

    # ------------------------------------------------------------------ inputs
    def on_setpoint(self, sp: msg.Setpoint, key: str) -> None:
        if sp.mode == "land" and self.settings.land_on_land_setpoint:
            self._autopilot_land(sp.reason)
            return
        try:
            self.bridge.offer_setpoint(sp.velocity, sp.yaw_rate, sp.ttl_s, sp.seq, note=f"{sp.mode}: {sp.reason}")
        except SetpointError as exc:
            self.reject("setpoint", str(exc))

    def on_planner_alive(self, key: str, alive: bool) -> None:
        """The local planner's liveliness token vanished: its last setpoint is nobody's
        decision any more.  Drop it now, so the stream brakes within one tick (a crash shows
        in milliseconds; the TTL would let the vehicle fly on blind for up to 0.5 s)."""
        self._planner_alive = alive
        if not alive:
            self.bridge.drop_setpoint()
            self.count("planner_lost_brakes")
            self.log.warning("local planner gone: braking now")

    def direct_target(self, position_world: object) -> bool:
        """A goto's target to the local planner on ``local/target`` (None: release it); False
        when no local planner is alive to fly it.  The seq is the wall clock in ms, so a
        restarted bridge's targets are still newer."""
        if position_world is not None and not self._planner_alive:
            return False
        p = (0.0, 0.0, 0.0) if position_world is None else tuple(float(v) for v in position_world)  # type: ignore[union-attr]
        self.target_pub.put(msg.LocalTarget(seq=time.time_ns() // 1_000_000, active=position_world is not None,
                                            position=p))
        self.count("targets_sent")
        return True

    def _autopilot_land(self, why: str) -> None:
        """The local planner decided to land (link-loss policy): hand it to the autopilot's
        LAND mode once, off the Zenoh thread."""
        s = self.bridge.telemetry.snapshot()
        if not s.armed or s.on_ground or is_landing(s.autopilot, s.mode):
            return
        if self._landing_thread is not None and self._landing_thread.is_alive():
            return
        self.log.warning("local planner asks to land (%s): switching the autopilot to LAND", why or "no reason")
        self.count("land_from_setpoint")
        self._landing_thread = threading.Thread(target=self.bridge.command, args=("land",), name="fc-land",
                                                daemon=True)
        self._landing_thread.start()

    def on_command(self, c: msg.Command | None) -> msg.CommandReply | None:
        if c is None:
            return None
        r = self.bridge.command(c.action, altitude=c.altitude, target=c.target, timeout_s=c.timeout_s)
        if not r.success:
            self.reject(f"command.{c.action}", r.reason)
        return msg.CommandReply(action=c.action, success=r.success, reason=r.reason[:512])

    # ------------------------------------------------------------------ main loop
    def run(self) -> None:
        seq = 0
        period = 1.0 / self.settings.state_hz
        last_link = ""
        while self.sleep(period):
            if not self.bridge.has_state():
                # nothing from the autopilot yet: no fc/state at all (placeholders would say
                # the vehicle is disarmed at the origin; a restarted bridge mid-flight sent 7-9)
                self.state = "degraded"
                self.detail = "waiting for the autopilot's first heartbeat and position"
                self.count("state_withheld")
                continue
            try:
                fields = self.bridge.vehicle_state()
                seq += 1
                self.state_pub.put(msg.VehicleState(seq=seq, ground_link=self.ground.state, **fields))
            except Exception as exc:  # noqa: BLE001 - telemetry must keep flowing
                self.count("state_error")
                self.rlog(logging.ERROR, "state", "cannot publish fc/state", error=repr(exc))
                continue
            link = fields["fc_link"]
            self.state = "running" if link == "up" else "degraded"
            self.detail = f"{fields['autopilot']} {fields['mode']} fc_link {link} stream {self.bridge.last_decision}"
            if link != last_link:
                self.log.info("fc_link %s", link)
                last_link = link

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        out.update(self.bridge.health())
        return out

    def shutdown(self) -> None:
        self.bridge.stop()
