"""Recordings for Foxglove: real messages recorded from a real router, then `zenav export FILE
--foxglove OUT`; and `zenav record --foxglove` writing that form directly.  Each file is read
with the mcap library and every message decoded with the schema in the file (protobuf from its
FileDescriptorSet, and again with Foxglove's published classes; JSON with its JSON Schema);
channel and schema names are Foxglove's, and log times are the messages' stamps."""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from mcap.reader import make_reader

from zenav import foxglove as zfox
from zenav import messages as m
from zenav.keys import Keys
from zenav.recording.mcapio import read_all
from zenav.testing import REPO, wait_for

pytestmark = pytest.mark.timeout(120)
K = Keys("uav1")


def decode_all(path: Path) -> dict[str, list[tuple[int, str, object]]]:
    """Topic -> [(log time, schema name, decoded message)] of every message in a Foxglove MCAP."""
    out: dict[str, list] = {}
    classes: dict[int, type] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, msg in reader.iter_messages():
            assert msg.log_time == msg.publish_time
            if schema.encoding == "protobuf":
                assert channel.message_encoding == "protobuf" and schema.name.startswith("foxglove.")
                if schema.id not in classes:
                    pool = descriptor_pool.DescriptorPool()
                    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                        pool.Add(f)
                    classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                decoded = classes[schema.id].FromString(msg.data)
                name = schema.name.removeprefix("foxglove.")
                published = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
                assert json_format.MessageToDict(published.FromString(msg.data)) == json_format.MessageToDict(decoded)
            else:
                assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
                js = json.loads(schema.data)
                decoded = json.loads(msg.data)
                assert js["title"] == schema.name and set(js["required"]) <= set(decoded)
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name, decoded))
        summary = reader.get_summary()
    assert summary is not None and summary.statistics.message_count == sum(map(len, out.values()))
    return out


def _publish(bus, n: int = 20) -> list[float]:
    """Representative traffic of uav1; returns the fc/state stamps sent."""
    pubs = {"scan": bus.publisher(K.scan, m.Scan, bulk=True), "state": bus.publisher(K.fc_state, m.VehicleState),
            "path": bus.publisher(K.path, m.Path), "grid": bus.publisher(K.map_grid, m.GridDelta, bulk=True),
            "sp": bus.publisher(K.setpoint, m.Setpoint), "hist": bus.publisher(K.histogram, m.Histogram, bulk=True)}
    stamps = []
    z = np.zeros((16, 16), np.int8)
    for i in range(n):
        s = m.VehicleState(seq=i, position=(0.2 * i, 0.0, 1.5), velocity=(2.0, 0.0, 0.0))
        pubs["state"].put(s)
        stamps.append(s.stamp)
        pubs["scan"].put(m.Scan(seq=i, angles=np.linspace(-3, 3, 200, dtype=np.float32),
                                ranges=np.full(200, 4.0, np.float32)))
        pubs["sp"].put(m.Setpoint(seq=i, velocity=(1.0, 0.0, 0.0), mode="follow"))
        pubs["hist"].put(m.Histogram(alpha=math.pi / 4, magnitudes=np.ones(8, np.float32), blocked=np.zeros(8, np.uint8)))
        if i % 5 == 0:
            pubs["path"].put(m.Path(seq=i + 1, points=np.array([[0.0, 0.0], [4.0, 0.0]])))
            pubs["grid"].put(m.GridDelta(seq=i // 5 + 1, base_seq=i // 5, epoch=1, resolution=0.05, tile=16,
                                         tiles=[(i // 5, 0, z)]))
        time.sleep(0.05)
    return stamps


def _record(procs, router_port, out: Path, *extra: str):
    p = procs.start("record", "--out", str(out), "--duration", "30", "--connect", f"tcp/127.0.0.1:{router_port}",
                    "--flush-period", "0.2", *extra, name="record")
    assert wait_for(lambda: "recording" in procs.output(p), 20), procs.output(p)
    time.sleep(0.7)                        # its subscription reaches the router
    return p


def _stop(p, procs) -> None:
    p.send_signal(2)                       # Ctrl-C: the file is finished
    p.wait(timeout=20)
    assert p.returncode == 0, procs.output(p)


def _check(got: dict, stamps: list[float]) -> None:
    assert {"/uav1/scan", "/uav1/tf", "/uav1/fc/state", "/uav1/link", "/uav1/map", "/uav1/path", "/uav1/vehicle",
            "/uav1/trajectory", "/uav1/setpoint", "/uav1/histogram", "/uav1/local/setpoint"} <= set(got)
    names = {t: v[0][1] for t, v in got.items()}
    assert names["/uav1/scan"] == "foxglove.LaserScan" and names["/uav1/map"] == "foxglove.Grid"
    assert names["/uav1/tf"] == "foxglove.FrameTransforms" and names["/uav1/path"] == "foxglove.SceneUpdate"
    assert names["/uav1/fc/state"] == "zenav.vehicle_state"
    # scrubbing matches the flight: the fc/state channel's times are the stamps sent, in order
    assert [t for t, _, _ in got["/uav1/fc/state"]] == [zfox.stamp_ns(s) for s in stamps]
    assert [d["stamp"] for _, _, d in got["/uav1/fc/state"]] == stamps
    for t, _, tf in got["/uav1/tf"]:
        ts = tf.transforms[1].timestamp
        assert ts.seconds * 1_000_000_000 + ts.nanos == t
    last_map = got["/uav1/map"][-1][2]
    assert last_map.column_count == 64 and last_map.frame_id == "uav1/map"   # 4 tiles of 16: the last map written


def test_an_exported_recording_opens_with_foxglove_schemas(procs, router_port, bus_factory, tmp_path):
    raw, fox = tmp_path / "raw.mcap", tmp_path / "fox.mcap"
    p = _record(procs, router_port, raw)
    stamps = _publish(bus_factory(router_port))
    time.sleep(0.5)
    _stop(p, procs)
    recs, res = read_all(raw)
    assert not res.truncated and sum(r.key == K.fc_state for r in recs) == len(stamps)
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "export", str(raw), "--foxglove", str(fox)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "Foxglove messages" in r.stdout, r.stdout + r.stderr
    _check(decode_all(fox), stamps)


def test_record_foxglove_writes_that_form_directly(procs, router_port, bus_factory, tmp_path):
    fox = tmp_path / "live.mcap"
    p = _record(procs, router_port, fox, "--foxglove")
    stamps = _publish(bus_factory(router_port))
    time.sleep(0.5)
    _stop(p, procs)
    _check(decode_all(fox), stamps)
    with open(fox, "rb") as fh:
        meta = {md.name: md.metadata for md in make_reader(fh).iter_metadata()}
    assert meta["zenav"]["form"] == "foxglove" and meta["zenav"]["vehicle"] == "uav1"
