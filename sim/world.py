"""Simulation worlds: file format, loader with validation, and 2-D rasterisation.

A world is a TOML (or JSON) file describing one scenario in the ENU world frame
(x east, y north, z up; metres, radians).  Obstacles are boxes, vertical cylinders and
walls (a wall is a thin box given by its two end points); a ``[forest]`` table adds
seeded random cylinders, a ``[campus]`` or ``[orchard]`` table a seeded layout at real scale
that keeps a route from start to goal (re-drawn until it does, see :func:`route_problem`);
a ``[popup]`` table describes an obstacle that is absent at start and appears later
(:meth:`zenav.sim.simulator.Simulator.spawn_popup`).

Built-in worlds live next to this module in ``sim/worlds/<name>.toml``;
:func:`load_world` takes such a name or a path to a user's own file.

File format (every length in metres, angles in radians)::

    name = "my-world"
    description = "free text"
    mission_altitude = 1.8            # flight altitude above ground
    [start]
    position = [0.0, 0.0]             # x, y on the ground
    yaw = 0.0
    [goal]
    position = [20.0, 0.0]
    [bounds]                          # area of interest (rasterisation, planners)
    min = [-5.0, -10.0]
    max = [25.0, 10.0]
    [origin]                          # geodetic position of the world origin (optional)
    lat = 47.397742
    lon = 8.545594
    alt = 488.0
    [[box]]
    name = "truck"
    center = [10.0, 0.0, 1.5]         # centre of the box (z included)
    size = [1.5, 7.0, 3.0]            # full extents along its own x, y, z
    yaw = 0.0
    [[cylinder]]
    name = "pole"
    center = [5.0, 3.0]               # axis position; the base stands on z = base (0)
    radius = 0.3
    height = 6.0
    [[wall]]
    from = [0.0, -5.0]
    to = [0.0, 5.0]
    thickness = 0.2
    height = 3.0
    [forest]                          # seeded random cylinders
    density = 0.04                    # trees per square metre of the region
    region_min = [3.0, -8.0]
    region_max = [22.0, 8.0]
    radius = [0.15, 0.4]
    height = 8.0
    clearance = 2.5                   # kept free around start and goal
    min_spacing = 1.2                 # between tree axes
    [wind]                            # optional: mean wind and gusts (default calm)
    mean = [2.0, 0.0, 0.0]            # ENU m/s
    gust_std = 0.5                    # m/s per axis
    gust_tau = 2.0                    # s, gust correlation time
    [campus]                          # seeded campus (_campus_layout): a street grid; lots
    lots = [4, 3]                     # (columns, rows) with buildings, car parks with vans
    street_width = [12.0, 16.0]       # and trucks, lawns with trees; avenue trees
    route_clearance = 1.3             # every seed keeps a route this clear (m; required)
    require_turns = true              # ... and blocks the straight line
    [orchard]                         # seeded orchard (_orchard_layout): rows along x
    rows = 8                          # with missing trees and cross alleys
    first_row = [15.0, 10.0]          # first tree of the southmost row
    row_length = 120.0
    row_spacing = 7.0
    tree_spacing = 3.5
    route_clearance = 1.3
    [popup]
    shape = "box"                     # or "cylinder" (then radius, height)
    size = [1.0, 4.0, 3.0]
    position = [12.0, 0.0]            # used when no path is known
    ahead = 8.0                       # metres ahead of the vehicle along the path
    trigger = "first_plan"
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
BUILTIN_WORLDS: tuple[str, ...] = ("paper-truck", "paper-room", "forest", "popup", "corridor", "campus",
                                  "orchard", "open-field")

#: Default geodetic origin (the PX4/ArduPilot SITL default near Zurich).
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)


class WorldError(ValueError):
    """A world file is missing, malformed or physically inconsistent."""


@dataclass(frozen=True)
class Box:
    """A box obstacle, yawed about the vertical axis through its centre."""

    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    kind: str = "box"  # "box" or "wall" (walls are boxes built from two end points)

    @property
    def z_range(self) -> tuple[float, float]:
        return (self.center[2] - self.size[2] / 2.0, self.center[2] + self.size[2] / 2.0)


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder standing on ``base`` (z of its bottom face)."""

    name: str
    center: tuple[float, float]
    radius: float
    height: float
    base: float = 0.0

    @property
    def z_range(self) -> tuple[float, float]:
        return (self.base, self.base + self.height)


Obstacle = Box | Cylinder


@dataclass(frozen=True)
class Popup:
    """An obstacle that appears during the run (after the first global plan)."""

    obstacle: Obstacle
    ahead: float = 8.0
    trigger: str = "first_plan"


@dataclass(frozen=True)
class Wind:
    """Mean wind (ENU, m/s) plus gusts: a first-order Gauss-Markov process per axis with
    standard deviation ``gust_std`` (m/s) and correlation time ``gust_tau`` (s)."""

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_tau: float = 2.0


@dataclass(frozen=True)
class World:
    """A validated scenario: start, goal, mission altitude, obstacles, optional pop-up."""

    name: str
    description: str
    start_xy: tuple[float, float]
    start_yaw: float
    goal_xy: tuple[float, float]
    mission_altitude: float
    bounds_min: tuple[float, float]
    bounds_max: tuple[float, float]
    obstacles: tuple[Obstacle, ...]
    popup: Popup | None = None
    origin_lla: tuple[float, float, float] = DEFAULT_ORIGIN
    seed: int = 0
    wind: Wind = field(default_factory=lambda: Wind())

    @property
    def start(self) -> np.ndarray:
        """Start position on the ground, ENU, shape (3,)."""
        return np.array([self.start_xy[0], self.start_xy[1], 0.0])

    @property
    def goal(self) -> np.ndarray:
        """Goal position at mission altitude, ENU, shape (3,)."""
        return np.array([self.goal_xy[0], self.goal_xy[1], self.mission_altitude])

    @cached_property
    def footprints(self) -> Footprints:
        """The obstacles packed for vectorised distances (built on first use)."""
        return Footprints(self.obstacles)


