"""Benchmark: the simulator's real-time factor with the lidar at 10 Hz (``zenav bench sim``).

Each run builds a scenario, arms the emulated autopilot (real MAVLink telemetry goes out
on UDP to a local sink socket), takes off and hovers turning while the runner steps
physics at 240 Hz, the autopilot at 100 Hz and casts a full lidar revolution (1600 rays by
default) every 0.1 s of simulated time.  The loop runs unpaced, so

    real-time factor = simulated seconds / CPU seconds of the loop

is the headroom over real time (target: >= 3).  It is quoted per CPU second of this
(single-threaded) process, so other load on a shared machine does not count against it,
and per wall second.  Also measured: the same loop without the lidar, and the median cost
of one revolution.  Medians over ``--runs`` runs.

    zenav bench sim [--scenario NAME ...] [--seconds 20] [--runs 3] [--out out/bench] [--no-plot] [--quiet]

``--out`` gets ``sim.json`` (:func:`zenav.benchmark.write_json`'s envelope, the medians per
scenario under ``results``) and ``sim.png``.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from pathlib import Path

from zenav import benchmark
from zenav.sim.autopilot import ACCEPTED, AutopilotConfig
from zenav.sim.control import Setpoint
from zenav.sim.lidar import LidarConfig
from zenav.sim.runner import RunnerConfig, SimRunner, make_runner
from zenav.sim.world import BUILTIN_WORLDS

TARGET_HEADROOM = 3.0


def _build(scenario: str, seed: int, samples: int, sink_port: int, lidar_hz: float) -> SimRunner:
    ap = AutopilotConfig(target=("127.0.0.1", sink_port), ekf_ready_s=0.0, position_ready_s=0.0, rc_fallback_s=None)
    return make_runner(scenario, seed, autopilot=ap, lidar=LidarConfig(samples=samples, rate_hz=lidar_hz),
                       runner=RunnerConfig(time_scale=math.inf, lidar_hz=lidar_hz, log_every_s=1e9))


def _fly(runner: SimRunner) -> None:
    """Arm, take off to the mission altitude and hover there turning at 0.5 rad/s, so the
    scans sweep the scenario without the vehicle crashing into it (scripted, no client)."""
    ap = runner.autopilot
    assert ap is not None
    runner.run(duration=0.1)
    if ap.set_mode("GUIDED") != ACCEPTED or ap.arm() != ACCEPTED:
        raise RuntimeError("the autopilot refused GUIDED/arming in the benchmark")
    world = runner.sim.world
    ap.takeoff(world.mission_altitude)
    runner.run(duration=4.0)
    here = runner.sim.truth().position
    ap.guide(Setpoint(position=(here[0], here[1], world.mission_altitude + runner.sim.rest_height), yaw_rate=0.5))


def one_run(scenario: str, seed: int, seconds: float, samples: int, lidar: bool, sink_port: int,
            lidar_hz: float = 10.0) -> dict[str, float]:
    """One measured run; returns real-time factor, scans and timings."""
    runner = _build(scenario, seed, samples, sink_port, lidar_hz)
    try:
        _fly(runner)
        if lidar:
            runner.add_scan_hook(lambda _t, _a, _r: None)
        busy0, sim0, scans0 = runner.stats.busy_time, runner.sim.time, runner.stats.scans
        cpu0 = time.process_time()
        runner.run(duration=seconds)
        cpu = time.process_time() - cpu0
        busy = runner.stats.busy_time - busy0
        simulated = runner.sim.time - sim0
        scan_ms = []
        if lidar:
            for _ in range(10):
                t0 = time.process_time()
                runner.sim.lidar_scan()
                scan_ms.append((time.process_time() - t0) * 1e3)
        return {"rtf": simulated / cpu if cpu > 0 else 0.0, "rtf_wall": simulated / busy if busy > 0 else 0.0,
                "scans": runner.stats.scans - scans0, "sim_s": simulated,
                "scan_ms": benchmark.median(scan_ms) if scan_ms else 0.0}
    finally:
        runner.close()


def _plot(raw: dict[tuple[str, bool], list[dict[str, float]]], scenarios: list[str], path: Path) -> None:
    def rtf(lidar: bool) -> list[benchmark.Summary]:
        return [benchmark.summary(r["rtf"] for r in raw[(s, lidar)]) for s in scenarios]

    benchmark.plot_bars(path, scenarios, {"physics + autopilot + lidar 10 Hz": rtf(True), "without lidar": rtf(False)},
                        ylabel="simulated s per CPU s (median, min-max)",
                        title="zenav simulator: real-time factor on one core",
                        target=TARGET_HEADROOM, target_label=f"target {TARGET_HEADROOM:.0f}x")


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("sim", __doc__, runs=3, runs_help="runs per configuration (median)", json="",
                         out="directory for sim.json and sim.png", out_default="out/bench")
    p.add_argument("--scenario", action="append", choices=BUILTIN_WORLDS,
                   help="scenario(s) to measure (default: paper-truck and forest)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    p.add_argument("--samples", type=int, default=1600, help="lidar rays per revolution")
    p.add_argument("--lidar-hz", type=float, default=10.0)
    p.add_argument("--no-plot", action="store_true")
    args = p.parse_args(argv)
    if not args.seconds > 0:
        p.error("--seconds must be > 0")

    scenarios = args.scenario or ["paper-truck", "forest"]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # receives (and drops) the telemetry
    sink.bind(("127.0.0.1", 0))
    results: dict[str, dict[str, float]] = {}
    jobs = [(s, lidar) for s in scenarios for lidar in (True, False)]
    raw: dict[tuple[str, bool], list[dict[str, float]]] = {j: [] for j in jobs}
    try:
        with benchmark.progress(len(jobs) * args.runs, "sim bench", enabled=not args.quiet) as bar:
            for run in range(args.runs):      # every configuration once per round: load swings hit all alike
                for scenario, lidar in jobs:
                    raw[(scenario, lidar)].append(one_run(scenario, args.seed + run, args.seconds, args.samples,
                                                          lidar, sink.getsockname()[1], args.lidar_hz))
                    bar.update()
    finally:
        sink.close()
    print(f"simulator real-time factor (simulated s per CPU s), {args.seconds:.0f} simulated s per run, "
          f"median of {args.runs} runs, lidar {args.samples} rays at {args.lidar_hz:g} Hz, physics 240 Hz, "
          f"autopilot 100 Hz")
    for scenario in scenarios:
        with_l, without = raw[(scenario, True)], raw[(scenario, False)]
        rtf = benchmark.summary(r["rtf"] for r in with_l)
        results[scenario] = {
            "rtf_lidar": rtf.median, "rtf_lidar_min": rtf.min, "rtf_lidar_max": rtf.max,
            "rtf_no_lidar": benchmark.median(r["rtf"] for r in without),
            **{k: benchmark.median(r[key] for r in with_l)
               for k, key in (("rtf_wall_lidar", "rtf_wall"), ("scan_ms", "scan_ms"), ("scans_per_run", "scans"))}}
    print(benchmark.table(
        ["scenario", "RTF lidar", "(min-max)", "RTF no lidar", "wall RTF", "scan CPU ms", "scans"],
        [[s, f"{r['rtf_lidar']:.1f}x", f"{r['rtf_lidar_min']:.1f}-{r['rtf_lidar_max']:.1f}x", f"{r['rtf_no_lidar']:.1f}x",
          f"{r['rtf_wall_lidar']:.1f}x", f"{r['scan_ms']:.2f}", f"{r['scans_per_run']:.0f}"] for s, r in results.items()],
        "lrrrrrr", pad=True))
    worst = min(r["rtf_lidar"] for r in results.values())
    verdict = "meets" if worst >= TARGET_HEADROOM else "MISSES"
    print(f"worst median real-time factor with the lidar: {worst:.1f}x "
          f"({verdict} the {TARGET_HEADROOM:.0f}x target)")
    out = Path(args.out)
    benchmark.write_json(out / "sim.json", "sim", args, {"results": results})
    if not args.no_plot:
        _plot(raw, scenarios, out / "sim.png")
        print(f"plot: {out / 'sim.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
