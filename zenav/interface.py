"""What a service publishes, subscribes and serves, declared as data on its class.

A service lists its ports in ``interface``; the base class (:mod:`zenav.service`) wires them,
``zenav status --all`` and docs/architecture.md list them, and the key table's consumers column
is drawn from them (:func:`consumers`)::

    class LidarService(Service):
        interface = (
            Publishes("scan", msg.Scan, attr="pub", bulk=True),
            Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("level", True)),
        )

``key`` names a :class:`~zenav.keys.Keys` property (``"scan"`` is ``zenav/<vehicle>/lidar/scan``):
no key string is spelled outside zenav/keys.py.  Wiring order: publishers (so ``configure()`` can
hand them to its cores), then ``configure()``, then subscribers, queryables and watches (so a
callback never runs before the state it needs exists).

``when=(setting, value)`` wires a port only when the service's setting has that value (the lidar
reads attitude only when it levels scans).  ``vehicles="all"`` makes the key expression cover
every vehicle (the ground station).  ``per_vehicle=True`` declares a publisher the service opens
at run time for each vehicle it serves, with :meth:`Service.publisher_for`.  ``wired_by`` names
the part that wires a port itself (the recorder's raw MCAP writer); the base then only lists it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from zenav import keys as zkeys
from zenav import messages as m


@dataclass(frozen=True)
class Port:
    key: str                                    # a Keys property: "scan", "fc_state", "everything"
    types: tuple[type[m.Message], ...] = ()
    when: tuple[str, Any] | None = None         # (setting, value): wired only then
    vehicles: str = "own"                       # "own" or "all"
    wired_by: str = ""                          # who wires it instead of the base ("" = the base)
    doc: str = ""

    kind = ""                                   # "pub", "sub", "serve", "watch", "query", "link"

    def __init__(self, key: str = "", types: type[m.Message] | Iterable[type[m.Message]] | None = (), **kw: Any):
        if self.kind == "link":                 # LinkTo: the peer router's token and heartbeat
            key, types = key or "health_all", types or m.Health
        object.__setattr__(self, "key", key)
        if types is None:
            tt: tuple[type[m.Message], ...] = ()
        elif isinstance(types, type):
            tt = (types,)
        else:
            tt = tuple(types)
        object.__setattr__(self, "types", tt)
        for f in self.__dataclass_fields__:     # the remaining fields, with their defaults
            if f not in ("key", "types"):
                object.__setattr__(self, f, kw.pop(f, self.__dataclass_fields__[f].default))
        if kw:
            raise TypeError(f"{type(self).__name__}: unknown field(s) {', '.join(sorted(kw))}")
        if self.vehicles not in ("own", "all"):
            raise ValueError(f"{type(self).__name__}({key!r}): vehicles must be 'own' or 'all'")
        if not hasattr(zkeys.Keys, key):
            raise ValueError(f"{type(self).__name__}: {key!r} is not a zenav.keys.Keys property")

    def active(self, settings: Any) -> bool:
        """Whether the base wires this port for these settings."""
        if self.when is None:
            return True
        name, value = self.when
        return getattr(settings, name) == value

    def expr(self, keys: zkeys.Keys) -> str:
        """The key expression of this port for ``keys``' vehicle (or every vehicle)."""
        k = getattr(keys, self.key)
        if not isinstance(k, str):
            raise TypeError(f"Keys.{self.key} is not a key property")
        return k.replace(keys.prefix, f"{zkeys.ROOT}/*", 1) if self.vehicles == "all" else k

    def suffix(self) -> str:
        """``lidar/scan``, ``**``: the key relative to a vehicle, as the key table names it."""
        return self.expr(zkeys.Keys()).split("/", 2)[2]

    def table_keys(self) -> list[str]:
        """The key-table suffixes (:data:`zenav.keys.TABLE`) this port touches: its own key's
        entry (``health/*`` for a link or a watch), every published key for one on ``**``."""
        if self.kind == "link":
            return ["health/*"]
        if self.suffix() == "**":
            return [k.suffix for k in zkeys.TABLE if "pub" in k.kind]
        return [zkeys.info(self.expr(zkeys.Keys())).suffix]

    def condition(self) -> str:
        if self.when is None:
            return ""
        name, value = self.when
        v = str(value).lower() if isinstance(value, bool) else value
        return f"when {name} = {v}"


