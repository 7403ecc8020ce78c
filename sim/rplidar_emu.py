"""An emulated Slamtec RPLidar (A2-like) on a pseudo-terminal, for the driver and its tests.

The emulator owns the master side of a pty and serves the serial protocol of
:mod:`zenav.services.lidar.rplidar_protocol`: GET_INFO, GET_HEALTH, GET_SAMPLERATE, SCAN /
FORCE_SCAN, EXPRESS_SCAN (legacy capsules), STOP, RESET (with the boot banner a real unit
prints) and SET_MOTOR_PWM.  Measurements come from ``scan_source()``, called once per
revolution, which returns ``(angles_rad, ranges_m)``: counter-clockwise angles in
[0, 2 pi) (zenav/ENU convention, as ``zenav.sim.lidar``'s ``scan()``) and ranges with 0 meaning
no return.  The emulator turns them into the device's clockwise sweep and streams the
samples paced at their real time (``rate_hz`` revolutions per second, samples evenly spread
over each revolution), so the host sees the byte timing of a spinning sensor.

Device behaviour modelled:

* the motor spins when SET_MOTOR_PWM > 0 or, as on the A1 USB adapter, when DTR is
  released; a Linux pty has no modem lines, so DTR reaches the emulator only through
  :meth:`EmulatedRPLidar.set_dtr` (a test's stand-in for the adapter's wire); samples flow
  only ``spinup_s`` after the motor started;
* ERROR health (protection stop) answers GET_HEALTH but streams no measurements;
  RESET clears it only when ``error_clears_on_reset``;
* bytes the host does not read are lost when the pty buffer is full (like a UART FIFO);
  a pty has no baud rate, so a stream a real ``baudrate`` UART could not carry is only
  warned about (e.g. 1600 samples at 10 Hz in standard scan needs 80 kB/s);
* the device path is a stable symlink (``/tmp/zenav-rplidar-<id>``) to the current pty
  slave; :meth:`unplug` closes the pty and removes the link (as udev does for a USB
  device), :meth:`replug` opens a fresh pty behind the same link;
* :meth:`inject_garbage` and :meth:`truncate_next_frames` corrupt the stream for tests.

Threading: one daemon thread; :meth:`stop` joins it and removes the link.
"""

from __future__ import annotations

import errno
import itertools
import logging
import math
import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zenav.services.lidar import rplidar_protocol as proto
from zenav.services.lidar.rplidar_protocol import Cmd, DeviceHealth, DeviceInfo, HealthStatus

log = logging.getLogger("zenav.sim.rplidar_emu")

ScanSourceFn = Callable[[], tuple[np.ndarray, np.ndarray]]
_ids = itertools.count()

#: A2M8-like identity: model 0x28, firmware 1.29, hardware 7
DEFAULT_INFO = DeviceInfo(model=0x28, firmware_major=1, firmware_minor=29, hardware=7,
                          serial=bytes.fromhex("5AEBF2A4C5E392D4A5E59DF5413D4B1A"))
#: an incomplete request older than this is given up (firmware request timeout)
_REQUEST_TIMEOUT_S = 0.02
BOOT_BANNER = b"RP LIDAR System.\r\nFirmware Ver 1.29 - rc4, HW Ver 7\r\nModel: 28\r\n"


@dataclass
class EmulatorStats:
    requests: int = 0
    revolutions: int = 0
    samples: int = 0
    bytes_out: int = 0
    bytes_dropped: int = 0          # host not reading, pty buffer full
    plugs: int = 0
    source_errors: int = 0          # scan_source() raised or returned malformed arrays


