"""The motors of a quad X, as ArduCopter drives them: servo PWM -> thrust and yaw torque per
motor, with a first-order motor lag, summed into one force and torque on the body (pure numpy).

ArduPilot's layout for ``FRAME_CLASS = 1`` (quad), ``FRAME_TYPE = 1`` (X), in its motor order
(AP_MotorsMatrix): angle clockwise from the nose, spin seen from above.

    ===== =========== ======= ===== =====================
    motor position    angle   spin  servo output (SITL)
    ===== =========== ======= ===== =====================
    1     front right  +45 deg CCW   pwm[0]
    2     rear left   -135 deg CCW   pwm[1]
    3     front left   -45 deg CW    pwm[2]
    4     rear right  +135 deg CW    pwm[3]
    ===== =========== ======= ===== =====================

A propeller spinning counter-clockwise turns the frame clockwise (nose right, positive yaw in
ArduPilot's body FRD frame), which is why ArduCopter speeds up its CCW motors to yaw right.

The thrust curve is the one ArduCopter linearises (its ``MOT_THST_EXPO``, ``MOT_SPIN_MIN``,
``MOT_SPIN_MAX``): the command ``c = (pwm - pwm_spin_min) / (pwm_spin_max - pwm_spin_min)``
clipped to [0, 1], where ``pwm_spin_x = MOT_PWM_MIN + MOT_SPIN_X * (MOT_PWM_MAX - MOT_PWM_MIN)``,
and the thrust ``T = T_max ((1 - expo) c + expo c^2)``, as ArduPilot's own SITL motor
(libraries/SITL/SIM_Motor.cpp) models it.  So with matching parameters ArduCopter's hover
throttle (``MOT_THST_HOVER``, the linearised thrust at hover) is ``1 / thrust_to_weight``.
Each motor's command follows the PWM with the time constant ``tau`` (the ESC and the rotor's
inertia); the yaw reaction torque is ``yaw_coefficient * T``.

Frames: the force and torque returned are in the body's FLU frame (x forward, y left, z up),
the simulator's (:mod:`zenav.sim.simulator`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

GRAVITY = 9.80665

#: ArduPilot's quad X: (angle clockwise from the nose [deg], yaw factor: +1 CCW, -1 CW), motor 1..4
QUAD_X: tuple[tuple[float, int], ...] = ((45.0, 1), (-135.0, 1), (-45.0, -1), (135.0, -1))


@dataclass(frozen=True)
class QuadConfig:
    """A ~1.5 kg quad X of the 450 mm class, and ArduCopter's output range for it.  The
    ``MOT_*`` values must match the parameter file the autopilot boots with
    (sim/ardupilot/zenav-quad.parm)."""

    mass: float = 1.5                    # kg
    thrust_to_weight: float = 2.0        # all four motors at full command over the weight
    arm_length: float = 0.225            # m, centre to motor axis (450 mm motor to motor)
    yaw_coefficient: float = 0.016       # m: rotor drag torque per newton of thrust
    tau: float = 0.04                    # s, first-order motor lag
    inertia: tuple[float, float, float] = (0.018, 0.018, 0.032)  # kg m^2, body axes
    pwm_min: float = 1000.0              # MOT_PWM_MIN
    pwm_max: float = 2000.0              # MOT_PWM_MAX
    spin_min: float = 0.15               # MOT_SPIN_MIN
    spin_max: float = 0.95               # MOT_SPIN_MAX
    expo: float = 0.65                   # MOT_THST_EXPO

    def __post_init__(self) -> None:
        for name in ("mass", "thrust_to_weight", "arm_length", "pwm_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"QuadConfig.{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.tau) and self.tau >= 0):
            raise ValueError(f"QuadConfig.tau must be finite and >= 0, got {self.tau}")
        if not 0.0 <= self.spin_min < self.spin_max <= 1.0:
            raise ValueError("QuadConfig needs 0 <= spin_min < spin_max <= 1")
        if not self.pwm_min < self.pwm_max:
            raise ValueError("QuadConfig needs pwm_min < pwm_max")
        if not 0.0 <= self.expo <= 1.0:
            raise ValueError(f"QuadConfig.expo must be in [0, 1], got {self.expo}")
        if len(self.inertia) != 3 or not all(math.isfinite(v) and v > 0 for v in self.inertia):
            raise ValueError("QuadConfig.inertia must be 3 finite numbers > 0")

    @property
    def max_thrust(self) -> float:
        """One motor's thrust at full command [N]."""
        return self.thrust_to_weight * self.mass * GRAVITY / len(QUAD_X)

    @property
    def hover_throttle(self) -> float:
        """ArduCopter's linearised throttle at hover (its ``MOT_THST_HOVER``)."""
        return 1.0 / self.thrust_to_weight

    def positions_flu(self) -> np.ndarray:
        """Motor positions (4, 3) in the body FLU frame [m], ArduPilot's motor order."""
        a = np.radians([angle for angle, _ in QUAD_X])
        # ArduPilot's angle is clockwise from the nose: right (FRD +y) is FLU -y
        return np.column_stack([self.arm_length * np.cos(a), -self.arm_length * np.sin(a), np.zeros(len(a))])

    def spins(self) -> np.ndarray:
        """Yaw factors (4,): +1 for a CCW motor, -1 for a CW one."""
        return np.array([float(s) for _, s in QUAD_X])


