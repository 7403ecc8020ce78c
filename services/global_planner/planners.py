"""RRT*, RRT*-Smart and Modified RRT*-Smart on one pure-numpy core, plus a registry.

One tree-growing loop (:class:`RRTStarPlanner`) whose options switch on each paper's additions:

* **RRT*** (Karaman & Frazzoli 2011): sample (goal bias), nearest, steer by a fixed step, choose the
  cheapest collision-free parent in a shrinking radius ``min(gamma sqrt(log n / n), r_max)``,
  rewire neighbours, connect the goal when it is within reach.
* **RRT*-Smart** (Nasir, Islam et al. 2013): once a solution exists, *path optimisation* removes
  redundant nodes by the triangle inequality (:func:`smoothing.shortcut`); the optimised path's
  nodes are *beacons*, and every ``beacon_ratio``-th sample (the biasing ratio) is drawn uniformly
  in a disc of ``beacon_radius_m`` around a random beacon.  Repeated whenever the path improves.
* **Modified RRT*-Smart** (the seed paper, Eq. 4-6): on top of RRT*-Smart, a straight-line check
  from every new node to the goal (connect as soon as the goal is in sight); the new node is steered
  toward the goal (Eq. 4, read as ``u = unit(unit(x_rand - x_near) + w unit(x_goal - x_near))``);
  and the step is random, ``eta * U[1, 5]`` (Eq. 5).  Distance cost, Eq. 6, is the path length.

Termination: one rule, with the same parameters, for every planner of the registry
(:data:`BASE_CONFIGS` sets none of them per planner).  A query stops at the first of

1. the problem's budget (``max_time_s`` and/or ``max_iterations``), or the ``max_nodes`` cap;
2. *convergence*: at least ``patience`` (K = 100) iterations have passed since the first
   solution, and the best cost fell by less than ``min_improvement`` (eps = 1e-3, relative)
   over the last K iterations, i.e. ``c(it) > (1 - eps) c(it - K)``;
3. a cost within ``1 + 1e-9`` of the straight-line lower bound (nothing shorter exists), or at
   most the budget's ``target_cost_m`` when one is set (good enough; the benchmark's
   time-to-near-optimal protocol).

The window counts iterations, not milliseconds, so a run is deterministic for ``problem.seed``
(all randomness from one ``numpy.random.Generator``) whatever the machine's load.  For
experiments ``iterations_after_solution`` adds a hard stop N iterations after the first
solution (off by default; ``zenav bench planners --after-solution N``), and
``patience=None`` turns a planner into an anytime planner that runs for the whole budget.
A final smoothing pass (:func:`smoothing.smooth`) is optional per planner; the registry turns it
on for all three, so their paths are post-processed alike.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numba as nb
import numpy as np

from . import guide, kernels
from .kernels import point_free, segment_cost, segment_free
from .problem import PlanCode, PlanningProblem, PlanResult, ValidityChecker, path_length, prepare
from .smoothing import shortcut, shortcut_weighted, smooth


@nb.njit(cache=True)
def _shortcut_idx(path, free, clear, ox, oy, res):  # pragma: no cover - compiled
    """smoothing.shortcut: indices of the kept nodes (from each kept node, the farthest visible)."""
    last = path.shape[0] - 1
    keep = np.empty(path.shape[0], dtype=np.int64)
    keep[0] = 0
    m, i = 1, 0
    while i < last:
        j = last
        while j > i + 1 and not segment_free(free, clear, ox, oy, res, path[i, 0], path[i, 1],
                                               path[j, 0], path[j, 1]):
            j -= 1
        keep[m] = j
        m += 1
        i = j
    return keep[:m]


@nb.njit(cache=True)
def _pull_taut(p, sweeps, steps, free, clear, ox, oy, res):  # pragma: no cover - compiled
    """smoothing.pull_taut, compiled, in place on a copy ``p``."""
    for _ in range(sweeps):
        for i in range(1, p.shape[0] - 1):
            ax, ay, bx, by, vx, vy = p[i - 1, 0], p[i - 1, 1], p[i + 1, 0], p[i + 1, 1], p[i, 0], p[i, 1]
            abx, aby = bx - ax, by - ay
            denom = abx * abx + aby * aby
            t = 0.0 if denom < 1e-18 else min(1.0, max(0.0, ((vx - ax) * abx + (vy - ay) * aby) / denom))
            mx, my = ax + t * abx - vx, ay + t * aby - vy
            if mx * mx + my * my < 1e-12:
                continue
            qx, qy = vx + mx, vy + my
            if segment_free(free, clear, ox, oy, res, ax, ay, qx, qy) and \
                    segment_free(free, clear, ox, oy, res, qx, qy, bx, by):
                p[i, 0], p[i, 1] = qx, qy
                continue
            lo, hi = 0.0, 1.0
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                qx, qy = vx + mid * mx, vy + mid * my
                if segment_free(free, clear, ox, oy, res, ax, ay, qx, qy) and \
                        segment_free(free, clear, ox, oy, res, qx, qy, bx, by):
                    lo = mid
                else:
                    hi = mid
            if lo > 0.0:
                p[i, 0], p[i, 1] = vx + lo * mx, vy + lo * my
    return p


@nb.njit(cache=True)
def _shortcut_weighted_idx(path, free, clear, unk, k, ox, oy, res):  # pragma: no cover - compiled
    """smoothing.shortcut_weighted: from each kept node, the farthest later node in line of sight
    whose chord costs no more than the path between them."""
    last = path.shape[0] - 1
    cum = np.zeros(path.shape[0])
    for i in range(last):
        cum[i + 1] = cum[i] + segment_cost(unk, k, ox, oy, res, path[i, 0], path[i, 1], path[i + 1, 0], path[i + 1, 1])
    keep = np.empty(path.shape[0], dtype=np.int64)
    keep[0] = 0
    m, i = 1, 0
    while i < last:
        j = last
        while j > i + 1:
            sub = cum[j] - cum[i]
            if segment_cost(unk, k, ox, oy, res, path[i, 0], path[i, 1], path[j, 0], path[j, 1]) <= \
                    sub + 1e-9 * max(1.0, sub) and \
                    segment_free(free, clear, ox, oy, res, path[i, 0], path[i, 1], path[j, 0], path[j, 1]):
                break
            j -= 1
        keep[m] = j
        m += 1
        i = j
    return keep[:m]


@nb.njit(cache=True)
def _pull_taut_weighted(p, sweeps, steps, free, clear, unk, k, ox, oy, res):  # pragma: no cover - compiled
    """smoothing.pull_taut_weighted, compiled, in place on a copy ``p``."""
    for _ in range(sweeps):
        for i in range(1, p.shape[0] - 1):
            ax, ay, bx, by, vx, vy = p[i - 1, 0], p[i - 1, 1], p[i + 1, 0], p[i + 1, 1], p[i, 0], p[i, 1]
            abx, aby = bx - ax, by - ay
            denom = abx * abx + aby * aby
            t = 0.0 if denom < 1e-18 else min(1.0, max(0.0, ((vx - ax) * abx + (vy - ay) * aby) / denom))
            mx, my = ax + t * abx - vx, ay + t * aby - vy
            if mx * mx + my * my < 1e-12:
                continue
            base = segment_cost(unk, k, ox, oy, res, ax, ay, vx, vy) + segment_cost(unk, k, ox, oy, res, vx, vy, bx, by)
            tol = base + 1e-9 * max(1.0, base)
            lo, hi = 0.0, 1.0
            for step in range(steps + 1):
                mid = 1.0 if step == 0 else 0.5 * (lo + hi)
                qx, qy = vx + mid * mx, vy + mid * my
                ok = segment_cost(unk, k, ox, oy, res, ax, ay, qx, qy) + \
                    segment_cost(unk, k, ox, oy, res, qx, qy, bx, by) <= tol and \
                    segment_free(free, clear, ox, oy, res, ax, ay, qx, qy) and \
                    segment_free(free, clear, ox, oy, res, qx, qy, bx, by)
                if ok:
                    lo = mid
                    if step == 0:
                        break
                else:
                    hi = mid
            if lo > 0.0:
                p[i, 0], p[i, 1] = vx + lo * mx, vy + lo * my
    return p


@nb.njit(cache=True)
def _near_corners(corners, path, clear, ox, oy, res, tube):  # pragma: no cover - compiled
    """smoothing.tube_shortest's corner selection, compiled: mask of the corners within ``tube``
    plus the segment's own clearance (smoothing.segment_clearance, sampled every 2 cells) of some
    segment of ``path`` (smoothing.segment_distances), with the same floating-point operations."""
    m = path.shape[0] - 1
    h, w = clear.shape
    step = 2.0 * res
    reach = np.empty(m)
    for i in range(m):
        ax, ay = path[i, 0], path[i, 1]
        dx, dy = path[i + 1, 0] - ax, path[i + 1, 1] - ay
        n = max(2, int(math.ceil(math.hypot(dx, dy) / step)) + 1)
        lo = math.inf
        for k in range(n):
            f = k / (n - 1)
            c = min(max(math.floor(((ax + dx * f) - ox) / res), 0), w - 1)
            r = min(max(math.floor(((ay + dy * f) - oy) / res), 0), h - 1)
            lo = min(lo, clear[int(r), int(c)])
        reach[i] = tube + lo * res
    out = np.zeros(corners.shape[0], dtype=np.bool_)
    for j in range(corners.shape[0]):
        px, py = corners[j, 0], corners[j, 1]
        for i in range(m):
            ax, ay = path[i, 0], path[i, 1]
            abx, aby = path[i + 1, 0] - ax, path[i + 1, 1] - ay
            denom = max(abx * abx + aby * aby, 1e-18)
            t = min(max(((px - ax) * abx + (py - ay) * aby) / denom, 0.0), 1.0)
            if math.hypot(px - (ax + t * abx), py - (ay + t * aby)) <= reach[i]:
                out[j] = True
                break
    return out


@nb.njit(cache=True)
def _visibility_astar(nodes, signs, use_signs, bound, free, clear, ox, oy, res):  # pragma: no cover
    """optimal.visibility_astar, compiled: (cost, node indices start..goal; empty if none).

    Same search: nodes[0] -> nodes[1], Euclidean heuristic, the goal tested first from every
    expanded node, edges tested lazily and only when they would improve a node below the limit,
    bitangent rule with ``use_signs``.  The open set is scanned for its minimum (a few hundred
    nodes at most here) instead of kept in a heap; ties go to the lower index, as the heap's do.
    """
    n = nodes.shape[0]
    gx, gy = nodes[1, 0], nodes[1, 1]
    h = np.empty(n)
    for v in range(n):
        h[v] = math.hypot(nodes[v, 0] - gx, nodes[v, 1] - gy)
    h[1] = 0.0
    g = np.full(n, math.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    is_open = np.zeros(n, dtype=np.bool_)
    g[0] = 0.0
    is_open[0] = True
    while True:
        u, fu = -1, math.inf
        for v in range(n):
            if is_open[v] and g[v] + h[v] < fu:
                u, fu = v, g[v] + h[v]
        if u < 0:
            break
        is_open[u] = False
        closed[u] = True
        if u == 1:
            break
        ux, uy = nodes[u, 0], nodes[u, 1]
        d_goal = math.hypot(gx - ux, gy - uy)
        if g[u] + d_goal < g[1] - 1e-12 and segment_free(free, clear, ox, oy, res, ux, uy, gx, gy):
            g[1] = g[u] + d_goal
            parent[1] = u
            is_open[1] = True
        limit = min(bound, g[1])
        for v in range(2, n):
            if closed[v]:
                continue
            dx, dy = nodes[v, 0] - ux, nodes[v, 1] - uy
            d = math.hypot(dx, dy)
            if not (g[u] + d < g[v] - 1e-12 and g[u] + d + h[v] < limit - 1e-12):
                continue
            if use_signs:
                cross = dx * dy
                if signs[u] * cross > 1e-12 or signs[v] * cross > 1e-12:
                    continue
            if segment_free(free, clear, ox, oy, res, ux, uy, nodes[v, 0], nodes[v, 1]):
                g[v] = g[u] + d
                parent[v] = u
                is_open[v] = True
    if not closed[1]:
        return math.inf, np.empty(0, dtype=np.int64)
    m, v = 1, 1
    while v != 0:
        v = parent[v]
        m += 1
    idx = np.empty(m, dtype=np.int64)
    v = 1
    for j in range(m - 1, -1, -1):
        idx[j] = v
        v = parent[v]
    return g[1], idx


# -- compiled RRT* growth step ------------------------------------------------------------------
# One iteration of the loop of _Search._extend_py (nearest, steer with Eq. 4/5, choose-parent,
# add, rewire with subtree cost shift, goal connection), on the tree's arrays.  Randomness stays
# in Python (the sample and Eq. 5's multiplier are arguments), so runs remain deterministic for a
# seed.  Children are singly linked lists: head[v] first child, nxt[c] next sibling (-1 = none).

_K_RRT = math.e * 1.5  # k-nearest RRT* constant for d = 2

# indices into the parameter vector of _grow; _P_UNK is unknown_cost (1.0: the edge cost is the length)
_P_STEP, _P_W, _P_GAMMA, _P_RMAX, _P_KNN, _P_REACH, _P_STG, _P_GX, _P_GY, _P_OX, _P_OY, _P_RES, _P_UNK = range(13)


@nb.njit(cache=True)
def _steer_nb(nx_, ny_, qx, qy, gx, gy, w, step):  # pragma: no cover - compiled
    """_Search._steer: (ok, x, y) of the new node from (nx_, ny_) toward (qx, qy)."""
    vx, vy = qx - nx_, qy - ny_
    dist = math.hypot(vx, vy)
    if dist < 1e-12:
        return False, 0.0, 0.0
    ux, uy = vx / dist, vy / dist
    if w > 0:
        ex, ey = gx - nx_, gy - ny_
        gd = math.hypot(ex, ey)
        if gd > 1e-12:
            ux, uy = ux + w * ex / gd, uy + w * ey / gd
            un = math.hypot(ux, uy)
            if un < 1e-12:
                return False, 0.0, 0.0
            ux, uy = ux / un, uy / un
    s = min(step, dist)
    return True, nx_ + ux * s, ny_ + uy * s


@nb.njit(cache=True)
def _edge(unk, prm, ax, ay, bx, by, d):  # pragma: no cover - compiled
    """Edge cost of a -> b whose length is d: d itself, or the weighted length (unknown_cost)."""
    k = prm[_P_UNK]
    if k == 1.0:
        return d
    return segment_cost(unk, k, prm[_P_OX], prm[_P_OY], prm[_P_RES], ax, ay, bx, by)


@nb.njit(cache=True)
def _grow(xy, parent, cost, head, nxt, stack, dn, n, qx, qy, mult, goal_parent, best_cost, prm,
          free, clear, unk):  # pragma: no cover - compiled
    """One RRT* extension; returns (new node index or -1, goal parent, tree's goal cost).

    Edge costs are lengths, or with ``prm[_P_UNK] != 1`` the weighted lengths (unknown cells
    ``unk``): choose-parent, rewiring and the goal connection compare those; a length is a lower
    bound of its weighted cost, so it is tested first and the weighted one only when it could win.
    """
    step, gx, gy = prm[_P_STEP], prm[_P_GX], prm[_P_GY]
    ox, oy, res = prm[_P_OX], prm[_P_OY], prm[_P_RES]
    weighted = prm[_P_UNK] != 1.0
    i_near, best = 0, math.inf
    for i in range(n):
        dx, dy = xy[i, 0] - qx, xy[i, 1] - qy
        d2 = dx * dx + dy * dy
        if d2 < best:
            best, i_near = d2, i
    ax, ay = xy[i_near, 0], xy[i_near, 1]
    ok, x, y = _steer_nb(ax, ay, qx, qy, gx, gy, prm[_P_W], step * mult)
    if ok and mult != 1.0 and not point_free(free, ox, oy, res, x, y):
        ok, x, y = _steer_nb(ax, ay, qx, qy, gx, gy, prm[_P_W], step)  # Eq. 5 step blocked: try eta
    if not ok or not point_free(free, ox, oy, res, x, y):
        return -1, goal_parent, math.inf
    for i in range(n):
        dn[i] = math.hypot(xy[i, 0] - x, xy[i, 1] - y)
    n1 = n + 1
    if prm[_P_KNN] > 0:  # k-nearest RRT*: k = e (1 + 1/d) log n
        k = min(n, int(math.ceil(_K_RRT * math.log(n1))))
        near = np.argsort(dn[:n])[:k]
    else:
        radius = min(prm[_P_GAMMA] * math.sqrt(math.log(n1) / n1), prm[_P_RMAX])
        near = np.flatnonzero(dn[:n] <= radius)
    has = False
    for i in near:
        if i == i_near:
            has = True
            break
    if not has:
        near = np.append(near, i_near)
    cand = np.empty(len(near))
    for j in range(len(near)):
        v = near[j]
        cand[j] = cost[v] + _edge(unk, prm, xy[v, 0], xy[v, 1], x, y, dn[v])
    order = np.argsort(cand)
    p = -1
    ck = math.inf
    for j in order:
        v = near[j]
        if segment_free(free, clear, ox, oy, res, xy[v, 0], xy[v, 1], x, y):
            p = v
            ck = cand[j]
            break
    if p < 0:
        return -1, goal_parent, math.inf
    # add node n under p
    xy[n, 0], xy[n, 1] = x, y
    parent[n] = p
    cost[n] = ck
    head[n] = -1
    nxt[n] = head[p]
    head[p] = n
    # rewire: neighbours that get cheaper through n, in the order of `near`
    for j in near:
        if j == p or j == 0:
            continue
        c = ck + dn[j]
        if not c < cost[j] - 1e-12:
            continue
        if weighted:
            c = ck + _edge(unk, prm, x, y, xy[j, 0], xy[j, 1], dn[j])
            if not c < cost[j] - 1e-12:
                continue
        if not segment_free(free, clear, ox, oy, res, x, y, xy[j, 0], xy[j, 1]):
            continue
        old = parent[j]  # unlink j from its old parent's children
        if head[old] == j:
            head[old] = nxt[j]
        else:
            v = head[old]
            while nxt[v] != j:
                v = nxt[v]
            nxt[v] = nxt[j]
        parent[j] = n
        nxt[j] = head[n]
        head[n] = j
        delta = c - cost[j]
        top = 0
        stack[0] = j
        while top >= 0:  # shift the whole subtree of j
            v = stack[top]
            top -= 1
            cost[v] += delta
            ch = head[v]
            while ch >= 0:
                top += 1
                stack[top] = ch
                ch = nxt[ch]
    # goal connection (_Search._try_goal)
    tree_goal = math.inf
    if goal_parent >= 0:
        px, py = xy[goal_parent, 0], xy[goal_parent, 1]
        tree_goal = cost[goal_parent] + _edge(unk, prm, px, py, gx, gy, math.hypot(gx - px, gy - py))
    dg = math.hypot(gx - x, gy - y)
    reach = dg <= prm[_P_REACH] or prm[_P_STG] > 0
    c = ck + dg
    bound = min(tree_goal, best_cost) - 1e-9
    if reach and c < bound and weighted:
        c = ck + _edge(unk, prm, x, y, gx, gy, dg)
    if reach and c < bound and segment_free(free, clear, ox, oy, res, x, y, gx, gy):
        goal_parent, tree_goal = n, c
    return n, goal_parent, tree_goal


@nb.njit(cache=True)
def _branch_idx(parent, k):  # pragma: no cover - compiled
    """Node indices from the root to node k (parent[root] = -1)."""
    m, v = 0, k
    while v >= 0:
        m += 1
        v = parent[v]
    idx = np.empty(m, dtype=np.int64)
    v = k
    for j in range(m - 1, -1, -1):
        idx[j] = v
        v = parent[v]
    return idx


class FastChecker:
    """A :class:`~.problem.ValidityChecker` with compiled path post-processing.

    Adds compiled :func:`smoothing.shortcut`, :func:`smoothing.pull_taut`, the tube search's
    corner selection and :func:`optimal.visibility_astar` (the same results; tests compare them
    with the numpy versions, which take any checker).  Everything else (segment and point checks,
    corners, components, counters) is the wrapped checker's, on the same arrays.  Wrap with
    :meth:`of`.
    """

    def __init__(self, checker: ValidityChecker) -> None:
        self.checker = checker

    @staticmethod
    def of(checker: ValidityChecker | FastChecker) -> FastChecker:
        return checker if isinstance(checker, FastChecker) else FastChecker(checker)

    def __getattr__(self, name: str):  # everything not defined below, the arrays (_free, ...) too
        return getattr(self.checker, name)

    # compiled versions of smoothing.shortcut / pull_taut and optimal.visibility_astar, used when
    # the checker they are given has them (same results; tests compare)
    def shortcut(self, path: np.ndarray) -> np.ndarray:
        """:func:`smoothing.shortcut` compiled."""
        p = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
        if len(p) <= 2:
            return p.copy()
        ox, oy, res = self._o
        return p[_shortcut_idx(p, self._free, self._clear, ox, oy, res)]

    def pull_taut(self, path: np.ndarray, sweeps: int = 2, steps: int = 6) -> np.ndarray:
        """:func:`smoothing.pull_taut` compiled."""
        ox, oy, res = self._o
        p = np.array(path, dtype=np.float64).reshape(-1, 2)
        return _pull_taut(p, int(sweeps), int(steps), self._free, self._clear, ox, oy, res)

    def shortcut_weighted(self, path: np.ndarray) -> np.ndarray:
        """:func:`smoothing.shortcut_weighted` compiled."""
        p = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
        if len(p) <= 2:
            return p.copy()
        ox, oy, res = self._o
        return p[_shortcut_weighted_idx(p, self._free, self._clear, self._unknown, self.unknown_cost, ox, oy, res)]

    def pull_taut_weighted(self, path: np.ndarray, sweeps: int = 2, steps: int = 6) -> np.ndarray:
        """:func:`smoothing.pull_taut_weighted` compiled."""
        ox, oy, res = self._o
        p = np.array(path, dtype=np.float64).reshape(-1, 2)
        return _pull_taut_weighted(p, int(sweeps), int(steps), self._free, self._clear, self._unknown,
                                   self.unknown_cost, ox, oy, res)

    def near_corners(self, path: np.ndarray, corners: np.ndarray, tube_m: float) -> np.ndarray:
        """:func:`smoothing.tube_shortest`'s corner selection compiled (same mask)."""
        ox, oy, res = self._o
        return _near_corners(np.ascontiguousarray(corners, dtype=np.float64),
                             np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2),
                             self._clear, ox, oy, res, float(tube_m))

    def visibility_astar(self, nodes: np.ndarray, bound: float = math.inf,
                         signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """:func:`optimal.visibility_astar` compiled: ``(cost, path)``, ``(inf, empty)`` if none."""
        nodes = np.ascontiguousarray(nodes, dtype=np.float64)
        use = signs is not None
        sg = np.ascontiguousarray(signs, dtype=np.float64) if use else np.zeros(len(nodes))
        ox, oy, res = self._o
        cost, idx = _visibility_astar(nodes, sg, use, float(bound), self._free, self._clear, ox, oy, res)
        if len(idx) == 0:
            return math.inf, np.zeros((0, 2))
        path = nodes[idx]
        return path_length(path), path


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels, once per process, outside any timed loop.

    Every :class:`RRTStarPlanner` calls it on construction, so a service pays it when it builds its
    planner (about 0.3 s from the cache, seconds on the very first run), not in its first plan.
    """
    global _warm
    if _warm:
        return
    kernels.warm_up()
    guide.warm_up()
    free = np.ones((4, 4), dtype=np.bool_)
    clear = np.zeros((4, 4))
    _shortcut_idx(np.array([[0.5, 0.5], [1.5, 1.5], [2.5, 2.5]]), free, clear, 0.0, 0.0, 1.0)
    _pull_taut(np.array([[0.5, 0.5], [1.5, 2.5], [2.5, 0.5]]), 1, 2, free, clear, 0.0, 0.0, 1.0)
    unk = np.zeros((4, 4), dtype=np.bool_)
    _shortcut_weighted_idx(np.array([[0.5, 0.5], [1.5, 1.5], [2.5, 2.5]]), free, clear, unk, 2.0, 0.0, 0.0, 1.0)
    _pull_taut_weighted(np.array([[0.5, 0.5], [1.5, 2.5], [2.5, 0.5]]), 1, 2, free, clear, unk, 2.0, 0.0, 0.0, 1.0)
    _near_corners(np.array([[1.0, 1.0]]), np.array([[0.5, 0.5], [2.5, 2.5]]), clear, 0.0, 0.0, 1.0, 0.5)
    for use in (False, True):
        _visibility_astar(np.array([[0.5, 0.5], [2.5, 2.5], [1.5, 0.5]]), np.zeros(3), use, math.inf,
                          free, clear, 0.0, 0.0, 1.0)
    _branch_idx(np.array([-1, 0], dtype=np.int64), 1)
    tree = _Tree(np.array([0.5, 0.5]), capacity=4)
    prm = np.array([1.0, 0.5, 2.0, 3.0, 0.0, 1.0, 1.0, 3.5, 3.5, 0.0, 0.0, 1.0, 1.0])
    for knn in (0.0, 1.0):
        prm[_P_KNN] = knn
        tree.grow(2.5, 2.5, 1.0, -1, math.inf, prm, free, clear, unk)
    _warm = True


GUIDE_MODES = ("off", "weighted", "always")


@dataclass(frozen=True)
class RRTConfig:
    """Options of the RRT* family (see module docstring for which paper adds what).

    Attributes:
        step_m: base steering step eta, metres.
        goal_bias: probability of sampling the goal itself.
        max_radius_m: cap of the rewiring radius (default 3 * step_m).
        gamma: RRT* radius constant (default from the free area, the RRT* bound).
        smart: RRT*-Smart path optimisation and beacon sampling.
        beacon_ratio: biasing ratio b, every b-th iteration samples around a beacon.
        beacon_radius_m: radius of the disc sampled around a beacon.
        straight_to_goal: Modified: line-of-sight check from every new node to the goal.
        goal_steering: Modified Eq. 4 weight w of the goal direction (0 = plain steering).
        step_range: Modified Eq. 5, step multiplier drawn from U[lo, hi] (None = fixed step).
        smoothing: run the final smoothing pass (:func:`smoothing.smooth`).
        smoothing_tube_m: width of the tube around the path the smoothing pass may use.
        iterations_after_solution: hard stop this many iterations after the first solution
            (None = no such limit, the default; for experiments).
        patience: convergence window K in iterations: stop once K iterations passed since the
            first solution and the best cost fell by less than ``min_improvement`` over the last
            K iterations (None = no convergence stop: anytime, runs for the whole budget).
        min_improvement: relative cost decrease eps over the window that counts as progress.
        max_nodes: hard cap on the tree size.
        k_nearest: use the k-nearest neighbourhood (k = e (1 + 1/d) log n) instead of the radius.
        guide: seed the search with the quick coarse search of :mod:`.guide` (its path, pulled
            taut by the final pass when ``smoothing`` is on, is the first solution and RRT*-Smart's
            first beacons): ``"weighted"`` only when the objective is weighted (unknown cells cost
            more, see :meth:`.problem.ValidityChecker.path_cost`: without it the family stays in
            the straight line's homotopy class), ``"always"`` on every query without line of
            sight (Modified RRT*-Smart: the any-angle search finds the corridor a large map's
            shortest path takes, which sampling alone does not within a budget), ``"off"``.
        informed: once a solution of cost c exists, uniform samples are drawn from the ellipse
            of points x with |x - start| + |x - goal| <= c (Gammell et al.'s informed subset;
            only they can shorten the path), within the map's bounds.
    """

    step_m: float = 1.0
    goal_bias: float = 0.05
    max_radius_m: float | None = None
    gamma: float | None = None
    smart: bool = False
    beacon_ratio: int = 3
    beacon_radius_m: float = 1.0
    straight_to_goal: bool = False
    goal_steering: float = 0.0
    step_range: tuple[float, float] | None = None
    smoothing: bool = False
    smoothing_tube_m: float = 0.6
    iterations_after_solution: int | None = None
    patience: int | None = 100
    min_improvement: float = 1e-3
    max_nodes: int = 50_000
    k_nearest: bool = False
    guide: str = "weighted"
    informed: bool = False

    def __post_init__(self) -> None:
        if self.guide not in GUIDE_MODES:
            raise ValueError(f"guide must be one of {', '.join(GUIDE_MODES)}, got {self.guide!r}")
        if not (self.step_m > 0 and math.isfinite(self.step_m)):
            raise ValueError(f"step_m must be finite and > 0, got {self.step_m!r}")
        if not 0 <= self.goal_bias < 1:
            raise ValueError(f"goal_bias must be in [0, 1), got {self.goal_bias!r}")
        if self.beacon_ratio < 1:
            raise ValueError(f"beacon_ratio must be >= 1, got {self.beacon_ratio!r}")
        if self.step_range is not None and not (0 < self.step_range[0] <= self.step_range[1]):
            raise ValueError(f"step_range must satisfy 0 < lo <= hi, got {self.step_range!r}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience!r}")
        if not 0 <= self.min_improvement < 1:
            raise ValueError(f"min_improvement must be in [0, 1), got {self.min_improvement!r}")


class _Tree:
    """Growable arrays: node positions, parents, costs, children as linked lists (see _grow)."""

    def __init__(self, root: np.ndarray, capacity: int = 1024) -> None:
        self.xy = np.empty((capacity, 2))
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.cost = np.zeros(capacity)
        self.head = np.full(capacity, -1, dtype=np.int64)  # first child
        self.nxt = np.full(capacity, -1, dtype=np.int64)  # next sibling
        self.stack = np.empty(capacity, dtype=np.int64)  # scratch for subtree walks
        self.dn = np.empty(capacity)  # scratch: distances to the new node
        self.xy[0] = root
        self.n = 1

    def _reserve(self) -> None:
        if self.n < len(self.xy):
            return
        cap = 2 * len(self.xy)
        self.xy = np.resize(self.xy, (cap, 2))
        self.cost = np.resize(self.cost, cap)
        for name in ("parent", "head", "nxt"):
            setattr(self, name, np.concatenate([getattr(self, name), np.full(cap // 2, -1, dtype=np.int64)]))
        self.stack = np.empty(cap, dtype=np.int64)
        self.dn = np.empty(cap)

    def grow(self, qx: float, qy: float, mult: float, goal_parent: int, best_cost: float,
             prm: np.ndarray, free: np.ndarray, clear: np.ndarray, unk: np.ndarray) -> tuple[int, int, float]:
        """One compiled RRT* extension toward (qx, qy); see :func:`_grow`."""
        self._reserve()
        k, gp, gc = _grow(self.xy, self.parent, self.cost, self.head, self.nxt, self.stack, self.dn,
                          self.n, qx, qy, mult, goal_parent, best_cost, prm, free, clear, unk)
        if k >= 0:
            self.n += 1
        return int(k), int(gp), float(gc)

    def add(self, xy: np.ndarray, parent: int, cost: float) -> int:
        self._reserve()
        k = self.n
        self.xy[k] = xy
        self.parent[k] = parent
        self.cost[k] = cost
        self.head[k] = -1
        self.nxt[k] = self.head[parent]
        self.head[parent] = k
        self.n += 1
        return k

    def children(self, v: int) -> list[int]:
        out, c = [], int(self.head[v])
        while c >= 0:
            out.append(c)
            c = int(self.nxt[c])
        return out

    def reparent(self, j: int, new_parent: int, new_cost: float) -> None:
        """Move node j under new_parent and shift the costs of its whole subtree."""
        old = int(self.parent[j])
        if self.head[old] == j:
            self.head[old] = self.nxt[j]
        else:
            v = int(self.head[old])
            while self.nxt[v] != j:
                v = int(self.nxt[v])
            self.nxt[v] = self.nxt[j]
        self.parent[j] = new_parent
        self.nxt[j] = self.head[new_parent]
        self.head[new_parent] = j
        delta = new_cost - self.cost[j]
        stack = [j]
        while stack:
            v = stack.pop()
            self.cost[v] += delta
            stack.extend(self.children(v))

    def branch(self, k: int) -> np.ndarray:
        """Positions from the root to node k."""
        return self.xy[_branch_idx(self.parent, k)]


class RRTStarPlanner:
    """The RRT* family behind the :class:`~.problem.Planner` protocol."""

    def __init__(self, name: str, config: RRTConfig) -> None:
        self.name = name
        self.config = config
        warm_up()

    def plan(self, problem: PlanningProblem, checker: ValidityChecker | None = None,
             cancel: Callable[[], bool] | None = None) -> PlanResult:
        """Solve ``problem``; ``cancel`` (polled every 64 iterations) ends the search early, as
        the budget would (the best path so far is returned)."""
        t0 = time.perf_counter()
        checker, refusal = prepare(problem, checker)
        if refusal is not None:
            refusal.time_s = time.perf_counter() - t0
            return refusal
        assert checker is not None
        try:
            return _Search(self.config, problem, FastChecker.of(checker), t0, cancel).run()
        except (ValueError, FloatingPointError, IndexError, MemoryError) as exc:  # never kill the caller's loop
            return PlanResult.failure(PlanCode.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}",
                                      time_s=time.perf_counter() - t0)


class _Search:
    """State of one planning query (kept off the planner so planners stay stateless).

    Each iteration draws its randomness here (sample, Eq. 5 multiplier) and grows the tree with
    the compiled :func:`_grow`; :meth:`_extend_reference` is the same step in numpy, kept as the
    readable reference (``compiled = False``; a test asserts both give the same paths).
    """

    compiled = True

    def __init__(self, cfg: RRTConfig, problem: PlanningProblem, checker: FastChecker, t0: float,
                 cancel: Callable[[], bool] | None = None):
        self.cfg = cfg
        self.cancel = cancel
        self.problem = problem
        self.checker = checker
        self.t0 = t0
        self.rng = np.random.default_rng(problem.seed)
        self._u: list[float] = []
        self._u_next = 0
        self.start = np.asarray(problem.start, dtype=float)
        self.goal = np.asarray(problem.goal, dtype=float)
        self.tree = _Tree(self.start)
        self.lower_bound = float(np.hypot(*(self.goal - self.start)))
        target = problem.budget.target_cost_m
        # the stop rule's first test: within the budget's margin of the lower bound (the straight
        # line: no path is shorter, none cheaper), or at most the target cost
        self.good_enough = max(self.lower_bound * (1.0 + problem.budget.bound_margin),
                               target if target is not None else 0.0)
        free_area = float(checker.free.sum()) * checker.resolution ** 2
        # RRT* (Karaman & Frazzoli, 2011) bound for d = 2: gamma > 2 (1 + 1/d)^(1/d) (mu / zeta_d)^(1/d)
        self.gamma = cfg.gamma if cfg.gamma is not None else 2.0 * math.sqrt(1.5) * math.sqrt(free_area / math.pi) * 1.1
        hi = cfg.step_range[1] if cfg.step_range else 1.0
        self.max_radius = cfg.max_radius_m if cfg.max_radius_m is not None else 3.0 * cfg.step_m * max(1.0, hi / 2)
        self.lo = checker.bounds_min
        self.span = checker.bounds_max - checker.bounds_min
        self._lo_xy = (float(self.lo[0]), float(self.lo[1]))
        self._span_xy = (float(self.span[0]), float(self.span[1]))
        self._goal_xy = (float(self.goal[0]), float(self.goal[1]))
        self.goal_parent = -1
        self.best_path: np.ndarray | None = None
        self.best_smoothed = False     # best_path already had the final pass (the guide's)
        self.best_cost = math.inf
        self.tree_goal_cost = math.inf
        self.beacons: np.ndarray | None = None
        self.first_solution = -1
        self.first_solution_time = math.nan
        self.history: list[float] = []  # best cost after each iteration from the first solution on
        # the objective: lengths, or lengths with unknown cells weighted (the checker's cost field)
        self.weighted = bool(checker.weighted)
        prm = np.zeros(13)
        prm[[_P_STEP, _P_W, _P_GAMMA, _P_RMAX, _P_KNN, _P_REACH, _P_STG, _P_GX, _P_GY]] = (
            cfg.step_m, cfg.goal_steering, self.gamma, self.max_radius, float(cfg.k_nearest),
            max(cfg.step_m, problem.goal_tolerance_m), float(cfg.straight_to_goal), *self.goal)
        prm[[_P_OX, _P_OY, _P_RES]] = checker._o
        prm[_P_UNK] = checker.unknown_cost if self.weighted else 1.0
        self.prm = prm

    # -- sampling and steering ------------------------------------------------------------
    def _uniform(self) -> float:
        """Next U[0, 1) draw of the query's generator, taken from a block drawn ahead (one numpy
        call per 1024 draws instead of one per draw: the same values, a fraction of the cost)."""
        i = self._u_next
        if i >= len(self._u):
            self._u, i = self.rng.random(1024).tolist(), 0
        self._u_next = i + 1
        return self._u[i]

    def _sample(self, it: int) -> tuple[float, float]:
        cfg = self.cfg
        u = self._uniform
        if cfg.smart and self.beacons is not None and it % cfg.beacon_ratio == 0:
            bx, by = self.beacons[min(int(u() * len(self.beacons)), len(self.beacons) - 1)]
            r = cfg.beacon_radius_m * math.sqrt(u())
            a = 2.0 * math.pi * u()
            return float(bx) + r * math.cos(a), float(by) + r * math.sin(a)
        if u() < cfg.goal_bias:
            return self._goal_xy
        if cfg.informed and self.best_cost < math.inf:
            q = self._informed()
            if q is not None:
                return q
        return self._lo_xy[0] + self._span_xy[0] * u(), self._lo_xy[1] + self._span_xy[1] * u()

    def _informed(self) -> tuple[float, float] | None:
        """A uniform draw from the ellipse |x - start| + |x - goal| <= best length (foci start and
        goal) inside the map's bounds, or None after 8 draws outside them (the ellipse is then
        mostly off the map and the box is the tighter set).  With a weighted objective the best
        cost bounds the length too (every weight >= 1)."""
        u = self._uniform
        c = self.best_cost
        cmin = self.lower_bound
        if c <= cmin * (1 + 1e-12):
            return None
        a = 0.5 * c
        b = 0.5 * math.sqrt(max(c * c - cmin * cmin, 0.0))
        cx, cy = 0.5 * (self.start + self.goal)
        dx, dy = (self.goal - self.start) / max(cmin, 1e-12)
        lo, span = self._lo_xy, self._span_xy
        for _ in range(8):
            r = math.sqrt(u())
            t = 2.0 * math.pi * u()
            ex, ey = a * r * math.cos(t), b * r * math.sin(t)
            x, y = cx + dx * ex - dy * ey, cy + dy * ex + dx * ey
            if lo[0] <= x <= lo[0] + span[0] and lo[1] <= y <= lo[1] + span[1]:
                return x, y
        return None

    def _step_multiplier(self) -> float:
        """Eq. 5: the step is eta * U[lo, hi] (1.0 with a fixed step)."""
        r = self.cfg.step_range
        return 1.0 if r is None else r[0] + (r[1] - r[0]) * self._uniform()

    def _steer(self, near: np.ndarray, q: np.ndarray, step: float) -> np.ndarray | None:
        cfg = self.cfg
        v = q - near
        dist = math.hypot(v[0], v[1])
        if dist < 1e-12:
            return None
        u = v / dist
        if cfg.goal_steering > 0:  # Eq. 4: bend the direction toward the goal
            g = self.goal - near
            gd = math.hypot(g[0], g[1])
            if gd > 1e-12:
                u = u + cfg.goal_steering * g / gd
                un = math.hypot(u[0], u[1])
                if un < 1e-12:
                    return None
                u = u / un
        return near + u * min(step, dist)

    # -- main loop -----------------------------------------------------------------------
    def _done(self, it: int) -> bool:
        b = self.problem.budget
        if b.max_iterations is not None and it >= b.max_iterations:
            return True
        if b.max_time_s is not None and time.perf_counter() - self.t0 >= b.max_time_s:
            return True
        if self.cancel is not None and it % 64 == 0 and self.cancel():
            return True
        if self.tree.n >= self.cfg.max_nodes:
            return True
        if self.first_solution >= 0:
            if self.best_cost <= self.good_enough:
                return True
            after = self.cfg.iterations_after_solution
            if after is not None and it - self.first_solution >= after:
                return True
            k = self.cfg.patience
            if k is not None and len(self.history) > k and \
                    self.history[-1] > self.history[-1 - k] * (1.0 - self.cfg.min_improvement):
                return True  # converged: less than eps relative gain over the last K iterations
        return False

    def run(self) -> PlanResult:
        it = 0
        if self.checker.segment_valid(self.start, self.goal) and (self.cfg.straight_to_goal or self.lower_bound <= self.cfg.step_m):
            self._try_goal(0, it)
        if self.first_solution < 0 and (self.cfg.guide == "always" or (self.cfg.guide == "weighted" and self.weighted)):
            self._seed_with_guide(it)
        if self.first_solution >= 0:
            self.history.append(self.best_cost)
        chk = self.checker
        free, clear, unk = chk._free, chk._clear, chk._unknown   # the checker's arrays, once
        while not self._done(it):
            it += 1
            qx, qy = self._sample(it)
            mult = self._step_multiplier()
            if self.compiled:
                k, gp, gc = self.tree.grow(qx, qy, mult, self.goal_parent, self.best_cost,
                                           self.prm, free, clear, unk)
                if k >= 0:
                    self.goal_parent, self.tree_goal_cost = gp, gc
                    if gp >= 0 and gc < self.best_cost - 1e-9:
                        self._improve(it)
            else:
                self._extend_reference(np.array([qx, qy]), mult, it)
            if self.first_solution >= 0:
                self.history.append(self.best_cost)
        return self._result(it)

    def _seed_with_guide(self, it: int) -> None:
        """The coarse search's path (pulled taut by the final pass, or pruned) as the first
        solution if it beats what the search has, and as RRT*-Smart's first beacons."""
        g = guide.cost_guide(self.checker, self.start, self.goal)
        if g is None:
            return
        path = smooth(g, self.checker, self.cfg.smoothing_tube_m) if self.cfg.smoothing else (
            shortcut_weighted(g, self.checker) if self.weighted else shortcut(g, self.checker))
        cost = self.checker.path_cost(path) if self.weighted else path_length(path)
        if cost >= self.best_cost - 1e-9:
            return
        self.best_path, self.best_cost, self.best_smoothed = path, cost, self.cfg.smoothing
        if self.cfg.smart:
            self.beacons = path[1:-1] if len(path) > 2 else path
        if self.first_solution < 0:
            self.first_solution = it
            self.first_solution_time = time.perf_counter() - self.t0

    def _extend_reference(self, q: np.ndarray, mult: float, it: int) -> None:
        """One iteration in numpy: nearest, steer, choose-parent, rewire, goal (= :func:`_grow`)."""
        tree, chk = self.tree, self.checker
        xy = tree.xy[:tree.n]
        d2 = np.einsum("ij,ij->i", xy - q, xy - q)
        i_near = int(np.argmin(d2))
        new = self._steer(xy[i_near], q, self.cfg.step_m * mult)
        if new is not None and not chk.point_valid(new[0], new[1]) and mult != 1.0:
            new = self._steer(xy[i_near], q, self.cfg.step_m)  # Eq. 5 step blocked: try eta
        if new is None or not chk.point_valid(new[0], new[1]):
            return
        dn = np.hypot(xy[:, 0] - new[0], xy[:, 1] - new[1])
        n = tree.n + 1
        if self.cfg.k_nearest:  # k-nearest RRT*: k = e (1 + 1/d) log n, as OMPL's default
            k = min(tree.n, int(math.ceil(_K_RRT * math.log(n))))
            near = np.argsort(dn)[:k]
        else:
            radius = min(self.gamma * math.sqrt(math.log(n) / n), self.max_radius)
            near = np.flatnonzero(dn <= radius)
        if i_near not in near:
            near = np.append(near, i_near)
        edges = np.array([self._edge(xy[v], new, dn[v]) for v in near]) if self.weighted else dn[near]
        cand = tree.cost[near] + edges
        order = np.argsort(cand)
        parent = self._cheapest_free_parent(near[order], new)
        if parent < 0:
            return
        k = tree.add(new, parent, float(cand[np.flatnonzero(near == parent)[0]]))
        self._rewire(k, near, dn, parent)
        self._try_goal(k, it)

    def _edge(self, a: np.ndarray, b: np.ndarray, d: float | None = None) -> float:
        """Edge cost a -> b: its length ``d`` (computed if None), or the weighted length."""
        if self.weighted:
            return self.checker.segment_cost(a, b)
        return float(math.hypot(b[0] - a[0], b[1] - a[1])) if d is None else float(d)

    def _cheapest_free_parent(self, ranked: np.ndarray, new: np.ndarray) -> int:
        """First node of ``ranked`` (cheapest first) with a free segment to ``new``, or -1."""
        i = self.checker.first_free(new, self.tree.xy, ranked)
        return int(ranked[i]) if i >= 0 else -1

    def _rewire(self, k: int, near: np.ndarray, dn: np.ndarray, parent: int) -> None:
        """Re-parent neighbours that get cheaper through the new node k (one batched check)."""
        tree, chk = self.tree, self.checker
        ck = tree.cost[k]
        cand = near[(near != parent) & (near != 0)]
        cand = cand[ck + dn[cand] < tree.cost[cand] - 1e-12]
        if len(cand) == 0:
            return
        for j in cand[chk.segments_valid(tree.xy[k], tree.xy[cand])]:
            j = int(j)
            c = ck + self._edge(tree.xy[k], tree.xy[j], dn[j])
            if c < tree.cost[j] - 1e-12:  # an earlier re-parent in this loop may have lowered it
                tree.reparent(j, k, c)

    def _try_goal(self, k: int, it: int) -> None:
        tree, cfg = self.tree, self.cfg
        new = tree.xy[k]
        dg = math.hypot(self.goal[0] - new[0], self.goal[1] - new[1])
        reach = dg <= max(cfg.step_m, self.problem.goal_tolerance_m) or cfg.straight_to_goal
        if self.goal_parent >= 0:
            self.tree_goal_cost = float(tree.cost[self.goal_parent]) + self._edge(tree.xy[self.goal_parent], self.goal)
        cand = float(tree.cost[k]) + dg
        bound = min(self.tree_goal_cost, self.best_cost) - 1e-9
        if reach and cand < bound and self.weighted:
            cand = float(tree.cost[k]) + self._edge(new, self.goal, dg)
        if reach and cand < bound and self.checker.segment_valid(new, self.goal):
            self.goal_parent = k
            self.tree_goal_cost = cand
        if self.goal_parent >= 0 and self.tree_goal_cost < self.best_cost - 1e-9:
            self._improve(it)

    def _improve(self, it: int) -> None:
        path = np.vstack([self.tree.branch(self.goal_parent), self.goal])
        if self.cfg.smart:  # RRT*-Smart path optimisation; its nodes become the beacons
            path = shortcut_weighted(path, self.checker) if self.weighted else shortcut(path, self.checker)
            self.beacons = path[1:-1] if len(path) > 2 else path
        cost = self.checker.path_cost(path) if self.weighted else path_length(path)
        if cost < self.best_cost:
            self.best_path, self.best_cost, self.best_smoothed = path, cost, False
        if self.first_solution < 0:
            self.first_solution = it
            self.first_solution_time = time.perf_counter() - self.t0

    def _result(self, it: int) -> PlanResult:
        elapsed = time.perf_counter() - self.t0
        if self.best_path is None:
            return PlanResult.failure(
                PlanCode.TIMEOUT, f"no path within {it} iterations / {elapsed:.3f} s "
                f"({self.tree.n} nodes)", nodes=self.tree.n, iterations=it, time_s=elapsed)
        path = self.best_path
        if self.cfg.smoothing and not self.best_smoothed:
            path = smooth(path, self.checker, self.cfg.smoothing_tube_m)
        cost = self.checker.path_cost(path) if self.weighted else path_length(path)
        elapsed = time.perf_counter() - self.t0
        return PlanResult(True, path, cost, self.tree.n, it, elapsed, "",
                          self.first_solution, self.first_solution_time)


# -- registry -----------------------------------------------------------------------------
# Each planner differs from the one before it only by its paper's additions: the stop rule, the
# rewiring rule and the final smoothing pass are the family's, so the benchmark compares the
# algorithms, not their post-processing (the pass is optional per planner: smoothing=False).
BASE_CONFIGS: dict[str, RRTConfig] = {
    "rrt_star": RRTConfig(smoothing=True),
    "rrt_star_smart": RRTConfig(smart=True, smoothing=True),
    "modified_rrt_star_smart": RRTConfig(smart=True, straight_to_goal=True, goal_steering=0.5,
                                         step_range=(1.0, 5.0), smoothing=True, guide="always",
                                         informed=True),
}


def planner_names() -> list[str]:
    """Names accepted by :func:`make_planner`."""
    return list(BASE_CONFIGS)


def make_planner(name: str, **overrides: object) -> RRTStarPlanner:
    """Planner by registry name, with optional :class:`RRTConfig` field overrides."""
    try:
        base = BASE_CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r}; known: {', '.join(BASE_CONFIGS)}") from None
    return RRTStarPlanner(name, replace(base, **overrides))  # type: ignore[arg-type]


