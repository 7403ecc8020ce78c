"""Log-odds occupancy grids for Hector-style SLAM (pure core, no Zenoh).

Conventions
-----------
* World frame ENU, metres.  A grid covers ``nx * ny`` square cells of side ``resolution``;
  ``origin`` is the world (x, y) of the outer corner of cell ``[0, 0]``.  Arrays are indexed
  ``[iy, ix]`` (row = y), so row 0 is the southern edge.
* Cell ``(ix, iy)`` covers ``[origin + i * res, origin + (i + 1) * res)``; its value is sampled
  at the cell *centre* by the bilinear interpolation (Kohlbrecher et al. 2011, Eq. 4-6), so a
  wall is seen where it was hit, at every resolution, with no half-cell bias.
* ``origin / resolution`` stays an integer through growth (cells never move), which keeps the
  cell lattice aligned over time and across tiles (see :mod:`zenav.services.mapper.tiles`).
* A log-odds value of exactly 0 means "never observed" (exported as -1).

The heavy loops (ray tracing and interpolation) are numba kernels with a plain-array
interface; the classes only manage geometry and growth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

UNKNOWN_INT8 = np.int8(-1)


def logodds(p: float) -> float:
    """Log-odds ``ln(p / (1 - p))`` of a probability in (0, 1)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class GridParams:
    """Sensor model of the grid update, as probabilities (Hector's update factors).

    ``p_free`` / ``p_occ`` are the inverse sensor model for a traversed cell and an end
    point cell; the log-odds are clamped to ``[l_min, l_max]`` so a map stays able to
    forget moved obstacles.
    """

    p_free: float = 0.4
    p_occ: float = 0.9
    l_min: float = -4.0
    l_max: float = 4.0

    def __post_init__(self) -> None:
        if not (0.0 < self.p_free < 0.5 < self.p_occ < 1.0):
            raise ValueError("need 0 < p_free < 0.5 < p_occ < 1")
        if not self.l_min < 0.0 < self.l_max:
            raise ValueError("need l_min < 0 < l_max")

    @property
    def l_free(self) -> float:
        return logodds(self.p_free)

    @property
    def l_occ(self) -> float:
        return logodds(self.p_occ)


# --------------------------------------------------------------------------- kernels


@nb.njit(cache=True, inline="always")
def _prob(l: float) -> float:
    return 1.0 - 1.0 / (1.0 + math.exp(l))


@nb.njit(cache=True)
def interp_point(lo: np.ndarray, ox: float, oy: float, inv: float,
                 wx: float, wy: float) -> tuple[float, float, float, bool]:
    """Bilinear probability ``M`` and world gradient at (wx, wy) over cell centres.

    Returns ``(M, dM/dx, dM/dy, inside)``; outside the grid everything is 0 (Hector's
    convention: nothing to match against there); unknown cells read 0.5.
    """
    ny, nx = lo.shape
    u = (wx - ox) * inv - 0.5
    v = (wy - oy) * inv - 0.5
    if not (u >= 0.0 and v >= 0.0 and u < nx - 1 and v < ny - 1):
        return 0.0, 0.0, 0.0, False
    i = int(u)
    j = int(v)
    fu = u - i
    fv = v - j
    p00 = _prob(lo[j, i])
    p10 = _prob(lo[j, i + 1])
    p01 = _prob(lo[j + 1, i])
    p11 = _prob(lo[j + 1, i + 1])
    m = fv * (fu * p11 + (1.0 - fu) * p01) + (1.0 - fv) * (fu * p10 + (1.0 - fu) * p00)
    dmx = (fv * (p11 - p01) + (1.0 - fv) * (p10 - p00)) * inv
    dmy = (fu * (p11 - p10) + (1.0 - fu) * (p01 - p00)) * inv
    return m, dmx, dmy, True


