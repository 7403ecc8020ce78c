"""`zenav bench missions --scenario forest --seeds N [--json OUT]`: the mission over N random
worlds (seeds 1..N), one full sim run each (every process, both routers, isolated ports), with
a progress bar; prints success rate, collisions, clearance, flight time, the flown path against
the optimal one (path ratio) and the simulator's real-time factor.

``--seeds N`` is the harness's ``--runs N`` (:mod:`zenav.benchmark`); the JSON (its envelope)
holds ``summary`` and each seed's report (``runs``)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from zenav import benchmark


def _run(scenario: str, seed: int, out: Path, timeout_s: float) -> dict:
    rep = benchmark.run_report([sys.executable, "-m", "zenav.deploy.cli", "sim", "--scenario", scenario,
                                "--seed", str(seed), "--isolated", "--out", str(out)], out, timeout_s)
    rep["seed"] = seed
    return rep


def mission_budget_s(scenario: str, seed: int, margin_s: float = 120.0) -> float:
    """Wall seconds one `zenav sim` may take: the mission's phase time limits (the flight's
    following the world's optimal route) plus ``margin_s`` for start-up and shut-down."""
    from zenav.deploy.mission import MissionConfig, default_cruise_speed, flight_timeout, optimal_route
    from zenav.sim.world import load_world
    cfg = MissionConfig(scenario=scenario, seed=seed)
    try:
        length: float | None = optimal_route(load_world(scenario, seed=seed))[0]
    except Exception:  # noqa: BLE001 - the mission itself says what is wrong with the world
        length = None
    flight = cfg.flight_timeout_s or flight_timeout(length, default_cruise_speed())
    return cfg.services_timeout_s + cfg.arm_timeout_s + cfg.takeoff_timeout_s + flight + cfg.land_timeout_s + margin_s


def _round(v: float | None, digits: int) -> float | None:
    return None if v is None else round(v, digits)


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("missions", __doc__, runs=5, runs_alias="--seeds", runs_help="fly seeds 1..N",
                         json="write the per-seed results and the summary", out="keep every run's folder here")
    p.add_argument("--scenario", default="forest")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=None,
                   help="per mission (s); default: the mission's own time limits for the world plus 120 s")
    a = p.parse_args(argv)
    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="zenav-bench-missions-"))

    def fly(i: int) -> dict:
        seed = a.first_seed + i
        return _run(a.scenario, seed, base / f"seed{seed}", a.timeout or mission_budget_s(a.scenario, seed))

    def note(runs: list[dict]) -> str:
        ok = sum(1 for x in runs if x.get("success"))
        return f"success={ok}/{len(runs)}, collisions={sum(x.get('collisions') or 0 for x in runs)}"

    runs = benchmark.repeat(fly, a.runs, f"missions {a.scenario}", unit="flight", progress=not a.quiet, note=note)
    ok = [r for r in runs if r.get("success")]
    clear = benchmark.summary(r.get("min_clearance_m") for r in runs)
    ghosts = benchmark.summary(r.get("map_ghost_m2") for r in runs)
    errs = benchmark.summary(r.get("slam_error_m_max") for r in runs)
    ratios = benchmark.summary(r.get("path_ratio") for r in ok)
    rtfs = benchmark.summary(r.get("realtime_factor") for r in runs)
    summary = {
        "scenario": a.scenario, "seeds": a.runs,
        "success_rate": len(ok) / max(1, len(runs)),
        "collisions": sum(r.get("collisions") or 0 for r in runs),
        "min_clearance_m_min": clear.min,
        "min_clearance_m_median": _round(clear.median, 3),
        "flight_time_s_median": benchmark.median(r.get("flight_time_s") for r in ok),
        "path_length_m_median": _round(benchmark.median(r.get("path_length_m") for r in ok), 2),
        "map_ghost_m2_median": ghosts.median,
        "map_ghost_m2_max": ghosts.max,
        "slam_error_m_max_median": _round(errs.median, 3),
        "slam_error_m_max_max": errs.max,
        "path_ratio_median": _round(ratios.median, 3),
        "path_ratio_max": ratios.max,
        "realtime_factor_median": _round(rtfs.median, 3),
        "realtime_factor_min": rtfs.min,
        "failures": [{"seed": r["seed"], "error": r.get("error", ""), "phase": r.get("phase")}
                     for r in runs if not r.get("success")],
    }
    print("\n" + benchmark.table(
        ["seed", "success", "collisions", "min clearance (m)", "flight time (s)", "path (m)", "optimal (m)",
         "path ratio", "replans", "ghost map (m2)", "SLAM error max (m)", "RTF", "error"],
        [[r["seed"]] + [r.get(k) for k in ("success", "collisions", "min_clearance_m", "flight_time_s",
                                            "path_length_m", "optimal_length_m", "path_ratio", "replans",
                                            "map_ghost_m2", "slam_error_m_max", "realtime_factor")]
         + [(r.get("error") or "")[:60]] for r in runs]))
    print(f"\n{a.scenario}: {len(ok)}/{len(runs)} successful, {summary['collisions']} collisions, "
          f"min clearance {summary['min_clearance_m_min']} m (median {summary['min_clearance_m_median']}), "
          f"median flight {summary['flight_time_s_median']:.1f} s, median path {summary['path_length_m_median']} m, "
          f"ghost map median {summary['map_ghost_m2_median']} m2 (max {summary['map_ghost_m2_max']}), "
          f"worst SLAM error median {summary['slam_error_m_max_median']} m (max {summary['slam_error_m_max_max']}), "
          f"path ratio median {summary['path_ratio_median']} (max {summary['path_ratio_max']}), "
          f"real-time factor median {summary['realtime_factor_median']} (min {summary['realtime_factor_min']}); "
          f"runs in {base}"
          if summary["flight_time_s_median"] is not None else f"no flight completed; runs in {base}")
    if a.json:
        benchmark.write_json(a.json, "missions", a, {"summary": summary, "runs": runs})
    return 0 if len(ok) == len(runs) else 1
