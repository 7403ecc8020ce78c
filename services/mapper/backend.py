"""SLAM with loop closure: the Hector front end, submaps, loop-closure search, a pose graph.

Pure core, no Zenoh.  :class:`GraphSlam` wraps :class:`~.slam.HectorSlam` (the front end: scan
matching against its multi-resolution map, with the odometry prior) and adds the back end:

* **Nodes.**  Every scan the front end puts into its map (it moved 0.2 m or 0.1 rad) becomes a
  node of the :class:`~.posegraph.PoseGraph`, joined to the previous node by the front end's
  relative motion (a sequential edge, its uncertainty growing with the motion).  The node keeps
  its end points (robot frame, thinned to ``voxel_m``, up to ``points_range_m``).
* **Never worse than odometry without evidence.**  Where the log or the vehicle gives
  odometry, a sequential edge is checked against it when the front end's evidence for that
  motion is weak: a scan since the previous node whose match was rejected, forced or scored
  below ``odom_check_below_score``, or a node within ``odom_check_nodes`` of such a scan (a
  forced match can leave the map bent for a while).  If the front end's motion then disagrees
  with the odometry's by more than ``odom_gate`` standard deviations of the odometry's own
  uncertainty (``odom_sigma_*``), the match does not move the pose: the edge is the odometry's
  motion instead, counted in ``disagreements``; only a loop closure (evidence of its own)
  moves the graph farther.  A well-scored match is evidence and stands (on ACES, checking
  every match replaced good heading corrections after wheel slip by the odometry's error:
  1.6 m instead of 0.04 m).  Odometry the front end found implausible (a jump, a stall caught
  up) is never used.
* **Submaps.**  Every ``submap_nodes`` consecutive nodes form a submap: their points in the frame
  of its first node (its anchor), as the graph placed them when the submap was finished.  A finished submap is a
  :class:`~.loopsearch.LikelihoodImage`, built when first searched (a few of them are cached
  with their pyramids; the rest are kept as points).
* **Loop closure.**  Every ``search_every`` nodes, the new node is searched in the finished
  submaps (not the latest ``skip_recent_submaps``) whose points lie within
  ``search_radius_m`` of its current estimate, nearest first, at most ``max_candidates``:
  branch and bound over ``window`` around the estimated relative pose, refused when ambiguous
  (a symmetric corridor) or below the window's score.  An accepted match is a loop edge from
  the submap's anchor to the node (with a robust kernel) and iSAM2 re-optimises the graph.
* **The corrected map.**  Each node also keeps what its scan put into the map (end points and
  no-return rays, thinned to the finest cell); :meth:`corrected_map` ray-traces them again
  from the nodes' optimised poses into a fresh grid: the map as the graph now sees it.
* **The corrected pose.**  The front end keeps its own frame; ``correction`` carries its
  newest node to that node's optimised pose, and every pose :meth:`process` returns is the
  front end's pose moved by it.  :meth:`trajectory` gives every scan's pose on the final graph.

Counters: ``loop_closures`` (accepted), ``loop_searches``, ``loop_rejected[reason]``, and the
optimisation times (``optimisation_ms``) for the bench.
"""

from __future__ import annotations

import math
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

import numpy as np

from zenav.services.mapper.loopsearch import LikelihoodImage, SearchWindow, search
from zenav.services.mapper.posegraph import PoseGraph
from zenav.services.mapper.slam import HectorSlam, ScanQuality, SlamConfig, compose, inverse, relative


