"""ArduPilot SITL's JSON physics protocol and its frames (zenav.sim.jsonphysics), without SITL:
the servo packet, the state line as SITL's own reader reads it, ENU/FLU against NED/FRD."""

from __future__ import annotations

import json
import math
import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav.sim import jsonphysics as jp
from zenav.sim._pybullet import pb

G = jp.GRAVITY


def test_servo_packets_of_16_and_32_channels_round_trip() -> None:
    for n, magic in ((16, jp.MAGIC_16), (32, jp.MAGIC_32)):
        pkt = jp.ServoPacket(1200, 77, tuple(1000 + i for i in range(n)))
        data = jp.encode_servo_packet(pkt)
        assert len(data) == 8 + 2 * n and struct.unpack_from("<H", data)[0] == magic
        assert jp.parse_servo_packet(data) == pkt


def test_servo_packet_layout_is_sitls_struct() -> None:
    # uint16 magic, uint16 frame_rate, uint32 frame_count, uint16 pwm[16], little-endian
    data = struct.pack("<HHI16H", 18458, 400, 123456, *range(1100, 1116))
    pkt = jp.parse_servo_packet(data)
    assert (pkt.frame_rate, pkt.frame_count, pkt.pwm[0], pkt.pwm[15]) == (400, 123456, 1100, 1115)


@pytest.mark.parametrize("data", [b"", b"\x1aH", struct.pack("<HHI16H", 1234, 400, 1, *[1000] * 16),
                                  struct.pack("<HHI15H", 18458, 400, 1, *[1000] * 15),
                                  struct.pack("<HHI16H", 29569, 400, 1, *[1000] * 16)])
def test_a_malformed_servo_packet_is_refused(data: bytes) -> None:
    with pytest.raises(ValueError):
        jp.parse_servo_packet(data)


def _state() -> jp.FdmState:
    return jp.FdmState(12.5, (0.1, -0.2, 0.3), (0.0, 1e-5, -9.80665), (1.0, 2.0, -3.0), (0.5, -0.25, 0.0),
                       (0.7071067811865476, 0.0, 0.0, 0.7071067811865476), (4.5,))


def test_the_state_line_is_json_framed_by_newlines() -> None:
    line = jp.encode_state(_state())
    assert line.startswith(b"\n") and line.endswith(b"\n") and line.count(b"\n") == 2
    d = json.loads(line)
    assert set(d) == {"timestamp", "imu", "position", "quaternion", "velocity", "rng_1"}
    assert set(d["imu"]) == {"gyro", "accel_body"}
    assert jp.decode_state(line) == _state()


def sitl_reads(line: bytes) -> dict[str, object]:
    """The state as SIM_JSON.cpp's parse_sensors() reads it: strstr() for the section, then for
    the key inside it, skip ``key":``, then atof() or sscanf("[%f, %f, %f]")."""
    text = line.decode().strip("\n")
    table = [("", "timestamp", 1), ("imu", "gyro", 3), ("imu", "accel_body", 3), ("", "position", 3),
             ("", "quaternion", 4), ("", "velocity", 3), ("", "rng_1", 1)]
    out: dict[str, object] = {}
    for section, key, n in table:
        p = text.find(section) if section else 0
        assert p >= 0, section
        p = text.find(key, p + len(section) + 1)
        assert p >= 0, key
        p += len(key) + 2                        # the closing quote and the colon
        if n == 1:
            out[key] = float(re.match(r"[-+0-9.eE]+", text[p:]).group())
        else:
            m = re.match(r"\[" + r",\s*".join([r"([-+0-9.eE]+)"] * n) + r"\]", text[p:])
            assert m is not None, (key, text[p:p + 40])
            out[key] = tuple(float(v) for v in m.groups())
    return out


def test_sitls_string_search_reads_every_field() -> None:
    got = sitl_reads(jp.encode_state(_state()))
    s = _state()
    assert got == {"timestamp": s.timestamp, "gyro": s.gyro, "accel_body": s.accel_body, "position": s.position,
                   "quaternion": s.quaternion, "velocity": s.velocity, "rng_1": 4.5}


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_state_sitl_cannot_read_is_refused(bad: float) -> None:
    with pytest.raises(ValueError):
        jp.encode_state(jp.FdmState(0.0, (bad, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (1, 0, 0, 0)))
    with pytest.raises(ValueError):
        jp.encode_state(jp.FdmState(bad, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (1, 0, 0, 0)))


def test_frame_changes_are_proper_rotations_that_swap_and_flip_axes() -> None:
    for m in (jp.ENU_TO_NED, jp.FLU_TO_FRD):
        assert np.allclose(m @ m.T, np.eye(3)) and np.linalg.det(m) == pytest.approx(1.0)
    assert np.allclose(jp.ENU_TO_NED @ [1.0, 2.0, 3.0], [2.0, 1.0, -3.0])     # east, north, up
    assert np.allclose(jp.FLU_TO_FRD @ [1.0, 2.0, 3.0], [1.0, -2.0, -3.0])    # forward, left, up


def _flu_rotation(roll: float, pitch: float, yaw: float) -> tuple[np.ndarray, tuple[float, ...]]:
    q = pb.getQuaternionFromEuler([roll, pitch, yaw])
    return np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3), q


