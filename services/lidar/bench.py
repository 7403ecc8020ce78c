"""Benchmark: CPU time per scan through the driver's decode + assembly + filtering path.

Synthetic 1600-beam revolutions (an off-centre room, 1 % no-returns) are encoded once as
the device would send them (standard nodes and express capsules), then fed through
``NodeStreamDecoder`` / ``CapsuleStreamDecoder`` -> ``RevolutionAssembler`` ->
``ScanFilter`` in read-sized chunks, as :meth:`RPLidarDriver._stream` does.  Serial I/O is
not measured (it is the kernel's).  Reported: median over runs of the process CPU time per
scan, with the per-stage split; target < 1 ms per scan.

    zenav bench lidar [--beams 1600] [--revolutions 100] [--runs 7] [--chunks 256,1024,4096]
                      [--pty-revolutions 30] [--pty-runs 3] [--polls 0.02,0.05]
                      [--plot out/bench/lidar.png]

A second part reads the emulated device through a real pty with the real driver and
reports the driver thread's CPU per scan (serial reads included).
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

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
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = [f"{m}\n{c} B" for m, c in results]
    ax.boxplot(list(results.values()), tick_labels=labels)
    ax.axhline(TARGET_MS, color="r", ls="--", label="target 1 ms")
    ax.set_ylabel("CPU ms per scan")
    ax.set_title("RPLidar decode + assembly + filter, 1600-beam revolutions")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="zenav bench lidar", description=__doc__.splitlines()[0])
    ap.add_argument("--beams", type=int, default=1600, help="samples per revolution")
    ap.add_argument("--revolutions", type=int, default=100, help="revolutions per run")
    ap.add_argument("--runs", type=int, default=7, help="runs per case (median reported)")
    ap.add_argument("--chunks", default="256,1024,4096", help="read sizes in bytes, comma-separated")
    ap.add_argument("--modes", default="standard,express")
    ap.add_argument("--plot", type=Path, default=None, help="write a PNG box plot here")
    ap.add_argument("--pty-revolutions", type=int, default=30,
                    help="turns read from the emulator over a real pty (0 skips this part)")
    ap.add_argument("--pty-runs", type=int, default=3, help="runs per pty case")
    ap.add_argument("--polls", default="0.02,0.05", help="driver poll periods (s) to try")
    args = ap.parse_args(argv)
    if args.beams < 32 or args.revolutions < 2 or args.runs < 1:
        ap.error("need beams >= 32, revolutions >= 2, runs >= 1")
    chunks = [int(c) for c in args.chunks.split(",") if c]
    modes = [m for m in args.modes.split(",") if m]
    for m in modes:
        if m not in ("standard", "express"):
            ap.error(f"unknown mode {m!r}")
    results: dict[tuple[str, int], list[float]] = {}
    rows: list[tuple] = []
    cases = [(m, c) for m in modes for c in chunks]
    with tqdm(total=len(cases) * args.runs, desc="lidar bench", unit="run") as bar:
        for mode in modes:
            stream = synthetic_stream(args.beams, args.revolutions, mode)
            for chunk in chunks:
                per_scan, stages = [], []
                for _ in range(args.runs):
                    r = run_once(stream, mode, chunk)
                    per_scan.append(1e3 * r.cpu_s / max(r.scans, 1))
                    stages.append([1e3 * v / max(r.scans, 1)
                                   for v in (r.decode_s, r.assemble_s, r.filter_s)])
                    bar.update(1)
                results[(mode, chunk)] = per_scan
                med_stage = np.median(np.array(stages), axis=0)
                rows.append((mode, chunk, r.scans, statistics.median(per_scan), *med_stage))
    print(f"\n{args.beams}-beam revolutions, {args.revolutions} per run, median of {args.runs} runs")
    print(f"{'mode':9s} {'read B':>7s} {'scans':>6s} {'CPU ms/scan':>12s} "
          f"{'decode':>8s} {'assemble':>9s} {'filter':>8s}")
    for mode, chunk, scans, med, dec, asm, flt in rows:
        flag = "ok" if med < TARGET_MS else "OVER TARGET"
        print(f"{mode:9s} {chunk:7d} {scans:6d} {med:12.3f} {dec:8.3f} {asm:9.3f} {flt:8.3f}  {flag}")
    if args.pty_revolutions > 0:
        print(f"\nthrough a pty from the emulator process ({args.beams} beams at 10 Hz, "
              f"{args.pty_revolutions} turns, median of {args.pty_runs}): driver thread CPU "
              "incl. serial reads")
        polls = [float(v) for v in args.polls.split(",") if v]
        pty_rows = []
        with tqdm(total=len(modes) * len(polls) * args.pty_runs, desc="pty", unit="run") as bar:
            for mode in modes:
                for poll in polls:
                    ms = []
                    for _ in range(args.pty_runs):
                        ms.append(run_pty(mode, args.beams, args.pty_revolutions, poll))
                        bar.update(1)
                    pty_rows.append((mode, poll, statistics.median(ms), min(ms), max(ms)))
        print(f"{'mode':9s} {'poll s':>7s} {'CPU ms/scan':>12s} {'min':>7s} {'max':>7s}")
        for mode, poll, med, lo, hi in pty_rows:
            print(f"{mode:9s} {poll:7.3f} {med:12.3f} {lo:7.3f} {hi:7.3f}  "
                  f"{'ok' if med < TARGET_MS else 'OVER TARGET'}")
    if args.plot and results:
        _plot(results, args.plot)
        print(f"plot: {args.plot}")
    if rows:
        worst = max(r[3] for r in rows)
        print(f"pure path: worst median {worst:.3f} ms per scan (target < {TARGET_MS} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
