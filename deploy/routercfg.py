"""Router configuration generated from the host config: endpoints, link tuning, TLS, access control.

One host runs one Zenoh router.  Its services are plain-TCP clients of it on 127.0.0.1; the only
traffic between the hosts is the router-to-router *link*, configured here from the host TOML
(the tables' keys and defaults: :class:`zenav.config.RouterTable`, docs/configuration.md):

    [router]
    listen = ["tcp/127.0.0.1:7447"]      # services of this host (loopback, plain TCP); the ground
                                         # router also listens for the link, e.g. "tls/10.42.0.1:7448"
    connect = []                         # onboard: the ground router's link endpoint(s)
    lease_ms = 1000                      # announced lease (the default depends on the role: below)
    priority_links = true                # control (prio 1-5) and bulk (6-7) on separate connections
    split_repair_s = 3.0                 # see deploy/router.py: reopen the session on a split link

    [router.tls]                         # mutual TLS on the link (paths relative to this file)
    ca = "certs/ca.pem"
    cert = "certs/onboard.pem"
    key = "certs/onboard.key"

    [router.access]                      # Zenoh access control, needs [router.tls]
    enabled = true
    role = "onboard"                     # this host's identity (default: host.name)
    peer = "ground"                      # certificate common name of the other host
    vehicles = ["uav1"]                  # vehicles the rules cover (default: host.vehicle)
    log_denials = true                   # "access denied" records (costs Zenoh TRACE parsing)

What the generated configuration does:

- connect endpoints retry forever (``connect/timeout_ms = -1``, never exit on failure), with a
  back-off capped at ``retry_max_ms`` (default 1 s), so the onboard router finds the ground
  router whenever the radio comes back; the vehicle never waits for the link.
- multicast scouting is off and gossip is off: only the configured endpoints are ever used.
- ``lease_ms`` with 4 keep-alives per lease: the other router expires this one after about one
  of its leases of silence.  The router that *accepts* the link (no ``connect``: the ground)
  announces 2000 ms by default, the one that connects 1000 ms, so after an outage about a lease
  long it is always the acceptor that expires the link first.  The other way round (equal
  leases race) the connector expired it, reconnected, and the acceptor merged the new link into
  its stale transport without sending its declarations again: a *split* link
  (eclipse-zenoh/zenoh#2806), telemetry stopped until the split repair (deploy/router.py)
  reopened the session, 6.7 s after the link's return, in 3 of 8 runs of ten 1 s flaps
  (tests/chaos/test_chaos_proxy.py); with the longer acceptor lease, 0 of 14.  The vehicle still
  sees a silent ground within about a second: by the ground router's 4 Hz heartbeat
  (:class:`zenav.link.LinkMonitor`, ``stale_s`` 1 s), not by its lease.
- ``priority_links``: each connect endpoint becomes two, ``?prio=1-5`` (control: state,
  setpoints, goals, paths, commands at ``INTERACTIVE_HIGH``) and ``?prio=6-7`` (bulk: scans and
  maps at ``DATA_LOW``), and ``transport/unicast/max_links = 2``, so a map burst never queues a
  command behind it (docs/zenoh.md: 150-265 ms -> 0.36 ms median).
- ``[router.tls]``: the router presents its host certificate both as a server (listeners) and as a
  client (connects), requires the peer's certificate (mTLS) and validates it against the CA.
- ``[router.access]``: ``default_permission = deny``.  Each face of the router gets a role: the
  link peer (TLS, certificate common name ``peer``) has the other host's role; this host's own
  services (plain TCP on the loopback interface) have this host's role.  A role may *send* only
  what :data:`zenav.keys.TABLE` says its host produces (put/delete, queryables and replies,
  liveliness tokens); everybody may subscribe, query non-command queryables and watch
  liveliness.  Explicit deny rules pin the safety-relevant cases whatever the table says:
  only the ground identity may put ``mission/goal`` and query ``fc/command``; only the onboard
  identity may publish ``fc/state``.  Everything else is denied; denials are logged by the router
  (see :data:`ACL_LOG_FILTER`).

Key expressions come only from :mod:`zenav.keys`.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import select
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from zenav import config as zconfig
from zenav import keys as zkeys
from zenav.bus import BusConfig, zenoh_config

ROLES = ("onboard", "ground")
# Which TABLE ``host`` values each role produces.  The simulator plays the vehicle: its keys are
# onboard traffic.
ROLE_PRODUCES: dict[str, frozenset[str]] = {
    "onboard": frozenset({"onboard", "sim", "both"}),
    "ground": frozenset({"ground", "both"}),
}
CONTROL_PRIO = "1-5"
BULK_PRIO = "6-7"
# RUST_LOG-style filter that makes the router log every access-control denial (Zenoh logs them
# at TRACE in its ACL interceptor); everything else stays at WARN.
ACL_LOG_FILTER = "warn,zenoh::net::routing::interceptor::access_control=trace"

SEND_KINDS = ("put", "delete")
SERVE_KINDS = ("declare_queryable", "reply")
OBSERVE_KINDS = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
ALL_KINDS = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
             "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


class RouterConfigError(zconfig.ConfigError):
    """The [router] table cannot make a working, safe router."""


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of this host: the CA that signs both hosts, this host's certificate and key."""
    ca: Path
    cert: Path
    key: Path


