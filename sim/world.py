"""Simulation worlds: file format, loader with validation, and 2-D rasterisation.

A world is a TOML (or JSON) file describing one scenario in the ENU world frame
(x east, y north, z up; metres, radians).  Obstacles are boxes, vertical cylinders and
walls (a wall is a thin box given by its two end points); a ``[forest]`` table adds
seeded random cylinders; a ``[popup]`` table describes an obstacle that is absent at
start and appears later (:meth:`zenav.sim.simulator.Simulator.spawn_popup`).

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
from pathlib import Path
from typing import Any

import numpy as np

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"
BUILTIN_WORLDS: tuple[str, ...] = ("paper-truck", "paper-room", "forest", "popup", "corridor")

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
    pt = np.asarray(xy, dtype=float).reshape(1, 2)
    out = []
    for obs in world.obstacles:
        if z is not None and not (obs.z_range[0] <= z <= obs.z_range[1]):
            continue
        if _footprint_distance(obs, pt)[0] <= clearance:
            out.append(obs)
    return out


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
    nx, ny = (int(math.ceil(v)) for v in (hi_a - lo_a) / resolution)
    if nx * ny > 64_000_000:
        raise ValueError(f"grid of {nx} x {ny} cells is too large; raise the resolution")
    half = resolution / 2.0
    cx = (lo_a[0] + (np.arange(nx) + 0.5) * resolution)[None, :]
    cy = (lo_a[1] + (np.arange(ny) + 0.5) * resolution)[:, None]
    occ = np.zeros((ny, nx), dtype=bool)
    obstacles = list(world.obstacles) + list(extra)
    if include_popup and world.popup is not None:
        obstacles.append(world.popup.obstacle)
    for obs in obstacles:
        z0, z1 = obs.z_range
        if z0 <= z <= z1:
            occ |= _cells_touching(obs, cx, cy, half, inflate)
    return OccupancyGrid2D(occupied=occ, origin=(float(lo_a[0]), float(lo_a[1])), resolution=float(resolution))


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
    best = math.inf
    pt = p[:2].reshape(1, 2)
    for obs in (*world.obstacles, *extra):
        z0, z1 = obs.z_range
        if z0 <= p[2] <= z1:
            best = min(best, float(_footprint_distance(obs, pt)[0]))
    return best
