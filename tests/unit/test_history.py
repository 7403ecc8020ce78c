"""StampedHistory: values read back at arbitrary times."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.history import StampedHistory


def test_interpolates_extrapolates_a_little_holds_and_refuses_junk():
    h = StampedHistory(3, seconds=1.0, max_extrapolation_s=0.05)
    with pytest.raises(LookupError):
        h.at([0.0])
    assert h.add(10.0, (0.0, 0.0, 1.0)) and h.add(10.1, (0.1, -0.2, 2.0))
    assert not h.add(10.05, (9.0, 9.0, 9.0))                  # not newer
    assert not h.add(10.2, (math.nan, 0.0, 1.0)) and not h.add(10.2, (1.0, 2.0))
    v = h.at([9.0, 10.05, 10.1, 10.13, 11.0])
    np.testing.assert_allclose(v[:, 0], [0.0, 0.05, 0.1, 0.13, 0.15])   # held, interp, <= 50 ms ahead
    np.testing.assert_allclose(v[:, 2], [1.0, 1.5, 2.0, 2.3, 2.5])
    np.testing.assert_allclose(h.at(10.05), [0.05, -0.1, 1.5])           # a scalar time
    h.add(12.0, (0.0, 0.0, 1.0))
    assert h.newest == 12.0 and len(h) == 1                              # older than 1 s: forgotten


def test_angles_interpolate_the_short_way_round():
    h = StampedHistory(1, angular=(0,))
    h.add(0.0, (math.pi - 0.1,))
    h.add(1.0, (-math.pi + 0.1,))
    assert h.at(0.5)[0] == pytest.approx(math.pi, abs=1e-9) or h.at(0.5)[0] == pytest.approx(-math.pi, abs=1e-9)
    assert abs(h.at(0.25)[0] - (math.pi - 0.05)) < 1e-9


def test_bad_construction():
    with pytest.raises(ValueError):
        StampedHistory(0)
    with pytest.raises(ValueError):
        StampedHistory(2, angular=(2,))
    with pytest.raises(ValueError):
        StampedHistory(2, seconds=0.0)


def test_gap_at_tells_how_far_apart_the_blended_samples_are():
    h = StampedHistory(1, seconds=10.0)
    assert h.gap_at(1.0) == math.inf
    for t in (0.0, 0.05, 0.1, 5.1, 5.15):
        h.add(t, (t,))
    assert h.gap_at(-1.0) == math.inf and h.gap_at(0.07) == pytest.approx(0.05)
    assert h.gap_at(2.5) == pytest.approx(5.0) and h.gap_at(5.15) == 0.0 and h.gap_at(9.0) == 0.0


def test_twin_samples_do_not_extrapolate_into_a_jump():
    """Seen at campus scale: fc/state twice, 0.5 us apart and a few mm different.  The rate over
    those two would be thousands of m/s; 0.1 s ahead, the mapper's odometry prior landed 225 m
    from the vehicle.  The rate comes from samples at least rate_baseline_s apart."""
    h = StampedHistory(2, seconds=5.0, max_extrapolation_s=0.1)
    for k in range(10):                                   # 1.5 m/s along x, at 20 Hz
        h.add(0.05 * k, (0.075 * k, 0.0))
    h.add(0.45 + 5e-7, (0.675 + 0.003, 0.0))             # the twin
    v = h.at(0.55)                                        # a scan 0.1 s later
    assert abs(v[0] - (0.678 + 0.15)) < 0.05              # 1.5 m/s ahead, not 600 m
    lone = StampedHistory(1, max_extrapolation_s=0.1)
    lone.add(1.0, (0.0,))
    lone.add(1.0 + 1e-6, (1.0,))                          # no sample rate_baseline_s older: hold
    assert lone.at(1.05)[0] == 1.0
    with pytest.raises(ValueError):
        StampedHistory(1, rate_baseline_s=0.0)
