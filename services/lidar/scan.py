"""The scan record every lidar source yields, and the source protocol the shell drives.

A shell publishing ``lidar/scan`` needs only::

    for scan in source.scans():          # rplidar driver, sim source or log replay
        scan = scan_filter.apply(scan)
        publish(scan)
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Scan:
    """One revolution (or one log line) of a 2-D lidar.

    ``angles`` are counter-clockwise radians in the sensor frame after the configured
    angle offset (x forward), ``ranges`` metres where 0 or +inf means no return (nothing
    within the sensor's range; every source: RPLidar, simulator, CARMEN replay) and NaN no
    measurement (e.g. a ground return removed by levelling), ``intensities`` device units
    (RPLidar quality 0..63; 0 when unknown).  :class:`~zenav.services.lidar.filters.ScanFilter`
    turns no returns into the +inf that ``lidar/scan`` carries.  ``meta["max_range"]``, when
    given, is the farthest the source can report (a no return means nothing nearer).  Beams are in
    acquisition order: beam i was measured at ``stamp + i * duration / max(n - 1, 1)``.
    """

    stamp: float                        # s, time of the first beam
    angles: np.ndarray                  # float32 (n,)
    ranges: np.ndarray                  # float32 (n,)
    intensities: np.ndarray             # float32 (n,)
    duration: float = 0.0               # s, time from first to last beam (0 = unknown)
    seq: int = 0                        # per-source counter
    frame: str = "lidar"
    #: sensor origin in the vehicle body frame (x fwd, y left, z up), metres
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    meta: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.angles.shape[0]
        for name in ("angles", "ranges", "intensities"):
            arr = getattr(self, name)
            if arr.ndim != 1 or arr.shape[0] != n:
                raise ValueError(f"Scan.{name} must be 1-D of length {n}, got {arr.shape}")
            if arr.dtype != np.float32:
                object.__setattr__(self, name, arr.astype(np.float32))

    def __len__(self) -> int:
        return int(self.angles.shape[0])


@runtime_checkable
class ScanSource(Protocol):
    """Anything that yields scans: ``RPLidarDriver``, ``SimScanSource``, ``CarmenReplay``."""

    def scans(self) -> Iterator[Scan]:
        """Yield scans until the source ends or ``close()`` is called."""
        ...

    def close(self) -> None:
        """Make ``scans()`` return soon; safe to call from another thread."""
        ...

    def health(self) -> dict[str, float | int | str]:
        """Counters for the health key (rates, errors), flat and msgpack-able."""
        ...
