"""Sparse tiled log-odds occupancy grids for Hector-style SLAM (pure core, no Zenoh).

Conventions
-----------
* World frame ENU, metres.  Cell ``(cx, cy)`` (integers, any sign) covers
  ``[cx * res, (cx + 1) * res) x [cy * res, (cy + 1) * res)``: the cell lattice is anchored at
  the world origin, so a cell never moves, whatever the map grows to.
* Storage is **sparse**: square tiles of ``tile x tile`` cells (a power of two, by default
  ``SlamConfig.grow_chunk``) on a lattice anchored at the world origin too: tile ``(tx, ty)``
  holds cells ``tx * tile .. tx * tile + tile - 1`` (and the same in y), always the same
  world square.
  A tile is allocated the first time a ray passes through it, so memory follows the area
  actually seen (a straight 500 m flight allocates a strip of tiles, not a square).
* Layout: a small dense ``int32`` **index** over the tiles' bounding box (``-1``: no tile;
  grown with a margin when the map reaches its edge, only the index is ever copied) and a
  **pool** ``(capacity, tile, tile)`` of float32 log-odds that grows by doubling; per tile
  also its coordinates, a ``uint8`` per-cell mark (one update per scan) and the stamp of the
  scan that last touched it (what the publisher diffs against).
* A log-odds value of exactly 0 means "never observed" (exported as -1); a cell of no tile
  reads 0, i.e. unknown, exactly like an unobserved cell.
* Interpolation (Kohlbrecher et al. 2011, Eq. 4-6) samples cell *centres*; a point is
  "inside" the map (has something to match against) when its four neighbouring centres lie
  within the bounding box of the allocated tiles, Hector's convention for the edge of a dense
  map.  Inside, unknown cells read probability 0.5.
* The *dense view* (:attr:`OccupancyGrid.logodds`, :meth:`~OccupancyGrid.to_int8`,
  :attr:`~OccupancyGrid.origin`, :attr:`~OccupancyGrid.shape`) is that bounding box as one
  array ``[iy, ix]`` (row 0 south); it is assembled on demand (persistence of old files,
  exports, tests), never used by the SLAM itself.

The heavy loops (ray tracing, interpolation, int8 conversion) are numba kernels with a
plain-array interface (index, pool, geometry scalars); the classes manage growth.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from zenav.services.mapper.settings import GridParams, SlamConfig
from zenav.services.mapper.settings import logodds as logodds  # re-exported: it moved with GridParams

DEFAULT_TILE = SlamConfig.grow_chunk

# geometry vector of a grid, shared by every kernel (int64): tile shift, index origin and
# size (tiles), bounding box of allocated tiles (cells, upper bounds exclusive)
G_SHIFT, G_T0X, G_T0Y, G_NTX, G_NTY, G_X0, G_Y0, G_X1, G_Y1 = range(9)
_NO_BOX = np.iinfo(np.int64).max


# --------------------------------------------------------------------------- kernels


@nb.njit(cache=True, inline="always")
def _prob(l: float) -> float:
    return 1.0 - 1.0 / (1.0 + math.exp(l))


@nb.njit(cache=True, inline="always")
def _lo_at(index: np.ndarray, pool: np.ndarray, shift: int, t0x: int, t0y: int, ntx: int,
           i: int, j: int) -> float:
    """Log-odds of global cell (i, j), which must lie in the index (0 where no tile).
    ``index`` and ``pool`` are the flat (1-D) views of :meth:`OccupancyGrid.kernel_args`."""
    s = index[((j >> shift) - t0y) * ntx + ((i >> shift) - t0x)]
    if s < 0:
        return np.float32(0.0)
    m = (1 << shift) - 1
    return pool[(s << (2 * shift)) + ((j & m) << shift) + (i & m)]


@nb.njit(cache=True, inline="always")
def _corners(index: np.ndarray, pool: np.ndarray, shift: int, t0x: int, t0y: int, ntx: int,
             i: int, j: int) -> tuple[float, float, float, float]:
    """Log-odds of cells (i, j), (i+1, j), (i, j+1), (i+1, j+1): one index lookup when the
    2 x 2 block lies in one tile (63 / 64 of the time in each direction).  float32 like the
    pool, so the probabilities are computed as the dense grid's were (exp in float32)."""
    m = (1 << shift) - 1
    li = i & m
    lj = j & m
    if li < m and lj < m:
        s = index[((j >> shift) - t0y) * ntx + ((i >> shift) - t0x)]
        if s < 0:
            z = np.float32(0.0)
            return z, z, z, z
        b = (s << (2 * shift)) + (lj << shift) + li
        t = 1 << shift
        return pool[b], pool[b + 1], pool[b + t], pool[b + t + 1]
    return (_lo_at(index, pool, shift, t0x, t0y, ntx, i, j),
            _lo_at(index, pool, shift, t0x, t0y, ntx, i + 1, j),
            _lo_at(index, pool, shift, t0x, t0y, ntx, i, j + 1),
            _lo_at(index, pool, shift, t0x, t0y, ntx, i + 1, j + 1))


