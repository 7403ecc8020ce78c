"""``zenav bench planners --far``: mission-scale goals (300-500 m) through mostly unknown space.

The service's core end to end (:class:`~.core.GlobalPlannerCore` with the service's settings):
the map the vehicle has seen after take-off (the paper-truck field, or a 200 m x 150 m block of
buildings), a goal hundreds of metres beyond it, then the map grows: a 40 m wall appears across
the planned path 40 % of its length along (in formerly unknown space) and the core must notice
the blocked path and plan around it.  Per case and seed: the planning window and resolution, CPU and wall time of the
window build (``set_map``) and of the plan, the planner's own time (what ``budget_s`` bounds),
the path length over the straight-line distance, and the replan's outcome.  Medians over the
seeds; the CPU columns are what to compare on a shared machine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from zenav import benchmark
from zenav.occupancy import load_map

from .core import GlobalPlannerCore
from .problem import path_length
from .settings import PlannerSettings

CASES_DIR = Path(__file__).resolve().parent / "cases"


@dataclass(frozen=True)
class FarCase:
    name: str
    known: str                      # "paper-truck" (the shipped case map) or "blocks"
    goal: tuple[float, float]
    start: tuple[float, float] = (0.0, 0.0)


CASES = [
    FarCase("truck, goal 300 m E", "paper-truck", (300.0, 0.0)),
    FarCase("truck, goal 500 m E", "paper-truck", (500.0, 0.0)),
    FarCase("truck, goal 495 m NE", "paper-truck", (350.0, 350.0)),
    FarCase("blocks, goal 403 m ENE", "blocks", (400.0, 50.0)),
]


def known_map(name: str) -> tuple[np.ndarray, float, tuple[float, float]]:
    """The map seen so far: cells (int8, -1 unknown), resolution, origin."""
    if name == "paper-truck":
        m = load_map(CASES_DIR / "paper-truck.yaml")
        return np.asarray(m.grid, dtype=np.int8), float(m.resolution), (float(m.origin[0]), float(m.origin[1]))
    if name == "blocks":   # a mapped 200 m x 150 m campus block: 30 buildings, take-off in a clearing
        res, (ox, oy) = 0.05, (-50.0, -75.0)
        g = np.zeros((int(150 / res), int(200 / res)), np.int8)
        rng = np.random.default_rng(7)
        for _ in range(30):
            w, h = rng.uniform(8, 30, 2)
            cx, cy = rng.uniform(ox, ox + 200), rng.uniform(oy, oy + 150)
            if math.hypot(cx, cy) < 25:
                continue
            c0, c1 = int((cx - w / 2 - ox) / res), int((cx + w / 2 - ox) / res)
            r0, r1 = int((cy - h / 2 - oy) / res), int((cy + h / 2 - oy) / res)
            g[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = 100
        return g, res, (ox, oy)
    raise ValueError(f"unknown known map {name!r}")


def with_wall(cells: np.ndarray, res: float, origin: tuple[float, float], a: np.ndarray, b: np.ndarray,
              seen_m: float = 6.0) -> tuple[np.ndarray, tuple[float, float], tuple[float, float, float, float]]:
    """The map grown to hold a wall a -> b (0.5 m thick) with ``seen_m`` of mapped free space
    around it, as the mapper would have it once the lidar saw the wall: (cells, origin, bbox)."""
    lo = np.minimum(a, b) - seen_m
    hi = np.maximum(a, b) + seen_m
    h, w = cells.shape
    ox = min(origin[0], math.floor(lo[0] / res) * res)
    oy = min(origin[1], math.floor(lo[1] / res) * res)
    x1 = max(origin[0] + w * res, hi[0])
    y1 = max(origin[1] + h * res, hi[1])
    out = np.full((int(math.ceil((y1 - oy) / res)), int(math.ceil((x1 - ox) / res))), -1, np.int8)
    c0, r0 = int(round((origin[0] - ox) / res)), int(round((origin[1] - oy) / res))
    out[r0:r0 + h, c0:c0 + w] = cells
    cs0, cs1 = int((lo[0] - ox) / res), int((hi[0] - ox) / res)
    rs0, rs1 = int((lo[1] - oy) / res), int((hi[1] - oy) / res)
    rr, cc = np.mgrid[rs0:rs1, cs0:cs1]
    px, py = ox + (cc + 0.5) * res, oy + (rr + 0.5) * res
    ab = b - a
    t = np.clip(((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / float(ab @ ab), 0.0, 1.0)
    d = np.hypot(px - (a[0] + t * ab[0]), py - (a[1] + t * ab[1]))
    band = out[rs0:rs1, cs0:cs1]
    band[(d <= seen_m) & (band < 0)] = 0
    band[d <= 0.25] = 100
    return out, (ox, oy), (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _along(path: np.ndarray, frac: float) -> tuple[np.ndarray, np.ndarray]:
    """The point ``frac`` of the way along a polyline and the unit direction there."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = frac * seg.sum()
    i = int(np.searchsorted(np.cumsum(seg), s))
    i = min(i, len(seg) - 1)
    t = (s - (np.cumsum(seg)[i] - seg[i])) / max(seg[i], 1e-9)
    d = (path[i + 1] - path[i]) / max(seg[i], 1e-9)
    return path[i] + t * (path[i + 1] - path[i]), d


