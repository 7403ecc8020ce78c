"""Recorder against a real router: the service records, survives kill -9 up to the crash, and
``zenav replay`` re-publishes the same payloads in the same order."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.proc import child_setup as _child_setup
from zenav.recording.mcapio import McapRecorder, read_all
from zenav.testing import REPO, stop_process, wait_for

K = Keys("uav1")


def _messages(n: int) -> list[tuple[str, m.Message]]:
    out: list[tuple[str, m.Message]] = []
    for i in range(n):
        out.append((K.fc_state, m.VehicleState(seq=i, position=(0.1 * i, 0.0, 1.0))))
        if i % 3 == 0:
            out.append((K.scan, m.Scan(seq=i, angles=np.linspace(0, 6, 360, dtype=np.float32),
                                       ranges=np.full(360, 2.0 + i * 0.01, np.float32))))
    return out


@pytest.mark.timeout(60)
def test_service_recording_survives_kill9(procs, router_port, bus_factory, tmp_path: Path) -> None:
    out_dir = tmp_path / "rec"
    p = procs.start("run", "recorder", "--connect", f"tcp/127.0.0.1:{router_port}",
                    "--set", f'services.recorder.out_dir="{out_dir}"',
                    "--set", "services.recorder.flush_period_s=0.2", name="recorder")
    bus = bus_factory(router_port)
    assert wait_for(lambda: bus.alive(K.health("recorder-local"), 0.5), 20), procs.output(p)
    pubs = {K.fc_state: bus.publisher(K.fc_state, m.VehicleState),
            K.scan: bus.publisher(K.scan, m.Scan, bulk=True)}
    time.sleep(0.3)                    # the recorder's subscription reaches the router
    sent = []
    for key, msg in _messages(60):
        pubs[key].put(msg)
        sent.append((key, msg.encode()))
        time.sleep(0.01)
    time.sleep(0.8)                    # > flush period: everything is on disk
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=5)
    files = list(out_dir.glob("uav1-*.mcap"))
    assert len(files) == 1
    recs, res = read_all(files[0])
    assert res.truncated               # no footer: it was killed
    # control (fc/state) and bulk (scan) travel on different priorities, so Zenoh keeps the
    # order per key, not across them: every sample is there, in order, per key
    for key in pubs:
        got = [m.decode_any(r.payload).seq for r in recs if r.key == key]
        want = [m.decode_any(b).seq for k, b in sent if k == key]
        assert got == want, key
    assert any(r.key == K.health("recorder-local") for r in recs)   # its own heartbeat too


@pytest.mark.timeout(60)
def test_replay_reproduces_messages_in_order(router_port, bus_factory, tmp_path: Path) -> None:
    f = tmp_path / "in.mcap"
    stream = [(k, msg.encode()) for k, msg in _messages(40)]
    with McapRecorder(f) as rec:
        for i, (k, b) in enumerate(stream):
            rec.write(k, b, log_time_ns=10**18 + i * 5_000_000)   # 5 ms apart: 0.4 s in all
    bus = bus_factory(router_port)
    got: list[tuple[str, bytes]] = []
    wanted = {K.fc_state, K.scan}      # the router's own heartbeat also flows on health/*
    bus.session.declare_subscriber(K.everything, lambda s: got.append(
        (str(s.key_expr), s.payload.to_bytes())) if str(s.key_expr) in wanted else None)
    time.sleep(0.3)
    p = subprocess.Popen([sys.executable, "-m", "zenav.services.recorder.cli", "replay", str(f),
                          "--speed", "2", "--quiet", "--connect", f"tcp/127.0.0.1:{router_port}"],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         preexec_fn=_child_setup)
    try:
        out, _ = p.communicate(timeout=30)
    finally:
        stop_process(p)
    assert p.returncode == 0, out.decode()
    assert f"replayed {len(stream)}/{len(stream)}".encode() in out
    assert wait_for(lambda: len(got) >= len(stream), 5)
    assert got == stream               # same keys, same bytes, same order


@pytest.mark.timeout(60)
def test_record_command_with_duration(router_port, bus_factory, tmp_path: Path) -> None:
    out = tmp_path / "cli.mcap"
    p = subprocess.Popen([sys.executable, "-m", "zenav.services.recorder.cli", "record", "--out", str(out),
                          "--duration", "3", "--connect", f"tcp/127.0.0.1:{router_port}"],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         preexec_fn=_child_setup)
    try:
        bus = bus_factory(router_port)
        pub = bus.publisher(K.fc_state, m.VehicleState)
        assert wait_for(lambda: out.exists(), 10)
        time.sleep(0.5)
        for i in range(20):
            pub.put(m.VehicleState(seq=i))
            time.sleep(0.02)
        text, _ = p.communicate(timeout=30)
    finally:
        stop_process(p)
    assert p.returncode == 0, text.decode()
    recs, res = read_all(out)
    assert not res.truncated                       # stopped cleanly: summary and footer written
    assert [m.decode_any(r.payload).seq for r in recs if r.key == K.fc_state] == list(range(20))
