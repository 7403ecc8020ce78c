"""Hector-style SLAM front end (pure core, no Zenoh).

``HectorSlam.process(ranges, angles, stamp, odom_prior)`` validates a scan, predicts the
pose (last estimate, composed with the odometry increment when odometry is given), matches
the scan coarse-to-fine against the multi-resolution map and, when the match is good and
the pose moved more than a distance/angle threshold since the last map update, ray-traces
the scan into every level.  A rejected scan or a bad match never touches the map.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from zenav.services.mapper.grid import GridLimitError, MultiResGrid
from zenav.services.mapper.matcher import MatchResult, ScanMatcher, wrap_angle
from zenav.services.mapper.settings import SlamConfig


class ScanRejected(ValueError):
    """A scan that cannot be used; ``reason`` is a short stable key for counters."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class ScanQuality:
    """Per-scan verdict returned by :meth:`HectorSlam.process`.

    ok: the match was used (or it was the first scan); reason explains a rejection
    ("" when ok, "forced" when accepted after a run of rejections, "unmatched" when the
    scan had too few returns to match and the pose followed odometry).  score / n_points /
    min_eig / condition / known_fraction come from the matcher (score is 1.0 for the
    first scan, 0.0 for a rejected scan).  refused: the scan itself was invalid (bad
    input), as opposed to a valid scan whose match was judged bad; either way the map
    was not touched.
    """

    ok: bool
    reason: str
    score: float
    n_points: int = 0
    min_eig: float = 0.0
    condition: float = math.inf
    known_fraction: float = 0.0
    refused: bool = False


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) composition ``a ∘ b`` of (x, y, yaw) poses."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
                     wrap_angle(a[2] + b[2])])


def inverse(a: np.ndarray) -> np.ndarray:
    """SE(2) inverse of an (x, y, yaw) pose."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap_angle(-a[2])])


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``inverse(a) ∘ b``: pose b in the frame of pose a."""
    return compose(inverse(a), b)