class Footprints:
    """Obstacle footprints packed in arrays: one vectorised distance for all of them.

    A box is its centre, yaw and half extents; a cylinder is a box of no extent grown by its
    radius, so one formula serves both (exactly :func:`_footprint_distance`)."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)
        n = len(self.obstacles)
        self.center = np.zeros((n, 2))
        self.cos, self.sin = np.ones(n), np.zeros(n)
        self.half = np.zeros((n, 2))
        self.radius = np.zeros(n)
        self.z = np.zeros((n, 2))
        for i, o in enumerate(self.obstacles):
            self.center[i] = o.center[:2]
            self.z[i] = o.z_range
            if isinstance(o, Cylinder):
                self.radius[i] = o.radius
            else:
                self.cos[i], self.sin[i] = math.cos(o.yaw), math.sin(o.yaw)
                self.half[i] = (o.size[0] / 2.0, o.size[1] / 2.0)

    def distances(self, xy: Sequence[float]) -> np.ndarray:
        """Horizontal distance (M,) from the point ``xy`` to every footprint (0 inside)."""
        d = np.asarray(xy, dtype=float)[:2] - self.center
        u = np.abs(d[:, 0] * self.cos + d[:, 1] * self.sin) - self.half[:, 0]
        v = np.abs(-d[:, 0] * self.sin + d[:, 1] * self.cos) - self.half[:, 1]
        return np.maximum(np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0)) - self.radius, 0.0)

    def covering(self, z: float) -> np.ndarray:
        """Boolean (M,): obstacles whose vertical extent covers ``z``."""
        return (self.z[:, 0] <= z) & (z <= self.z[:, 1])

    def nearest(self, xyz: Sequence[float]) -> int:
        """Index of the obstacle nearest to a point (those covering its z first; -1: none)."""
        if not self.obstacles:
            return -1
        d = self.distances(xyz[:2])
        d = np.where(self.covering(float(xyz[2])), d, d + 1e6)
        return int(np.argmin(d))


@dataclass(frozen=True)
class OccupancyGrid2D:
    """A 2-D occupancy grid: ``occupied[iy, ix]`` covers the square cell whose lower-left
    corner is ``origin + (ix, iy) * resolution`` (row index = y, column index = x)."""

    occupied: np.ndarray  # bool, shape (ny, nx)
    origin: tuple[float, float]
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]

    def cell_of(self, xy: Sequence[float]) -> tuple[int, int]:
        """(iy, ix) of the cell containing world point ``xy`` (may lie outside the grid)."""
        ix = int(math.floor((xy[0] - self.origin[0]) / self.resolution))
        iy = int(math.floor((xy[1] - self.origin[1]) / self.resolution))
        return iy, ix

    def is_occupied(self, xy: Sequence[float]) -> bool:
        """True if ``xy`` falls in an occupied cell; points outside the grid are free."""
        iy, ix = self.cell_of(xy)
        ny, nx = self.occupied.shape
        return bool(0 <= iy < ny and 0 <= ix < nx and self.occupied[iy, ix])


# --------------------------------------------------------------------------- parsing


def _floats(value: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise WorldError(f"{what}: expected a list of {n} numbers, got {value!r}")
    out: list[float] = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise WorldError(f"{what}: {v!r} is not a finite number")
        out.append(float(v))
    return tuple(out)


def _number(table: Mapping[str, Any], key: str, what: str, default: float | None = None,
            positive: bool = False) -> float:
    if key not in table:
        if default is None:
            raise WorldError(f"{what}: missing '{key}'")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise WorldError(f"{what}.{key}: {v!r} is not a finite number")
    if positive and v <= 0:
        raise WorldError(f"{what}.{key}: must be > 0, got {v}")
    return float(v)


def _table(data: Mapping[str, Any], key: str, required: bool = True) -> Mapping[str, Any]:
    v = data.get(key)
    if v is None:
        if required:
            raise WorldError(f"missing table [{key}]")
        return {}
    if not isinstance(v, Mapping):
        raise WorldError(f"[{key}] must be a table")
    return v


def _parse_box(t: Mapping[str, Any], i: int) -> Box:
    what = f"box[{i}]"
    size = _floats(t.get("size"), 3, f"{what}.size")
    if min(size) <= 0:
        raise WorldError(f"{what}.size: extents must be > 0")
    return Box(name=str(t.get("name", f"box{i}")), center=_floats(t.get("center"), 3, f"{what}.center"),
               size=size, yaw=_number(t, "yaw", what, 0.0))  # type: ignore[arg-type]


def _parse_cylinder(t: Mapping[str, Any], i: int) -> Cylinder:
    what = f"cylinder[{i}]"
    return Cylinder(name=str(t.get("name", f"cylinder{i}")), center=_floats(t.get("center"), 2, f"{what}.center"),
                    radius=_number(t, "radius", what, positive=True),
                    height=_number(t, "height", what, positive=True),
                    base=_number(t, "base", what, 0.0))  # type: ignore[arg-type]


def _parse_wall(t: Mapping[str, Any], i: int) -> Box:
    what = f"wall[{i}]"
    a = np.array(_floats(t.get("from"), 2, f"{what}.from"))
    b = np.array(_floats(t.get("to"), 2, f"{what}.to"))
    length = float(np.linalg.norm(b - a))
    if length <= 0:
        raise WorldError(f"{what}: 'from' and 'to' coincide")
    thickness = _number(t, "thickness", what, 0.2, positive=True)
    height = _number(t, "height", what, 3.0, positive=True)
    base = _number(t, "base", what, 0.0)
    mid = (a + b) / 2.0
    yaw = math.atan2(b[1] - a[1], b[0] - a[0])
    return Box(name=str(t.get("name", f"wall{i}")), center=(float(mid[0]), float(mid[1]), base + height / 2.0),
               size=(length, thickness, height), yaw=yaw, kind="wall")


def _generate_forest(t: Mapping[str, Any], start: np.ndarray, goal: np.ndarray, seed: int,
                     density: float | None) -> list[Cylinder]:
    """Seeded Poisson-disc-like scattering of trees (rejection sampling)."""
    what = "forest"
    dens = density if density is not None else _number(t, "density", what, positive=True)
    if not math.isfinite(dens) or dens < 0:
        raise WorldError(f"forest density must be a finite number >= 0, got {dens}")
    lo = np.array(_floats(t.get("region_min"), 2, f"{what}.region_min"))
    hi = np.array(_floats(t.get("region_max"), 2, f"{what}.region_max"))
    if np.any(hi <= lo):
        raise WorldError("forest: region_max must exceed region_min")
    r_lo, r_hi = _floats(t.get("radius", [0.15, 0.4]), 2, f"{what}.radius")
    if not 0 < r_lo <= r_hi:
        raise WorldError("forest.radius: need 0 < min <= max")
    height = _number(t, "height", what, 8.0, positive=True)
    clearance = _number(t, "clearance", what, 2.5)
    spacing = _number(t, "min_spacing", what, 1.2)
    count = int(round(dens * float(np.prod(hi - lo))))
    rng = np.random.default_rng(seed)
    trees: list[Cylinder] = []
    placed: list[np.ndarray] = []
    for _ in range(count * 30):
        if len(trees) >= count:
            break
        p = rng.uniform(lo, hi)
        r = float(rng.uniform(r_lo, r_hi))
        if min(np.linalg.norm(p - start[:2]), np.linalg.norm(p - goal[:2])) < clearance + r:
            continue
        if any(np.linalg.norm(p - q) < spacing + r for q in placed):
            continue
        placed.append(p)
        trees.append(Cylinder(name=f"tree{len(trees)}", center=(float(p[0]), float(p[1])), radius=r, height=height))
    return trees


# --------------------------------------------------------------------------- seeded layouts at real scale

#: layouts drawn per seed before a world with no route is refused
MAX_LAYOUT_DRAWS = 25


def _pair(t: Mapping[str, Any], key: str, what: str, default: tuple[float, float],
          positive: bool = True) -> tuple[float, float]:
    """A ``[lo, hi]`` range (lo <= hi; both > 0 when ``positive``)."""
    lo, hi = _floats(t.get(key, list(default)), 2, f"{what}.{key}")
    if lo > hi or (positive and lo <= 0):
        raise WorldError(f"{what}.{key}: need {'0 < ' if positive else ''}min <= max, got {[lo, hi]}")
    return lo, hi


def _count(t: Mapping[str, Any], key: str, what: str, default: int, minimum: int = 0) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise WorldError(f"{what}.{key}: expected an integer >= {minimum}, got {v!r}")
    return v


def _counts(t: Mapping[str, Any], key: str, what: str, default: tuple[int, int], minimum: int = 0) -> tuple[int, int]:
    """Two integers >= ``minimum`` (``[a, b]``)."""
    v = t.get(key, list(default))
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) or x < minimum for x in v)):
        raise WorldError(f"{what}.{key}: expected two integers >= {minimum}, got {v!r}")
    return int(v[0]), int(v[1])


def _rect_box(name: str, x0: float, y0: float, x1: float, y1: float, height: float) -> Box:
    """An axis-aligned box standing on the ground over the rectangle [x0, x1] x [y0, y1]."""
    return Box(name=name, center=((x0 + x1) / 2.0, (y0 + y1) / 2.0, height / 2.0),
               size=(x1 - x0, y1 - y0, height))


def _far_from(obs: Obstacle, others: Sequence[Obstacle], gap: float) -> bool:
    """True when ``obs``'s footprint (a cylinder here) keeps ``gap`` from every other one."""
    if not others or not isinstance(obs, Cylinder):
        return True
    pt = np.asarray(obs.center, dtype=float).reshape(1, 2)
    return all(_footprint_distance(o, pt)[0] > obs.radius + gap for o in others)


