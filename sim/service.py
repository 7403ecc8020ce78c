"""Zenoh shell of the simulator: ``zenav run sim --scenario NAME --seed N``.

Keys: publishes ``sim/truth`` (ground truth at ``truth_hz``) and ``sim/events``
(collisions, the pop-up, scenario start, goal reached); subscribes ``path/global`` to make
the pop-up obstacle appear on the current path after the first plan (``popup`` world).
The vehicle's other interfaces are not Zenoh: the emulated autopilot speaks MAVLink on UDP
(fc_bridge connects with ``udpin:127.0.0.1:14550``) and the emulated RPLidar serves its
serial protocol on a pty (the lidar service's ``source = "sim"`` device path).

Settings: ``[services.sim]``, :class:`zenav.sim.settings.SimSettings` (``--scenario``, ``--seed``
and the other options below are overrides of its keys).
"""

from __future__ import annotations

import argparse
import math
import threading
from typing import Any

import numpy as np

from zenav import messages as msg
from zenav.service import Service
from zenav.services.fc_bridge.signing import load_key
from zenav.services.lidar.settings import sim_device_path
from zenav.sim.autopilot import AutopilotConfig, Personality
from zenav.sim.runner import RunnerConfig, SimRunner, make_runner
from zenav.sim.settings import SimSettings
from zenav.sim.simulator import SimEvent, Truth
from zenav.sim.world import clearance

#: simulator event kinds -> (sim/events kind, detail prefix)
_EVENT_KINDS = {"collision": ("collision", "contact with"), "collision_end": ("collision", "contact ended with"),
                "hard_landing": ("collision", "hard landing on"), "popup": ("popup", "appeared:")}


