"""The quick coarse search that seeds the RRT* family: its path is a search's first solution
and RRT*-Smart's first beacons, and the planner improves on it as usual.

Both searches run on a coarse copy of the checker's grid (a coarse cell is blocked if any of
its cells is; no corner cutting), so the guide is collision-free on the fine grid too.

* A plain length objective (Modified RRT*-Smart, ``RRTConfig.guide = "always"``): Lazy Theta*,
  any-angle, so the corridor it picks is the one a straight-line metric prefers.  On a large map
  sampling alone does not find that corridor within a budget.
* A weighted objective (``unknown_cost > 1``, every planner of the family): 8-connected A* where
  a coarse cell costs ``1 + (k - 1) x`` its unknown fraction per metre.  The objective
  (:meth:`.problem.ValidityChecker.path_cost`) may prefer a detour through mapped free space to
  the straight line through unknown space, and without the guide the family stays in the
  straight line's homotopy class.
"""

from __future__ import annotations

import heapq
import math

import numba as nb
import numpy as np

from .problem import ValidityChecker

MAX_GUIDE_CELLS = 250_000
"""The guide grid is at most about this many cells (its cell a multiple of the checker's)."""
GUIDE_CELL_M = 0.2
"""... and its cells are at least about this wide: finer buys nothing a taut path needs (0.2 m
keeps a 0.4 m gap between inflated obstacles open), and costs time on small maps."""

_SQRT2 = math.sqrt(2.0)


