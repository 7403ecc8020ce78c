"""`zenav bench chaos --scenario NAME|all --runs N [--out DIR] [--json OUT]`: link faults as statistics.

One chaos run (`zenav chaos`) shows whether a fault was survived once; a fault that bites one run
in six passes such a table by luck.  This runs every chosen scenario N times, each a full
`zenav chaos` in its own process with its own isolated ports (so the runs never talk to each
other), shows a progress bar, and prints per scenario: success, collisions, the detect, brake and
resume delays (median and max over the runs), and the samples missing (total and worst run).
Every run's folder (report.json, logs, timeline.png) is kept under ``--out``, and the runs'
timelines are gathered in ``OUT/timelines/`` (``<scenario>-<run>.png``).  Exit status 0 only if
every run succeeded.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from zenav import benchmark
from zenav.deploy.chaos import SCENARIOS

#: what each run's wall time may be beyond its flight limit: start-up, the faults' own length
#: (dropout-30s), landing and shut-down
MARGIN_S = 180.0

#: (report key, column title) of the delays summarised as median and max
DELAYS = (("detect_delay_s", "detect"), ("brake_delay_s", "brake"), ("resume_delay_s", "resume"))


def run_once(scenario: str, mission: str, seed: int, out: Path, flight_timeout_s: float) -> dict[str, Any]:
    """One `zenav chaos` in a process of its own; its report (or a failure saying why)."""
    return benchmark.run_report([sys.executable, "-m", "zenav.deploy.cli", "chaos", "--scenario", scenario,
                                 "--mission", mission, "--seed", str(seed), "--out", str(out),
                                 "--timeout", str(flight_timeout_s)], out, flight_timeout_s + MARGIN_S,
                                keep_output=True)


def summarise(scenario: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The per-scenario row: counts, and each delay's median and max over the runs that have it."""
    row: dict[str, Any] = {
        "scenario": scenario, "runs": len(runs),
        "successes": sum(1 for r in runs if r.get("success")),
        "collisions": sum(int(r.get("collisions") or 0) for r in runs),
    }
    for key, _ in DELAYS:
        s = benchmark.summary(r.get(key) for r in runs)
        row[f"{key}_median"] = _round(s.median)
        row[f"{key}_max"] = _round(s.max)
    missing = [int(r.get("samples_missing") or 0) for r in runs]
    row["samples_missing_total"] = sum(missing)
    row["samples_missing_worst"] = max(missing) if missing else 0
    row["onboard_bus_gap_s_max"] = _round(benchmark.summary(r.get("onboard_bus_gap_s") for r in runs).max)
    # silences of the onboard router caught with its stacks (zenav.deploy.stallwatch), per run
    row["onboard_stalls"] = [{"run": i + 1, **s} for i, r in enumerate(runs) for s in r.get("onboard_stalls") or []]
    row["failures"] = [{"run": i + 1, "error": r.get("error") or r.get("phase")}
                       for i, r in enumerate(runs) if not r.get("success")]
    return row


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, 3)


def markdown(rows: list[dict[str, Any]]) -> str:
    def fmt(v: Any) -> str:
        return "-" if v is None else f"{v:g}" if isinstance(v, float) else str(v)

    head = ["scenario", "success", "collisions"] + [f"{t} delay median / max (s)" for _, t in DELAYS] + \
        ["samples missing total / worst run", "onboard bus gap max (s)", "onboard router stalls"]
    cells = [[r["scenario"], f"{r['successes']}/{r['runs']}", r["collisions"]]
             + [f"{fmt(r[f'{k}_median'])} / {fmt(r[f'{k}_max'])}" for k, _ in DELAYS]
             + [f"{r['samples_missing_total']} / {r['samples_missing_worst']}", fmt(r.get("onboard_bus_gap_s_max")),
                len(r.get("onboard_stalls") or [])]
             for r in rows]
    return benchmark.table(head, cells)


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("chaos", __doc__, runs=5, runs_help="runs per scenario",
                         json="write the summary and every run's report here",
                         out="keep the runs here (default: a new temporary folder)")
    p.add_argument("--scenario", default="all",
                   help=f"a built-in scenario ({', '.join(SCENARIOS)}), a comma-separated list, or all")
    p.add_argument("--mission", default="paper-truck", help="the sim world to fly (default paper-truck)")
    p.add_argument("--seed", type=int, default=1, help="the world's seed (the same in every run)")
    p.add_argument("--timeout", type=float, default=240.0, help="flight time limit of each run (s)")
    a = p.parse_args(argv)
    names = list(SCENARIOS) if a.scenario == "all" else [s for s in a.scenario.split(",") if s]
    bad = [n for n in names if n not in SCENARIOS]
    if bad or not names:
        p.error(f"unknown scenario(s) {', '.join(bad) or a.scenario!r}; built in: {', '.join(SCENARIOS)}, all")

    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="zenav-bench-chaos-"))
    timelines = base / "timelines"
    timelines.mkdir(parents=True, exist_ok=True)
    reports: dict[str, list[dict[str, Any]]] = {}
    with benchmark.progress(len(names) * a.runs, "chaos", enabled=not a.quiet) as bar:
        def one(name: str, k: int) -> dict[str, Any]:
            bar.note(f"{name} run {k}/{a.runs}")
            folder = base / name / f"run-{k}"
            rep = run_once(name, a.mission, a.seed, folder, a.timeout)
            if (folder / "timeline.png").exists():
                shutil.copyfile(folder / "timeline.png", timelines / f"{name}-{k}.png")
            return rep

        def note(name: str, done: list[dict[str, Any]]) -> str:
            ok = sum(1 for rs in [*reports.values(), done] for r in rs if r.get("success"))
            return f"{name} run {len(done)}/{a.runs}, {ok}/{sum(map(len, reports.values())) + len(done)} ok"

        for name in names:
            reports[name] = benchmark.repeat(lambda i, n=name: one(n, i + 1), a.runs, progress=bar,
                                             note=lambda done, n=name: note(n, done))
    rows = [summarise(n, reports[n]) for n in names]
    table = markdown(rows)
    print(table)
    for r in rows:
        for f in r["failures"]:
            print(f"{r['scenario']} run {f['run']}: {f['error']}")
    print(f"\nruns in {base}, timelines in {timelines}")
    (base / "summary.md").write_text(table + "\n")
    if a.json:
        benchmark.write_json(a.json, "chaos", a, {"summary": rows, "runs": reports})
    return 0 if all(r["successes"] == r["runs"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
