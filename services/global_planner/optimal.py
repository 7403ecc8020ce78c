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


def convex_corners(checker: ValidityChecker) -> np.ndarray:
    """ENU positions (K, 2) of convex corners of the blocked region, nudged into free space."""
    return checker.convex_corners()

def optimal_path(problem: PlanningProblem, checker: ValidityChecker | None = None,
                 bitangent: bool = True) -> tuple[float, np.ndarray]:
    """Shortest collision-free path (cost m, (N, 2) path); ``(inf, empty)`` when none exists.

    ``bitangent=False`` searches the full visibility graph (slower, same answer; for tests).
    """
    checker, refusal = prepare(problem, checker)
    if refusal is not None or checker is None:
        return math.inf, np.zeros((0, 2))
    start = np.asarray(problem.start, dtype=float)
    goal = np.asarray(problem.goal, dtype=float)
    if checker.segment_valid(start, goal):
        return float(np.hypot(*(goal - start))), np.stack([start, goal])
    nodes = np.vstack([start, goal, checker.convex_corners()])
    signs = np.concatenate([[0.0, 0.0], checker.corner_signs()])
    return visibility_astar(nodes, checker, signs=signs if bitangent else None)


def visibility_astar(nodes: np.ndarray, checker: ValidityChecker, bound: float = math.inf,
                     signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """A* from ``nodes[0]`` to ``nodes[1]`` over the visibility graph of ``nodes``.

    Edges are tested lazily: expanding a node checks line of sight to every unclosed node that
    it would improve, in one vectorised call, after testing the goal itself.  Nodes that cannot
    lie on a path shorter than ``bound`` or than the best goal cost found so far
    (``g + d + h >= limit``) are never tested.  With ``signs`` (0 for free points, the corner
    orientation of :meth:`ValidityChecker.corner_signs` for corners) only bitangent edges are
    considered: an edge must not cut into the blocked cell at either of its corner ends.  Returns ``(inf, empty)`` if no path
    (shorter than ``bound``) exists.
    """
    goal = nodes[1]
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
        d_goal = float(np.hypot(*(goal - nodes[u])))
        if g[u] + d_goal < g[1] - 1e-12 and checker.segment_valid(nodes[u], goal):
            g[1] = g[u] + d_goal  # goal in sight first: its cost bounds every other candidate
            parent[1] = u
            heapq.heappush(heap, (g[1], 1))
        limit = min(bound, g[1])
        cand = np.flatnonzero(~closed)
        cand = cand[cand != 1]
        delta = nodes[cand] - nodes[u]
        d = np.hypot(delta[:, 0], delta[:, 1])
        better = (g[u] + d < g[cand] - 1e-12) & (g[u] + d + h[cand] < limit - 1e-12)
        if signs is not None:
            cross = delta[:, 0] * delta[:, 1]
            better &= (signs[u] * cross <= 1e-12) & (signs[cand] * cross <= 1e-12)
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
    return path_length(path), path
