"""Two hosts on one machine: Linux network namespaces joined by a veth pair (needs root).

    with TwoHosts() as net:                         # ground 10.250.0.1/30, onboard 10.250.0.2/30
        p = net["ground"].spawn([sys.executable, "-m", "zenav.deploy.cli", "router", ...], log)
        net.link_down()                             # `ip link set ... down`: the radio is gone
        net.link_up()

Every run makes its own namespaces, named ``zenavns-<pid>-<seq>-<host>``, and creates the veth
ends directly inside them (``ip link add ... netns A type veth peer ... netns B``), so nothing
is ever added to, or routed through, the machine's own network namespace; traffic stays between
the namespaces this harness made.  Both ends share one private /30 that exists only inside them.

Cleanup is by name: :meth:`TwoHosts.destroy` stops the processes it started (by PID), then any
process still inside its namespaces (``ip netns pids``, they can only be ours), then deletes
the namespaces (the veth pair goes with them).  :func:`sweep_stale` deletes namespaces left by
an earlier run of this harness whose process is gone (a crashed or killed test run); it never
touches a namespace that does not carry this harness's prefix.
"""

from __future__ import annotations

import ipaddress
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from zenav.proc import child_setup, stop_group

PREFIX = "zenavns"
_NAME_RE = re.compile(rf"^{PREFIX}-(?P<pid>\d+)-(?P<seq>\d+)-(?P<host>[a-z0-9]+)$")
DEFAULT_SUBNET = "10.250.0.0/30"
DEFAULT_HOSTS = ("ground", "onboard")
_seq = itertools.count(1)


class NetnsError(RuntimeError):
    pass


# ----------------------------------------------------------------------------- ip(8)

