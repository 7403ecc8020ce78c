"""``zenav bench planners``: the seed's Table 1 protocol on the default (or given) cases.

For every case (a map_server map with start, goal and inflation) and every planner, run
``--trials`` seeded trials and report success rate, time (mean, median), nodes (mean) and
distance cost (Eq. 6, mean over successful trials), next to the case's optimal cost (A* over the
visibility graph of the inflated obstacles' convex corners, :mod:`.optimal`).  OMPL's RRTstar,
InformedRRTstar and BITstar run with the same validity checker at an equal time budget: by
default the median time Modified RRT*-Smart took on that case (``--ompl-time-s match``).

Outputs: progress bar (stderr), markdown table (stdout), ``--json`` with the contract layout
``{"cases": [{"case", "optimal_cost_m", "planners": {NAME: {"success_rate", "time_s_mean",
"time_s_median", "nodes_mean", "cost_m_mean"}}}]}`` (plus, per planner, the extra keys
``first_solution_time_s_median`` and ``iterations_median``; None where a planner does not report
them, as OMPL's) and ``--plot`` with one path per planner per case.  The JSON is in
:func:`zenav.benchmark.write_json`'s envelope; ``--trials N`` is the harness's ``--runs N``.

Three protocols, all in one run and all with the same parameters for every zenav planner (the
final smoothing pass included: on for all, or off for all with ``--no-smoothing``):

* **converged** (the first table and the JSON's ``planners``): the one stop rule of
  :mod:`.planners` (budget, convergence over a window of iterations after the first solution, or
  the straight-line bound), the rule the service plans with.  A planner that plateaus early
  stops early, at a worse cost, so its time is the time to *its own* convergence.
* **near-optimal** (``--near-optimal DELTA``, default 0.05; the JSON's ``near_optimal``): every
  planner, OMPL's included, runs as an anytime planner until its path is within ``1 + DELTA``
  of the case's optimum (``Budget.target_cost_m``; OMPL's objective cost threshold), or the
  budget.  Time and nodes are what it took to get there, the cost is what it returned (after
  its final pass, if it has one); success means the target was reached.  This is the measure
  of the RRT*-Smart papers ("reach a near-optimum solution at a faster rate, at a reduced
  execution time") and the one the seed's Table 1 ranking (fewer nodes, shorter path, less
  time) is judged on.
* **equal time** (``--equal-time``): RRT* and RRT*-Smart as anytime planners for Modified
  RRT*-Smart's median converged time, next to OMPL at that budget: cost at equal time.

``--far`` runs none of these but the mission-scale table of :mod:`.bench_far`: the service's
core end to end on 300-500 m goals through mostly unknown space, with a replan when a wall
appears on the path (``--budget-s`` then defaults to the service's ``budget_s``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from zenav import benchmark
from zenav.occupancy import load_map

from .cases import generate
from .optimal import optimal_path
from .planners import FastChecker, make_planner, planner_names, warm_up
from .problem import Budget, PlanCode, PlanningProblem, PlanResult, ValidityChecker
from .settings import PlannerSettings

DEFAULT_CASES = Path(__file__).resolve().parent / "cases" / "cases.json"
OMPL_NAMES = ["ompl_rrtstar", "ompl_informed_rrtstar", "ompl_bitstar"]
ALL_PLANNERS = planner_names() + OMPL_NAMES
MATCH_PLANNER = "modified_rrt_star_smart"


@dataclass
class Case:
    """One benchmark case loaded from a cases file.

    ``checker`` is the reference :class:`ValidityChecker` (it vets every returned path);
    ``fast`` wraps it with compiled segment checks (same answers) and is what every planner,
    zenav's and OMPL's alike, plans with.
    """

    name: str
    problem: PlanningProblem
    checker: ValidityChecker
    fast: FastChecker = field(init=False)

    def __post_init__(self) -> None:
        self.fast = FastChecker(self.checker)


@dataclass
class PlannerStats:
    """Trials of one planner on one case."""

    results: list[PlanResult] = field(default_factory=list)
    time_budget_s: float = math.nan
    cpu_s: list[float] = field(default_factory=list)

    def run(self, planner, problem: PlanningProblem, case: Case) -> None:
        """One trial: plan, vet the path, record wall time (in the result) and process CPU time."""
        t0 = time.process_time()
        result = planner.plan(problem, case.fast)
        self.cpu_s.append(time.process_time() - t0)
        self.results.append(_vetted(result, case))

    def cpu_median(self) -> float | None:
        return benchmark.median(self.cpu_s)

    def cost_median(self) -> float | None:
        """Median distance cost of the successful trials (None if none succeeded)."""
        return benchmark.median(r.cost for r in self.results if r.success)

    def summary(self) -> dict[str, float | None]:
        """The contract keys of the issue, then the extra keys (see the module docstring)."""
        ok = [r for r in self.results if r.success]
        times = benchmark.summary(r.time_s for r in self.results)
        costs = benchmark.summary(r.cost for r in ok)
        first = [r.first_solution_time_s for r in ok if math.isfinite(r.first_solution_time_s)]
        iters = [r.iterations for r in self.results if r.iterations > 0]
        within_1s = [r for r in ok if r.time_s <= 1.0]
        return {
            "success_rate": len(ok) / len(self.results) if self.results else 0.0,
            "time_s_mean": times.mean,
            "time_s_median": times.median,
            "nodes_mean": benchmark.summary(r.nodes for r in self.results).mean,
            "cost_m_mean": costs.mean,
            "first_solution_time_s_median": benchmark.median(first),
            "iterations_median": benchmark.median(iters),
            "time_s_max": times.max,
            "cost_m_max": costs.max,
            "success_within_1s_rate": len(within_1s) / len(self.results) if self.results else 0.0,
        }


def service_budget(budget_s: float | None = None) -> Budget:
    """The service's stop rule (:class:`~.settings.PlannerSettings`): its ``budget_s`` (or the
    given one) and its ``stop_margin`` to the lower bound."""
    s = PlannerSettings()
    return Budget(max_time_s=s.budget_s if budget_s is None else budget_s, bound_margin=s.stop_margin)


def load_cases(path: Path, budget_s: float | None = None) -> list[Case]:
    """Read a cases JSON list of {"map_yaml" | "generate", "start", "goal", "inflate_m"[, "name",
    "unknown"]}: a map_server map, or a generated one (:mod:`.cases.generate`); ``unknown``
    ("free", the default, or "occupied") is how unknown cells read.  The objective is the path's
    length (``unknown_cost`` 1), the one the optimum is computed for.  Every query carries the
    service's stop rule, with ``budget_s`` instead of the service's budget if given."""
    entries = json.loads(path.read_text())
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: expected a non-empty JSON list of cases")
    cases = []
    for i, e in enumerate(entries):
        try:
            start, goal, inflate = e["start"], e["goal"], float(e["inflate_m"])
            start, goal = (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1]))
            unknown = str(e.get("unknown", "free"))
            if unknown not in ("free", "occupied"):
                raise ValueError(f"unknown must be 'free' or 'occupied', got {unknown!r}")
            if "generate" in e:
                spec = dict(e["generate"])
                grid, res, origin = generate.from_spec(spec, (start, goal)), float(spec.get("resolution", 0.1)), (0.0, 0.0)
            else:
                grid_map = load_map(path.parent / e["map_yaml"])
                grid, res, origin = grid_map.grid, grid_map.resolution, grid_map.origin
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"{path}: case {i} needs map_yaml or generate, start, goal, inflate_m ({exc})") from exc
        problem = PlanningProblem(grid, res, origin, start, goal, inflation_radius_m=inflate,
                                  unknown_as=unknown, unknown_cost=1.0,  # type: ignore[arg-type]
                                  budget=service_budget(budget_s))
        checker = ValidityChecker(problem)
        checker.convex_corners()  # per-map preprocessing, not charged to any planner
        name = e.get("name") or (Path(e["map_yaml"]).stem if "map_yaml" in e else f"case-{i}")
        cases.append(Case(str(name), problem, checker))
    warm_up()  # numba compile / cache load outside the timed trials
    return cases


def make_any_planner(name: str, overrides: dict[str, object] | None = None):
    """zenav planner by registry name under the service's rule (no convergence window: the
    budget's margin to the lower bound, or its time; config overrides on top), or an OMPL
    adapter (``ompl_*``)."""
    if name in OMPL_NAMES:
        from .ompl_adapter import OmplPlanner

        return OmplPlanner(name)
    return make_planner(name, **{"patience": None, **(overrides or {})})


def anytime_planner(name: str, overrides: dict[str, object] | None = None):
    """zenav planner with the overrides and no early stop (no convergence window, no hard stop
    after the first solution): it runs for the budget, or to the budget's target cost."""
    return make_planner(name, **{**(overrides or {}), "iterations_after_solution": None, "patience": None})


