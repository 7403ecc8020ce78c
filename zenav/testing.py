"""Test helpers shared by the suite (and usable by benchmarks): free ports, real routers,
real zenav processes, polling.

Everything started through :class:`Procs` is stopped by PID (its process group) in
``stop_all()``; children also get PR_SET_PDEATHSIG so a killed pytest leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from zenav.proc import child_setup, stop_group

REPO = Path(__file__).resolve().parents[1]
# Real lidar logs in the repository: compressed excerpts (tests/data/slam/README.md).
SLAM_DATA = REPO / "tests" / "data" / "slam"
CSAIL = SLAM_DATA / "mit-csail-600.clf.gz"         # 600 scans of 361 beams
CSAIL_SCANS = 600


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


stop_process = stop_group     # SIGTERM the group, SIGKILL after a grace

#: ``zenav sim`` / ``zenav chaos`` options of the suite's flights: the emulated autopilot's EKF is
#: ready 2 s after start instead of 8 s.  The wait itself is tested with fc_bridge
#: (tests/integration/test_fc_bridge_emulator.py); in every mission it would only cost suite time.
FAST_EKF = ("--set", "services.sim.ekf_ready_s=2")


class Procs:
    """Starts zenav subprocesses (``python -m zenav.deploy.cli ...``) and stops them all."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.n = 0

    def start(self, *args: str, env: dict | None = None, name: str | None = None) -> subprocess.Popen:
        self.n += 1
        log = open(self.tmp / f"{name or args[0]}-{self.n}.log", "w")
        # Services keep state (maps, recordings) under ZENAV_DATA: the test's own folder.
        base_env = {**os.environ, "ZENAV_DATA": str(self.tmp / "data")}
        p = subprocess.Popen([sys.executable, "-m", "zenav.deploy.cli", *args], cwd=REPO,
                             stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             env={**base_env, **(env or {})}, preexec_fn=child_setup)
        p.log_path = Path(log.name)  # type: ignore[attr-defined]
        log.close()
        self.procs.append(p)
        return p

    def router(self, port: int, connect: list[int] = (), host: str = "test") -> subprocess.Popen:
        args = ["router", "--listen", f"tcp/127.0.0.1:{port}", "--set", f'host.name="{host}"']
        for c in connect:
            args += ["--router-connect", f"tcp/127.0.0.1:{c}"]
        p = self.start(*args, name=f"router-{host}")
        wait_port(port)
        return p

    def output(self, p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text()  # type: ignore[attr-defined]

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            stop_process(p)


def chaos_evidence(report: dict, run_dir: Path) -> str:
    """What a failed chaos assertion shows: the report's link numbers, and the onboard local
    planner's own account of its modes and of the link (a brake on stale inputs names the input
    and its age), from ``run_dir/logs``."""
    keys = ("success", "error", "first_attempt_error", "collisions", "detect_delay_s", "resume_delay_s",
            "samples_missing", "speed_while_link_down_mps", "onboard_bus_gap_s", "onboard_stalls", "faults")
    log = run_dir / "logs" / "onboard_local_planner.log"
    lines = log.read_text().splitlines() if log.is_file() else [f"(no {log})"]
    said = [ln for ln in lines if " mode " in ln or " link " in ln]
    return json.dumps({k: report.get(k) for k in keys}) + "\n" + "\n".join(said[-40:])


def wait_for(pred: Callable[[], object], timeout_s: float, period_s: float = 0.02) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(period_s)
    return pred()


#: an 8 m x 4 m room with the sensor off-centre: no rotational or mirror symmetry, so a wrong
#: sweep direction or angle offset shows up as range errors of metres (lidar tests)
ROOM_MIN = (-3.0, -1.5)
ROOM_MAX = (5.0, 2.5)


def wall_room(top: bool, middle: bool = False):
    """int8 grid at 0.1 m of a 30 m x 20 m room with a wall at x = 10 m, with gaps at the top
    (y 15-19 m) and / or in the middle (y 8-12 m: on the straight line y = 10 m): the global
    planner's tests of replans and background improvement."""
    import numpy as np
    g = np.zeros((200, 300), np.int8)
    g[:, 100:103] = 100
    if top:
        g[150:190, 100:103] = 0
    if middle:
        g[80:120, 100:103] = 0
    return g


def room_range(a):
    """Range from the sensor to the walls of the ROOM_MIN..ROOM_MAX room along CCW angle ``a`` (rad)."""
    import numpy as np
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, ROOM_MAX[0] / c, np.where(c < 0, ROOM_MIN[0] / c, np.inf))
        ty = np.where(s > 0, ROOM_MAX[1] / s, np.where(s < 0, ROOM_MIN[1] / s, np.inf))
    return np.minimum(tx, ty)
