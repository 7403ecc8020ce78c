"""MAVLink 2 message signing: key files and the timestamp rules.

The MAVLink 2 signing specification (https://mavlink.io/en/guide/message_signing.html):

* the key is 32 secret bytes shared by both ends (here: a file with 32 raw bytes, 64 hex
  digits, or a passphrase hashed with SHA-256 as MAVProxy's ``signing setup`` does);
* the 48-bit timestamp counts 10 microseconds since 2015-01-01 00:00:00 UTC;
* every signed message a link sends has a timestamp greater than the previous one;
* a system keeps its timestamp at least as large as the newest *accepted* incoming one (so a
  peer with a better clock pulls it forward) and must not go backwards across restarts: it
  saves the timestamp regularly and starts from ``max(saved + 1, clock)``;
* an incoming stream (link id, system, component) is accepted only with increasing
  timestamps, and a new stream only if it is less than one minute behind the local timestamp
  (pymavlink's ``check_signature`` applies these two receive rules).

pymavlink only adds 1 per message sent, so a long-running bridge would fall far behind real
time and a rebooted autopilot (whose timestamp follows its clock) would reject it as a stale
new stream; :class:`SigningClock` keeps the timestamp on the wall clock.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from pathlib import Path

SIGNING_EPOCH = 1420070400          # 2015-01-01T00:00:00Z as Unix time
TICKS_PER_S = 100_000               # 10 us units
MAX_TIMESTAMP = (1 << 48) - 1
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new incoming stream may lag by at most 1 minute
KEY_LEN = 32


class SigningError(ValueError):
    pass


def load_key(path: str | Path) -> bytes:
    """Read a signing key file: 32 raw bytes, 64 hex digits, or a passphrase (SHA-256)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read signing key file {p}: {exc.strerror or exc}") from None
    if len(raw) == KEY_LEN:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningError(f"signing key file {p}: {len(raw)} bytes, neither 32 raw bytes nor text") from None
    if not text:
        raise SigningError(f"signing key file {p} is empty")
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


def unix_to_timestamp(unix_s: float) -> int:
    """Unix seconds -> signing timestamp (10 us since 2015-01-01), clamped to 48 bits."""
    if not math.isfinite(unix_s):
        raise SigningError(f"clock value {unix_s} is not finite")
    return max(0, min(MAX_TIMESTAMP, int((unix_s - SIGNING_EPOCH) * TICKS_PER_S)))


def timestamp_to_unix(ts: int) -> float:
    return SIGNING_EPOCH + ts / TICKS_PER_S


def new_stream_acceptable(incoming: int, local: int) -> bool:
    """The receive rule for a stream not seen before (pymavlink applies the same)."""
    return incoming + NEW_STREAM_WINDOW >= local


class SigningClock:
    """The outgoing timestamp: strictly increasing, on the wall clock, persisted.

    ``next_base(current)`` returns the value to put in pymavlink's ``signing.timestamp``
    before a send (pymavlink signs with it and adds 1): the largest of the current value (which
    already includes accepted incoming timestamps), the wall clock and the saved timestamp + 1.
    """

    def __init__(self, state_file: str | Path | None = None, clock=time.time, save_every_s: float = 30.0):
        self.state_file = Path(state_file) if state_file else None
        self.clock = clock
        self.save_every_s = save_every_s
        self._saved_at = -math.inf
        self.floor = self._load() + 1 if self.state_file else 0
        self.last = 0

    def _load(self) -> int:
        assert self.state_file is not None
        try:
            text = self.state_file.read_text().strip()
        except FileNotFoundError:
            return 0
        except OSError as exc:
            raise SigningError(f"cannot read signing timestamp file {self.state_file}: {exc}") from None
        try:
            value = int(text)
        except ValueError:
            raise SigningError(f"signing timestamp file {self.state_file} holds {text[:40]!r}, not an integer") from None
        if not 0 <= value <= MAX_TIMESTAMP:
            raise SigningError(f"signing timestamp {value} out of range")
        return value

    def initial(self) -> int:
        return self.next_base(0)

    def next_base(self, current: int) -> int:
        ts = max(int(current), unix_to_timestamp(self.clock()), self.floor, self.last + 1)
        self.last = min(ts, MAX_TIMESTAMP)
        self._maybe_save()
        return self.last

    def _maybe_save(self, force: bool = False) -> None:
        if self.state_file is None:
            return
        now = time.monotonic()
        if not force and now - self._saved_at < self.save_every_s:
            return
        self._saved_at = now
        tmp = self.state_file.with_suffix(self.state_file.suffix + ".tmp")
        try:
            self.state_file.parent.mkdir(parents=True, exist_ok=True)
            # saved ahead by two save periods: after a crash we restart above anything sent
            tmp.write_text(f"{min(self.last + int(2 * self.save_every_s * TICKS_PER_S), MAX_TIMESTAMP)}\n")
            os.replace(tmp, self.state_file)
        except OSError:
            pass  # persistence is best effort; the wall clock still keeps us monotonic

    def save(self) -> None:
        self._maybe_save(force=True)
