"""RPLidar protocol: packets, descriptors, node and capsule codecs, stream resync."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from zenav.services.lidar import rplidar_protocol as p


def test_requests_match_the_documented_bytes() -> None:
    assert p.encode_request(p.Cmd.SCAN) == bytes.fromhex("a520")
    assert p.encode_request(p.Cmd.STOP) == bytes.fromhex("a525")
    # SET_MOTOR_PWM 660 = 0x0294; checksum = a5 ^ f0 ^ 02 ^ 94 ^ 02
    assert p.encode_request(p.Cmd.SET_MOTOR_PWM, p.motor_pwm_payload(660)) == \
        bytes([0xA5, 0xF0, 0x02, 0x94, 0x02, 0xA5 ^ 0xF0 ^ 0x02 ^ 0x94 ^ 0x02])
    express = p.encode_request(p.Cmd.EXPRESS_SCAN, p.express_scan_payload())
    assert express[:3] == bytes.fromhex("a58205") and len(express) == 9
    with pytest.raises(p.ProtocolError):
        p.encode_request(p.Cmd.SCAN, b"x")
    with pytest.raises(p.ProtocolError):
        p.motor_pwm_payload(2000)


def test_descriptors_match_the_documented_bytes() -> None:
    d = p.SCAN_DESCRIPTOR
    assert p.encode_descriptor(d.length, d.send_mode, d.data_type) == bytes.fromhex("a55a0500004081")
    d = p.INFO_DESCRIPTOR
    raw = p.encode_descriptor(d.length, d.send_mode, d.data_type)
    assert raw == bytes.fromhex("a55a1400000004")
    assert p.decode_descriptor(raw) == d
    with pytest.raises(p.ProtocolError):
        p.decode_descriptor(b"\x00" * 7)
    with pytest.raises(p.ProtocolError):
        p.decode_descriptor(raw[:5])


def test_info_health_samplerate_round_trip() -> None:
    info = p.DeviceInfo(0x18, 1, 29, 7, bytes(range(16)))
    raw = p.encode_info(info)
    assert len(raw) == p.INFO_LEN and raw[1] == 29 and raw[2] == 1   # minor, then major
    back = p.decode_info(raw)
    assert back == info and back.model_family == "A1" and back.serial_hex.startswith("000102")
    h = p.decode_health(p.encode_health(p.DeviceHealth(2, 0x8001)))
    assert h.status_name == "ERROR" and h.error_code == 0x8001
    assert p.decode_samplerate(p.encode_samplerate(p.SampleRate(500, 250))) == p.SampleRate(500, 250)


def test_request_parser_skips_noise_and_bad_checksums() -> None:
    parser = p.RequestParser()
    good = p.encode_request(p.Cmd.SET_MOTOR_PWM, p.motor_pwm_payload(600))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    reqs = parser.feed(b"\x00\x13" + bytes(bad) + p.encode_request(p.Cmd.GET_HEALTH) + good[:3])
    reqs += parser.feed(good[3:])
    assert [r.cmd for r in reqs] == [p.Cmd.GET_HEALTH, p.Cmd.SET_MOTOR_PWM]
    assert reqs[1].payload == p.motor_pwm_payload(600)
    assert parser.bad_checksums == 1 and parser.skipped_bytes >= 2


def _revolution(n: int = 720) -> tuple[np.ndarray, np.ndarray]:
    angles = np.arange(n) * (360.0 / n)
    dist = 500.0 + 4000.0 * (1 + np.sin(np.radians(angles) * 3))
    return angles, dist


def test_nodes_round_trip_within_quantisation() -> None:
    a, d = _revolution()
    start = np.zeros(a.size, bool)
    start[0] = True
    raw = p.encode_nodes(a, d, np.full(a.size, 30), start)
    out = p.decode_nodes(raw)
    assert np.abs(out.angle_deg - a).max() <= 1 / 128 + 1e-6
    assert np.abs(out.dist_mm - d).max() <= 0.125 + 1e-3
    assert out.start.tolist() == start.tolist() and (out.quality == 30).all()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 359.98), st.floats(0, 16383), st.integers(0, 63),
                          st.booleans()), min_size=1, max_size=50))
def test_nodes_round_trip_property(nodes: list[tuple[float, float, int, bool]]) -> None:
    a, d, q, s = (np.array(c) for c in zip(*nodes))
    out = p.decode_nodes(p.encode_nodes(a, d, q, s))
    assert len(out) == len(nodes)
    assert np.allclose(out.dist_mm, np.round(d * 4) / 4)
    assert (out.quality == q).all() and (out.start == s).all()


def test_out_of_range_distances_encode_as_no_return() -> None:
    raw = p.encode_nodes(np.zeros(3), np.array([np.nan, 20000.0, -1.0]), np.zeros(3), np.zeros(3))
    assert (p.decode_nodes(raw).dist_mm == 0).all()


def test_node_stream_resyncs_after_garbage_and_truncation() -> None:
    a, d = _revolution(400)
    start = np.zeros(a.size, bool)
    raw = p.encode_nodes(a, d, np.full(a.size, 20), start)
    rng = np.random.default_rng(1)
    junk = bytes(rng.integers(0, 256, 37, dtype=np.uint8))
    stream = raw[:1000] + junk + raw[1003:2000] + raw[2002:]   # garbage, two cut nodes
    dec = p.NodeStreamDecoder()
    out = p.NodeBatch(*(np.concatenate(c) for c in zip(*[
        dec.feed(stream[i:i + 97]) for i in range(0, len(stream), 97)])))
    assert len(out) >= 400 - 12
    assert dec.stats.resyncs >= 1 and dec.stats.garbage_bytes >= 3
    # whatever survived matches the true geometry except a handful of bogus nodes
    idx = np.clip(np.round(out.angle_deg / (360 / 400)).astype(int), 0, 399)
    assert np.mean(np.abs(out.dist_mm - d[idx]) < 1.0) > 0.97


def test_node_stream_survives_pure_garbage() -> None:
    dec = p.NodeStreamDecoder()
    rng = np.random.default_rng(2)
    for _ in range(20):
        dec.feed(bytes(rng.integers(0, 256, 333, dtype=np.uint8)))
    assert dec.stats.bytes_in == 20 * 333


def _capsule_stream(n_caps: int) -> tuple[bytes, np.ndarray, np.ndarray]:
    n = n_caps * p.CAPSULE_SAMPLES
    angles = np.arange(n + p.CAPSULE_SAMPLES) * (360.0 / n) % 360.0
    dist = np.round(300 + 10 * np.arange(n + p.CAPSULE_SAMPLES) % 9000).astype(float)
    caps = b"".join(p.encode_capsule(angles[i * 32], dist[i * 32:(i + 1) * 32], new_scan=i == 0)
                    for i in range(n_caps + 1))
    return caps, angles[:n], dist[:n]


def test_capsules_decode_like_the_sdk() -> None:
    caps, a, d = _capsule_stream(50)
    dec = p.CapsuleStreamDecoder()
    out = dec.feed(caps)
    assert len(out) == a.size              # the last capsule waits for its successor
    err = np.abs((out.angle_deg - a + 180) % 360 - 180)
    assert err.max() < 0.05
    assert np.array_equal(out.dist_mm, d.astype(np.float32))
    assert out.start.sum() == 1 and bool(out.start[0])    # the sample at 0 deg opens a turn


def test_capsule_offsets_shift_angles() -> None:
    d = np.full(32, 1000.0)
    caps = p.encode_capsule(10.0, d, dtheta_deg=np.full(32, 1.0)) + p.encode_capsule(42.0, d)
    out = p.CapsuleStreamDecoder().feed(caps)
    expected = 10.0 + np.arange(32) * 1.0 - 1.0
    assert np.abs(out.angle_deg - expected).max() < 0.05


def test_capsule_stream_resyncs_on_bad_checksum_and_garbage() -> None:
    caps, a, _ = _capsule_stream(40)
    bad = bytearray(caps)
    bad[84 * 10 + 20] ^= 0x55                                 # corrupt capsule 10
    stream = bytes(bad[:84 * 20]) + b"\xa5\x5a\x13" + bytes(bad[84 * 20:])
    dec = p.CapsuleStreamDecoder()
    out = p.NodeBatch(*(np.concatenate(c) for c in zip(*[
        dec.feed(stream[i:i + 200]) for i in range(0, len(stream), 200)])))
    assert dec.stats.bad_checksums >= 1 and dec.stats.resyncs >= 2
    # capsules 9 and 10 lost (10 bad, 9 has no valid successor); 19 lost before the junk
    assert a.size - 4 * 32 <= len(out) < a.size


def test_angle_conversions_are_inverse_and_clockwise() -> None:
    cw = np.array([0.0, 90.0, 180.0, 270.0])
    ccw = p.angle_cw_deg_to_ccw_rad(cw)
    assert np.allclose(ccw, [0, 1.5 * np.pi, np.pi, 0.5 * np.pi], atol=1e-6)
    assert np.allclose(p.angle_ccw_rad_to_cw_deg(ccw), cw, atol=1e-4)
    assert ((ccw >= 0) & (ccw < 2 * np.pi)).all()


def test_request_parser_expires_a_request_swallowed_by_noise() -> None:
    parser = p.RequestParser()
    # noise "A5 F0 40" claims a 64-byte payload and swallows the real GET_HEALTH after it
    assert parser.feed(b"\xa5\xf0\x40" + p.encode_request(p.Cmd.GET_HEALTH)) == []
    assert parser.pending > 0
    assert [r.cmd for r in parser.expire()] == [p.Cmd.GET_HEALTH]
    assert parser.pending == 0 and parser.expire() == []


@settings(max_examples=80, deadline=None)
@given(st.binary(min_size=0, max_size=3000), st.integers(1, 700), st.booleans())
def test_decoders_never_raise_on_arbitrary_bytes(data: bytes, chunk: int, express: bool) -> None:
    dec = p.CapsuleStreamDecoder() if express else p.NodeStreamDecoder()
    total = 0
    for i in range(0, len(data), chunk):
        out = dec.feed(data[i:i + chunk])
        total += len(out)
        assert ((out.angle_deg >= 0) & (out.angle_deg < 360)).all()
        assert (out.dist_mm >= 0).all() and (out.dist_mm <= 16384).all()
    assert dec.stats.bytes_in == len(data) and dec.stats.measurements == total


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 7999), st.binary(min_size=1, max_size=12)),
                max_size=4), st.integers(50, 2000))
# five junk bytes inside a node, themselves shaped like one: the stream keeps its phase and
# two well-formed but wrong nodes pass (the standard node has no checksum to catch them)
@example(cuts=[(122, b"\x00\x00\x00\x01\x01")], chunk=50)
# a resync whose true phase starts on a node the junk overlaps; once locked on a wrong
# phase whose angles fell steadily for six nodes
@example(cuts=[(1291, b"5E\xab"), (5623, b"\xf7I\x81\xfb\xd8\xea\\")], chunk=1376)
# junk 70 bytes before the end: the phase is settled by the next sweep's nodes
@example(cuts=[(7930, b"\x88DI\xc2:\xfb\xcf\xe0\xa3\xbe\x04")], chunk=866)
def test_node_stream_keeps_real_nodes_through_random_insertions(
        cuts: list[tuple[int, bytes]], chunk: int) -> None:
    a, d = _revolution(1600)
    sweep = p.encode_nodes(a, d, np.full(a.size, 20), np.zeros(a.size, bool))
    raw = bytearray(sweep)
    for pos, junk in sorted(cuts, reverse=True):
        raw[pos:pos] = junk
    # the next sweep's first nodes follow, so a resync near the end can settle its phase
    dec = p.NodeStreamDecoder()
    raw += sweep[:p.NODE_LEN * (dec.phase_nodes + 8)]
    parts = [dec.feed(bytes(raw[i:i + chunk])) for i in range(0, len(raw), chunk)]
    out = p.NodeBatch(*(np.concatenate(c) for c in zip(*parts)))
    # every insertion costs at most a few nodes, and nothing decoded is far off the truth
    assert len(out) >= 1600 - 2 - 8 * len(cuts)
    idx = np.clip(np.round(out.angle_deg / (360 / 1600)).astype(int), 0, 1599)
    assert np.count_nonzero(np.abs(out.dist_mm - d[idx]) >= 1.0) <= 2 * len(cuts)
