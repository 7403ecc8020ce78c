"""The runner as a process and with the RPLidar emulator attached to the flying simulator."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from zenav.sim.runner import RunnerConfig, make_runner

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(90)


def test_runner_command_line_prints_its_mavlink_port_and_logs_the_real_time_factor() -> None:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(10)
    proc = subprocess.Popen([sys.executable, "-m", "zenav.sim.runner", "--scenario", "corridor", "--duration", "3",
                             "--time-scale", "3", "--no-rplidar", "--mavlink-target",
                             f"127.0.0.1:{sink.getsockname()[1]}"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        data, addr = sink.recvfrom(4096)
        assert data[0] == 0xFD  # MAVLink 2 from the emulated autopilot
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        sink.close()
    assert proc.returncode == 0, out
    assert f"MAVLink: udp 127.0.0.1:{addr[1]}" in out
    assert "real-time factor" in out


def test_attached_rplidar_serves_the_simulated_scans(tmp_path: Path) -> None:
    from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver

    world = tmp_path / "wall.json"
    world.write_text(json.dumps({
        "name": "wall", "mission_altitude": 1.5, "start": {"position": [0.0, 0.0]},
        "goal": {"position": [2.0, 0.0]}, "bounds": {"min": [-10.0, -10.0], "max": [10.0, 10.0]},
        "wall": [{"from": [5.1, -20.0], "to": [5.1, 20.0], "thickness": 0.2, "height": 4.0}]}))
    runner = make_runner(str(world), 1, with_autopilot=False, runner=RunnerConfig(time_scale=1.0))
    try:
        emu = runner.attach_rplidar(device_path=tmp_path / "rplidar")
        runner.start()
        x0 = float(runner.sim.truth().position[0])
        driver = RPLidarDriver(RPLidarConfig(port=str(emu.device_path)))
        scans = []
        try:
            with closing(driver.scans()) as it:
                for scan in it:
                    scans.append(scan)
                    if len(scans) == 2:
                        break
        finally:
            driver.close()
    finally:
        runner.close()
    for scan in scans:
        a = np.angle(np.exp(1j * scan.angles.astype(float)))
        front = (np.abs(a) < math.radians(30)) & (scan.ranges > 0)
        assert front.sum() > 100
        err = scan.ranges[front] - (5.0 - x0) / np.cos(a[front])
        assert abs(float(np.median(err))) < 0.02
