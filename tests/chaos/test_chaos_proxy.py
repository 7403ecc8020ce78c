"""The fault proxy on a real router-to-router link, and telemetry that survives an outage."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from zenav import messages as m
from zenav.deploy.faultproxy import Fault, FaultProxy, load_schedule, parse_schedule
from zenav.keys import Keys
from zenav.testing import free_port, wait_for

pytestmark = pytest.mark.chaos
K = Keys("uav1")


def _link(procs, bus_factory, recv_buffer: int | None = None):
    """ground router <- proxy <- onboard router, a bus client on each side, the link up:
    ``(proxy, onboard port, onboard router process, ob, gr, seen)``."""
    ground, onboard = free_port(), free_port()
    procs.router(ground, host="ground")          # accepts the link: lease 2 s; the onboard's 1 s
    proxy = FaultProxy(("127.0.0.1", 0), ("127.0.0.1", ground), recv_buffer=recv_buffer).start()
    router = procs.router(onboard, connect=[proxy.port], host="onboard")
    ob, gr = bus_factory(onboard), bus_factory(ground)
    seen: dict[str, list[tuple[float, bool]]] = {}
    ob.watch_alive(K.health_all, lambda k, a: seen.setdefault(k.rsplit("/", 1)[1], []).append((time.monotonic(), a)))
    assert wait_for(lambda: seen.get("router-ground"), 10.0), "link never came up"
    return proxy, onboard, router, ob, gr, seen


@pytest.fixture
def link(procs, bus_factory):
    """``(proxy, ob, gr, seen)`` of :func:`_link`."""
    proxy, _, _, ob, gr, seen = _link(procs, bus_factory)
    try:
        yield proxy, ob, gr, seen
    finally:
        proxy.close()


def _first(seen, name, alive, after):
    return next((t - after for t, a in seen.get(name, []) if a == alive and t >= after), None)


@contextmanager
def _streams(ob, telemetry_period_s: float, beams: int) -> Iterator[list[tuple[int, float]]]:
    """From the onboard bus, on threads of their own: fc/state on an advanced publisher (cache
    2000) every ``telemetry_period_s``, and a ``beams``-wide scan on the bulk priority at 10 Hz.
    Yields the (seq, wall time) of every fc/state sent; both stop when the block ends."""
    pub = ob.publisher(K.fc_state, m.VehicleState, cache=2000)
    scans = ob.publisher(K.scan, m.Scan, bulk=True)
    stop = threading.Event()
    sent: list[tuple[int, float]] = []

    def telemetry() -> None:
        seq = 0
        while not stop.wait(telemetry_period_s):
            sent.append((seq, time.time()))
            pub.put(m.VehicleState(seq=seq, mode="GUIDED"))
            seq += 1

    def bulk() -> None:
        a = np.linspace(0, 6.2, beams, dtype=np.float32)
        while not stop.wait(0.1):
            scans.put(m.Scan(angles=a, ranges=np.full(beams, 5.0, np.float32)))
    threads = [threading.Thread(target=f, daemon=True) for f in (telemetry, bulk)]
    for t in threads:
        t.start()
    try:
        yield sent
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2)


@pytest.mark.parametrize("mode", ["recover", "fill"])
def test_blackhole_is_detected_within_lease_and_samples_are_recovered(link, mode):
    """recover: the advanced subscriber brings the outage back, in order, before the live
    samples after it.  fill: a plain subscriber takes the live samples as they come, and what
    the outage dropped is fetched from the cache (zenav.bus.Refill)."""
    from zenav.link import LinkMonitor
    proxy, ob, gr, seen = link
    mon = LinkMonitor(ob, K, "ground")
    assert wait_for(lambda: mon.up, 5.0)
    got: list[int] = []
    gr.subscribe(K.fc_state, m.VehicleState, lambda s, k: got.append(s.seq), **{mode: True})
    pub = ob.publisher(K.fc_state, m.VehicleState, cache=2000)
    seq = 0

    def publish(n: int) -> None:
        nonlocal seq
        for _ in range(n):
            pub.put(m.VehicleState(seq=seq, mode="GUIDED"))
            seq += 1
            time.sleep(0.02)

    publish(25)
    # a plain subscriber (fill) gets nothing sent before its declaration reached the publisher
    assert wait_for(lambda: got and got[-1] == 24, 5.0), got
    first = got[0] if mode == "fill" else 0
    assert got == list(range(first, 25))
    t_cut = time.monotonic()
    proxy.set("blackhole")
    publish(150)                                   # 3 s of 50 Hz telemetry into the void
    # the vehicle sees the silent ground within about a second, by its heartbeat (LinkMonitor),
    # and the ground router's token goes within its lease (2 s: the acceptor expires first)
    lost_at = mon.since if mon.up is False else None
    assert lost_at is not None and lost_at - t_cut < 1.5, f"link loss seen after {lost_at and lost_at - t_cut} s"
    lost = _first(seen, "router-ground", False, t_cut)
    assert lost is not None and lost < 2.5, f"the ground router's token went after {lost} s"
    t_back = time.monotonic()
    proxy.set("pass")
    publish(25)
    assert wait_for(lambda: _first(seen, "router-ground", True, t_back) is not None, 5.0)
    assert wait_for(lambda: len(got) >= seq - first, 10.0), f"{len(got)} of {seq - first}, {dict(gr.counters)}"
    if mode == "recover":
        assert got == list(range(seq)), "samples missing or out of order"
    else:
        assert sorted(got) == list(range(first, seq)), "samples missing or doubled"
        assert gr.counters["rx_refilled.fc/state"] >= 100, "the outage came from the cache"
    assert gr.counters.get("rx_missed.fc/state", 0) == 0
    mon.close()


def test_too_small_a_cache_reports_the_loss(link):
    proxy, ob, gr, seen = link
    got: list[int] = []
    gr.subscribe(K.slam_pose, m.Pose, lambda s, k: got.append(s.seq), recover=True)
    pub = ob.publisher(K.slam_pose, m.Pose, cache=10)
    for i in range(5):
        pub.put(m.Pose(seq=i, x=0.0, y=0.0, yaw=0.0))
        time.sleep(0.02)
    assert wait_for(lambda: len(got) == 5, 5.0)
    t_cut = time.monotonic()
    proxy.set("blackhole")
    for i in range(5, 105):
        pub.put(m.Pose(seq=i, x=0.0, y=0.0, yaw=0.0))
        time.sleep(0.02)
    assert wait_for(lambda: _first(seen, "router-ground", False, t_cut) is not None, 3.0)
    proxy.set("pass")
    for i in range(105, 110):
        pub.put(m.Pose(seq=i, x=0.0, y=0.0, yaw=0.0))
        time.sleep(0.05)
    assert wait_for(lambda: gr.counters.get("rx_missed.slam/pose", 0) > 0, 10.0)
    assert wait_for(lambda: got and got[-1] == 109, 5.0)
    assert len(got) + gr.counters["rx_missed.slam/pose"] == 110   # every sample: received or counted


def test_reset_drops_the_link_at_once_and_refuses_until_pass(link):
    proxy, ob, gr, seen = link
    t_cut = time.monotonic()
    proxy.set("reset")
    assert wait_for(lambda: _first(seen, "router-ground", False, t_cut) is not None, 2.0)
    assert _first(seen, "router-ground", False, t_cut) < 0.5
    time.sleep(1.0)                                # the onboard router retries, and is refused
    assert _first(seen, "router-ground", True, t_cut) is None
    assert proxy.stats["reset"] >= 2
    t_back = time.monotonic()
    proxy.set("pass")
    assert wait_for(lambda: _first(seen, "router-ground", True, t_back) is not None, 5.0)


def test_delay_adds_latency_to_queries(link):
    proxy, ob, gr, seen = link
    ob.queryable(K.fc_command, m.Command, lambda c: m.CommandReply(action=c.action, success=True))

    def rtt() -> float:
        t = time.monotonic()
        r = gr.query(K.fc_command, m.Command(action="hold"), m.CommandReply, 5.0)
        assert r and r[0].success
        return time.monotonic() - t

    assert wait_for(lambda: gr.query(K.fc_command, m.Command(action="hold"), m.CommandReply, 1.0), 10.0)
    base = min(rtt() for _ in range(3))
    proxy.set(Fault("delay", delay_ms=150, jitter_ms=20))
    delayed = min(rtt() for _ in range(3))
    # one query crosses the proxy twice (request up, reply down)
    assert delayed >= base + 0.28, (base, delayed)
    assert delayed < base + 1.0
    proxy.set("pass")


def test_bandwidth_cap_limits_bulk_throughput(link):
    import numpy as np
    proxy, ob, gr, seen = link
    got: list[int] = []
    gr.subscribe(K.scan, m.Scan, lambda s, k: got.append(len(s.ranges)))
    pub = ob.publisher(K.scan, m.Scan, bulk=True)
    scan = m.Scan(angles=np.zeros(2000, np.float32), ranges=np.ones(2000, np.float32))  # ~16 kB
    assert wait_for(lambda: pub.put(scan) and got, 10.0, 0.1)
    proxy.set(Fault("bandwidth", rate_bps=50_000))
    time.sleep(0.3)
    got.clear()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        pub.put(scan)
        time.sleep(0.02)                            # offered: 50 x 16 kB/s = 800 kB/s
    time.sleep(0.5)
    received_bytes = len(got) * 16_000
    assert received_bytes <= 50_000 * 3.5 * 1.3, f"{received_bytes} B through a 50 kB/s cap"
    assert len(got) >= 3, "the cap must pass data, not block it"
    proxy.set("pass")


def test_schedules_parse_and_expand(tmp_path):
    steps = parse_schedule([{"mode": "pass", "duration_s": 20},
                            {"mode": "blackhole", "duration_s": 5},
                            {"mode": "flap", "count": 3, "down_s": 1, "up_s": 2},
                            {"mode": "degraded", "delay_ms": 300, "rate_bps": 50000}])
    assert [s.fault.mode for s in steps] == ["pass", "blackhole"] + ["blackhole", "pass"] * 3 + ["degraded"]
    assert steps[-1].duration_s is None and steps[3].duration_s == 2
    f = tmp_path / "s.toml"
    f.write_text('[[schedule]]\nmode = "pass"\nduration_s = 1\n[[schedule]]\nmode = "reset"\n')
    assert [s.fault.mode for s in load_schedule(f)] == ["pass", "reset"]
    with pytest.raises(ValueError, match="needs duration_s"):
        parse_schedule([{"mode": "pass"}, {"mode": "reset"}])
    with pytest.raises(ValueError, match="not one of"):
        parse_schedule([{"mode": "warp", "duration_s": 1}])
    with pytest.raises(ValueError, match="rate_bps"):
        Fault("bandwidth")


def test_schedule_runs_in_order_and_logs_transitions():
    target = socket.socket()
    target.bind(("127.0.0.1", 0))
    target.listen()
    with FaultProxy(("127.0.0.1", 0), target.getsockname()) as proxy:
        proxy.run_schedule(parse_schedule([{"mode": "blackhole", "duration_s": 0.2},
                                           {"mode": "flap", "count": 2, "down_s": 0.1, "up_s": 0.1}]),
                           block=True)
        modes = [t["mode"] for t in proxy.transitions]
        assert modes == ["pass", "blackhole", "blackhole", "pass", "blackhole", "pass", "pass"]
        ts = [t["t"] for t in proxy.transitions]
        assert ts == sorted(ts) and ts[-1] - ts[1] >= 0.55
    target.close()


def test_link_monitor_reports_loss_and_return(link):
    from zenav.link import LinkMonitor
    proxy, ob, gr, seen = link
    changes: list[tuple[bool, float]] = []
    mon = LinkMonitor(ob, K, "ground", on_change=lambda up, t: changes.append((up, t)))
    try:
        assert wait_for(lambda: mon.up is True, 5.0)
        t_cut = time.monotonic()
        proxy.set("blackhole")
        assert wait_for(lambda: mon.up is False, 3.0)
        assert changes[-1][1] - t_cut < 1.5
        # an outage longer than both leases (an outage about one lease long may end with the
        # link up, then expired by the ground, then up again: a real drop, not a monitor fault)
        time.sleep(2.5)
        proxy.set("pass")
        assert wait_for(lambda: mon.up is True, 5.0)
        assert [c[0] for c in changes] == [True, False, True]
    finally:
        mon.close()


@pytest.mark.timeout(180)
def test_outages_about_one_lease_long_never_leave_the_link_split(link):
    """A blackhole about as long as the lease lets one side expire the link while the other
    keeps it (the bytes held in flight arrive just in time).  Zenoh 1.x can then merge the
    reconnect into the stale transport and leave the link split (eclipse-zenoh/zenoh#2806;
    seen in about one dropout-1s chaos mission in six): the ground never hears the onboard
    router again.  Every outage here must end with traffic in both directions, by itself or
    by the ground router's split repair (`router.split_repair_s`, 3 s)."""
    from zenav.link import LinkMonitor
    proxy, ob, gr, seen = link
    up_ground = LinkMonitor(gr, K, "onboard")
    up_onboard = LinkMonitor(ob, K, "ground")
    got_ground: list[int] = []
    got_onboard: list[int] = []
    gr.subscribe(K.fc_state, m.VehicleState, lambda s, k: got_ground.append(s.seq))
    ob.subscribe(K.goal, m.Goal, lambda g, k: got_onboard.append(g.goal_id))
    to_ground = ob.publisher(K.fc_state, m.VehicleState)
    to_onboard = gr.publisher(K.goal, m.Goal)
    # bulk traffic as in flight (10 Hz scans up), on the bulk priority
    scans = ob.publisher(K.scan, m.Scan, bulk=True)
    stop = threading.Event()

    def stream() -> None:
        a = np.linspace(0, 6.2, 1600, dtype=np.float32)
        while not stop.wait(0.1):
            scans.put(m.Scan(angles=a, ranges=np.full(1600, 5.0, np.float32)))
    t = threading.Thread(target=stream, daemon=True)
    t.start()
    try:
        assert wait_for(lambda: up_ground.up and up_onboard.up, 10.0)
        for i, outage_s in enumerate((0.8, 0.95, 1.0, 1.05, 1.2)):
            proxy.set("blackhole")
            time.sleep(outage_s)
            proxy.set("pass")
            n = len(got_ground), len(got_onboard)

            def both_ways() -> bool:
                to_ground.put(m.VehicleState(seq=i, mode="GUIDED"))
                to_onboard.put(m.Goal(goal_id=i + 1, x=1.0, y=2.0, z=1.8))
                return len(got_ground) > n[0] and len(got_onboard) > n[1] and bool(up_ground.up) \
                    and bool(up_onboard.up)
            assert wait_for(both_ways, 20.0, period_s=0.2), \
                f"outage {outage_s} s: link split (ground sees onboard: {up_ground.up}, onboard sees ground: " \
                f"{up_onboard.up})"
    finally:
        stop.set()
        t.join(timeout=2)
        up_ground.close()
        up_onboard.close()


