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


def test_a_flap_the_link_rode_out_is_not_matched_to_a_later_loss():
    from zenav.deploy.chaos import detect_delays
    # flaps of 0.5 s at 10 s and 12 s ride through (the heartbeat is stale only after 1 s);
    # a 3 s cut at 20 s is seen 1.02 s in; a 1 s cut at 30 s is seen just after its return
    cuts = [(10.0, 10.5), (12.0, 12.5), (20.0, 23.0), (30.0, 31.0)]
    lost = [21.02, 21.5, 22.9, 31.05]
    assert [round(d, 2) for d in detect_delays(lost, cuts)] == [1.02, 1.05]
    # the outage still running at the end of the run
    assert [round(d, 2) for d in detect_delays([41.0], [(40.0, None)])] == [1.0]


def test_missing_samples_are_ranges_and_late_recovered_ones_fill_their_gap():
    from zenav.deploy.chaos import missing_ranges
    assert missing_ranges([0, 1, 2, 5, 6, 9]) == [(3, 4), (7, 8)]
    # an outage's samples recovered after the first live one: nothing missing
    assert missing_ranges([0, 1, 2, 40, 3, 4, 5] + list(range(6, 40)) + [41]) == []
    # a restarted publisher counts from 0 again: each run is judged alone
    assert missing_ranges([0, 1, 2, 3, 10, 11, 0, 1, 3]) == [(4, 9), (2, 2)]
    assert missing_ranges([]) == []
