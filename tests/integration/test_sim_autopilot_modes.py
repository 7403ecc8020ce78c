"""Emulated autopilot behaviour, flight mode by flight mode, over real UDP with pymavlink.

A synchronous harness: the test sends with pymavlink, then steps the runner itself
(unpaced, in the test thread), then reads what came back, so every test is deterministic
and much faster than real time.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from zenav.services.fc_bridge.signing import load_key
from zenav.sim.autopilot import AutopilotConfig, Personality, px4_custom_mode
from zenav.sim.runner import RunnerConfig, make_runner

mavlink = mavutil.mavlink
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
pytestmark = pytest.mark.timeout(60)


class Harness:
    def __init__(self, scenario: str = "paper-truck", **cfg: Any) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
        cfg.setdefault("ekf_ready_s", 0.0)
        cfg.setdefault("position_ready_s", 0.0)
        cfg.setdefault("rc_fallback_s", None)
        port = self.conn.port.getsockname()[1]
        self.runner = make_runner(scenario, 0, autopilot=AutopilotConfig(target=("127.0.0.1", port), **cfg),
                                  runner=RunnerConfig(time_scale=math.inf, log_every_s=1e9))
        self.ap = self.runner.autopilot
        self.sim = self.runner.sim
        self.inbox: list[Any] = []
        self.step(0.1)
        assert self.received("HEARTBEAT")
        self.conn.target_system, self.conn.target_component = 1, 1

    def close(self) -> None:
        self.runner.close()
        self.conn.close()

    def step(self, seconds: float) -> None:
        self.runner.run(duration=seconds)
        while (m := self.conn.recv_match(blocking=False)) is not None:
            self.inbox.append(m)

    def received(self, kind: str) -> list[Any]:
        out = [m for m in self.inbox if m.get_type() == kind]
        self.inbox = [m for m in self.inbox if m.get_type() != kind]
        return out

    def command(self, cmd: int, *params: float) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        self.step(0.05)
        acks = [a for a in self.received("COMMAND_ACK") if a.command == cmd]
        return acks[-1].result if acks else None

    def mode(self, number: int) -> int | None:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, number)

    def target(self, mask: int, frame: int = mavlink.MAV_FRAME_LOCAL_NED, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
               yaw: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, yaw_rate)

    def fly(self, alt: float = 2.0) -> None:
        assert self.mode(4) == ACCEPTED
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
        self.step(5.0)

    @property
    def height(self) -> float:
        return float(self.sim.truth().position[2] - self.ap.home[2])


@pytest.fixture
def h():
    harness = Harness()
    try:
        yield harness
    finally:
        harness.close()


@pytest.fixture
def px4():
    harness = Harness(personality=Personality.PX4)
    try:
        yield harness
    finally:
        harness.close()


def test_modes_that_cannot_arm_or_need_a_mission_are_refused(h: Harness) -> None:
    assert h.mode(3) == FAILED                       # AUTO without a mission
    assert h.mode(9) == ACCEPTED                     # LAND
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == FAILED
    assert any("not armable" in t.text for t in h.received("STATUSTEXT"))
    assert h.mode(99) == FAILED                      # no such mode: FAILED, as ArduCopter 4.7 SITL answers
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == ACCEPTED  # forced


def test_takeoff_needs_guided_and_armed(h: Harness) -> None:
    assert h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == FAILED
    assert h.mode(4) == ACCEPTED
    assert h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == FAILED
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED
    h.step(1.0)
    ext = h.received("EXTENDED_SYS_STATE")[-1]
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    h.step(4.0)
    assert h.height == pytest.approx(2.0, abs=0.1)
    assert h.received("EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR


def test_disarm_in_flight_is_refused_unless_forced(h: Harness) -> None:
    h.fly()
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == FAILED and h.ap.armed
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACCEPTED and not h.ap.armed
    h.step(3.0)
    assert h.sim.truth().on_ground  # motors stopped: it fell


def test_yaw_target_is_in_ned_and_attitude_reports_ned(h: Harness) -> None:
    h.fly()
    h.target(0b100111111000, pos=(0.0, 0.0, -2.0), yaw=math.pi / 2)  # position + yaw: face east
    h.step(4.0)
    assert h.sim.truth().yaw == pytest.approx(0.0, abs=0.05)        # ENU yaw 0 = east
    att = h.received("ATTITUDE")[-1]
    assert att.yaw == pytest.approx(math.pi / 2, abs=0.05)
    gpi = h.received("GLOBAL_POSITION_INT")[-1]
    assert gpi.hdg == pytest.approx(9000, abs=300)
    h.target(1479, vel=(0.0, 0.0, 0.0), yaw_rate=0.5)                # velocity + yaw rate: clockwise
    h.step(1.0)
    assert h.sim.truth().yaw < -0.3


def test_body_frame_velocity_follows_the_heading(h: Harness) -> None:
    h.fly()
    h.target(0b100111111000, pos=(0.0, 0.0, -2.0), yaw=0.0)         # face north
    h.step(4.0)
    start = h.sim.truth().position.copy()
    for _ in range(20):
        h.target(3527, frame=mavlink.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0))
        h.step(0.1)
    moved = h.sim.truth().position - start
    assert moved[1] > 1.2 and abs(moved[0]) < 0.2                    # forward = north


def test_loiter_and_brake_hold_position(h: Harness) -> None:
    h.fly()
    for _ in range(20):
        h.target(3527, vel=(2.0, 0.0, 0.0))
        h.step(0.1)
    assert h.mode(17) == ACCEPTED                                    # BRAKE
    h.step(3.0)
    here = h.sim.truth().position.copy()
    assert h.mode(5) == ACCEPTED                                     # LOITER
    h.step(5.0)
    assert np.linalg.norm(h.sim.truth().position - here) < 0.2
    assert np.linalg.norm(h.sim.truth().velocity) < 0.1


def test_rtl_climbs_returns_home_lands_and_disarms(h: Harness) -> None:
    h.conn.mav.param_set_send(1, 1, b"RTL_ALT", 400.0, mavlink.MAV_PARAM_TYPE_INT32)
    h.fly()
    h.target(3576, pos=(3.0, -4.0, -2.0))
    h.step(8.0)
    assert h.mode(6) == ACCEPTED
    peak = 0.0
    for _ in range(40):
        h.step(1.0)
        peak = max(peak, h.height)
        if not h.ap.armed:
            break
    assert not h.ap.armed and peak == pytest.approx(4.0, abs=0.3)
    assert np.linalg.norm(h.sim.truth().position[:2] - h.ap.home[:2]) < 0.3


def test_disarm_delay_disarms_an_idle_vehicle_on_the_ground(h: Harness) -> None:
    h.conn.mav.param_set_send(1, 1, b"DISARM_DELAY", 2.0, mavlink.MAV_PARAM_TYPE_INT8)
    assert h.mode(4) == ACCEPTED
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    h.step(1.0)
    assert h.ap.armed
    h.step(1.5)
    assert not h.ap.armed


def test_set_mode_message_and_streams_control(h: Harness) -> None:
    h.received("COMMAND_ACK")
    h.conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)
    h.step(0.05)
    # ArduCopter 4.7 changes the mode without a COMMAND_ACK (zenav.sim.conformance): the heartbeat says
    assert h.ap.mode == "LOITER" and not h.received("COMMAND_ACK")
    h.received("LOCAL_POSITION_NED")
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20_000) == ACCEPTED  # 50 Hz
    h.step(2.0)
    assert 90 <= len(h.received("LOCAL_POSITION_NED")) <= 110
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, -1) == ACCEPTED     # off
    h.step(1.0)
    assert len(h.received("LOCAL_POSITION_NED")) <= 1
    assert h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
    h.step(0.05)
    assert h.received("AUTOPILOT_VERSION")[-1].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    h.conn.mav.timesync_send(0, 123456)
    h.step(0.05)
    assert h.received("TIMESYNC")[-1].ts1 == 123456


def test_unsupported_frames_and_partial_masks_are_ignored(h: Harness) -> None:
    h.fly()
    before = h.ap.link.stats.ignored
    h.target(3527, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, vel=(3.0, 0.0, 0.0))
    h.target(0b110111111110, vel=(3.0, 0.0, 0.0), pos=(5.0, 0.0, 0.0))  # x only: partial
    h.step(2.0)
    assert h.ap.link.stats.ignored >= before + 2
    assert np.linalg.norm(h.sim.truth().velocity) < 0.1


def test_px4_takeoff_climbs_to_mis_takeoff_alt_then_loiters(px4: Harness) -> None:
    hb = px4.received("HEARTBEAT")
    assert not hb or hb[-1].autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert px4.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert px4.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")) == ACCEPTED
    px4.step(1.0)
    assert px4.sim.truth().velocity[2] == pytest.approx(1.5, abs=0.2)  # MPC_TKO_SPEED
    px4.step(4.0)
    assert px4.height == pytest.approx(2.5, abs=0.15)
    assert px4.received("HEARTBEAT")[-1].custom_mode == px4_custom_mode(4, 3)  # AUTO.LOITER


def test_px4_rejects_local_offset_frames_and_disarms_on_loss_when_told(px4: Harness) -> None:
    seven = struct.unpack("<f", struct.pack("<i", 7))[0]
    px4.conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", seven, mavlink.MAV_PARAM_TYPE_INT32)
    for _ in range(15):
        px4.target(3576, pos=(0.0, 0.0, -3.0))
        px4.step(0.1)
    assert px4.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == ACCEPTED
    assert px4.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    for _ in range(50):
        px4.target(3576, pos=(0.0, 0.0, -3.0))
        px4.step(0.1)
    assert px4.height == pytest.approx(3.0, abs=0.2)
    before = px4.ap.link.stats.ignored
    for _ in range(5):
        px4.target(3576, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED, pos=(5.0, 0.0, 0.0))
        px4.step(0.1)
    assert px4.ap.link.stats.ignored >= before + 5   # not accepted, and not a stream either
    px4.step(1.5)
    assert not px4.ap.armed                          # COM_OBL_RC_ACT 7: disarm


def test_signing_key_file_formats(tmp_path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "pass").write_text("secret phrase\n")
    (tmp_path / "empty").write_text("\n")
    import hashlib
    assert load_key(tmp_path / "raw") == raw
    assert load_key(tmp_path / "hex") == raw
    assert load_key(tmp_path / "pass") == hashlib.sha256(b"secret phrase").digest()
    with pytest.raises(ValueError, match="empty"):
        load_key(tmp_path / "empty")
    with pytest.raises(ValueError, match="32 bytes"):
        AutopilotConfig(signing_key=b"short")
