"""Replay source: CARMEN logs (FLASER / ROBOTLASER1) at original or scaled speed.

``CarmenReplay(path, speed=1.0).scans()`` yields one :class:`Scan` per laser line, paced
so that scan k leaves ``(t_k - t_0) / speed`` seconds after the first; ``speed=inf`` (or
0) replays as fast as the consumer takes them.  Stamps are the log's own by default, or
re-based onto the wall clock (``restamp=True``) so that live consumers see fresh data.
A range at the log's maximum (CARMEN's "no return") becomes 0, zenav's no-return value.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Generator, Iterator
from pathlib import Path

import numpy as np

from zenav.recording.carmen import LaserRecord, iter_log
from zenav.services.lidar.scan import Scan
from zenav.services.lidar.settings import LidarSettings


class CarmenReplay:
    """A :class:`~zenav.services.lidar.scan.ScanSource` over a CARMEN ``.clf`` log."""

    def __init__(self, path: str | Path, *, speed: float = LidarSettings.speed, loop: bool = LidarSettings.loop,
                 restamp: bool = False, default_max_range: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        if not (speed == 0 or speed > 0):
            raise ValueError(f"speed must be > 0 (or 0 / inf for as fast as possible), got {speed}")
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(self.path)
        self.speed = math.inf if speed == 0 else float(speed)
        self.loop = loop
        self.restamp = restamp
        self._max_range = default_max_range
        self._clock = clock
        self._wall = wall_clock
        self._stop = threading.Event()
        self._seq = 0
        self._passes = 0
        self._late = 0

    def close(self) -> None:
        self._stop.set()

    def health(self) -> dict[str, float | int | str]:
        return {"source": "replay", "file": self.path.name, "scans": self._seq,
                "passes": self._passes, "late_scans": self._late}

    def scans(self) -> Iterator[Scan]:
        while not self._stop.is_set():
            finished = yield from self._one_pass()
            if finished:
                self._passes += 1
            if not self.loop:
                return

    def _one_pass(self) -> Generator[Scan, None, bool]:
        """One pass over the log; returns True when it reached the end of the file."""
        t_log0: float | None = None
        t_run0 = self._clock()
        wall0 = self._wall()
        for rec in iter_log(self.path, default_max_range=self._max_range):
            if not isinstance(rec, LaserRecord):
                continue
            if t_log0 is None:
                t_log0 = rec.stamp
            offset = (rec.stamp - t_log0) / self.speed if math.isfinite(self.speed) else 0.0
            if not self._wait_until(t_run0 + offset):
                return False
            stamp = wall0 + offset if self.restamp else rec.stamp
            yield self._to_scan(rec, stamp)
        return True

    def _wait_until(self, t: float) -> bool:
        """Sleep until clock time ``t``; False when closed meanwhile."""
        delay = t - self._clock()
        if delay < -0.1:
            self._late += 1
        if delay > 0:
            return not self._stop.wait(delay)
        return not self._stop.is_set()

    def _to_scan(self, rec: LaserRecord, stamp: float) -> Scan:
        ranges = rec.ranges.astype(np.float32, copy=True)
        ranges[ranges >= np.float32(rec.max_range) - np.float32(1e-3)] = 0.0
        scan = Scan(stamp=stamp, angles=rec.angles, ranges=ranges,
                    intensities=np.zeros_like(ranges), seq=self._seq, frame="laser",
                    meta={"max_range": float(rec.max_range),
                          "odom_x": rec.odom[0], "odom_y": rec.odom[1],
                          "odom_theta": rec.odom[2]})
        self._seq += 1
        return scan


class RecordingReplay:
    """A :class:`~zenav.services.lidar.scan.ScanSource` over a zenav MCAP recording: the
    ``lidar/scan`` samples of one vehicle, paced by their recorded arrival times
    (``speed`` as for :class:`CarmenReplay`), re-stamped on the wall clock when asked.

    Invalid samples in the file (a recording of a buggy producer) are counted and skipped,
    never published."""

    def __init__(self, path: str | Path, *, vehicle: str = "uav1", speed: float = LidarSettings.speed,
                 loop: bool = LidarSettings.loop, restamp: bool = False,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        from zenav.keys import Keys
        from zenav.recording.replay import check_speed
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(self.path)
        self.key = Keys(vehicle).scan
        self.speed = check_speed(speed)
        self.loop, self.restamp = loop, restamp
        self._clock, self._wall = clock, wall_clock
        self._stop = threading.Event()
        self._seq = 0
        self._invalid = 0
        self._passes = 0

    def close(self) -> None:
        self._stop.set()

    def health(self) -> dict[str, float | int | str]:
        return {"source": "recording", "file": self.path.name, "scans": self._seq,
                "invalid_samples": self._invalid, "passes": self._passes}

    def scans(self) -> Iterator[Scan]:
        from zenav import messages as m
        from zenav.recording.mcapio import read_records
        from zenav.recording.replay import schedule
        while not self._stop.is_set():
            t_run0, wall0 = self._clock(), self._wall()
            records = (r for r in read_records(self.path) if r.key == self.key)
            for due, rec in schedule(records, self.speed):
                delay = t_run0 + due - self._clock()
                if delay > 0 and self._stop.wait(delay):
                    return
                try:
                    msg = m.decode(rec.payload, m.Scan)
                except m.MessageError:
                    self._invalid += 1
                    continue
                yield Scan(stamp=wall0 + due if self.restamp else msg.stamp,
                           angles=np.array(msg.angles), ranges=np.array(msg.ranges),
                           intensities=(np.array(msg.intensities) if msg.intensities is not None
                                        else np.zeros(len(msg.ranges), np.float32)),
                           duration=msg.scan_time, seq=self._seq, frame=msg.frame,
                           meta={"max_range": msg.range_max})
                self._seq += 1
            self._passes += 1
            if not self.loop:
                return
