"""zenav.link.LinkMonitor's state machine, driven by hand (no Zenoh)."""

from __future__ import annotations

from zenav import messages as m
from zenav.keys import Keys
from zenav.link import LinkMonitor


class FakeBus:
    def __init__(self) -> None:
        self.token_cb = None
        self.beat_cb = None

    def watch_alive(self, key, cb, history=False):
        self.token_cb = cb

    def subscribe(self, key, cls, cb, name=""):
        self.beat_cb = cb


def test_a_heartbeat_before_the_token_is_not_a_loss_and_one_outage_counts_once():
    bus, now = FakeBus(), [100.0]
    changes: list[bool] = []
    mon = LinkMonitor(bus, Keys("uav1"), "onboard", on_change=lambda up, t: changes.append(up),
                      stale_s=2.0, clock=lambda: now[0])
    try:
        beat = m.Health(service="router-onboard", host="onboard")
        bus.beat_cb(beat, "k")                        # heartbeat first: the token's history is late
        assert mon.up is None and changes == []
        bus.token_cb("k", True)
        assert mon.up is True and changes == [True]
        now[0] += 0.5
        bus.token_cb("k", False)                      # the outage
        now[0] += 2.5
        mon._evaluate("heartbeat stale")              # ... also goes stale: still one loss
        assert changes == [True, False]
        bus.beat_cb(beat, "k")                        # back: a heartbeat alone is not enough
        assert changes == [True, False]
        bus.token_cb("k", True)
        assert changes == [True, False, True] and mon.transitions == 3
    finally:
        mon.close()
