"""Evidence of a stalled router, taken while it is stalled.

A router that stops routing what its clients send (its receive threads blocked: the case of
the dead links' SO_LINGER close in docs/zenoh.md, found this way) shows nothing in its logs.
:class:`StallWatch` listens to a steady stream on the router (``sim/truth``, 20 Hz) and, when
the stream falls silent for ``silent_s`` while the router process lives, has ``gdb`` print
every thread's native stack into a file (Zenoh's Rust frames are named in its wheel), once
per silence.  gdb holds the router for the second or two it takes: only on a silence that is
a fault already.  It only times the samples' arrival, and never reads them.

:func:`digest` turns such a dump into one line per busy thread (idle Tokio workers parked in
``epoll_wait`` or on their condition variable are left out), for a test's failure message.
"""

from __future__ import annotations

import logging
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("zenav.stallwatch")

#: frames that only say a thread is waiting for work
IDLE_FRAMES = ("epoll_wait", "park_condvar", "park_timeout", "Driver>::turn", "Inner>::park", "do_select",
               "__select", "clock_nanosleep", "blas_thread_server", "PyThread_acquire_lock_timed")
#: an idle thread of Tokio's blocking pool: its run loop just under the wait
IDLE_POOL = "blocking::pool::Inner>::run"
#: frames that say nothing about what the thread is doing
NOISE_FRAMES = ("syscall", "__futex", "futex_wait", "core::ops::function", "std::sys::", "start_thread",
                "clone3", "LocalKey", "enter_runtime", "BlockingTask", "Harness<",
                "Core<", "task::core", "task::harness", "scheduler::multi_thread::worker::run")

_THREAD = re.compile(r'^Thread \d+ \(Thread 0x[0-9a-f]+ \(LWP \d+\) "([^"]*)"\):')
_FRAME = re.compile(r"^#\d+\s+(?:0x[0-9a-f]+ in )?(.+?)(?: \(.*\))?(?: from .*| at .*)?$")
_HASH = re.compile(r"\[[0-9a-f]{16}\]")


def native_stacks(pid: int, timeout_s: float = 30.0) -> str | None:
    """Every thread's native stack of process ``pid``, as gdb prints it; None without gdb."""
    gdb = shutil.which("gdb")
    if gdb is None:
        return None
    try:
        r = subprocess.run([gdb, "-p", str(pid), "-batch", "-nx", "-ex", "set pagination off",
                            "-ex", "thread apply all bt 40"],
                           capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"gdb failed: {exc!r}"
    return r.stdout + (f"\n[gdb stderr]\n{r.stderr[-2000:]}" if r.returncode else "")


def _strip_generics(text: str) -> str:
    out, depth = [], 0
    for ch in text:
        if ch == "<":
            depth += 1
        elif ch == ">":
            depth = max(0, depth - 1)
        elif depth == 0:
            out.append(ch)
    return re.sub(r":{3,}", "::", "".join(out))


def _name(frame: str) -> str:
    """A frame's function without crate hashes and generic arguments; a method keeps the last
    segment of its type (``<a::b::Type<T> as Trait>::method`` -> ``Type::method``)."""
    f = _HASH.sub("", frame).strip()
    head = ""
    if f.startswith("<"):
        depth = 0
        for i, ch in enumerate(f):
            depth += (ch == "<") - (ch == ">")
            if depth == 0:
                inner, f = f[1:i], f[i + 1:]
                head = _strip_generics(inner.split(" as ")[0]).rsplit("::", 1)[-1]
                break
    name = (head + _strip_generics(f)).strip(" :") or frame
    return name if len(name) <= 80 else name[:77] + "..."


def digest(dump: str, frames: int = 4) -> list[str]:
    """One line per thread that is not idle: ``name: innermost <- ... `` (``frames`` of its
    telling frames).  A thread whose top frames are a parked worker's is idle."""
    threads: list[tuple[str, list[str]]] = []
    for line in dump.splitlines():
        m = _THREAD.match(line)
        if m:
            threads.append((m.group(1), []))
            continue
        f = _FRAME.match(line)
        if f and threads:
            threads[-1][1].append(f.group(1))
    out = []
    for name, stack in threads:
        if any(i in fr for fr in stack[:8] for i in IDLE_FRAMES) or any(IDLE_POOL in fr for fr in stack[:3]):
            continue
        telling = [_name(fr) for fr in stack if not any(n in fr for n in NOISE_FRAMES)]
        if telling:
            out.append(f"{name}: " + " <- ".join(telling[:frames]))
    return out


class StallWatch:
    """Watch ``key`` on ``bus``; while ``active()``, a silence longer than ``silent_s`` (after
    at least ``min_samples`` samples) dumps the stacks of ``pid_of()`` into ``out_dir``, once
    per silence.  :attr:`stalls` lists what was taken: ``{"t": wall time, "silent_s", "file",
    "digest"}``."""

    def __init__(self, bus: Any, key: str, pid_of: Callable[[], int | None], out_dir: Path, *,
                 active: Callable[[], bool] = lambda: True, name: str = "router",
                 silent_s: float = 1.5, min_samples: int = 100,
                 stacks: Callable[[int], str | None] = native_stacks):
        self.pid_of, self.out_dir, self.name, self.active = pid_of, Path(out_dir), name, active
        self.silent_s, self.min_samples, self.stacks = silent_s, min_samples, stacks
        self.stalls: list[dict[str, Any]] = []
        self._last: float | None = None
        self._n = 0
        self._stop = threading.Event()
        bus.session.declare_subscriber(key, self._on_sample)
        self._thread = threading.Thread(target=self._run, name="stallwatch", daemon=True)
        self._thread.start()

    def _on_sample(self, _sample: Any) -> None:
        self._last = time.monotonic()
        self._n += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=60)

    def _run(self) -> None:
        taken = False
        while not self._stop.wait(0.1):
            last = self._last
            if last is None or self._n < self.min_samples:
                continue
            silent = time.monotonic() - last
            if silent < self.silent_s:
                taken = False
                continue
            pid = self.pid_of()
            if taken or pid is None or not self.active():
                continue
            taken = True
            self._take(pid, silent)

    def _take(self, pid: int, silent: float) -> None:
        t = time.time()
        dump = self.stacks(pid)
        f = self.out_dir / f"{self.name}-stall-{time.strftime('%H%M%S', time.localtime(t))}.txt"
        self.out_dir.mkdir(parents=True, exist_ok=True)
        f.write_text(f"{self.name} pid {pid}: silent {silent:.2f} s\n" + (dump or "(gdb not found)\n"))
        lines = digest(dump) if dump else ["gdb not found: no stacks"]
        self.stalls.append({"t": t, "silent_s": round(silent, 2), "file": str(f), "digest": lines})
        log.warning("%s silent %.1f s: stacks in %s", self.name, silent, f)
