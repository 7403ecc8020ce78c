"""Keeping a copy of the mapper's grid from ``map/grid``: full grids and dirty-tile deltas.

The mapper publishes :class:`~zenav.messages.GridDelta` on change (tiles of grid ``seq`` that
differ from grid ``base_seq``) and answers queries on the same key with the full
:class:`~zenav.messages.Grid`.  A receiver (global planner, ground station) keeps a
:class:`MapCopy`: deltas that continue its sequence are applied exactly (growth and origin
shifts included); a gap (lost delta, restarted mapper, late join) makes :meth:`MapCopy.apply`
return False, and the receiver queries the full grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zenav import messages as msg


def embed(old: np.ndarray, old_origin: tuple[int, int], shape: tuple[int, int],
          origin: tuple[int, int]) -> np.ndarray:
    """``old`` (int8 [row, col], origin in cells) placed into the frame ``(shape, origin)``;
    cells it does not cover are unknown (-1)."""
    out = np.full(shape, -1, dtype=np.int8)
    ox = int(old_origin[0]) - int(origin[0])       # column of old[:, 0] in the new frame
    oy = int(old_origin[1]) - int(origin[1])
    ny, nx = old.shape
    r0, r1 = max(0, oy), min(shape[0], oy + ny)
    c0, c1 = max(0, ox), min(shape[1], ox + nx)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = old[r0 - oy:r1 - oy, c0 - ox:c1 - ox]
    return out


def origin_cells(origin_m: tuple[float, float], resolution: float) -> tuple[int, int]:
    return (int(round(origin_m[0] / resolution)), int(round(origin_m[1] / resolution)))


@dataclass
class MapCopy:
    cells: np.ndarray | None = None      # int8 [row = y, col = x]
    origin: tuple[float, float] = (0.0, 0.0)
    resolution: float = 0.0
    seq: int | None = None
    applied: int = 0
    gaps: int = 0

    @property
    def ready(self) -> bool:
        return self.cells is not None

    def set_full(self, g: msg.Grid) -> None:
        self.cells = np.array(g.cells, dtype=np.int8)       # own copy: decoded arrays are views
        self.origin, self.resolution, self.seq = tuple(g.origin), float(g.resolution), g.seq

    def apply(self, d: msg.GridDelta) -> bool:
        """Apply a delta; False (nothing changed) when it does not continue this copy."""
        if self.cells is None or self.seq is None or d.base_seq != self.seq \
                or abs(d.resolution - self.resolution) > 1e-9:
            self.gaps += 1
            return False
        shape = (int(d.shape[0]), int(d.shape[1]))
        out = embed(self.cells, origin_cells(self.origin, self.resolution), shape,
                    origin_cells(d.origin, d.resolution))
        t = d.tile
        for ix, iy, cells in d.tiles:
            out[iy * t:iy * t + cells.shape[0], ix * t:ix * t + cells.shape[1]] = cells
        self.cells, self.origin, self.seq = out, tuple(d.origin), d.seq
        self.applied += 1
        return True

    def changed_bounds(self, d: msg.GridDelta) -> tuple[float, float, float, float] | None:
        """World-frame (xmin, ymin, xmax, ymax) covered by a delta's tiles (None: no tiles)."""
        if not d.tiles:
            return None
        t, r = d.tile, d.resolution
        xs = [ix * t for ix, _, _ in d.tiles] + [ix * t + c.shape[1] for ix, _, c in d.tiles]
        ys = [iy * t for _, iy, _ in d.tiles] + [iy * t + c.shape[0] for _, iy, c in d.tiles]
        ox, oy = d.origin
        return (ox + min(xs) * r, oy + min(ys) * r, ox + max(xs) * r, oy + max(ys) * r)

    def to_message(self) -> msg.Grid:
        assert self.cells is not None and self.seq is not None
        return msg.Grid(seq=self.seq, resolution=self.resolution, origin=self.origin, cells=self.cells)
