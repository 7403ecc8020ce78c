"""A TCP fault proxy for the router-to-router link.

The onboard router connects to the proxy instead of the ground router; the proxy forwards
to the ground router and applies a fault mode to everything in between:

    pass        forward unchanged
    blackhole   nothing crosses, silently, as with a dead radio: the proxy stops reading and
                accepting.  TCP never delivers a stream with holes, so what is in flight is
                either delivered when the link returns (an outage shorter than Zenoh's lease,
                as TCP retransmission would) or discarded with the connection Zenoh closes
                when the lease expires; new connections wait, like unanswered SYNs
    reset       close every connection with a TCP RST and refuse new ones while active
    delay       forward after ``delay_ms`` (+ uniform ``jitter_ms``), order preserved
    bandwidth   forward at most ``rate_bps`` bytes per second per direction (token bucket);
                combinable with delay (mode "degraded").  The connections share the rate
                in turn, and each holds at most ``queue_s`` of it (default
                :data:`FLOW_QUEUE_S`) before the proxy stops reading from its sender: a
                slow radio behind a router with a queue per flow (fq_codel, as Linux and
                most Wi-Fi drivers run), where a sender that outruns the link is pushed
                back by TCP instead of filling an endless buffer

A schedule is a list of steps ``{"mode": ..., "duration_s": ..., params}``; ``flap`` expands
to ``count`` x (blackhole ``down_s``, pass ``up_s``).  Every transition is logged with a
timestamp and kept in :attr:`FaultProxy.transitions`.

One thread, non-blocking sockets, ``selectors``: no per-connection threads, so the proxy's
own scheduling adds well under a millisecond in pass mode.
"""

from __future__ import annotations

import heapq
import json
import logging
import random
import selectors
import socket
import struct
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("zenav.faultproxy")

MODES = ("pass", "blackhole", "reset", "delay", "bandwidth", "degraded")
_CHUNK = 65536
#: seconds of the link's rate one flow (one direction of one connection) may queue in the
#: bandwidth and degraded modes before its sender is pushed back
FLOW_QUEUE_S = 0.25


