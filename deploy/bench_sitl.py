"""`zenav bench sitl --sitl PATH [--scenario paper-truck] [--speedup 4] [--runs N]`: how much
faster than real time ArduCopter SITL flies a whole sim mission in lockstep.  Each run flies the
mission twice, in real time and at ``--speedup``, one after the other, so both see the same
machine; the ratio of their wall times (the whole `zenav sim`, start-up and shut-down
included) is the figure, its median over the runs the result.

Every flight takes free ports and its own SITL instance (``--isolated``).  ``--plot`` draws the
wall times of both kinds of flight and the ratio's target (1/3 at ``--speedup 4``)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from zenav import benchmark


def fly(sitl: str, scenario: str, speedup: float, out: Path, timeout_s: float) -> dict:
    """One `zenav sim --autopilot ardupilot-sitl` flight: its report plus ``wall_s``."""
    return benchmark.run_report([sys.executable, "-m", "zenav.deploy.cli", "sim", "--autopilot", "ardupilot-sitl",
                                 "--sitl", sitl, "--scenario", scenario, "--isolated",
                                 "--speedup", f"{speedup:g}", "--out", str(out)], out, timeout_s)


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("sitl", __doc__, runs=3, runs_help="pairs of flights (real time, then --speedup)",
                         json="write every flight and the summary", plot="wall times of both kinds of flight",
                         out="keep every flight's folder here")
    p.add_argument("--sitl", required=True, metavar="PATH", help="the ArduCopter SITL binary")
    p.add_argument("--scenario", default="paper-truck")
    p.add_argument("--speedup", type=float, default=4.0)
    p.add_argument("--timeout", type=float, default=600.0, help="per flight (s)")
    a = p.parse_args(argv)
    if a.speedup <= 1.0:
        p.error("--speedup must be above 1 (the baseline flies at 1)")
    sitl = str(Path(a.sitl).expanduser().resolve())
    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="zenav-bench-sitl-"))

    def pair(i: int) -> dict:
        real = fly(sitl, a.scenario, 1.0, base / f"run{i + 1}-x1", a.timeout)
        fast = fly(sitl, a.scenario, a.speedup, base / f"run{i + 1}-x{a.speedup:g}", a.timeout)
        ratio = fast["wall_s"] / real["wall_s"] if real.get("wall_s") and fast.get("wall_s") else None
        return {"run": i + 1, "real": real, "fast": fast, "ratio": None if ratio is None else round(ratio, 3)}

    def note(runs: list[dict]) -> str:
        return f"last ratio {runs[-1]['ratio']}"

    runs = benchmark.repeat(pair, a.runs, f"sitl {a.scenario} x1 / x{a.speedup:g}", unit="pair",
                            progress=not a.quiet, note=note)
    ok = [r for r in runs if r["real"].get("success") and r["fast"].get("success")]
    walls_real = [r["real"]["wall_s"] for r in ok]
    walls_fast = [r["fast"]["wall_s"] for r in ok]
    ratio = benchmark.summary(r["ratio"] for r in ok)
    summary = {
        "scenario": a.scenario, "speedup": a.speedup, "pairs": len(runs), "successful_pairs": len(ok),
        "collisions": sum((r[k].get("collisions") or 0) for r in runs for k in ("real", "fast")),
        "wall_s_real_median": benchmark.median(walls_real), "wall_s_fast_median": benchmark.median(walls_fast),
        "ratio_median": ratio.median, "ratio_max": ratio.max, "target_ratio": round(1.0 / 3.0, 3),
        "realtime_factor_fast_median": benchmark.median(r["fast"].get("realtime_factor") for r in ok),
        "flight_time_s_median": benchmark.median(r["fast"].get("flight_time_s") for r in ok),
    }
    print("\n" + benchmark.table(
        ["run", "x1 success", "x1 wall (s)", f"x{a.speedup:g} success", f"x{a.speedup:g} wall (s)",
         f"x{a.speedup:g} RTF", "ratio", "error"],
        [[r["run"], r["real"].get("success"), r["real"].get("wall_s"), r["fast"].get("success"),
          r["fast"].get("wall_s"), r["fast"].get("realtime_factor"), r["ratio"],
          (r["real"].get("error") or r["fast"].get("error") or "")[:60]] for r in runs]))
    if ok:
        print(f"\n{a.scenario} on ArduCopter SITL: {len(ok)}/{len(runs)} pairs flown, {summary['collisions']} "
              f"collisions; median wall {summary['wall_s_real_median']:.1f} s in real time, "
              f"{summary['wall_s_fast_median']:.1f} s at --speedup {a.speedup:g} (real-time factor "
              f"{summary['realtime_factor_fast_median']}); ratio median {ratio.median} (max {ratio.max}, "
              f"target < {summary['target_ratio']} at --speedup 4); flights in {base}")
    else:
        print(f"\nno pair of flights completed; flights in {base}")
    if a.plot and ok:
        benchmark.plot_box(a.plot, {"real time": walls_real, f"--speedup {a.speedup:g}": walls_fast},
                           ylabel="wall time of the whole zenav sim (s)",
                           title=f"{a.scenario} on ArduCopter SITL, {len(ok)} pairs",
                           target=summary["wall_s_real_median"] / 3.0, target_label="a third of real time")
    if a.json:
        benchmark.write_json(a.json, "sitl", a, {"summary": summary, "runs": runs})
    return 0 if len(ok) == len(runs) else 1


if __name__ == "__main__":
    sys.exit(main())