class HectorSlam:
    """Scan-matching SLAM on a multi-resolution log-odds grid."""

    def __init__(self, config: SlamConfig | None = None,
                 initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.config = config or SlamConfig()
        c = self.config
        self.pose = np.asarray(initial_pose, dtype=np.float64).copy()
        if self.pose.shape != (3,) or not np.all(np.isfinite(self.pose)):
            raise ValueError("initial_pose must be 3 finite numbers")
        self.maps = MultiResGrid(c.levels, c.finest_resolution, c.initial_size_m,
                                 (float(self.pose[0]), float(self.pose[1])), c.grid,
                                 c.grow_chunk, c.max_map_bytes)
        self.matcher = ScanMatcher(c.matcher)
        self.rejected: Counter[str] = Counter()
        self.scans_processed = 0
        self.map_updates = 0
        self.last_stamp: float | None = None
        self.last_match: MatchResult | None = None
        self._last_update_pose: np.ndarray | None = None
        self._last_odom: np.ndarray | None = None
        self._consecutive_bad = 0
        #: robot-frame end points and no-return ray ends of the last scan :meth:`process` used
        #: (the back end keeps them)
        self.last_points = np.zeros((0, 2))
        self.last_free = np.zeros((0, 2))

    # ------------------------------------------------------------------ input checks
    def _valid_points(self, ranges: np.ndarray, angles: np.ndarray, max_range: float | None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Robot-frame end points of returns (N, 2) and of no-return free rays (M, 2)."""
        c = self.config
        if ranges.ndim != 1 or angles.ndim != 1:
            raise ScanRejected("bad_shape", f"ranges {ranges.shape}, angles {angles.shape}")
        if ranges.shape != angles.shape:
            raise ScanRejected("wrong_length", f"{ranges.size} ranges, {angles.size} angles")
        if c.expected_beams is not None and ranges.size != c.expected_beams:
            raise ScanRejected("wrong_length", f"{ranges.size} beams, expected {c.expected_beams}")
        if ranges.size == 0:
            raise ScanRejected("empty")
        if np.isnan(ranges).any() or np.isneginf(ranges).any():
            raise ScanRejected("nan_range")
        if not np.all(np.isfinite(angles)):
            raise ScanRejected("nan_angle")
        if (ranges < 0).any():
            raise ScanRejected("negative_range")
        rmax = c.max_range if max_range is None else min(c.max_range, float(max_range))
        if not (math.isfinite(rmax) and rmax > c.min_range):
            raise ScanRejected("bad_max_range", str(max_range))
        # an all-zero or all-+inf scan is a scan with no return at all (open ground), not
        # garbage: it clears free space, and _step follows odometry instead of matching it
        valid = (ranges >= c.min_range) & (ranges < rmax)
        lx, ly, lyaw = c.laser_offset
        a = angles.astype(np.float64) + lyaw
        r = np.where(valid, ranges, 0.0).astype(np.float64)
        pts = np.column_stack([lx + r[valid] * np.cos(a[valid]), ly + r[valid] * np.sin(a[valid])])
        free_range = min(c.no_return_free_range, rmax)
        if free_range > 0 and np.count_nonzero(valid) <= c.no_return_max_returns * ranges.size:
            nr = ~valid & ((ranges == 0) | (ranges >= rmax))
            free = np.column_stack([lx + free_range * np.cos(a[nr]),
                                    ly + free_range * np.sin(a[nr])])
        else:
            free = np.zeros((0, 2))
        return np.ascontiguousarray(pts), free

    # ------------------------------------------------------------------ main entry
    def process(self, ranges: np.ndarray, angles: np.ndarray, stamp: float,
                odom_prior: tuple[float, float, float] | np.ndarray | None = None,
                max_range: float | None = None) -> tuple[np.ndarray, ScanQuality, bool]:
        """Use one scan; returns ``(pose (x, y, yaw) copy, quality, map_updated)``.

        ranges / angles: per beam, metres / radians in the laser frame (x forward, CCW).
        stamp: seconds; must increase.  odom_prior: an odometry pose (x, y, yaw) in the
        odometry's own frame; only its increment since the previous scan is used.
        max_range: the sensor's no-return reading (readings >= it are dropped).
        A rejected scan returns the unchanged pose, ``quality.ok`` False, and is counted
        in :attr:`rejected`; the state (map, pose, odometry reference) is untouched.
        """
        try:
            r = np.asarray(ranges, dtype=np.float32)
            a = np.asarray(angles, dtype=np.float32)
            st = float(stamp)
            if not math.isfinite(st):
                raise ScanRejected("bad_stamp", str(stamp))
            if self.last_stamp is not None and st <= self.last_stamp:
                raise ScanRejected("stale_stamp", f"{st} <= {self.last_stamp}")
            odom = None
            if odom_prior is not None:
                odom = np.asarray(odom_prior, dtype=np.float64).reshape(-1)
                if odom.shape != (3,) or not np.all(np.isfinite(odom)):
                    raise ScanRejected("bad_odometry", str(odom_prior))
            pts, free = self._valid_points(r, a, max_range)
            if (len(pts) < self.config.min_valid_beams and self._last_update_pose is not None
                    and (odom is None or self._last_odom is None)):
                # too few returns to match, and no odometry increment to follow
                raise ScanRejected("too_few_returns", f"{len(pts)} < {self.config.min_valid_beams}")
        except ScanRejected as exc:
            self.rejected[exc.reason] += 1
            return self.pose.copy(), ScanQuality(False, exc.reason, 0.0, refused=True), False
        except (TypeError, ValueError) as exc:
            self.rejected["bad_input"] += 1
            return (self.pose.copy(),
                    ScanQuality(False, f"bad_input: {exc}", 0.0, refused=True), False)
        return self._step(pts, free, st, odom)

    def _predict(self, odom: np.ndarray | None, stamp: float
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """Prior pose, and an alternative prior when the odometry looks implausible."""
        if odom is None or self._last_odom is None or self.last_stamp is None:
            return self.pose.copy(), None
        inc = relative(self._last_odom, odom)
        dt = stamp - self.last_stamp
        c = self.config
        predicted = compose(self.pose, inc)
        if (math.hypot(inc[0], inc[1]) > c.odom_max_speed * dt
                or abs(inc[2]) > c.odom_max_yaw_rate * dt):
            self.rejected["odometry_implausible"] += 1
            return self.pose.copy(), predicted
        return predicted, None

    def _step(self, pts: np.ndarray, free: np.ndarray, stamp: float,
              odom: np.ndarray | None) -> tuple[np.ndarray, ScanQuality, bool]:
        prior, alternative = self._predict(odom, stamp)
        self.last_points, self.last_free = pts, free
        trust_heading = (odom is not None and self._last_odom is not None
                         and alternative is None and self.last_stamp is not None
                         and stamp - self.last_stamp <= self.config.odom_gap)
        self.last_stamp = stamp
        if odom is not None:
            self._last_odom = odom.copy()
        self.scans_processed += 1
        if self._last_update_pose is None:          # first scan: it defines the map
            self.pose = prior
            updated = self._update_map(pts, free)
            return self.pose.copy(), ScanQuality(updated, "" if updated else "map_limit",
                                                 1.0 if updated else 0.0, len(pts)), updated
        if len(pts) < self.config.min_valid_beams:
            return self._unmatched(pts, free, prior, alternative)
        m = self._match(pts, prior, alternative, allow_wide=not trust_heading)
        self.last_match = m
        forced = False
        if not m.ok:
            self._consecutive_bad += 1
            self.rejected[f"match_{m.reason}"] += 1
            forced = self._consecutive_bad > self.config.max_consecutive_rejects
            if not forced:
                self.pose = prior
                return self.pose.copy(), self._quality(m, False, m.reason), False
            # After a run of rejections the vehicle must be able to map new ground.  With
            # plausible odometry, dead-reckon: in a feature-poor scene (an open field with one
            # truck) the matcher's estimate is exactly what cannot be trusted.  Without it,
            # take the matcher's own estimate when it has one.
            finite = bool(np.all(np.isfinite(m.estimate)))
            odometry_ok = odom is not None and alternative is None
            self.pose = prior if odometry_ok or not (finite and m.n_points) else m.estimate.copy()
        else:
            self.pose = m.pose.copy()
        self._consecutive_bad = 0
        updated = False
        if forced or self._moved_enough():
            updated = self._update_map(pts, free)
        return self.pose.copy(), self._quality(m, True, "forced" if forced else ""), updated

    def _unmatched(self, pts: np.ndarray, free: np.ndarray, prior: np.ndarray,
                   alternative: np.ndarray | None) -> tuple[np.ndarray, ScanQuality, bool]:
        """A scan with too few returns to match (open ground: nothing within range).  The
        pose follows the odometry increment, so it neither freezes nor falls behind; the free
        rays (and the few returns) go into the map after a move as usual.  An increment that
        looks implausible (``alternative``: the odometry's prediction) cannot be checked
        against the scan: the pose still follows it (dropping it would lose that distance for
        good: dead reckoning must integrate all of the odometry), but this scan stays out of
        the map.  Only as far as the vehicle could have flown in ``odom_gap`` at
        ``odom_max_speed``, though (a stalled fc/state catching up): a longer jump has no
        evidence behind it (an odometry glitch, a reset estimator) and the pose holds, counted
        as ``odometry_jump_held``."""
        self.rejected["unmatched_few_returns"] += 1
        if alternative is not None:
            c = self.config
            jump = alternative - self.pose
            if (math.hypot(jump[0], jump[1]) > c.odom_max_speed * c.odom_gap
                    or abs(wrap_angle(float(jump[2]))) > c.odom_max_yaw_rate * c.odom_gap):
                self.rejected["odometry_jump_held"] += 1
                alternative = prior
        self.pose = prior if alternative is None else alternative
        updated = False
        if alternative is None and (len(pts) or len(free)) and self._moved_enough():
            updated = self._update_map(pts, free)
        return self.pose.copy(), ScanQuality(True, "unmatched", 0.0, len(pts)), updated

    def _match(self, pts: np.ndarray, prior: np.ndarray, alternative: np.ndarray | None,
               allow_wide: bool) -> MatchResult:
        m = self.matcher.match(self.maps, pts, prior, allow_wide)
        if alternative is not None and (not m.ok or m.score < self.config.retry_below_score):
            alt = self.matcher.match(self.maps, pts, alternative, allow_wide)
            if alt.ok and (not m.ok or alt.support > m.support):
                return alt
        return m

    @staticmethod
    def _quality(m: MatchResult, ok: bool, reason: str) -> ScanQuality:
        return ScanQuality(ok, reason, m.score, m.n_points, m.min_eig, m.condition,
                           m.known_fraction)

    def _moved_enough(self) -> bool:
        assert self._last_update_pose is not None
        d = self.pose - self._last_update_pose
        return (math.hypot(d[0], d[1]) > self.config.map_update_distance
                or abs(wrap_angle(float(d[2]))) > self.config.map_update_angle)

    def _update_map(self, pts: np.ndarray, free: np.ndarray) -> bool:
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        R = np.array([[c, -s], [s, c]])
        ends = np.vstack([pts, free]) @ R.T + self.pose[:2]
        hit = np.zeros(len(ends), dtype=np.bool_)
        hit[:len(pts)] = True
        lx, ly, _ = self.config.laser_offset
        sensor = R @ np.array([lx, ly]) + self.pose[:2]
        try:
            self.maps.update((float(sensor[0]), float(sensor[1])), ends, hit, weak_from=len(pts))
        except GridLimitError:
            self.rejected["map_limit"] += 1
            return False
        self._last_update_pose = self.pose.copy()
        self.map_updates += 1
        return True

    # ------------------------------------------------------------------ state access
    def state(self) -> dict:
        """Small-state snapshot (for persistence and health): pose and counters."""
        return {
            "pose": self.pose.copy(),
            "last_update_pose": (None if self._last_update_pose is None
                                 else self._last_update_pose.copy()),
            "last_odom": None if self._last_odom is None else self._last_odom.copy(),
            "last_stamp": self.last_stamp,
            "scans_processed": self.scans_processed,
            "map_updates": self.map_updates,
            "rejected": dict(self.rejected),
        }