@nb.njit(cache=True, inline="always")
def interp_point(index: np.ndarray, pool: np.ndarray, shift: int, t0x: int, t0y: int,
                 ntx: int, x0: int, y0: int, x1: int, y1: int, inv: float,
                 wx: float, wy: float) -> tuple[float, float, float, bool]:
    """Bilinear probability ``M`` and world gradient at (wx, wy) over cell centres.

    ``index, pool`` (flat), ``shift, t0x, t0y, ntx``: the tile layout; ``x0, y0, x1, y1``:
    bounding box of the allocated tiles in cells (upper bounds exclusive).  Returns
    ``(M, dM/dx, dM/dy, inside)``; outside that box everything is 0 (Hector's convention:
    nothing to match against there); unknown cells read 0.5.
    """
    u = wx * inv - 0.5 - x0                   # relative to the box: >= 0 inside, int() floors
    v = wy * inv - 0.5 - y0
    if not (u >= 0.0 and v >= 0.0 and u < x1 - x0 - 1 and v < y1 - y0 - 1):
        return 0.0, 0.0, 0.0, False
    iu = int(u)
    iv = int(v)
    fu = u - iu
    fv = v - iv
    l00, l10, l01, l11 = _corners(index, pool, shift, t0x, t0y, ntx, iu + x0, iv + y0)
    p00 = _prob(l00)
    p10 = _prob(l10)
    p01 = _prob(l01)
    p11 = _prob(l11)
    m = fv * (fu * p11 + (1.0 - fu) * p01) + (1.0 - fv) * (fu * p10 + (1.0 - fu) * p00)
    dmx = (fv * (p11 - p01) + (1.0 - fv) * (p10 - p00)) * inv
    dmy = (fu * (p11 - p10) + (1.0 - fu) * (p01 - p00)) * inv
    return m, dmx, dmy, True


@nb.njit(cache=True)
def interpolate_kernel(index: np.ndarray, pool: np.ndarray, geo: np.ndarray, res: float,
                       pts: np.ndarray, out: np.ndarray) -> None:
    """Vectorised :func:`interp_point`: ``out`` (N, 3) gets ``M, dM/dx, dM/dy`` at
    world points ``pts`` (N, 2)."""
    inv = 1.0 / res
    sh, t0x, t0y, ntx = geo[G_SHIFT], geo[G_T0X], geo[G_T0Y], geo[G_NTX]
    x0, y0, x1, y1 = geo[G_X0], geo[G_Y0], geo[G_X1], geo[G_Y1]
    for k in range(pts.shape[0]):
        m, dx, dy, _ = interp_point(index, pool, sh, t0x, t0y, ntx, x0, y0, x1, y1, inv,
                                    pts[k, 0], pts[k, 1])
        out[k, 0] = m
        out[k, 1] = dx
        out[k, 2] = dy


@nb.njit(cache=True)
def _slot(index: np.ndarray, pool: np.ndarray, marks: np.ndarray, tstamp: np.ndarray,
          txy: np.ndarray, geo: np.ndarray, used: np.ndarray, stamp: int,
          tx: int, ty: int) -> int:
    """The pool slot of tile (tx, ty), allocated (zeroed, bounding box grown) if new; its
    marks are reset the first time a scan touches it.  Flat ``index, pool, marks``."""
    k = (ty - geo[G_T0Y]) * geo[G_NTX] + (tx - geo[G_T0X])
    s = index[k]
    n = 1 << (2 * geo[G_SHIFT])
    if s < 0:
        s = used[0]
        used[0] = s + 1
        index[k] = s
        pool[s * n:(s + 1) * n] = 0.0
        txy[s, 0] = tx
        txy[s, 1] = ty
        t = 1 << geo[G_SHIFT]
        if geo[G_X0] == _NO_BOX:
            geo[G_X0] = tx * t
            geo[G_Y0] = ty * t
            geo[G_X1] = tx * t + t
            geo[G_Y1] = ty * t + t
        else:
            geo[G_X0] = min(geo[G_X0], tx * t)
            geo[G_Y0] = min(geo[G_Y0], ty * t)
            geo[G_X1] = max(geo[G_X1], tx * t + t)
            geo[G_Y1] = max(geo[G_Y1], ty * t + t)
        tstamp[s] = -1
    if tstamp[s] != stamp:
        marks[s * n:(s + 1) * n] = 0
        tstamp[s] = stamp
    return s


