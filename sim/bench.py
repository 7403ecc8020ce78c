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
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import statistics
import sys
import time
from pathlib import Path

import numpy as np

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
                "scan_ms": statistics.median(scan_ms) if scan_ms else 0.0}
    finally:
        runner.close()


def _plot(results: dict[str, dict[str, float]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(x - 0.2, [results[n]["rtf_lidar"] for n in names], 0.4, label="physics + autopilot + lidar 10 Hz")
    ax.bar(x + 0.2, [results[n]["rtf_no_lidar"] for n in names], 0.4, label="without lidar")
    ax.axhline(TARGET_HEADROOM, color="red", linestyle="--", label=f"target {TARGET_HEADROOM:.0f}x")
    ax.set_xticks(x, names)
    ax.set_ylabel("simulated s per CPU s (median)")
    ax.set_title("zenav simulator: real-time factor on one core")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zenav bench sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", action="append", choices=BUILTIN_WORLDS,
                   help="scenario(s) to measure (default: paper-truck and forest)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    p.add_argument("--runs", type=int, default=3, help="runs per configuration (median)")
    p.add_argument("--samples", type=int, default=1600, help="lidar rays per revolution")
    p.add_argument("--lidar-hz", type=float, default=10.0)
    p.add_argument("--out", default="out/bench", help="directory for sim.json and sim.png")
    p.add_argument("--no-plot", action="store_true")
    args = p.parse_args(argv)
    if args.runs < 1 or not args.seconds > 0:
        p.error("--runs must be >= 1 and --seconds > 0")
    from tqdm import tqdm

    scenarios = args.scenario or ["paper-truck", "forest"]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # receives (and drops) the telemetry
    sink.bind(("127.0.0.1", 0))
    results: dict[str, dict[str, float]] = {}
    try:
        jobs = [(s, lidar) for s in scenarios for lidar in (True, False)]
        raw: dict[tuple[str, bool], list[dict[str, float]]] = {j: [] for j in jobs}
        with tqdm(total=len(jobs) * args.runs, desc="sim bench", unit="run", file=sys.stderr) as bar:
            for run in range(args.runs):
                for scenario, lidar in jobs:
                    raw[(scenario, lidar)].append(one_run(scenario, args.seed + run, args.seconds, args.samples,
                                                          lidar, sink.getsockname()[1], args.lidar_hz))
                    bar.update()
    finally:
        sink.close()
    print(f"simulator real-time factor (simulated s per CPU s), {args.seconds:.0f} simulated s per run, "
          f"median of {args.runs} runs, lidar {args.samples} rays at {args.lidar_hz:g} Hz, physics 240 Hz, "
          f"autopilot 100 Hz")
    print(f"{'scenario':<12} {'RTF lidar':>10} {'(min-max)':>13} {'RTF no lidar':>13} {'wall RTF':>9} "
          f"{'scan CPU ms':>12} {'scans':>6}")
    for scenario in scenarios:
        with_l, without = raw[(scenario, True)], raw[(scenario, False)]
        rtfs = [r["rtf"] for r in with_l]
        results[scenario] = {
            "rtf_lidar": statistics.median(rtfs), "rtf_lidar_min": min(rtfs), "rtf_lidar_max": max(rtfs),
            "rtf_no_lidar": statistics.median(r["rtf"] for r in without),
            "rtf_wall_lidar": statistics.median(r["rtf_wall"] for r in with_l),
            "scan_ms": statistics.median(r["scan_ms"] for r in with_l),
            "scans_per_run": statistics.median(r["scans"] for r in with_l)}
        r = results[scenario]
        print(f"{scenario:<12} {r['rtf_lidar']:>9.1f}x {r['rtf_lidar_min']:>5.1f}-{r['rtf_lidar_max']:<5.1f}x "
              f"{r['rtf_no_lidar']:>12.1f}x {r['rtf_wall_lidar']:>8.1f}x {r['scan_ms']:>12.2f} "
              f"{r['scans_per_run']:>6.0f}")
    worst = min(r["rtf_lidar"] for r in results.values())
    verdict = "meets" if worst >= TARGET_HEADROOM else "MISSES"
    print(f"worst median real-time factor with the lidar: {worst:.1f}x "
          f"({verdict} the {TARGET_HEADROOM:.0f}x target)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sim.json").write_text(json.dumps({"args": vars(args), "results": results}, indent=2))
    if not args.no_plot:
        _plot(results, out / "sim.png")
        print(f"plot: {out / 'sim.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
