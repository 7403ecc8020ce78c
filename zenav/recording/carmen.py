"""CARMEN log reader (FLASER, ROBOTLASER1, ODOM lines) and relations files.

Pure core: no Zenoh.  Used by the lidar service's replay source and by the mapper's
benchmark.  Format reference: CARMEN ``carmen/src/logger`` and tests/data/slam/README.md.

FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp
    beams start at -90 deg (CARMEN's front laser).  An odd count (181, 361) covers the
    closed half circle, angle_i = -pi/2 + i * pi / (n - 1) (MIT CSAIL: 0.5 deg); an even
    count (180, 360) is 1 / 0.5 deg apart without the last beam, angle_i = -pi/2 + i * pi / n
    (ACES: 180 beams, 1 deg from -90 deg, per tests/data/slam/README.md).
ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy remission_mode
    n r1..rn m rem1..remm laser_x laser_y laser_theta robot_x robot_y robot_theta
    tv rv forward_safety side_safety turn_axis ipc_timestamp hostname logger_timestamp
"""

from __future__ import annotations

import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np


class CarmenFormatError(ValueError):
    """A line that claims a known message type but does not parse."""


@dataclass(frozen=True)
class LaserRecord:
    stamp: float                 # ipc_timestamp, s
    angles: np.ndarray           # float32, rad, sensor frame (x forward, CCW)
    ranges: np.ndarray           # float32, m
    max_range: float             # a range >= max_range means "no return"
    odom: tuple[float, float, float]   # x, y, theta of the robot (odometry), m / rad
    laser_pose: tuple[float, float, float]


@dataclass(frozen=True)
class OdomRecord:
    stamp: float
    x: float
    y: float
    theta: float


def _flaser_angles(n: int) -> np.ndarray:
    if n < 2:
        return np.zeros(n, dtype=np.float32)
    step = math.pi / (n - 1) if n % 2 else math.pi / n
    return (-math.pi / 2 + np.arange(n) * step).astype(np.float32)


def _parse_flaser(tok: list[str], default_max_range: float) -> LaserRecord:
    n = int(tok[1])
    if len(tok) < 2 + n + 7:
        raise CarmenFormatError(f"FLASER with {n} beams has only {len(tok)} fields")
    ranges = np.asarray(tok[2:2 + n], dtype=np.float32)
    rest = tok[2 + n:]
    x, y, th, ox, oy, oth = (float(v) for v in rest[:6])
    stamp = float(rest[6])
    # In FLASER the laser pose is given; in the shipped logs it equals odometry.
    return LaserRecord(stamp, _flaser_angles(n), ranges, default_max_range,
                       (ox, oy, oth), (x, y, th))


def _parse_robotlaser1(tok: list[str]) -> LaserRecord:
    try:
        start = float(tok[2])
        fov = float(tok[3])
        res = float(tok[4])
        max_range = float(tok[5])
        n = int(tok[8])
        ranges = np.asarray(tok[9:9 + n], dtype=np.float32)
        i = 9 + n
        m = int(tok[i])
        i += 1 + m
        lx, ly, lth, rx, ry, rth = (float(v) for v in tok[i:i + 6])
        i += 6 + 5          # tv rv forward_safety side_safety turn_axis
        stamp = float(tok[i])
    except (IndexError, ValueError) as exc:
        raise CarmenFormatError(f"bad ROBOTLASER1 line: {exc}") from exc
    del fov
    angles = (start + np.arange(n) * res).astype(np.float32)
    return LaserRecord(stamp, angles, ranges, max_range, (rx, ry, rth), (lx, ly, lth))


def open_text(path: str | Path, errors: str = "strict") -> TextIO:
    """An ASCII log or relations file, read through gzip when its name ends in ``.gz``
    (the suite's excerpts in tests/data/slam are compressed)."""
    if str(path).endswith(".gz"):
        return gzip.open(path, "rt", encoding="ascii", errors=errors)
    return open(path, encoding="ascii", errors=errors)


def iter_log(path: str | Path, *, default_max_range: float | None = None
             ) -> Iterator[LaserRecord | OdomRecord]:
    """Yield laser and odometry records in file order.

    ``default_max_range`` is the no-return reading of FLASER logs (which do not carry
    it): 50.0 for ACES, 81.9 for most CARMEN logs.  When None, the largest reading
    seen in the first laser line that is >= 50 m is taken, else 81.9.
    """
    max_r = default_max_range
    with open_text(path, errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line or line[0] == "#":
                continue
            tok = line.split()
            if not tok:
                continue
            kind = tok[0]
            try:
                if kind == "FLASER":
                    if max_r is None:
                        n = int(tok[1])
                        big = [float(v) for v in tok[2:2 + n] if float(v) >= 49.9]
                        max_r = max(big) if big else 81.9
                    yield _parse_flaser(tok, max_r)
                elif kind == "ROBOTLASER1":
                    yield _parse_robotlaser1(tok)
                elif kind == "ODOM":
                    yield OdomRecord(float(tok[7]), float(tok[1]), float(tok[2]), float(tok[3]))
            except (IndexError, ValueError) as exc:
                raise CarmenFormatError(f"{path}:{lineno}: {exc}") from exc


def read_lasers(path: str | Path, **kw) -> list[LaserRecord]:
    return [r for r in iter_log(path, **kw) if isinstance(r, LaserRecord)]


@dataclass(frozen=True)
class Relation:
    t1: float
    t2: float
    x: float
    y: float
    yaw: float


def read_relations(path: str | Path) -> list[Relation]:
    """``t1 t2 x y z roll pitch yaw`` lines (Kuemmerle et al. 2009)."""
    out: list[Relation] = []
    with open_text(path) as fh:
        for line in fh:
            tok = line.split()
            if len(tok) < 8 or line.startswith("#"):
                continue
            t1, t2, x, y, _z, _r, _p, yaw = (float(v) for v in tok[:8])
            out.append(Relation(t1, t2, x, y, yaw))
    return out