class SimService(Service):
    name = "sim"
    settings_class = SimSettings

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenario", help="built-in world name or world file")
        p.add_argument("--seed", type=int)
        p.add_argument("--time-scale", type=float)
        p.add_argument("--personality", choices=[x.value for x in Personality])
        p.add_argument("--mavlink-target", help="HOST:PORT the autopilot sends to")
        p.add_argument("--ekf-ready", type=float, help="seconds before arming is allowed")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        out = []
        if a.scenario:
            out.append(f'services.sim.scenario="{a.scenario}"')
        if a.seed is not None:
            out.append(f"services.sim.seed={a.seed}")
        if a.time_scale is not None:
            out.append(f"services.sim.time_scale={a.time_scale}")
        if a.personality:
            out.append(f'services.sim.personality="{a.personality}"')
        if a.mavlink_target:
            out.append(f'services.sim.mavlink_target="{a.mavlink_target}"')
        if a.ekf_ready is not None:
            out.append(f"services.sim.ekf_ready_s={a.ekf_ready}")
        return out

    def configure(self) -> None:
        self.truth_pub = self.bus.publisher(self.keys.sim_truth, msg.SimTruth)
        self.event_pub = self.bus.publisher(self.keys.sim_events, msg.SimEvent, cache=64)  # recoverable
        self.bus.subscribe(self.keys.path, msg.Path, self.on_path)
        st: SimSettings = self.settings
        ap = AutopilotConfig(personality=Personality(st.personality), target=st.mavlink_target,
                             bind=st.mavlink_bind,
                             signing_key=load_key(st.signing_key) if st.signing_key else None,
                             ekf_ready_s=st.ekf_ready_s, params=st.params())
        self.scenario, self.seed = st.scenario, st.seed
        self.runner: SimRunner = make_runner(
            self.scenario, self.seed, density=st.density, autopilot=ap,
            runner=RunnerConfig(time_scale=st.time_scale, truth_hz=st.truth_hz))
        self.runner.add_truth_hook(self.on_truth)
        self.runner.add_event_hook(self.on_event)
        self.world = self.runner.sim.world
        self.goal_radius = st.goal_radius
        self._goal_reported = False
        self._popup_requested = threading.Event()
        self.rplidar: Any = None
        if st.rplidar:
            self.rplidar = self.runner.attach_rplidar(
                device_path=st.rplidar_device or sim_device_path(self.host_cfg.vehicle))
        assert self.runner.autopilot is not None
        host, port = self.runner.autopilot.address
        th, tp = ap.target
        where = f"MAVLink udp {host}:{port} -> {th}:{tp} (udpin:{th}:{tp})"
        if self.rplidar is not None:
            where += f"; RPLidar {self.rplidar.device_path}"
        self.log.info("sim %s seed %d: %s", self.scenario, self.seed, where)
        print(f"zenav sim: {where}", flush=True)
        self.detail = where

    # ------------------------------------------------------------------ hooks (runner thread)

    def on_truth(self, t: Truth) -> None:
        clear = clearance(self.world, t.position, self.runner.sim.spawned_obstacles)
        clear = max(0.0, clear - self.runner.sim.vehicle.radius) if math.isfinite(clear) else 1e6
        rtf = self.runner.stats.rtf_samples[-1] if self.runner.stats.rtf_samples else self.runner.stats.rtf
        self.truth_pub.put(msg.SimTruth(
            sim_time=float(t.stamp), position=tuple(float(v) for v in t.position),
            velocity=tuple(float(v) for v in t.velocity), yaw=float(t.rpy[2]), roll=float(t.rpy[0]),
            pitch=float(t.rpy[1]), clearance_m=min(clear, 1e6), realtime_factor=min(max(rtf, 0.0), 1e4)))
        if not self._goal_reported and np.linalg.norm(t.position[:2] - self.world.goal[:2]) < self.goal_radius:
            self._goal_reported = True
            self.event_pub.put(msg.SimEvent(kind="goal_reached", sim_time=float(t.stamp),
                                            position=tuple(float(v) for v in t.position), detail=self.world.name))

    def on_event(self, ev: SimEvent) -> None:
        kind, prefix = _EVENT_KINDS.get(ev.kind, ("scenario", ev.kind))
        self.count(f"events.{ev.kind}")
        self.event_pub.put(msg.SimEvent(kind=kind, sim_time=float(ev.stamp), position=ev.position,
                                        detail=f"{prefix} {ev.obstacle} at {ev.speed:.2f} m/s"[:200],
                                        yaw=float(ev.yaw) if ev.kind == "popup" else None))

    # ------------------------------------------------------------------ subscriptions (Zenoh thread)

    def on_path(self, path: msg.Path, key: str) -> None:
        popup = self.world.popup
        if popup is None or popup.trigger != "first_plan" or self._popup_requested.is_set():
            return
        if len(path.points) < 2:
            self.reject("path", "popup needs a path of at least 2 points")
            return
        self._popup_requested.set()
        # paths are in the autopilot's frame (origin at the start position), the world is not
        self.runner.request_popup(np.array(path.points, dtype=float) + np.asarray(self.world.start_xy, float))

    # ------------------------------------------------------------------ lifecycle

    def run(self) -> None:
        self.event_pub.put(msg.SimEvent(kind="scenario", sim_time=0.0,
                                        detail=f"{self.scenario} seed {self.seed} started"))
        self.runner.start()
        while self.sleep(0.5):
            if not self.runner.running:
                raise RuntimeError("simulation loop stopped unexpectedly")
            s = self.runner.stats
            self.state = "running"
            self.counters["sim.ticks"] = s.ticks
            self.counters["sim.hook_errors"] = s.hook_errors
            self.counters["sim.overruns"] = s.overruns
            if self.runner.autopilot is not None:
                ls = self.runner.autopilot.link.stats
                self.counters["mavlink.rx"] = ls.rx_messages
                self.counters["mavlink.rx_bad"] = ls.rx_bad
                self.counters["mavlink.rx_unsigned_rejected"] = ls.rx_unsigned_rejected
                self.counters["mavlink.ignored"] = ls.ignored

    def shutdown(self) -> None:
        self.runner.close()