def command(pwm: np.ndarray, cfg: QuadConfig) -> np.ndarray:
    """Normalised motor commands in [0, 1] for PWM values [us] (see the module docstring)."""
    span = cfg.pwm_max - cfg.pwm_min
    lo, hi = cfg.pwm_min + cfg.spin_min * span, cfg.pwm_min + cfg.spin_max * span
    return np.clip((np.asarray(pwm, dtype=float) - lo) / (hi - lo), 0.0, 1.0)


def thrust(c: np.ndarray, cfg: QuadConfig) -> np.ndarray:
    """Thrust per motor [N] for the (lagged) commands ``c``."""
    c = np.asarray(c, dtype=float)
    return cfg.max_thrust * ((1.0 - cfg.expo) * c + cfg.expo * c * c)


def pwm_for_thrust(t: float, cfg: QuadConfig) -> float:
    """The PWM [us] at which one motor gives thrust ``t`` [N] in the steady state (inverse of
    :func:`command` and :func:`thrust`)."""
    f = min(max(t / cfg.max_thrust, 0.0), 1.0)
    e = cfg.expo
    c = f if e == 0.0 else (-(1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * f)) / (2.0 * e)
    span = cfg.pwm_max - cfg.pwm_min
    return cfg.pwm_min + (cfg.spin_min + (cfg.spin_max - cfg.spin_min) * c) * span


class QuadMotors:
    """The four motors' state (their lagged commands) and the wrench they put on the body.
    :meth:`step` runs once per physics frame (1200 Hz, several times real time), so it works
    on plain floats: numpy's call overhead on 4-vectors cost ten times the arithmetic."""

    def __init__(self, cfg: QuadConfig | None = None) -> None:
        self.cfg = cfg or QuadConfig()
        pos = self.cfg.positions_flu()
        self._xy = [(float(p[0]), float(p[1])) for p in pos]
        self._yaw = [-float(s) * self.cfg.yaw_coefficient for s in self.cfg.spins()]   # FLU z per newton
        span = self.cfg.pwm_max - self.cfg.pwm_min
        self._lo = self.cfg.pwm_min + self.cfg.spin_min * span
        self._range = (self.cfg.spin_max - self.cfg.spin_min) * span
        self._dt = -1.0
        self._a = 1.0
        self.c = [0.0] * len(QUAD_X)          # lagged commands, motors stopped

    def reset(self) -> None:
        self.c = [0.0] * len(QUAD_X)

    def step(self, pwm: Sequence[float] | np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the motors by ``dt`` towards the commands of ``pwm`` (the first four servo
        outputs; more are ignored) and return (force, torque) on the body, FLU, at the centre
        of mass [N, N m]."""
        if dt != self._dt:
            if not (math.isfinite(dt) and dt >= 0):
                raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
            tau = self.cfg.tau
            self._a = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)   # exact first-order step
            self._dt = dt
        if len(pwm) < len(QUAD_X):
            raise ValueError(f"need {len(QUAD_X)} PWM values, got {len(pwm)}")
        cfg, a, c = self.cfg, self._a, self.c
        e, tmax = cfg.expo, cfg.max_thrust
        fz = tx = ty = tz = 0.0
        for i in range(len(QUAD_X)):
            p = float(pwm[i])
            if not math.isfinite(p):
                raise ValueError(f"non-finite PWM {p!r} on motor {i + 1}")
            target = min(max((p - self._lo) / self._range, 0.0), 1.0)
            ci = c[i] + a * (target - c[i])
            c[i] = ci
            t = tmax * ((1.0 - e) * ci + e * ci * ci)
            x, y = self._xy[i]
            fz += t
            tx += y * t           # r x (0, 0, t)
            ty -= x * t
            tz += self._yaw[i] * t   # a CCW rotor yaws the frame clockwise: +z FRD, -z FLU
        return np.array([0.0, 0.0, fz]), np.array([tx, ty, tz])
