"""ArduCopter-like cascaded flight controllers for the simulated multirotor (pure numpy).

Cascade, as in ArduCopter's AC_PosControl / AC_AttitudeControl:

    position --sqrt controller--> velocity target --accel-limited shaping--> velocity
    PI --> acceleration (limited) --> thrust vector (tilt- and thrust-limited)
    --> attitude (geometric SO(3) P on angle) --> body rates (P) --> torques

Everything is in the ENU world frame (x east, y north, z up), body frame FLU (x forward,
y left, z up), yaw counter-clockwise from east.  Setpoints are per axis group: the
horizontal pair (x, y) and the vertical axis each follow a position target if one is given,
else a velocity target, else they hold the position they had when the target went away.
NaN marks "not given".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.80665
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class Setpoint:
    """Guidance target in ENU.  NaN components mean "not given" (per axis group)."""

    position: tuple[float, float, float] = _NAN3
    velocity: tuple[float, float, float] = _NAN3
    yaw: float = math.nan        # rad, CCW from east; NaN: keep / integrate yaw_rate
    yaw_rate: float = math.nan   # rad/s CCW; NaN: none

    @staticmethod
    def hold() -> Setpoint:
        """Hold the current position and yaw."""
        return Setpoint()


@dataclass(frozen=True)
class ControlLimits:
    """Speed, acceleration and attitude limits (ArduCopter parameter equivalents)."""

    speed_xy: float = 5.0           # WPNAV_SPEED   [m/s]
    speed_up: float = 2.5           # WPNAV_SPEED_UP
    speed_down: float = 1.5         # WPNAV_SPEED_DN
    accel_xy: float = 2.5           # WPNAV_ACCEL   [m/s^2]
    accel_z: float = 2.5            # WPNAV_ACCEL_Z
    max_tilt: float = math.radians(30.0)   # ANGLE_MAX
    yaw_rate_max: float = math.radians(90.0)
    thrust_to_weight: float = 2.0


@dataclass(frozen=True)
class ControlGains:
    """Loop gains (ArduCopter PSC_* / ATC_* defaults, adapted to the heavy airframe)."""

    pos_xy: float = 1.0     # PSC_POSXY_P
    vel_xy_p: float = 2.0   # PSC_VELXY_P
    vel_xy_i: float = 1.0   # PSC_VELXY_I
    pos_z: float = 1.0      # PSC_POSZ_P
    vel_z_p: float = 5.0    # PSC_VELZ_P
    vel_z_i: float = 2.0
    angle: float = 6.0      # ATC_ANG_*_P   [1/s]
    rate: float = 25.0      # rate loop P   [1/s]
    i_limit: float = 2.0    # integrator limit [m/s^2]


def sqrt_controller(error: float, p: float, accel_max: float, dt: float) -> float:
    """ArduPilot's sqrt controller: proportional near the target, constant-deceleration
    (``accel_max``) far from it, never overshooting within one ``dt``."""
    if accel_max <= 0.0 or p <= 0.0:
        out = error * p
    else:
        linear = accel_max / (p * p)
        if abs(error) > linear:
            out = math.copysign(math.sqrt(2.0 * accel_max * (abs(error) - linear / 2.0)), error)
        else:
            out = error * p
    if dt > 0.0 and abs(out) > abs(error) / dt:
        out = error / dt
    return out


def _limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = math.hypot(*v.tolist())
    return v * (limit / n) if n > limit > 0.0 else v


def _clip(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip`` without its dispatch overhead (this runs at the physics rate)."""
    return np.minimum(np.maximum(v, lo), hi)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (``np.cross`` costs ~30 us per call on small arrays)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _AxisState:
    pos_target: np.ndarray          # position being tracked (held or integrated)
    vel_target: np.ndarray          # shaped velocity target
    integ: np.ndarray               # velocity-loop integrator (acceleration units)


