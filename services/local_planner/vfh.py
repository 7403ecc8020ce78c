"""Vector Field Histogram obstacle avoidance (seed paper section 2.2.3, hardened with VFH+).

Pure core: numpy in, numpy out, no Zenoh.  One :class:`VectorFieldHistogram` instance per
vehicle holds the small amount of memory VFH+ needs (the previous binary histogram and the
previous choice); :meth:`VectorFieldHistogram.decide` turns one lidar scan plus the vehicle
pose/velocity and the global-path direction into a :class:`VfhDecision`.

Pipeline (numbers refer to the seed paper, VFH+ is Ulrich & Borenstein 1998):

1. Obstacle points (Eq. 1): every valid beam ``(theta_i, d_i)`` in the vehicle frame becomes a
   point at ENU bearing ``beta_i = yaw + theta_i`` and distance ``d_i``.  A beam of +inf had no
   return (``lidar/scan``'s marker): nothing within the scan's range, so it is free and counted
   in :attr:`VfhDecision.n_no_return` (when the scan's range is shorter than ``d_max`` it
   counts as an obstacle at that range instead: beyond it nothing was seen).  Beams that are
   NaN, -inf, shorter than ``range_min`` (0 included) or longer than ``range_max`` are
   dropped and counted in :attr:`VfhDecision.n_invalid`.
2. Sector index (Eq. 2): ``k = int(beta / alpha)`` with ``beta`` wrapped into ``[0, 2 pi)``.
   Sector ``k`` covers bearings ``[k alpha, (k + 1) alpha)``; the histogram is kept in the
   world (ENU) frame so that its memory stays aligned while the vehicle yaws.
3. Magnitude (Eq. 3): ``m = c^2 (a - b d)`` with ``a - b d_max = 0``; obstacles beyond the
   avoidance range ``d_max`` weigh nothing.  A lidar return is certain, so ``c = 1`` by
   default, and ``a = 1`` so that magnitudes (and thresholds) live in ``[0, 1]``.  Each sector
   takes the magnitude of its *closest* obstacle (max, not sum), so the histogram does not
   depend on the beam density (360 and 1600 beams give the same picture).
4. Enlargement (VFH+): an obstacle at distance ``d`` is grown by ``r = vehicle_radius +
   safety_margin`` and blocks every sector whose centre lies within ``beta +- asin(r / d)``
   (``beta`` known to a sub-bin, whose half-width is added so the test stays conservative);
   an obstacle closer than ``r`` blocks the whole half plane towards it (the vehicle may still
   back off).
5. Smoothing (VFH, triangular window of half-width ``smoothing_l``).  The decision uses the
   element-wise maximum of the enlarged and the smoothed histograms, so smoothing spreads an
   obstacle into its neighbours but never weakens a peak (a thin pole stays blocked).
6. Binary histogram with hysteresis (VFH+): blocked above ``threshold_high``, free below
   ``threshold_low``, otherwise as in the previous decision (memory).
7. Room along the path (beyond VFH+): when the path direction's sector is blocked but the global
   path ahead keeps ``path_clearance`` from every return of the scan, the vehicle flies towards
   the carrot, or a nearer point of the path, whose line keeps that clearance too: the
   thresholds block anything within 3.6 m, so a 3 m gap seen at an angle, or a 2.5 m corridor,
   is closed in the histogram although the vehicle fits through with its margin.  Else:
8. Candidates (VFH+): runs of free sectors are valleys.  A wide valley (more than ``wide_valley``
   sectors) offers its two borders moved ``wide_valley / 2`` sectors inwards plus the target
   direction if it lies between them; a narrow valley offers its centre.
9. Cost (VFH+): ``mu_target * |c - target| + mu_heading * |c - heading| + mu_previous * |c -
   previous|`` (angles on the circle); the cheapest candidate wins.
10. Output: the chosen (avoidance) unit vector blended with the global-path unit vector when the
   path direction is itself free; speed limited by clearance near the chosen direction (VFH's
   ``V' = V_max (1 - h_c / h_m)``, plus a braking-distance limit on the free travel along it)
   and by the turn; zero velocity when every sector is blocked and the path has no room.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zenav.settings import Settings, setting

TWO_PI = 2.0 * math.pi

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def wrap_pi(angle: float) -> float:
    """Wrap an angle to ``(-pi, pi]``."""
    wrapped = math.remainder(angle, TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


def angle_diff(a: float, b: float) -> float:
    """Absolute angular distance between two angles, in ``[0, pi]``."""
    return abs(wrap_pi(a - b))


@dataclass(frozen=True)
class VfhConfig(Settings):
    """Tuning of the VFH+ planner (``[services.local_planner.vfh]``).  Defaults suit a ~8 kg
    octocopter of radius 0.55 m flying at 1-2 m/s with a 360 degree lidar of 0.2-25 m range
    scanning at ~10 Hz."""

    sector_deg: float = setting(5.0, "angular width alpha of a histogram sector (360 / 5 = 72 sectors, as in "
                                "VFH+); must divide 360", unit="deg", gt=0, le=360)
    sub_bins: int = setting(4, "beams are first reduced to this many bins per sector (closest return per bin) "
                            "before enlargement; more bins: less angular quantisation, slightly more work", ge=1)
    d_max: float = setting(6.0, "avoidance range: obstacles farther away do not weigh (a - b d_max = 0)",
                           unit="m", gt=0)
    a: float = setting(1.0, "Eq. 3 constant a, the magnitude of an obstacle at distance 0 (b = a / d_max "
                       "follows); the thresholds are in its units", gt=0)
    certainty: float = setting(1.0, "Eq. 3 certainty c of a lidar return (1: a return is an obstacle)",
                               gt=0, le=1)
    vehicle_radius: float = setting(0.55, "radius of the vehicle's circumscribed circle, props included",
                                    unit="m", ge=0)
    safety_margin: float = setting(0.6, "extra obstacle enlargement beyond the vehicle radius (the closed-loop "
                                   "tests ask for >= 0.5 m surface clearance; the extra 0.1 m absorbs sector "
                                   "quantisation and braking lag)", unit="m", ge=0)
    smoothing_l: int = setting(2, "half-width l of the VFH triangular smoothing window (0 disables)",
                               unit="sectors", ge=0)
    threshold_high: float = setting(0.4, "a sector becomes blocked above this magnitude, in the units of a (with "
                                    "the defaults: an obstacle closer than d_max (1 - 0.4 / a) = 3.6 m); "
                                    ">= threshold_low", ge=0)
    threshold_low: float = setting(0.25, "a sector becomes free again below this magnitude (with the defaults: "
                                   "no obstacle closer than 4.5 m)", ge=0)
    wide_valley: int = setting(6, "s_max of VFH+: valleys wider than this are wide, their border candidates sit "
                               "s_max / 2 sectors inside (VFH+ used 16 with less conservative enlargement; 6 keeps "
                               "detours short)", unit="sectors", ge=1)
    min_valley: int = setting(1, "valleys narrower than this are ignored", unit="sectors", ge=1)
    mu_target: float = setting(5.0, "cost weight for deviating from the global-path (target) direction", ge=0)
    mu_heading: float = setting(2.0, "cost weight for turning away from the current heading (direction of "
                                "motion)", ge=0)
    mu_previous: float = setting(2.0, "cost weight for switching away from the previous choice (stops "
                                 "flip-flopping)", ge=0)
    blend: float = setting(0.5, "weight of the avoidance vector when blended with a free global-path vector "
                           "(0: follow the path vector, 1: pure avoidance); a blocked path vector is never "
                           "blended in", ge=0, le=1)
    # Why path_clearance: the thresholds block a sector with anything closer than 3.6 m in it,
    # enlarged; seen at an angle from 2-4 m away, a 3 m gap between a shelf and a wall is closed in
    # the histogram, every sector but the way back is blocked, and the vehicle shuttles in front of
    # a gap its global path goes through.  When the path ahead keeps this clearance in the scan
    # itself (the global planner's 1.05 m: vehicle radius and the mission's 0.5 m; the
    # enlargement's 1.15 m stops it in gaps the planner passes), the vehicle flies towards a point
    # of the path whose line keeps the enlargement (follow_free_travel); a path that runs into
    # something (a wall the map did not have) gets the histogram's avoidance as before.
    path_clearance: float = setting(1.05, "centre distance the global path ahead must keep from every return of "
                                    "the scan for the vehicle to fly along it although its sector is blocked (a "
                                    "gap seen at an angle is closed in the histogram); the global planner's "
                                    "1.05 m; at most vehicle_radius + safety_margin; 0 disables",
                                    unit="m", ge=0)
    follow_free_travel: float = setting(2.0, "how far the line to a path point must keep the enlargement "
                                        "(vehicle_radius + safety_margin) to be flown that way (or the distance "
                                        "to the point plus stop_margin, if less)", unit="m", ge=0)
    room_min_clearance: float = setting(0.45, "a vehicle already nearer than the enlargement to a return (a gust, "
                                        "a cut corner) may still fly along the path when the line to the path "
                                        "point keeps its present distance less 2 cm, and that is at least this "
                                        "surface clearance; otherwise it brakes there for good", unit="m", ge=0)
    v_max: float = setting(2.0, "speed cap", unit="m/s", gt=0)
    v_min_factor: float = setting(0.25, "speed factor left at full obstacle magnitude near the chosen direction "
                                  "(VFH's V')", ge=0, le=1)
    clearance_cone_deg: float = setting(30.0, "half-width of the cone round the chosen direction whose magnitude "
                                        "slows the vehicle", unit="deg", ge=0)
    brake_decel: float = setting(1.5, "deceleration of the braking-distance speed limit along the chosen "
                                 "direction", unit="m/s^2", gt=0)
    stop_margin: float = setting(0.3, "free travel kept in reserve by the braking-distance limit", unit="m", ge=0)
    turn_slow_deg: float = setting(90.0, "a turn this large (or larger) away from the current motion slows to "
                                   "turn_min_factor", unit="deg", gt=0)
    turn_min_factor: float = setting(0.3, "speed factor at a turn of turn_slow_deg or more", ge=0, le=1)
    heading_speed_min: float = setting(0.3, "below this speed the yaw, not the velocity, is the current heading",
                                       unit="m/s", ge=0)
    yaw_gain: float = setting(1.5, "P gain from yaw error to yaw rate (the nose points along the motion)",
                              unit="1/s", ge=0)
    yaw_rate_max: float = setting(1.0, "yaw rate cap", unit="rad/s", ge=0)
    range_min: float = setting(0.2, "shorter lidar returns are invalid (dropped, counted)", unit="m", ge=0)
    range_max: float = setting(25.0, "longer lidar returns are invalid (dropped, counted); > range_min",
                               unit="m", gt=0)
    blind_sectors_deg: tuple[tuple[float, float], ...] = setting(
        (), "vehicle-frame bearing intervals [from, to] (CCW from forward, may wrap past 180) whose returns are "
        "dropped, e.g. where the lidar sees the vehicle's own arms or legs", unit="deg")

    def __post_init__(self) -> None:
        super().__post_init__()
        checks = {
            "sector_deg must divide 360": abs(360.0 / self.sector_deg - round(360.0 / self.sector_deg)) < 1e-9,
            "0 <= threshold_low <= threshold_high": self.threshold_low <= self.threshold_high,
            "0 <= path_clearance <= vehicle_radius + safety_margin":
                self.path_clearance <= self.vehicle_radius + self.safety_margin,
            "0 <= range_min < range_max": self.range_min < self.range_max,
        }
        for interval in self.blind_sectors_deg:
            if len(interval) != 2 or not all(math.isfinite(float(v)) for v in interval):
                checks["blind_sectors_deg are (from, to) pairs of finite degrees"] = False
        failed = [name for name, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"invalid VfhConfig: {', '.join(failed)}")

    @property
    def n_sectors(self) -> int:
        return int(round(360.0 / self.sector_deg))

    @property
    def alpha(self) -> float:
        """Sector width (rad)."""
        return math.radians(self.sector_deg)

    @property
    def b(self) -> float:
        """Eq. 3 constant ``b`` from ``a - b d_max = 0``."""
        return self.a / self.d_max

    @property
    def enlarge_radius(self) -> float:
        """Obstacle enlargement radius ``r = vehicle_radius + safety_margin`` (m)."""
        return self.vehicle_radius + self.safety_margin


class VfhStatus(str, enum.Enum):
    """Why the decision is what it is."""

    CLEAR = "clear"
    """The global-path direction is free: the vehicle goes (about) where the path says."""
    AVOIDING = "avoiding"
    """The path direction is blocked: the vehicle steers through the best free valley."""
    BLOCKED = "blocked"
    """Every sector is blocked (or no valley is wide enough): zero velocity."""
    HOLD = "hold"
    """The caller asked for zero speed (no target): zero velocity, histogram still computed."""


@dataclass(frozen=True)
class VfhDecision:
    """One VFH decision.  Angles are ENU (CCW from east), velocities ENU m/s."""

    status: VfhStatus
    direction: float
    """Chosen direction of motion (rad, ENU); NaN when there is none (blocked / hold)."""
    velocity: FloatArray
    """Horizontal velocity setpoint ``[vx, vy]`` (m/s, ENU)."""
    speed: float
    """Norm of :attr:`velocity` (m/s)."""
    yaw_rate: float
    """Yaw rate setpoint (rad/s, CCW positive) turning the nose towards the motion."""
    histogram: FloatArray
    """Per-sector magnitude in ``[0, a]`` (enlarged, smoothed), world frame: sector ``k`` covers
    bearings ``[k alpha, (k+1) alpha)``.  For display and logging."""
    blocked: BoolArray
    """Per-sector binary histogram after hysteresis (True = blocked), world frame."""
    target_direction: float
    """The global-path direction that was asked for (rad, ENU)."""
    clearance: float
    """Distance (m) from the vehicle surface to the closest valid return (inf if none)."""
    free_travel: float
    """Free travel (m) along the chosen direction before the enlarged vehicle touches a return
    inside the avoidance range (inf if none is in the way, or no direction)."""
    n_points: int
    """Valid returns used."""
    n_invalid: int
    """Returns dropped as NaN / -inf / out of range / blind sector."""
    reason: str
    """Human-readable explanation of the decision."""
    n_no_return: int = 0
    """Beams with no return (+inf): free up to the scan's range."""


