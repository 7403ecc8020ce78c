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
from zenav.testing import REPO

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
    r, text = _chaos(sitl_binary, tmp_path / "a1")
    assert r.get("collisions") == 0, text[-4000:]
    if not r.get("success"):                    # as the emulator's chaos tests: one more flight
        first = r.get("error")
        r, text = _chaos(sitl_binary, tmp_path / "a2")
        r["first_attempt_error"] = first
    assert r.get("success") and r["collisions"] == 0, text[-4000:]
    assert "autopilot ardupilot-sitl" in text
    assert [f["mode"] for f in r["faults"]][:2] == ["blackhole", "pass"]
    assert r["detect_delay_s"] is not None and r["detect_delay_s"] < 1.5, r["detect_delay_s"]
    assert r["resume_delay_s"] is not None and r["resume_delay_s"] < 3.0, r["resume_delay_s"]
    assert r["samples_missing"] == 0
    # the onboard half flew on while the ground was away (policy "continue")
    assert r["speed_while_link_down_mps"] is not None and r["speed_while_link_down_mps"] > 0.3
    assert (tmp_path / "a1" / "timeline.png").exists() or (tmp_path / "a2" / "timeline.png").exists()
