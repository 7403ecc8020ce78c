"""The steppable simulator core: a pybullet (DIRECT) scene built from a :class:`World`, a
heavy octocopter rigid body driven by thrust and torques from the cascaded controllers of
:mod:`zenav.sim.control`, contact detection reported as events, ground truth and the lidar.

It knows nothing of MAVLink or Zenoh: the emulated autopilot (:mod:`zenav.sim.autopilot`) decides
*what* the vehicle should do and hands it a :class:`VehicleCommand`; the runner
(:mod:`zenav.sim.runner`) calls :meth:`Simulator.step` in real time.

Frames: ENU world (x east, y north, z up), FLU body.  The truth position is the body's
centre of mass; standing on the ground it is ``rest_height`` above z = 0.
"""

from __future__ import annotations

import enum
import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from zenav.sim._pybullet import pb
from zenav.sim.control import (
    ControlGains,
    ControlLimits,
    PositionController,
    Setpoint,
    attitude_torque,
    desired_rotation,
    thrust_vector,
)
from zenav.sim.lidar import Lidar, LidarConfig
from zenav.sim.world import Box, Cylinder, Obstacle, World, moved_obstacle

#: Collision filter groups: rays see the world, never the vehicle itself.
GROUP_WORLD = 1
GROUP_VEHICLE = 2
#: Sides of the prism standing in for a cylinder obstacle.
CYLINDER_SIDES = 32