def _vetted(result: PlanResult, case: Case) -> PlanResult:
    """A claimed success whose path the shared checker rejects counts as a failure."""
    if result.success and not case.checker.path_valid(result.path):
        return PlanResult.failure(PlanCode.INTERNAL_ERROR, "invalid path: it leaves free space", result.nodes,
                                  result.iterations, result.time_s)
    return result


def matched_budget(case: Case, stats: dict[str, PlannerStats], ompl_time: str) -> float:
    """Time budget of the equal-time runs: the median time of Modified RRT*-Smart, or a number."""
    if ompl_time == "match":
        ref = stats.get(MATCH_PLANNER)
        budget = (benchmark.median(r.time_s for r in ref.results) if ref and ref.results
                  else case.problem.budget.max_time_s)
    else:
        budget = float(ompl_time)
    return max(float(budget or 0.0), 1e-3)


def run_case(case: Case, planners: Sequence[str], trials: int, ompl_time: str, progress: benchmark.Progress,
             overrides: dict[str, object] | None = None,
             equal_time: Sequence[str] = ()) -> tuple[dict[str, PlannerStats], dict[str, PlannerStats]]:
    """All trials of all planners on one case; OMPL planners last (their budget may be matched).

    Returns the contract planners' stats and, for each name in ``equal_time``, that zenav planner
    run as an anytime planner (no early stop) for the OMPL time budget, keyed ``NAME@equal_time``.
    """
    stats: dict[str, PlannerStats] = {}
    ours = [p for p in planners if p not in OMPL_NAMES]
    theirs = [p for p in planners if p in OMPL_NAMES]
    for name in ours:
        planner = make_any_planner(name, overrides)
        st = PlannerStats(time_budget_s=case.problem.budget.max_time_s or math.nan)
        benchmark.repeat(lambda seed, p=planner, s=st: s.run(p, case.problem.with_seed(seed), case), trials,
                         progress=progress)
        stats[name] = st
    extra: dict[str, PlannerStats] = {}
    if not theirs and not equal_time:
        return stats, extra
    budget = matched_budget(case, stats, ompl_time)
    problem = PlanningProblem(**{**case.problem.__dict__, "budget": Budget(max_time_s=budget)})
    runs = [(n, make_any_planner(n), stats) for n in theirs]
    runs += [(f"{n}@equal_time", anytime_planner(n, overrides), extra) for n in equal_time]
    for name, planner, into in runs:
        st = PlannerStats(time_budget_s=budget)
        benchmark.repeat(lambda seed, p=planner, s=st: s.run(p, problem.with_seed(seed), case), trials,
                         progress=progress)
        into[name] = st
    return stats, extra


