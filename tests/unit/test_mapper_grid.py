"""Occupancy grid: interpolation, gradient, ray tracing, growth, int8 export."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.mapper.grid import GridParams, MultiResGrid, OccupancyGrid, logodds

pytestmark = pytest.mark.timeout(60)


def test_bilinear_interpolation_matches_hand_computed_values_and_gradient() -> None:
    g = OccupancyGrid(0.1, size_m=1.0)
    ox, oy = g.origin
    lo = np.zeros(g.shape, dtype=np.float32)
    lo[3, 4] = 2.0                      # cell (ix=4, iy=3)
    g.logodds = lo
    p = 1.0 - 1.0 / (1.0 + math.exp(2.0))
    centre = g.cell_center(4, 3)
    m, dx, dy = g.interpolate(centre[None, :])[0]
    assert m == pytest.approx(p)
    # a quarter cell east of the centre: 3/4 of the peak plus 1/4 of the 0.5 neighbour
    q = centre + (0.025, 0.0)
    m, dx, dy = g.interpolate(q[None, :])[0]
    assert m == pytest.approx(0.75 * p + 0.25 * 0.5)
    assert dx == pytest.approx((0.5 - p) / 0.1)
    # on the row of centres dM/dy is the one-sided (upward) slope of the bilinear patch
    assert dy == pytest.approx(0.75 * (0.5 - p) / 0.1)
    # gradient agrees with central differences at a generic point
    pt = centre + (0.031, -0.017)
    h = 1e-5
    num_dx = (g.interpolate(pt + (h, 0))[0, 0] - g.interpolate(pt - (h, 0))[0, 0]) / (2 * h)
    num_dy = (g.interpolate(pt + (0, h))[0, 0] - g.interpolate(pt - (0, h))[0, 0]) / (2 * h)
    _, dx, dy = g.interpolate(pt[None, :])[0]
    assert dx == pytest.approx(num_dx, rel=1e-4)
    assert dy == pytest.approx(num_dy, rel=1e-4)
    assert ox == pytest.approx(-0.5) and oy == pytest.approx(-0.5)


def test_outside_the_grid_reads_zero() -> None:
    g = OccupancyGrid(0.1, size_m=1.0)
    out = g.interpolate(np.array([[50.0, 0.0], [0.0, -50.0]]))
    assert np.all(out == 0.0)


def test_ray_trace_marks_free_cells_and_the_hit_cell_once_per_scan() -> None:
    prm = GridParams()
    g = OccupancyGrid(0.1, size_m=4.0, params=prm)
    ends = np.array([[1.05, 0.05], [1.05, 0.05]])     # two beams on the same cell
    g.update((0.05, 0.05), ends)
    iy = g.world_to_cell(np.array([[0.05, 0.05]]))[0, 1]
    ix0 = g.world_to_cell(np.array([[0.05, 0.05]]))[0, 0]
    ixh = g.world_to_cell(np.array([[1.05, 0.05]]))[0, 0]
    row = g.logodds[iy]
    assert row[ixh] == pytest.approx(prm.l_occ)
    assert np.allclose(row[ix0:ixh], prm.l_free)        # once, not twice
    assert np.count_nonzero(g.logodds) == ixh - ix0 + 1
    # a free-only (no return) ray does not mark its end cell occupied
    g2 = OccupancyGrid(0.1, size_m=4.0, params=prm)
    g2.update((0.05, 0.05), ends[:1], hit=np.array([False]))
    assert g2.logodds.max() == 0.0 and g2.logodds.min() == pytest.approx(prm.l_free)


def test_hit_beats_free_within_one_scan_and_values_are_clamped() -> None:
    prm = GridParams(l_min=-1.0, l_max=1.5)
    g = OccupancyGrid(0.1, size_m=4.0, params=prm)
    # beam 1 passes through (0.55, 0.05); beam 2 ends there
    for _ in range(5):
        g.update((0.05, 0.05), np.array([[1.05, 0.05], [0.55, 0.05]]))
    c = g.world_to_cell(np.array([[0.55, 0.05], [0.25, 0.05]]))
    assert g.logodds[c[0, 1], c[0, 0]] == pytest.approx(1.5)     # clamped at l_max
    assert g.logodds[c[1, 1], c[1, 0]] == pytest.approx(-1.0)    # clamped at l_min


def test_growth_keeps_cells_in_place_and_origin_aligned() -> None:
    g = OccupancyGrid(0.05, size_m=2.0, grow_chunk=16)
    g.update((0.0, 0.0), np.array([[0.5, 0.3]]))
    before = g.to_int8()
    world_pts = g.cell_center(*np.nonzero(before >= 0)[::-1])
    ny, nx = g.shape
    grew = g.update((0.0, 0.0), np.array([[-7.3, 4.2]]))
    assert grew > 0
    assert g.shape[0] > ny and g.shape[1] > nx
    ox, oy = g.origin
    assert (ox / 0.05) == pytest.approx(round(ox / 0.05)) and (oy / 0.05) == pytest.approx(
        round(oy / 0.05))
    # every cell known before still holds its value at the same world place
    c = g.world_to_cell(world_pts)
    old_vals = before[before >= 0]
    new_vals = g.to_int8()[c[:, 1], c[:, 0]]
    # the second scan crosses some old cells; those only got more free evidence
    assert np.all(new_vals <= old_vals)
    assert np.count_nonzero(new_vals == old_vals) > 0.8 * len(old_vals)
    assert (g.shape[0] - ny) % 16 == 0 and (g.shape[1] - nx) % 16 == 0


def test_int8_export_convention() -> None:
    g = OccupancyGrid(0.1, size_m=1.0)
    g.logodds[0, 0] = logodds(0.9)
    g.logodds[0, 1] = logodds(0.2)
    out = g.to_int8()
    assert out.dtype == np.int8
    assert out[0, 0] == 90 and out[0, 1] == 20 and out[5, 5] == -1


def test_multires_levels_double_in_resolution_and_all_get_updated() -> None:
    m = MultiResGrid(levels=3, finest=0.05, size_m=4.0)
    assert [g.resolution for g in m.levels] == pytest.approx([0.05, 0.1, 0.2])
    m.update((0.0, 0.0), np.array([[1.0, 1.0]]))
    assert all(g.logodds.max() > 0 for g in m.levels)


def test_bad_input_raises_clear_errors() -> None:
    with pytest.raises(ValueError):
        OccupancyGrid(0.0)
    with pytest.raises(ValueError):
        GridParams(p_free=0.6)
    g = OccupancyGrid(0.1, size_m=1.0)
    with pytest.raises(ValueError):
        g.update((0.0, 0.0), np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError):
        g.update((0.0, 0.0), np.array([[1.0, 1.0]]), hit=np.array([True, False]))