@dataclass(frozen=True)
class Fault:
    mode: str = "pass"
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    rate_bps: float = 0.0            # bytes per second; 0 = unlimited
    queue_s: float = FLOW_QUEUE_S    # per flow, when rate-limited: seconds of rate queued at most

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"fault mode {self.mode!r} is not one of {', '.join(MODES)}")
        if self.delay_ms < 0 or self.jitter_ms < 0 or self.rate_bps < 0:
            raise ValueError("delay_ms, jitter_ms and rate_bps must be >= 0")
        if not self.queue_s > 0:
            raise ValueError("queue_s must be > 0")
        if self.mode == "bandwidth" and self.rate_bps <= 0:
            raise ValueError("bandwidth mode needs rate_bps > 0")

    def describe(self) -> str:
        extra = []
        if self.delay_ms or self.jitter_ms:
            extra.append(f"delay {self.delay_ms:g}±{self.jitter_ms:g} ms")
        if self.rate_bps:
            extra.append(f"cap {self.rate_bps / 1000:g} kB/s")
        return self.mode + (f" ({', '.join(extra)})" if extra else "")

    @property
    def flow_limit(self) -> float:
        """Bytes one flow may hold before the proxy stops reading its sender (inf: no limit)."""
        if self.rate_bps > 0 and self.mode in ("bandwidth", "degraded"):
            return max(self.rate_bps * self.queue_s, float(_CHUNK // 4))
        return float("inf")


@dataclass(frozen=True)
class Step:
    fault: Fault
    duration_s: float | None         # None: until the end (last step)


def parse_schedule(steps: list[dict[str, Any]]) -> list[Step]:
    """``[{"mode": "pass", "duration_s": 20}, {"mode": "flap", "count": 10, "down_s": 1,
    "up_s": 1}, {"mode": "degraded", "delay_ms": 300, "rate_bps": 50000, "duration_s": 30}]``"""
    out: list[Step] = []
    for i, s in enumerate(steps):
        s = dict(s)
        mode = s.pop("mode", None)
        if mode == "flap":
            n, down, up = int(s.get("count", 10)), float(s.get("down_s", 1.0)), float(s.get("up_s", 1.0))
            for _ in range(n):
                out += [Step(Fault("blackhole"), down), Step(Fault("pass"), up)]
            continue
        dur = s.pop("duration_s", None)
        if dur is None and i != len(steps) - 1:
            raise ValueError(f"schedule step {i} ({mode}) needs duration_s (only the last may omit it)")
        try:
            out.append(Step(Fault(mode=mode, **s), None if dur is None else float(dur)))
        except TypeError as exc:
            raise ValueError(f"schedule step {i}: {exc}") from None
    return out


def load_schedule(path: str | Path) -> list[Step]:
    """A schedule file: JSON (a list, or ``{"schedule": [...]}``) or TOML (``[[schedule]]``)."""
    p = Path(path)
    data = tomllib.loads(p.read_text()) if p.suffix == ".toml" else json.loads(p.read_text())
    if isinstance(data, dict):
        data = data.get("schedule", [])
    return parse_schedule(data)


class _Pipe:
    """One direction of one proxied connection."""

    def __init__(self, src: socket.socket, dst: socket.socket, name: str):
        self.src, self.dst, self.name = src, dst, name
        self.queue: list[tuple[float, int, bytes]] = []   # (due, order, data) heap
        self.pending = b""                                 # due data the socket did not take
        self.order = 0
        self.last_due = 0.0
        self.nbytes = 0                                    # queued + pending
        self.paused = False                                # not read: its queue is full


@dataclass
class _Conn:
    client: socket.socket
    server: socket.socket
    up: _Pipe = field(init=False)
    down: _Pipe = field(init=False)

    def __post_init__(self) -> None:
        self.up = _Pipe(self.client, self.server, "up")
        self.down = _Pipe(self.server, self.client, "down")


class _Bucket:
    def __init__(self) -> None:
        self.tokens = 0.0
        self.t = time.monotonic()

    def take(self, rate: float, want: int) -> int:
        now = time.monotonic()
        self.tokens = min(self.tokens + (now - self.t) * rate, max(rate * 0.1, 1500.0))
        self.t = now
        n = int(min(want, self.tokens))
        self.tokens -= n
        return n


class FaultProxy:
    """``FaultProxy(listen=("127.0.0.1", 0), target=("127.0.0.1", 7448)).start()``.

    ``recv_buffer``: the receive buffer (bytes) of the side the proxied client connects to.
    Loopback's own grows to megabytes, so a blackhole takes seconds of traffic before the
    sender's socket holds data it cannot send; a radio's buffers, or a peer that is gone, leave
    unsent data at once.  A small buffer is that case (tests/chaos/test_chaos_proxy.py)."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], *, seed: int = 0,
                 on_transition: Callable[[dict], None] | None = None, recv_buffer: int | None = None):
        self.target = target
        self.lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if recv_buffer is not None:           # accepted connections inherit it
            self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(recv_buffer))
        self.lsock.bind(listen)
        self.lsock.listen(16)
        self.lsock.setblocking(False)
        self.port = self.lsock.getsockname()[1]
        self.fault = Fault("pass")
        self.transitions: list[dict] = []
        self.on_transition = on_transition
        self.stats = {"accepted": 0, "reset": 0, "bytes_up": 0, "bytes_down": 0}
        self._rng = random.Random(seed)
        self._conns: list[_Conn] = []
        self._buckets = {"up": _Bucket(), "down": _Bucket()}
        self._sel = selectors.DefaultSelector()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._schedule_thread: threading.Thread | None = None
        self._record("pass", "start")

    # ------------------------------------------------------------------ control
    def start(self) -> FaultProxy:
        self._thread = threading.Thread(target=self._loop, name="faultproxy", daemon=True)
        self._thread.start()
        log.info("fault proxy 127.0.0.1:%d -> %s:%d", self.port, *self.target)
        return self

    def set(self, fault: Fault | str, **params: Any) -> None:
        f = fault if isinstance(fault, Fault) else Fault(fault, **params)
        with self._lock:
            self.fault = f
            if f.mode == "reset":
                for c in list(self._conns):
                    self._close(c, rst=True)
        self._record(f.describe(), "set")

    def run_schedule(self, steps: list[Step], *, block: bool = False) -> threading.Thread:
        def go() -> None:
            for st in steps:
                if self._stop.is_set():
                    return
                self.set(st.fault)
                if st.duration_s is None:
                    return
                if self._stop.wait(st.duration_s):
                    return
            self.set(Fault("pass"))

        t = threading.Thread(target=go, name="faultproxy-schedule", daemon=True)
        t.start()
        self._schedule_thread = t
        if block:
            t.join()
        return t

    def close(self) -> None:
        self._stop.set()
        for t in (self._thread, self._schedule_thread):   # a schedule stops at its next step
            if t is not None:
                t.join(timeout=2.0)
        with self._lock:
            for c in list(self._conns):
                self._close(c)
        self.lsock.close()
        self._sel.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _record(self, what: str, why: str) -> None:
        ev = {"t": time.time(), "mode": what, "via": why}
        self.transitions.append(ev)
        log.info("fault proxy :%d -> %s", self.port, what)
        if self.on_transition:
            self.on_transition(ev)

    # ------------------------------------------------------------------ loop
    def _loop(self) -> None:
        self._sel.register(self.lsock, selectors.EVENT_READ, None)
        while not self._stop.is_set():
            if self.fault.mode == "blackhole":
                self._stop.wait(0.01)
                continue
            timeout = self._next_due_in()
            for key, _ in self._sel.select(timeout):
                if key.data is None:
                    self._accept()
                else:
                    conn, pipe = key.data
                    self._read(conn, pipe)
            self._flush_all()

    def _next_due_in(self) -> float:
        with self._lock:
            dues = [p.queue[0][0] for c in self._conns for p in (c.up, c.down) if p.queue]
            busy = any(p.pending for c in self._conns for p in (c.up, c.down))
        if busy:
            return 0.002
        if not dues:
            return 0.05
        return max(0.0, min(0.05, min(dues) - time.monotonic()))

    def _accept(self) -> None:
        try:
            cs, _ = self.lsock.accept()
        except BlockingIOError:
            return
        with self._lock:
            mode = self.fault.mode
        if mode == "reset":
            self._rst(cs)
            self.stats["reset"] += 1
            return
        try:
            ss = socket.create_connection(self.target, timeout=2.0)
        except OSError as exc:
            log.warning("fault proxy: target %s:%d unreachable (%s)", *self.target, exc)
            self._rst(cs)
            return
        for s in (cs, ss):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn = _Conn(cs, ss)
        with self._lock:
            self._conns.append(conn)
        self.stats["accepted"] += 1
        self._sel.register(cs, selectors.EVENT_READ, (conn, conn.up))
        self._sel.register(ss, selectors.EVENT_READ, (conn, conn.down))

    def _read(self, conn: _Conn, pipe: _Pipe) -> None:
        room = self.fault.flow_limit - pipe.nbytes
        if room <= 0:
            self._pause(pipe)
            return
        try:
            data = pipe.src.recv(int(min(_CHUNK, room)))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            with self._lock:
                self._close(conn)
            return
        with self._lock:
            f = self.fault
            now = time.monotonic()
            due = now
            if f.mode in ("delay", "degraded"):
                due = now + (f.delay_ms + self._rng.uniform(0, f.jitter_ms)) / 1000.0
            due = max(due, pipe.last_due)         # jitter never reorders a TCP stream
            pipe.last_due = due
            pipe.order += 1
            heapq.heappush(pipe.queue, (due, pipe.order, data))
            pipe.nbytes += len(data)
            if pipe.nbytes >= f.flow_limit:
                self._pause(pipe)

    def _pause(self, pipe: _Pipe) -> None:
        """Stop reading the pipe's sender until its queue drains (TCP pushes the sender back)."""
        if not pipe.paused:
            try:
                self._sel.unregister(pipe.src)
            except (KeyError, ValueError):
                return
            pipe.paused = True

    def _resume(self, conn: _Conn, pipe: _Pipe) -> None:
        if pipe.paused:
            pipe.paused = False
            self._sel.register(pipe.src, selectors.EVENT_READ, (conn, pipe))

    def _flush_all(self) -> None:
        with self._lock:
            f = self.fault
            now = time.monotonic()
            conns = list(self._conns)
            if len(conns) > 1:           # the connections take the shared rate in turn
                self._conns.append(self._conns.pop(0))
            for conn in conns:
                for pipe in (conn.up, conn.down):
                    if not self._flush(pipe, f, now):
                        self._close(conn)
                        break
                    if pipe.paused and pipe.nbytes < f.flow_limit:
                        self._resume(conn, pipe)

    def _flush(self, pipe: _Pipe, f: Fault, now: float) -> bool:
        while pipe.queue and pipe.queue[0][0] <= now:
            pipe.pending += heapq.heappop(pipe.queue)[2]
        if not pipe.pending:
            return True
        data = pipe.pending
        if f.rate_bps > 0 and f.mode in ("bandwidth", "degraded"):
            n = self._buckets[pipe.name].take(f.rate_bps, len(data))
            if n == 0:
                return True
            data = data[:n]
        try:
            sent = pipe.dst.send(data)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        self.stats["bytes_" + pipe.name] += sent
        pipe.pending = pipe.pending[sent:]
        pipe.nbytes -= sent
        return True

    def _close(self, conn: _Conn, rst: bool = False) -> None:
        if conn not in self._conns:
            return
        self._conns.remove(conn)
        for s in (conn.client, conn.server):
            try:
                self._sel.unregister(s)
            except (KeyError, ValueError):
                pass
            if rst:
                self._rst(s)
            else:
                s.close()
        if rst:
            self.stats["reset"] += 1

    @staticmethod
    def _rst(s: socket.socket) -> None:
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except OSError:
            pass
        s.close()

