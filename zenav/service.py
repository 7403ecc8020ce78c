"""Service base: lifecycle, signals, health token and heartbeat.

A service is a thin shell around pure cores.  It subclasses :class:`Service`, declares its
keys as data in ``interface`` (:mod:`zenav.interface`), and is run by ``zenav run NAME`` (see
deploy/registry.py):

    class LidarService(Service):
        name = "lidar"
        settings_class = LidarSettings
        interface = (Publishes("scan", msg.Scan, attr="pub", bulk=True),
                     Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("level", True)))

        def configure(self) -> None:          # build the cores; self.pub exists already
            ...

        def run(self) -> None:                # main loop; return when self.stopping is set
            while not self.stopping.is_set():
                ...

Lifecycle: publishers -> configure -> subscribers, queryables, watches -> token + heartbeat
-> load -> run -> (SIGTERM/SIGINT sets ``stopping``) -> shutdown() -> bus closed.  The liveliness token
``zenav/<vehicle>/health/<name>`` exists while the process is up (Zenoh removes it within
milliseconds of a crash or kill -9); a ``Health`` heartbeat on the same key every second
carries state and counters.  A restarted service is back as soon as its inputs are declared:
what is slow to start (compiled kernels, a saved map) goes in ``load()``, after the token,
while the heartbeat says ``starting`` and the inputs queue.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from collections import Counter
from typing import Any, ClassVar

from zenav import config as zconfig
from zenav import interface as zif
from zenav import log as zlog
from zenav import messages as msg
from zenav import settings as zsettings
from zenav.bus import Bus, BusConfig
from zenav.keys import Keys
from zenav.link import LinkMonitor, peer_of


class Service:
    """Base class of every zenav service."""

    name: ClassVar[str] = ""
    heartbeat_period_s: ClassVar[float] = 1.0
    settings_class: ClassVar[type | None] = None
    """The frozen settings dataclass ``[services.<name>]`` maps onto (:mod:`zenav.settings`):
    loaded and checked before the bus opens, then ``self.settings``."""
    interface: ClassVar[tuple[zif.Port, ...]] = ()
    """The keys this service publishes, subscribes, serves and watches (:mod:`zenav.interface`),
    wired by the base class around ``configure()``."""
    per_host: ClassVar[bool] = False
    """True for services that run on every host (the recorder): their health key is then
    ``health/<name>-<host>`` so the instances do not hide each other in `zenav status`."""

    def __init__(self, cfg: zconfig.HostConfig, bus: Bus, log: logging.Logger):
        self.host_cfg = cfg
        self.check_settings(cfg)
        self.settings: Any = self.load_settings(cfg)
        self.bus = bus
        self.keys = Keys(cfg.vehicle)
        self.log = log
        self.rlog = zlog.RateLimited(log)
        self.counters: Counter[str] = Counter()
        self.stopping = threading.Event()
        self.state = "starting"
        self.detail = ""
        self.started = time.monotonic()

    @property
    def instance(self) -> str:
        """The name this process appears under on ``health/*``."""
        return f"{self.name}-{self.host_cfg.host}" if self.per_host else self.name

    @classmethod
    def check_settings(cls, cfg: zconfig.HostConfig) -> None:
        """Load ``[services.<name>]`` (ConfigError on an unknown key or a bad value) before the
        bus opens, so a bad setting is reported whether or not a router answers.  A service
        overrides it to check more that needs no bus (a key file that must exist)."""
        cls.load_settings(cfg)

    @classmethod
    def load_settings(cls, cfg: zconfig.HostConfig) -> Any:
        """``[services.<name>]`` as ``settings_class`` (None without one); ConfigError on an
        unknown key or a bad value, naming it."""
        if cls.settings_class is None:
            return None
        return zsettings.load(cls.settings_class, cfg.service(cls.name), f"services.{cls.name}")

    # ---------------------------------------------------------------- overridable
    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Service-specific CLI options for ``zenav run NAME``."""

    @classmethod
    def config_overrides(cls, args: argparse.Namespace) -> list[str]:
        """Turn those options into ``services.<name>.key=value`` overrides."""
        return []

    def configure(self) -> None:
        """Declare publishers, subscribers, queryables.  Raise to refuse to start."""

    def load(self) -> None:
        """What start-up must do but the liveliness token need not wait for: importing and
        warming compiled kernels, building a heavy core, resuming saved state.  Called after
        the token, on the thread that then calls run(); the inputs configure() declared queue
        meanwhile, and the heartbeat says ``starting``.  Raise to stop (a failed exit)."""

    def run(self) -> None:
        """The main loop.  Default: event-driven services just wait for stop."""
        self.stopping.wait()

    def shutdown(self) -> None:
        """Release what configure() acquired beyond the bus (devices, threads, files)."""

    def health_counters(self) -> dict[str, int]:
        """Counters for the heartbeat: the service's own plus the bus's."""
        out = dict(self.bus.counters)
        out.update(self.counters)
        return out

    # ---------------------------------------------------------------- wiring
    def ports(self) -> list[zif.Port]:
        """The declared ports this instance wires, for its settings."""
        return [p for p in self.interface if p.active(self.settings)]

    def wire_outputs(self) -> None:
        """Publishers (before configure(): its cores may be handed them)."""
        for p in self.ports():
            if isinstance(p, zif.Publishes) and not p.per_vehicle and not p.wired_by:
                setattr(self, p.attr, self._publisher(p, self.keys))

    def wire_inputs(self) -> None:
        """Subscribers, queryables, watches and the link monitor (after configure(): a
        callback never runs before the state it needs)."""
        for p in self.ports():
            if p.wired_by:
                continue
            if isinstance(p, zif.Subscribes):
                self.bus.subscribe(p.expr(self.keys), p.types, getattr(self, p.handler),
                                   name=p.name or None, recover=p.recover)
            elif isinstance(p, zif.Serves):
                self.bus.queryable(p.expr(self.keys), p.types or None, getattr(self, p.handler),
                                   name=p.name, workers=p.workers)
            elif isinstance(p, zif.Watches):
                self.bus.watch_alive(p.expr(self.keys), getattr(self, p.handler))
            elif isinstance(p, zif.LinkTo):
                peer = getattr(self.settings, "peer", None) or peer_of(self.host_cfg.host)
                setattr(self, p.attr, LinkMonitor(self.bus, self.keys, peer, log=self.log,
                                                  on_change=getattr(self, p.handler) if p.handler else None))

    def close_links(self) -> None:
        """Stop the link monitors wire_inputs() started (after shutdown())."""
        for p in self.interface:
            if isinstance(p, zif.LinkTo) and isinstance(getattr(self, p.attr, None), LinkMonitor):
                getattr(self, p.attr).close()

    def publisher_for(self, attr: str, vehicle: str) -> Any:
        """A ``per_vehicle`` publisher declared in ``interface``, opened for ``vehicle``."""
        p = next(p for p in self.interface if isinstance(p, zif.Publishes) and p.attr == attr)
        return self._publisher(p, Keys(vehicle))

    def _publisher(self, p: zif.Publishes, keys: Keys) -> Any:
        return self.bus.publisher(p.expr(keys), p.types[0], bulk=p.bulk, cache=p.cache)

    # ---------------------------------------------------------------- helpers
    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] += n

    def reject(self, what: str, reason: str) -> None:
        """Count and log (rate-limited) an input the service refuses."""
        self.count(f"rejected.{what}")
        self.rlog(logging.WARNING, f"reject.{what}", f"rejected {what}", reason=reason)

    def sleep(self, seconds: float) -> bool:
        """Sleep unless stopping; True when the service should go on."""
        return not self.stopping.wait(seconds)

    # ---------------------------------------------------------------- heartbeat
    def _heartbeat_loop(self) -> None:
        pub = self.bus.publisher(self.keys.health(self.instance), msg.Health)
        host, pid = self.host_cfg.host, os.getpid()
        while not self.stopping.is_set():
            try:
                pub.put(msg.Health(service=self.instance, host=host, pid=pid,
                                   state=self.state if not self.stopping.is_set() else "stopping",
                                   uptime_s=time.monotonic() - self.started,
                                   counters={k: int(v) for k, v in list(self.health_counters().items())[:128]},
                                   detail=self.detail[:512]))
            except Exception as exc:  # the heartbeat must never take the service down
                self.rlog(logging.ERROR, "heartbeat", "heartbeat failed", error=repr(exc))
            self.stopping.wait(self.heartbeat_period_s)


#: how often a service waiting for its router says so
WAITING_LOG_S = 5.0


def add_listen_arguments(p: argparse.ArgumentParser, settings: Any, what: str) -> None:
    """``--host`` and ``--port`` of a service that serves something (``what``) on a socket;
    ``settings`` is its settings class, whose ``host`` and ``port`` are the defaults."""
    p.add_argument("--host", help=f"address of {what} (default {settings.host})")
    p.add_argument("--port", type=int, help=f"port of {what} (default {settings.port})")


def listen_overrides(section: str, a: argparse.Namespace) -> list[str]:
    """The config overrides of :func:`add_listen_arguments`' options, for ``[services.<section>]``."""
    out = []
    if a.host:
        out.append(f'services.{section}.host="{a.host}"')
    if a.port is not None:
        out.append(f"services.{section}.port={int(a.port)}")
    return out


def _open_bus(bus_cfg: BusConfig, log: logging.Logger, stop: threading.Event) -> Bus | None:
    """Open the Zenoh session on a helper thread, so the main thread keeps taking SIGINT and
    SIGTERM while ``zenoh.open`` waits for a router that is not there (a client waits forever
    by default: a service may start before its router).  Says every WAITING_LOG_S that it is
    still waiting, and where.  None when the bus failed (logged) or a stop came first."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def opener() -> None:
        try:
            box["bus"] = Bus(bus_cfg, log)
        except Exception as exc:  # noqa: BLE001 - reported below, whatever zenoh raises
            box["error"] = exc
        done.set()

    threading.Thread(target=opener, name="bus-open", daemon=True).start()
    t0 = time.monotonic()
    next_say = t0 + WAITING_LOG_S
    while not done.wait(0.1):
        if stop.is_set():
            log.info(zlog.kv("stopped while waiting for the router", connect=",".join(bus_cfg.connect)))
            return None
        if time.monotonic() >= next_say:
            next_say += WAITING_LOG_S
            log.warning(zlog.kv("waiting for the router", connect=",".join(bus_cfg.connect),
                                waited_s=f"{time.monotonic() - t0:.0f}"))
    if "error" in box:
        log.error(zlog.kv("cannot open the bus", error=str(box["error"])))
        return None
    if stop.is_set():
        box["bus"].close()
        return None
    return box["bus"]


def run_service(cls: type[Service], cfg: zconfig.HostConfig) -> int:
    """Run one service in this process until SIGTERM/SIGINT.  Returns the exit status."""
    log = zlog.setup(cls.name)
    try:
        cls.check_settings(cfg)     # before the bus: a typo or a bad value is reported, router or not
    except (zconfig.ConfigError, ValueError, TypeError) as exc:
        log.error(zlog.kv("bad configuration", service=cls.name, error=str(exc)))
        log.debug("check_settings() raised", exc_info=True)
        return 2
    try:
        bus_cfg = BusConfig.from_table(cfg.bus)
    except zconfig.ConfigError as exc:
        log.error(zlog.kv("bad configuration", error=str(exc)))
        return 2
    log.info(zlog.kv("starting", service=cls.name, vehicle=cfg.vehicle, host=cfg.host,
                     connect=",".join(bus_cfg.connect), pid=os.getpid()))
    stop_requested = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info(zlog.kv("signal received, stopping", signal=signal.Signals(signum).name))
        stop_requested.set()
        if svc is not None:
            svc.stopping.set()

    svc: Service | None = None
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    bus = _open_bus(bus_cfg, log, stop_requested)
    if bus is None:
        return 2 if not stop_requested.is_set() else 0
    status = 0
    hb: threading.Thread | None = None
    configured = False
    try:
        svc = cls(cfg, bus, log)
        if stop_requested.is_set():
            svc.stopping.set()
        try:
            svc.wire_outputs()
            svc.configure()
            svc.wire_inputs()
        except (zconfig.ConfigError, ValueError, TypeError) as exc:
            # a bad setting: one line that names it, not a traceback (which ZENAV_LOG=DEBUG shows)
            log.error(zlog.kv("bad configuration", service=cls.name, error=str(exc)))
            log.debug("configure() raised", exc_info=True)
            status = 2
            return status
        configured = True
        bus.token(svc.keys.health(svc.instance))
        hb = threading.Thread(target=svc._heartbeat_loop, name="heartbeat", daemon=True)
        hb.start()
        log.info(zlog.kv("alive", service=svc.instance, health=svc.keys.health(svc.instance)))
        t_load = time.monotonic()
        svc.load()
        svc.state = "running"
        log.info(zlog.kv("running", service=svc.instance, load_s=f"{time.monotonic() - t_load:.3f}"))
        svc.run()
    except Exception as exc:
        log.exception(zlog.kv("service failed", service=cls.name, error=repr(exc)))
        status = 1
    finally:
        if svc is not None:
            svc.stopping.set()
            try:
                svc.shutdown()
            except Exception as exc:
                if configured:
                    log.exception("shutdown failed")
                else:           # after a failed configure() its parts may not exist: no traceback
                    log.debug("shutdown after a failed start: %r", exc)
            svc.close_links()
        if hb is not None:
            hb.join(timeout=2.0)
        bus.close()
        log.info(zlog.kv("stopped", service=cls.name, status=status))
    return status


