"""Real zenav processes: status from liveliness, echo, clean shutdown, the supervisor."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenav.testing import CSAIL, REPO, free_port, wait_for


def replay_service(procs, port: int, *extra: str):
    return procs.start("run", "lidar", "--source", "replay", "--file", str(CSAIL),
                       "--connect", f"tcp/127.0.0.1:{port}", *extra, name="lidar")


def zenav(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenav.deploy.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def status(port: int) -> list[dict]:
    r = zenav("status", "--json", "--connect", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


class Watch:
    """`zenav status --watch --json` running in the background; lines with arrival times."""

    def __init__(self, procs, port: int):
        self.p = procs.start("status", "--watch", "--json", "--connect", f"tcp/127.0.0.1:{port}",
                             name="watch")
        self.procs = procs

    def events(self) -> list[dict]:
        out = []
        for line in self.procs.output(self.p).splitlines():
            if line.startswith("{"):
                out.append(json.loads(line))
        return out

    def wait(self, service: str, alive: bool, timeout_s: float) -> dict | None:
        def find():
            return next((e for e in self.events() if e["service"] == service and e["alive"] == alive), None)
        return wait_for(find, timeout_s, 0.02)


def test_status_sees_a_service_appear_and_disappear_within_2s(procs, router_port):
    watch = Watch(procs, router_port)
    assert watch.wait("router-test", True, 15.0), procs.output(watch.p)
    svc = replay_service(procs, router_port)
    up = watch.wait("lidar", True, 20.0)
    assert up, procs.output(svc)
    rows = {r["service"]: r for r in status(router_port)}
    assert rows["lidar"]["pid"] == svc.pid and rows["lidar"]["state"] == "running"
    assert rows["lidar"]["host"] == "local"
    t_kill = time.time()
    os.kill(svc.pid, signal.SIGKILL)
    down = watch.wait("lidar", False, 5.0)
    assert down, "no DOWN event within 5 s of kill -9"
    assert down["t"] - t_kill < 2.0
    assert "lidar" not in {r["service"] for r in status(router_port)}


def test_echo_prints_a_live_message_and_sigterm_is_clean(procs, router_port):
    svc = replay_service(procs, router_port)
    r = zenav("echo", "lidar/scan", "--count", "2", "--json", "--timeout", "20",
              "--connect", f"tcp/127.0.0.1:{router_port}")
    assert r.returncode == 0, r.stderr
    msgs = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(msgs) == 2
    assert msgs[0]["type"] == "scan" and msgs[0]["key"] == "zenav/uav1/lidar/scan"
    assert 0 < len(msgs[0]["ranges"]) <= 361 and len(msgs[0]["angles"]) == len(msgs[0]["ranges"])
    r = zenav("echo", "health/lidar", "--count", "1", "--timeout", "10",
              "--connect", f"tcp/127.0.0.1:{router_port}")
    assert r.returncode == 0 and "published" in r.stdout and "counters" in r.stdout
    # --all: under each live service, the keys its class declares, with its message counts
    r = zenav("status", "--all", "--json", "--connect", f"tcp/127.0.0.1:{router_port}")
    assert r.returncode == 0, r.stderr
    lidar = next(x for x in json.loads(r.stdout) if x["service"] == "lidar")
    ports = {(p["kind"], p["key"]): p for p in lidar["interface"]}
    assert ports[("pub", "lidar/scan")]["types"] == "Scan" and ports[("pub", "lidar/scan")]["messages"] >= 2
    assert "when level = true" in ports[("sub", "fc/state")]["notes"]
    r = zenav("status", "--all", "--connect", f"tcp/127.0.0.1:{router_port}")
    assert r.returncode == 0 and "lidar/scan" in r.stdout and "pybullet" not in r.stdout, r.stdout
    svc.send_signal(signal.SIGTERM)
    assert svc.wait(timeout=10) == 0
    assert "stopped service=lidar status=0" in procs.output(svc)


def test_echo_into_a_pipe_that_closes_ends_quietly(procs, router_port):
    """`zenav echo ... | head -1`: the reader leaves; echo ends with 141 (as cat does), not with
    a BrokenPipeError traceback."""
    replay_service(procs, router_port)
    p = subprocess.Popen([sys.executable, "-m", "zenav.deploy.cli", "echo", "lidar/scan", "--timeout", "20",
                          "--connect", f"tcp/127.0.0.1:{router_port}"], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().startswith("--- ")
        p.stdout.close()                              # what head does after its line
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 141 and "Traceback" not in err, err


def test_echo_without_router_fails_fast_with_a_hint():
    r = zenav("echo", "fc/state", "--connect", f"tcp/127.0.0.1:{free_port()}", timeout=20)
    assert r.returncode != 0 and "cannot reach a router" in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_service_without_its_router_says_it_waits_and_stops_on_a_signal(procs, sig):
    """A service may start before its router and waits for it, but not silently and not deaf:
    it says where it is waiting, and Ctrl-C or SIGTERM stops it (they were ignored while
    zenoh.open blocked the main thread, only kill -9 worked)."""
    svc = procs.start("run", "local_planner", "--connect", f"tcp/127.0.0.1:{free_port()}", name="lp")
    assert wait_for(lambda: "waiting for the router" in procs.output(svc), 30), procs.output(svc)
    svc.send_signal(sig)
    assert svc.wait(timeout=10) == 0
    assert "stopped while waiting for the router" in procs.output(svc)


@pytest.mark.parametrize("service,setting,named", [
    ("local_planner", 'services.local_planner.follower.cruise_speed="wide"',
     "services.local_planner.follower.cruise_speed = 'wide': expected a number"),
    ("global_planner", 'services.global_planner.budget_s="soon"',
     "services.global_planner.budget_s = 'soon': expected a number"),
    ("fc_bridge", "services.fc_bridge.no_such_key=1", "no_such_key"),
])
def test_a_bad_setting_is_one_line_that_names_it(router_port, service, setting, named):
    """A setting of the wrong type used to crash with a traceback that did not name the key
    ('could not convert string to float'), followed by a second one from shutdown."""
    r = zenav("run", service, "--connect", f"tcp/127.0.0.1:{router_port}", "--set", setting, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "bad configuration" in r.stderr and named in r.stderr, r.stderr
    assert "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("service,args,named", [
    ("global_planner", ["--set", 'services.global_planner.budget_s="soon"'], "budget_s = 'soon'"),
    ("local_planner", ["--set", 'services.local_planner.follower.cruise_speed="wide"'], "cruise_speed = 'wide'"),
    ("fc_bridge", ["--fc", "udpin:999.1.1.1:14550"], "'999.1.1.1' is not an IPv4 address"),
])
def test_a_bad_value_is_reported_before_any_router_answers(service, args, named):
    """Value errors used to be reported only once a router answered (configure() runs after the
    bus opens), and `--fc udpin:999.1.1.1:14550` was retried for ever: both are refused at once,
    here with nothing listening on the endpoint."""
    r = zenav("run", service, "--connect", f"tcp/127.0.0.1:{free_port()}", *args, timeout=30)
    assert r.returncode == 2, r.stderr
    assert "bad configuration" in r.stderr and named in r.stderr, r.stderr
    assert "waiting for the router" not in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_malformed_endpoint_is_named_not_taken_for_a_missing_router():
    for cmd in (("echo", "fc/state"), ("run", "lidar")):
        r = zenav(*cmd, "--connect", "bogus", timeout=30)
        assert r.returncode == 2, r.stderr
        assert "bad endpoint 'bogus'" in r.stderr and "router" not in r.stderr.split("bad endpoint")[1], r.stderr
        assert "Traceback" not in r.stderr


def test_unknown_or_missing_service_is_refused():
    r = zenav("run", "warp_drive")
    assert r.returncode == 3 and "unknown name" in r.stderr


def _profile(tmp: Path, port: int) -> Path:
    host = tmp / "host.toml"
    host.write_text(f'[host]\nname = "box"\nvehicle = "uav1"\n'
                    f'[router]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
                    f'[bus]\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                    f'[services.lidar]\nsource = "replay"\nfile = "{CSAIL}"\nloop = true\n')
    prof = tmp / "box.toml"
    prof.write_text('description = "test box"\n[[host]]\nname = "box"\nconfig = "host.toml"\n'
                    'services = ["lidar"]\n')
    return prof


def test_a_second_profile_on_ports_in_use_starts_nothing(tmp_path):
    """From #21 (3): a second sim beside a running one failed to bind its routers, then found
    the first one's routers answering on those ports and started its services into that
    system.  Now it starts nothing and says why."""
    import socket

    port = free_port()
    with socket.socket() as other:                       # the running system's router
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        other.bind(("127.0.0.1", port))
        other.listen()
        r = zenav("up", str(_profile(tmp_path, port)), "--log-dir", str(tmp_path / "logs"), "--duration", "5")
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"address in use: tcp/127.0.0.1:{port}" in r.stderr and "nothing was started" in r.stderr
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())


@pytest.mark.slow
def test_supervisor_restarts_a_killed_service_and_stops_everything(procs, tmp_path):
    port = free_port()
    sup = procs.start("up", str(_profile(tmp_path, port)), "--log-dir", str(tmp_path / "logs"), name="up")

    def lidar_pid() -> int | None:
        try:
            rows = {r["service"]: r for r in status(port)}
        except (AssertionError, json.JSONDecodeError):
            return None
        return rows.get("lidar", {}).get("pid")

    pid1 = wait_for(lidar_pid, 30.0, 0.2)
    assert pid1, procs.output(sup)
    os.kill(pid1, signal.SIGKILL)
    pid2 = wait_for(lambda: (p := lidar_pid()) and p != pid1 and p, 30.0, 0.2)
    assert pid2 and pid2 != pid1, procs.output(sup)
    out = procs.output(sup)
    assert "box/lidar" in out and "backoff" in out and "restarts=1" in out
    router_pid = next(r["pid"] for r in status(port) if r["service"] == "router-box")
    sup.send_signal(signal.SIGINT)
    assert sup.wait(timeout=20) == 0
    for pid in (pid2, router_pid):
        assert wait_for(lambda: not _alive(pid), 5.0), f"pid {pid} survived the supervisor"
    assert "box/router" in procs.output(sup) and "stopped" in procs.output(sup)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_help_lists_every_bench():
    from zenav.deploy import registry
    r = zenav("--help")
    assert r.returncode == 0
    line = next(x for x in r.stdout.splitlines() if "zenav bench NAME" in x)
    assert all(name in line for name in registry.BENCHES), line
