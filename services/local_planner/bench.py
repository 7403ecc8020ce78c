"""``zenav bench vfh``: time per VFH+ decision at 360, 720 and 1600 beams.

Scans come from the 2-D harness (a cluttered yard of poles and walls, 2 cm range noise) taken
along a flight line, so every decision sees a different scan, as in flight.  Each run times
``--decisions`` calls of :meth:`VectorFieldHistogram.decide` after a warm-up; the numbers quoted
are the medians over ``--runs`` runs of each run's median and 99th percentile.  The target is
<= 0.5 ms median at 1600 beams (issue 6).

    zenav bench vfh [--json OUT] [--runs 5] [--decisions 500] [--beams 360 720 1600] [--plot PNG]
                    [--scenarios] [--scenario-plot PNG] [--quiet]

JSON output (:func:`zenav.benchmark.write_json`'s envelope): ``results``, a list of
``{"beams", "median_ms", "p99_ms"}``.

``--scenarios`` also flies the closed-loop harness scenarios (pole on the path, wall across it,
slalom, 3.2 m corridor, L-shaped corridor) and prints, per scenario, the minimum surface
clearance (centre-to-surface minus vehicle radius), the time until the goal is reached and the
flown length over the path length; ``--scenario-plot`` draws the trajectories.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from zenav import benchmark

from .planner import LocalPlanner
from .sim2d import Box, Circle, ClosedLoopResult, Lidar2D, PointVehicle, World2D, run_closed_loop
from .vfh import VectorFieldHistogram, VfhConfig

DEFAULT_BEAMS = (360, 720, 1600)
N_POSES = 64


def yard() -> World2D:
    """Poles and walls around a 30 m flight line along y = 0."""
    rng = np.random.default_rng(42)
    poles = tuple(
        Circle(float(x), float(y), float(r))
        for x, y, r in zip(rng.uniform(0, 30, 25), rng.uniform(-8, 8, 25), rng.uniform(0.15, 0.6, 25))
        if abs(y) > 1.0
    )
    walls = (Box(-5.0, 9.0, 35.0, 9.5), Box(-5.0, -9.5, 35.0, -9.0), Box(12.0, 3.0, 14.0, 6.0))
    return World2D(poles + walls)


def scans(n_beams: int, world: World2D) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """``N_POSES`` scans ``(angles, ranges, yaw)`` along the flight line."""
    lidar = Lidar2D(n_beams=n_beams, noise_std=0.02, seed=n_beams)
    out = []
    for i in range(N_POSES):
        x, yaw = 30.0 * i / N_POSES, 0.3 * math.sin(i / 5.0)
        angles, ranges = lidar.scan(world, x, 0.0, yaw)
        out.append((angles, ranges, yaw))
    return out


def time_run(vfh: VectorFieldHistogram, data: list, decisions: int, warmup: int = 50) -> np.ndarray:
    """Milliseconds per decision for ``decisions`` calls (after ``warmup`` untimed ones)."""
    times = np.empty(decisions)
    velocity = np.array([1.5, 0.0])
    for i in range(warmup + decisions):
        angles, ranges, yaw = data[i % len(data)]
        t0 = time.perf_counter_ns()
        vfh.decide(angles, ranges, (0.0, 0.0, yaw), velocity, 0.0, 1.5)
        dt = time.perf_counter_ns() - t0
        if i >= warmup:
            times[i - warmup] = dt * 1e-6
    return times


def measure(beams: list[int], runs: int, decisions: int, config: VfhConfig,
            progress: bool = True) -> tuple[list[dict], dict]:
    """Returns the summary rows and the raw times per beam count (last run)."""
    world = yard()
    rows, raw = [], {}
    with benchmark.progress(len(beams) * runs, "vfh bench", enabled=progress) as bar:
        for n in beams:
            data = scans(n, world)
            per_run = benchmark.repeat(lambda _i, d=data: time_run(VectorFieldHistogram(config), d, decisions),
                                       runs, progress=bar)
            raw[n] = per_run[-1]
            rows.append({"beams": n,
                         "median_ms": round(benchmark.median(benchmark.median(t) for t in per_run), 4),
                         "p99_ms": round(benchmark.median(benchmark.percentile(t, 99) for t in per_run), 4)})
    return rows, raw


def plot(raw: dict, path: Path) -> None:
    benchmark.plot_histogram(path, {f"{n} beams": times for n, times in raw.items()},
                             xlabel="time per decision (ms)", ylabel="decisions", title="VFH+ decision time",
                             target=0.5, target_label="0.5 ms target")


SCENARIOS: dict[str, tuple[World2D, list[list[float]]]] = {
    "pole": (World2D((Circle(10.0, 0.1, 0.5),)), [[0.0, 0.0], [20.0, 0.0]]),
    "wall": (World2D((Box(9.5, -5.0, 10.0, 1.5),)), [[0.0, 0.0], [20.0, 0.0]]),
    "slalom": (World2D((Circle(6.0, 0.3, 0.4), Circle(11.0, -0.3, 0.4), Circle(16.0, 0.3, 0.4))),
               [[0.0, 0.0], [22.0, 0.0]]),
    "corridor_3.2m": (World2D((Box(2.0, 1.6, 20.0, 2.1), Box(2.0, -2.1, 20.0, -1.6))),
                      [[0.0, 0.0], [22.0, 0.0]]),
    "l_corridor": (World2D((Box(-1.0, -2.5, 12.0, -2.0), Box(-1.0, 2.0, 8.0, 2.5),
                            Box(12.0, -2.5, 12.5, 20.0), Box(7.5, 2.0, 8.0, 20.0))),
                   [[0.0, 0.0], [10.0, 0.0], [10.0, 18.0]]),
}


def fly_scenarios(progress: bool = True) -> dict[str, ClosedLoopResult]:
    def fly(name: str) -> ClosedLoopResult:
        world, path = SCENARIOS[name]
        planner = LocalPlanner()
        planner.set_path(np.array(path), seq=1, stamp=1.0, altitude=2.0)
        vehicle = PointVehicle(position=np.array([path[0][0], path[0][1], 2.0]))
        return run_closed_loop(planner, world, vehicle, lidar=Lidar2D(n_beams=720, noise_std=0.02, seed=5))

    names = list(SCENARIOS)
    flown = benchmark.repeat(lambda i: fly(names[i]), len(names), "scenarios", unit="scenario", progress=progress)
    return dict(zip(names, flown))


def report_scenarios(results: dict[str, ClosedLoopResult]) -> None:
    rows = []
    for name, r in results.items():
        path = np.array(SCENARIOS[name][1])
        planned = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
        flown = float(np.sum(np.hypot(*np.diff(r.positions[:, :2], axis=0).T)))
        rows.append([name, r.goal_reached, f"{r.min_clearance:.2f}", f"{r.goal_time:.1f}", f"{flown / planned:.3f}"])
    print(benchmark.table(["scenario", "goal", "min_clear_m", "goal_s", "length_ratio"], rows, "rrrrr", pad=True))


def plot_scenarios(results: dict[str, ClosedLoopResult], path: Path) -> None:
    import matplotlib.patches as patches

    cols = 3
    rows = -(-len(results) // cols)
    with benchmark.figure(path, rows, cols, figsize=(5 * cols, 3.5 * rows), dpi=110, squeeze=False) as (_fig, axes):
        for ax in axes.flat[len(results):]:
            ax.set_visible(False)
        for ax, (name, r) in zip(axes.flat, results.items()):
            world, waypoints = SCENARIOS[name]
            for o in world.obstacles:
                if isinstance(o, Circle):
                    ax.add_patch(patches.Circle((o.cx, o.cy), o.radius, color="0.4"))
                else:
                    ax.add_patch(patches.Rectangle((o.xmin, o.ymin), o.xmax - o.xmin, o.ymax - o.ymin,
                                                   color="0.4"))
            wp = np.array(waypoints)
            ax.plot(wp[:, 0], wp[:, 1], "k--", lw=1, label="global path")
            ax.plot(r.positions[:, 0], r.positions[:, 1], "b-", lw=1.5, label="flown")
            ax.set_title(f"{name}: min clearance {r.min_clearance:.2f} m")
            ax.set_aspect("equal")
            ax.autoscale_view()
        axes.flat[0].legend(loc="lower left", fontsize=8)


def main(argv: list[str] | None = None) -> int:
    ap = benchmark.parser("vfh", __doc__, runs=5, runs_help="runs per beam count (median of runs)",
                          plot="histogram of decision times")
    ap.add_argument("--decisions", type=int, default=500, help="timed decisions per run")
    ap.add_argument("--beams", type=int, nargs="+", default=list(DEFAULT_BEAMS))
    ap.add_argument("--scenarios", action="store_true",
                    help="also fly the closed-loop harness scenarios and print their numbers")
    ap.add_argument("--scenario-plot", type=Path, metavar="PNG",
                    help="draw the scenario trajectories (implies --scenarios)")
    args = ap.parse_args(argv)
    if args.decisions < 1 or min(args.beams) < 3:
        ap.error("--decisions must be >= 1 and --beams >= 3")
    rows, raw = measure(args.beams, args.runs, args.decisions, VfhConfig(), not args.quiet)
    print(benchmark.table(["beams", "median_ms", "p99_ms"],
                          [[r["beams"], f"{r['median_ms']:.3f}", f"{r['p99_ms']:.3f}"] for r in rows], "rrr", pad=True))
    print(f"(median over {args.runs} runs of {args.decisions} decisions each)")
    if args.json:
        benchmark.write_json(args.json, "vfh", args, {"results": rows})
    if args.plot:
        plot(raw, args.plot)
    if args.scenarios or args.scenario_plot:
        results = fly_scenarios(not args.quiet)
        report_scenarios(results)
        if args.scenario_plot:
            plot_scenarios(results, args.scenario_plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