@dataclass(frozen=True)
class AccessSpec:
    """Access control of one router."""
    role: str                       # this host's identity: "onboard" or "ground"
    peer: str                       # the other host's certificate common name
    vehicles: tuple[str, ...]       # vehicles whose keys the rules cover
    local_interfaces: tuple[str, ...] = ("lo",)

    @property
    def peer_role(self) -> str:
        return ROLES[1 - ROLES.index(self.role)]


# ----------------------------------------------------------------------------- config tables

def tls_files(cfg: zconfig.HostConfig) -> TlsFiles | None:
    """The ``[router.tls]`` table resolved against the config file's folder (None: no TLS)."""
    t = cfg.router.tls
    if t is None:
        return None
    missing = [k for k in ("ca", "cert", "key") if not getattr(t, k)]
    if missing:
        raise RouterConfigError(f"[router.tls] lacks {', '.join(missing)} (run `zenav certs`)")
    files = TlsFiles(cfg.resolve(t.ca), cfg.resolve(t.cert), cfg.resolve(t.key))
    for name, p in zip(("ca", "cert", "key"), (files.ca, files.cert, files.key)):
        if not p.is_file():
            raise RouterConfigError(f"[router.tls] {name} = {p}: no such file (run `zenav certs`)")
    return files


def access_spec(cfg: zconfig.HostConfig) -> AccessSpec | None:
    """The ``[router.access]`` table (None: access control off)."""
    a = cfg.router.access
    if a is None or not a.enabled:
        return None
    role = a.role if a.role is not None else cfg.host
    if role not in ROLES:
        raise RouterConfigError(f"[router.access] role {role!r} is not one of {', '.join(ROLES)} "
                                f"(set role, or name the host onboard/ground)")
    peer = a.peer if a.peer is not None else ROLES[1 - ROLES.index(role)]
    vehicles = a.vehicles if a.vehicles is not None else (cfg.vehicle,)
    if not vehicles:
        raise RouterConfigError("[router.access] vehicles must be a non-empty list of names")
    if not all(a.local_interfaces):
        raise RouterConfigError("[router.access] local_interfaces must be a list of interface names")
    return AccessSpec(role, peer, tuple(zkeys.check_name(v, "vehicle name") for v in vehicles),
                      a.local_interfaces)


# ----------------------------------------------------------------------------- endpoints

def endpoint_parts(ep: str) -> tuple[str, str, str]:
    """``tls/10.0.0.1:7447?prio=1-5`` -> ``("tls", "10.0.0.1:7447", "?prio=1-5")``."""
    if "/" not in ep:
        raise RouterConfigError(f"endpoint {ep!r} is not PROTO/ADDRESS (e.g. tcp/127.0.0.1:7447)")
    proto, rest = ep.split("/", 1)
    cut = min([i for i in (rest.find("?"), rest.find("#")) if i >= 0], default=len(rest))
    return proto, rest[:cut], rest[cut:]


