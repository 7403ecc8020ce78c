"""The supervisor behind `zenav up PROFILE`: starts a host profile's routers and services,
restarts a crashed service with exponential back-off, prints one line per state change,
and stops everything cleanly (services first, routers last) on Ctrl-C / SIGTERM.

A profile (``deploy/profiles/<name>.toml``) lists hosts; each host has a host config file
(relative to the profile) and the services to run there:

    description = "onboard computer (NUC)"
    [[host]]
    name = "onboard"
    config = "../hosts/onboard.toml"
    router = true
    services = ["lidar", "local_planner", "fc_bridge"]

Every child is its own process (``python -m zenav.deploy.cli run NAME --config FILE``), in its own
process group, with PR_SET_PDEATHSIG so that it dies with the supervisor even after a kill -9.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from zenav import config as zconfig
from zenav.deploy import registry
from zenav.proc import child_setup, stop_groups

PROFILES_DIR = Path(__file__).resolve().parent / "profiles"

#: First restart after 0.1 s (systemd's RestartSec=100ms), doubling per crash loop (0.1, 0.2,
#: 0.4 ... 10 s).  7539f8d held it at 0.5 s because a local planner back within the setpoint
#: TTL left the vehicle flying on its last setpoint; since d8a10fa fc_bridge brakes the moment
#: the planner's liveliness token goes, however soon a new one comes back, and an fc_bridge
#: back sooner than GUID_TIMEOUT resumes streaming before the autopilot would brake.
BACKOFF_INITIAL_S = 0.1
BACKOFF_MAX_S = 10.0
HEALTHY_RESET_S = 30.0      # a child up this long gets its back-off reset
STOP_GRACE_S = 5.0


class ProfileError(ValueError):
    pass


@dataclass
class ChildSpec:
    name: str              # unique in the profile: "<host>/<service>" or "<host>/router"
    host: str
    argv: list[str]
    config: Path
    is_router: bool = False
    missing: str = ""      # why it cannot start (service not implemented yet)
    listen: list[str] = field(default_factory=list)
    overrides: list[str] = field(default_factory=list)   # the host's --set items

    def host_config(self) -> zconfig.HostConfig:
        """The configuration this child runs with."""
        return zconfig.load(self.config, self.overrides)


@dataclass
class Profile:
    name: str
    description: str
    children: list[ChildSpec]

    @property
    def missing(self) -> list[ChildSpec]:
        return [c for c in self.children if c.missing]


def profile_path(name_or_file: str) -> Path:
    p = Path(name_or_file)
    if p.suffix == ".toml" and p.exists():
        return p
    cand = PROFILES_DIR / f"{name_or_file}.toml"
    if not cand.exists():
        known = ", ".join(sorted(x.stem for x in PROFILES_DIR.glob("*.toml")))
        raise ProfileError(f"no profile {name_or_file!r} (known: {known}, or a path to a .toml)")
    return cand


def load_profile(name_or_file: str, config_override: str | None = None,
                 extra_args: dict[str, list[str]] | None = None,
                 host_overrides: dict[str, list[str]] | None = None) -> Profile:
    """Read a profile.  ``config_override`` replaces the host config of a one-host profile;
    ``extra_args[service]`` are appended to that service's command line;
    ``host_overrides[host]`` are ``KEY=VALUE`` config overrides (``--set``) for every process
    of that host, router included (how `zenav sim --isolated` moves every port)."""
    path = profile_path(name_or_file)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: {exc}") from None
    hosts = data.get("host", [])
    if not hosts:
        raise ProfileError(f"{path}: no [[host]] tables")
    if config_override and len(hosts) != 1:
        raise ProfileError(f"--config applies to one-host profiles; {path.stem} has {len(hosts)} hosts")
    py = [sys.executable, "-m", "zenav.deploy.cli"]
    children: list[ChildSpec] = []
    for h in hosts:
        hname = h["name"]
        cfg_path = Path(config_override) if config_override else (path.parent / h["config"]).resolve()
        sets = list((host_overrides or {}).get(hname, []))
        cfg = zconfig.load(cfg_path, sets)
        set_args = [a for kv in sets for a in ("--set", kv)]
        if h.get("router", True):
            children.append(ChildSpec(f"{hname}/router", hname,
                                      py + ["router", "--config", str(cfg_path)] + set_args,
                                      cfg_path, is_router=True, listen=list(cfg.router.listen),
                                      overrides=sets))
        for svc in h.get("services", []):
            entry = registry.SERVICES.get(svc)
            if entry is None:
                raise ProfileError(f"{path}: host {hname}: unknown service {svc!r}")
            missing = "" if registry.available(entry) else f"not implemented yet (issue {entry.issue})"
            argv = py + ["run", svc, "--config", str(cfg_path)] + set_args + (extra_args or {}).get(svc, [])
            children.append(ChildSpec(f"{hname}/{svc}", hname, argv, cfg_path, missing=missing,
                                      overrides=sets))
    return Profile(path.stem, data.get("description", ""), children)


def _host_port(ep: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint (wildcards as 127.0.0.1), else None."""
    if not ep.startswith(("tcp/", "tls/")):
        return None
    hostport = ep.split("/", 1)[1].split("?")[0].split("#")[0]
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    try:
        return host, int(port)
    except ValueError:
        return None


