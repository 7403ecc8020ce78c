"""Property tests of the VFH+ core and the planner on random scans (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from zenav.services.local_planner.planner import LocalPlanner, ScanData, VehicleState
from zenav.services.local_planner.policy import Mode
from zenav.services.local_planner.vfh import VectorFieldHistogram, VfhConfig, VfhStatus

CFG = VfhConfig()
N = 180
ANGLES = np.linspace(-math.pi, math.pi, N, endpoint=False)

ranges_st = arrays(
    np.float64, N,
    elements=st.one_of(
        st.floats(0.0, 30.0),
        st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0]),
    ),
)
angle_st = st.floats(-10.0, 10.0)
speed_st = st.floats(0.0, 3.0)


@settings(max_examples=150, deadline=None)
@given(ranges=ranges_st, yaw=angle_st, target=angle_st, speed=speed_st,
       vx=st.floats(-2, 2), vy=st.floats(-2, 2))
def test_decision_is_always_safe_and_finite(ranges, yaw, target, speed, vx, vy) -> None:
    d = VectorFieldHistogram(CFG).decide(ANGLES, ranges, (0.0, 0.0, yaw), (vx, vy), target, speed)
    assert np.all(np.isfinite(d.velocity)) and math.isfinite(d.yaw_rate)
    assert 0.0 <= d.speed <= min(speed, CFG.v_max) + 1e-9
    assert abs(d.yaw_rate) <= CFG.yaw_rate_max + 1e-12
    assert np.all((d.histogram >= 0.0) & (d.histogram <= CFG.a + 1e-12))
    assert d.n_points + d.n_invalid + d.n_no_return == N
    if d.speed > 0.0:
        k = int((d.direction % (2 * math.pi)) / CFG.alpha) % CFG.n_sectors
        assert not d.blocked[k], "never moves into a blocked sector"
        assert math.isclose(math.hypot(*d.velocity), d.speed, rel_tol=1e-9)
    if d.blocked.all():
        assert d.status is VfhStatus.BLOCKED and d.speed == 0.0


@settings(max_examples=60, deadline=None)
@given(scans=st.lists(ranges_st, min_size=2, max_size=6), target=angle_st)
def test_memory_never_breaks_safety_over_a_sequence(scans, target) -> None:
    vfh = VectorFieldHistogram(CFG)
    for ranges in scans:
        d = vfh.decide(ANGLES, ranges, (0.0, 0.0, 0.0), (1.0, 0.0), target, 1.5)
        if d.speed > 0.0:
            k = int((d.direction % (2 * math.pi)) / CFG.alpha) % CFG.n_sectors
            assert not d.blocked[k]


@settings(max_examples=60, deadline=None)
@given(ranges=ranges_st, x=st.floats(-50, 50), y=st.floats(-50, 50), z=st.floats(0, 10),
       yaw=angle_st)
def test_planner_step_output_is_finite(ranges, x, y, z, yaw) -> None:
    p = LocalPlanner()
    p.update_link(True, 0.0)
    p.set_path(np.array([[0.0, 0.0], [10.0, 5.0]]), seq=1, stamp=1.0, altitude=3.0)
    out = p.step(ScanData(ANGLES, ranges, 1.0), VehicleState(np.array([x, y, z]), np.zeros(3), yaw, 1.0), 1.0)
    assert all(math.isfinite(v) for v in (out.vx, out.vy, out.vz, out.yaw_rate))
    assert out.mode in (Mode.FOLLOW, Mode.HOLD, Mode.BRAKE)
