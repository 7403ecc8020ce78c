"""FcBridge (no Zenoh) against the sim's emulated autopilot over real UDP.

Each test binds its own UDP port; the emulator runs in this process in real time and is
closed in ``finally`` (context managers), as is the bridge.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from zenav.services.fc_bridge.bridge import BridgeConfig, FcBridge
from zenav.services.fc_bridge.simlink import emulated_autopilot
from zenav.services.fc_bridge.url import parse
from zenav.testing import free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]


@contextlib.contextmanager
def bridge(port: int, key: bytes | None = None, **kw: object) -> Iterator[FcBridge]:
    b = FcBridge(BridgeConfig(url=parse(f"udpin:127.0.0.1:{port}"), signing_key=key, **kw)).start()
    try:
        yield b
    finally:
        b.stop()


def udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


def link_up(b: FcBridge, timeout_s: float = 10.0) -> bool:
    return bool(wait_for(lambda: b.vehicle_state()["fc_link"] == "up", timeout_s))


def test_refusals_setpoint_following_and_ttl_brake_in_one_flight() -> None:
    port = udp_port()
    # EKF ready only at 5 s, so the first, short arm attempt (GUIDED first, which waits for a
    # 1 Hz heartbeat, then ARM) is surely refused, whatever the machine's load
    with emulated_autopilot(port, ekf_ready_s=5.0) as runner, bridge(port) as b:
        runner.autopilot.params["GUID_TIMEOUT"].value = 5.0   # so only the bridge can stop it early
        assert link_up(b)
        for action, kw in (("takeoff", {"altitude": 2.0}), ("land", {}), ("hold", {}), ("goto", {"target": (1, 1, 2)})):
            r = b.command(action, timeout_s=2.0, **kw)
            assert (r.success, r.reason) == (False, "not armed"), action
        assert b.command("disarm").reason == "already disarmed"
        r = b.command("arm", timeout_s=2.5)                          # the EKF is not ready yet
        assert not r.success and r.reason.startswith("not armable yet: ")     # PreArm or "need position estimate"
        r = b.command("arm", timeout_s=10.0)                         # retried with back-off until ready
        assert r.success, r.reason
        assert b.command("hold").reason.startswith("wrong state: on the ground")
        r = b.command("takeoff", altitude=2.0)
        assert r.success, r.reason
        assert runner.sim.truth().position[2] - runner.autopilot.home[2] > 1.8
        r = b.command("takeoff", altitude=3.0)
        assert not r.success and r.reason.startswith("wrong state: already airborne")
        r = b.command("disarm")
        assert not r.success and r.reason.startswith("wrong state: vehicle is flying")
        assert b.command("goto", target=(1.0, 0.0, 0.1)).reason.startswith("wrong request: target altitude")

        ttl = 0.3
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:                       # 10 Hz, 1 m/s east, 0.5 m/s north
            b.offer_setpoint((1.0, 0.5, 0.0), 0.0, ttl)
            time.sleep(0.1)
        last = time.monotonic()
        v = b.vehicle_state()["velocity"]
        assert v[0] == pytest.approx(1.0, abs=0.25) and v[1] == pytest.approx(0.5, abs=0.2)
        assert b.last_decision == "setpoint"
        braked = wait_for(lambda: b.last_decision == "brake", 2.0, period_s=0.005)
        t_brake = time.monotonic()
        assert braked and t_brake - (last + ttl) < 0.3          # zero velocity streamed within 0.3 s of expiry
        speed0 = float(np.linalg.norm(runner.sim.truth().velocity[:2]))
        assert wait_for(lambda: np.linalg.norm(runner.sim.truth().velocity[:2]) < 0.2, 3.0)
        assert time.monotonic() - t_brake < 3.0 and speed0 > 0.5
        assert b.health()["brake.setpoint_expired"] == 1
        # out-of-range and non-finite setpoints are refused and counted, never streamed
        for bad in ((30.0, 0.0, 0.0), (math.nan, 0.0, 0.0)):
            with pytest.raises(ValueError):
                b.offer_setpoint(bad, 0.0, 0.5)
        assert b.health()["setpoint.refused"] == 2 and b.last_decision == "brake"

        # with a local planner to fly it, a goto is its target, not a blind position target: the
        # bridge hands it over and streams the planner's setpoints (none here: it brakes), and the
        # timeout says what the planner did
        targets: list = []
        b.on_direct_target = lambda p: targets.append(None if p is None else tuple(p)) or True
        here = runner.sim.truth().position
        r = b.command("goto", target=(3.0, 0.0, 2.0), timeout_s=2.0)
        assert not r.success and r.reason.startswith("timeout:") and "local planner: no setpoint" in r.reason, r.reason
        assert targets == [(3.0, 0.0, 2.0)] and b.last_decision == "brake"
        assert np.linalg.norm(runner.sim.truth().position[:2] - here[:2]) < 0.3     # it did not fly there blind
        assert b.command("resume").success and targets[-1] is None                 # resume releases it
        b.on_direct_target = None

        assert b.command("land").success
        assert runner.autopilot.mode == "LAND"
        assert b.health()["cmd.takeoff.refused"] >= 2


def test_link_loss_detected_and_recovered_after_a_restart_and_garbage_is_counted() -> None:
    port = udp_port()
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with bridge(port) as b:
            with emulated_autopilot(port, ekf_ready_s=0.5, time_scale=2.0):
                assert link_up(b)
                for _ in range(50):                                  # garbage on the link
                    junk.sendto(os.urandom(200), ("127.0.0.1", port))
                junk.sendto(b"\xfd\x09" + os.urandom(40), ("127.0.0.1", port))   # a broken v2 header
                time.sleep(1.0)
                h = b.health()
                assert h.get("link.rx_bad", 0) > 0 and b.vehicle_state()["fc_link"] == "up"
            gone = time.monotonic()
            assert wait_for(lambda: b.vehicle_state()["fc_link"] == "lost", 3.0)
            assert 1.0 < time.monotonic() - gone < 2.2                   # 1.5 s without a heartbeat
            r = b.command("arm", timeout_s=1.0)
            assert not r.success and r.reason.startswith("fc link down: no autopilot heartbeat for")
            with emulated_autopilot(port, ekf_ready_s=0.5, time_scale=2.0):   # the sim restarts
                assert link_up(b)
                r = b.command("arm")
                assert r.success, r.reason
            assert b.health()["fc_link.lost"] >= 1 and b.health()["fc_link.up"] == 2
    finally:
        junk.close()


def test_signing_on_both_sides_works_and_an_unsigned_bridge_is_ignored() -> None:
    key, wrong = bytes(range(32)), bytes(32)
    port = udp_port()
    with emulated_autopilot(port, signing_key=key, ekf_ready_s=0.5, time_scale=2.0) as runner:
        with bridge(port, key=key) as b:
            assert link_up(b)
            r = b.command("arm")
            assert r.success, r.reason
            assert b.command("disarm").success
            assert b.health().get("link.rx_bad_signature", 0) == 0
        rejected = runner.autopilot.link.stats.rx_unsigned_rejected
        with bridge(port) as b:                                      # no key
            assert link_up(b)                                        # it hears the signed telemetry...
            r = b.command("arm", timeout_s=2.0)                      # ...but its commands are dropped
            assert not r.success and r.reason.startswith("timeout: no COMMAND_ACK for COMPONENT_ARM_DISARM")
            assert "no signing key" in r.reason
            assert not runner.autopilot.armed
        assert runner.autopilot.link.stats.rx_unsigned_rejected > rejected
        with bridge(port, key=wrong) as b:                           # the wrong key: nothing gets through
            time.sleep(1.5)
            assert b.vehicle_state()["fc_link"] == "unknown"
            assert b.health().get("link.rx_bad_signature", 0) > 0
            assert b.command("arm", timeout_s=1.0).reason.startswith("fc link down")


def test_px4_enters_offboard_only_after_the_setpoint_stream_is_up() -> None:
    port = udp_port()
    with emulated_autopilot(port, "px4", ekf_ready_s=0.5, time_scale=2.0) as runner, bridge(port) as b:
        assert link_up(b)
        assert b.vehicle_state()["autopilot"] == "px4"
        assert b.command("arm").success
        r = b.command("takeoff", altitude=2.0, timeout_s=15.0)     # AUTO.TAKEOFF, then OFFBOARD
        assert r.success, r.reason
        assert runner.autopilot.mode == "OFFBOARD" and b.vehicle_state()["mode"] == "OFFBOARD"
        texts = [t.text for t in b.telemetry.statustexts]
        assert not any("Offboard is currently not available" in t for t in texts), texts
        assert b.stream_age_s() > 1.0
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            b.offer_setpoint((0.0, 1.0, 0.0), 0.0, 0.3)
            time.sleep(0.1)
        assert b.vehicle_state()["velocity"][1] == pytest.approx(1.0, abs=0.3)
        assert b.command("land").success and runner.autopilot.mode == "AUTO.LAND"


def test_ardupilot_guided_is_reasserted_after_the_boot_fallback() -> None:
    port = udp_port()
    with emulated_autopilot(port, ekf_ready_s=0.6, rc_fallback_s=8.0, time_scale=2.0) as runner, bridge(port) as b:
        assert link_up(b)
        assert b.command("arm").success and b.command("disarm").success   # GUIDED is set before the RC comes up
        assert b.vehicle_state()["mode"] == "GUIDED" and runner.sim.time < 8.0
        assert wait_for(lambda: runner.sim.time > 8.1, 6.0)
        assert wait_for(lambda: b.health()["mode.reasserted"] >= 1, 3.0)   # fell back to STABILIZE
        assert wait_for(lambda: runner.autopilot.mode == "GUIDED", 3.0)
        assert b.command("arm").success


@pytest.mark.parametrize("personality,estimator", [("arducopter", "EKF_STATUS_REPORT"), ("px4", "ESTIMATOR_STATUS")])
def test_gps_and_ekf_readiness_come_from_the_autopilots_own_reports(personality: str, estimator: str) -> None:
    """The emulator streams GPS_RAW_INT and its personality's estimator report (as ArduPilot and
    PX4 do); the bridge's gps_ok / ekf_ok follow them: no absolute position until the EKF is
    ready, then a 3-D fix and every needed estimator bit.  ArduCopter has its GPS fix well before
    its EKF uses it (as 4.7 SITL: zenav.sim.conformance), PX4 not before its estimator is ready."""
    port = udp_port()
    with emulated_autopilot(port, personality, ekf_ready_s=2.0) as runner, bridge(port) as b:
        assert link_up(b)
        assert wait_for(lambda: b.telemetry.snapshot().estimator_flags is not None
                        and b.telemetry.snapshot().gps_fix is not None, 5.0)
        assert runner.sim.time < 2.0
        s = b.telemetry.snapshot()
        assert not b.vehicle_state()["ekf_ok"]
        if personality == "px4":
            assert s.gps_fix < 3 and not b.vehicle_state()["gps_ok"]
        assert wait_for(lambda: b.vehicle_state()["ekf_ok"] and b.vehicle_state()["gps_ok"], 6.0)
        s = b.telemetry.snapshot()
        assert s.gps_fix == 3 and s.estimator_flags & 16 and not s.estimator_flags & 128
        other = "ESTIMATOR_STATUS" if estimator == "EKF_STATUS_REPORT" else "EKF_STATUS_REPORT"
        assert b.telemetry.counters[f"msg.{estimator}"] > 0 and b.telemetry.counters[f"msg.{other}"] == 0
        assert b.telemetry.counters["msg.GPS_RAW_INT"] > 0
