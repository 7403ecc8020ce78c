"""The benchmark harness (zenav.benchmark) on known inputs, and the rule that every `zenav bench`
goes through it instead of growing its own arguments, medians, JSON, progress bars and plots."""

from __future__ import annotations

import importlib.util
import json
import math
import re
from pathlib import Path

import pytest

from zenav import benchmark
from zenav.deploy.registry import BENCHES
from zenav.testing import REPO

# ----------------------------------------------------------------------------- statistics


def test_the_median_is_the_middle_value_or_the_mean_of_the_middle_two():
    assert benchmark.median([3, 1, 2]) == 2.0
    assert benchmark.median([4, 1, 3, 2]) == 2.5
    assert isinstance(benchmark.median([1, 2, 3]), float)
    # a run that did not measure the quantity (None) or could not (NaN) is left out
    assert benchmark.median([1.0, None, math.nan, 5.0, 3.0]) == 3.0
    assert benchmark.median([]) is None and benchmark.median([None, math.nan]) is None
    assert benchmark.median(x for x in (10, 20)) == 15.0          # any iterable


def test_summary_and_percentiles_of_known_values():
    s = benchmark.summary(range(1, 11))                          # 1 .. 10
    assert (s.n, s.median, s.min, s.max, s.mean) == (10, 5.5, 1.0, 10.0, 5.5)
    assert s.p90 == pytest.approx(9.1) and s.p99 == pytest.approx(9.91)   # numpy's linear percentiles
    assert benchmark.percentile(range(1, 11), 90) == pytest.approx(9.1)
    assert benchmark.percentile([], 50) is None
    assert set(s.as_dict()) == {"n", "median", "min", "max", "mean", "p90", "p99"}
    empty = benchmark.summary([None])
    assert empty.n == 0 and empty.median is None and empty.max is None and empty.p90 is None
    assert benchmark.summary([2.0, None, 7.0]).n == 2


def test_medians_over_runs_per_key():
    runs = [{"a": 1.0, "b": 10.0}, {"a": 3.0, "b": math.nan}, {"a": 2.0, "b": 30.0}]
    assert benchmark.medians(runs) == {"a": 2.0, "b": 20.0}
    assert benchmark.medians(runs, ["b"]) == {"b": 20.0}


# ----------------------------------------------------------------------------- arguments


def test_parser_has_the_common_options_with_their_defaults():
    ap = benchmark.parser("demo", "Demo bench: one line.\n\nMore text.", runs=7, plot="the plot",
                          out="where files go", out_default="out/demo")
    a = ap.parse_args([])
    assert ap.prog == "zenav bench demo" and ap.description == "Demo bench: one line."
    assert a.runs == 7 and a.json is None and a.plot is None and a.out == Path("out/demo") and a.quiet is False
    a = ap.parse_args(["--runs", "2", "--json", "r.json", "--plot", "p.png", "--out", "d", "--quiet"])
    assert (a.runs, a.json, a.plot, a.out, a.quiet) == (2, Path("r.json"), Path("p.png"), Path("d"), True)
    with pytest.raises(SystemExit):
        ap.parse_args(["--runs", "0"])


def test_parser_leaves_out_what_a_bench_does_not_have_and_keeps_its_name_for_runs():
    ap = benchmark.parser("demo", None, json="", quiet=False)
    assert vars(ap.parse_args([])) == {}
    for flag in ("--runs", "--json", "--plot", "--out", "--quiet"):
        with pytest.raises(SystemExit):
            ap.parse_args([flag, "1"] if flag != "--quiet" else [flag])
    ap = benchmark.parser("demo", None, runs=50, runs_alias="--trials")
    assert ap.parse_args([]).runs == 50
    assert ap.parse_args(["--trials", "3"]).runs == 3 and ap.parse_args(["--runs", "4"]).runs == 4


# ----------------------------------------------------------------------------- repetitions


