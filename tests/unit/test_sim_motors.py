"""The quad X motor model (zenav.sim.motors): ArduPilot's motor order and spin directions, its
thrust curve, the motor lag, and the wrench it puts on the simulator's body."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.sim.motors import GRAVITY, QUAD_X, QuadConfig, QuadMotors, command, pwm_for_thrust, thrust

CFG = QuadConfig()
FRD = np.diag([1.0, -1.0, -1.0])       # FLU -> FRD, for torques too (a proper rotation)


def settle(m: QuadMotors, pwm: list[float], seconds: float = 1.0, dt: float = 1 / 1200) -> tuple[np.ndarray, np.ndarray]:
    for _ in range(int(seconds / dt)):
        f, tq = m.step(pwm, dt)
    return f, tq


def test_thrust_curve_spans_spin_min_to_spin_max_and_hover_is_half_of_it() -> None:
    assert CFG.max_thrust * 4 == pytest.approx(2.0 * CFG.mass * GRAVITY)
    assert CFG.hover_throttle == pytest.approx(0.5)               # MOT_THST_HOVER of zenav-quad.parm
    assert command(np.array([1000.0, 1150.0, 1550.0, 1950.0, 2000.0]), CFG) == pytest.approx([0, 0, 0.5, 1, 1])
    assert thrust(np.array([0.0, 1.0]), CFG) == pytest.approx([0.0, CFG.max_thrust])
    c = np.linspace(0, 1, 11)
    assert np.all(np.diff(thrust(c, CFG)) > 0)                      # monotonic
    for t in (0.0, 1.0, CFG.max_thrust / 2, CFG.max_thrust):
        assert thrust(command(np.array([pwm_for_thrust(t, CFG)]), CFG), CFG)[0] == pytest.approx(t)


def test_hover_pwm_holds_the_weight_without_torque() -> None:
    m = QuadMotors()
    hover = pwm_for_thrust(CFG.mass * GRAVITY / 4, CFG)
    f, tq = settle(m, [hover] * 4 + [1000] * 12)
    assert f == pytest.approx([0.0, 0.0, CFG.mass * GRAVITY], rel=1e-6)
    assert tq == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_the_layout_is_arducopters_quad_x() -> None:
    pos = CFG.positions_flu()
    # motor 1 front right, 2 rear left, 3 front left, 4 rear right (FLU: +x forward, +y left)
    assert [(np.sign(p[0]), np.sign(p[1])) for p in pos] == [(1, -1), (-1, 1), (1, 1), (-1, -1)]
    assert np.allclose(np.linalg.norm(pos, axis=1), CFG.arm_length)
    assert list(CFG.spins()) == [1, 1, -1, -1]                      # CCW, CCW, CW, CW


def _frd_torque(pwm: list[float]) -> np.ndarray:
    _, tq = settle(QuadMotors(), pwm)
    return FRD @ tq


def test_arducopters_mixer_factors_give_the_torques_it_expects() -> None:
    """AP_MotorsMatrix for quad X: roll factor cos(angle + 90), pitch factor cos(angle), yaw
    factor +1 for CCW.  Adding a factor's pattern to hover must turn the body about that axis,
    positively in FRD (roll right, pitch up, yaw right), and about no other axis."""
    hover = pwm_for_thrust(CFG.mass * GRAVITY / 4, CFG)
    angles = np.radians([a for a, _ in QUAD_X])
    factors = {"roll": np.cos(angles + math.pi / 2), "pitch": np.cos(angles), "yaw": np.array([s for _, s in QUAD_X])}
    for axis, (name, fac) in enumerate(factors.items()):
        tq = _frd_torque(list(hover + 50.0 * fac))
        assert tq[axis] > 0.01, (name, tq)
        others = [tq[i] for i in range(3) if i != axis]
        assert np.allclose(others, 0.0, atol=1e-9), (name, tq)


def test_a_ccw_motor_yaws_the_frame_clockwise() -> None:
    tq = _frd_torque([1600, 1150, 1150, 1150])        # motor 1 (CCW) alone
    assert tq[2] == pytest.approx(CFG.yaw_coefficient * thrust(command(np.array([1600.0]), CFG), CFG)[0])


def test_the_motor_lag_is_first_order() -> None:
    m = QuadMotors()
    dt = 1 / 1200
    n = int(round(CFG.tau / dt))
    for _ in range(n):
        m.step([1950] * 4, dt)
    assert m.c[0] == pytest.approx(1 - math.exp(-n * dt / CFG.tau), rel=1e-9)   # 63 % after one tau
    m.reset()
    f, _ = m.step([1950] * 4, dt)
    assert f[2] < 0.1 * 4 * CFG.max_thrust                          # no thrust step


def test_bad_inputs_are_refused() -> None:
    m = QuadMotors()
    with pytest.raises(ValueError):
        m.step([1500, 1500, 1500], 0.001)
    with pytest.raises(ValueError):
        m.step([1500, 1500, math.nan, 1500], 0.001)
    with pytest.raises(ValueError):
        m.step([1500] * 4, -1.0)
    with pytest.raises(ValueError):
        QuadConfig(spin_min=0.9, spin_max=0.5)
    with pytest.raises(ValueError):
        QuadConfig(mass=0.0)
