"""The simulator's Zenoh shell as a real process behind a real router."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from zenav import DEFAULT_VEHICLE
from zenav import messages as msg
from zenav.keys import Keys
from zenav.testing import wait_for

pytestmark = [pytest.mark.timeout(90), pytest.mark.slow]


def test_sim_service_publishes_truth_and_spawns_the_popup_after_the_first_plan(procs, router_port, bus_factory,
                                                                               tmp_path: Path) -> None:
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # stands in for fc_bridge's udpin socket
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.5)
    try:
        device = tmp_path / "rplidar"
        svc = procs.start("run", "sim", "--connect", f"tcp/127.0.0.1:{router_port}", "--scenario", "popup",
                          "--time-scale", "2", "--mavlink-target", f"127.0.0.1:{udp.getsockname()[1]}",
                          "--set", f'services.sim.rplidar_device="{device}"', name="sim")
        keys = Keys(DEFAULT_VEHICLE)
        bus = bus_factory(router_port)
        truths: list[msg.SimTruth] = []
        events: list[msg.SimEvent] = []
        lock = threading.Lock()

        def keep(store: list):
            def cb(m, _key: str) -> None:
                with lock:
                    store.append(m)
            return cb

        bus.subscribe(keys.sim_truth, msg.SimTruth, keep(truths))
        bus.subscribe(keys.sim_events, msg.SimEvent, keep(events), recover=True)
        assert wait_for(lambda: len(truths) > 5, 40.0), procs.output(svc)
        t = truths[-1]
        assert abs(t.position[0]) < 0.05 and abs(t.position[1]) < 0.05 and t.clearance_m > 3.0
        assert wait_for(lambda: any(e.kind == "scenario" for e in events), 10.0)
        assert "zenav sim: MAVLink" in procs.output(svc)
        data, _ = udp.recvfrom(4096)  # the autopilot's MAVLink 2 telemetry reaches the target port
        assert data[0] == 0xFD
        assert os.path.islink(device)
        pub = bus.publisher(keys.path, msg.Path)
        path = msg.Path(seq=1, points=np.array([[0.0, 0.0], [25.0, 0.0]]), z=1.8, planner="test")

        def popped() -> bool:
            pub.put(path)
            return any(e.kind == "popup" for e in events)

        assert wait_for(popped, 20.0, 0.2), procs.output(svc)
        pop = next(e for e in events if e.kind == "popup")
        assert pop.position is not None and pop.position[0] == pytest.approx(8.0, abs=0.3)
        assert abs(pop.position[1]) < 0.3
        assert wait_for(lambda: truths[-1].clearance_m < 8.0, 10.0)  # truth now sees the pop-up
        assert svc.poll() is None
    finally:
        udp.close()