@dataclass
class PositionController:
    """Position/velocity cascade producing an acceleration demand and a yaw target.

    Call :meth:`reset` when the vehicle is not flying (on the ground, disarmed) so the
    targets start from the current state when control resumes.
    """

    limits: ControlLimits = field(default_factory=ControlLimits)
    gains: ControlGains = field(default_factory=ControlGains)

    def __post_init__(self) -> None:
        self._xy = _AxisState(np.zeros(2), np.zeros(2), np.zeros(2))
        self._z = _AxisState(np.zeros(1), np.zeros(1), np.zeros(1))
        self._yaw = 0.0
        self._xy_mode = "hold"
        self._z_mode = "hold"

    @property
    def yaw_target(self) -> float:
        return self._yaw

    def reset(self, position: np.ndarray, yaw: float) -> None:
        """Re-initialise every target to the current state (zero velocity, no integral)."""
        self._xy = _AxisState(np.array(position[:2], float), np.zeros(2), np.zeros(2))
        self._z = _AxisState(np.array(position[2:3], float), np.zeros(1), np.zeros(1))
        self._yaw = float(yaw)
        self._xy_mode = self._z_mode = "hold"

    def update(self, sp: Setpoint, position: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
        """One control step: returns the demanded acceleration (3,) in ENU, gravity excluded."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        lim, g = self.limits, self.gains
        sp_pos, sp_vel = np.asarray(sp.position, float), np.asarray(sp.velocity, float)
        a_xy = self._axis(self._xy, "_xy_mode", sp_pos[:2], sp_vel[:2], position[:2], velocity[:2], dt,
                          g.pos_xy, g.vel_xy_p, g.vel_xy_i, lim.accel_xy, (lim.speed_xy, lim.speed_xy))
        a_z = self._axis(self._z, "_z_mode", sp_pos[2:3], sp_vel[2:3], position[2:3], velocity[2:3], dt,
                         g.pos_z, g.vel_z_p, g.vel_z_i, lim.accel_z, (lim.speed_up, lim.speed_down))
        self._update_yaw(sp, dt)
        return np.concatenate([a_xy, a_z])

    def _axis(self, st: _AxisState, mode_attr: str, sp_pos: np.ndarray, sp_vel: np.ndarray, pos: np.ndarray,
              vel: np.ndarray, dt: float, kp: float, kv: float, ki: float, accel: float,
              speed: tuple[float, float]) -> np.ndarray:
        has_pos = all(math.isfinite(x) for x in sp_pos.tolist())
        has_vel = all(math.isfinite(x) for x in sp_vel.tolist())
        mode = "pos" if has_pos else ("vel" if has_vel else "hold")
        if mode != getattr(self, mode_attr):
            if mode != "pos":  # integrate the target from where the vehicle is
                st.pos_target = pos.copy()
            setattr(self, mode_attr, mode)
        if mode == "pos":
            st.pos_target = sp_pos.copy()
        # velocity demand: sqrt controller on the position error plus feed-forward
        err = st.pos_target - pos
        if err.size == 2:
            n = math.hypot(float(err[0]), float(err[1]))
            v_corr = err * (sqrt_controller(n, kp, accel, dt) / n) if n > 1e-9 else np.zeros(2)
        else:
            v_corr = np.array([sqrt_controller(float(err[0]), kp, accel, dt)])
        v_ff = sp_vel if (has_vel and mode != "hold") else np.zeros(pos.size)
        if mode != "pos":  # velocity, or hold = velocity 0 reached with the same shaping
            v_ff = self._limit_speed(v_ff, speed)
            # shape the commanded velocity with the acceleration limit, integrate the target
            dv = _limit_norm(v_ff - st.vel_target, accel * dt)
            st.vel_target = st.vel_target + dv
            a_ff = dv / dt
            st.pos_target = st.pos_target + st.vel_target * dt
            leash = 2.0  # metres the integrated target may run ahead of the vehicle
            off = st.pos_target - pos
            st.pos_target = pos + _limit_norm(off, leash) if off.size == 2 else pos + _clip(off, -leash, leash)
            v_dem = st.vel_target + v_corr
        else:
            st.vel_target = self._limit_speed(v_ff + v_corr, speed)
            v_dem = st.vel_target
            a_ff = np.zeros(pos.size)
        v_dem = self._limit_speed(v_dem, speed)
        v_err = v_dem - vel
        st.integ = _clip(st.integ + ki * v_err * dt, -self.gains.i_limit, self.gains.i_limit)
        a = a_ff + kv * v_err + st.integ
        return _limit_norm(a, 1.5 * accel) if a.size == 2 else _clip(a, -1.5 * accel, 1.5 * accel)

    @staticmethod
    def _limit_speed(v: np.ndarray, speed: tuple[float, float]) -> np.ndarray:
        if v.size == 2:
            return _limit_norm(v, speed[0])
        return _clip(v, -speed[1], speed[0])

    def _update_yaw(self, sp: Setpoint, dt: float) -> None:
        max_step = self.limits.yaw_rate_max * dt
        if math.isfinite(sp.yaw):
            self._yaw = wrap_pi(self._yaw + max(-max_step, min(max_step, wrap_pi(sp.yaw - self._yaw))))
        elif math.isfinite(sp.yaw_rate):
            rate = max(-self.limits.yaw_rate_max, min(self.limits.yaw_rate_max, sp.yaw_rate))
            self._yaw = wrap_pi(self._yaw + rate * dt)


def thrust_vector(accel: np.ndarray, mass: float, limits: ControlLimits) -> np.ndarray:
    """Force (N, ENU) the rotors must produce for ``accel`` (gravity added), with the
    vertical component kept positive, the tilt limited to ``max_tilt`` and the magnitude to
    ``thrust_to_weight`` times the weight."""
    f = mass * np.array([accel[0], accel[1], accel[2] + GRAVITY])
    f[2] = max(f[2], 0.1 * mass * GRAVITY)
    max_xy = f[2] * math.tan(limits.max_tilt)
    f[:2] = _limit_norm(f[:2], max_xy)
    return _limit_norm(f, limits.thrust_to_weight * mass * GRAVITY)


def desired_rotation(thrust: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation matrix (body FLU -> ENU) whose z axis is along ``thrust`` with heading ``yaw``."""
    zb = thrust / np.linalg.norm(thrust)
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    yb = cross3(zb, xc)
    yb /= np.linalg.norm(yb)
    xb = cross3(yb, zb)
    return np.column_stack([xb, yb, zb])


def attitude_torque(r: np.ndarray, r_des: np.ndarray, omega_body: np.ndarray, inertia: np.ndarray,
                    gains: ControlGains, yaw_rate_max: float) -> np.ndarray:
    """Geometric attitude controller: body torque (N m, FLU) driving ``r`` to ``r_des``.

    Angle error ``e_R = vee(R_d^T R - R^T R_d) / 2`` -> rate demand ``-k_angle e_R`` (yaw rate
    limited) -> torque ``I k_rate (w_d - w) + w x I w``.
    """
    m = r_des.T @ r - r.T @ r_des
    e_r = 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])
    w_des = -gains.angle * e_r
    w_des[2] = max(-yaw_rate_max, min(yaw_rate_max, w_des[2]))
    iw = inertia * omega_body
    return inertia * (gains.rate * (w_des - omega_body)) + cross3(omega_body, iw)