@nb.njit(cache=True, nogil=True)     # nogil: the mapper redraws a map on a thread of its own
def update_kernel(index: np.ndarray, pool: np.ndarray, marks: np.ndarray, tstamp: np.ndarray,
                  txy: np.ndarray, geo: np.ndarray, used: np.ndarray, stamp: int, res: float,
                  sx: float, sy: float, ends: np.ndarray, hit: np.ndarray,
                  l_free: float, l_occ: float, l_min: float, l_max: float,
                  weak_from: int) -> int:
    """Ray-trace one scan into the tiles (Bresenham over global cells, Hector's rules).

    Every cell gets at most one update per scan: a free mark (1) may be upgraded to a hit
    (2), which undoes the free update first; a hit is never downgraded by a later ray.
    ``hit[k]`` False means a free-space-only ray.  Rays ``k >= weak_from`` are no-return
    rays: weak evidence (a dark or glancing wall, glass, a dropout also read "nothing"), so
    they clear only cells that do not lean occupied (log-odds <= 0) and never erase a wall.  Tiles are allocated as rays
    pass; the caller guarantees that the index covers the scan's bounding box and that the
    pool has room for every tile it may need.  ``index, pool, marks`` are flat views.
    Returns the number of cells changed.
    """
    inv = 1.0 / res
    sh = geo[G_SHIFT]
    sh2 = 2 * sh
    msk = (1 << sh) - 1
    changed = 0
    x0 = int(math.floor(sx * inv))
    y0 = int(math.floor(sy * inv))
    for k in range(ends.shape[0]):
        x1 = int(math.floor(ends[k, 0] * inv))
        y1 = int(math.floor(ends[k, 1] * inv))
        dx = abs(x1 - x0)
        dy = -abs(y1 - y0)
        stx = 1 if x0 < x1 else -1
        sty = 1 if y0 < y1 else -1
        err = dx + dy
        x = x0
        y = y0
        ctx = (x >> sh) + 1           # no tile yet: force a lookup on the first cell
        cty = y >> sh
        base = 0
        weak = k >= weak_from
        while not (x == x1 and y == y1):
            if (x >> sh) != ctx or (y >> sh) != cty:
                ctx = x >> sh
                cty = y >> sh
                base = _slot(index, pool, marks, tstamp, txy, geo, used, stamp, ctx, cty) << sh2
            c = base + ((y & msk) << sh) + (x & msk)
            if marks[c] == 0 and not (weak and pool[c] > 0.0):
                marks[c] = 1
                v = pool[c] + l_free
                pool[c] = l_min if v < l_min else v
                changed += 1
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += stx
            if e2 <= dx:
                err += dx
                y += sty
        if (x1 >> sh) != ctx or (y1 >> sh) != cty:
            base = _slot(index, pool, marks, tstamp, txy, geo, used, stamp,
                         x1 >> sh, y1 >> sh) << sh2
        c = base + ((y1 & msk) << sh) + (x1 & msk)
        mk = marks[c]
        if hit[k]:
            if mk < 2:
                if mk == 1:
                    pool[c] -= l_free
                marks[c] = 2
                v = pool[c] + l_occ
                pool[c] = l_max if v > l_max else v
                changed += 1
        elif mk == 0 and not (weak and pool[c] > 0.0):
            marks[c] = 1
            v = pool[c] + l_free
            pool[c] = l_min if v < l_min else v
            changed += 1
    return changed


