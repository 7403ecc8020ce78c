"""fc_bridge end to end: a real Zenoh router, `zenav run fc_bridge` as a subprocess, the sim's
emulated ArduCopter over real UDP (in this process), and the operator tools `zenav echo` and
`zenav cmd`.  Everything is stopped in teardown (procs fixture, context manager)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from zenav import messages as msg
from zenav.keys import Keys
from zenav.services.fc_bridge.simlink import emulated_autopilot
from zenav.testing import REPO, free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def zenav(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenav.deploy.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_fly_through_zenoh(procs, router_port, bus_factory) -> None:
    keys = Keys("uav1")
    connect = ("--connect", f"tcp/127.0.0.1:{router_port}")
    port = free_port(socket.SOCK_DGRAM)
    with emulated_autopilot(port, ekf_ready_s=0.5) as runner:
        runner.autopilot.params["GUID_TIMEOUT"].value = 5.0   # only the bridge's brake can stop it early
        runner.autopilot.params["LAND_SPEED"].value = 150     # cm/s: a shorter test
        fc = procs.start("run", "fc_bridge", *connect, "--fc", f"udpin:127.0.0.1:{port}", name="fc_bridge")
        bus = bus_factory(router_port)
        states: list[tuple[float, msg.VehicleState]] = []
        health: list[msg.Health] = []
        bus.subscribe(keys.fc_state, msg.VehicleState, lambda s, _k: states.append((time.monotonic(), s)))
        bus.subscribe(keys.health("fc_bridge"), msg.Health, lambda h, _k: health.append(h))
        assert wait_for(lambda: states and states[-1][1].fc_link == "up", 20.0), procs.output(fc)[-3000:]

        n0, t0 = len(states), time.monotonic()
        echo = zenav("echo", "zenav/uav1/fc/state", "--count", "1", "--json", *connect)
        assert echo.returncode == 0, echo.stderr
        time.sleep(max(0.0, 1.0 - (time.monotonic() - t0)))            # a window of at least 1 s
        elapsed = time.monotonic() - t0
        assert (len(states) - n0) / elapsed >= 10.0                      # fc/state at >= 10 Hz
        d = json.loads(echo.stdout.splitlines()[0])
        for k in ("armed", "mode", "position", "velocity", "yaw", "fc_link", "landed", "battery_v", "gps_ok", "ekf_ok"):
            assert k in d, k
        assert d["armed"] is False and d["fc_link"] == "up" and d["autopilot"] == "ardupilot"
        assert len(d["position"]) == 3 and len(d["velocity"]) == 3

        refused = zenav("cmd", "takeoff", "2", *connect)
        assert refused.returncode == 1 and "REFUSED (not armed)" in refused.stdout
        arm = zenav("cmd", "arm", *connect)
        assert arm.returncode == 0 and arm.stdout.startswith("arm: ok"), arm.stdout + arm.stderr

        def command(action: str, **kw: object) -> msg.CommandReply:
            replies = bus.query(keys.fc_command, msg.Command(action=action, timeout_s=15.0, **kw),
                                msg.CommandReply, timeout_s=20.0)
            assert replies, f"no reply to {action}"
            return replies[0]

        n0, t0 = len(states), time.monotonic()
        r = command("takeoff", altitude=2.0)
        assert r.success, r.reason
        took = time.monotonic() - t0
        assert took > 1.0 and (len(states) - n0) / took >= 10.0      # telemetry flowed while the command waited
        assert states[-1][1].position[2] > 1.8 and states[-1][1].mode == "GUIDED"

        pub = bus.publisher(keys.setpoint, msg.Setpoint)
        x0 = states[-1][1].position[0]
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:                                 # 1 m/s east, TTL 0.3 s, 10 Hz
            pub.put(msg.Setpoint(velocity=(1.0, 0.0, 0.0), ttl_s=0.3, mode="follow"))
            time.sleep(0.1)
        last = time.monotonic()
        s = states[-1][1]
        assert s.velocity[0] == pytest.approx(1.0, abs=0.25) and s.position[0] - x0 > 1.0
        # the TTL expires 0.3 s after the last setpoint: the vehicle is braked to a hover
        stopped = wait_for(lambda: np.linalg.norm(runner.sim.truth().velocity[:2]) < 0.2, 3.0)
        assert stopped and time.monotonic() - last < 3.3                # GUID_TIMEOUT alone would take 5 s
        pub.put(msg.Setpoint(velocity=(15.0, 0.0, 0.0), ttl_s=0.5))    # valid schema, beyond the bridge limit
        assert wait_for(lambda: health and health[-1].counters.get("rejected.setpoint", 0) >= 1, 3.0)
        assert health[-1].counters.get("brake.setpoint_expired", 0) >= 1
        # the rejected setpoint moved nothing: the vehicle stays braked (the brake's own sway,
        # once seen at 0.304 m/s on a loaded machine, settles; 15 m/s east never would)
        assert wait_for(lambda: np.linalg.norm(runner.sim.truth().velocity[:2]) < 0.3, 2.0)
        assert runner.sim.truth().velocity[0] < 0.5

        # the local planner dies holding a long-lived setpoint: its liveliness token vanishes
        # and the bridge brakes at once, not after the 2 s TTL
        planner = bus_factory(router_port)
        token = planner.token(keys.health("local_planner"))
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            pub.put(msg.Setpoint(velocity=(1.0, 0.0, 0.0), ttl_s=2.0, mode="follow"))
            time.sleep(0.1)
        token.undeclare()
        gone = time.monotonic()
        assert wait_for(lambda: np.linalg.norm(runner.sim.truth().velocity[:2]) < 0.5, 3.0)
        assert time.monotonic() - gone < 1.5                             # the TTL alone: >= 2 s
        assert wait_for(lambda: health[-1].counters.get("planner_lost_brakes", 0) >= 1, 3.0)

        r = command("disarm")
        assert not r.success and r.reason.startswith("wrong state: vehicle is flying")
        r = command("land")
        assert r.success, r.reason
        assert wait_for(lambda: not states[-1][1].armed and states[-1][1].landed == "on_ground", 15.0)
        assert runner.sim.truth().position[2] - runner.autopilot.home[2] < 0.1


def test_land_overtakes_a_waiting_takeoff_and_resume_releases_a_hold(procs, router_port, bus_factory) -> None:
    keys = Keys("uav1")
    port = free_port(socket.SOCK_DGRAM)
    with emulated_autopilot(port, ekf_ready_s=0.5) as runner:
        runner.autopilot.params["LAND_SPEED"].value = 150
        fc = procs.start("run", "fc_bridge", "--connect", f"tcp/127.0.0.1:{router_port}",
                         "--fc", f"udpin:127.0.0.1:{port}", name="fc_bridge")
        bus = bus_factory(router_port)
        states: list[msg.VehicleState] = []
        bus.subscribe(keys.fc_state, msg.VehicleState, lambda s, _k: states.append(s))
        assert wait_for(lambda: states and states[-1].fc_link == "up", 20.0), procs.output(fc)[-3000:]

        def command(action: str, timeout_s: float = 15.0, **kw: object) -> msg.CommandReply:
            replies = bus.query(keys.fc_command, msg.Command(action=action, timeout_s=timeout_s, **kw),
                                msg.CommandReply, timeout_s=timeout_s + 5.0)
            assert replies, f"no reply to {action}"
            return replies[0]

        assert wait_for(lambda: command("arm", 5.0).success, 20.0, 0.5)
        # A takeoff to 20 m waits for its altitude; a land sent meanwhile must not queue behind it.
        import threading
        takeoff: list[msg.CommandReply] = []
        t = threading.Thread(target=lambda: takeoff.append(command("takeoff", 30.0, altitude=20.0)))
        t.start()
        assert wait_for(lambda: states[-1].position[2] > 1.0, 20.0)
        t_land = time.monotonic()
        r = command("land", 10.0)
        assert r.success, r.reason
        assert time.monotonic() - t_land < 5.0                      # answered while the takeoff waited
        t.join(timeout=40)
        assert takeoff and not takeoff[0].success and "aborted" in takeoff[0].reason, takeoff
        assert wait_for(lambda: not states[-1].armed, 40.0)

        # hold latches a position target over the local planner; resume hands control back
        assert wait_for(lambda: command("arm", 5.0).success, 20.0, 0.5)
        assert command("takeoff", altitude=2.0).success
        assert command("hold").success
        pub = bus.publisher(keys.setpoint, msg.Setpoint)
        x0 = states[-1].position[0]
        for _ in range(15):                                          # ignored while holding
            pub.put(msg.Setpoint(velocity=(1.0, 0.0, 0.0), ttl_s=0.3, mode="follow"))
            time.sleep(0.1)
        assert abs(states[-1].position[0] - x0) < 0.3
        r = command("resume")
        assert r.success and "resumed" in r.reason, r.reason
        for _ in range(20):
            pub.put(msg.Setpoint(velocity=(1.0, 0.0, 0.0), ttl_s=0.3, mode="follow"))
            time.sleep(0.1)
        assert states[-1].position[0] - x0 > 0.8
        assert command("land").success


def test_a_bridge_restarted_in_the_air_publishes_no_placeholder_state(procs, router_port, bus_factory) -> None:
    """From #21 (2): a restarted fc_bridge published 7-9 fc/state samples at (0, 0, 0), disarmed,
    mode UNKNOWN, while the vehicle was airborne, and the mapper, the lidar and both planners
    used them.  Now it publishes nothing until the autopilot's first heartbeat and position."""
    keys = Keys("uav1")
    connect = ("--connect", f"tcp/127.0.0.1:{router_port}")
    port = free_port(socket.SOCK_DGRAM)
    bus = bus_factory(router_port)
    states: list[msg.VehicleState] = []
    health: list[msg.Health] = []
    bus.subscribe(keys.fc_state, msg.VehicleState, lambda s, _k: states.append(s))
    bus.subscribe(keys.health("fc_bridge"), msg.Health, lambda h, _k: health.append(h))
    fc = procs.start("run", "fc_bridge", *connect, "--fc", f"udpin:127.0.0.1:{port}", name="fc_bridge")
    # no autopilot yet: the bridge is up, says what it waits for, and publishes no state
    assert wait_for(lambda: any("waiting for the autopilot" in h.detail for h in health), 30), procs.output(fc)[-2000:]
    time.sleep(1.0)
    assert states == []
    with emulated_autopilot(port, ekf_ready_s=0.5):
        assert wait_for(lambda: states and states[-1].fc_link == "up", 20.0), procs.output(fc)[-3000:]
        # every sample carries what the autopilot said (a placeholder's mode is UNKNOWN)
        assert all(s.mode != "UNKNOWN" and s.autopilot == "ardupilot" for s in states), \
            [(s.mode, s.autopilot) for s in states]
