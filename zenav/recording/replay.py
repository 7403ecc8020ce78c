"""Replay timing (pure core): when to re-publish each recorded sample.

Samples go out in file order (= the order they arrived at the recorder), each at its
original offset from the first sample divided by ``speed`` (``speed=2`` plays twice as fast;
``speed=0`` or ``inf`` as fast as possible).  The publisher is injected, so the same loop
drives Zenoh in ``zenav replay`` and a list in the tests.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from zenav.recording.mcapio import Record


def check_speed(speed: float) -> float:
    """A usable speed factor: > 0 (inf or 0 mean as fast as possible)."""
    try:
        s = float(speed)
    except (TypeError, ValueError):
        raise ValueError(f"speed {speed!r} is not a number") from None
    if math.isnan(s) or s < 0:
        raise ValueError(f"speed {speed!r} must be >= 0 (0: as fast as possible)")
    return math.inf if s == 0 else s


def schedule(records: Iterable[Record], speed: float = 1.0) -> Iterator[tuple[float, Record]]:
    """``(due_s, record)``: seconds after the start of the replay at which to publish.

    Log times that go backwards (wall clock stepped) never make a sample due earlier than the
    one before it, so the order is always the file's."""
    s = check_speed(speed)
    t0: int | None = None
    last = 0.0
    for r in records:
        if t0 is None:
            t0 = r.log_time_ns
        due = 0.0 if math.isinf(s) else max(last, (r.log_time_ns - t0) / 1e9 / s)
        last = due
        yield due, r


@dataclass
class ReplayStats:
    published: int = 0
    failed: int = 0
    late_max_s: float = 0.0
    duration_s: float = 0.0


def replay(records: Iterable[Record], publish: Callable[[Record], None], *, speed: float = 1.0,
           clock: Callable[[], float] = time.monotonic,
           sleep: Callable[[float], object] = time.sleep,
           should_stop: Callable[[], bool] = lambda: False,
           on_progress: Callable[[int], None] | None = None) -> ReplayStats:
    """Publish every record at its due time.  A failing publish is counted, not fatal."""
    st = ReplayStats()
    start = clock()
    for due, rec in schedule(records, speed):
        if should_stop():
            break
        while True:
            wait = due - (clock() - start)
            if wait <= 0:
                break
            sleep(min(wait, 0.1))
            if should_stop():
                st.duration_s = clock() - start
                return st
        st.late_max_s = max(st.late_max_s, (clock() - start) - due)
        try:
            publish(rec)
            st.published += 1
        except Exception:  # one bad sample must not end the replay
            st.failed += 1
        if on_progress is not None:
            on_progress(1)
    st.duration_s = clock() - start
    return st
