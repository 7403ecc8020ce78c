"""Slamtec RPLidar A-series serial protocol, as pure functions and stream decoders.

Shared by the driver (``zenav.services.lidar.driver``) and the emulator (``zenav.sim.rplidar_emu``), so
both sides speak one definition.  No I/O here: bytes in, numpy arrays / dataclasses out.

Reference: Slamtec "RPLIDAR Interface Protocol and Application Notes" and the Slamtec SDK
(``sl_lidar_cmd.h``, ``handler_capsules.cpp``).

Requests (host -> device)::

    0xA5 cmd                                   commands without payload (cmd < 0x80)
    0xA5 cmd size payload[size] checksum       commands with payload (cmd >= 0x80)
    checksum = XOR of every byte before it (0xA5, cmd, size, payload)

Response descriptor (device -> host), 7 bytes::

    0xA5 0x5A  u32 LE (bits 0-29 response length, bits 30-31 send mode)  data type
    send mode 0 = single response, 1 = multiple (a stream of fixed-size responses)

Standard SCAN measurement node, 5 bytes::

    byte 0   bit 0 S (first node of a new revolution), bit 1 !S, bits 2-7 quality
    byte 1-2 u16 LE: bit 0 check bit (always 1), bits 1-15 angle in 1/64 degree
    byte 3-4 u16 LE: distance in 1/4 mm, 0 = no return

Express scan capsule (legacy mode, answer type 0x82), 84 bytes::

    byte 0   high nibble 0xA, low nibble checksum bits 0-3
    byte 1   high nibble 0x5, low nibble checksum bits 4-7
    byte 2-3 u16 LE: bits 0-14 start angle in 1/64 degree, bit 15 S (first capsule of a scan)
    16 cabins of 5 bytes: u16 distance_angle_1, u16 distance_angle_2, u8 offset_angles_q3
        distance (mm) = distance_angle & 0xFFFC >> 2; angle offset dtheta (1/8 degree) =
        6 bits: 2 low bits of distance_angle_k (high part) | a nibble of offset_angles_q3
    checksum = XOR of bytes 2..83.
    The 32 samples of capsule n lie between its start angle and that of capsule n + 1:
    angle_k = start_n + k * (start_{n+1} - start_n) / 32 - dtheta_k, so a capsule is only
    decodable once the next one has arrived (as in the SDK).  dtheta is taken unsigned,
    as the SDK does.

Angles: the device measures CLOCKWISE seen from above, in degrees [0, 360).  This module
keeps the device convention; the driver converts to zenav's counter-clockwise radians.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np

SYNC_BYTE = 0xA5
SYNC_BYTE2 = 0x5A
DESCRIPTOR_LEN = 7
NODE_LEN = 5
CAPSULE_LEN = 84
CAPSULE_SAMPLES = 32
INFO_LEN = 20
HEALTH_LEN = 3
SAMPLERATE_LEN = 4
MAX_MOTOR_PWM = 1023
DEFAULT_MOTOR_PWM = 660
#: largest distance a node can carry: u16 in 1/4 mm (standard) or 14 bits of mm (express)
MAX_DISTANCE_MM = 16383.0
_Q6_FULL_TURN = 360 * 64
_EXP_SYNC1 = 0xA
_EXP_SYNC2 = 0x5
_EXP_SYNCBIT = 0x8000


class Cmd(IntEnum):
    """Request command bytes."""

    STOP = 0x25
    RESET = 0x40
    SCAN = 0x20
    FORCE_SCAN = 0x21
    EXPRESS_SCAN = 0x82
    GET_INFO = 0x50
    GET_HEALTH = 0x52
    GET_SAMPLERATE = 0x59
    SET_MOTOR_PWM = 0xF0


class AnsType(IntEnum):
    """Response data types (last byte of the descriptor)."""

    DEVINFO = 0x04
    DEVHEALTH = 0x06
    SAMPLE_RATE = 0x15
    MEASUREMENT = 0x81
    MEASUREMENT_CAPSULED = 0x82


class SendMode(IntEnum):
    SINGLE = 0
    MULTI = 1


class HealthStatus(IntEnum):
    GOOD = 0
    WARNING = 1
    ERROR = 2


class ProtocolError(ValueError):
    """Bytes that do not form the expected protocol element."""


# --------------------------------------------------------------------------- requests

def checksum(data: bytes) -> int:
    """XOR of all bytes (request checksum)."""
    c = 0
    for b in data:
        c ^= b
    return c


def encode_request(cmd: int, payload: bytes = b"") -> bytes:
    """A request packet; commands >= 0x80 carry ``payload`` with size and checksum."""
    if not 0 <= cmd <= 0xFF:
        raise ProtocolError(f"command byte out of range: {cmd}")
    if cmd < 0x80:
        if payload:
            raise ProtocolError(f"command 0x{cmd:02X} takes no payload")
        return bytes((SYNC_BYTE, cmd))
    if len(payload) > 0xFF:
        raise ProtocolError(f"payload too long: {len(payload)} bytes")
    head = bytes((SYNC_BYTE, cmd, len(payload))) + bytes(payload)
    return head + bytes((checksum(head),))


def motor_pwm_payload(pwm: int) -> bytes:
    """Payload of SET_MOTOR_PWM (A2/A3 motor speed, 0 stops)."""
    if not 0 <= pwm <= MAX_MOTOR_PWM:
        raise ProtocolError(f"motor PWM {pwm} outside 0..{MAX_MOTOR_PWM}")
    return struct.pack("<H", pwm)


def express_scan_payload(working_mode: int = 0) -> bytes:
    """Payload of EXPRESS_SCAN: working mode (0 = legacy capsules) and 4 reserved bytes."""
    return struct.pack("<BI", working_mode, 0)


@dataclass(frozen=True)
class Request:
    cmd: int
    payload: bytes = b""


@dataclass
class RequestParser:
    """Incremental parser of host requests (used by the emulator).

    Skips bytes until a sync byte, drops payload requests whose checksum is wrong and
    counts what it skipped, so a device never wedges on line noise.
    """

    _buf: bytearray = field(default_factory=bytearray)
    skipped_bytes: int = 0
    bad_checksums: int = 0

    def feed(self, data: bytes) -> list[Request]:
        self._buf += data
        out: list[Request] = []
        buf = self._buf
        while buf:
            if buf[0] != SYNC_BYTE:
                idx = buf.find(SYNC_BYTE)
                drop = len(buf) if idx < 0 else idx
                self.skipped_bytes += drop
                del buf[:drop]
                continue
            if len(buf) < 2:
                break
            cmd = buf[1]
            if cmd < 0x80:
                out.append(Request(cmd))
                del buf[:2]
                continue
            if len(buf) < 3:
                break
            size = buf[2]
            if len(buf) < 4 + size:
                break
            packet = bytes(buf[:4 + size])
            if checksum(packet[:-1]) != packet[-1]:
                self.bad_checksums += 1
                del buf[:1]
                continue
            out.append(Request(cmd, packet[3:3 + size]))
            del buf[:4 + size]
        return out

    @property
    def pending(self) -> int:
        """Bytes of an incomplete request waiting for more input."""
        return len(self._buf)

    def expire(self) -> list[Request]:
        """Give up on the incomplete request (its sync byte was probably noise, and its
        claimed size swallowed real requests): drop one byte and parse the rest again.
        A device calls this when the line has been idle with bytes pending."""
        if not self._buf:
            return []
        self.skipped_bytes += 1
        rest = bytes(self._buf[1:])
        self._buf.clear()
        return self.feed(rest)


# --------------------------------------------------------------------------- responses

@dataclass(frozen=True)
class Descriptor:
    length: int
    send_mode: int
    data_type: int


def encode_descriptor(length: int, send_mode: int, data_type: int) -> bytes:
    if not 0 <= length < (1 << 30):
        raise ProtocolError(f"descriptor length out of range: {length}")
    word = (length & 0x3FFFFFFF) | ((send_mode & 0x3) << 30)
    return bytes((SYNC_BYTE, SYNC_BYTE2)) + struct.pack("<IB", word, data_type)


def decode_descriptor(raw: bytes) -> Descriptor:
    if len(raw) != DESCRIPTOR_LEN:
        raise ProtocolError(f"descriptor needs {DESCRIPTOR_LEN} bytes, got {len(raw)}")
    if raw[0] != SYNC_BYTE or raw[1] != SYNC_BYTE2:
        raise ProtocolError(f"descriptor does not start with A5 5A: {raw.hex()}")
    word, dtype = struct.unpack("<IB", raw[2:])
    return Descriptor(word & 0x3FFFFFFF, word >> 30, dtype)


def find_descriptor(buf: bytes, expected: Descriptor) -> int:
    """Index of ``expected``'s encoding in ``buf``, or -1 (lets a host skip stale bytes)."""
    return buf.find(encode_descriptor(expected.length, expected.send_mode, expected.data_type))


