"""Host configuration: one TOML file per host, plus ``--set a.b.c=value`` overrides.

    [host]
    name = "onboard"            # shown by `zenav status`
    vehicle = "uav1"

    [router]                    # this host's Zenoh router (`zenav router`)
    listen = ["tcp/127.0.0.1:7447"]
    connect = []                # onboard: the ground router's endpoint(s)
    lease_ms = 1000             # announced link lease (default: 1000 connecting, 2000 accepting;
                                # deploy/routercfg.py says why)

    [bus]                       # how this host's services reach their router
    connect = ["tcp/127.0.0.1:7447"]

    [services.<name>]           # one table per service, read by that service only
    ...

Each table but ``services`` is a settings class here (:class:`HostTable`, :class:`RouterTable`,
:class:`BusTable`), each service's table one of its own (:func:`zenav.settings.load`): missing
keys take the class's defaults, and unknown tables, unknown keys and values of the wrong type
or out of range are errors (a typo must not silently fall back to a default).
docs/configuration.md lists every key, generated from the classes.
"""

from __future__ import annotations

import copy
import os
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav import DEFAULT_VEHICLE
from zenav.keys import check_name
from zenav.settings import ConfigError, Settings, setting
from zenav.settings import load as load_table

__all__ = ["ConfigError", "HostConfig", "HostTable", "BusTable", "RouterTable", "RouterTls",
           "RouterAccess", "load", "data_dir", "parse_override"]

DEFAULT_ROUTER_PORT = 7447
LOCAL_ROUTER = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"

#: ``router.lease_ms`` by role: the router that connects the link (onboard) announces the shorter
#: lease, the one that accepts it (ground) the longer, so the acceptor always expires a silent
#: link first (the other way round the link can split: deploy/routercfg.py)
CONNECTOR_LEASE_MS = 1000
ACCEPTOR_LEASE_MS = 2000
#: ``router.split_repair_s`` of the router that accepts the link (deploy/router.py); 0 on the other
ACCEPTOR_SPLIT_REPAIR_S = 3.0


@dataclass(frozen=True)
class HostTable(Settings):
    """``[host]``: who this host is."""
    name: str = setting("local", "this host's name: `zenav status` shows it, the routers name "
                        "their health key after it, and access control takes it as the role")
    vehicle: str = setting(DEFAULT_VEHICLE, "the vehicle this host serves: the first part of "
                           "every key (`--vehicle` overrides it)")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_name(self.vehicle, "vehicle name")


_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/[^/\s].*$")


def check_endpoint(ep: Any) -> None:
    """Refuse a malformed Zenoh endpoint at once (ConfigError), so a typo is not reported as
    an unreachable router: ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447``."""
    if not isinstance(ep, str) or not _ENDPOINT.match(ep):
        raise ConfigError(f"bad endpoint {ep!r}: expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447")


def _endpoints(eps: tuple[str, ...], where: str) -> None:
    for ep in eps:
        try:
            check_endpoint(ep)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None


@dataclass(frozen=True)
class BusTable(Settings):
    """``[bus]``: how this host's services reach their router."""
    connect: tuple[str, ...] = setting((LOCAL_ROUTER,), "the router the services connect to")
    listen: tuple[str, ...] = setting((), "endpoints a service listens on itself (peer mode only)")
    mode: str = setting("client", "Zenoh session mode of every service: keep it `client`, peers "
                        "would bypass the routers",
                        choices=("client", "peer", "router"))
    lease_ms: int = setting(1000, "the lease a service announces: its router expires it after "
                            "about this much silence", unit="ms", ge=100, le=60_000)
    shared_memory: bool = setting(False, "Zenoh shared-memory transport between the host's processes")
    connect_timeout_ms: int = setting(-1, "how long a service waits for its router at start; -1: "
                                      "forever (the CLI tools wait 3000)", unit="ms", ge=-1)
    extra: dict[str, Any] = setting(factory=dict, help="raw Zenoh configuration inserts, "
                                    "`\"path/to/key\" = value`, applied last")

    def __post_init__(self) -> None:
        super().__post_init__()
        _endpoints((*self.connect, *self.listen), "bus")


