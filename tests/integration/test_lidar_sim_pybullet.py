"""The driver reads the emulated RPLidar fed by the simulator's real pybullet lidar.

World: the vehicle resting at the origin, facing east, and one wall whose near face is
5 m east of the sensor.  Through the whole chain (ray casting -> emulator -> pty bytes
-> driver), the beams that hit the wall read 5 m / cos(angle) within the sim's noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import closing

import numpy as np
import pytest

from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver
from zenav.services.lidar.scan import Scan
from zenav.sim.lidar import LidarConfig
from zenav.sim.rplidar_emu import EmulatedRPLidar
from zenav.sim.simulator import Simulator
from zenav.sim.world import parse_world

pytestmark = pytest.mark.timeout(90)

WALL_X = 5.0
THICKNESS = 0.2


@pytest.fixture
def simulator() -> Iterator[Simulator]:
    world = parse_world({
        "name": "one-wall", "mission_altitude": 1.5,
        "start": {"position": [0.0, 0.0], "yaw": 0.0}, "goal": {"position": [2.0, 0.0]},
        "bounds": {"min": [-10.0, -10.0], "max": [10.0, 10.0]},
        "wall": [{"from": [WALL_X + THICKNESS / 2, -20.0], "to": [WALL_X + THICKNESS / 2, 20.0],
                  "thickness": THICKNESS, "height": 4.0}],
    })
    sim = Simulator(world, seed=3, lidar=LidarConfig(samples=800, dropout=0.0))
    try:
        sim.step(0.5)                                   # settle on the ground
        yield sim
    finally:
        sim.close()


def test_wall_at_5_m_reads_5_m(simulator: Simulator) -> None:
    x0 = float(simulator.truth().position[0])           # sensor sits above the CoM
    emu = EmulatedRPLidar(simulator.lidar_scan, rate_hz=10.0)
    emu.start()
    scans: list[Scan] = []
    try:
        driver = RPLidarDriver(RPLidarConfig(port=str(emu.device_path)))
        try:
            with closing(driver.scans()) as it:
                for scan in it:
                    scans.append(scan)
                    if len(scans) == 3:
                        break
        finally:
            driver.close()
    finally:
        emu.stop()
    expected_dist = WALL_X - x0
    for scan in scans:
        a = np.angle(np.exp(1j * scan.angles.astype(float)))        # (-pi, pi]
        front = (np.abs(a) < math.radians(30)) & (scan.ranges > 0)
        assert front.sum() > 100
        expected = expected_dist / np.cos(a[front])
        err = scan.ranges[front] - expected
        assert abs(float(np.median(err))) < 0.01
        assert np.abs(err).max() < 0.2                  # 5 mm + 0.5 % of range, 1 sigma
        behind = np.abs(a) > math.radians(120)
        assert (scan.ranges[behind] == 0).all()          # nothing within 16 m behind
