"""`zenav bench sitl`: pairs of flights, the ratio of their wall times, the table, JSON and plot.
The flights themselves (real SITL): tests/sitl/test_sitl_missions.py; here `fly` is replaced."""

from __future__ import annotations

import json

import pytest

from zenav.deploy import bench_sitl


def test_pairs_give_the_median_ratio_and_a_failed_flight_is_left_out(monkeypatch, tmp_path, capsys):
    walls = iter([80.0, 28.0, 90.0, 27.0, 85.0, None])          # the third pair's fast flight fails
    asked = []

    def fake_fly(sitl, scenario, speedup, out, timeout_s):
        asked.append((scenario, speedup, out.name))
        wall = next(walls)
        if wall is None:
            return {"success": False, "error": "timed out after 600 s", "wall_s": None}
        return {"success": True, "collisions": 0, "wall_s": wall, "realtime_factor": 1.0 if speedup == 1 else 3.4,
                "flight_time_s": 28.0}

    monkeypatch.setattr(bench_sitl, "fly", fake_fly)
    rc = bench_sitl.main(["--sitl", "/bin/true", "--runs", "3", "--quiet", "--out", str(tmp_path / "runs"),
                          "--json", str(tmp_path / "b.json"), "--plot", str(tmp_path / "b.png")])
    assert rc == 1                                                 # not every pair flew
    assert asked[:2] == [("paper-truck", 1.0, "run1-x1"), ("paper-truck", 4.0, "run1-x4")]
    doc = json.loads((tmp_path / "b.json").read_text())
    s = doc["summary"]
    assert s["pairs"] == 3 and s["successful_pairs"] == 2
    assert s["ratio_median"] == pytest.approx((28 / 80 + 27 / 90) / 2, abs=1e-3)
    assert s["wall_s_real_median"] == 85.0 and s["wall_s_fast_median"] == 27.5
    assert doc["runs"][2]["ratio"] is None and doc["bench"] == "sitl"
    assert (tmp_path / "b.png").stat().st_size > 1000
    out = capsys.readouterr().out
    assert "timed out after 600 s" in out and "ratio median" in out


def test_a_speedup_that_is_no_speedup_is_refused():
    with pytest.raises(SystemExit):
        bench_sitl.main(["--sitl", "/bin/true", "--speedup", "1"])