def _ip(*args: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


def unavailable_reason() -> str | None:
    """Why namespaces cannot be used here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "ip(8) from iproute2 is not installed"
    probe = f"{PREFIX}-{os.getpid()}-0-probe"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


def list_namespaces() -> list[str]:
    r = _ip("netns", "list", check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its parent to reap it does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def ns_pids(ns: str) -> list[int]:
    r = _ip("netns", "pids", ns, check=False)
    return [int(x) for x in r.stdout.split() if x.isdigit()]


def delete_namespace(ns: str, grace_s: float = 3.0) -> None:
    """Stop whatever still runs in ``ns`` (SIGTERM, then SIGKILL) and delete it."""
    if not _NAME_RE.match(ns):
        raise NetnsError(f"refusing to delete {ns!r}: not a namespace of this harness")
    pids = ns_pids(ns)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and (pids := [p for p in pids if _pid_alive(p)]):
            time.sleep(0.05)
        if not pids:
            break
    _ip("netns", "del", ns, check=False)


def sweep_stale() -> list[str]:
    """Delete namespaces of earlier runs of this harness whose creating process is gone."""
    removed = []
    for ns in list_namespaces():
        m = _NAME_RE.match(ns)
        if m and int(m["pid"]) != os.getpid() and not _pid_alive(int(m["pid"])):
            delete_namespace(ns)
            removed.append(ns)
    return removed


# ----------------------------------------------------------------------------- processes

stop_process = stop_group            # the harness's name for it


@dataclass
class Host:
    """One namespace: a name, its veth end and address."""
    name: str
    ns: str
    ifname: str
    address: str                 # "10.250.0.1"
    prefixlen: int
    procs: list[subprocess.Popen] = field(default_factory=list)

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *argv]

    def run(self, argv: Sequence[str], timeout: float = 30.0, **kw) -> subprocess.CompletedProcess:
        """Run a command inside this host to completion (text output captured)."""
        kw.setdefault("capture_output", True)
        kw.setdefault("text", True)
        return subprocess.run(self.exec_argv(argv), timeout=timeout, **kw)

    def spawn(self, argv: Sequence[str], log: Path | IO | None = None, *,
              cwd: str | Path | None = None, env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start a long-running command inside this host (stopped by :meth:`TwoHosts.destroy`).
        ``ip netns exec`` execs the command, so the PID is the command's own."""
        out: int | IO = subprocess.DEVNULL
        opened = None
        if isinstance(log, (str, Path)):
            opened = out = open(log, "w")
        elif log is not None:
            out = log
        try:
            p = subprocess.Popen(self.exec_argv(argv), stdin=subprocess.DEVNULL, stdout=out,
                                 stderr=subprocess.STDOUT, cwd=cwd,
                                 env={**os.environ, **(env or {})}, preexec_fn=child_setup)
        finally:
            if opened is not None:
                opened.close()
        p.log_path = Path(log) if isinstance(log, (str, Path)) else None  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            stop_process(p)
        self.procs.clear()


class TwoHosts:
    """Two namespaces joined by a veth pair carrying a private /30."""

    def __init__(self, names: Sequence[str] = DEFAULT_HOSTS, subnet: str = DEFAULT_SUBNET):
        if len(names) != 2 or len(set(names)) != 2:
            raise NetnsError("TwoHosts needs two distinct host names")
        for n in names:
            if not re.fullmatch(r"[a-z0-9]{1,16}", n):
                raise NetnsError(f"host name {n!r}: use 1-16 of [a-z0-9]")
        net = ipaddress.ip_network(subnet)
        hosts = list(net.hosts())
        if len(hosts) < 2 or not net.is_private:
            raise NetnsError(f"{subnet}: need a private network with two host addresses")
        seq = next(_seq)
        self.hosts: dict[str, Host] = {}
        for i, n in enumerate(names):
            ns = f"{PREFIX}-{os.getpid()}-{seq}-{n}"
            ifname = f"zv{os.getpid() % 10**6}s{seq % 1000}{'ab'[i]}"      # <= 15 characters
            self.hosts[n] = Host(n, ns, ifname, str(hosts[i]), net.prefixlen)

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def __enter__(self) -> TwoHosts:
        self.create()
        return self

    def __exit__(self, *exc: object) -> None:
        self.destroy()

    # ---------------------------------------------------------------- lifecycle
    def create(self) -> None:
        sweep_stale()
        a, b = self.hosts.values()
        try:
            for h in (a, b):
                _ip("netns", "add", h.ns)
                _ip("-n", h.ns, "link", "set", "lo", "up")
            _ip("link", "add", a.ifname, "netns", a.ns, "type", "veth",
                "peer", "name", b.ifname, "netns", b.ns)
            for h in (a, b):
                _ip("-n", h.ns, "addr", "add", f"{h.address}/{h.prefixlen}", "dev", h.ifname)
                _ip("-n", h.ns, "link", "set", h.ifname, "up")
        except Exception:
            self.destroy()
            raise

    def destroy(self) -> None:
        """Stop our processes, then anything left in our namespaces; delete the namespaces."""
        for h in self.hosts.values():
            h.stop_all()
        existing = set(list_namespaces())
        for h in self.hosts.values():
            if h.ns in existing:
                delete_namespace(h.ns)

    # ---------------------------------------------------------------- the link
    def _set_link(self, state: str, host: str | None) -> None:
        for h in self.hosts.values():
            if host is None or h.name == host:
                _ip("-n", h.ns, "link", "set", h.ifname, state)

    def link_down(self, host: str | None = None) -> None:
        """Cut the link (`ip link set IF down` on one host's end, default both)."""
        self._set_link("down", host)

    def link_up(self, host: str | None = None) -> None:
        self._set_link("up", host)

    def tcp_reachable(self, src: str, dst: str, port: int, timeout_s: float = 1.0) -> bool:
        """Whether a TCP connection from ``src`` reaches ``dst``'s address on ``port``
        (something must listen there; the images this runs on have no ping)."""
        code = ("import socket,sys\n"
                "try:\n"
                f"    socket.create_connection(({self.hosts[dst].address!r}, {int(port)}), "
                f"timeout={float(timeout_s)}).close()\n"
                "except OSError:\n    sys.exit(1)\n")
        r = self.hosts[src].run([sys.executable, "-c", code], timeout=timeout_s + 10)
        return r.returncode == 0