#: descriptors a correct device sends for each request
INFO_DESCRIPTOR = Descriptor(INFO_LEN, SendMode.SINGLE, AnsType.DEVINFO)
HEALTH_DESCRIPTOR = Descriptor(HEALTH_LEN, SendMode.SINGLE, AnsType.DEVHEALTH)
SAMPLERATE_DESCRIPTOR = Descriptor(SAMPLERATE_LEN, SendMode.SINGLE, AnsType.SAMPLE_RATE)
SCAN_DESCRIPTOR = Descriptor(NODE_LEN, SendMode.MULTI, AnsType.MEASUREMENT)
EXPRESS_DESCRIPTOR = Descriptor(CAPSULE_LEN, SendMode.MULTI, AnsType.MEASUREMENT_CAPSULED)


@dataclass(frozen=True)
class DeviceInfo:
    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial: bytes  # 16 bytes

    @property
    def serial_hex(self) -> str:
        return self.serial.hex().upper()

    @property
    def firmware(self) -> tuple[int, int]:
        return (self.firmware_major, self.firmware_minor)

    @property
    def model_family(self) -> str:
        """'A1', 'A2', 'A3', ... from the model byte's high nibble (as rplidar_ros does)."""
        return f"A{self.model >> 4}" if self.model >> 4 else f"model 0x{self.model:02X}"


