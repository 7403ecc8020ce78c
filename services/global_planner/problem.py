"""Planning protocol of the global planner: problem, result, planner interface, validity.

Modelled on Nav2's ``nav2_core::GlobalPlanner`` and OMPL's small interfaces: a
:class:`PlanningProblem` says *what* to solve (grid, inflation, start, goal, budget, seed),
a :class:`Planner` says *how*, and a :class:`ValidityChecker` is the single authority on
which points and segments are free.  Everything is numpy (the segment checks compiled with
numba, :mod:`.kernels`) and knows nothing of Zenoh.

Grid convention (zenav occupancy grid)
--------------------------------------
``grid`` is a 2-D ``int8`` array indexed ``grid[row, col]`` with ``row`` along +y (north) and
``col`` along +x (east).  Values: ``-1`` unknown, ``0..100`` occupancy probability in percent.
``origin`` is the ENU position (x, y) in metres of the *outer corner* of cell (0, 0), so the
centre of cell (row, col) is ``origin + ((col + 0.5) * res, (row + 0.5) * res)``.

Validity
--------
A cell is an obstacle when its value is ``>= occupied_threshold`` (or unknown and
``unknown_as == "occupied"``).  The grid is inflated with a Euclidean distance transform: a cell is
blocked when its centre lies within ``inflation_radius_m`` of an obstacle cell's centre.
Points outside the map are invalid.  Segments are checked exactly (every cell a segment crosses,
at sub-cell precision, ends included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from scipy import ndimage

from . import kernels

UnknownPolicy = Literal["free", "occupied"]

#: Reasons a plan can fail, one constant each, so callers (the service shell, the ground
#: station) can switch on them.  The human-readable detail follows after a colon.
REASON_BAD_PROBLEM = "bad_problem"
REASON_START_OUTSIDE = "start_outside_map"
REASON_GOAL_OUTSIDE = "goal_outside_map"
REASON_START_BLOCKED = "start_in_obstacle"
REASON_GOAL_BLOCKED = "goal_in_obstacle"
REASON_UNREACHABLE = "goal_unreachable"
REASON_BUDGET = "budget_exhausted"
REASON_INTERNAL = "internal_error"

_CORNER_NUDGE = 1e-4  # cells: corners sit this far inside free space


@dataclass(frozen=True)
class Budget:
    """Termination budget: wall-clock seconds and/or iterations (at least one must be set).

    ``target_cost_m`` (optional) ends a query early, as soon as the best path is that short or
    shorter: "good enough" for an anytime planner, and the benchmark's time-to-near-optimal
    protocol (``zenav bench planners``).
    """

    max_time_s: float | None = 1.0
    max_iterations: int | None = None
    target_cost_m: float | None = None

    def __post_init__(self) -> None:
        if self.max_time_s is None and self.max_iterations is None:
            raise ValueError("Budget needs max_time_s and/or max_iterations")
        if self.max_time_s is not None and not (math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise ValueError(f"max_time_s must be finite and > 0, got {self.max_time_s!r}")
        if self.max_iterations is not None and self.max_iterations <= 0:
            raise ValueError(f"max_iterations must be > 0, got {self.max_iterations!r}")
        if self.target_cost_m is not None and not (math.isfinite(self.target_cost_m) and self.target_cost_m > 0):
            raise ValueError(f"target_cost_m must be finite and > 0, got {self.target_cost_m!r}")


@dataclass(frozen=True)
class PlanningProblem:
    """One global planning query on an occupancy grid.

    Attributes:
        grid: ``int8`` (H, W) occupancy grid, -1 unknown, 0..100 percent (see module doc).
        resolution: cell size in metres.
        origin: ENU (x, y) in metres of cell (0, 0)'s outer corner.
        start: ENU (x, y) start position in metres.
        goal: ENU (x, y) goal position in metres.
        inflation_radius_m: vehicle radius plus safety margin, metres.
        unknown_as: whether unknown cells are treated as ``"free"`` or ``"occupied"``.
        occupied_threshold: occupancy percent at or above which a cell is an obstacle.
        budget: time and/or iteration budget.
        seed: seed of the planner's random generator (determinism).
        goal_tolerance_m: a path ending this close to the goal counts as reaching it.
    """

    grid: np.ndarray
    resolution: float
    origin: tuple[float, float]
    start: tuple[float, float]
    goal: tuple[float, float]
    inflation_radius_m: float = 0.5
    unknown_as: UnknownPolicy = "free"
    occupied_threshold: int = 50
    budget: Budget = field(default_factory=Budget)
    seed: int = 0
    goal_tolerance_m: float = 1e-6

    def with_goal(self, goal: tuple[float, float]) -> PlanningProblem:
        """Same problem with another goal."""
        return replace(self, goal=(float(goal[0]), float(goal[1])))

    def with_start(self, start: tuple[float, float]) -> PlanningProblem:
        """Same problem with another start."""
        return replace(self, start=(float(start[0]), float(start[1])))

    def with_seed(self, seed: int) -> PlanningProblem:
        """Same problem with another random seed."""
        return replace(self, seed=int(seed))


@dataclass
class PlanResult:
    """Outcome of one planning query.

    Attributes:
        success: whether ``path`` joins start to goal through free space.
        path: (N, 2) float array of ENU waypoints in metres (empty (0, 2) on failure).
        cost: distance cost, Eq. 6 of the seed: path length in metres (``inf`` on failure).
        nodes: vertices in the planner's tree/graph when it stopped.
        iterations: planner iterations performed.
        time_s: wall-clock seconds spent.
        reason: empty on success, else ``"<code>: <detail>"`` with a ``REASON_*`` code.
        first_solution_iteration: iteration of the first solution (-1 if none).
        first_solution_time_s: wall-clock seconds to the first solution (NaN if none or unknown).
    """

    success: bool
    path: np.ndarray
    cost: float
    nodes: int
    iterations: int
    time_s: float
    reason: str = ""
    first_solution_iteration: int = -1
    first_solution_time_s: float = math.nan

    @property
    def reason_code(self) -> str:
        """The ``REASON_*`` code part of :attr:`reason` (empty on success)."""
        return self.reason.split(":", 1)[0]

    @staticmethod
    def failure(reason: str, nodes: int = 0, iterations: int = 0, time_s: float = 0.0) -> PlanResult:
        """A failed result with an empty path and infinite cost."""
        return PlanResult(False, np.zeros((0, 2)), math.inf, nodes, iterations, time_s, reason)


@runtime_checkable
class Planner(Protocol):
    """A global planner: stateless between calls, deterministic for ``problem.seed``."""

    name: str

    def plan(self, problem: PlanningProblem, checker: ValidityChecker | None = None) -> PlanResult:
        """Solve ``problem``; never raises on an unsolvable query (returns a failed result)."""
        ...


def path_length(path: np.ndarray) -> float:
    """Distance cost of Eq. 6: sum of segment lengths of an (N, 2) path, metres."""
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"path must be (N, 2), got {p.shape}")
    if len(p) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def _check_grid(problem: PlanningProblem) -> np.ndarray:
    grid = np.asarray(problem.grid)
    if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
        raise ValueError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
    if not np.issubdtype(grid.dtype, np.integer):
        raise ValueError(f"grid must be an integer (int8) array, got {grid.dtype}")
    if not (math.isfinite(problem.resolution) and problem.resolution > 0):
        raise ValueError(f"resolution must be finite and > 0, got {problem.resolution!r}")
    if not all(math.isfinite(v) for v in problem.origin) or len(problem.origin) != 2:
        raise ValueError(f"origin must be two finite numbers, got {problem.origin!r}")
    if not (math.isfinite(problem.inflation_radius_m) and problem.inflation_radius_m >= 0):
        raise ValueError(f"inflation_radius_m must be finite and >= 0, got {problem.inflation_radius_m!r}")
    if problem.unknown_as not in ("free", "occupied"):
        raise ValueError(f"unknown_as must be 'free' or 'occupied', got {problem.unknown_as!r}")
    return grid


class ValidityChecker:
    """Point and segment validity against the inflated grid of one problem.

    Build once per map (the distance transform is the expensive part) and share between
    planners, the benchmark's OMPL adapters, the smoother and the replanning logic.
    """

    def __init__(self, problem: PlanningProblem) -> None:
        grid = _check_grid(problem)
        self.resolution = float(problem.resolution)
        self.origin = np.array(problem.origin, dtype=float)
        self.inflation_radius_m = float(problem.inflation_radius_m)
        self.shape = grid.shape
        obstacle = grid >= problem.occupied_threshold
        if problem.unknown_as == "occupied":
            obstacle |= grid < 0
        self.obstacle = obstacle
        self.free = inflate_free(obstacle, self.resolution, self.inflation_radius_m)
        # Guaranteed clearance (cells) of any point in a cell: distance from the cell centre to
        # the nearest blocked cell centre (outside the map counts as blocked), minus the two
        # half-diagonals (point offset in its cell, extent of the blocked cell).
        edt = ndimage.distance_transform_edt(np.pad(self.free, 1, constant_values=False))[1:-1, 1:-1]
        self.clearance_cells = np.maximum(edt - math.sqrt(2.0) - 1e-6, 0.0)
        h, w = self.shape
        self.bounds_min = self.origin.copy()
        self.bounds_max = self.origin + np.array([w, h], dtype=float) * self.resolution
        self.segment_checks = 0
        # the compiled checks' views of the same arrays (contiguous: no copy)
        self._free = np.ascontiguousarray(self.free, dtype=np.bool_)
        self._clear = np.ascontiguousarray(self.clearance_cells, dtype=np.float64)
        self._o = (float(self.origin[0]), float(self.origin[1]), self.resolution)

    # -- coordinates -------------------------------------------------------------------
    def to_cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of (N, 2) points (may be out of range)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        rel = (p - self.origin) / self.resolution
        with np.errstate(invalid="ignore"):
            col = np.floor(rel[:, 0])
            row = np.floor(rel[:, 1])
        bad = ~np.isfinite(col) | ~np.isfinite(row)
        col[bad] = -1
        row[bad] = -1
        return row.astype(np.int64), col.astype(np.int64)

    def cell_center(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """ENU centres (N, 2) of cells."""
        return self.origin + (np.stack([col, row], axis=-1) + 0.5) * self.resolution

    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask: points inside the map's rectangle (NaN -> False)."""
        row, col = self.to_cells(points)
        return (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])

    # -- validity ----------------------------------------------------------------------
    def points_valid(self, points: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask: points in the map and in a free (inflated) cell."""
        row, col = self.to_cells(points)
        inside = (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        out = np.zeros(row.shape, dtype=bool)
        out[inside] = self.free[row[inside], col[inside]]
        return out

    def point_valid(self, x: float, y: float) -> bool:
        """Scalar point check (fast path for planners and OMPL callbacks)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        c = int(math.floor((x - self.origin[0]) / self.resolution))
        r = int(math.floor((y - self.origin[1]) / self.resolution))
        if r < 0 or c < 0 or r >= self.shape[0] or c >= self.shape[1]:
            return False
        return bool(self.free[r, c])

    def segment_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight segment a -> b lies in free space (every cell it crosses).

        Exact grid traversal (supercover), so any sub-segment of a free segment is free, which
        keeps the planners, the smoother and the replanning logic consistent with one another;
        compiled, with the clearance field accepting open-space segments without traversal
        (:mod:`.kernels`).
        """
        self.segment_checks += 1
        ox, oy, res = self._o
        return bool(kernels.segment_free(self._free, self._clear, ox, oy, res,
                                         float(a[0]), float(a[1]), float(b[0]), float(b[1])))

    def segments_valid(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Boolean (M,) mask of the segments a[i] -> b[i]; ``a`` may be one point (2,) for all."""
        b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 2)
        self.segment_checks += len(b)
        if len(b) == 0:
            return np.zeros(0, dtype=bool)
        a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 2)
        if len(a) != 1 and len(a) != len(b):
            raise ValueError(f"segments_valid: {len(a)} starts for {len(b)} ends")
        ox, oy, res = self._o
        return kernels.segments_free(self._free, self._clear, ox, oy, res, a, b)

    def first_free(self, a: np.ndarray, b: np.ndarray, order: np.ndarray) -> int:
        """Position in ``order`` of the first row of ``b`` with a free segment from ``a`` (-1: none)."""
        ox, oy, res = self._o
        i = int(kernels.first_free(self._free, self._clear, ox, oy, res, float(a[0]), float(a[1]),
                                   np.ascontiguousarray(b, dtype=np.float64),
                                   np.ascontiguousarray(order, dtype=np.int64)))
        self.segment_checks += (i + 1) if i >= 0 else len(order)
        return i

    def path_valid(self, path: np.ndarray) -> bool:
        """Whether every segment of an (N, 2) path is free (a single point: point check)."""
        p = np.asarray(path, dtype=float).reshape(-1, 2)
        if len(p) == 0:
            return False
        if len(p) == 1:
            return bool(self.points_valid(p)[0])
        return bool(self.segments_valid(p[:-1], p[1:]).all())

    def first_blocked_segment(self, path: np.ndarray) -> int:
        """Index of the first blocked segment of a path, or -1 if the path is free."""
        p = np.asarray(path, dtype=float).reshape(-1, 2)
        if len(p) < 2:
            return -1 if len(p) == 0 or self.points_valid(p)[0] else 0
        ok = self.segments_valid(p[:-1], p[1:])
        bad = np.flatnonzero(~ok)
        return int(bad[0]) if len(bad) else -1

    def convex_corners(self) -> np.ndarray:
        """ENU positions (K, 2) of convex corners of the blocked region, nudged into free space.

        A shortest free path among blocked square cells bends only at such corners (grid
        vertices with exactly one of their four cells blocked).  Cached per checker; see
        :meth:`corner_signs` for their orientation.
        """
        if not hasattr(self, "_corners"):
            padded = np.pad(~self.free, 1, constant_values=False)
            # Element (r, c) of these (H+1, W+1) views is grid vertex (x = c, y = r) in cell
            # units: the corner of cells (r-1, c-1) sw, (r-1, c) se, (r, c-1) nw and (r, c) ne.
            sw, se = padded[:-1, :-1], padded[:-1, 1:]
            nw, ne = padded[1:, :-1], padded[1:, 1:]
            count = sw.astype(np.int8) + se + nw + ne
            pts, signs = [], []
            for cell, sx, sy in ((sw, 1, 1), (se, -1, 1), (nw, 1, -1), (ne, -1, -1)):
                r, c = np.nonzero((count == 1) & cell)  # nudge away from the blocked cell
                pts.append(np.stack([c + sx * _CORNER_NUDGE, r + sy * _CORNER_NUDGE], axis=1))
                signs.append(np.full(len(r), float(sx * sy)))
            xy = self.origin + np.concatenate(pts).astype(float) * self.resolution
            ok = self.points_valid(xy)
            self._corners = xy[ok]
            self._corner_signs = np.concatenate(signs)[ok]
        return self._corners

    def corner_signs(self) -> np.ndarray:
        """Orientation (K,) of :meth:`convex_corners`: +1 when the blocked cell is SW or NE of the
        corner, -1 when SE or NW.  A line through a corner with direction d stays tangent to its
        blocked cell (never cuts into it) iff ``sign * d.x * d.y <= 0``; only such lines can
        carry a shortest path bending there (the bitangent rule of visibility graphs).
        """
        self.convex_corners()
        return self._corner_signs

    # -- connectivity ------------------------------------------------------------------
    def components(self) -> np.ndarray:
        """8-connected labels of the free cells (0 = blocked); cached."""
        if not hasattr(self, "_labels"):
            self._labels, _ = ndimage.label(self.free, structure=np.ones((3, 3), dtype=bool))
        return self._labels

    def connected(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether two valid points lie in the same 8-connected free component."""
        labels = self.components()
        ra, ca = self.to_cells(np.asarray(a))
        rb, cb = self.to_cells(np.asarray(b))
        la = labels[ra[0], ca[0]]
        return bool(la != 0 and la == labels[rb[0], cb[0]])


def inflate_free(obstacle: np.ndarray, resolution: float, radius_m: float) -> np.ndarray:
    """Free mask after inflating ``obstacle`` cells by ``radius_m`` (Euclidean, centre to centre)."""
    if not obstacle.any():
        return np.ones(obstacle.shape, dtype=bool)
    if radius_m <= 0:
        return ~obstacle
    dist_m = ndimage.distance_transform_edt(~obstacle) * resolution
    return dist_m > radius_m


def check_query(problem: PlanningProblem, checker: ValidityChecker) -> str:
    """Reason the query cannot be solved ("" if it may be): outside, blocked, disconnected."""
    for name, p, outside, blocked in (
        ("start", problem.start, REASON_START_OUTSIDE, REASON_START_BLOCKED),
        ("goal", problem.goal, REASON_GOAL_OUTSIDE, REASON_GOAL_BLOCKED),
    ):
        arr = np.asarray(p, dtype=float)
        if arr.shape != (2,) or not np.isfinite(arr).all():
            return f"{REASON_BAD_PROBLEM}: {name} must be two finite numbers, got {p!r}"
        if not checker.in_bounds(arr)[0]:
            lo, hi = checker.bounds_min, checker.bounds_max
            return (f"{outside}: {name} ({arr[0]:.2f}, {arr[1]:.2f}) is outside the map "
                    f"[{lo[0]:.2f}, {hi[0]:.2f}] x [{lo[1]:.2f}, {hi[1]:.2f}] m")
        if not checker.point_valid(arr[0], arr[1]):
            return (f"{blocked}: {name} ({arr[0]:.2f}, {arr[1]:.2f}) is inside an obstacle "
                    f"inflated by {checker.inflation_radius_m:.2f} m")
    if not checker.connected(np.asarray(problem.start), np.asarray(problem.goal)):
        return (f"{REASON_UNREACHABLE}: no free connection from start {tuple(problem.start)} "
                f"to goal {tuple(problem.goal)} with inflation {checker.inflation_radius_m:.2f} m")
    return ""


def prepare(problem: PlanningProblem, checker: ValidityChecker | None = None) -> tuple[ValidityChecker | None, str]:
    """Build (or reuse) the checker and vet the query; bad grids become a reason, not a raise."""
    try:
        if checker is None:
            checker = ValidityChecker(problem)
        return checker, check_query(problem, checker)
    except (ValueError, TypeError) as exc:
        return None, f"{REASON_BAD_PROBLEM}: {exc}"
