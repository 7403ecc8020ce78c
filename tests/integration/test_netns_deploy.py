"""Two hosts in network namespaces over the TLS link: security, status, the end-to-end flow.

Each test builds its own pair of namespaces (deploy/netns.py): ground 10.250.0.1/30 and onboard
10.250.0.2/30 on a veth pair, certificates from `zenav certs` for exactly those addresses, and
the routers configured by deploy/routercfg.py with mTLS and access control.  Services use plain
TCP to their own router on the namespace's 127.0.0.1; only the router link crosses the veth.
Everything is stopped and the namespaces deleted in teardown, even when a test fails.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from zenav.deploy import certs, netns, registry
from zenav.testing import CSAIL, REPO, wait_for

# Every test here starts routers in fresh namespaces: several seconds each.
pytestmark = [pytest.mark.netns, pytest.mark.slow, pytest.mark.timeout(180)]

PROBE = REPO / "tests/netns/probe.py"
LOCAL_PORT = 7447          # each namespace has its own loopback: both hosts use the same port
LINK_PORT = 7448           # the ground router's TLS listener for the link
FAST_FAIL = ("--timeout-ms", "1000")   # a session that must not open: give up after 1 s


# ----------------------------------------------------------------------------- helpers

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def write_toml(path: Path, data: dict[str, Any]) -> Path:
    """A small TOML writer for host configs (tables of scalars and lists)."""
    lines: list[str] = []

    def table(prefix: str, d: dict[str, Any]) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if prefix and scalars:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    path.write_text("\n".join(lines) + "\n")
    return path


def service_available(name: str) -> bool:
    try:
        return registry.available(registry.SERVICES[name])
    except ImportError:       # its package does not exist yet
        return False


class Deployment:
    """Two namespace hosts with certificates, host configs and helpers to run zenav in them."""

    def __init__(self, net: netns.TwoHosts, tmp: Path):
        self.net, self.tmp = net, tmp
        self.ground, self.onboard = net["ground"], net["onboard"]
        self.certs = tmp / "certs"
        certs.issue(self.certs, {"onboard": [self.onboard.address],
                                 "ground": [self.ground.address]}, days=2)
        self.cfg = {"ground": self._host_config("ground"), "onboard": self._host_config("onboard")}
        self.n = 0

    # ---------------------------------------------------------------- configs
    def host_table(self, name: str) -> dict[str, Any]:
        local = f"tcp/127.0.0.1:{LOCAL_PORT}"
        link = f"tls/{self.ground.address}:{LINK_PORT}"
        router: dict[str, Any] = {
            "listen": [local, link] if name == "ground" else [local],
            "connect": [] if name == "ground" else [link],
            "tls": {"ca": str(self.certs / "ca.pem"), "cert": str(self.certs / f"{name}.pem"),
                    "key": str(self.certs / f"{name}.key")},
            "access": {"enabled": True},
        }
        return {"host": {"name": name, "vehicle": "uav1"}, "router": router,
                "bus": {"connect": [local]}}

    def _host_config(self, name: str, services: dict[str, Any] | None = None) -> Path:
        data = self.host_table(name)
        if services:
            data["services"] = services
        return write_toml(self.tmp / f"{name}.toml", data)

    def set_services(self, name: str, services: dict[str, Any]) -> Path:
        self.cfg[name] = self._host_config(name, services)
        return self.cfg[name]

    # ---------------------------------------------------------------- processes
    def log(self, label: str) -> Path:
        self.n += 1
        return self.tmp / f"{label}-{self.n}.log"

    def zenav(self, host: str, *args: str, label: str = "zenav") -> subprocess.Popen:
        h = self.net[host]
        return h.spawn([sys.executable, "-m", "zenav.deploy.cli", *args], self.log(f"{host}-{label}"),
                       cwd=REPO)

    def zenav_run(self, host: str, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
        return self.net[host].run([sys.executable, "-m", "zenav.deploy.cli", *args], timeout=timeout,
                                  cwd=REPO)

    def router(self, host: str) -> subprocess.Popen:
        return self.zenav(host, "router", "--config", str(self.cfg[host]), label="router")

    def probe(self, host: str, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
        return self.net[host].run([sys.executable, str(PROBE), *args], timeout=timeout, cwd=REPO)

    def probe_bg(self, host: str, *args: str) -> subprocess.Popen:
        return self.net[host].spawn([sys.executable, str(PROBE), *args],
                                    self.log(f"{host}-probe"), cwd=REPO)

    @staticmethod
    def output(p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text()  # type: ignore[attr-defined]

    def wait_line(self, p: subprocess.Popen, text: str, timeout_s: float) -> bool:
        return bool(wait_for(lambda: text in self.output(p) or p.poll() is not None, timeout_s, 0.05)) \
            and text in self.output(p)

    def status(self, host: str) -> dict[str, dict]:
        r = self.zenav_run(host, "status", "--json", "--config", str(self.cfg[host]))
        if r.returncode != 0:
            return {}
        return {row["service"]: row for row in json.loads(r.stdout)}

    def wait_status(self, host: str, services: set[str], timeout_s: float) -> dict[str, dict]:
        got: dict[str, dict] = {}

        def have() -> bool:
            got.clear()
            got.update(self.status(host))
            return services <= set(got)
        wait_for(have, timeout_s, 0.3)
        return got

    def wait_link_listener(self, timeout_s: float = 20.0) -> bool:
        """The ground router accepts connections on its TLS link port (seen from onboard)."""
        return bool(wait_for(lambda: self.net.tcp_reachable("onboard", "ground", LINK_PORT),
                             timeout_s, 0.1))

    def local(self, host: str) -> list[str]:
        return ["--connect", f"tcp/127.0.0.1:{LOCAL_PORT}"]

    def link_as(self, identity: str | None) -> list[str]:
        """Probe arguments: dial the ground router's TLS listener with ``identity``'s cert."""
        args = ["--connect", f"tls/{self.ground.address}:{LINK_PORT}"]
        return args + (["--tls", str(self.certs), identity] if identity else [])


def watch_events(d: Deployment, p: subprocess.Popen) -> list[dict]:
    return [json.loads(x) for x in d.output(p).splitlines() if x.startswith("{")]


def first_event(d: Deployment, p: subprocess.Popen, service: str, alive: bool,
                after: float = 0.0) -> dict | None:
    return next((e for e in watch_events(d, p)
                 if e["service"] == service and e["alive"] == alive and e["t"] >= after), None)


@pytest.fixture
def deployment(tmp_path: Path) -> Iterator[Deployment]:
    reason = netns.unavailable_reason()
    if reason:
        pytest.fail(f"this test builds network namespaces: {reason} "
                    f"(CI runs as root; deselect locally with -m 'not netns')")
    net = netns.TwoHosts()
    net.create()
    try:
        yield Deployment(net, tmp_path)
    finally:
        net.destroy()
    assert net["ground"].ns not in netns.list_namespaces()


# ----------------------------------------------------------------------------- security

def test_a_peer_without_a_valid_certificate_cannot_connect(deployment: Deployment, tmp_path: Path):
    d = deployment
    d.router("ground")
    assert d.wait_link_listener(), "ground router did not come up"
    # A rogue CA issuing a certificate with the right common name and address.
    rogue = tmp_path / "rogue"
    certs.issue(rogue, {"onboard": [d.onboard.address]}, days=2)
    ca_only = d.probe("onboard", "open", *d.link_as(None), "--ca", str(d.certs / "ca.pem"), *FAST_FAIL)
    forged = d.probe("onboard", "open", *d.link_as(None), "--tls", str(rogue), "onboard",
                     "--ca", str(d.certs / "ca.pem"), *FAST_FAIL)
    genuine = d.probe("onboard", "open", *d.link_as("onboard"))
    assert ca_only.returncode == 3, ca_only.stdout + ca_only.stderr      # no client certificate
    assert forged.returncode == 3, forged.stdout + forged.stderr         # signed by another CA
    assert genuine.returncode == 0, genuine.stdout + genuine.stderr      # the control


def test_plain_tcp_is_refused_by_the_tls_router(deployment: Deployment):
    d = deployment
    d.router("ground")
    assert d.wait_link_listener()
    tls_port_plain = d.probe("onboard", "open", "--connect", f"tcp/{d.ground.address}:{LINK_PORT}",
                             *FAST_FAIL)
    services_port = d.probe("onboard", "open", "--connect", f"tcp/{d.ground.address}:{LOCAL_PORT}",
                            *FAST_FAIL)
    assert tls_port_plain.returncode == 3, tls_port_plain.stdout
    assert services_port.returncode == 3, services_port.stdout   # plain TCP listens on loopback only
    assert d.probe("onboard", "open", *d.link_as("onboard")).returncode == 0


def test_the_onboard_identity_is_denied_a_goal_at_the_receiver(deployment: Deployment):
    d = deployment
    router = d.router("ground")
    assert d.wait_link_listener()
    listener = d.probe_bg("ground", "listen", *d.local("ground"), "--key", "goal", "--key", "fc_state",
                          "--seconds", "30")
    assert d.wait_line(listener, "ready", 20.0), d.output(listener)
    sent = d.probe("onboard", "put", *d.link_as("onboard"), "--key", "goal", "--key", "fc_state",
                   "--count", "20", "--period", "0.05")
    assert sent.returncode == 0 and "sent" in sent.stdout, sent.stdout + sent.stderr

    def received(key: str) -> int:
        return sum(1 for e in watch_events(d, listener) if e["key"] == key)

    assert wait_for(lambda: received("fc_state") >= 15, 10.0), d.output(listener)   # the link works
    time.sleep(0.5)
    assert received("goal") == 0, "a goal from the onboard identity reached the ground"
    # ... and the router said so.
    assert wait_for(lambda: "access denied" in d.output(router) and "mission/goal" in d.output(router),
                    5.0), d.output(router)[-3000:]
    # A ground service may put goals (local identity = ground) but never fc/state.
    states_before = received("fc_state")
    d.probe("ground", "put", *d.local("ground"), "--key", "goal", "--key", "fc_state", "--count", "5")
    assert wait_for(lambda: received("goal") >= 4, 10.0), d.output(listener)
    time.sleep(0.3)
    assert received("fc_state") == states_before, "fc/state from a ground service got through"


# ----------------------------------------------------------------------------- status and link loss

def test_status_on_either_host_lists_both_and_marks_the_other_lost_within_2s(deployment: Deployment):
    d = deployment
    d.set_services("onboard", {"lidar": {"source": "replay", "file": str(CSAIL), "loop": True}})
    d.router("ground")
    d.router("onboard")
    lidar = d.zenav("onboard", "run", "lidar", "--config", str(d.cfg["onboard"]), label="lidar")
    both = {"router-ground", "router-onboard", "lidar"}
    for host in ("ground", "onboard"):
        rows = d.wait_status(host, both, 40.0)
        assert both <= set(rows), (host, rows, d.output(lidar)[-2000:])
        assert rows["lidar"]["host"] == "onboard" and rows["router-ground"]["host"] == "ground"
    watch = {h: d.zenav(h, "status", "--watch", "--json", "--config", str(d.cfg[h]), label="watch")
             for h in ("ground", "onboard")}
    other = {"ground": "router-onboard", "onboard": "router-ground"}
    for h, p in watch.items():
        assert wait_for(lambda: first_event(d, p, other[h], True), 20.0), d.output(p)
    time.sleep(0.5)
    t_cut = time.time()
    d.net.link_down()
    for h, p in watch.items():
        down = wait_for(lambda: first_event(d, p, other[h], False, t_cut), 5.0)
        assert down, f"{h}: no DOWN for {other[h]} within 5 s of the cut:\n{d.output(p)}"
        assert down["t"] - t_cut < 2.0, (h, down["t"] - t_cut)
    lost = first_event(d, watch["ground"], "lidar", False, t_cut)
    assert lost and lost["t"] - t_cut < 2.0, d.output(watch["ground"])
    # The onboard router retries forever: the link comes back by itself.
    t_up = time.time()
    d.net.link_up()
    for h, p in watch.items():
        assert wait_for(lambda: first_event(d, p, other[h], True, t_up), 20.0), d.output(p)
    assert wait_for(lambda: first_event(d, watch["ground"], "lidar", True, t_up), 20.0)
    time.sleep(2.0)
    for host in ("ground", "onboard"):          # and stays up: nothing flaps after the return
        assert both <= set(d.status(host)), (host, d.output(watch[host]))
        last = {e["service"]: e["alive"] for e in watch_events(d, watch[host])}
        assert last.get(other[host]) is True, d.output(watch[host])


# ----------------------------------------------------------------------------- end to end

# The issue's host profiles (the simulator plays the vehicle onboard).
ONBOARD_SERVICES = ("sim", "lidar", "local_planner", "fc_bridge", "recorder")
GROUND_SERVICES = ("mapper", "global_planner", "ground_station", "recorder")


def _profile(d: Deployment, host: str, services: list[str]) -> Path:
    p = d.tmp / f"profile-{host}.toml"
    p.write_text(f'description = "netns {host}"\n[[host]]\nname = "{host}"\n'
                 f'config = "{d.cfg[host]}"\nservices = {json.dumps(services)}\n')
    return p


def _shipped_services(name: str) -> dict[str, Any]:
    """[services.*] of the shipped sim host configs, so the test follows their settings."""
    return tomllib.loads((REPO / f"deploy/hosts/sim-{name}.toml").read_text()).get("services", {})


def test_end_to_end_onboard_with_sim_and_ground_over_tls(deployment: Deployment):
    """onboard profile (+ simulator) in one namespace, ground profile in the other, over mTLS
    with access control.  Always asserted: both hosts see each other's services, scans cross
    the link, a goal from the ground reaches the vehicle host, state never comes from the
    ground.  With the mapper: a SLAM pose is computed from those scans.  With the global
    planner: a path for the goal comes back to the vehicle host."""
    d = deployment
    have = {s: service_available(s) for s in ONBOARD_SERVICES + GROUND_SERVICES}
    onboard_services = _shipped_services("onboard")
    if not have["sim"]:      # no simulator yet: the lidar replays a real log instead
        onboard_services["lidar"] = {"source": "replay", "file": str(CSAIL), "loop": True}
    d.set_services("onboard", onboard_services)
    d.set_services("ground", _shipped_services("ground"))
    onboard = [s for s in ONBOARD_SERVICES if have[s]]
    ground = [s for s in GROUND_SERVICES if have[s]]
    up_g = d.zenav("ground", "up", str(_profile(d, "ground", ground)), label="up")
    up_o = d.zenav("onboard", "up", str(_profile(d, "onboard", onboard)), label="up")
    def instance(svc: str, host: str) -> str:     # services on every host carry the host name
        return f"{svc}-{host}" if svc == "recorder" else svc

    everyone = {"router-ground", "router-onboard", *(instance(s, "onboard") for s in onboard),
                *(instance(s, "ground") for s in ground)}
    for host, up in (("ground", up_g), ("onboard", up_o)):
        rows = d.wait_status(host, everyone, 60.0)
        assert everyone <= set(rows), (host, sorted(rows), d.output(up)[-2000:])
    # Each host's own services report that host (the recorders as recorder-<host>).
    for host, names in (("ground", ground), ("onboard", onboard)):
        rows = d.status(host)
        for n in names:
            assert rows[instance(n, host)]["host"] == host, (n, rows[instance(n, host)])

    # Scans cross the link (bulk priority link) ...
    scan = d.zenav_run("ground", "echo", "lidar/scan", "--count", "2", "--json", "--timeout", "30",
                       "--config", str(d.cfg["ground"]), timeout=60)
    assert scan.returncode == 0 and len(scan.stdout.splitlines()) == 2, scan.stderr
    # ... and reach the mapper, which localises with them.
    if have["mapper"]:
        pose = d.zenav_run("ground", "echo", "slam/pose", "--count", "1", "--timeout", "60",
                           "--config", str(d.cfg["ground"]), timeout=90)
        assert pose.returncode == 0, pose.stderr

    # A goal from the ground reaches the vehicle host; a path comes back when a planner runs.
    watch_keys = ["--key", "goal"] + (["--key", "path"] if have["global_planner"] else [])
    onboard_listener = d.probe_bg("onboard", "listen", *d.local("onboard"), *watch_keys,
                                  "--seconds", "90")
    assert d.wait_line(onboard_listener, "ready", 20.0)
    d.probe("ground", "put", *d.local("ground"), "--key", "goal", "--count", "3", "--period", "0.3")
    assert wait_for(lambda: any(e["key"] == "goal" for e in watch_events(d, onboard_listener)), 10.0), \
        d.output(onboard_listener)
    if have["global_planner"]:
        assert wait_for(lambda: any(e["key"] == "path" for e in watch_events(d, onboard_listener)),
                        60.0), d.output(up_g)[-3000:]

    # The ground cannot speak for the autopilot: fc/state put on the ground never reaches onboard.
    state_listener = d.probe_bg("onboard", "listen", *d.local("onboard"), "--key", "fc_state",
                                "--seconds", "30")
    assert d.wait_line(state_listener, "ready", 20.0)
    d.probe("ground", "put", *d.local("ground"), "--key", "fc_state", "--count", "5")
    time.sleep(1.0)
    spoofed = [e for e in watch_events(d, state_listener) if e["tag"] == "probe"]
    assert spoofed == [], "fc/state from the ground identity reached the vehicle"

    if have["fc_bridge"] and have["sim"]:
        # The autopilot's state crosses the link; the ground commands, the vehicle itself cannot.
        state = d.zenav_run("ground", "echo", "fc/state", "--count", "1", "--timeout", "30",
                            "--config", str(d.cfg["ground"]), timeout=60)
        assert state.returncode == 0, state.stderr
        cmd = d.zenav_run("ground", "cmd", "hold", "--timeout", "5", "--config", str(d.cfg["ground"]))
        assert "hold:" in cmd.stdout, cmd.stdout + cmd.stderr          # a reply, ok or refused
        own = d.zenav_run("onboard", "cmd", "hold", "--timeout", "1", "--config", str(d.cfg["onboard"]))
        assert own.returncode == 2 and "no reply" in own.stderr, own.stdout + own.stderr


def test_only_the_ground_identity_may_command_the_vehicle(deployment: Deployment):
    """fc/command queries: from the ground through the link they are answered, from a process
    on the vehicle (the onboard identity) they never reach the queryable."""
    d = deployment
    d.router("ground")
    d.router("onboard")
    assert d.wait_status("ground", {"router-ground", "router-onboard"}, 30.0)
    server = d.probe_bg("onboard", "serve", *d.local("onboard"), "--key", "fc_command",
                        "--seconds", "60")
    assert d.wait_line(server, "ready", 20.0), d.output(server)

    def replies(host: str) -> int:
        r = d.probe(host, "query", *d.local(host), "--key", "fc_command")
        assert r.returncode == 0, r.stdout + r.stderr
        return int(r.stdout.split()[-1])

    assert wait_for(lambda: replies("ground") == 1, 20.0, 0.5), "the ground's command got no reply"
    assert replies("onboard") == 0, "an onboard process commanded the vehicle"