def encode_info(info: DeviceInfo) -> bytes:
    if len(info.serial) != 16:
        raise ProtocolError("serial number must be 16 bytes")
    return struct.pack("<BBBB", info.model, info.firmware_minor, info.firmware_major,
                       info.hardware) + info.serial


def decode_info(raw: bytes) -> DeviceInfo:
    if len(raw) != INFO_LEN:
        raise ProtocolError(f"GET_INFO payload needs {INFO_LEN} bytes, got {len(raw)}")
    model, fw_minor, fw_major, hw = struct.unpack("<BBBB", raw[:4])
    return DeviceInfo(model, fw_major, fw_minor, hw, bytes(raw[4:]))


@dataclass(frozen=True)
class DeviceHealth:
    status: int
    error_code: int

    @property
    def status_name(self) -> str:
        try:
            return HealthStatus(self.status).name
        except ValueError:
            return f"UNKNOWN({self.status})"


def encode_health(health: DeviceHealth) -> bytes:
    return struct.pack("<BH", health.status, health.error_code)


def decode_health(raw: bytes) -> DeviceHealth:
    if len(raw) != HEALTH_LEN:
        raise ProtocolError(f"GET_HEALTH payload needs {HEALTH_LEN} bytes, got {len(raw)}")
    status, code = struct.unpack("<BH", raw)
    return DeviceHealth(status, code)


@dataclass(frozen=True)
class SampleRate:
    """Time per sample in microseconds, standard and express scan."""

    standard_us: int
    express_us: int


def encode_samplerate(rate: SampleRate) -> bytes:
    return struct.pack("<HH", rate.standard_us, rate.express_us)


def decode_samplerate(raw: bytes) -> SampleRate:
    if len(raw) != SAMPLERATE_LEN:
        raise ProtocolError(f"GET_SAMPLERATE payload needs {SAMPLERATE_LEN} bytes")
    return SampleRate(*struct.unpack("<HH", raw))


# --------------------------------------------------------------------------- measurements

