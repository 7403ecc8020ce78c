"""The bus: a Zenoh session opened from configuration, with typed, validating helpers.

- :func:`zenoh_config` builds a ``zenoh.Config`` (mode, endpoints, scouting off, lease,
  shared memory) -- the single place zenav touches Zenoh configuration keys.
- :class:`Bus` wraps one session: typed publishers (control or bulk priority), subscribers
  that decode and validate every sample and count and log (rate-limited) what they reject,
  queries and queryables (served on a worker thread, so a slow handler never blocks Zenoh's
  callback thread), liveliness tokens and liveliness subscriptions.

Exceptions raised in Zenoh callbacks are swallowed by Zenoh (see docs/zenoh.md): every callback
zenav installs catches, counts and logs its own errors.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh
import zenoh.ext as zext

from zenav import messages as m
from zenav.config import BusTable, check_endpoint
from zenav.keys import Keys
from zenav.log import RateLimited

M = TypeVar("M", bound=m.Message)

# Control (state, setpoints, commands, goals, paths) and bulk (scans, maps) use priorities on
# either side of the split that the router link config makes (prio=1-5 / prio=6-7).
CONTROL = zenoh.Priority.INTERACTIVE_HIGH
BULK = zenoh.Priority.DATA_LOW
RECOVERY_HEARTBEAT_S = 0.2     # advanced publishers announce their last sequence number this often
REFILL_TIMEOUT_S = 1.0         # one refill query of a publisher's cache waits this long for its replies
REFILL_ATTEMPTS = 10           # and is sent this many times (REFILL_RETRY_S apart) before a gap is lost
REFILL_RETRY_S = 0.5
_BUS = BusTable()              # the [bus] table's defaults


@dataclass
class BusConfig:
    """One session's Zenoh settings.  A service's come from its host's ``[bus]`` table
    (:class:`zenav.config.BusTable`, whose defaults these are: :meth:`from_table`); the
    router's from ``[router]`` (deploy/routercfg.py)."""
    mode: str = _BUS.mode                      # client | peer | router
    connect: Sequence[str] = _BUS.connect
    listen: Sequence[str] = _BUS.listen
    lease_ms: int = _BUS.lease_ms
    shared_memory: bool = _BUS.shared_memory
    connect_timeout_ms: int = _BUS.connect_timeout_ms   # -1: wait for the router forever
    retry_period_ms: tuple[int, int] = (100, 500)
    extra: dict[str, Any] = field(default_factory=dict)   # raw "path": value json5 inserts

    def __post_init__(self) -> None:
        for ep in (*self.connect, *self.listen):
            check_endpoint(ep)

    @classmethod
    def from_table(cls, table: BusTable, **kw: Any) -> BusConfig:
        """The session settings of a host's ``[bus]`` table; ``kw`` overrides fields."""
        args: dict[str, Any] = dict(mode=table.mode, connect=table.connect, listen=table.listen,
                                    lease_ms=table.lease_ms, shared_memory=table.shared_memory,
                                    connect_timeout_ms=table.connect_timeout_ms,
                                    extra=dict(table.extra))
        args.update(kw)
        return cls(**args)


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    if cfg.mode not in ("client", "peer", "router"):
        raise ValueError(f"bus mode {cfg.mode!r} is not client, peer or router")
    c = zenoh.Config()
    ins = lambda k, v: c.insert_json5(k, json.dumps(v))  # noqa: E731
    ins("mode", cfg.mode)
    ins("connect/endpoints", list(cfg.connect))
    # Never the default listen-on-all-interfaces: only what the config names.
    ins("listen/endpoints", list(cfg.listen))
    ins("scouting/multicast/enabled", False)
    ins("transport/shared_memory/enabled", bool(cfg.shared_memory))
    ins("transport/link/tx/lease", int(cfg.lease_ms))
    ins("transport/link/tx/keep_alive", 4)
    if cfg.mode == "client":
        ins("connect/timeout_ms", int(cfg.connect_timeout_ms))
    lo, hi = cfg.retry_period_ms
    ins("connect/retry", {"period_init_ms": lo, "period_max_ms": hi, "period_increase_factor": 2})
    for k, v in cfg.extra.items():
        ins(k, v)
    return c


