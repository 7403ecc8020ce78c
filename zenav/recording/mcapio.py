"""zenav recordings as MCAP files (pure core: bytes in, bytes out, no Zenoh).

Layout of a recording
  * one MCAP channel per (key, message type): topic = the full zenav key, message encoding
    ``msgpack``, metadata ``{"zenav_type": <type>}``; in practice one channel per key
    (``map/grid`` puts only ``GridDelta``; the full map, ``MapTiles``, is a query answer);
  * one schema per message type (JSON Schema of the msgpack map, see :mod:`schemas`);
  * payloads stored byte for byte as they arrived (replay re-publishes them unchanged);
  * ``log_time`` = arrival time (ns, wall clock), ``publish_time`` = the message's own
    ``stamp``, ``sequence`` = per-channel arrival counter.

Crash safety: chunks (zstd) are closed and the file flushed every ``flush_period_s`` seconds
(and when a chunk reaches ``chunk_size`` bytes), so after a kill -9 everything up to the last
flush is on disk.  :func:`read_records` reads such a file (no summary, no footer, a torn last
record) and stops cleanly at the tear, reporting ``truncated``.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgpack
from mcap import records as mr
from mcap.exceptions import McapError
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from zenav import __version__ as ZENAV_VERSION  # noqa: N812
from zenav import messages as m
from zenav.recording.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes, schema_name

PROFILE = "zenav"
UNKNOWN_TYPE = "_unknown"
MAX_RECORD_BYTES = 512 * 1024 * 1024
#: defaults of the writer, which the recorder service's settings take as theirs
FLUSH_PERIOD_S = 0.5
COMPRESSIONS = ("zstd", "lz4", "none")
COMPRESSION = "zstd"


class RecordingError(ValueError):
    """A file that is not a readable zenav MCAP recording."""


_MISSING = object()


def _peek_field(payload: bytes, name: str) -> object:
    """One top-level field of a msgpack map without decoding the rest (``_MISSING`` when the
    payload is not a map or has no such field): only the map header is walked, so a large
    scan or grid is not copied."""
    try:
        up = msgpack.Unpacker(raw=False, max_bin_len=m.MAX_PAYLOAD_BYTES)
        up.feed(payload)
        n = up.read_map_header()
        for _ in range(min(n, 64)):
            if up.unpack() == name:
                return up.unpack()
            up.skip()
    except Exception:  # not msgpack / not a map
        pass
    return _MISSING


def peek_type(payload: bytes) -> str:
    """The ``_t`` of a zenav payload without validating it ("_unknown" if it has none);
    a payload that is not msgpack is still recorded, as unknown."""
    v = _peek_field(payload, "_t")
    return v if isinstance(v, str) and v in m.REGISTRY else UNKNOWN_TYPE


@dataclass(frozen=True)
class Record:
    """One recorded sample."""

    key: str
    type: str            # zenav message type name, or "_unknown"
    log_time_ns: int     # arrival at the recorder
    publish_time_ns: int  # the message's stamp (or log time when it has none)
    sequence: int        # per-channel arrival counter
    payload: bytes       # exactly the bytes that travelled on the bus

    def decode(self) -> m.Message:
        return m.decode_any(self.payload)


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0
    flushes: int = 0
    channels: int = 0
    per_key: dict[str, int] = field(default_factory=dict)


class PeriodicFlush:
    """An MCAP writer that closes its open chunk every ``flush_period_s``, so that a crash
    loses at most that much.  Its subclass sets ``_w`` (a writer with ``flush()``), ``_clock``,
    ``_period``, ``_last_flush``, ``_closed`` and ``stats`` (:class:`WriterStats`)."""

    _w: Any
    _clock: Callable[[], float]
    _period: float
    _last_flush: float
    _closed: bool
    stats: WriterStats

    def maybe_flush(self) -> bool:
        """Flush if the flush period has passed (call it from an idle loop too)."""
        if self._clock() - self._last_flush >= self._period:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (survives kill -9)."""
        if self._closed:
            return
        self._w.flush()
        self._last_flush = self._clock()
        self.stats.flushes += 1


