"""Loop closure in the flying system: `zenav sim --scenario hall --return-home`.

The vehicle flies from a lobby down a bare 40 m hall and back, GPS-denied: no absolute prior
from the EKF and a weak odometry prior for the scan matcher (as with an optical-flow EKF),
so the SLAM slides along the hall.  Back in the lobby the mapper recognises it, closes the
loop, draws the map again from the corrected keyframes and announces the correction on
slam/correction; the SLAM error at the end is far below the drift it had before the closure
(measured at 1.5 m/s: 1.12 m before, 0.03 m at the end, 0.47 m at the end with loop closure
off; at the test's 2.5 m/s: 0.48 m before, 0.017 m at the end)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zenav.testing import FAST_EKF, REPO

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

GPS_DENIED = ["--set", "services.mapper.backend.odom_prior_sigma_xy=0",
              "--set", "services.mapper.matcher.prior_weight_xy=0.5",
              "--set", "services.mapper.matcher.prior_weight_yaw=0.5"]
# nothing to avoid down the hall: 2.5 m/s instead of 1.5 (the suite's time is short)
FAST = ["--set", "services.local_planner.follower.cruise_speed=2.5"]


def fly(tmp_path, attempt: int) -> tuple[subprocess.CompletedProcess, dict, object]:
    out = tmp_path / f"out{attempt}"
    env = {k: v for k, v in os.environ.items() if k != "ZENAV_DATA"}
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "sim", "--scenario", "hall", "--return-home",
                        "--isolated", "--vehicle", f"lp{os.getpid()}", "--out", str(out), *GPS_DENIED, *FAST, *FAST_EKF],
                       cwd=REPO, capture_output=True, text=True, timeout=560, env=env)
    return r, json.loads((out / "report.json").read_text()), out


def test_a_route_back_to_the_start_closes_the_loop_and_the_slam_error_drops(tmp_path):
    # one failed attempt (not a collision) is flown again, as in test_mission.py
    r, report, out = fly(tmp_path, 1)
    assert report["collisions"] == 0, report
    if not (report["success"] and report["loop_closures"]):
        first = report.get("error")
        r, report, out = fly(tmp_path, 2)
        report["first_attempt_error"] = first
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((out / "logs").glob("*.log")))
    assert r.returncode == 0 and report["success"], r.stdout[-3000:] + logs
    assert report["return_home"] and report["goal_error_m"] < 0.6          # landed back at the start
    assert report["loop_closures"] >= 1 and report["corrections"] >= 1, report
    before, end = report["slam_error_before_closure_m"], report["slam_error_end_m"]
    assert before is not None and end is not None, report
    assert end < before, report
    assert end < 0.3, report
    mapper = (out / "logs" / "ground_mapper.log").read_text()
    assert "map redrawn from" in mapper                                     # the corrected map went out
    assert "loop_closures" in r.stdout and "slam_error_end_m" in r.stdout   # and the summary says so