def _building(rng: np.random.Generator, name: str, x0: float, y0: float, x1: float, y1: float,
              heights: tuple[float, float]) -> list[Box]:
    """One building on a lot: a block, an L, a U (three wings) or a pair with a passage."""
    sb = float(rng.uniform(2.0, 5.0))                       # setback from the lot's edge
    x0, y0, x1, y1 = x0 + sb, y0 + sb, x1 - sb, y1 - sb
    w, d = x1 - x0, y1 - y0
    h = float(rng.uniform(*heights))
    shape = rng.choice(["block", "L", "U", "pair"], p=[0.35, 0.3, 0.15, 0.2])
    if min(w, d) < 20.0 and shape != "block":
        shape = "block"
    a = float(rng.uniform(8.0, max(8.0, min(14.0, 0.4 * min(w, d)))))  # wing depth
    if shape == "block":
        bw, bd = w * float(rng.uniform(0.55, 1.0)), d * float(rng.uniform(0.55, 1.0))
        u, v = float(rng.uniform(0.0, w - bw)), float(rng.uniform(0.0, d - bd))
        rects = [(u, v, u + bw, v + bd)]
    elif shape == "L":
        rects = [(0.0, 0.0, w, a), (0.0, a, a, d * float(rng.uniform(0.7, 1.0)))]
    elif shape == "U":
        rects = [(0.0, 0.0, w, a), (0.0, a, a, d), (w - a, a, w, d * float(rng.uniform(0.6, 1.0)))]
    else:                                                   # two wings with a passage between
        g = float(rng.uniform(8.0, 12.0))
        if w >= d:
            half = (w - g) / 2.0
            rects = [(0.0, 0.0, half, d * float(rng.uniform(0.6, 1.0))),
                     (w - half, d * float(rng.uniform(0.0, 0.4)), w, d)]
        else:
            half = (d - g) / 2.0
            rects = [(0.0, 0.0, w * float(rng.uniform(0.6, 1.0)), half),
                     (w * float(rng.uniform(0.0, 0.4)), d - half, w, d)]
    flip_x, flip_y = bool(rng.integers(2)), bool(rng.integers(2))
    out = []
    for k, (u0, v0, u1, v1) in enumerate(rects):
        if flip_x:
            u0, u1 = w - u1, w - u0
        if flip_y:
            v0, v1 = d - v1, d - v0
        out.append(_rect_box(f"{name}{'abc'[k]}", x0 + u0, y0 + v0, x0 + u1, y0 + v1,
                             h * float(rng.uniform(0.8, 1.0)) if k else h))
    return out


