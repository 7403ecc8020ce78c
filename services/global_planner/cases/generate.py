"""Large, hard benchmark maps, generated from a seed: mazes, rooms and random fields.

The shipped cases (``cases.json``) are the simulator's worlds, 15-35 m across.  The users' maps are
campuses and building sites of hundreds of metres, and the planner has to stay near-optimal on
them within its time budget, so the benchmark also plans on maps of at least 1000 x 1000 cells,
drawn here (nothing external, nothing stored but this code: the same ``kind``, ``size``,
``resolution`` and ``seed`` give the same grid on every machine).

* ``maze``: a braided maze: a random spanning tree of square cells (depth-first, iterative),
  then a fraction ``loops`` of the remaining inner walls knocked out, so several ways exist and
  the shortest is not the first one a search finds.
* ``rooms``: a building floor: a lattice of rooms, each inner wall with one or two doors at
  random places, a few walls left open.
* ``field``: an open yard or orchard: random discs and rotated boxes, no structure.

Every kind can carry patches of unknown space (``unknown_patches``: discs of -1 cells, drawn
over free cells only), to exercise ``unknown = "free" | "occupied"``.  A generated case entry in
``cases.json`` is ``{"name", "generate": {"kind", "size", "resolution", "seed", ...},
"start", "goal", "inflate_m"[, "unknown"]}``; start and goal are metres in the map frame, whose
origin is the map's south-west corner.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

KINDS = ("maze", "rooms", "field")
FREE, OCCUPIED, UNKNOWN = 0, 100, -1


def generate(kind: str, size: int = 1000, resolution: float = 0.1, seed: int = 0,
             keep_known: tuple[tuple[float, float], ...] = (), **options: Any) -> np.ndarray:
    """The int8 grid (size x size; row 0 south) of one generated map.  ``options`` are the kind's
    own (see the functions below) plus ``unknown_patches`` (count) and ``unknown_radius_m``; no
    patch covers the points ``keep_known`` (metres: the case's start and goal)."""
    if kind not in KINDS:
        raise ValueError(f"unknown map kind {kind!r}; known: {', '.join(KINDS)}")
    if size < 50:
        raise ValueError(f"size must be >= 50 cells, got {size}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be finite and > 0, got {resolution!r}")
    rng = np.random.default_rng(seed)
    patches = int(options.pop("unknown_patches", 0))
    patch_r = float(options.pop("unknown_radius_m", 4.0))
    if kind == "field":
        options["keep_free"] = keep_known
    grid = {"maze": _maze, "rooms": _rooms, "field": _field}[kind](rng, size, resolution, **options)
    if patches:
        _unknown_patches(grid, rng, resolution, patches, patch_r, keep_known)
    return grid


def from_spec(spec: Mapping[str, Any], keep_known: tuple[tuple[float, float], ...] = ()) -> np.ndarray:
    """:func:`generate` from a case's ``generate`` table."""
    kw = dict(spec, keep_known=tuple(keep_known))
    try:
        kind = str(kw.pop("kind"))
    except KeyError:
        raise ValueError("a generated case needs generate.kind") from None
    return generate(kind, **kw)


def _frame(grid: np.ndarray, span: int, t: int) -> np.ndarray:
    """Close what the lattice of ``span`` cells leaves of the square, and the border (``t`` thick)."""
    grid[span:, :] = OCCUPIED
    grid[:, span:] = OCCUPIED
    grid[:t, :] = grid[-t:, :] = grid[:, :t] = grid[:, -t:] = OCCUPIED
    return grid


def _maze(rng: np.random.Generator, size: int, res: float, cell_m: float = 5.0, wall_m: float = 0.3,
          loops: float = 0.15) -> np.ndarray:
    """Braided maze of square cells ``cell_m`` wide (walls ``wall_m`` thick, centred on the lattice
    lines), a random depth-first spanning tree plus ``loops`` of the other inner walls removed."""
    grid = np.zeros((size, size), dtype=np.int8)
    pitch = cell_m / res
    n = max(2, int(size // pitch))
    t = max(1, int(round(wall_m / res)))
    # walls: east[i, j] between cell (i, j) and (i, j + 1); north[i, j] between (i, j) and (i + 1, j)
    east = np.ones((n, n - 1), dtype=bool)
    north = np.ones((n - 1, n), dtype=bool)
    seen = np.zeros((n, n), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [(a, b) for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))
                if 0 <= a < n and 0 <= b < n and not seen[a, b]]
        if not nbrs:
            stack.pop()
            continue
        a, b = nbrs[int(rng.integers(len(nbrs)))]
        if a == i:
            east[i, min(j, b)] = False
        else:
            north[min(i, a), j] = False
        seen[a, b] = True
        stack.append((a, b))
    east &= rng.random(east.shape) >= loops
    north &= rng.random(north.shape) >= loops
    edge = lambda k: int(round(k * pitch))  # noqa: E731 - the lattice line k in cells
    for i in range(n):
        for j in range(n - 1):
            if east[i, j]:
                c = edge(j + 1)
                grid[edge(i):edge(i + 1) + t, max(c - t // 2, 0):c - t // 2 + t] = OCCUPIED
    for i in range(n - 1):
        for j in range(n):
            if north[i, j]:
                r = edge(i + 1)
                grid[max(r - t // 2, 0):r - t // 2 + t, edge(j):edge(j + 1) + t] = OCCUPIED
    return _frame(grid, edge(n), t)


def _rooms(rng: np.random.Generator, size: int, res: float, room_m: float = 12.0, wall_m: float = 0.3,
           door_m: float = 2.4, open_walls: float = 0.1) -> np.ndarray:
    """A floor of square rooms ``room_m`` wide; every inner wall has one door (a second with
    probability 1/3) ``door_m`` wide at a random place, and ``open_walls`` of them are not built."""
    grid = np.zeros((size, size), dtype=np.int8)
    pitch = room_m / res
    n = max(2, int(size // pitch))
    t = max(1, int(round(wall_m / res)))
    door = int(round(door_m / res))
    edge = lambda k: int(round(k * pitch))  # noqa: E731

    def wall(line: int, a: int, b: int, vertical: bool) -> None:
        if rng.random() < open_walls:
            return
        seg = np.ones(b - a, dtype=bool)
        for _ in range(1 + int(rng.random() < 1 / 3)):
            lo = int(rng.integers(t + 1, max(t + 2, b - a - door - t)))
            seg[lo:lo + door] = False
        lo_line = max(line - t // 2, 0)
        for k in np.flatnonzero(seg):
            if vertical:
                grid[a + k, lo_line:lo_line + t] = OCCUPIED
            else:
                grid[lo_line:lo_line + t, a + k] = OCCUPIED

    for i in range(n):
        for j in range(1, n):
            wall(edge(j), edge(i), edge(i + 1), vertical=True)
    for i in range(1, n):
        for j in range(n):
            wall(edge(i), edge(j), edge(j + 1), vertical=False)
    return _frame(grid, edge(n), t)


def _field(rng: np.random.Generator, size: int, res: float, density: float = 0.12,
           min_m: float = 0.5, max_m: float = 3.0, keep_free: tuple[tuple[float, float], ...] = ()) -> np.ndarray:
    """Random discs (radius U[min_m, max_m] / 2) and rotated boxes (sides U[min_m, max_m]) until
    ``density`` of the area is covered; none within ``max_m`` + 1 m of a ``keep_free`` point."""
    grid = np.zeros((size, size), dtype=np.int8)
    ys, xs = np.mgrid[0:size, 0:size]
    xs = (xs + 0.5) * res
    ys = (ys + 0.5) * res
    extent = size * res
    target = density * size * size
    while np.count_nonzero(grid) < target:
        cx, cy = rng.uniform(0, extent, 2)
        a, b = rng.uniform(min_m, max_m, 2)
        if any(math.hypot(cx - x, cy - y) <= max_m + 1.0 for x, y in keep_free):
            continue
        reach = int(math.ceil(max(a, b) / res)) + 1
        r0, c0 = int(cy / res), int(cx / res)
        sl = (slice(max(r0 - reach, 0), r0 + reach + 1), slice(max(c0 - reach, 0), c0 + reach + 1))
        dx, dy = xs[sl] - cx, ys[sl] - cy
        if rng.random() < 0.5:
            inside = dx * dx + dy * dy <= (0.5 * a) ** 2
        else:
            th = rng.uniform(0, math.pi)
            u = dx * math.cos(th) + dy * math.sin(th)
            v = -dx * math.sin(th) + dy * math.cos(th)
            inside = (np.abs(u) <= 0.5 * a) & (np.abs(v) <= 0.5 * b)
        grid[sl][inside] = OCCUPIED
    return grid


def _unknown_patches(grid: np.ndarray, rng: np.random.Generator, res: float, count: int, radius_m: float,
                     keep_known: tuple[tuple[float, float], ...]) -> None:
    size = grid.shape[0]
    r = int(math.ceil(radius_m / res))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = xx * xx + yy * yy <= r * r
    for _ in range(count):
        r0, c0 = (int(v) for v in rng.integers(r, size - r, 2))
        if any(math.hypot((c0 + 0.5) * res - x, (r0 + 0.5) * res - y) <= 2 * radius_m for x, y in keep_known):
            continue
        block = grid[r0 - r:r0 + r + 1, c0 - r:c0 + r + 1]
        block[disc & (block == FREE)] = UNKNOWN