class NodeBatch(NamedTuple):
    """Decoded measurements in device convention, in arrival order."""

    angle_deg: np.ndarray   # float32, clockwise, [0, 360)
    dist_mm: np.ndarray     # float32, 0 = no return
    quality: np.ndarray     # uint8 (0..63 standard; 47 or 0 for express, as the SDK)
    start: np.ndarray       # bool, first measurement of a new revolution

    @staticmethod
    def empty() -> NodeBatch:
        return NodeBatch(np.empty(0, np.float32), np.empty(0, np.float32),
                         np.empty(0, np.uint8), np.empty(0, bool))

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.angle_deg.shape[0])


def _concat(batches: list[NodeBatch]) -> NodeBatch:
    if not batches:
        return NodeBatch.empty()
    if len(batches) == 1:
        return batches[0]
    return NodeBatch(*(np.concatenate(col) for col in zip(*batches)))


def encode_nodes(angle_deg: np.ndarray, dist_mm: np.ndarray, quality: np.ndarray,
                 start: np.ndarray) -> bytes:
    """Standard SCAN nodes.  Distances above :data:`MAX_DISTANCE_MM` or non-finite -> 0."""
    a = np.asarray(angle_deg, dtype=np.float64)
    d = np.asarray(dist_mm, dtype=np.float64)
    n = a.shape[0]
    if d.shape != (n,) or np.shape(quality) != (n,) or np.shape(start) != (n,):
        raise ProtocolError("encode_nodes: arrays must be 1-D of equal length")
    angle_q6 = np.mod(np.round(np.nan_to_num(a) * 64.0), _Q6_FULL_TURN).astype(np.uint16)
    ok = np.isfinite(d) & (d > 0) & (d <= MAX_DISTANCE_MM)
    dist_q2 = np.where(ok, np.round(np.where(ok, d, 0.0) * 4.0), 0).astype(np.uint16)
    s = np.asarray(start, dtype=bool).astype(np.uint8)
    q = np.clip(np.asarray(quality), 0, 63).astype(np.uint8)
    out = np.empty((n, NODE_LEN), dtype=np.uint8)
    out[:, 0] = (q << 2) | ((1 - s) << 1) | s
    w = (angle_q6.astype(np.uint32) << 1) | 1
    out[:, 1] = w & 0xFF
    out[:, 2] = w >> 8
    out[:, 3] = dist_q2 & 0xFF
    out[:, 4] = dist_q2 >> 8
    return out.tobytes()


