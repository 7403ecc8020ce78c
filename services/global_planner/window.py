"""The planning window: the part of the map a plan is made on, at a resolution that fits a budget.

Pure numpy, arrays in and arrays out.  The map comes as a :class:`MapSource`: anything that
cuts a dense window out of itself (the service shell hands over its sparse
:class:`zenav.occupancy.MapCopy`; a dense array is wrapped in :class:`DenseMap`), so a plan reads
only the cells of its window and never a dense copy of a map that grew to hundreds of metres.
:class:`~.core.GlobalPlannerCore` decides the rest.

* **Extent** (:func:`window_bounds`): the bounding box of the vehicle, the goal and the path
  being flown (so the straight corridor between start and goal, and any detour in flight), plus a
  margin.  Map cells inside it are copied, everything else is unknown (-1): a goal hundreds of
  metres beyond what the lidar has seen is planned towards through unknown space.
* **Resolution** (:func:`choose_factor`): the map's, or the smallest integer multiple of it that
  keeps the window within a cell budget (a 500 m route plans at 0.1-0.5 m, a 20 m one at the
  map's 0.05 m).  Coarse cells lie on a world-fixed lattice (multiples of the planning
  resolution from the map frame's origin), so a window that moves with the vehicle keeps every
  cell where it was: a path does not turn "blocked" because the grid shifted under it.
* **Downsampling** (:func:`downsample_max`): a coarse cell takes the maximum of its map cells,
  i.e. occupied wins, then known (free) wins over unknown: a block is unknown only when none of
  it has been seen.
* **Inflation** (:func:`inflation_at`): metres, as configured, and grown by sqrt(2) times the
  coarsening, so every point of a free coarse cell keeps at least the clearance a free map cell
  guarantees (a free map cell's centre is > R from every obstacle cell centre; a coarse cell is
  bigger and its obstacle may sit anywhere in its block).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (ENU metres)

#: a window may exceed its cell budget by this factor at the coarsest resolution; beyond, it is
#: refused (start and goal too far apart for one window)
OVER_BUDGET = 8


class MapSource(Protocol):
    """A map the planner cuts windows from: int8 cells (-1 unknown, 0..100 occupancy percent) on a
    lattice of ``resolution`` anchored at the world origin."""

    @property
    def resolution(self) -> float: ...

    def window(self, x0: float, y0: float, x1: float, y1: float,
               resolution: float | None = None) -> tuple[np.ndarray, tuple[float, float]]:
        """Dense cells covering ``[x0, x1) x [y0, y1)`` (corners snapped outwards to the lattice of
        ``resolution``, an integer multiple of the map's; a coarse cell is the maximum of its
        cells), unknown outside the map, and the world (x, y) of cell [0, 0]'s outer corner."""
        ...


@dataclass(frozen=True)
class DenseMap:
    """A dense grid as a :class:`MapSource`: ``cells`` int8 [row = y, col = x], ``origin`` the
    outer corner of cell [0, 0] (on the lattice of ``resolution``)."""

    cells: np.ndarray
    origin: tuple[float, float]
    resolution: float

    def window(self, x0: float, y0: float, x1: float, y1: float,
               resolution: float | None = None) -> tuple[np.ndarray, tuple[float, float]]:
        f = 1 if resolution is None else int(round(resolution / self.resolution))
        if f < 1:
            raise ValueError(f"window: resolution {resolution} is finer than the map's {self.resolution}")
        step = f * self.resolution
        kx0, ky0 = math.floor(x0 / step + 1e-9), math.floor(y0 / step + 1e-9)
        kx1, ky1 = max(kx0 + 1, math.ceil(x1 / step - 1e-9)), max(ky0 + 1, math.ceil(y1 / step - 1e-9))
        return _extract(self.cells, self.origin, self.resolution, f, kx0, ky0, kx1, ky1), (kx0 * step, ky0 * step)


