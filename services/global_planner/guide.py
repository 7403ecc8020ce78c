"""A cost-aware guide for the RRT* family when unknown space costs more than mapped free space.

With ``unknown_cost > 1`` the objective (:meth:`.problem.ValidityChecker.path_cost`) may prefer a
detour through mapped free space to the straight line through unknown space.  The family's
search starts from the straight-to-goal connection and its convergence rule (no 0.1 % gain in
100 iterations) rarely lets it leave that first homotopy class for a cheaper one far off the
line, so a weighted search is seeded with this guide: A* over a coarse copy of the checker's
grid (a coarse cell is blocked if any of its cells is, and costs ``1 + (k - 1) x`` its unknown
fraction per metre; 8-connected without cutting corners, so the guide is collision-free on the
fine grid too).  The planner takes it as its first solution and RRT*-Smart's first beacons, then
improves on it as usual; without unknown cells (or with ``unknown_cost = 1``) it is never used.
"""

from __future__ import annotations

import heapq
import math

import numba as nb
import numpy as np

from .problem import ValidityChecker

MAX_GUIDE_CELLS = 100_000
"""The guide grid is at most about this many cells (its cell a multiple of the checker's)."""

_SQRT2 = math.sqrt(2.0)


@nb.njit(cache=True)
def _astar(blocked, weight, sr, sc, gr, gc):  # pragma: no cover - compiled
    """Cell indices (row * W + col) from start to goal on an 8-connected grid (empty: none).
    Edge cost: step length (1 or sqrt 2 cells) x the mean weight of its two cells; heuristic:
    Euclidean distance (admissible, every weight >= 1)."""
    h, w = blocked.shape
    n = h * w
    g = np.full(n, np.inf)
    prev = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    s, t = sr * w + sc, gr * w + gc
    g[s] = 0.0
    heap = [(math.hypot(gr - sr, gc - sc), s)]
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == t:
            break
        r, c = u // w, u % w
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                rr, cc = r + dr, c + dc
                if rr < 0 or cc < 0 or rr >= h or cc >= w or blocked[rr, cc]:
                    continue
                if dr != 0 and dc != 0 and (blocked[r, cc] or blocked[rr, c]):
                    continue              # no corner cutting: the diagonal's 2 x 2 block is free
                v = rr * w + cc
                if closed[v]:
                    continue
                step = _SQRT2 if dr != 0 and dc != 0 else 1.0
                nd = g[u] + step * 0.5 * (weight[r, c] + weight[rr, cc])
                if nd < g[v]:
                    g[v] = nd
                    prev[v] = u
                    heapq.heappush(heap, (nd + math.hypot(gr - rr, gc - cc), v))
    if not closed[t]:
        return np.empty(0, dtype=np.int64)
    m, v = 1, t
    while v != s:
        v = prev[v]
        m += 1
    out = np.empty(m, dtype=np.int64)
    v = t
    for i in range(m - 1, -1, -1):
        out[i] = v
        v = prev[v]
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the search outside any timed loop."""
    _astar(np.zeros((3, 3), dtype=np.bool_), np.ones((3, 3)), 0, 0, 2, 2)


def cost_guide(checker: ValidityChecker, start: np.ndarray, goal: np.ndarray,
               max_cells: int = MAX_GUIDE_CELLS) -> np.ndarray | None:
    """A collision-free (N, 2) path start -> goal that is (near) cheapest under the checker's
    cost field at a coarse resolution, or None (no way at that resolution, start or goal in a
    blocked coarse cell)."""
    h, w = checker.shape
    q = max(1, int(math.ceil(math.sqrt(h * w / max_cells))))
    H, W = -(-h // q), -(-w // q)
    free = np.zeros((H * q, W * q), dtype=bool)
    free[:h, :w] = checker.free
    blocked = ~free.reshape(H, q, W, q).all(axis=(1, 3))
    k = float(getattr(checker, "unknown_cost", 1.0))
    if getattr(checker, "weighted", False):
        unk = np.zeros((H * q, W * q), dtype=np.float64)
        unk[:h, :w] = checker._unknown
        weight = 1.0 + (k - 1.0) * unk.reshape(H, q, W, q).mean(axis=(1, 3))
    else:
        weight = np.ones((H, W))
    cell = q * checker.resolution
    o = checker.origin
    (sc, sr), (gc, gr) = (np.floor((np.asarray(p, dtype=float) - o) / cell).astype(int) for p in (start, goal))
    if not (0 <= sr < H and 0 <= sc < W and 0 <= gr < H and 0 <= gc < W) or blocked[sr, sc] or blocked[gr, gc]:
        return None
    idx = _astar(np.ascontiguousarray(blocked), np.ascontiguousarray(weight), int(sr), int(sc), int(gr), int(gc))
    if len(idx) == 0:
        return None
    rows, cols = idx // W, idx % W
    centres = o + (np.stack([cols, rows], axis=1) + 0.5) * cell
    path = np.vstack([np.asarray(start, dtype=float), centres[1:-1], np.asarray(goal, dtype=float)])
    return path if checker.path_valid(path) else None