def is_loopback(address: str) -> bool:
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def link_endpoints(endpoints: list[str], split: bool) -> list[str]:
    """Connect endpoints of the link; with ``split`` each becomes a control and a bulk link.
    An endpoint that already carries metadata (``?...``) is the user's choice and kept."""
    out: list[str] = []
    for ep in endpoints:
        _, _, meta = endpoint_parts(ep)
        if not split or meta:
            out.append(ep)
        else:
            out += [f"{ep}?prio={CONTROL_PRIO}", f"{ep}?prio={BULK_PRIO}"]
    return out


def check_endpoints(listen: list[str], connect: list[str], tls: TlsFiles | None) -> None:
    """Refuse configurations that would bypass TLS or cannot work."""
    for ep in listen + connect:
        proto, addr, _ = endpoint_parts(ep)
        if proto not in ("tcp", "tls"):
            raise RouterConfigError(f"endpoint {ep!r}: zenav routers use tcp/ or tls/")
        if proto == "tls" and tls is None:
            raise RouterConfigError(f"endpoint {ep!r} is TLS but [router.tls] is not configured")
    if tls is None:
        return
    for ep in listen:
        proto, addr, _ = endpoint_parts(ep)
        if proto == "tcp" and not is_loopback(addr):
            raise RouterConfigError(
                f"listen endpoint {ep!r}: with [router.tls], plain TCP is for this host's services "
                f"on the loopback only; the link must listen on tls/")
    for ep in connect:
        if endpoint_parts(ep)[0] != "tls":
            raise RouterConfigError(f"connect endpoint {ep!r}: with [router.tls] the link is tls/")


# ----------------------------------------------------------------------------- TLS + ACL sections

def tls_section(files: TlsFiles) -> dict[str, Any]:
    """``transport/link/tls``: present the host certificate as server and as client, require and
    verify the peer's (mTLS), and drop a link whose certificate expires."""
    return {"root_ca_certificate": str(files.ca),
            "listen_certificate": str(files.cert), "listen_private_key": str(files.key),
            "connect_certificate": str(files.cert), "connect_private_key": str(files.key),
            "enable_mtls": True, "verify_name_on_connect": True,
            "close_link_on_expiration": True}


def role_grants(role: str, vehicles: tuple[str, ...]) -> dict[str, list[str]]:
    """Message kind -> key expressions this role may send into a router, from keys.TABLE."""
    grants: dict[str, list[str]] = {k: [] for k in ALL_KINDS}
    for vehicle in vehicles:
        k = zkeys.Keys(vehicle)
        for e in zkeys.TABLE:
            key = k.expand(e.suffix)       # health/* stays a wildcard: every service's key
            produces = e.host in ROLE_PRODUCES[role]
            if produces and "pub" in e.kind:
                for kind in SEND_KINDS:
                    grants[kind].append(key)
            if produces and "liveliness" in e.kind:
                grants["liveliness_token"].append(key)
            if "queryable" in e.kind:
                if produces:
                    for kind in SERVE_KINDS:
                        grants[kind].append(key)
                if key != k.fc_command or role == "ground":
                    grants["query"].append(key)
    return {kind: sorted(set(v)) for kind, v in grants.items() if v}


def role_denials(role: str, vehicles: tuple[str, ...]) -> dict[str, list[str]]:
    """Explicit denials (they win over any allow): the safety-relevant keys of the other role."""
    out: dict[str, list[str]] = {}
    for vehicle in vehicles:
        k = zkeys.Keys(vehicle)
        if role == "onboard":           # the vehicle never commands or re-targets itself
            for kind in SEND_KINDS:
                out.setdefault(kind, []).append(k.goal)
            out.setdefault("query", []).append(k.fc_command)
        else:                           # the ground never speaks for the autopilot
            for kind in SEND_KINDS:
                out.setdefault(kind, []).append(k.fc_state)
    return out


