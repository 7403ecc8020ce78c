"""The CARMEN readers and the SLAM benchmark on real logs: the excerpts in tests/data/slam
(mit-csail: FLASER 361 beams; aces: FLASER 180 beams with ODOM lines; fr-clinic: ROBOTLASER1
with the laser 0.22 m ahead of the robot), measured with the Kuemmerle et al. 2009 relations
metric.  Over the first few hundred scans the wheel odometry of aces and fr-clinic has not
drifted yet (0.04 and 0.02 m) and the SLAM is 0.06-0.07 m: beating odometry on every log
is the loop-closure issue's work; here the SLAM must stay within its measured accuracy and
beat odometry where it already does (mit-csail: 0.024 m against 0.044 m)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from zenav.recording.carmen import LaserRecord, OdomRecord, iter_log, read_lasers, read_relations
from zenav.services.mapper import bench
from zenav.services.mapper.evaluate import relation_errors
from zenav.testing import SLAM_DATA

# excerpt -> (laser lines, beams per line, relations)
LOGS = {"mit-csail-600": (600, {361}, 324), "aces-500": (500, {180}, 78),
        "fr-clinic-400": (400, {180, 181}, 157)}
# excerpt -> mean translational error the SLAM must stay under (measured 0.024, 0.060, 0.068 m)
BOUND_M = {"mit-csail-600": 0.04, "aces-500": 0.09, "fr-clinic-400": 0.10}


def _paths(name: str) -> tuple[Path, Path]:
    return SLAM_DATA / f"{name}.clf.gz", SLAM_DATA / f"{name}.relations"


@pytest.mark.parametrize("name", sorted(LOGS))
def test_each_excerpt_reads_with_its_relations(name: str) -> None:
    log, rel = _paths(name)
    n, beams, n_rel = LOGS[name]
    records = list(iter_log(log))
    lasers = [r for r in records if isinstance(r, LaserRecord)]
    assert len(lasers) == n
    assert {r.ranges.size for r in lasers} <= beams
    assert all(r.angles.size == r.ranges.size for r in lasers)
    assert all(np.all(np.diff(r.angles) > 0) for r in lasers)
    stamps = np.array([r.stamp for r in lasers])
    assert np.all(np.diff(stamps) > 0)
    if name.startswith("aces"):
        assert any(isinstance(r, OdomRecord) for r in records)
        assert lasers[0].max_range == pytest.approx(50.0)
    if name.startswith("fr-clinic"):
        # ROBOTLASER1 carries both poses: the laser sits 0.22 m ahead of the robot
        r = lasers[-1]
        off = math.hypot(r.laser_pose[0] - r.odom[0], r.laser_pose[1] - r.odom[1])
        assert off == pytest.approx(0.22, abs=0.01)
    rels = read_relations(rel)
    assert len(rels) == n_rel
    # every relation names two scans of the excerpt
    assert errors_of(stamps, np.array([r.laser_pose for r in lasers]), rels).unmatched == 0


def errors_of(stamps, poses, rels):
    return relation_errors(stamps, poses, rels)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(LOGS))
def test_slam_on_a_real_log_keeps_its_accuracy(name: str, tmp_path: Path) -> None:
    log, rel = _paths(name)
    lasers = read_lasers(log)
    rels = read_relations(rel)
    odometry = errors_of([r.stamp for r in lasers], np.array([r.laser_pose for r in lasers]), rels)
    out = tmp_path / "slam.json"
    assert bench.main(["--log", str(log), "--relations", str(rel), "--json", str(out),
                       "--synthetic-beams", "0", "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert res["scans"] == len(lasers) and res["relations_used"] == len(rels)
    odo = float(np.mean(odometry.trans))
    assert res["trans_error_m_mean"] < BOUND_M[name], (res["trans_error_m_mean"], odo)
    if name.startswith("mit-csail"):
        assert res["trans_error_m_mean"] < odo, (res["trans_error_m_mean"], odo)   # 0.024 < 0.044 m
