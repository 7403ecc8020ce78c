"""The all-in-one sim mission, as `make sim` runs it: every service, both routers, the link,
the simulator; success means goal reached, landed, no collision, clearance >= 0.5 m."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zenav.testing import FAST_EKF, REPO

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]



def fly(scenario: str, tmp_path, attempt: int) -> tuple[subprocess.CompletedProcess, dict, object]:
    out = tmp_path / f"out{attempt}"
    env = {**os.environ, "ZENAV_DATA": str(tmp_path / f"data{attempt}")}
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "sim", "--scenario", scenario, "--isolated",
                        "--vehicle", f"mt{os.getpid()}", "--out", str(out), *FAST_EKF],
                       cwd=REPO, capture_output=True, text=True, timeout=400, env=env)
    return r, json.loads((out / "report.json").read_text()), out


# paper-truck: tests/integration/test_foxglove_live.py flies it, watched live in Foxglove
@pytest.mark.parametrize("scenario", ["popup"])
def test_mission_flies_to_success(scenario, tmp_path):
    # A whole simulated flight is not bit-reproducible (processes, timing): one failed attempt is
    # flown again, and both must fail for the test to fail.  Collisions fail at once.
    r, report, out = fly(scenario, tmp_path, 1)
    assert report["collisions"] == 0, report
    if not report["success"]:
        first = report.get("error")
        r, report, out = fly(scenario, tmp_path, 2)
        report["first_attempt_error"] = first
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted((out / "logs").glob("*.log")))
    assert r.returncode == 0 and report["success"], r.stdout[-3000:] + logs
    assert report["reached_goal"] and report["goal_error_m"] < 0.6
    assert report["collisions"] == 0
    assert report["min_clearance_m"] >= 0.5
    assert report["samples_lost"] == 0
    assert (out / "trajectory.png").stat().st_size > 10_000 and (out / "map.png").exists()
    if scenario == "popup":
        assert report["replans"] >= 1          # the pop-up obstacle forced a new global path
