"""The benchmark runs end to end and writes its numbers (no timing is asserted)."""

from __future__ import annotations

import json

from zenav.sim.bench import main


def test_bench_prints_real_time_factors_and_writes_json_and_png(tmp_path, capsys) -> None:
    assert main(["--scenario", "paper-truck", "--runs", "1", "--seconds", "0.5", "--samples", "200",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "real-time factor" in out and "paper-truck" in out
    data = json.loads((tmp_path / "sim.json").read_text())
    r = data["results"]["paper-truck"]
    assert r["rtf_lidar"] > 0 and r["rtf_no_lidar"] > 0 and r["scans_per_run"] >= 4
    assert (tmp_path / "sim.png").stat().st_size > 1000
