"""Scan filtering shared by every lidar source, with counters for the health key.

Every source yields ranges where 0 or +inf means "no return" (the RPLidar protocol's 0, the
simulator's, CARMEN's max-range reading mapped to 0 by the replay) and NaN means "no
measurement" (a return the levelling removed as ground).  The filter turns them into the one
meaning published on ``lidar/scan`` (see :class:`zenav.messages.Scan`):

* a no-return beam (0 or +inf), or a return beyond ``max_range``, is kept with range +inf:
  nothing within ``max_range`` along it.  A revolution of nothing but such beams is a valid
  scan that says "nothing within range" (open ground), not an empty one,
* a return nearer than ``min_range`` (the blind zone: the sensor cannot tell what is there),
  NaN, -inf or a negative range is dropped,
* optional angular downsampling keeps, per angular bin, the NEAREST beam (conservative
  for obstacle avoidance: an obstacle is never thinned away; a bin with no return keeps one
  no-return beam),
* a scan-rate meter over a sliding window of scan stamps.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, replace

import numpy as np

from zenav.history import StampedHistory
from zenav.services.lidar.scan import Scan
from zenav.services.lidar.settings import LidarSettings

ATTITUDE_ERROR_GROUND = 0.0     # rad: on the ground the airframe is still

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FilterConfig:
    """The filter's part of :class:`~.settings.LidarSettings` (meaning, units and defaults there)."""

    min_range: float = LidarSettings.min_range              # m
    max_range: float = LidarSettings.max_range              # m
    angular_resolution: float = LidarSettings.angular_resolution   # rad; 0 keeps every beam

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
    no_return: int = 0               # beams out with +inf (no return within max_range)
    beyond_max_range: int = 0        # returns beyond max_range, out as no return
    dropped_invalid: int = 0         # NaN, -inf or negative: no measurement
    dropped_min_range: int = 0
    dropped_downsample: int = 0
    scans_without_returns: int = 0   # revolutions out with beams, none of them a return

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
        """Returns (in ``[min_range, max_range]``) and no-return beams (+inf), in order."""
        cfg = self.config
        st = self.stats
        st.scans += 1
        self.rate.tick(scan.stamp)
        r = scan.ranges
        n = r.shape[0]
        st.beams_in += n
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(r)
            beyond = finite & (r > cfg.max_range)
            no_return = (r == 0) | np.isposinf(r) | beyond
            too_near = finite & (r > 0) & (r < cfg.min_range)
            ret = finite & (r >= cfg.min_range) & ~beyond
        keep = ret | no_return
        st.beyond_max_range += int(np.count_nonzero(beyond))
        st.dropped_min_range += int(np.count_nonzero(too_near))
        st.dropped_invalid += n - int(np.count_nonzero(keep)) - int(np.count_nonzero(too_near))
        if no_return.any():
            r = np.where(no_return, np.float32(np.inf), r).astype(np.float32)
            intensities = np.where(no_return, np.float32(0.0), scan.intensities).astype(np.float32)
        else:
            intensities = scan.intensities
        idx = np.flatnonzero(keep)
        if cfg.angular_resolution > 0.0 and idx.size:
            before = idx.size
            idx = _nearest_per_bin(scan.angles, r, idx, cfg.angular_resolution)
            st.dropped_downsample += before - idx.size
        st.beams_out += idx.size
        out_no_return = int(np.count_nonzero(np.isposinf(r[idx])))
        st.no_return += out_no_return
        if idx.size and out_no_return == idx.size:
            st.scans_without_returns += 1
        if idx.size == n and r is scan.ranges:
            return scan
        return replace(scan, angles=scan.angles[idx], ranges=r[idx], intensities=intensities[idx])

    def health(self) -> dict[str, float | int]:
        st = self.stats
        return {"scan_rate_hz": round(self.rate.rate_hz, 3), "scans": st.scans,
                "beams_in": st.beams_in, "beams_out": st.beams_out,
                "dropped_beams": st.dropped, "no_return": st.no_return,
                "beyond_max_range": st.beyond_max_range,
                "dropped_invalid": st.dropped_invalid,
                "dropped_min_range": st.dropped_min_range,
                "dropped_downsample": st.dropped_downsample,
                "scans_without_returns": st.scans_without_returns}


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
    components (angle and range in the level plane).

    The fields are the levelling settings of :class:`~.settings.LidarSettings` (meaning, units
    and defaults there).  ``attitude_error_rad``: the attitude used is not the attitude of every
    beam (fc/state lags, the head sweeps for 0.1 s while the airframe rotates): at range r the
    beam's height is uncertain by about r * sin(attitude_error_rad), which widens the ground
    margin with range."""

    ground_margin_m: float = LidarSettings.ground_margin_m        # m
    z_band_m: float = LidarSettings.z_band_m                      # m, |height above/below the sensor| kept
    attitude_error_rad: float = LidarSettings.attitude_error_rad  # rad
    mount_height_m: float = LidarSettings.mount_height_m          # m
    ground_z_m: float = LidarSettings.ground_z_m                  # m

    def __post_init__(self) -> None:
        for name in ("ground_margin_m", "z_band_m", "mount_height_m", "ground_z_m", "attitude_error_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.z_band_m <= 0:
            raise ValueError("z_band_m must be > 0")


def level_scan(scan: Scan, roll: float | np.ndarray, pitch: float | np.ndarray, altitude: float | np.ndarray,
               cfg: LevelConfig = LevelConfig(), motion: np.ndarray | None = None,
               no_return_range: float | None = None) -> tuple[Scan, int]:
    """``scan`` (sensor frame: x forward, y left, angles CCW) seen in the level plane, given
    the attitude (aeronautical roll right-down +, pitch nose-up +, rad) and the altitude (m, z
    of the autopilot's reference point): one value for the whole scan, or one per beam (a
    :class:`zenav.history.StampedHistory` read at :func:`beam_times`).  Returns the new scan
    and how many returns were dropped as ground or out of the height band.

    ``motion`` (n, 3), optional, deskews the sweep: beam i's sensor pose (dx, dy, dyaw) in the
    level frame of the scan's stamp (see :func:`relative_motion`); every return is moved into
    that one frame, so a scan taken while flying and turning is the scene seen from one pose.

    A no-return beam (0 or +inf) stays one (same range marker), at its beam's level bearing;
    a return dropped as ground or out of the band gets range NaN (no measurement: it says
    nothing about the level plane, so the filter drops it rather than calling it free).
    ``no_return_range`` (m), when given, is how far a no-return is taken to have seen nothing
    (the published ``range_max``): a no-return beam tilted so far that it leaves the height
    band before that range saw nothing of the flight level beyond the band, so it is dropped
    too (NaN).  That happens only while the airframe tilts by more than asin(z_band_m /
    no_return_range) (3.5 deg at 16.4 m), and never to the beams along the tilt axis."""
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
    r_in = scan.ranges.astype(np.float64)
    with np.errstate(invalid="ignore"):
        no_return = (r_in == 0) | np.isposinf(r_in)
        returns = np.isfinite(r_in) & (r_in > 0)
    r = np.where(returns, r_in, 0.0)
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
    keep = returns & (height > margin) & (np.abs(z) <= cfg.z_band_m)
    dropped = int(np.count_nonzero(returns) - np.count_nonzero(keep))
    if no_return_range is not None:
        rise = np.abs(ca * sp + sa * sr * cp)          # height gained per metre along the beam
        no_return = no_return & (rise * float(no_return_range) <= cfg.z_band_m)
    ranges = np.where(keep, np.hypot(x, y), np.where(no_return, r_in, np.nan)).astype(np.float32)
    # a no-return beam's level bearing: its direction's horizontal part, turned by the
    # deskew's yaw (the translation does not move a bearing to "nothing within range")
    nr_bearing = np.arctan2(sa * cr, ca * cp - sa * sr * sp)
    if motion is not None:
        nr_bearing = nr_bearing + np.asarray(motion, dtype=np.float64)[:, 2]
    level_bearing = np.where(keep, np.arctan2(y, x), np.where(no_return, nr_bearing, a))
    angles = np.mod(level_bearing, 2 * math.pi).astype(np.float32)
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


def no_return_range(scan: Scan, flt: FilterConfig) -> float:
    """How far a no-return (+inf) beam saw nothing: the filter's max_range, or less when the
    source cannot report that far (the RPLidar protocol stops at 16.383 m)."""
    src_max = float(scan.meta.get("max_range", math.inf))
    return min(flt.max_range, src_max) if src_max > flt.min_range else flt.max_range


class Leveller:
    """Levels each scan with the vehicle's attitude (hector_mapping's ``base_stabilized``):
    feed it fc/state (:meth:`attitude`), then :meth:`level` every scan.

    - No attitude, or none fresher than ``attitude_timeout_s``: the scan passes as it is
      (counted ``unlevelled``).
    - In the air the attitude applied is not every beam's (fc/state lags, the head sweeps while
      the airframe rotates): ``attitude_error_rad`` is allowed at range.  On the ground the
      airframe is still and the sensor only ~0.45 m up: that allowance would blind it.
    - A scan stamped near the attitude history gets each beam's own attitude and, with
      ``deskew``, every beam moved into the frame of the first beam's pose; one stamped far from
      it (a replayed log) gets the latest attitude for all beams and no deskew.

    ``counts`` holds what happened, by name, for the service's health counters."""

    def __init__(self, cfg: LevelConfig, flt: FilterConfig, attitude_timeout_s: float, deskew: bool):
        self.cfg, self.flt, self.timeout, self.deskew = cfg, flt, attitude_timeout_s, deskew
        self._latest: tuple[float, float, float, float, bool] | None = None   # roll, pitch, z, t, airborne
        # per-beam attitude and pose, by fc/state stamp: roll, pitch, z, x, y, yaw
        self._history = StampedHistory(6, seconds=2.0, max_extrapolation_s=0.06, angular=(0, 1, 5))
        self.counts: Counter[str] = Counter()

    def attitude(self, stamp: float, roll: float, pitch: float, position: tuple[float, float, float],
                 yaw: float, airborne: bool, now: float) -> None:
        """One fc/state: its stamp, attitude, position, and whether the vehicle is in the air;
        ``now`` is the local clock (freshness is judged on it)."""
        self._latest = (roll, pitch, position[2], now, airborne)
        self._history.add(stamp, (roll, pitch, position[2], position[0], position[1], yaw))

    def level(self, scan: Scan, now: float) -> Scan:
        att = self._latest
        if att is None or now - att[3] > self.timeout:
            self.counts["unlevelled"] += 1
            return scan
        err = self.cfg.attitude_error_rad if att[4] else ATTITUDE_ERROR_GROUND
        roll, pitch, z, motion = att[0], att[1], att[2], None
        newest = self._history.newest
        if newest is not None and scan.duration > 0 and abs(scan.stamp - newest) < self.timeout:
            h = self._history.at(beam_times(scan))
            roll, pitch, z = h[:, 0], h[:, 1], h[:, 2]
            self.counts["levelled_per_beam"] += 1
            if self.deskew:
                motion = relative_motion(h[:, 3:6])
                self.counts["deskewed"] += 1
        out, dropped = level_scan(scan, roll, pitch, z, replace(self.cfg, attitude_error_rad=err), motion,
                                  no_return_range=no_return_range(scan, self.flt))
        self.counts["levelled"] += 1
        self.counts["dropped_ground_or_band"] += dropped
        # no-returns tilted out of the height band within range_max: not free at flight level
        self.counts["dropped_no_return_out_of_band"] += \
            int(np.count_nonzero(np.isnan(out.ranges)) - np.count_nonzero(np.isnan(scan.ranges))) - dropped
        return out
