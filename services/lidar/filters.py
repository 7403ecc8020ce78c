"""Scan filtering shared by every lidar source, with counters for the health key.

* beams with a non-finite or zero range (no return) are dropped,
* beams outside ``[min_range, max_range]`` are dropped,
* optional angular downsampling keeps, per angular bin, the NEAREST return (conservative
  for obstacle avoidance: an obstacle is never thinned away),
* a scan-rate meter over a sliding window of scan stamps.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from services.lidar.scan import Scan

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FilterConfig:
    min_range: float = 0.15              # m (RPLidar A1/A2 blind zone)
    max_range: float = 16.0              # m
    #: bin width for downsampling in radians; 0 keeps every beam
    angular_resolution: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_range) and math.isfinite(self.max_range)):
            raise ValueError("min_range and max_range must be finite")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError(f"need 0 <= min_range < max_range, got {self.min_range}, "
                             f"{self.max_range}")
        if not (math.isfinite(self.angular_resolution) and 0.0 <= self.angular_resolution < math.pi):
            raise ValueError(f"angular_resolution must be in [0, pi), got {self.angular_resolution}")


@dataclass
class FilterStats:
    scans: int = 0
    beams_in: int = 0
    beams_out: int = 0
    dropped_no_return: int = 0       # zero or non-finite
    dropped_min_range: int = 0
    dropped_max_range: int = 0
    dropped_downsample: int = 0

    @property
    def dropped(self) -> int:
        return self.beams_in - self.beams_out


class RateMeter:
    """Event rate over the last ``window`` events (Hz), from their stamps."""

    def __init__(self, window: int = 20) -> None:
        if window < 2:
            raise ValueError("window must be >= 2")
        self._stamps: deque[float] = deque(maxlen=window)

    def tick(self, stamp: float) -> None:
        if math.isfinite(stamp):
            self._stamps.append(stamp)

    @property
    def rate_hz(self) -> float:
        if len(self._stamps) < 2:
            return 0.0
        span = self._stamps[-1] - self._stamps[0]
        return (len(self._stamps) - 1) / span if span > 0 else 0.0


class ScanFilter:
    """Stateless filter plus counters; ``apply`` never raises on bad beams."""

    def __init__(self, config: FilterConfig | None = None, rate_window: int = 20) -> None:
        self.config = config or FilterConfig()
        self.stats = FilterStats()
        self.rate = RateMeter(rate_window)

    def apply(self, scan: Scan) -> Scan:
        cfg = self.config
        st = self.stats
        st.scans += 1
        self.rate.tick(scan.stamp)
        r = scan.ranges
        n = r.shape[0]
        st.beams_in += n
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r > 0)
            too_near = valid & (r < cfg.min_range)
            too_far = valid & (r > cfg.max_range)
        keep = valid & ~too_near & ~too_far
        st.dropped_no_return += n - int(np.count_nonzero(valid))
        st.dropped_min_range += int(np.count_nonzero(too_near))
        st.dropped_max_range += int(np.count_nonzero(too_far))
        idx = np.flatnonzero(keep)
        if cfg.angular_resolution > 0.0 and idx.size:
            before = idx.size
            idx = _nearest_per_bin(scan.angles, r, idx, cfg.angular_resolution)
            st.dropped_downsample += before - idx.size
        st.beams_out += idx.size
        if idx.size == n:
            return scan
        return replace(scan, angles=scan.angles[idx], ranges=r[idx],
                       intensities=scan.intensities[idx])

    def health(self) -> dict[str, float | int]:
        st = self.stats
        return {"scan_rate_hz": round(self.rate.rate_hz, 3), "scans": st.scans,
                "beams_in": st.beams_in, "beams_out": st.beams_out,
                "dropped_beams": st.dropped, "dropped_no_return": st.dropped_no_return,
                "dropped_min_range": st.dropped_min_range,
                "dropped_max_range": st.dropped_max_range,
                "dropped_downsample": st.dropped_downsample}


def _nearest_per_bin(angles: np.ndarray, ranges: np.ndarray, idx: np.ndarray,
                     resolution: float) -> np.ndarray:
    """Indices (a subset of ``idx``, in original order) of the nearest beam per bin."""
    bins = np.floor(np.mod(angles[idx].astype(np.float64), _TWO_PI) / resolution).astype(np.int64)
    order = np.lexsort((ranges[idx], bins))          # by bin, then by range
    sb = bins[order]
    first = np.ones(sb.shape[0], dtype=bool)
    first[1:] = sb[1:] != sb[:-1]
    return np.sort(idx[order[first]])
