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

Cost
----
The objective is the path length (Eq. 6 of the seed), with the length through unknown cells
multiplied by ``unknown_cost`` when unknown space is free (``unknown_as == "free"``): 1.0 makes it
the plain length, more makes a planner prefer mapped free space (:meth:`ValidityChecker.path_cost`).

Outcomes
--------
Every answer carries a :class:`PlanCode` (``PlanResult.code``) and a human-readable ``reason``;
the code, never the text, is what callers switch on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np
from scipy import ndimage

from . import kernels
from .settings import PlannerSettings, UnknownPolicy

__all__ = ["Budget", "PlanCode", "PlanResult", "Planner", "PlanningProblem", "UnknownPolicy",
           "ValidityChecker", "check_query", "inflate_free", "obstacle_distance", "path_length", "prepare"]


class PlanCode(str, Enum):
    """Every outcome of a planning request, as OMPL's ``PlannerStatus`` or Nav2's
    ComputePathToPose error codes.  The value travels as ``PlanStatus.code``.

    :attr:`state` is what the ground station is told: ``ok``; ``planning`` (waiting for an
    input); ``refused`` (the goal itself is wrong: only a goal in a known obstacle or its
    inflation, a non-finite goal, a goal beyond the mission radius); ``failed`` (a goal that
    may be served, but not now: no way through the current map, the budget ran out, ...).
    """

    OK = "ok"
    NO_MAP = "no_map"                        # no map received yet
    NO_POSE = "no_pose"                      # vehicle position unknown
    NO_GOAL = "no_goal"                      # nothing to plan to
    GOAL_NOT_FINITE = "goal_not_finite"
    GOAL_BEYOND_RADIUS = "goal_beyond_radius"   # farther than mission_radius_m from the map origin
    GOAL_BLOCKED = "goal_blocked"            # in a known obstacle or within its inflation
    START_BLOCKED = "start_blocked"          # the vehicle is in an obstacle's inflation, beyond snapping
    UNREACHABLE = "unreachable"              # no free connection through the planning window
    TIMEOUT = "timeout"                      # the budget ran out before a path was found
    TOO_FAR = "too_far"                      # start and goal too far apart for one planning window
    START_OUTSIDE_GRID = "start_outside_grid"   # a problem's grid does not contain its start ...
    GOAL_OUTSIDE_GRID = "goal_outside_grid"     # ... or goal (the service's window always does)
    BAD_PROBLEM = "bad_problem"              # malformed grid, resolution, origin or setting
    INTERNAL_ERROR = "internal_error"        # a planner raised (a bug, reported, never a crash)

    @property
    def state(self) -> str:
        """``PlanStatus.state`` for this outcome: ok, planning, refused or failed."""
        if self is PlanCode.OK:
            return "ok"
        if self in (PlanCode.NO_MAP, PlanCode.NO_POSE, PlanCode.NO_GOAL):
            return "planning"
        if self in (PlanCode.GOAL_NOT_FINITE, PlanCode.GOAL_BEYOND_RADIUS, PlanCode.GOAL_BLOCKED):
            return "refused"
        return "failed"


_CORNER_NUDGE = 1e-4  # cells: corners sit this far inside free space


