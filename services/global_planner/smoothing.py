"""Path post-processing that never leaves free space.

* :func:`shortcut` - triangle-inequality node removal (RRT*-Smart's "path optimisation"):
  from each kept node jump to the farthest later node in direct line of sight.
* :func:`tube_shortest` - the shortest polyline through the path's vertices and the convex
  corners of the inflated obstacles within a narrow tube around it (A* over their visibility
  graph): the path pulled taut around the corners it passes, i.e. the shortest path of
  (about) its homotopy class.
* :func:`pull_taut` - slides vertices toward their neighbours' chord until blocked, so a wide
  detour comes to rest against the obstacle it avoids.
* :func:`smooth` - the optional final pass: shortcut, pull_taut, shortcut, tube_shortest.  Every edge is
  segment-checked, so the result is collision-free whenever the input is, and its length
  never increases.  Under a cost field (a checker that is ``weighted``: unknown cells cost
  ``unknown_cost`` per metre) the pass is :func:`smooth_weighted`: every step must also not
  raise the path's cost, so smoothing never pulls a path off mapped free space into unknown
  space that the planner chose to avoid.

A checker that has compiled ``shortcut(path)``, ``pull_taut(path, sweeps, steps)``,
``near_corners(path, corners, tube_m)`` or ``visibility_astar(nodes, bound, signs)``
methods (:class:`.planners.FastChecker`) gets them used in place of the numpy versions here
and in :mod:`.optimal`; they return the same paths.
"""

from __future__ import annotations

import numpy as np

from .optimal import visibility_astar
from .problem import ValidityChecker, path_length


def shortcut(path: np.ndarray, checker: ValidityChecker) -> np.ndarray:
    """Greedy triangle-inequality pruning: keep only nodes needed for line of sight."""
    compiled = getattr(checker, "shortcut", None)
    if compiled is not None:
        return compiled(path)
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


def pull_taut(path: np.ndarray, checker: ValidityChecker, sweeps: int = 2, steps: int = 6) -> np.ndarray:
    """Slide each interior vertex toward the chord of its neighbours as far as stays free.

    For vertex i the candidate is ``p_i + alpha (c_i - p_i)`` with ``c_i`` the closest point of
    the chord ``p_{i-1} p_{i+1}``; ``alpha`` is found by bisection (``steps`` halvings) so both
    adjacent segments stay free.  A wide detour thus comes to rest against the obstacle it goes
    around, where :func:`tube_shortest` finds that obstacle's corners.  Length never increases
    (the sum of distances to two fixed points is convex along the move and minimal on the chord).
    """
    compiled = getattr(checker, "pull_taut", None)
    if compiled is not None:
        return compiled(path, sweeps, steps)
    p = np.asarray(path, dtype=float).reshape(-1, 2).copy()
    for _ in range(sweeps):
        for i in range(1, len(p) - 1):
            a, b, v = p[i - 1], p[i + 1], p[i]
            ab = b - a
            denom = float(ab @ ab)
            t = 0.0 if denom < 1e-18 else min(1.0, max(0.0, float((v - a) @ ab) / denom))
            move = a + t * ab - v
            if float(move @ move) < 1e-12:
                continue
            if checker.segment_valid(a, v + move) and checker.segment_valid(v + move, b):
                p[i] = v + move
                continue
            lo, hi = 0.0, 1.0
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                q = v + mid * move
                if checker.segment_valid(a, q) and checker.segment_valid(q, b):
                    lo = mid
                else:
                    hi = mid
            if lo > 0.0:
                p[i] = v + lo * move
    return p


def shortcut_weighted(path: np.ndarray, checker: ValidityChecker) -> np.ndarray:
    """:func:`shortcut` under the checker's cost field: from each kept node, the farthest later
    node in line of sight whose chord costs no more than the path between them (the triangle
    inequality of the weighted metric).  Equal to :func:`shortcut` when nothing is weighted."""
    compiled = getattr(checker, "shortcut_weighted", None)
    if compiled is not None:
        return compiled(path)
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) <= 2:
        return p.copy()
    cum = np.concatenate([[0.0], np.cumsum([checker.segment_cost(a, b) for a, b in zip(p[:-1], p[1:])])])
    keep, i, last = [0], 0, len(p) - 1
    while i < last:
        j = last
        while j > i + 1:
            sub = cum[j] - cum[i]
            if checker.segment_cost(p[i], p[j]) <= sub + 1e-9 * max(1.0, sub) and checker.segment_valid(p[i], p[j]):
                break
            j -= 1
        keep.append(j)
        i = j
    return p[keep]


def pull_taut_weighted(path: np.ndarray, checker: ValidityChecker, sweeps: int = 2, steps: int = 6) -> np.ndarray:
    """:func:`pull_taut` under the checker's cost field: a vertex moves toward its neighbours'
    chord (the whole way, else as far as a bisection of ``steps`` halvings finds) only where both
    adjacent segments stay free and their cost does not rise."""
    compiled = getattr(checker, "pull_taut_weighted", None)
    if compiled is not None:
        return compiled(path, sweeps, steps)
    p = np.asarray(path, dtype=float).reshape(-1, 2).copy()
    for _ in range(sweeps):
        for i in range(1, len(p) - 1):
            a, b, v = p[i - 1].copy(), p[i + 1].copy(), p[i].copy()
            ab = b - a
            denom = float(ab @ ab)
            t = 0.0 if denom < 1e-18 else min(1.0, max(0.0, float((v - a) @ ab) / denom))
            move = a + t * ab - v
            if float(move @ move) < 1e-12:
                continue
            base = checker.segment_cost(a, v) + checker.segment_cost(v, b)
            tol = base + 1e-9 * max(1.0, base)

            def ok(q: np.ndarray) -> bool:
                return (checker.segment_cost(a, q) + checker.segment_cost(q, b) <= tol  # noqa: B023
                        and checker.segment_valid(a, q) and checker.segment_valid(q, b))  # noqa: B023

            lo, hi = 0.0, 1.0
            if ok(v + move):
                lo = 1.0
            else:
                for _ in range(steps):
                    mid = 0.5 * (lo + hi)
                    if ok(v + mid * move):
                        lo = mid
                    else:
                        hi = mid
            if lo > 0.0:
                p[i] = v + lo * move
    return p


