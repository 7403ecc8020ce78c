"""The per-host Zenoh router: a Python session in router mode (see notes/zenoh).

Its configuration comes from the host config's ``[router]`` table.  It declares a liveliness
token ``zenav/<vehicle>/health/router-<host>`` so that `zenav status` on either host sees
which routers (hence which hosts) are reachable.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from typing import Any

from zenav import config as zconfig
from zenav import log as zlog
from zenav import messages as msg
from zenav.bus import Bus, BusConfig
from zenav.keys import Keys


def router_bus_config(cfg: zconfig.HostConfig, listen: list[str] | None = None,
                      connect: list[str] | None = None) -> BusConfig:
    r = cfg.router
    return BusConfig(mode="router",
                     listen=list(listen if listen is not None else r.get("listen", [])),
                     connect=list(connect if connect is not None else r.get("connect", [])),
                     lease_ms=int(r.get("lease_ms", 1000)),
                     shared_memory=False,
                     extra=dict(r.get("extra", {})))


def router_name(cfg: zconfig.HostConfig) -> str:
    return f"router-{cfg.host}"


def run_router(cfg: zconfig.HostConfig, listen: list[str] | None = None,
               connect: list[str] | None = None) -> int:
    log = zlog.setup(router_name(cfg))
    bc = router_bus_config(cfg, listen, connect)
    stop = threading.Event()

    def on_signal(signum: int, _f: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        bus = Bus(bc, log)
    except Exception as exc:
        log.error(zlog.kv("router failed to start", error=str(exc), listen=",".join(bc.listen)))
        return 2
    with bus:
        keys = Keys(cfg.vehicle)
        bus.token(keys.health(router_name(cfg)))
        beat = bus.publisher(keys.health(router_name(cfg)), msg.Health)
        log.info(zlog.kv("router up", host=cfg.host, listen=",".join(bc.listen) or "-",
                         connect=",".join(bc.connect) or "-", lease_ms=bc.lease_ms))
        print(f"zenav router {cfg.host}: listening on {', '.join(bc.listen) or '(nothing)'}"
              + (f", connecting to {', '.join(bc.connect)}" if bc.connect else ""), flush=True)
        t0 = time.monotonic()
        while not stop.is_set():
            beat.put(msg.Health(service=router_name(cfg), host=cfg.host, pid=os.getpid(),
                                uptime_s=time.monotonic() - t0,
                                detail=f"listen {','.join(bc.listen) or '-'}"
                                       + (f" connect {','.join(bc.connect)}" if bc.connect else "")))
            stop.wait(1.0)
        log.info("router stopping")
    return 0
