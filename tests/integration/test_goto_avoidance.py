"""`goto` keeps the avoidance in the loop (issue: `zenav cmd goto 10 0 1.8` in paper-truck, a
point inside the truck, flew into it at 3.6 m/s).

Real processes: the sim (pybullet world, emulated ArduCopter over UDP, RPLidar on a pty), the
lidar service, the local planner and fc_bridge, one router.  fc_bridge hands a goto's target
to the local planner (``local/target``), which flies it with VFH as it flies a path: the goto
into the truck ends in a timeout that says what the planner is doing, with no collision and
the vehicle clear of the truck; a goto into open ground is reached; resume releases it."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

VEHICLE = "gt1"
K = Keys(VEHICLE)


def test_a_goto_into_the_truck_is_flown_with_avoidance(procs, router_port, bus_factory, tmp_path):
    connect = ("--connect", f"tcp/127.0.0.1:{router_port}", "--vehicle", VEHICLE)
    udp = free_port(socket.SOCK_DGRAM)
    dev = tmp_path / "rplidar"
    sim = procs.start("run", "sim", *connect, "--scenario", "paper-truck", "--ekf-ready", "0.5",
                      "--mavlink-target", f"127.0.0.1:{udp}",
                      "--set", f'services.sim.rplidar_device="{dev}"', name="sim")
    fc = procs.start("run", "fc_bridge", *connect, "--fc", f"udpin:127.0.0.1:{udp}", name="fc_bridge")
    procs.start("run", "lidar", *connect, "--source", "sim", "--port", str(dev), name="lidar")
    lp = procs.start("run", "local_planner", *connect, name="local_planner")
    bus = bus_factory(router_port)
    states: list[m.VehicleState] = []
    events: list[m.SimEvent] = []
    truth: list[m.SimTruth] = []
    bus.subscribe(K.fc_state, m.VehicleState, lambda s, _k: states.append(s))
    bus.subscribe(K.sim_events, m.SimEvent, lambda e, _k: events.append(e))
    bus.subscribe(K.sim_truth, m.SimTruth, lambda t, _k: truth.append(t))
    assert wait_for(lambda: states and states[-1].fc_link == "up", 60), procs.output(fc)[-2000:] + procs.output(sim)[-2000:]
    assert wait_for(lambda: bus.alive(K.health("local_planner"), 0.5), 60), procs.output(lp)[-2000:]

    def command(action: str, timeout_s: float = 20.0, **kw: object) -> m.CommandReply:
        replies = bus.query(K.fc_command, m.Command(action=action, timeout_s=timeout_s, **kw),
                            m.CommandReply, timeout_s=timeout_s + 10.0)
        assert replies, f"no reply to {action}"
        return replies[0]

    assert wait_for(lambda: command("arm", 5.0).success, 40, 2.0), procs.output(fc)[-2000:]
    r = command("takeoff", altitude=1.8)
    assert r.success, r.reason
    # the truck: 7 m x 1.5 m centred at (10, 0); (10, 0) is inside it
    r = command("goto", 10.0, target=(10.0, 0.0, 1.8))
    assert not r.success and r.reason.startswith("timeout:") and "local planner:" in r.reason, r.reason
    assert not [e for e in events if e.kind == "collision"], events
    clear = min(t.clearance_m for t in truth[-150:])
    assert clear > 0.3, clear                                        # it stayed clear of the truck
    # back in the open, off the truck's corner: reached, with avoidance
    r = command("goto", 30.0, target=(3.0, 3.0, 1.8))
    assert r.success and r.reason.endswith("with avoidance"), r.reason
    assert np.hypot(states[-1].position[0] - 3.0, states[-1].position[1] - 3.0) < 0.6
    assert not [e for e in events if e.kind == "collision"], events
    r = command("resume", 10.0)
    assert r.success, r.reason
    # the release reaches the local planner (no mission path here: it hovers)
    assert wait_for(lambda: "no global path: hovering" in procs.output(lp), 10), procs.output(lp)[-2000:]