@dataclass
class _Memory:
    blocked: BoolArray | None = None
    previous_direction: float | None = None


@dataclass(frozen=True)
class _Geometry:
    """Per-config constant tables, computed once."""

    bin_centres: FloatArray
    bin_half_width: float
    sector_centres: FloatArray
    bin_to_sector: FloatArray
    """``|bin centre - sector centre|`` on the circle, shape (n_bins, n_sectors)."""
    smoothing_kernel: FloatArray


def _make_geometry(cfg: VfhConfig) -> _Geometry:
    n_sec = cfg.n_sectors
    n_bins = n_sec * cfg.sub_bins
    bin_w = TWO_PI / n_bins
    bin_centres = (np.arange(n_bins) + 0.5) * bin_w
    sector_centres = (np.arange(n_sec) + 0.5) * cfg.alpha
    diff = np.abs(bin_centres[:, None] - sector_centres[None, :])
    diff = np.minimum(diff, TWO_PI - diff)
    l = cfg.smoothing_l
    kernel = np.array([l + 1 - abs(i) for i in range(-l, l + 1)], dtype=np.float64)
    kernel /= kernel.sum()
    return _Geometry(bin_centres, bin_w / 2.0, sector_centres, diff, kernel)


class VectorFieldHistogram:
    """VFH+ planner with memory (binary histogram and previous choice) between decisions."""

    def __init__(self, config: VfhConfig | None = None) -> None:
        self.config = config or VfhConfig()
        self._geo = _make_geometry(self.config)
        self._memory = _Memory()

    def reset(self) -> None:
        """Forget the hysteresis memory and the previous choice (e.g. after a long gap)."""
        self._memory = _Memory()

    # ------------------------------------------------------------------ public API
    def decide(
        self,
        angles: NDArray[np.floating],
        ranges: NDArray[np.floating],
        pose: tuple[float, float, float] | NDArray[np.floating],
        velocity: tuple[float, float] | NDArray[np.floating],
        target_direction: float,
        desired_speed: float,
        no_return_range: float = math.inf,
        path_ahead: NDArray[np.floating] | None = None,
        carrots: NDArray[np.floating] | None = None,
    ) -> VfhDecision:
        """Choose a direction and a speed for one scan.

        ``angles``/``ranges``: beams in the vehicle frame (rad CCW from forward, m), same shape.
        ``pose``: ``(x, y, yaw)`` ENU (only yaw is used: the histogram is vehicle-centred).
        ``velocity``: current ``(vx, vy)`` (or ``(vx, vy, vz)``) ENU (m/s); its direction is
        the heading when moving faster than ``heading_speed_min``, else the yaw is.
        ``target_direction``: global-path direction (rad, ENU).
        ``desired_speed``: speed the path follower asks for (m/s, >= 0; 0 means hold).
        ``no_return_range``: how far a no-return (+inf) beam saw nothing (the scan's
        ``range_max``, m; inf: farther than anything that matters).
        ``path_ahead``: the global path's next metres ``(K, 2)`` ENU from the vehicle's
        projection on it, and ``carrots``: points of it ``(M, 2)``, the carrot (the target) first,
        then nearer ones: with both, a blocked target sector is flown anyway towards the first
        carrot whose line keeps ``path_clearance`` for ``follow_free_travel``, when the path
        ahead keeps it too (``pose`` x, y place them).
        Raises ValueError on malformed input (shapes, NaN pose/target/speed).
        """
        ang, rng = self._validate_scan(angles, ranges)
        pose_arr = np.asarray(pose, dtype=np.float64).reshape(-1)
        if pose_arr.shape != (3,):
            raise ValueError(f"pose must be (x, y, yaw), got {pose!r}")
        yaw = self._finite("pose yaw", pose_arr[2])
        vel = np.asarray(velocity, dtype=np.float64).reshape(-1)[:2]
        if vel.shape != (2,) or not np.all(np.isfinite(vel)):
            raise ValueError(f"velocity must be (vx, vy[, vz]) finite, got {velocity!r}")
        target = self._finite("target_direction", target_direction)
        want = self._finite("desired_speed", desired_speed)
        if want < 0.0:
            raise ValueError(f"desired_speed must be >= 0, got {want}")

        nr_range = float(no_return_range)
        if math.isnan(nr_range) or nr_range <= 0.0:
            raise ValueError(f"no_return_range must be > 0, got {no_return_range!r}")
        cfg = self.config
        valid = np.isfinite(rng) & (rng >= cfg.range_min) & (rng <= cfg.range_max)
        no_return = np.isposinf(rng)
        if cfg.blind_sectors_deg:
            blind = self._blind(ang)
            valid &= ~blind
            no_return &= ~blind
        n_no_return = int(np.count_nonzero(no_return))
        n_invalid = int(rng.size - np.count_nonzero(valid) - n_no_return)
        if n_no_return and nr_range < cfg.d_max:
            # a sensor that sees less far than the avoidance range: past its range nothing is
            # known, so a no-return beam is as good as an obstacle at that range
            rng = np.where(no_return, nr_range, rng)
            valid |= no_return
        dist = rng[valid]
        clearance = float(dist.min() - cfg.vehicle_radius) if dist.size else math.inf
        near = valid & (rng < cfg.d_max)  # only returns inside the avoidance range matter
        bearing = np.mod(ang[near] + yaw, TWO_PI)
        dist_near = rng[near]

        histogram = self._histogram(bearing, dist_near)
        blocked = self._hysteresis(histogram)
        heading = self._heading(vel, yaw)

        common = dict(
            histogram=histogram,
            blocked=blocked,
            target_direction=target,
            clearance=clearance,
            n_points=int(dist.size),
            n_invalid=n_invalid,
            n_no_return=n_no_return,
        )
        target_free = not blocked[self._sector_of(target)]
        # blocked in the histogram, yet the path ahead keeps its clearance in this very scan
        room, room_travel = None, math.inf
        if not target_free and want > 0.0 and cfg.path_clearance > 0.0 and path_ahead is not None \
                and carrots is not None:
            radius = min(cfg.enlarge_radius, (dist.min() if dist.size else math.inf) - 0.02)
            if radius >= cfg.vehicle_radius + cfg.room_min_clearance:
                room, room_travel = self._room(bearing, dist_near, pose_arr[:2], path_ahead, carrots, radius)
        if blocked.all() and room is None:
            self._memory.previous_direction = None
            return self._stop(VfhStatus.BLOCKED, "every sector is blocked", **common)
        if room is not None:
            direction = room
        else:
            choice = self._choose(blocked, target, heading)
            if choice is None:
                self._memory.previous_direction = None
                return self._stop(VfhStatus.BLOCKED, "no valley wide enough", **common)
            if want == 0.0:
                return self._stop(VfhStatus.HOLD, "zero desired speed", **common)
            direction = self._blend(choice, target, target_free, blocked)
        self._memory.previous_direction = direction
        free_travel = room_travel if room is not None else self._free_travel(bearing, dist_near, direction)
        speed = self._speed(want, histogram, direction, heading, vel, free_travel)
        status = VfhStatus.CLEAR if (target_free or room is not None) else VfhStatus.AVOIDING
        reason = ("path direction free" if target_free else
                  f"path clear in the scan, flying along it ({free_travel:.1f} m free)" if room is not None else
                  "path direction blocked, steering round")
        if speed == 0.0:
            reason += "; braking: no free travel"
        velocity_out = speed * np.array([math.cos(direction), math.sin(direction)])
        return VfhDecision(
            status=status,
            direction=direction,
            velocity=velocity_out,
            speed=speed,
            yaw_rate=self._yaw_rate(yaw, direction),
            free_travel=free_travel,
            reason=reason,
            **common,
        )

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _finite(name: str, value: float) -> float:
        out = float(value)
        if not math.isfinite(out):
            raise ValueError(f"{name} must be finite, got {value!r}")
        return out

    @staticmethod
    def _validate_scan(
        angles: NDArray[np.floating], ranges: NDArray[np.floating]
    ) -> tuple[FloatArray, FloatArray]:
        ang = np.asarray(angles, dtype=np.float64)
        rng = np.asarray(ranges, dtype=np.float64)
        if ang.ndim != 1 or rng.ndim != 1 or ang.shape != rng.shape:
            raise ValueError(
                f"angles and ranges must be 1-D of equal length, got {ang.shape} and {rng.shape}"
            )
        if not np.all(np.isfinite(ang)):
            raise ValueError("scan angles must be finite")
        return ang, rng

    def _blind(self, angles: FloatArray) -> BoolArray:
        """Beams inside a configured blind interval (vehicle frame)."""
        blind = np.zeros(angles.shape, dtype=bool)
        for start, end in self.config.blind_sectors_deg:
            lo = math.radians(start) % TWO_PI
            width = (math.radians(end) - math.radians(start)) % TWO_PI
            blind |= np.mod(angles - lo, TWO_PI) <= width
        return blind

    # ------------------------------------------------------------------ histogram
    def _histogram(self, bearing: FloatArray, dist: FloatArray) -> FloatArray:
        """Eq. 1-3 + enlargement + smoothing: per-sector magnitude in ``[0, a]``."""
        cfg, geo = self.config, self._geo
        n_bins = geo.bin_centres.size
        if dist.size == 0:
            return np.zeros(cfg.n_sectors)
        bins = (bearing / (2.0 * geo.bin_half_width)).astype(np.intp) % n_bins
        closest = np.full(n_bins, np.inf)
        np.minimum.at(closest, bins, dist)
        occupied = np.flatnonzero(np.isfinite(closest))
        d = closest[occupied]
        magnitude = cfg.certainty**2 * (cfg.a - cfg.b * d)
        ratio = np.minimum(cfg.enlarge_radius / np.maximum(d, 1e-6), 1.0)  # range_min may be 0
        gamma = np.where(ratio < 1.0, np.arcsin(ratio), math.pi / 2.0)
        # A sector is hit when its centre lies within the enlarged arc of any part of the bin
        # (VFH+'s sector-centre rule; the safety margin absorbs the half-sector in between).
        reach = gamma + geo.bin_half_width
        hit = geo.bin_to_sector[occupied] <= reach[:, None]
        enlarged = np.where(hit, magnitude[:, None], 0.0).max(axis=0)
        return np.maximum(enlarged, self._smooth(enlarged))

    def _smooth(self, h: FloatArray) -> FloatArray:
        l = self.config.smoothing_l
        if l == 0:
            return h
        padded = np.concatenate((h[-l:], h, h[:l]))
        return np.convolve(padded, self._geo.smoothing_kernel, mode="valid")

    def _hysteresis(self, histogram: FloatArray) -> BoolArray:
        cfg = self.config
        previous = self._memory.blocked
        if previous is None:
            previous = histogram > 0.5 * (cfg.threshold_low + cfg.threshold_high)
        blocked = np.where(
            histogram > cfg.threshold_high,
            True,
            np.where(histogram < cfg.threshold_low, False, previous),
        )
        self._memory.blocked = blocked
        return blocked

    # ------------------------------------------------------------------ selection
    def _sector_of(self, angle: float) -> int:
        return int((angle % TWO_PI) / self.config.alpha) % self.config.n_sectors

    def _heading(self, vel: FloatArray, yaw: float) -> float:
        if math.hypot(vel[0], vel[1]) >= self.config.heading_speed_min:
            return math.atan2(vel[1], vel[0])
        return yaw

    def _valleys(self, blocked: BoolArray) -> list[tuple[int, int]]:
        """Runs of free sectors as ``(start, length)``; start is the most clockwise sector.
        A run may wrap past sector 0.  An all-free histogram is one valley of full length."""
        n = blocked.size
        free = ~blocked
        if free.all():
            return [(0, n)]
        first_blocked = int(np.flatnonzero(blocked)[0])
        rolled = np.roll(free, -first_blocked)  # starts with a blocked sector
        edges = np.diff(np.concatenate(([0], rolled.astype(np.int8), [0])))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        return [
            (int((s + first_blocked) % n), int(e - s))
            for s, e in zip(starts, ends)
            if e - s >= self.config.min_valley
        ]

    def _candidates(self, blocked: BoolArray, target: float) -> list[float]:
        cfg = self.config
        alpha = cfg.alpha
        out: list[float] = []
        for start, length in self._valleys(blocked):
            if length == cfg.n_sectors:
                return [target]
            if length > cfg.wide_valley:
                half = cfg.wide_valley / 2.0
                right = (start + half) * alpha  # border moved inwards (CCW)
                left = (start + length - half) * alpha
                out += [right, left]
                offset = (target - start * alpha) % TWO_PI
                if half * alpha <= offset <= (length - half) * alpha:
                    out.append(target)
            else:
                out.append((start + length / 2.0) * alpha)
        return [wrap_pi(c) for c in out]

    def _choose(self, blocked: BoolArray, target: float, heading: float) -> float | None:
        cfg = self.config
        candidates = self._candidates(blocked, target)
        if not candidates:
            return None
        previous = self._memory.previous_direction
        best, best_cost = None, math.inf
        for c in candidates:
            cost = cfg.mu_target * angle_diff(c, target) + cfg.mu_heading * angle_diff(c, heading)
            if previous is not None:
                cost += cfg.mu_previous * angle_diff(c, previous)
            if cost < best_cost - 1e-12:
                best, best_cost = c, cost
        return best

    def _blend(self, choice: float, target: float, target_free: bool, blocked: BoolArray) -> float:
        """Blend the avoidance direction with a free path direction; never into a blocked sector."""
        w = self.config.blend
        if not target_free or w >= 1.0 or angle_diff(choice, target) < 1e-9:
            return choice
        x = w * math.cos(choice) + (1.0 - w) * math.cos(target)
        y = w * math.sin(choice) + (1.0 - w) * math.sin(target)
        if math.hypot(x, y) < 1e-9:
            return choice
        blended = math.atan2(y, x)
        return choice if blocked[self._sector_of(blended)] else blended

    # ------------------------------------------------------------------ speed / yaw
    def _room(self, bearing: FloatArray, dist: FloatArray, xy: FloatArray, path_ahead: NDArray[np.floating],
              carrots: NDArray[np.floating], radius: float) -> tuple[float | None, float]:
        """The direction towards the first of ``carrots`` whose line keeps ``radius`` from the
        returns for ``follow_free_travel`` (or to the carrot plus ``stop_margin``), if the
        polyline ``path_ahead`` keeps ``path_clearance`` from every return (the full clearance,
        whatever the vehicle's own: the path pulls it back out), and its free travel at that
        radius; (None, inf) when there is none."""
        cfg = self.config
        path = np.asarray(path_ahead, dtype=np.float64).reshape(-1, 2) - xy
        pts = np.asarray(carrots, dtype=np.float64).reshape(-1, 2) - xy
        if not (np.all(np.isfinite(path)) and np.all(np.isfinite(pts))) or len(pts) == 0:
            return None, math.inf
        if dist.size and len(path):
            obs = dist[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=-1)
            if _polyline_distance(obs, path) <= cfg.path_clearance:
                return None, math.inf
        for p in pts:
            reach = float(np.hypot(p[0], p[1]))
            if reach < 1e-6:
                continue
            way = math.atan2(p[1], p[0])
            need = min(cfg.follow_free_travel, reach + cfg.stop_margin)
            travel = self._free_travel(bearing, dist, way, radius)
            if travel >= need:
                return way, travel
        return None, math.inf

    def _free_travel(self, bearing: FloatArray, dist: FloatArray, direction: float,
                     radius: float | None = None) -> float:
        """Distance along ``direction`` before the disc of ``radius`` (default the enlargement
        ``enlarge_radius``) around the vehicle touches a return (a swept corridor of that
        half-width), from the returns inside the avoidance range; inf when none of them is in it."""
        if dist.size == 0:
            return math.inf
        r = self.config.enlarge_radius if radius is None else radius
        rel = bearing - direction
        forward = dist * np.cos(rel)
        lateral = np.abs(dist * np.sin(rel))
        # Moving along `direction` only brings the vehicle closer to returns ahead of it; one
        # behind (even inside the enlarged disc) recedes and does not limit the travel.
        ahead = (lateral < r) & (forward > 0.0)
        if not np.any(ahead):
            return math.inf
        along = forward[ahead] - np.sqrt(r * r - lateral[ahead] ** 2)
        return float(max(along.min(), 0.0))

    def _speed(
        self,
        want: float,
        histogram: FloatArray,
        direction: float,
        heading: float,
        vel: FloatArray,
        free_travel: float,
    ) -> float:
        cfg, geo = self.config, self._geo
        near = np.abs(geo.sector_centres - direction % TWO_PI)
        near = np.minimum(near, TWO_PI - near)
        cone = histogram[near <= math.radians(cfg.clearance_cone_deg) + cfg.alpha / 2.0]
        h_c = float(cone.max()) if cone.size else 0.0
        clear_factor = 1.0 - (1.0 - cfg.v_min_factor) * min(h_c / cfg.a, 1.0)
        turn_factor = 1.0
        if math.hypot(vel[0], vel[1]) >= cfg.heading_speed_min:
            turn = min(angle_diff(direction, heading) / math.radians(cfg.turn_slow_deg), 1.0)
            turn_factor = 1.0 - (1.0 - cfg.turn_min_factor) * turn
        brake_limit = math.sqrt(2.0 * cfg.brake_decel * max(free_travel - cfg.stop_margin, 0.0))
        speed = min(want, cfg.v_max) * clear_factor * turn_factor
        return float(min(speed, brake_limit))

    def _yaw_rate(self, yaw: float, direction: float) -> float:
        cfg = self.config
        rate = cfg.yaw_gain * wrap_pi(direction - yaw)
        return float(np.clip(rate, -cfg.yaw_rate_max, cfg.yaw_rate_max))

    def _stop(self, status: VfhStatus, reason: str, **common: object) -> VfhDecision:
        return VfhDecision(
            status=status,
            direction=math.nan,
            velocity=np.zeros(2),
            speed=0.0,
            yaw_rate=0.0,
            free_travel=math.inf,
            reason=reason,
            **common,  # type: ignore[arg-type]
        )


def _polyline_distance(points: FloatArray, path: FloatArray) -> float:
    """Smallest distance from any of ``points`` (N, 2) to the polyline ``path`` (K, 2)."""
    if len(points) == 0:
        return math.inf
    if len(path) == 1:
        return float(np.hypot(*(points - path[0]).T).min())
    a, b = path[:-1], path[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    t = np.clip(np.einsum("nkj,kj->nk", points[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return float(np.hypot(*(points[:, None, :] - closest).transpose(2, 0, 1)).min())
