"""The mapper's settings (``[services.mapper]``), each with its one default.

:class:`MapperSettings` is the table: the SLAM front end's keys (:class:`SlamConfig`), how the
map goes out (:class:`PublishConfig`) and the shell's own keys, flat; the sub-tables are the
cores' configurations: ``matcher`` (:class:`MatcherConfig`), ``grid`` (:class:`GridParams`),
``backend`` (:class:`BackendConfig`) and ``backend.window`` (:class:`SearchWindow`).

The cores' configuration classes live here, not beside their numba kernels (and gtsam), so
that the shell loads and checks its settings before it imports any of those; ``grid``,
``matcher``, ``slam``, ``loopsearch``, ``backend`` and ``tiles`` import them from here and
still export them under their old names.  Imports nothing of Zenoh, nothing of the shell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from zenav.config import ConfigError
from zenav.settings import Settings, setting

T = TypeVar("T")


def logodds(p: float) -> float:
    """Log-odds ``ln(p / (1 - p))`` of a probability in (0, 1)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    return math.log(p / (1.0 - p))


# --------------------------------------------------------------------------- front end


@dataclass(frozen=True)
class GridParams(Settings):
    """Sensor model of the grid update, as probabilities (Hector's update factors): the
    inverse sensor model for a traversed cell and an end point's cell; the log-odds are
    clamped so that a map stays able to forget moved obstacles."""

    p_free: float = setting(0.4, "occupancy probability a ray gives each cell it passes through (the free update)",
                            gt=0, lt=0.5)
    p_occ: float = setting(0.9, "occupancy probability a return gives its end point's cell (the occupied update)",
                           gt=0.5, lt=1)
    l_min: float = setting(-4.0, "lower clamp of a cell's log-odds: how sure of free a cell can get", lt=0)
    l_max: float = setting(4.0, "upper clamp of a cell's log-odds: how sure of occupied a cell can get", gt=0)

    @property
    def l_free(self) -> float:
        return logodds(self.p_free)

    @property
    def l_occ(self) -> float:
        return logodds(self.p_occ)


@dataclass(frozen=True)
class MatcherConfig(Settings):
    """Gauss-Newton and match-quality settings of the scan matcher (``matcher.py``).

    The prior's information matrix is ``W = weight * n_points``.  When the Gauss-Newton result
    from the prior scores below ``search_below_score`` (or fails), a correlative search on the
    coarsest level seeds a second Gauss-Newton run and the better result wins: Gauss-Newton
    alone converges only within about 0.1 rad, too little for a fast turn with poor odometry.
    When even that has a support (score x known fraction) below ``wide_search_below_score`` and
    the caller allows it, a search over all headings follows (a robot that turned during a gap
    in the data); its heading may differ from the prior's by any amount, its position by at
    most ``max_correction_xy``; it wins only with a support ``wide_search_margin`` above the
    local result (:attr:`~.matcher.MatchResult.support`).
    """

    iterations_coarse: int = setting(4, "Gauss-Newton steps on each coarser level (a level stops early when a "
                                     "step is below the step tolerances)", ge=0)
    iterations_fine: int = setting(6, "Gauss-Newton steps on the finest level", ge=1)
    max_step_yaw: float = setting(0.2, "clamp of one Gauss-Newton rotation step (Hector uses 0.2)", unit="rad", gt=0)
    step_tol_xy: float = setting(1e-4, "a level stops once a step moves less than this (and turns less than "
                                 "step_tol_yaw)", unit="m", ge=0)
    step_tol_yaw: float = setting(1e-4, "a level stops once a step turns less than this (and moves less than "
                                  "step_tol_xy)", unit="rad", ge=0)
    prior_weight_xy: float = setting(0.0, "how much the odometry prior's position counts against the scan, per "
                                     "end point (0: not at all; keeps a corridor from sliding)", ge=0)
    prior_weight_yaw: float = setting(0.0, "how much the odometry prior's heading counts against the scan, per "
                                      "end point (0: not at all)", ge=0)
    min_points: int = setting(20, "a match with fewer end points on the map is bad", ge=0)
    min_score: float = setting(0.4, "a match whose end points' mean occupancy probability on observed cells is "
                               "below this is bad (a good match scores 0.6..0.9)", ge=0, le=1)
    min_known_fraction: float = setting(0.2, "a match with a smaller share of end points on observed cells is bad "
                                        "(a scan thrown into unexplored space)", ge=0, le=1)
    max_correction_xy: float = setting(0.5, "a match this far from the prior is refused as a jump to a wrong "
                                       "local minimum", unit="m", gt=0)
    max_correction_yaw: float = setting(0.7, "a match turned this far from the prior is refused as a jump to a "
                                        "wrong local minimum", unit="rad", gt=0)
    min_hessian_eig: float = setting(1e-3, "a smaller least eigenvalue of the Hessian per end point means the scan "
                                     "does not constrain the pose (reported; refused with reject_degenerate)", ge=0)
    reject_degenerate: bool = setting(False, "refuse a match whose Hessian is degenerate (see min_hessian_eig)")
    search_below_score: float = setting(0.6, "a Gauss-Newton result scoring below this is retried from a "
                                        "correlative search on the coarsest level (0: never)", ge=0, le=1)
    search_half_xy: float = setting(0.3, "half width of that search in x and y", unit="m", ge=0)
    search_step_xy: float = setting(0.1, "position step of that search", unit="m", gt=0)
    search_half_yaw: float = setting(0.6, "half width of that search in heading", unit="rad", ge=0)
    search_step_yaw: float = setting(0.03, "heading step of that search", unit="rad", gt=0)
    search_max_points: int = setting(180, "end points that search uses at most (thinned evenly)", ge=1)
    wide_search_below_score: float = setting(0.5, "a result still supported below this is retried from a search "
                                             "over all headings, where the caller allows it (0: never)", ge=0, le=1)
    wide_search_half_xy: float = setting(0.4, "half width in x and y of the all-headings search", unit="m", ge=0)
    wide_search_margin: float = setting(0.1, "support by which the all-headings result must beat the local one",
                                        ge=0)


