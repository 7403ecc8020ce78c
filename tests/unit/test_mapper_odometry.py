"""The mapper's odometry gate: which prior each scan gets, or why it waits."""

from __future__ import annotations

import pytest

from zenav.services.mapper.odometry import ODOM_MATCH_S, ODOM_STALE_S, OdometryGate


def _fed(use: bool = True) -> OdometryGate:
    g = OdometryGate(use)
    for i in range(11):                         # 1 m/s along x, 10 Hz, t = 100.0 .. 101.0
        g.state(100.0 + 0.1 * i, 0.1 * i, 0.0, 0.0)
    return g


def test_a_scan_takes_the_autopilots_pose_at_its_own_stamp():
    v = _fed().for_scan(100.45, map_begun=True)
    assert not v.skip and v.counter == "odometry_at_scan_stamp"
    assert v.pose == pytest.approx((0.45, 0.0, 0.0), abs=1e-6)


def test_scans_wait_before_the_first_state_and_a_replayed_log_takes_the_newest():
    g = OdometryGate(True)
    assert g.for_scan(5.0, map_begun=False).skip and g.for_scan(5.0, map_begun=False).counter == \
        "scans_waiting_for_odometry"
    g = _fed()
    v = g.for_scan(100.0 - ODOM_MATCH_S - 50.0, map_begun=True)      # a log's own clock
    assert not v.skip and v.pose == pytest.approx((1.0, 0.0, 0.0))
    # without odometry: no pose, nothing waits
    assert OdometryGate(False).for_scan(5.0, map_begun=False) == OdometryGate(False).for_scan(5.0, True)
    assert not OdometryGate(False).for_scan(5.0, map_begun=False).skip


def test_a_scan_newer_than_the_odometry_or_inside_its_gap_is_not_matched():
    g = _fed()
    v = g.for_scan(101.0 + ODOM_STALE_S + 0.2, map_begun=True)      # fc/state lags after an outage
    assert v.skip and v.counter == "scans_without_fresh_odometry"
    # the first scan of a new map is not refused for it: the map needs a frame
    assert not g.for_scan(101.0 + ODOM_STALE_S + 0.2, map_begun=False).skip
    for i in range(5):                                               # fc/state back after 3 s
        g.state(104.0 + 0.1 * i, 4.0 + 0.1 * i, 0.0, 0.0)
    v = g.for_scan(102.5, map_begun=True)                            # delivered late, from the gap
    assert v.skip and v.counter == "scans_in_odometry_gap"
