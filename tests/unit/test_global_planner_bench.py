"""The planners benchmark: contract JSON layout, table, plot, shipped cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

from zenav import benchmark
from zenav.occupancy import GridMap, save_map
from zenav.services.global_planner.bench import ALL_PLANNERS, DEFAULT_CASES, load_cases, main
from zenav.services.global_planner.problem import check_query

CONTRACT_NAMES = ["rrt_star", "rrt_star_smart", "modified_rrt_star_smart", "ompl_rrtstar",
                  "ompl_informed_rrtstar", "ompl_bitstar"]
STAT_KEYS = {"success_rate", "time_s_mean", "time_s_median", "nodes_mean", "cost_m_mean"}
EXTRA_KEYS = {"first_solution_time_s_median", "iterations_median", "time_s_max", "cost_m_max",
              "success_within_1s_rate"}  # beyond the contract


def test_planner_names_are_the_contract():
    assert ALL_PLANNERS == CONTRACT_NAMES


def test_shipped_cases_load_and_are_solvable():
    cases = load_cases(DEFAULT_CASES, budget_s=1.0)
    names = [c.name for c in cases]
    assert {"paper-like", "paper-truck", "corridor", "forest", "paper-room"} <= set(names)
    for c in cases:
        assert check_query(c.problem, c.checker) is None, c.name
    paper = cases[names.index("paper-like")].problem
    assert 14.0 <= np.hypot(*np.subtract(paper.goal, paper.start)) <= 16.0


@pytest.mark.timeout(120)
def test_bench_end_to_end_json_table_plot(tmp_path):
    """Through the real command (`zenav bench planners`), in its own process: OMPL's nanobind
    bindings print leak warnings at interpreter exit, which belong to that process's stderr,
    not to the end of the test run's output."""
    import subprocess
    import sys

    from zenav.testing import REPO
    g = np.zeros((60, 100), np.int8)
    g[10:50, 45:55] = 100
    save_map(tmp_path / "tiny.yaml", GridMap(g, 0.1, (0.0, 0.0)))
    (tmp_path / "cases.json").write_text(json.dumps(
        [{"map_yaml": "tiny.yaml", "start": [1.0, 3.0], "goal": [9.0, 3.0], "inflate_m": 0.2}]))
    out_json, out_png = tmp_path / "r.json", tmp_path / "r.png"
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "bench", "planners", "--trials", "2",
                        "--cases", str(tmp_path / "cases.json"), "--json", str(out_json),
                        "--plot", str(out_png), "--budget-s", "0.5", "--ompl-time-s", "0.02", "--equal-time"],
                       cwd=REPO, capture_output=True, text=True, timeout=110)
    assert r.returncode == 0, r.stderr[-2000:]
    data = json.loads(out_json.read_text())
    assert data["bench"] == "planners" and data["args"]["runs"] == 2     # the harness's envelope
    assert list(benchmark.results(data)) == ["cases"] and len(data["cases"]) == 1
    case = data["cases"][0]
    assert set(case) == {"case", "optimal_cost_m", "planners", "near_optimal"} and case["case"] == "tiny"
    near = case["near_optimal"]  # time-to-near-optimal protocol, default 5 %
    assert near["delta"] == 0.05 and near["target_cost_m"] == pytest.approx(1.05 * case["optimal_cost_m"])
    assert list(near["planners"]) == CONTRACT_NAMES
    for name, s in near["planners"].items():
        if not name.startswith("ompl_"):
            assert s["success_rate"] == 1.0, name
        if s["success_rate"] > 0:  # reached means returned a path no longer than the target
            assert s["cost_m_mean"] <= near["target_cost_m"] + 1e-9, name
            assert s["time_s_median"] < 0.5, name  # stopped at the target, not at the budget
    assert list(case["planners"]) == CONTRACT_NAMES
    for name, s in case["planners"].items():
        assert set(list(s)[:5]) == STAT_KEYS and set(list(s)[5:]) == EXTRA_KEYS, name
        assert s["success_rate"] == 1.0, name
        assert s["cost_m_mean"] >= case["optimal_cost_m"] - 1e-6, name
        if name.startswith("ompl_"):  # OMPL reports neither
            assert s["first_solution_time_s_median"] is None and s["iterations_median"] is None
        else:
            assert 0.0 < s["first_solution_time_s_median"] <= s["time_s_median"], name  # per trial too
            assert s["iterations_median"] >= 1, name
    table = r.stdout[r.stdout.index("| case | planner |"):]
    assert table.startswith("| case | planner |") and "modified_rrt_star_smart" in table
    assert "rrt_star_smart@equal_time" in table  # second table, not in the JSON contract
    assert "Time to a near-optimal path" in table
    assert "Under the service's stop rule (budget 500 ms or cost within 1% of the straight line)" in r.stdout
    assert "all cases: 2/2 within 1 s" in r.stdout
    assert out_png.stat().st_size > 1000 and out_png.read_bytes()[:4] == b"\x89PNG"


def test_bench_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["--planners", "dijkstra"])
    with pytest.raises(SystemExit):
        main(["--trials", "0"])
    with pytest.raises(SystemExit):
        main(["--near-optimal", "-0.1"])
    (tmp_path / "bad.json").write_text(json.dumps([{"map_yaml": "missing.yaml"}]))
    with pytest.raises(ValueError):
        load_cases(tmp_path / "bad.json", budget_s=0.1)


def test_far_bench_plans_a_500_m_goal_and_replans_around_a_new_wall():
    """`zenav bench planners --far`: the core end to end on a mission-scale case (one seed)."""
    from zenav.services.global_planner.bench_far import CASES, markdown, run_case, summary
    from zenav.services.global_planner.settings import PlannerSettings

    case = next(c for c in CASES if "500 m" in c.name)
    s = summary(run_case(case, 1, PlannerSettings()))
    assert s["success_rate"] == 1.0 and s["replan_success_rate"] == 1.0 and s["replan_triggers"] == ["path_blocked"]
    assert s["resolution_m"] > 0.05 and s["cells"] <= PlannerSettings().window_max_cells
    assert 1.0 <= s["length_ratio"] < 1.05 and s["replan_clearance_m"] >= PlannerSettings().inflation_radius_m
    assert "| truck, goal 500 m E |" in markdown([s], 0.5)
