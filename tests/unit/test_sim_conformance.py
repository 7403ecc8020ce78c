"""The conformance report (zenav.sim.conformance) and the emulator's fixes it led to, without SITL:
how checks judge two probes, and the emulated ArduCopter's pre-arm bit, sensor bits and
heartbeat state as ArduCopter 4.7 SITL reports them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from zenav.sim import conformance as cf
from zenav.sim.autopilot import AutopilotConfig, EmulatedAutopilot, Personality

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def test_checks_judge_differences_only_where_they_matter() -> None:
    checks = (cf.Check("a", True, "same", same=True), cf.Check("b", False, "report"),
              cf.Check("c", True, "tolerance", tolerance=0.5), cf.Check("d", True, "expect", expect=lambda v: v > 0),
              cf.Check("e", True, "same", same=True))
    rows = {r.key: r for r in cf.compare({"a": 1, "b": 1, "c": 1.0, "d": 1, "e": 2},
                                         {"a": 1, "b": 2, "c": 1.4, "d": -1, "e": 3}, checks)}
    assert rows["a"].ok and not rows["a"].differs
    assert rows["b"].ok and rows["b"].differs                   # reported, not failing
    assert rows["c"].ok and not rows["c"].differs               # within tolerance
    assert not rows["d"].ok                                     # SITL's value fails the expectation
    assert not rows["e"].ok and rows["e"].differs
    text = cf.table(list(rows.values()))
    assert text.splitlines()[0].startswith("| check | emulator | ArduCopter SITL |")
    assert text.count("FAIL") == 2


def test_checks_are_unique_and_bits_have_names() -> None:
    keys = [c.key for c in cf.CHECKS]
    assert len(keys) == len(set(keys))
    assert {"prearm_bit.set_when_armed", "guid_timeout.brake_after_s", "guided_fallback.at_s"} <= set(keys)
    assert cf.sensor_names(PREARM | mavlink.MAV_SYS_STATUS_SENSOR_GPS) == ["GPS", "PREARM_CHECK"]
    assert cf.ekf_names(mavlink.EKF_ATTITUDE | mavlink.EKF_CONST_POS_MODE) == ["ATTITUDE", "CONST_POS_MODE"]
    assert cf.result_name(4) == "FAILED" and cf.state_name(3) == "STANDBY"


@pytest.fixture(params=["arducopter", "px4"])
def ap(request: pytest.FixtureRequest) -> Iterator[EmulatedAutopilot]:
    a = EmulatedAutopilot(np.array([0.0, 0.0, 0.175]), (47.0, 8.0, 400.0),
                          AutopilotConfig(personality=Personality(request.param), target=("127.0.0.1", 9),
                                          ekf_ready_s=8.0))
    try:
        yield a
    finally:
        a.close()


def test_the_prearm_bit_is_set_once_arming_would_be_accepted(ap: EmulatedAutopilot) -> None:
    """What MAVSDK's health.is_armable reads: present and enabled always, healthy when armable."""
    for now, armable in ((0.5, False), (7.9, False), (8.1, True)):
        ap._now = now
        present, enabled, health = ap._sensor_bits()
        assert present & PREARM and enabled & PREARM
        assert bool(health & PREARM) == armable == ap.ekf_ready


def test_arducopters_sensor_bits_follow_the_mode_and_the_estimator() -> None:
    a = EmulatedAutopilot(np.zeros(3), (47.0, 8.0, 400.0), AutopilotConfig(target=("127.0.0.1", 9), ekf_ready_s=8.0))
    try:
        control = mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
        a._now = 3.0
        present, enabled, health = a._sensor_bits()
        assert present & control == control and present & gps
        assert not enabled & control and not enabled & gps and not health & gps     # STABILIZE, no EKF yet
        assert not present & mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY and health & mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
        assert not enabled & mavlink.MAV_SYS_STATUS_GEOFENCE
        a.mode = "GUIDED"
        a._now = 9.0
        _, enabled, health = a._sensor_bits()
        assert enabled & control == control and enabled & gps and health & gps and health & PREARM
    finally:
        a.close()


def test_arducopters_heartbeat_state_is_boot_then_standby_on_the_ground_then_active_in_the_air() -> None:
    a = EmulatedAutopilot(np.zeros(3), (47.0, 8.0, 400.0), AutopilotConfig(target=("127.0.0.1", 9)))
    try:
        a._now = 0.5
        assert a._heartbeat().system_status == mavlink.MAV_STATE_BOOT
        a._now = 3.0
        assert a._heartbeat().system_status == mavlink.MAV_STATE_STANDBY
        a.armed = True
        assert a._heartbeat().system_status == mavlink.MAV_STATE_STANDBY          # armed, on the ground
        a.landed = False
        assert a._heartbeat().system_status == mavlink.MAV_STATE_ACTIVE
    finally:
        a.close()


def test_arducopter_refuses_to_arm_as_its_firmware_says_it() -> None:
    a = EmulatedAutopilot(np.zeros(3), (47.0, 8.0, 400.0), AutopilotConfig(target=("127.0.0.1", 9), ekf_ready_s=8.0))
    try:
        assert a.set_mode("GUIDED") == cf.ACCEPTED           # any mode while disarmed, before a position
        a._now = 1.0
        assert a._arm_refusal() == "AHRS: waiting for home"  # no GPS fix yet
        a._now = 3.0
        assert a._arm_refusal() == "Need Position Estimate"  # a fix, no EKF position
        assert a.arm() == cf.FAILED and not a.armed
        a._now = 8.0
        assert a.arm() == cf.ACCEPTED
    finally:
        a.close()
