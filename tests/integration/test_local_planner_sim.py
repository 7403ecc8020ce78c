"""VFH in the simulator: the onboard stack alone (sim, lidar from the emulated RPLidar,
local_planner, fc_bridge over MAVLink) flies a straight global path through an obstacle: it
passes with >= 0.5 m between airframe and obstacle and comes back to the path."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

WORLD = """
name = "pole-on-the-path"
description = "one pole on the straight line from start to goal"
mission_altitude = 1.8
[start]
position = [0.0, 0.0]
yaw = 0.0
[goal]
position = [20.0, 0.0]
[bounds]
min = [-5.0, -10.0]
max = [25.0, 10.0]
[[cylinder]]
name = "pole"
center = [10.0, 0.0]
radius = 0.4
height = 4.0
"""


def test_an_obstacle_on_a_straight_path_is_passed_with_clearance_and_the_path_regained(procs, tmp_path,
                                                                                       bus_factory):
    world = tmp_path / "pole.toml"
    world.write_text(WORLD)
    port, mav = free_port(), free_port(socket.SOCK_DGRAM)
    vehicle = f"lp{port}"
    host = tmp_path / "onboard.toml"
    host.write_text(f'[host]\nname = "onboard"\nvehicle = "{vehicle}"\n'
                    f'[router]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
                    f'[bus]\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                    f'[services.sim]\nscenario = "{world}"\nmavlink_target = "127.0.0.1:{mav}"\nekf_ready_s = 2.0\n'
                    f'[services.lidar]\nsource = "sim"\n'
                    f'[services.fc_bridge]\nfc = "udpin:127.0.0.1:{mav}"\n')
    prof = tmp_path / "onboard-sim.toml"
    prof.write_text(f'description = "onboard + sim"\n[[host]]\nname = "onboard"\nconfig = "{host}"\n'
                    'services = ["sim", "lidar", "local_planner", "fc_bridge"]\n')
    up = procs.start("up", str(prof), "--log-dir", str(tmp_path / "logs"), name="up")
    k = Keys(vehicle)
    bus = bus_factory(port)
    truth: list[m.SimTruth] = []
    states: list[m.VehicleState] = []
    bus.subscribe(k.sim_truth, m.SimTruth, lambda t, _k: truth.append(t))
    bus.subscribe(k.fc_state, m.VehicleState, lambda s, _k: states.append(s))

    def command(action: str, **kw) -> m.CommandReply | None:
        r = bus.query(k.fc_command, m.Command(action=action, timeout_s=15.0, **kw), m.CommandReply, 20.0)
        return r[0] if r else None

    assert wait_for(lambda: states and states[-1].fc_link == "up", 60.0), procs.output(up)[-2000:]
    assert wait_for(lambda: (r := command("arm")) is not None and r.success, 30.0, 1.0)
    r = command("takeoff", altitude=1.8)
    assert r is not None and r.success, r
    path = m.Path(seq=1, points=np.array([[0.0, 0.0], [20.0, 0.0]]), z=1.8, planner="straight")
    pub = bus.publisher(k.path, m.Path)
    assert wait_for(lambda: pub.put(path) and truth and truth[-1].position[0] > 1.0, 20.0, 0.5)
    assert wait_for(lambda: truth[-1].position[0] > 18.5 and math.hypot(*truth[-1].velocity[:2]) < 0.3,
                    90.0, 0.2), (truth[-1], procs.output(up)[-2000:])
    flown = [t for t in truth if t.position[2] > 1.0]
    clearance = min(t.clearance_m for t in flown)               # airframe edge to the pole
    assert clearance >= 0.5, clearance
    ys = np.array([t.position[1] for t in flown])
    xs = np.array([t.position[0] for t in flown])
    assert np.abs(ys[(xs > 9.0) & (xs < 11.0)]).min() > 1.0     # it really went round the pole
    assert np.abs(ys[xs > 17.0]).max() < 0.5                    # and came back to the path
    assert abs(truth[-1].position[1]) < 0.3
    r = command("land")
    assert r is not None and r.success