def _parking(rng: np.random.Generator, name: str, x0: float, y0: float, x1: float, y1: float,
             van_height: tuple[float, float], truck_height: tuple[float, float]) -> list[Box]:
    """A car park: rows of bays 3 m wide with vans (2.0 x 5.2 m) and box trucks (2.4 x 7 m)
    nose to the row line, aisles of 7.5 m between the rows; about a third of the bays empty."""
    sb, bay, depth, aisle = 2.5, 3.0, 7.0, 7.5
    x0, y0, x1, y1 = x0 + sb, y0 + sb, x1 - sb, y1 - sb
    out: list[Box] = []
    y = y0
    while y + depth <= y1:
        for k in range(int((x1 - x0) // bay)):
            if rng.random() < 0.35:
                continue
            truck = rng.random() < 0.3
            width, length = (2.4, 7.0) if truck else (2.0, 5.2)
            height = float(rng.uniform(*(truck_height if truck else van_height)))
            cx = x0 + (k + 0.5) * bay
            out.append(Box(name=f"{name}{'truck' if truck else 'van'}{len(out)}",
                           center=(cx, y + length / 2.0, height / 2.0), size=(width, length, height)))
        y += depth + aisle
    return out


def _scatter_trees(rng: np.random.Generator, name: str, lo: np.ndarray, hi: np.ndarray, count: int,
                   radius: tuple[float, float], height: tuple[float, float], spacing: float,
                   avoid: Sequence[Obstacle] = ()) -> list[Cylinder]:
    trees: list[Cylinder] = []
    for _ in range(count * 20):
        if len(trees) >= count:
            break
        p = rng.uniform(lo, hi)
        tree = Cylinder(name=f"{name}{len(trees)}", center=(float(p[0]), float(p[1])),
                        radius=float(rng.uniform(*radius)), height=float(rng.uniform(*height)))
        if _far_from(tree, trees, spacing) and _far_from(tree, avoid, 1.5):
            trees.append(tree)
    return trees


def _campus_layout(t: Mapping[str, Any], lo: np.ndarray, hi: np.ndarray,
                   rng: np.random.Generator) -> list[Obstacle]:
    """A street grid over the region; each lot between the streets holds a building (block, L,
    U or a pair), a car park or a lawn with trees, and avenue trees line the streets."""
    what = "campus"
    cols, rows = _counts(t, "lots", what, (4, 3), minimum=1)
    widths = _pair(t, "street_width", what, (12.0, 16.0))
    jitter = _number(t, "street_jitter", what, 3.0)
    p_building = _number(t, "building_share", what, 0.6)
    p_parking = _number(t, "parking_share", what, 0.2)
    if not (0 <= p_building and 0 <= p_parking and p_building + p_parking <= 1):
        raise WorldError(f"{what}: building_share + parking_share must lie in [0, 1]")
    b_height = _pair(t, "building_height", what, (6.0, 20.0))
    van_h, truck_h = _pair(t, "van_height", what, (2.7, 3.0)), _pair(t, "truck_height", what, (3.2, 3.8))
    t_radius, t_height = _pair(t, "tree_radius", what, (0.3, 0.6)), _pair(t, "tree_height", what, (6.0, 12.0))
    avenue = _number(t, "avenue_spacing", what, 10.0, positive=True)

    def lines(a: float, b: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        w = rng.uniform(*widths, n + 1)
        c = np.linspace(a + w[0] / 2.0, b - w[-1] / 2.0, n + 1)
        c[1:-1] += rng.uniform(-jitter, jitter, n - 1)
        return c, w

    xc, xw = lines(float(lo[0]), float(hi[0]), cols)
    yc, yw = lines(float(lo[1]), float(hi[1]), rows)
    kinds = rng.choice(["building", "parking", "lawn"], size=(rows, cols),
                       p=[p_building, p_parking, 1.0 - p_building - p_parking])
    out: list[Obstacle] = []
    for j in range(rows):
        for i in range(cols):
            x0, x1 = xc[i] + xw[i] / 2.0, xc[i + 1] - xw[i + 1] / 2.0
            y0, y1 = yc[j] + yw[j] / 2.0, yc[j + 1] - yw[j + 1] / 2.0
            if x1 - x0 < 12.0 or y1 - y0 < 12.0:
                continue
            lot = f"lot{j}{i}-"
            kind = kinds[j, i]
            if kind == "building":
                here: list[Obstacle] = list(_building(rng, lot + "building", x0, y0, x1, y1, b_height))
            elif kind == "parking":
                here = list(_parking(rng, lot, x0, y0, x1, y1, van_h, truck_h))
            else:
                here = list(_scatter_trees(rng, lot + "tree", np.array([x0 + 3.0, y0 + 3.0]),
                                           np.array([x1 - 3.0, y1 - 3.0]), int(rng.integers(3, 10)),
                                           t_radius, t_height, 5.0))
            # avenue trees 1.5 m inside the lot's edges, about every `avenue` metres
            for (ax, ay), (bx, by) in (((x0, y0), (x1, y0)), ((x0, y1), (x1, y1)),
                                       ((x0, y0), (x0, y1)), ((x1, y0), (x1, y1))):
                length = math.hypot(bx - ax, by - ay)
                inward = np.array([np.sign((x0 + x1) / 2.0 - ax) if ax == bx else 0.0,
                                   np.sign((y0 + y1) / 2.0 - ay) if ay == by else 0.0]) * 1.5
                for s in np.arange(avenue / 2.0, length - 2.0, avenue):
                    if rng.random() < 0.4:
                        continue
                    p = np.array([ax, ay]) + (np.array([bx, by]) - np.array([ax, ay])) * (s / length) + inward
                    tree = Cylinder(name=f"{lot}avenue{len(here)}", center=(float(p[0]), float(p[1])),
                                    radius=float(rng.uniform(*t_radius)), height=float(rng.uniform(*t_height)))
                    if _far_from(tree, here, 1.5):
                        here.append(tree)
            out.extend(here)
    return out


def _orchard_layout(t: Mapping[str, Any], lo: np.ndarray, hi: np.ndarray,
                    rng: np.random.Generator) -> list[Obstacle]:
    """Rows of trees along x; trees are missing at random and cross alleys cut every row."""
    what = "orchard"
    rows = _count(t, "rows", what, 8, minimum=1)
    x0, y0 = _floats(t.get("first_row"), 2, f"{what}.first_row")
    length = _number(t, "row_length", what, positive=True)
    row_spacing = _number(t, "row_spacing", what, 7.0, positive=True)
    spacing = _number(t, "tree_spacing", what, 3.5, positive=True)
    radius, height = _pair(t, "canopy_radius", what, (0.9, 1.2)), _pair(t, "height", what, (3.0, 4.5))
    missing = _number(t, "missing", what, 0.08)
    a_lo, a_hi = _counts(t, "alleys", what, (0, 2))
    alley_width = _number(t, "alley_width", what, 6.0, positive=True)
    jitter = _number(t, "jitter", what, 0.15)
    if not 0.0 <= missing < 1.0:
        raise WorldError(f"{what}.missing must be in [0, 1), got {missing}")
    if a_lo > a_hi:
        raise WorldError(f"{what}.alleys: need min <= max, got {[a_lo, a_hi]}")
    n_alleys = int(rng.integers(a_lo, a_hi + 1))
    alleys = rng.uniform(x0 + 0.15 * length, x0 + 0.85 * length, n_alleys)
    out: list[Obstacle] = []
    for j in range(rows):
        for k in range(int(length // spacing) + 1):
            x, y = x0 + k * spacing, y0 + j * row_spacing
            if np.any(np.abs(alleys - x) < alley_width / 2.0 + radius[1]) or rng.random() < missing:
                continue
            dx, dy = rng.normal(0.0, jitter, 2) if jitter > 0 else (0.0, 0.0)
            out.append(Cylinder(name=f"row{j}-tree{k}", center=(float(x + dx), float(y + dy)),
                                radius=float(rng.uniform(*radius)), height=float(rng.uniform(*height))))
    return out


_LAYOUTS = {"campus": _campus_layout, "orchard": _orchard_layout}


def _generate_layout(kind: str, t: Mapping[str, Any], start: np.ndarray, goal: np.ndarray, seed: int,
                     bounds: tuple[Sequence[float], Sequence[float]], fixed: Sequence[Obstacle]) -> list[Obstacle]:
    """A seeded ``campus`` or ``orchard`` layout that leaves a route from start to goal at least
    ``route_clearance`` from every obstacle (and, with ``require_turns``, none in a straight
    line).  A layout that fails the check is re-drawn from the same generator (deterministic
    per seed); after :data:`MAX_LAYOUT_DRAWS` draws the world is refused."""
    lo = np.array(_floats(t.get("region_min", list(bounds[0])), 2, f"{kind}.region_min"))
    hi = np.array(_floats(t.get("region_max", list(bounds[1])), 2, f"{kind}.region_max"))
    if np.any(hi <= lo):
        raise WorldError(f"{kind}: region_max must exceed region_min")
    keep_free = _number(t, "clearance", kind, 6.0)
    route_clearance = _number(t, "route_clearance", kind, positive=True)
    turns = bool(t.get("require_turns", False))
    altitude = float(goal[2])
    rng = np.random.default_rng(seed)
    why = ""
    for _ in range(MAX_LAYOUT_DRAWS):
        drawn = [o for o in _LAYOUTS[kind](t, lo, hi, rng)
                 if min(_footprint_distance(o, np.array([start[:2], goal[:2]]))) > keep_free]
        why = route_problem([*fixed, *drawn], start[:2], goal[:2], bounds, altitude, route_clearance,
                            require_turns=turns)
        if not why:
            return drawn
    raise WorldError(f"{kind} seed {seed}: no layout in {MAX_LAYOUT_DRAWS} draws has a route ({why})")


def _parse_popup(t: Mapping[str, Any]) -> Popup:
    what = "popup"
    shape = t.get("shape", "box")
    pos = _floats(t.get("position"), 2, f"{what}.position")
    if shape == "box":
        size = _floats(t.get("size"), 3, f"{what}.size")
        if min(size) <= 0:
            raise WorldError("popup.size: extents must be > 0")
        obs: Obstacle = Box(name="popup", center=(pos[0], pos[1], size[2] / 2.0), size=size,  # type: ignore[arg-type]
                            yaw=_number(t, "yaw", what, 0.0))
    elif shape == "cylinder":
        radius = _number(t, "radius", what, positive=True)
        obs = Cylinder(name="popup", center=pos, radius=radius,  # type: ignore[arg-type]
                       height=_number(t, "height", what, positive=True))
    else:
        raise WorldError(f"popup.shape must be 'box' or 'cylinder', got {shape!r}")
    trigger = str(t.get("trigger", "first_plan"))
    if trigger not in ("first_plan", "manual"):
        raise WorldError(f"popup.trigger must be 'first_plan' or 'manual', got {trigger!r}")
    return Popup(obstacle=obs, ahead=_number(t, "ahead", what, 8.0, positive=True), trigger=trigger)


def _parse_wind(t: Mapping[str, Any]) -> Wind:
    mean = _floats(t.get("mean", [0.0, 0.0, 0.0]), 3, "wind.mean")
    if math.hypot(*mean) > 30.0:
        raise WorldError(f"wind.mean {mean}: faster than 30 m/s is beyond any multirotor")
    std = _number(t, "gust_std", "wind", 0.0)
    if std < 0:
        raise WorldError("wind.gust_std must be >= 0")
    tau = _number(t, "gust_tau", "wind", 2.0, positive=True)
    return Wind(mean=mean, gust_std=std, gust_tau=tau)  # type: ignore[arg-type]


def parse_world(data: Mapping[str, Any], seed: int = 0, density: float | None = None) -> World:
    """Validate a decoded world document and build a :class:`World`.

    ``seed`` drives the random parts (forest); ``density`` overrides ``forest.density``.
    Raises :class:`WorldError` with the offending field on any problem.
    """
    if not isinstance(data, Mapping):
        raise WorldError("a world document must be a table/object")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise WorldError("missing 'name'")
    start_t, goal_t = _table(data, "start"), _table(data, "goal")
    start_xy = _floats(start_t.get("position"), 2, "start.position")
    goal_xy = _floats(goal_t.get("position"), 2, "goal.position")
    alt = _number(data, "mission_altitude", "world", positive=True)
    bounds = _table(data, "bounds")
    bmin = _floats(bounds.get("min"), 2, "bounds.min")
    bmax = _floats(bounds.get("max"), 2, "bounds.max")
    if bmax[0] <= bmin[0] or bmax[1] <= bmin[1]:
        raise WorldError("bounds.max must exceed bounds.min")
    for label, p in (("start", start_xy), ("goal", goal_xy)):
        if not (bmin[0] <= p[0] <= bmax[0] and bmin[1] <= p[1] <= bmax[1]):
            raise WorldError(f"{label}.position {p} lies outside the bounds")
    origin = _table(data, "origin", required=False)
    origin_lla = (_number(origin, "lat", "origin", DEFAULT_ORIGIN[0]),
                  _number(origin, "lon", "origin", DEFAULT_ORIGIN[1]),
                  _number(origin, "alt", "origin", DEFAULT_ORIGIN[2]))
    if not (-90 <= origin_lla[0] <= 90 and -180 <= origin_lla[1] <= 180):
        raise WorldError(f"origin lat/lon out of range: {origin_lla}")

    obstacles: list[Obstacle] = []
    for key, parser in (("box", _parse_box), ("cylinder", _parse_cylinder), ("wall", _parse_wall)):
        items = data.get(key, [])
        if not isinstance(items, list):
            raise WorldError(f"'{key}' must be an array of tables ([[{key}]])")
        obstacles.extend(parser(t, i) for i, t in enumerate(items))  # type: ignore[operator]
    start = np.array([*start_xy, 0.0])
    goal = np.array([*goal_xy, alt])
    if "forest" in data:
        obstacles.extend(_generate_forest(_table(data, "forest"), start, goal, seed, density))
    for kind in _LAYOUTS:
        if kind in data:
            obstacles.extend(_generate_layout(kind, _table(data, kind), start, goal, seed, (bmin, bmax),
                                              tuple(obstacles)))
    popup = _parse_popup(_table(data, "popup")) if "popup" in data else None
    wind = _parse_wind(_table(data, "wind", required=False))

    world = World(name=name, description=str(data.get("description", "")), start_xy=start_xy,  # type: ignore[arg-type]
                  start_yaw=_number(start_t, "yaw", "start", 0.0), goal_xy=goal_xy,  # type: ignore[arg-type]
                  mission_altitude=alt, bounds_min=bmin, bounds_max=bmax,  # type: ignore[arg-type]
                  obstacles=tuple(obstacles), popup=popup, origin_lla=origin_lla, seed=seed, wind=wind)
    for label, p in (("start", world.start), ("goal", world.goal)):
        hit = obstacles_at(world, p[:2], clearance=0.6)
        if hit:
            raise WorldError(f"{label} {tuple(p[:2])} is inside or within 0.6 m of obstacle {hit[0].name!r}")
    return world


def load_world(name_or_path: str | Path, seed: int = 0, density: float | None = None) -> World:
    """Load a built-in world by name (see :data:`BUILTIN_WORLDS`) or a ``.toml``/``.json`` file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = WORLDS_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise WorldError(f"no world file {path} (built-in worlds: {', '.join(BUILTIN_WORLDS)})")
    try:
        if path.suffix == ".json":
            data = json.loads(path.read_text())
        else:
            data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise WorldError(f"{path}: {exc}") from exc
    return parse_world(data, seed=seed, density=density)


# --------------------------------------------------------------------------- geometry


def _footprint_distance(obs: Obstacle, pts: np.ndarray) -> np.ndarray:
    """Signed-ish horizontal distance from points (N,2) to the obstacle footprint
    (0 inside; exact Euclidean distance outside)."""
    if isinstance(obs, Cylinder):
        return np.maximum(np.linalg.norm(pts - np.asarray(obs.center), axis=1) - obs.radius, 0.0)
    c, s = math.cos(obs.yaw), math.sin(obs.yaw)
    d = pts - np.asarray(obs.center[:2])
    u = np.abs(d[:, 0] * c + d[:, 1] * s) - obs.size[0] / 2.0
    v = np.abs(-d[:, 0] * s + d[:, 1] * c) - obs.size[1] / 2.0
    return np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))


def obstacles_at(world: World, xy: Sequence[float], clearance: float = 0.0,
                 z: float | None = None) -> list[Obstacle]:
    """Obstacles whose footprint lies within ``clearance`` of ``xy`` (and cover ``z`` if given)."""
    fp = world.footprints
    hit = fp.distances(np.asarray(xy, dtype=float).reshape(2)) <= clearance
    if z is not None:
        hit &= fp.covering(z)
    return [fp.obstacles[i] for i in np.flatnonzero(hit)]


def _cells_touching(obs: Obstacle, cx: np.ndarray, cy: np.ndarray, half: float, inflate: float) -> np.ndarray:
    """Boolean mask of square cells (centres cx, cy; half side ``half``) that intersect the
    obstacle footprint grown by ``inflate`` (separating-axis test; exact for boxes and discs)."""
    if isinstance(obs, Cylinder):
        dx = np.maximum(np.abs(cx - obs.center[0]) - half, 0.0)
        dy = np.maximum(np.abs(cy - obs.center[1]) - half, 0.0)
        return dx * dx + dy * dy < (obs.radius + inflate) ** 2
    c, s = abs(math.cos(obs.yaw)), abs(math.sin(obs.yaw))
    hx, hy = obs.size[0] / 2.0 + inflate, obs.size[1] / 2.0 + inflate
    dx, dy = cx - obs.center[0], cy - obs.center[1]
    cos_y, sin_y = math.cos(obs.yaw), math.sin(obs.yaw)
    du = np.abs(dx * cos_y + dy * sin_y)
    dv = np.abs(-dx * sin_y + dy * cos_y)
    cell_proj = half * (c + s)
    eps = 1e-9  # cells that merely share an edge with the obstacle stay free
    return ((du < hx + cell_proj - eps) & (dv < hy + cell_proj - eps)
            & (np.abs(dx) < half + hx * c + hy * s - eps) & (np.abs(dy) < half + hx * s + hy * c - eps))


def _footprint_aabb(obs: Obstacle, grow: float) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of the obstacle footprint grown by ``grow``."""
    if isinstance(obs, Cylinder):
        r = obs.radius + grow
        return obs.center[0] - r, obs.center[1] - r, obs.center[0] + r, obs.center[1] + r
    c, s = abs(math.cos(obs.yaw)), abs(math.sin(obs.yaw))
    hx, hy = obs.size[0] / 2.0, obs.size[1] / 2.0
    ex, ey = hx * c + hy * s + grow, hx * s + hy * c + grow
    return obs.center[0] - ex, obs.center[1] - ey, obs.center[0] + ex, obs.center[1] + ey


def _occupancy(obstacles: Iterable[Obstacle], lo: np.ndarray, hi: np.ndarray, resolution: float, z: float,
               inflate: float) -> np.ndarray:
    """Boolean (ny, nx) grid of the cells over [lo, hi] that touch an obstacle cut by the plane
    at ``z``; each obstacle is tested only over the window of cells its grown footprint spans."""
    nx, ny = (int(math.ceil(v)) for v in (hi - lo) / resolution)
    if nx * ny > 64_000_000:
        raise ValueError(f"grid of {nx} x {ny} cells is too large; raise the resolution")
    half = resolution / 2.0
    cx = lo[0] + (np.arange(nx) + 0.5) * resolution
    cy = lo[1] + (np.arange(ny) + 0.5) * resolution
    occ = np.zeros((ny, nx), dtype=bool)
    for obs in obstacles:
        z0, z1 = obs.z_range
        if not z0 <= z <= z1:
            continue
        x0, y0, x1, y1 = _footprint_aabb(obs, inflate + resolution)
        i0, i1 = max(int(math.floor((x0 - lo[0]) / resolution)), 0), min(int(math.ceil((x1 - lo[0]) / resolution)), nx)
        j0, j1 = max(int(math.floor((y0 - lo[1]) / resolution)), 0), min(int(math.ceil((y1 - lo[1]) / resolution)), ny)
        if i0 >= i1 or j0 >= j1:
            continue
        occ[j0:j1, i0:i1] |= _cells_touching(obs, cx[None, i0:i1], cy[j0:j1, None], half, inflate)
    return occ


def route_problem(obstacles: Iterable[Obstacle], start: Sequence[float], goal: Sequence[float],
                  bounds: tuple[Sequence[float], Sequence[float]], altitude: float, clearance: float, *,
                  require_turns: bool = False, resolution: float = 0.25) -> str:
    """Why no route joins ``start`` to ``goal`` (x, y) inside ``bounds`` at ``altitude`` keeping
    ``clearance`` from every obstacle ("" when one does).  A cell is free when no point of it
    lies within ``clearance`` of an obstacle (footprints grown by ``clearance``, boxes with
    square corners: stricter than the planner's centre-to-centre inflation, so a route found
    here is one the planner has too); routes join free cells 8-connected.  With
    ``require_turns`` a free straight line counts as a problem (the route must turn)."""
    from scipy import ndimage

    lo, hi = np.asarray(bounds[0], dtype=float), np.asarray(bounds[1], dtype=float)
    free = ~_occupancy(obstacles, lo, hi, resolution, float(altitude), float(clearance))
    ny, nx = free.shape

    def cell(p: Sequence[float]) -> tuple[int, int] | None:
        ix, iy = (int(math.floor((float(p[k]) - lo[k]) / resolution)) for k in (0, 1))
        return (iy, ix) if 0 <= ix < nx and 0 <= iy < ny else None

    cs, cg = cell(start), cell(goal)
    for label, c, p in (("start", cs, start), ("goal", cg, goal)):
        if c is None:
            return f"{label} {tuple(p)} lies outside the bounds"
        if not free[c]:
            return f"{label} {tuple(p)} is within {clearance:g} m of an obstacle"
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    if labels[cs] != labels[cg]:
        return f"no route {clearance:g} m clear of every obstacle"
    if require_turns:
        n = int(math.dist(start[:2], goal[:2]) / (resolution / 2.0)) + 2
        pts = np.linspace(np.asarray(start[:2], float), np.asarray(goal[:2], float), n)
        ix = np.clip(np.floor((pts[:, 0] - lo[0]) / resolution).astype(int), 0, nx - 1)
        iy = np.clip(np.floor((pts[:, 1] - lo[1]) / resolution).astype(int), 0, ny - 1)
        if free[iy, ix].all():
            return "the straight line from start to goal is free (no turns)"
    return ""


def rasterize(world: World, resolution: float, *, altitude: float | None = None,
              bounds: tuple[Sequence[float], Sequence[float]] | None = None, inflate: float = 0.0,
              include_popup: bool = False, extra: Iterable[Obstacle] = ()) -> OccupancyGrid2D:
    """Rasterise the obstacles cut by the horizontal plane at ``altitude`` (default: the
    mission altitude) into a 2-D grid.

    A cell is occupied when its square touches an obstacle footprint grown by ``inflate``
    metres (so thin walls are never lost between cell centres).  ``bounds`` defaults to the
    world's bounds; ``include_popup`` adds the pop-up obstacle at its default position.
    """
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be a finite number > 0, got {resolution!r}")
    if not math.isfinite(inflate) or inflate < 0:
        raise ValueError(f"inflate must be finite and >= 0, got {inflate!r}")
    z = world.mission_altitude if altitude is None else float(altitude)
    if not math.isfinite(z):
        raise ValueError(f"altitude must be finite, got {altitude!r}")
    lo, hi = (world.bounds_min, world.bounds_max) if bounds is None else bounds
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if lo_a.shape != (2,) or hi_a.shape != (2,) or np.any(hi_a <= lo_a) or not np.all(np.isfinite([lo_a, hi_a])):
        raise ValueError(f"bounds must be ((xmin, ymin), (xmax, ymax)) with max > min, got {bounds!r}")
    obstacles = list(world.obstacles) + list(extra)
    if include_popup and world.popup is not None:
        obstacles.append(world.popup.obstacle)
    occ = _occupancy(obstacles, lo_a, hi_a, float(resolution), z, inflate)
    return OccupancyGrid2D(occupied=occ, origin=(float(lo_a[0]), float(lo_a[1])), resolution=float(resolution))


def hidden_obstacles(world: World, body: tuple[float, float], scan_z: float, margin: float = 0.2) -> list[str]:
    """Names of the obstacles (the pop-up's included) that a vehicle whose body spans heights
    ``body`` (bottom, top; m) could strike while a 2-D lidar scanning at ``scan_z`` misses them:
    one that reaches within ``margin`` of the body's span but not ``margin`` past the scan plane
    on both sides.  A world without any is one a 2-D lidar can fly: everything is either seen
    or flown over.  The margin stands for the scan plane's tilt (2 degrees move it 0.1 m at 3 m)."""
    obstacles = list(world.obstacles) + ([world.popup.obstacle] if world.popup is not None else [])
    out = []
    for obs in obstacles:
        z0, z1 = obs.z_range
        strikes = z1 > body[0] - margin and z0 < body[1] + margin
        seen = z0 <= scan_z - margin and z1 >= scan_z + margin
        if strikes and not seen:
            out.append(obs.name)
    return out


def moved_obstacle(obs: Obstacle, xy: Sequence[float], yaw: float | None = None) -> Obstacle:
    """A copy of ``obs`` with its footprint centred on ``xy`` (and optionally re-yawed)."""
    if isinstance(obs, Cylinder):
        return replace(obs, center=(float(xy[0]), float(xy[1])))
    return replace(obs, center=(float(xy[0]), float(xy[1]), obs.center[2]), yaw=obs.yaw if yaw is None else yaw)


def clearance(world: World, position: Sequence[float], extra: Iterable[Obstacle] = ()) -> float:
    """Horizontal distance (m) from ``position`` (x, y, z) to the nearest obstacle footprint
    whose vertical extent covers z (0 inside one; ``inf`` with no such obstacle)."""
    p = np.asarray(position, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"position must be a finite (3,) point, got {position!r}")
    fp = world.footprints
    cover = fp.covering(float(p[2]))
    best = float(fp.distances(p[:2])[cover].min()) if cover.any() else math.inf
    pt = p[:2].reshape(1, 2)
    for obs in extra:
        z0, z1 = obs.z_range
        if z0 <= p[2] <= z1:
            best = min(best, float(_footprint_distance(obs, pt)[0]))
    return best