@dataclass(frozen=True)
class Window:
    """A planning grid cut from the map: ``cells`` int8 (-1 unknown, 0..100), ``origin`` (outer
    corner of cell (0, 0)), ``resolution`` = ``factor`` x ``map_resolution``."""

    cells: np.ndarray
    origin: tuple[float, float]
    resolution: float
    factor: int
    map_resolution: float

    @property
    def bounds(self) -> Bounds:
        h, w = self.cells.shape
        ox, oy = self.origin
        return (ox, oy, ox + w * self.resolution, oy + h * self.resolution)

    def covers(self, xy: tuple[float, float], margin_m: float = 0.0) -> bool:
        """Whether ``xy`` lies inside the window, at least ``margin_m`` from its edge."""
        x0, y0, x1, y1 = self.bounds
        x, y = xy
        return x0 + margin_m <= x <= x1 - margin_m and y0 + margin_m <= y <= y1 - margin_m

    def same_lattice(self, other: Window | None) -> bool:
        """Whether both windows have the same cells where they overlap (same resolution)."""
        return other is not None and other.factor == self.factor and other.map_resolution == self.map_resolution


def inflation_at(radius_m: float, resolution: float, map_resolution: float) -> float:
    """Inflation radius to use at ``resolution`` so that the clearance of a map-resolution plan
    holds: ``radius_m + sqrt(2) (resolution - map_resolution)``.

    A point p of a free coarse cell (centre c) and an obstacle point z (in a map cell whose
    centre o lies in a coarse block with centre b): |p - z| >= |c - b| - |p - c| - |o - b| - |z - o|
    > R' - (P/sqrt2 + (P - r)/sqrt2 + r/sqrt2) = R' - sqrt2 P; at the map's resolution r the same
    bound reads R - sqrt2 r; equal for R' = R + sqrt2 (P - r).
    """
    return float(radius_m) + math.sqrt(2.0) * max(0.0, float(resolution) - float(map_resolution))