@nb.njit(cache=True, nogil=True)
def plan_kernel(ends: np.ndarray, sx: float, sy: float, inv: float, index: np.ndarray,
                geo: np.ndarray) -> tuple[int, int, int, int, int, int]:
    """Tile bounding box ``(lo_x, lo_y, hi_x, hi_y)`` of a scan's end points and sensor (as
    :func:`update_kernel` computes cells), an upper bound of the tiles its rays cross, and
    the unallocated index entries in that box grown by one tile (-1 if it leaves the index)."""
    sh = geo[G_SHIFT]
    tx0 = int(math.floor(sx * inv)) >> sh
    ty0 = int(math.floor(sy * inv)) >> sh
    lo_x = hi_x = tx0
    lo_y = hi_y = ty0
    along = 1
    for k in range(ends.shape[0]):
        tx = int(math.floor(ends[k, 0] * inv)) >> sh
        ty = int(math.floor(ends[k, 1] * inv)) >> sh
        lo_x = min(lo_x, tx)
        hi_x = max(hi_x, tx)
        lo_y = min(lo_y, ty)
        hi_y = max(hi_y, ty)
        along += abs(tx - tx0) + abs(ty - ty0) + 1
    t0x, t0y, ntx, nty = geo[G_T0X], geo[G_T0Y], geo[G_NTX], geo[G_NTY]
    if lo_x - 1 < t0x or lo_y - 1 < t0y or hi_x + 1 >= t0x + ntx or hi_y + 1 >= t0y + nty:
        return lo_x, lo_y, hi_x, hi_y, along, -1
    free = 0
    for ty in range(lo_y - 1, hi_y + 2):
        for tx in range(lo_x - 1, hi_x + 2):
            if index[ty - t0y, tx - t0x] < 0:
                free += 1
    return lo_x, lo_y, hi_x, hi_y, along, free


@nb.njit(cache=True)
def int8_kernel(pool: np.ndarray, slots: np.ndarray, out: np.ndarray) -> None:
    """``out[k]`` = int8 cells of tile ``slots[k]``: -1 unknown (log-odds 0), else the
    occupancy probability in percent, rounded (zenav / ROS convention)."""
    t = pool.shape[1]
    for k in range(slots.shape[0]):
        s = slots[k]
        for r in range(t):
            for c in range(t):
                lv = pool[s, r, c]
                if lv == 0.0:
                    out[k, r, c] = -1
                else:
                    out[k, r, c] = np.int8(np.rint(100.0 * _prob(lv)))


# --------------------------------------------------------------------------- grid


class GridLimitError(ValueError):
    """The map would grow beyond its memory limit (a diverged pose or a wild reading)."""


