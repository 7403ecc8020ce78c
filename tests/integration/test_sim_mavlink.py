"""The emulated autopilot over real UDP, driven by plain pymavlink like ArduCopter SITL.

Each test gets its own UDP port (the client binds port 0 and the emulator is told where to
send, as SITL's ``--serial0 udpclient:...``), runs the simulator faster than real time
(except the one real-time test) and tears everything down in ``finally``.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from zenav.services.fc_bridge.signing import load_key
from zenav.sim.autopilot import AutopilotConfig, Personality
from zenav.sim.runner import RunnerConfig, SimRunner, make_runner
from zenav.sim.simulator import SimEvent

mavlink = mavutil.mavlink
VELOCITY_ONLY, POSITION_ONLY = 3527, 3576
ACCEPTED, TEMPORARILY_REJECTED, FAILED = 0, 1, 4


@contextlib.contextmanager
def flying_sim(scenario: str = "paper-truck", time_scale: float = 4.0, signing_key: bytes | None = None,
               client_key: bytes | None = None, **ap: Any) -> Iterator[tuple[Any, SimRunner, list[SimEvent]]]:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    runner = None
    try:
        port = conn.port.getsockname()[1]
        ap.setdefault("ekf_ready_s", 0.5)
        ap.setdefault("position_ready_s", 0.1)
        ap.setdefault("rc_fallback_s", None)
        cfg = AutopilotConfig(target=("127.0.0.1", port), signing_key=signing_key, **ap)
        runner = make_runner(scenario, 0, autopilot=cfg, runner=RunnerConfig(time_scale=time_scale))
        events: list[SimEvent] = []
        runner.add_event_hook(events.append)
        runner.start()
        assert conn.wait_heartbeat(timeout=10) is not None
        if client_key is not None:
            # after the first heartbeat: pymavlink replaces its MAVLink 1 parser by a MAVLink 2
            # one on the first v2 frame, and that forgets any signing set up before
            conn.setup_signing(client_key, sign_outgoing=True)
            assert conn.wait_heartbeat(timeout=10).get_signed()
        conn.target_component = 1
        yield conn, runner, events
    finally:
        if runner is not None:
            runner.close()
        conn.close()


def wait_for(conn: Any, kind: str | list[str], timeout: float = 5.0, cond: Any = None) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    return None


def command(conn: Any, cmd: int, *params: float, timeout: float = 5.0) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, 0, *p)
    ack = wait_for(conn, "COMMAND_ACK", timeout, lambda m: m.command == cmd)
    return None if ack is None else ack.result


def set_mode(conn: Any, name: str) -> int | None:
    conn.set_mode(name)
    ack = wait_for(conn, "COMMAND_ACK", 5.0, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    return None if ack is None else ack.result


def sim_sleep(runner: SimRunner, seconds: float, step: float = 0.02) -> None:
    """Wait until ``seconds`` of simulation time have passed."""
    end = runner.sim.time + seconds
    deadline = time.monotonic() + 10 * seconds + 10
    while runner.sim.time < end:
        assert time.monotonic() < deadline, "simulation stalled"
        time.sleep(step)


def altitude(conn: Any) -> float:
    return -wait_for(conn, "LOCAL_POSITION_NED").z


def takeoff(conn: Any, runner: SimRunner, alt: float = 2.0) -> None:
    sim_sleep(runner, max(0.0, runner.autopilot.config.ekf_ready_s + 0.05 - runner.sim.time))
    assert set_mode(conn, "GUIDED") == ACCEPTED
    assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
    deadline = time.monotonic() + 20
    while abs(altitude(conn) - alt) > 0.1:
        assert time.monotonic() < deadline, "takeoff did not complete"
    sim_sleep(runner, 1.0)


def stream_velocity(conn: Any, runner: SimRunner, v_ned: tuple[float, float, float], seconds: float) -> None:
    """Velocity setpoints at 10 Hz of simulation time, as a real script does at 10 Hz."""
    end = runner.sim.time + seconds
    while runner.sim.time < end:
        conn.mav.set_position_target_local_ned_send(0, conn.target_system, conn.target_component,
                                                    mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0,
                                                    *v_ned, 0, 0, 0, 0, 0)
        sim_sleep(runner, 0.1, step=0.005)


@pytest.mark.timeout(90)
def test_plain_pymavlink_script_arms_takes_off_flies_velocity_and_lands() -> None:
    with flying_sim(ekf_ready_s=3.0, position_ready_s=0.3, rc_fallback_s=1.5) as (conn, runner, _events):
        hb = wait_for(conn, "HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.get_srcComponent() == 1
        assert hb.type in (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_OCTOROTOR)
        # right after boot (as ArduCopter SITL): GUIDED is accepted, arming is refused with a reason
        sim_sleep(runner, max(0.0, 0.35 - runner.sim.time))
        if runner.sim.time < 1.2:
            assert set_mode(conn, "GUIDED") == ACCEPTED
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        text = wait_for(conn, "STATUSTEXT")
        assert text is not None and text.text.startswith(("PreArm", "Arm:"))
        assert wait_for(conn, "COMMAND_ACK").result == FAILED
        # when RC comes up, the mode switch (STABILIZE) replaces GUIDED: a script must re-assert it
        sim_sleep(runner, max(0.0, 1.6 - runner.sim.time))
        assert wait_for(conn, "HEARTBEAT").custom_mode == 0
        sim_sleep(runner, max(0.0, 3.1 - runner.sim.time))
        takeoff(conn, runner, 2.0)
        pos = wait_for(conn, "LOCAL_POSITION_NED")
        assert abs(-pos.z - 2.0) < 0.2
        hb = wait_for(conn, "HEARTBEAT")
        assert hb.custom_mode == 4 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        start = runner.sim.truth().position.copy()
        stream_velocity(conn, runner, (1.0, 0.5, 0.0), 5.0)
        moved = runner.sim.truth().position - start
        assert 3.5 < moved[1] < 5.5 and 1.7 < moved[0] < 2.8  # 1 m/s north, 0.5 m/s east
        ext = wait_for(conn, "EXTENDED_SYS_STATE")
        assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        assert set_mode(conn, "LAND") == ACCEPTED
        hb = wait_for(conn, "HEARTBEAT", 30, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None, "no auto-disarm after LAND"
        assert abs(altitude(conn)) < 0.05
        gpi = wait_for(conn, "GLOBAL_POSITION_INT")
        assert abs(gpi.relative_alt) < 100 and abs(gpi.lat - 473977420) < 1000


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_guid_timeout_stops_a_velocity_target_but_position_targets_persist() -> None:
    with flying_sim() as (conn, runner, _events):
        conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT")
        assert pv is not None and pv.param_value == pytest.approx(1.0)
        takeoff(conn, runner)
        stream_velocity(conn, runner, (2.0, 0.0, 0.0), 2.0)
        assert runner.sim.truth().velocity[1] > 1.5
        sim_sleep(runner, 1.0 + 3.0)  # timeout, then time to brake
        t = runner.sim.truth()
        assert np.linalg.norm(t.velocity) < 0.15
        y_stop = t.position[1]
        sim_sleep(runner, 2.0)
        assert abs(runner.sim.truth().position[1] - y_stop) < 0.2
        # a position target does not expire
        conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                                                    y_stop + 4.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)
        sim_sleep(runner, 8.0)
        assert runner.sim.truth().position[1] == pytest.approx(y_stop + 4.0, abs=0.2)


@pytest.mark.timeout(60)
def test_flight_into_the_truck_is_reported_as_a_collision() -> None:
    with flying_sim("paper-truck") as (conn, runner, events):
        takeoff(conn, runner, 1.8)
        assert not [e for e in events if e.kind == "collision"]
        # world east = NED y: the truck stands 10 m east of the start
        end = runner.sim.time + 8.0
        while runner.sim.time < end and not [e for e in events if e.kind == "collision"]:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                        0, 0, 0, 0.0, 3.0, 0.0, 0, 0, 0, 0, 0)
            sim_sleep(runner, 0.1, step=0.005)
        hits = [e for e in events if e.kind == "collision"]
        assert hits and hits[0].obstacle == "truck"


@pytest.mark.timeout(60)
def test_signed_only_mode_ignores_unsigned_commands(tmp_path) -> None:
    key_file = tmp_path / "mavlink.key"
    key_file.write_text("correct horse battery staple\n")
    key = load_key(key_file)
    with flying_sim(signing_key=key, client_key=key) as (conn, runner, _events):
        hb = wait_for(conn, "HEARTBEAT")
        assert hb.get_signed()  # what the autopilot sends is signed with the key
        # unsigned: no answer, no effect
        conn.mav.signing.sign_outgoing = False
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        assert wait_for(conn, "COMMAND_ACK", timeout=1.5) is None
        assert runner.autopilot.mode == "STABILIZE"
        assert runner.autopilot.link.stats.rx_unsigned_rejected >= 1
        # signed with the wrong key: ignored too
        forger = mavlink.MAVLink(None, 255, 0)
        forger.signing.secret_key, forger.signing.sign_outgoing = bytes(32), True
        forger.signing.timestamp = conn.mav.signing.timestamp + 1000
        conn.write(forger.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0).pack(forger))
        assert wait_for(conn, "COMMAND_ACK", timeout=1.5) is None
        assert runner.autopilot.mode == "STABILIZE"
        # signed with the right key: obeyed
        conn.mav.signing.sign_outgoing = True
        sim_sleep(runner, max(0.0, 0.6 - runner.sim.time))
        assert set_mode(conn, "GUIDED") == ACCEPTED
        assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


@pytest.mark.timeout(60)
def test_px4_personality_offboard_stream_rules_and_offboard_loss() -> None:
    with flying_sim(personality=Personality.PX4) as (conn, runner, _events):
        hb = wait_for(conn, "HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        assert conn.flightmode == "LOITER"
        conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 0.0, mavlink.MAV_PARAM_TYPE_INT32)
        four = struct.unpack("<f", struct.pack("<i", 4))[0]  # PX4 encodes ints byte-wise
        conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", four, mavlink.MAV_PARAM_TYPE_INT32)
        pv = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT"
                      and struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 4)
        assert pv is not None
        # OFFBOARD without a setpoint stream is rejected
        assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == TEMPORARILY_REJECTED

        def setpoint() -> None:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                                                        0.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0, 0, 0)

        for _ in range(5):  # 0.5 s of stream: not yet enough
            setpoint()
            sim_sleep(runner, 0.1, step=0.005)
        assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == TEMPORARILY_REJECTED
        streaming = threading.Event()
        streaming.set()

        def streamer() -> None:  # a 10 Hz (simulation time) setpoint stream, as offboard needs
            while streaming.is_set():
                setpoint()
                sim_sleep(runner, 0.1, step=0.005)

        th = threading.Thread(target=streamer, daemon=True)
        th.start()
        try:
            sim_sleep(runner, 1.3)
            assert command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == ACCEPTED
            assert wait_for(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == 6 << 16) is not None
            assert command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
            sim_sleep(runner, 6.0)  # climbs to the offboard position target
            assert runner.sim.truth().position[2] - runner.autopilot.home[2] == pytest.approx(2.5, abs=0.2)
        finally:
            streaming.clear()
            th.join(timeout=10)
        # stop streaming: after COM_OF_LOSS_T (1 s) the COM_OBL_RC_ACT action (4 = Land) runs
        sim_sleep(runner, 1.5)
        hb = wait_for(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == (4 << 16 | 6 << 24))
        assert hb is not None and conn.flightmode == "LAND"
        hb = wait_for(conn, "HEARTBEAT", 30, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and runner.sim.truth().on_ground


@pytest.mark.timeout(60)
def test_param_protocol_lists_and_reads_parameters() -> None:
    with flying_sim() as (conn, runner, _events):
        conn.mav.param_request_list_send(1, 1)
        names = set()
        count = None
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (count is None or len(names) < count):
            pv = wait_for(conn, "PARAM_VALUE", 1.0)
            if pv is not None:
                names.add(pv.param_id)
                count = pv.param_count
        assert count is not None and len(names) == count and "GUID_TIMEOUT" in names
        conn.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
        pv = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT")
        assert pv.param_value == pytest.approx(3.0)
        conn.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)
        pv = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "GUID_TIMEOUT")
        assert pv.param_value == pytest.approx(5.0)  # clamped to the documented range


@pytest.mark.timeout(60)
def test_bad_input_is_counted_and_the_loop_keeps_running() -> None:
    with flying_sim() as (conn, runner, _events):
        ap = runner.autopilot
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for blob in (b"", b"\xfd\x00garbage", bytes(range(256)) * 3):
                sock.sendto(blob, ap.address)
        finally:
            sock.close()
        takeoff(conn, runner)
        nan = float("nan")
        conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                                                    0, 0, 0, nan, 0.0, 0.0, 0, 0, 0, 0, 0)
        conn.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_GLOBAL, VELOCITY_ONLY,
                                                    0, 0, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0)
        conn.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert command(conn, 31999) == 3  # unknown command: MAV_RESULT_UNSUPPORTED
        sim_sleep(runner, 1.0)
        assert ap.link.stats.ignored >= 3 and ap.armed and runner.running
        assert np.linalg.norm(runner.sim.truth().velocity) < 0.2


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_real_time_end_to_end_takeoff() -> None:
    with flying_sim(time_scale=1.0, ekf_ready_s=0.2) as (conn, runner, _events):
        t_wall, t_sim = time.monotonic(), runner.sim.time
        takeoff(conn, runner, 2.0)
        assert abs(altitude(conn) - 2.0) < 0.2
        rtf = (runner.sim.time - t_sim) / (time.monotonic() - t_wall)
        assert rtf < 1.1  # paced: never faster than real time (slower only if the machine is starved)
