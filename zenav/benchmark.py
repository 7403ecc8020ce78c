"""The one benchmark harness every ``zenav bench NAME`` uses (issue #22), in the spirit of OMPL's
Benchmark: the common arguments, the repetition loop and its progress bar, one definition of the
median and its companions, the JSON file with a common envelope, the printed tables and the plots.

A bench keeps its measurement and its own options; everything around them comes from here::

    ap = benchmark.parser("vfh", __doc__, runs=5, plot="histogram of decision times")
    ap.add_argument("--decisions", type=int, default=500)        # the bench's own options on top
    args = ap.parse_args(argv)
    times = benchmark.repeat(lambda i: one_run(i), args.runs, "vfh", progress=not args.quiet)
    s = benchmark.summary(times)                                 # n, median, min, max, mean, p90, p99
    print(benchmark.table(["beams", "median_ms"], rows, align="rr", pad=True))
    benchmark.write_json(args.json, "vfh", args, {"results": rows})
    benchmark.plot_bars(args.plot, cases, {"median": summaries}, ylabel="ms")

The common options (each bench says which it has, and may rename the repetitions):

* ``--runs N``: repetitions, the median reported (``planners`` also reads it as ``--trials``,
  ``missions`` as ``--seeds``); at least 1;
* ``--json PATH``: the results as JSON, in the envelope of :func:`write_json`;
* ``--plot PNG``: the bench's plot;
* ``--out DIR``: where the bench keeps its files (its help says which);
* ``--quiet``: no progress bars.

Pure: no Zenoh, no service.  matplotlib is imported, with the Agg backend, only when a plot is
drawn.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

#: the keys :func:`write_json` puts before a bench's own
ENVELOPE = ("bench", "date", "host", "args")


# ----------------------------------------------------------------------------- arguments

def _runs(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def parser(name: str, doc: str | None, *, runs: int | None = None, runs_help: str = "",
           runs_alias: str = "", json: str = "write the results as JSON here",
           plot: str = "", out: str = "", out_default: str | None = None,
           quiet: bool = True) -> argparse.ArgumentParser:
    """The parser of ``zenav bench NAME`` with the common options; the bench adds its own.

    ``doc`` is the bench module's docstring (its first paragraph is the description).
    ``runs``: the default of ``--runs`` (None: the bench does not repeat, no ``--runs``);
    ``runs_alias`` the bench's historical name for it (``--trials``), which stays accepted.
    ``json`` / ``plot`` / ``out``: the help of ``--json PATH`` / ``--plot PNG`` / ``--out DIR``
    (empty: the bench has none).
    """
    description = (doc or "").strip().split("\n\n")[0]
    ap = argparse.ArgumentParser(prog=f"zenav bench {name}", description=description,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    if runs is not None:
        flags = [f for f in (runs_alias, "--runs") if f]
        ap.add_argument(*flags, dest="runs", type=_runs, default=runs, metavar="N",
                        help=f"{runs_help or 'repetitions, the median reported'} (default {runs})")
    if json:
        ap.add_argument("--json", type=Path, metavar="PATH", help=json)
    if plot:
        ap.add_argument("--plot", type=Path, metavar="PNG", help=plot)
    if out:
        ap.add_argument("--out", type=Path, metavar="DIR", default=out_default, help=out)
    if quiet:
        ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


# ----------------------------------------------------------------------------- repetitions

class Progress:
    """A progress bar on stderr (tqdm), one update per run; disabled, it prints nothing."""

    def __init__(self, total: int | None, label: str, unit: str = "run", enabled: bool = True) -> None:
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=label, unit=unit, file=sys.stderr, disable=not enabled)

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def note(self, text: str) -> None:
        """Text after the bar: the case running, the successes so far."""
        self._bar.set_postfix_str(text)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def progress(total: int | None, label: str, unit: str = "run", enabled: bool = True) -> Progress:
    """A bar for a loop that is not one :func:`repeat` (several cases in one bar)."""
    return Progress(total, label, unit, enabled)


def repeat(fn: Callable[[int], T], runs: int, label: str = "", *, progress: bool | Progress = True,
           unit: str = "run", note: Callable[[list[T]], str] | None = None) -> list[T]:
    """``[fn(0), ..., fn(runs - 1)]``, one progress update per run.

    ``progress``: False for none, or a :class:`Progress` several calls share (its total counts
    them all).  ``note(results so far)``: text shown after the bar once each run is done."""
    bar = progress if isinstance(progress, Progress) else Progress(runs, label, unit, enabled=bool(progress))
    out: list[T] = []
    try:
        for i in range(runs):
            out.append(fn(i))
            bar.update()
            if note is not None:
                bar.note(note(out))
    finally:
        if bar is not progress:
            bar.close()
    return out


# ----------------------------------------------------------------------------- statistics

def run_report(cmd: Sequence[str], out: Path, timeout_s: float, *, keep_output: bool = False) -> dict[str, Any]:
    """One zenav command that writes ``out/report.json`` (``zenav sim``, ``zenav chaos``), in a
    process of its own: its report plus ``wall_s``, the whole command's wall time (start-up and
    shut-down included).  When it times out or writes no report: ``{"success": False, "error":
    why, "wall_s": ...}``.  ``keep_output`` keeps its stdout and stderr in ``out/stdout.txt``."""
    t0 = time.monotonic()
    try:
        r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"success": False, "error": f"timed out after {timeout_s:.0f} s",
                "wall_s": round(time.monotonic() - t0, 2)}
    wall = round(time.monotonic() - t0, 2)
    if keep_output:
        out.mkdir(parents=True, exist_ok=True)
        (out / "stdout.txt").write_text(r.stdout + r.stderr)
    try:
        rep = json.loads((out / "report.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return {"success": False, "error": f"no report ({exc}); exit {r.returncode}", "wall_s": wall}
    rep["wall_s"] = wall
    return rep


def _values(values: Iterable[float | None]) -> list[float]:
    """The values that are numbers: None and NaN are runs that did not measure it."""
    return [float(v) for v in values if v is not None and not math.isnan(v)]


def median(values: Iterable[float | None]) -> float | None:
    """The median every bench reports (the mean of the middle two of an even count); None and NaN
    are left out, and None is returned when nothing is left."""
    vals = _values(values)
    return float(statistics.median(vals)) if vals else None


def percentile(values: Iterable[float | None], q: float) -> float | None:
    """The ``q``-th percentile (linear between order statistics, numpy's default)."""
    vals = _values(values)
    return float(np.percentile(vals, q)) if vals else None


@dataclass(frozen=True)
class Summary:
    """Statistics of one quantity over runs; all None when no run measured it (``n`` 0)."""

    n: int
    median: float | None
    min: float | None
    max: float | None
    mean: float | None
    p90: float | None
    p99: float | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def summary(values: Iterable[float | None]) -> Summary:
    """n, median, min, max, mean, p90 and p99 of ``values`` (None and NaN left out)."""
    vals = _values(values)
    if not vals:
        return Summary(0, None, None, None, None, None, None)
    p90, p99 = (float(v) for v in np.percentile(vals, [90, 99]))
    return Summary(len(vals), float(statistics.median(vals)), min(vals), max(vals),
                   float(statistics.fmean(vals)), p90, p99)


def medians(runs: Sequence[Mapping[str, Any]], keys: Iterable[str] | None = None) -> dict[str, float | None]:
    """Per key, the median over runs of each run's value (keys: the first run's, by default)."""
    return {k: median(r[k] for r in runs) for k in (keys if keys is not None else runs[0])}


# ----------------------------------------------------------------------------- JSON

def host() -> dict[str, Any]:
    """Facts of the machine a result was measured on."""
    return {"platform": platform.platform(), "machine": platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__}


def _plain(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def write_json(path: str | Path, bench: str, args: argparse.Namespace | Mapping[str, Any] | None,
               payload: Mapping[str, Any]) -> Path:
    """Write ``{"bench", "date", "host", "args", **payload}``: the bench's name, the UTC time, the
    host's facts (:func:`host`), the arguments it ran with, then its own keys; returns the path."""
    clash = set(ENVELOPE) & set(payload)
    if clash:
        raise ValueError(f"the bench's keys {sorted(clash)} are the envelope's")
    given = vars(args) if isinstance(args, argparse.Namespace) else dict(args or {})
    doc = {"bench": bench, "date": datetime.now(UTC).isoformat(timespec="seconds"),
           "host": host(), "args": json.loads(json.dumps(given, default=_plain_or_str)), **payload}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, default=_plain) + "\n")
    return path


