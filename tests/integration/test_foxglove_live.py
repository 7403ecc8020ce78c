"""`zenav foxglove` as Foxglove sees it: a WebSocket client speaking the Foxglove protocol
(subprotocol, serverInfo, advertise, subscribe, binary message data) against the real service
on a real router, fed by real zenav publishers of two vehicles, decodes every channel with the
schema the server advertised and with Foxglove's published protobuf schemas.

The foxglove-sdk's server (0.30) names the protocol ``foxglove.sdk.v1``, the same protocol as
``foxglove.websocket.v1`` under its new name; the client offers both, as the Foxglove app does."""

from __future__ import annotations

import asyncio
import base64
import importlib
import json
import math
import os
import re
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

from zenav import foxglove as zfox
from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import FAST_EKF, free_port, stop_process, wait_for, wait_port

pytestmark = pytest.mark.timeout(120)

VEHICLES = ("uav1", "uav2")
PROTOBUF_TOPICS = ("scan", "tf", "vehicle", "trajectory", "map", "path", "setpoint", "histogram")
JSON_TOPICS = ("fc/state", "link", "local/setpoint", "health/mapper")
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def pb_class(schema_name: str, fds: bytes):
    """The message class of an advertised protobuf schema (a FileDescriptorSet), as a client builds it."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(fds).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def published_class(schema_name: str):
    name = schema_name.removeprefix("foxglove.")
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def check_decodes(ch: dict, log_time: int, payload: bytes) -> None:
    """One message of an advertised channel decodes with its schema (protobuf: the advertised
    FileDescriptorSet and Foxglove's published class agree; JSON: its JSON Schema), and its log
    time is the message's stamp."""
    if ch["encoding"] == "protobuf":
        assert ch["schemaEncoding"] == "protobuf" and ch["schemaName"].startswith("foxglove.")
        adv = pb_class(ch["schemaName"], base64.b64decode(ch["schema"])).FromString(payload)
        pub = published_class(ch["schemaName"]).FromString(payload)
        assert json_format.MessageToDict(adv) == json_format.MessageToDict(pub)
    else:
        assert (ch["encoding"], ch["schemaEncoding"]) == ("json", "jsonschema")
        schema = json.loads(ch["schema"])
        msg = json.loads(payload)
        assert schema["title"] == ch["schemaName"] and set(schema["required"]) <= set(msg)
        assert log_time == zfox.stamp_ns(msg.get("stamp", 0.0)) or ch["schemaName"] == "zenav.link"


class Publishers:
    """Representative zenav traffic of two vehicles at 10 Hz, from a real bus session; uav2's
    map comes only from a map/grid query (a mapper's answer), uav1's from deltas."""

    def __init__(self, bus):
        self.bus, self.stop, self.i = bus, threading.Event(), 0
        self.pubs = {}
        for v in VEHICLES:
            k = Keys(v)
            for attr, t, bulk in (("scan", m.Scan, True), ("fc_state", m.VehicleState, False), ("path", m.Path, False),
                                  ("setpoint", m.Setpoint, False), ("histogram", m.Histogram, True),
                                  ("map_grid", m.GridDelta, True)):
                self.pubs[(v, attr)] = bus.publisher(getattr(k, attr), t, bulk=bulk)
            self.pubs[(v, "health")] = bus.publisher(k.health("mapper"), m.Health)
        tile = np.zeros((8, 8), np.int8)
        tile[2, 3] = 100
        self.uav2_map = m.MapTiles(seq=3, epoch=7, resolution=0.1, tile=8, tiles=[(0, 0, tile), (-1, 0, tile)])
        bus.queryable(Keys("uav2").map_grid, None, lambda _req: m.MapTiles(
            seq=3, epoch=7, resolution=0.1, tile=8, tiles=self.uav2_map.tiles))
        self.thread = threading.Thread(target=self.loop, daemon=True)

    def put_all(self) -> None:
        self.i += 1
        i = self.i
        a = np.sort(np.random.default_rng(i).uniform(-math.pi, math.pi, 360)).astype(np.float32)
        for n, v in enumerate(VEHICLES):
            P = lambda attr: self.pubs[(v, attr)]  # noqa: E731
            P("scan").put(m.Scan(seq=i, angles=a, ranges=np.full(360, 2.0 + n, np.float32)))
            P("fc_state").put(m.VehicleState(seq=i, position=(0.1 * i, float(n), 1.5), velocity=(1.0, 0.0, 0.0),
                                             yaw=0.2, mode="GUIDED", armed=True))
            P("path").put(m.Path(seq=1, points=np.array([[0.0, 0.0], [5.0, 5.0 + n]]), z=1.5))
            P("setpoint").put(m.Setpoint(seq=i, velocity=(0.5, 0.5, 0.0), mode="follow"))
            P("histogram").put(m.Histogram(alpha=math.pi / 36, magnitudes=np.arange(72, dtype=np.float32),
                                           blocked=(np.arange(72) % 5 == 0).astype(np.uint8), chosen=0.3))
            P("health").put(m.Health(service="mapper", counters={"rx": i}))
        # uav1: a mapper run that starts afresh each time (base 0), so a late subscriber has it;
        # uav2: a delta that continues a map this server never saw -- a gap: it must query
        z = np.zeros((8, 8), np.int8)
        self.pubs[("uav1", "map_grid")].put(m.GridDelta(seq=1, base_seq=0, epoch=i, resolution=0.1, tile=8,
                                                        tiles=[(0, 0, z), (1, 1, z)]))
        self.pubs[("uav2", "map_grid")].put(m.GridDelta(seq=100 + i, base_seq=99 + i, epoch=7, resolution=0.1,
                                                        tile=8, tiles=[(5, 5, z)]))

    def loop(self) -> None:
        while not self.stop.wait(0.1):
            self.put_all()


async def client(port: int, want: set[str], timeout_s: float) -> tuple[dict, dict, dict[str, list]]:
    """Connect as Foxglove does, subscribe to every channel advertised, collect message data
    until every topic in ``want`` has some.  Returns (serverInfo, channels by topic, data)."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, proxy=None,
                                  max_size=64 << 20) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert info["op"] == "serverInfo"
        channels: dict[int, dict] = {}
        subs: dict[int, dict] = {}
        data: dict[str, list] = {}
        said: list[str] = []                # the server's status and unadvertise messages, for a failure
        deadline = time.monotonic() + timeout_s
        while not want <= {t for t, d in data.items() if d}:
            missing = (f"no data on {sorted(want - set(data))} (advertised: "
                       f"{sorted((c['topic'], i) for i, c in channels.items())}; server said: {said[-10:]})")
            left = deadline - time.monotonic()
            assert left > 0, missing
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                raise AssertionError(missing) from None
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    new = []
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                        sid = len(subs) + 1
                        subs[sid] = ch
                        new.append({"id": sid, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif op["op"] == "unadvertise":         # as the app: the channel is gone
                    said.append(f"unadvertise {op['channelIds']}")
                    for cid in op["channelIds"]:
                        channels.pop(cid, None)
                elif op["op"] == "status":
                    said.append(f"status {op.get('level')}: {op.get('message')}")
                    unknown = re.fullmatch(r"Unknown channel ID: (\d+)", op.get("message", ""))
                    if unknown and int(unknown.group(1)) in channels:
                        # foxglove-sdk 0.30 sends an advertisement before it records the channel
                        # for the client, so a subscription sent at once can find it unknown
                        # (docs/foxglove.md): subscribe again, as a robust client does
                        cid = int(unknown.group(1))
                        sid = next(i for i, c in subs.items() if c["id"] == cid)
                        await asyncio.sleep(0.05)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": cid}]}))
                continue
            assert frame[0] == 0x01, f"binary opcode {frame[0]}"           # message data
            sid, log_time = struct.unpack_from("<IQ", frame, 1)
            data.setdefault(subs[sid]["topic"], []).append((log_time, bytes(frame[13:])))
        return info, {c["topic"]: c for c in channels.values()}, data


def test_a_foxglove_client_receives_and_decodes_every_channel_of_two_vehicles(procs, router_port, bus_factory):
    port = free_port()
    p = procs.start("foxglove", "--connect", f"tcp/127.0.0.1:{router_port}", "--port", str(port), name="foxglove")
    try:
        wait_port(port, 30)
    except TimeoutError:
        pytest.fail(procs.output(p))
    bus = bus_factory(router_port)
    pubs = Publishers(bus)
    # sent once, before the client connects: the server keeps them (latched) and sends them
    # again when the client subscribes
    once = {"goal": bus.publisher(Keys("uav1").goal, m.Goal), "status": bus.publisher(Keys("uav1").path_status, m.PlanStatus)}
    time.sleep(0.5)
    once["goal"].put(m.Goal(goal_id=4, x=20.0, y=1.0))
    once["status"].put(m.PlanStatus(goal_id=4, state="ok", code="ok", path_seq=1))
    time.sleep(1.0)
    pubs.thread.start()
    want = {f"/{v}/{t}" for v in VEHICLES for t in PROTOBUF_TOPICS + JSON_TOPICS} | {"/uav1/goal", "/uav1/path/status"}
    try:
        info, channels, data = asyncio.run(client(port, want, 60))
    except AssertionError as exc:
        raise AssertionError(f"{exc}\n--- service log:\n{procs.output(p)[-3000:]}") from None
    finally:
        pubs.stop.set()
        pubs.thread.join(2)
    assert info["name"].startswith("zenav")
    for t in want:
        for log_time, payload in data[t]:
            check_decodes(channels[t], log_time, payload)
    assert {t: channels[t]["schemaName"] for t in ("/uav1/scan", "/uav1/map", "/uav1/tf", "/uav1/path", "/uav1/fc/state")} == {
        "/uav1/scan": "foxglove.LaserScan", "/uav1/map": "foxglove.Grid", "/uav1/tf": "foxglove.FrameTransforms",
        "/uav1/path": "foxglove.SceneUpdate", "/uav1/fc/state": "zenav.vehicle_state"}
    for v, r in zip(VEHICLES, (2.0, 3.0)):
        scan = published_class("foxglove.LaserScan").FromString(data[f"/{v}/scan"][-1][1])
        assert scan.frame_id == f"{v}/lidar" and len(scan.ranges) == 360
        assert np.nanmin(scan.ranges) == pytest.approx(r)
        tf = published_class("foxglove.FrameTransforms").FromString(data[f"/{v}/tf"][-1][1])
        assert [t.child_frame_id for t in tf.transforms] == [f"{v}/map", f"{v}/base_link", f"{v}/lidar"]
        st_time, st = data[f"/{v}/fc/state"][-1]
        assert st_time == zfox.stamp_ns(json.loads(st)["stamp"])         # log time = the message's stamp
    (_, status), = data["/uav1/path/status"]
    assert json.loads(status)["goal_id"] == 4 and len(data["/uav1/goal"]) == 1     # latched, sent on subscribe
    g1 = published_class("foxglove.Grid").FromString(data["/uav1/map"][-1][1])
    assert (g1.column_count, g1.cell_stride) == (16, 2)               # tiles (0, 0) and (1, 1) of 8 cells
    g2 = published_class("foxglove.Grid").FromString(data["/uav2/map"][-1][1])
    assert g2.column_count == 16 and g2.pose.position.x == pytest.approx(-0.8)   # the queried full map
    occ = np.frombuffer(g2.data, np.uint8).reshape(8, 16, 2)[..., 0]
    assert occ[2, 3] == 100 and occ[2, 11] == 100


def fly_watched(procs, out: Path, veh: str) -> tuple[dict, str, Exception | None, dict, dict]:
    """One `zenav sim --isolated` paper-truck flight with `zenav foxglove` on its ground router
    and a Foxglove client subscribed to everything: (report, sim output, the client's failure
    or None, channels, data)."""
    sim = procs.start("sim", "--scenario", "paper-truck", "--isolated", "--vehicle", veh, "--out", str(out),
                      *FAST_EKF, env={"ZENAV_DATA": str(out / "data")}, name="sim")   # a map of its own
    found = wait_for(lambda: re.search(r"ground router tcp/127\.0\.0\.1:(\d+)", procs.output(sim)), 60)
    assert found, procs.output(sim)
    port = free_port()
    fox = procs.start("foxglove", "--connect", f"tcp/127.0.0.1:{found.group(1)}", "--port", str(port),
                      "--vehicle", veh, name="foxglove")
    wait_port(port, 60)
    want = {f"/{veh}/{t}" for t in ("scan", "tf", "vehicle", "trajectory", "map", "path", "setpoint", "histogram",
                                    "slam/pose", "goal", "fc/state", "link", "local/setpoint", "path/status",
                                    "sim/truth", "health/mapper")}
    failure: Exception | None = None
    channels: dict = {}
    data: dict = {}
    try:
        _, channels, data = asyncio.run(client(port, want, 240))
    except AssertionError as exc:
        failure = AssertionError(f"{exc}\n--- foxglove:\n{procs.output(fox)[-2000:]}")
    sim.wait(timeout=300)                 # the mission ends by itself
    report_file = out / "report.json"
    report = json.loads(report_file.read_text()) if report_file.is_file() else {}
    stop_process(fox)
    return report, procs.output(sim), failure, channels, data


@pytest.mark.slow
@pytest.mark.timeout(700)
def test_the_seeds_mission_flies_to_success_watched_live_in_foxglove(procs, tmp_path):
    """The paper-truck mission as `make sim` flies it (every service, both routers, the link,
    the simulator; success: goal reached, landed, no collision, clearance >= 0.5 m), watched
    by a Foxglove client through `zenav foxglove` on its ground router: every channel of the
    flight reaches the client and decodes.  A whole flight is not bit-reproducible: one failed
    mission (not a collision) is flown again; a Foxglove failure fails at once."""
    veh = f"fx{os.getpid()}"
    report, text, failure, channels, data = fly_watched(procs, tmp_path / "sim1", veh)
    assert report.get("collisions") == 0, text[-3000:]
    if failure is None and not report.get("success"):
        first = report.get("error")
        report, text, failure, channels, data = fly_watched(procs, tmp_path / "sim2", veh)
        report["first_attempt_error"] = first
    if failure is not None:
        raise AssertionError(f"{failure}\n--- sim:\n{text[-2000:]}")
    assert report.get("success"), text[-3000:]
    assert report["reached_goal"] and report["goal_error_m"] < 0.6
    assert report["collisions"] == 0 and report["min_clearance_m"] >= 0.5
    assert report["samples_lost"] == 0
    out = tmp_path / ("sim2" if "first_attempt_error" in report else "sim1")
    assert (out / "trajectory.png").stat().st_size > 10_000 and (out / "map.png").exists()
    for t, msgs in data.items():
        for log_time, payload in msgs:
            check_decodes(channels[t], log_time, payload)
    g = published_class("foxglove.Grid").FromString(data[f"/{veh}/map"][-1][1])
    occ = np.frombuffer(g.data, np.uint8).reshape(-1, g.column_count, 2)[..., 0]
    known = occ[occ != 255]
    assert (known > 50).any() and (known < 50).any() and known.max() <= 100     # walls and free space
    assert g.frame_id == f"{veh}/map"
    scan = published_class("foxglove.LaserScan").FromString(data[f"/{veh}/scan"][-1][1])
    assert len(scan.ranges) > 100 and scan.end_angle > scan.start_angle