def _rules_for(role: str, vehicles: tuple[str, ...]) -> list[dict[str, Any]]:
    rules = []
    for kind, exprs in role_grants(role, vehicles).items():
        rules.append({"id": f"{role}-may-{kind}", "permission": "allow", "flows": ["ingress"],
                      "messages": [kind], "key_exprs": exprs})
    for kind, exprs in role_denials(role, vehicles).items():
        rules.append({"id": f"{role}-never-{kind}", "permission": "deny", "flows": ["ingress"],
                      "messages": [kind], "key_exprs": exprs})
    return rules


def access_control_section(spec: AccessSpec) -> dict[str, Any]:
    """The ``access_control`` object of one router."""
    everything = f"{zkeys.ROOT}/**"
    local_role, peer_role = spec.role, spec.peer_role
    rules = _rules_for(local_role, spec.vehicles) + _rules_for(peer_role, spec.vehicles)
    rules += [
        # Anybody this router admits may watch: subscribe, liveliness subscriptions and queries.
        {"id": "anyone-may-observe", "permission": "allow", "flows": ["ingress"],
         "messages": list(OBSERVE_KINDS), "key_exprs": [everything]},
        # What came in through the ingress rules is delivered onwards.
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": list(ALL_KINDS), "key_exprs": [everything]},
    ]
    subjects = [
        {"id": "local-services", "interfaces": list(spec.local_interfaces), "link_protocols": ["tcp"]},
        {"id": "link-peer", "cert_common_names": [spec.peer], "link_protocols": ["tls"]},
        {"id": "anyone"},
    ]
    role_subject = {local_role: "local-services", peer_role: "link-peer"}
    policies = [
        {"id": f"as-{role}", "subjects": [role_subject[role]],
         "rules": [r["id"] for r in rules if r["id"].startswith(f"{role}-")]}
        for role in (local_role, peer_role)
    ]
    policies.append({"id": "everyone", "subjects": ["anyone"],
                     "rules": ["anyone-may-observe", "deliver"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# ----------------------------------------------------------------------------- the router's config

#: ``lease_ms`` by role (the one place they are defined is :mod:`zenav.config`)
CONNECTOR_LEASE_MS = zconfig.CONNECTOR_LEASE_MS
ACCEPTOR_LEASE_MS = zconfig.ACCEPTOR_LEASE_MS


def router_bus_config(cfg: zconfig.HostConfig, listen: list[str] | None = None,
                      connect: list[str] | None = None) -> BusConfig:
    """The router's :class:`BusConfig` from the host config (``listen``/``connect`` override
    ``[router]``); raises :class:`RouterConfigError` for an unsafe or unworkable table."""
    r = cfg.router
    listen = list(listen if listen is not None else r.listen)
    connect = list(connect if connect is not None else r.connect)
    tls = tls_files(cfg)
    access = access_spec(cfg)
    if access is not None and tls is None:
        raise RouterConfigError("[router.access] identifies the hosts by certificate: "
                                "configure [router.tls] too")
    check_endpoints(listen, connect, tls)
    lease_ms = r.lease(connect)                 # its range is checked when the table is loaded
    retry_max = r.retry_max_ms
    split = r.priority_links
    extra: dict[str, Any] = {
        "connect/timeout_ms": -1,                 # keep trying at start-up, in the background
        "connect/exit_on_failure": False,         # and never give up on the link
        "scouting/gossip/enabled": False,         # only configured endpoints, no discovery
        "transport/unicast/max_links": 2 if split else 1,
    }
    if tls is not None:
        extra["transport/link/tls"] = tls_section(tls)
    if access is not None:
        extra["access_control"] = access_control_section(access)
    extra.update(r.extra)                         # the user's raw inserts win
    return BusConfig(mode="router", listen=listen, connect=link_endpoints(connect, split),
                     lease_ms=lease_ms, shared_memory=False,
                     retry_period_ms=(100, retry_max), extra=extra)


def zenoh_router_config(cfg: zconfig.HostConfig, listen: list[str] | None = None,
                        connect: list[str] | None = None) -> zenoh.Config:
    """The ``zenoh.Config`` the router opens (Zenoh validates every key here)."""
    try:
        return zenoh_config(router_bus_config(cfg, listen, connect))
    except RouterConfigError:
        raise
    except Exception as exc:  # zenoh rejects a key or value: say which table made it
        raise RouterConfigError(f"zenoh refused the router configuration: {exc}") from None


def runtime_param(cfg: zconfig.HostConfig) -> str:
    """``ZENOH_RUNTIME`` for the router process: Zenoh reads its thread counts from the
    environment, not from the configuration.  ``router.rx_threads`` receive threads: closing a
    TCP link whose peer stopped reading blocks the closing thread for up to Zenoh's 10 s
    SO_LINGER (eclipse-zenoh/zenoh#2350), and with Zenoh's 2 the two links of a lost peer
    starved the router of threads to read its own services with (docs/zenoh.md)."""
    return f"(rx: (worker_threads: {cfg.router.rx_threads}))"


_SECTIONS = ("mode", "connect", "listen", "scouting", "transport", "access_control")


def router_json5(cfg: zconfig.HostConfig, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> str:
    """The router's configuration as a JSON5 document (`zenav router --print-config`), as Zenoh
    holds it: usable with ``zenohd -c FILE`` or ``zenoh.Config.from_file``."""
    c = zenoh_router_config(cfg, listen, connect)
    doc = {k: json.loads(c.get_json(k)) for k in _SECTIONS}
    head = (f"// zenav router configuration for host {cfg.host!r}, vehicle {cfg.vehicle!r}\n"
            f"// generated from {cfg.path or 'built-in defaults'} by deploy/routercfg.py\n"
            f"// run it with ZENOH_RUNTIME='{runtime_param(cfg)}' in the environment\n")
    return head + json.dumps(doc, indent=2) + "\n"


# ----------------------------------------------------------------------------- denial log

@dataclass(frozen=True)
class Decision:
    """One access-control evaluation as Zenoh's ACL interceptor traces it."""
    zid: str            # the remote session
    subject: str        # e.g. "Interface(wlan0)+CertCommonName(onboard)+Transport(Tls)"
    action: str         # e.g. "Put", "Query", "Declare/Undeclare Queryable"
    flow: str           # "ingress" | "egress"
    key: str
    allowed: bool

    @property
    def what(self) -> tuple[str, str, str, str]:
        return self.zid, self.action, self.flow, self.key


_DECISION_RE = re.compile(r"(?P<zid>[0-9a-f]{8,32})(?: on (?P<subject>\S+?)\+(?P=zid))? is "
                          r"(?P<verdict>authorized|unauthorized) to (?P<action>.+?) "
                          r"\((?P<flow>ingress|egress)\) on (?P<key>\S+)")
_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")


def parse_decision(line: str) -> Decision | None:
    """A Zenoh ACL trace line -> :class:`Decision`, or None for anything else.

    Zenoh also evaluates rules against key *prefixes* while it sets up routes (``... on zenav``,
    ``... on zenav/uav1/health``); those are not messages and are skipped: a zenav message key
    always has four segments (``zenav/<vehicle>/<area>/<name>``).  A cached decision
    (``Using cached result: ...``) names no subject: ``subject`` is then empty."""
    m_ = _DECISION_RE.search(_ANSI_RE.sub("", line))
    if m_ is None:
        return None
    key = m_["key"]
    if key.startswith(zkeys.ROOT + "/") and key.count("/") < 3 or key == zkeys.ROOT:
        return None
    return Decision(m_["zid"], m_["subject"] or "", m_["action"], m_["flow"], key,
                    m_["verdict"] == "authorized")


class DenialLog:
    """Turns Zenoh's log output into zenav log records of access-control denials.

    Zenoh traces every rule evaluation: a message that a deny rule does not cover but an allow
    rule does shows up as ``unauthorized`` then ``authorized``; a denied one only as
    ``unauthorized``.  So an ``unauthorized`` evaluation is a denial once no ``authorized`` one
    for the same (session, action, flow, key) follows within ``settle_s``.  Denials become one
    ``access denied`` warning per (subject, action, key) every ``interval_s`` with a count;
    Zenoh's own WARN/ERROR lines pass through; the TRACE chatter is dropped.

    Zenoh's Python binding logs to standard output: :meth:`start` redirects file descriptor 1
    into a pipe read by a thread, and gives Python's ``sys.stdout`` the original descriptor."""

    BURST_ACTIONS = 3

    def __init__(self, log: logging.Logger, interval_s: float = 5.0, settle_s: float = 0.2):
        self.log = log
        self.interval_s = interval_s
        self.settle_s = settle_s
        self.denied: dict[tuple[str, str, str, str], int] = {}     # (subject, action, flow, key)
        self._pending: dict[tuple[str, str, str, str], tuple[Decision, float]] = {}
        self._last: dict[tuple[str, str, str, str], float] = {}
        self._subjects: dict[str, str] = {}                       # zid -> last subject seen
        self._out_fd: int | None = None

    def feed(self, line: str, now: float) -> None:
        """Account one line of Zenoh output."""
        self.flush(now)
        d = parse_decision(line)
        if d is None:
            clean = _ANSI_RE.sub("", line)
            if " WARN " in clean or " ERROR " in clean:
                self._write(clean)
        elif d.allowed:
            self._pending.pop(d.what, None)
            if d.subject:
                self._subjects[d.zid] = d.subject
        elif d.what not in self._pending:
            if d.subject:
                self._subjects[d.zid] = d.subject
            self._pending[d.what] = (d, now)

    def flush(self, now: float, force: bool = False) -> None:
        """Report the pending evaluations that no ``authorized`` one followed.

        When Zenoh maps a new key expression for a session it evaluates *every* action on it
        at once (to cache the results); such a burst of three or more actions on one key is not
        a message and is dropped.  A real message is one action."""
        due = [(w, d) for w, (d, t) in self._pending.items() if force or now - t >= self.settle_s]
        groups: dict[tuple[str, str], set[str]] = {}
        for _, d in due:
            groups.setdefault((d.zid, d.key), set()).add(d.action)
        for what, d in due:
            del self._pending[what]
            if len(groups[(d.zid, d.key)]) < self.BURST_ACTIONS:
                self._report(d, now)

    def _report(self, d: Decision, now: float) -> None:
        subject = d.subject or self._subjects.get(d.zid, f"session {d.zid}")
        k = (subject, d.action, d.flow, d.key)
        self.denied[k] = self.denied.get(k, 0) + 1
        if now - self._last.get(k, -1e9) < self.interval_s:
            return
        self._last[k] = now
        self.log.warning("access denied subject=%s action=%r flow=%s key=%s count=%d",
                         subject, d.action, d.flow, d.key, self.denied[k])

    def _write(self, text: str) -> None:
        if self._out_fd is not None:
            os.write(self._out_fd, text.encode(errors="replace"))

    def start(self) -> None:
        """Route file descriptor 1 (Zenoh's log output) through this filter."""
        sys.stdout.flush()
        self._out_fd = os.dup(1)
        r, w = os.pipe()
        os.dup2(w, 1)
        os.close(w)
        sys.stdout = os.fdopen(os.dup(self._out_fd), "w", buffering=1)
        threading.Thread(target=self._pump, args=(r,), name="acl-log", daemon=True).start()

    def _pump(self, fd: int) -> None:
        buf = b""
        while True:
            ready, _, _ = select.select([fd], [], [], self.settle_s)
            now = time.monotonic()
            try:
                if ready:
                    chunk = os.read(fd, 65536)
                    if not chunk:
                        self.flush(now, force=True)
                        return
                    buf += chunk
                    *lines, buf = buf.split(b"\n")
                    for line in lines:
                        self.feed(line.decode(errors="replace") + "\n", now)
                else:
                    self.flush(now)
            except Exception:   # the filter must never take the router down
                buf = b""
