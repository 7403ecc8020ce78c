"""Recordings to CSV and pictures (pure core: records in, files out).

* :func:`to_csv` one row per sample of a key: log time, the message's scalar fields, vectors
  split into ``name[0]``..., arrays summarised by length (their values would not fit a cell).
* :func:`extract_tracks` trajectory (autopilot state, else SLAM pose, else sim truth), global
  paths, setpoints, link states and the final map (deltas applied).
* :func:`map_png` map + trajectory; :func:`plot_png` map + trajectory + paths, setpoints over
  time, link / autopilot state over time.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from zenav import messages as m
from zenav.occupancy import MapCopy
from zenav.recording.mcapio import Record

LINK_LEVEL = {"up": 1.0, "unknown": 0.5, "lost": 0.0}
# trajectory sources, best first: the autopilot's estimate, SLAM, the sim's ground truth
TRAJECTORY_TYPES = (m.VehicleState.TYPE, m.Pose.TYPE, m.SimTruth.TYPE)
TRACK_TYPES = frozenset(TRAJECTORY_TYPES + (m.Path.TYPE, m.Goal.TYPE, m.Setpoint.TYPE,
                                            m.GridDelta.TYPE, m.MapTiles.TYPE))
MAP_PLOT_CELLS = 2000
"""A map wider or taller than this many cells is coarsened for the plots (occupied wins)."""


def _flatten(name: str, v: Any, out: dict[str, Any]) -> None:
    if isinstance(v, np.ndarray):
        out[f"{name}.len"] = int(v.shape[0]) if v.ndim else 1
    elif isinstance(v, (list, tuple)) and all(isinstance(x, (int, float, bool)) for x in v):
        for i, x in enumerate(v):
            out[f"{name}[{i}]"] = x
    elif isinstance(v, (list, tuple)):
        out[f"{name}.len"] = len(v)
    elif isinstance(v, dict):
        for k, x in sorted(v.items()):
            out[f"{name}.{k}"] = x
    else:
        out[name] = "" if v is None else v


def row_of(rec: Record, msg: m.Message) -> dict[str, Any]:
    row: dict[str, Any] = {"log_time": rec.log_time_ns / 1e9, "type": msg.TYPE}
    for f in msg._specs:  # type: ignore[attr-defined]
        _flatten(f, getattr(msg, f), row)
    return row


def to_csv(records: Iterable[Record], key: str, out: IO[str]) -> int:
    """Write the samples of ``key`` (full key or ``area/name``) as CSV; returns the row count.
    Samples that do not decode are skipped (counted in the ``invalid`` return of
    :func:`csv_rows`)."""
    rows, _ = csv_rows(records, key)
    cols: list[str] = []
    seen: set[str] = set()
    for r in rows:
        for c in r:
            if c not in seen:
                seen.add(c)
                cols.append(c)
    w = csv.DictWriter(out, fieldnames=cols, restval="", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})  # round-trip exact: stamps need 16 digits
    return len(rows)


def _key_matches(rec_key: str, key: str) -> bool:
    return rec_key == key or rec_key.split("/", 2)[-1] == key.strip("/")


def csv_rows(records: Iterable[Record], key: str) -> tuple[list[dict[str, Any]], int]:
    rows, invalid = [], 0
    for rec in records:
        if not _key_matches(rec.key, key):
            continue
        try:
            msg = rec.decode()
        except m.MessageError:
            invalid += 1
            continue
        rows.append(row_of(rec, msg))
    return rows, invalid


@dataclass
class Tracks:
    """What the plots draw, gathered in one pass over a recording."""

    t0: float | None = None
    traj: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)  # src -> (t,x,y)
    paths: list[np.ndarray] = field(default_factory=list)
    goals: list[tuple[float, float]] = field(default_factory=list)
    setpoints: list[tuple[float, float, float, float]] = field(default_factory=list)  # t,vx,vy,vz
    links: list[tuple[float, str, str, bool, str]] = field(default_factory=list)  # t,fc,ground,armed,mode
    map: MapCopy = field(default_factory=MapCopy)
    invalid: int = 0

    def trajectory(self) -> tuple[str, np.ndarray]:
        """The best trajectory source and its (t, x, y) rows."""
        for src in TRAJECTORY_TYPES:
            if self.traj.get(src):
                return src, np.array(self.traj[src], dtype=float)
        return "", np.zeros((0, 3))


def extract_tracks(records: Iterable[Record]) -> Tracks:
    tr = Tracks()
    for rec in records:
        if rec.type not in TRACK_TYPES:
            continue
        try:
            msg = rec.decode()
        except m.MessageError:
            tr.invalid += 1
            continue
        t = rec.log_time_ns / 1e9
        if tr.t0 is None:
            tr.t0 = t
        t -= tr.t0
        if isinstance(msg, m.VehicleState):
            tr.traj.setdefault(msg.TYPE, []).append((t, msg.position[0], msg.position[1]))
            tr.links.append((t, msg.fc_link, msg.ground_link, msg.armed, msg.mode))
        elif isinstance(msg, m.Pose):
            tr.traj.setdefault(msg.TYPE, []).append((t, msg.x, msg.y))
        elif isinstance(msg, m.SimTruth):
            tr.traj.setdefault(msg.TYPE, []).append((t, msg.position[0], msg.position[1]))
        elif isinstance(msg, m.Path):
            tr.paths.append(np.array(msg.points, dtype=float))
        elif isinstance(msg, m.Goal):
            tr.goals.append((msg.x, msg.y))
        elif isinstance(msg, m.Setpoint):
            tr.setpoints.append((t, *msg.velocity))
        elif isinstance(msg, m.GridDelta):
            if not tr.map.apply(msg):
                tr.map.merge(msg)          # a recording that starts late: newest tiles win
        elif isinstance(msg, m.MapTiles) and msg.parts == 1:
            tr.map.set_full(msg)
    return tr


def _draw_map(ax: Any, tr: Tracks) -> None:
    ext = tr.map.extent() if tr.map.ready else None
    if ext is not None:
        res = tr.map.resolution
        k = max(1, -(-int(round(max(ext[1] - ext[0], ext[3] - ext[2]) / res)) // MAP_PLOT_CELLS))
        cells, (ox, oy) = tr.map.window(ext[0], ext[2], ext[1], ext[3], resolution=k * res)
        ext = (ox, ox + cells.shape[1] * k * res, oy, oy + cells.shape[0] * k * res)
        c = cells.astype(float)
        img = np.where(c < 0, 0.75, 1.0 - c / 100.0)
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=ext,
                  interpolation="nearest")
    src, traj = tr.trajectory()
    if len(traj):
        ax.plot(traj[:, 1], traj[:, 2], "-", color="tab:blue", lw=1.5, label=f"trajectory ({src})")
        ax.plot(traj[0, 1], traj[0, 2], "o", color="tab:green", label="start")
        ax.plot(traj[-1, 1], traj[-1, 2], "s", color="tab:red", label="end")
    for p in tr.paths[-1:]:
        ax.plot(p[:, 0], p[:, 1], "--", color="tab:orange", lw=1.2, label="last global path")
    if tr.goals:
        g = np.array(tr.goals)
        ax.plot(g[:, 0], g[:, 1], "*", color="tab:purple", ms=12, label="goals")
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)


def map_png(tr: Tracks, out: str | Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_map(ax, tr)
    ax.set_title(title or "map and trajectory")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def plot_png(tr: Tracks, out: str | Path, title: str = "") -> Path:
    """Trajectory over the map (left); setpoints and link state over time (right)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(13, 7))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.1, 1))
    _draw_map(fig.add_subplot(gs[:, 0]), tr)
    ax = fig.add_subplot(gs[0, 1])
    if tr.setpoints:
        sp = np.array(tr.setpoints)
        for i, lab in enumerate(("vx east", "vy north", "vz up"), start=1):
            ax.plot(sp[:, 0], sp[:, i], lw=1, label=lab)
        ax.plot(sp[:, 0], np.hypot(sp[:, 1], sp[:, 2]), "k", lw=1.2, label="|v| horizontal")
        ax.legend(fontsize=8, loc="upper right")
    else:
        ax.text(0.5, 0.5, "no setpoints recorded", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("setpoint (m/s)")
    ax.grid(alpha=0.3)
    ax2 = fig.add_subplot(gs[1, 1], sharex=ax)
    if tr.links:
        t = np.array([x[0] for x in tr.links])
        # three lanes: armed (0..1), ground link (2..3), FC link (4..5); "unknown" mid-lane
        ax2.step(t, [LINK_LEVEL.get(x[1], math.nan) + 4 for x in tr.links], where="post", label="FC link")
        ax2.step(t, [LINK_LEVEL.get(x[2], math.nan) + 2 for x in tr.links], where="post", label="ground link")
        ax2.step(t, [1.0 if x[3] else 0.0 for x in tr.links], where="post", label="armed")
        ax2.set_yticks([0, 1, 2, 3, 4, 5], ["disarmed", "armed", "ground lost", "ground up",
                                            "FC lost", "FC up"])
        modes = [(t[0], tr.links[0][4])]
        for (ti, *_, mode) in tr.links[1:]:
            if mode != modes[-1][1]:
                modes.append((ti, mode))
        for ti, mode in modes:
            ax2.axvline(ti, color="grey", lw=0.5, ls=":")
            ax2.text(ti, 5.35, mode, fontsize=7, rotation=30)
        ax2.set_ylim(-0.3, 6.3)
        ax2.legend(fontsize=8, loc="lower right")
    else:
        ax2.text(0.5, 0.5, "no fc/state recorded", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_xlabel("time since start (s)")
    ax2.grid(alpha=0.3)
    fig.suptitle(title or "zenav recording")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return Path(out)