def check_ports_free(profile: Profile) -> None:
    """Refuse (ProfileError) a profile whose routers would listen where something already
    does: another ``zenav up`` / ``zenav sim`` on this machine.  Without this check the new
    routers failed to bind, but the supervisor found the old ones answering on those ports and
    started its services into the running system (a second sim flew its paths on the first
    one's vehicle)."""
    busy = []
    for c in profile.children:
        if not c.is_router or c.missing:
            continue
        for ep in c.listen:
            hp = _host_port(ep)
            if hp is None:
                continue
            with socket.socket(socket.AF_INET6 if ":" in hp[0] else socket.AF_INET) as sk:
                # as a router binds: a port left in TIME_WAIT by the last run is free
                sk.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    sk.bind(hp)
                except OSError as exc:
                    busy.append(f"{ep} ({exc.strerror or exc})")
    if busy:
        raise ProfileError(f"address in use: {', '.join(busy)}: another zenav router (zenav up or zenav sim) "
                           f"is running here; nothing was started.  Stop it, or give this one other "
                           f"ports (zenav sim --isolated).")


def _endpoint_ready(ep: str, timeout_s: float) -> bool:
    """Wait until a tcp/HOST:PORT listen endpoint accepts connections."""
    if not ep.startswith(("tcp/", "tls/")):
        return True
    hostport = ep.split("/", 1)[1].split("?")[0].split("#")[0]
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    if host in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


@dataclass
class Child:
    spec: ChildSpec
    proc: subprocess.Popen | None = None
    state: str = "pending"      # pending | running | backoff | stopped | failed | missing
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    backoff: float = BACKOFF_INITIAL_S


