"""Dirty-tile deltas: applying a delta to the old grid gives the new one exactly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav.services.mapper.grid import OccupancyGrid
from zenav.services.mapper.tiles import GridDelta, Tile, apply_delta, diff_tiles, embed

pytestmark = pytest.mark.timeout(60)


def _random_grid(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    g = rng.integers(-1, 101, size=shape).astype(np.int8)
    g[rng.random(shape) < 0.5] = -1
    return g


def test_unchanged_grid_gives_an_empty_delta() -> None:
    rng = np.random.default_rng(0)
    g = _random_grid(rng, (100, 130))
    d = diff_tiles(g, (3, -4), g.copy(), (3, -4), tile=32)
    assert d.tiles == () and d.nbytes == 0
    assert np.array_equal(apply_delta(g, (3, -4), d), g)


def test_only_dirty_tiles_are_sent() -> None:
    rng = np.random.default_rng(1)
    old = _random_grid(rng, (128, 128))
    new = old.copy()
    new[5, 5] = 77 if new[5, 5] != 77 else 12
    new[100, 70] = -1 if new[100, 70] != -1 else 50
    d = diff_tiles(old, (0, 0), new, (0, 0), tile=32)
    assert {(t.ty, t.tx) for t in d.tiles} == {(0, 0), (3, 2)}
    assert np.array_equal(apply_delta(old, (0, 0), d), new)


def test_growth_and_origin_shift_of_a_real_grid() -> None:
    g = OccupancyGrid(0.05, size_m=3.0, grow_chunk=16)
    g.update((0.0, 0.0), np.array([[1.0, 0.5], [-0.7, 1.1], [0.3, -1.2]]))
    old, old_origin = g.to_int8(), g.origin_cells
    g.update((0.0, 0.0), np.array([[-6.0, 4.0], [5.0, -3.0]]))     # grows on all sides
    new, new_origin = g.to_int8(), g.origin_cells
    assert new.shape != old.shape and new_origin != old_origin
    d = diff_tiles(old, old_origin, new, new_origin, tile=64)
    assert np.array_equal(apply_delta(old, old_origin, d), new)
    full = diff_tiles(None, None, new, new_origin, tile=64)
    assert np.array_equal(apply_delta(None, None, full), new)
    assert d.nbytes <= full.nbytes


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       old_shape=st.tuples(st.integers(1, 90), st.integers(1, 90)),
       new_shape=st.tuples(st.integers(1, 90), st.integers(1, 90)),
       shift=st.tuples(st.integers(-60, 60), st.integers(-60, 60)),
       tile=st.sampled_from([7, 16, 32, 64]))
def test_delta_roundtrip_is_exact_for_any_growth_or_shift(
        seed: int, old_shape: tuple[int, int], new_shape: tuple[int, int],
        shift: tuple[int, int], tile: int) -> None:
    rng = np.random.default_rng(seed)
    old = _random_grid(rng, old_shape)
    old_origin = (10, -20)
    new_origin = (old_origin[0] + shift[0], old_origin[1] + shift[1])
    new = embed(old, old_origin, new_shape, new_origin)
    mask = rng.random(new_shape) < 0.05
    new[mask] = rng.integers(-1, 101, size=int(mask.sum())).astype(np.int8)
    d = diff_tiles(old, old_origin, new, new_origin, tile=tile)
    assert np.array_equal(apply_delta(old, old_origin, d), new)


def test_corrupt_deltas_raise() -> None:
    g = np.zeros((10, 10), dtype=np.int8)
    bad = GridDelta((10, 10), (0, 0), 8, (Tile(0, 0, 8, 8, b"not zlib"),))
    import zlib
    with pytest.raises(zlib.error):
        apply_delta(g, (0, 0), bad)
    outside = GridDelta((10, 10), (0, 0), 8, (Tile(5, 0, 8, 8, zlib.compress(bytes(64))),))
    with pytest.raises(ValueError):
        apply_delta(g, (0, 0), outside)
    with pytest.raises(ValueError):
        diff_tiles(g, (0, 0), g.astype(np.int16), (0, 0))   # type: ignore[arg-type]


def test_delta_tracker_replays_a_growing_map_exactly() -> None:
    from zenav.services.mapper.tiles import DeltaTracker

    g = OccupancyGrid(0.05, size_m=2.0, grow_chunk=32)
    tracker = DeltaTracker(tile=32)
    received: np.ndarray | None = None
    received_origin: tuple[int, int] | None = None
    rng = np.random.default_rng(4)
    for k in range(6):
        ends = rng.uniform(-1.5 - k, 1.5 + k, size=(40, 2))
        g.update((0.0, 0.0), ends)
        d = tracker.delta(g.to_int8(), g.origin_cells)
        assert d is not None
        received = apply_delta(received, received_origin, d)
        received_origin = d.origin_cells
        assert np.array_equal(received, g.to_int8())
    assert tracker.delta(g.to_int8(), g.origin_cells) is None      # nothing changed
    tracker.reset()
    full = tracker.delta(g.to_int8(), g.origin_cells)
    assert full is not None and np.array_equal(apply_delta(None, None, full), g.to_int8())