def _plain_or_str(o: Any) -> Any:
    try:
        return _plain(o)
    except TypeError:
        return str(o)


def results(doc: Mapping[str, Any]) -> dict[str, Any]:
    """A written document without its envelope: the bench's own keys."""
    return {k: v for k, v in doc.items() if k not in ENVELOPE}


# ----------------------------------------------------------------------------- tables

def table(headers: Sequence[str], rows: Iterable[Sequence[Any]], align: str = "", pad: bool = False) -> str:
    """A markdown table.  ``align``: one letter per column, ``l`` or ``r`` (missing: ``l``);
    ``pad``: columns padded to their widest cell, to be read in a terminal."""
    head = [str(h) for h in headers]
    body = [[str(c) for c in r] for r in rows]
    right = [i < len(align) and align[i] == "r" for i in range(len(head))]
    width = [max([len(head[i]), 3] + [len(r[i]) for r in body]) if pad else 3 for i in range(len(head))]

    def line(cells: Sequence[str]) -> str:
        if not pad:
            return "| " + " | ".join(cells) + " |"
        return "| " + " | ".join(c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, width, right)) + " |"

    rule = "|" + "".join((("-" * (w + 1) + ":" if r else "-" * (w + 2)) if pad else ("---:" if r else "---"))
                         + "|" for w, r in zip(width, right))
    return "\n".join([line(head), rule] + [line(r) for r in body])


