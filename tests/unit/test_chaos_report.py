"""The chaos report's outage bookkeeping."""

from __future__ import annotations

from zenav.deploy.chaos import _link_cuts


def test_cuts_come_from_the_proxy_and_from_the_ground_host_going_down():
    faults = [{"t": 1.0, "mode": "blackhole"}, {"t": 2.0, "mode": "pass"},
              {"t": 3.0, "mode": "reset"}, {"t": 3.5, "mode": "pass"},
              {"t": 5.0, "mode": "kill -9 host ground"}, {"t": 8.0, "mode": "restart host ground"},
              {"t": 9.0, "mode": "kill -9 onboard/lidar"}, {"t": 10.0, "mode": "blackhole"}]
    assert _link_cuts(faults) == [(1.0, 2.0), (3.0, 3.5), (5.0, 8.0), (10.0, None)]


def test_a_kill_is_judged_on_the_samples_before_the_next_fault():
    from types import SimpleNamespace

    from zenav.deploy.chaos import braked_after, fc_link_back_after

    def st(t: float, v: float, link: str = "up") -> SimpleNamespace:
        return SimpleNamespace(stamp=t, velocity=(v, 0.0, 0.0), fc_link=link)

    # 1.6 m/s at the kill: braked once under 0.8 m/s; a slow-down after the next fault is not its
    states = [st(9.9, 1.6), st(10.2, 1.2), st(10.5, 0.7), st(11.0, 1.5), st(14.5, 0.1)]
    assert abs(braked_after(states, 10.0, until=14.0) - 0.5) < 1e-9
    assert braked_after(states[:2] + states[3:], 10.0, until=14.0) is None
    # no fc/state while fc_bridge is down; the new bridge's first samples precede its autopilot link
    states = [st(9.9, 1.6), st(10.8, 1.5, "unknown"), st(11.3, 1.5)]
    assert abs(fc_link_back_after(states, 10.0, until=14.0) - 1.3) < 1e-9
    assert fc_link_back_after(states, 10.0, until=11.0) is None
