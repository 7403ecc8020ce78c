"""The one map copy (global planner, ground station, recorder exports): sparse tiles from
map/grid deltas and query answers, through the wire format; gaps, new mapper runs, old
deltas; the dense views (cells / origin, window) the planner reads."""

from __future__ import annotations

import numpy as np
import pytest

from zenav import messages as m
from zenav.occupancy import MapCopy, assemble, coarsen

RES, T = 0.05, 8


def _tile(v: int, **cells: int) -> np.ndarray:
    a = np.full((T, T), v, np.int8)
    for rc, x in cells.items():
        r, c = (int(s) for s in rc[1:].split("_"))
        a[r, c] = x
    return a


def _delta(seq: int, tiles, base: int | None = None, epoch: int = 9) -> m.GridDelta:
    d = m.GridDelta(seq=seq, base_seq=seq - 1 if base is None else base, epoch=epoch,
                    resolution=RES, tile=T, tiles=list(tiles))
    return m.decode(d.encode(), m.GridDelta)          # what a receiver really gets


def _answer(seq: int, tiles, epoch: int = 9, per_part: int = 2) -> list[m.MapTiles]:
    tiles = list(tiles)
    chunks = [tiles[i:i + per_part] for i in range(0, len(tiles), per_part)] or [[]]
    return [m.decode(m.MapTiles(seq=seq, epoch=epoch, resolution=RES, tile=T, part=i,
                                parts=len(chunks), tiles=c).encode(), m.MapTiles)
            for i, c in enumerate(chunks)]


def test_deltas_grow_the_copy_in_every_direction_without_shifting_anything():
    copy = MapCopy()
    assert not copy.ready and copy.cells is None and copy.needs_full
    assert copy.apply(_delta(1, [(0, 0, _tile(0))], base=0))    # a run from its start
    assert copy.ready and copy.seq == 1 and not copy.needs_full
    assert copy.origin == (0.0, 0.0) and copy.cells.shape == (T, T)
    first = copy.cells
    assert copy.apply(_delta(2, [(-3, 2, _tile(100)), (1, -1, _tile(40))]))
    assert copy.origin == pytest.approx((-3 * T * RES, -1 * T * RES))
    c = copy.cells
    assert c.shape == (4 * T, 5 * T)
    assert (c[T:2 * T, 3 * T:4 * T] == 0).all()                     # tile (0, 0) stayed put
    assert (c[3 * T:, :T] == 100).all() and (c[:T, 4 * T:] == 40).all()
    assert (c[:T, :T] == -1).all()                                  # never sent: unknown
    assert not first.flags.writeable and not c.flags.writeable      # handed out, never written
    assert copy.cells is c                                          # cached until a change
    assert copy.apply(_delta(3, [(0, 0, _tile(0, r1_2=100))]))
    assert copy.cells is not c and copy.cells[T + 1, 3 * T + 2] == 100 and c[T + 1, 3 * T + 2] == 0
    assert copy.applied == 3
    assert copy.changed_bounds(_delta(4, [(-3, 2, _tile(1)), (1, -1, _tile(1))])) == pytest.approx(
        (-3 * T * RES, -1 * T * RES, 2 * T * RES, 3 * T * RES))
    assert copy.changed_bounds(_delta(4, [])) is None


def test_gaps_full_answers_and_the_deltas_that_arrived_meanwhile():
    copy = MapCopy()
    assert not copy.apply(_delta(5, [(0, 0, _tile(0))])) and copy.gaps == 1 and copy.needs_full
    assert not copy.apply(_delta(6, [(1, 0, _tile(50))]))          # kept while waiting
    copy.set_full(_answer(4, [(0, 0, _tile(20)), (2, 2, _tile(70)), (-1, 0, _tile(0))]))
    # the answer is seq 4; the kept deltas 5 and 6 continue it and are applied after it
    assert copy.seq == 6 and not copy.needs_full
    assert set(copy.tiles) == {(0, 0), (2, 2), (-1, 0), (1, 0)}
    assert (copy.tiles[(0, 0)] == 0).all() and (copy.tiles[(1, 0)] == 50).all()
    assert not copy.apply(_delta(6, [(0, 0, _tile(99))]))          # repeated: ignored, no gap
    assert not copy.apply(_delta(3, [(0, 0, _tile(99))]))          # old: ignored
    assert copy.gaps == 2 and (copy.tiles[(0, 0)] == 0).all()
    assert not copy.apply(_delta(9, [(0, 0, _tile(99))])) and copy.needs_full   # 7, 8 lost
    assert copy.gaps == 3 and (copy.tiles[(0, 0)] == 0).all()


