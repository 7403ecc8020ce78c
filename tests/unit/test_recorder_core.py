"""Recorder core: MCAP write/read, schemas, crash cut-off, replay timing, CSV and plots."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from zenav import messages as m
from zenav.keys import Keys
from zenav.recording.mcapio import McapRecorder, Record, RecordingError, peek_type, read_all
from zenav.recording.replay import check_speed, replay, schedule
from zenav.recording.schemas import json_schema
from zenav.services.recorder import export
from zenav.services.recorder.cli import main as cli_main

K = Keys("uav1")


def _sample_stream(n: int = 30) -> list[tuple[str, bytes]]:
    out: list[tuple[str, bytes]] = []
    for i in range(n):
        out.append((K.fc_state, m.VehicleState(seq=i, position=(0.1 * i, 0.05 * i, 1.0),
                                               mode="GUIDED", armed=True, fc_link="up",
                                               ground_link="up" if i % 10 else "lost").encode()))
        out.append((K.scan, m.Scan(seq=i, angles=np.linspace(0, 6, 16, dtype=np.float32),
                                   ranges=np.full(16, 3.0, np.float32)).encode()))
        if i % 5 == 0:
            out.append((K.setpoint, m.Setpoint(seq=i, velocity=(0.5, 0.1, 0.0), mode="follow").encode()))
    cells = np.full((8, 8), 0, np.int8)
    cells[3, :] = 100
    out.append((K.map_grid, m.GridDelta(seq=1, base_seq=0, epoch=1, resolution=0.5, tile=4,
                                         tiles=[(-1, -1, cells[:4, :4]), (0, -1, cells[:4, 4:]),
                                                (-1, 0, cells[4:, :4]), (0, 0, cells[4:, 4:])]).encode()))
    out.append((K.path, m.Path(seq=1, points=np.array([[0.0, 0.0], [2.0, 1.0]])).encode()))
    return out


def _record(stream: list[tuple[str, bytes]], **kw: object) -> bytes:
    buf = io.BytesIO()
    rec = McapRecorder(buf, **kw)  # type: ignore[arg-type]
    for i, (k, p) in enumerate(stream):
        rec.write(k, p, log_time_ns=1_000_000_000 + i * 10_000_000)
    rec.close()
    return buf.getvalue()


def test_roundtrip_keeps_order_keys_and_bytes() -> None:
    stream = _sample_stream()
    recs, res = read_all(io.BytesIO(_record(stream)))
    assert not res.truncated
    assert [(r.key, r.payload) for r in recs] == stream
    assert [r.type for r in recs[:3]] == ["vehicle_state", "scan", "setpoint"]
    assert res.metadata["zenav"]["version"]
    # per-channel sequence counters
    assert [r.sequence for r in recs if r.key == K.fc_state] == list(range(30))


def test_file_is_standard_mcap_with_embedded_schemas() -> None:
    raw = _record(_sample_stream(5))
    reader = make_reader(io.BytesIO(raw))
    summary = reader.get_summary()
    assert summary is not None
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {K.fc_state, K.scan, K.setpoint, K.map_grid, K.path}
    for ch in topics.values():
        assert ch.message_encoding == "msgpack"
        sch = summary.schemas[ch.schema_id]
        assert sch.encoding == "jsonschema"
        doc = json.loads(sch.data)
        assert doc["properties"]["_t"]["const"] == ch.metadata["zenav_type"]
    assert summary.statistics.message_count == len(_sample_stream(5))
    assert summary.chunk_indexes, "recording must be chunked"


def test_schema_describes_every_field() -> None:
    s = json_schema(m.VehicleState)
    assert {"seq", "armed", "mode", "position", "battery_pct", "stamp"} <= set(s["properties"])
    assert s["properties"]["landed"]["enum"][0] == "undefined"
    assert s["properties"]["position"]["minItems"] == 3
    assert s["properties"]["seq"]["type"] == "integer"
    a = json_schema(m.Scan)["properties"]["ranges"]
    assert a["properties"]["dtype"]["const"] == "<f4"


def test_cut_off_recording_reads_every_flushed_chunk() -> None:
    """A crash (file cut anywhere) loses at most the chunk being written: what is read is
    always a prefix of what was recorded, and every flushed chunk is there."""
    stream = _sample_stream(20)
    buf = io.BytesIO()
    rec = McapRecorder(buf, flush_period_s=1e9)      # flush by hand: one chunk per 10 samples
    sizes = []
    for i, (k, p) in enumerate(stream):
        rec.write(k, p, log_time_ns=i)
        if i % 10 == 9:
            rec.flush()
            sizes.append((buf.tell(), i + 1))
    raw = buf.getvalue()                              # no finish(): like a kill -9
    for cut in range(0, len(raw) + 1, 97):
        recs, res = read_all(io.BytesIO(raw[:cut]))
        assert res.truncated
        assert [(r.key, r.payload) for r in recs] == stream[:len(recs)]
        flushed = max([n for end, n in sizes if end <= cut], default=0)
        assert len(recs) >= flushed
    recs, _ = read_all(io.BytesIO(raw))
    assert len(recs) == sizes[-1][1]


def test_garbage_tail_and_not_mcap() -> None:
    raw = _record(_sample_stream(3))
    recs, res = read_all(io.BytesIO(raw[:-30] + b"\x00garbage" * 5))
    assert len(recs) == len(_sample_stream(3)) and res.truncated
    with pytest.raises(RecordingError):
        read_all(io.BytesIO(b"this is not an mcap file at all"))


def test_flush_period_uses_the_clock() -> None:
    t = [0.0]
    buf = io.BytesIO()
    rec = McapRecorder(buf, flush_period_s=0.5, clock=lambda: t[0])
    n0 = rec.stats.flushes
    rec.write(K.fc_state, m.VehicleState().encode())
    assert rec.stats.flushes == n0
    t[0] = 0.6
    rec.write(K.fc_state, m.VehicleState().encode())
    assert rec.stats.flushes == n0 + 1
    recs, _ = read_all(io.BytesIO(buf.getvalue()))
    assert len(recs) == 2


def test_bad_payloads_are_recorded_as_unknown() -> None:
    buf = io.BytesIO()
    with McapRecorder(buf) as rec:
        rec.write(K.fc_state, b"\xc1 not msgpack")
        rec.write(K.fc_state, m.VehicleState().encode())
    recs, _ = read_all(io.BytesIO(buf.getvalue()))
    assert [r.type for r in recs] == ["_unknown", "vehicle_state"]
    assert recs[0].payload == b"\xc1 not msgpack"
    assert peek_type(b"") == "_unknown"
    with pytest.raises(ValueError):
        McapRecorder(io.BytesIO(), flush_period_s=0)
    with pytest.raises(ValueError):
        McapRecorder(io.BytesIO(), compression="bzip9")


def test_publish_time_is_the_message_stamp() -> None:
    buf = io.BytesIO()
    with McapRecorder(buf) as rec:
        rec.write(K.fc_state, m.VehicleState(stamp=1234.5).encode(), log_time_ns=99)
    (r,), _ = read_all(io.BytesIO(buf.getvalue()))
    assert r.publish_time_ns == 1_234_500_000_000 and r.log_time_ns == 99


# ------------------------------------------------------------------------------ replay

def _recs(times_s: list[float]) -> list[Record]:
    return [Record(K.fc_state, "vehicle_state", int(t * 1e9), 0, i, bytes([i]))
            for i, t in enumerate(times_s)]


def test_schedule_scales_and_never_reorders() -> None:
    recs = _recs([10.0, 10.5, 11.0, 10.9, 12.0])   # one backwards clock step
    due = [d for d, _ in schedule(recs, 2.0)]
    assert due == pytest.approx([0.0, 0.25, 0.5, 0.5, 1.0])
    assert [r.sequence for _, r in schedule(recs, 1.0)] == [0, 1, 2, 3, 4]
    assert all(d == 0 for d, _ in schedule(recs, 0))
    for bad in (-1, math.nan, "fast"):
        with pytest.raises(ValueError):
            check_speed(bad)  # type: ignore[arg-type]


def test_replay_publishes_in_order_at_due_times() -> None:
    t = [0.0]
    sent: list[tuple[float, int]] = []

    def sleep(dt: float) -> None:
        t[0] += dt

    st = replay(_recs([0.0, 1.0, 1.0, 3.0]), lambda r: sent.append((t[0], r.sequence)),
                speed=2.0, clock=lambda: t[0], sleep=sleep)
    assert [s for _, s in sent] == [0, 1, 2, 3]
    assert [x for x, _ in sent] == pytest.approx([0.0, 0.5, 0.5, 1.5])
    assert st.published == 4 and st.failed == 0


def test_replay_counts_failures_and_stops() -> None:
    def pub(r: Record) -> None:
        if r.sequence == 1:
            raise RuntimeError("boom")

    st = replay(_recs([0, 0, 0]), pub, speed=0)
    assert (st.published, st.failed) == (2, 1)
    st = replay(_recs([0, 0, 0]), lambda r: None, speed=0, should_stop=lambda: True)
    assert st.published == 0


# ------------------------------------------------------------------------------ export / plot

def test_csv_of_a_key(tmp_path) -> None:
    recs, _ = read_all(io.BytesIO(_record(_sample_stream(4))))
    out = io.StringIO()
    assert export.to_csv(recs, "fc/state", out) == 4
    lines = out.getvalue().splitlines()
    head = lines[0].split(",")
    assert {"log_time", "seq", "mode", "position[0]", "position[2]", "armed"} <= set(head)
    assert lines[2].split(",")[head.index("seq")] == "1"
    # stamps are epoch seconds: the CSV keeps every digit (microseconds matter for rates)
    stamps = [float(ln.split(",")[head.index("stamp")]) for ln in lines[1:]]
    assert stamps == [r.decode().stamp for r in recs if r.key == K.fc_state]
    out = io.StringIO()
    assert export.to_csv(recs, K.scan, out) == 4
    assert "ranges.len" in out.getvalue().splitlines()[0]


def test_tracks_map_and_plots(tmp_path) -> None:
    recs, _ = read_all(io.BytesIO(_record(_sample_stream(12))))
    tr = export.extract_tracks(recs)
    src, traj = tr.trajectory()
    assert src == "vehicle_state" and traj.shape == (12, 3)
    assert traj[-1, 1] == pytest.approx(1.1)
    assert tr.map.ready and tr.map.cells.shape == (8, 8) and (tr.map.cells[3] == 100).all()
    assert tr.map.origin == (-2.0, -2.0) and tr.map.extent() == (-2.0, 2.0, -2.0, 2.0)
    assert len(tr.setpoints) == 3 and len(tr.paths) == 1
    for fn, name in ((export.map_png, "map.png"), (export.plot_png, "plot.png")):
        p = fn(tr, tmp_path / name)
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_recording_that_starts_late_still_shows_the_newest_tiles(tmp_path) -> None:
    """The recorder joined after the mapper: its first delta does not start from an empty
    map, yet every tile carries all its cells, so the export shows what was sent since."""
    tile = np.zeros((4, 4), np.int8)
    stream = [(K.map_grid, m.GridDelta(seq=s, base_seq=s - 1, epoch=1, resolution=0.5, tile=4,
                                        tiles=[(s, -s, tile + s)]).encode()) for s in (7, 8, 10)]
    recs, _ = read_all(io.BytesIO(_record(stream)))
    tr = export.extract_tracks(recs)
    assert tr.map.ready and set(tr.map.tiles) == {(7, -7), (8, -8), (10, -10)}
    assert (tr.map.tiles[(10, -10)] == 10).all()
    assert export.map_png(tr, tmp_path / "late.png").stat().st_size > 1000


def test_cli_export_and_plot(tmp_path, capsys) -> None:
    f = tmp_path / "r.mcap"
    f.write_bytes(_record(_sample_stream(6)))
    assert cli_main(["export", str(f), "--key", "fc/state", "--csv", str(tmp_path / "s.csv")]) == 0
    assert len((tmp_path / "s.csv").read_text().splitlines()) == 7
    assert cli_main(["export", str(f), "--png", str(tmp_path / "m.png")]) == 0
    assert cli_main(["plot", str(f), "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert cli_main(["export", str(f), "--csv", str(tmp_path / "x.csv")]) == 2      # no --key
    assert cli_main(["export", str(f), "--key", "nope/none", "--csv", str(tmp_path / "y.csv")]) == 1
    (tmp_path / "bad.mcap").write_bytes(b"nope, not mcap")
    assert cli_main(["plot", str(tmp_path / "bad.mcap")]) == 2
    capsys.readouterr()
    assert cli_main(["record", "--info", str(f)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["messages"] == len(_sample_stream(6)) and not info["truncated"]
    assert info["keys"][K.fc_state]["count"] == 6


def test_replay_as_another_vehicle_and_bad_arguments(tmp_path) -> None:
    from zenav.services.recorder.cli import _retarget
    assert _retarget(K.fc_state, "uav7") == Keys("uav7").fc_state
    assert _retarget(K.fc_state, None) == K.fc_state
    f = tmp_path / "r.mcap"
    f.write_bytes(_record(_sample_stream(2)))
    assert cli_main(["replay", str(f), "--as-vehicle", "bad/name"]) == 2
    assert cli_main(["replay", str(f), "--speed", "-1"]) == 2
    assert cli_main(["replay", str(tmp_path / "missing.mcap")]) == 2


def test_sub_commands_wire_into_the_zenav_parser() -> None:
    """deploy/cli.py wires add_parsers into zenav's own sub-parsers: the commands parse."""
    from zenav.deploy.cli import build_parser
    from zenav.services.recorder.cli import cmd_export, cmd_plot, cmd_replay
    p = build_parser()
    a = p.parse_args(["replay", "f.mcap", "--speed", "4", "--vehicle", "uav2", "--connect", "tcp/127.0.0.1:1"])
    assert a.fn is cmd_replay and a.speed == 4 and a.vehicle == "uav2"
    assert p.parse_args(["export", "f.mcap", "--key", "fc/state", "--csv", "o.csv"]).fn is cmd_export
    assert p.parse_args(["plot", "f.mcap"]).fn is cmd_plot
    a = p.parse_args(["record", "--duration", "2", "--out", "x.mcap", "--set", "host.name=\"g\""])
    assert a.duration == 2 and callable(a.fn)
