"""The VFH benchmark entry point runs and writes the documented JSON (numbers not judged)."""

from __future__ import annotations

import json
from pathlib import Path

from zenav.services.local_planner import bench


def test_bench_main_writes_json_list(tmp_path: Path) -> None:
    out = tmp_path / "vfh.json"
    png = tmp_path / "vfh.png"
    rc = bench.main(["--runs", "1", "--decisions", "5", "--beams", "360", "1600",
                     "--json", str(out), "--plot", str(png)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["bench"] == "vfh" and doc["args"]["runs"] == 1
    rows = doc["results"]
    assert [r["beams"] for r in rows] == [360, 1600]
    for row in rows:
        assert set(row) == {"beams", "median_ms", "p99_ms"}
        assert 0.0 < row["median_ms"] <= row["p99_ms"]
    assert png.stat().st_size > 0


def test_bench_scenarios_print_and_plot(tmp_path: Path, capsys) -> None:
    png = tmp_path / "scenarios.png"
    assert bench.main(["--runs", "1", "--decisions", "2", "--beams", "360",
                       "--scenario-plot", str(png)]) == 0
    printed = capsys.readouterr().out
    for name in bench.SCENARIOS:
        assert name in printed
    assert png.stat().st_size > 0
