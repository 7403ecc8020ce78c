"""The ground router repairs a split link: the peer router's token alive, its heartbeats gone.

Zenoh 1.x can leave the router-to-router link split after an outage about one lease long
(eclipse-zenoh/zenoh#2806).  The split cannot be produced on demand, but its signature can:
here a client declares the onboard router's liveliness token and never sends its heartbeat.
The ground router must notice, reopen its session (logged, counted in its health) and keep
serving its local clients.
"""

from __future__ import annotations

import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.testing import free_port, wait_for, wait_port

pytestmark = pytest.mark.timeout(90)
K = Keys("uav1")


def test_a_token_without_heartbeats_makes_the_ground_router_reopen_and_clients_carry_on(procs, bus_factory):
    port = free_port()
    router = procs.start("router", "--listen", f"tcp/127.0.0.1:{port}", "--set", 'host.name="ground"',
                         "--set", "router.split_repair_s=2.0", name="router-ground")
    wait_port(port)
    fake_onboard = bus_factory(port)
    fake_onboard.token(K.health("router-onboard"))             # alive, but never a heartbeat
    client = bus_factory(port)
    got: list[int] = []
    client.subscribe(K.goal, m.Goal, lambda g, k: got.append(g.goal_id))
    sender = bus_factory(port)
    pub = sender.publisher(K.goal, m.Goal)

    def repaired() -> bool:
        return "link split" in procs.output(router)
    assert wait_for(repaired, 20.0), procs.output(router)[-2000:]
    # after the reopen the local clients reconnect by themselves and traffic flows again
    n = len(got)

    def flows() -> bool:
        pub.put(m.Goal(goal_id=7, x=1.0, y=1.0))
        return len(got) > n
    assert wait_for(flows, 15.0, period_s=0.2)
    healths: list[m.Health] = []
    client.subscribe(K.health("router-ground"), m.Health, lambda h, k: healths.append(h))
    assert wait_for(lambda: any(h.counters.get("split_repairs", 0) >= 1 for h in healths), 5.0)
    assert router.poll() is None                                 # repaired in place, not crashed
