"""The Foxglove converter core (zenav/foxglove.py) and its MCAP writer (zenav/recording/foxglove.py):
scans as LaserScan, the frames and their rotations, the map's Grid encoding, topics and frames
per vehicle, the messages' stamps as times, throttling, map gaps, and what cannot be converted.

Every Foxglove object is checked in its wire form: encoded by the SDK, decoded with Foxglove's
published protobuf schemas (foxglove-schemas-protobuf)."""

from __future__ import annotations

import importlib
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from zenav import foxglove as zfox
from zenav import messages as m
from zenav.keys import Keys
from zenav.occupancy import MapCopy
from zenav.recording.foxglove import FoxgloveMcapWriter
from zenav.services.foxglove.service import FoxgloveService
from zenav.testing import REPO

K1, K2 = Keys("uav1"), Keys("uav2")
T0 = 1_700_000_000.25


def pb(out: zfox.Out):
    """An output's Foxglove message, encoded by the SDK and decoded with the published schema."""
    name = out.schema.removeprefix("foxglove.")
    cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    return cls.FromString(out.message.encode())


def by_topic(outs: list[zfox.Out]) -> dict[str, zfox.Out]:
    return {o.topic: o for o in outs}


def scan(angles, ranges, **kw) -> m.Scan:
    return m.Scan(stamp=T0, angles=np.asarray(angles, np.float32), ranges=np.asarray(ranges, np.float32), **kw)


# ----------------------------------------------------------------------------- scans

def test_evenly_spaced_beams_go_as_they_are_with_first_and_last_bearing():
    a = np.linspace(-math.pi, math.pi, 361)[:-1]
    r = 1.0 + np.arange(360) / 100
    out = by_topic(zfox.Converter().convert(K1.scan, scan(a, r, range_max=20.0)))["/uav1/scan"]
    ls = pb(out)
    assert out.schema == "foxglove.LaserScan" and ls.frame_id == "uav1/lidar"
    assert ls.start_angle == pytest.approx(a[0], abs=1e-6) and ls.end_angle == pytest.approx(a[-1], abs=1e-6)
    assert np.allclose(ls.ranges, r.astype(np.float32))
    # a clockwise sweep keeps its order: Foxglove's bearing i is start + i (end - start) / (n - 1)
    ls = pb(by_topic(zfox.Converter().convert(K1.scan, scan(a[::-1], r)))["/uav1/scan"])
    assert ls.start_angle > ls.end_angle and np.allclose(ls.ranges, r.astype(np.float32))


def test_irregular_beams_are_binned_keeping_the_nearest_return_and_no_returns_stay_inf():
    rng = np.random.default_rng(3)
    a = np.sort(rng.uniform(-3.0, 3.0, 400))
    r = rng.uniform(0.5, 10.0, 400)
    r[5] = np.inf                                    # no return
    r[7] = 30.0                                      # beyond range_max: not a return either
    start, end, out, _ = zfox.uniform_beams(a, r, None, 0.15, 25.0)
    assert (start, end, len(out)) == (pytest.approx(a.min()), pytest.approx(a.max()), 400)
    step = (end - start) / 399
    for ai, ri in zip(a, r):
        i = int(round((ai - start) / step))
        assert abs(start + i * step - ai) <= step / 2 + 1e-9          # the angle error is half a step at most
        if math.isfinite(ri) and ri <= 25.0:
            assert out[i] <= ri                                         # nothing nearer was thinned away
    filled = out[~np.isnan(out)]
    assert np.isinf(filled).sum() <= 2 and filled[np.isfinite(filled)].min() >= 0.5
    # an old recording's 0 (not a return) and a range below range_min are not returns
    _, _, out, _ = zfox.uniform_beams(np.array([0.0, 0.1, 0.2]), np.array([0.0, 0.1, 2.0]), None, 0.15, 25.0)
    assert list(out) == [math.inf, math.inf, 2.0]


