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

from zenav.services.lidar.scan import Scan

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


@dataclass(frozen=True)
class LevelConfig:
    """Projection of a tilted scan into the level (gravity-aligned) plane, as hector_mapping's
    ``base_stabilized`` frame with ``laser_z_min_value`` / ``laser_z_max_value`` does.

    A rigidly mounted 2-D lidar on a multirotor tilts with the airframe: at 1.8 m altitude a
    10 deg pitch puts the ground in the scan 10 m ahead, a phantom wall that moves with the
    attitude and wrecks scan matching and avoidance alike.  Every beam is rotated by roll and
    pitch; returns that land within ``ground_margin_m`` of the ground, or farther than
    ``z_band_m`` above or below the sensor, are dropped; the rest keep their horizontal
    components (angle and range in the level plane)."""

    ground_margin_m: float = 0.3      # a return this close to the ground is the ground
    z_band_m: float = 1.0             # |height above/below the sensor| kept
    #: the attitude used is not the attitude of every beam (fc/state lags, the head sweeps for
    #: 0.1 s while the airframe rotates): at range r the beam's height is uncertain by about
    #: r * sin(attitude_error_rad), which widens the ground margin with range
    attitude_error_rad: float = 0.08
    mount_height_m: float = 0.25      # sensor above the autopilot's reference point
    ground_z_m: float = -0.2          # ground height in the autopilot's frame (z at rest ~ 0)

    def __post_init__(self) -> None:
        for name in ("ground_margin_m", "z_band_m", "mount_height_m", "ground_z_m", "attitude_error_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.z_band_m <= 0:
            raise ValueError("z_band_m must be > 0")


def level_scan(scan: Scan, roll: float | np.ndarray, pitch: float | np.ndarray, altitude: float | np.ndarray,
               cfg: LevelConfig = LevelConfig(), motion: np.ndarray | None = None) -> tuple[Scan, int]:
    """``scan`` (sensor frame: x forward, y left, angles CCW) seen in the level plane, given
    the attitude (aeronautical roll right-down +, pitch nose-up +, rad) and the altitude (m, z
    of the autopilot's reference point): one value for the whole scan, or one per beam (a
    :class:`zenav.history.StampedHistory` read at :func:`beam_times`).  Returns the new scan
    and how many returns were dropped as ground or out of the height band.

    ``motion`` (n, 3), optional, deskews the sweep: beam i's sensor pose (dx, dy, dyaw) in the
    level frame of the scan's stamp (see :func:`relative_motion`); every return is moved into
    that one frame, so a scan taken while flying and turning is the scene seen from one pose."""
    n = len(scan)

    def per_beam(v: float | np.ndarray) -> np.ndarray:
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        if arr.shape != (n,) or not np.isfinite(arr).all():
            raise ValueError("attitude and altitude must be finite, one value or one per beam")
        return arr
    roll_a, pitch_a, alt_a = per_beam(roll), per_beam(pitch), per_beam(altitude)
    a = scan.angles.astype(np.float64)
    r = scan.ranges.astype(np.float64)
    ca, sa = np.cos(a), np.sin(a)
    cr, sr, cp, sp = np.cos(roll_a), np.sin(roll_a), np.cos(pitch_a), np.sin(pitch_a)
    # body FRD -> level FRD is Ry(pitch) Rx(roll); written out for a beam in the scan plane
    x = r * (ca * cp - sa * sr * sp)
    y = r * sa * cr
    z = r * (ca * sp + sa * sr * cp)                  # up, relative to the sensor
    if motion is not None:
        mo = np.asarray(motion, dtype=np.float64)
        if mo.shape != (n, 3) or not np.isfinite(mo).all():
            raise ValueError("motion must be finite, one (dx, dy, dyaw) per beam")
        cy, sy = np.cos(mo[:, 2]), np.sin(mo[:, 2])
        x, y = cy * x - sy * y + mo[:, 0], sy * x + cy * y + mo[:, 1]
    height = alt_a + cfg.mount_height_m + z - cfg.ground_z_m   # above the ground
    margin = cfg.ground_margin_m + r * math.sin(cfg.attitude_error_rad)
    keep = (r > 0) & (height > margin) & (np.abs(z) <= cfg.z_band_m)
    dropped = int(np.count_nonzero(r > 0) - np.count_nonzero(keep))
    ranges = np.where(keep, np.hypot(x, y), 0.0).astype(np.float32)
    angles = np.where(keep, np.mod(np.arctan2(y, x), 2 * math.pi), a).astype(np.float32)
    order = np.argsort(angles, kind="stable")         # projection can swap neighbours near +-90 deg
    return replace(scan, angles=angles[order], ranges=ranges[order],
                   intensities=scan.intensities[order], frame=scan.frame + "_level"), dropped


def relative_motion(poses: np.ndarray) -> np.ndarray:
    """Per-beam sensor motion for :func:`level_scan`'s deskew: ``poses`` (n, 3) are world
    (ENU x, y, yaw) poses at the beams' times, the first being the reference; returns (n, 3)
    (dx, dy, dyaw) in the level frame of the first pose (x forward, y left)."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c, s = math.cos(p[0, 2]), math.sin(p[0, 2])
    d = p[:, :2] - p[0, :2]
    out = np.empty_like(p)
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = np.mod(p[:, 2] - p[0, 2] + math.pi, 2 * math.pi) - math.pi
    return out


def beam_times(scan: Scan) -> np.ndarray:
    """Acquisition time of every beam: ``stamp + i * duration / (n - 1)`` (see :class:`Scan`)."""
    n = len(scan)
    return scan.stamp + np.arange(n, dtype=np.float64) * (scan.duration / max(n - 1, 1))