@nb.njit(cache=True)
def interpolate_kernel(lo: np.ndarray, ox: float, oy: float, res: float,
                       pts: np.ndarray, out: np.ndarray) -> None:
    """Vectorised :func:`interp_point`: ``out`` (N, 3) gets ``M, dM/dx, dM/dy`` at
    world points ``pts`` (N, 2)."""
    inv = 1.0 / res
    for k in range(pts.shape[0]):
        m, dx, dy, _ = interp_point(lo, ox, oy, inv, pts[k, 0], pts[k, 1])
        out[k, 0] = m
        out[k, 1] = dx
        out[k, 2] = dy


@nb.njit(cache=True)
def update_kernel(lo: np.ndarray, mark: np.ndarray, stamp: int,
                  ox: float, oy: float, res: float,
                  sx: float, sy: float, ends: np.ndarray, hit: np.ndarray,
                  l_free: float, l_occ: float, l_min: float, l_max: float) -> int:
    """Ray-trace one scan into the log-odds grid ``lo`` (Bresenham, Hector's rules).

    Every cell gets at most one update per scan: a free mark (``mark == 2*stamp``) may be
    upgraded to a hit (``2*stamp+1``), which undoes the free update first; a hit is never
    downgraded by a later ray.  ``hit[k]`` False means a free-space-only ray (no return).
    Rays are clipped to the grid.  Returns the number of cells changed.
    """
    ny, nx = lo.shape
    inv = 1.0 / res
    mfree = 2 * stamp
    mocc = 2 * stamp + 1
    changed = 0
    x0 = int(math.floor((sx - ox) * inv))
    y0 = int(math.floor((sy - oy) * inv))
    for k in range(ends.shape[0]):
        x1 = int(math.floor((ends[k, 0] - ox) * inv))
        y1 = int(math.floor((ends[k, 1] - oy) * inv))
        dx = abs(x1 - x0)
        dy = -abs(y1 - y0)
        stx = 1 if x0 < x1 else -1
        sty = 1 if y0 < y1 else -1
        err = dx + dy
        x = x0
        y = y0
        while not (x == x1 and y == y1):
            if 0 <= x < nx and 0 <= y < ny and mark[y, x] < mfree:
                mark[y, x] = mfree
                v = lo[y, x] + l_free
                lo[y, x] = l_min if v < l_min else v
                changed += 1
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += stx
            if e2 <= dx:
                err += dx
                y += sty
        if 0 <= x1 < nx and 0 <= y1 < ny:
            if hit[k]:
                if mark[y1, x1] < mocc:
                    if mark[y1, x1] == mfree:
                        lo[y1, x1] -= l_free
                    mark[y1, x1] = mocc
                    v = lo[y1, x1] + l_occ
                    lo[y1, x1] = l_max if v > l_max else v
                    changed += 1
            elif mark[y1, x1] < mfree:
                mark[y1, x1] = mfree
                v = lo[y1, x1] + l_free
                lo[y1, x1] = l_min if v < l_min else v
                changed += 1
    return changed


# --------------------------------------------------------------------------- grid


class GridLimitError(ValueError):
    """The grid would grow beyond its cell limit (a diverged pose or a wild reading)."""