@dataclass(frozen=True)
class SlamConfig(Settings):
    """Everything tunable in the SLAM front end (``slam.py``; defaults used for both real logs).

    ``no_return_free_range`` (10 m, well below the 25 m of an RPLidar A3, 16.4 m through its
    protocol): a "no return" only proves free space as far as the sensor reliably sees.  Dark
    or glancing surfaces (A3: 25 m on white, 10 m on black targets), glass and single-beam
    dropouts also come back empty, and the scan plane tilts with the airframe (3-5 deg in
    cruise is 0.5-0.9 m off the flight level at 10 m): beyond that "nothing" no longer
    describes the level.  It is weak evidence, too: such a ray clears only cells that do not
    lean occupied and never erases a wall (indoors, dark walls and glass read "no return" too:
    letting those rays erase walls doubled the ACES map error, 0.073 -> 0.136 m).

    ``no_return_max_returns``, measured on the real logs, front end alone: ACES 0.073 m without
    no-return clearing, 0.092 with it in every scan (0.136 when such rays could erase walls);
    fr-clinic, a campus with open ground, 13.4 m with clearing only where at most half the
    beams return, 3.2 m with it everywhere.  The back end (loop closure) brings both to
    0.04 / 0.14 m, so every scan clears.

    ``min_valid_beams``: a scan with fewer returns is not matched (nothing to match against):
    the pose follows the odometry increment, the scan's free rays (and its few returns) update
    the map as after any move, and the scan is counted in ``rejected["unmatched_few_returns"]``.
    Without odometry to follow, such a scan is refused ("too_few_returns") and leaves the state
    untouched.

    ``odom_max_speed`` / ``odom_max_yaw_rate``: an implausible odometry increment is matched
    from the last pose (zero motion) and, when that match is rejected or scores below
    ``retry_below_score``, again from the odometry prediction; the better good match wins
    (counted as "odometry_implausible").  Logged odometry can stall and then jump (MIT CSAIL
    scans 1579-1584 turn by 1.5 rad in 0.2 s).  ``odom_gap``: a fresh plausible odometry
    heading is trusted to within the local search window (a corridor looks almost the same
    turned round).
    """

    levels: int = setting(3, "levels of the map pyramid, each twice as coarse as the one below", ge=1)
    finest_resolution: float = setting(0.05, "cell size of the finest level (the published map)", unit="m", gt=0)
    initial_size_m: float = setting(40.0, "first extent of the tile index (it only pre-sizes the index: no tile "
                                    "is allocated for it)", unit="m", gt=0)
    grow_chunk: int = setting(64, "side of a map tile, a power of two; tiles are allocated where rays pass",
                              unit="cells", ge=2, le=1024)
    max_map_bytes: int = setting(1 << 30, "memory limit of the whole pyramid's tiles: a map update that could pass "
                                 "it is skipped and counted as map_limit (1 GiB is about 400 000 m2 seen at 0.05 m)",
                                 unit="bytes", gt=0, doc_default="1073741824 (1 GiB)")
    grid: GridParams = setting(help="inverse sensor model of the map update (log-odds updates and clamps)",
                               factory=GridParams)
    matcher: MatcherConfig = setting(help="scan matcher: Gauss-Newton and match-quality settings",
                                     factory=MatcherConfig)
    map_update_distance: float = setting(0.2, "the map is updated only after the pose moved this far from the last "
                                         "update pose (or turned map_update_angle)", unit="m", ge=0)
    map_update_angle: float = setting(0.1, "the map is updated only after the pose turned this far from the last "
                                      "update pose (or moved map_update_distance)", unit="rad", ge=0)
    min_range: float = setting(0.05, "shorter readings are not used (must be below max_range)", unit="m", ge=0)
    max_range: float = setting(40.0, "longer readings are not used (caps the sensor's own range; a reading at the "
                               "scan's max range, 0 or +inf is a no-return)", unit="m", gt=0)
    no_return_free_range: float = setting(10.0, "no-return beams clear free space up to this distance, capped at "
                                          "the usable max range (0: drop them); never erases a wall", unit="m", ge=0)
    no_return_max_returns: float = setting(1.0, "no-return beams clear only in a scan where at most this share of "
                                           "the beams returned (1: in every scan)", ge=0, le=1)
    min_valid_beams: int = setting(20, "a scan with fewer returns is not matched: the pose follows the odometry "
                                   "(refused without odometry)", ge=1)
    expected_beams: int | None = setting(None, "refuse scans of any other number of beams (unset: any)", ge=1)
    laser_offset: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "(x, y, yaw) of the laser in the vehicle "
                                                       "frame", unit="m, m, rad")
    max_consecutive_rejects: int = setting(5, "after this many bad matches in a row the next match is accepted "
                                           "anyway (a vehicle in unmapped space must be able to map it)", ge=0)
    retry_below_score: float = setting(0.6, "with implausible odometry, a match from the last pose that is rejected "
                                       "or scores below this is tried again from the odometry's prediction",
                                       ge=0, le=1)
    odom_max_speed: float = setting(3.0, "an odometry increment faster than this is implausible (a jump, a stall "
                                    "caught up)", unit="m/s", gt=0)
    odom_max_yaw_rate: float = setting(3.0, "an odometry increment turning faster than this is implausible",
                                       unit="rad/s", gt=0)
    odom_gap: float = setting(1.0, "the matcher searches all headings only without odometry, with implausible "
                              "odometry or after a gap between scans longer than this", unit="s", ge=0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.grow_chunk & (self.grow_chunk - 1):
            raise ConfigError(f"grow_chunk = {self.grow_chunk}: must be a power of two")
        if not self.min_range < self.max_range:
            raise ConfigError(f"min_range = {self.min_range}: must be below max_range = {self.max_range}")
        if not math.isfinite(self.no_return_free_range):
            raise ConfigError(f"no_return_free_range = {self.no_return_free_range}: must be finite")


# --------------------------------------------------------------------------- back end


@dataclass(frozen=True)
class SearchWindow(Settings):
    """Where the loop-closure search looks, around an initial estimate of the scan's pose in
    the submap frame, and its verdicts (``loopsearch.py``)."""

    xy_m: float = setting(4.0, "half width of the window in x and y", unit="m", ge=0)
    yaw_rad: float = setting(0.35, "half width of the window in heading (20 deg)", unit="rad", ge=0)
    min_score: float = setting(0.55, "a match scoring less is not a match", ge=0, le=1)
    ambiguity_margin: float = setting(0.04, "a rival scoring within this of the best refuses the match (a "
                                      "featureless corridor fits all along it)", ge=0)
    ambiguity_xy_m: float = setting(0.6, "what counts as a rival: a pose this far from the best (or turned "
                                    "ambiguity_yaw_rad)", unit="m", ge=0)
    ambiguity_yaw_rad: float = setting(0.1, "what counts as a rival: a pose turned this far from the best (or "
                                       "ambiguity_xy_m away)", unit="rad", ge=0)
    max_range_m: float = setting(30.0, "points farther than this are ignored (and set the angular step)",
                                 unit="m", gt=0)
    min_structure: float = setting(0.1, "least structure of a scan for a search (the smaller eigenvalue of its "
                                   "normals' scatter: a corridor scores 0.03, an office 0.4-0.5)", ge=0, le=0.5)


@dataclass(frozen=True)
class BackendConfig(Settings):
    """Everything tunable in the loop-closing back end (``backend.py``; one configuration for
    every log and world; its module docstring describes what the settings act on).

    ``resample_nodes``: its neighbours' searches, a metre back, found what there was to find:
    on MIT CSAIL it cut the searches 2378 -> 834 and the whole log from 31 to 77 scans/s
    (ACES 68 -> 209), the error unchanged (0.0295 -> 0.0296 m; ACES 0.0411 m).

    The ``odom_sigma_*`` defaults describe wheel odometry (the real logs): a few per cent of
    the distance, which a closure after tens of metres never reaches.  An autopilot's EKF is
    far better: say so in ``odom_sigma_*`` and wrong closures are caught.  With an odometry
    that does not drift (an autopilot's EKF with GPS: its frame is the map's),
    ``odom_prior_sigma_*`` make the graph fuse the scan matches with it, and the map stays in
    the frame the vehicle flies in where a match slides (along a corridor, across an open field).
    """

    loop_closure: bool = setting(True, "close loops (false: the front end alone)")
    submap_nodes: int = setting(20, "keyframes per submap", ge=2)
    points_range_m: float = setting(20.0, "a keyframe keeps its scan's points up to this range", unit="m", gt=0)
    voxel_m: float = setting(0.05, "a keyframe's points are thinned to one per cell of this size", unit="m", gt=0)
    search_every: int = setting(2, "every this many keyframes the new one is searched in the old submaps", ge=1)
    resample_nodes: int = setting(6, "a submap is searched again at most every this many keyframes", ge=0)
    search_radius_m: float = setting(10.0, "submaps searched are those with points within this of the keyframe's "
                                     "estimate", unit="m", ge=0)
    max_candidates: int = setting(3, "submaps searched per search at most, nearest first", ge=1)
    skip_recent_submaps: int = setting(2, "the newest finished submaps not searched", ge=0)
    window: SearchWindow = setting(help="the loop-closure search window and its verdicts", factory=SearchWindow)
    resolution: float = setting(0.05, "cell size of the submaps' likelihood images", unit="m", gt=0)
    blur_cells: int = setting(2, "a hit spreads over this many neighbouring cells of the likelihood image",
                              unit="cells", ge=0)
    image_cache: int = setting(8, "likelihood images (with their pyramids) kept between searches", ge=0)
    search_max_points: int = setting(300, "a keyframe's points are thinned to at most this many for its searches",
                                     ge=1)
    seq_sigma_xy: float = setting(0.02, "standard deviation of a sequential edge's position, fixed part",
                                  unit="m", gt=0)
    seq_sigma_xy_per_m: float = setting(0.05, "standard deviation of a sequential edge's position, per metre moved",
                                        unit="m/m", ge=0)
    seq_sigma_yaw: float = setting(0.005, "standard deviation of a sequential edge's heading, fixed part",
                                   unit="rad", gt=0)
    seq_sigma_yaw_per_rad: float = setting(0.05, "standard deviation of a sequential edge's heading, per radian "
                                           "turned", unit="rad/rad", ge=0)
    loop_sigma_xy: float = setting(0.05, "standard deviation of a loop edge's position", unit="m", gt=0)
    loop_sigma_yaw: float = setting(0.01, "standard deviation of a loop edge's heading", unit="rad", gt=0)
    loop_kernel: float = setting(1.0, "Cauchy kernel width of loop edges", unit="sigmas", gt=0)
    odom_sigma_xy: float = setting(0.05, "the odometry's position uncertainty over one edge, fixed part (the default "
                                   "describes wheel odometry)", unit="m", gt=0)
    odom_sigma_xy_per_m: float = setting(0.1, "the odometry's position uncertainty, per metre moved", unit="m/m",
                                         ge=0)
    odom_sigma_yaw: float = setting(0.02, "the odometry's heading uncertainty over one edge, fixed part", unit="rad",
                                    gt=0)
    odom_sigma_yaw_per_rad: float = setting(0.1, "the odometry's heading uncertainty, per radian turned",
                                            unit="rad/rad", ge=0)
    odom_sigma_yaw_per_m: float = setting(0.03, "the odometry's heading uncertainty, per metre moved", unit="rad/m",
                                          ge=0)
    odom_gate: float = setting(3.0, "a weakly evidenced match disagreeing with the odometry by more than this is "
                               "replaced by the odometry's motion (0: never compare)", unit="sigmas", ge=0)
    odom_check_below_score: float = setting(0.5, "a match scoring below this (or rejected, or forced) is weak "
                                            "evidence, compared with the odometry", ge=0, le=1)
    odom_check_nodes: int = setting(30, "keyframes after a weak match that are compared with the odometry too "
                                    "(a forced match can leave the map bent for a while)", ge=0)
    loop_odom_gate: float = setting(3.0, "a loop closure disagreeing with the odometry between its two keyframes by "
                                    "more than this is refused (0: never)", unit="sigmas", ge=0)
    odom_prior_sigma_xy: float = setting(0.0, "with an odometry that does not drift (an EKF with GPS), each keyframe "
                                         "is pinned to its pose with this deviation (0: off; needs "
                                         "odom_prior_sigma_yaw too)", unit="m", ge=0)
    odom_prior_sigma_yaw: float = setting(0.0, "the same prior's heading deviation (0: off; needs "
                                          "odom_prior_sigma_xy too)", unit="rad", ge=0)
    redraw_shift_m: float = setting(0.1, "the live map is drawn again once a loop closure moved a keyframe this far "
                                    "since it was drawn (yaw counts at a 5 m lever arm): two cells", unit="m", gt=0)


# --------------------------------------------------------------------------- publishing


@dataclass(frozen=True)
class PublishConfig(Settings):
    """How the map goes out on ``map/grid`` (``tiles.py``): keys of ``[services.mapper]``.

    ``min_change``: cells near walls and trees wobble by a few points with every scan; without
    it, every such tile in lidar range would go out every period."""

    publish_period_s: float = setting(1.0, "how often the changed tiles are collected and sent", unit="s", gt=0)
    link_budget_bytes_s: int = setting(64_000, "map bytes per second on the link, averaged over budget_burst_s; "
                                       "tiles beyond it wait for the next period, new ground first (0: no limit)",
                                       unit="bytes/s", ge=0)
    budget_burst_s: float = setting(2.0, "how much unspent link budget may pile up", unit="s", gt=0)
    query_part_bytes: int = setting(512_000, "compressed bytes per sample of a query answer (a large map is "
                                    "answered in several samples)", unit="bytes", ge=1024)
    zlib_level: int = setting(6, "compression of the tiles (1 fast .. 9 small, 0 none)", ge=0, le=9)
    min_change: int = setting(10, "a tile is sent again only when one of its cells became known or unknown or "
                              "moved by this many percentage points since it was last sent (1: every change)",
                              ge=1, le=101)


# --------------------------------------------------------------------------- the service


@dataclass(frozen=True)
class MapperSettings(PublishConfig, SlamConfig):
    """``[services.mapper]``: the front end's keys (:class:`SlamConfig`), the publisher's
    (:class:`PublishConfig`), the shell's own, and the back end's sub-table."""

    use_odometry: bool = setting(True, "fc/state position and yaw at the scan's stamp as the scan matcher's prior; "
                                 "the map frame then starts at the autopilot's pose (one frame for everything)")
    state_file: str = setting("", "where the map is saved and resumed from, relative to the data folder "
                              "($ZENAV_DATA, else ~/.local/share/zenav)", doc_default="mapper-<vehicle>.npz")
    resume: bool = setting(True, "a start resumes the saved map (false: every start begins a new map)")
    save_period_s: float = setting(30.0, "the map is saved this often (and on exit; atomically)", unit="s", gt=0)
    export_dir: str = setting("", "on exit, also write map.yaml + map.pgm (ROS map_server) and map.png to this "
                              "folder, relative to the config file's folder (empty: no export)")
    redraw_interval_s: float = setting(5.0, "least time between two redraws of the corrected map after loop "
                                       "closures", unit="s", ge=0)
    backend: BackendConfig = setting(help="the loop-closing back end: keyframes, submaps, loop-closure search, "
                                     "pose graph", factory=BackendConfig)

    def slam_config(self) -> SlamConfig:
        """The front end's part of these settings."""
        return _part(SlamConfig, self)

    def publish_config(self) -> PublishConfig:
        """The map publisher's part of these settings."""
        return _part(PublishConfig, self)


def _part(cls: type[T], obj: Any) -> T:
    return cls(**{f.name: getattr(obj, f.name) for f in fields(cls)})  # type: ignore[arg-type]
