"""Slamtec RPLidar A-series driver over pyserial: handshake, scanning, resync, reconnect.

Why pyserial and our own protocol module rather than the PyPI ``rplidar`` library: that
library (0.9.2, unmaintained since 2017) raises on the first malformed node instead of
resynchronising, has no express scan, no reconnect, no GET_SAMPLERATE (so no per-beam
timing), blocks on unbounded reads, and crashes on ports without modem lines.  Here the
byte-level protocol lives in :mod:`zenav.services.lidar.rplidar_protocol` (shared with the
emulator), and this module owns the serial port, the session state machine and the
assembly of measurements into :class:`~zenav.services.lidar.scan.Scan` revolutions.

Session::

    open port -> STOP, flush -> GET_INFO -> GET_HEALTH (ERROR: RESET once, then refuse)
    -> GET_SAMPLERATE -> motor on (DTR low for A1, SET_MOTOR_PWM for A2/A3)
    -> EXPRESS_SCAN (falls back to SCAN) -> stream: decode, resync, assemble revolutions

On a vanished port (USB unplugged, pty closed) the session ends, the port is reopened
with back-off (the device path is typically a stable symlink) and the handshake repeats.
A stream that delivers no measurement for ``stall_timeout`` is restarted.  Garbage on
the line is skipped by the stream decoders and counted.  The only exception that leaves
:meth:`RPLidarDriver.scans` is :class:`LidarHealthError` (the device reports a hardware
error; running on would publish garbage as truth).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import serial

from zenav.services.lidar import rplidar_protocol as proto
from zenav.services.lidar.rplidar_protocol import (
    Cmd,
    Descriptor,
    DeviceHealth,
    DeviceInfo,
    HealthStatus,
    NodeBatch,
    ProtocolError,
    SampleRate,
)
from zenav.services.lidar.scan import Scan
from zenav.services.lidar.settings import SCAN_MODES, LidarSettings, ScanMode

log = logging.getLogger("zenav.lidar.rplidar")

_TWO_PI = np.float32(2.0 * math.pi)
_DEG = np.float32(math.pi / 180.0)
#: firmware from which A-series devices answer EXPRESS_SCAN (Slamtec SDK)
_EXPRESS_MIN_FIRMWARE = (1, 17)
#: the farthest distance standard and legacy express nodes can carry (m): a node with
#: distance 0 ("no return") says nothing is nearer than this, whatever the filter's max_range
MAX_REPORTED_RANGE_M = proto.MAX_DISTANCE_MM / 1000.0


class LidarHealthError(RuntimeError):
    """The device reports an ERROR health status; the driver refuses to scan."""

    def __init__(self, health: DeviceHealth) -> None:
        self.health = health
        super().__init__(
            f"RPLidar health status {health.status_name} (error code 0x{health.error_code:04X})"
            " persists after RESET; refusing to scan. Power-cycle the sensor and check the"
            " motor and laser (Slamtec: protection stop)")


@dataclass(frozen=True)
class RPLidarConfig:
    """Driver settings.  ``port``, ``baudrate``, ``scan_mode``, ``angle_offset``, ``inverted`` and
    ``origin`` are ``[services.lidar]`` settings (meaning and defaults in
    :class:`~.settings.LidarSettings`); the rest are the driver's own tuning."""

    port: str                               # e.g. /dev/ttyUSB0 or a udev/emulator symlink
    baudrate: int = LidarSettings.baudrate
    scan_mode: ScanMode = LidarSettings.scan_mode
    motor_pwm: int = proto.DEFAULT_MOTOR_PWM
    angle_offset: float = LidarSettings.angle_offset    # rad
    inverted: bool = LidarSettings.inverted
    origin: tuple[float, float, float] = LidarSettings.origin   # m, body frame
    frame: str = "lidar"
    #: most bytes taken per read call (after ``poll_period`` of accumulation)
    read_chunk: int = 16384
    read_timeout: float = 0.05              # s, upper bound on one read
    #: s between reads while streaming: bounds wakeups (and adds at most this latency)
    poll_period: float = 0.02
    reply_timeout: float = 0.5              # s, for descriptor + payload of a request
    stall_timeout: float = 1.5              # s without a measurement -> restart the scan
    spinup_time: float = 0.0                # s to wait after starting the motor
    reconnect_min: float = 0.1              # s, first back-off after a lost port
    reconnect_max: float = 2.0              # s, back-off ceiling
    startup_grace: float = 10.0             # s a port may be missing at start without a warning
    min_beams: int = 16                     # shorter revolutions (partial) are dropped
    max_beams: int = 20000                  # a revolution without end is cut here

    def __post_init__(self) -> None:
        if self.scan_mode not in SCAN_MODES:
            raise ValueError(f"scan_mode must be auto, express or standard: {self.scan_mode!r}")
        if not 0 <= self.motor_pwm <= proto.MAX_MOTOR_PWM:
            raise ValueError(f"motor_pwm must be in 0..{proto.MAX_MOTOR_PWM}")
        if not math.isfinite(self.angle_offset):
            raise ValueError("angle_offset must be finite")
        for name in ("read_timeout", "reply_timeout", "stall_timeout", "reconnect_min",
                     "reconnect_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not (math.isfinite(self.startup_grace) and self.startup_grace >= 0):
            raise ValueError("startup_grace must be >= 0")
        if not 0 < self.poll_period < self.stall_timeout or self.read_chunk < 1:
            raise ValueError("need 0 < poll_period < stall_timeout and read_chunk >= 1")
        if not 1 <= self.min_beams < self.max_beams:
            raise ValueError("need 1 <= min_beams < max_beams")


@dataclass
class DriverStats:
    sessions: int = 0               # successful handshakes
    reconnects: int = 0             # port lost or failed to open
    handshake_failures: int = 0     # no/invalid reply to GET_INFO etc.
    stalls: int = 0                 # streams restarted for silence
    health_warnings: int = 0
    resets: int = 0
    scans: int = 0
    partial_revolutions: int = 0    # dropped, fewer than min_beams
    overlong_revolutions: int = 0   # cut at max_beams
    last_error: str = ""


# --------------------------------------------------------------------------- assembly

@dataclass
class RevolutionAssembler:
    """Cuts a stream of decoded measurements into revolutions (pure, no I/O).

    ``push(batch, t_last, sample_dt)`` takes the measurements of one read, the host time
    at which the read returned (taken as the time of the batch's last sample) and the
    device's time per sample, and returns the revolutions completed by this batch.  The
    nodes before the first start flag (a partial turn) are discarded.
    """

    angle_offset: float = 0.0
    inverted: bool = False
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = "lidar"
    min_beams: int = 16
    max_beams: int = 20000
    stats: DriverStats = field(default_factory=DriverStats)
    _parts: list[NodeBatch] = field(default_factory=list, init=False, repr=False)
    _count: int = field(default=0, init=False)
    #: host time of the current revolution's first sample
    _t0: float | None = field(default=None, init=False)
    _seq: int = field(default=0, init=False)

    def reset(self) -> None:
        """Forget the revolution in progress (after a reconnect or a scan restart)."""
        self._parts.clear()
        self._count = 0
        self._t0 = None

    def push(self, batch: NodeBatch, t_last: float, sample_dt: float) -> list[Scan]:
        n = len(batch)
        if n == 0:
            return []
        out: list[Scan] = []
        starts = np.flatnonzero(batch.start)
        lo = 0
        for s in starts.tolist():
            if self._t0 is not None:
                self._append(batch, lo, s)
                t_end = t_last - (n - s) * sample_dt
                scan = self._finish(t_end)
                if scan is not None:
                    out.append(scan)
            self.reset()
            self._t0 = t_last - (n - 1 - s) * sample_dt
            lo = s
        if self._t0 is not None:
            self._append(batch, lo, n)
            if self._count > self.max_beams:
                self.stats.overlong_revolutions += 1
                self.reset()
        return out

    def _append(self, batch: NodeBatch, lo: int, hi: int) -> None:
        if hi > lo:
            self._parts.append(NodeBatch(*(col[lo:hi] for col in batch)))
            self._count += hi - lo

    def _finish(self, t_end: float) -> Scan | None:
        if self._count < self.min_beams or self._t0 is None:
            self.stats.partial_revolutions += 1
            return None
        cols = list(zip(*self._parts))
        ang = np.concatenate(cols[0]) if len(self._parts) > 1 else cols[0][0]
        dist = np.concatenate(cols[1]) if len(self._parts) > 1 else cols[1][0]
        qual = np.concatenate(cols[2]) if len(self._parts) > 1 else cols[2][0]
        rad = ang * _DEG
        if not self.inverted:
            rad = -rad                                  # device clockwise -> CCW
        angles = np.mod(rad + np.float32(self.angle_offset), _TWO_PI)
        angles[angles >= _TWO_PI] = 0.0                 # float32 rounding at the wrap
        scan = Scan(stamp=self._t0, angles=angles.astype(np.float32, copy=False),
                    ranges=dist * np.float32(1e-3), intensities=qual.astype(np.float32),
                    duration=max(0.0, t_end - self._t0), seq=self._seq, frame=self.frame,
                    origin=self.origin, meta={"max_range": MAX_REPORTED_RANGE_M})
        self._seq += 1
        self.stats.scans += 1
        return scan


# --------------------------------------------------------------------------- driver

class _Stall(Exception):
    """No measurement within the stall timeout."""


class RPLidarDriver:
    """A :class:`~zenav.services.lidar.scan.ScanSource` for a Slamtec RPLidar A1/A2/A3.

    ``scans()`` runs the session loop in the caller's thread; ``close()`` from any thread
    makes it return within about ``read_timeout``.
    """

    def __init__(self, config: RPLidarConfig, *, clock: Callable[[], float] = time.time,
                 serial_factory: Callable[..., serial.Serial] = serial.Serial) -> None:
        self.config = config
        self.stats = DriverStats()
        self.info: DeviceInfo | None = None
        self.health_status: DeviceHealth | None = None
        self.sample_rate: SampleRate | None = None
        self.mode: str = ""                        # "express" / "standard" once scanning
        self.modem_lines = True                    # False on ports without DTR (ptys)
        self._clock = clock
        self._serial_factory = serial_factory
        self._port: serial.Serial | None = None
        self._stop = threading.Event()
        self._running = False
        self._last_warning = -math.inf
        self._repeats = 0
        self.assembler = RevolutionAssembler(
            angle_offset=config.angle_offset, inverted=config.inverted, origin=config.origin,
            frame=config.frame, min_beams=config.min_beams, max_beams=config.max_beams,
            stats=self.stats)
        self._decoder: proto.NodeStreamDecoder | proto.CapsuleStreamDecoder | None = None
        self._decoder_stats = proto.DecoderStats()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the serial port (raises serial.SerialException when it is absent)."""
        self._close_port()
        self._port = self._serial_factory(
            self.config.port, self.config.baudrate, timeout=self.config.read_timeout,
            write_timeout=self.config.reply_timeout, exclusive=True)
        os.set_blocking(self._port.fileno(), False)   # _read_batch polls; pyserial's default

    def close(self) -> None:
        """End ``scans()`` (from any thread) and release the port.

        While ``scans()`` runs, the scanning thread itself stops the device and closes
        the port within about ``read_timeout`` (closing a port under a blocked read in
        another thread is unsafe); otherwise this happens here and now.
        """
        self._stop.set()
        if not self._running:
            self._shutdown()

    def _shutdown(self) -> None:
        """STOP and motor off if the port still works, then close it."""
        port = self._port
        if port is not None and port.is_open:
            try:
                self._send(Cmd.STOP)
                self._set_motor(False)
            except (serial.SerialException, OSError):
                pass
        self._close_port()

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def __enter__(self) -> RPLidarDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ requests
    def _require_port(self) -> serial.Serial:
        if self._port is None:
            raise serial.SerialException("port not open")
        return self._port

    def _send(self, cmd: int, payload: bytes = b"") -> None:
        self._require_port().write(proto.encode_request(cmd, payload))

    def _request(self, cmd: int, expected: Descriptor) -> bytes:
        """Send ``cmd`` and return the payload of its single response.

        Stale bytes before the descriptor (a stream that had not stopped, a reset banner)
        are skipped; a missing or mismatching answer raises ProtocolError.
        """
        port = self._require_port()
        port.reset_input_buffer()
        self._send(cmd)
        want = proto.encode_descriptor(expected.length, expected.send_mode, expected.data_type)
        total = len(want) + expected.length
        buf = bytearray()
        deadline = time.monotonic() + self.config.reply_timeout
        while time.monotonic() < deadline:
            buf += port.read(max(1, min(port.in_waiting, 4096)) if buf else total)
            i = buf.find(want)
            if i >= 0 and len(buf) >= i + total:
                return bytes(buf[i + len(want):i + total])
            if i < 0 and len(buf) > 8192:
                del buf[:-len(want)]
        raise ProtocolError(f"no valid answer to request 0x{cmd:02X} within "
                            f"{self.config.reply_timeout} s ({len(buf)} bytes seen)")

    def get_info(self) -> DeviceInfo:
        self.info = proto.decode_info(self._request(Cmd.GET_INFO, proto.INFO_DESCRIPTOR))
        return self.info

    def get_health(self) -> DeviceHealth:
        self.health_status = proto.decode_health(
            self._request(Cmd.GET_HEALTH, proto.HEALTH_DESCRIPTOR))
        return self.health_status

    def get_sample_rate(self) -> SampleRate | None:
        """Time per sample; None on firmware that does not answer GET_SAMPLERATE."""
        try:
            self.sample_rate = proto.decode_samplerate(
                self._request(Cmd.GET_SAMPLERATE, proto.SAMPLERATE_DESCRIPTOR))
        except ProtocolError:
            self.sample_rate = None
        return self.sample_rate

    def stop(self) -> None:
        """Leave scan mode (the protocol asks for >= 1 ms before the next request)."""
        self._send(Cmd.STOP)
        time.sleep(0.002)
        self._require_port().reset_input_buffer()

    def reset(self) -> None:
        """Reboot the sensor core; it prints a banner, which is flushed."""
        self.stats.resets += 1
        self._send(Cmd.RESET)
        self._stop.wait(0.05)
        self._require_port().reset_input_buffer()

    def _set_motor(self, on: bool) -> None:
        port = self._require_port()
        if self.modem_lines:
            try:
                port.dtr = not on            # A1 adapter: DTR asserted stops the motor
            except OSError as exc:
                if exc.errno not in (errno.ENOTTY, errno.EINVAL):
                    raise
                self.modem_lines = False     # pty or adapter without modem lines
                log.info("port %s has no modem lines; motor control by PWM only",
                         self.config.port)
        self._send(Cmd.SET_MOTOR_PWM, proto.motor_pwm_payload(self.config.motor_pwm if on else 0))

    def start_motor(self) -> None:
        self._set_motor(True)
        if self.config.spinup_time > 0:
            self._stop.wait(self.config.spinup_time)

    def stop_motor(self) -> None:
        self._set_motor(False)

    def check_health(self) -> DeviceHealth:
        """GET_HEALTH; on ERROR try one RESET, and refuse (LidarHealthError) if it stays."""
        health = self.get_health()
        if health.status == HealthStatus.ERROR:
            log.warning("RPLidar health ERROR (code 0x%04X); resetting once", health.error_code)
            self.reset()
            health = self.get_health()
            if health.status == HealthStatus.ERROR:
                raise LidarHealthError(health)
        if health.status == HealthStatus.WARNING:
            self.stats.health_warnings += 1
            log.warning("RPLidar health WARNING (code 0x%04X); scanning anyway",
                        health.error_code)
        return health

    def _want_express(self) -> bool:
        if self.config.scan_mode != "auto":
            return self.config.scan_mode == "express"
        return self.info is not None and self.info.firmware >= _EXPRESS_MIN_FIRMWARE

    def start_scan(self) -> None:
        """Enter express scan (or standard scan) and install the matching decoder."""
        port = self._require_port()
        if self._want_express():
            port.reset_input_buffer()
            self._send(Cmd.EXPRESS_SCAN, proto.express_scan_payload(0))
            if self._read_descriptor(proto.EXPRESS_DESCRIPTOR):
                self._install_decoder("express")
                return
            log.info("no express-scan answer; falling back to standard scan")
            self.stop()
        port.reset_input_buffer()
        self._send(Cmd.SCAN)
        if not self._read_descriptor(proto.SCAN_DESCRIPTOR):
            raise ProtocolError("no valid answer to SCAN")
        self._install_decoder("standard")

    def _read_descriptor(self, expected: Descriptor) -> bool:
        raw = self._require_port().read(proto.DESCRIPTOR_LEN)
        try:
            return proto.decode_descriptor(raw) == expected
        except ProtocolError:
            return False

    def _install_decoder(self, mode: str) -> None:
        self._retire_decoder()
        self.mode = mode
        self._decoder = (proto.CapsuleStreamDecoder() if mode == "express"
                         else proto.NodeStreamDecoder())
        self.assembler.reset()

    def _retire_decoder(self) -> None:
        """Fold the current decoder's counters into the running totals."""
        dec, self._decoder = self._decoder, None
        if dec is not None:
            total, s = self._decoder_stats, dec.stats
            total.bytes_in += s.bytes_in
            total.garbage_bytes += s.garbage_bytes
            total.resyncs += s.resyncs
            total.bad_checksums += s.bad_checksums
            total.measurements += s.measurements

    def _sample_dt(self) -> float:
        rate = self.sample_rate
        if rate is None:
            return 250e-6 if self.mode == "express" else 500e-6   # A1/A2 datasheet values
        return (rate.express_us if self.mode == "express" else rate.standard_us) * 1e-6

    # ------------------------------------------------------------------ session loop
    def handshake(self) -> None:
        """Open (if needed), identify, check health, spin up, start scanning."""
        if self._port is None:
            self.open()
        self.stop()
        self.get_info()
        self.check_health()
        self.get_sample_rate()
        self.start_motor()
        self.start_scan()
        self.stats.sessions += 1
        log.info("RPLidar %s fw %d.%d hw %d serial %s: %s scan", self.info.model_family,
                 self.info.firmware_major, self.info.firmware_minor, self.info.hardware,
                 self.info.serial_hex, self.mode)

    def scans(self) -> Iterator[Scan]:
        """Yield revolutions until ``close()``; reconnects and resyncs on its own.

        Raises LidarHealthError when the device reports a persistent hardware error.
        """
        self._running = True
        try:
            yield from self._session_loop()
        finally:
            self._running = False
            self._retire_decoder()
            self._shutdown()

    def _session_loop(self) -> Iterator[Scan]:
        backoff = self.config.reconnect_min
        t_start = time.monotonic()
        while not self._stop.is_set():
            try:
                self.handshake()
                backoff = self.config.reconnect_min
                yield from self._stream()
            except LidarHealthError as exc:
                self.stats.last_error = str(exc)
                raise
            except _Stall:
                self.stats.stalls += 1
                self._report(f"no measurements for {self.config.stall_timeout} s; "
                             "restarting the scan")
                continue
            except ProtocolError as exc:
                self.stats.handshake_failures += 1
                self._report(f"handshake failed: {exc}")
            except (serial.SerialException, OSError) as exc:
                self.stats.reconnects += 1
                if self.stats.sessions == 0 and time.monotonic() - t_start < self.config.startup_grace:
                    # a device (or the simulator's pty) that is not there yet at start-up
                    if self.stats.reconnects == 1:
                        log.info("waiting for port %s (%s)", self.config.port, exc)
                    self.stats.last_error = f"port {self.config.port} unavailable ({exc})"
                else:
                    self._report(f"port {self.config.port} unavailable ({exc}); retrying")
                self._close_port()
            if self._stop.wait(backoff):
                break
            backoff = min(backoff * 2, self.config.reconnect_max)

    def _read_batch(self, port: serial.Serial) -> bytes:
        """Every ``poll_period``, take whatever arrived in one non-blocking read.

        Waking on every arrival (pyserial's select loop) costs a wakeup per USB packet or
        emulator write; a fixed poll costs two system calls per period and ~``poll_period``
        of latency, and keeps the stamps right, because a streaming device's last byte
        has just arrived when we read.  A vanished port raises (EIO, or end of file).
        """
        if self._stop.wait(self.config.poll_period):
            return b""
        fd = port.fileno()
        try:
            readable, _, _ = select.select([fd], [], [], 0)
            if not readable:
                return b""
            data = os.read(fd, self.config.read_chunk)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:     # readable yet empty: hung up (a tty with VMIN=0 reads 0 otherwise)
            raise serial.SerialException("port readable but empty (device disconnected)")
        return data

    def _report(self, message: str) -> None:
        """Record an error; log it when it is new, else at most every 30 s (a missing
        device must not flood the log at the reconnect rate)."""
        now = time.monotonic()
        if message != self.stats.last_error or now - self._last_warning > 30.0:
            repeats = self._repeats
            log.warning("%s%s", message, f" (and {repeats} similar)" if repeats else "")
            self._last_warning = now
            self._repeats = 0
        else:
            self._repeats += 1
            log.debug("%s", message)
        self.stats.last_error = message

    def _stream(self) -> Iterator[Scan]:
        port = self._require_port()
        decoder = self._decoder
        assert decoder is not None
        dt = self._sample_dt()
        lag = proto.CAPSULE_SAMPLES * dt if self.mode == "express" else 0.0
        last_data = time.monotonic()
        while not self._stop.is_set():
            data = self._read_batch(port)
            if not data:
                if time.monotonic() - last_data > self.config.stall_timeout:
                    raise _Stall()
                continue
            # the newest decoded sample: the last one read (standard), or the last of the
            # previous capsule, since a capsule is decoded when its successor arrives
            t_last = self._clock() - lag
            batch = decoder.feed(data)
            if len(batch):
                last_data = time.monotonic()
            elif time.monotonic() - last_data > self.config.stall_timeout:
                raise _Stall()           # bytes, but nothing decodable: garbage only
            yield from self.assembler.push(batch, t_last, dt)

    # ------------------------------------------------------------------ health
    def decoder_stats(self) -> proto.DecoderStats:
        """Decoder counters over all sessions so far (safe from any thread)."""
        total = proto.DecoderStats(**vars(self._decoder_stats))
        dec = self._decoder                 # health() runs on another thread than scans()
        if dec is not None:
            for k, v in vars(dec.stats).items():
                setattr(total, k, getattr(total, k) + v)
        return total

    def health(self) -> dict[str, float | int | str]:
        d = self.decoder_stats()
        h, info = self.health_status, self.info
        return {"source": "rplidar", "mode": self.mode, "port": self.config.port,
                "model": info.model_family if info else "",
                "device_health": h.status_name if h else "", "scans": self.stats.scans,
                "sessions": self.stats.sessions, "reconnects": self.stats.reconnects,
                "handshake_failures": self.stats.handshake_failures,
                "stalls": self.stats.stalls, "resyncs": d.resyncs,
                "garbage_bytes": d.garbage_bytes, "bad_checksums": d.bad_checksums,
                "partial_revolutions": self.stats.partial_revolutions,
                "last_error": self.stats.last_error}