@pytest.mark.timeout(180)
def test_flapping_under_bulk_traffic_loses_no_sample_and_resumes_within_2s(link):
    """`zenav chaos --scenario flapping` on the bare link: ten 1 s blackholes 1 s apart while
    scans stream on the bulk priority and telemetry at 50 Hz on the control one.  Every
    telemetry sample reaches the ground (the advanced subscriber recovers what an outage held
    back), in order, and after the last flap the ground hears the vehicle live within 2 s."""
    proxy, ob, gr, seen = link
    rx: dict[int, float] = {}
    gr.subscribe(K.fc_state, m.VehicleState, lambda s, k: rx.setdefault(s.seq, time.time()), recover=True)
    with _streams(ob, 0.02, 1600) as sent:
        assert wait_for(lambda: len(rx) > 25, 10.0)
        flaps = parse_schedule([{"mode": "flap", "count": 10, "down_s": 1.0, "up_s": 1.0}])
        proxy.run_schedule(flaps[:-1], block=True)          # ends with the tenth blackhole
        proxy.set("pass")
        t_back = time.time()
        time.sleep(3.0)
    last = sent[-1][0]
    assert wait_for(lambda: len(rx) >= last + 1, 20.0), f"{len(rx)} of {last + 1} samples, {dict(gr.counters)}"
    missing = sorted(set(range(last + 1)) - set(rx))
    assert not missing, f"{len(missing)} samples lost: {missing[:20]}"
    assert gr.counters.get("rx_missed.fc/state", 0) == 0
    # live again: the first sample sent after the link's return arrived within 2 s of it
    first = next(seq for seq, t in sent if t >= t_back)
    assert rx[first] - t_back <= 2.0, f"resumed {rx[first] - t_back:.2f} s after the link's return"