def _node_angle_q6(b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    return (b1 >> 1).astype(np.int32) | (b2.astype(np.int32) << 7)


def _node_ok(b0: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Structural check of nodes: S != !S, check bit set, angle below 360 degrees."""
    return (((b0 ^ (b0 >> 1)) & 1) == 1) & ((b1 & 1) == 1) & (_node_angle_q6(b1, b2) < _Q6_FULL_TURN)


def _continuous(a_prev: np.ndarray, a_next: np.ndarray, max_step_q6: int) -> np.ndarray:
    """Consecutive sweep angles (q6) no further apart than ``max_step_q6`` (mod 360)."""
    d = np.mod(a_next - a_prev, _Q6_FULL_TURN)
    return np.minimum(d, _Q6_FULL_TURN - d) <= max_step_q6


def decode_nodes(raw: bytes | np.ndarray) -> NodeBatch:
    """Decode aligned nodes (len multiple of 5); raises ProtocolError on a bad node."""
    buf = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, (bytes, bytearray)) else raw
    if buf.shape[0] % NODE_LEN:
        raise ProtocolError(f"{buf.shape[0]} bytes is not a whole number of nodes")
    blk = buf.reshape(-1, NODE_LEN)
    if not _node_ok(blk[:, 0], blk[:, 1], blk[:, 2]).all():
        raise ProtocolError("node failed its start/check-bit test")
    return _decode_node_block(blk)


#: one standard node as a packed record: sync/quality byte, angle word, distance word
_NODE_DT = np.dtype([("q", "u1"), ("a", "<u2"), ("d", "<u2")])


def _decode_node_block(blk: np.ndarray) -> NodeBatch:
    rec = np.ascontiguousarray(blk).reshape(-1).view(_NODE_DT)
    return _decode_fields(rec["q"], rec["a"], rec["d"])


def _decode_fields(q: np.ndarray, aw: np.ndarray, dw: np.ndarray) -> NodeBatch:
    angle = (aw >> 1).astype(np.float32)
    angle *= np.float32(1 / 64)
    dist = dw.astype(np.float32)
    dist *= np.float32(0.25)
    return NodeBatch(angle, dist, q >> 2, (q & 1).astype(bool))


@dataclass
class DecoderStats:
    bytes_in: int = 0
    garbage_bytes: int = 0       # bytes skipped while out of sync
    resyncs: int = 0             # times the decoder lost and regained framing
    bad_checksums: int = 0       # express capsules whose checksum failed
    measurements: int = 0


class NodeStreamDecoder:
    """Frames a standard-scan byte stream into nodes, resynchronising on corruption.

    The standard node carries no checksum, only structure (S != !S, check bit, angle
    < 360 deg).  While in sync, whole blocks are decoded at once (vectorised); at the first
    node that fails, the decoder drops sync and searches for ``lock_nodes`` consecutive
    well-formed nodes with continuous angles, then picks among the five byte phases the
    one whose angles rise steadily over ``phase_nodes`` nodes, before trusting the framing
    again.

    A cut or inserted byte usually yields one or two well-formed but wrong nodes before
    the first malformed one, so the last ``holdback`` nodes of every read are only
    released once the bytes after them check out, and are dropped (counted as garbage)
    when the framing breaks right behind them.
    """

    def __init__(self, lock_nodes: int = 4, holdback: int = 2,
                 max_step_deg: float = 30.0, phase_nodes: int = 16) -> None:
        if lock_nodes < 1 or holdback < 0 or phase_nodes < 1 or not 0 < max_step_deg <= 180:
            raise ValueError("need lock_nodes, phase_nodes >= 1, holdback >= 0, "
                             "0 < max_step_deg <= 180")
        self.lock_nodes = lock_nodes
        self.phase_nodes = phase_nodes
        self.holdback = holdback
        self.max_step_q6 = int(max_step_deg * 64)
        self.stats = DecoderStats()
        self._pending = np.empty(0, np.uint8)
        self._synced = False
        self._last_q6 = -1        # angle of the last node released, -1 = none

    def reset(self) -> None:
        self._pending = np.empty(0, np.uint8)
        self._synced = False
        self._last_q6 = -1

    def _block_ok(self, q: np.ndarray, aw: np.ndarray) -> np.ndarray:
        """Per node: well formed and continuous with the node before it."""
        ok = ((q ^ (q >> 1)) & aw & 1).astype(bool)          # S != !S and check bit
        a = aw >> 1
        ok &= a < _Q6_FULL_TURN
        step, turn = self.max_step_q6, _Q6_FULL_TURN
        da = np.abs(np.subtract(a[1:], a[:-1], dtype=np.int32))
        ok[1:] &= (da <= step) | (da >= turn - step)          # |delta| mod 360 <= step
        if self._last_q6 >= 0 and a.size:
            d0 = abs(int(a[0]) - self._last_q6)
            ok[0] &= d0 <= step or d0 >= turn - step
        return ok

    def _release(self, q: np.ndarray, aw: np.ndarray, dw: np.ndarray,
                 out: list[NodeBatch]) -> None:
        out.append(_decode_fields(q, aw, dw))
        self._last_q6 = int(aw[-1]) >> 1

    def feed(self, data: bytes) -> NodeBatch:
        self.stats.bytes_in += len(data)
        new = np.frombuffer(data, dtype=np.uint8)
        buf = np.concatenate((self._pending, new)) if self._pending.size else new
        out: list[NodeBatch] = []
        pos = 0
        n = buf.shape[0]
        while n - pos >= NODE_LEN:
            if self._synced:
                m = (n - pos) // NODE_LEN
                rec = buf[pos:pos + m * NODE_LEN].view(_NODE_DT)
                q, aw, dw = rec["q"], rec["a"], rec["d"]
                ok = self._block_ok(q, aw)
                if ok.all():
                    emit = m - self.holdback
                    if emit > 0:
                        self._release(q[:emit], aw[:emit], dw[:emit], out)
                        pos += emit * NODE_LEN
                    break                 # the held-back nodes are checked with the next bytes
                k = int(np.argmin(ok))
                emit = max(0, k - self.holdback)
                if emit:
                    self._release(q[:emit], aw[:emit], dw[:emit], out)
                self.stats.garbage_bytes += (k - emit) * NODE_LEN   # suspects before the break
                pos += k * NODE_LEN
                self._synced = False
                self._last_q6 = -1
                self.stats.resyncs += 1
                continue
            pos = self._search(buf, pos)
            if not self._synced:
                break
        self._pending = buf[pos:].copy()
        batch = _concat(out)
        self.stats.measurements += len(batch)
        return batch

    def _search(self, buf: np.ndarray, pos: int) -> int:
        """Find the next offset with ``lock_nodes`` good nodes; returns the new position."""
        span = NODE_LEN * self.lock_nodes
        n = buf.shape[0]
        if n - pos < span:
            return pos
        tail = buf[pos:]
        t = tail.shape[0]
        ok = np.zeros(t, dtype=bool)
        ok[:-2] = _node_ok(tail[:-2], tail[1:-1], tail[2:])
        ang = np.zeros(t, dtype=np.int32)
        ang[:-2] = _node_angle_q6(tail[1:-1], tail[2:])
        cont = np.zeros(t, dtype=bool)         # node at i continues into node at i + 5
        cont[:-NODE_LEN] = _continuous(ang[:-NODE_LEN], ang[NODE_LEN:], self.max_step_q6)
        width = t - span + 1
        cand = ok[:width].copy()
        for j in range(1, self.lock_nodes):
            cand &= ok[j * NODE_LEN: j * NODE_LEN + width]
            cand &= cont[(j - 1) * NODE_LEN: (j - 1) * NODE_LEN + width]
        hits = np.flatnonzero(cand)
        if hits.size == 0:
            drop = cand.shape[0]     # keep the tail that may still start a run
            self.stats.garbage_bytes += drop
            return pos + drop
        j = int(hits[0])
        window = NODE_LEN * self.phase_nodes
        if t - j < window + NODE_LEN:
            self.stats.garbage_bytes += j
            return pos + j           # decide the phase once enough bytes are here
        # Smooth real data parsed at a wrong byte phase can look well formed for a while
        # (slowly varying distance bytes read as angles), so of the five phases starting
        # at j..j+4 take the one with the longest run of well-formed nodes whose angles
        # INCREASE, as a sweep does, and lock at the start of that run.  (A run, not a
        # prefix: the true phase often starts with a node the junk overlaps.)
        d = np.mod(ang[NODE_LEN:] - ang[:-NODE_LEN], _Q6_FULL_TURN)
        rising = np.zeros(t, dtype=bool)
        rising[:-NODE_LEN] = (d > 0) & (d <= self.max_step_q6)
        good = ok & rising
        steps = np.arange(self.phase_nodes) * NODE_LEN
        runs = [_longest_run(good[j + ph + steps]) for ph in range(NODE_LEN)]
        ph = max(range(NODE_LEN), key=lambda k: runs[k][0])   # first phase on a tie
        best = j + ph + NODE_LEN * runs[ph][1]
        self.stats.garbage_bytes += best
        self._synced = True
        return pos + best


def _longest_run(flags: np.ndarray) -> tuple[int, int]:
    """(length, start) of the first longest run of True in ``flags``; (0, 0) if none."""
    f = np.concatenate(([False], flags.astype(bool), [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(f))
    if edges.size == 0:
        return 0, 0
    starts, ends = edges[0::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    return int(ends[k] - starts[k]), int(starts[k])


# --------------------------------------------------------------------------- express scan


def encode_capsule(start_angle_deg: float, dist_mm: np.ndarray,
                   dtheta_deg: np.ndarray | None = None, new_scan: bool = False) -> bytes:
    """One legacy express capsule of 32 samples.

    ``dtheta_deg`` (>= 0, < 8 degrees, 1/8 degree steps) is subtracted from the
    interpolated angle of each sample by the decoder.  Distances beyond
    :data:`MAX_DISTANCE_MM` or non-finite become 0 (no return).
    """
    d = np.asarray(dist_mm, dtype=np.float64)
    if d.shape != (CAPSULE_SAMPLES,):
        raise ProtocolError(f"a capsule holds {CAPSULE_SAMPLES} samples, got {d.shape}")
    th = np.zeros(CAPSULE_SAMPLES) if dtheta_deg is None else np.asarray(dtheta_deg, float)
    off_q3 = np.clip(np.round(np.nan_to_num(th) * 8.0), 0, 63).astype(np.uint16)
    ok = np.isfinite(d) & (d > 0) & (d <= MAX_DISTANCE_MM)
    dist = np.where(ok, np.round(np.where(ok, d, 0.0)), 0).astype(np.uint16)
    da = (dist << 2) | (off_q3 >> 4)             # distance_angle_k
    nib = off_q3 & 0xF
    cab = np.empty((16, 5), dtype=np.uint8)
    cab[:, 0] = da[0::2] & 0xFF
    cab[:, 1] = da[0::2] >> 8
    cab[:, 2] = da[1::2] & 0xFF
    cab[:, 3] = da[1::2] >> 8
    cab[:, 4] = (nib[0::2] | (nib[1::2] << 4)).astype(np.uint8)
    start_q6 = int(round(start_angle_deg * 64.0)) % _Q6_FULL_TURN
    word = start_q6 | (_EXP_SYNCBIT if new_scan else 0)
    body = struct.pack("<H", word) + cab.tobytes()
    c = checksum(body)
    return bytes(((_EXP_SYNC1 << 4) | (c & 0xF), (_EXP_SYNC2 << 4) | (c >> 4))) + body


def _capsule_ok(blk: np.ndarray) -> np.ndarray:
    """Per-row check of capsules (rows of 84 bytes): sync nibbles and checksum."""
    recv = (blk[:, 0] & 0xF) | ((blk[:, 1] & 0xF) << 4)
    calc = np.bitwise_xor.reduce(blk[:, 2:], axis=1)
    return ((blk[:, 0] >> 4) == _EXP_SYNC1) & ((blk[:, 1] >> 4) == _EXP_SYNC2) & (recv == calc)


def decode_capsule_pairs(caps: np.ndarray) -> NodeBatch:
    """Decode the samples of capsules 0..m-2 of ``caps`` (m x 84, consecutive, all valid).

    Capsule i is interpolated towards the start angle of capsule i + 1 (SDK algorithm,
    integer fixed point).  The start flag marks the first sample whose angle wrapped
    through 0 degrees.
    """
    if caps.shape[0] < 2:
        return NodeBatch.empty()
    rec = np.ascontiguousarray(caps).reshape(-1).view(_CAPSULE_DT)
    start_q8 = (rec["start"] & 0x7FFF).astype(np.int64) << 2
    diff_q8 = np.mod(start_q8[1:] - start_q8[:-1], 360 << 8)
    inc_q16 = (diff_q8 << 3)[:, None]                            # (m-1, 1)
    raw_q16 = (start_q8[:-1] << 8)[:, None] + _SAMPLE_INDEX * inc_q16   # (m-1, 32), unwrapped
    cab = rec["cab"][:-1]
    m1 = caps.shape[0] - 1
    da = np.empty((m1, CAPSULE_SAMPLES), dtype=np.int64)
    da[:, 0::2] = cab["d1"]
    da[:, 1::2] = cab["d2"]
    off = cab["off"]
    nib = np.empty((m1, CAPSULE_SAMPLES), dtype=np.int64)
    nib[:, 0::2] = off & 0xF
    nib[:, 1::2] = off >> 4
    off_q3 = nib | ((da & 0x3) << 4)
    angle_q6 = np.mod((raw_q16 - (off_q3 << 13)) >> 10, _Q6_FULL_TURN)
    turn = 360 << 16
    start = (raw_q16 // turn) > ((raw_q16 - inc_q16) // turn)
    dist = (da >> 2).astype(np.float32).ravel()
    quality = np.where(dist > 0, np.uint8(47), np.uint8(0))
    angle = angle_q6.astype(np.float32).ravel()
    angle *= np.float32(1 / 64)
    return NodeBatch(angle, dist, quality, start.ravel())


_CAPSULE_DT = np.dtype([("s1", "u1"), ("s2", "u1"), ("start", "<u2"),
                        ("cab", np.dtype([("d1", "<u2"), ("d2", "<u2"), ("off", "u1")]), (16,))])
_SAMPLE_INDEX = np.arange(CAPSULE_SAMPLES, dtype=np.int64)[None, :]
assert _CAPSULE_DT.itemsize == CAPSULE_LEN and _NODE_DT.itemsize == NODE_LEN


class CapsuleStreamDecoder:
    """Frames an express-scan byte stream into capsules and decodes them.

    Valid capsules are found by sync nibbles and checksum; after a bad one the decoder
    slides byte by byte to the next capsule that checks out, and forgets the cached
    previous capsule (its successor is unknown, so its samples cannot be placed).
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._pending = np.empty(0, np.uint8)
        self._prev: np.ndarray | None = None   # last valid capsule, awaiting its successor

    def reset(self) -> None:
        self._pending = np.empty(0, np.uint8)
        self._prev = None

    def feed(self, data: bytes) -> NodeBatch:
        self.stats.bytes_in += len(data)
        new = np.frombuffer(data, dtype=np.uint8)
        buf = np.concatenate((self._pending, new)) if self._pending.size else new
        out: list[NodeBatch] = []
        pos = 0
        n = buf.shape[0]
        while n - pos >= CAPSULE_LEN:
            m = (n - pos) // CAPSULE_LEN
            blk = buf[pos:pos + m * CAPSULE_LEN].reshape(m, CAPSULE_LEN)
            ok = _capsule_ok(blk)
            k = m if ok.all() else int(np.argmin(ok))
            if k:
                good = blk[:k]
                newscan = np.flatnonzero(good[:, 3] & 0x80)
                chain = good if self._prev is None else np.vstack((self._prev[None], good))
                if newscan.size:       # a capsule with S restarts the chain (encoder reset)
                    first = int(newscan[-1]) + (0 if self._prev is None else 1)
                    out.append(decode_capsule_pairs(chain[:first]))
                    chain = chain[first:]
                out.append(decode_capsule_pairs(chain))
                self._prev = chain[-1].copy()
                pos += k * CAPSULE_LEN
            if k < m:
                pos = self._skip_to_next(buf, pos)
        self._pending = buf[pos:].copy()
        batch = _concat([b for b in out if len(b)])
        self.stats.measurements += len(batch)
        return batch

    def _skip_to_next(self, buf: np.ndarray, pos: int) -> int:
        """Slide from a bad capsule at ``pos`` to the next one that checks out."""
        self._prev = None
        self.stats.resyncs += 1
        if (buf[pos] >> 4) == _EXP_SYNC1 and (buf[pos + 1] >> 4) == _EXP_SYNC2:
            self.stats.bad_checksums += 1
        n = buf.shape[0]
        hi = buf[pos + 1:n - 1] >> 4
        lo = buf[pos + 2:n] >> 4
        cands = np.flatnonzero((hi == _EXP_SYNC1) & (lo == _EXP_SYNC2)) + pos + 1
        for c in cands:
            c = int(c)
            if n - c < CAPSULE_LEN:
                self.stats.garbage_bytes += c - pos
                return c
            if _capsule_ok(buf[c:c + CAPSULE_LEN][None])[0]:
                self.stats.garbage_bytes += c - pos
                return c
        keep = max(pos + 1, n - 1)
        self.stats.garbage_bytes += keep - pos
        return keep


def angle_cw_deg_to_ccw_rad(angle_deg: np.ndarray) -> np.ndarray:
    """Device clockwise degrees -> counter-clockwise radians in [0, 2 pi)."""
    a = np.mod(-np.asarray(angle_deg, dtype=np.float32) * np.float32(math.pi / 180),
               np.float32(2 * math.pi))
    return a.astype(np.float32, copy=False)


def angle_ccw_rad_to_cw_deg(angle_rad: np.ndarray) -> np.ndarray:
    """Counter-clockwise radians -> device clockwise degrees in [0, 360)."""
    return np.mod(-np.degrees(np.asarray(angle_rad, dtype=np.float64)), 360.0)
