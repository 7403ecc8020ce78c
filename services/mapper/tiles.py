"""What the mapper puts on ``map/grid``: changed tiles within a link budget, and the whole
map in parts on query (pure core, no Zenoh).

The published map is the finest SLAM level as int8 tiles (-1 unknown, 0..100) on the
world-anchored tile lattice of :mod:`zenav.services.mapper.grid` (see
:class:`zenav.messages.GridDelta`).  :class:`TilePublisher` keeps, per tile, the
zlib-compressed cells last sent.  :meth:`TilePublisher.collect` looks only at the tiles a
scan touched since the previous call, converts and compresses them, and keeps those whose
bytes changed; it then sends as many as the link budget allows (tiles never sent first, then
the longest waiting), the rest wait for the next period.  The *published* map (what the
deltas built, and what :meth:`TilePublisher.answer` returns to a query) may therefore lag
the SLAM's by a few periods after a burst (a first scan, a loop closing over a large area),
but it is always exactly what a receiver that applied every delta holds.  A resumed map is
published whole at once (:meth:`TilePublisher.prime`): receivers get it by query.
"""

from __future__ import annotations

import threading
import zlib
from typing import TYPE_CHECKING

import numpy as np

from zenav import messages as msg
from zenav.services.mapper.settings import PublishConfig

if TYPE_CHECKING:      # annotations only: the mapper shell imports this without the numba kernels
    from zenav.services.mapper.grid import OccupancyGrid


