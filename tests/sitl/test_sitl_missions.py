"""`zenav sim --autopilot ardupilot-sitl`: the seed's missions flown end to end by real ArduCopter
firmware (SITL) in the pybullet world, everything else as in sim mode (both routers, every
service, the emulated RPLidar, fc_bridge on a real UDP link).  Each run takes free ports
(``--isolated``) and its own SITL instance; the process group is stopped in ``finally``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenav.proc import child_setup, stop_group
from zenav.testing import REPO

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

WALL: dict[str, float] = {}


def fly(sitl: str, scenario: str, out: Path, *extra: str) -> tuple[dict, float, str]:
    # free ports, and a vehicle name of its own: the emulated RPLidar's pty path carries it
    argv = [sys.executable, "-m", "zenav.deploy.cli", "sim", "--autopilot", "ardupilot-sitl", "--sitl", sitl,
            "--scenario", scenario, "--isolated", "--vehicle", f"st{os.getpid()}", "--out", str(out), *extra]
    log = out.parent / f"{out.name}.log"
    t0 = time.monotonic()
    with open(log, "w") as f:
        p = subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                             preexec_fn=child_setup)
        try:
            p.wait(timeout=800)
        finally:
            stop_group(p)
    wall = time.monotonic() - t0
    text = log.read_text()
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    sim_log = out / "logs" / "onboard_sim.log"
    head = sim_log.read_text()[:6000] if sim_log.is_file() else ""      # where SITL started
    return report, wall, f"--- onboard_sim.log (start)\n{head}\n--- zenav sim\n{text}"


def fly_to_success(sitl: str, scenario: str, tmp_path: Path, *extra: str) -> tuple[dict, float, str]:
    """As tests/integration/test_mission.py: the services' timing is not reproducible, so one
    failed attempt is flown again (a collision fails at once)."""
    report, wall, text = fly(sitl, scenario, tmp_path / f"{scenario}-1", *extra)
    assert report.get("collisions") == 0, text[-3000:]
    if not report.get("success"):
        first = report.get("error")
        report, wall, text = fly(sitl, scenario, tmp_path / f"{scenario}-2", *extra)
        report["first_attempt_error"] = first
    assert report.get("success"), text[-4000:]
    return report, wall, text


@pytest.mark.parametrize("scenario", ["paper-truck", "popup"])
def test_the_seeds_mission_flies_on_arducopter_sitl(sitl_binary: str, tmp_path: Path, scenario: str) -> None:
    report, wall, text = fly_to_success(sitl_binary, scenario, tmp_path)
    assert report["reached_goal"] and report["collisions"] == 0
    assert report["restarts"] == {}
    assert "ArduCopter SITL -I" in text
    if scenario == "popup":
        assert report["replans"] >= 1           # the pop-up blocked the first path
    WALL[scenario] = wall
    print(f"{scenario}: {wall:.1f} s wall, flight {report['flight_time_s']} s, "
          f"real-time factor {report['realtime_factor']}")


def test_speedup_4_flies_paper_truck_faster_than_real_time(sitl_binary: str, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    report, wall, text = fly_to_success(sitl_binary, "paper-truck", tmp_path, "--speedup", "4")
    assert report["collisions"] == 0
    # lockstep: SITL paces the physics at 4x; how close it gets depends on the machine's load (a
    # quiet 2-core machine: 3.4), so the check is only that it ran faster than real time
    assert "Setting SIM_SPEEDUP=4" in text
    assert report["realtime_factor"] > 1.0, report["realtime_factor"]
    with capsys.disabled():
        base = WALL.get("paper-truck")
        print(f"\npaper-truck --speedup 4: {wall:.1f} s wall, real-time factor {report['realtime_factor']}"
              + (f"; real time: {base:.1f} s wall, ratio {wall / base:.2f}" if base else ""))
    if base:
        assert wall < 0.9 * base
