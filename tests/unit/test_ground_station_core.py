"""Ground station cores: page request validation, token policy, per-vehicle view, map deltas."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav import messages as m
from zenav import settings as zsettings
from zenav.config import ConfigError
from zenav.services.ground_station import auth
from zenav.services.ground_station import protocol as proto
from zenav.services.ground_station.settings import GroundStationSettings
from zenav.services.ground_station.view import (
    MAX_SCAN_POINTS,
    Outbox,
    VehicleView,
    full_map_events,
    rle_cells,
    scan_points,
    unrle_cells,
)

# ------------------------------------------------------------------------------ protocol


def test_valid_requests_parse() -> None:
    assert proto.parse_request('{"op":"select","vehicle":"uav2"}') == proto.Select("uav2")
    assert proto.parse_request('{"op":"goal","id":3,"x":1.5,"y":-2}') == proto.GoalReq(3, 1.5, -2.0, None)
    assert proto.parse_request('{"op":"goal","id":3,"x":1,"y":2,"z":3}').z == 3.0
    assert proto.parse_request('{"op":"command","id":1,"action":"takeoff","altitude":2.5}') == \
        proto.CommandReq(1, "takeoff", 2.5)
    for a in ("arm", "land", "hold", "resume"):
        assert proto.parse_request(json.dumps({"op": "command", "id": 2, "action": a})).action == a
    assert proto.parse_request('{"op":"map_full"}') == proto.MapFull()
    assert proto.parse_request('{"op":"ping","id":0}') == proto.Ping(0)


@pytest.mark.parametrize("frame, why", [
    ("not json", "not JSON"),
    ("[1,2]", "JSON object"),
    ('{"op":"fly"}', "unknown op"),
    ('{"op":"goal","id":1,"x":1}', "missing y"),
    ('{"op":"goal","id":1,"x":1,"y":2,"evil":1}', "unknown field"),
    ('{"op":"goal","id":1,"x":NaN,"y":2}', "not JSON"),
    ('{"op":"goal","id":1,"x":Infinity,"y":2}', "not JSON"),
    ('{"op":"goal","id":1,"x":1e300,"y":2}', "outside"),
    ('{"op":"goal","id":1,"x":"3","y":2}', "must be a number"),
    ('{"op":"goal","id":1,"x":true,"y":2}', "must be a number"),
    ('{"op":"goal","id":-1,"x":1,"y":2}', "id must be"),
    ('{"op":"goal","id":1,"x":1,"y":2,"z":-5}', "outside"),
    ('{"op":"command","id":1,"action":"disarm"}', "is not one of"),
    ('{"op":"command","id":1,"action":"goto"}', "is not one of"),
    ('{"op":"command","id":1,"action":"takeoff"}', "needs an altitude"),
    ('{"op":"command","id":1,"action":"land","altitude":3}', "takes no altitude"),
    ('{"op":"command","id":1,"action":"takeoff","altitude":999}', "outside"),
    ('{"op":"select","vehicle":"uav1/**"}', "invalid vehicle name"),
    ('{"op":"select","vehicle":5}', "invalid vehicle name"),
])
def test_bad_requests_are_refused_with_a_reason(frame: str, why: str) -> None:
    with pytest.raises(proto.ProtocolError, match=why):
        proto.parse_request(frame)


def test_refusal_keeps_the_request_id_and_size_limits() -> None:
    with pytest.raises(proto.ProtocolError) as ei:
        proto.parse_request('{"op":"command","id":42,"action":"selfdestruct"}')
    assert ei.value.req_id == 42
    with pytest.raises(proto.ProtocolError, match="exceeds"):
        proto.parse_request('{"op":"ping","id":1,"pad":"' + "x" * proto.MAX_FRAME + '"}')
    with pytest.raises(proto.ProtocolError, match="binary"):
        proto.parse_request(b'{"op":"ping","id":1}')
    with pytest.raises(proto.ProtocolError, match="not JSON"):
        proto.parse_request("[" * 4000)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=300), st.dictionaries(
    st.sampled_from(["op", "id", "x", "y", "z", "action", "altitude", "vehicle", "q"]),
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True),
              st.text(max_size=20), st.sampled_from(["goal", "command", "select", "takeoff", "land"])),
    max_size=6).map(lambda d: json.dumps(d))))
def test_any_frame_parses_or_raises_protocol_error(frame: str) -> None:
    try:
        req = proto.parse_request(frame)
    except proto.ProtocolError:
        return
    if isinstance(req, proto.GoalReq):
        assert math.isfinite(req.x) and math.isfinite(req.y)
        proto.to_goal(req, 1, 1.8).encode()           # always a valid zenav message
    if isinstance(req, proto.CommandReq):
        proto.to_command(req, 5.0).encode()


# ------------------------------------------------------------------------------ auth


def test_bind_policy() -> None:
    assert auth.check_bind("127.0.0.1", None) is None
    assert auth.check_bind("127.0.0.1", "a" * 20) == "a" * 20
    for host in ("0.0.0.0", "192.168.1.10", "127.0.0.2", "::"):
        with pytest.raises(auth.AuthError, match="token"):
            auth.check_bind(host, None)
        with pytest.raises(auth.AuthError, match="token"):
            auth.check_bind(host, "  ")
    with pytest.raises(auth.AuthError, match="at least"):
        auth.check_bind("0.0.0.0", "short")
    assert auth.check_bind("0.0.0.0", auth.new_token())


def test_the_bind_policy_is_checked_when_the_settings_load() -> None:
    """Before the bus opens: a non-loopback host without a token (or with a short one) is a
    configuration error naming the key; a token file is read, and checked, at start."""
    def load(**table):
        return zsettings.load(GroundStationSettings, table, "services.ground_station")

    assert load().host == "127.0.0.1" and load().token == ""
    with pytest.raises(ConfigError, match=r"services\.ground_station\.token.*0\.0\.0\.0"):
        load(host="0.0.0.0")
    with pytest.raises(ConfigError, match="at least 16"):
        load(token="short")
    with pytest.raises(ConfigError, match="at least 16"):
        load(host="0.0.0.0", token="short", token_file="gs.token")      # the inline token wins
    assert load(host="0.0.0.0", token="a" * 16).token == "a" * 16
    assert load(host="0.0.0.0", token_file="gs.token").token_file == "gs.token"
    assert load(vehicles=["uav1", "uav-2"]).vehicles == ("uav1", "uav-2")
    with pytest.raises(ConfigError, match="vehicle name"):
        load(vehicles=["uav1", "bad/name"])
    with pytest.raises(ConfigError, match="command_timeout_s"):
        load(command_timeout_s=0.0)           # a Command could not carry it


def test_token_and_origin_checks() -> None:
    tok = "s3cret-token-0123456789"
    assert auth.token_ok(None, [])
    assert not auth.token_ok(tok, [])
    assert not auth.token_ok(tok, ["wrong", tok[:-1]])
    assert auth.token_ok(tok, ["wrong", tok])
    assert auth.token_ok(tok, auth.presented_tokens({}, {auth.COOKIE: tok}, {}))
    assert auth.token_ok(tok, auth.presented_tokens({}, {}, {"Authorization": f"Bearer {tok}"}))
    assert auth.token_ok(tok, auth.presented_tokens({"token": tok}, {}, {}))
    assert not auth.token_ok(tok, ["\udcff" * 5])
    assert auth.origin_ok(None, "127.0.0.1:8080")
    assert auth.origin_ok("http://127.0.0.1:8080", "127.0.0.1:8080")
    assert not auth.origin_ok("http://evil.example", "127.0.0.1:8080")
    assert not auth.origin_ok("null", "127.0.0.1:8080")


# ------------------------------------------------------------------------------ map state


def _delta(seq: int, base: int, tiles=(), tile: int = 2, epoch: int = 1) -> m.GridDelta:
    d = m.GridDelta(seq=seq, base_seq=base, epoch=epoch, resolution=0.5, tile=tile, tiles=list(tiles))
    return m.decode(d.encode(), m.GridDelta)


def test_tiles_travel_to_the_page_run_length_encoded() -> None:
    rng = np.random.default_rng(1)
    for cells in (np.full((64, 64), -1, np.int8), np.zeros((64, 64), np.int8),
                  rng.integers(-1, 101, (64, 64)).astype(np.int8),
                  np.repeat(np.array([-1, 0, 100, 37], np.int8), 1024).reshape(64, 64)):
        text = rle_cells(cells)
        assert np.array_equal(unrle_cells(text, cells.size), cells.ravel())
    assert len(rle_cells(np.zeros((64, 64), np.int8))) < 50      # a uniform tile is tiny


def test_map_deltas_and_gaps_reach_the_page_as_tiles() -> None:
    v = VehicleView("uav1")
    occ = np.full((2, 2), 100, np.int8)
    (ev,) = v.on_message(_delta(1, 0, tiles=[(1, 0, occ), (-3, -2, occ * 0)]))
    assert ev["kind"] == "delta" and ev["seq"] == 1 and ev["base_seq"] == 0 and ev["epoch"] == 1
    assert sorted(t[:2] for t in ev["tiles"]) == [[-3, -2], [1, 0]]
    assert v.map.ready and (v.map.tiles[(1, 0)] == 100).all()
    assert v.on_message(_delta(1, 0, tiles=[(1, 0, occ)])) == []        # repeated: nothing
    assert v.on_message(_delta(5, 4, tiles=[(0, 0, occ)])) == []        # gap: nothing ...
    assert v.map.needs_full and v.map.gaps == 1                        # ... and a full map asked
    # the full map arrives in parts (seq 4); the kept delta 5 continues it: the page gets it all
    parts = [m.MapTiles(seq=4, epoch=1, resolution=0.5, tile=2, part=i, parts=2,
                        tiles=[(i, 7, occ)]) for i in range(2)]
    assert v.set_full_map(parts)
    evs = full_map_events("uav1", v.map, v.page_tiles, part_tiles=2)
    assert [e["part"] for e in evs] == [0, 1] and {e["seq"] for e in evs} == {5}
    assert sorted(t[:2] for e in evs for t in e["tiles"]) == [[0, 0], [0, 7], [1, 7]]
    assert not v.map.needs_full
    old = [m.MapTiles(seq=3, epoch=1, resolution=0.5, tile=2, tiles=[(0, 0, occ)])]
    assert not v.set_full_map(old)                                     # older: ignored
    (nxt,) = v.on_message(_delta(6, 5, tiles=[(9, 9, occ)]))
    assert nxt["kind"] == "delta" and nxt["tiles"][0][:2] == [9, 9]
    # a restarted mapper (new epoch, from seq 1): its first delta starts the page's map afresh
    evs = v.on_message(_delta(1, 0, tiles=[(4, 4, occ)], epoch=2))
    assert [(e["kind"], e["epoch"], e["base_seq"]) for e in evs] == [("delta", 2, 0)]
    assert set(v.map.tiles) == {(4, 4)}
    for e in v.snapshot():
        proto.dumps(e)


def test_a_large_sparse_map_goes_to_the_page_in_parts() -> None:
    v = VehicleView("uav1")
    t = np.zeros((64, 64), np.int8)
    tiles = [(ix, iy, t) for ix in range(-80, 80) for iy in (-3, 0, 3)]          # 500 m of strip
    v.on_message(_delta(1, 0, tiles=tiles, tile=64))
    evs = full_map_events("uav1", v.map, v.page_tiles)
    assert len(evs) == 1 + (len(tiles) - 1) // 1024 and sum(len(e["tiles"]) for e in evs) == len(tiles)
    assert max(len(proto.dumps(e)) for e in evs) < 200_000                     # free tiles: small


# ------------------------------------------------------------------------------ view


def test_view_events_pose_priority_and_trail() -> None:
    t = [0.0]
    v = VehicleView("uav1", clock=lambda: t[0])
    ev = v.on_message(m.SimTruth(sim_time=0, position=(1.0, 2.0, 0.5), velocity=(0, 0, 0), yaw=0.3))
    assert [e["t"] for e in ev] == ["pose"] and ev[0]["src"] == "sim_truth"
    ev = v.on_message(m.VehicleState(position=(1.1, 2.0, 0.5), mode="GUIDED", armed=True))
    assert [e["t"] for e in ev] == ["state", "pose"] and ev[0]["mode"] == "GUIDED"
    t[0] = 0.5                                   # fc/state is fresh: sim truth is not used
    assert v.on_message(m.SimTruth(sim_time=0, position=(9, 9, 0), velocity=(0, 0, 0), yaw=0)) == []
    t[0] = 2.0                                   # fc/state went quiet: fall back
    assert v.on_message(m.SimTruth(sim_time=0, position=(9, 9, 0), velocity=(0, 0, 0), yaw=0))
    assert v.pose is not None and v.pose[0] == 9
    assert len(v.trail) == 3
    snap = [e["t"] for e in v.snapshot()]
    assert snap[0] == "trail" and "state" in snap and "pose" in snap


def test_view_scan_path_histogram_map_events() -> None:
    v = VehicleView("uav1")
    scan = m.Scan(angles=np.array([0.0, math.pi / 2, 1.0], np.float32),
                  ranges=np.array([2.0, 1.0, 0.0], np.float32), range_min=0.1, range_max=10)
    assert v.on_message(scan) == []              # no pose yet: cannot place the points
    v.on_message(m.VehicleState(position=(1.0, 1.0, 1.0), yaw=math.pi / 2))
    (ev,) = v.on_message(scan)
    np.testing.assert_allclose(ev["points"], [[1.0, 3.0], [0.0, 1.0]], atol=1e-3)   # range 0 dropped
    big = m.Scan(angles=np.linspace(0, 6.2, 1600, dtype=np.float32), ranges=np.full(1600, 3, np.float32))
    assert len(scan_points(big, 0, 0, 0)) == MAX_SCAN_POINTS
    (p,) = v.on_message(m.Path(seq=3, points=np.array([[0, 0], [1, 2.5]], float), goal_id=9))
    assert p["points"] == [[0.0, 0.0], [1.0, 2.5]] and p["goal_id"] == 9
    (h,) = v.on_message(m.Histogram(alpha=math.pi / 4, magnitudes=np.arange(8, dtype=np.float32),
                                    blocked=np.array([0, 1] * 4, np.uint8), chosen=0.5))
    assert h["blocked"][1] == 1 and h["chosen"] == 0.5
    (pl,) = v.on_message(m.PlanStatus(goal_id=9, state="refused", reason="goal inside an obstacle"))
    assert pl["reason"] == "goal inside an obstacle"
    tile = np.arange(4, dtype=np.int8).reshape(2, 2)
    (mp,) = v.on_message(_delta(1, 0, tiles=[(0, 0, tile)]))
    assert mp["kind"] == "delta" and mp["tiles"][0][:2] == [0, 0] and mp["tile"] == 2
    assert np.array_equal(unrle_cells(mp["tiles"][0][2], 4), tile.ravel())
    assert v.on_message(_delta(3, 2)) == [] and v.map.needs_full
    full = v.snapshot()[0]
    assert full["t"] == "map" and full["kind"] == "full" and full["parts"] == 1 and full["seq"] == 1
    (sl,) = v.on_message(m.SlamCorrection(seq=1, loop_closures=3, keyframes=80, shift_m=0.61, newest_shift_m=0.2,
                                          region=(0.0, 1.0, 4.0, 5.0), map_seq=4,
                                          trajectory=np.zeros((2, 3), np.float32), stamp=1.7e9))
    assert sl["t"] == "slam" and sl["loop_closures"] == 3 and sl["shift_m"] == 0.61 and sl["age_from"] == 1.7e9
    assert any(e["t"] == "slam" for e in v.snapshot())     # a page selecting the vehicle sees it
    hv = v.on_health("mapper", True, m.Health(service="mapper", host="ground"))
    assert hv["services"]["mapper"]["alive"] and hv["services"]["mapper"]["host"] == "ground"
    assert not v.on_health("mapper", False)["services"]["mapper"]["alive"]
    for e in v.snapshot():
        proto.dumps(e)                           # every event is strict JSON


def test_outbox_coalesces_and_falls_back_to_full_map() -> None:
    ob = Outbox(max_deltas=3)
    for i in range(10):
        ob.put({"t": "state", "seq": i})
    ob.put({"t": "reply", "id": 1})
    ob.put({"t": "map", "kind": "delta", "seq": 1})
    out = ob.drain()
    assert [e["t"] for e in out] == ["reply", "map", "state"] and out[-1]["seq"] == 9
    assert ob.coalesced == 9 and len(ob) == 0
    for i in range(5):
        ob.put({"t": "map", "kind": "delta", "seq": i})
    assert ob.need_full_map and not [e for e in ob.drain() if e["t"] == "map"]
    ob.put({"t": "map", "kind": "delta", "seq": 9})      # ignored until the full map goes
    ob.put({"t": "map", "kind": "full", "seq": 9, "part": 0, "parts": 3})
    for i in (1, 2):                                     # the parts of a full map all stay
        ob.put({"t": "map", "kind": "full", "seq": 9, "part": i, "parts": 3})
    ob.put({"t": "map", "kind": "delta", "seq": 10})
    assert [(e["kind"], e.get("part")) for e in ob.drain()] == [
        ("full", 0), ("full", 1), ("full", 2), ("delta", None)] and not ob.need_full_map
