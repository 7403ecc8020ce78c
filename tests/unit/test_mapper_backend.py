"""The SLAM back end: a loop with injected drift closes and the error drops; a corridor (a
false loop candidate all along its length) never closes; the pose graph survives a restart."""

from __future__ import annotations

import math
import threading
from collections import Counter

import numpy as np

from zenav.services.mapper.backend import BackendConfig, GraphSlam
from zenav.services.mapper.posegraph import PoseGraph
from zenav.services.mapper.slam import ScanQuality, SlamConfig, compose, relative
from zenav.services.mapper.synthetic import World, beam_angles, cast_scan, loop_trajectory, office_world

ANG = beam_angles(360)


class DriftingFront:
    """A front end that reports the truth bent by a heading drift (deg per metre) and a scale
    error: the back end sees what a scan matcher with slipping odometry would give it."""

    def __init__(self, world: World, truth: np.ndarray, yaw_per_m: float, scale: float) -> None:
        self.world, self.truth = world, truth
        self.yaw_per_m, self.scale = math.radians(yaw_per_m), scale
        self.rejected: Counter[str] = Counter()
        self.scans_processed = self.map_updates = 0
        self.maps = None
        self.pose = truth[0].copy()
        self.last_points = np.zeros((0, 2))
        self.last_free = np.zeros((0, 2))
        self.config = SlamConfig()
        self.k = 0

    def process(self, ranges, angles, stamp, odom_prior=None, max_range=None):
        k = self.k
        if k > 0:
            inc = relative(self.truth[k - 1], self.truth[k])
            d = math.hypot(inc[0], inc[1])
            inc = np.array([inc[0] * self.scale, inc[1] * self.scale, inc[2] + self.yaw_per_m * d])
            self.pose = compose(self.pose, inc)
        r = np.asarray(ranges, dtype=np.float64)
        keep = r < 29.9
        self.last_points = np.column_stack([r[keep] * np.cos(angles[keep]), r[keep] * np.sin(angles[keep])])
        self.k += 1
        self.scans_processed += 1
        self.map_updates += 1
        return self.pose.copy(), ScanQuality(True, "", 0.8, int(keep.sum())), True


def _laps(n_per_lap: int, laps: int) -> np.ndarray:
    one = loop_trajectory(n_per_lap)
    return np.vstack([one] * laps + [one[:1]])


def _run(world: World, truth: np.ndarray, loop_closure: bool, yaw_per_m=0.6, scale=1.01,
         on_scan=None, **kw) -> GraphSlam:
    front = DriftingFront(world, truth, yaw_per_m, scale)
    g = GraphSlam(backend=BackendConfig(loop_closure=loop_closure), front=front, **kw)  # type: ignore[arg-type]
    for i, p in enumerate(truth):
        g.process(cast_scan(world, p, ANG, noise_std=0.01, rng=np.random.default_rng(i)), ANG, 0.1 * i)
        if on_scan is not None:
            on_scan(g)
    return g


