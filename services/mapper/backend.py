"""SLAM with loop closure: the Hector front end, submaps, loop-closure search, a pose graph.

Pure core, no Zenoh.  :class:`GraphSlam` wraps :class:`~.slam.HectorSlam` (the front end: scan
matching against its multi-resolution map, with the odometry prior) and adds the back end:

* **Nodes.**  Every scan the front end puts into its map (it moved ``map_update_distance`` or
  turned ``map_update_angle``) becomes a node of the :class:`~.posegraph.PoseGraph`, joined to
  the previous node by the front end's relative motion (a sequential edge, its uncertainty
  growing with the motion).  The node keeps its end points (robot frame, thinned to
  ``voxel_m``, up to ``points_range_m``).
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
  (a symmetric corridor) or below the window's score, or when it disagrees with the odometry
  between the two nodes by more than ``loop_odom_gate`` of its sigmas over the path between
  them (counted as ``odometry_disagrees``).  An accepted match is a loop edge from
  the submap's anchor to the node (with a robust kernel) and iSAM2 re-optimises the graph.
* **The corrected map.**  Each node also keeps what its scan put into the map (end points and
  no-return rays, thinned to the finest cell); :meth:`corrected_map` ray-traces them again
  from the nodes' optimised poses into a fresh grid: the map as the graph now sees it.
* **The corrected pose.**  The front end keeps its own frame; ``correction`` carries its
  newest node to that node's optimised pose, and every pose :meth:`process` returns is the
  front end's pose moved by it.  :meth:`trajectory` gives every scan's pose on the final graph.
* **Live (the mapper service).**  With ``draw_map``, :attr:`live_map` is the corrected map kept
  up to date: each new node's rays go into it from the node's optimised pose, and once a loop
  closure has moved any node by more than ``BackendConfig.redraw_shift_m`` since it was drawn,
  :attr:`redraw_due` says so and the map is traced again from every node's optimised pose, into
  a new grid, as slam_toolbox regenerates its map from all scans.  That costs what a map update
  costs, per node (5-10 ms for a 1600-beam scan of open ground): :meth:`redraw_job` takes a
  snapshot of the poses and returns a :class:`RedrawJob` that may run on another thread (the
  ray-tracing kernels release the GIL) while :meth:`process` goes on; :meth:`finish_redraw`
  draws the nodes added meanwhile and swaps the new map in.  :meth:`redraw` does both at
  once.  ``keep_trajectory=False`` keeps no list per scan (a flight of hours), only per node.

Counters: ``loop_closures`` (accepted), ``loop_searches``, ``loop_rejected[reason]``, and the
optimisation times (``optimisation_ms``) for the bench.
"""

from __future__ import annotations

import math
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass

import numpy as np

from zenav.services.mapper.grid import GridLimitError, MultiResGrid, OccupancyGrid
from zenav.services.mapper.loopsearch import LikelihoodImage, search
from zenav.services.mapper.posegraph import PoseGraph
from zenav.services.mapper.settings import BackendConfig
from zenav.services.mapper.slam import HectorSlam, ScanQuality, SlamConfig, compose, inverse, relative

#: a node's yaw change counts as this lever arm (m) in its shift: a wall 5 m away moves by it
SHIFT_ARM_M = 5.0


@dataclass(frozen=True)
class Correction:
    """What the optimisations since the map was last drawn moved (see :meth:`GraphSlam.redraw`).

    shift_m: the largest move of a node (translation + yaw x ``SHIFT_ARM_M``); newest_shift_m:
    how far the last loop closure moved the newest node; region (xmin, ymin, xmax, ymax): the
    nodes that moved more than a finest cell, where they were and where they are now;
    closed_at: the stamp of the scan whose node closed the first of these loops."""

    loop_closures: int
    keyframes: int
    shift_m: float
    newest_shift_m: float
    region: tuple[float, float, float, float]
    closed_at: float = 0.0        # stamp of the scan that closed the first loop since the drawing


