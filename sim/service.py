"""Zenoh shell of the simulator: ``zenav run sim --scenario NAME --seed N``.

Keys: ``SimService.interface`` (``zenav status --all`` and docs/architecture.md list it):
``sim/truth`` (ground truth at ``truth_hz``), ``sim/events`` (collisions, the pop-up, scenario
start, goal reached), and ``path/global``, read to make the pop-up obstacle appear on the
current path after the first plan (``popup`` world).
The vehicle's other interfaces are not Zenoh: the emulated autopilot speaks MAVLink on UDP
(fc_bridge connects with ``udpin:127.0.0.1:14550``) and the emulated RPLidar serves its
serial protocol on a pty (the lidar service's ``source = "sim"`` device path).  With
``autopilot = "ardupilot-sitl"`` real ArduCopter firmware (SITL) flies instead, with the
simulator as its physics in lockstep (:mod:`zenav.sim.sitl`), and sends its MAVLink to the
same ``mavlink_target``.

Settings: ``[services.sim]``, :class:`zenav.sim.settings.SimSettings` (``--scenario``, ``--seed``
and the other options below are overrides of its keys).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
from typing import Any

import numpy as np

from zenav import messages as msg
from zenav.interface import Publishes, Subscribes
from zenav.service import Service
from zenav.services.fc_bridge.signing import load_key
from zenav.services.lidar.settings import sim_device_path
from zenav.sim.autopilot import AutopilotConfig, Personality
from zenav.sim.runner import RunnerConfig, SimRunner, make_runner
from zenav.sim.settings import SimSettings
from zenav.sim.simulator import SimEvent, Truth
from zenav.sim.sitl import SitlConfig, SitlRunner, make_sitl_runner, raise_priority
from zenav.sim.world import clearance, load_world

#: simulator event kinds -> (sim/events kind, detail prefix)
_EVENT_KINDS = {"collision": ("collision", "contact with"), "collision_end": ("collision", "contact ended with"),
                "hard_landing": ("collision", "hard landing on"), "popup": ("popup", "appeared:")}


class SimService(Service):
    name = "sim"
    settings_class = SimSettings
    interface = (
        Publishes("sim_truth", msg.SimTruth, attr="truth_pub"),
        Publishes("sim_events", msg.SimEvent, attr="event_pub", cache=64, doc="recoverable"),
        Subscribes("path", msg.Path, handler="on_path", doc="the pop-up goes on the current path"),
    )

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenario", help="built-in world name or world file")
        p.add_argument("--seed", type=int)
        p.add_argument("--time-scale", type=float)
        p.add_argument("--personality", choices=[x.value for x in Personality])
        p.add_argument("--mavlink-target", help="HOST:PORT the autopilot sends to")
        p.add_argument("--ekf-ready", type=float, help="seconds before arming is allowed")
        p.add_argument("--autopilot", choices=["emulated", "ardupilot-sitl"],
                       help="the emulated autopilot or ArduCopter SITL with the simulator as its physics")
        p.add_argument("--sitl", help="the ArduCopter SITL binary (autopilot ardupilot-sitl)")
        p.add_argument("--speedup", type=float, help="SITL's --speedup (autopilot ardupilot-sitl)")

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
        if a.autopilot:
            out.append(f'services.sim.autopilot="{a.autopilot}"')
        if a.sitl:
            out.append(f"services.sim.sitl={json.dumps(a.sitl)}")
        if a.speedup is not None:
            out.append(f"services.sim.sitl_speedup={a.speedup}")
        return out

    def configure(self) -> None:
        st: SimSettings = self.settings
        self.scenario, self.seed = st.scenario, st.seed
        rc = RunnerConfig(time_scale=st.time_scale, truth_hz=st.truth_hz)
        if st.autopilot == "ardupilot-sitl":
            if not st.sitl:
                raise ValueError('autopilot = "ardupilot-sitl" needs the SITL binary: sitl = PATH (--sitl)')
            # before the runner's threads and SITL start: they inherit it
            self.log.info("sim: %s", raise_priority(st.sitl_nice))
            sitl = SitlConfig(binary=st.sitl, defaults=st.sitl_defaults, speedup=st.sitl_speedup,
                              rate_hz=st.sitl_rate_hz, instance=st.sitl_instance, mavlink_target=st.mavlink_target,
                              params=st.params())
            self.runner: SimRunner = make_sitl_runner(load_world(self.scenario, seed=self.seed, density=st.density),
                                                      self.seed, sitl, runner=rc)
        else:
            ap = AutopilotConfig(personality=Personality(st.personality), target=st.mavlink_target,
                                 bind=st.mavlink_bind,
                                 signing_key=load_key(st.signing_key) if st.signing_key else None,
                                 ekf_ready_s=st.ekf_ready_s, params=st.params())
            self.runner = make_runner(self.scenario, self.seed, density=st.density, autopilot=ap, runner=rc)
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
        th, tp = st.mavlink_target
        if isinstance(self.runner, SitlRunner):
            where = "ArduCopter SITL (starts with the service)"
        else:
            assert self.runner.autopilot is not None
            host, port = self.runner.autopilot.address
            where = f"MAVLink udp {host}:{port} -> {th}:{tp} (udpin:{th}:{tp})"
        self.rplidar_where = f"; RPLidar {self.rplidar.device_path}" if self.rplidar is not None else ""
        where += self.rplidar_where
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
        self.runner.start()             # SITL, if it flies, starts here: in the main thread it dies with
        if isinstance(self.runner, SitlRunner):
            self.detail = where = self.runner.process.describe() + self.rplidar_where
            self.log.info("sim %s seed %d: %s", self.scenario, self.seed, where)
            print(f"zenav sim: {where}", flush=True)
        while self.sleep(0.5):
            if not self.runner.running:
                raise RuntimeError("simulation loop stopped unexpectedly")
            s = self.runner.stats
            self.state = "running"
            self.counters["sim.ticks"] = s.ticks
            self.counters["sim.hook_errors"] = s.hook_errors
            self.counters["sim.overruns"] = s.overruns
            if isinstance(self.runner, SitlRunner):
                self.counters["sitl.frames"] = self.runner.frames
                self.counters["sitl.frames_resent"] = self.runner.duplicates
                self.counters["sitl.bad_packets"] = self.runner.bad_packets
            if self.runner.autopilot is not None:
                ls = self.runner.autopilot.link.stats
                self.counters["mavlink.rx"] = ls.rx_messages
                self.counters["mavlink.rx_bad"] = ls.rx_bad
                self.counters["mavlink.rx_unsigned_rejected"] = ls.rx_unsigned_rejected
                self.counters["mavlink.ignored"] = ls.ignored

    def shutdown(self) -> None:
        self.runner.close()
