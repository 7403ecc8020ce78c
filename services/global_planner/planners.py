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
3. a cost within ``1 + 1e-9`` of the straight-line lower bound (nothing shorter exists).

The window counts iterations, not milliseconds, so a run is deterministic for ``problem.seed``
(all randomness from one ``numpy.random.Generator``) whatever the machine's load.  For
experiments ``iterations_after_solution`` adds a hard stop N iterations after the first
solution (off by default; ``zenav bench planners --after-solution N``), and
``patience=None`` turns a planner into an anytime planner that runs for the whole budget.
A final smoothing pass (:func:`smoothing.smooth`) is optional.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numba as nb
import numpy as np

from .problem import (_TRACE_STEPS, REASON_BUDGET, REASON_INTERNAL, PlanningProblem, PlanResult, ValidityChecker,
                      path_length, prepare)
from .smoothing import shortcut, smooth


# -- compiled segment checks ------------------------------------------------------------------
# The same algorithm as ValidityChecker.segment_valid (end-disc accept, sphere tracing along the
# clearance field, exact cell traversal of what remains near obstacles), step for step and with
# the same floating-point operations, compiled: a check costs about a microsecond instead of
# tens.  tests/unit/test_global_planner_planners.py asserts that the answers are identical.

_EXACT_PIECE = 64  # = problem._EXACT_CHUNK


@nb.njit(cache=True)
def _exact_piece(free, ax, ay, bx, by):  # pragma: no cover - compiled
    h, w = free.shape
    x0, x1 = (ax, bx) if ax <= bx else (bx, ax)
    y0, y1 = (ay, by) if ay <= by else (by, ay)
    kx0, ky0 = math.floor(x0) + 1, math.floor(y0) + 1
    nx, ny = max(0, math.ceil(x1) - kx0), max(0, math.ceil(y1) - ky0)
    if nx + ny == 0:
        return free[min(int(ay), h - 1), min(int(ax), w - 1)]
    dx, dy = bx - ax, by - ay
    t = np.empty(nx + ny + 2)
    t[0], t[1] = 0.0, 1.0
    for i in range(nx):
        t[2 + i] = (float(kx0 + i) - ax) / dx
    for i in range(ny):
        t[2 + nx + i] = (float(ky0 + i) - ay) / dy
    t.sort()
    for i in range(nx + ny + 1):
        mid = 0.5 * (t[i] + t[i + 1])
        col = min(int(ax + dx * mid), w - 1)
        row = min(int(ay + dy * mid), h - 1)
        if not free[row, col]:
            return False
    return True


@nb.njit(cache=True)
def _exact(free, ax, ay, bx, by):  # pragma: no cover - compiled
    x0, x1 = (ax, bx) if ax <= bx else (bx, ax)
    y0, y1 = (ay, by) if ay <= by else (by, ay)
    n = max(0, math.ceil(x1) - (math.floor(x0) + 1)) + max(0, math.ceil(y1) - (math.floor(y0) + 1))
    if n > 4_000_000:
        return False
    if n <= 2 * _EXACT_PIECE:
        return _exact_piece(free, ax, ay, bx, by)
    dx, dy = bx - ax, by - ay
    k = n // _EXACT_PIECE + 1
    for i in range(k):
        f0, f1 = i / k, (i + 1) / k
        if not _exact_piece(free, ax + dx * f0, ay + dy * f0, ax + dx * f1, ay + dy * f1):
            return False
    return True


@nb.njit(cache=True)
def _segment_free(free, clear, ox, oy, res, a0, a1, b0, b1):  # pragma: no cover - compiled
    """ValidityChecker.segment_valid on the checker's arrays (ENU metres in)."""
    ax, ay = (a0 - ox) / res, (a1 - oy) / res
    bx, by = (b0 - ox) / res, (b1 - oy) / res
    h, w = free.shape
    if not (0.0 <= ax < w and 0.0 <= bx < w and 0.0 <= ay < h and 0.0 <= by < h):
        return False  # also catches NaN
    if not (free[int(ay), int(ax)] and free[int(by), int(bx)]):
        return False
    dx, dy = bx - ax, by - ay
    length = math.hypot(dx, dy)
    ta, tb = clear[int(ay), int(ax)], length - clear[int(by), int(bx)]
    for _ in range(_TRACE_STEPS):
        if ta >= tb:
            return True
        f = ta / length
        r = clear[min(int(ay + dy * f), h - 1), min(int(ax + dx * f), w - 1)]
        if r < 1.0:
            break
        ta += r
        if ta >= tb:
            return True
        f = tb / length
        r = clear[min(int(ay + dy * f), h - 1), min(int(ax + dx * f), w - 1)]
        if r < 1.0:
            break
        tb -= r
    if ta >= tb:
        return True
    fa, fb = ta / length, tb / length
    return _exact(free, ax + dx * fa, ay + dy * fa, ax + dx * fb, ay + dy * fb)