def test_intensities_follow_the_beam_that_won_its_bin():
    a = np.array([0.0, 0.0101, 0.5, 1.0])            # two beams share the first bin
    _, _, out, inten = zfox.uniform_beams(a, np.array([3.0, 2.0, 4.0, 5.0]), np.array([1.0, 9.0, 4.0, 5.0]))
    assert out[0] == 2.0 and inten[0] == 9.0


# ----------------------------------------------------------------------------- frames

def test_the_attitude_is_enu_yaw_and_mavlink_roll_and_pitch_in_flu():
    yaw90 = zfox.attitude(math.pi / 2, 0.0, 0.0)
    assert np.allclose(zfox.quat_rotate(yaw90, (1, 0, 0)), (0, 1, 0), atol=1e-12)   # nose east -> north
    nose_up = zfox.attitude(0.0, 0.3, 0.0)                                           # MAVLink pitch + = nose up
    assert zfox.quat_rotate(nose_up, (1, 0, 0))[2] == pytest.approx(math.sin(0.3))
    right_down = zfox.attitude(0.0, 0.0, 0.2)                                         # MAVLink roll + = right side down
    assert zfox.quat_rotate(right_down, (0, 1, 0))[2] == pytest.approx(math.sin(0.2))   # the left side (+y) goes up
    # the level lidar frame: base_link's attitude then base_link -> lidar is the yaw alone
    q = zfox.quat_mul(zfox.attitude(0.7, 0.2, -0.1), zfox.level_from_body(0.2, -0.1))
    for v in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
        assert np.allclose(zfox.quat_rotate(q, v), zfox.quat_rotate(zfox.quat_axis(2, 0.7), v), atol=1e-12)


def test_fc_state_gives_the_frame_tree_json_state_link_and_airframe():
    s = m.VehicleState(stamp=T0, position=(3.0, -2.0, 1.5), velocity=(3.0, 4.0, -1.0), yaw=0.5, pitch=0.1,
                       roll=0.05, mode="GUIDED", armed=True, fc_link="up", ground_link="lost")
    outs = by_topic(zfox.Converter().convert(K1.fc_state, s))
    tf = pb(outs["/uav1/tf"]).transforms
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf] == [
        ("world", "uav1/map"), ("uav1/map", "uav1/base_link"), ("uav1/base_link", "uav1/lidar")]
    assert (tf[1].translation.x, tf[1].translation.y, tf[1].translation.z) == (3.0, -2.0, 1.5)
    q = zfox.attitude(0.5, 0.1, 0.05)
    assert (tf[1].rotation.x, tf[1].rotation.y, tf[1].rotation.z, tf[1].rotation.w) == pytest.approx(q)
    st = outs["/uav1/fc/state"]
    assert st.schema == "zenav.vehicle_state" and st.json_schema["title"] == st.schema
    assert st.message["derived"]["horizontal_speed_mps"] == pytest.approx(5.0)
    assert st.message["derived"]["altitude_m"] == 1.5 and st.message["mode"] == "GUIDED"
    assert set(st.json_schema["required"]) <= set(st.message)
    json.dumps(st.message, allow_nan=False)
    assert outs["/uav1/link"].message == {"fc_link": "up", "ground_link": "lost", "fc_link_level": 1.0,
                                          "ground_link_level": 0.0}
    body = pb(outs["/uav1/vehicle"]).entities[0]
    assert body.frame_id == "uav1/base_link" and body.frame_locked and "GUIDED armed" in body.texts[0].text
    # without levelled scans the lidar frame is base_link itself
    tf = pb(by_topic(zfox.Converter(scans_levelled=False).convert(K1.fc_state, s))["/uav1/tf"]).transforms
    assert tf[2].rotation.w == 1.0


# ----------------------------------------------------------------------------- the map

def _delta(seq: int, base: int, tiles, stamp: float = T0) -> m.GridDelta:
    return m.GridDelta(stamp=stamp, seq=seq, base_seq=base, epoch=1, resolution=0.1, tile=4, tiles=tiles)


