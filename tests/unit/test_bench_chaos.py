"""`zenav bench chaos`: the per-scenario statistics over runs (the runs themselves: tests/chaos)."""

from __future__ import annotations

import pytest

from zenav.deploy.bench_chaos import main, markdown, summarise


def test_a_scenario_row_gives_medians_maxima_totals_and_the_failed_runs():
    runs = [
        {"success": True, "collisions": 0, "detect_delay_s": 1.0, "brake_delay_s": None, "resume_delay_s": 0.5,
         "samples_missing": 0, "onboard_bus_gap_s": 0.08},
        {"success": False, "collisions": 1, "detect_delay_s": 1.2, "resume_delay_s": 6.8, "samples_missing": 4,
         "error": "collided"},
        {"success": True, "collisions": 0, "detect_delay_s": 0.9, "resume_delay_s": 0.7, "samples_missing": 1,
         "onboard_bus_gap_s": 3.05, "onboard_stalls": [{"t_s": 21.0, "silent_s": 1.6, "file": "logs/x.txt",
                                                       "digest": ["rx-0: push_network_message"]}]},
        {"success": False, "error": "timed out after 420 s"},          # a run that produced no report
    ]
    row = summarise("flapping", runs)
    assert row["runs"] == 4 and row["successes"] == 2 and row["collisions"] == 1
    assert row["detect_delay_s_median"] == 1.0 and row["detect_delay_s_max"] == 1.2
    assert row["resume_delay_s_median"] == 0.7 and row["resume_delay_s_max"] == 6.8
    assert row["brake_delay_s_median"] is None and row["brake_delay_s_max"] is None
    assert row["samples_missing_total"] == 5 and row["samples_missing_worst"] == 4
    assert row["onboard_bus_gap_s_max"] == 3.05
    assert [(s["run"], s["silent_s"]) for s in row["onboard_stalls"]] == [(3, 1.6)]
    assert row["failures"] == [{"run": 2, "error": "collided"}, {"run": 4, "error": "timed out after 420 s"}]
    table = markdown([row])
    assert "| flapping | 2/4 | 1 | 1 / 1.2 | - / - | 0.7 / 6.8 | 5 / 4 | 3.05 | 1 |" in table


def test_unknown_scenarios_and_no_runs_are_refused():
    with pytest.raises(SystemExit):
        main(["--scenario", "earthquake"])
    with pytest.raises(SystemExit):
        main(["--scenario", "flapping", "--runs", "0"])
