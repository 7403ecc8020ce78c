"""Structured logging for services: one line per record, ``key=value`` fields, and a
rate limiter so a flood of bad messages costs one line per interval, not one per message."""

from __future__ import annotations

import logging
import os
import sys
import threading
import time

_FMT = "%(asctime)s.%(msecs)03d %(levelname)-5s %(name)s: %(message)s"


def setup(service: str, level: str | int | None = None) -> logging.Logger:
    """Configure the root logger once per process (stderr) and return the service's logger."""
    level = level or os.environ.get("ZENAV_LOG", "INFO")
    root = logging.getLogger()
    if not getattr(root, "_zenav", False):
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter(_FMT, "%H:%M:%S"))
        root.handlers[:] = [h]
        root._zenav = True  # type: ignore[attr-defined]
    root.setLevel(level if isinstance(level, int) else str(level).upper())
    return logging.getLogger(f"zenav.{service}")


def kv(msg: str, **fields: object) -> str:
    """``kv("scan dropped", reason="nan")`` -> ``scan dropped reason=nan``."""
    if not fields:
        return msg
    return msg + " " + " ".join(f"{k}={v!r}" if isinstance(v, str) and " " in v else f"{k}={v}"
                                for k, v in fields.items())


class RateLimited:
    """Log at most one record per ``interval_s`` per topic; say how many were suppressed."""

    def __init__(self, log: logging.Logger, interval_s: float = 2.0):
        self.log, self.interval = log, interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, level: int, topic: str, msg: str, **fields: object) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(topic, -1e9) < self.interval:
                self._suppressed[topic] = self._suppressed.get(topic, 0) + 1
                return
            self._last[topic] = now
            n = self._suppressed.pop(topic, 0)
        if n:
            fields["suppressed"] = n
        self.log.log(level, kv(msg, **fields))