def test_the_grid_has_the_maps_origin_resolution_and_a_documented_uint8_encoding():
    a = np.full((4, 4), -1, np.int8)
    a[0, 0], a[0, 1], a[1, 0], a[3, 3] = 0, 100, 50, 37        # row 0 is the south row
    b = np.zeros((4, 4), np.int8)
    conv = zfox.Converter()
    outs = by_topic(conv.convert(K1.map_grid, _delta(1, 0, [(-1, 2, a), (0, 2, b)])))
    g = pb(outs["/uav1/map"])
    assert g.frame_id == "uav1/map" and outs["/uav1/map"].log_time_ns == zfox.stamp_ns(T0)
    assert (g.pose.position.x, g.pose.position.y) == pytest.approx((-0.4, 0.8))   # tile (-1, 2) corner
    assert (g.cell_size.x, g.cell_size.y, g.column_count) == (pytest.approx(0.1), pytest.approx(0.1), 8)
    assert (g.cell_stride, g.row_stride) == (2, 16)
    assert [(f.name, f.offset, f.type) for f in g.fields] == [("occupancy", 0, 1), ("shade", 1, 1)]  # 1: UINT8
    cells = np.frombuffer(g.data, np.uint8).reshape(4, 8, 2)
    occ, shade = cells[..., 0], cells[..., 1]
    assert (occ[0, 0], occ[0, 1], occ[1, 0], occ[3, 3], occ[0, 2]) == (0, 100, 50, 37, 255)   # unknown 255
    assert (shade[0, 0], shade[0, 1], shade[1, 0], shade[0, 2]) == (254, 0, 127, 205)          # map_server's
    assert (occ[:, 4:] == 0).all()
    dense = np.where(occ == 255, -1, occ.astype(np.int16))
    assert (dense[:, :4] == a).all()                                    # lossless


def test_a_large_map_is_coarsened_to_fit_occupied_winning():
    copy = MapCopy()
    cells = np.zeros((4, 4), np.int8)
    cells[1, 1] = 100
    copy.apply(_delta(1, 0, [(0, 0, cells), (1, 0, np.zeros((4, 4), np.int8))]))
    g = pb(zfox.Out("/x", "foxglove.Grid", zfox.grid_of(copy, "uav1", 1, max_cells=8), 1))
    assert g.column_count == 4 and g.cell_size.x == pytest.approx(0.2)        # k = 2: 8 x 4 -> 4 x 2
    occ = np.frombuffer(g.data, np.uint8).reshape(2, 4, 2)[..., 0]
    assert occ[0, 0] == 100 and occ.sum() == 100


def test_the_map_is_throttled_and_the_last_one_is_never_lost():
    conv = zfox.Converter(map_period_s=1.0)
    z = np.zeros((4, 4), np.int8)
    assert "/uav1/map" in by_topic(conv.convert(K1.map_grid, _delta(1, 0, [(0, 0, z)], T0)))
    assert "/uav1/map" not in by_topic(conv.convert(K1.map_grid, _delta(2, 1, [(1, 0, z)], T0 + 0.3)))
    assert conv.due(T0 + 0.5) == []
    late = by_topic(conv.due(T0 + 1.2))["/uav1/map"]             # its stamp is the newest delta's
    assert late.log_time_ns == zfox.stamp_ns(T0 + 0.3) and pb(late).column_count == 8
    conv.convert(K1.map_grid, _delta(3, 2, [(2, 0, z)], T0 + 1.4))
    assert pb(by_topic(conv.finish())["/uav1/map"]).column_count == 12


def test_a_gap_asks_for_the_full_map_live_and_is_merged_in_an_export():
    z = np.zeros((4, 4), np.int8)
    live = zfox.Converter()
    assert live.convert(K1.map_grid, _delta(5, 4, [(0, 0, z)])) == []          # joined late: a gap
    assert live.wants_full_map(0.0, 5.0) == ["uav1"] and live.wants_full_map(1.0, 5.0) == []
    full = m.MapTiles(stamp=T0 + 1, seq=5, epoch=1, resolution=0.1, tile=4, tiles=[(0, 0, z), (3, 0, z)])
    g = by_topic(live.full_map("uav1", [full]))["/uav1/map"]
    assert pb(g).column_count == 16 and live.wants_full_map(10.0, 5.0) == []
    export = zfox.Converter(merge_map_gaps=True)
    assert pb(by_topic(export.convert(K1.map_grid, _delta(5, 4, [(0, 0, z)])))["/uav1/map"]).column_count == 4
    assert export.counters["map_gaps"] == 1


