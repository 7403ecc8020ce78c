"""Kinematic closed-loop harness for the local planner: pure numpy, no physics engine.

A point vehicle with acceleration and yaw-rate limits flies in a 2-D world of circles and
axis-aligned boxes, seen by a ray-cast 360 degree lidar.  Tests and the benchmark use it to
close the loop around :class:`zenav.services.local_planner.planner.LocalPlanner` quickly and
deterministically; the pybullet simulator (``sim/``) is the full-fidelity counterpart.

Clearance convention used everywhere here: *surface clearance* = distance from the vehicle
centre to the nearest obstacle surface minus the vehicle radius, i.e. the gap between the
vehicle's circumscribed circle (props included) and the obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from .planner import LocalPlanner

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Circle:
    """A vertical cylinder (pole, tree trunk) of centre ``(cx, cy)`` and radius ``radius`` (m)."""

    cx: float
    cy: float
    radius: float

    def raycast(self, ox: float, oy: float, dx: FloatArray, dy: FloatArray) -> FloatArray:
        """Distance along unit rays ``(dx, dy)`` from ``(ox, oy)`` to the surface (inf: miss)."""
        fx, fy = self.cx - ox, self.cy - oy
        b = dx * fx + dy * fy
        c = fx * fx + fy * fy - self.radius**2
        disc = b * b - c
        root = np.sqrt(np.maximum(disc, 0.0))
        near, far = b - root, b + root
        t = np.where(near > 0.0, near, far)  # from inside: the exit point
        return np.where((disc >= 0.0) & (t > 0.0), t, np.inf)

    def distance(self, x: float, y: float) -> float:
        """Signed distance from a point to the surface (negative inside)."""
        return math.hypot(x - self.cx, y - self.cy) - self.radius


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (wall, building) ``[xmin, xmax] x [ymin, ymax]`` (m)."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def __post_init__(self) -> None:
        if not (self.xmin < self.xmax and self.ymin < self.ymax):
            raise ValueError(f"empty box {self}")

    def raycast(self, ox: float, oy: float, dx: FloatArray, dy: FloatArray) -> FloatArray:
        """Slab method: distance along unit rays to the box boundary (inf: miss)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_x, inv_y = 1.0 / dx, 1.0 / dy
            tx1, tx2 = (self.xmin - ox) * inv_x, (self.xmax - ox) * inv_x
            ty1, ty2 = (self.ymin - oy) * inv_y, (self.ymax - oy) * inv_y
        # A ray parallel to a slab: inside it (any t) or outside it (never).
        in_x = (self.xmin <= ox) & (ox <= self.xmax)
        in_y = (self.ymin <= oy) & (oy <= self.ymax)
        lo_x = np.where(dx == 0.0, -np.inf if in_x else np.inf, np.minimum(tx1, tx2))
        hi_x = np.where(dx == 0.0, np.inf if in_x else -np.inf, np.maximum(tx1, tx2))
        lo_y = np.where(dy == 0.0, -np.inf if in_y else np.inf, np.minimum(ty1, ty2))
        hi_y = np.where(dy == 0.0, np.inf if in_y else -np.inf, np.maximum(ty1, ty2))
        t_in, t_out = np.maximum(lo_x, lo_y), np.minimum(hi_x, hi_y)
        t = np.where(t_in > 0.0, t_in, t_out)
        return np.where((t_in <= t_out) & (t > 0.0), t, np.inf)

    def distance(self, x: float, y: float) -> float:
        """Signed distance from a point to the boundary (negative inside)."""
        qx = max(self.xmin - x, 0.0, x - self.xmax)
        qy = max(self.ymin - y, 0.0, y - self.ymax)
        outside = math.hypot(qx, qy)
        if outside > 0.0:
            return outside
        return -min(x - self.xmin, self.xmax - x, y - self.ymin, self.ymax - y)


Obstacle = Circle | Box


@dataclass(frozen=True)
class World2D:
    """A set of obstacles."""

    obstacles: tuple[Obstacle, ...] = ()

    def raycast(self, ox: float, oy: float, bearings: FloatArray) -> FloatArray:
        """Distance to the first obstacle along each ENU bearing (inf: nothing)."""
        dx, dy = np.cos(bearings), np.sin(bearings)
        out = np.full(bearings.shape, np.inf)
        for obstacle in self.obstacles:
            np.minimum(out, obstacle.raycast(ox, oy, dx, dy), out=out)
        return out

    def surface_distance(self, x: float, y: float) -> float:
        """Distance from a point to the nearest obstacle surface (inf with no obstacle)."""
        return min((o.distance(x, y) for o in self.obstacles), default=math.inf)


