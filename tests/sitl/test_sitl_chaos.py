"""A link fault with real firmware: `zenav chaos --scenario dropout-5s --autopilot ardupilot-sitl`
cuts the link between the two routers for 5 s while ArduCopter SITL flies the paper-truck
mission in the pybullet world.  The onboard half (local planner, fc_bridge, SITL) keeps the
vehicle safe on its own; the ground sees the loss, and every telemetry sample comes back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from zenav.proc import child_setup, stop_group
from zenav.testing import REPO, chaos_evidence

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _chaos(sitl: str, out: Path) -> tuple[dict, str]:
    argv = [sys.executable, "-m", "zenav.deploy.cli", "chaos", "--scenario", "dropout-5s",
            "--autopilot", "ardupilot-sitl", "--sitl", sitl, "--vehicle", f"sc{os.getpid()}", "--out", str(out)]
    env = {**os.environ, "ZENAV_DATA": str(out.parent / f"{out.name}-data")}
    log = out.parent / f"{out.name}.log"
    with open(log, "w") as f:
        p = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                             preexec_fn=child_setup, env=env)
        try:
            p.wait(timeout=800)
        finally:
            stop_group(p)
    text = log.read_text()
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    return report, text


def test_a_5s_link_dropout_is_survived_on_arducopter_sitl(sitl_binary: str, tmp_path: Path) -> None:
    out = tmp_path / "a1"
    r, text = _chaos(sitl_binary, out)
    assert r.get("collisions") == 0, text[-4000:]
    if not r.get("success"):                    # as the emulator's chaos tests: one more flight
        first = r.get("error")
        out = tmp_path / "a2"
        r, text = _chaos(sitl_binary, out)
        r["first_attempt_error"] = first
    why = chaos_evidence(r, out)
    assert r.get("success") and r["collisions"] == 0, text[-4000:]
    assert "autopilot ardupilot-sitl" in text
    assert [f["mode"] for f in r["faults"]][:2] == ["blackhole", "pass"], why
    assert r["detect_delay_s"] is not None and r["detect_delay_s"] < 1.5, why
    assert r["resume_delay_s"] is not None and r["resume_delay_s"] < 3.0, why
    assert r["samples_missing"] == 0, why
    # the vehicle's own bus never stalled: a lost ground link must not hold onboard traffic
    assert r["onboard_bus_gap_s"] is not None and r["onboard_bus_gap_s"] < 1.0, why
    # the onboard half flew on while the ground was away (policy "continue")
    assert r["speed_while_link_down_mps"] is not None and r["speed_while_link_down_mps"] > 0.3, why
    assert (out / "timeline.png").exists()
