"""Recording from a live Zenoh session (shared by ``zenav record`` and the recorder service).

Zenoh's callback only copies the payload bytes into a bounded queue; one writer thread owns
the MCAP file, writes samples in arrival order and flushes on the period even when the bus
is idle.  When the disk cannot keep up, samples beyond the queue bound are dropped and
counted (``dropped``), never blocking Zenoh.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import zenoh

from zenav.recording.mcapio import McapRecorder
from zenav.services.recorder.settings import RecorderSettings


def default_dir() -> Path:
    """Where the recorder service writes when ``out_dir`` is not configured: ``recordings`` in
    :func:`zenav.config.data_dir` (``~/.local/share/zenav/recordings`` by default)."""
    from zenav.config import data_dir
    return data_dir() / "recordings"


def default_path(out_dir: str | Path, vehicle: str, host: str) -> Path:
    """``<out_dir>/<vehicle>-<host>-<UTC time>.mcap``."""
    ts = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(out_dir) / f"{vehicle}-{host}-{ts}.mcap"


class LiveRecorder:
    """Subscribes ``key_expr`` on ``session`` and records every PUT sample to ``writer``."""

    def __init__(self, session: zenoh.Session, key_expr: str, writer: McapRecorder, *,
                 max_queue: int = RecorderSettings.max_queue, log: logging.Logger | None = None):
        if max_queue < 1:
            raise ValueError("max_queue must be >= 1")
        self.writer = writer
        self.log = log or logging.getLogger("zenav.recorder")
        self._q: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(max_queue)
        self.received = 0
        self.dropped = 0
        self.write_errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="recorder-writer", daemon=True)
        self._thread.start()
        self._sub: Any = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            item = (str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
            self.received += 1
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1
        except Exception:  # Zenoh would swallow it; count instead
            self.write_errors += 1

    def _loop(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    break
                self._safe(self.writer.maybe_flush)
                continue
            if item is None:
                break
            key, payload, t_ns = item
            self._safe(self.writer.write, key, payload, t_ns)
        # drain what is left, then close
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                self._safe(self.writer.write, *item)

    def _safe(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # a disk error must not kill the recorder silently
            self.write_errors += 1
            if self.write_errors < 5 or self.write_errors % 1000 == 0:
                self.log.error("recording write failed (%d so far): %r", self.write_errors, exc)

    @property
    def written(self) -> int:
        return self.writer.stats.messages

    def close(self) -> None:
        """Stop subscribing, write what is queued, finish the file."""
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._stop.set()
        try:
            self._q.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._thread.join(timeout=10.0)
        self._safe(self.writer.close)
