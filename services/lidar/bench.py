"""Benchmark: CPU time per scan through the driver's decode + assembly + filtering path.

Synthetic 1600-beam revolutions (an off-centre room, 1 % no-returns) are encoded once as
the device would send them (standard nodes and express capsules), then fed through
``NodeStreamDecoder`` / ``CapsuleStreamDecoder`` -> ``RevolutionAssembler`` ->
``ScanFilter`` in read-sized chunks, as :meth:`RPLidarDriver._stream` does.  Serial I/O is
not measured (it is the kernel's).  Reported: median over runs of the process CPU time per
scan, with the per-stage split; target < 1 ms per scan.

    zenav bench lidar [--beams 1600] [--revolutions 100] [--runs 7] [--chunks 256,1024,4096]
                      [--pty-revolutions 30] [--pty-runs 3] [--polls 0.02,0.05]
                      [--plot out/bench/lidar.png] [--json OUT] [--quiet]

A second part reads the emulated device through a real pty with the real driver and
reports the driver thread's CPU per scan (serial reads included).

JSON output (:func:`zenav.benchmark.write_json`'s envelope): ``pure``, one row per mode and read
size (``cpu_ms_per_scan_median`` and the stages' ``decode_ms_median``, ``assemble_ms_median``,
``filter_ms_median``, ms per scan), and ``pty``, one row per
mode and poll period (``cpu_ms_per_scan_median``, ``_min``, ``_max``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zenav import benchmark
from zenav.services.lidar import rplidar_protocol as proto
from zenav.services.lidar.driver import RevolutionAssembler
from zenav.services.lidar.filters import FilterConfig, ScanFilter

TARGET_MS = 1.0


def synthetic_stream(beams: int, revolutions: int, mode: str, seed: int = 0) -> bytes:
    """The bytes a device would send for ``revolutions`` turns of ``beams`` samples."""
    rng = np.random.default_rng(seed)
    cw = np.arange(beams) * (360.0 / beams)
    a = np.radians(-cw)
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, 5.0 / c, -3.0 / np.where(c < 0, c, -1e-9))
        ty = np.where(s > 0, 2.5 / s, -1.5 / np.where(s < 0, s, -1e-9))
    base_mm = np.minimum(tx, ty) * 1000.0
    chunks = []
    samples_a, samples_d = [], []
    for _ in range(revolutions + 1):
        d = base_mm + rng.normal(0.0, 5.0, beams)
        d[rng.random(beams) < 0.01] = 0.0
        if mode == "standard":
            start = np.zeros(beams, bool)
            start[0] = True
            chunks.append(proto.encode_nodes(cw, d, np.where(d > 0, 47, 0), start))
        else:
            samples_a.append(cw)
            samples_d.append(d)
    if mode == "standard":
        return b"".join(chunks)
    sa, sd = np.concatenate(samples_a), np.concatenate(samples_d)
    n_caps = sa.size // proto.CAPSULE_SAMPLES
    return b"".join(proto.encode_capsule(sa[k * 32], sd[k * 32:(k + 1) * 32], new_scan=k == 0)
                    for k in range(n_caps))


@dataclass
class RunResult:
    scans: int
    cpu_s: float
    decode_s: float
    assemble_s: float
    filter_s: float


def run_once(stream: bytes, mode: str, chunk: int) -> RunResult:
    """Feed ``stream`` through the pipeline in ``chunk``-byte reads; time every stage."""
    decoder = proto.CapsuleStreamDecoder() if mode == "express" else proto.NodeStreamDecoder()
    assembler = RevolutionAssembler(min_beams=16)
    flt = ScanFilter(FilterConfig())                # the service's defaults
    dt = 1.0 / 16000.0
    t_dec = t_asm = t_flt = 0.0
    scans = 0
    cpu0 = time.process_time()
    pc = time.thread_time          # CPU of this thread: other agents' load does not count
    for i in range(0, len(stream), chunk):
        t0 = pc()
        batch = decoder.feed(stream[i:i + chunk])
        t1 = pc()
        out = assembler.push(batch, t1, dt)
        t2 = pc()
        for scan in out:
            flt.apply(scan)
            scans += 1
        t3 = pc()
        t_dec += t1 - t0
        t_asm += t2 - t1
        t_flt += t3 - t2
    return RunResult(scans, time.process_time() - cpu0, t_dec, t_asm, t_flt)


def run_pty(mode: str, beams: int, revolutions: int, poll_period: float) -> float:
    """CPU ms per scan of the driver thread reading the emulator over a real pty.

    The emulator runs as its own process (``python -m zenav.sim.rplidar_emu``), so only the
    driver's work is counted: serial reads (system calls included), decode, assembly and
    filtering (``time.thread_time`` of the consuming thread).
    """
    import os
    import subprocess
    import sys
    import tempfile

    from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver

    link = os.path.join(tempfile.gettempdir(), f"zenav-rplidar-bench-{os.getpid()}")
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-m", "zenav.sim.rplidar_emu", "--path", link,
                             "--beams", str(beams)], cwd=str(repo),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not os.path.exists(link):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the emulator process did not come up")
            time.sleep(0.05)
        driver = RPLidarDriver(RPLidarConfig(port=link, scan_mode=mode, poll_period=poll_period))
        flt = ScanFilter(FilterConfig())
        n = 0
        t0 = 0.0
        try:
            for scan in driver.scans():
                if n == 1:                      # skip the handshake and the first turn
                    t0 = time.thread_time()
                flt.apply(scan)
                n += 1
                if n > revolutions:
                    break
        finally:
            driver.close()
        return 1e3 * (time.thread_time() - t0) / max(n - 1, 1)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _plot(results: dict[tuple[str, int], list[float]], path: Path) -> None:
    benchmark.plot_box(path, {f"{m}\n{c} B": v for (m, c), v in results.items()}, ylabel="CPU ms per scan",
                       title="RPLidar decode + assembly + filter, 1600-beam revolutions",
                       target=TARGET_MS, target_label="target 1 ms")


def _flag(ms: float) -> str:
    return "ok" if ms < TARGET_MS else "OVER TARGET"


def main(argv: list[str] | None = None) -> int:
    ap = benchmark.parser("lidar", __doc__, runs=7, runs_help="runs per case (median reported)",
                          plot="write a PNG box plot here")
    ap.add_argument("--beams", type=int, default=1600, help="samples per revolution")
    ap.add_argument("--revolutions", type=int, default=100, help="revolutions per run")
    ap.add_argument("--chunks", default="256,1024,4096", help="read sizes in bytes, comma-separated")
    ap.add_argument("--modes", default="standard,express")
    ap.add_argument("--pty-revolutions", type=int, default=30,
                    help="turns read from the emulator over a real pty (0 skips this part)")
    ap.add_argument("--pty-runs", type=int, default=3, help="runs per pty case")
    ap.add_argument("--polls", default="0.02,0.05", help="driver poll periods (s) to try")
    args = ap.parse_args(argv)
    if args.beams < 32 or args.revolutions < 2:
        ap.error("need beams >= 32, revolutions >= 2, runs >= 1")
    chunks = [int(c) for c in args.chunks.split(",") if c]
    modes = [m for m in args.modes.split(",") if m]
    for m in modes:
        if m not in ("standard", "express"):
            ap.error(f"unknown mode {m!r}")
    results: dict[tuple[str, int], list[float]] = {}
    rows: list[dict] = []
    with benchmark.progress(len(modes) * len(chunks) * args.runs, "lidar bench", enabled=not args.quiet) as bar:
        for mode in modes:
            stream = synthetic_stream(args.beams, args.revolutions, mode)
            for chunk in chunks:
                runs = benchmark.repeat(lambda _i, c=chunk, st=stream, m=mode: run_once(st, m, c), args.runs,
                                        progress=bar)
                per_scan = [1e3 * r.cpu_s / max(r.scans, 1) for r in runs]
                stages = {k: benchmark.median(1e3 * t / max(r.scans, 1) for r, t in zip(runs, times))
                          for k, times in (("decode", [r.decode_s for r in runs]),
                                           ("assemble", [r.assemble_s for r in runs]),
                                           ("filter", [r.filter_s for r in runs]))}
                results[(mode, chunk)] = per_scan
                rows.append({"mode": mode, "read_bytes": chunk, "scans": runs[-1].scans,
                             "cpu_ms_per_scan_median": benchmark.median(per_scan),
                             **{f"{k}_ms_median": v for k, v in stages.items()}})
    print(f"\n{args.beams}-beam revolutions, {args.revolutions} per run, median of {args.runs} runs")
    print(benchmark.table(
        ["mode", "read B", "scans", "CPU ms/scan", "decode", "assemble", "filter", "target"],
        [[r["mode"], r["read_bytes"], r["scans"], f"{r['cpu_ms_per_scan_median']:.3f}", f"{r['decode_ms_median']:.3f}",
          f"{r['assemble_ms_median']:.3f}", f"{r['filter_ms_median']:.3f}", _flag(r["cpu_ms_per_scan_median"])] for r in rows],
        "lrrrrrrl", pad=True))
    pty_rows: list[dict] = []
    if args.pty_revolutions > 0:
        print(f"\nthrough a pty from the emulator process ({args.beams} beams at 10 Hz, "
              f"{args.pty_revolutions} turns, median of {args.pty_runs}): driver thread CPU "
              "incl. serial reads")
        polls = [float(v) for v in args.polls.split(",") if v]
        with benchmark.progress(len(modes) * len(polls) * args.pty_runs, "pty", enabled=not args.quiet) as bar:
            for mode in modes:
                for poll in polls:
                    s = benchmark.summary(benchmark.repeat(
                        lambda _i, m=mode, p=poll: run_pty(m, args.beams, args.pty_revolutions, p),
                        args.pty_runs, progress=bar))
                    pty_rows.append({"mode": mode, "poll_s": poll, "cpu_ms_per_scan_median": s.median,
                                     "cpu_ms_per_scan_min": s.min, "cpu_ms_per_scan_max": s.max})
        print(benchmark.table(
            ["mode", "poll s", "CPU ms/scan", "min", "max", "target"],
            [[r["mode"], f"{r['poll_s']:.3f}", f"{r['cpu_ms_per_scan_median']:.3f}", f"{r['cpu_ms_per_scan_min']:.3f}",
              f"{r['cpu_ms_per_scan_max']:.3f}", _flag(r["cpu_ms_per_scan_median"])] for r in pty_rows],
            "lrrrrl", pad=True))
    if args.plot and results:
        _plot(results, args.plot)
        print(f"plot: {args.plot}")
    if rows:
        worst = max(r["cpu_ms_per_scan_median"] for r in rows)
        print(f"pure path: worst median {worst:.3f} ms per scan (target < {TARGET_MS} ms)")
    if args.json:
        benchmark.write_json(args.json, "lidar", args, {"target_ms": TARGET_MS, "pure": rows, "pty": pty_rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
