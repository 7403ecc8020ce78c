"""Chaos scenarios in the suite (a CI-sized subset; the full set: `zenav chaos --scenario ...`).
Each flies the sim mission with every real process, the onboard router behind the fault proxy."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from zenav.testing import FAST_EKF, REPO, chaos_evidence

pytestmark = [pytest.mark.chaos, pytest.mark.slow, pytest.mark.timeout(480)]


def chaos(scenario: str, tmp_path) -> dict:
    """Run a scenario; a failed mission (not a collision) is flown once more: a whole simulated
    flight is not bit-reproducible, and both attempts must fail for the test to fail."""
    r = _chaos(scenario, tmp_path / "a1")
    if r["collisions"] == 0 and not r["success"]:
        first = r.get("error")
        r = _chaos(scenario, tmp_path / "a2")
        r["first_attempt_error"] = first
    return r


def _chaos(scenario: str, tmp_path) -> dict:
    out = tmp_path / "out"
    env = {**os.environ, "ZENAV_DATA": str(tmp_path / "data")}
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "chaos", "--scenario", scenario,
                        "--vehicle", f"ch{os.getpid()}", "--out", str(out), *FAST_EKF],
                       cwd=REPO, capture_output=True, text=True, timeout=460, env=env)
    report = json.loads((out / "report.json").read_text())
    report["_stdout"] = r.stdout[-3000:]
    report["_rc"] = r.returncode
    assert (out / "timeline.png").exists()
    return report


def _bench(scenario: str, tmp_path) -> tuple[dict, dict, str]:
    """One run of a scenario through `zenav bench chaos`: (its report, the summary row, stdout)."""
    out, js = tmp_path / "bench", tmp_path / "bench.json"
    env = {**os.environ, "ZENAV_DATA": str(tmp_path / "data")}
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "bench", "chaos", "--scenario", scenario,
                        "--runs", "1", "--out", str(out), "--json", str(js)],
                       cwd=REPO, capture_output=True, text=True, timeout=460, env=env)
    data = json.loads(js.read_text())
    assert (out / "timelines" / f"{scenario}-1.png").exists() and (out / "summary.md").exists()
    return data["runs"][scenario][0], data["summary"][0], r.stdout + r.stderr[-2000:]


def test_dropout_5s_is_detected_survived_and_nothing_is_lost(tmp_path):
    """Through `zenav bench chaos` (one run; a failed mission that did not collide is flown once
    more, as in chaos())."""
    at = tmp_path / "a1"
    r, row, out = _bench("dropout-5s", at)
    if not r["success"] and r.get("collisions") == 0:
        at = tmp_path / "a2"
        r, row, out = _bench("dropout-5s", at)
    why = chaos_evidence(r, at / "bench" / "dropout-5s" / "run-1")
    assert r["success"] and row["successes"] == row["runs"] == 1, out
    assert r["collisions"] == 0 and row["collisions"] == 0
    assert r["detect_delay_s"] is not None and r["detect_delay_s"] < 1.5, why
    assert r["resume_delay_s"] is not None and r["resume_delay_s"] < 3.0, why
    assert row["resume_delay_s_median"] == row["resume_delay_s_max"] == r["resume_delay_s"]
    assert r["samples_missing"] == 0 and row["samples_missing_total"] == 0, why
    # the vehicle's own bus never stalled: a lost ground link must not hold onboard traffic
    # (one fresh-clone run in about eleven saw 3.05 s, and the vehicle braked on stale inputs)
    assert r["onboard_bus_gap_s"] is not None and r["onboard_bus_gap_s"] < 1.0, why
    # policy "continue": the vehicle kept flying its path while the ground was away
    assert r["speed_while_link_down_mps"] is not None and r["speed_while_link_down_mps"] > 0.3, why
    assert [f["mode"] for f in r["faults"]][:2] == ["blackhole", "pass"]
    assert "| dropout-5s | 1/1 | 0 |" in out


def test_kill_each_service_comes_back_within_2s_and_the_vehicle_brakes(tmp_path):
    r = chaos("kill-each", tmp_path)
    assert r["_rc"] == 0 and r["success"], r["_stdout"]
    assert r["collisions"] == 0
    back = r["respawn_s"]
    assert set(back) >= {"onboard/lidar", "onboard/local_planner", "onboard/fc_bridge",
                         "ground/mapper", "ground/global_planner"}
    # typically about a second, but a Python start-up is ~0.5 s of CPU and a busy 2-core
    # machine stretches it: the per-run timing is the chaos report's (zenav chaos), not a bound
    assert all(v is not None and v < 2.0 for v in back.values()), back
    brake, fc_back = r["brake_s"], r["fc_link_back_s"]
    # the local planner killed: fc_bridge brakes at once, however soon a new planner is back
    lp = brake["onboard/local_planner"]
    assert lp is not None and lp < 2.0, brake
    # fc_bridge killed: the autopilot brakes after GUID_TIMEOUT (1 s) unless a new bridge
    # streams again first (seen from the ground only once a bridge publishes fc/state)
    fb, fl = brake["onboard/fc_bridge"], fc_back["onboard/fc_bridge"]
    assert (fb is not None and fb < 2.5) or (fl is not None and fl < 1.5), (brake, fc_back)
    assert r["samples_missing"] == 0
