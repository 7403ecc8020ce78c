"""The mapper's occupancy map as its receivers hold it (pure core, no Zenoh): one module for
the global planner, the ground station and the recorder's exports.

The map on the wire (``map/grid``, see :mod:`zenav.messages`)
-------------------------------------------------------------
* Sparse: square tiles of ``tile x tile`` int8 cells (-1 unknown, 0..100 occupancy percent,
  ``cells[row, col]`` with row 0 south) on a lattice anchored at the world origin: tile
  ``(ix, iy)`` covers ``[ix * S, (ix + 1) * S) x [iy * S, (iy + 1) * S)`` metres with
  ``S = tile * resolution``.  A tile never moves and the map has no frame that grows or
  shifts; a tile never received is unknown.
* :class:`~zenav.messages.GridDelta` (published on change): the tiles of map ``seq`` that
  differ from map ``base_seq`` of the same mapper run ``epoch``; ``base_seq`` 0 starts a run
  from an empty map.
* :class:`~zenav.messages.MapTiles` (the answer to a query on ``map/grid``): map ``seq`` as
  its known tiles, in ``parts`` samples of bounded size.  :func:`fetch_map` queries and
  :func:`assemble` keeps the newest complete answer.

:class:`MapCopy`
----------------
Deltas that continue the copy's sequence are applied exactly; a delta of a new run with
``base_seq`` 0 starts the copy afresh.  Anything else is a gap: :meth:`MapCopy.apply` returns
False, :attr:`MapCopy.needs_full` turns True and the receiver fetches the full map
(:func:`fetch_map` + :meth:`MapCopy.set_full`); deltas that arrived meanwhile are kept (a
few) and applied after the full map when they continue it.  An old or repeated delta is
ignored (False, not a gap).

What the global planner reads (dense views of a sparse map):

``cells`` / ``origin``
    int8 ``[row, col]`` of the bounding box of the known tiles and the world (x, y) of its
    cell [0, 0] corner; ``None`` / (0, 0) until :attr:`ready`.  Built on first access after
    a change and cached until the next one (a new array per change: an array handed out is
    never written to).  It costs the bounding box's cells: for large maps prefer
    :meth:`window`.
``window(x0, y0, x1, y1, resolution=None) -> (cells, origin)``
    a dense int8 window of the map covering ``[x0, x1) x [y0, y1)`` metres, its corners
    snapped outwards to the lattice of ``resolution`` (default: the map's own), unknown (-1)
    where nothing is known; ``origin`` is the world (x, y) of its cell [0, 0] corner.  A
    ``resolution`` that is k times the map's (an integer) downsamples conservatively: a
    coarse cell takes the largest of its k x k cells, so occupied wins over free and free
    over unknown.
``resolution``, ``ready``, ``seq``, ``applied``, ``gaps``, ``apply(delta) -> bool``,
``set_full(answer)``, ``changed_bounds(delta)``
    as described above; ``set_full`` takes the parts :func:`fetch_map` returns, one
    :class:`~zenav.messages.MapTiles` or a dense :class:`~zenav.messages.Grid`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from zenav import messages as msg

MAX_PENDING = 64
"""Deltas kept while a copy waits for its full map."""
MAX_WINDOW_CELLS = 1 << 30
"""A window of more cells is refused (a wrong unit, not a map)."""


def coarsen(cells: np.ndarray, k: int) -> np.ndarray:
    """int8 ``cells`` downsampled by ``k`` (padded with unknown): each output cell is the
    largest of its ``k x k`` input cells (occupied wins over free, free over unknown)."""
    a = np.asarray(cells, dtype=np.int8)
    if k <= 1:
        return a.copy()
    ny, nx = a.shape
    h, w = -(-ny // k), -(-nx // k)
    if (h * k, w * k) != a.shape:
        p = np.full((h * k, w * k), -1, dtype=np.int8)
        p[:ny, :nx] = a
        a = p
    return a.reshape(h, k, w, k).max(axis=(1, 3))


def tiles_of_dense(cells: np.ndarray, origin_cells: tuple[int, int], tile: int
                   ) -> dict[tuple[int, int], np.ndarray]:
    """A dense int8 grid cut into lattice tiles (all-unknown tiles left out)."""
    a = np.asarray(cells, dtype=np.int8)
    ox, oy = int(origin_cells[0]), int(origin_cells[1])
    px, py = ox - (ox // tile) * tile, oy - (oy // tile) * tile
    ny, nx = a.shape
    nbx, nby = -(-(px + nx) // tile), -(-(py + ny) // tile)
    big = np.full((nby * tile, nbx * tile), -1, dtype=np.int8)
    big[py:py + ny, px:px + nx] = a
    blocks = big.reshape(nby, tile, nbx, tile).transpose(0, 2, 1, 3)
    by, bx = np.nonzero(np.any(blocks >= 0, axis=(2, 3)))
    return {(int(x) + ox // tile, int(y) + oy // tile): np.ascontiguousarray(blocks[y, x])
            for y, x in zip(by, bx)}


def assemble(replies: Iterable[msg.Message]) -> list[msg.Message] | None:
    """The newest complete map among query replies: all parts of one ``(epoch, seq)`` (and
    tile size and resolution)
    :class:`~zenav.messages.MapTiles` answer (in part order), or a dense ``Grid``; None when
    no answer is complete."""
    answers: dict[tuple[int, int, int, float], dict[int, msg.MapTiles]] = {}
    grids: list[msg.Grid] = []
    for r in replies:
        if isinstance(r, msg.MapTiles):             # parts must agree on everything
            answers.setdefault((r.epoch, r.seq, r.tile, r.resolution), {})[r.part] = r
        elif isinstance(r, msg.Grid):
            grids.append(r)
    complete = [(max(p.values(), key=lambda t: t.stamp).stamp, key) for key, p in answers.items()
                if len(p) == next(iter(p.values())).parts
                and all(t.parts == len(p) for t in p.values())]
    if complete:
        _, key = max(complete)
        parts = answers[key]
        return [parts[i] for i in range(len(parts))]
    if grids:
        return [max(grids, key=lambda g: g.seq)]
    return None


def fetch_map(bus: Any, key: str, timeout_s: float = 5.0) -> list[msg.Message] | None:
    """Query ``map/grid`` on ``bus`` (a :class:`zenav.bus.Bus`) and return the newest complete
    answer (for :meth:`MapCopy.set_full`), or None."""
    return assemble(bus.query(key, None, (msg.MapTiles, msg.Grid), timeout_s=timeout_s,
                              every_reply=True))


class MapCopy:
    """A receiver's copy of the mapper's map (see the module docstring)."""

    def __init__(self) -> None:
        self.tiles: dict[tuple[int, int], np.ndarray] = {}
        self.resolution = 0.0
        self.tile = 0
        self.epoch: int | None = None
        self.seq: int | None = None
        self.applied = 0
        self.gaps = 0
        self.needs_full = True
        self.version = 0                           # +1 on every change of the tiles
        self._pending: list[msg.GridDelta] = []
        self._box: list[int] | None = None         # tile bounding box ix0, iy0, ix1, iy1 (incl.)
        self._dense: tuple[int, np.ndarray, tuple[int, int]] | None = None   # version, cells, box0
        self._since_dense: set[tuple[int, int]] = set()

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        """A map is held (at least one tile)."""
        return self.seq is not None and bool(self.tiles)

    def tile_bounds(self) -> tuple[int, int, int, int] | None:
        """Bounding box of the known tiles ``(ix0, iy0, ix1, iy1)``, inclusive."""
        return None if self._box is None else (self._box[0], self._box[1], self._box[2], self._box[3])

    def extent(self) -> tuple[float, float, float, float] | None:
        """(xmin, xmax, ymin, ymax) in metres of the known tiles' bounding box (plots)."""
        b = self.tile_bounds()
        if b is None:
            return None
        s = self.tile * self.resolution
        return b[0] * s, (b[2] + 1) * s, b[1] * s, (b[3] + 1) * s

    def _reset(self, epoch: int, seq: int, resolution: float, tile: int) -> None:
        self.tiles = {}
        self.epoch, self.seq = int(epoch), int(seq)
        self.resolution, self.tile = float(resolution), int(tile)
        self._box = None
        self._dense = None
        self._since_dense = set()
        self.version += 1

    def _put(self, ix: int, iy: int, cells: np.ndarray) -> None:
        self.tiles[(ix, iy)] = cells
        b = self._box
        if b is None:
            self._box = [ix, iy, ix, iy]
        else:
            b[0], b[1], b[2], b[3] = min(b[0], ix), min(b[1], iy), max(b[2], ix), max(b[3], iy)
        self._since_dense.add((ix, iy))

    # ------------------------------------------------------------------ updates
    def set_full(self, answer: msg.MapTiles | msg.Grid | Sequence[msg.Message]) -> None:
        """Replace the copy by a full map: the parts of a query answer (:func:`fetch_map`),
        one ``MapTiles`` or a dense ``Grid``; then apply the deltas kept meanwhile."""
        parts = [answer] if isinstance(answer, msg.Message) else list(answer)
        if not parts:
            raise ValueError("set_full: empty answer")
        first = parts[0]
        if isinstance(first, msg.Grid):
            tile = self.tile or 64
            self._reset(0, first.seq, first.resolution, tile)
            oc = (int(round(first.origin[0] / first.resolution)),
                  int(round(first.origin[1] / first.resolution)))
            for (ix, iy), cells in tiles_of_dense(first.cells, oc, tile).items():
                self._put(ix, iy, cells)
        else:
            if any(not isinstance(p, msg.MapTiles) or (p.epoch, p.seq, p.tile) !=
                   (first.epoch, first.seq, first.tile) for p in parts):
                raise ValueError("set_full: parts of different answers")
            self._reset(first.epoch, first.seq, first.resolution, first.tile)
            for p in parts:
                for ix, iy, cells in p.tiles:
                    self._put(ix, iy, cells)
        self.needs_full = False
        self._drain()

    def apply(self, d: msg.GridDelta) -> bool:
        """Apply a delta; False (nothing changed) when it does not continue this copy."""
        if self.seq is not None and d.epoch == self.epoch and d.seq <= self.seq:
            return False                                     # old or repeated: nothing new
        if self.seq is None or d.epoch != self.epoch:
            if d.base_seq != 0:
                return self._gap(d)
            self._reset(d.epoch, 0, d.resolution, d.tile)     # a mapper run from the start
        elif (d.base_seq != self.seq or abs(d.resolution - self.resolution) > 1e-9
              or d.tile != self.tile):
            return self._gap(d)
        for ix, iy, cells in d.tiles:
            self._put(ix, iy, cells)
        self.seq = d.seq
        self.version += 1
        self.applied += 1
        self.needs_full = False
        if self._pending:
            self._drain()
        return True

    def merge(self, d: msg.GridDelta) -> None:
        """Take a delta's tiles whatever the sequence (best effort: a recording that starts
        after the mapper did).  Every tile carries all its cells and never moves, so the
        newest version of each tile seen is the map as far as it was sent since; the copy
        then continues from ``d``."""
        if self.seq is None or d.epoch != self.epoch or d.tile != self.tile \
                or abs(d.resolution - self.resolution) > 1e-9:
            self._reset(d.epoch, d.seq, d.resolution, d.tile)
        for ix, iy, cells in d.tiles:
            self._put(ix, iy, cells)
        self.seq = max(int(self.seq or 0), d.seq)
        self.version += 1
        self.needs_full = False

    def _gap(self, d: msg.GridDelta) -> bool:
        self.gaps += 1
        self.needs_full = True
        self._pending.append(d)
        del self._pending[:-MAX_PENDING]
        return False

    def _drain(self) -> None:
        """Apply the kept deltas that continue the copy, in sequence order."""
        pending, self._pending = self._pending, []
        for d in sorted(pending, key=lambda x: x.seq):
            if d.epoch == self.epoch and self.seq is not None and d.base_seq == self.seq:
                for ix, iy, cells in d.tiles:
                    self._put(ix, iy, cells)
                self.seq = d.seq
                self.version += 1
                self.applied += 1
            elif d.epoch == self.epoch and self.seq is not None and d.base_seq > self.seq:
                self._pending.append(d)          # may continue after a later one arrives

    @staticmethod
    def changed_bounds(d: msg.GridDelta) -> tuple[float, float, float, float] | None:
        """World-frame (xmin, ymin, xmax, ymax) covered by a delta's tiles (None: no tiles)."""
        if not d.tiles:
            return None
        s = d.tile * d.resolution
        xs = [ix for ix, _, _ in d.tiles]
        ys = [iy for _, iy, _ in d.tiles]
        return (min(xs) * s, min(ys) * s, (max(xs) + 1) * s, (max(ys) + 1) * s)

    # ------------------------------------------------------------------ dense views
    @property
    def cells(self) -> np.ndarray | None:
        """Dense int8 ``[row, col]`` of the known tiles' bounding box (see the module doc)."""
        d = self._dense_view()
        return None if d is None else d[1]

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of :attr:`cells` ``[0, 0]``'s outer corner ((0, 0) before a map)."""
        d = self._dense_view()
        if d is None:
            return (0.0, 0.0)
        s = self.tile * self.resolution
        return (d[2][0] * s, d[2][1] * s)

    def _dense_view(self) -> tuple[int, np.ndarray, tuple[int, int]] | None:
        if not self.ready or self._box is None:
            return None
        if self._dense is not None and self._dense[0] == self.version:
            return self._dense
        t = self.tile
        ix0, iy0, ix1, iy1 = self._box
        shape = ((iy1 - iy0 + 1) * t, (ix1 - ix0 + 1) * t)
        old = self._dense
        if old is not None and old[1].shape == shape and old[2] == (ix0, iy0):
            out = old[1].copy()                          # same box: patch the changed tiles
            keys: Iterable[tuple[int, int]] = self._since_dense
        else:
            out = np.full(shape, -1, dtype=np.int8)
            keys = self.tiles.keys()
        for ix, iy in keys:
            r, c = (iy - iy0) * t, (ix - ix0) * t
            out[r:r + t, c:c + t] = self.tiles[(ix, iy)]
        out.flags.writeable = False
        self._dense = (self.version, out, (ix0, iy0))
        self._since_dense = set()
        return self._dense

    def window(self, x0: float, y0: float, x1: float, y1: float,
               resolution: float | None = None) -> tuple[np.ndarray, tuple[float, float]]:
        """Dense int8 window of the map in world metres (see the module docstring)."""
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 < x0 or y1 < y0:
            raise ValueError(f"window: bad bounds ({x0}, {y0}, {x1}, {y1})")
        if not self.resolution:
            raise ValueError("window: no map yet")
        res = self.resolution
        k = 1
        if resolution is not None:
            k = int(round(resolution / res))
            if k < 1 or abs(k * res - resolution) > 1e-6 * resolution:
                raise ValueError(f"window: resolution {resolution} is not a whole multiple of "
                                 f"the map's {res}")
        cres = k * res
        cx0, cy0 = math.floor(x0 / cres + 1e-9), math.floor(y0 / cres + 1e-9)
        cx1, cy1 = max(cx0 + 1, math.ceil(x1 / cres - 1e-9)), max(cy0 + 1, math.ceil(y1 / cres - 1e-9))
        h, w = cy1 - cy0, cx1 - cx0
        if h * w > MAX_WINDOW_CELLS:
            raise ValueError(f"window: {h} x {w} cells is too large")
        out = np.full((h, w), -1, dtype=np.int8)
        origin = (cx0 * cres, cy0 * cres)
        t = self.tile
        if not self.tiles:
            return out, origin
        fx0, fy0, fx1, fy1 = cx0 * k, cy0 * k, cx1 * k, cy1 * k       # fine cells, x1 exclusive
        tx0, ty0 = fx0 // t, fy0 // t
        tx1, ty1 = (fx1 - 1) // t, (fy1 - 1) // t
        if (tx1 - tx0 + 1) * (ty1 - ty0 + 1) > 4 * len(self.tiles):
            keys = [key for key in self.tiles if tx0 <= key[0] <= tx1 and ty0 <= key[1] <= ty1]
        else:
            keys = [(ix, iy) for iy in range(ty0, ty1 + 1) for ix in range(tx0, tx1 + 1)
                    if (ix, iy) in self.tiles]
        if k == 1 or t % k == 0:
            kt = t // k if t % k == 0 else t
            for ix, iy in keys:
                cells = self.tiles[(ix, iy)]
                if k > 1:
                    cells = cells.reshape(kt, k, kt, k).max(axis=(1, 3))
                # this tile's coarse cells: [ix * kt, ix * kt + kt) in the window's lattice
                gx, gy = ix * kt - cx0, iy * kt - cy0
                c0, r0 = max(0, gx), max(0, gy)
                c1, r1 = min(w, gx + kt), min(h, gy + kt)
                if c0 < c1 and r0 < r1:
                    out[r0:r1, c0:c1] = np.maximum(out[r0:r1, c0:c1],
                                                   cells[r0 - gy:r1 - gy, c0 - gx:c1 - gx])
            return out, origin
        fine = np.full((fy1 - fy0, fx1 - fx0), -1, dtype=np.int8)      # k does not divide tile
        for ix, iy in keys:
            gx, gy = ix * t - fx0, iy * t - fy0
            c0, r0 = max(0, gx), max(0, gy)
            c1, r1 = min(fine.shape[1], gx + t), min(fine.shape[0], gy + t)
            fine[r0:r1, c0:c1] = self.tiles[(ix, iy)][r0 - gy:r1 - gy, c0 - gx:c1 - gx]
        return coarsen(fine, k), origin


def fetch_copy(bus: Any, key: str, timeout_s: float = 5.0) -> MapCopy | None:
    """A :class:`MapCopy` of the map answered on ``key`` right now (reports, plots), or None."""
    answer = fetch_map(bus, key, timeout_s)
    if answer is None:
        return None
    copy = MapCopy()
    copy.set_full(answer)
    return copy if copy.ready else None