@nb.njit(cache=True)
def _segments_free(free, clear, ox, oy, res, a, b):  # pragma: no cover - compiled
    """Mask (M,) of free segments a[i] -> b[i] (a is (1, 2) or (M, 2), b is (M, 2))."""
    m = b.shape[0]
    out = np.empty(m, dtype=np.bool_)
    one = a.shape[0] == 1
    for i in range(m):
        j = 0 if one else i
        out[i] = _segment_free(free, clear, ox, oy, res, a[j, 0], a[j, 1], b[i, 0], b[i, 1])
    return out


@nb.njit(cache=True)
def _first_free(free, clear, ox, oy, res, a0, a1, b, order):  # pragma: no cover - compiled
    """Index into ``order`` of the first b[order[i]] with a free segment from (a0, a1), or -1."""
    for i in range(order.shape[0]):
        k = order[i]
        if _segment_free(free, clear, ox, oy, res, a0, a1, b[k, 0], b[k, 1]):
            return i
    return -1


class FastChecker:
    """A :class:`~.problem.ValidityChecker` whose segment checks run compiled (same answers).

    Everything else (point checks, corners, components, counters) is the wrapped checker's;
    the arrays are shared, not copied, so it sees the same map.  Wrap with :meth:`of`.
    """

    def __init__(self, checker: ValidityChecker) -> None:
        self.checker = checker
        self._free = np.ascontiguousarray(checker.free, dtype=np.bool_)
        self._clear = np.ascontiguousarray(checker.clearance_cells, dtype=np.float64)
        self._o = (float(checker.origin[0]), float(checker.origin[1]), float(checker.resolution))

    @staticmethod
    def of(checker: "ValidityChecker | FastChecker") -> "FastChecker":
        return checker if isinstance(checker, FastChecker) else FastChecker(checker)

    def __getattr__(self, name: str):  # everything not overridden below
        return getattr(self.checker, name)

    def segment_valid(self, a, b) -> bool:
        self.checker.segment_checks += 1
        ox, oy, res = self._o
        return bool(_segment_free(self._free, self._clear, ox, oy, res,
                                  float(a[0]), float(a[1]), float(b[0]), float(b[1])))

    def segments_valid(self, a, b, chunk_cells: int = 1_000_000) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 2)
        self.checker.segment_checks += len(b)
        if len(b) == 0:
            return np.zeros(0, dtype=bool)
        ox, oy, res = self._o
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 2)
        if len(a) != 1 and len(a) != len(b):
            a = np.repeat(a[:1], len(b), axis=0)
        return _segments_free(self._free, self._clear, ox, oy, res, a, b)

    def first_free(self, a: np.ndarray, b: np.ndarray, order: np.ndarray) -> int:
        """Position in ``order`` of the first row of ``b`` with a free segment from ``a`` (-1: none)."""
        ox, oy, res = self._o
        i = int(_first_free(self._free, self._clear, ox, oy, res, float(a[0]), float(a[1]), b,
                            np.ascontiguousarray(order, dtype=np.int64)))
        self.checker.segment_checks += (i + 1) if i >= 0 else len(order)
        return i

    def path_valid(self, path: np.ndarray) -> bool:
        p = np.asarray(path, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            return self.checker.path_valid(p)
        return bool(self.segments_valid(p[:-1], p[1:]).all())


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels, once per process, outside any timed loop.

    Every :class:`RRTStarPlanner` calls it on construction, so a service pays it when it builds its
    planner (about 0.3 s from the cache, seconds on the very first run), not in its first plan.
    """
    global _warm
    if _warm:
        return
    free = np.ones((4, 4), dtype=np.bool_)
    clear = np.zeros((4, 4))
    b = np.array([[3.5, 3.5], [0.5, 3.9]])
    _segments_free(free, clear, 0.0, 0.0, 1.0, np.array([[0.1, 0.2]]), b)
    _first_free(free, clear, 0.0, 0.0, 1.0, 0.1, 0.2, b, np.arange(2))
    _warm = True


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

    def __post_init__(self) -> None:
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


_K_RRT = math.e * 1.5  # k-nearest RRT* constant for d = 2


class _Tree:
    """Growable arrays of node positions, parents, costs and children lists."""

    def __init__(self, root: np.ndarray, capacity: int = 1024) -> None:
        self.xy = np.empty((capacity, 2))
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.cost = np.zeros(capacity)
        self.children: list[list[int]] = [[]]
        self.xy[0] = root
        self.n = 1

    def add(self, xy: np.ndarray, parent: int, cost: float) -> int:
        if self.n == len(self.xy):
            cap = 2 * len(self.xy)
            self.xy = np.resize(self.xy, (cap, 2))
            self.parent = np.resize(self.parent, cap)
            self.cost = np.resize(self.cost, cap)
        k = self.n
        self.xy[k] = xy
        self.parent[k] = parent
        self.cost[k] = cost
        self.children.append([])
        self.children[parent].append(k)
        self.n += 1
        return k

    def reparent(self, j: int, new_parent: int, new_cost: float) -> None:
        """Move node j under new_parent and shift the costs of its whole subtree."""
        self.children[int(self.parent[j])].remove(j)
        self.children[new_parent].append(j)
        self.parent[j] = new_parent
        delta = new_cost - self.cost[j]
        stack = [j]
        while stack:
            v = stack.pop()
            self.cost[v] += delta
            stack.extend(self.children[v])

    def branch(self, k: int) -> np.ndarray:
        """Positions from the root to node k."""
        idx = []
        while k >= 0:
            idx.append(k)
            k = int(self.parent[k])
        return self.xy[idx[::-1]].copy()


class RRTStarPlanner:
    """The RRT* family behind the :class:`~.problem.Planner` protocol."""

    def __init__(self, name: str, config: RRTConfig) -> None:
        self.name = name
        self.config = config
        warm_up()

    def plan(self, problem: PlanningProblem, checker: ValidityChecker | None = None) -> PlanResult:
        t0 = time.perf_counter()
        checker, reason = prepare(problem, checker)
        if reason:
            return PlanResult.failure(reason, time_s=time.perf_counter() - t0)
        assert checker is not None
        try:
            return _Search(self.config, problem, FastChecker.of(checker), t0).run()
        except (ValueError, FloatingPointError, IndexError, MemoryError) as exc:  # never kill the caller's loop
            return PlanResult.failure(f"{REASON_INTERNAL}: {type(exc).__name__}: {exc}",
                                      time_s=time.perf_counter() - t0)


class _Search:
    """State of one planning query (kept off the planner so planners stay stateless)."""

    def __init__(self, cfg: RRTConfig, problem: PlanningProblem, checker: FastChecker, t0: float):
        self.cfg = cfg
        self.problem = problem
        self.checker = checker
        self.t0 = t0
        self.rng = np.random.default_rng(problem.seed)
        self.start = np.asarray(problem.start, dtype=float)
        self.goal = np.asarray(problem.goal, dtype=float)
        self.tree = _Tree(self.start)
        self.lower_bound = float(np.hypot(*(self.goal - self.start)))
        free_area = float(checker.free.sum()) * checker.resolution ** 2
        # RRT* (Karaman & Frazzoli, 2011) bound for d = 2: gamma > 2 (1 + 1/d)^(1/d) (mu / zeta_d)^(1/d)
        self.gamma = cfg.gamma if cfg.gamma is not None else 2.0 * math.sqrt(1.5) * math.sqrt(free_area / math.pi) * 1.1
        hi = cfg.step_range[1] if cfg.step_range else 1.0
        self.max_radius = cfg.max_radius_m if cfg.max_radius_m is not None else 3.0 * cfg.step_m * max(1.0, hi / 2)
        self.lo = checker.bounds_min
        self.span = checker.bounds_max - checker.bounds_min
        self.goal_parent = -1
        self.best_path: np.ndarray | None = None
        self.best_cost = math.inf
        self.tree_goal_cost = math.inf
        self.beacons: np.ndarray | None = None
        self.first_solution = -1
        self.first_solution_time = math.nan
        self.history: list[float] = []  # best cost after each iteration from the first solution on

    # -- sampling and steering ------------------------------------------------------------
    def _sample(self, it: int) -> np.ndarray:
        cfg = self.cfg
        if cfg.smart and self.beacons is not None and it % cfg.beacon_ratio == 0:
            b = self.beacons[self.rng.integers(len(self.beacons))]
            r = cfg.beacon_radius_m * math.sqrt(self.rng.random())
            a = 2.0 * math.pi * self.rng.random()
            return b + r * np.array([math.cos(a), math.sin(a)])
        if self.rng.random() < cfg.goal_bias:
            return self.goal
        return self.lo + self.span * self.rng.random(2)

    def _steer(self, near: np.ndarray, q: np.ndarray, random_step: bool = True) -> np.ndarray | None:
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
        step = cfg.step_m
        if cfg.step_range is not None and random_step:  # Eq. 5: random step in [lo, hi] x eta
            step *= cfg.step_range[0] + (cfg.step_range[1] - cfg.step_range[0]) * self.rng.random()
        return near + u * min(step, dist)

    # -- main loop -----------------------------------------------------------------------
    def _done(self, it: int) -> bool:
        b = self.problem.budget
        if b.max_iterations is not None and it >= b.max_iterations:
            return True
        if b.max_time_s is not None and time.perf_counter() - self.t0 >= b.max_time_s:
            return True
        if self.tree.n >= self.cfg.max_nodes:
            return True
        if self.first_solution >= 0:
            if self.best_cost <= self.lower_bound * (1 + 1e-9):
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
        if self.first_solution >= 0:
            self.history.append(self.best_cost)
        while not self._done(it):
            it += 1
            self._extend(it)
            if self.first_solution >= 0:
                self.history.append(self.best_cost)
        return self._result(it)

    def _extend(self, it: int) -> None:
        tree, chk = self.tree, self.checker
        q = self._sample(it)
        xy = tree.xy[:tree.n]
        d2 = np.einsum("ij,ij->i", xy - q, xy - q)
        i_near = int(np.argmin(d2))
        new = self._steer(xy[i_near], q)
        if new is not None and not chk.point_valid(new[0], new[1]) and self.cfg.step_range is not None:
            new = self._steer(xy[i_near], q, random_step=False)  # Eq. 5 step blocked: try eta
        if new is None or not chk.point_valid(new[0], new[1]):
            return
        dn = np.hypot(xy[:, 0] - new[0], xy[:, 1] - new[1])
        n = tree.n + 1
        if self.cfg.k_nearest:  # k-nearest RRT*: k = e (1 + 1/d) log n, as OMPL's default
            k = min(tree.n, int(math.ceil(_K_RRT * math.log(n))))
            near = np.argpartition(dn, k - 1)[:k] if k < tree.n else np.arange(tree.n)
        else:
            radius = min(self.gamma * math.sqrt(math.log(n) / n), self.max_radius)
            near = np.flatnonzero(dn <= radius)
        if i_near not in near:
            near = np.append(near, i_near)
        cand = tree.cost[near] + dn[near]
        order = np.argsort(cand)
        parent = self._cheapest_free_parent(near[order], new)
        if parent < 0:
            return
        k = tree.add(new, parent, float(tree.cost[parent] + dn[parent]))
        self._rewire(k, near, dn, parent)
        self._try_goal(k, it)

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
            c = ck + dn[j]
            if c < tree.cost[j] - 1e-12:  # an earlier re-parent in this loop may have lowered it
                tree.reparent(j, k, c)

    def _try_goal(self, k: int, it: int) -> None:
        tree, cfg = self.tree, self.cfg
        new = tree.xy[k]
        dg = math.hypot(self.goal[0] - new[0], self.goal[1] - new[1])
        reach = dg <= max(cfg.step_m, self.problem.goal_tolerance_m) or cfg.straight_to_goal
        if self.goal_parent >= 0:
            self.tree_goal_cost = float(tree.cost[self.goal_parent]) + float(
                np.hypot(*(self.goal - tree.xy[self.goal_parent])))
        cand = float(tree.cost[k]) + dg
        if reach and cand < min(self.tree_goal_cost, self.best_cost) - 1e-9 and self.checker.segment_valid(new, self.goal):
            self.goal_parent = k
            self.tree_goal_cost = cand
        if self.goal_parent >= 0 and self.tree_goal_cost < self.best_cost - 1e-9:
            self._improve(it)

    def _improve(self, it: int) -> None:
        path = np.vstack([self.tree.branch(self.goal_parent), self.goal])
        if self.cfg.smart:  # RRT*-Smart path optimisation; its nodes become the beacons
            path = shortcut(path, self.checker)
            self.beacons = path[1:-1] if len(path) > 2 else path
        cost = path_length(path)
        if cost < self.best_cost:
            self.best_path, self.best_cost = path, cost
        if self.first_solution < 0:
            self.first_solution = it
            self.first_solution_time = time.perf_counter() - self.t0

    def _result(self, it: int) -> PlanResult:
        elapsed = time.perf_counter() - self.t0
        if self.best_path is None:
            return PlanResult.failure(
                f"{REASON_BUDGET}: no path within {it} iterations / {elapsed:.3f} s "
                f"({self.tree.n} nodes)", nodes=self.tree.n, iterations=it, time_s=elapsed)
        path = self.best_path
        if self.cfg.smoothing:
            path = smooth(path, self.checker, self.cfg.smoothing_tube_m)
        elapsed = time.perf_counter() - self.t0
        return PlanResult(True, path, path_length(path), self.tree.n, it, elapsed, "",
                          self.first_solution, self.first_solution_time)


# -- registry -----------------------------------------------------------------------------
BASE_CONFIGS: dict[str, RRTConfig] = {
    "rrt_star": RRTConfig(),
    "rrt_star_smart": RRTConfig(smart=True),
    "modified_rrt_star_smart": RRTConfig(smart=True, straight_to_goal=True, goal_steering=0.5,
                                         step_range=(1.0, 5.0), smoothing=True),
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


PlannerFactory = Callable[..., RRTStarPlanner]