@dataclass(frozen=True)
class RouterTls(Settings):
    """``[router.tls]``: mutual TLS on the link, with the files from `zenav certs` (paths
    relative to the host file)."""
    ca: str = setting("", "the CA certificate that signs both hosts")
    cert: str = setting("", "this host's certificate")
    key: str = setting("", "this host's private key")


@dataclass(frozen=True)
class RouterAccess(Settings):
    """``[router.access]``: Zenoh access control (needs ``[router.tls]``)."""
    enabled: bool = setting(True, "false turns access control off")
    role: str | None = setting(None, "this host's identity: onboard or ground",
                               doc_default="host.name")
    peer: str | None = setting(None, "the other host's certificate common name",
                               doc_default="the other role")
    vehicles: tuple[str, ...] | None = setting(None, "the vehicles whose keys the rules cover",
                                               doc_default="[host.vehicle]")
    local_interfaces: tuple[str, ...] = setting(("lo",), "the interfaces this host's own services "
                                                "connect on")
    log_denials: bool = setting(True, "log `access denied subject=... key=...` records (costs "
                                "Zenoh TRACE parsing)")


@dataclass(frozen=True)
class RouterTable(Settings):
    """``[router]``: this host's Zenoh router (`zenav router`; deploy/routercfg.py turns the
    table into the router's Zenoh configuration)."""
    listen: tuple[str, ...] = setting((LOCAL_ROUTER,), "this host's services (plain TCP, "
                                      "loopback); the ground also listens for the link, e.g. "
                                      "`tls/10.42.0.1:7448`")
    connect: tuple[str, ...] = setting((), "the other router's link endpoint(s): set on the "
                                       "onboard host only")
    lease_ms: int | None = setting(None, "the lease this router announces: the other router "
                                   "expires it after about one lease of silence. The router that "
                                   "accepts the link keeps the longer one, so it always expires a "
                                   "silent link first (a split link otherwise: deploy/routercfg.py)",
                                   unit="ms", ge=100, le=60_000,
                                   doc_default=f"{CONNECTOR_LEASE_MS} with connect, "
                                               f"{ACCEPTOR_LEASE_MS} without")
    priority_links: bool = setting(True, "each connect endpoint becomes two, `?prio=1-5` "
                                   "(control) and `?prio=6-7` (bulk)")
    retry_max_ms: int = setting(1000, "cap of the reconnect back-off; connect endpoints retry "
                                "forever", unit="ms", ge=10)
    split_repair_s: float | None = setting(None, "reopen the router session when the peer "
                                           "router's token is alive but its heartbeat has been "
                                           "silent this long (eclipse-zenoh/zenoh#2806); 0 = off",
                                           unit="s", ge=0,
                                           doc_default=f"{ACCEPTOR_SPLIT_REPAIR_S:g} without "
                                                       "connect, 0 with")
    rx_threads: int = setting(6, "threads of Zenoh's receive runtime in the router (Zenoh's own "
                              "default is 2). Closing a dead TCP link blocks one of them for up "
                              "to 10 s (SO_LINGER): with 2, the two links of a lost peer stopped "
                              "the router reading its own services (docs/zenoh.md). "
                              "`ZENOH_RUNTIME` in the environment wins", ge=2, le=64)
    extra: dict[str, Any] = setting(factory=dict, help="raw Zenoh configuration inserts, "
                                    "`\"path/to/key\" = value`, applied last")
    tls: RouterTls | None = setting(None, "mutual TLS on the link")
    access: RouterAccess | None = setting(None, "Zenoh access control")

    def __post_init__(self) -> None:
        super().__post_init__()
        _endpoints((*self.listen, *self.connect), "router")

    def connects(self, connect: Iterable[str] | None = None) -> bool:
        """Whether this router connects the link (onboard) rather than accepting it (ground),
        with the link endpoints ``connect`` (default: the table's)."""
        return bool(list(self.connect if connect is None else connect))

    def lease(self, connect: Iterable[str] | None = None) -> int:
        """The lease to announce, for the link endpoints ``connect`` (default: the table's)."""
        if self.lease_ms is not None:
            return self.lease_ms
        return CONNECTOR_LEASE_MS if self.connects(connect) else ACCEPTOR_LEASE_MS

    def split_repair(self, connect: Iterable[str] | None = None) -> float:
        """The split-link repair delay (0: off), for the link endpoints ``connect``."""
        if self.split_repair_s is not None:
            return self.split_repair_s
        return 0.0 if self.connects(connect) else ACCEPTOR_SPLIT_REPAIR_S


