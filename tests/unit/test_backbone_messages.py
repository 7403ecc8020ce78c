"""Every schema round-trips; every schema rejects corrupted payloads with a clear reason."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zenav import messages as m


def samples() -> dict[str, m.Message]:
    """One valid, non-trivial instance of every registered message type."""
    n = 361
    ang = np.linspace(-math.pi / 2, math.pi / 2, n, dtype=np.float32)
    cells = np.full((40, 50), -1, np.int8)
    cells[10:20, 5:30] = 100
    cells[:5] = 0
    out = [
        m.Scan(seq=3, angles=ang, ranges=np.linspace(0.2, 20, n, dtype=np.float32),
               intensities=np.full(n, 47, np.float32), range_min=0.15, range_max=25.0),
        m.VehicleState(seq=1, armed=True, mode="GUIDED", landed="in_air", position=(1.0, -2.0, 1.8),
                       velocity=(0.5, 0.1, 0.0), yaw=0.3, battery_v=24.1, battery_pct=87.0,
                       gps_ok=True, ekf_ok=True, autopilot="ardupilot", fc_link="up",
                       ground_link="up", statustext="EKF3 IMU0 is using GPS"),
        m.Setpoint(seq=9, velocity=(1.0, 0.2, 0.0), yaw_rate=0.1, ttl_s=0.3, mode="avoid",
                   reason="obstacle 2.1 m at 10 deg"),
        m.Progress(seq=9, mode="follow", stalled_s=3.5),
        m.Pose(seq=4, x=1.5, y=-0.5, yaw=-3.0, covariance=np.eye(3) * 0.01, quality=0.93,
               scan_stamp=1700000000.0),
        m.LocalTarget(seq=1766361600123, active=True, position=(10.0, 0.0, 1.8)),
        m.SlamCorrection(seq=2, loop_closures=5, keyframes=120, shift_m=0.84, newest_shift_m=0.31,
                         region=(-3.0, 1.0, 12.5, 9.0), map_seq=41,
                         trajectory=np.array([[0.0, 0.0, 0.1], [0.2, 0.0, 0.1]], dtype=np.float32)),
        m.Grid(seq=7, resolution=0.05, origin=(-10.0, -12.5), cells=cells),
        m.GridDelta(seq=8, base_seq=7, epoch=1700000000123, resolution=0.05, tile=32,
                    tiles=[(0, 0, cells[:32, :32]), (-3, 2, cells[8:40, 18:50])]),
        m.MapTiles(seq=8, epoch=1700000000123, resolution=0.05, tile=32, part=1, parts=3,
                   tiles=[(-1, -1, cells[:32, :32]), (4, -7, cells[8:40, 18:50])]),
        m.Goal(goal_id=2, x=15.0, y=0.5, z=1.8),
        m.Path(seq=5, goal_id=2, points=np.array([[0, 0], [5, 2.5], [15, 0.5]], float),
               z=1.8, planner="modified_rrt_star_smart", cost_m=16.4),
        m.PlanStatus(goal_id=2, state="refused", reason="goal inside an obstacle (inflated)"),
        m.Command(action="takeoff", altitude=2.0),
        m.CommandReply(action="arm", success=False, reason="denied: PreArm: EKF not ready"),
        m.Histogram(alpha=math.radians(5), magnitudes=np.arange(72, dtype=np.float32),
                    blocked=(np.arange(72) % 7 == 0).astype(np.uint8), chosen=0.2, target=0.0,
                    threshold_low=2.0, threshold_high=4.0),
        m.Health(service="lidar", host="onboard", pid=4242, uptime_s=12.5,
                 counters={"rx_invalid.fc/state": 2, "published": 120}, detail="source sim"),
        m.SimTruth(sim_time=12.3, position=(3.0, 1.0, 1.8), velocity=(1.0, 0.0, 0.0), yaw=0.1,
                   clearance_m=2.5, realtime_factor=1.0),
        m.SimEvent(kind="collision", sim_time=4.2, position=(7.0, 0.0, 1.5), detail="truck"),
    ]
    return {s.TYPE: s for s in out}


def test_samples_cover_every_schema():
    assert set(samples()) == set(m.REGISTRY)


def _eq(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_eq(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("type_name", sorted(m.REGISTRY))
def test_round_trip(type_name):
    msg = samples()[type_name]
    back = m.decode(msg.encode(), type(msg))
    assert type(back) is type(msg)
    for f in msg._specs:
        assert _eq(np.asarray(getattr(msg, f)) if isinstance(getattr(msg, f), np.ndarray)
                   else getattr(msg, f), getattr(back, f)), f
    assert m.decode_any(msg.encode()).TYPE == type_name


def test_arrays_decode_without_copy():
    data = samples()["scan"].encode()
    scan = m.decode(data, m.Scan)
    assert not scan.ranges.flags.writeable          # a view on the payload, not a copy
    assert not scan.ranges.flags.owndata
    assert scan.ranges.dtype == np.dtype("<f4")


def _body(msg: m.Message) -> dict:
    return msgpack.unpackb(msg.encode(), raw=False)


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _reason(data: bytes, cls) -> str:
    with pytest.raises(m.MessageError) as ei:
        m.decode(data, cls)
    return str(ei.value)


@pytest.mark.parametrize("type_name", sorted(m.REGISTRY))
def test_structural_corruption_is_refused_with_reason(type_name):
    msg = samples()[type_name]
    cls = type(msg)
    body = _body(msg)
    assert "version" in _reason(_pack({**body, "v": 99}), cls)
    assert "expected" in _reason(_pack({**body, "_t": "nope"}), cls)
    assert "unknown field" in _reason(_pack({**body, "bogus": 1}), cls)
    assert "missing field" in _reason(_pack({k: v for k, v in body.items() if k != "stamp"}), cls)
    assert "stamp" in _reason(_pack({**body, "stamp": float("nan")}), cls)
    assert "stamp" in _reason(_pack({**body, "stamp": "yesterday"}), cls)
    assert "not msgpack" in _reason(b"\xc1\xff\x00", cls)
    assert "not a map" in _reason(_pack([1, 2, 3]), cls)
    # every field, replaced by something of the wrong type, is named in the reason
    for name in msg._specs:
        bad = {"__wrong__": 1} if not isinstance(body[name], dict) else "wrong"
        assert f"{type_name}.{name}" in _reason(_pack({**body, name: bad}), cls)


def test_array_corruption_reasons():
    body = _body(samples()["scan"])
    r = body["ranges"]
    assert "dtype" in _reason(_pack({**body, "ranges": {**r, "dtype": ">f4"}}), m.Scan)
    assert "bytes" in _reason(_pack({**body, "ranges": {**r, "data": r["data"][:-4]}}), m.Scan)
    assert "shape" in _reason(_pack({**body, "ranges": {**r, "shape": [-1]}}), m.Scan)
    nan = np.frombuffer(r["data"], "<f4").copy()
    nan[5] = np.nan
    assert "non-finite" in _reason(_pack({**body, "ranges": {**r, "data": nan.tobytes()}}), m.Scan)
    neg = nan.copy()
    neg[5] = -1
    assert "below minimum" in _reason(_pack({**body, "ranges": {**r, "data": neg.tobytes()}}), m.Scan)
    short = np.zeros(10, "<f4")
    short_r = {"dtype": "<f4", "shape": [10], "data": short.tobytes()}
    assert "lengths differ" in _reason(_pack({**body, "ranges": short_r}), m.Scan)
    big = {"dtype": "<f4", "shape": [100000], "data": bytes(400000)}
    assert "exceed" in _reason(_pack({**body, "ranges": big, "angles": big}), m.Scan)


def test_a_scan_with_no_return_at_all_travels_and_only_inf_marks_a_no_return():
    """+inf is a beam with no return within range_max; a scan of nothing else is valid.  NaN
    and -inf are refused with the field and index named; JSON shows a no-return as null."""
    import json
    ang = np.linspace(0, 2 * math.pi, 1600, endpoint=False, dtype=np.float32)
    empty = m.Scan(angles=ang, ranges=np.full(1600, np.inf, np.float32), range_min=0.15, range_max=16.383)
    back = m.decode(empty.encode(), m.Scan)
    assert back.no_return.all() and back.range_max == pytest.approx(16.383)
    assert json.loads(json.dumps(back.to_jsonable(), allow_nan=False))["ranges"][:2] == [None, None]
    body = _body(empty)
    r = body["ranges"]
    for bad in (np.nan, -np.inf):
        v = np.full(1600, np.inf, "<f4")
        v[7] = bad
        why = _reason(_pack({**body, "ranges": {**r, "data": v.tobytes()}}), m.Scan)
        assert "scan.ranges" in why and "index 7" in why and "only +inf" in why
    assert "range_max > 0" in _reason(_pack({**body, "range_min": 0.0, "range_max": 0.0}), m.Scan)
    far = np.full(1600, np.inf, "<f4")
    far[3] = 2000.0                                   # a finite value is still range-checked
    assert "above maximum" in _reason(_pack({**body, "ranges": {**r, "data": far.tobytes()}}), m.Scan)


def test_value_range_and_cross_field_reasons():
    sp = _body(samples()["setpoint"])
    assert "above maximum" in _reason(_pack({**sp, "velocity": [99.0, 0, 0]}), m.Setpoint)
    assert "not one of" in _reason(_pack({**sp, "mode": "warp"}), m.Setpoint)
    cmd = _body(m.Command(action="takeoff", altitude=2.0))
    assert "altitude" in _reason(_pack({**cmd, "altitude": None}), m.Command)
    sc = _body(samples()["slam_correction"])
    assert "min > max" in _reason(_pack({**sc, "region": [5.0, 0.0, 1.0, 2.0]}), m.SlamCorrection)
    grid = _body(samples()["grid"])
    cells = np.frombuffer(grid["cells"]["data"], np.int8).copy()
    cells[0] = 101
    assert "above maximum" in _reason(
        _pack({**grid, "cells": {**grid["cells"], "data": cells.tobytes()}}), m.Grid)


def test_grid_delta_refuses_bombs_and_bad_tiles():
    body = _body(samples()["grid_delta"])
    import zlib
    bomb = zlib.compress(bytes(10_000_000))
    tiles = [{"ix": 0, "iy": 0, "h": 32, "w": 32, "data": bomb}]
    assert "expected 1024" in _reason(_pack({**body, "tiles": tiles}), m.GridDelta)
    tiles = [{"ix": 0, "iy": 0, "h": 32, "w": 32, "data": b"not zlib"}]
    assert "corrupt" in _reason(_pack({**body, "tiles": tiles}), m.GridDelta)
    ok = zlib.compress(bytes(32 * 32))
    small = zlib.compress(bytes(16 * 32))
    tiles = [{"ix": 5, "iy": 0, "h": 16, "w": 32, "data": small}]
    assert "expected 32x32" in _reason(_pack({**body, "tiles": tiles}), m.GridDelta)
    tiles = [{"ix": 5, "iy": -2, "h": 32, "w": 32, "data": ok}] * 2
    assert "twice" in _reason(_pack({**body, "tiles": tiles}), m.GridDelta)
    tiles = [{"ix": 10**8, "iy": 0, "h": 32, "w": 32, "data": ok}]
    assert "beyond" in _reason(_pack({**body, "tiles": tiles}), m.GridDelta)
    assert "not before" in _reason(_pack({**body, "base_seq": body["seq"]}), m.GridDelta)
    # a tile map of 65536 tiles of 256 x 256 cells would expand to 4 GB: bounded per message
    big = zlib.compress(bytes(256 * 256))
    tiles = [{"ix": i, "iy": 0, "h": 256, "w": 256, "data": big} for i in range(1100)]
    assert "cells in one message" in _reason(_pack({**body, "tile": 256, "tiles": tiles}), m.GridDelta)
    parts = _body(samples()["map_tiles"])
    assert "part 3 of 3" in _reason(_pack({**parts, "part": 3}), m.MapTiles)
    old = {**body, "v": 1}                      # the dense-frame deltas of before: refused, named
    assert "schema version 1" in _reason(_pack(old), m.GridDelta)


def test_precompressed_tiles_encode_like_arrays():
    import zlib
    cells = np.arange(32 * 32).reshape(32, 32).astype(np.int8) % 101
    packed = m.PackedCells(32, 32, zlib.compress(cells.tobytes(), 6))
    a = m.GridDelta(seq=2, base_seq=1, epoch=5, resolution=0.05, tile=32, tiles=[(-4, 9, packed)])
    b = m.GridDelta(seq=2, base_seq=1, epoch=5, resolution=0.05, tile=32, tiles=[(-4, 9, cells)])
    da, db = m.decode(a.encode(), m.GridDelta), m.decode(b.encode(), m.GridDelta)
    assert da.tiles[0][:2] == (-4, 9) and np.array_equal(da.tiles[0][2], db.tiles[0][2])
    with pytest.raises(m.MessageError, match="expected 32x32"):
        m.GridDelta(seq=2, base_seq=1, epoch=5, resolution=0.05, tile=32,
                    tiles=[(0, 0, m.PackedCells(16, 32, zlib.compress(bytes(512))))]).encode()


def test_encoder_refuses_what_a_receiver_would_refuse():
    with pytest.raises(m.MessageError, match="not finite"):
        m.Setpoint(velocity=(math.nan, 0.0, 0.0)).encode()
    with pytest.raises(m.MessageError, match="goto needs a target"):
        m.Command(action="goto").encode()
    with pytest.raises(m.MessageError, match="lengths differ"):
        m.Scan(angles=np.zeros(3), ranges=np.zeros(4)).encode()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=512))
def test_random_bytes_only_ever_raise_message_error(data):
    for cls in m.REGISTRY.values():
        try:
            m.decode(data, cls)
        except m.MessageError:
            pass


_msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=64),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=20)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(type_name=st.sampled_from(sorted(m.REGISTRY)), field=st.integers(0, 50), value=_msgpack_values)
def test_random_field_values_only_ever_raise_message_error(type_name, field, value):
    msg = samples()[type_name]
    body = _body(msg)
    names = sorted(msg._specs)
    body[names[field % len(names)]] = value
    try:
        back = m.decode(_pack(body), type(msg))
    except m.MessageError:
        return
    back.encode()       # whatever was accepted is a valid message


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(type_name=st.sampled_from(sorted(m.REGISTRY)), flips=st.lists(
    st.tuples(st.integers(0, 10**6), st.integers(1, 255)), min_size=1, max_size=4))
def test_bit_flipped_payloads_decode_valid_or_raise_message_error(type_name, flips):
    data = bytearray(samples()[type_name].encode())
    for pos, x in flips:
        data[pos % len(data)] ^= x
    try:
        back = m.decode(bytes(data), m.REGISTRY[type_name])
    except m.MessageError:
        return
    back.encode()
