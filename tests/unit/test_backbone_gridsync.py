"""Map copies kept from map/grid deltas equal the mapper's grid, through the wire format."""

from __future__ import annotations

import numpy as np

from zenav import messages as m
from zenav.gridsync import MapCopy
from zenav.services.mapper.tiles import diff_tiles

RES = 0.05


def _delta_msg(old, old_o, new, new_o, seq):
    d = diff_tiles(old, old_o, new, new_o, tile=32)
    tiles = [(t.tx, t.ty, t.cells()) for t in d.tiles]
    msg = m.GridDelta(seq=seq, base_seq=seq - 1, resolution=RES,
                      origin=(new_o[0] * RES, new_o[1] * RES), shape=d.shape, tile=d.tile, tiles=tiles)
    return m.decode(msg.encode(), m.GridDelta)       # what a receiver really gets


def test_deltas_with_growth_and_origin_shift_rebuild_the_grid_exactly():
    rng = np.random.default_rng(3)
    g0 = np.full((100, 120), -1, np.int8)
    g0[20:40, 30:90] = 0
    g0[25, 30:90] = 100
    copy = MapCopy()
    copy.set_full(m.decode(m.Grid(seq=1, resolution=RES, origin=(-3.0, -2.5), cells=g0).encode(), m.Grid))
    old, old_o = g0, (-60, -50)
    seq = 1
    for step in range(6):
        grow = step % 2
        new_o = (old_o[0] - 16 * grow, old_o[1] - 8 * grow)
        new = np.full((old.shape[0] + 8 * grow + 16 * grow, old.shape[1] + 16 * grow + 8 * grow), -1, np.int8)
        oy, ox = old_o[1] - new_o[1], old_o[0] - new_o[0]
        new[oy:oy + old.shape[0], ox:ox + old.shape[1]] = old
        r, c = rng.integers(0, new.shape[0] - 10), rng.integers(0, new.shape[1] - 10)
        new[r:r + 10, c:c + 10] = rng.integers(-1, 101, (10, 10)).astype(np.int8)
        seq += 1
        assert copy.apply(_delta_msg(old, old_o, new, new_o, seq))
        assert np.array_equal(copy.cells, new) and copy.seq == seq
        assert copy.origin == (new_o[0] * RES, new_o[1] * RES)
        old, old_o = new, new_o


def test_a_gap_in_the_sequence_asks_for_the_full_grid():
    g = np.zeros((64, 64), np.int8)
    copy = MapCopy()
    d = _delta_msg(g, (0, 0), g, (0, 0), 5)
    assert not copy.apply(d) and copy.gaps == 1          # nothing yet: need the full grid
    copy.set_full(m.Grid(seq=2, resolution=RES, origin=(0.0, 0.0), cells=g))
    assert not copy.apply(d) and copy.seq == 2           # base 4 does not continue seq 2
    h = g.copy()
    h[3, 3] = 100
    assert copy.apply(_delta_msg(g, (0, 0), h, (0, 0), 3)) and copy.cells[3, 3] == 100
    assert copy.changed_bounds(_delta_msg(g, (0, 0), h, (0, 0), 4)) == (0.0, 0.0, 32 * RES, 32 * RES)