class Supervisor:
    def __init__(self, profile: Profile, *, out: TextIO | None = None,
                 log_dir: Path | None = None, env: dict[str, str] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.profile = profile
        self.out = out or sys.stdout
        self.err = sys.stderr
        self.log_dir = log_dir
        self.env = dict(os.environ if env is None else env)
        self.clock = clock
        self.children = [Child(s) for s in profile.children]
        self.stopping = threading.Event()
        self.held: set[str] = set()          # hosts whose children are not restarted for now
        self._lock = threading.Lock()
        self._logs: list[TextIO] = []

    # ---------------------------------------------------------------- output
    def _say(self, child: Child, state: str, detail: str = "") -> None:
        child.state = state
        pid = child.proc.pid if child.proc and state == "running" else "-"
        line = (f"{time.strftime('%H:%M:%S')} {child.spec.name:<24} {state:<8} pid={pid} "
                f"restarts={child.restarts}" + (f"  {detail}" if detail else ""))
        print(line, file=self.out, flush=True)

    # ---------------------------------------------------------------- start/stop
    def _spawn(self, child: Child) -> None:
        """Start a child.  Its output goes to ``<log_dir>/<host>_<service>.log``, or, without a
        log folder, to the supervisor's stderr with a ``host/service |`` prefix (under systemd:
        the journal, which rotates it)."""
        stdout: int | TextIO = subprocess.PIPE
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            f = open(self.log_dir / (child.spec.name.replace("/", "_") + ".log"), "a")
            self._logs.append(f)
            stdout = f
        child.proc = subprocess.Popen(child.spec.argv, stdin=subprocess.DEVNULL, stdout=stdout,
                                      stderr=subprocess.STDOUT, env=self.env,
                                      preexec_fn=child_setup)
        if stdout is subprocess.PIPE:
            threading.Thread(target=self._relay, args=(child.spec.name, child.proc.stdout),
                             name=f"log:{child.spec.name}", daemon=True).start()
        child.started_at = self.clock()
        self._say(child, "running")

    def _relay(self, name: str, pipe: TextIO) -> None:
        for raw in iter(pipe.readline, b""):
            line = raw.decode(errors="replace").rstrip()
            print(f"{name} | {line}", file=self.err, flush=True)
        pipe.close()

    def start(self) -> None:
        """Routers first (waiting until they listen), then services."""
        for c in self.children:
            if c.spec.missing:
                self._say(c, "missing", c.spec.missing)
        for c in (c for c in self.children if c.spec.is_router):
            self._spawn(c)
            for ep in c.spec.listen:
                if not _endpoint_ready(ep, 10.0):
                    self._say(c, "failed", f"not listening on {ep} after 10 s")
        for c in self.children:
            if not c.spec.is_router and not c.spec.missing:
                self._spawn(c)

    def poll(self) -> None:
        """One supervision step: notice exits, restart with back-off."""
        now = self.clock()
        for c in self.children:
            if c.state == "running" and c.proc is not None:
                rc = c.proc.poll()
                if rc is None:
                    if now - c.started_at > HEALTHY_RESET_S:
                        c.backoff = BACKOFF_INITIAL_S
                    continue
                if self.stopping.is_set():
                    continue
                c.next_start = now + c.backoff
                self._say(c, "backoff", f"exited with {rc}; restart in {c.backoff:.1f} s")
                c.backoff = min(c.backoff * 2, BACKOFF_MAX_S)
            elif c.state == "backoff" and now >= c.next_start and not self.stopping.is_set() \
                    and c.spec.host not in self.held:
                c.restarts += 1
                self._spawn(c)

    def hold(self, host: str, held: bool) -> None:
        """Keep a host's crashed children down (True) or let them restart (False): how the chaos
        harness keeps a killed ground host away for a while."""
        (self.held.add if held else self.held.discard)(host)

    def next_restart_in(self) -> float | None:
        """Seconds until the earliest scheduled restart (None: none is scheduled)."""
        due = [c.next_start for c in self.children if c.state == "backoff" and c.spec.host not in self.held]
        return max(0.0, min(due) - self.clock()) if due else None

    def run(self, duration_s: float | None = None, period_s: float = 0.05) -> None:
        """Supervise: an exit is noticed within ``period_s``, a restart happens when its
        back-off is over (not at the next poll after it)."""
        self.start()
        t_end = None if duration_s is None else self.clock() + duration_s
        try:
            while not self.stopping.is_set():
                self.poll()
                if t_end is not None and self.clock() >= t_end:
                    break
                due = self.next_restart_in()
                self.stopping.wait(period_s if due is None else min(period_s, due))
        finally:
            self.stop()

    def stop(self) -> None:
        """The services, then the routers (the services' last messages still have a router):
        each group SIGTERMed at once, SIGKILLed after a grace."""
        self.stopping.set()
        self._terminate([c for c in reversed(self.children) if not c.spec.is_router])
        self._terminate([c for c in reversed(self.children) if c.spec.is_router])
        for f in self._logs:
            f.close()
        self._logs.clear()

    def _terminate(self, children: list[Child]) -> None:
        live = []
        for c in children:
            if c.proc is None or c.proc.poll() is not None:
                if c.state in ("running", "backoff"):
                    self._say(c, "stopped")
            else:
                live.append(c)
        stop_groups([c.proc for c in live], STOP_GRACE_S)
        for c in live:
            self._say(c, "stopped", f"exit={c.proc.returncode}")

    def pids(self) -> dict[str, int]:
        return {c.spec.name: c.proc.pid for c in self.children
                if c.proc is not None and c.proc.poll() is None}


def run_profile(name: str, config: str | None = None, duration_s: float | None = None,
                log_dir: str | None = None, extra_args: dict[str, list[str]] | None = None) -> int:
    profile = load_profile(name, config, extra_args)
    check_ports_free(profile)
    sup = Supervisor(profile, log_dir=Path(log_dir) if log_dir else None)
    print(f"zenav up {profile.name}: {profile.description}", flush=True)

    def on_signal(signum: int, _f: object) -> None:
        sup.stopping.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    sup.run(duration_s)
    return 0
