"""The occupancy map as the ground sees it: a full ``Grid`` plus ``GridDelta``s (pure core).

Semantics (same as the mapper's): a delta applies to grid ``base_seq``; the old grid is placed
into the new frame (``shape`` at ``origin``; the origin stays a whole number of cells), cells it
did not cover become unknown (-1), then the delta's tiles overwrite their cells.  A delta whose
``base_seq`` is not the grid held is a gap: it is not applied and :attr:`MapState.needs_full`
asks the caller to fetch the full grid (query on ``map/grid``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenav import messages as m


@dataclass(frozen=True)
class Frame:
    resolution: float
    origin: tuple[float, float]
    shape: tuple[int, int]    # (rows, cols)


def _cells(origin_m: float, res: float) -> int:
    return int(round(origin_m / res))


def embed(old: np.ndarray, old_frame: Frame, frame: Frame) -> np.ndarray:
    """``old`` placed into ``frame``; -1 where it has no data.  Resolutions must match."""
    out = np.full(frame.shape, -1, dtype=np.int8)
    if abs(old_frame.resolution - frame.resolution) > 1e-9 * frame.resolution:
        return out   # a resolution change: nothing of the old grid carries over
    res = frame.resolution
    dc = _cells(old_frame.origin[0], res) - _cells(frame.origin[0], res)
    dr = _cells(old_frame.origin[1], res) - _cells(frame.origin[1], res)
    ny, nx = old.shape
    r0, r1 = max(0, dr), min(frame.shape[0], dr + ny)
    c0, c1 = max(0, dc), min(frame.shape[1], dc + nx)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = old[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return out


class MapState:
    """The latest occupancy grid of one vehicle."""

    def __init__(self) -> None:
        self.cells: np.ndarray | None = None
        self.frame: Frame | None = None
        self.seq: int | None = None
        self.needs_full = True
        self.gaps = 0

    def set_full(self, grid: m.Grid) -> None:
        self.cells = np.array(grid.cells, dtype=np.int8, copy=True)
        self.frame = Frame(grid.resolution, (grid.origin[0], grid.origin[1]),
                           (int(grid.cells.shape[0]), int(grid.cells.shape[1])))
        self.seq = grid.seq
        self.needs_full = False

    def apply(self, d: m.GridDelta) -> bool:
        """Apply a delta; False (and ``needs_full``) when it does not follow the grid held.

        A delta with ``base_seq == 0`` from nothing is accepted as the first map (the
        mapper's first delta carries every tile with data)."""
        if self.seq is not None and d.seq <= self.seq:
            return False  # old or duplicate (a recovered sample): nothing new
        if self.seq is None and d.base_seq != 0:
            self.needs_full = True
            self.gaps += 1
            return False
        if self.seq is not None and d.base_seq != self.seq:
            self.needs_full = True
            self.gaps += 1
            return False
        frame = Frame(d.resolution, (d.origin[0], d.origin[1]), (int(d.shape[0]), int(d.shape[1])))
        if self.cells is None or self.frame is None:
            out = np.full(frame.shape, -1, dtype=np.int8)
        elif self.frame == frame:
            out = self.cells
        else:
            out = embed(self.cells, self.frame, frame)
        for ix, iy, tile in d.tiles:
            r0, c0 = iy * d.tile, ix * d.tile
            out[r0:r0 + tile.shape[0], c0:c0 + tile.shape[1]] = tile
        self.cells, self.frame, self.seq = out, frame, d.seq
        self.needs_full = False
        return True

    def grid(self) -> m.Grid | None:
        if self.cells is None or self.frame is None:
            return None
        return m.Grid(seq=int(self.seq or 0), resolution=self.frame.resolution,
                      origin=self.frame.origin, cells=self.cells)

    def extent(self) -> tuple[float, float, float, float] | None:
        """(xmin, xmax, ymin, ymax) in metres, for plotting."""
        if self.frame is None:
            return None
        (ox, oy), res, (h, w) = self.frame.origin, self.frame.resolution, self.frame.shape
        return ox, ox + w * res, oy, oy + h * res
