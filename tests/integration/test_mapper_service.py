"""The mapper service on a real log through real processes: poses, deltas, the full map in
parts, health counters, resume."""

from __future__ import annotations

import re

import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.occupancy import MapCopy, fetch_map
from zenav.testing import CSAIL, wait_for

K = Keys("uav1")
pytestmark = pytest.mark.slow


def test_mapper_maps_a_replayed_log_serves_the_grid_and_resumes(procs, router_port, bus_factory, tmp_path):
    bus = bus_factory(router_port)
    poses: list[m.Pose] = []
    copy = MapCopy()
    deltas: list[m.GridDelta] = []
    health: list[m.Health] = []
    bus.subscribe(K.slam_pose, m.Pose, lambda p, k: poses.append(p))
    bus.subscribe(K.map_grid, m.GridDelta, lambda d, k: deltas.append(d))
    bus.subscribe(K.health("mapper"), m.Health, lambda h, k: health.append(h))
    connect = ("--connect", f"tcp/127.0.0.1:{router_port}")
    env = {"ZENAV_DATA": str(tmp_path / "data")}
    mapper = procs.start("run", "mapper", *connect, "--set", "services.mapper.use_odometry=false",
                         "--set", "services.mapper.publish_period_s=0.5", env=env, name="mapper")
    assert wait_for(lambda: health, 30.0), procs.output(mapper)
    lidar = procs.start("run", "lidar", "--source", "replay", "--file",
                        str(CSAIL), "--speed", "4",
                        "--set", "services.lidar.max_range=80.0", *connect, name="lidar")
    assert wait_for(lambda: len(poses) >= 150, 90.0, 0.5), procs.output(mapper)[-2000:]
    # the vehicle moved, and every pose came with a quality
    xy = np.array([(p.x, p.y) for p in poses])
    assert np.ptp(xy[:, 0]) + np.ptp(xy[:, 1]) > 2.0
    assert all(0.0 <= p.quality <= 1.0 for p in poses)
    # deltas received in order rebuild exactly the map the query returns (as tiles, in parts)
    lidar.terminate()
    lidar.wait(10)
    answers: list = []

    def answered() -> bool:
        a = fetch_map(bus, K.map_grid, 3.0)
        answers.append(a)
        return a is not None and a[0].seq == deltas[-1].seq

    assert wait_for(answered, 10.0)
    full = MapCopy()
    full.set_full(answers[-1])
    assert all(isinstance(p, m.MapTiles) for p in answers[-1])
    first = next(i for i, d in enumerate(deltas) if d.base_seq == 0)
    for d in deltas[first:]:
        assert copy.apply(d)
    assert copy.seq == full.seq and copy.epoch == full.epoch
    assert copy.tiles.keys() == full.tiles.keys()
    assert np.array_equal(copy.cells, full.cells) and copy.origin == full.origin
    occupied = int((full.cells >= 50).sum())
    free = int(((full.cells >= 0) & (full.cells < 50)).sum())
    assert occupied > 500 and free > occupied
    # the health counters the mission report quotes: CPU per scan, the map's memory
    c = health[-1].counters
    assert 0 < c["scan_cpu_us_median"] < 1_000_000 and c["map_bytes"] > c["map_tiles"] * 20_000
    assert c["map_delta_bytes"] > 0 and c["map_published_bytes"] > 0
    # the loop-closing back end runs in the service: keyframes, searches, their counters
    assert c["keyframes"] > 50 and c["loop_searches"] > 0 and "loop_closures" in c, c
    # a restarted mapper resumes the saved map and its pose graph (saved on exit)
    processed = health[-1].counters["scans_processed"]
    keyframes, closures = c["keyframes"], c["loop_closures"]
    mapper.terminate()
    assert mapper.wait(20) == 0
    assert (tmp_path / "data/mapper-uav1.npz").exists()
    health.clear()
    mapper2 = procs.start("run", "mapper", *connect, "--set", "services.mapper.use_odometry=false", env=env,
                          name="mapper2")
    # (the last heartbeat before the stop may lag the final count by a second of scans)
    assert wait_for(lambda: health and health[-1].counters.get("scans_processed", 0) >= processed, 30.0), \
        procs.output(mapper2)
    assert "resumed the map" in procs.output(mapper2)
    c2 = health[-1].counters
    assert c2["keyframes"] >= keyframes and c2["loop_closures"] >= closures, (c, c2)
    resumed = re.search(r"resumed the map from \S+ \((\d+) scans, (\d+) keyframes", procs.output(mapper2))
    assert resumed and int(resumed.group(2)) >= keyframes, procs.output(mapper2)[-1500:]