def run_near_optimal(case: Case, planners: Sequence[str], trials: int, delta: float, opt_cost: float,
                     budget_s: float, progress: benchmark.Progress,
                     overrides: dict[str, object] | None = None) -> dict[str, PlannerStats]:
    """Time-to-near-optimal runs: each planner until its cost is <= (1 + delta) * optimum."""
    target = (1.0 + delta) * opt_cost
    problem = PlanningProblem(**{**case.problem.__dict__,
                                 "budget": Budget(max_time_s=budget_s, target_cost_m=target)})
    out: dict[str, PlannerStats] = {}
    for name in planners:
        planner = make_any_planner(name) if name in OMPL_NAMES else anytime_planner(name, overrides)
        st = PlannerStats(time_budget_s=budget_s)

        def trial(seed: int, planner=planner, st: PlannerStats = st) -> None:
            st.run(planner, problem.with_seed(seed), case)
            r = st.results[-1]
            if r.success and r.cost > target * (1 + 1e-9):
                st.results[-1] = PlanResult.failure(
                    PlanCode.TIMEOUT, f"target not reached: best {r.cost:.3f} m > {target:.3f} m",
                    r.nodes, r.iterations, r.time_s)

        benchmark.repeat(trial, trials, progress=progress)
        out[name] = st
    return out