def test_a_slow_link_flooded_with_bulk_carries_every_telemetry_sample(link):
    """`zenav chaos --scenario degraded` on the bare link: 300 +- 50 ms and 50 kB/s each way
    for 20 s, as the scenario does, while scans offer 160 kB/s on the bulk priority.  Scans
    are thinned (Zenoh drops them at the sender once the link pushes back), telemetry on the
    control priority is not: every sample arrives, in order, and neither end sees the link
    drop.  (With a proxy that buffered without bound, the backlog outgrew the lease.)"""
    from zenav.link import LinkMonitor
    proxy, ob, gr, seen = link
    mon = LinkMonitor(gr, K, "onboard")
    rx: list[int] = []
    scans_rx: list[float] = []
    gr.subscribe(K.fc_state, m.VehicleState, lambda s, k: rx.append(s.seq), recover=True)
    gr.subscribe(K.scan, m.Scan, lambda s, k: scans_rx.append(time.monotonic()))
    try:
        with _streams(ob, 0.05, 2000) as sent:
            assert wait_for(lambda: mon.up is True and len(rx) > 10, 10.0)
            lost_before = [c for c in seen.get("router-ground", []) if not c[1]]
            proxy.set(Fault("degraded", delay_ms=300, jitter_ms=50, rate_bps=50_000))
            t0 = time.monotonic()
            ups = []
            while time.monotonic() - t0 < 20.0:
                ups.append(mon.up)
                time.sleep(0.05)
            n_scans = sum(1 for t in scans_rx if t > t0 + 1.0)
            proxy.set("pass")
    finally:
        mon.close()
    assert wait_for(lambda: len(rx) >= len(sent), 20.0), f"{len(rx)} of {len(sent)} samples, {dict(gr.counters)}"
    assert sorted(rx) == list(range(len(sent))), "telemetry samples lost or doubled"
    # in order, but for what was fetched again from the cache after Zenoh gave up on it
    late = sum(1 for a, b in zip(rx, rx[1:], strict=False) if b < a)
    assert late <= gr.counters.get("rx_refilled.fc/state", 0), "telemetry samples out of order"
    assert gr.counters.get("rx_missed.fc/state", 0) == 0
    assert all(ups), "the ground saw the link drop under load"
    assert [c for c in seen.get("router-ground", []) if not c[1]] == lost_before, \
        "the onboard saw the ground router go"
    assert n_scans >= 5, "the slow link must still pass scans"


