"""Exact shortest path on the inflated grid: A* over a lazily built visibility graph.

The blocked region of the inflated grid is a union of square cells, so a shortest free path is a
polyline that bends only at *convex corners* of that region (grid vertices with exactly one of
their four cells blocked).  Each corner is nudged a hair into free space; A* with the Euclidean
heuristic then expands corners, testing line of sight from the expanded corner to every
unclosed one in one vectorised :meth:`ValidityChecker.segments_valid` call.  The result is the
benchmark's reference "optimal cost" (up to the checker's own boundary conventions).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from .problem import PlanningProblem, ValidityChecker, path_length, prepare

_NUDGE = 1e-4  # cells


def convex_corners(checker: ValidityChecker) -> np.ndarray:
    """ENU positions (K, 2) of convex corners of the blocked region, nudged into free space."""
    blocked = ~checker.free
    padded = np.pad(blocked, 1, constant_values=False)
    # Element (r, c) of these (H+1, W+1) views is grid vertex (x = c, y = r) in cell units: the
    # corner shared by grid cells (r-1, c-1) sw, (r-1, c) se, (r, c-1) nw and (r, c) ne.
    sw, se = padded[:-1, :-1], padded[:-1, 1:]
    nw, ne = padded[1:, :-1], padded[1:, 1:]
    count = sw.astype(np.int8) + se + nw + ne
    pts = []
    for cell, sx, sy in ((sw, 1, 1), (se, -1, 1), (nw, 1, -1), (ne, -1, -1)):
        r, c = np.nonzero((count == 1) & cell)  # convex corner; nudge away from the blocked cell
        pts.append(np.stack([c + sx * _NUDGE, r + sy * _NUDGE], axis=1).astype(float))
    v = np.concatenate(pts)
    xy = checker.origin + v * checker.resolution
    ok = checker.points_valid(xy)
    return xy[ok]


def optimal_path(problem: PlanningProblem, checker: ValidityChecker | None = None) -> tuple[float, np.ndarray]:
    """Shortest collision-free path (cost m, (N, 2) path); ``(inf, empty)`` when none exists."""
    checker, reason = prepare(problem, checker)
    if reason or checker is None:
        return math.inf, np.zeros((0, 2))
    start = np.asarray(problem.start, dtype=float)
    goal = np.asarray(problem.goal, dtype=float)
    if checker.segment_valid(start, goal):
        return float(np.hypot(*(goal - start))), np.stack([start, goal])
    nodes = np.vstack([start, goal, convex_corners(checker)])
    n = len(nodes)
    h = np.hypot(*(nodes - goal).T)
    g = np.full(n, math.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=bool)
    g[0] = 0.0
    heap = [(h[0], 0)]
    while heap:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == 1:
            break
        cand = np.flatnonzero(~closed)
        d = np.hypot(*(nodes[cand] - nodes[u]).T)
        better = g[u] + d < g[cand] - 1e-12
        cand, d = cand[better], d[better]
        if len(cand) == 0:
            continue
        vis = checker.segments_valid(nodes[u], nodes[cand])
        for v, dv in zip(cand[vis], d[vis]):
            g[v] = g[u] + dv
            parent[v] = u
            heapq.heappush(heap, (g[v] + h[v], int(v)))
    if not closed[1]:
        return math.inf, np.zeros((0, 2))
    idx = [1]
    while idx[-1] != 0:
        idx.append(int(parent[idx[-1]]))
    path = nodes[idx[::-1]]
    path[0], path[-1] = start, goal
    return path_length(path), path