def _obstacle_mesh(obs: Obstacle) -> tuple[np.ndarray, np.ndarray]:
    """World-frame vertices (V, 3) and outward-wound triangles (T, 3) of an obstacle: a box,
    or a cylinder as a :data:`CYLINDER_SIDES`-sided prism (radial error <= 0.5 % of r)."""
    if isinstance(obs, Box):
        hx, hy, hz = (v / 2.0 for v in obs.size)
        ring = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        c, s = math.cos(obs.yaw), math.sin(obs.yaw)
        ring = ring @ np.array([[c, s], [-s, c]]) + np.asarray(obs.center[:2])
        z0, z1 = obs.center[2] - hz, obs.center[2] + hz
    elif isinstance(obs, Cylinder):
        a = np.arange(CYLINDER_SIDES) * (2.0 * math.pi / CYLINDER_SIDES)
        ring = np.column_stack([obs.radius * np.cos(a), obs.radius * np.sin(a)]) + np.asarray(obs.center)
        z0, z1 = obs.base, obs.base + obs.height
    else:  # pragma: no cover - the world loader only builds the two kinds
        raise TypeError(f"unknown obstacle {obs!r}")
    n = len(ring)                       # ring counter-clockwise seen from above
    verts = np.vstack([np.column_stack([ring, np.full(n, z0)]), np.column_stack([ring, np.full(n, z1)])])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.concatenate([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
    k = np.arange(1, n - 1)
    caps = np.concatenate([np.column_stack([np.zeros_like(k), k + 1, k]),          # bottom, facing down
                           np.column_stack([np.full_like(k, n), n + k, n + k + 1])])  # top, facing up
    return verts, np.concatenate([sides, caps]).astype(np.int64)


class MotorState(enum.Enum):
    """What the motors do: stopped (disarmed), idling on the ground, or under control."""

    OFF = "off"
    IDLE = "idle"
    ACTIVE = "active"


@dataclass(frozen=True)
class VehicleCommand:
    """What the autopilot asks of the airframe for the next steps."""

    motors: MotorState = MotorState.OFF
    setpoint: Setpoint = field(default_factory=Setpoint.hold)
    limits: ControlLimits | None = None  # speed/acceleration limits from the autopilot's parameters


@dataclass(frozen=True)
class VehicleConfig:
    """Airframe (Tarot S1000-like heavy octocopter) and physics settings."""

    mass: float = 8.0                 # kg
    radius: float = 0.55              # m, rotor-tip radius (collision cylinder)
    height: float = 0.35              # m, body + landing gear
    drag_linear: float = 0.15         # N per m/s
    drag_quadratic: float = 0.25      # N per (m/s)^2
    idle_thrust: float = 0.15         # fraction of the weight at idle
    physics_hz: float = 240.0
    limits: ControlLimits = field(default_factory=ControlLimits)
    gains: ControlGains = field(default_factory=ControlGains)
    #: principal moments of inertia (kg m^2, body axes); None: the collision cylinder's
    inertia: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("mass", "radius", "height", "physics_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"VehicleConfig.{name} must be finite and > 0, got {v}")
        for name in ("drag_linear", "drag_quadratic"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"VehicleConfig.{name} must be finite and >= 0")
        if not 0.0 <= self.idle_thrust < 1.0:
            raise ValueError(f"VehicleConfig.idle_thrust must be in [0, 1), got {self.idle_thrust}")
        if not 50.0 <= self.physics_hz <= 2000.0:
            raise ValueError(f"VehicleConfig.physics_hz must be in [50, 2000], got {self.physics_hz}")
        if self.inertia is not None and (len(self.inertia) != 3
                                         or not all(math.isfinite(v) and v > 0 for v in self.inertia)):
            raise ValueError(f"VehicleConfig.inertia must be 3 finite numbers > 0, got {self.inertia}")


@dataclass(frozen=True)
class Truth:
    """Ground truth of the vehicle at ``stamp`` (simulation seconds)."""

    stamp: float
    position: np.ndarray          # (3,) ENU, centre of mass [m]
    velocity: np.ndarray          # (3,) ENU [m/s]
    quaternion: np.ndarray        # (4,) x, y, z, w; body FLU -> ENU
    rpy: np.ndarray               # (3,) roll, pitch, yaw [rad] (yaw CCW from east)
    angular_velocity: np.ndarray  # (3,) body FLU [rad/s]
    on_ground: bool               # touching the ground plane
    in_collision: bool            # touching an obstacle
    wind: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) ENU air velocity [m/s]

    @property
    def yaw(self) -> float:
        return float(self.rpy[2])


@dataclass(frozen=True)
class SimEvent:
    """Something that happened in the world: ``kind`` is ``collision`` (contact with an
    obstacle began), ``collision_end``, ``popup`` (the pop-up obstacle appeared) or
    ``hard_landing`` (ground contact faster than 2 m/s)."""

    stamp: float
    kind: str
    obstacle: str
    position: tuple[float, float, float]
    speed: float
    yaw: float = 0.0          # ``popup``: the obstacle's heading as placed


class Simulator:
    """Physics world with one vehicle.  All public methods are thread-safe."""

    HARD_LANDING_SPEED = 2.0

    def __init__(self, world: World, seed: int = 0, vehicle: VehicleConfig | None = None,
                 lidar: LidarConfig | None = None) -> None:
        self.world = world
        self.vehicle = vehicle or VehicleConfig()
        self._lock = threading.RLock()
        self._cid = pb.connect(pb.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet could not create a DIRECT physics client")
        self._dt = 1.0 / self.vehicle.physics_hz
        self._time = 0.0
        self._remainder = 0.0
        self._events: list[SimEvent] = []
        self._bodies: dict[int, str] = {}
        self._contacts: set[str] = set()   # names of the obstacles touched
        self._ground_contact = False
        self._popup_body: int | None = None
        self._spawned: list[Obstacle] = []
        self._command = VehicleCommand()
        self._ctrl = PositionController(self.vehicle.limits, self.vehicle.gains)
        seeds = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(seeds[0])  # wind gusts
        self._gust = np.zeros(3)
        self._wind_mean = np.asarray(world.wind.mean, dtype=float)
        pb.setGravity(0.0, 0.0, -9.80665, physicsClientId=self._cid)
        pb.setTimeStep(self._dt, physicsClientId=self._cid)
        self._ground = self._create_ground()
        self._static = self._add_static(world.obstacles)
        self._vehicle_id = self._create_vehicle()
        self.rest_height = self.vehicle.height / 2.0
        self._inertia = np.array(pb.getDynamicsInfo(self._vehicle_id, -1, physicsClientId=self._cid)[2])
        self.lidar_config = lidar or LidarConfig()
        # poses of the last revolution (time, position, rotation) for the sweeping lidar
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque(
            maxlen=int(self.vehicle.physics_hz / self.lidar_config.rate_hz) + 4)
        self._lidar = Lidar(self._cid, self.lidar_config, np.random.default_rng(seeds[1]), GROUP_WORLD)
        self._state = self._read_state()

    # ------------------------------------------------------------------ scene building

    def _create_ground(self) -> int:
        shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=self._cid)
        body = pb.createMultiBody(0.0, shape, physicsClientId=self._cid)
        pb.setCollisionFilterGroupMask(body, -1, GROUP_WORLD, GROUP_WORLD | GROUP_VEHICLE, physicsClientId=self._cid)
        pb.changeDynamics(body, -1, lateralFriction=0.9, physicsClientId=self._cid)
        return body

    def _add_obstacle(self, obs: Obstacle) -> int:
        if isinstance(obs, Box):
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[s / 2.0 for s in obs.size],
                                            physicsClientId=self._cid)
            pos = list(obs.center)
            orn = pb.getQuaternionFromEuler([0.0, 0.0, obs.yaw])
        elif isinstance(obs, Cylinder):
            # A convex 32-sided prism rather than Bullet's implicit cylinder: rays against it
            # cost a third (GJK on the implicit shape is slow), radial error <= 0.5 % of r.
            a = np.arange(CYLINDER_SIDES) * (2.0 * math.pi / CYLINDER_SIDES)
            ring = np.column_stack([obs.radius * np.cos(a), obs.radius * np.sin(a)])
            h = obs.height / 2.0
            verts = [[x, y, z] for z in (-h, h) for x, y in ring]
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts, physicsClientId=self._cid)
            pos = [obs.center[0], obs.center[1], obs.base + obs.height / 2.0]
            orn = [0.0, 0.0, 0.0, 1.0]
        else:  # pragma: no cover - the world loader only builds the two kinds
            raise TypeError(f"unknown obstacle {obs!r}")
        body = pb.createMultiBody(0.0, shape, basePosition=pos, baseOrientation=orn, physicsClientId=self._cid)
        pb.setCollisionFilterGroupMask(body, -1, GROUP_WORLD, GROUP_WORLD | GROUP_VEHICLE, physicsClientId=self._cid)
        self._bodies[body] = obs.name
        return body

    def _add_static(self, obstacles: Sequence[Obstacle]) -> int | None:
        """All of the world's obstacles as one static triangle mesh (a BVH): a ray or contact
        test then costs about the same for 200 obstacles as for one, where separate bodies
        cost pybullet's batch ray test and the broadphase in proportion to their number.
        A contact with it is named after the obstacle nearest to the contact point."""
        verts: list[np.ndarray] = []
        tris: list[np.ndarray] = []
        base = 0
        for obs in obstacles:
            v, t = _obstacle_mesh(obs)
            verts.append(v)
            tris.append(t + base)
            base += len(v)
        if not verts:
            return None
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=np.vstack(verts).tolist(),
                                        indices=np.concatenate(tris).ravel().tolist(),
                                        flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=self._cid)
        body = pb.createMultiBody(0.0, shape, physicsClientId=self._cid)
        pb.setCollisionFilterGroupMask(body, -1, GROUP_WORLD, GROUP_WORLD | GROUP_VEHICLE, physicsClientId=self._cid)
        return body

    def _create_vehicle(self) -> int:
        v = self.vehicle
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=v.radius, height=v.height, physicsClientId=self._cid)
        start = self.world.start
        orn = pb.getQuaternionFromEuler([0.0, 0.0, self.world.start_yaw])
        body = pb.createMultiBody(v.mass, shape, basePosition=[start[0], start[1], v.height / 2.0],
                                  baseOrientation=orn, physicsClientId=self._cid)
        pb.setCollisionFilterGroupMask(body, -1, GROUP_VEHICLE, GROUP_WORLD, physicsClientId=self._cid)
        pb.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, lateralFriction=0.9,
                          physicsClientId=self._cid)
        if v.inertia is not None:
            pb.changeDynamics(body, -1, localInertiaDiagonal=list(v.inertia), physicsClientId=self._cid)
        return body

    # ------------------------------------------------------------------ public API

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return self._time

    def command(self, cmd: VehicleCommand) -> None:
        """Set what the airframe does from now on (motor state and guidance setpoint)."""
        with self._lock:
            if cmd.motors is MotorState.ACTIVE and self._command.motors is not MotorState.ACTIVE:
                s = self._state
                self._ctrl.reset(s.position, s.yaw)
            if cmd.limits is not None:
                self._ctrl.limits = cmd.limits
            self._command = cmd

    def step(self, dt: float) -> Truth:
        """Advance the simulation by ``dt`` seconds (whole physics steps; the fraction is
        carried to the next call) and return the truth afterwards."""
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt must be a finite number >= 0, got {dt!r}")
        with self._lock:
            self._remainder += dt
            n = int(self._remainder / self._dt + 1e-9)
            self._remainder -= n * self._dt
            for _ in range(n):
                self._physics_step()
            return self._state

    @property
    def dt(self) -> float:
        """One physics step [s] (``1 / physics_hz``)."""
        return self._dt

    def step_wrench(self, force_body: np.ndarray, torque_body: np.ndarray,
                    on_stepped: Callable[[float, tuple, tuple, tuple, tuple], None] | None = None) -> Truth:
        """One physics step of :attr:`dt` with the airframe's own force and torque (body FLU, at
        the centre of mass: what an external flight controller's motors produce,
        :mod:`zenav.sim.motors`) in place of the built-in controllers; drag, wind and contacts
        as in :meth:`step`.  Returns the truth afterwards.

        ``on_stepped(time, position, quaternion_xyzw, velocity, angular_velocity_enu)`` is called
        with pybullet's state right after the step, before the contacts, events and truth are
        worked out: a lockstep caller answers from it at once, and its peer computes meanwhile."""
        # runs once per SITL frame, thousands of times a second: checked on floats, not numpy
        if len(force_body) != 3 or len(torque_body) != 3 or not all(map(math.isfinite, (*force_body, *torque_body))):
            raise ValueError("force_body and torque_body must be finite 3-vectors")
        f, tq = np.asarray(force_body, dtype=float), np.asarray(torque_body, dtype=float)
        with self._lock:
            self._physics_step((f, tq), on_stepped)
            return self._state

    def truth(self) -> Truth:
        """The latest ground truth."""
        with self._lock:
            return self._state

    def drain_events(self) -> list[SimEvent]:
        """Events since the last call, oldest first."""
        with self._lock:
            out, self._events = self._events, []
            return out

    def lidar_scan(self) -> tuple[np.ndarray, np.ndarray]:
        """The revolution that ends now: (angles [rad, sensor frame, CCW from forward, in
        [0, 2 pi)], ranges [m, 0.0 = no return]).  With ``sweep_distortion`` each sample is
        cast from the pose at its own time in the last ``1 / rate_hz`` s; otherwise all from
        the current pose.  Safe to call from another thread."""
        with self._lock:
            hist = self._history
            if self.lidar_config.sweep_distortion and len(hist) > 1:
                times = np.fromiter((h[0] for h in hist), dtype=float, count=len(hist))
                return self._lidar.scan_sweep(times, np.array([h[1] for h in hist]),
                                              np.array([h[2] for h in hist]), self._time)
            s = self._state
            rot = np.array(pb.getMatrixFromQuaternion(s.quaternion.tolist())).reshape(3, 3)
            return self._lidar.scan(s.position, rot)

    def lidar_angles(self) -> np.ndarray:
        """Sample angles of the next revolution (sensor frame, CCW from forward, [0, 2 pi))."""
        with self._lock:
            return self._lidar.revolution_angles()

    def lidar_cast(self, angles: np.ndarray) -> np.ndarray:
        """Ranges (m, 0.0 = no return) of ``angles`` from the vehicle's pose *now*: the
        emulated RPLidar measures each batch of samples when it streams them, as a spinning
        sensor does, so a sample's host timestamp is its measurement time.  Safe to call
        from another thread."""
        with self._lock:
            s = self._state
            rot = np.array(pb.getMatrixFromQuaternion(s.quaternion.tolist())).reshape(3, 3)
            return self._lidar.cast(angles, s.position, rot)

    @property
    def spawned_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles added during the run (the pop-up), as placed."""
        with self._lock:
            return tuple(self._spawned)

    @property
    def popup_spawned(self) -> bool:
        return self._popup_body is not None

    def spawn_popup(self, path: np.ndarray | Sequence[Sequence[float]] | None = None) -> SimEvent:
        """Make the world's pop-up obstacle appear.

        With a ``path`` ((N, 2) or (N, 3) ENU way-points) it is placed on the path, ``ahead``
        metres along it from the point closest to the vehicle and turned across it; without
        one, at the position given in the world file.  Returns the ``popup`` event (also queued).
        Raises ``RuntimeError`` if the world has no pop-up or it already appeared.
        """
        with self._lock:
            if self.world.popup is None:
                raise RuntimeError(f"world {self.world.name!r} defines no popup obstacle")
            if self._popup_body is not None:
                raise RuntimeError("the popup obstacle has already appeared")
            obs = self.world.popup.obstacle
            if path is not None:
                xy, heading = self._point_along_path(np.asarray(path, dtype=float), self.world.popup.ahead)
                obs = moved_obstacle(obs, xy, yaw=heading)
            self._popup_body = self._add_obstacle(obs)
            self._spawned.append(obs)
            center = obs.center if isinstance(obs, Box) else (*obs.center, obs.height / 2.0)
            ev = SimEvent(self._time, "popup", obs.name, tuple(float(c) for c in center), 0.0,  # type: ignore[arg-type]
                          float(getattr(obs, "yaw", 0.0)))
            self._events.append(ev)
            return ev

    def close(self) -> None:
        """Disconnect from pybullet (idempotent)."""
        with self._lock:
            if self._cid >= 0:
                pb.disconnect(physicsClientId=self._cid)
                self._cid = -1

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _point_along_path(self, path: np.ndarray, ahead: float) -> tuple[np.ndarray, float]:
        if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] not in (2, 3) or not np.all(np.isfinite(path)):
            raise ValueError(f"path must be a finite (N>=2, 2|3) array, got shape {path.shape}")
        pts = path[:, :2]
        seg = np.diff(pts, axis=0)
        lens = np.linalg.norm(seg, axis=1)
        me = self._state.position[:2]
        # closest point on the polyline to the vehicle
        t = np.clip(np.einsum("ij,ij->i", me - pts[:-1], seg) / np.maximum(lens**2, 1e-12), 0.0, 1.0)
        foot = pts[:-1] + seg * t[:, None]
        k = int(np.argmin(np.linalg.norm(foot - me, axis=1)))
        remaining, i, frac = ahead, k, float(t[k])
        while i < len(seg):
            left = lens[i] * (1.0 - frac)
            if left >= remaining or i == len(seg) - 1:
                frac = min(1.0, frac + remaining / max(lens[i], 1e-12))
                break
            remaining -= left
            i, frac = i + 1, 0.0
        xy = pts[i] + seg[i] * frac
        heading = math.atan2(seg[i][1], seg[i][0])
        return xy, heading  # a box's local x along the path: the wide side (local y) blocks it

    def _read_state(self, raw: tuple[tuple, tuple, tuple, tuple] | None = None) -> Truth:
        cid, vid = self._cid, self._vehicle_id
        if raw is None:
            pos, orn = pb.getBasePositionAndOrientation(vid, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(vid, physicsClientId=cid)
        else:
            pos, orn, lin, ang = raw
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        position = np.array(pos)
        self._history.append((self._time, position.copy(), rot))
        return Truth(stamp=self._time, position=position, velocity=np.array(lin), quaternion=np.array(orn),
                     rpy=np.array(pb.getEulerFromQuaternion(orn)), angular_velocity=rot.T @ np.array(ang),
                     on_ground=self._ground_contact, in_collision=bool(self._contacts), wind=self._wind_now())

    def _wind_now(self) -> np.ndarray:
        return self._wind_mean + self._gust

    def _update_gust(self) -> None:
        """First-order Gauss-Markov gusts: stationary std ``gust_std``, correlation ``gust_tau``."""
        w = self.world.wind
        if w.gust_std <= 0.0:
            return
        a = math.exp(-self._dt / w.gust_tau)
        self._gust = a * self._gust + w.gust_std * math.sqrt(1.0 - a * a) * self._rng.standard_normal(3)

    def _physics_step(self, wrench: tuple[np.ndarray, np.ndarray] | None = None,
                      on_stepped: Callable[[float, tuple, tuple, tuple, tuple], None] | None = None) -> None:
        s = self._state
        rot = self._history[-1][2]          # the rotation of s, as _read_state computed it
        if wrench is None:
            force, torque_body = self._actuation(s, rot)
        else:
            force, torque_body = rot @ wrench[0], wrench[1]
        self._update_gust()
        air = s.velocity - self._wind_now()  # drag acts on the velocity relative to the air
        force = force - (self.vehicle.drag_linear + self.vehicle.drag_quadratic * math.hypot(*air.tolist())) * air
        v = s.velocity
        cid, vid = self._cid, self._vehicle_id
        pb.applyExternalForce(vid, -1, force.tolist(), s.position.tolist(), pb.WORLD_FRAME, physicsClientId=cid)
        pb.applyExternalTorque(vid, -1, (rot @ torque_body).tolist(), pb.WORLD_FRAME, physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)
        self._time += self._dt
        raw = None
        if on_stepped is not None:
            pos, orn = pb.getBasePositionAndOrientation(vid, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(vid, physicsClientId=cid)
            raw = (pos, orn, lin, ang)
            on_stepped(self._time, pos, orn, lin, ang)
        pre_speed = math.hypot(*v.tolist())
        self._update_contacts(pre_speed, s.velocity[2])
        self._state = self._read_state(raw)

    def _actuation(self, s: Truth, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Thrust force (ENU) and body torque for the current command."""
        v, cmd = self.vehicle, self._command
        weight = v.mass * 9.80665
        if cmd.motors is MotorState.OFF:
            return np.zeros(3), np.zeros(3)
        if cmd.motors is MotorState.IDLE:
            self._ctrl.reset(s.position, s.yaw)
            level = desired_rotation(np.array([0.0, 0.0, 1.0]), s.yaw)
            tq = attitude_torque(rot, level, s.angular_velocity, self._inertia, v.gains, v.limits.yaw_rate_max)
            return rot[:, 2] * (v.idle_thrust * weight), tq if not s.on_ground else np.zeros(3)
        accel = self._ctrl.update(cmd.setpoint, s.position, s.velocity, self._dt)
        limits = self._ctrl.limits
        f_des = thrust_vector(accel, v.mass, limits)
        r_des = desired_rotation(f_des, self._ctrl.yaw_target)
        thrust = max(0.0, float(f_des @ rot[:, 2]))
        tq = attitude_torque(rot, r_des, s.angular_velocity, self._inertia, v.gains, limits.yaw_rate_max)
        return rot[:, 2] * thrust, tq

    def _update_contacts(self, speed: float, vz: float) -> None:
        now: set[str] = set()
        ground = False
        for c in pb.getContactPoints(bodyA=self._vehicle_id, physicsClientId=self._cid):
            other = c[2]
            if other == self._ground:
                ground = True
            elif other == self._static:
                i = self.world.footprints.nearest(c[6])   # the contact point on the mesh
                now.add(self.world.obstacles[i].name)
            elif other in self._bodies:
                now.add(self._bodies[other])
        p = self._state.position
        pos = (float(p[0]), float(p[1]), float(p[2]))
        for name in sorted(now - self._contacts):
            self._events.append(SimEvent(self._time, "collision", name, pos, speed))
        for name in sorted(self._contacts - now):
            self._events.append(SimEvent(self._time, "collision_end", name, pos, speed))
        if ground and not self._ground_contact and -vz > self.HARD_LANDING_SPEED:
            self._events.append(SimEvent(self._time, "hard_landing", "ground", pos, speed))
        self._contacts, self._ground_contact = now, ground
