"""What the mapper publishes: changed tiles only, within the link budget, new ground first;
a receiver applying every delta holds exactly the SLAM's map; the query answer in parts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav import messages as m
from zenav.occupancy import MapCopy, assemble
from zenav.services.mapper.grid import OccupancyGrid
from zenav.services.mapper.tiles import PublishConfig, TilePublisher

pytestmark = pytest.mark.timeout(60)
ANG = np.linspace(-math.pi, math.pi, 180, endpoint=False)


def _scan(g: OccupancyGrid, x: float, y: float, r: float = 8.0) -> None:
    g.update((x, y), np.column_stack([x + r * np.cos(ANG), y + r * np.sin(ANG)]))


def _wire(d: m.Message) -> m.Message:
    return m.decode(d.encode(), type(d))              # what a receiver really gets


def test_deltas_carry_only_changed_tiles_and_rebuild_the_map_exactly() -> None:
    g = OccupancyGrid(0.05)
    pub = TilePublisher(0.05, 64, epoch=7, config=PublishConfig(link_budget_bytes_s=0,
                                                                  min_change=1))
    copy = MapCopy()
    _scan(g, -20.0, -5.0)
    d1 = pub.collect(g, 1.0)
    assert d1 is not None and d1.seq == 1 and d1.base_seq == 0 and d1.epoch == 7
    assert len(d1.tiles) == g.n_tiles                 # the first delta: every tile
    assert copy.apply(_wire(d1))
    assert pub.collect(g, 2.0) is None                # nothing touched: nothing sent
    _scan(g, -20.0, -5.0, r=2.0)                      # touches a few tiles near the vehicle
    d2 = pub.collect(g, 3.0)
    assert d2 is not None and 0 < len(d2.tiles) < g.n_tiles and d2.base_seq == 1
    assert copy.apply(_wire(d2))
    for x in np.arange(-20.0, 60.0, 4.0):             # fly 80 m east: the map grows
        _scan(g, x, -5.0 + 0.1 * x)
        d = pub.collect(g, 4.0 + x)
        if d is not None:
            assert copy.apply(_wire(d))
    assert np.array_equal(copy.cells, g.to_int8())
    assert copy.origin == pytest.approx(g.origin)
    assert pub.sent_bytes == sum(len(v) for v in pub.sent.values()) and pub.waiting == 0


def test_the_budget_holds_tiles_back_new_ground_first_and_they_follow_later() -> None:
    g = OccupancyGrid(0.05)
    budget = 6000
    pub = TilePublisher(0.05, 64, epoch=1, config=PublishConfig(link_budget_bytes_s=budget,
                                                                  budget_burst_s=1.0, min_change=1))
    copy = MapCopy()
    _scan(g, 0.0, 0.0, r=20.0)
    sizes, t = [], 0.0
    first = pub.collect(g, t)
    assert first is not None and pub.waiting > 0      # far more than 6 kB of tiles
    assert copy.apply(_wire(first))
    sizes.append(sum(len(c.data) for _, _, c in first.tiles))
    sent_first = {(ix, iy) for ix, iy, _ in first.tiles}
    _scan(g, 0.0, 0.0, r=3.0)                         # re-touch old tiles, and map new ground
    _scan(g, 30.0, 0.0, r=3.0)
    new = {tuple(k) for k in g.tile_coords()} - set(pub.sent) - {
        k for k in pub._waiting}                      # noqa: SLF001 (what just appeared)
    while True:
        t += 1.0
        d = pub.collect(g, t)
        if d is None:
            break
        sizes.append(sum(len(c.data) for _, _, c in d.tiles))
        assert copy.apply(_wire(d))
        if new:
            keys = [(ix, iy) for ix, iy, _ in d.tiles]
            assert not (sent_first & set(keys[:len(new)]))   # never-sent tiles go first
            new = set()
    assert all(s <= budget + 2000 for s in sizes)      # a tile may overshoot the last kB
    assert sum(sizes) / (t + 1.0) <= budget * 1.5
    assert pub.waiting == 0 and np.array_equal(copy.cells, g.to_int8())


def test_the_query_answer_is_the_published_map_in_bounded_parts() -> None:
    g = OccupancyGrid(0.05)
    pub = TilePublisher(0.05, 64, epoch=3, config=PublishConfig(link_budget_bytes_s=0,
                                                                  query_part_bytes=4096, min_change=1))
    assert pub.answer() is None                       # nothing published yet: no answer
    for x in range(0, 40, 5):
        _scan(g, float(x), 2.0)
    assert pub.collect(g, 1.0) is not None
    parts = [_wire(p) for p in pub.answer()]
    assert len(parts) > 2 and {p.parts for p in parts} == {len(parts)}
    assert all(sum(len(np.asarray(c).tobytes()) for _, _, c in p.tiles) > 0 for p in parts)
    raw = [sum(len(t.data) for _, _, t in p.tiles) for p in pub.answer()]
    assert max(raw) <= 4096 + max(len(v) for v in pub.sent.values())
    copy = MapCopy()
    copy.set_full(assemble(reversed(parts)))          # any arrival order
    assert copy.seq == 1 and copy.epoch == 3 and np.array_equal(copy.cells, g.to_int8())
    assert assemble(parts[1:]) is None                # one part lost: no answer


def test_a_new_grid_object_is_published_whole() -> None:
    """After a resume the SLAM holds a new grid: every tile is looked at again."""
    g = OccupancyGrid(0.05)
    _scan(g, 5.0, 5.0)
    pub = TilePublisher(0.05, 64, epoch=1, config=PublishConfig(link_budget_bytes_s=0))
    assert pub.collect(g, 0.0) is not None
    h = OccupancyGrid.from_tiles(g.tile_coords(), g.tile_logodds(), 0.05)
    _scan(h, -30.0, 5.0)
    d = pub.collect(h, 1.0)
    assert d is not None and len(d.tiles) >= h.n_tiles - g.n_tiles
    with pytest.raises(ValueError, match="tile or resolution"):
        pub.collect(OccupancyGrid(0.1), 2.0)


def test_a_redrawn_map_clears_the_tiles_it_no_longer_holds() -> None:
    """A loop closure draws the map again, somewhere else: a receiver applying the deltas holds
    the new drawing, and nothing of the old one where the new one has no tile."""
    g = OccupancyGrid(0.05)
    _scan(g, 5.0, 5.0)
    pub = TilePublisher(0.05, 64, epoch=1, config=PublishConfig(link_budget_bytes_s=0))
    copy = MapCopy()
    assert copy.apply(_wire(pub.collect(g, 0.0)))
    h = OccupancyGrid(0.05)
    _scan(h, 25.0, 5.0)                               # 20 m away: no tile in common
    d = pub.collect(h, 1.0)
    assert d is not None and copy.apply(_wire(d))
    assert pub.collect(h, 2.0) is None                # nothing left to send
    ys, xs = np.nonzero(copy.cells >= 0)
    x = copy.origin[0] + (xs + 0.5) * 0.05
    assert len(x) and x.min() > 25.0 - 8.5            # every known cell is the new drawing's


def test_cells_that_only_wobble_are_not_sent_again() -> None:
    """A tile goes out again when a cell became known or moved by min_change points since
    it was last sent; the receiver's map then stays within min_change of the SLAM's."""
    g = OccupancyGrid(0.05)
    pub = TilePublisher(0.05, 64, epoch=1, config=PublishConfig(link_budget_bytes_s=0, min_change=10))
    copy = MapCopy()
    _scan(g, 0.0, 0.0, r=6.0)
    assert copy.apply(_wire(pub.collect(g, 0.0)))
    # one more free update on cells near the vehicle: 40 % -> 31 % (moves 9 points): held
    g.update((0.0, 0.0), np.array([[0.5, 0.0]]), hit=np.array([False]))
    assert pub.collect(g, 1.0) is None
    g.update((0.0, 0.0), np.array([[0.5, 0.0]]), hit=np.array([False]))     # 23 %: 17 points
    d = pub.collect(g, 2.0)
    assert d is not None and len(d.tiles) == 1 and copy.apply(_wire(d))
    g.update((0.0, 0.0), np.array([[-1.5, 40.0]]), hit=np.array([False]))   # new cells: sent
    d = pub.collect(g, 3.0)
    assert d is not None and copy.apply(_wire(d))
    a, b = copy.cells.astype(int), g.to_int8().astype(int)
    assert ((a < 0) == (b < 0)).all() and np.abs(a - b).max() < 10


def test_a_resumed_map_is_published_whole_and_fetched_by_query() -> None:
    """After a resume the map is map 1 of the new run at once (no trickle through the
    budget): the first delta continues it, so a receiver sees a gap and queries it whole."""
    g = OccupancyGrid(0.05)
    for x in range(0, 60, 6):
        _scan(g, float(x), 0.0)
    resumed = OccupancyGrid.from_tiles(g.tile_coords(), g.tile_logodds(), 0.05)
    pub = TilePublisher(0.05, 64, epoch=2, config=PublishConfig(link_budget_bytes_s=1000))
    pub.prime(resumed)
    assert pub.seq == 1 and len(pub.sent) == resumed.n_tiles and pub.collect(resumed, 0.0) is None
    _scan(resumed, 70.0, 0.0)
    d = _wire(pub.collect(resumed, 1.0))
    copy = MapCopy()
    assert d.base_seq == 1 and not copy.apply(d) and copy.needs_full
    copy.set_full(assemble([_wire(p) for p in pub.answer()]))
    assert copy.seq == 2 and set(copy.tiles) == set(pub.sent)
