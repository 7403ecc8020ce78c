"""The bus over real routers: two routers on 127.0.0.1, clients of each, validation at receipt."""

from __future__ import annotations

import threading

import numpy as np

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import free_port, wait_for


def test_two_routers_carry_messages_between_their_clients(procs, bus_factory):
    ground, onboard = free_port(), free_port()
    procs.router(ground, host="ground")
    procs.router(onboard, connect=[ground], host="onboard")
    k = Keys("uav1")
    sub_side = bus_factory(ground)
    pub_side = bus_factory(onboard)
    got: list[m.Scan] = []
    sub_side.subscribe(k.scan, m.Scan, lambda s, key: got.append(s))
    pub = pub_side.publisher(k.scan, m.Scan, bulk=True)
    scan = m.Scan(seq=1, angles=np.linspace(0, 6, 1600, dtype=np.float32),
                  ranges=np.full(1600, 4.0, np.float32))
    # The router link comes up asynchronously: publish until the first sample arrives.
    assert wait_for(lambda: pub.put(scan) and got, 10.0, period_s=0.1)
    assert got[0].seq == 1 and len(got[0].ranges) == 1600
    # ... and in the other direction, a control message
    states: list[m.VehicleState] = []
    pub_side.subscribe(k.fc_state, m.VehicleState, lambda s, key: states.append(s))
    sp = sub_side.publisher(k.fc_state, m.VehicleState)
    assert wait_for(lambda: sp.put(m.VehicleState(armed=True, mode="GUIDED")) and states, 10.0, 0.1)
    assert states[0].armed and states[0].mode == "GUIDED"


def test_query_crosses_the_link_and_bad_requests_get_a_reason(procs, bus_factory):
    ground, onboard = free_port(), free_port()
    procs.router(ground, host="ground")
    procs.router(onboard, connect=[ground], host="onboard")
    k = Keys("uav1")
    fc = bus_factory(onboard)
    gs = bus_factory(ground)
    seen: list[m.Command] = []

    def handle(cmd: m.Command) -> m.CommandReply:
        seen.append(cmd)
        return m.CommandReply(action=cmd.action, success=False, reason="not armable yet: EKF")

    fc.queryable(k.fc_command, m.Command, handle, name="command")
    replies = wait_for(lambda: gs.query(k.fc_command, m.Command(action="arm"), m.CommandReply, 2.0), 10.0)
    assert replies and replies[0].reason == "not armable yet: EKF" and not replies[0].success
    # A malformed request never reaches the handler; the querier gets an error reply.
    n = len(seen)
    raw = list(gs.session.get(k.fc_command, payload=b"\x93garbage", timeout=2.0))
    assert raw and raw[0].ok is None
    assert b"invalid request" in raw[0].err.payload.to_bytes()
    assert len(seen) == n and fc.counters["rx_invalid.command"] == 1


def test_invalid_payloads_are_counted_and_the_subscriber_lives_on(router_port, bus_factory):
    k = Keys("uav1")
    rx = bus_factory(router_port)
    tx = bus_factory(router_port)
    got: list[m.Setpoint] = []
    ev = threading.Event()

    def on_sp(sp: m.Setpoint, key: str) -> None:
        got.append(sp)
        ev.set()

    rx.subscribe(k.setpoint, m.Setpoint, on_sp, name="setpoint")
    good = m.Setpoint(velocity=(1.0, 0.0, 0.0), ttl_s=0.5, mode="follow")

    # Routes propagate asynchronously: first make sure a sample gets through at all.
    assert wait_for(lambda: tx.session.put(k.setpoint, good.encode()) or ev.wait(0.2), 10.0)
    ev.clear()
    n = len(got)
    tx.session.put(k.setpoint, b"\x00\x01 not msgpack")
    tx.session.put(k.setpoint, m.Health(service="x").encode())  # wrong type on this key
    tx.session.put(k.setpoint, good.encode())
    assert ev.wait(5.0)
    assert len(got) == n + 1 and got[-1].velocity == (1.0, 0.0, 0.0)
    assert wait_for(lambda: rx.counters["rx_invalid.setpoint"] == 2, 2.0), rx.counters
    # a handler that raises is counted, not fatal
    boom = threading.Event()

    def bad_handler(sp: m.Setpoint, key: str) -> None:
        boom.set()
        raise RuntimeError("bug in a handler")

    rx.subscribe(k.setpoint, m.Setpoint, bad_handler, name="boom")
    assert wait_for(lambda: tx.session.put(k.setpoint, good.encode()) or boom.is_set(), 5.0, 0.1)
    assert wait_for(lambda: rx.counters["handler_error.boom"] >= 1, 2.0)
    ev.clear()
    tx.session.put(k.setpoint, good.encode())
    assert ev.wait(5.0)


def test_producer_refuses_invalid_messages(router_port, bus_factory):
    tx = bus_factory(router_port)
    pub = tx.publisher(Keys().setpoint, m.Setpoint)
    assert not pub.put(m.Setpoint(velocity=(float("nan"), 0.0, 0.0)))
    assert tx.counters["tx_invalid.local/setpoint"] == 1
