"""Recorder benchmark: can one host record a flight's traffic, and how faithful is replay?

    zenav bench recorder [--seconds 20] [--runs 3] [--out DIR] [--quiet]

A synthetic flight of ``--seconds`` at the real rates (1600-beam scans at 10 Hz, fc/state at
50 Hz, setpoints and histograms at 10 Hz, a 64x64-tile map delta at 1 Hz) is written to MCAP
as fast as possible, read back, and replayed (speed 1, no-op publisher) to measure lateness.
Prints medians over ``--runs`` runs: write throughput (messages/s, MB/s, x real time), file
size, read throughput, replay lateness (median / max).  ``--out`` also writes JSON
(:func:`zenav.benchmark.write_json`'s envelope: ``medians`` and each run's values, ``runs``) + PNG.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from zenav import benchmark
from zenav import messages as m
from zenav.keys import Keys
from zenav.recording.mcapio import McapRecorder, read_all
from zenav.recording.replay import replay


def synthetic_flight(seconds: float, seed: int = 0) -> list[tuple[int, str, bytes]]:
    """(log_time_ns, key, payload) of a flight at the real rates, time ordered."""
    rng = np.random.default_rng(seed)
    k = Keys("bench")
    out: list[tuple[int, str, bytes]] = []
    angles = np.linspace(0, 2 * np.pi, 1600, endpoint=False, dtype=np.float32)
    t0 = 1_700_000_000_000_000_000
    n_state = int(seconds * 50)
    for i in range(n_state):
        t = t0 + i * 20_000_000
        out.append((t, k.fc_state, m.VehicleState(seq=i, position=(i * 0.01, 0.0, 1.8), armed=True,
                                                  mode="GUIDED").encode()))
        if i % 5 == 0:
            j = i // 5
            out.append((t + 1, k.scan, m.Scan(seq=j, angles=angles, ranges=rng.uniform(
                0.5, 12, 1600).astype(np.float32)).encode()))
            out.append((t + 2, k.setpoint, m.Setpoint(seq=j, velocity=(0.5, 0, 0), mode="follow").encode()))
            out.append((t + 3, k.histogram, m.Histogram(alpha=np.pi / 36, magnitudes=rng.random(72, np.float32),
                                                        blocked=np.zeros(72, np.uint8)).encode()))
        if i % 50 == 0:
            tile = (rng.random((64, 64)) * 100).astype(np.int8)
            out.append((t + 4, k.map_grid, m.GridDelta(seq=i // 50 + 1, base_seq=i // 50, epoch=1,
                                                       resolution=0.05, tile=64,
                                                       tiles=[(i // 50 % 8, 0, tile)]).encode()))
    return out


def one_run(flight: list[tuple[int, str, bytes]], seconds: float, tmp: Path) -> dict[str, float]:
    f = tmp / "bench.mcap"
    nbytes = sum(len(p) for _, _, p in flight)
    t = time.perf_counter()
    now = [0.0]        # flight time drives the flush period: a chunk per 0.5 s of flight
    with McapRecorder(f, flush_period_s=0.5, clock=lambda: now[0]) as rec:
        for ts, key, payload in flight:
            now[0] = (ts - flight[0][0]) / 1e9
            rec.write(key, payload, log_time_ns=ts)
    w = time.perf_counter() - t
    t = time.perf_counter()
    recs, res = read_all(f)
    r = time.perf_counter() - t
    assert len(recs) == len(flight) and not res.truncated
    # replay lateness at speed 1 on a short slice (wall-clock bound): first 3 s of the flight
    first = [x for x in recs if x.log_time_ns - recs[0].log_time_ns < 3e9]
    lateness: list[float] = []
    start = time.monotonic()
    t0 = first[0].log_time_ns
    replay(first, lambda x: lateness.append(time.monotonic() - start - (x.log_time_ns - t0) / 1e9), speed=1.0)
    return {"messages": len(flight), "payload_mb": nbytes / 1e6, "write_s": w,
            "write_msgs_per_s": len(flight) / w, "write_mb_per_s": nbytes / 1e6 / w,
            "write_x_realtime": seconds / w, "file_mb": f.stat().st_size / 1e6,
            "read_msgs_per_s": len(recs) / r, "replay_late_median_ms": 1e3 * benchmark.median(lateness),
            "replay_late_max_ms": 1e3 * max(lateness)}


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("recorder", __doc__, runs=3, json="", out="folder for recorder_bench.json and .png")
    p.add_argument("--seconds", type=float, default=20.0, help="length of the synthetic flight")
    a = p.parse_args(argv)
    if a.seconds <= 0:
        p.error("--seconds must be > 0")
    flight = synthetic_flight(a.seconds)
    with tempfile.TemporaryDirectory() as d:
        runs = benchmark.repeat(lambda _i: one_run(flight, a.seconds, Path(d)), a.runs, "recorder bench",
                                progress=not a.quiet)
    med = benchmark.medians(runs)
    print(f"synthetic flight: {a.seconds:g} s, {med['messages']:.0f} messages, "
          f"{med['payload_mb']:.1f} MB of payload (medians of {a.runs} runs)")
    print(f"  write   {med['write_msgs_per_s']:10.0f} msg/s  {med['write_mb_per_s']:7.1f} MB/s  "
          f"{med['write_x_realtime']:6.1f} x real time   file {med['file_mb']:.1f} MB (zstd)")
    print(f"  read    {med['read_msgs_per_s']:10.0f} msg/s")
    print(f"  replay  lateness median {med['replay_late_median_ms']:.2f} ms, "
          f"max {med['replay_late_max_ms']:.2f} ms (speed 1, first 3 s)")
    if a.out:
        out = Path(a.out)
        benchmark.write_json(out / "recorder_bench.json", "recorder", a, {"medians": med, "runs": runs})
        benchmark.plot_bars(out / "recorder_bench.png", ["write (x real time)", "read (k msg/s)"],
                            {f"median of {a.runs} (min-max)": [
                                benchmark.summary(r["write_x_realtime"] for r in runs),
                                benchmark.summary(r["read_msgs_per_s"] / 1e3 for r in runs)]},
                            title=f"recorder, {a.seconds:g} s synthetic flight, median of {a.runs}",
                            figsize=(6, 3.5), dpi=100)
        print(f"wrote {out / 'recorder_bench.json'} and {out / 'recorder_bench.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
