"""Revolution assembly (pure): cutting, stamps, angle conventions, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.lidar.driver import RevolutionAssembler, RPLidarConfig
from zenav.services.lidar.rplidar_protocol import NodeBatch


def batch(angles_cw: list[float], starts: list[int] | None = None, dist: float = 1000.0) -> NodeBatch:
    n = len(angles_cw)
    s = np.zeros(n, bool)
    for i in starts or []:
        s[i] = True
    return NodeBatch(np.asarray(angles_cw, np.float32), np.full(n, dist, np.float32),
                     np.full(n, 10, np.uint8), s)


def turn(n: int) -> list[float]:
    return list(np.arange(n) * (360.0 / n))


def test_cuts_on_start_flags_and_drops_the_leading_partial_turn() -> None:
    asm = RevolutionAssembler(min_beams=4)
    dt = 0.001
    lead = batch([300.0, 330.0])                        # before the first start flag
    assert asm.push(lead, 1.0, dt) == []
    a = turn(20)
    b1 = batch(a[:12], starts=[0])
    assert asm.push(b1, 2.0, dt) == []
    out = asm.push(batch(a[12:] + a[:5], starts=[8]), 3.0, dt)
    assert len(out) == 1
    scan = out[0]
    assert len(scan) == 20 and scan.seq == 0
    # first sample of b1 was measured 11 samples before the read returned at t=2.0
    assert scan.stamp == pytest.approx(2.0 - 11 * dt)
    # last sample of the turn is index 7 of the 13-sample batch returned at t=3.0
    assert scan.stamp + scan.duration == pytest.approx(3.0 - 5 * dt)
    assert np.allclose(scan.ranges, 1.0) and np.allclose(scan.intensities, 10.0)


def test_clockwise_device_angles_become_counter_clockwise() -> None:
    asm = RevolutionAssembler(min_beams=1)
    asm.push(batch([0.0, 90.0, 180.0, 270.0], starts=[0]), 1.0, 0.01)
    scan = asm.push(batch([0.0], starts=[0]), 1.1, 0.01)[0]
    assert np.allclose(scan.angles, [0, 1.5 * math.pi, math.pi, 0.5 * math.pi], atol=1e-6)
    asm = RevolutionAssembler(min_beams=1, inverted=True, angle_offset=math.pi / 2)
    asm.push(batch([0.0, 90.0], starts=[0]), 1.0, 0.01)
    scan = asm.push(batch([0.0], starts=[0]), 1.1, 0.01)[0]
    assert np.allclose(scan.angles, [0.5 * math.pi, math.pi], atol=1e-6)
    assert ((scan.angles >= 0) & (scan.angles < 2 * math.pi)).all()


def test_short_and_endless_turns_are_counted_not_published() -> None:
    asm = RevolutionAssembler(min_beams=10, max_beams=50)
    asm.push(batch(turn(5), starts=[0]), 1.0, 0.001)
    assert asm.push(batch(turn(5), starts=[0]), 1.1, 0.001) == []
    assert asm.stats.partial_revolutions == 1
    for k in range(20):                                 # no start flag for 100 samples
        asm.push(batch(turn(5)), 1.2 + k * 0.01, 0.001)
    assert asm.stats.overlong_revolutions == 1
    assert asm.push(batch(turn(20), starts=[0]), 2.0, 0.001) == []   # restarted cleanly
    assert len(asm.push(batch([0.0], starts=[0]), 2.1, 0.001)) == 1


def test_empty_batches_are_harmless() -> None:
    asm = RevolutionAssembler()
    assert asm.push(NodeBatch.empty(), 1.0, 0.001) == []


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        RPLidarConfig(port="/dev/null", scan_mode="turbo")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        RPLidarConfig(port="/dev/null", motor_pwm=5000)
    with pytest.raises(ValueError):
        RPLidarConfig(port="/dev/null", angle_offset=math.nan)
    with pytest.raises(ValueError):
        RPLidarConfig(port="/dev/null", stall_timeout=0)