@dataclass(frozen=True)
class Budget:
    """Termination budget: wall-clock seconds and/or iterations (at least one must be set).

    ``target_cost_m`` (optional) ends a query early, as soon as the best path is that short or
    shorter: "good enough" for an anytime planner, and the benchmark's time-to-near-optimal
    protocol (``zenav bench planners``).  ``bound_margin`` ends it as soon as the best cost is
    within that relative margin of the query's lower bound (the straight line from start to
    goal: no path is shorter, and none cheaper, every cost weight being >= 1); the default only
    stops at the bound itself.  The service's rule is this margin or the time budget.
    """

    max_time_s: float | None = 1.0
    max_iterations: int | None = None
    target_cost_m: float | None = None
    bound_margin: float = 1e-9

    def __post_init__(self) -> None:
        if self.max_time_s is None and self.max_iterations is None:
            raise ValueError("Budget needs max_time_s and/or max_iterations")
        if self.max_time_s is not None and not (math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise ValueError(f"max_time_s must be finite and > 0, got {self.max_time_s!r}")
        if self.max_iterations is not None and self.max_iterations <= 0:
            raise ValueError(f"max_iterations must be > 0, got {self.max_iterations!r}")
        if self.target_cost_m is not None and not (math.isfinite(self.target_cost_m) and self.target_cost_m > 0):
            raise ValueError(f"target_cost_m must be finite and > 0, got {self.target_cost_m!r}")
        if not (math.isfinite(self.bound_margin) and self.bound_margin >= 0):
            raise ValueError(f"bound_margin must be finite and >= 0, got {self.bound_margin!r}")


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
        unknown_cost: multiplier on path length through unknown cells (>= 1; used when unknown
            space is free).

    The defaults of the fields that are settings are :class:`~.settings.PlannerSettings`'.
    """

    grid: np.ndarray
    resolution: float
    origin: tuple[float, float]
    start: tuple[float, float]
    goal: tuple[float, float]
    inflation_radius_m: float = PlannerSettings.inflation_radius_m
    unknown_as: UnknownPolicy = PlannerSettings.unknown_as
    occupied_threshold: int = PlannerSettings.occupied_threshold
    budget: Budget = field(default_factory=Budget)
    seed: int = 0
    goal_tolerance_m: float = 1e-6
    unknown_cost: float = PlannerSettings.unknown_cost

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
        cost: the objective: distance cost, Eq. 6 of the seed, the path length in metres, with
            the length through unknown cells times ``unknown_cost`` (``inf`` on failure).
        nodes: vertices in the planner's tree/graph when it stopped.
        iterations: planner iterations performed.
        time_s: wall-clock seconds spent.
        reason: human-readable detail (empty on success); switch on :attr:`code`, not on it.
        first_solution_iteration: iteration of the first solution (-1 if none).
        first_solution_time_s: wall-clock seconds to the first solution (NaN if none or unknown).
        code: the outcome (:attr:`PlanCode.OK` on success).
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
    code: PlanCode = PlanCode.OK

    @property
    def length_m(self) -> float:
        """Length of :attr:`path` in metres (``inf`` on failure)."""
        return path_length(self.path) if self.success else math.inf

    @staticmethod
    def failure(code: PlanCode, reason: str, nodes: int = 0, iterations: int = 0,
                time_s: float = 0.0) -> PlanResult:
        """A failed result with an empty path and infinite cost."""
        if code is PlanCode.OK:
            raise ValueError("a failure needs a failure code")
        return PlanResult(False, np.zeros((0, 2)), math.inf, nodes, iterations, time_s, reason, code=code)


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
    if not (math.isfinite(problem.unknown_cost) and problem.unknown_cost >= 1.0):
        raise ValueError(f"unknown_cost must be finite and >= 1, got {problem.unknown_cost!r}")
    return grid


def obstacle_distance(obstacle: np.ndarray, exact_within: int | None = None) -> np.ndarray:
    """Distance (cells) from every cell centre to the nearest obstacle cell centre (inf: none).

    One distance transform serves every inflation of a grid: ``ValidityChecker(problem,
    distance)`` thresholds it instead of transforming again (the service's two margins).

    With ``exact_within`` = n the transform runs only over the obstacles' bounding box grown by n
    cells (exact there: every obstacle is inside); beyond it, the distance to the box, a lower
    bound that is > n.  Any inflation of at most n cells is then exact, and a mostly unknown
    window (its obstacles near the mapped area) costs a fraction of the whole transform.
    """
    if not obstacle.any():
        return np.full(obstacle.shape, np.inf)
    h, w = obstacle.shape
    rows, cols = np.flatnonzero(obstacle.any(axis=1)), np.flatnonzero(obstacle.any(axis=0))
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
    if exact_within is None:
        return ndimage.distance_transform_edt(~obstacle)
    n = int(exact_within)
    R0, R1, C0, C1 = max(r0 - n, 0), min(r1 + n + 1, h), max(c0 - n, 0), min(c1 + n + 1, w)
    if (R1 - R0) * (C1 - C0) >= 0.8 * h * w:
        return ndimage.distance_transform_edt(~obstacle)
    dy = np.maximum(np.maximum(r0 - np.arange(h), np.arange(h) - r1), 0).astype(float)
    dx = np.maximum(np.maximum(c0 - np.arange(w), np.arange(w) - c1), 0).astype(float)
    out = np.hypot(dy[:, None], dx[None, :])
    out[R0:R1, C0:C1] = ndimage.distance_transform_edt(~obstacle[R0:R1, C0:C1])
    return out


class ValidityChecker:
    """Point and segment validity against the inflated grid of one problem.

    Build once per map (the distance transform is the expensive part) and share between
    planners, the benchmark's OMPL adapters, the smoother and the replanning logic.  With
    ``distance`` (:func:`obstacle_distance` of this grid's obstacles) no transform runs: the free
    mask is the same threshold of it, and the clearance field a lower bound of the exact one
    (the segment checks stay exact; only their shortcuts through open space get shorter); it may
    be a lower bound where it exceeds the inflation (``obstacle_distance(.., exact_within)``).

    The checker also carries the problem's cost field: ``weighted`` when unknown space is free,
    ``unknown_cost > 1`` and the grid has unknown cells (:meth:`segment_cost`, :meth:`path_cost`).
    """

    def __init__(self, problem: PlanningProblem, distance: np.ndarray | None = None) -> None:
        grid = _check_grid(problem)
        self.resolution = float(problem.resolution)
        self.origin = np.array(problem.origin, dtype=float)
        self.inflation_radius_m = float(problem.inflation_radius_m)
        self.shape = grid.shape
        obstacle = grid >= problem.occupied_threshold
        if problem.unknown_as == "occupied":
            obstacle |= grid < 0
        self.obstacle = obstacle
        if distance is None:
            self.free = inflate_free(obstacle, self.resolution, self.inflation_radius_m)
            # Guaranteed clearance (cells) of any point in a cell: distance from the cell centre to
            # the nearest blocked cell centre (outside the map counts as blocked), minus the two
            # half-diagonals (point offset in its cell, extent of the blocked cell).
            edt = ndimage.distance_transform_edt(np.pad(self.free, 1, constant_values=False))[1:-1, 1:-1]
        else:
            if distance.shape != grid.shape:
                raise ValueError(f"distance field {distance.shape} does not match the grid {grid.shape}")
            self.free = distance * self.resolution > self.inflation_radius_m   # = inflate_free
            # A blocked cell b lies within the radius of an obstacle o, so for any cell c
            # |c - b| >= |c - o| - |o - b| >= distance(c) - radius: a lower bound of the distance
            # to the nearest blocked cell centre; the map's edge bounds it too.
            h, w = grid.shape
            rows = np.minimum(np.arange(h) + 1, h - np.arange(h)).astype(float)
            cols = np.minimum(np.arange(w) + 1, w - np.arange(w)).astype(float)
            edt = np.minimum(distance - self.inflation_radius_m / self.resolution,
                             np.minimum(rows[:, None], cols[None, :]))
        self.clearance_cells = np.maximum(edt - math.sqrt(2.0) - 1e-6, 0.0)
        self.unknown_cost = float(problem.unknown_cost)
        unknown = grid < 0
        self.weighted = problem.unknown_as == "free" and self.unknown_cost != 1.0 and bool(unknown.any())
        self._unknown = np.ascontiguousarray(unknown if self.weighted else np.zeros((1, 1), dtype=bool))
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

    # -- cost --------------------------------------------------------------------------
    def segment_cost(self, a: np.ndarray, b: np.ndarray) -> float:
        """Objective of the segment a -> b: its length, the part through unknown cells times
        ``unknown_cost`` when :attr:`weighted` (sampled at least once per cell)."""
        if not self.weighted:
            return float(math.hypot(b[0] - a[0], b[1] - a[1]))
        ox, oy, res = self._o
        return float(kernels.segment_cost(self._unknown, self.unknown_cost, ox, oy, res,
                                          float(a[0]), float(a[1]), float(b[0]), float(b[1])))

    def path_cost(self, path: np.ndarray) -> float:
        """Objective of an (N, 2) path: :func:`path_length` unless :attr:`weighted`."""
        p = np.ascontiguousarray(path, dtype=np.float64).reshape(-1, 2)
        if not self.weighted:
            return path_length(p)
        ox, oy, res = self._o
        return float(kernels.path_cost(self._unknown, self.unknown_cost, ox, oy, res, p))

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


def check_query(problem: PlanningProblem, checker: ValidityChecker) -> PlanResult | None:
    """Why the query cannot be solved (a failed result), or None if it may be: a point that is
    not finite, outside the grid or blocked; start and goal in different free components."""
    for name, p, not_finite, outside, blocked in (
        ("start", problem.start, PlanCode.BAD_PROBLEM, PlanCode.START_OUTSIDE_GRID, PlanCode.START_BLOCKED),
        ("goal", problem.goal, PlanCode.GOAL_NOT_FINITE, PlanCode.GOAL_OUTSIDE_GRID, PlanCode.GOAL_BLOCKED),
    ):
        arr = np.asarray(p, dtype=float)
        if arr.shape != (2,) or not np.isfinite(arr).all():
            return PlanResult.failure(not_finite, f"{name} must be two finite numbers, got {p!r}")
        if not checker.in_bounds(arr)[0]:
            lo, hi = checker.bounds_min, checker.bounds_max
            return PlanResult.failure(outside, f"{name} ({arr[0]:.2f}, {arr[1]:.2f}) is outside the grid "
                                               f"[{lo[0]:.2f}, {hi[0]:.2f}] x [{lo[1]:.2f}, {hi[1]:.2f}] m")
        if not checker.point_valid(arr[0], arr[1]):
            return PlanResult.failure(blocked, f"{name} ({arr[0]:.2f}, {arr[1]:.2f}) is inside an obstacle "
                                               f"inflated by {checker.inflation_radius_m:.2f} m")
    if not checker.connected(np.asarray(problem.start), np.asarray(problem.goal)):
        s, g = problem.start, problem.goal
        return PlanResult.failure(PlanCode.UNREACHABLE,
                                  f"no free connection from start ({s[0]:.2f}, {s[1]:.2f}) to goal "
                                  f"({g[0]:.2f}, {g[1]:.2f}) with inflation {checker.inflation_radius_m:.2f} m")
    return None


def prepare(problem: PlanningProblem,
            checker: ValidityChecker | None = None) -> tuple[ValidityChecker | None, PlanResult | None]:
    """Build (or reuse) the checker and vet the query: ``(checker, None)`` if it may be solved,
    else ``(checker or None, failed result)``; bad grids become a result, not a raise."""
    try:
        if checker is None:
            checker = ValidityChecker(problem)
        return checker, check_query(problem, checker)
    except (ValueError, TypeError) as exc:
        return None, PlanResult.failure(PlanCode.BAD_PROBLEM, str(exc))
