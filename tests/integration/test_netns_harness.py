"""The network-namespace harness itself: isolation, link down/up, cleanup and the stale sweep."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from zenav.deploy import netns
from zenav.testing import wait_for

pytestmark = [pytest.mark.netns, pytest.mark.timeout(120)]


@pytest.fixture(autouse=True)
def _needs_netns() -> None:
    reason = netns.unavailable_reason()
    if reason:
        pytest.fail(f"this test builds network namespaces: {reason} (deselect with -m 'not netns')")


def root_links() -> set[str]:
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    return {line.split(":")[1].strip().split("@")[0] for line in out.splitlines()}


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_two_hosts_are_isolated_reachable_and_cut_by_link_down():
    before = root_links()
    with netns.TwoHosts() as net:
        g, o = net["ground"], net["onboard"]
        assert {g.ns, o.ns} <= set(netns.list_namespaces())
        assert root_links() == before                      # nothing added to the host's namespace
        addr = g.run(["ip", "-o", "-4", "addr", "show", "dev", g.ifname]).stdout
        assert f"{g.address}/30" in addr
        server = g.spawn([sys.executable, "-c",
                          "import socket,time\ns=socket.socket()\n"
                          f"s.bind(({g.address!r}, 9911))\ns.listen()\ntime.sleep(60)\n"])
        assert wait_for(lambda: net.tcp_reachable("onboard", "ground", 9911), 10.0, 0.2)
        net.link_down("onboard")
        assert not net.tcp_reachable("onboard", "ground", 9911, timeout_s=0.5)
        net.link_up("onboard")
        assert wait_for(lambda: net.tcp_reachable("onboard", "ground", 9911), 10.0, 0.2)
    assert server.poll() is not None                       # stopped by destroy()
    assert g.ns not in netns.list_namespaces() and o.ns not in netns.list_namespaces()


def test_destroy_stops_processes_started_by_hand_in_the_namespaces():
    net = netns.TwoHosts()
    net.create()
    try:
        # started outside the harness's spawn(), still inside our namespace
        stray = subprocess.Popen(["ip", "netns", "exec", net["ground"].ns, sys.executable, "-c",
                                  "import time; time.sleep(60)"])
        assert wait_for(lambda: stray.pid in netns.ns_pids(net["ground"].ns), 5.0)
    finally:
        net.destroy()
    assert stray.wait(timeout=10) is not None
    assert net["ground"].ns not in netns.list_namespaces()


def test_sweep_removes_stale_harness_namespaces_only():
    stale = f"{netns.PREFIX}-{dead_pid()}-1-ground"
    foreign = f"othertool-{os.getpid()}"
    mine_alive = f"{netns.PREFIX}-{os.getpid()}-999-ground"
    for ns in (stale, foreign, mine_alive):
        subprocess.run(["ip", "netns", "add", ns], check=True)
    try:
        removed = netns.sweep_stale()
        present = set(netns.list_namespaces())
        assert stale in removed and stale not in present
        assert foreign in present and mine_alive in present
        with pytest.raises(netns.NetnsError, match="refusing"):
            netns.delete_namespace(foreign)
    finally:
        for ns in (stale, foreign, mine_alive):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_bad_harness_arguments_are_refused():
    with pytest.raises(netns.NetnsError, match="distinct"):
        netns.TwoHosts(("a", "a"))
    with pytest.raises(netns.NetnsError, match="private"):
        netns.TwoHosts(subnet="8.8.8.0/30")
    with pytest.raises(netns.NetnsError, match="host name"):
        netns.TwoHosts(("Ground!", "onboard"))
