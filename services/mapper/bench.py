"""``zenav bench slam``: run the mapper on a CARMEN log, report speed and accuracy.

    zenav bench slam --log FILE.clf [--relations FILE] [--json OUT] [--png OUT]

Prints scans per second (time spent in ``GraphSlam.process`` only: front end, loop-closure
search and graph optimisation; one core, the kernels are single-threaded numba; also per
second of the thread's CPU time, which a shared machine disturbs less than the wall clock)
and, with a relations file, the Kuemmerle et al. 2009 errors; writes the JSON contract keys
``scans, scans_per_s, relations_used, trans_error_m_mean, trans_error_m_std,
rot_error_deg_mean, rot_error_deg_std`` (plus a few extra, documented keys) and the map as
PNG.  The log's wheel odometry is the prior (``--no-odometry`` to run on scans alone);
``--no-loop-closure`` runs the front end alone.  With loop closure the errors are those of
the final graph; the front end's own and the raw odometry's are printed beside them, with
the loop closures (``loop_closures``) and the optimisation times (``optimisation_ms_median``,
``optimisation_ms_p99``).  Afterwards it times 1600-beam scans of the synthetic office world
(``--synthetic-beams 0`` to skip), median of ``--runs`` runs, against the >= 40 scans/s target.
The JSON is in :func:`zenav.benchmark.write_json`'s envelope, these keys beside it.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from zenav import benchmark
from zenav.recording.carmen import LaserRecord, read_lasers, read_relations
from zenav.services.mapper.backend import BackendConfig, GraphSlam
from zenav.services.mapper.evaluate import relation_errors
from zenav.services.mapper.persist import export_png
from zenav.services.mapper.slam import HectorSlam, SlamConfig
from zenav.services.mapper.synthetic import (
    OFFICE_PLACEMENT,
    beam_angles,
    cast_scan,
    loop_trajectory,
    office_world,
    transform_poses,
)

TARGET_1600_BEAMS = 40.0


def _warm_up() -> None:
    """Compile (or load from cache) the numba kernels outside the timed loop."""
    world = office_world()
    ang = beam_angles(90)
    slam = HectorSlam(SlamConfig(initial_size_m=20.0))
    for i, p in enumerate(loop_trajectory(4)):
        slam.process(cast_scan(world, p, ang), ang, float(i), odom_prior=p, max_range=30.0)
    slam.matcher._search(slam.maps.levels[-1], np.zeros((4, 2)), np.zeros(3))


#: with --live, the redraw pacing of the mapper service (redraw_interval_s 5 s) in scans at 10 Hz
LIVE_REDRAW_SCANS = 50


def run_log(lasers: list[LaserRecord], config: SlamConfig, use_odometry: bool,
            progress: bool = True, backend: BackendConfig | None = None, live: bool = False
            ) -> tuple[np.ndarray, np.ndarray, float, GraphSlam]:
    """Replay ``lasers`` through the front end and the back end (``backend``, default
    :class:`BackendConfig`); returns (stamps, every scan's pose on the final graph, seconds in
    process(), slam); the CPU seconds of those calls are in ``slam.bench_cpu_s`` and the front
    end's own poses in ``slam.bench_front_poses``.  ``live``: as the mapper service runs it,
    drawing the corrected map as it goes and again after loop closures (at most every
    ``LIVE_REDRAW_SCANS`` scans), the drawing timed with the rest."""
    slam = GraphSlam(config, backend or BackendConfig(), draw_map=live)
    last_redraw = -LIVE_REDRAW_SCANS
    stamps = np.empty(len(lasers))
    poses = np.empty((len(lasers), 3))
    spent = cpu = 0.0
    with benchmark.progress(len(lasers), "slam", unit="scan", enabled=progress) as bar:
        for i, rec in enumerate(lasers):
            t0, c0 = time.perf_counter(), time.thread_time()
            pose, _, _ = slam.process(rec.ranges, rec.angles, rec.stamp,
                                      odom_prior=rec.odom if use_odometry else None,
                                      max_range=rec.max_range)
            if live and i - last_redraw >= LIVE_REDRAW_SCANS and slam.redraw_due:
                slam.redraw()
                last_redraw = i
            spent += time.perf_counter() - t0
            cpu += time.thread_time() - c0
            stamps[i] = rec.stamp
            poses[i] = slam.front.pose
            bar.update()
    slam.bench_cpu_s = cpu            # type: ignore[attr-defined]
    slam.bench_front_poses = poses    # type: ignore[attr-defined]
    return stamps, slam.trajectory(), spent, slam


def synthetic_rate(beams: int, scans: int, runs: int, progress: bool = True,
                   cpu_rates: list[float] | None = None) -> tuple[float, list[float], float]:
    """Median scans/s of ``scans`` 360-deg scans with ``beams`` beams each around the
    synthetic office (odometry prior with noise); also the worst pose error (m).  Each run's
    scans per CPU second are appended to ``cpu_rates``."""
    world = office_world().transformed(OFFICE_PLACEMENT)
    ang = beam_angles(beams)
    truth = transform_poses(OFFICE_PLACEMENT, loop_trajectory(scans))
    rng = np.random.default_rng(7)
    ranges = [cast_scan(world, p, ang, noise_std=0.01, rng=rng) for p in truth]
    odom = truth + np.column_stack([np.cumsum(rng.normal(0, 0.01, (scans, 2)), axis=0),
                                    np.cumsum(rng.normal(0, 0.005, scans))])

    def one(_run: int) -> tuple[float, float, float]:
        """(scans per second, scans per CPU second, worst pose error) of one run."""
        slam = GraphSlam(SlamConfig(initial_size_m=20.0), initial_pose=tuple(truth[0]))
        spent = cpu = worst = 0.0
        for i in range(scans):
            t0, c0 = time.perf_counter(), time.thread_time()
            pose, _, _ = slam.process(ranges[i], ang, float(i) * 0.1, odom_prior=odom[i],
                                      max_range=30.0)
            spent += time.perf_counter() - t0
            cpu += time.thread_time() - c0
            worst = max(worst, float(np.hypot(*(pose[:2] - truth[i, :2]))))
        return scans / spent, scans / cpu if cpu > 0 else math.inf, worst

    out = benchmark.repeat(one, runs, f"{beams}-beam runs", progress=progress)
    rates = [rate for rate, _, _ in out]
    if cpu_rates is not None:
        cpu_rates.extend(c for _, c, _ in out)
    return benchmark.median(rates), rates, max(w for _, _, w in out)


def main(argv: list[str] | None = None) -> int:
    ap = benchmark.parser("slam", __doc__, runs=3, runs_help="runs of the synthetic timing")
    ap.add_argument("--log", required=True, type=Path, help="CARMEN log (FLASER / ROBOTLASER1)")
    ap.add_argument("--relations", type=Path, help="ground-truth relations file")
    ap.add_argument("--png", type=Path, help="write the final map (finest level) as PNG")
    ap.add_argument("--no-odometry", action="store_true",
                    help="ignore the log's wheel odometry (scan matching alone)")
    ap.add_argument("--no-loop-closure", action="store_true",
                    help="the front end alone (no loop-closure search; the graph only chains scans)")
    ap.add_argument("--live", action="store_true",
                    help="as the mapper service runs: the corrected map drawn as it goes and again "
                         f"after loop closures (at most every {LIVE_REDRAW_SCANS} scans), timed too")
    ap.add_argument("--max-scans", type=int, default=0, help="use only the first N scans")
    ap.add_argument("--synthetic-beams", type=int, default=1600,
                    help="also time synthetic scans with this many beams (0: skip)")
    ap.add_argument("--synthetic-scans", type=int, default=200)
    args = ap.parse_args(argv)
    progress = not args.quiet
    lasers = read_lasers(args.log)
    if args.max_scans > 0:
        lasers = lasers[:args.max_scans]
    if not lasers:
        print(f"{args.log}: no laser scans", file=sys.stderr)
        return 2
    config = SlamConfig()
    _warm_up()
    backend = BackendConfig(loop_closure=not args.no_loop_closure)
    stamps, poses, spent, slam = run_log(lasers, config, not args.no_odometry, progress, backend, args.live)
    n = len(lasers)
    st = slam.stats()
    out: dict[str, object] = {
        "scans": n,
        "scans_per_s": n / spent if spent > 0 else math.inf,
        "scans_per_cpu_s": n / slam.bench_cpu_s if slam.bench_cpu_s > 0 else math.inf,
        "relations_used": 0,
        "trans_error_m_mean": math.nan, "trans_error_m_std": math.nan,
        "rot_error_deg_mean": math.nan, "rot_error_deg_std": math.nan,
        "log": str(args.log),
        "beams": int(lasers[0].ranges.size),
        "odometry_prior": not args.no_odometry,
        "map_updates": slam.map_updates,
        "rejected": dict(slam.rejected),
        "loop_closure": backend.loop_closure,
        "loop_closures": st["loop_closures"],
        "loop_searches": st["loop_searches"],
        "loop_rejected": st["loop_rejected"],
        "nodes": st["nodes"], "submaps": st["submaps"],
        "odometry_disagreements": st["disagreements"],
        "optimisation_ms_median": st["optimisation_ms_median"],
        "optimisation_ms_p99": st["optimisation_ms_p99"],
        "live": args.live,
    }
    if args.live:
        r = benchmark.summary(slam.redraw_ms or [0.0])
        out.update({"redraws": slam.redraws, "redraw_ms_median": r.median, "redraw_ms_max": r.max})
    print(f"{args.log.name}: {n} scans of {out['beams']} beams, "
          f"{out['scans_per_s']:.0f} scans/s (one core; {out['scans_per_cpu_s']:.0f} per CPU "
          f"second), prior: "
          f"{'wheel odometry from the log' if out['odometry_prior'] else 'none'}")
    print(f"  map updates {slam.map_updates}, rejected/flagged {dict(slam.rejected)}")
    print(f"  back end: {st['nodes']} nodes, {st['submaps']} submaps, loop closures {st['loop_closures']} "
          f"of {st['loop_searches']} searches (refused {st['loop_rejected']}), optimisation "
          f"{st['optimisation_ms_median']:.2f} ms median, {st['optimisation_ms_p99']:.1f} ms p99; "
          f"{st['disagreements']} matches disagreed with the odometry (edge from odometry)"
          + ("" if backend.loop_closure else " (--no-loop-closure)"))
    if args.live:
        print(f"  live map: drawn again {out['redraws']} times, {out['redraw_ms_median']:.0f} ms median, "
              f"{out['redraw_ms_max']:.0f} ms max (included in the rate)")
    if args.relations:
        relations = read_relations(args.relations)
        errs = relation_errors(stamps, poses, relations)
        out.update(errs.summary())
        front = relation_errors(stamps, slam.bench_front_poses, relations)  # type: ignore[attr-defined]
        odom = relation_errors(stamps, np.array([r.odom for r in lasers], dtype=np.float64), relations)
        out["front_end_trans_error_m_mean"] = front.summary()["trans_error_m_mean"]
        out["odometry_trans_error_m_mean"] = odom.summary()["trans_error_m_mean"]
        print(f"  front end alone {out['front_end_trans_error_m_mean']:.4f} m, raw odometry "
              f"{out['odometry_trans_error_m_mean']:.4f} m (mean translational error)")
        out["relations_unmatched"] = errs.unmatched
        out["trans_error_m_mean_other_order"] = (float(np.mean(errs.trans_in_t2))
                                                 if errs.used else math.nan)
        print(f"  relations used {errs.used} (unmatched {errs.unmatched}): translational "
              f"{out['trans_error_m_mean']:.4f} +- {out['trans_error_m_std']:.4f} m, rotational "
              f"{out['rot_error_deg_mean']:.3f} +- {out['rot_error_deg_std']:.3f} deg "
              f"(inverse(rel)∘est order: {out['trans_error_m_mean_other_order']:.4f} m)")
    if args.png:
        t0 = time.perf_counter()
        grid = (slam.corrected_map().finest if backend.loop_closure
                else slam.live_map if args.live else slam.maps.finest)
        rebuilt = time.perf_counter() - t0
        export_png(grid, args.png, trajectory=poses)
        print(f"  map written to {args.png}" + (f" (rebuilt from the graph's {st['nodes']} nodes in "
                                               f"{rebuilt:.1f} s)" if backend.loop_closure else ""))
    if args.synthetic_beams > 0:
        cpu_rates: list[float] = []
        med, rates, worst = synthetic_rate(args.synthetic_beams, args.synthetic_scans,
                                           args.runs, progress, cpu_rates)
        cpu_rate = benchmark.median(cpu_rates)
        out.update({"synthetic_beams": args.synthetic_beams,
                    "synthetic_scans_per_s": med,
                    "synthetic_scans_per_s_runs": rates,
                    "synthetic_scans_per_cpu_s": cpu_rate,
                    "synthetic_max_pose_error_m": worst,
                    "synthetic_target_met": med >= TARGET_1600_BEAMS})
        print(f"  synthetic {args.synthetic_beams}-beam scans: median {med:.0f} scans/s "
              f"({cpu_rate:.0f} per CPU second) over "
              f"{len(rates)} runs (target >= {TARGET_1600_BEAMS:.0f}: "
              f"{'met' if med >= TARGET_1600_BEAMS else 'NOT met'}), worst pose error "
              f"{worst:.3f} m")
    if args.json:
        benchmark.write_json(args.json, "slam", args, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