def markdown_table(report: list[dict], budgets: list[dict[str, float]],
                   medians: list[dict[str, float | None]], cpus: list[dict[str, float | None]]) -> str:
    """The Table 1 layout, one row per case and planner."""
    head = ["case", "planner", "success", "time mean (ms)", "time median (ms)", "time max (ms)", "CPU median (ms)",
            "first solution median (ms)", "iterations median", "nodes mean", "cost mean (m)", "cost mean / opt",
            "cost median / opt", "cost worst / opt", "budget (ms)"]
    rows = []

    def fmt(v: float | None, scale: float = 1.0, digits: int = 1) -> str:
        return "-" if v is None else f"{v * scale:.{digits}f}"

    for case, bud, med, cpu in zip(report, budgets, medians, cpus):
        opt = case["optimal_cost_m"]
        for name, s in case["planners"].items():
            ratio = None if s["cost_m_mean"] is None or not opt else s["cost_m_mean"] / opt
            mratio = None if med[name] is None or not opt else med[name] / opt
            wratio = None if s.get("cost_m_max") is None or not opt else s["cost_m_max"] / opt
            rows.append([f"{case['case']} (opt {fmt(opt, digits=2)} m)", name, f"{s['success_rate']:.0%}",
                         fmt(s["time_s_mean"], 1e3), fmt(s["time_s_median"], 1e3), fmt(s.get("time_s_max"), 1e3),
                         fmt(cpu[name], 1e3), fmt(s["first_solution_time_s_median"], 1e3),
                         fmt(s["iterations_median"], digits=0), fmt(s["nodes_mean"], digits=0),
                         fmt(s["cost_m_mean"], digits=3), fmt(ratio, digits=3), fmt(mratio, digits=3),
                         fmt(wratio, digits=3), fmt(bud[name], 1e3)])
    return benchmark.table(head, rows, "ll" + "r" * 13)


def verdict(report: list[dict], all_stats: list[dict[str, PlannerStats]], planner: str = MATCH_PLANNER) -> str:
    """One line per case and one overall for the service's planner: success within 1 s, and the
    per-trial cost / optimum (median and worst over every trial of every case)."""
    lines = [f"{planner}, per case: success within 1 s, cost / optimum median and worst over its trials"]
    ratios: list[float] = []
    ok_all = n_all = 0
    for case, stats in zip(report, all_stats):
        st = stats.get(planner)
        opt = case["optimal_cost_m"]
        if st is None or not opt:
            continue
        r = [x.cost / opt for x in st.results if x.success]
        ok = sum(1 for x in st.results if x.success and x.time_s <= 1.0)
        ok_all += ok
        n_all += len(st.results)
        ratios += r
        lines.append(f"  {case['case']}: {ok}/{len(st.results)}, median {benchmark.median(r) if r else math.nan:.4f}, "
                     f"worst {max(r) if r else math.nan:.4f}")
    if ratios:
        lines.append(f"  all cases: {ok_all}/{n_all} within 1 s; cost / optimum median {benchmark.median(ratios):.4f}, "
                     f"worst {max(ratios):.4f}")
    return "\n".join(lines)


def plot_paths(out: Path, cases: list[Case], all_stats: list[dict[str, PlannerStats]], optimal: list[np.ndarray]) -> None:
    """One panel per case and planner: inflated map, optimal path (dashed), first successful path."""
    names = list(all_stats[0]) if all_stats else []
    with benchmark.figure(out, len(cases), len(names), figsize=(3.2 * len(names), 3.0 * len(cases)), dpi=110,
                          squeeze=False) as (_fig, axes):
        _plot_panels(axes, names, cases, all_stats, optimal)