class RedrawJob:
    """The live map drawn again from a snapshot of the poses (see :meth:`GraphSlam.redraw_job`).
    :meth:`run` touches only its own grid and what the snapshot holds: it may run on another
    thread while the GraphSlam goes on; then hand it to :meth:`GraphSlam.finish_redraw`."""

    def __init__(self, slam: GraphSlam, correction: Correction | None) -> None:
        self.correction = correction
        self.poses = [p.copy() for p in slam.est]
        self.closures = slam.loop_closures
        self.grid = slam._new_grid(self.poses[0] if self.poses else np.zeros(3))
        self._slam = slam
        self.map_limit = 0
        self.ms = 0.0
        self.done = False

    def run(self) -> RedrawJob:
        t0 = time.perf_counter()
        for k, pose in enumerate(self.poses):
            if not self._slam._draw(self.grid, k, pose, count=False):
                self.map_limit += 1
        self.ms = (time.perf_counter() - t0) * 1000.0
        self.done = True
        return self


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
                 front: HectorSlam | None = None, draw_map: bool = False,
                 keep_trajectory: bool = True) -> None:
        self.front = front if front is not None else HectorSlam(config, initial_pose)
        self.config = backend or BackendConfig()
        c = self.config
        self.graph = PoseGraph(loop_kernel=c.loop_kernel)
        self.node_front: list[np.ndarray] = []       # the front end's pose of each node
        self.node_odom: list[np.ndarray | None] = []  # the odometry at each node (when given)
        self.disagreements = 0                        # sequential edges taken from odometry
        self._odom_chain: list[tuple[float, float, int]] = []   # per node: odometry distance, turn, breaks
        self._odom_to_map: np.ndarray | None = None   # odometry frame -> map frame (odom_prior_*)
        self._searched: dict[int, int] = {}            # submap -> the node that last searched it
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
        self.keep_trajectory = keep_trajectory
        self._last_front: np.ndarray = self.front.pose.copy()
        self.draw_map = draw_map
        self.live = None                             # the live corrected map (draw_map), 1 level
        self._drawn: list[np.ndarray] = []           # the pose each node was drawn at
        self.redraws = 0
        self.redraw_ms: list[float] = []
        self._drawn_closures = 0                     # loop closures the live map was drawn after
        self._closure_stamps: list[float] = []       # the closing scan's stamp of each closure since
        self._stamped_closures = 0                   # closures before _closure_stamps[0]
        # a front end resumed from a map without a back end (an older state file): the live
        # map starts from that map, and every redraw too (its scans are not in the graph)
        self._base = None
        if draw_map and self.front.map_updates:
            f = self.front.maps.finest
            self._base = (f.tile_coords().copy(), f.tile_logodds().copy())
        if draw_map:
            self.live = self._new_grid(self.front.pose)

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
        return compose(self.correction, self._last_front)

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
            res = self.front.config.finest_resolution
            self.node_rays.append((thin(self.front.last_points, res), thin(self.front.last_free, res)))
            closures = self.loop_closures
            self._add_node(fpose, self.front.last_points, odom)
            self._closure_stamps.extend([float(stamp)] * (self.loop_closures - closures))
        self._last_front = fpose
        if self.keep_trajectory:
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
        if c.odom_prior_sigma_xy > 0 and c.odom_prior_sigma_yaw > 0 and odom is not None and not implausible:
            if self._odom_to_map is None:
                self._odom_to_map = compose(guess, inverse(odom))     # the odometry's frame in the map's
            self.graph.add_prior(k, compose(self._odom_to_map, odom),
                                 (c.odom_prior_sigma_xy, c.odom_prior_sigma_xy, c.odom_prior_sigma_yaw))
        self.node_odom.append(None if odom is None else odom.copy())
        # the odometry chain up to this node: distance, turn, and breaks (no odometry, or an
        # increment the front end found implausible) for the loop closures' odometry gate
        if self._odom_chain:
            d, a, b = self._odom_chain[-1]
            prev = self.node_odom[-2]
            if odom is None or prev is None or implausible:
                b += 1
            else:
                inc = relative(prev, odom)
                d += math.hypot(inc[0], inc[1])
                a += abs(float(inc[2]))
            self._odom_chain.append((d, a, b))
        else:
            self._odom_chain.append((0.0, 0.0, 0 if odom is not None else 1))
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
        if self.draw_map:
            self._draw(self.live, k, self.est[k])
            self._drawn.append(self.est[k].copy())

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
            if k - self._searched.get(s, -c.resample_nodes) < c.resample_nodes:
                continue
            self._searched[s] = k
            sm = self.submaps[s]
            initial = relative(self.est[sm.anchor], xk)
            self.loop_searches += 1
            r = search(self._image(s), pts, initial, c.window)
            if not r.ok:
                self.loop_rejected[r.reason] += 1
                continue
            if not self._odometry_allows(sm.anchor, k, r.pose):
                self.loop_rejected["odometry_disagrees"] += 1
                continue
            self.graph.add_edge(sm.anchor, k, r.pose, (c.loop_sigma_xy, c.loop_sigma_xy, c.loop_sigma_yaw),
                                loop=True)
            self.loop_closures += 1
            closed = True
        return closed

    def _new_grid(self, start: np.ndarray, levels: int = 1):
        fc = self.front.config
        grid = MultiResGrid(levels, fc.finest_resolution, fc.initial_size_m, (float(start[0]), float(start[1])),
                            fc.grid, fc.grow_chunk, fc.max_map_bytes)
        if self._base is not None and levels == 1:
            grid.levels[0] = OccupancyGrid.from_tiles(*self._base, fc.finest_resolution, fc.grid)
        return grid

    def _draw(self, grid, k: int, pose: np.ndarray, count: bool = True) -> bool:
        """Node ``k``'s rays into ``grid`` from ``pose``; False when the memory limit refused it
        (counted in the front end's ``map_limit`` with ``count``)."""
        hits, free = self.node_rays[k]
        if len(hits) + len(free) == 0:
            return True
        lx, ly, _ = self.front.config.laser_offset
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ends = _moved(np.vstack([hits, free]).astype(np.float64), pose)
        hit = np.zeros(len(ends), dtype=np.bool_)
        hit[:len(hits)] = True
        sensor = (pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly)
        try:
            grid.update(sensor, ends, hit, weak_from=len(hits))
        except GridLimitError:
            if count:
                self.front.rejected["map_limit"] += 1
            return False
        return True

    def _odometry_allows(self, i: int, k: int, rel: np.ndarray) -> bool:
        """A loop edge ``rel`` (node ``k`` seen from node ``i``) within ``loop_odom_gate``
        standard deviations of what the odometry says of the same two nodes, its uncertainty
        grown over the odometry's path between them (``odom_sigma_*``).  Without an unbroken
        odometry chain between them (no odometry, an implausible increment), or with the gate
        off (0), every edge passes.  A scan that matches a place seen from another side (one
        truck in a field, seen end-on going and coming back) can score best a truck-width off:
        where the odometry is good (an autopilot's EKF) this check catches it."""
        c = self.config
        if c.loop_odom_gate <= 0:
            return True
        a, b = self.node_odom[i], self.node_odom[k]
        (di, ai, bi), (dk, ak, bk) = self._odom_chain[i], self._odom_chain[k]
        if a is None or b is None or bi != bk:
            return True
        inc = relative(a, b)
        d, turn = dk - di, ak - ai
        sxy = c.odom_sigma_xy + c.odom_sigma_xy_per_m * d
        syaw = c.odom_sigma_yaw + c.odom_sigma_yaw_per_rad * turn + c.odom_sigma_yaw_per_m * d
        diff = relative(inc, np.asarray(rel, dtype=np.float64))
        return (math.hypot(diff[0], diff[1]) <= c.loop_odom_gate * sxy
                and abs(float(diff[2])) <= c.loop_odom_gate * syaw)

    def corrected_map(self, levels: int = 1):
        """A new grid (``levels`` levels at the front end's resolutions) of every node's scan
        ray-traced from its optimised pose, as the front end would have built it there."""
        est = self.graph.poses() if len(self.node_front) else np.zeros((0, 3))
        grid = self._new_grid(est[0] if len(est) else np.zeros(3), levels)
        for k, pose in enumerate(est):
            self._draw(grid, k, pose)
        return grid

    # ------------------------------------------------------------------ live map (draw_map)
    @property
    def live_map(self):
        """The corrected map, kept up to date (finest level; None without ``draw_map``)."""
        return None if self.live is None else self.live.finest

    def _closed_at_since(self, closures: int) -> float:
        """The stamp of the scan that closed loop number ``closures + 1`` (0: none since)."""
        i = closures - self._stamped_closures
        return self._closure_stamps[i] if 0 <= i < len(self._closure_stamps) else 0.0

    def pending_correction(self) -> Correction | None:
        """How far the graph moved the nodes since they were drawn (None: less than a cell)."""
        if not self._drawn:
            return None
        est = np.asarray(self.est)
        drawn = np.asarray(self._drawn)
        dyaw = np.abs(np.remainder(est[:, 2] - drawn[:, 2] + math.pi, 2 * math.pi) - math.pi)
        shift = np.hypot(*(est[:, :2] - drawn[:, :2]).T) + dyaw * SHIFT_ARM_M
        moved = shift > self.front.config.finest_resolution
        if not moved.any():
            return None
        both = np.vstack([est[moved, :2], drawn[moved, :2]])
        lo, hi = both.min(axis=0), both.max(axis=0)
        return Correction(self.loop_closures, len(est), float(shift.max()), self.last_correction_m,
                          (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
                          self._closed_at_since(self._drawn_closures))

    @property
    def redraw_due(self) -> bool:
        """A loop closure moved some node by more than ``redraw_shift_m`` since it was drawn."""
        if not (self.draw_map and self.loop_closures > self._drawn_closures):
            return False
        c = self.pending_correction()
        return c is not None and c.shift_m > self.config.redraw_shift_m

    def redraw_job(self) -> RedrawJob:
        """A snapshot of the poses to draw the live map again from (see :class:`RedrawJob`)."""
        if not self.draw_map:
            raise RuntimeError("redraw: this GraphSlam keeps no live map (draw_map=False)")
        return RedrawJob(self, self.pending_correction())

    def finish_redraw(self, job: RedrawJob) -> Correction | None:
        """Swap in the map ``job`` drew, with the nodes added since its snapshot drawn into it
        too; returns what moved between the previous drawing and the snapshot."""
        if not job.done:
            raise RuntimeError("finish_redraw: the job has not run")
        n = len(job.poses)
        for k in range(n, len(self.est)):
            self._draw(job.grid, k, self.est[k])
        self.front.rejected["map_limit"] += job.map_limit
        self.live = job.grid
        self._drawn = job.poses + [p.copy() for p in self.est[n:]]
        self._stamped_closures, self._closure_stamps = job.closures, self._closure_stamps[
            job.closures - self._stamped_closures:]
        self._drawn_closures = job.closures
        self.redraws += 1
        self.redraw_ms.append(job.ms)
        return job.correction

    def redraw(self) -> Correction | None:
        """Draw the live map again from the current poses, here and now (a new
        :attr:`live_map` object); returns what moved since the last drawing."""
        return self.finish_redraw(self.redraw_job().run())

    # ------------------------------------------------------------------ results
    def trajectory(self) -> np.ndarray:
        """Every processed scan's pose on the current graph, (N, 3) (with ``keep_trajectory``;
        without it, every node's)."""
        if not self.keep_trajectory:
            return self.graph.poses() if len(self.node_front) else np.zeros((0, 3))
        est = self.graph.poses() if len(self.node_front) else np.zeros((0, 3))
        out = np.empty((len(self._scan_front), 3))
        for i, (n, f) in enumerate(zip(self._scan_node, self._scan_front)):
            out[i] = f if n < 0 else compose(est[n], relative(self.node_front[n], f))
        return out

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, np.ndarray], dict]:
        """The back end as arrays (per-node lists flattened with offsets) and a JSON-able
        dict of counters: with the front end's own state, :meth:`restore` continues from it."""
        n = len(self.node_front)

        def ragged(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
            off = np.zeros(len(lists) + 1, dtype=np.int64)
            off[1:] = np.cumsum([len(p) for p in lists]) if lists else []
            flat = np.vstack(lists).astype(np.float32) if lists and off[-1] else np.zeros((0, 2), np.float32)
            return flat, off

        g = self.graph.state()
        arrays: dict[str, np.ndarray] = {
            "graph_guesses": g["guesses"], "graph_poses": g["poses"],
            "graph_edges": np.array(g["edges"], dtype=np.float64).reshape(-1, 9),
            "node_front": np.array(self.node_front, dtype=np.float64).reshape(n, 3),
            "node_odom": np.array([o if o is not None else np.full(3, np.nan) for o in self.node_odom],
                                  dtype=np.float64).reshape(n, 3),
            "submap_anchors": np.array([sm.anchor for sm in self.submaps], dtype=np.int64),
            "submap_sizes": np.array([len(sm.nodes) for sm in self.submaps], dtype=np.int64),
            "correction": np.asarray(self.correction, dtype=np.float64),
            "odom_chain": np.array(self._odom_chain, dtype=np.float64).reshape(n, 3),
            "graph_priors": np.array(g["priors"], dtype=np.float64).reshape(-1, 7),
            "odom_to_map": (np.full(3, np.nan) if self._odom_to_map is None
                            else np.asarray(self._odom_to_map, dtype=np.float64)),
            "last_front": np.asarray(self._last_front, dtype=np.float64),
        }
        for name, lists in (("points", self.node_points), ("hits", [r[0] for r in self.node_rays]),
                            ("free", [r[1] for r in self.node_rays])):
            arrays[f"node_{name}"], arrays[f"node_{name}_offsets"] = ragged(lists)
        meta = {"disagreements": self.disagreements, "loop_closures": self.loop_closures,
                "loop_searches": self.loop_searches, "loop_rejected": dict(self.loop_rejected),
                "last_correction_m": self.last_correction_m, "implausible_seen": self._implausible_seen,
                "weak": self._weak, "check_until": self._check_until}
        return arrays, meta

    @classmethod
    def restore(cls, front: HectorSlam, arrays: dict[str, np.ndarray], meta: dict,
                backend: BackendConfig | None = None, draw_map: bool = False,
                keep_trajectory: bool = True) -> GraphSlam:
        """A GraphSlam continuing from :meth:`state` output, around the resumed ``front``."""
        g = cls(backend=backend, front=front, draw_map=False, keep_trajectory=keep_trajectory)
        n = len(arrays["node_front"])
        for name in ("graph_guesses", "graph_poses", "node_odom"):
            if len(arrays[name]) != n:
                raise ValueError(f"back end state: {len(arrays[name])} {name} for {n} nodes")

        def unragged(name: str) -> list[np.ndarray]:
            flat, off = arrays[f"node_{name}"], arrays[f"node_{name}_offsets"]
            if len(off) != n + 1 or off[-1] != len(flat) or np.any(np.diff(off) < 0):
                raise ValueError(f"back end state: node_{name} offsets do not match {n} nodes")
            return [np.asarray(flat[off[i]:off[i + 1]], dtype=np.float32) for i in range(n)]

        g.graph = PoseGraph.from_state({"guesses": arrays["graph_guesses"], "poses": arrays["graph_poses"],
                                        "edges": arrays["graph_edges"].tolist(),
                                        "priors": arrays["graph_priors"].tolist() if "graph_priors" in arrays else []},
                                       loop_kernel=g.config.loop_kernel)
        if "odom_to_map" in arrays and np.all(np.isfinite(arrays["odom_to_map"])):
            g._odom_to_map = np.array(arrays["odom_to_map"], dtype=np.float64)
        g.node_front = [np.array(p, dtype=np.float64) for p in arrays["node_front"]]
        g.node_odom = [None if np.isnan(o).any() else np.array(o, dtype=np.float64) for o in arrays["node_odom"]]
        g.node_points = unragged("points")
        g.node_rays = list(zip(unragged("hits"), unragged("free")))
        g.est = list(g.graph.poses())
        start = 0
        for anchor, size in zip(arrays["submap_anchors"].tolist(), arrays["submap_sizes"].tolist()):
            if anchor != start or size < 1 or anchor + size > n:
                raise ValueError("back end state: submaps do not tile the nodes")
            sm = _Submap(anchor=int(anchor), nodes=list(range(anchor, anchor + size)))
            if size == g.config.submap_nodes:
                g._finish(sm)
            g.submaps.append(sm)
            start += size
        if start != n:
            raise ValueError("back end state: submaps do not tile the nodes")
        g.correction = np.array(arrays["correction"], dtype=np.float64)
        if "odom_chain" in arrays:
            chain = arrays["odom_chain"]
            if len(chain) != n:
                raise ValueError(f"back end state: {len(chain)} odom_chain rows for {n} nodes")
            g._odom_chain = [(float(d), float(a), int(b)) for d, a, b in chain]
        else:
            g._odom_chain = [(0.0, 0.0, k + 1) for k in range(n)]      # unknown: no gate
        g._last_front = np.array(arrays["last_front"], dtype=np.float64)
        g.disagreements = int(meta["disagreements"])
        g.loop_closures = int(meta["loop_closures"])
        g.loop_searches = int(meta["loop_searches"])
        g.loop_rejected.update(meta["loop_rejected"])
        g.last_correction_m = float(meta["last_correction_m"])
        g._implausible_seen = int(meta["implausible_seen"])
        g._weak = bool(meta["weak"])
        g._check_until = int(meta["check_until"])
        g._drawn_closures = g._stamped_closures = g.loop_closures
        if draw_map:
            g.draw_map = True
            g.live = g.corrected_map(levels=1)
            g._drawn = [p.copy() for p in g.est]
        return g

    def stats(self) -> dict:
        ms = np.array(self.optimisation_ms) if self.optimisation_ms else np.zeros(1)
        return {"nodes": len(self.node_front), "submaps": len(self.submaps),
                "disagreements": self.disagreements,
                "loop_closures": self.loop_closures, "loop_searches": self.loop_searches,
                "loop_rejected": dict(self.loop_rejected),
                "optimisation_ms_median": float(np.median(ms)),
                "optimisation_ms_p99": float(np.percentile(ms, 99))}


def warm_up() -> None:
    """Compile (or load from numba's cache) every mapper kernel once: the grid's ray tracing and
    int8 views, the matcher's, and the loop search's.  ``make`` runs it once per checkout (cold,
    it takes tens of seconds, which the first mapper process, test or bench would pay)."""
    from zenav.services.mapper.synthetic import beam_angles, cast_scan, loop_trajectory, office_world
    world = office_world()
    ang = beam_angles(180)
    g = GraphSlam(SlamConfig(initial_size_m=20.0), BackendConfig(submap_nodes=2, skip_recent_submaps=0), draw_map=True)
    for i, p in enumerate(loop_trajectory(12)):
        g.process(cast_scan(world, p, ang), ang, float(i), odom_prior=p, max_range=30.0)
    g.front.matcher._search(g.maps.levels[-1], np.zeros((4, 2)), np.zeros(3))
    live = g.live_map
    live.int8_tiles(np.arange(live.n_tiles))
    pts = np.asarray(g.node_points[-1], dtype=np.float64)
    search(LikelihoodImage(pts, 0.05, 2), pts, np.zeros(3))
    g.redraw()
