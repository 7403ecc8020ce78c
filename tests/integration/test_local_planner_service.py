"""The local planner service between real routers: paths in, setpoints and histograms out."""

from __future__ import annotations

import math
import re
import time

import numpy as np

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import wait_for

K = Keys("uav1")


def _scan(ranges: float | np.ndarray, n: int = 720) -> m.Scan:
    ang = np.linspace(0, 2 * math.pi, n, endpoint=False, dtype=np.float32)
    r = np.full(n, ranges, np.float32) if np.isscalar(ranges) else ranges.astype(np.float32)
    return m.Scan(angles=ang, ranges=r, range_min=0.2, range_max=25.0)


def test_follows_a_path_brakes_on_stale_input_and_refuses_old_paths(procs, router_port, bus_factory):
    svc = procs.start("run", "local_planner", "--connect", f"tcp/127.0.0.1:{router_port}", name="lp")
    bus = bus_factory(router_port)
    sps: list[m.Setpoint] = []
    hists: list[m.Histogram] = []
    bus.subscribe(K.setpoint, m.Setpoint, lambda s, k: sps.append(s))
    bus.subscribe(K.histogram, m.Histogram, lambda h, k: hists.append(h))
    scan_pub = bus.publisher(K.scan, m.Scan, bulk=True)
    state_pub = bus.publisher(K.fc_state, m.VehicleState)
    path_pub = bus.publisher(K.path, m.Path)
    assert wait_for(lambda: sps, 20.0), procs.output(svc)   # publishes even before any input
    assert sps[-1].mode in ("brake", "hold")

    path = m.Path(seq=5, points=np.array([[0.0, 0.0], [0.0, 20.0]]), z=1.8)   # due north

    def feed() -> None:
        state_pub.put(m.VehicleState(armed=True, mode="GUIDED", landed="in_air",
                                     position=(0.0, 0.0, 1.8), yaw=math.pi / 2))
        scan_pub.put(_scan(20.0))

    def flying_north() -> bool:
        path_pub.put(path)
        feed()
        time.sleep(0.1)
        s = sps[-1]
        return s.mode == "follow" and s.velocity[1] > 0.3 and abs(s.velocity[0]) < 0.2

    assert wait_for(flying_north, 15.0), (sps[-1], procs.output(svc))
    assert hists and len(hists[-1].magnitudes) == len(hists[-1].blocked)
    assert 0 < sps[-1].ttl_s <= 1.0
    # An older path (lower seq and stamp) is refused and does not change the direction.
    path_pub.put(m.Path(seq=4, stamp=path.stamp - 10, points=np.array([[0.0, 0.0], [20.0, 0.0]]), z=1.8))
    for _ in range(5):
        feed()
        time.sleep(0.1)
    assert sps[-1].velocity[1] > 0.3
    # Stale inputs: without scans the planner brakes within its scan timeout (0.5 s) + a tick.
    time.sleep(1.0)
    assert sps[-1].mode == "brake" and sps[-1].velocity[:2] == (0.0, 0.0), sps[-1]
    # and says so, once, with the cause: the log is how an operator learns why it stopped
    assert wait_for(lambda: re.search(r"mode follow -> brake: (vehicle state|scan) stale \(0\.\d+ s > 0\.5 s\)",
                                      procs.output(svc)), 3.0), procs.output(svc)
    assert procs.output(svc).count("-> brake") == 2                  # at start (no state yet), and now
    # An obstacle wall all around: zero horizontal velocity.
    for _ in range(5):
        state_pub.put(m.VehicleState(position=(0.0, 0.0, 1.8), yaw=math.pi / 2, landed="in_air"))
        scan_pub.put(_scan(0.6))
        time.sleep(0.1)
    assert math.hypot(*sps[-1].velocity[:2]) < 1e-6
    # Garbage on its inputs is counted, not fatal.
    bus.session.put(K.scan, b"garbage")
    import msgpack
    body = msgpack.unpackb(m.Path(seq=9, points=np.array([[0.0, 0.0]]), z=1.0).encode())
    body["z"] = -1.0                                  # below ground: refused at receipt
    bus.session.put(K.path, msgpack.packb(body, use_bin_type=True))
    time.sleep(0.5)
    assert svc.poll() is None
    n = len(sps)
    assert wait_for(lambda: len(sps) > n + 3, 3.0)