@dataclass(frozen=True)
class BackendConfig:
    """Everything tunable in the back end (one configuration for every log and world).

    loop_closure: False runs the front end alone (``zenav bench slam --no-loop-closure``).
    submap_nodes: nodes per submap.  points_range_m / voxel_m: the points a node keeps.
    search_every / search_radius_m / max_candidates / skip_recent_submaps: which searches run
        (see the module docstring).  window: the branch-and-bound window and its verdicts.
    resolution / blur_cells: the submaps' likelihood images.  image_cache: images (with their
        pyramids) kept between searches.  search_max_points: a node's points are thinned to
        at most this many, evenly, for its searches (a 1600-beam scan keeps ~800).
    seq_sigma_*: a sequential edge's standard deviation, a fixed part plus a part per metre /
        radian moved.  loop_sigma_*: a loop edge's; loop_kernel: its Cauchy width (sigmas).
    odom_sigma_*: the odometry's uncertainty over one edge (fixed, per metre, per radian;
        yaw also per metre); odom_gate: how many of those sigmas the front end may disagree
        by before its edge is replaced by the odometry's (0: never compare);
        odom_check_below_score / odom_check_nodes: when the comparison is made (see above).
    """

    loop_closure: bool = True
    submap_nodes: int = 20
    points_range_m: float = 20.0
    voxel_m: float = 0.05
    search_every: int = 2
    search_radius_m: float = 10.0
    max_candidates: int = 3
    skip_recent_submaps: int = 2
    window: SearchWindow = field(default_factory=SearchWindow)
    resolution: float = 0.05
    blur_cells: int = 2
    image_cache: int = 8
    search_max_points: int = 300
    seq_sigma_xy: float = 0.02
    seq_sigma_xy_per_m: float = 0.05
    seq_sigma_yaw: float = 0.005
    seq_sigma_yaw_per_rad: float = 0.05
    loop_sigma_xy: float = 0.05
    loop_sigma_yaw: float = 0.01
    loop_kernel: float = 1.0
    odom_sigma_xy: float = 0.05
    odom_sigma_xy_per_m: float = 0.1
    odom_sigma_yaw: float = 0.02
    odom_sigma_yaw_per_rad: float = 0.1
    odom_sigma_yaw_per_m: float = 0.03
    odom_gate: float = 3.0
    odom_check_below_score: float = 0.5
    odom_check_nodes: int = 30

    def __post_init__(self) -> None:
        if self.submap_nodes < 2 or self.search_every < 1 or self.max_candidates < 1:
            raise ValueError("need submap_nodes >= 2, search_every >= 1, max_candidates >= 1")
        if not (self.resolution > 0 and self.voxel_m > 0 and self.points_range_m > 0):
            raise ValueError("resolution, voxel_m and points_range_m must be > 0")


@dataclass
class _Submap:
    anchor: int
    nodes: list[int]
    points: np.ndarray | None = None       # (N, 2) float32 in the anchor's frame, once finished
    centre: np.ndarray | None = None       # mean of the points, anchor frame
    radius: float = 0.0                    # of the points about the centre


def thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per ``voxel`` cell (the first), float32."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return p.astype(np.float32)
    keys = np.floor(p / voxel).astype(np.int64)
    _, idx = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
    return p[np.sort(idx)].astype(np.float32)