def _wall_distance(path: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    pts = np.vstack([np.linspace(p, q, max(2, int(np.hypot(*(q - p)) / 0.05))) for p, q in zip(path[:-1], path[1:])])
    ab = b - a
    t = np.clip((pts - a) @ ab / float(ab @ ab), 0.0, 1.0)
    return float(np.min(np.hypot(*(pts - (a + t[:, None] * ab)).T)))


def run_case(case: FarCase, trials: int, settings: PlannerSettings,
             progress: bool | benchmark.Progress = False) -> dict:
    cells, res, origin = known_map(case.known)
    start, goal = np.asarray(case.start, float), np.asarray(case.goal, float)
    straight = float(np.hypot(*(goal - start)))

    def trial(seed: int) -> dict:
        core = GlobalPlannerCore(replace(settings, seed=seed))
        core.set_pose(tuple(start), 0.0)
        core.set_goal(tuple(goal), 0.0)
        c0, w0 = time.process_time(), time.perf_counter()
        core.set_map(cells, res, origin, 0.0)
        c1, w1 = time.process_time(), time.perf_counter()
        out = core.plan(0.0)
        c2, w2 = time.process_time(), time.perf_counter()
        win = core.window
        row = {"success": out.success, "code": out.code.value, "build_cpu_s": c1 - c0, "build_wall_s": w1 - w0,
               "plan_cpu_s": c2 - c1, "plan_wall_s": w2 - w1, "planner_s": out.result.time_s,
               "length_ratio": path_length(out.result.path) / straight if out.success else math.nan,
               "window_m": None if win is None else (win.bounds[2] - win.bounds[0], win.bounds[3] - win.bounds[1]),
               "resolution_m": None if win is None else win.resolution,
               "cells": None if win is None else int(win.cells.size)}
        if out.success:
            # the map grows: a wall across the path 40 % of its length along (formerly unknown)
            mid, tangent = _along(out.result.path, 0.4)
            n = np.array([-tangent[1], tangent[0]])
            a, b = mid - 20.0 * n, mid + 20.0 * n
            grown, gorigin, bbox = with_wall(cells, res, origin, a, b)
            c3, w3 = time.process_time(), time.perf_counter()
            d = core.set_map(grown, res, gorigin, 2.0, changed_region=bbox)
            out2 = core.plan(2.0) if d.replan else None
            c4, w4 = time.process_time(), time.perf_counter()
            ok2 = out2 is not None and out2.success
            row.update({"replan_trigger": d.reason.value, "replan_success": ok2,
                        "replan_clearance_m": _wall_distance(out2.result.path, a, b) - 0.25 if ok2 else math.nan,
                        "replan_cpu_s": c4 - c3, "replan_wall_s": w4 - w3,
                        "replan_planner_s": out2.result.time_s if out2 is not None else math.nan})
        return row

    rows = benchmark.repeat(trial, trials, case.name, progress=progress)
    return {"case": case.name, "goal_distance_m": straight, "trials": rows}


def summary(result: dict) -> dict:
    rows = result["trials"]

    def med(key: str) -> float | None:
        return benchmark.median(r.get(key) for r in rows)

    first = rows[0]
    return {"case": result["case"], "goal_distance_m": result["goal_distance_m"],
            "success_rate": sum(r["success"] for r in rows) / len(rows),
            "window_m": first["window_m"], "resolution_m": first["resolution_m"], "cells": first["cells"],
            **{k: med(k) for k in ("build_cpu_s", "build_wall_s", "plan_cpu_s", "plan_wall_s", "planner_s",
                                   "length_ratio", "replan_cpu_s", "replan_wall_s", "replan_planner_s",
                                   "replan_clearance_m")},
            "replan_success_rate": sum(bool(r.get("replan_success")) for r in rows) / len(rows),
            "replan_triggers": sorted({r.get("replan_trigger", "-") for r in rows})}


def markdown(summaries: list[dict], budget_s: float) -> str:
    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v * 1e3:.0f}"

    head = ["case", "window (m)", "resolution (m)", "cells", "success", "build CPU / wall (ms)", "plan CPU / wall (ms)",
            "planner (ms)", "length / straight", "replan trigger", "replan success", "replan CPU / wall (ms)",
            "replan clearance (m)"]
    rows = []
    for s in summaries:
        win = "-" if s["window_m"] is None else f"{s['window_m'][0]:.0f} x {s['window_m'][1]:.0f}"
        ratio = "-" if s["length_ratio"] is None else f"{s['length_ratio']:.3f}"
        clear = "-" if s["replan_clearance_m"] is None else f"{s['replan_clearance_m']:.2f}"
        rows.append([s["case"], win, f"{s['resolution_m'] or 0:.2f}", s["cells"] or 0, f"{s['success_rate']:.0%}",
                     f"{ms(s['build_cpu_s'])} / {ms(s['build_wall_s'])}", f"{ms(s['plan_cpu_s'])} / {ms(s['plan_wall_s'])}",
                     ms(s["planner_s"]), ratio, ", ".join(s["replan_triggers"]), f"{s['replan_success_rate']:.0%}",
                     f"{ms(s['replan_cpu_s'])} / {ms(s['replan_wall_s'])}", clear])
    return (f"Mission-scale goals (the core end to end; budget_s = {budget_s:g} s; medians; CPU = process time):\n\n"
            + benchmark.table(head, rows, "llrrrrrrrlrrr"))


def run(trials: int, budget_s: float, unknown_cost: float | None = None,
        progress: bool = True) -> tuple[list[dict], str]:
    """All cases; returns (per-case summaries, markdown table)."""
    settings = PlannerSettings(budget_s=budget_s)
    if unknown_cost is not None:
        settings = replace(settings, unknown_cost=unknown_cost)
    with benchmark.progress(len(CASES) * trials, "far", enabled=progress) as bar:
        summaries = [summary(run_case(c, trials, settings, bar)) for c in CASES]
    return summaries, markdown(summaries, budget_s) + f"\n\n(unknown_cost = {settings.unknown_cost:g})"
