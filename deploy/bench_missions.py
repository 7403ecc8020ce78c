"""`zenav bench missions --scenario forest --seeds N [--json OUT]`: the mission over N random
worlds (seeds 1..N), one full sim run each (every process, both routers, isolated ports), with
a progress bar; prints success rate, collisions, clearance, flight time, the flown path against
the optimal one (path ratio) and the simulator's real-time factor."""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm


def _run(scenario: str, seed: int, out: Path, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "zenav.deploy.cli", "sim", "--scenario", scenario, "--seed", str(seed),
           "--isolated", "--out", str(out)]
    try:
        subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"seed": seed, "success": False, "error": f"timed out after {timeout_s:.0f} s"}
    try:
        rep = json.loads((out / "report.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return {"seed": seed, "success": False, "error": f"no report ({exc})"}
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zenav bench missions", description=__doc__)
    p.add_argument("--scenario", default="forest")
    p.add_argument("--seeds", type=int, default=5, help="fly seeds 1..N")
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--out", default=None, help="keep every run's folder here")
    p.add_argument("--json", default=None, help="write the per-seed results and the summary")
    p.add_argument("--timeout", type=float, default=None,
                   help="per mission (s); default: the mission's own time limits for the world plus 120 s")
    a = p.parse_args(argv)
    base = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="zenav-bench-missions-"))
    runs = []
    bar = tqdm(range(a.first_seed, a.first_seed + a.seeds), desc=f"missions {a.scenario}", unit="flight")
    for seed in bar:
        r = _run(a.scenario, seed, base / f"seed{seed}", a.timeout or mission_budget_s(a.scenario, seed))
        runs.append(r)
        ok = sum(1 for x in runs if x.get("success"))
        bar.set_postfix(success=f"{ok}/{len(runs)}", collisions=sum(x.get("collisions") or 0 for x in runs))
    ok = [r for r in runs if r.get("success")]
    clear = [r["min_clearance_m"] for r in runs if r.get("min_clearance_m") is not None]
    times = [r["flight_time_s"] for r in ok if r.get("flight_time_s") is not None]
    ghosts = [r["map_ghost_m2"] for r in runs if r.get("map_ghost_m2") is not None]
    paths = [r["path_length_m"] for r in ok if r.get("path_length_m") is not None]
    errs = [r["slam_error_m_max"] for r in runs if r.get("slam_error_m_max") is not None]
    ratios = [r["path_ratio"] for r in ok if r.get("path_ratio") is not None]
    rtfs = [r["realtime_factor"] for r in runs if r.get("realtime_factor") is not None]
    summary = {
        "scenario": a.scenario, "seeds": a.seeds,
        "success_rate": len(ok) / max(1, len(runs)),
        "collisions": sum(r.get("collisions") or 0 for r in runs),
        "min_clearance_m_min": min(clear) if clear else None,
        "min_clearance_m_median": round(statistics.median(clear), 3) if clear else None,
        "flight_time_s_median": statistics.median(times) if times else None,
        "path_length_m_median": round(statistics.median(paths), 2) if paths else None,
        "map_ghost_m2_median": statistics.median(ghosts) if ghosts else None,
        "map_ghost_m2_max": max(ghosts) if ghosts else None,
        "slam_error_m_max_median": round(statistics.median(errs), 3) if errs else None,
        "slam_error_m_max_max": max(errs) if errs else None,
        "path_ratio_median": round(statistics.median(ratios), 3) if ratios else None,
        "path_ratio_max": max(ratios) if ratios else None,
        "realtime_factor_median": round(statistics.median(rtfs), 3) if rtfs else None,
        "realtime_factor_min": min(rtfs) if rtfs else None,
        "failures": [{"seed": r["seed"], "error": r.get("error", ""), "phase": r.get("phase")}
                     for r in runs if not r.get("success")],
    }
    print("\n| seed | success | collisions | min clearance (m) | flight time (s) | path (m) | optimal (m) "
          "| path ratio | replans | ghost map (m2) | SLAM error max (m) | RTF | error |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        print(f"| {r['seed']} | {r.get('success')} | {r.get('collisions')} | {r.get('min_clearance_m')} | "
              f"{r.get('flight_time_s')} | {r.get('path_length_m')} | {r.get('optimal_length_m')} | "
              f"{r.get('path_ratio')} | {r.get('replans')} | {r.get('map_ghost_m2')} "
              f"| {r.get('slam_error_m_max')} | {r.get('realtime_factor')} | {(r.get('error') or '')[:60]} |")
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
        Path(a.json).write_text(json.dumps({"summary": summary, "runs": runs}, indent=2))
    return 0 if len(ok) == len(runs) else 1