def window_bounds(points: np.ndarray, margin_m: float) -> Bounds:
    """Bounding box of (N, 2) points (vehicle, goal, path vertices) grown by ``margin_m``."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def cells_at(bounds: Bounds, resolution: float) -> int:
    """Cells of a window over ``bounds`` at ``resolution`` (lattice-aligned, so up to one more
    cell per side)."""
    x0, y0, x1, y1 = bounds
    nx = math.ceil(x1 / resolution - 1e-9) - math.floor(x0 / resolution + 1e-9)
    ny = math.ceil(y1 / resolution - 1e-9) - math.floor(y0 / resolution + 1e-9)
    return int(max(nx, 1) * max(ny, 1))


def choose_factor(bounds: Bounds, map_resolution: float, max_cells: int, max_resolution_m: float,
                  previous: int | None = None) -> int | None:
    """Planning resolution as a multiple of the map's: the smallest factor whose window fits
    ``max_cells``, at most ``max_resolution_m`` (then over budget, up to :data:`OVER_BUDGET` x;
    None beyond: too large for one window).

    With ``previous`` (the factor of the window in use) the choice has hysteresis: it coarsens as
    soon as the budget is exceeded but refines only once the finer window fits 80 % of it, so a
    window near a budget boundary does not flip between resolutions (and paths between grids).
    """
    f_max = max(1, int(math.floor(max_resolution_m / map_resolution + 1e-9)))

    def fits(f: int, budget: float) -> bool:
        return cells_at(bounds, f * map_resolution) <= budget

    f = 1
    while f < f_max and not fits(f, max_cells):
        f += 1
    if not fits(f, max_cells * OVER_BUDGET):
        return None
    if previous is not None and f < previous <= f_max and fits(previous, max_cells):
        finer = next((g for g in range(f, previous) if fits(g, 0.8 * max_cells)), previous)
        f = finer
    return f


def downsample_max(cells: np.ndarray, factor: int) -> np.ndarray:
    """Block maximum of an int8 grid whose shape is a multiple of ``factor``: occupied wins, then
    known, then unknown (-1 only where the whole block is unknown)."""
    if factor == 1:
        return cells
    h, w = cells.shape
    return cells.reshape(h // factor, factor, w // factor, factor).max(axis=(1, 3))


def build_window(source: MapSource, bounds: Bounds, factor: int,
                 pad_cells: int = 0) -> tuple[Window, np.ndarray]:
    """The window over ``bounds`` at ``factor`` x the map's resolution, cut from ``source``.

    Returns the window and its cells with ``pad_cells`` more on every side (the caller's distance
    transform then sees obstacles just beyond the window's edge).  Only the part of the map inside
    is read (and downsampled); the rest is unknown.
    """
    res = float(source.resolution)
    f = int(factor)
    step = f * res
    x0, y0, x1, y1 = bounds
    # the window in coarse lattice indices (coarse cell k covers map-lattice cells k f .. k f + f - 1)
    kx0, ky0 = math.floor(x0 / step + 1e-9), math.floor(y0 / step + 1e-9)
    kx1, ky1 = max(kx0 + 1, math.ceil(x1 / step - 1e-9)), max(ky0 + 1, math.ceil(y1 / step - 1e-9))
    p = int(pad_cells)
    padded, _ = source.window((kx0 - p) * step, (ky0 - p) * step, (kx1 + p) * step, (ky1 + p) * step,
                              resolution=step)
    want = (ky1 - ky0 + 2 * p, kx1 - kx0 + 2 * p)
    if padded.shape != want:
        raise ValueError(f"map source cut {padded.shape} cells for a {want} window")
    inner = padded[p:padded.shape[0] - p, p:padded.shape[1] - p]
    return Window(inner, (kx0 * step, ky0 * step), step, f, res), padded


def _extract(cells: np.ndarray, origin: tuple[float, float], res: float, f: int,
             kx0: int, ky0: int, kx1: int, ky1: int) -> np.ndarray:
    """Coarse lattice cells [ky0, ky1) x [kx0, kx1) of the map (block maximum; unknown outside)."""
    out = np.full((ky1 - ky0, kx1 - kx0), -1, dtype=np.int8)
    # the map on the lattice: its cell (0, 0) is lattice cell (mx0, my0)
    mx0, my0 = int(round(origin[0] / res)), int(round(origin[1] / res))
    mh, mw = cells.shape
    # lattice cells of the map inside the window, widened to whole coarse blocks
    gx0, gx1 = max(kx0 * f, mx0), min(kx1 * f, mx0 + mw)
    gy0, gy1 = max(ky0 * f, my0), min(ky1 * f, my0 + mh)
    if gx0 < gx1 and gy0 < gy1:
        bx0, bx1 = (gx0 // f) * f, -(-gx1 // f) * f
        by0, by1 = (gy0 // f) * f, -(-gy1 // f) * f
        block = np.full((by1 - by0, bx1 - bx0), -1, dtype=np.int8)
        block[gy0 - by0:gy1 - by0, gx0 - bx0:gx1 - bx0] = cells[gy0 - my0:gy1 - my0, gx0 - mx0:gx1 - mx0]
        small = downsample_max(block, f)
        r0, c0 = by0 // f - ky0, bx0 // f - kx0
        out[r0:r0 + small.shape[0], c0:c0 + small.shape[1]] = small
    return out


def obstacle_clearance(source: MapSource, xy: tuple[float, float], radius_m: float,
                       occupied_threshold: int, unknown_is_obstacle: bool) -> float:
    """Distance (m) from the centre of the map cell holding ``xy`` to the nearest obstacle cell
    centre, if within ``radius_m`` (else inf): the map-resolution test of "is this point inside
    a known obstacle or its inflation", as :class:`~.problem.ValidityChecker` applies it at the
    map's resolution.  Outside the map is unknown.  Reads only the cells around ``xy``."""
    res = float(source.resolution)
    c = math.floor(xy[0] / res + 1e-9)
    r = math.floor(xy[1] / res + 1e-9)
    n = int(math.ceil(radius_m / res)) + 1
    patch, _ = source.window((c - n) * res, (r - n) * res, (c + n + 1) * res, (r + n + 1) * res)
    obstacle = patch >= occupied_threshold
    if unknown_is_obstacle:
        obstacle |= patch < 0
    rows, cols = np.nonzero(obstacle)
    if len(rows) == 0:
        return math.inf
    d = float(np.min(np.hypot(rows - n, cols - n))) * res
    return d if d <= radius_m else math.inf