def test_losing_the_link_never_stalls_the_onboard_routers_own_services(procs, bus_factory, tmp_path):
    """A lost peer with unsent data on both links: the onboard router keeps routing between its
    own services.  Closing a TCP link whose peer stopped reading blocks the closing thread for up
    to Zenoh's 10 s SO_LINGER; with Zenoh's 2 receive threads, the two links of the lost peer
    took both, and the router read none of its services until the link came back (without
    router.rx_threads: 6 of 11 such 4 s blackholes stalled the onboard bus 1.6-2.4 s; with it,
    0 of 8).  The proxy's small receive buffer leaves unsent data at once, as a radio does."""
    from zenav.deploy.stallwatch import StallWatch
    proxy, onboard, router, ob, gr, _ = _link(procs, bus_factory, recv_buffer=8192)
    gr.session.declare_subscriber("zenav/uav1/**", lambda s: None)        # all of it goes to the ground
    local = bus_factory(onboard)                                          # another onboard service
    got: list[float] = []
    local.session.declare_subscriber(K.fc_state, lambda s: got.append(time.monotonic()))
    watch = StallWatch(local, K.fc_state, lambda: router.pid, tmp_path, name="onboard_router",
                       silent_s=1.0, min_samples=20)
    worst: list[tuple[float, float]] = []
    try:
        with _streams(ob, 0.05, 720):                 # fc/state at 20 Hz, scans at 10 Hz
            assert wait_for(lambda: len(got) > 40, 10.0), "no onboard stream"
            for _ in range(3):
                cut = time.monotonic()
                proxy.set(Fault("blackhole"))         # past the ground's 2 s lease: the links are closed
                time.sleep(4.0)
                proxy.set(Fault("pass"))
                time.sleep(3.0)
                seen = [x for x in got if x >= cut - 0.1]
                worst.append(max(((b - a_, a_ - cut) for a_, b in zip(seen, seen[1:])), default=(9.9, 0.0)))
    finally:
        watch.close()
        proxy.close()
    digests = [d for s in watch.stalls for d in s["digest"]]
    assert all(gap < 0.5 for gap, _ in worst), (worst, digests)