#: the host file's tables: each but ``services`` is a settings class (each service loads its own
#: ``[services.<name>]`` table with its class)
TABLES: dict[str, type | None] = {"host": HostTable, "router": RouterTable, "bus": BusTable,
                                  "services": None}


def data_dir() -> Path:
    """Where services keep state (the mapper's map, recordings without an ``out_dir``):
    ``$ZENAV_DATA``, else ``$XDG_DATA_HOME/zenav``, else ``~/.local/share/zenav``.  ``zenav sim``
    points it into its ``--out`` folder unless it is set."""
    if os.environ.get("ZENAV_DATA"):
        return Path(os.environ["ZENAV_DATA"])
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "zenav"


def _merge(base: dict, over: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, f"{where}{k}.")
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_override(item: str) -> tuple[list[str], Any]:
    """``services.lidar.rate_hz=10`` -> (["services", "lidar", "rate_hz"], 10).  The value is
    read as a TOML value (numbers, booleans, quoted strings, arrays); anything else is a string."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} is not KEY=VALUE")
    path, raw = item.split("=", 1)
    keys = [p for p in path.strip().split(".") if p]
    if not keys:
        raise ConfigError(f"override {item!r} has an empty key")
    try:
        value = tomllib.loads(f"x = {raw.strip()}")["x"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return keys, value


def _set(d: dict, keys: list[str], value: Any) -> None:
    for k in keys[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise ConfigError(f"cannot set {'.'.join(keys)}: {k} is not a table")
    d[keys[-1]] = value


@dataclass
class HostConfig:
    """A loaded host file: its ``[host]``, ``[router]`` and ``[bus]`` tables, checked, and the
    raw ``[services.<name>]`` tables, which each service loads with its own settings class."""
    data: dict[str, Any]                        # the merged tables, as read (with the overrides)
    path: Path | None = None
    base_dir: Path = field(default_factory=Path.cwd)
    identity: HostTable = field(init=False)
    router: RouterTable = field(init=False)
    bus: BusTable = field(init=False)

    def __post_init__(self) -> None:
        self.identity = load_table(HostTable, self.data.get("host"), "host")
        self.router = load_table(RouterTable, self.data.get("router"), "router")
        self.bus = load_table(BusTable, self.data.get("bus"), "bus")

    @property
    def host(self) -> str:
        return self.identity.name

    @property
    def vehicle(self) -> str:
        return self.identity.vehicle

    def service(self, name: str) -> dict[str, Any]:
        """The ``[services.<name>]`` table (empty when absent)."""
        return copy.deepcopy(self.data.get("services", {}).get(name, {}))

    def resolve(self, p: str | Path) -> Path:
        """A path from the config, relative to the config file's folder."""
        p = Path(p).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)


def load(path: str | Path | None = None, overrides: Iterable[str] = (),
         vehicle: str | None = None) -> HostConfig:
    """The host file at ``path`` (None: every default), with ``--set`` style ``overrides`` and a
    ``vehicle`` name that wins over ``host.vehicle``.  Unknown tables and keys, values of the
    wrong type and values out of range raise ConfigError naming the key."""
    data: dict[str, Any] = {}
    base_dir = Path.cwd()
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        base_dir = path.resolve().parent
    unknown = set(data) - set(TABLES)
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {', '.join(sorted(unknown))} "
                          f"(known: {', '.join(TABLES)})")
    merged = _merge({name: {} for name in TABLES}, data)
    for item in overrides:
        keys, value = parse_override(item)
        if keys[0] not in TABLES:
            raise ConfigError(f"override {item!r}: unknown table {keys[0]!r} (known: {', '.join(TABLES)})")
        _set(merged, keys, value)
    if vehicle:
        merged["host"]["vehicle"] = vehicle
    for name in TABLES:
        if not isinstance(merged[name], dict):
            raise ConfigError(f"{name}: expected a table, got {merged[name]!r}")
    return HostConfig(merged, Path(path) if path else None, base_dir)
