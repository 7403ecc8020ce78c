"""Link state between the hosts, from the other host's router: its liveliness token
``health/router-<peer>`` (gone within milliseconds of a reset, within about one lease of a
silent link) and its 4 Hz heartbeat (stale after ``stale_s``, 1 s: a silent link or a frozen
peer, within about a second whatever the routers' leases).

    mon = LinkMonitor(bus, keys, peer="ground", on_change=lambda up, t: ...)
    mon.up          # True / False / None (never seen)

Transitions are logged; services publish them (fc/state ``ground_link``) and act on them
(local planner link-loss policy).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from zenav import messages as msg
from zenav.bus import Bus
from zenav.keys import Keys

#: a peer router's heartbeat older than this (s) means the link is down (4 Hz beats: four missed)
STALE_S = 1.0


def peer_of(host: str) -> str:
    """The other host of the two-host deployment."""
    return "ground" if host != "ground" else "onboard"


class LinkMonitor:
    def __init__(self, bus: Bus, keys: Keys, peer: str, *,
                 on_change: Callable[[bool, float], None] | None = None,
                 stale_s: float = STALE_S, log: logging.Logger | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.peer = peer
        self.key = keys.health(f"router-{peer}")
        self.on_change = on_change
        self.stale_s = stale_s
        self.log = log or logging.getLogger("zenav.link")
        self.clock = clock
        self.up: bool | None = None
        self.since = clock()
        self.transitions = 0
        self._token = False
        self._last_beat: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        bus.watch_alive(self.key, self._on_token, history=True)
        bus.subscribe(self.key, msg.Health, self._on_beat, name="link")
        self._thread = threading.Thread(target=self._watch_staleness, name="link-monitor", daemon=True)
        self._thread.start()

    def split_for(self) -> float:
        """Seconds the peer has looked *split*: its liveliness token still alive but no
        heartbeat for longer than ``stale_s`` (0 otherwise).  A silent link loses the token
        within about a lease; a token that outlives its heartbeats by seconds means the
        routers disagree about the link (eclipse-zenoh/zenoh#2806: a reconnect merged into
        a stale transport, so one side never re-sends its declarations)."""
        with self._lock:
            if not self._token or self._last_beat is None:
                return 0.0
            age = self.clock() - self._last_beat
        return age if age > self.stale_s else 0.0

    @property
    def state(self) -> str:
        return {True: "up", False: "lost", None: "unknown"}[self.up]

    def _on_token(self, key: str, alive: bool) -> None:
        with self._lock:
            self._token = alive
            if alive:
                self._last_beat = self.clock()
        self._evaluate(f"token {'declared' if alive else 'gone'}")

    def _on_beat(self, h: msg.Health, key: str) -> None:
        with self._lock:
            self._last_beat = self.clock()
        self._evaluate("heartbeat")

    def _watch_staleness(self) -> None:
        while not self._stop.wait(0.1):
            self._evaluate("heartbeat stale")

    def _evaluate(self, why: str) -> None:
        now = self.clock()
        with self._lock:
            fresh = self._last_beat is not None and now - self._last_beat <= self.stale_s
            up = self._token and fresh
            if up == self.up or (self.up is None and not up):
                # no change; and "never seen" stays unknown until the link is up once: a
                # heartbeat that arrives before the liveliness history answers is not a loss
                return
            self.up, self.since = up, now
            self.transitions += 1
        if up:
            self.log.info("link to %s UP (%s)", self.peer, why)
        else:
            self.log.warning("link to %s LOST (%s)", self.peer, why)
        if self.on_change is not None:
            try:
                self.on_change(up, now)
            except Exception:
                self.log.exception("link on_change handler failed")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