def _on_walls(grid, world: World, tol: float = 0.2) -> float:
    """Share of the grid's occupied cells within ``tol`` of a wall of ``world``."""
    cells = grid.to_int8()
    rows, cols = np.nonzero(cells > 50)
    xy = np.column_stack([grid.origin[0] + (cols + 0.5) * grid.resolution,
                          grid.origin[1] + (rows + 0.5) * grid.resolution])
    seg = np.asarray(world.segments)
    a, b = seg[:, :2][None], seg[:, 2:][None]
    ab = b - a
    t = np.clip(np.sum((xy[:, None] - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-12), 0, 1)
    d = np.min(np.hypot(*np.moveaxis(xy[:, None] - (a + t[..., None] * ab), 2, 0)), axis=1)
    return float(np.mean(d <= tol))


def _errors(g: GraphSlam, truth: np.ndarray) -> np.ndarray:
    return np.hypot(*(g.trajectory()[:, :2] - truth[:, :2]).T)


def test_a_drifting_loop_closes_and_the_error_drops():
    world = office_world()
    truth = _laps(100, 2)                   # two laps of a 20 m ellipse, a scan every 0.2 m
    plain = _run(world, truth, loop_closure=False)
    closed = _run(world, truth, loop_closure=True)
    e_plain, e_closed = _errors(plain, truth), _errors(closed, truth)
    assert plain.loop_closures == 0 and e_plain.max() > 1.0          # the drift, uncorrected
    assert closed.loop_closures >= 3
    assert e_closed[-50:].max() < 0.25 and e_closed[-10:].max() < 0.1, e_closed[-50:]   # on the first lap's map
    assert e_closed.mean() < 0.3 * e_plain.mean()
    # the pose process() returns follows the correction too
    assert math.hypot(*(closed.pose[:2] - truth[-1, :2])) < 0.15
    # the map rebuilt from the optimised nodes has its walls where the world has them
    assert _on_walls(closed.corrected_map().finest, world) > 0.95        # 0.99 measured
    assert _on_walls(plain.corrected_map().finest, world) < 0.5          # 0.29: walls smeared by the drift
    st = closed.stats()
    assert st["loop_closures"] == closed.loop_closures and st["optimisation_ms_p99"] >= st["optimisation_ms_median"]


def test_the_live_map_is_drawn_again_when_a_loop_closure_moves_it():
    """The service's map: each keyframe drawn where the graph put it when it came, so the
    drift smears it, until a closure makes a redraw due; drawn again, its walls are the world's,
    and the correction says how far and where it moved."""
    world = office_world()
    truth = _laps(100, 2)
    seen: list = []
    smeared: list[float] = []

    jobs: list = []

    def shell(g: GraphSlam) -> None:           # what the mapper service does after each scan
        if jobs:                               # the first redraw ran on a thread meanwhile
            job, thread, n = jobs[0]
            if len(g.node_front) >= n + 5:     # five nodes came while it drew
                thread.join(timeout=60)
                seen.append(g.finish_redraw(job))
                jobs.clear()
                assert len(g._drawn) == len(g.est) and g.live_map is job.grid.finest
            return
        if g.redraw_due:
            if not seen:
                smeared.append(_on_walls(g.live_map, world))
                job = g.redraw_job()
                t = threading.Thread(target=job.run)
                t.start()
                jobs.append((job, t, len(g.node_front)))
                return
            seen.append(g.redraw())

    g = _run(world, truth, loop_closure=True, on_scan=shell, draw_map=True, keep_trajectory=False)
    assert g.loop_closures >= 3 and seen and all(c is not None for c in seen)
    first = seen[0]
    assert first.shift_m > g.config.redraw_shift_m and first.loop_closures >= 1
    assert 0.0 < first.closed_at < 0.1 * len(truth)                # the closing scan's stamp
    x0, y0, x1, y1 = first.region
    assert x1 - x0 > 1.0 and y1 - y0 > 1.0            # the drifted part of the lap moved
    assert smeared[0] < 0.8                            # before: walls doubled by the drift
    assert _on_walls(g.live_map, world) > 0.95         # after the last redraw
    assert g.redraws == len(seen) and len(g.redraw_ms) == len(seen)
    assert len(g.trajectory()) == len(g.node_front)    # no per-scan list kept
    assert not g._scan_front


def test_a_symmetric_corridor_never_closes_a_loop():
    """Up and down a 60 m corridor of two bare walls: every old submap is a candidate that fits
    anywhere along it.  Each is refused (no structure along the corridor); no false closure
    folds the map."""
    corridor = World(np.array([[-40.0, -1.5, 40.0, -1.5], [-40.0, 1.5, 40.0, 1.5]]))
    xs = np.concatenate([np.arange(-25.0, 25.0, 0.25), np.arange(25.0, -25.0, -0.25)])
    yaw = np.where(np.arange(len(xs)) < len(xs) // 2, 0.0, math.pi)
    truth = np.column_stack([xs, np.zeros_like(xs), yaw])
    g = _run(corridor, truth, loop_closure=True, yaw_per_m=0.0, scale=1.03)
    assert g.loop_searches > 0
    assert g.loop_closures == 0, g.stats()
    assert g.loop_rejected["degenerate"] > 0


def test_the_pose_graph_survives_a_restart():
    g = PoseGraph()
    rng = np.random.default_rng(1)
    p = np.zeros(3)
    for k in range(30):
        g.add_node(p)
        if k:
            step = np.array([0.5, 0.0, 0.1]) + rng.normal(0, 0.01, 3)
            g.add_edge(k - 1, k, step, (0.02, 0.02, 0.01))
            p = compose(p, step)
    g.add_edge(0, 29, np.array([0.3, 0.2, 0.1]), (0.05, 0.05, 0.01), loop=True)
    g.add_prior(15, g.guesses[15] + np.array([0.2, 0.0, 0.0]), (0.3, 0.3, 0.05))
    g.optimise(extra_iterations=3)
    before = g.poses()
    again = PoseGraph.from_state(g.state())
    assert len(again) == len(g) and again.loops == 1 and again.priors == g.priors
    # iSAM2 relinearises only past a threshold: rebuilt from scratch it lands within millimetres
    np.testing.assert_allclose(again.poses(), before, atol=1e-2)


class JumpingFront(DriftingFront):
    """A front end that follows the truth, but one match lands 0.8 m and 10 deg off (a wrong
    local minimum, scoring ``score``) and every later pose carries that error along."""

    def __init__(self, world: World, truth: np.ndarray, at: int, score: float) -> None:
        super().__init__(world, truth, 0.0, 1.0)
        self.at, self.score = at, score

    def process(self, ranges, angles, stamp, odom_prior=None, max_range=None):
        pose, q, up = super().process(ranges, angles, stamp, odom_prior, max_range)
        if self.k - 1 >= self.at:
            pose = compose(np.array([0.8, 0.0, math.radians(10.0)]), pose)
        if self.k - 1 == self.at:
            q = ScanQuality(True, "", self.score, q.n_points)
        return pose, q, up


def test_a_match_that_disagrees_with_odometry_does_not_move_the_pose():
    """Never worse than odometry without evidence: a poorly scored jump is not believed (the
    edge takes the odometry's motion, and it is counted); the poses stay with the odometry,
    which here is true.  Without odometry there is nothing to check it against."""
    world = office_world()
    truth = loop_trajectory(60)[:40]
    for odometry in (True, False):
        front = JumpingFront(world, truth, at=20, score=0.35)
        g = GraphSlam(backend=BackendConfig(loop_closure=False), front=front)  # type: ignore[arg-type]
        for i, p in enumerate(truth):
            g.process(cast_scan(world, p, ANG), ANG, 0.1 * i, odom_prior=p if odometry else None)
        err = _errors(g, truth)
        if odometry:
            assert g.disagreements == 1
            assert err.max() < 0.05 and math.hypot(*(g.pose[:2] - truth[-1, :2])) < 0.05
        else:                              # no odometry to compare with: the jump stays
            assert g.disagreements == 0 and err[25:].min() > 0.5


def test_a_well_scored_correction_is_evidence_and_stands():
    """A match that scores well is evidence of its own (wheel slip in a turn: the scan, not the
    odometry, is right): the graph keeps it even though the odometry disagrees."""
    world = office_world()
    truth = loop_trajectory(60)[:40]
    front = JumpingFront(world, truth, at=20, score=0.85)
    g = GraphSlam(backend=BackendConfig(loop_closure=False), front=front)  # type: ignore[arg-type]
    for i, p in enumerate(truth):
        g.process(cast_scan(world, p, ANG), ANG, 0.1 * i, odom_prior=p)
    assert g.disagreements == 0 and _errors(g, truth)[25:].min() > 0.5


EKF = dict(odom_sigma_xy=0.1, odom_sigma_xy_per_m=0.005, odom_sigma_yaw=0.02, odom_sigma_yaw_per_m=0.002)


def test_a_loop_closure_the_odometry_contradicts_is_refused(monkeypatch):
    """A scan that matches a place seen from another side can score best a truck-width off.
    Every match the search returns here is 1.5 m off the truth: with an odometry as good as an
    autopilot's EKF each is refused (and counted); with wheel odometry's uncertainty, after
    tens of metres, it cannot be told apart and the graph bends."""
    import zenav.services.mapper.backend as backend
    real = backend.search

    def off_by_a_truck_width(image, pts, initial, window):
        r = real(image, pts, initial, window)
        if r.ok:
            r = type(r)(**{**r.__dict__, "pose": compose(r.pose, np.array([0.0, 1.5, 0.0]))})
        return r

    monkeypatch.setattr(backend, "search", off_by_a_truck_width)
    world = office_world()
    truth = _laps(100, 2)
    runs = {}
    for name, kw in (("ekf", EKF), ("wheels", {})):
        front = DriftingFront(world, truth, 0.0, 1.0)       # the front end and the odometry are exact
        g = GraphSlam(backend=BackendConfig(**kw), front=front)  # type: ignore[arg-type]
        for i, p in enumerate(truth):
            g.process(cast_scan(world, p, ANG), ANG, 0.1 * i, odom_prior=p)
        runs[name] = g
    ekf, wheels = runs["ekf"], runs["wheels"]
    assert ekf.loop_closures == 0 and ekf.loop_rejected["odometry_disagrees"] >= 3, ekf.stats()
    assert _errors(ekf, truth).max() < 0.05
    assert wheels.loop_closures >= 3 and _errors(wheels, truth).max() > 0.3


def test_an_absolute_odometry_prior_holds_a_sliding_front_end():
    """Along a bare corridor a scan matcher slides (here 4 % long): with an EKF's pose as each
    keyframe's prior the graph stays with it, and the map in the frame the vehicle flies in."""
    corridor = World(np.array([[-40.0, -1.5, 40.0, -1.5], [-40.0, 1.5, 40.0, 1.5]]))
    xs = np.arange(-25.0, 25.0, 0.25)
    truth = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)])
    errs = {}
    for prior in (0.0, 0.3):
        front = DriftingFront(corridor, truth, 0.0, 1.04)
        g = GraphSlam(backend=BackendConfig(loop_closure=False, odom_prior_sigma_xy=prior,
                                            odom_prior_sigma_yaw=0.05 if prior else 0.0, **EKF),
                      front=front)  # type: ignore[arg-type]
        for i, p in enumerate(truth):
            g.process(cast_scan(corridor, p, ANG), ANG, 0.1 * i, odom_prior=p)
        errs[prior] = _errors(g, truth)
        assert len(g.graph.priors) == (len(g.node_front) if prior else 0)
    assert errs[0.0].max() > 1.5                   # 4 % of 50 m
    assert errs[0.3].max() < 0.3, errs[0.3].max()
