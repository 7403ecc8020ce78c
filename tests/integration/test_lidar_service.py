"""The lidar service publishing a real log: every scan of the mit-csail excerpt reaches a subscriber."""

from __future__ import annotations

import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import CSAIL, CSAIL_SCANS, wait_for

K = Keys("uav1")


@pytest.mark.slow
def test_replay_of_mit_csail_publishes_every_scan_of_361_beams(procs, router_port, bus_factory):
    bus = bus_factory(router_port)
    scans: list[m.Scan] = []
    health: list[m.Health] = []
    bus.subscribe(K.scan, m.Scan, lambda s, k: scans.append(s))
    bus.subscribe(K.health("lidar"), m.Health, lambda h, k: health.append(h))
    svc = procs.start("run", "lidar", "--source", "replay", "--file", str(CSAIL),
                      "--speed", "25", "--set", "services.lidar.max_range=100.0",
                      "--connect", f"tcp/127.0.0.1:{router_port}", name="lidar")
    assert wait_for(lambda: health and health[-1].counters.get("published", 0) >= CSAIL_SCANS, 120.0, 0.5), \
        procs.output(svc)
    assert wait_for(lambda: len(scans) == CSAIL_SCANS, 5.0), len(scans)
    c = health[-1].counters
    # 361 beams per log line; CARMEN's max-range "no return" readings travel as +inf beams
    # (nothing within range_max: the log's own max range, under the filter's 100 m)
    assert c["beams_in"] == CSAIL_SCANS * 361
    assert c["beams_out"] == sum(len(s.ranges) for s in scans)
    assert c["beams_in"] - c["beams_out"] == c["dropped_beams"] == c["dropped_min_range"] + c["dropped_invalid"]
    assert c["no_return"] == sum(int(s.no_return.sum()) for s in scans) > 0
    assert all(len(s.angles) == len(s.ranges) <= 361 for s in scans)
    assert all(0.15 < s.range_max <= 100.0 for s in scans)
    assert [s.seq for s in scans] == sorted(s.seq for s in scans)


def test_replay_of_a_zenav_recording_publishes_its_scans(procs, router_port, bus_factory, tmp_path):
    import numpy as np

    from zenav.recording.mcapio import McapRecorder
    rec = tmp_path / "flight.mcap"
    sent = []
    with McapRecorder(rec) as w:
        for i in range(30):
            s = m.Scan(seq=i, angles=np.linspace(0, 6.2, 400, dtype=np.float32),
                       ranges=np.full(400, 1.0 + i * 0.1, np.float32), range_max=25.0)
            sent.append(s)
            w.write(K.scan, s.encode(), log_time_ns=int(1e9 + i * 1e8))
            w.write(K.fc_state, m.VehicleState(seq=i).encode(), log_time_ns=int(1e9 + i * 1e8 + 5e7))
        w.write(K.scan, b"\x93 corrupt sample", log_time_ns=int(5e9))
    bus = bus_factory(router_port)
    got: list[m.Scan] = []
    health: list[m.Health] = []
    bus.subscribe(K.scan, m.Scan, lambda s, k: got.append(s))
    bus.subscribe(K.health("lidar"), m.Health, lambda h, k: health.append(h))
    svc = procs.start("run", "lidar", "--source", "replay", "--file", str(rec), "--speed", "5",
                      "--connect", f"tcp/127.0.0.1:{router_port}", name="lidar")
    assert wait_for(lambda: health and health[-1].counters.get("invalid_samples") == 1, 30.0, 0.2), \
        procs.output(svc)
    assert wait_for(lambda: len(got) == 30, 5.0), len(got)
    assert [float(s.ranges[0]) for s in got] == [float(s.ranges[0]) for s in sent]
    assert health[-1].counters["published"] == 30


def test_open_ground_revolutions_are_published_as_scans_without_returns(procs, router_port, bus_factory, tmp_path):
    """The lidar in open ground: the (emulated) RPLidar answers every beam with distance 0.
    The service publishes each revolution as a scan whose beams are all +inf, with the range
    the device can vouch for, instead of dropping it as empty (which left the local planner
    braking on a stale scan)."""
    import math

    import numpy as np

    from zenav.sim.rplidar_emu import EmulatedRPLidar

    def nothing() -> tuple[np.ndarray, np.ndarray]:
        return np.arange(720) * (2 * math.pi / 720), np.zeros(720)

    bus = bus_factory(router_port)
    got: list[m.Scan] = []
    health: list[m.Health] = []
    bus.subscribe(K.scan, m.Scan, lambda s, k: got.append(s))
    bus.subscribe(K.health("lidar"), m.Health, lambda h, k: health.append(h))
    with EmulatedRPLidar(nothing, device_path=tmp_path / "rplidar"):
        svc = procs.start("run", "lidar", "--port", str(tmp_path / "rplidar"), "--set", "services.lidar.level=false",
                          "--connect", f"tcp/127.0.0.1:{router_port}", name="lidar")
        assert wait_for(lambda: len(got) >= 10, 60.0, 0.2), procs.output(svc)
        assert wait_for(lambda: health and health[-1].counters.get("scans_without_returns", 0) >= 5, 30.0, 0.2), \
            procs.output(svc)
    assert all(len(s.ranges) > 600 and np.isposinf(s.ranges).all() for s in got)
    assert all(s.range_max == pytest.approx(16.383) for s in got)     # the protocol's reach
    assert health[-1].counters.get("empty_scans", 0) == 0