class McapRecorder(PeriodicFlush):
    """Appends zenav samples to an MCAP file.  Not thread-safe: one writer thread owns it."""

    def __init__(self, out: str | Path | BinaryIO, *, flush_period_s: float = FLUSH_PERIOD_S,
                 chunk_size: int = 1 << 20, compression: str = COMPRESSION,
                 clock: Callable[[], float] = time.monotonic,
                 metadata: dict[str, str] | None = None):
        if flush_period_s <= 0:
            raise ValueError("flush_period_s must be > 0")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(compression)
        if comp is None:
            raise ValueError(f"compression {compression!r} is not zstd, lz4 or none")
        if isinstance(out, (str, Path)):
            self.path: Path | None = Path(out)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: BinaryIO = open(self.path, "wb")
            self._own = True
        else:
            self.path, self._fh, self._own = None, out, False
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=comp)
        self._w.start(profile=PROFILE, library=f"zenav-recorder/{ZENAV_VERSION}")
        self._w.add_metadata("zenav", {"version": ZENAV_VERSION, **(metadata or {})})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: dict[int, int] = {}
        self._clock = clock
        self._period = flush_period_s
        self._last_flush = clock()
        self._closed = False
        self.stats = WriterStats()
        self.flush()

    # ------------------------------------------------------------------ channels
    def _schema_id(self, type_name: str) -> int:
        sid = self._schemas.get(type_name)
        if sid is None:
            cls = m.REGISTRY.get(type_name)
            if cls is None:
                sid = 0        # MCAP: no schema
            else:
                sid = self._w.register_schema(schema_name(cls), SCHEMA_ENCODING, schema_bytes(cls))
            self._schemas[type_name] = sid
        return sid

    def _channel_id(self, key: str, type_name: str) -> int:
        cid = self._channels.get((key, type_name))
        if cid is None:
            cid = self._w.register_channel(key, MESSAGE_ENCODING, self._schema_id(type_name),
                                           {"zenav_type": type_name})
            self._channels[(key, type_name)] = cid
            self._seq[cid] = 0
            self.stats.channels += 1
        return cid

    # ------------------------------------------------------------------ writing
    def write(self, key: str, payload: bytes, log_time_ns: int | None = None,
              type_name: str | None = None) -> None:
        """Record one sample (payload bytes unchanged)."""
        if self._closed:
            raise RuntimeError("recorder is closed")
        if not isinstance(key, str) or not key:
            raise ValueError("key must be a non-empty string")
        payload = bytes(payload)
        t = type_name or peek_type(payload)
        now_ns = time.time_ns() if log_time_ns is None else int(log_time_ns)
        cid = self._channel_id(key, t)
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(channel_id=cid, log_time=now_ns, data=payload,
                            publish_time=_stamp_ns(payload, now_ns), sequence=seq)
        self.stats.messages += 1
        self.stats.bytes += len(payload)
        self.stats.per_key[key] = self.stats.per_key.get(key, 0) + 1
        self.maybe_flush()

    def close(self) -> None:
        """Write the summary (indexes, statistics) and footer; idempotent."""
        if self._closed:
            return
        self._w.finish()
        self._closed = True
        if self._own:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _stamp_ns(payload: bytes, default_ns: int) -> int:
    """The message's ``stamp`` (s) as ns; the default when absent or invalid."""
    v = _peek_field(payload, "stamp")
    if isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v < 1e11:
        return int(v * 1e9)
    return default_ns


# ---------------------------------------------------------------------- reading

@dataclass
class ReadResult:
    """What :func:`read_records` found besides the records."""

    truncated: bool = False
    reason: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[int, mr.Schema] = field(default_factory=dict)
    channels: dict[int, mr.Channel] = field(default_factory=dict)
    count: int = 0


def read_records(src: str | Path | BinaryIO, result: ReadResult | None = None) -> Iterator[Record]:
    """Every recorded sample in file order (= arrival order).

    A file cut off by a crash is read up to the last complete chunk; ``result.truncated``
    says so (with the reason).  A file that is not MCAP raises :class:`RecordingError`."""
    res = result if result is not None else ReadResult()
    own = isinstance(src, (str, Path))
    fh: BinaryIO = open(src, "rb") if own else src  # type: ignore[assignment]
    try:
        reader = StreamReader(fh, emit_chunks=True, validate_crcs=True,
                              record_size_limit=MAX_RECORD_BYTES)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except McapError as exc:
                if res.count == 0 and not res.channels and _is_bad_magic(exc):
                    raise RecordingError(f"not an MCAP file ({type(exc).__name__})") from None
                res.truncated, res.reason = True, f"{type(exc).__name__} {exc}".strip()
                return
            except (CRCValidationError, EOFError, ValueError, OSError, struct.error) as exc:
                # a torn record at the tail (crash) or garbage after it
                res.truncated, res.reason = True, f"{type(exc).__name__}: {exc}"
                return
            if isinstance(rec, mr.Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as exc:  # a torn or corrupt chunk ends the readable part
                    res.truncated, res.reason = True, f"bad chunk: {type(exc).__name__}: {exc}"
                    return
                for r in inner:
                    out = _handle(r, res)
                    if out is not None:
                        yield out
            else:
                out = _handle(rec, res)
                if out is not None:
                    yield out
    finally:
        if own:
            fh.close()


def _is_bad_magic(exc: Exception) -> bool:
    from mcap.exceptions import InvalidMagic
    return isinstance(exc, InvalidMagic)


def _handle(rec: object, res: ReadResult) -> Record | None:
    if isinstance(rec, mr.Schema):
        res.schemas[rec.id] = rec
    elif isinstance(rec, mr.Channel):
        res.channels[rec.id] = rec
    elif isinstance(rec, mr.Metadata):
        res.metadata[rec.name] = dict(rec.metadata)
    elif isinstance(rec, mr.Message):
        ch = res.channels.get(rec.channel_id)
        if ch is None:
            return None   # a message whose channel record was lost: cannot be attributed
        res.count += 1
        return Record(key=ch.topic, type=ch.metadata.get("zenav_type", UNKNOWN_TYPE),
                      log_time_ns=rec.log_time, publish_time_ns=rec.publish_time,
                      sequence=rec.sequence, payload=bytes(rec.data))
    return None


def read_all(src: str | Path | BinaryIO) -> tuple[list[Record], ReadResult]:
    res = ReadResult()
    return list(read_records(src, res)), res


def summarize(records: list[Record]) -> dict[str, dict[str, float]]:
    """Per key: count, first and last log time (s), rate (Hz)."""
    out: dict[str, dict[str, float]] = {}
    for r in records:
        s = out.setdefault(r.key, {"count": 0, "first_s": r.log_time_ns / 1e9, "last_s": 0.0})
        s["count"] += 1
        s["last_s"] = r.log_time_ns / 1e9
    for s in out.values():
        dt = s["last_s"] - s["first_s"]
        s["rate_hz"] = (s["count"] - 1) / dt if dt > 0 else 0.0
    return out


__all__ = ["McapRecorder", "Record", "ReadResult", "RecordingError", "peek_type", "read_records",
           "read_all", "summarize"]
