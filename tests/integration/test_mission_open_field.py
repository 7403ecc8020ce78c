"""Open space is free space: `zenav sim --scenario open-field` flies 100 m across an empty field.

Beyond the first ~12 m nothing is within the lidar's range, so most scans have no return at all:
the lidar must publish them (every beam +inf), the local planner must fly on them instead of
braking on a stale scan, and the mapper must follow odometry through them (its pose neither
freezes nor jumps) while it clears the field as free space.  One flight (the suite's time
budget, at 2.5 m/s instead of the default 1.5: nothing to avoid, and the suite's time is short);
the mission's flight timeout follows the route's length."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zenav.testing import FAST_EKF, REPO

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def test_flies_across_an_empty_field_on_scans_without_returns(tmp_path):
    out = tmp_path / "out"
    # no ZENAV_DATA: zenav sim keeps the run's state under --out, not in the user's data folder
    env = {k: v for k, v in os.environ.items() if k != "ZENAV_DATA"}
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "sim", "--scenario", "open-field", "--isolated",
                        "--vehicle", f"of{os.getpid()}", "--out", str(out),
                        "--set", "services.local_planner.follower.cruise_speed=2.5", *FAST_EKF],
                       cwd=REPO, capture_output=True, text=True, timeout=560, env=env)
    report = json.loads((out / "report.json").read_text())
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((out / "logs").glob("*.log")))
    assert report["collisions"] == 0, report
    assert r.returncode == 0 and report["success"], r.stdout[-3000:] + logs
    assert report["reached_goal"] and report["goal_error_m"] < 0.6
    assert report["goal_local"] == [100.0, 0.0]
    assert "isolated ports: ground router tcp/127.0.0.1:" in r.stdout
    assert any((out / "data").rglob("*")), "the mapper's state is not under --out"
    # for most of the flight the lidar saw nothing at all, and the vehicle flew on regardless
    assert report["scans_without_returns_fraction"] > 0.5, report
    # the mapper's pose followed the vehicle through the open field on odometry: a frozen pose
    # would end tens of metres behind, lost odometry increments metres short.  What is left is
    # the heading of the last matches near the shed (under a degree: 1-1.5 m at 100 m).
    assert report["slam_error_m_max"] is not None and report["slam_error_m_max"] < 3.0, report
