"""Sparse tiled occupancy grid: interpolation, gradient, ray tracing, growth in every
direction, memory that follows the area seen, the memory limit, int8 export."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.mapper.grid import (
    GridLimitError,
    GridParams,
    MultiResGrid,
    OccupancyGrid,
    logodds,
)

pytestmark = pytest.mark.timeout(120)


def _grid_with(res: float, cells: dict[tuple[int, int], float], tile: int = 64) -> OccupancyGrid:
    """A grid whose global cells (cx, cy) hold the given log-odds (everything else unknown);
    the tiles around them are allocated (all-zero tiles would not be)."""
    xs = [c[0] for c in cells]
    ys = [c[1] for c in cells]
    x0, y0 = min(xs) - 3, min(ys) - 3
    a = np.zeros((max(ys) - y0 + 4, max(xs) - x0 + 4), np.float32)
    for (cx, cy), v in cells.items():
        a[cy - y0, cx - x0] = v
    a[0, 0] = a[-1, -1] = 1e-6                         # keep the surrounding tiles allocated
    return OccupancyGrid.from_array(a, res, (x0, y0), tile=tile)


def _centre(res: float, cx: int, cy: int) -> np.ndarray:
    return np.array([(cx + 0.5) * res, (cy + 0.5) * res])


def test_bilinear_interpolation_matches_hand_computed_values_and_gradient() -> None:
    res = 0.1
    for cx, cy in ((4, 3), (-7, -2), (63, 0), (-1, 63)):     # also across tile edges
        g = _grid_with(res, {(cx, cy): 2.0})
        p = 1.0 - 1.0 / (1.0 + math.exp(2.0))
        centre = _centre(res, cx, cy)
        m, dx, dy = g.interpolate(centre[None, :])[0]
        assert m == pytest.approx(p)
        # a quarter cell east of the centre: 3/4 of the peak plus 1/4 of the 0.5 neighbour
        q = centre + (0.025, 0.0)
        m, dx, dy = g.interpolate(q[None, :])[0]
        assert m == pytest.approx(0.75 * p + 0.25 * 0.5, abs=1e-6)
        assert dx == pytest.approx((0.5 - p) / 0.1, abs=1e-4)
        # on the row of centres dM/dy is the one-sided (upward) slope of the bilinear patch
        assert dy == pytest.approx(0.75 * (0.5 - p) / 0.1, abs=1e-4)
        pt = centre + (0.031, -0.017)
        h = 1e-5
        num_dx = (g.interpolate(pt + (h, 0))[0, 0] - g.interpolate(pt - (h, 0))[0, 0]) / (2 * h)
        num_dy = (g.interpolate(pt + (0, h))[0, 0] - g.interpolate(pt - (0, h))[0, 0]) / (2 * h)
        _, dx, dy = g.interpolate(pt[None, :])[0]
        assert dx == pytest.approx(num_dx, rel=1e-4)
        assert dy == pytest.approx(num_dy, rel=1e-4)


def test_outside_the_tiles_box_reads_zero_and_unknown_inside_reads_half() -> None:
    g = _grid_with(0.1, {(0, 0): 1.0})
    out = g.interpolate(np.array([[50.0, 0.0], [0.0, -50.0]]))
    assert np.all(out == 0.0)
    inside = g.interpolate(np.array([[3.0, 3.0]]))       # same tile, never observed
    assert inside[0, 0] == pytest.approx(0.5) and inside[0, 1] == 0.0
    empty = OccupancyGrid(0.1)
    assert np.all(empty.interpolate(np.array([[0.0, 0.0]])) == 0.0)
    assert empty.shape == (0, 0) and empty.n_tiles == 0 and empty.to_int8().shape == (0, 0)


def test_ray_trace_marks_free_cells_and_the_hit_cell_once_per_scan() -> None:
    prm = GridParams()
    for sx, sy in ((0.05, 0.05), (-10.05, -3.25)):
        g = OccupancyGrid(0.1, params=prm)
        ends = np.array([[sx + 1.0, sy], [sx + 1.0, sy]])    # two beams on the same cell
        g.update((sx, sy), ends)
        lo = g.logodds
        iy = g.world_to_cell(np.array([[sx, sy]]))[0, 1]
        ix0 = g.world_to_cell(np.array([[sx, sy]]))[0, 0]
        ixh = g.world_to_cell(ends[:1])[0, 0]
        row = lo[iy]
        assert row[ixh] == pytest.approx(prm.l_occ)
        assert np.allclose(row[ix0:ixh], prm.l_free)        # once, not twice
        assert np.count_nonzero(lo) == ixh - ix0 + 1
        assert g.logodds_at(ends[:1])[0] == pytest.approx(prm.l_occ)
        # a free-only (no return) ray does not mark its end cell occupied
        g2 = OccupancyGrid(0.1, params=prm)
        g2.update((sx, sy), ends[:1], hit=np.array([False]))
        assert g2.logodds.max() == 0.0 and g2.logodds.min() == pytest.approx(prm.l_free)


def test_hit_beats_free_within_one_scan_and_values_are_clamped() -> None:
    prm = GridParams(l_min=-1.0, l_max=1.5)
    g = OccupancyGrid(0.1, params=prm)
    for _ in range(5):
        g.update((0.05, 0.05), np.array([[1.05, 0.05], [0.55, 0.05]]))
    v = g.logodds_at(np.array([[0.55, 0.05], [0.25, 0.05]]))
    assert v[0] == pytest.approx(1.5)     # clamped at l_max
    assert v[1] == pytest.approx(-1.0)    # clamped at l_min


def test_the_grid_grows_in_every_direction_and_cells_never_move() -> None:
    """Rays east, west, north, south and to negative coordinates allocate tiles there; every
    tile sits on the world-anchored lattice and what was mapped keeps its value."""
    res = 0.05
    g = OccupancyGrid(res, size_m=2.0)
    span = res * g.tile
    g.update((0.0, 0.0), np.array([[0.5, 0.3]]))
    first = {tuple(c): g.logodds_at(((c + 0.5) * span)[None, :])[0] for c in g.tile_coords()}
    seen = g.logodds_at(np.array([[0.5, 0.3], [0.2, 0.1]]))
    for end in ((40.0, 1.0), (-37.3, 4.2), (2.0, 51.0), (-3.0, -44.0), (-25.0, -30.0)):
        g.update((0.0, 0.0), np.array([end]))
    c = g.tile_coords()
    assert c[:, 0].min() <= math.floor(-37.3 / span) and c[:, 0].max() >= math.floor(40.0 / span)
    assert c[:, 1].min() <= math.floor(-44.0 / span) and c[:, 1].max() >= math.floor(51.0 / span)
    assert g.logodds_at(np.array([[-25.0, -30.0]]))[0] > 0          # hit, far south-west
    assert np.allclose(g.logodds_at(np.array([[0.5, 0.3], [0.2, 0.1]])), seen)
    for key, v in first.items():             # those tiles are where they were (none moved)
        assert g.logodds_at(((np.array(key) + 0.5) * span)[None, :])[0] == v
    ox, oy = g.origin                         # the dense view starts on the tile lattice
    assert ox / span == pytest.approx(round(ox / span)) and oy / span == pytest.approx(round(oy / span))
    # the dense view of the box holds exactly the tiles' cells
    lo = g.logodds
    assert lo.shape == g.shape and np.count_nonzero(lo) == sum(
        np.count_nonzero(t) for t in g.tile_logodds())


def test_memory_follows_the_area_seen_not_the_bounding_box() -> None:
    """A 500 m straight flight (and a diagonal one, whose bounding box is 350 x 350 m)
    allocates a strip of tiles: O(length x lidar range), not the square."""
    res, rng_m = 0.05, 12.0
    ang = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    for heading in (0.0, math.radians(135)):
        m = MultiResGrid(levels=3, finest=res)
        d = np.array([math.cos(heading), math.sin(heading)])
        for s in np.arange(0.0, 500.0, 2.0):
            p = s * d
            m.update((float(p[0]), float(p[1])),
                     p + rng_m * np.column_stack([np.cos(ang), np.sin(ang)]))
        g = m.finest
        span = res * g.tile
        strip = (500.0 / span + 2) * (2 * rng_m / span * math.sqrt(2) + 3)
        bbox_tiles = (g.shape[0] // g.tile) * (g.shape[1] // g.tile)
        assert g.n_tiles <= strip, (g.n_tiles, strip)
        assert g.n_tiles >= 500.0 / span                      # every tile along the route
        if heading:
            assert bbox_tiles > 5 * g.n_tiles                 # the box would be far bigger
        dense_bytes = g.shape[0] * g.shape[1] * 12            # float32 + int64 marks, per level
        assert m.nbytes < 0.25 * dense_bytes or not heading
        assert m.nbytes < 80e6                                # about 13 MB per 100 m here


def test_the_memory_limit_refuses_an_update_and_changes_nothing() -> None:
    m = MultiResGrid(levels=3, finest=0.05, max_bytes=3_000_000)
    ang = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    m.update((0.0, 0.0), 5.0 * np.column_stack([np.cos(ang), np.sin(ang)]))
    before = [(g.n_tiles, g.logodds.copy(), g.stamp) for g in m.levels]
    used = m.nbytes
    with pytest.raises(GridLimitError, match="exceed the limit"):
        m.update((0.0, 0.0), np.array([[5000.0, 0.0], [0.0, 4000.0]]))   # wild readings
    assert m.nbytes == used
    for g, (n, lo, st) in zip(m.levels, before):
        assert g.n_tiles == n and g.stamp == st and np.array_equal(g.logodds, lo)
    m.update((0.0, 0.0), np.array([[6.0, 0.0]]))                        # still usable


def test_int8_export_convention() -> None:
    g = _grid_with(0.1, {(0, 0): logodds(0.9), (1, 0): logodds(0.2)})
    out = g.to_int8()
    x0, y0 = g.origin_cells
    assert out.dtype == np.int8
    assert out[-y0, -x0] == 90 and out[-y0, 1 - x0] == 20 and out[5 - y0, 5 - x0] == -1
    t = g.int8_tiles(np.arange(g.n_tiles))
    assert t.shape == (g.n_tiles, g.tile, g.tile) and (t == 90).sum() == 1 and (t == 20).sum() == 1


def test_from_array_and_from_tiles_round_trip_on_the_lattice() -> None:
    rng = np.random.default_rng(3)
    a = np.zeros((150, 200), np.float32)
    a[10:40, 30:170] = rng.normal(0, 2, (30, 140)).astype(np.float32)
    g = OccupancyGrid.from_array(a, 0.05, (-77, -5))
    assert g.n_tiles == len({(tx, ty) for tx in range((-77 + 30) // 64, (-77 + 170 - 1) // 64 + 1)
                             for ty in range((-5 + 10) // 64, (-5 + 40 - 1) // 64 + 1)})
    lo, (x0, y0) = g.logodds, g.origin_cells
    assert np.array_equal(lo[-5 - y0 + 10:-5 - y0 + 40, -77 - x0 + 30:-77 - x0 + 170],
                          a[10:40, 30:170])
    h = OccupancyGrid.from_tiles(g.tile_coords(), g.tile_logodds(), 0.05)
    assert h.origin_cells == g.origin_cells and np.array_equal(h.logodds, lo)
    with pytest.raises(ValueError, match="duplicate"):
        OccupancyGrid.from_tiles(np.zeros((2, 2)), np.zeros((2, 64, 64)), 0.05)


def test_multires_levels_double_in_resolution_and_all_get_updated() -> None:
    m = MultiResGrid(levels=3, finest=0.05, size_m=4.0)
    assert [g.resolution for g in m.levels] == pytest.approx([0.05, 0.1, 0.2])
    m.update((0.0, 0.0), np.array([[1.0, 1.0]]))
    assert all(g.logodds.max() > 0 for g in m.levels)
    assert m.nbytes == sum(g.nbytes for g in m.levels) > 0


def test_bad_input_raises_clear_errors() -> None:
    with pytest.raises(ValueError):
        OccupancyGrid(0.0)
    with pytest.raises(ValueError, match="power of two"):
        OccupancyGrid(0.1, tile=48)
    with pytest.raises(ValueError):
        GridParams(p_free=0.6)
    g = OccupancyGrid(0.1, size_m=1.0)
    with pytest.raises(ValueError):
        g.update((0.0, 0.0), np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError):
        g.update((0.0, 0.0), np.array([[1.0, 1.0]]), hit=np.array([True, False]))
    assert g.n_tiles == 0