def smooth_weighted(path: np.ndarray, checker: ValidityChecker, tube_m: float = 0.6) -> np.ndarray:
    """The final pass under a cost field: :func:`shortcut_weighted`, :func:`pull_taut_weighted`,
    :func:`shortcut_weighted`, then :func:`tube_shortest` kept only if it costs no more.

    Never costlier than the input and never leaves free space (every edge is segment-checked).
    """
    p = shortcut_weighted(path, checker)
    p = shortcut_weighted(pull_taut_weighted(p, checker), checker)
    taut = tube_shortest(p, checker, tube_m)
    return taut if checker.path_cost(taut) <= checker.path_cost(p) else p


def smooth(path: np.ndarray, checker: ValidityChecker, tube_m: float = 0.6) -> np.ndarray:
    """The optional final pass: shortcut, :func:`pull_taut`, shortcut, :func:`tube_shortest`.

    Never longer than the input and never leaves free space (every edge is segment-checked).
    A ``weighted`` checker (unknown cells cost more) gets :func:`smooth_weighted` instead.
    """
    if getattr(checker, "weighted", False):
        return smooth_weighted(path, checker, tube_m)
    p = shortcut(path, checker)
    p = shortcut(pull_taut(p, checker), checker)
    return tube_shortest(p, checker, tube_m)


def segment_distances(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (K, N-1) from each point to each segment of an (N, 2) polyline, metres."""
    pts = np.asarray(points, dtype=float).reshape(-1, 1, 2)
    a, b = path[:-1][None], path[1:][None]
    ab = b - a
    denom = np.maximum(np.einsum("...i,...i->...", ab, ab), 1e-18)
    t = np.clip(np.einsum("...i,...i->...", pts - a, ab) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.hypot(*(pts - closest).transpose(2, 0, 1))


def segment_clearance(path: np.ndarray, checker: ValidityChecker) -> np.ndarray:
    """Smallest guaranteed clearance (m) along each segment of a path, sampled every 2 cells.

    Segment i is sampled at ``n_i = max(2, ceil(len_i / step) + 1)`` evenly spaced points
    (ends included); all segments at once.
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    m = len(p) - 1
    if m <= 0:
        return np.zeros(0)
    step = 2.0 * checker.resolution
    d = p[1:] - p[:-1]
    n = np.maximum(2, np.ceil(np.hypot(d[:, 0], d[:, 1]) / step).astype(np.int64) + 1)
    seg = np.repeat(np.arange(m), n)
    first = np.cumsum(n) - n
    frac = (np.arange(len(seg)) - first[seg]) / (n[seg] - 1)  # = np.linspace(0, 1, n_i) per segment
    pts = p[:-1][seg] + d[seg] * frac[:, None]
    row, col = checker.to_cells(pts)
    row = np.clip(row, 0, checker.shape[0] - 1)
    col = np.clip(col, 0, checker.shape[1] - 1)
    out = np.full(m, np.inf)
    np.minimum.at(out, seg, checker.clearance_cells[row, col])
    return out * checker.resolution


def tube_shortest(path: np.ndarray, checker: ValidityChecker, tube_m: float = 0.6) -> np.ndarray:
    """Shortest path through the path's own vertices and the obstacle corners near it.

    Nodes are the input vertices plus the convex corners of the inflated obstacles lying
    within ``tube_m`` plus the segment's own clearance of each segment (so the corners of the
    obstacle a wide detour goes around are included too); A* over their visibility graph returns
    the shortest polyline among them.  The input path itself is in that graph, so the result is
    never longer, and every edge is segment-checked, so it never leaves free space.  The tube
    follows the path, so the search refines the path within (about) its homotopy class; it does
    not search the map.
    """
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) <= 2:
        return p.copy()
    corners, signs = checker.convex_corners(), checker.corner_signs()
    if len(corners):
        compiled_near = getattr(checker, "near_corners", None)
        if compiled_near is not None:
            near = compiled_near(p, corners, tube_m)
        else:
            reach = tube_m + segment_clearance(p, checker)
            near = (segment_distances(corners, p) <= reach[None, :]).any(axis=1)
        corners, signs = corners[near], signs[near]
    nodes = np.vstack([p[0], p[-1], p[1:-1], corners])
    signs = np.concatenate([np.zeros(len(p)), signs])
    length = path_length(p)
    compiled = getattr(checker, "visibility_astar", None)
    if compiled is not None:
        cost, best = compiled(nodes, bound=length * (1.0 + 1e-9), signs=signs)
    else:
        cost, best = visibility_astar(nodes, checker, bound=length * (1.0 + 1e-9), signs=signs)
    if not np.isfinite(cost) or cost >= length:
        return p.copy()
    return best
