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
    flight_timeout_s: float = 240.0
    land_timeout_s: float = 60.0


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
    state: m.VehicleState | None = None
    state_seqs: list[int] = field(default_factory=list)
    state_log: list[m.VehicleState] = field(default_factory=list)
    state_rx: list[float] = field(default_factory=list)       # wall-clock receive time of each
    pose_seqs: list[int] = field(default_factory=list)
    paths: list[m.Path] = field(default_factory=list)
    statuses: list[m.PlanStatus] = field(default_factory=list)
    events: list[m.SimEvent] = field(default_factory=list)
    setpoint_modes: list[tuple[float, str, str]] = field(default_factory=list)   # t, mode, reason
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
        bus.subscribe(keys.fc_state, m.VehicleState, self._on_state, recover=True)
        bus.subscribe(keys.sim_truth, m.SimTruth, self._on_truth)
        bus.subscribe(keys.sim_events, m.SimEvent, lambda e, k: self._add(o.events, e), recover=True)
        bus.subscribe(keys.slam_pose, m.Pose, self._on_pose, recover=True)
        bus.subscribe(keys.path, m.Path, lambda p, k: self._add(o.paths, p))
        bus.subscribe(keys.path_status, m.PlanStatus, lambda s, k: self._add(o.statuses, s))
        bus.subscribe(keys.setpoint, m.Setpoint,
                      lambda s, k: self._add(o.setpoint_modes, (o.now(), s.mode, s.reason)))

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
        self.altitude = cfg.altitude_m or float(world.mission_altitude)
        self.observer = Observer(bus, keys, self.start)
        from zenav.link import LinkMonitor
        self.link = LinkMonitor(bus, keys, "onboard",
                                on_change=lambda up, t: self.observer._add(self.obs.link, (t, up)))
        self.phase = "starting"
        self.t_takeoff: float | None = None
        self.t_landed: float | None = None

    # ---------------------------------------------------------------- helpers
    @property
    def obs(self) -> Observations:
        return self.observer.obs

    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self.say(f"[{self.obs.now():6.1f} s] phase: {phase}")

    def command(self, action: str, timeout_s: float, **kw: Any) -> m.CommandReply:
        req = m.Command(action=action, timeout_s=timeout_s, **kw)
        replies = self.bus.query(self.keys.fc_command, req, m.CommandReply, timeout_s=timeout_s + 5.0)
        if not replies:
            return m.CommandReply(action=action, success=False, reason="no reply from fc_bridge")
        return replies[0]

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str, period_s: float = 0.1) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(period_s)
        raise MissionFailed(f"timed out after {timeout_s:.0f} s waiting for {what}")

    def distance_to_goal(self) -> float | None:
        with self.obs.lock:
            if not self.obs.truth:
                return None
            _, x, y, _, _ = self.obs.truth[-1]
        return math.hypot(self.goal_local[0] - x, self.goal_local[1] - y)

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
        self._set_phase("arming")
        deadline = time.monotonic() + self.cfg.arm_timeout_s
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

    def fly_to_goal(self) -> None:
        self._set_phase(f"goal ({self.goal_local[0]:.1f}, {self.goal_local[1]:.1f}) sent")
        goal = m.Goal(goal_id=1, x=self.goal_local[0], y=self.goal_local[1], z=self.altitude)
        pub = self.bus.publisher(self.keys.goal, m.Goal, cache=1)   # a restarted planner gets it
        # The goal is re-sent until the planner answers it (a late subscriber misses one put);
        # "planning" (e.g. waiting for the first map) is not an answer yet.
        def answered() -> bool:
            pub.put(goal)
            return any(s.goal_id == 1 and s.state != "planning" for s in self.obs.statuses)

        self.wait(answered, 60.0, "the global planner's answer to the goal", 1.0)
        st = [s for s in self.obs.statuses if s.goal_id == 1 and s.state != "planning"][-1]
        if st.state in ("refused", "failed"):
            raise MissionFailed(f"goal {st.state}: {st.reason}")
        self._set_phase("flying")
        deadline = time.monotonic() + self.cfg.flight_timeout_s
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
        raise MissionFailed(f"goal not reached within {self.cfg.flight_timeout_s:.0f} s")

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
        try:
            self.wait_for_services(services)
            self.arm()
            self.takeoff()
            self.fly_to_goal()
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
            "samples_lost": missing + int(self.bus.counters.get("rx_missed.fc/state", 0)),
            "slam_error_m_median": round(float(np.median(slam_err)), 3) if len(slam_err) else None,
            "slam_error_m_max": round(float(slam_err.max()), 3) if len(slam_err) else None,
            "phase": self.phase,
            "error": error,
            "scenario": self.cfg.scenario,
            "seed": self.cfg.seed,
            "goal_local": list(self.goal_local),
            "altitude_m": self.altitude,
        }
        return rep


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


def map_quality(grid: m.Grid, world: Any, start_world: tuple[float, float],
                tolerance_m: float = 0.5) -> dict[str, float]:
    """How true the mapper's grid is to the world: the area (m2) of occupied cells farther than
    ``tolerance_m`` from every real obstacle (ghost walls: ground strikes, a diverged pose),
    beside the area of all occupied cells.  The grid is in the mission's local frame (start at
    the origin); the popup obstacle counts as real."""
    from scipy import ndimage

    from zenav.sim.world import rasterize
    c = np.asarray(grid.cells)
    occupied = c >= 50
    res = float(grid.resolution)
    h, w = c.shape
    lo = (grid.origin[0] + start_world[0], grid.origin[1] + start_world[1])
    truth = rasterize(world, res, bounds=(lo, (lo[0] + w * res, lo[1] + h * res)), include_popup=True)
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
        from zenav.services.global_planner.maps import GridMap, save_map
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
    fig, ax = plt.subplots(figsize=(9, 7))
    occ = rasterize(mission.world, 0.1, altitude=mission.altitude, include_popup=True)
    ny, nx = occ.occupied.shape
    ax.imshow(np.where(occ.occupied, 0.2, 1.0), origin="lower", cmap="gray", vmin=0, vmax=1,
              extent=(occ.origin[0] - sx, occ.origin[0] - sx + nx * 0.1,
                      occ.origin[1] - sy, occ.origin[1] - sy + ny * 0.1))
    for i, p in enumerate(o.paths):
        pts = np.asarray(p.points)
        ax.plot(pts[:, 0], pts[:, 1], "--", lw=1, label=f"global path #{p.seq}" if i < 6 else None)
    if o.truth:
        t = np.array(o.truth)
        ax.plot(t[:, 1], t[:, 2], "b-", lw=2, label="truth")
    if o.slam:
        s = np.array(o.slam)
        ax.plot(s[:, 1], s[:, 2], "g:", lw=1.5, label="SLAM pose")
    ax.plot([0], [0], "ko", label="start")
    ax.plot([mission.goal_local[0]], [mission.goal_local[1]], "r*", ms=14, label="goal")
    for e in o.events:
        if e.kind == "collision" and e.position is not None:
            ax.plot([e.position[0] - sx], [e.position[1] - sy], "rx", ms=12)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m, local)")
    ax.set_ylabel("y north (m, local)")
    ax.set_title(f"{mission.cfg.scenario} (seed {mission.cfg.seed})")
    ax.legend(loc="best", fontsize=8)
    fig.savefig(out / "trajectory.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    made.append(out / "trajectory.png")
    return made


def save_report(out: Path, report: dict[str, Any]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "report.json"
    p.write_text(json.dumps(report, indent=2))
    return p