# ----------------------------------------------------------------------------- vehicles, times, scene

def test_several_vehicles_appear_under_their_names_topics_and_frames():
    conv = zfox.Converter()
    s = scan([0.0, 0.1, 0.2], [1.0, 2.0, 3.0])
    o1, o2 = conv.convert(K1.scan, s), conv.convert(K2.scan, s)
    assert [o.topic for o in o1] == ["/uav1/scan"] and [o.topic for o in o2] == ["/uav2/scan"]
    assert pb(o2[0]).frame_id == "uav2/lidar"
    h = m.Health(stamp=T0, service="mapper", counters={"rx": 3})
    assert [o.topic for o in conv.convert(K2.health("mapper"), h)] == ["/uav2/health/mapper"]
    st = conv.convert(K2.fc_state, m.VehicleState(stamp=T0))
    assert {o.topic for o in st} == {"/uav2/tf", "/uav2/fc/state", "/uav2/link", "/uav2/vehicle", "/uav2/trajectory"}
    assert pb(by_topic(st)["/uav2/tf"]).transforms[0].child_frame_id == "uav2/map"
    assert zfox.Converter(vehicles=["uav2"]).convert(K1.scan, s) == []
    one = zfox.Converter(max_vehicles=1)
    one.convert(K1.scan, s)
    assert one.convert(K2.scan, s) == [] and one.counters["rejected.too_many_vehicles"] == 1


def test_times_are_the_messages_stamps_and_a_missing_stamp_takes_the_arrival():
    outs = zfox.Converter().convert(K1.path, m.Path(stamp=T0, seq=1, points=np.array([[0.0, 0.0], [3.0, 4.0]]), z=2.0))
    (o,) = outs
    ent = pb(o).entities[0]
    assert o.log_time_ns == 1_700_000_000_250_000_000
    assert (ent.timestamp.seconds, ent.timestamp.nanos) == (1_700_000_000, 250_000_000)
    assert ent.frame_id == "uav1/map" and [(p.x, p.y, p.z) for p in ent.lines[0].points] == [(0, 0, 2), (3, 4, 2)]
    (o,) = zfox.Converter().convert(K1.path, m.Path(stamp=0.0, seq=1, points=np.array([[0.0, 0.0]])), 42)
    assert o.log_time_ns == 42


def test_setpoint_histogram_and_goal_are_drawn_at_the_vehicle_in_enu():
    conv = zfox.Converter()
    conv.convert(K1.fc_state, m.VehicleState(stamp=T0, position=(1.0, 2.0, 1.5)))
    outs = by_topic(conv.convert(K1.setpoint, m.Setpoint(stamp=T0, velocity=(0.0, 2.0, 0.0), mode="follow")))
    arrow = pb(outs["/uav1/setpoint"]).entities[0].arrows[0]
    assert (arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z) == (1.0, 2.0, 1.5)
    q = (arrow.pose.orientation.x, arrow.pose.orientation.y, arrow.pose.orientation.z, arrow.pose.orientation.w)
    assert np.allclose(zfox.quat_rotate(q, (1, 0, 0)), (0, 1, 0), atol=1e-9) and arrow.shaft_length == 2.0
    assert outs["/uav1/local/setpoint"].message["velocity"] == [0.0, 2.0, 0.0]
    h = m.Histogram(stamp=T0, alpha=math.pi / 2, magnitudes=np.array([0, 1, 2, 4], np.float32),
                    blocked=np.array([0, 0, 1, 1], np.uint8), chosen=0.7, target=0.5, threshold_high=2.0)
    ent = pb(by_topic(conv.convert(K1.histogram, h))["/uav1/histogram"]).entities[0]
    assert len(ent.lines[0].points) == 8 and len(ent.arrows) == 2
    ends = [(p.x, p.y) for p in ent.lines[0].points[1::2]]
    assert ends[0] == pytest.approx((0.5 * math.cos(math.pi / 4), 0.5 * math.sin(math.pi / 4)))   # empty: 0.5 m
    assert math.hypot(*ends[3]) == pytest.approx(3.0)                                               # capped
    assert ent.lines[0].colors[6].r > 0.8 and ent.lines[0].colors[0].r < 0.8                        # blocked red
    g = by_topic(conv.convert(K1.goal, m.Goal(stamp=T0, goal_id=1, x=5.0, y=6.0)))
    assert pb(g["/uav1/goal"]).entities[0].spheres[0].pose.position.x == 5.0 and "/uav1/mission/goal" in g