def test_a_restarted_mapper_starts_the_copy_afresh():
    copy = MapCopy()
    copy.set_full(_answer(40, [(0, 0, _tile(20)), (5, 5, _tile(100))], epoch=1))
    assert copy.apply(_delta(1, [(7, 7, _tile(0))], base=0, epoch=2))   # new run, seq 1
    assert copy.epoch == 2 and copy.seq == 1 and set(copy.tiles) == {(7, 7)}
    assert not copy.apply(_delta(3, [(7, 7, _tile(0))], epoch=3))       # new run, mid-way
    assert copy.needs_full and copy.epoch == 2


def test_window_in_metres_with_conservative_downsampling():
    copy = MapCopy()
    a = _tile(0)
    a[0, 0] = 100                     # one occupied cell at the tile's south-west corner
    b = _tile(-1)
    b[T - 1, T - 1] = 0               # one free cell in an otherwise unknown tile
    copy.apply(_delta(1, [(-2, -1, a), (1, 0, b)], base=0))
    s = T * RES
    w, o = copy.window(-2 * s, -s, 2 * s, s)
    assert o == pytest.approx((-2 * s, -s)) and w.shape == (2 * T, 4 * T)
    assert w[0, 0] == 100 and (w[:T, 1:T] == 0).all() and w[2 * T - 1, 4 * T - 1] == 0
    assert (w[T:, :3 * T] == -1).all()
    # coarse: 4 x 4 cells per cell: occupied wins over free, free over unknown
    w4, o4 = copy.window(-2 * s, -s, 2 * s, s, resolution=4 * RES)
    assert w4.shape == (T // 2, T) and o4 == pytest.approx(o)
    assert w4[0, 0] == 100 and w4[0, 1] == 0 and w4[-1, -1] == 0 and w4[-1, 0] == -1
    assert np.array_equal(w4, coarsen(w, 4))
    # a resolution that does not divide the tile, and a window reaching beyond the map
    w3, o3 = copy.window(-3 * s, -2 * s, 3 * s, 2 * s, resolution=3 * RES)
    full, fo = copy.window(o3[0], o3[1], o3[0] + w3.shape[1] * 3 * RES, o3[1] + w3.shape[0] * 3 * RES)
    assert fo == pytest.approx(o3) and np.array_equal(w3, coarsen(full, 3))
    assert w3.max() == 100
    # corners snap outwards to the lattice of the resolution asked for
    ws, os_ = copy.window(-0.01, -0.01, 0.01, 0.01)
    assert os_ == pytest.approx((-RES, -RES)) and ws.shape == (2, 2)
    with pytest.raises(ValueError, match="whole multiple"):
        copy.window(0, 0, 1, 1, resolution=0.07)
    with pytest.raises(ValueError, match="bad bounds"):
        copy.window(1, 0, 0, 1)


def test_set_full_accepts_a_dense_grid_and_assemble_keeps_the_newest_complete_answer():
    g = np.full((20, 12), -1, np.int8)
    g[3:6, 2:9] = 0
    copy = MapCopy()
    copy.set_full(m.Grid(seq=2, resolution=RES, origin=(-0.4, 0.0), cells=g))
    assert copy.ready and copy.seq == 2
    w, o = copy.window(-0.4, 0.0, -0.4 + 12 * RES, 20 * RES)
    assert np.array_equal(w, g)
    old = _answer(3, [(0, 0, _tile(1)), (1, 0, _tile(2)), (2, 0, _tile(3))])
    new = _answer(5, [(0, 0, _tile(4)), (1, 0, _tile(5)), (2, 0, _tile(6))])
    got = assemble(old + new[:1])                      # the newer answer lost a part
    assert got is not None and {p.seq for p in got} == {3}
    got = assemble(new[::-1] + old)
    assert [p.part for p in got] == [0, 1] and got[0].seq == 5
    assert assemble([]) is None


def test_merge_takes_the_newest_tiles_whatever_the_sequence():
    """A recording that starts late: every tile carries all its cells, so the newest version
    of each tile seen is the map as far as it was sent since."""
    copy = MapCopy()
    assert not copy.apply(_delta(10, [(0, 0, _tile(5))]))
    copy.merge(_delta(10, [(0, 0, _tile(5))]))
    copy.merge(_delta(12, [(1, 1, _tile(6)), (0, 0, _tile(7))]))
    assert copy.ready and copy.seq == 12 and (copy.tiles[(0, 0)] == 7).all()
    assert copy.apply(_delta(13, [(2, 0, _tile(8))]))
