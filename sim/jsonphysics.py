"""ArduPilot SITL's JSON physics protocol (``--model JSON``), and the frames it speaks (pure).

SITL sends the servo outputs as one binary UDP packet per physics frame (ArduPilot
``libraries/SITL/SIM_JSON.h``, little-endian)::

    uint16 magic = 18458      (16 channels; 29569 with SERVO_32_ENABLE = 1 and 32 channels)
    uint16 frame_rate         physics frames per second SITL asks for (SIM_RATE_HZ)
    uint32 frame_count        +1 per frame; the same count again is a re-send after a timeout
    uint16 pwm[16 | 32]       servo outputs [us]

and waits (lockstep) for the physics to answer with one JSON object on a line (``\\n`` before
and after it)::

    {"timestamp": s, "imu": {"gyro": [p, q, r], "accel_body": [x, y, z]},
     "position": [n, e, d], "quaternion": [w, x, y, z], "velocity": [n, e, d]}

``timestamp`` is the physics time (SITL advances its clock by its differences), ``gyro`` the
body rates in the body FRD frame [rad/s], ``accel_body`` the specific force in FRD [m/s^2]
(about ``[0, 0, -9.81]`` at rest), ``position`` and ``velocity`` NED from the home SITL was
started with, ``quaternion`` the rotation body FRD -> NED.  Optional: ``rng_1`` .. ``rng_6``
(rangefinders [m]), ``windvane`` {``direction``, ``speed``}.  SITL's reader is a string search
(``"key":value``, vectors as ``[a, b, c]``), so this encoder writes no spaces after the colons
and never NaN or infinity.

Frames here: the simulator's world is ENU (x east, y north, z up), its body FLU (x forward,
y left, z up); ArduPilot's are NED and FRD.  Both changes are proper rotations (180 deg about
the bisector of east and north; 180 deg about the body x axis).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

GRAVITY = 9.80665
MAGIC_16 = 18458
MAGIC_32 = 29569
_HEADER = struct.Struct("<HHI")
PACKET_SIZE = {MAGIC_16: _HEADER.size + 2 * 16, MAGIC_32: _HEADER.size + 2 * 32}

#: ENU -> NED (north is ENU's y, east its x, down its -z): v_ned = ENU_TO_NED @ v_enu; its own inverse
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: FLU -> FRD: v_frd = FLU_TO_FRD @ v_flu
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class ServoPacket:
    """One servo packet from SITL."""

    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]


def parse_servo_packet(data: bytes) -> ServoPacket:
    """Decode a servo packet; ``ValueError`` for a wrong size or magic."""
    if len(data) < _HEADER.size:
        raise ValueError(f"servo packet of {len(data)} bytes is too short")
    magic, rate, count = _HEADER.unpack_from(data)
    size = PACKET_SIZE.get(magic)
    if size is None:
        raise ValueError(f"servo packet magic {magic}, expected {MAGIC_16} or {MAGIC_32}")
    if len(data) != size:
        raise ValueError(f"servo packet with magic {magic} has {len(data)} bytes, expected {size}")
    n = (size - _HEADER.size) // 2
    return ServoPacket(rate, count, struct.unpack_from(f"<{n}H", data, _HEADER.size))


def encode_servo_packet(pkt: ServoPacket) -> bytes:
    """The bytes SITL would send for ``pkt`` (16 or 32 channels): the other side of
    :func:`parse_servo_packet`, for a stand-in SITL."""
    n = len(pkt.pwm)
    if n not in (16, 32):
        raise ValueError(f"a servo packet carries 16 or 32 channels, not {n}")
    magic = MAGIC_16 if n == 16 else MAGIC_32
    return _HEADER.pack(magic, pkt.frame_rate, pkt.frame_count) + struct.pack(f"<{n}H", *pkt.pwm)


@dataclass(frozen=True)
class FdmState:
    """What the physics tells SITL, in ArduPilot's frames."""

    timestamp: float                       # s, physics time
    gyro: tuple[float, float, float]       # rad/s, body FRD
    accel_body: tuple[float, float, float]  # m/s^2, specific force, body FRD
    position: tuple[float, float, float]   # m, NED from home
    velocity: tuple[float, float, float]   # m/s, NED
    quaternion: tuple[float, float, float, float]  # w, x, y, z: body FRD -> NED
    rangefinders: tuple[float, ...] = ()   # rng_1.. [m]


#: the state line, written out by hand: once per physics frame, and json.dumps of the nested
#: dict cost as much as the physics step (SITL reads ``"key":value`` with no space)
_LINE = ('\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},"position":[%r,%r,%r],'
         '"quaternion":[%r,%r,%r,%r],"velocity":[%r,%r,%r]%s}\n')


def encode_state(s: FdmState) -> bytes:
    """The JSON line SITL reads (``\\n``-framed on both sides); ValueError for a value SITL
    cannot read (NaN, infinity)."""
    if len(s.rangefinders) > 6:
        raise ValueError("SITL reads at most 6 rangefinders")
    vals = tuple(map(float, (s.timestamp, *s.gyro, *s.accel_body, *s.position, *s.quaternion, *s.velocity,
                             *s.rangefinders)))
    if len(vals) != 17 + len(s.rangefinders):
        raise ValueError("gyro, accel_body, position and velocity have 3 values, the quaternion 4")
    if not all(map(math.isfinite, vals)):
        raise ValueError(f"non-finite value in {s!r}: SITL cannot read it")
    rng = "".join(f',"rng_{i + 1}":{r!r}' for i, r in enumerate(vals[17:]))
    return (_LINE % (*vals[:17], rng)).encode("ascii")


