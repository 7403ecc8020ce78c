"""The recorder benchmark entry point runs and writes its results (numbers are not judged)."""

from __future__ import annotations

import json

from zenav.services.recorder.bench import main, synthetic_flight


def test_synthetic_flight_rates() -> None:
    f = synthetic_flight(2.0)
    keys = [k.rsplit("/", 2)[-2] for _, k, _ in f]
    assert keys.count("fc") == 100 and keys.count("lidar") == 20 and keys.count("map") == 2
    assert [t for t, _, _ in f] == sorted(t for t, _, _ in f)


def test_bench_main_writes_json_and_png(tmp_path, capsys) -> None:
    assert main(["--seconds", "1", "--runs", "1", "--out", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "recorder_bench.json").read_text())
    assert d["bench"] == "recorder" and d["medians"]["messages"] == len(synthetic_flight(1.0))
    assert (tmp_path / "recorder_bench.png").stat().st_size > 1000
    assert "write" in capsys.readouterr().out