def test_repeat_calls_fn_once_per_run_with_the_run_index():
    calls: list[int] = []
    out = benchmark.repeat(lambda i: calls.append(i) or i * i, 4, "squares", progress=False)
    assert calls == [0, 1, 2, 3] and out == [0, 1, 4, 9]
    assert benchmark.repeat(lambda i: i, 0, progress=False) == []


def test_repeat_shares_a_bar_and_shows_a_note(capsys):
    notes: list[int] = []
    with benchmark.progress(6, "two cases") as bar:
        a = benchmark.repeat(lambda i: i, 3, progress=bar, note=lambda done: notes.append(len(done)) or "")
        b = benchmark.repeat(lambda i: -i, 3, progress=bar)
    assert a == [0, 1, 2] and b == [0, -1, -2] and notes == [1, 2, 3]
    err = capsys.readouterr().err
    assert "two cases" in err and "6/6" in err            # progress goes to stderr, one update per run


# ----------------------------------------------------------------------------- JSON


def test_json_envelope_round_trip(tmp_path):
    args = benchmark.parser("demo", None, runs=3).parse_args(["--json", str(tmp_path / "x.json")])
    path = benchmark.write_json(tmp_path / "sub" / "r.json", "demo", args,
                                {"results": [{"beams": 360, "median_ms": 0.1}], "nan": math.nan})
    doc = json.loads(path.read_text())
    assert list(doc)[:4] == list(benchmark.ENVELOPE)
    assert doc["bench"] == "demo" and re.match(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00$", doc["date"])
    assert doc["host"]["cpus"] >= 1 and doc["host"]["python"] and doc["host"]["platform"]
    assert doc["args"] == {"runs": 3, "json": str(tmp_path / "x.json"), "quiet": False}
    assert benchmark.results(doc) == {"results": [{"beams": 360, "median_ms": 0.1}], "nan": doc["nan"]}
    assert math.isnan(doc["nan"])


def test_json_refuses_keys_of_the_envelope_and_writes_numpy_values(tmp_path):
    import numpy as np

    with pytest.raises(ValueError):
        benchmark.write_json(tmp_path / "r.json", "demo", None, {"args": 1})
    doc = json.loads(benchmark.write_json(tmp_path / "r.json", "demo", {"n": np.int64(3)},
                                          {"a": np.arange(3), "b": np.float32(0.5)}).read_text())
    assert doc["args"] == {"n": 3} and doc["a"] == [0, 1, 2] and doc["b"] == 0.5


# ----------------------------------------------------------------------------- tables


def test_table_is_markdown_plain_or_padded():
    rows = [["a", 1, "0.119"], ["bb", 22, "0.2"]]
    assert benchmark.table(["name", "n", "ms"], rows, "lrr") == (
        "| name | n | ms |\n|---|---:|---:|\n| a | 1 | 0.119 |\n| bb | 22 | 0.2 |")
    assert benchmark.table(["name", "n", "ms"], rows, "lrr", pad=True) == (
        "| name |   n |    ms |\n|------|----:|------:|\n| a    |   1 | 0.119 |\n| bb   |  22 |   0.2 |")


# ----------------------------------------------------------------------------- plots


def _png(path: Path) -> bool:
    return path.stat().st_size > 1000 and path.read_bytes()[:4] == b"\x89PNG"


def test_plots_are_written_as_png(tmp_path):
    s = [benchmark.summary([1.0, 2.0, 4.0]), benchmark.summary([3.0, 3.5])]
    benchmark.plot_bars(tmp_path / "a" / "bars.png", ["x", "y"], {"with": s, "plain": [1.0, 2.0]},
                        ylabel="v", title="bars", target=2.5, target_label="target")
    benchmark.plot_histogram(tmp_path / "hist.png", {"one": [1, 2, 2, 3]}, xlabel="ms", target=2.0)
    benchmark.plot_histogram(tmp_path / "hists.png", {"a": [1, 2], "b": [2, 3]}, target=2.0, target_label="t")
    benchmark.plot_box(tmp_path / "box.png", {"x": [1, 2, 3], "y": [2, 3, 4]}, target=3.0, target_label="t")
    with benchmark.figure(tmp_path / "fig.png", 1, 2, squeeze=False) as (_fig, axes):
        axes[0][0].plot([0, 1], [0, 1])
    for name in ("a/bars.png", "hist.png", "hists.png", "box.png", "fig.png"):
        assert _png(tmp_path / name), name
    with pytest.raises(RuntimeError), benchmark.figure(tmp_path / "never.png"):
        raise RuntimeError("a plot that fails is not saved")
    assert not (tmp_path / "never.png").exists()


# ----------------------------------------------------------------------------- every bench uses it


#: what a bench must not write for itself: the harness has it
PRIVATE = {
    "argparse.ArgumentParser(": "its own parser (benchmark.parser)",
    "tqdm": "its own progress bar (benchmark.repeat / benchmark.progress)",
    "import statistics": "its own medians (benchmark.median / summary)",
    "from statistics import": "its own medians (benchmark.median / summary)",
    "np.median(": "its own medians (benchmark.median / summary)",
    "np.percentile(": "its own percentiles (benchmark.percentile / summary)",
    "json.dumps(": "its own JSON writing (benchmark.write_json)",
    "matplotlib.use(": "its own figure set-up (benchmark.figure / plot_*)",
    "savefig(": "its own figure saving (benchmark.figure / plot_*)",
}


def _bench_files() -> list[Path]:
    """Every bench module: the registry's, and any bench*.py beside them (helpers as bench_far)."""
    registered = {Path(importlib.util.find_spec(e.module).origin).resolve() for e in BENCHES.values()}
    found = {p.resolve() for pattern in ("services/*/bench*.py", "sim/bench*.py", "deploy/bench*.py")
             for p in REPO.glob(pattern)}
    return sorted(registered | found)


def test_every_registered_bench_builds_its_parser_through_the_harness():
    assert len(BENCHES) >= 10
    missing = []
    for name, e in BENCHES.items():
        source = Path(importlib.util.find_spec(e.module).origin).read_text()
        if "benchmark.parser(" not in source or "from zenav import benchmark" not in source:
            missing.append(f"{name} ({e.module})")
    assert not missing, f"benches not built on zenav.benchmark.parser: {', '.join(missing)}"


def test_no_bench_keeps_a_private_copy_of_the_harness():
    files = _bench_files()
    assert len(files) >= 11                                # the ten benches and bench_far
    found = [f"{p.relative_to(REPO)}: {why} ({what!r})" for p in files for what, why in PRIVATE.items()
             if what in p.read_text()]
    assert not found, "\n".join(found)


def test_run_report_reads_the_commands_report_and_says_why_there_is_none(tmp_path):
    import sys
    write = f"import pathlib; pathlib.Path({str(tmp_path / 'a')!r}).mkdir(); " \
            f"pathlib.Path({str(tmp_path / 'a' / 'report.json')!r}).write_text('{{\"success\": true}}'); print('flew')"
    rep = benchmark.run_report([sys.executable, "-c", write], tmp_path / "a", 60.0, keep_output=True)
    assert rep["success"] is True and rep["wall_s"] >= 0
    assert (tmp_path / "a" / "stdout.txt").read_text().startswith("flew")
    none = benchmark.run_report([sys.executable, "-c", "raise SystemExit(3)"], tmp_path / "b", 60.0)
    assert none["success"] is False and "no report" in none["error"] and "exit 3" in none["error"]
    slow = benchmark.run_report([sys.executable, "-c", "import time; time.sleep(30)"], tmp_path / "c", 0.5)
    assert slow == {"success": False, "error": "timed out after 0 s", "wall_s": slow["wall_s"]}
    assert slow["wall_s"] >= 0.5
