"""``zenav bench maplink``: the map's bytes/s on the link, and the mapper's memory and CPU,
over a long flight.

    zenav bench maplink [--world campus] [--seed 1] [--speed 3] [--back] [--budget B] [--json OUT]

Flies a route through a simulator world (``zenav.sim.world``: campus, orchard, forest, ...)
without the simulator: the route is the shortest path on a 0.5 m raster of the world kept
1.3 m clear of every obstacle (start to goal, and back with ``--back``); the lidar is an
exact 2-D ray cast of the obstacles' footprints at the flight altitude (1600 beams, 10 Hz,
25 m, 5 mm noise, a beam without return beyond); the odometry prior is the truth with a
slow random-walk drift.  The real mapper cores run on it: :class:`HectorSlam` and the
:class:`~zenav.services.mapper.tiles.TilePublisher` every ``publish_period_s`` of flight
time, each :class:`~zenav.messages.GridDelta` encoded as it goes on the wire.

Prints and writes (``--json``): route length and flight time; map/grid bytes/s on the link
(mean over the flight, the largest 1 s and 10 s windows), the same without a budget (what
the deltas would need), tiles and bytes of the published map (one query answer), the SLAM's
map memory, the median CPU per scan, the SLAM's worst pose error against the truth.  The JSON
is in :func:`zenav.benchmark.write_json`'s envelope, these keys beside it.  One flight, no
repetitions (the flight is long, and seeded).
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from zenav import benchmark
from zenav.services.mapper.slam import HectorSlam, SlamConfig
from zenav.services.mapper.synthetic import World as SegWorld
from zenav.services.mapper.synthetic import beam_angles, cast_scan
from zenav.services.mapper.tiles import PublishConfig, TilePublisher

BEAMS, RATE_HZ, MAX_RANGE = 1600, 10.0, 25.0
CLEARANCE_M, RASTER_M = 1.3, 0.5


def footprint_segments(world) -> np.ndarray:
    """The obstacles' footprints at the mission altitude as wall segments (M, 4)."""
    from zenav.sim.world import Cylinder
    z = world.mission_altitude
    segs: list[tuple[float, float, float, float]] = []
    for o in world.obstacles:
        lo, hi = o.z_range
        if not lo <= z <= hi:
            continue
        if isinstance(o, Cylinder):
            a = np.linspace(0.0, 2 * math.pi, 17)
            px, py = o.center[0] + o.radius * np.cos(a), o.center[1] + o.radius * np.sin(a)
        else:
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            hx, hy = o.size[0] / 2, o.size[1] / 2
            corners = np.array([(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)])
            px = o.center[0] + c * corners[:, 0] - s * corners[:, 1]
            py = o.center[1] + s * corners[:, 0] + c * corners[:, 1]
        segs += [(px[i], py[i], px[i + 1], py[i + 1]) for i in range(len(px) - 1)]
    return np.array(segs, dtype=np.float64).reshape(-1, 4)


