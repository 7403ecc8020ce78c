"""Dirty-tile deltas between two int8 occupancy grids (pure core, no Zenoh).

A grid here is an int8 array ``[iy, ix]`` (-1 unknown, 0..100) with an integer origin
``(cx, cy)`` in cells (``origin_m = origin_cells * resolution``, see
:class:`zenav.services.mapper.grid.OccupancyGrid`).  Tiles are aligned to the *new* grid's
array (tile ``(ty, tx)`` covers rows ``ty*T .. ty*T+T`` and columns ``tx*T ..``, clipped at
the edges).  :func:`diff_tiles` lists the tiles of the new grid that differ from the old
grid placed into the new frame (cells the old grid did not cover count as unknown);
:func:`apply_delta` rebuilds the new grid exactly from the old one and the delta, growth
and origin shifts included.  Tile payloads are zlib-compressed for the link.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from zenav.gridsync import embed  # one definition for the mapper and every map receiver


@dataclass(frozen=True)
class Tile:
    """One changed tile: position in tiles of the new grid, and its cells (zlib int8)."""

    ty: int
    tx: int
    rows: int
    cols: int
    data: bytes

    def cells(self) -> np.ndarray:
        """The tile's int8 cells, shape (rows, cols)."""
        raw = zlib.decompress(self.data)
        if len(raw) != self.rows * self.cols:
            raise ValueError(f"tile ({self.ty}, {self.tx}): {len(raw)} bytes for "
                             f"{self.rows}x{self.cols} cells")
        return np.frombuffer(raw, dtype=np.int8).reshape(self.rows, self.cols)


@dataclass(frozen=True)
class GridDelta:
    """Everything needed to turn the old grid into the new one."""

    shape: tuple[int, int]          # new (ny, nx)
    origin_cells: tuple[int, int]   # new origin, cells
    tile: int                       # tile side, cells
    tiles: tuple[Tile, ...]

    @property
    def nbytes(self) -> int:
        """Compressed payload size (bytes)."""
        return sum(len(t.data) for t in self.tiles)


def _check_grid(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype != np.int8 or arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D int8 array, got {arr.dtype} {arr.shape}")
    return arr


def diff_tiles(old: np.ndarray | None, old_origin: tuple[int, int] | None,
               new: np.ndarray, new_origin: tuple[int, int], tile: int = 64,
               level: int = 6) -> GridDelta:
    """Delta from ``old`` (None: nothing known, all tiles with data are sent) to ``new``."""
    new = _check_grid(new, "new")
    if tile < 1:
        raise ValueError("tile must be >= 1")
    shape = (int(new.shape[0]), int(new.shape[1]))
    origin = (int(new_origin[0]), int(new_origin[1]))
    if old is None or old_origin is None:
        base = np.full(shape, -1, dtype=np.int8)
    else:
        base = embed(old, old_origin, shape, origin)
    changed = new != base
    tiles: list[Tile] = []
    for ty in range(0, -(-shape[0] // tile)):
        for tx in range(0, -(-shape[1] // tile)):
            sl = (slice(ty * tile, (ty + 1) * tile), slice(tx * tile, (tx + 1) * tile))
            if changed[sl].any():
                block = np.ascontiguousarray(new[sl])
                tiles.append(Tile(ty, tx, block.shape[0], block.shape[1],
                                  zlib.compress(block.tobytes(), level)))
    return GridDelta(shape, origin, int(tile), tuple(tiles))


def apply_delta(old: np.ndarray | None, old_origin: tuple[int, int] | None,
                delta: GridDelta) -> np.ndarray:
    """The new grid rebuilt from the old one and ``delta`` (exact)."""
    shape = delta.shape
    if old is None or old_origin is None:
        out = np.full(shape, -1, dtype=np.int8)
    else:
        out = embed(old, old_origin, shape, delta.origin_cells)
    T = delta.tile
    for t in delta.tiles:
        r0, c0 = t.ty * T, t.tx * T
        if not (0 <= r0 < shape[0] and 0 <= c0 < shape[1]):
            raise ValueError(f"tile ({t.ty}, {t.tx}) outside a {shape} grid")
        cells = t.cells()
        if cells.shape != out[r0:r0 + T, c0:c0 + T].shape:
            raise ValueError(f"tile ({t.ty}, {t.tx}) has shape {cells.shape}")
        out[r0:r0 + t.rows, c0:c0 + t.cols] = cells
    return out


class DeltaTracker:
    """What a publisher needs: remembers the grid last sent and returns the next delta.

    ``delta(grid, origin_cells)`` gives the :class:`GridDelta` from the last grid sent to
    this one (the full grid the first time or after :meth:`reset`), or None when nothing
    changed; the grid is then taken as sent.
    """

    def __init__(self, tile: int = 64) -> None:
        if tile < 1:
            raise ValueError("tile must be >= 1")
        self.tile = int(tile)
        self._last: np.ndarray | None = None
        self._origin: tuple[int, int] | None = None

    def reset(self) -> None:
        """Forget what was sent (a subscriber asked for the full grid, or rejoined)."""
        self._last = None
        self._origin = None

    def delta(self, grid: np.ndarray, origin_cells: tuple[int, int]) -> GridDelta | None:
        g = _check_grid(grid, "grid")
        origin = (int(origin_cells[0]), int(origin_cells[1]))
        d = diff_tiles(self._last, self._origin, g, origin, self.tile)
        unchanged = (self._last is not None and not d.tiles and g.shape == self._last.shape
                     and origin == self._origin)
        self._last = g.copy()
        self._origin = origin
        return None if unchanged else d