def decode_state(line: bytes | str) -> FdmState:
    """Read a JSON state line back (tests, and a stand-in SITL)."""
    d = json.loads(line)
    rng = tuple(float(d[f"rng_{i}"]) for i in range(1, 7) if f"rng_{i}" in d)
    return FdmState(float(d["timestamp"]), tuple(d["imu"]["gyro"]), tuple(d["imu"]["accel_body"]),
                    tuple(d["position"]), tuple(d["velocity"]), tuple(d["quaternion"]), rng)


# --------------------------------------------------------------------------- frames

def _rows_from_quaternion_xyzw(q: Sequence[float]) -> list[list[float]]:
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def matrix_from_quaternion_xyzw(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w), pybullet's order."""
    return np.array(_rows_from_quaternion_xyzw(q))


def quaternion_wxyz_from_matrix(r: np.ndarray | Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = ((float(v) for v in row) for row in r)
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return w / n, x / n, y / n, z / n


def ned_frd_rotation(r_enu_flu: np.ndarray) -> np.ndarray:
    """Body FLU -> ENU rotation matrix to ArduPilot's body FRD -> NED one."""
    return ENU_TO_NED @ np.asarray(r_enu_flu, dtype=float) @ FLU_TO_FRD


def euler_321(r_ned_frd: np.ndarray) -> tuple[float, float, float]:
    """ArduPilot's roll, pitch, yaw [rad] (321 order, yaw clockwise from north) of a body
    FRD -> NED rotation matrix."""
    r = np.asarray(r_ned_frd, dtype=float)
    return (math.atan2(r[2, 1], r[2, 2]), -math.asin(max(-1.0, min(1.0, r[2, 0]))), math.atan2(r[1, 0], r[0, 0]))


def fdm_state(timestamp: float, position_enu: Sequence[float], velocity_enu: Sequence[float],
              quaternion_xyzw: Sequence[float], angular_velocity_flu: Sequence[float], accel_enu: Sequence[float],
              home_enu: Sequence[float], rangefinders: Sequence[float] = ()) -> FdmState:
    """The state SITL reads, from the simulator's: ENU position (of the centre of mass),
    velocity and acceleration [m/s^2, kinematic], the FLU -> ENU quaternion (x, y, z, w), the
    FLU body rates, and ``home_enu``, the point that is NED zero (the centre of mass at rest
    on the start).  The accelerometer measures the specific force ``a - g`` in the body.

    Runs once per physics frame, so it is written out on floats (the matrix forms:
    :func:`ned_frd_rotation`, :data:`ENU_TO_NED`, :data:`FLU_TO_FRD`)."""
    r = _rows_from_quaternion_xyzw(quaternion_xyzw)
    ax, ay, az = (float(v) for v in accel_enu)
    az += GRAVITY
    # specific force in FLU: R^T (a + g z), then FRD
    fx = r[0][0] * ax + r[1][0] * ay + r[2][0] * az
    fy = r[0][1] * ax + r[1][1] * ay + r[2][1] * az
    fz = r[0][2] * ax + r[1][2] * ay + r[2][2] * az
    p, q, w = (float(v) for v in angular_velocity_flu)
    x, y, z = (float(a) - float(b) for a, b in zip(position_enu, home_enu))
    ve, vn, vu = (float(v) for v in velocity_enu)
    # body FRD -> NED: rows (e, n, u) -> (n, e, d), columns (f, l, u) -> (f, r, d)
    ned = [[r[1][0], -r[1][1], -r[1][2]], [r[0][0], -r[0][1], -r[0][2]], [-r[2][0], r[2][1], r[2][2]]]
    return FdmState(timestamp=float(timestamp), gyro=(p, -q, -w), accel_body=(fx, -fy, -fz),
                    position=(y, x, -z), velocity=(vn, ve, -vu), quaternion=quaternion_wxyz_from_matrix(ned),
                    rangefinders=tuple(float(v) for v in rangefinders))


def fdm_state_world(timestamp: float, position_enu: Sequence[float], velocity_enu: Sequence[float],
                    quaternion_xyzw: Sequence[float], angular_velocity_enu: Sequence[float],
                    accel_enu: Sequence[float], home_enu: Sequence[float]) -> FdmState:
    """:func:`fdm_state` with the angular velocity in the world frame (as pybullet gives it)."""
    r = _rows_from_quaternion_xyzw(quaternion_xyzw)
    wx, wy, wz = (float(v) for v in angular_velocity_enu)
    body = [r[0][i] * wx + r[1][i] * wy + r[2][i] * wz for i in range(3)]     # R^T w
    return fdm_state(timestamp, position_enu, velocity_enu, quaternion_xyzw, body, accel_enu, home_enu)


def heading_deg(yaw_enu: float) -> float:
    """Compass heading [deg, 0 north, clockwise, in [0, 360)] of an ENU yaw (CCW from east)."""
    return (90.0 - math.degrees(yaw_enu)) % 360.0
