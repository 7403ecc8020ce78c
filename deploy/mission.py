"""The all-in-one simulated mission behind `zenav sim` (and `make sim`).

It plays the operator on the ground host: it starts the ``sim`` profile (both routers, the
link, every service, the simulator) under the real supervisor, then flies the seed's
experiment through the same interfaces a person would use -- ``fc/command`` queries (arm,
takeoff, land) and a ``mission/goal`` -- while it watches the vehicle (``fc/state``,
``sim/truth``, ``sim/events``, ``slam/pose``, ``path/global``, ``path/status``).

Frames: the simulator's world frame is ENU with its own origin; the autopilot's local frame
(hence fc/state, slam/pose, goals and paths) is ENU anchored at the vehicle's start position,
as a real EKF origin is where the vehicle boots.  ``local = world - start``.

The mission ends with ``OUT/report.json``, ``OUT/map.png`` and ``OUT/trajectory.png``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zenav import messages as m
from zenav.bus import Bus
from zenav.keys import Keys


@dataclass
class MissionConfig:
    scenario: str = "paper-truck"
    seed: int = 1
    altitude_m: float | None = None          # None: the world's mission altitude (1.8 m)
    goal_tolerance_m: float = 0.6
    services_timeout_s: float = 120.0
    arm_timeout_s: float = 90.0
    takeoff_timeout_s: float = 40.0
    flight_timeout_s: float | None = None    # None: follows the route (flight_timeout())
    land_timeout_s: float = 60.0
    inflation_m: float | None = None         # the planner's; None: its default (optimal route)
    cruise_speed_mps: float | None = None    # the local planner's; None: its default
    return_home: bool = False                # after the goal, fly back to the take-off point


#: the flight timeout when the route is short or unknown, and how generous it is: seconds
#: allowed per second of the optimal route flown at cruise speed
FLIGHT_TIMEOUT_MIN_S = 240.0
FLIGHT_TIME_FACTOR = 2.5
#: cell size (m) of the world's truth rasterised for the optimal route
OPTIMAL_RESOLUTION_M = 0.2


def flight_timeout(optimal_m: float | None, cruise_mps: float, factor: float = FLIGHT_TIME_FACTOR,
                   floor_s: float = FLIGHT_TIMEOUT_MIN_S) -> float:
    """Seconds allowed from the goal's acceptance to its arrival: ``factor`` times the optimal
    route at cruise speed, never less than ``floor_s`` (nor when the route is unknown)."""
    if optimal_m is None or not math.isfinite(optimal_m) or not cruise_mps > 0:
        return floor_s
    return max(floor_s, factor * optimal_m / cruise_mps)


def optimal_route(world: Any, altitude: float | None = None, inflation_m: float | None = None,
                  resolution: float = OPTIMAL_RESOLUTION_M) -> tuple[float, np.ndarray]:
    """Length (m) and way-points ((N, 2), world frame) of the shortest route from the world's
    start to its goal on the simulator's truth: the obstacles cut at the flight ``altitude``,
    rasterised, and inflated as the global planner inflates its map (``inflation_m``, default
    the planner's), solved by the planner's exact visibility-graph search.  ``(inf, empty)``
    when there is none."""
    from zenav.services.global_planner.optimal import optimal_path
    from zenav.services.global_planner.problem import PlanningProblem
    from zenav.sim.world import rasterize
    if inflation_m is None:
        inflation_m = planner_inflation()
    grid = rasterize(world, resolution, altitude=altitude)
    problem = PlanningProblem(grid=np.where(grid.occupied, 100, 0).astype(np.int8), resolution=resolution,
                              origin=grid.origin, start=tuple(world.start_xy), goal=tuple(world.goal_xy),
                              inflation_radius_m=float(inflation_m))
    return optimal_path(problem)


def planner_inflation() -> float:
    """The global planner's default inflation radius (m): vehicle radius + mission clearance."""
    from zenav.services.global_planner.settings import PlannerSettings
    return float(PlannerSettings.inflation_radius_m)


def default_cruise_speed() -> float:
    """The local planner's default cruise speed (m/s)."""
    from zenav.services.local_planner.follower import FollowerConfig
    return FollowerConfig().cruise_speed


#: mapper health counters the report reads, when the mapper publishes them: its CPU per scan
#: (a median over recent scans) and the size of its map.  Counters are integers, so the unit
#: is in the name; the first name present wins.
MAPPER_CPU_COUNTERS = (("scan_cpu_us_median", 1e-3), ("cpu_us_per_scan_median", 1e-3),
                       ("scan_cpu_ms_median", 1.0), ("cpu_ms_per_scan_median", 1.0))
MAPPER_MAP_BYTES_COUNTERS = ("map_bytes", "grid_bytes", "map_memory_bytes")


def mapper_health_figures(counters: dict[str, int] | None) -> dict[str, float | None]:
    """``mapper_cpu_ms_per_scan`` and ``mapper_map_mb`` from the mapper's health counters
    (any ``slam.``/``mapper.`` prefix accepted); None for a figure it does not publish."""
    flat: dict[str, int] = {}
    for k, v in (counters or {}).items():
        flat.setdefault(k.rsplit(".", 1)[-1], v)
    cpu = next((flat[k] * scale for k, scale in MAPPER_CPU_COUNTERS if k in flat), None)
    size = next((flat[k] for k in MAPPER_MAP_BYTES_COUNTERS if k in flat), None)
    return {"mapper_cpu_ms_per_scan": None if cpu is None else round(float(cpu), 2),
            "mapper_map_mb": None if size is None else round(float(size) / 1e6, 2)}


def realtime_factors(clock: np.ndarray, window_s: float = 10.0) -> tuple[float | None, float | None]:
    """Real-time factor of the simulator over (host time, sim time) samples (N, 2): simulated
    over wall seconds end to end, and the lowest over any ``window_s`` of wall time."""
    if len(clock) < 2 or clock[-1, 0] - clock[0, 0] <= 0:
        return None, None
    t, sim = clock[:, 0], clock[:, 1]
    whole = float((sim[-1] - sim[0]) / (t[-1] - t[0]))
    if t[-1] - t[0] < window_s:
        return whole, whole
    j = np.searchsorted(t, t + window_s)
    ok = j < len(t)
    i, j = np.flatnonzero(ok), j[ok]
    worst = float(np.min((sim[j] - sim[i]) / (t[j] - t[i])))
    return whole, worst


def process_figures(pid: int | None) -> tuple[float | None, float | None]:
    """(CPU seconds, resident MB) of a local process from /proc; (None, None) if unreadable."""
    import os
    try:
        fields = Path(f"/proc/{int(pid)}/stat").read_text().rsplit(")", 1)[1].split()  # type: ignore[arg-type]
        cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        rss = int(fields[21]) * os.sysconf("SC_PAGE_SIZE") / 1e6
        return cpu, rss
    except (OSError, ValueError, IndexError, TypeError):
        return None, None


@dataclass
class Observations:
    """What the operator's side saw, as time series (host monotonic time, local frame)."""
    t0: float = field(default_factory=time.monotonic)
    truth: list[tuple[float, float, float, float, float]] = field(default_factory=list)  # t,x,y,z,clear
    slam: list[tuple[float, float, float, float]] = field(default_factory=list)         # t,x,y,yaw
    # the same by the producers' wall-clock stamps (truth: publish time; SLAM: its scan's
    # stamp), to compare a pose with the truth of the moment it is the pose of
    truth_at: list[tuple[float, float, float]] = field(default_factory=list)           # stamp,x,y
    slam_at: list[tuple[float, float, float]] = field(default_factory=list)            # scan stamp,x,y
    sim_clock: list[tuple[float, float]] = field(default_factory=list)                 # t, sim time
    health: dict[str, list[tuple[float, m.Health]]] = field(default_factory=dict)      # service -> (t, beat)
    state: m.VehicleState | None = None
    state_seqs: list[int] = field(default_factory=list)
    state_log: list[m.VehicleState] = field(default_factory=list)
    state_rx: list[float] = field(default_factory=list)       # wall-clock receive time of each
    pose_seqs: list[int] = field(default_factory=list)
    paths: list[m.Path] = field(default_factory=list)
    statuses: list[m.PlanStatus] = field(default_factory=list)
    events: list[m.SimEvent] = field(default_factory=list)
    corrections: list[tuple[float, m.SlamCorrection]] = field(default_factory=list)     # t, slam/correction
    setpoint_modes: list[tuple[float, str, str]] = field(default_factory=list)   # t, mode, reason
    scans: list[tuple[float, int]] = field(default_factory=list)    # t, returns in the lidar/scan
    link: list[tuple[float, bool]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def now(self) -> float:
        return time.monotonic() - self.t0


class Observer:
    """Subscribes to everything the report needs; callbacks only append."""

    def __init__(self, bus: Bus, keys: Keys, start_world: tuple[float, float]):
        self.obs = Observations()
        self.start = start_world
        o = self.obs
        bus.subscribe(keys.fc_state, m.VehicleState, self._on_state, fill=True)
        bus.subscribe(keys.sim_truth, m.SimTruth, self._on_truth)
        bus.subscribe(keys.sim_events, m.SimEvent, lambda e, k: self._add(o.events, e), recover=True)
        bus.subscribe(keys.slam_pose, m.Pose, self._on_pose, fill=True)
        bus.subscribe(keys.slam_correction, m.SlamCorrection,
                      lambda c, k: self._add(o.corrections, (o.now(), c)))
        bus.subscribe(keys.path, m.Path, lambda p, k: self._add(o.paths, p))
        bus.subscribe(keys.path_status, m.PlanStatus, lambda s, k: self._add(o.statuses, s))
        bus.subscribe(keys.setpoint, m.Setpoint,
                      lambda s, k: self._add(o.setpoint_modes, (o.now(), s.mode, s.reason)))
        bus.subscribe(keys.scan, m.Scan,   # a no-return beam is +inf: the others are returns
                      lambda s, k: self._add(o.scans, (o.now(), int(np.isfinite(s.ranges).sum()))))
        for name in self.HEALTH_OF:
            bus.subscribe(keys.health(name), m.Health, self._on_health)

    #: services whose heartbeats the report reads (the sim's tick counters, the mapper's figures)
    HEALTH_OF = ("sim", "mapper")

    def _on_health(self, h: m.Health, key: str) -> None:
        with self.obs.lock:
            self.obs.health.setdefault(h.service, []).append((self.obs.now(), h))

    def _add(self, lst: list, item: Any) -> None:
        with self.obs.lock:
            lst.append(item)

    def _on_state(self, s: m.VehicleState, key: str) -> None:
        with self.obs.lock:
            self.obs.state = s
            self.obs.state_seqs.append(s.seq)
            self.obs.state_log.append(s)
            self.obs.state_rx.append(time.time())

    def _on_truth(self, t: m.SimTruth, key: str) -> None:
        x, y, z = t.position
        lx, ly = x - self.start[0], y - self.start[1]
        # the simulator's clearance is from the airframe's edge and counts popped-up obstacles
        edge = t.clearance_m
        with self.obs.lock:
            self.obs.truth.append((self.obs.now(), lx, ly, z, edge))
            self.obs.truth_at.append((t.stamp, lx, ly))
            self.obs.sim_clock.append((self.obs.now(), t.sim_time))

    def _on_pose(self, p: m.Pose, key: str) -> None:
        with self.obs.lock:
            self.obs.slam.append((self.obs.now(), p.x, p.y, p.yaw))
            if p.scan_stamp > 0:
                self.obs.slam_at.append((p.scan_stamp, p.x, p.y))
            self.obs.pose_seqs.append(p.seq)


class MissionFailed(RuntimeError):
    pass


class Mission:
    """One mission run against a running sim profile (the caller starts and stops it)."""

    def __init__(self, bus: Bus, keys: Keys, world: Any, cfg: MissionConfig,
                 say: Callable[[str], None] = print):
        self.bus, self.keys, self.world, self.cfg, self.say = bus, keys, world, cfg, say
        self.start = (float(world.start_xy[0]), float(world.start_xy[1]))
        self.goal_local = (world.goal_xy[0] - self.start[0], world.goal_xy[1] - self.start[1])
        self.target = self.goal_local               # where the current leg goes (local frame)
        self.altitude = cfg.altitude_m or float(world.mission_altitude)
        self.observer = Observer(bus, keys, self.start)
        from zenav.link import LinkMonitor
        self.link = LinkMonitor(bus, keys, "onboard",
                                on_change=lambda up, t: self.observer._add(self.obs.link, (t, up)))
        self.phase = "starting"
        self.t_takeoff: float | None = None
        self.t_landed: float | None = None
        self.optimal_m: float | None = None
        self.optimal_inflation_m: float | None = None
        self.optimal_path = np.zeros((0, 2))       # local frame
        self.flight_timeout_s = cfg.flight_timeout_s or FLIGHT_TIMEOUT_MIN_S
        self.mapper_at_takeoff: tuple[float | None, int | None] = (None, None)   # CPU s, scans
        self.command_retries = 0                   # commands sent again after a lost reply

    def plan_reference(self) -> None:
        """The optimal route on the truth (for the report's path ratio) and the flight timeout
        that follows from it."""
        from zenav.sim.simulator import VehicleConfig
        t0 = time.monotonic()
        # the planner's inflation; a world too tight for it (a 2 m door) is judged against the
        # route that only keeps the airframe clear.  The reference never fails the mission.
        try:
            for inflation in (self.cfg.inflation_m or planner_inflation(), VehicleConfig().radius):
                length, path = optimal_route(self.world, self.altitude, inflation)
                if math.isfinite(length):
                    self.optimal_m, self.optimal_inflation_m = length, inflation
                    self.optimal_path = path - np.asarray(self.start)
                    break
        except Exception as exc:  # noqa: BLE001 - report without a reference rather than not fly
            self.say(f"  no optimal route: {exc!r}")
        cruise = self.cfg.cruise_speed_mps or default_cruise_speed()
        self.flight_timeout_s = self.cfg.flight_timeout_s or flight_timeout(self.optimal_m, cruise)
        if self.cfg.return_home and self.optimal_m is not None:
            self.optimal_m *= 2.0                   # there and back: the same shortest route twice
        self.say(f"[{self.obs.now():6.1f} s] optimal route on the truth "
                 f"{'none' if self.optimal_m is None else f'{self.optimal_m:.1f} m'} "
                 f"({time.monotonic() - t0:.1f} s); flight timeout {self.flight_timeout_s:.0f} s")

    # ---------------------------------------------------------------- helpers
    @property
    def obs(self) -> Observations:
        return self.observer.obs

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self.say(f"[{self.obs.now():6.1f} s] phase: {phase}")

    def command(self, action: str, timeout_s: float, **kw: Any) -> m.CommandReply:
        from zenav import commands
        req = m.Command(action=action, timeout_s=timeout_s, **kw)
        reply, attempts = commands.send(self.bus, self.keys.fc_command, req, wait_s=timeout_s + 5.0)
        if attempts > 1:
            self.command_retries += attempts - 1
        if reply is None:
            return m.CommandReply(action=action, success=False,
                                  reason=f"no reply from fc_bridge ({attempts} attempt(s))")
        return reply

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str, period_s: float = 0.1) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(period_s)
        raise MissionFailed(f"timed out after {timeout_s:.0f} s waiting for {what}")

    def distance_to_goal(self) -> float | None:
        """From the vehicle (truth) to the current leg's target."""
        with self.obs.lock:
            if not self.obs.truth:
                return None
            _, x, y, _, _ = self.obs.truth[-1]
        return math.hypot(self.target[0] - x, self.target[1] - y)

    # ---------------------------------------------------------------- phases
    def wait_for_services(self, names: list[str]) -> None:
        self._set_phase("waiting for services")
        want = {self.keys.health(n) for n in names}
        self.wait(lambda: want <= set(self.bus.alive(self.keys.health_all, 0.5)),
                  self.cfg.services_timeout_s, f"services {', '.join(sorted(names))}", 0.5)

    def arm(self) -> None:
        self._set_phase("waiting for the autopilot")
        self.wait(lambda: self.obs.state is not None and self.obs.state.fc_link == "up",
                  self.cfg.arm_timeout_s, "fc/state with the FC link up")
        deadline = time.monotonic() + self.cfg.arm_timeout_s
        # the autopilot's estimator first (fc/state ekf_ok, gps_ok): arming is then accepted at
        # once, instead of at the next of fc_bridge's back-off retries (seconds: at SITL's
        # --speedup, a good part of the flight).  Not a condition: the attempts below follow
        # anyway, and say why they are refused.
        while time.monotonic() < deadline and not (self.obs.state is not None and self.obs.state.ekf_ok
                                                   and self.obs.state.gps_ok):
            time.sleep(0.1)
        self._set_phase("arming")
        while True:
            r = self.command("arm", 10.0)
            if r.success:
                return
            self.say(f"  arm refused: {r.reason}")
            if time.monotonic() > deadline:
                raise MissionFailed(f"could not arm: {r.reason}")
            time.sleep(2.0)

    def takeoff(self) -> None:
        self._set_phase(f"takeoff to {self.altitude:.1f} m")
        r = self.command("takeoff", self.cfg.takeoff_timeout_s, altitude=self.altitude)
        if not r.success:
            raise MissionFailed(f"takeoff refused: {r.reason}")
        self.t_takeoff = self.obs.now()
        self.mapper_at_takeoff = self._mapper_process()

    def _mapper_process(self) -> tuple[float | None, int | None]:
        """The mapper process's CPU seconds (from /proc: sim mode runs it on this machine) and
        its scans processed, from its latest heartbeat."""
        with self.obs.lock:
            beats = list(self.obs.health.get("mapper", []))
        if not beats:
            return None, None
        h = beats[-1][1]
        return process_figures(h.pid)[0], h.counters.get("scans_processed")

    def fly_to_goal(self, goal_id: int = 1, target: tuple[float, float] | None = None) -> None:
        """Send goal ``goal_id`` at ``target`` (local frame; default the world's goal) and wait
        until the vehicle stops within the goal tolerance of it."""
        self.target = self.goal_local if target is None else target
        self._set_phase(f"goal #{goal_id} ({self.target[0]:.1f}, {self.target[1]:.1f}) sent")
        goal = m.Goal(goal_id=goal_id, x=self.target[0], y=self.target[1], z=self.altitude)
        if not hasattr(self, "_goal_pub"):
            self._goal_pub = self.bus.publisher(self.keys.goal, m.Goal, cache=1)   # a restarted planner gets it
        pub = self._goal_pub
        # The goal is re-sent every second until the planner answers it (a late subscriber misses
        # one put); "planning" (e.g. waiting for the first map) is not an answer yet.  The answer
        # is looked for more often: a sim that runs faster than real time (SITL --speedup) flies
        # the whole mission in seconds.
        sent = [-math.inf]

        def answered() -> bool:
            if time.monotonic() - sent[0] >= 1.0:
                pub.put(goal)
                sent[0] = time.monotonic()
            return any(s.goal_id == goal_id and s.state != "planning" for s in self.obs.statuses)

        self.wait(answered, 60.0, "the global planner's answer to the goal", 0.1)
        st = [s for s in self.obs.statuses if s.goal_id == goal_id and s.state != "planning"][-1]
        if st.state in ("refused", "failed"):
            raise MissionFailed(f"goal {st.state}: {st.reason}")
        self._set_phase("flying")
        deadline = time.monotonic() + self.flight_timeout_s
        last_print = 0.0
        while time.monotonic() < deadline:
            d = self.distance_to_goal()
            s = self.obs.state
            speed = math.hypot(*s.velocity[:2]) if s else 0.0
            if d is not None and d < self.cfg.goal_tolerance_m and speed < 0.3:
                self.say(f"[{self.obs.now():6.1f} s] goal reached ({d:.2f} m)")
                return
            if time.monotonic() - last_print > 2.0:
                last_print = time.monotonic()
                mode = self.obs.setpoint_modes[-1][1] if self.obs.setpoint_modes else "?"
                self.say(f"[{self.obs.now():6.1f} s]   distance to goal "
                         f"{'?' if d is None else f'{d:5.1f} m'}, speed {speed:.1f} m/s, "
                         f"local planner {mode}, paths {len(self.obs.paths)}, "
                         f"collisions {self.collisions()}")
            time.sleep(0.1)
        raise MissionFailed(f"goal not reached within {self.flight_timeout_s:.0f} s")

    def land(self) -> None:
        self._set_phase("landing")
        r = self.command("land", self.cfg.land_timeout_s)
        if not r.success:
            raise MissionFailed(f"land refused: {r.reason}")
        self.wait(lambda: self.obs.state is not None and not self.obs.state.armed,
                  self.cfg.land_timeout_s, "disarm after landing")
        self.t_landed = self.obs.now()

    def collisions(self) -> int:
        return sum(1 for e in self.obs.events if e.kind == "collision")

    # ---------------------------------------------------------------- run + report
    def run(self, services: list[str]) -> dict[str, Any]:
        error = ""
        # The reference route (seconds of CPU on a large world) is only needed once the goal is
        # sent: it is planned while the services start and the vehicle arms and takes off.
        reference = threading.Thread(target=self.plan_reference, name="reference-route", daemon=True)
        reference.start()
        try:
            self.wait_for_services(services)
            self.arm()
            self.takeoff()
            reference.join()
            self.fly_to_goal()
            if self.cfg.return_home:
                self.fly_to_goal(2, (0.0, 0.0))
            self.land()
            self._set_phase("done")
        except MissionFailed as exc:
            error = str(exc)
            self.say(f"mission failed in phase '{self.phase}': {error}")
            if self.obs.setpoint_modes:
                _, mode, why = self.obs.setpoint_modes[-1]
                self.say(f"  local planner: {mode}: {why}")
            if self.obs.state is not None and self.obs.state.armed:
                self.command("land", 30.0)
        reference.join()
        return self.report(error)

    def report(self, error: str) -> dict[str, Any]:
        o = self.obs
        with o.lock:
            truth = np.array(o.truth) if o.truth else np.zeros((0, 5))
            seqs = list(o.state_seqs)
        d = self.distance_to_goal()
        fly = truth
        if self.t_takeoff is not None:
            t_end = self.t_landed if self.t_landed is not None else math.inf
            fly = truth[(truth[:, 0] >= self.t_takeoff) & (truth[:, 0] <= t_end)] if len(truth) else truth
        airborne = fly[fly[:, 3] > 0.3] if len(fly) else fly
        path_len = float(np.sum(np.hypot(np.diff(fly[:, 1]), np.diff(fly[:, 2])))) if len(fly) > 1 else 0.0
        reached = d is not None and d < self.cfg.goal_tolerance_m and self.phase in ("landing", "done")
        missing = 0
        if seqs:
            uniq = sorted(set(seqs))
            missing = (uniq[-1] - uniq[0] + 1) - len(uniq)
        link_drops = sum(1 for _, up in o.link if not up)
        with o.lock:
            truth_at = np.array(sorted(o.truth_at)) if o.truth_at else np.zeros((0, 3))
            slam_at = np.array(o.slam_at) if o.slam_at else np.zeros((0, 3))
        slam_err = slam_errors(truth_at, slam_at)
        rep = {
            "success": bool(reached and self.collisions() == 0 and self.phase == "done"),
            "reached_goal": bool(reached),
            "goal_error_m": None if d is None else round(d, 3),
            "collisions": self.collisions(),
            "min_clearance_m": round(float(airborne[:, 4].min()), 3) if len(airborne) else None,
            "flight_time_s": (round(self.t_landed - self.t_takeoff, 2)
                              if self.t_takeoff is not None and self.t_landed is not None else None),
            "path_length_m": round(path_len, 2),
            "replans": max(0, len({p.seq for p in o.paths}) - 1),
            "link_dropouts": link_drops,
            "command_retries": self.command_retries,
            "samples_lost": missing + int(self.bus.counters.get("rx_missed.fc/state", 0)),
            "slam_error_m_median": round(float(np.median(slam_err)), 3) if len(slam_err) else None,
            "slam_error_m_max": round(float(slam_err.max()), 3) if len(slam_err) else None,
            **loop_closure_figures(truth_at, slam_at, [c for _, c in o.corrections],
                                   self._mapper_counter("loop_closures")),
            "scans_without_returns_fraction": no_return_fraction(o.scans, self.t_takeoff, self.t_landed),
            **self.scale_figures(path_len if reached else None),
            "phase": self.phase,
            "error": error,
            "scenario": self.cfg.scenario,
            "seed": self.cfg.seed,
            "goal_local": list(self.goal_local),
            "return_home": self.cfg.return_home,
            "altitude_m": self.altitude,
        }
        return rep

    def _mapper_counter(self, name: str) -> int | None:
        with self.obs.lock:
            beats = list(self.obs.health.get("mapper", []))
        return beats[-1][1].counters.get(name) if beats else None

    def scale_figures(self, flown_m: float | None) -> dict[str, Any]:
        """The route against the optimal one, the simulator's real-time factor over the flight
        and the mapper's cost at its end."""
        o = self.obs
        t0 = self.t_takeoff if self.t_takeoff is not None else 0.0
        t1 = self.t_landed if self.t_landed is not None else math.inf
        with o.lock:
            clock = np.array([c for c in o.sim_clock if t0 <= c[0] <= t1]).reshape(-1, 2)
            sim_beats = [h for t, h in o.health.get("sim", []) if t0 <= t <= t1]
            mapper_beats = list(o.health.get("mapper", []))
        rtf, rtf_min = realtime_factors(clock)
        overruns = (sim_beats[-1].counters.get("sim.overruns", 0) - sim_beats[0].counters.get("sim.overruns", 0)
                    if sim_beats else None)
        out: dict[str, Any] = {
            "optimal_length_m": None if self.optimal_m is None else round(self.optimal_m, 2),
            "optimal_inflation_m": self.optimal_inflation_m,
            "path_ratio": (round(flown_m / self.optimal_m, 3)
                           if flown_m is not None and self.optimal_m else None),
            "realtime_factor": None if rtf is None else round(rtf, 3),
            "realtime_factor_min_10s": None if rtf_min is None else round(rtf_min, 3),
            "sim_overruns": overruns,
            "flight_timeout_s": round(self.flight_timeout_s, 1),
        }
        last = mapper_beats[-1][1] if mapper_beats else None
        out.update(mapper_health_figures(last.counters if last else None))
        # the mapper's CPU per scan is a median over its recent scans: its median over the
        # heartbeats of the flight (a vehicle on the ground after landing scans cheaply)
        during = [mapper_health_figures(h.counters)["mapper_cpu_ms_per_scan"]
                  for t, h in mapper_beats if t0 <= t <= t1]
        during = [v for v in during if v is not None]
        if during:
            out["mapper_cpu_ms_per_scan"] = round(float(np.median(during)), 2)
        cpu1, rss = process_figures(last.pid) if last else (None, None)
        cpu0, scans0 = self.mapper_at_takeoff
        scans1 = last.counters.get("scans_processed") if last else None
        per_scan = None
        if None not in (cpu0, cpu1, scans0, scans1) and scans1 > scans0:  # type: ignore[operator]
            per_scan = round((cpu1 - cpu0) / (scans1 - scans0) * 1e3, 2)  # type: ignore[operator]
        out["mapper_process_cpu_ms_per_scan"] = per_scan
        out["mapper_rss_mb"] = None if rss is None else round(rss, 1)
        return out


def no_return_fraction(scans: list[tuple[float, int]], t0: float | None, t1: float | None) -> float | None:
    """Of the lidar scans between takeoff ``t0`` and landing ``t1`` (t, returns), the fraction
    with no return at all (nothing within the lidar's range: open ground)."""
    if t0 is None:
        return None
    n = [r for t, r in list(scans) if t0 <= t <= (math.inf if t1 is None else t1)]
    return round(sum(1 for r in n if r == 0) / len(n), 3) if n else None


#: the SLAM error "at the end" of a flight: the median over its last this many poses
END_POSES = 20


def loop_closure_figures(truth: np.ndarray, slam: np.ndarray, corrections: list[m.SlamCorrection],
                         closures: int | None) -> dict[str, Any]:
    """``loop_closures`` (the mapper's count), ``corrections`` (slam/correction messages seen),
    ``slam_error_before_closure_m`` (the largest SLAM error of the poses before the scan that
    closed the first loop: the drift the closure found), ``slam_error_end_m`` (the median of the
    last ``END_POSES`` poses' errors) and ``first_correction_m`` (how far it moved the map)."""
    out: dict[str, Any] = {"loop_closures": closures, "corrections": len(corrections),
                           "slam_error_before_closure_m": None, "slam_error_end_m": None,
                           "first_correction_m": None}
    slam = slam[np.argsort(slam[:, 0], kind="stable")] if len(slam) else slam
    err = slam_errors(truth, slam)
    if len(err) == 0:
        return out
    stamps = slam[(slam[:, 0] >= truth[0, 0]) & (slam[:, 0] <= truth[-1, 0]), 0]
    out["slam_error_end_m"] = round(float(np.median(err[-END_POSES:])), 3)
    first = next((c for c in corrections if c.closed_at > 0), None)
    if first is not None:
        before = err[stamps < first.closed_at]
        out["slam_error_before_closure_m"] = round(float(before.max()), 3) if len(before) else None
        out["first_correction_m"] = round(first.shift_m, 3)
    return out


def slam_errors(truth: np.ndarray, slam: np.ndarray) -> np.ndarray:
    """Horizontal distance (m) of every SLAM pose (t, x, y, ...) from the ground truth (t, x,
    y, ...) interpolated at the pose's time (its scan's stamp); both in the local frame."""
    if len(truth) < 2 or len(slam) == 0:
        return np.zeros(0)
    t = slam[:, 0]
    inside = (t >= truth[0, 0]) & (t <= truth[-1, 0])
    tx = np.interp(t[inside], truth[:, 0], truth[:, 1])
    ty = np.interp(t[inside], truth[:, 0], truth[:, 2])
    return np.hypot(slam[inside, 1] - tx, slam[inside, 2] - ty)


def spawned_obstacles(world: Any, events: Any) -> list[Any]:
    """The obstacles that appeared during the flight: the pop-up where the simulator placed it
    (on the path, turned across it: its ``sim/events`` position and yaw), not where the world
    file puts it by default."""
    from zenav.sim.world import moved_obstacle
    if world.popup is None:
        return []
    return [moved_obstacle(world.popup.obstacle, e.position[:2], yaw=e.yaw)
            for e in events if e.kind == "popup" and e.position is not None]


def map_quality(grid: m.Grid, world: Any, start_world: tuple[float, float],
                tolerance_m: float = 0.5, spawned: Any = ()) -> dict[str, float]:
    """How true the mapper's grid is to the world: the area (m2) of occupied cells farther than
    ``tolerance_m`` from every real obstacle (ghost walls: ground strikes, a diverged pose),
    beside the area of all occupied cells.  The grid is in the mission's local frame (start at
    the origin); the obstacles ``spawned`` during the flight (:func:`spawned_obstacles`) count
    as real."""
    from scipy import ndimage

    from zenav.sim.world import rasterize
    c = np.asarray(grid.cells)
    occupied = c >= 50
    res = float(grid.resolution)
    h, w = c.shape
    lo = (grid.origin[0] + start_world[0], grid.origin[1] + start_world[1])
    truth = rasterize(world, res, bounds=(lo, (lo[0] + w * res, lo[1] + h * res)), extra=spawned)
    t = truth.occupied[:h, :w]
    if t.shape != occupied.shape:                      # ceil() may add nothing, never remove
        t = np.pad(t, ((0, h - t.shape[0]), (0, w - t.shape[1])))
    far = ndimage.distance_transform_edt(~t) * res > tolerance_m if t.any() else np.ones_like(t)
    cell = res * res
    return {"map_occupied_m2": round(float(occupied.sum()) * cell, 2),
            "map_ghost_m2": round(float((occupied & far).sum()) * cell, 2)}


def write_plots(out: Path, mission: Mission, grid: m.Grid | None) -> list[Path]:
    """map.png (the mapper's grid) and trajectory.png (truth, SLAM pose, paths, obstacles);
    also the grid itself as ROS map_server files (map.yaml + map.pgm), which
    ``zenav bench planners --cases`` and the global planner's offline tools read."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zenav.sim.world import rasterize
    made = []
    o = mission.obs
    sx, sy = mission.start
    if grid is not None:
        from zenav.occupancy import GridMap, save_map
        made.append(save_map(out / "map.yaml", GridMap(np.asarray(grid.cells), float(grid.resolution),
                                                      (float(grid.origin[0]), float(grid.origin[1])))))
        fig, ax = plt.subplots(figsize=(7, 6))
        c = np.asarray(grid.cells, dtype=float)
        img = np.where(c < 0, 0.5, 1.0 - c / 100.0)
        h, w = c.shape
        ox, oy = grid.origin
        ax.imshow(img, origin="lower", cmap="gray", vmin=0, vmax=1,
                  extent=(ox, ox + w * grid.resolution, oy, oy + h * grid.resolution))
        ax.set_title(f"mapper grid ({w}x{h} at {grid.resolution:g} m)")
        ax.set_xlabel("x east (m, local)")
        ax.set_ylabel("y north (m, local)")
        fig.savefig(out / "map.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        made.append(out / "map.png")
    # the figure follows the world's shape; a large world gets a larger, sharper figure so a
    # 0.3 m tree still shows at 200 m across
    span = np.subtract(mission.world.bounds_max, mission.world.bounds_min)
    big = float(span.max()) > 60.0
    width = 14.0 if big else 9.0
    fig, ax = plt.subplots(figsize=(width, max(4.0, min(width, width * span[1] / span[0]) + 1.0)))
    res = 0.1
    occ = rasterize(mission.world, res, altitude=mission.altitude, extra=spawned_obstacles(mission.world, o.events))
    ny, nx = occ.occupied.shape
    ax.imshow(np.where(occ.occupied, 0.2, 1.0), origin="lower", cmap="gray", vmin=0, vmax=1,
              extent=(occ.origin[0] - sx, occ.origin[0] - sx + nx * res,
                      occ.origin[1] - sy, occ.origin[1] - sy + ny * res))
    if len(mission.optimal_path):
        op = mission.optimal_path
        ax.plot(op[:, 0], op[:, 1], "-", color="orange", lw=1.2, alpha=0.9,
                label=f"optimal on the truth ({mission.optimal_m:.0f} m)")
    for i, p in enumerate(o.paths):
        pts = np.asarray(p.points)
        last = i == len(o.paths) - 1
        ax.plot(pts[:, 0], pts[:, 1], "--", lw=1, alpha=1.0 if last or i < 6 else 0.4,
                label=f"global path #{p.seq}" if i < 5 or last else None)
    if o.truth:
        t = np.array(o.truth)
        ax.plot(t[:, 1], t[:, 2], "b-", lw=1.5 if big else 2, label="truth")
    if o.slam:
        s = np.array(o.slam)
        ax.plot(s[:, 1], s[:, 2], "g:", lw=1.5, label="SLAM pose")
    ax.plot([0], [0], "ko", label="start")
    ax.plot([mission.goal_local[0]], [mission.goal_local[1]], "r*", ms=14, label="goal")
    for e in o.events:
        if e.kind == "collision" and e.position is not None:
            ax.plot([e.position[0] - sx], [e.position[1] - sy], "rx", ms=12)
    # the world and the true flight set the view: a diverged SLAM pose must not shrink the map
    lo = np.asarray(mission.world.bounds_min, float) - (sx, sy)
    hi = np.asarray(mission.world.bounds_max, float) - (sx, sy)
    if o.truth:
        t = np.array(o.truth)
        lo, hi = np.minimum(lo, t[:, 1:3].min(axis=0)), np.maximum(hi, t[:, 1:3].max(axis=0))
    pad = 0.03 * float((hi - lo).max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m, local)")
    ax.set_ylabel("y north (m, local)")
    title = f"{mission.cfg.scenario} (seed {mission.cfg.seed})"
    if o.truth and mission.optimal_m:
        t = np.array(o.truth)
        flown = float(np.sum(np.hypot(np.diff(t[:, 1]), np.diff(t[:, 2]))))
        title += f": flown {flown:.0f} m, optimal {mission.optimal_m:.0f} m"
    ax.set_title(title)
    if big:
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        ax.legend(loc="best", fontsize=8)
    fig.savefig(out / "trajectory.png", dpi=130 if big else 110, bbox_inches="tight")
    plt.close(fig)
    made.append(out / "trajectory.png")
    return made


def save_report(out: Path, report: dict[str, Any]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "report.json"
    p.write_text(json.dumps(report, indent=2))
    return p