def _moved(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p = np.asarray(points, dtype=np.float64)
    return np.column_stack([c * p[:, 0] - s * p[:, 1] + pose[0], s * p[:, 0] + c * p[:, 1] + pose[1]])


class GraphSlam:
    """:class:`~.slam.HectorSlam` plus the loop-closing back end (see the module docstring);
    :meth:`process` has the front end's signature and returns the corrected pose."""

    def __init__(self, config: SlamConfig | None = None, backend: BackendConfig | None = None,
                 initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 front: HectorSlam | None = None) -> None:
        self.front = front if front is not None else HectorSlam(config, initial_pose)
        self.config = backend or BackendConfig()
        c = self.config
        self.graph = PoseGraph(loop_kernel=c.loop_kernel)
        self.node_front: list[np.ndarray] = []       # the front end's pose of each node
        self.node_odom: list[np.ndarray | None] = []  # the odometry at each node (when given)
        self.disagreements = 0                        # sequential edges taken from odometry
        self._implausible_seen = 0
        self._weak = False                            # weak front-end evidence since the last node
        self._check_until = -1                        # compare with odometry up to this node
        self.node_points: list[np.ndarray] = []      # robot frame, thinned (for the searches)
        self.node_rays: list[tuple[np.ndarray, np.ndarray]] = []   # map hits, no-return ends (robot frame)
        self.est: list[np.ndarray] = []              # current estimate of each node (map frame)
        self.submaps: list[_Submap] = []
        self.correction = np.zeros(3)
        self.loop_closures = 0
        self.loop_searches = 0
        self.loop_rejected: Counter[str] = Counter()
        self.last_correction_m = 0.0                  # how far the last closure moved the newest node
        self.optimisation_ms: list[float] = []
        self._images: OrderedDict[int, LikelihoodImage] = OrderedDict()
        self._scan_node: list[int] = []              # per processed scan: its node (-1 before one)
        self._scan_front: list[np.ndarray] = []      # per processed scan: the front end's pose

    # ------------------------------------------------------------------ front end pass-through
    @property
    def maps(self):
        return self.front.maps

    @property
    def rejected(self) -> Counter[str]:
        return self.front.rejected

    @property
    def scans_processed(self) -> int:
        return self.front.scans_processed

    @property
    def map_updates(self) -> int:
        return self.front.map_updates

    @property
    def pose(self) -> np.ndarray:
        """The corrected pose of the newest scan."""
        return compose(self.correction, self._scan_front[-1] if self._scan_front else self.front.pose)

    def process(self, ranges: np.ndarray, angles: np.ndarray, stamp: float,
                odom_prior: tuple[float, float, float] | np.ndarray | None = None,
                max_range: float | None = None) -> tuple[np.ndarray, ScanQuality, bool]:
        fpose, quality, updated = self.front.process(ranges, angles, stamp, odom_prior, max_range)
        if quality.refused:
            return compose(self.correction, fpose), quality, updated
        if not quality.ok or quality.reason == "forced" or quality.score < self.config.odom_check_below_score:
            self._weak = True
            if not quality.ok or quality.reason == "forced":
                self._check_until = len(self.node_front) + self.config.odom_check_nodes
        if updated:
            odom = None if odom_prior is None else np.asarray(odom_prior, dtype=np.float64).reshape(3)
            self._add_node(fpose, self.front.last_points, odom)
            res = self.front.config.finest_resolution
            self.node_rays.append((thin(self.front.last_points, res), thin(self.front.last_free, res)))
        self._scan_node.append(len(self.node_front) - 1)
        self._scan_front.append(fpose)
        return compose(self.correction, fpose), quality, updated

    # ------------------------------------------------------------------ back end
    def _add_node(self, fpose: np.ndarray, points: np.ndarray, odom: np.ndarray | None = None) -> None:
        c = self.config
        implausible = self.front.rejected["odometry_implausible"] != self._implausible_seen
        self._implausible_seen = self.front.rejected["odometry_implausible"]
        guess = compose(self.correction, fpose)
        edge: tuple[np.ndarray, tuple[float, float, float]] | None = None
        if self.node_front:
            rel = relative(self.node_front[-1], fpose)
            d, a = math.hypot(rel[0], rel[1]), abs(rel[2])
            sxy = c.seq_sigma_xy + c.seq_sigma_xy_per_m * d
            edge = (rel, (sxy, sxy, c.seq_sigma_yaw + c.seq_sigma_yaw_per_rad * a))
            prev = self.node_odom[-1]
            check = self._weak or len(self.node_front) <= self._check_until
            if c.odom_gate > 0 and check and odom is not None and prev is not None and not implausible:
                inc = relative(prev, odom)
                do, ao = math.hypot(inc[0], inc[1]), abs(float(inc[2]))
                oxy = c.odom_sigma_xy + c.odom_sigma_xy_per_m * do
                oyaw = c.odom_sigma_yaw + c.odom_sigma_yaw_per_rad * ao + c.odom_sigma_yaw_per_m * do
                diff = relative(inc, rel)
                if math.hypot(diff[0], diff[1]) > c.odom_gate * oxy or abs(float(diff[2])) > c.odom_gate * oyaw:
                    # the node goes where the odometry says, not where the match put it
                    self.disagreements += 1
                    edge = (inc, (oxy, oxy, oyaw))
                    guess = compose(self.est[-1], inc)
        self._weak = False
        k = self.graph.add_node(guess)
        if edge is not None:
            self.graph.add_edge(k - 1, k, edge[0], edge[1])
        self.node_odom.append(None if odom is None else odom.copy())
        self.node_front.append(fpose.copy())
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        p = p[np.hypot(p[:, 0], p[:, 1]) <= c.points_range_m]
        self.node_points.append(thin(p, c.voxel_m))
        self.est.append(guess)
        if not self.submaps or len(self.submaps[-1].nodes) >= c.submap_nodes:
            self.submaps.append(_Submap(anchor=k, nodes=[]))
        sm = self.submaps[-1]
        sm.nodes.append(k)
        if len(sm.nodes) == c.submap_nodes:
            self._finish(sm)
        closed = False
        if c.loop_closure and k % c.search_every == 0:
            closed = self._search(k)
        t0 = time.perf_counter()
        self.graph.optimise(extra_iterations=3 if closed else 0)
        if closed:
            self.est = list(self.graph.poses())
            new = self.est[k]
            self.last_correction_m = float(math.hypot(*(new[:2] - guess[:2])))
        else:
            new = self.graph.pose(k)
            self.est[k] = new
        self.correction = compose(new, inverse(fpose))
        self.optimisation_ms.append((time.perf_counter() - t0) * 1000.0)

    def _finish(self, sm: _Submap) -> None:
        anchor = self.est[sm.anchor]
        pts = [_moved(self.node_points[n], relative(anchor, self.est[n])) for n in sm.nodes]
        allp = np.vstack(pts) if pts else np.zeros((0, 2))
        sm.points = thin(allp, self.config.resolution)
        if len(sm.points):
            sm.centre = sm.points.mean(axis=0).astype(np.float64)
            sm.radius = float(np.max(np.hypot(*(sm.points - sm.centre).T)))

    def _image(self, s: int) -> LikelihoodImage:
        img = self._images.get(s)
        if img is None:
            sm = self.submaps[s]
            img = LikelihoodImage(sm.points, self.config.resolution, self.config.blur_cells)
            self._images[s] = img
            while len(self._images) > self.config.image_cache:
                self._images.popitem(last=False)
        else:
            self._images.move_to_end(s)
        return img

    def _search(self, k: int) -> bool:
        c = self.config
        finished = [i for i, sm in enumerate(self.submaps) if sm.points is not None and len(sm.points)]
        usable = finished[:max(0, len(finished) - c.skip_recent_submaps)]
        if not usable or len(self.node_points[k]) < 10:
            return False
        xk = self.est[k]
        pts = self.node_points[k]
        if len(pts) > c.search_max_points:
            pts = pts[np.linspace(0, len(pts) - 1, c.search_max_points).astype(np.int64)]
        cand = []
        for s in usable:
            sm = self.submaps[s]
            if k in sm.nodes:
                continue
            centre = _moved(sm.centre[None, :], self.est[sm.anchor])[0]
            d = float(math.hypot(*(centre - xk[:2])))
            if d <= c.search_radius_m + sm.radius * 0.5:
                cand.append((d, s))
        cand.sort()
        closed = False
        for _, s in cand[:c.max_candidates]:
            sm = self.submaps[s]
            initial = relative(self.est[sm.anchor], xk)
            self.loop_searches += 1
            r = search(self._image(s), pts, initial, c.window)
            if not r.ok:
                self.loop_rejected[r.reason] += 1
                continue
            self.graph.add_edge(sm.anchor, k, r.pose, (c.loop_sigma_xy, c.loop_sigma_xy, c.loop_sigma_yaw),
                                loop=True)
            self.loop_closures += 1
            closed = True
        return closed

    def corrected_map(self, levels: int = 1):
        """A fresh grid (``levels`` levels at the front end's resolutions) of every node's scan
        ray-traced from its optimised pose, as the front end would have built it there."""
        from zenav.services.mapper.grid import MultiResGrid
        fc = self.front.config
        est = self.graph.poses() if len(self.node_front) else np.zeros((0, 3))
        start = est[0] if len(est) else np.zeros(3)
        grid = MultiResGrid(levels, fc.finest_resolution, fc.initial_size_m, (float(start[0]), float(start[1])),
                            fc.grid, fc.grow_chunk, fc.max_map_bytes)
        lx, ly, _ = fc.laser_offset
        for pose, (hits, free) in zip(est, self.node_rays):
            c, s = math.cos(pose[2]), math.sin(pose[2])
            ends = _moved(np.vstack([hits, free]).astype(np.float64), pose) if len(hits) + len(free) else None
            if ends is None:
                continue
            hit = np.zeros(len(ends), dtype=np.bool_)
            hit[:len(hits)] = True
            sensor = (pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly)
            grid.update(sensor, ends, hit, weak_from=len(hits))
        return grid

    # ------------------------------------------------------------------ results
    def trajectory(self) -> np.ndarray:
        """Every processed scan's pose on the current graph, (N, 3)."""
        est = self.graph.poses() if len(self.node_front) else np.zeros((0, 3))
        out = np.empty((len(self._scan_front), 3))
        for i, (n, f) in enumerate(zip(self._scan_node, self._scan_front)):
            out[i] = f if n < 0 else compose(est[n], relative(self.node_front[n], f))
        return out

    def stats(self) -> dict:
        ms = np.array(self.optimisation_ms) if self.optimisation_ms else np.zeros(1)
        return {"nodes": len(self.node_front), "submaps": len(self.submaps),
                "disagreements": self.disagreements,
                "loop_closures": self.loop_closures, "loop_searches": self.loop_searches,
                "loop_rejected": dict(self.loop_rejected),
                "optimisation_ms_median": float(np.median(ms)),
                "optimisation_ms_p99": float(np.percentile(ms, 99))}