@dataclass
class Lidar2D:
    """A 360 degree scanning lidar: ``n_beams`` beams, CCW from the vehicle's forward axis."""

    n_beams: int = 720
    range_min: float = 0.2
    range_max: float = 25.0
    noise_std: float = 0.0
    """Gaussian range noise (m)."""
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.n_beams < 3:
            raise ValueError("n_beams must be >= 3")
        self._rng = np.random.default_rng(self.seed)

    @property
    def angles(self) -> FloatArray:
        """Beam angles in the vehicle frame, ``[-pi, pi)``."""
        return np.linspace(-math.pi, math.pi, self.n_beams, endpoint=False)

    def scan(self, world: World2D, x: float, y: float, yaw: float) -> tuple[FloatArray, FloatArray]:
        """``(angles, ranges)``; beams without a return within ``range_max`` read +inf, as
        ``lidar/scan`` carries them (the lidar service's filter turns the RPLidar's 0 into it)."""
        angles = self.angles
        ranges = world.raycast(x, y, angles + yaw)
        if self.noise_std > 0.0:
            ranges = ranges + self._rng.normal(0.0, self.noise_std, ranges.shape)
        ranges = np.where(ranges <= self.range_max, ranges, np.inf)
        return angles, ranges


@dataclass
class PointVehicle:
    """Kinematic multirotor: the velocity tracks the commanded velocity with bounded
    acceleration (a first-order autopilot), the yaw tracks the commanded yaw rate."""

    position: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    accel_max: float = 2.0
    """Horizontal acceleration limit (m/s^2)."""
    accel_z_max: float = 1.0
    """Vertical acceleration limit (m/s^2)."""
    yaw_rate_max: float = 1.5
    """Yaw rate limit (rad/s)."""

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).copy()
        self.velocity = np.asarray(self.velocity, dtype=np.float64).copy()

    def step(self, command: Sequence[float], yaw_rate: float, dt: float) -> None:
        """Advance ``dt`` seconds under the ENU velocity ``command = (vx, vy, vz)``."""
        cmd = np.asarray(command, dtype=np.float64)
        dv = cmd - self.velocity
        dv_h = dv[:2]
        limit = self.accel_max * dt
        norm = float(np.hypot(dv_h[0], dv_h[1]))
        if norm > limit:
            dv_h = dv_h * (limit / norm)
        dv_z = float(np.clip(dv[2], -self.accel_z_max * dt, self.accel_z_max * dt))
        new_velocity = self.velocity + np.array([dv_h[0], dv_h[1], dv_z])
        self.position = self.position + 0.5 * (self.velocity + new_velocity) * dt
        self.velocity = new_velocity
        rate = float(np.clip(yaw_rate, -self.yaw_rate_max, self.yaw_rate_max))
        self.yaw = math.remainder(self.yaw + rate * dt, 2.0 * math.pi)


@dataclass
class ClosedLoopResult:
    """Trace of a closed-loop run, one row per control step."""

    times: FloatArray
    positions: FloatArray
    """``(T, 3)`` vehicle positions (m)."""
    speeds: FloatArray
    """Horizontal speed (m/s)."""
    clearances: FloatArray
    """Surface clearance (m): centre-to-surface distance minus the vehicle radius."""
    modes: list[str]
    goal_reached: bool
    goal_time: float = math.nan
    """When the goal was first reached (s), NaN if never."""

    @property
    def min_clearance(self) -> float:
        return float(self.clearances.min()) if self.clearances.size else math.inf


def run_closed_loop(
    planner: LocalPlanner,
    world: World2D | Callable[[float, FloatArray], World2D],
    vehicle: PointVehicle,
    *,
    lidar: Lidar2D | None = None,
    duration_s: float = 60.0,
    dt: float = 0.1,
    link_up: Callable[[float], bool] | None = None,
    stop_on_goal: bool = True,
) -> ClosedLoopResult:
    """Fly ``vehicle`` under ``planner`` in ``world``: one scan, state and step every ``dt``
    (a 10 Hz lidar by default).  ``world`` may be a function ``(t, position) -> World2D`` for
    obstacles that appear or move.  ``link_up(t)`` drives the link state (always up if None).
    The planner's path must already be set.  Stops at ``duration_s`` or when the goal is held."""
    from .planner import ScanData, VehicleState  # local: the harness is optional for the core

    lidar = lidar or Lidar2D()
    radius = planner.config.vfh.vehicle_radius
    times, positions, speeds, clearances, modes = [], [], [], [], []
    goal, goal_time = False, math.nan
    for i in range(int(round(duration_s / dt)) + 1):
        t = i * dt
        planner.update_link(True if link_up is None else link_up(t), t)
        x, y = float(vehicle.position[0]), float(vehicle.position[1])
        now_world = world(t, vehicle.position.copy()) if callable(world) else world
        angles, ranges = lidar.scan(now_world, x, y, vehicle.yaw)
        state = VehicleState(vehicle.position.copy(), vehicle.velocity.copy(), vehicle.yaw, t)
        out = planner.step(ScanData(angles, ranges, t), state, t)
        times.append(t)
        positions.append(vehicle.position.copy())
        speeds.append(float(np.hypot(vehicle.velocity[0], vehicle.velocity[1])))
        clearances.append(now_world.surface_distance(x, y) - radius)
        modes.append(out.mode.value)
        goal = out.goal_reached
        if goal and math.isnan(goal_time):
            goal_time = t
        if stop_on_goal and goal and speeds[-1] < 0.05:
            break
        vehicle.step((out.vx, out.vy, out.vz), out.yaw_rate, dt)
    return ClosedLoopResult(np.array(times), np.array(positions), np.array(speeds),
                            np.array(clearances), modes, goal, goal_time)