@settings(max_examples=60, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-3.1, 3.1))
def test_attitude_in_arducopters_frames(roll: float, pitch: float, yaw: float) -> None:
    """FLU roll is FRD roll; a positive FLU pitch (about the left axis) is nose down, a negative
    FRD one; the ENU yaw (CCW from east) is 90 deg minus the heading."""
    r, q = _flu_rotation(roll, pitch, yaw)
    r_ned = jp.ned_frd_rotation(r)
    ar, ap, ay = jp.euler_321(r_ned)
    assert ar == pytest.approx(roll, abs=1e-9)
    assert ap == pytest.approx(-pitch, abs=1e-9)
    assert math.cos(ay - (math.pi / 2 - yaw)) == pytest.approx(1.0, abs=1e-9)
    w, x, y, z = jp.quaternion_wxyz_from_matrix(r_ned)
    assert w >= 0 and w * w + x * x + y * y + z * z == pytest.approx(1.0)
    back = jp.matrix_from_quaternion_xyzw([x, y, z, w])
    assert np.allclose(back, r_ned, atol=1e-9)
    # the state SITL gets carries the same quaternion
    s = jp.fdm_state(0.0, np.zeros(3), np.zeros(3), np.array(q), np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.allclose(s.quaternion, (w, x, y, z), atol=1e-9)


def test_the_state_of_a_vehicle_at_rest_facing_east() -> None:
    home = np.array([5.0, -2.0, 0.175])
    _, q = _flu_rotation(0.0, 0.0, 0.0)
    s = jp.fdm_state(3.0, home + [1.0, 2.0, 0.5], np.array([0.1, 0.2, 0.3]), np.array(q), np.array([0.01, 0.02, 0.03]),
                     np.zeros(3), home)
    assert s.timestamp == 3.0
    assert s.position == pytest.approx((2.0, 1.0, -0.5))          # 2 m north, 1 m east, 0.5 m up
    assert s.velocity == pytest.approx((0.2, 0.1, -0.3))
    assert s.gyro == pytest.approx((0.01, -0.02, -0.03))
    assert s.accel_body == pytest.approx((0.0, 0.0, -G))           # the accelerometer reads -g on z (FRD)
    assert jp.euler_321(jp.matrix_from_quaternion_xyzw([*s.quaternion[1:], s.quaternion[0]]))[2] == \
        pytest.approx(math.pi / 2)                                 # heading 90 deg: east


def test_the_accelerometer_measures_the_specific_force_in_the_body() -> None:
    _, q = _flu_rotation(0.0, 0.0, math.pi / 2)                    # facing north
    s = jp.fdm_state(0.0, np.zeros(3), np.zeros(3), np.array(q), np.zeros(3), np.array([0.0, 2.0, 0.0]), np.zeros(3))
    assert s.accel_body == pytest.approx((2.0, 0.0, -G))            # accelerating forward
    s = jp.fdm_state(0.0, np.zeros(3), np.zeros(3), np.array(q), np.zeros(3), np.array([0.0, 0.0, -G]), np.zeros(3))
    assert s.accel_body == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)  # free fall
    _, q = _flu_rotation(0.3, 0.0, 0.0)                            # rolled right (right side down), at rest
    s = jp.fdm_state(0.0, np.zeros(3), np.zeros(3), np.array(q), np.zeros(3), np.zeros(3), np.zeros(3))
    assert s.accel_body == pytest.approx((0.0, -G * math.sin(0.3), -G * math.cos(0.3)))


def test_heading_of_an_enu_yaw() -> None:
    assert jp.heading_deg(0.0) == pytest.approx(90.0)
    assert jp.heading_deg(math.pi / 2) == pytest.approx(0.0)
    assert jp.heading_deg(math.pi) == pytest.approx(0.0 + 270.0)
    assert jp.heading_deg(-math.pi / 2) == pytest.approx(180.0)


def test_world_frame_rates_are_turned_into_the_body_frame() -> None:
    r, q = _flu_rotation(0.2, -0.4, 1.1)
    w_body = np.array([0.3, -0.1, 0.7])
    args = (1.0, np.zeros(3), np.zeros(3), np.array(q))
    a = jp.fdm_state(*args, w_body, np.zeros(3), np.zeros(3))
    b = jp.fdm_state_world(*args, r @ w_body, np.zeros(3), np.zeros(3))
    assert b.gyro == pytest.approx(a.gyro) and b.quaternion == pytest.approx(a.quaternion)