class Bus:
    """One Zenoh session with typed helpers.  Use as a context manager or call close()."""

    def __init__(self, cfg: BusConfig, log: logging.Logger | None = None):
        self.cfg = cfg
        self.log = log or logging.getLogger("zenav.bus")
        self.rlog = RateLimited(self.log)
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._entities: list[Any] = []
        self._threads: list[threading.Thread] = []
        self.session = zenoh.open(zenoh_config(cfg))

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # already gone with the session
                pass
        for t in self._threads:
            t.join(timeout=2.0)
        self.session.close()

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    # ------------------------------------------------------------------ publish
    def publisher(self, key: str, msg_type: type[M], *, bulk: bool = False,
                  express: bool | None = None, cache: int = 0) -> Publisher[M]:
        """A typed publisher.  ``cache > 0`` makes it a Zenoh advanced publisher that keeps the
        last ``cache`` samples and announces its sequence numbers (heartbeat), so a subscriber
        with ``recover=True`` gets every sample published while the link was down, in order,
        once it returns (telemetry that must not be lost: fc/state, slam/pose, events)."""
        prio = BULK if bulk else CONTROL
        exp = (not bulk) if express is None else express
        if cache > 0:
            pub = zext.declare_advanced_publisher(
                self.session, key, priority=prio, express=exp,
                congestion_control=zenoh.CongestionControl.DROP,
                # the cache's replies (what a subscriber recovers after an outage) go as the
                # samples went, and are never dropped for congestion: the link has just come back
                cache=zext.CacheConfig(max_samples=cache, replies_config=zext.RepliesConfig(
                    priority=prio, congestion_control=zenoh.CongestionControl.BLOCK, express=exp)),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=RECOVERY_HEARTBEAT_S,
                                                               sporadic_heartbeat=None),
                publisher_detection=True)
        else:
            pub = self.session.declare_publisher(
                key, priority=prio, congestion_control=zenoh.CongestionControl.DROP, express=exp)
        self._entities.append(pub)
        return Publisher(self, pub, key, msg_type)

    def put(self, key: str, msg: m.Message, *, bulk: bool = False) -> None:
        self.session.put(key, msg.encode(), priority=BULK if bulk else CONTROL)

    # ------------------------------------------------------------------ subscribe
    def subscribe(self, key: str, types: type[M] | Iterable[type[m.Message]],
                  callback: Callable[[M, str], None], *, name: str | None = None,
                  recover: bool = False, fill: bool = False) -> Any:
        """Call ``callback(msg, key)`` for every valid sample on ``key`` (a key expression).
        Invalid payloads are counted as ``rx_invalid.<name>`` and logged, rate-limited.
        ``recover=True``: an advanced subscriber that fetches, from publishers declared with
        ``cache``, the samples it missed (late join, link outage); samples that could not be
        recovered (cache too small) are counted as ``rx_missed.<name>``.  It delivers in order:
        while it recovers a gap, the samples after it wait (for as long as its query takes).
        ``fill=True``: live first, for telemetry whose observers want the newest sample now
        (the mission's view of fc/state and slam/pose): a plain subscriber delivers
        every sample as it comes, and the holes in a publisher's sequence numbers are fetched
        from its cache in the background and delivered late (:class:`Refill`)."""
        label = name or Keys.area_name(key)
        kinds = (types,) if isinstance(types, type) else tuple(types)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            k = str(sample.key_expr)
            try:
                msg = m.decode(sample.payload.to_bytes(), kinds)
            except m.MessageError as exc:
                self.count(f"rx_invalid.{label}")
                self.rlog(logging.WARNING, f"invalid.{label}", "rejected message", key=k, reason=str(exc))
                return
            self.count(f"rx.{label}")
            self._call(callback, label, msg, k)

        if fill:
            refill = Refill(self, key, label, on_sample)
            sub = self.session.declare_subscriber(key, refill.on_live)
            self._entities.append(sub)
        elif recover:
            refill = Refill(self, key, label, on_sample)
            sub = zext.declare_advanced_subscriber(
                self.session, key, refill.on_sample,
                history=zext.HistoryConfig(detect_late_publishers=True),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
                subscriber_detection=True)
            self._entities.append(sub)
            self._entities.append(sub.sample_miss_listener(refill.on_miss))
        else:
            sub = self.session.declare_subscriber(key, on_sample)
            self._entities.append(sub)
        return sub

    def _spawn(self, target: Callable[[], None], name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(t)
        t.start()

    def _call(self, fn: Callable[..., Any], label: str, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:  # a handler bug must not kill the subscription silently
            self.count(f"handler_error.{label}")
            self.rlog(logging.ERROR, f"handler.{label}", "handler failed", error=repr(exc))
            self.log.debug("handler traceback", exc_info=True)
            return None

    # ------------------------------------------------------------------ query
    def query(self, key: str, request: m.Message | None, reply_types: type[M] | Iterable[type[m.Message]],
              timeout_s: float = 5.0, *, every_reply: bool = False) -> list[M]:
        """Send a query, return the valid decoded replies (invalid ones are counted and logged).
        ``every_reply``: no consolidation, so a queryable that answers in several samples on
        the same key (a large map) gets all of them through, in order."""
        kinds = (reply_types,) if isinstance(reply_types, type) else tuple(reply_types)
        kw: dict[str, Any] = {"timeout": timeout_s, "priority": CONTROL}
        if every_reply:
            kw["consolidation"] = zenoh.ConsolidationMode.NONE
        if request is not None:
            kw["payload"] = request.encode()
        out: list[M] = []
        for reply in self.session.get(key, **kw):
            if reply.ok is None:
                self.count("query_error")
                self.log.warning("query error reply key=%s err=%s", key,
                                 _err_text(reply.err))
                continue
            try:
                out.append(m.decode(reply.ok.payload.to_bytes(), kinds))
            except m.MessageError as exc:
                self.count("rx_invalid.reply")
                self.rlog(logging.WARNING, "invalid.reply", "rejected reply", key=key, reason=str(exc))
        return out

    def queryable(self, key: str, request_types: type[M] | Iterable[type[m.Message]] | None,
                  handler: Callable[[M | None], m.Message | Sequence[m.Message] | None], *,
                  name: str = "query", workers: int = 1) -> Any:
        """Serve ``key``: ``handler(request)`` returns the reply message, or a list of them
        (several samples, e.g. a large map in parts; the querier needs ``every_reply``), or
        None (no reply).
        Requests are decoded and validated; invalid ones get an error reply with the reason.
        Handlers run on ``workers`` threads, never on Zenoh's callback thread: with one, one at
        a time; with more, a slow request (a takeoff waiting for altitude) does not hold back
        the next one (a land) -- the handler must then be thread-safe."""
        kinds = None if request_types is None else (
            (request_types,) if isinstance(request_types, type) else tuple(request_types))
        # Zenoh's callback only queues the query; workers take it from a Python queue they can
        # leave on close (a worker blocked in a Zenoh channel's recv() cannot be woken: undeclare
        # then fails with "Already borrowed" and shutdown hangs).
        inbox: queue.Queue[Any] = queue.Queue(maxsize=256)

        def on_query(q: Any) -> None:
            try:
                inbox.put_nowait(q)
            except queue.Full:
                self.count(f"query_overflow.{name}")
                q.reply_err(b"busy: too many queries waiting")
                q.drop()

        qable = self.session.declare_queryable(key, on_query)
        self._entities.append(qable)

        def worker() -> None:
            while not self._closing.is_set():
                try:
                    q = inbox.get(timeout=0.2)
                except queue.Empty:
                    continue
                self._serve(q, key, kinds, handler, name)

        for i in range(max(1, int(workers))):
            t = threading.Thread(target=worker, name=f"queryable:{name}:{i}", daemon=True)
            t.start()
            self._threads.append(t)
        return qable

    def _serve(self, q: Any, key: str, kinds: tuple | None, handler: Callable, name: str) -> None:
        request = None
        try:
            if kinds is not None:
                if q.payload is None:
                    raise m.MessageError("query carries no payload")
                request = m.decode(q.payload.to_bytes(), kinds)
        except m.MessageError as exc:
            self.count(f"rx_invalid.{name}")
            self.rlog(logging.WARNING, f"invalid.{name}", "rejected query", key=key, reason=str(exc))
            q.reply_err(f"invalid request: {exc}".encode())
            q.drop()
            return
        reply = self._call(handler, name, request)
        try:
            for r in ([] if reply is None else [reply] if isinstance(reply, m.Message) else reply):
                q.reply(key, r.encode())
        except m.MessageError as exc:
            self.count(f"handler_error.{name}")
            self.log.error("reply does not encode: %s", exc)
            q.reply_err(f"internal error: {exc}".encode())
        finally:
            q.drop()

    # ------------------------------------------------------------------ liveliness
    def token(self, key: str) -> Any:
        tok = self.session.liveliness().declare_token(key)
        self._entities.append(tok)
        return tok

    def alive(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens currently alive under ``key_expr``."""
        return sorted({str(r.ok.key_expr) for r in
                       self.session.liveliness().get(key_expr, timeout=timeout_s) if r.ok is not None})

    def watch_alive(self, key_expr: str, on_change: Callable[[str, bool], None],
                    history: bool = True) -> Any:
        """``on_change(key, alive)`` on every token appearing (True) or vanishing (False)."""
        def cb(sample: zenoh.Sample) -> None:
            self._call(on_change, "liveliness", str(sample.key_expr),
                       sample.kind == zenoh.SampleKind.PUT)
        sub = self.session.liveliness().declare_subscriber(key_expr, cb, history=history)
        self._entities.append(sub)
        return sub


class Refill:
    """A recovering subscriber's second chance: what Zenoh's advanced subscriber gave up on is
    fetched again from the publisher's cache.

    The advanced subscriber recovers a gap with one query of the publisher's cache (on a
    heartbeat that shows it behind).  When a flapping link closes the transport that query
    travels on, the query ends unanswered; Zenoh's subscriber then delivers what it holds and
    reports the gap as missed, without asking again (zenoh-ext 1.x, advanced_subscriber.rs:
    one pending query per source, finalised without replies).  Those samples are usually still
    in the cache (fc/state keeps 60 s).

    Zenoh delivers a source's samples in sequence order, so a sequence number below the
    highest delivered one that never came is one it gave up on: a *hole*.  The sequence
    numbers delivered are tracked per source (a watermark and the set above it); on each miss
    report (which reaches Python on a thread of its own, in no fixed order with the samples)
    the holes are asked for again by their sequence numbers, ``REFILL_ATTEMPTS`` times
    ``REFILL_RETRY_S`` apart, on a thread of its own.  What comes back is delivered late, after
    newer samples (counted ``rx_refilled.<name>``); what never comes back is counted
    ``rx_missed.<name>`` and logged as lost for good."""

    def __init__(self, bus: Bus, key: str, label: str, deliver: Callable[[zenoh.Sample], None]):
        self.bus, self.key, self.label, self.deliver = bus, key, label, deliver
        self._lock = threading.Lock()
        self._base: dict[str, int] = {}            # source -> every sn up to this one is settled
        self._above: dict[str, set[int]] = {}      # source -> sns delivered above the watermark
        self._sources: dict[str, Any] = {}         # source -> its EntityGlobalId
        self._wake: queue.Queue[str] = queue.Queue()
        self._worker = False

    def on_sample(self, sample: zenoh.Sample) -> None:
        info = sample.source_info
        if info is not None:
            with self._lock:
                self._settle(str(info.source_id), int(info.source_sn), info.source_id)
        self.deliver(sample)

    def on_live(self, sample: zenoh.Sample) -> None:
        """A plain subscriber's sample (``Bus.subscribe(..., fill=True)``): delivered at once; a
        jump in its publisher's sequence numbers wakes the refill of the holes it leaves."""
        info = sample.source_info
        jumped = False
        if info is not None:
            src, sn = str(info.source_id), int(info.source_sn)
            with self._lock:
                # a new hole: past the watermark and past everything delivered above it
                jumped = src in self._base and sn > max(self._above[src], default=self._base[src]) + 1
                self._settle(src, sn, info.source_id)
        self.deliver(sample)
        if jumped:
            self._ask(src)

    def _settle(self, src: str, sn: int, source: Any = None) -> None:
        """``sn`` of ``src`` is delivered (or given up): advance the watermark (lock held)."""
        if src not in self._base:
            self._base[src], self._above[src], self._sources[src] = sn, set(), source
            return
        above = self._above[src]
        if sn == self._base[src] + 1:
            self._base[src] = sn
            while self._base[src] + 1 in above:
                above.discard(self._base[src] + 1)
                self._base[src] += 1
        elif sn > self._base[src]:
            above.add(sn)

    def holes(self, src: str) -> list[int]:
        """Sequence numbers of ``src`` below the highest delivered that never came.  Only the
        worker asks for them, one source at a time, and settles them before it asks again."""
        with self._lock:
            above = self._above.get(src)
            if not above:
                return []
            return [s for s in range(self._base[src] + 1, max(above)) if s not in above]

    def on_miss(self, miss: Any) -> None:
        src = str(miss.source)
        with self._lock:
            known = src in self._base
        if known:
            self._ask(src)
        else:                                       # nothing seen from it: no sequence to ask for
            self.lost(int(miss.nb))

    def _ask(self, src: str) -> None:
        """Have the worker (started on first need) look for ``src``'s holes."""
        with self._lock:
            start, self._worker = not self._worker, True
        if start:
            self.bus._spawn(self._run, f"refill-{self.label}")
        self._wake.put(src)

    def lost(self, nb: int) -> None:
        self.bus.count(f"rx_missed.{self.label}", nb)
        self.bus.rlog(logging.WARNING, f"miss.{self.label}", "samples lost for good", key=self.key, count=nb)

    def selector(self, source: Any, first: int, last: int) -> str:
        """The cache queryable of one publisher (``<key>/@adv/pub/<zid>/<eid>/_``), for sequence
        numbers ``first..last`` (inclusive)."""
        return f"{self.key}/@adv/*/{source.zid}/{source.eid}/**?_sn={first}..{last}"

    def _run(self) -> None:
        closing = self.bus._closing
        while not closing.is_set():
            try:
                src = self._wake.get(timeout=0.5)
            except queue.Empty:
                continue
            if closing.wait(0.1):                   # let the samples after the gap come in
                continue
            wanted = set(self.holes(src))
            if not wanted:
                continue
            with self._lock:
                source = self._sources[src]
            n = len(wanted)
            for attempt in range(REFILL_ATTEMPTS):
                if attempt and closing.wait(REFILL_RETRY_S):
                    return
                try:
                    replies = self.bus.session.get(
                        self.selector(source, min(wanted), max(wanted)), timeout=REFILL_TIMEOUT_S,
                        priority=CONTROL, accept_replies=zenoh.ReplyKeyExpr.ANY,
                        consolidation=zenoh.ConsolidationMode.NONE)
                    for reply in replies:
                        s = reply.ok
                        if s is None or s.source_info is None or int(s.source_info.source_sn) not in wanted:
                            continue
                        wanted.discard(int(s.source_info.source_sn))
                        self.bus.count(f"rx_refilled.{self.label}")
                        self.on_sample(s)
                except Exception as exc:  # noqa: BLE001 - a closing session, a transport gone
                    if closing.is_set():
                        return
                    self.bus.rlog(logging.DEBUG, f"refill.{self.label}", "refill query failed", error=repr(exc))
                if not wanted:
                    break
            with self._lock:
                for sn in sorted(wanted):              # given up: settled all the same
                    self._settle(src, sn)
            if wanted:
                self.lost(len(wanted))
            else:
                self.bus.rlog(logging.INFO, f"refilled.{self.label}", "missed samples recovered from the cache",
                              key=self.key, count=n)


def _err_text(err: Any) -> str:
    try:
        return err.payload.to_bytes().decode(errors="replace")
    except Exception:
        return repr(err)


class Publisher(Generic[M]):
    """A declared publisher bound to one message type."""

    def __init__(self, bus: Bus, pub: Any, key: str, msg_type: type[m.Message]):
        self.bus, self._pub, self.key, self.type = bus, pub, key, msg_type
        self.label = key.rsplit("/", 2)[-2] + "/" + key.rsplit("/", 1)[-1]

    def put(self, msg: m.Message) -> bool:
        """Encode and publish.  A message that fails validation is not sent: counted, logged,
        False returned (the producer has a bug; the consumers are protected)."""
        if not isinstance(msg, self.type):
            raise TypeError(f"{self.key} carries {self.type.__name__}, not {type(msg).__name__}")
        try:
            data = msg.encode()
        except m.MessageError as exc:
            self.bus.count(f"tx_invalid.{self.label}")
            self.bus.rlog(logging.ERROR, f"txinvalid.{self.label}", "refused to publish", key=self.key,
                          reason=str(exc))
            return False
        self._pub.put(data)
        self.bus.count(f"tx.{self.label}")
        return True