class OccupancyGrid:
    """One sparse log-odds occupancy grid (float32 tiles) that grows wherever rays go.

    ``tile`` (power of two, cells) is the tile side; ``max_bytes`` bounds the memory of
    its tiles and index (None: no limit of its own; :class:`MultiResGrid` checks the whole
    pyramid).  ``size_m`` / ``center`` only pre-size the tile index (no tile is allocated
    before a ray passes).
    """

    def __init__(self, resolution: float, size_m: float = 20.0,
                 center: tuple[float, float] = (0.0, 0.0),
                 params: GridParams | None = None, tile: int = DEFAULT_TILE,
                 max_bytes: int | None = None) -> None:
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be > 0, got {resolution}")
        if not (math.isfinite(size_m) and size_m > 0):
            raise ValueError(f"size_m must be > 0, got {size_m}")
        tile = int(tile)
        if tile < 2 or tile & (tile - 1) or tile > 1024:
            raise ValueError(f"tile must be a power of two in 2..1024, got {tile}")
        if not all(math.isfinite(float(c)) for c in center):
            raise ValueError("center must be finite")
        self.resolution = float(resolution)
        self.params = params or GridParams()
        self.tile = tile
        self.shift = tile.bit_length() - 1
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        span = self.resolution * tile
        n = max(1, int(math.ceil(size_m / span)))
        t0x = int(math.floor(center[0] / span)) - n // 2
        t0y = int(math.floor(center[1] / span)) - n // 2
        self._geo = np.array([self.shift, t0x, t0y, n, n, _NO_BOX, _NO_BOX, _NO_BOX, _NO_BOX],
                             dtype=np.int64)
        self._index = np.full((n, n), -1, dtype=np.int32)
        self._used = np.zeros(1, dtype=np.int64)
        self._alloc(16)
        self._stamp = 0

    def _alloc(self, cap: int) -> None:
        t = self.tile
        self._pool = np.zeros((cap, t, t), dtype=np.float32)
        self._marks = np.zeros((cap, t, t), dtype=np.uint8)
        self._tstamp = np.full(cap, -1, dtype=np.int64)
        self._txy = np.zeros((cap, 2), dtype=np.int64)

    # ---- sizes
    @property
    def n_tiles(self) -> int:
        """Allocated tiles."""
        return int(self._used[0])

    @property
    def tile_bytes(self) -> int:
        """Memory of one tile: log-odds, marks, coordinates, stamp."""
        return self.tile * self.tile * 5 + 24

    @property
    def nbytes(self) -> int:
        """Memory of the allocated tiles plus the index (bytes)."""
        return self.n_tiles * self.tile_bytes + self._index.nbytes

    @property
    def capacity(self) -> int:
        return int(self._pool.shape[0])

    @property
    def stamp(self) -> int:
        """Number of scans ray-traced so far (tiles touched by scan k carry stamp k)."""
        return self._stamp

    # ---- geometry of the dense view (bounding box of the allocated tiles)
    def _box(self) -> tuple[int, int, int, int]:
        g = self._geo
        if g[G_X0] == _NO_BOX:
            return 0, 0, 0, 0
        return int(g[G_X0]), int(g[G_Y0]), int(g[G_X1]), int(g[G_Y1])

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` of the dense view ((0, 0) before the first tile)."""
        x0, y0, x1, y1 = self._box()
        return y1 - y0, x1 - x0

    @property
    def origin_cells(self) -> tuple[int, int]:
        """Origin of the dense view as integer cell offset from the world origin."""
        x0, y0, _, _ = self._box()
        return x0, y0

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of the outer corner of the dense view's cell [0, 0]."""
        x0, y0 = self.origin_cells
        return float(x0 * self.resolution), float(y0 * self.resolution)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Cell indices ``(ix, iy)`` of world points (N, 2) in the dense view; may lie outside."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.floor(pts / self.resolution).astype(np.int64) - np.array(self.origin_cells)

    def cell_center(self, ix: np.ndarray | int, iy: np.ndarray | int) -> np.ndarray:
        """World (x, y) of dense-view cell centres."""
        ox, oy = self.origin
        return np.stack([ox + (np.asarray(ix) + 0.5) * self.resolution,
                         oy + (np.asarray(iy) + 0.5) * self.resolution], axis=-1)

    # ---- tiles
    def tile_coords(self) -> np.ndarray:
        """(N, 2) int64 ``(tx, ty)`` of the allocated tiles, in slot order."""
        return self._txy[:self.n_tiles].copy()

    def tile_logodds(self) -> np.ndarray:
        """(N, tile, tile) float32 log-odds of the allocated tiles (a view: do not write)."""
        return self._pool[:self.n_tiles]

    def touched_since(self, stamp: int) -> np.ndarray:
        """Slots of the tiles that a scan after ``stamp`` touched (int64)."""
        return np.flatnonzero(self._tstamp[:self.n_tiles] > stamp)

    def int8_tiles(self, slots: np.ndarray) -> np.ndarray:
        """(k, tile, tile) int8 cells of the given slots (-1 unknown, 0..100)."""
        sl = np.ascontiguousarray(slots, dtype=np.int64)
        out = np.empty((len(sl), self.tile, self.tile), dtype=np.int8)
        if len(sl):
            if sl.min() < 0 or sl.max() >= self.n_tiles:
                raise IndexError("slot out of range")
            int8_kernel(self._pool, sl, out)
        return out

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(index, pool, geo)`` for the kernels: flat views of the tile index and the
        pool and the geometry vector (``G_*``); read-only use, valid until the next update."""
        return self._index.reshape(-1), self._pool.reshape(-1), self._geo

    # ---- growth
    def _index_growth(self, lo_x: int, lo_y: int, hi_x: int, hi_y: int
                      ) -> tuple[int, int, int, int] | None:
        """New index (t0x, t0y, ntx, nty) covering tiles lo..hi (inclusive), None if covered."""
        g = self._geo
        t0x, t0y, ntx, nty = int(g[G_T0X]), int(g[G_T0Y]), int(g[G_NTX]), int(g[G_NTY])
        if lo_x >= t0x and lo_y >= t0y and hi_x < t0x + ntx and hi_y < t0y + nty:
            return None
        mx, my = max(4, ntx // 4), max(4, nty // 4)          # amortised: grow with a margin
        nx0 = min(t0x, lo_x - mx) if lo_x < t0x else t0x
        ny0 = min(t0y, lo_y - my) if lo_y < t0y else t0y
        nx1 = max(t0x + ntx, hi_x + 1 + mx) if hi_x >= t0x + ntx else t0x + ntx
        ny1 = max(t0y + nty, hi_y + 1 + my) if hi_y >= t0y + nty else t0y + nty
        return nx0, ny0, nx1 - nx0, ny1 - ny0

    def _grow_index(self, new: tuple[int, int, int, int]) -> None:
        nx0, ny0, ntx, nty = new
        g = self._geo
        idx = np.full((nty, ntx), -1, dtype=np.int32)
        r, c = int(g[G_T0Y]) - ny0, int(g[G_T0X]) - nx0
        idx[r:r + int(g[G_NTY]), c:c + int(g[G_NTX])] = self._index
        self._index = idx
        g[G_T0X], g[G_T0Y], g[G_NTX], g[G_NTY] = nx0, ny0, ntx, nty

    def plan(self, sensor: np.ndarray, ends: np.ndarray
             ) -> tuple[int, int, tuple[int, int, int, int] | None]:
        """What ray-tracing ``ends`` (N, 2) from ``sensor`` (2,) may need, without changing
        anything: ``(new tiles at most, new index bytes, new index geometry or None)``.  The
        tiles are found with the ray tracer's own arithmetic, and the index is made to cover
        one tile more on every side."""
        lo_x, lo_y, hi_x, hi_y, along, free = plan_kernel(
            ends, float(sensor[0]), float(sensor[1]), 1.0 / self.resolution, self._index,
            self._geo)
        lo_x, lo_y, hi_x, hi_y = lo_x - 1, lo_y - 1, hi_x + 1, hi_y + 1
        grow = self._index_growth(lo_x, lo_y, hi_x, hi_y)
        if grow is None:
            box, extra = free, 0
        else:
            box = (hi_x - lo_x + 1) * (hi_y - lo_y + 1)
            extra = (grow[2] * grow[3] - self._index.size) * 4
        return min(box, along), extra, grow

    def _reserve(self, n_new: int) -> None:
        need = self.n_tiles + n_new
        cap = self.capacity
        if need <= cap:
            return
        new_cap = max(need, 2 * cap)
        old = (self._pool, self._marks, self._tstamp, self._txy)
        self._alloc(new_cap)
        n = self.n_tiles
        self._pool[:n] = old[0][:n]
        self._marks[:n] = old[1][:n]
        self._tstamp[:n] = old[2][:n]
        self._txy[:n] = old[3][:n]

    # ---- update and lookup
    def _check_scan(self, sensor_xy: tuple[float, float], ends: np.ndarray,
                    hit: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1, 2)
        h = (np.ones(len(e), dtype=np.bool_) if hit is None
             else np.ascontiguousarray(hit, dtype=np.bool_))
        if h.shape != (len(e),):
            raise ValueError("hit must have one flag per end point")
        s = np.asarray(sensor_xy, dtype=np.float64).reshape(2)
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(s))):
            raise ValueError("update: non-finite coordinates")
        return s, e, h

    def update(self, sensor_xy: tuple[float, float], ends: np.ndarray,
               hit: np.ndarray | None = None, weak_from: int | None = None) -> int:
        """Ray-trace one scan: free cells from ``sensor_xy`` to each end point (N, 2,
        world), the end cell marked occupied where ``hit`` (default all); rays from index
        ``weak_from`` on are no-return rays (see :func:`update_kernel`).  Allocates the
        tiles the rays pass through.  Raises :class:`GridLimitError` (nothing changed) when
        that could pass :attr:`max_bytes`.  Returns the number of cells changed."""
        s, e, h = self._check_scan(sensor_xy, ends, hit)
        if len(e) == 0:
            return 0
        plan = self.plan(s, e)
        if self.max_bytes is not None:
            need = self.nbytes + plan[0] * self.tile_bytes + plan[1]
            if need > self.max_bytes:
                raise GridLimitError(f"{need} bytes of map would exceed the limit of "
                                     f"{self.max_bytes}")
        return self._trace(s, e, h, plan, len(e) if weak_from is None else int(weak_from))

    def _trace(self, s: np.ndarray, e: np.ndarray, h: np.ndarray,
               plan: tuple[int, int, tuple[int, int, int, int] | None], weak_from: int) -> int:
        if plan[2] is not None:
            self._grow_index(plan[2])
        self._reserve(plan[0])
        self._stamp += 1
        p = self.params
        return int(update_kernel(self._index.reshape(-1), self._pool.reshape(-1),
                                 self._marks.reshape(-1), self._tstamp, self._txy,
                                 self._geo, self._used, self._stamp, self.resolution,
                                 float(s[0]), float(s[1]), e, h,
                                 p.l_free, p.l_occ, p.l_min, p.l_max, weak_from))

    def interpolate(self, pts: np.ndarray) -> np.ndarray:
        """(N, 3) array of occupancy probability M and gradient (dM/dx, dM/dy) at world
        points (N, 2), bilinear over cell centres (Kohlbrecher et al. 2011, Eq. 4-6)."""
        p = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
        out = np.empty((len(p), 3), dtype=np.float64)
        interpolate_kernel(*self.kernel_args(), self.resolution, p, out)
        return out

    def logodds_at(self, xy: np.ndarray) -> np.ndarray:
        """Log-odds of the cells containing world points (N, 2) (0 where unknown)."""
        c = np.floor(np.asarray(xy, dtype=np.float64).reshape(-1, 2) / self.resolution
                     ).astype(np.int64)
        g = self._geo
        tx = (c[:, 0] >> self.shift) - g[G_T0X]
        ty = (c[:, 1] >> self.shift) - g[G_T0Y]
        ok = (tx >= 0) & (ty >= 0) & (tx < g[G_NTX]) & (ty < g[G_NTY])
        out = np.zeros(len(c), dtype=np.float32)
        slot = np.full(len(c), -1, dtype=np.int64)
        slot[ok] = self._index[ty[ok], tx[ok]]
        has = slot >= 0
        m = self.tile - 1
        out[has] = self._pool[slot[has], c[has, 1] & m, c[has, 0] & m]
        return out

    @property
    def logodds(self) -> np.ndarray:
        """Dense float32 log-odds of the bounding box of the allocated tiles ``[iy, ix]``
        (a new array each time; writing to it does not change the grid)."""
        ny, nx = self.shape
        out = np.zeros((ny, nx), dtype=np.float32)
        n = self.n_tiles
        if n:
            t = self.tile
            x0, y0 = self.origin_cells
            blocks = out.reshape(ny // t, t, nx // t, t).transpose(0, 2, 1, 3)
            txy = self._txy[:n]
            blocks[txy[:, 1] - y0 // t, txy[:, 0] - x0 // t] = self._pool[:n]
        return out

    def to_int8(self) -> np.ndarray:
        """Dense view in the zenav convention: -1 unknown, 0..100 percent; ``[iy, ix]``."""
        ny, nx = self.shape
        out = np.full((ny, nx), -1, dtype=np.int8)
        n = self.n_tiles
        if n:
            t = self.tile
            x0, y0 = self.origin_cells
            blocks = out.reshape(ny // t, t, nx // t, t).transpose(0, 2, 1, 3)
            txy = self._txy[:n]
            blocks[txy[:, 1] - y0 // t, txy[:, 0] - x0 // t] = self.int8_tiles(np.arange(n))
        return out

    # ---- construction from stored data
    @classmethod
    def from_tiles(cls, coords: np.ndarray, tiles: np.ndarray, resolution: float,
                   params: GridParams | None = None, max_bytes: int | None = None
                   ) -> OccupancyGrid:
        """A grid holding ``tiles`` (N, T, T) log-odds at tile coordinates ``coords`` (N, 2)."""
        c = np.asarray(coords, dtype=np.int64).reshape(-1, 2)
        a = np.asarray(tiles, dtype=np.float32)
        if a.ndim != 3 or a.shape[0] != len(c) or a.shape[1] != a.shape[2]:
            raise ValueError(f"tiles must be (N, T, T) for {len(c)} coordinates, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("tile log-odds hold non-finite values")
        if len(np.unique(c, axis=0)) != len(c):
            raise ValueError("duplicate tile coordinates")
        g = cls(resolution, size_m=resolution * a.shape[1], params=params, tile=a.shape[1],
                max_bytes=max_bytes)
        if len(c):
            g._grow_index(g._index_growth(int(c[:, 0].min()), int(c[:, 1].min()),
                                          int(c[:, 0].max()), int(c[:, 1].max()))
                          or (int(g._geo[G_T0X]), int(g._geo[G_T0Y]),
                              int(g._geo[G_NTX]), int(g._geo[G_NTY])))
            g._reserve(len(c))
            n = len(c)
            g._pool[:n] = a
            g._txy[:n] = c
            g._used[0] = n
            geo = g._geo
            g._index[c[:, 1] - geo[G_T0Y], c[:, 0] - geo[G_T0X]] = np.arange(n, dtype=np.int32)
            t = g.tile
            geo[G_X0], geo[G_Y0] = c[:, 0].min() * t, c[:, 1].min() * t
            geo[G_X1], geo[G_Y1] = (c[:, 0].max() + 1) * t, (c[:, 1].max() + 1) * t
        return g

    @classmethod
    def from_array(cls, logodds_arr: np.ndarray, resolution: float,
                   origin_cells: tuple[int, int], params: GridParams | None = None,
                   tile: int = DEFAULT_TILE, max_bytes: int | None = None) -> OccupancyGrid:
        """A grid from a dense log-odds array ``[iy, ix]`` whose cell [0, 0] is global cell
        ``origin_cells`` (old state files, tests); all-zero tiles are not allocated."""
        a = np.asarray(logodds_arr, dtype=np.float32)
        if a.ndim != 2:
            raise ValueError(f"log-odds array must be 2-D, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("log-odds array holds non-finite values")
        t = int(tile)
        ox, oy = int(origin_cells[0]), int(origin_cells[1])
        # pad to whole tiles of the world lattice
        px0, py0 = ox - (ox // t) * t, oy - (oy // t) * t
        ny, nx = a.shape
        nbx, nby = -(-(px0 + nx) // t), -(-(py0 + ny) // t)
        big = np.zeros((nby * t, nbx * t), dtype=np.float32)
        big[py0:py0 + ny, px0:px0 + nx] = a
        blocks = big.reshape(nby, t, nbx, t).transpose(0, 2, 1, 3)
        by, bx = np.nonzero(np.any(blocks != 0.0, axis=(2, 3)))
        coords = np.column_stack([bx + ox // t, by + oy // t])
        return cls.from_tiles(coords, blocks[by, bx], resolution, params, max_bytes)


class MultiResGrid:
    """Hector's map pyramid: independent grids at ``finest * 2**k``, k = 0..levels-1.

    Every level is updated with the same scans (not down-sampled from the finest), so a
    coarse level is a smooth, wide basin for the first Gauss-Newton steps.  All levels use
    tiles of ``grow_chunk`` cells a side (so a coarse tile covers more ground); ``max_bytes``
    (None: no limit) bounds the memory of all levels' tiles and indexes together.
    """

    def __init__(self, levels: int = SlamConfig.levels, finest: float = SlamConfig.finest_resolution,
                 size_m: float = 20.0, center: tuple[float, float] = (0.0, 0.0),
                 params: GridParams | None = None, grow_chunk: int = DEFAULT_TILE,
                 max_bytes: int | None = None) -> None:
        if levels < 1:
            raise ValueError("levels must be >= 1")
        if max_bytes is not None and max_bytes <= 0:
            raise ValueError("max_bytes must be > 0")
        self.params = params or GridParams()
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self.levels: list[OccupancyGrid] = [
            OccupancyGrid(finest * 2 ** k, size_m, center, self.params, grow_chunk)
            for k in range(levels)
        ]

    def __len__(self) -> int:
        return len(self.levels)

    @property
    def finest(self) -> OccupancyGrid:
        return self.levels[0]

    @property
    def nbytes(self) -> int:
        """Memory of every level's tiles and index (bytes)."""
        return sum(g.nbytes for g in self.levels)

    def update(self, sensor_xy: tuple[float, float], ends: np.ndarray,
               hit: np.ndarray | None = None, weak_from: int | None = None) -> int:
        """Ray-trace a scan into every level (``weak_from`` as in
        :meth:`OccupancyGrid.update`); returns cells changed at the finest.

        The memory the scan may need at every level is checked first, so a
        :class:`GridLimitError` leaves every level untouched."""
        s, e, h = self.finest._check_scan(sensor_xy, ends, hit)
        if len(e) == 0:
            return 0
        plans = [g.plan(s, e) for g in self.levels]
        if self.max_bytes is not None and sum(
                g.nbytes + p[0] * g.tile_bytes + p[1] for g, p in zip(self.levels, plans)
        ) > self.max_bytes:
            need = self.nbytes + sum(p[0] * g.tile_bytes + p[1] for g, p in zip(self.levels, plans))
            raise GridLimitError(f"{need} bytes of map would exceed the limit of {self.max_bytes}")
        weak = len(e) if weak_from is None else int(weak_from)
        changed = [g._trace(s, e, h, p, weak) for g, p in zip(self.levels, plans)]
        return changed[0]