def test_every_other_key_is_a_json_channel_with_its_schema():
    conv = zfox.Converter()
    msgs = [(K1.path_status, m.PlanStatus(stamp=T0, goal_id=1, state="ok", code="ok")),
            (K1.sim_truth, m.SimTruth(stamp=T0, sim_time=1.0, position=(0, 0, 1), velocity=(0, 0, 0), yaw=0.0)),
            (K1.progress, m.Progress(stamp=T0, mode="follow"))]
    for key, msg in msgs:
        (o,) = conv.convert(key, msg)
        assert o.topic == "/uav1/" + Keys.area_name(key) and o.schema == f"zenav.{msg.TYPE}"
        assert o.json_schema["type"] == "object"
        assert set(o.json_schema["required"]) <= set(o.message) == set(o.json_schema["properties"])
    (o,) = zfox.Converter().convert(K1.slam_pose, m.Pose(stamp=T0, x=1.0, y=2.0, yaw=0.3))
    p = pb(o)
    assert o.topic == "/uav1/slam/pose" and p.frame_id == "uav1/map" and p.pose.position.y == 2.0


def _typeless(schema: dict, at: str = "") -> list[str]:
    """Properties Foxglove's JSON Schema reader refuses: without one "type" name of its own."""
    bad = [] if isinstance(schema.get("type"), str) else [at or "(root)"]
    for name, sub in schema.get("properties", {}).items():
        bad += _typeless(sub, f"{at}.{name}")
    if isinstance(schema.get("items"), dict):
        bad += _typeless(schema["items"], f"{at}[]")
    return bad


def test_every_json_schema_names_one_type_for_every_field_as_foxglove_reads_it():
    """Foxglove lists a JSON channel's fields from its schema and refuses the whole channel when
    a property has no single "type" (seen in Foxglove: "Unsupported type undefined" for a
    ``const`` field); optional fields are not required, and a message has every property."""
    schemas = [zfox.schema_of(cls) for cls in m.REGISTRY.values()] + [zfox.LINK_SCHEMA]
    assert len(schemas) >= 20
    for schema in schemas:
        assert _typeless(schema) == [], schema["title"]
    s = zfox.schema_of(m.Command)
    assert "altitude" in s["properties"] and "altitude" not in s["required"]      # Optional


def test_a_message_that_cannot_be_converted_is_counted_and_reported_never_raised(monkeypatch):
    seen = []
    conv = zfox.Converter(on_error=lambda what, why: seen.append((what, why)))

    def boom(*a, **kw):
        raise ValueError("no")
    monkeypatch.setattr(zfox, "laser_scan", boom)
    assert conv.convert(K1.scan, scan([0.0], [1.0])) == []
    assert conv.counters["unconvertible.scan"] == 1 and seen == [("scan", "ValueError: no")]
    assert conv.convert("not/a/zenav/key", scan([0.0], [1.0])) == [] and conv.counters["rejected.key"] == 1


# ----------------------------------------------------------------------------- the file writer, the layout

