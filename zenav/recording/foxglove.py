"""zenav samples to an MCAP file that Foxglove opens as it is (pure core: bytes in, a file out,
no Zenoh).

The samples are decoded (and validated) and converted by :class:`zenav.foxglove.Converter`,
the converter the live ``zenav foxglove`` server uses, and written by the foxglove-sdk's MCAP
writer: Foxglove schemas (``foxglove.LaserScan``, ``foxglove.Grid``, ...) in protobuf with
their descriptors embedded, JSON channels with their JSON Schema.  Log time and publish time
are the messages' own stamps.  ``zenav export FILE --foxglove OUT`` converts a recording
(:func:`export`); ``zenav record --foxglove`` writes this form live, through
:class:`FoxgloveMcapWriter` (the same interface as :class:`~zenav.recording.mcapio.McapRecorder`,
so the live recorder drives either).

A payload that is not a valid zenav message is counted (``invalid``) and skipped; so is one the
converter cannot convert (its counters); neither stops the file.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from zenav import __version__ as ZENAV_VERSION  # noqa: N812
from zenav import messages as m
from zenav.foxglove import Channels, Converter
from zenav.recording.mcapio import COMPRESSION, FLUSH_PERIOD_S, PeriodicFlush, Record, WriterStats

_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


class FoxgloveMcapWriter(PeriodicFlush):
    """Converts zenav samples and appends them to a Foxglove MCAP file.  Not thread-safe: one
    writer thread owns it.  ``converter`` defaults to one that merges map gaps (a file
    cannot ask for the full map)."""

    def __init__(self, out: str | Path, *, flush_period_s: float = FLUSH_PERIOD_S,
                 compression: str = COMPRESSION, clock: Callable[[], float] = time.monotonic,
                 metadata: dict[str, str] | None = None, converter: Converter | None = None,
                 log: logging.Logger | None = None):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r} is not zstd, lz4 or none")
        if flush_period_s <= 0:
            raise ValueError("flush_period_s must be > 0")
        self.path = Path(out)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.log = log or logging.getLogger("zenav.foxglove")
        self.errors: dict[str, str] = {}
        self.conv = converter or Converter(merge_map_gaps=True, on_error=self._error)
        self.context = foxglove.Context()
        self.channels = Channels(self.context, on_error=self._error)
        self._w = foxglove.open_mcap(self.path, allow_overwrite=True, context=self.context,
                                     writer_options=MCAPWriteOptions(compression=_COMPRESSION[compression]))
        self._w.write_metadata("zenav", {"version": ZENAV_VERSION, "form": "foxglove", **(metadata or {})})
        self.stats = WriterStats()
        self.invalid = 0
        self._clock, self._period = clock, flush_period_s
        self._last_flush = clock()
        self._closed = False

    def _error(self, what: str, why: str) -> None:
        if what not in self.errors:                # the first reason of each kind, logged once
            self.errors[what] = why
            self.log.warning("foxglove: cannot convert %s: %s", what, why)

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None, type_name: str | None = None) -> None:
        """Convert one sample (``log_time_ns``: its arrival, used when it has no stamp)."""
        if self._closed:
            raise RuntimeError("writer is closed")
        del type_name                                # the payload says its type
        self.stats.messages += 1
        self.stats.bytes += len(payload)
        self.stats.per_key[key] = self.stats.per_key.get(key, 0) + 1
        try:
            msg = m.decode_any(payload)
        except m.MessageError as exc:
            self.invalid += 1
            self._error(f"payload on {key}", str(exc))
            return
        self._log(self.conv.convert(key, msg, log_time_ns if log_time_ns is not None else time.time_ns()))
        self.maybe_flush()

    def _log(self, outs: Iterable[Any]) -> None:
        for o in outs:
            self.channels.log(o)

    def close(self) -> None:
        """Write what the converter still holds (the last map and trajectory), then the
        summary and footer; idempotent."""
        if self._closed:
            return
        self._log(self.conv.finish())
        self.stats.channels = len(self.channels)
        self._w.close()
        self._closed = True

    def __enter__(self) -> FoxgloveMcapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class ExportResult:
    messages: int            # zenav samples read
    invalid: int             # not valid zenav messages
    outputs: int             # Foxglove messages written
    channels: int
    seconds: float
    bytes: int               # the file's size
    counters: dict[str, int]


def export(records: Iterable[Record], out: str | Path, *, compression: str = COMPRESSION) -> ExportResult:
    """A recording's samples (:func:`~zenav.recording.mcapio.read_records`) as a Foxglove MCAP."""
    t0 = time.perf_counter()
    with FoxgloveMcapWriter(out, compression=compression, flush_period_s=1e9) as w:
        for r in records:
            w.write(r.key, r.payload, r.log_time_ns)
    counters = dict(w.conv.counters) | {f"channels.{k}": v for k, v in w.channels.counters.items()}
    return ExportResult(messages=w.stats.messages, invalid=w.invalid, outputs=w.channels.counters["logged"],
                        channels=w.stats.channels, seconds=time.perf_counter() - t0,
                        bytes=Path(out).stat().st_size, counters=counters)
