"""The chaos report's outage bookkeeping."""

from __future__ import annotations

from zenav.deploy.chaos import _link_cuts


def test_cuts_come_from_the_proxy_and_from_the_ground_host_going_down():
    faults = [{"t": 1.0, "mode": "blackhole"}, {"t": 2.0, "mode": "pass"},
              {"t": 3.0, "mode": "reset"}, {"t": 3.5, "mode": "pass"},
              {"t": 5.0, "mode": "kill -9 host ground"}, {"t": 8.0, "mode": "restart host ground"},
              {"t": 9.0, "mode": "kill -9 onboard/lidar"}, {"t": 10.0, "mode": "blackhole"}]
    assert _link_cuts(faults) == [(1.0, 2.0), (3.0, 3.5), (5.0, 8.0), (10.0, None)]