def test_the_mcap_writer_uses_foxglove_schemas_stamps_as_times_and_skips_invalid_payloads(tmp_path):
    f = tmp_path / "fox.mcap"
    with FoxgloveMcapWriter(f) as w:
        w.write(K1.scan, scan([0.0, 0.1], [1.0, 2.0]).encode(), 5)
        w.write(K1.health("lidar"), m.Health(stamp=T0 + 1, service="lidar").encode(), 5)
        w.write(K1.fc_state, b"\x93not a zenav message", 5)
    assert w.invalid == 1 and w.stats.messages == 3
    with open(f, "rb") as fh:
        got = [(c.topic, s.name, s.encoding, c.message_encoding, msg.log_time, msg.publish_time)
               for s, c, msg in make_reader(fh).iter_messages()]
    assert got == [("/uav1/scan", "foxglove.LaserScan", "protobuf", "protobuf", zfox.stamp_ns(T0), zfox.stamp_ns(T0)),
                   ("/uav1/health/lidar", "zenav.health", "jsonschema", "json", zfox.stamp_ns(T0 + 1),
                    zfox.stamp_ns(T0 + 1))]


def test_latched_state_is_sent_again_on_request_and_streams_are_not(tmp_path):
    import foxglove
    ctx = foxglove.Context()
    f = tmp_path / "c.mcap"
    w = foxglove.open_mcap(f, context=ctx)
    ch = zfox.Channels(ctx)
    conv = zfox.Converter()
    for o in conv.convert(K1.path, m.Path(stamp=T0, seq=1, points=np.array([[0.0, 0.0]]))) + \
            conv.convert(K1.scan, scan([0.0], [1.0])):
        ch.log(o)
    assert ch.resend("/uav1/path") and not ch.resend("/uav1/scan") and not ch.resend("/uav1/nothing")
    w.close()
    with open(f, "rb") as fh:
        topics = [c.topic for _, c, _ in make_reader(fh).iter_messages(log_time_order=False)]
    assert topics == ["/uav1/path", "/uav1/scan", "/uav1/path"] and ch.counters["resent"] == 1


def test_the_shipped_layout_is_the_generated_one_and_names_the_channels():
    shipped = (REPO / "deploy" / "foxglove" / "zenav-layout.json").read_text()
    assert shipped == zfox.layout_json("uav1"), "regenerate: zenav foxglove --layout deploy/foxglove/zenav-layout.json"
    text = json.dumps(json.loads(shipped))
    for t in ("/uav1/map", "/uav1/scan", "/uav1/path", "/uav1/vehicle", "/uav1/fc/state.position[2]",
              "/uav1/fc/state.derived.speed_mps", "uav1/base_link"):
        assert t in text
    assert "/uav7/scan" in zfox.layout_json("uav7")
    # the app's import form: every leaf of the split tree is a panel config by id, and back
    app = json.loads(shipped)
    leaves = []

    def walk(node):
        if isinstance(node, str):
            leaves.append(node)
            return
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        walk(node["first"])
        walk(node["second"])
    walk(app["layout"])
    assert sorted(leaves) == sorted(app["configById"])
    assert [p.split("!")[0] for p in leaves] == ["3D", "Plot", "Plot", "RawMessages"]
    three_d = app["configById"][leaves[0]]
    assert three_d["followTf"] == "uav1/base_link" and three_d["topics"]["/uav1/map"]["colorField"] == "shade"
    assert app["configById"][leaves[3]]["topicPath"] == "/uav1/fc/state"


def test_the_service_declares_its_ports_and_takes_the_converters_defaults():
    from zenav.services.foxglove.settings import FoxgloveSettings
    kinds = [(p.kind, p.key, p.vehicles) for p in FoxgloveService.interface]
    assert kinds == [("sub", "everything", "all"), ("query", "map_grid", "all")]
    st = FoxgloveSettings()
    assert (st.host, st.port, st.map_period_s, st.map_max_cells) == ("127.0.0.1", 8765, zfox.MAP_PERIOD_S,
                                                                      zfox.MAP_MAX_CELLS)