# ----------------------------------------------------------------------------- plots

@contextmanager
def figure(path: str | Path, nrows: int = 1, ncols: int = 1, figsize: tuple[float, float] = (7, 4),
           dpi: int = 120, **subplots: Any) -> Iterator[tuple[Any, Any]]:
    """``(fig, axes)`` of a new figure (Agg backend), laid out and saved as PNG at ``path`` (its
    folder made) when the block ends without an error, and closed in any case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, **subplots)
    try:
        yield fig, axes
        fig.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)


def _target(ax: Any, target: float | None, label: str, vertical: bool = False) -> None:
    if target is not None:
        (ax.axvline if vertical else ax.axhline)(target, color="red", linestyle="--", lw=1, label=label or None)


def plot_bars(path: str | Path, cases: Sequence[str], series: Mapping[str, Sequence[Summary | float]], *,
              ylabel: str = "", title: str = "", target: float | None = None, target_label: str = "",
              figsize: tuple[float, float] = (7, 3.5), dpi: int = 120) -> None:
    """Bars per case, one per series side by side: a :class:`Summary` is drawn as its median with
    min / max whiskers, a number as itself; ``target`` a dashed horizontal line."""
    with figure(path, figsize=figsize, dpi=dpi) as (_fig, ax):
        x = np.arange(len(cases))
        width = 0.8 / max(len(series), 1)
        for k, (label, values) in enumerate(series.items()):
            pos = x - 0.4 + width * (k + 0.5)
            mid = [v.median if isinstance(v, Summary) else v for v in values]
            mid = [math.nan if m is None else m for m in mid]
            if all(isinstance(v, Summary) for v in values):
                err = [[m - (v.min if v.min is not None else m) for m, v in zip(mid, values)],
                       [(v.max if v.max is not None else m) - m for m, v in zip(mid, values)]]
                ax.bar(pos, mid, width, yerr=err, capsize=3, label=label)
            else:
                ax.bar(pos, mid, width, label=label)
        _target(ax, target, target_label)
        ax.set_xticks(x, list(cases))
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=8)


def plot_histogram(path: str | Path, series: Mapping[str, Sequence[float]], *, xlabel: str = "",
                   ylabel: str = "count", title: str = "", target: float | None = None, target_label: str = "",
                   bins: int = 60, figsize: tuple[float, float] = (7, 4), dpi: int = 120) -> None:
    """A histogram of each series (outlines when there are several); ``target`` a dashed
    vertical line."""
    with figure(path, figsize=figsize, dpi=dpi) as (_fig, ax):
        for label, values in series.items():
            ax.hist(np.asarray(values, dtype=float), bins=bins, histtype="step" if len(series) > 1 else "bar",
                    label=label)
        _target(ax, target, target_label, vertical=True)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if len(series) > 1 or target_label:
            ax.legend(fontsize=8)


def plot_box(path: str | Path, cases: Mapping[str, Sequence[float]], *, ylabel: str = "", title: str = "",
             target: float | None = None, target_label: str = "", figsize: tuple[float, float] = (6, 3.5),
             dpi: int = 120) -> None:
    """A box per case of its runs' values; ``target`` a dashed horizontal line."""
    with figure(path, figsize=figsize, dpi=dpi) as (_fig, ax):
        ax.boxplot([list(v) for v in cases.values()], tick_labels=list(cases))
        _target(ax, target, target_label)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if target_label:
            ax.legend(fontsize=8)