@nb.njit(cache=True)
def _coarse_blocked(free, q):  # pragma: no cover - compiled
    """(ceil(h / q), ceil(w / q)) mask: a coarse cell is blocked unless all its cells are free
    (cells beyond the grid's edge count as blocked)."""
    h, w = free.shape
    H, W = -(-h // q), -(-w // q)
    out = np.ones((H, W), dtype=np.bool_)
    for R in range(H):
        for C in range(W):
            r0, c0 = R * q, C * q
            if r0 + q > h or c0 + q > w:
                continue
            ok = True
            for r in range(r0, r0 + q):
                for c in range(c0, c0 + q):
                    if not free[r, c]:
                        ok = False
                        break
                if not ok:
                    break
            out[R, C] = not ok
    return out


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


@nb.njit(cache=True)
def _visible(blocked, x0, y0, x1, y1):  # pragma: no cover - compiled
    """The straight segment (x0, y0) -> (x1, y1), in cell units, crosses no blocked cell of the
    coarse grid (exact traversal; a corner crossing needs both cells beside it free)."""
    h, w = blocked.shape
    dx, dy = x1 - x0, y1 - y0
    c, r = int(math.floor(x0)), int(math.floor(y0))
    c1, r1 = int(math.floor(x1)), int(math.floor(y1))
    if r < 0 or c < 0 or r >= h or c >= w or blocked[r, c]:
        return False
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    tdx = abs(1.0 / dx) if dx != 0 else math.inf
    tdy = abs(1.0 / dy) if dy != 0 else math.inf
    tx = ((c + 1 - x0) if dx > 0 else (x0 - c)) * tdx if dx != 0 else math.inf
    ty = ((r + 1 - y0) if dy > 0 else (y0 - r)) * tdy if dy != 0 else math.inf
    while not (r == r1 and c == c1):
        if min(tx, ty) >= 1.0:
            return True
        if abs(tx - ty) < 1e-12:          # through a corner: both side cells must be free
            if not (0 <= c + sx < w and 0 <= r + sy < h) or blocked[r, c + sx] or blocked[r + sy, c]:
                return False
            c += sx
            r += sy
            tx += tdx
            ty += tdy
        elif tx < ty:
            c += sx
            tx += tdx
        else:
            r += sy
            ty += tdy
        if r < 0 or c < 0 or r >= h or c >= w or blocked[r, c]:
            return False
    return True


@nb.njit(cache=True)
def _lazy_theta(blocked, sx, sy, gx, gy):  # pragma: no cover - compiled
    """Lazy Theta* (Nash, Koenig & Tovey 2010) from point (sx, sy) to (gx, gy), in cell units:
    an any-angle search whose parent pointers skip every cell in line of sight, so its path is
    not bent to the grid's eight directions and the corridor it picks is the one a straight-line
    metric prefers (A* on eight directions misjudges lengths by up to 8 %).  Returns the corner
    points (K, 2) start..goal in cell units (empty: no way)."""
    h, w = blocked.shape
    n = h * w
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    px = np.empty(n)
    py = np.empty(n)
    for i in range(n):
        px[i] = i % w + 0.5
        py[i] = i // w + 0.5
    s = int(math.floor(sy)) * w + int(math.floor(sx))
    t = int(math.floor(gy)) * w + int(math.floor(gx))
    px[s], py[s], px[t], py[t] = sx, sy, gx, gy
    g[s] = 0.0
    parent[s] = s
    heap = [(math.hypot(gx - sx, gy - sy), s)]
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        ur, uc = u // w, u % w
        p = parent[u]
        if p != u and not _visible(blocked, px[p], py[p], px[u], py[u]):
            # the assumed line of sight fails: the best closed neighbour becomes the parent
            best, bp = np.inf, -1
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr, cc = ur + dr, uc + dc
                    if (dr == 0 and dc == 0) or rr < 0 or cc < 0 or rr >= h or cc >= w:
                        continue
                    v = rr * w + cc
                    if not closed[v]:
                        continue
                    e = g[v] + math.hypot(px[u] - px[v], py[u] - py[v])
                    if e < best:
                        best, bp = e, v
            if bp < 0:
                continue
            g[u], parent[u] = best, bp
        closed[u] = True
        if u == t:
            break
        p = parent[u]
        for dr in range(-1, 2):
            for dc in range(-1, 2):
                if dr == 0 and dc == 0:
                    continue
                rr, cc = ur + dr, uc + dc
                if rr < 0 or cc < 0 or rr >= h or cc >= w or blocked[rr, cc]:
                    continue
                if dr != 0 and dc != 0 and (blocked[ur, cc] or blocked[rr, uc]):
                    continue
                v = rr * w + cc
                if closed[v]:
                    continue
                # assume the line of sight from u's parent (checked when v is expanded)
                nd = g[p] + math.hypot(px[v] - px[p], py[v] - py[p])
                if nd < g[v]:
                    g[v] = nd
                    parent[v] = p
                    heapq.heappush(heap, (nd + math.hypot(gx - px[v], gy - py[v]), v))
    if not closed[t]:
        return np.empty((0, 2))
    m, v = 1, t
    while v != s:
        v = parent[v]
        m += 1
    out = np.empty((m, 2))
    v = t
    for i in range(m - 1, -1, -1):
        out[i, 0], out[i, 1] = px[v], py[v]
        v = parent[v]
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the searches outside any timed loop."""
    _astar(np.zeros((3, 3), dtype=np.bool_), np.ones((3, 3)), 0, 0, 2, 2)
    _lazy_theta(np.zeros((3, 3), dtype=np.bool_), 0.5, 0.5, 2.5, 2.5)
    _coarse_blocked(np.ones((4, 4), dtype=np.bool_), 2)


def cost_guide(checker: ValidityChecker, start: np.ndarray, goal: np.ndarray,
               max_cells: int = MAX_GUIDE_CELLS) -> np.ndarray | None:
    """A collision-free (N, 2) path start -> goal that is (near) cheapest under the checker's
    objective at a coarse resolution, or None (no way at that resolution).

    A plain length objective is searched any-angle (:func:`_lazy_theta`), a weighted one with
    the cost field's 8-connected A* (:func:`_astar`).  A start or goal whose coarse cell is
    blocked (near a wall) is joined to the nearest free coarse cell it sees on the fine grid."""
    h, w = checker.shape
    q = max(1, int(math.ceil(math.sqrt(h * w / max_cells))), int(round(GUIDE_CELL_M / checker.resolution)))
    H, W = -(-h // q), -(-w // q)
    blocked = _coarse_blocked(np.ascontiguousarray(checker.free, dtype=np.bool_), q)
    cell = q * checker.resolution
    o = np.asarray(checker.origin, dtype=float)
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    ends = [_entry(checker, blocked, o, cell, p) for p in (start, goal)]
    if ends[0] is None or ends[1] is None:
        return None
    (s_cell, s_lead), (g_cell, g_lead) = ends  # type: ignore[misc]
    if getattr(checker, "weighted", False):
        k = float(getattr(checker, "unknown_cost", 1.0))
        unk = np.zeros((H * q, W * q), dtype=np.float64)
        unk[:h, :w] = checker._unknown
        weight = np.ascontiguousarray(1.0 + (k - 1.0) * unk.reshape(H, q, W, q).mean(axis=(1, 3)))
        idx = _astar(blocked, weight, int(s_cell[1]), int(s_cell[0]), int(g_cell[1]), int(g_cell[0]))
        if len(idx) == 0:
            return None
        mid = o + (np.stack([idx % W, idx // W], axis=1) + 0.5) * cell
    else:
        a = (s_lead - o) / cell if s_lead is not None else (start - o) / cell
        b = (g_lead - o) / cell if g_lead is not None else (goal - o) / cell
        pts = _lazy_theta(blocked, float(a[0]), float(a[1]), float(b[0]), float(b[1]))
        if len(pts) == 0:
            return None
        mid = o + pts * cell
    body = [p for p in (s_lead, *mid[1:-1], g_lead) if p is not None]
    path = np.vstack([start, *body, goal]) if body else np.vstack([start, goal])
    return path if checker.path_valid(path) else None


def _entry(checker: ValidityChecker, blocked: np.ndarray, o: np.ndarray, cell: float,
           p: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
    """The coarse cell (col, row) a search starts or ends in for the point ``p``, and the lead
    point (that cell's centre) when ``p``'s own cell is blocked; None if no free cell within
    three cells is in fine-grid line of sight of ``p``."""
    H, W = blocked.shape
    c, r = (int(v) for v in np.floor((p - o) / cell))
    if 0 <= r < H and 0 <= c < W and not blocked[r, c]:
        return np.array([c, r]), None
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for rr in range(max(r - 3, 0), min(r + 4, H)):
        for cc in range(max(c - 3, 0), min(c + 4, W)):
            if blocked[rr, cc]:
                continue
            centre = o + (np.array([cc, rr]) + 0.5) * cell
            d = float(np.hypot(*(centre - p)))
            if (best is None or d < best[0]) and checker.segment_valid(p, centre):
                best = (d, np.array([cc, rr]), centre)
    return None if best is None else (best[1], best[2])