def _plot_panels(axes, names: list[str], cases: list[Case], all_stats: list[dict[str, PlannerStats]],
                 optimal: list[np.ndarray]) -> None:
    for row, (case, stats, opt) in enumerate(zip(cases, all_stats, optimal)):
        chk = case.checker
        extent = (chk.bounds_min[0], chk.bounds_max[0], chk.bounds_min[1], chk.bounds_max[1])
        img = np.where(chk.obstacle, 0.0, np.where(chk.free, 1.0, 0.6))
        for col, name in enumerate(names):
            ax = axes[row][col]
            ax.imshow(img, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
            if len(opt):
                ax.plot(opt[:, 0], opt[:, 1], "--", color="tab:green", lw=1.0)
            ok = [r for r in stats[name].results if r.success]
            if ok:
                p = ok[0].path
                ax.plot(p[:, 0], p[:, 1], "-", color="tab:red", lw=1.4)
                ax.set_title(f"{case.name}\n{name}: {ok[0].cost:.2f} m", fontsize=7)
            else:
                ax.set_title(f"{case.name}\n{name}: no path", fontsize=7)
            ax.plot(*case.problem.start, "bo", ms=3)
            ax.plot(*case.problem.goal, "g*", ms=5)
            ax.set_xticks([])
            ax.set_yticks([])


def main(argv: list[str] | None = None) -> int:
    ap = benchmark.parser("planners", __doc__, runs=50, runs_alias="--trials",
                          runs_help="seeded trials per case and planner", json="write the results JSON here",
                          plot="write a PNG of one path per planner per case")
    ap.add_argument("--cases", type=Path, default=DEFAULT_CASES, help="cases JSON (default: shipped cases)")
    ap.add_argument("--budget-s", type=float, default=None,
                    help="time budget of the zenav planners (s; default: the service's budget_s)")
    ap.add_argument("--near-budget-s", type=float, default=1.0,
                    help="time cap of the near-optimal runs (s; default 1)")
    ap.add_argument("--patience", type=int, default=None, metavar="K",
                    help="add the family's convergence window (stop after K iterations with less than "
                         "0.1 %% gain) to the service's rule: the rule before issue #20, for comparison")
    ap.add_argument("--ompl-time-s", default="match",
                    help="OMPL time budget in s, or 'match' = median time of modified_rrt_star_smart")
    ap.add_argument("--planners", default=",".join(ALL_PLANNERS), help="comma-separated planner names")
    ap.add_argument("--only", default="", help="comma-separated case names to run (default all)")
    ap.add_argument("--equal-time", action="store_true",
                    help="also run rrt_star and rrt_star_smart as anytime planners for the matched "
                         "time budget (second table: cost at equal time)")
    ap.add_argument("--near-optimal", type=float, default=0.05, metavar="DELTA",
                    help="time-to-near-optimal table: run every planner until its cost is within "
                         "1 + DELTA of the optimum (default 0.05; 0 = skip that table)")
    ap.add_argument("--no-smoothing", action="store_true",
                    help="turn the final smoothing pass off for every zenav planner (the algorithms' "
                         "own paths: RRT*-Smart's path optimisation is part of the algorithm and stays)")
    ap.add_argument("--far", action="store_true",
                    help="mission scale instead: 300-500 m goals through mostly unknown space, the service's "
                         "core end to end, then a replan around a wall that appears on the path")
    ap.add_argument("--unknown-cost", type=float, default=None,
                    help="with --far: unknown_cost of the core (default: the service's)")
    ap.add_argument("--after-solution", type=int, default=None,
                    help="override iterations_after_solution of all zenav planners (0 = stop at the "
                         "first solution, then path optimisation / smoothing)")
    args = ap.parse_args(argv)
    if args.far:
        from .bench_far import run as run_far

        budget = args.budget_s if args.budget_s is not None else PlannerSettings.budget_s
        summaries, table = run_far(args.runs, budget, args.unknown_cost, progress=not args.quiet)
        print(table)
        if args.json:
            benchmark.write_json(args.json, "planners", args, {"far": summaries})
        return 0
    if args.budget_s is None:
        args.budget_s = PlannerSettings.budget_s
    planners = [p for p in args.planners.split(",") if p]
    unknown = [p for p in planners if p not in ALL_PLANNERS]
    if unknown:
        ap.error(f"unknown planners {unknown}")
    if any(p in OMPL_NAMES for p in planners):
        from .ompl_adapter import ompl_available

        if not ompl_available():
            print("ompl is not installed: skipping the OMPL planners (pip install ompl)", file=sys.stderr)
            planners = [p for p in planners if p not in OMPL_NAMES]
    if args.ompl_time_s == "match" and MATCH_PLANNER not in planners:
        args.ompl_time_s = str(args.budget_s)

    overrides: dict[str, object] = {}
    if args.after_solution is not None:
        if args.after_solution < 0:
            ap.error("--after-solution must be >= 0")
        overrides["iterations_after_solution"] = args.after_solution
    if args.no_smoothing:
        overrides["smoothing"] = False
    if args.patience is not None:
        if args.patience < 1:
            ap.error("--patience must be >= 1")
        overrides["patience"] = args.patience

    cases = load_cases(args.cases, args.budget_s)
    if args.only:
        keep = set(args.only.split(","))
        cases = [c for c in cases if c.name in keep]
    report, budgets, medians, all_stats, optimal = [], [], [], [], []
    equal = [p for p in ("rrt_star", "rrt_star_smart") if args.equal_time]
    if args.near_optimal < 0 or not math.isfinite(args.near_optimal):
        ap.error("--near-optimal must be >= 0")
    near = args.near_optimal > 0
    total = len(cases) * (len(planners) * (2 if near else 1) + len(equal)) * args.runs
    extras: list[dict[str, PlannerStats]] = []
    nears: list[dict[str, PlannerStats]] = []
    with benchmark.progress(total, "planners", unit="plan", enabled=not args.quiet) as bar:
        for case in cases:
            bar.note(case.name)
            opt_cost, opt_path = optimal_path(case.problem, case.checker)
            stats, extra = run_case(case, planners, args.runs, args.ompl_time_s, bar, overrides, equal)
            extras.append(extra)
            nears.append(run_near_optimal(case, planners, args.runs, args.near_optimal, opt_cost,
                                          args.near_budget_s, bar, overrides) if near and math.isfinite(opt_cost) else {})
            all_stats.append(stats)
            optimal.append(opt_path)
            budgets.append({n: s.time_budget_s for n, s in stats.items()})
            medians.append({n: s.cost_median() for n, s in stats.items()})
            report.append({"case": case.name,
                           "optimal_cost_m": opt_cost if math.isfinite(opt_cost) else None,
                           "planners": {n: s.summary() for n, s in stats.items()}})
            if nears[-1]:
                report[-1]["near_optimal"] = {
                    "delta": args.near_optimal, "target_cost_m": (1 + args.near_optimal) * opt_cost,
                    "planners": {n: s.summary() for n, s in nears[-1].items()}}
    cpus = [{n: s.cpu_median() for n, s in st.items()} for st in all_stats]
    rule = (f"budget {args.budget_s * 1e3:.0f} ms or cost within {PlannerSettings.stop_margin:.0%} of the straight line"
            + (f", or {args.patience} iterations without 0.1 % gain" if args.patience is not None else ""))
    print(f"Under the service's stop rule ({rule}):\n")
    print(markdown_table(report, budgets, medians, cpus))
    if MATCH_PLANNER in planners:
        print("\n" + verdict(report, all_stats))
    if equal:
        rows = []
        for case_report, stats, extra in zip(report, all_stats, extras):
            keep = {n: stats[n] for n in (MATCH_PLANNER, "ompl_bitstar") if n in stats}
            keep.update(extra)
            rows.append((case_report, keep))
        print("\nCost at equal time budget (anytime runs for the budget column):\n")
        print(markdown_table([{"case": r["case"], "optimal_cost_m": r["optimal_cost_m"],
                               "planners": {n: s.summary() for n, s in k.items()}} for r, k in rows],
                             [{n: s.time_budget_s for n, s in k.items()} for _, k in rows],
                             [{n: s.cost_median() for n, s in k.items()} for _, k in rows],
                             [{n: s.cpu_median() for n, s in k.items()} for _, k in rows]))
    if near:
        rows = [(r, k) for r, k in zip(report, nears) if k]
        print(f"\nTime to a near-optimal path (anytime runs until cost <= {1 + args.near_optimal:g} x optimum; "
              "success = reached it within the budget):\n")
        print(markdown_table([{"case": r["case"], "optimal_cost_m": r["optimal_cost_m"],
                               "planners": {n: s.summary() for n, s in k.items()}} for r, k in rows],
                             [{n: s.time_budget_s for n, s in k.items()} for _, k in rows],
                             [{n: s.cost_median() for n, s in k.items()} for _, k in rows],
                             [{n: s.cpu_median() for n, s in k.items()} for _, k in rows]))
    if args.json:
        benchmark.write_json(args.json, "planners", args, {"cases": report})
    if args.plot:
        plot_paths(args.plot, cases, all_stats, optimal)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