class OccupancyGrid:
    """One log-odds occupancy grid (float32) that grows to follow the vehicle.

    ``max_cells`` bounds growth (default 64 M cells: 400 x 400 m at 0.05 m).
    """

    def __init__(self, resolution: float, size_m: float = 20.0,
                 center: tuple[float, float] = (0.0, 0.0),
                 params: GridParams | None = None, grow_chunk: int = 64,
                 max_cells: int = 64_000_000) -> None:
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be > 0, got {resolution}")
        if not (math.isfinite(size_m) and size_m > 0):
            raise ValueError(f"size_m must be > 0, got {size_m}")
        if grow_chunk < 1:
            raise ValueError("grow_chunk must be >= 1")
        self.resolution = float(resolution)
        self.params = params or GridParams()
        self.grow_chunk = int(grow_chunk)
        self.max_cells = int(max_cells)
        n = max(2, int(math.ceil(size_m / resolution)))
        cx = int(round(center[0] / resolution)) - n // 2
        cy = int(round(center[1] / resolution)) - n // 2
        self._cell0 = np.array([cx, cy], dtype=np.int64)   # integer origin in cells
        self.logodds = np.zeros((n, n), dtype=np.float32)
        self._mark = np.zeros((n, n), dtype=np.int64)
        self._stamp = 0

    # ---- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``."""
        return self.logodds.shape  # type: ignore[return-value]

    @property
    def origin_cells(self) -> tuple[int, int]:
        """Origin as integer cell offset from the world origin."""
        return int(self._cell0[0]), int(self._cell0[1])

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of the outer corner of cell [0, 0]."""
        return (float(self._cell0[0] * self.resolution), float(self._cell0[1] * self.resolution))

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Integer cell indices ``(ix, iy)`` of world points (N, 2); may lie outside."""
        ox, oy = self.origin
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.floor((pts - (ox, oy)) / self.resolution).astype(np.int64)

    def cell_center(self, ix: np.ndarray | int, iy: np.ndarray | int) -> np.ndarray:
        """World (x, y) of cell centres."""
        ox, oy = self.origin
        return np.stack([ox + (np.asarray(ix) + 0.5) * self.resolution,
                         oy + (np.asarray(iy) + 0.5) * self.resolution], axis=-1)

    # ---- growth
    def ensure_contains(self, xy: np.ndarray, margin_m: float = 1.0,
                        max_cells: int | None = None) -> bool:
        """Grow (in ``grow_chunk`` steps, cells keep their place) so all points fit.

        Returns True when the grid grew.  Points must be finite.  Raises
        :class:`GridLimitError` (and leaves the grid as it was) when the grown grid
        would hold more than ``max_cells`` cells (None: :attr:`max_cells`).
        """
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if pts.size == 0:
            return False
        if not np.all(np.isfinite(pts)):
            raise ValueError("ensure_contains: non-finite point")
        m = int(math.ceil(margin_m / self.resolution)) + 1
        c = self.world_to_cell(pts)
        lo_c = c.min(axis=0) - m
        hi_c = c.max(axis=0) + m
        ny, nx = self.shape
        grow_lo = np.maximum(0, -lo_c)                          # cells to add at low side
        grow_hi = np.maximum(0, hi_c - np.array([nx - 1, ny - 1]))
        if not (grow_lo.any() or grow_hi.any()):
            return False
        ch = self.grow_chunk
        grow_lo = -(-grow_lo // ch) * ch
        grow_hi = -(-grow_hi // ch) * ch
        limit = self.max_cells if max_cells is None else max_cells
        new_cells = (nx + int(grow_lo[0] + grow_hi[0])) * (ny + int(grow_lo[1] + grow_hi[1]))
        if new_cells > limit:
            raise GridLimitError(f"growing to {new_cells} cells exceeds the limit {limit}")
        self._pad(int(grow_lo[0]), int(grow_hi[0]), int(grow_lo[1]), int(grow_hi[1]))
        return True

    def _pad(self, left: int, right: int, bottom: int, top: int) -> None:
        pad = ((bottom, top), (left, right))
        self.logodds = np.pad(self.logodds, pad)
        self._mark = np.pad(self._mark, pad)
        self._cell0 = self._cell0 - np.array([left, bottom], dtype=np.int64)

    # ---- update and lookup
    def update(self, sensor_xy: tuple[float, float], ends: np.ndarray,
               hit: np.ndarray | None = None) -> int:
        """Ray-trace one scan: free cells from ``sensor_xy`` to each end point (N, 2,
        world), the end cell marked occupied where ``hit`` (default all).  Grows the grid
        first.  Returns the number of cells changed."""
        ends = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1, 2)
        hit_a = (np.ones(len(ends), dtype=np.bool_) if hit is None
                 else np.ascontiguousarray(hit, dtype=np.bool_))
        if hit_a.shape != (len(ends),):
            raise ValueError("hit must have one flag per end point")
        s = np.asarray(sensor_xy, dtype=np.float64)
        if not (np.all(np.isfinite(ends)) and np.all(np.isfinite(s))):
            raise ValueError("update: non-finite coordinates")
        self.ensure_contains(np.vstack([ends, s[None, :]]), margin_m=2 * self.resolution)
        self._stamp += 1
        ox, oy = self.origin
        p = self.params
        return int(update_kernel(self.logodds, self._mark, self._stamp, ox, oy,
                                 self.resolution, float(s[0]), float(s[1]), ends, hit_a,
                                 p.l_free, p.l_occ, p.l_min, p.l_max))

    def interpolate(self, pts: np.ndarray) -> np.ndarray:
        """(N, 3) array of occupancy probability M and gradient (dM/dx, dM/dy) at world
        points (N, 2), bilinear over cell centres (Kohlbrecher et al. 2011, Eq. 4-6)."""
        p = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
        out = np.empty((len(p), 3), dtype=np.float64)
        ox, oy = self.origin
        interpolate_kernel(self.logodds, ox, oy, self.resolution, p, out)
        return out

    def probability(self) -> np.ndarray:
        """Occupancy probability per cell (float32, 0.5 where unknown)."""
        return (1.0 - 1.0 / (1.0 + np.exp(self.logodds))).astype(np.float32)

    def to_int8(self) -> np.ndarray:
        """zenav convention: -1 unknown, 0..100 percent occupied; ``[iy, ix]``."""
        out = np.rint(self.probability() * 100.0).astype(np.int8)
        out[self.logodds == 0.0] = UNKNOWN_INT8
        return out

    def reset_marks(self) -> None:
        """Drop the per-scan update bookkeeping (e.g. after loading a map)."""
        self._mark = np.zeros(self.shape, dtype=np.int64)
        self._stamp = 0

    @classmethod
    def from_array(cls, logodds_arr: np.ndarray, resolution: float,
                   origin_cells: tuple[int, int], params: GridParams | None = None,
                   grow_chunk: int = 64, max_cells: int = 64_000_000) -> OccupancyGrid:
        """Rebuild a grid from its log-odds array and integer origin (persistence)."""
        a = np.asarray(logodds_arr, dtype=np.float32)
        if a.ndim != 2 or min(a.shape) < 2:
            raise ValueError(f"log-odds array must be 2-D with >= 2 cells a side, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("log-odds array holds non-finite values")
        g = cls(resolution, size_m=2 * resolution, params=params, grow_chunk=grow_chunk,
                max_cells=max_cells)
        g.logodds = np.ascontiguousarray(a.copy())
        g._cell0 = np.array(origin_cells, dtype=np.int64)
        g.reset_marks()
        return g


class MultiResGrid:
    """Hector's map pyramid: independent grids at ``finest * 2**k``, k = 0..levels-1.

    Every level is updated with the same scans (not down-sampled from the finest), so a
    coarse level is a smooth, wide basin for the first Gauss-Newton steps.
    """

    def __init__(self, levels: int = 3, finest: float = 0.05, size_m: float = 20.0,
                 center: tuple[float, float] = (0.0, 0.0),
                 params: GridParams | None = None, grow_chunk: int = 64,
                 max_cells: int = 64_000_000) -> None:
        if levels < 1:
            raise ValueError("levels must be >= 1")
        self.params = params or GridParams()
        self.levels: list[OccupancyGrid] = [
            OccupancyGrid(finest * 2 ** k, size_m, center, self.params, grow_chunk, max_cells)
            for k in range(levels)
        ]

    def __len__(self) -> int:
        return len(self.levels)

    @property
    def finest(self) -> OccupancyGrid:
        return self.levels[0]

    def update(self, sensor_xy: tuple[float, float], ends: np.ndarray,
               hit: np.ndarray | None = None) -> int:
        """Ray-trace a scan into every level; returns cells changed at the finest.

        The finest level is grown first, so a :class:`GridLimitError` leaves every level
        untouched."""
        pts = np.vstack([np.asarray(ends, dtype=np.float64).reshape(-1, 2),
                         np.asarray(sensor_xy, dtype=np.float64).reshape(1, 2)])
        if np.all(np.isfinite(pts)):
            self.finest.ensure_contains(pts, margin_m=2 * self.finest.resolution)
        changed = [g.update(sensor_xy, ends, hit) for g in self.levels]
        return changed[0]