class TilePublisher:
    """Tiles sent so far, tiles waiting, and the next :class:`~zenav.messages.GridDelta`.

    ``collect`` runs on the SLAM's thread (it reads the grid); ``answer`` may run on another
    one (a query): both take the publisher's lock.
    """

    def __init__(self, resolution: float, tile: int, epoch: int,
                 config: PublishConfig | None = None) -> None:
        self.resolution, self.tile, self.epoch = float(resolution), int(tile), int(epoch)
        self.config = config or PublishConfig()
        self.seq = 0
        self.sent: dict[tuple[int, int], bytes] = {}       # what the deltas built, compressed
        self._waiting: dict[tuple[int, int], tuple[bool, int, bytes]] = {}   # new, since, data
        self._stamp = -2                                   # grid stamp seen (-2: every tile)
        self._grid_id: int | None = None
        self._tokens = 0.0
        self._last: float | None = None
        self._round = 0
        self._lock = threading.Lock()
        self.bytes_sent = 0                                 # tile payload, for health
        self._sent_bytes = 0
        self.tiles_sent = 0

    @property
    def waiting(self) -> int:
        """Changed tiles held back by the budget."""
        return len(self._waiting)

    @property
    def sent_bytes(self) -> int:
        """Compressed bytes of the published map."""
        return self._sent_bytes

    def _scan(self, grid: OccupancyGrid) -> None:
        """Compress the tiles touched since the last call; keep those that changed enough
        (see :attr:`PublishConfig.min_change`) since they were last sent."""
        if self._grid_id != id(grid):                 # a new grid object: look at every tile
            self._grid_id, self._stamp = id(grid), -2
            self._vanished(grid)
        slots = grid.touched_since(self._stamp)
        self._stamp = grid.stamp
        if not len(slots):
            return
        cells = grid.int8_tiles(slots)
        coords = grid.tile_coords()[slots]
        level, q = self.config.zlib_level, self.config.min_change
        self._round += 1
        for (tx, ty), c in zip(coords.tolist(), cells):
            key = (int(tx), int(ty))
            old = self.sent.get(key)
            if old is not None:
                prev = decode_tile(old, self.tile)
                if q > 1 and not (np.any((c < 0) != (prev < 0)) or np.abs(
                        c.astype(np.int16) - prev).max() >= q):
                    self._waiting.pop(key, None)          # as sent, near enough
                    continue
            data = zlib.compress(c.tobytes(), level)
            if old == data:
                self._waiting.pop(key, None)              # changed back: nothing to send
                continue
            old = self._waiting.get(key)
            self._waiting[key] = (key not in self.sent, old[1] if old else self._round, data)

    def _vanished(self, grid: OccupancyGrid) -> None:
        """Tiles sent before that a new grid (a map drawn again after a loop closure) does not
        hold go out as unknown, so receivers drop what the old drawing put there."""
        have = {(int(x), int(y)) for x, y in grid.tile_coords().tolist()}
        gone = [k for k in self.sent if k not in have]
        if not gone:
            return
        unknown = zlib.compress(np.full(self.tile * self.tile, -1, dtype=np.int8).tobytes(), self.config.zlib_level)
        self._round += 1
        for key in gone:
            if self.sent[key] != unknown:
                self._waiting[key] = (False, self._round, unknown)

    def prime(self, grid: OccupancyGrid) -> None:
        """Publish ``grid`` as it is (a resumed map) as map 1 of this run without a delta:
        a receiver sees the first delta (base 1) as a gap and queries the whole map at once,
        instead of waiting for it to trickle through the link budget."""
        with self._lock:
            if self.seq or not grid.n_tiles:
                return
            cells = grid.int8_tiles(np.arange(grid.n_tiles))
            for (tx, ty), c in zip(grid.tile_coords().tolist(), cells):
                data = zlib.compress(c.tobytes(), self.config.zlib_level)
                self.sent[(int(tx), int(ty))] = data
                self._sent_bytes += len(data)
            self._grid_id, self._stamp = id(grid), grid.stamp
            self.seq = 1

    def collect(self, grid: OccupancyGrid, now: float) -> msg.GridDelta | None:
        """The next delta (None: nothing to send), at time ``now`` (s, monotonic)."""
        if grid.tile != self.tile or abs(grid.resolution - self.resolution) > 1e-12:
            raise ValueError("collect: the grid's tile or resolution changed")
        with self._lock:
            self._scan(grid)
            cfg = self.config
            if cfg.link_budget_bytes_s:
                dt = cfg.publish_period_s if self._last is None else max(0.0, now - self._last)
                cap = cfg.link_budget_bytes_s * cfg.budget_burst_s
                self._tokens = min(cap, self._tokens + dt * cfg.link_budget_bytes_s)
            self._last = now
            if not self._waiting:
                return None
            if cfg.link_budget_bytes_s and self._tokens <= 0:
                return None
            order = sorted(self._waiting.items(), key=lambda kv: (not kv[1][0], kv[1][1]))
            chosen: list[tuple[tuple[int, int], bytes]] = []
            spent = 0
            for key, (_, _, data) in order:
                if cfg.link_budget_bytes_s and chosen and spent + len(data) > self._tokens:
                    break
                chosen.append((key, data))
                spent += len(data)
                if len(chosen) >= 65536:
                    break
            if cfg.link_budget_bytes_s:
                self._tokens -= spent
            t = self.tile
            tiles = []
            for key, data in chosen:
                del self._waiting[key]
                self._sent_bytes += len(data) - len(self.sent.get(key, b""))
                self.sent[key] = data
                tiles.append((key[0], key[1], msg.PackedCells(t, t, data)))
            base = self.seq
            self.seq += 1
            self.bytes_sent += spent
            self.tiles_sent += len(tiles)
            return msg.GridDelta(seq=self.seq, base_seq=base, epoch=self.epoch,
                                 resolution=self.resolution, tile=t, tiles=tiles)

    def answer(self) -> list[msg.MapTiles] | None:
        """The published map as query answer parts (None before the first delta)."""
        with self._lock:
            if self.seq == 0:
                return None
            items = sorted(self.sent.items())
            seq = self.seq
        parts: list[list[tuple[int, int, msg.PackedCells]]] = [[]]
        size = 0
        t = self.tile
        for (ix, iy), data in items:
            if parts[-1] and (size + len(data) > self.config.query_part_bytes
                              or len(parts[-1]) >= 65536):
                parts.append([])
                size = 0
            parts[-1].append((ix, iy, msg.PackedCells(t, t, data)))
            size += len(data)
        return [msg.MapTiles(seq=seq, epoch=self.epoch, resolution=self.resolution, tile=t,
                             part=i, parts=len(parts), tiles=p) for i, p in enumerate(parts)]


def decode_tile(data: bytes, tile: int) -> np.ndarray:
    """int8 cells (tile, tile) of one compressed tile."""
    raw = zlib.decompress(data)
    if len(raw) != tile * tile:
        raise ValueError(f"{len(raw)} bytes for a {tile} x {tile} tile")
    return np.frombuffer(raw, dtype=np.int8).reshape(tile, tile)