class EmulatedRPLidar:
    """RPLidar on a pty.  Use as a context manager or call :meth:`start` / :meth:`stop`."""

    def __init__(self, scan_source: ScanSourceFn, rate_hz: float = 10.0,
                 health_status: int = HealthStatus.GOOD, health_error_code: int = 0, *,
                 device_path: str | Path | None = None, info: DeviceInfo = DEFAULT_INFO,
                 express: bool = True, spinup_s: float = 0.05, quality: int = 47,
                 max_range_m: float = proto.MAX_DISTANCE_MM / 1000.0,
                 error_clears_on_reset: bool = False, write_period_s: float = 0.005,
                 baudrate: int = 115200,
                 live_source: tuple[Callable[[], np.ndarray], Callable[[np.ndarray], np.ndarray]] | None = None
                 ) -> None:
        if not (math.isfinite(rate_hz) and 0.5 <= rate_hz <= 50.0):
            raise ValueError(f"rate_hz must be in [0.5, 50], got {rate_hz}")
        if health_status not in (0, 1, 2):
            raise ValueError(f"health_status must be 0, 1 or 2, got {health_status}")
        self.scan_source = scan_source
        #: (angles(), cast(angles) -> ranges): with it, each revolution takes its angles from
        #: angles() and every batch of samples is measured by cast() when it is streamed, so
        #: the stream has a real sensor's timing (no revolution of latency, samples in time
        #: order); scan_source() is then unused
        self.live_source = live_source
        self.rate_hz = float(rate_hz)
        self.info = info
        self.express_supported = express
        self.spinup_s = spinup_s
        self.quality = int(quality)
        self.max_range_m = max_range_m
        self.error_clears_on_reset = error_clears_on_reset
        self.write_period_s = write_period_s
        self.baudrate = baudrate
        self.device_path = Path(device_path or f"/tmp/zenav-rplidar-{os.getpid()}-{next(_ids)}")
        self.stats = EmulatorStats()
        self._health = DeviceHealth(int(health_status), int(health_error_code))
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self.slave_name = ""
        self._parser = proto.RequestParser()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r = self._wake_w = -1      # self-pipe that interrupts select()
        # device state
        self._pwm = 0
        self._dtr: bool | None = None
        self._motor_since: float | None = None
        self._mode = ""                       # "", "standard", "express"
        self._pending_out = bytearray()       # replies / garbage to write first
        self._truncate = 0                    # frames still to cut short
        self._reset_banner_at: float | None = None
        self._rev: _Revolution | None = None
        self._exp_buf: list[np.ndarray] = []  # pending express samples (angle, dist) rows
        self._exp_first = True
        self._beams: int | None = None        # samples per revolution, once known
        self._last_rx = 0.0                   # when the host last sent bytes

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> EmulatedRPLidar:
        if self._thread is not None:
            return self
        self._wake_r, self._wake_w = os.pipe()
        self._open_pty()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="rplidar-emu", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> EmulatedRPLidar:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def unplug(self) -> None:
        """Yank the cable: the pty vanishes (host reads fail), the link disappears."""
        with self._lock:
            self._close_pty()
            self._mode = ""
            self._motor_off()
        self._wake()

    def replug(self) -> None:
        """Plug back in: a fresh pty behind the same link, device state as at power-on."""
        with self._lock:
            if self._master is None:
                self._parser = proto.RequestParser()
                self._pending_out.clear()
                self._pwm, self._dtr, self._truncate = 0, None, 0
                self._open_pty()
        self._wake()

    # ------------------------------------------------------------------ test hooks
    def inject_garbage(self, data: bytes | int, seed: int = 0) -> None:
        """Write ``data`` (or that many random bytes) into the stream at the next chance."""
        if isinstance(data, int):
            data = np.random.default_rng(seed).integers(0, 256, data, dtype=np.uint8).tobytes()
        with self._lock:
            self._pending_out += data

    def truncate_next_frames(self, count: int = 1) -> None:
        """Cut the next ``count`` measurement frames (node write / capsule) short by 2 bytes."""
        with self._lock:
            self._truncate += count

    def set_health(self, status: int, error_code: int = 0) -> None:
        with self._lock:
            self._health = DeviceHealth(int(status), int(error_code))

    def set_dtr(self, asserted: bool) -> None:
        """The adapter's DTR wire (A1: asserted stops the motor)."""
        with self._lock:
            self._dtr = bool(asserted)
            self._update_motor()

    @property
    def motor_running(self) -> bool:
        return self._motor_since is not None

    @property
    def scanning(self) -> str:
        return self._mode

    # ------------------------------------------------------------------ pty
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)   # no echo, no CR/LF mangling before the host opens
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_name = os.ttyname(slave)
        tmp = self.device_path.with_name(self.device_path.name + ".new")
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.device_path)
        self.stats.plugs += 1

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        try:
            self.device_path.unlink()
        except FileNotFoundError:
            pass

    def _wake(self) -> None:
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass

    def _write(self, data: bytes) -> None:
        """Non-blocking write; what the pty cannot take is lost, as on a UART."""
        if self._master is None or not data:
            return
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            n = 0
        self.stats.bytes_out += n
        self.stats.bytes_dropped += len(data) - n

    # ------------------------------------------------------------------ main loop
    def _run(self) -> None:
        while not self._stop.is_set():
            master = self._master
            fds = [self._wake_r] + ([master] if master is not None else [])
            timeout = self.write_period_s if self._mode else 0.05
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                continue                       # fd closed by unplug() meanwhile
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 64)
                except OSError:
                    pass
            with self._lock:
                if self._master is None:
                    continue
                if self._master in ready:
                    self._read_requests()
                elif self._parser.pending and time.monotonic() - self._last_rx > _REQUEST_TIMEOUT_S:
                    for req in self._parser.expire():  # a partial request timed out
                        self.stats.requests += 1
                        self._handle(req)
                self._service()

    def _read_requests(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return                             # EIO: no host has the slave open
        self._last_rx = time.monotonic()
        for req in self._parser.feed(data):
            self.stats.requests += 1
            self._handle(req)

    def _handle(self, req: proto.Request) -> None:
        cmd = req.cmd
        if cmd != Cmd.SET_MOTOR_PWM:
            self._mode = ""                    # any request ends a running scan
            self._exp_buf.clear()
        if cmd == Cmd.STOP:
            return
        if cmd == Cmd.RESET:
            self._reset_banner_at = time.monotonic() + 0.003
            if self.error_clears_on_reset and self._health.status == HealthStatus.ERROR:
                self._health = DeviceHealth(HealthStatus.GOOD, 0)
            return
        if cmd == Cmd.GET_INFO:
            self._reply(proto.INFO_DESCRIPTOR, proto.encode_info(self.info))
        elif cmd == Cmd.GET_HEALTH:
            self._reply(proto.HEALTH_DESCRIPTOR, proto.encode_health(self._health))
        elif cmd == Cmd.GET_SAMPLERATE:
            us = int(round(self._sample_period() * 1e6))
            self._reply(proto.SAMPLERATE_DESCRIPTOR, proto.encode_samplerate(
                proto.SampleRate(us, us)))
        elif cmd in (Cmd.SCAN, Cmd.FORCE_SCAN):
            self._reply(proto.SCAN_DESCRIPTOR, b"")
            self._start_stream("standard")
        elif cmd == Cmd.EXPRESS_SCAN and self.express_supported:
            self._reply(proto.EXPRESS_DESCRIPTOR, b"")
            self._start_stream("express")
        elif cmd == Cmd.SET_MOTOR_PWM and len(req.payload) == 2:
            self._pwm = int.from_bytes(req.payload, "little")
            self._update_motor()
        # anything else: a real unit stays silent

    def _reply(self, d: proto.Descriptor, payload: bytes) -> None:
        self._pending_out += proto.encode_descriptor(d.length, d.send_mode, d.data_type) + payload

    def _update_motor(self) -> None:
        on = self._pwm > 0 or self._dtr is False
        if on and self._motor_since is None:
            self._motor_since = time.monotonic()
        elif not on:
            self._motor_off()

    def _motor_off(self) -> None:
        self._motor_since = None
        self._rev = None

    def _sample_period(self) -> float:
        """Seconds per sample, from the beams per revolution of the source."""
        if self._beams is None:
            try:
                self._beams = int(np.asarray(self.scan_source()[0]).size)
            except Exception as exc:          # reported again when streaming
                log.warning("scan_source failed: %s", exc)
        return 1.0 / (self.rate_hz * max(self._beams or 360, 1))

    def _start_stream(self, mode: str) -> None:
        self._warn_if_over_link_budget(mode)
        self._mode = mode
        self._rev = None
        self._exp_buf.clear()
        self._exp_first = True

    def _warn_if_over_link_budget(self, mode: str) -> None:
        """A pty has no baud rate; say so when a real UART could not carry this stream."""
        bytes_per_sample = proto.NODE_LEN if mode == "standard" else proto.CAPSULE_LEN / 32
        need = self.rate_hz * (self._beams or 360) * bytes_per_sample
        budget = self.baudrate / 10.0                     # 8N1: 10 bits per byte
        if need > budget:
            log.warning("%s scan of %d samples at %.1f Hz needs %.0f B/s, more than %d baud "
                        "carries (%.0f B/s); a real unit would not keep up", mode,
                        self._beams or 360, self.rate_hz, need, self.baudrate, budget)

    def _service(self) -> None:
        now = time.monotonic()
        if self._reset_banner_at is not None and now >= self._reset_banner_at:
            self._reset_banner_at = None
            self._pending_out += BOOT_BANNER
        if self._pending_out:
            self._write(bytes(self._pending_out))
            self._pending_out.clear()
        if not self._mode or self._health.status == HealthStatus.ERROR:
            return
        if self._motor_since is None or now - self._motor_since < self.spinup_s:
            return
        samples = self._due_samples(now)
        if samples is None:
            return
        if self._mode == "standard":
            frame = proto.encode_nodes(samples[0], samples[1], samples[2], samples[3])
            self._write(self._maybe_truncate(frame))
        else:
            self._exp_buf.append(np.stack(samples[:2]))
            self._emit_capsules()

    def _maybe_truncate(self, frame: bytes) -> bytes:
        if self._truncate > 0 and len(frame) > 2:
            self._truncate -= 1
            return frame[:-2]
        return frame

    def _due_samples(self, now: float) -> tuple[np.ndarray, ...] | None:
        """Samples whose measurement time has come (angles deg CW, mm, quality, start)."""
        out = []
        period = 1.0 / self.rate_hz
        while True:
            rev = self._rev
            if rev is None or rev.done:
                if rev is not None and now < rev.t_end:
                    break                      # this turn is sent, the next not yet due
                t0 = rev.t_end if rev is not None and now - rev.t_end <= period else now
                rev = self._rev = self._new_revolution(t0)
                if rev is None:
                    break
            due = self._due(rev, now)
            if due is not None:
                out.append(due)
            if not rev.done:
                break
        if not out:
            return None
        return tuple(np.concatenate(col) for col in zip(*out))

    def _new_revolution(self, t0: float) -> _Revolution | None:
        try:
            if self.live_source is not None:
                a = np.asarray(self.live_source[0](), dtype=np.float64).ravel()
                r = np.full(a.shape, np.nan)              # measured when streamed
            else:
                angles, ranges = self.scan_source()
                a = np.asarray(angles, dtype=np.float64).ravel()
                r = np.asarray(ranges, dtype=np.float64).ravel()
            if a.shape != r.shape or a.size == 0:
                raise ValueError(f"scan_source gave {a.shape} angles, {r.shape} ranges")
        except Exception as exc:            # a broken source must not kill the device
            self.stats.source_errors += 1
            log.warning("scan_source failed: %s", exc)
            return None
        cw = proto.angle_ccw_rad_to_cw_deg(a)
        order = np.argsort(cw, kind="stable")
        cw = cw[order]
        start = np.zeros(cw.size, dtype=bool)
        start[0] = True
        self.stats.revolutions += 1
        self.stats.samples += cw.size
        self._beams = int(cw.size)
        rev = _Revolution(t0, 1.0 / self.rate_hz, cw, *self._measure(r[order]), start)
        if self.live_source is not None:
            rev.ccw = a[order]
        return rev

    def _measure(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ranges (m) -> the device's distance (mm, 0 = no return) and quality columns."""
        ok = np.isfinite(r) & (r > 0) & (r <= self.max_range_m)
        return np.where(ok, r, 0.0) * 1000.0, np.where(ok, self.quality, 0)

    def _due(self, rev: _Revolution, now: float) -> tuple[np.ndarray, ...] | None:
        sl = rev.due(now)
        if sl is None:
            return None
        cw, dist, qual, start = (col[sl] for col in rev.cols)
        if rev.ccw is not None:
            try:
                r = np.asarray(self.live_source[1](rev.ccw[sl]), dtype=np.float64).ravel()   # type: ignore[index]
                if r.shape != cw.shape:
                    raise ValueError(f"cast gave {r.shape} ranges for {cw.shape} angles")
            except Exception as exc:        # a broken source must not kill the device
                self.stats.source_errors += 1
                log.warning("live lidar source failed: %s", exc)
                r = np.zeros(cw.shape)
            dist, qual = self._measure(r)
        return cw, dist, qual, start

    def _emit_capsules(self) -> None:
        """Send every capsule whose 32 samples and successor's first sample exist."""
        buf = np.concatenate(self._exp_buf, axis=1)
        n_caps = (buf.shape[1] - 1) // proto.CAPSULE_SAMPLES
        frames = []
        for c in range(n_caps):
            seg = buf[:, c * 32:(c + 1) * 32 + 1]
            start = seg[0, 0]
            span = (seg[0, 32] - start) % 360.0
            interp = start + np.arange(32) * (span / 32.0)
            dtheta = np.mod(interp - seg[0, :32] + 180.0, 360.0) - 180.0
            frames.append(self._maybe_truncate(proto.encode_capsule(
                start, seg[1, :32], np.clip(dtheta, 0.0, 7.875), new_scan=self._exp_first)))
            self._exp_first = False
        self._exp_buf = [buf[:, n_caps * 32:]]
        if frames:
            self._write(b"".join(frames))


class _Revolution:
    """One turn's samples with their due times."""

    def __init__(self, t0: float, period: float, cw: np.ndarray, dist: np.ndarray,
                 qual: np.ndarray, start: np.ndarray) -> None:
        self.t0 = t0
        self.t_end = t0 + period
        self.n = cw.size
        self.dt = period / self.n
        self.cols = (cw, dist, qual, start)
        self.ccw: np.ndarray | None = None       # live revolutions: angles to measure when due
        self.sent = 0

    @property
    def done(self) -> bool:
        return self.sent >= self.n

    def due(self, now: float) -> slice | None:
        """The samples due by ``now`` and not yet sent (None: none)."""
        upto = min(self.n, math.floor((now - self.t0) / self.dt) + 1)
        if upto <= self.sent:
            return None
        sl = slice(self.sent, upto)
        self.sent = upto
        return sl


def room_source(beams: int = 720, size: tuple[float, float] = (8.0, 4.0),
                offset: tuple[float, float] = (1.0, 0.5)) -> ScanSourceFn:
    """Analytic scan source: a rectangular room ``size`` with the sensor ``offset`` from
    its centre (no symmetry, so sweep-direction mistakes are visible)."""
    xmin, xmax = -size[0] / 2 - offset[0], size[0] / 2 - offset[0]
    ymin, ymax = -size[1] / 2 - offset[1], size[1] / 2 - offset[1]
    if not (xmin < 0 < xmax and ymin < 0 < ymax):
        raise ValueError("the sensor must be inside the room")
    angles = np.arange(beams) * (2 * math.pi / beams)
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, xmax / c, np.where(c < 0, xmin / c, np.inf))
        ty = np.where(s > 0, ymax / s, np.where(s < 0, ymin / s, np.inf))
    ranges = np.minimum(tx, ty)

    def source() -> tuple[np.ndarray, np.ndarray]:
        return angles, ranges
    return source


def main(argv: list[str] | None = None) -> int:
    """Serve an emulated RPLidar in an analytic room until interrupted (manual testing)."""
    import argparse
    ap = argparse.ArgumentParser(prog="python -m zenav.sim.rplidar_emu", description=main.__doc__)
    ap.add_argument("--path", default="/tmp/zenav-rplidar-emu", help="device symlink to create")
    ap.add_argument("--beams", type=int, default=720)
    ap.add_argument("--rate", type=float, default=10.0, help="revolutions per second")
    ap.add_argument("--health", type=int, default=0, choices=(0, 1, 2))
    ap.add_argument("--no-express", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    emu = EmulatedRPLidar(room_source(args.beams), rate_hz=args.rate, health_status=args.health,
                          device_path=args.path, express=not args.no_express)
    import signal
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with emu:
        log.info("emulated RPLidar at %s -> %s", emu.device_path, emu.slave_name)
        while not done.wait(1.0):
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
