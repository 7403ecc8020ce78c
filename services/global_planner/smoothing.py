"""Path post-processing that never leaves free space.

* :func:`shortcut` - triangle-inequality node removal (RRT*-Smart's "path optimisation"):
  from each kept node jump to the farthest later node in direct line of sight.
* :func:`tube_shortest` - the shortest polyline through the path's vertices and the convex
  corners of the inflated obstacles within a narrow tube around it (A* over their visibility
  graph): the path pulled taut around the corners it passes, i.e. the shortest path of
  (about) its homotopy class.
* :func:`smooth` - the optional final pass: shortcut, then tube_shortest.  Every edge is
  segment-checked, so the result is collision-free whenever the input is, and its length
  never increases.
"""

from __future__ import annotations

import numpy as np

from .optimal import visibility_astar
from .problem import ValidityChecker, path_length


def shortcut(path: np.ndarray, checker: ValidityChecker) -> np.ndarray:
    """Greedy triangle-inequality pruning: keep only nodes needed for line of sight."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) <= 2:
        return p.copy()
    keep = [0]
    i = 0
    last = len(p) - 1
    while i < last:
        later = p[i + 1:]
        ok = checker.segments_valid(p[i], later)
        ok[0] = True  # the existing edge i -> i+1 is free by construction
        j = i + 1 + int(np.flatnonzero(ok)[-1])
        keep.append(j)
        i = j
    return p[keep]


def smooth(path: np.ndarray, checker: ValidityChecker, tube_m: float = 0.6) -> np.ndarray:
    """The optional final pass: :func:`shortcut`, then :func:`tube_shortest`.

    Never longer than the input and never leaves free space (every edge is segment-checked).
    """
    return tube_shortest(shortcut(path, checker), checker, tube_m)


def point_polyline_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (K,) from each point to an (N, 2) polyline, metres."""
    pts = np.asarray(points, dtype=float).reshape(-1, 1, 2)
    a, b = path[:-1][None], path[1:][None]
    ab = b - a
    denom = np.maximum(np.einsum("...i,...i->...", ab, ab), 1e-18)
    t = np.clip(np.einsum("...i,...i->...", pts - a, ab) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.hypot(*(pts - closest).transpose(2, 0, 1)).min(axis=1)


def tube_shortest(path: np.ndarray, checker: ValidityChecker, tube_m: float = 1.0) -> np.ndarray:
    """Shortest path through the path's own vertices and the obstacle corners near it.

    Nodes are the input vertices plus the convex corners of the inflated obstacles lying
    within ``tube_m`` of the input path; A* over their visibility graph returns the shortest
    polyline among them.  The input path itself is in that graph, so the result is never
    longer, and every edge is segment-checked, so it never leaves free space.  Because the
    tube is narrow the search refines the path within (about) its homotopy class; it does not
    search the map.
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) <= 2:
        return p.copy()
    corners = checker.convex_corners()
    if len(corners):
        corners = corners[point_polyline_distance(corners, p) <= tube_m]
    nodes = np.vstack([p[0], p[-1], p[1:-1], corners])
    length = path_length(p)
    cost, best = visibility_astar(nodes, checker, bound=length * (1.0 + 1e-9))
    if not np.isfinite(cost) or cost >= length:
        return p.copy()
    return best