@dataclass(frozen=True, init=False)
class Publishes(Port):
    attr: str = ""                              # the service attribute the publisher is put in
    bulk: bool = False
    cache: int = 0                              # > 0: an advanced publisher (recoverable)
    per_vehicle: bool = False                   # opened at run time, per vehicle: publisher_for()
    kind = "pub"


@dataclass(frozen=True, init=False)
class Subscribes(Port):
    handler: str = ""                           # method called with (message, key)
    recover: bool = False                       # an advanced subscriber: recovers what it missed
    name: str = ""                              # its counters' name (default: the key)
    kind = "sub"


@dataclass(frozen=True, init=False)
class Serves(Port):
    handler: str = ""                           # method called with the request, returns the reply
    name: str = "query"
    workers: int = 1
    kind = "serve"


@dataclass(frozen=True, init=False)
class Watches(Port):
    handler: str = ""                           # method called with (key, alive)
    service: str = ""                           # on health_all: one service's token ("" = all)
    kind = "watch"

    def expr(self, keys: zkeys.Keys) -> str:
        if self.service:
            return keys.health(self.service)
        return super().expr(keys)


@dataclass(frozen=True, init=False)
class Queries(Port):
    """A key the service queries at run time (``fc/command``, ``map/grid`` after a gap): listed
    and counted as a consumer; the query itself is made where it is needed."""
    wired_by: str = "the service, per query"
    kind = "query"


@dataclass(frozen=True, init=False)
class LinkTo(Port):
    """The other host's router, through :class:`zenav.link.LinkMonitor` (its liveliness token
    and heartbeat on ``health/router-<peer>``): ``attr`` holds the monitor, ``handler`` (if
    any) is its ``on_change(up, t)``; the peer is the ``peer`` setting, else the other host."""
    attr: str = "link"
    handler: str = ""
    kind = "link"


#: what the base class itself declares for every service: the liveliness token and heartbeat
BASE: tuple[Port, ...] = (
    Publishes("health_all", m.Health, doc="liveliness token + 1 Hz heartbeat (by the base class)"),
)


def rows(ports: Iterable[Port]) -> list[tuple[str, str, str, str]]:
    """``(kind, key, message types, notes)`` per port, as ``zenav status --all`` and the docs
    print them."""
    out = []
    for p in ports:
        key = p.suffix()
        if p.kind == "link":
            key = "health/router-<peer>"
        if p.vehicles == "all":
            key = f"*/{key}"
        notes = []
        if isinstance(p, Publishes):
            notes += (["bulk"] if p.bulk else []) + ([f"cache {p.cache}"] if p.cache else [])
            notes += ["per vehicle"] if p.per_vehicle else []
        if isinstance(p, Subscribes) and p.recover:
            notes.append("recover")
        if p.wired_by and p.kind != "query":
            notes.append(f"wired by {p.wired_by}")
        if p.condition():
            notes.append(p.condition())
        if p.doc:
            notes.append(p.doc)
        types = ", ".join(t.__name__ for t in p.types) if len(p.types) < 5 else "every message"
        out.append((p.kind, key, types or "-", "; ".join(notes)))
    return out


def consumers(interfaces: dict[str, Iterable[Port]]) -> dict[str, list[str]]:
    """Key-table suffix (``lidar/scan``, ``health/*``) -> the services that subscribe to,
    query or watch it, from ``{service: ports}``.  A port on ``**`` consumes every key."""
    out: dict[str, list[str]] = {k.suffix: [] for k in zkeys.TABLE}
    for svc, ports in interfaces.items():
        for p in ports:
            if p.kind in ("pub", "serve"):
                continue
            for t in p.table_keys():
                if svc not in out[t]:
                    out[t].append(svc)
    return out


def producers(interfaces: dict[str, Iterable[Port]]) -> dict[str, list[str]]:
    """Key-table suffix -> the services that publish or serve it (``health/*``: every one)."""
    out: dict[str, list[str]] = {k.suffix: [] for k in zkeys.TABLE}
    for svc, ports in interfaces.items():
        for p in (*BASE, *ports):
            if p.kind in ("pub", "serve"):
                for t in p.table_keys():
                    if svc not in out[t]:
                        out[t].append(svc)
    return out
