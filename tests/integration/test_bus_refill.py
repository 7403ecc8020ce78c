"""A recovering subscriber asks a publisher's cache again for what Zenoh's advanced subscriber
gave up on (zenav.bus.Refill): against a real router, a real advanced publisher and its cache."""

from __future__ import annotations

import types

from zenav import bus as zbus
from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import wait_for

K = Keys("uav1")


def _publisher(router_port, bus_factory, cache: int, n: int):
    """A ground bus, and an onboard advanced publisher with ``n`` samples sent (sequence
    numbers 0..n-1 carrying seq 0..n-1), the last ``cache`` of them in its cache."""
    ob, gr = bus_factory(router_port), bus_factory(router_port)
    pub = ob.publisher(K.fc_state, m.VehicleState, cache=cache)
    for i in range(n):
        pub.put(m.VehicleState(seq=i, mode="GUIDED"))
    probe: list[int] = []                          # the cache answers across the router
    gr.subscribe(K.fc_state, m.VehicleState, lambda s, k: probe.append(s.seq), recover=True)
    assert wait_for(lambda: probe and probe[-1] == n - 1, 10.0), probe
    return gr, pub._pub.id


def _refill(gr, got: list[int]) -> zbus.Refill:
    def deliver(sample):
        if hasattr(sample, "payload"):             # a real sample (the stand-ins below have none)
            got.append(m.decode(sample.payload.to_bytes(), (m.VehicleState,)).seq)
    return zbus.Refill(gr, K.fc_state, "fc/state", deliver)


def _delivered(r: zbus.Refill, source, sns) -> None:
    """What Zenoh's subscriber delivered: stand-ins with the sequence numbers only."""
    for sn in sns:
        r.on_sample(types.SimpleNamespace(source_info=types.SimpleNamespace(source_id=source, source_sn=sn)))


def test_the_holes_are_the_sequence_numbers_below_the_highest_delivered_that_never_came(router_port, bus_factory):
    gr = bus_factory(router_port)
    r = zbus.Refill(gr, K.fc_state, "fc/state", lambda s: None)
    _delivered(r, "src", [10, 11, 12, 15, 16, 19])
    assert r.holes("src") == [13, 14, 17, 18]
    _delivered(r, "src", [13, 14])
    assert r.holes("src") == [17, 18]
    assert r.holes("other") == []


def test_a_reported_gap_is_fetched_again_from_the_cache_by_its_sequence_numbers(router_port, bus_factory):
    gr, source = _publisher(router_port, bus_factory, cache=100, n=12)
    got: list[int] = []
    r = _refill(gr, got)
    _delivered(r, source, [0, 1, 2, 3, 4, 9, 10, 11])          # 5..8 given up on
    r.on_miss(types.SimpleNamespace(source=source, nb=4))     # the report may come before or after
    assert wait_for(lambda: len(got) == 4, 10.0), got
    assert sorted(got) == [5, 6, 7, 8] and r.holes(str(source)) == []
    assert gr.counters["rx_refilled.fc/state"] == 4
    assert gr.counters["rx_missed.fc/state"] == 0


def test_a_gap_the_cache_no_longer_holds_is_counted_missed_after_the_attempts(router_port, bus_factory, monkeypatch):
    monkeypatch.setattr(zbus, "REFILL_ATTEMPTS", 2)
    monkeypatch.setattr(zbus, "REFILL_RETRY_S", 0.1)
    gr, source = _publisher(router_port, bus_factory, cache=5, n=20)
    got: list[int] = []
    r = _refill(gr, got)
    _delivered(r, source, [0, *range(4, 20)])                 # 1..3: evicted from the cache long ago
    r.on_miss(types.SimpleNamespace(source=source, nb=3))
    assert wait_for(lambda: gr.counters["rx_missed.fc/state"] == 3, 10.0), dict(gr.counters)
    assert got == [] and gr.counters["rx_refilled.fc/state"] == 0
    assert r.holes(str(source)) == []                         # settled: not asked for again


def test_a_miss_from_a_source_never_seen_is_lost_at_once(router_port, bus_factory):
    gr = bus_factory(router_port)
    r = zbus.Refill(gr, K.fc_state, "fc/state", lambda s: None)
    r.on_miss(types.SimpleNamespace(source="nobody", nb=2))
    assert gr.counters["rx_missed.fc/state"] == 2