def route(world, back: bool) -> np.ndarray:
    """Shortest 8-connected path (x, y) start -> goal (-> start) on a raster kept clear."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from zenav.sim.world import rasterize
    occ = rasterize(world, RASTER_M, inflate=CLEARANCE_M)
    free = ~occ.occupied
    ny, nx = free.shape
    idx = -np.ones(free.shape, dtype=np.int64)
    idx[free] = np.arange(int(free.sum()))
    rows, cols, w = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):     # each 8-neighbour pair once
        j0, j1 = max(0, -dx), nx - max(0, dx)
        a, b = free[0:ny - dy, j0:j1], free[dy:ny, j0 + dx:j1 + dx]
        ia, ib = idx[0:ny - dy, j0:j1], idx[dy:ny, j0 + dx:j1 + dx]
        ok = a & b
        rows.append(ia[ok])
        cols.append(ib[ok])
        w.append(np.full(int(ok.sum()), math.hypot(dx, dy)))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    n = int(free.sum())
    g = csr_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                   shape=(n, n))
    ox, oy = occ.origin

    def node(p) -> int:
        i, j = int((p[1] - oy) / RASTER_M), int((p[0] - ox) / RASTER_M)
        if not free[i, j]:
            raise SystemExit(f"{world.name}: {tuple(p)} is not {CLEARANCE_M} m clear")
        return int(idx[i, j])

    s, t = node(world.start_xy), node(world.goal_xy)
    _, pred = dijkstra(g, indices=s, return_predecessors=True)
    if pred[t] < 0:
        raise SystemExit(f"{world.name}: no route {CLEARANCE_M} m clear")
    cells = [t]
    while cells[-1] != s:
        cells.append(int(pred[cells[-1]]))
    cells.reverse()
    yx = np.argwhere(free)[cells]
    pts = np.column_stack([ox + (yx[:, 1] + 0.5) * RASTER_M, oy + (yx[:, 0] + 0.5) * RASTER_M])
    pts[0], pts[-1] = world.start_xy, world.goal_xy
    if back:
        pts = np.vstack([pts, pts[-2::-1]])
    return pts


def sample_route(pts: np.ndarray, speed: float, rate: float) -> np.ndarray:
    """Poses (x, y, yaw) every 1/rate s along ``pts`` at ``speed``; yaw follows the route
    smoothly (a heading filtered over about 1 s)."""
    seg = np.diff(pts, axis=0)
    d = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    s = np.arange(0.0, d[-1], speed / rate)
    x, y = np.interp(s, d, pts[:, 0]), np.interp(s, d, pts[:, 1])
    head = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    k = max(1, int(rate))
    head = np.convolve(np.pad(head, (k, k), mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), "valid")
    return np.column_stack([x, y, (head + math.pi) % (2 * math.pi) - math.pi])


def near(segs: np.ndarray, xy: np.ndarray, r: float) -> np.ndarray:
    """Segments that may come within ``r`` of ``xy`` (midpoint within r + half length)."""
    mid = (segs[:, :2] + segs[:, 2:]) / 2
    half = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) / 2
    return segs[np.hypot(mid[:, 0] - xy[0], mid[:, 1] - xy[1]) <= r + half]


def run(world_name: str, seed: int, speed: float, back: bool, cfg: PublishConfig,
        max_s: float = 0.0, progress: bool = True) -> dict:
    from zenav.sim.world import load_world
    world = load_world(world_name, seed=seed)
    segs = footprint_segments(world)
    path = route(world, back)
    poses = sample_route(path, speed, RATE_HZ)
    if max_s > 0:
        poses = poses[:int(max_s * RATE_HZ)]
    ang = beam_angles(BEAMS)
    rng = np.random.default_rng(seed)
    drift = np.cumsum(rng.normal(0.0, 0.002, (len(poses), 3)), axis=0) * (1.0, 1.0, 0.5)
    start = poses[0]
    slam = HectorSlam(SlamConfig(), initial_pose=tuple(start))
    budgeted = TilePublisher(slam.config.finest_resolution, slam.config.grow_chunk, 1, cfg)
    unlimited = TilePublisher(slam.config.finest_resolution, slam.config.grow_chunk, 2,
                              PublishConfig(**{**cfg.__dict__, "link_budget_bytes_s": 0}))
    per_period = int(round(cfg.publish_period_s * RATE_HZ))
    sent: list[int] = []
    demand: list[int] = []
    cpu: deque[float] = deque()
    worst = 0.0
    t_wall = time.perf_counter()
    with benchmark.progress(len(poses), f"{world_name}, {len(poses) / RATE_HZ:.0f} s flight", unit="scan",
                            enabled=progress) as bar:
        for i, p in enumerate(poses):
            w = SegWorld(near(segs, p[:2], MAX_RANGE)) if len(segs) else SegWorld(np.zeros((0, 4)))
            r = cast_scan(w, p, ang, max_range=MAX_RANGE, noise_std=0.005, rng=rng) \
                if len(w.segments) else np.full(BEAMS, MAX_RANGE, np.float32)
            r = np.where(r >= MAX_RANGE, np.inf, r).astype(np.float32)       # no return: +inf
            t0 = time.thread_time()
            est, _, _ = slam.process(r, ang, i / RATE_HZ, odom_prior=p + drift[i], max_range=MAX_RANGE)
            cpu.append(time.thread_time() - t0)
            worst = max(worst, math.hypot(est[0] - p[0], est[1] - p[1]))
            if (i + 1) % per_period == 0:
                now = (i + 1) / RATE_HZ
                for pub, out in ((budgeted, sent), (unlimited, demand)):
                    d = pub.collect(slam.maps.finest, now)
                    out.append(len(d.encode()) if d is not None else 0)
            bar.update()
            if i % 200 == 0:
                bar.note(f"{slam.maps.finest.n_tiles} tiles")
    answer = budgeted.answer() or []
    answer_bytes = [len(a.encode()) for a in answer]
    seg_len = np.hypot(*np.diff(path, axis=0).T).sum()
    per_s = cfg.publish_period_s

    def windows(xs: list[int], n: int) -> float:
        k = max(1, int(round(n / per_s)))
        if len(xs) < k:
            return sum(xs) / max(len(xs) * per_s, 1e-9)
        c = np.convolve(xs, np.ones(k), "valid")
        return float(c.max()) / (k * per_s)

    flight = len(poses) / RATE_HZ
    g = slam.maps.finest
    return {
        "world": world_name, "seed": seed, "speed_mps": speed, "route_m": round(float(seg_len), 1),
        "flight_s": round(flight, 1), "scans": len(poses), "beams": BEAMS,
        "publish_period_s": cfg.publish_period_s, "link_budget_bytes_s": cfg.link_budget_bytes_s,
        "min_change": cfg.min_change,
        "link_bytes_s_mean": round(sum(sent) / flight),
        "link_bytes_s_max_1s": round(windows(sent, 1)),
        "link_bytes_s_max_10s": round(windows(sent, 10)),
        "demand_bytes_s_mean": round(sum(demand) / flight),
        "demand_bytes_s_max_1s": round(windows(demand, 1)),
        "demand_bytes_s_max_10s": round(windows(demand, 10)),
        "tiles_waiting_at_end": budgeted.waiting,
        "map_tiles": g.n_tiles,
        "map_area_m2_tiles": round(g.n_tiles * (g.tile * g.resolution) ** 2),
        "map_bbox_m": [round(g.shape[1] * g.resolution, 1), round(g.shape[0] * g.resolution, 1)],
        "slam_map_bytes": slam.maps.nbytes,
        "dense_equivalent_bytes": int(sum(l.shape[0] * l.shape[1] * 12 for l in slam.maps.levels)),
        "query_answer_parts": len(answer), "query_answer_bytes": int(sum(answer_bytes)),
        "query_answer_max_part_bytes": int(max(answer_bytes, default=0)),
        "cpu_ms_per_scan_median": round(benchmark.median(cpu) * 1e3, 2),
        "slam_error_m_max": round(worst, 3),
        "wall_s": round(time.perf_counter() - t_wall, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = benchmark.parser("maplink", __doc__, json="write the results here")
    d = PublishConfig()
    ap.add_argument("--world", default="campus", help="sim world name or file (default campus)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speed", type=float, default=3.0, help="m/s along the route")
    ap.add_argument("--back", action="store_true", help="fly back to the start as well")
    ap.add_argument("--budget", type=int, default=d.link_budget_bytes_s,
                    help=f"link_budget_bytes_s (default {d.link_budget_bytes_s}; 0: none)")
    ap.add_argument("--period", type=float, default=d.publish_period_s, help="publish_period_s")
    ap.add_argument("--min-change", type=int, default=d.min_change,
                    help=f"min_change (default {d.min_change}; 1: every change is sent)")
    ap.add_argument("--max-s", type=float, default=0.0, help="fly at most this long (0: the route)")
    a = ap.parse_args(argv)
    cfg = PublishConfig(publish_period_s=a.period, link_budget_bytes_s=a.budget,
                        min_change=a.min_change)
    out = run(a.world, a.seed, a.speed, a.back, cfg, a.max_s, not a.quiet)
    print(f"{out['world']} (seed {out['seed']}): {out['route_m']} m route, {out['flight_s']} s at "
          f"{out['speed_mps']} m/s, {out['scans']} scans of {out['beams']} beams")
    print(f"  map/grid on the link: {out['link_bytes_s_mean'] / 1e3:.1f} kB/s mean, "
          f"{out['link_bytes_s_max_1s'] / 1e3:.1f} kB/s max over 1 s, "
          f"{out['link_bytes_s_max_10s'] / 1e3:.1f} over 10 s "
          f"(budget {out['link_budget_bytes_s'] / 1e3:g} kB/s, min_change {out['min_change']}, "
          f"{out['tiles_waiting_at_end']} tiles "
          f"waiting at the end)")
    print(f"  without a budget: {out['demand_bytes_s_mean'] / 1e3:.1f} kB/s mean, "
          f"{out['demand_bytes_s_max_1s'] / 1e3:.1f} max over 1 s, "
          f"{out['demand_bytes_s_max_10s'] / 1e3:.1f} over 10 s")
    print(f"  map: {out['map_tiles']} tiles ({out['map_area_m2_tiles']} m2) in a "
          f"{out['map_bbox_m'][0]} x {out['map_bbox_m'][1]} m box; SLAM memory "
          f"{out['slam_map_bytes'] / 1e6:.1f} MB (dense grids of that box: "
          f"{out['dense_equivalent_bytes'] / 1e6:.0f} MB); query answer "
          f"{out['query_answer_bytes'] / 1e3:.0f} kB in {out['query_answer_parts']} parts")
    print(f"  CPU per scan (median) {out['cpu_ms_per_scan_median']} ms, SLAM error max "
          f"{out['slam_error_m_max']} m, {out['wall_s']} s wall")
    if a.json:
        benchmark.write_json(a.json, "maplink", a, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
