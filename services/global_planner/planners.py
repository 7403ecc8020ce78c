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

import numpy as np

from .problem import (REASON_BUDGET, REASON_INTERNAL, PlanningProblem, PlanResult, ValidityChecker, path_length,
                      prepare)
from .smoothing import shortcut, smooth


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

    def plan(self, problem: PlanningProblem, checker: ValidityChecker | None = None) -> PlanResult:
        t0 = time.perf_counter()
        checker, reason = prepare(problem, checker)
        if reason:
            return PlanResult.failure(reason, time_s=time.perf_counter() - t0)
        assert checker is not None
        try:
            return _Search(self.config, problem, checker, t0).run()
        except (ValueError, FloatingPointError, IndexError, MemoryError) as exc:  # never kill the caller's loop
            return PlanResult.failure(f"{REASON_INTERNAL}: {type(exc).__name__}: {exc}",
                                      time_s=time.perf_counter() - t0)


class _Search:
    """State of one planning query (kept off the planner so planners stay stateless)."""

    def __init__(self, cfg: RRTConfig, problem: PlanningProblem, checker: ValidityChecker, t0: float):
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
        """First node of ``ranked`` (cheapest first) with a free segment to ``new``, or -1.

        Candidates are tested in growing batches (1, 4, 16, ...) so a blocked favourite costs a
        few checks, not one per neighbour.
        """
        chk, xy = self.checker, self.tree.xy
        if chk.segment_valid(xy[ranked[0]], new):
            return int(ranked[0])
        start, size = 1, 4
        while start < len(ranked):
            batch = ranked[start:start + size]
            ok = np.flatnonzero(chk.segments_valid(new, xy[batch]))
            if len(ok):
                return int(batch[ok[0]])
            start += size
            size *= 4
        return -1

    def _rewire(self, k: int, near: np.ndarray, dn: np.ndarray, parent: int) -> None:
        """Re-parent neighbours that get cheaper through the new node k (one batched check)."""
        tree, chk = self.tree, self.checker
        ck = tree.cost[k]
        cand = near[(near != parent) & (near != 0)]
        cand = cand[ck + dn[cand] < tree.cost[cand] - 1e-12]
        if len(cand) == 0:
            return
        free = chk.segments_valid(tree.xy[k], tree.xy[cand]) if len(cand) > 1 else np.array(
            [chk.segment_valid(tree.xy[k], tree.xy[cand[0]])])
        for j in cand[free]:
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
