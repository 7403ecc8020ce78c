"""Gauss-Newton scan-to-map matching, coarse to fine (Kohlbrecher et al. 2011, Sec. IV).

Pure core, no Zenoh.  The pose is ``xi = (x, y, yaw)`` of the robot in the world frame;
scan end points are given in the robot frame (laser offset already applied).  For each
point ``s_i`` the residual is ``1 - M(S_i(xi))`` with ``M`` the bilinear occupancy
probability; one Gauss-Newton step solves ``(H + W) dxi = g + W (xi_prior - xi)`` with

    H = sum J_i^T J_i,  g = sum J_i^T (1 - M_i),  J_i = grad M(S_i) * dS_i/dxi,

``W`` an optional diagonal information matrix tying the estimate to the prior (odometry),
which keeps a corridor (rank-deficient H) from sliding.  Levels are visited from the
coarsest to the finest, each starting from the previous estimate.

Gauss-Newton alone converges within about 0.1 rad, so a weak result is re-run from the
best pose of a correlative search on the coarsest level (and, when the caller does not
trust its heading prior, from a search over all headings); hypotheses compete on
:attr:`MatchResult.support`.  A :class:`MatchResult` carries a quality verdict so a caller
never feeds a bad match into the map: too few points on the map, a low mean occupancy at the end points, a
correction much larger than the prior allows, or a degenerate Hessian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from zenav.services.mapper.grid import (
    G_NTX,
    G_SHIFT,
    G_T0X,
    G_T0Y,
    G_X0,
    G_X1,
    G_Y0,
    G_Y1,
    MultiResGrid,
    OccupancyGrid,
    _corners,
    interp_point,
)
from zenav.services.mapper.settings import MatcherConfig


@dataclass(frozen=True)
class MatchResult:
    """Outcome of one scan match.

    pose: estimated (x, y, yaw); equals the prior when ``ok`` is False.
    estimate: the Gauss-Newton estimate whatever the verdict.
    ok / reason: verdict, reason is "" when ok.
    score: mean occupancy probability at the end points at the finest level, over the
        points on observed cells (see :func:`score_kernel`).
    known_fraction: share of the end points that fell on observed cells.
    residual: mean squared residual ``(1 - M)^2`` at the finest level.
    n_points: end points that fell inside the finest map.
    min_eig / condition: of ``H / n_points`` at the finest level (information per point).
    correction: matched pose minus prior (x, y, wrapped yaw).
    hessian: H at the final estimate (3x3), usable as an information matrix.
    """

    pose: np.ndarray
    estimate: np.ndarray
    ok: bool
    reason: str
    score: float
    known_fraction: float
    residual: float
    n_points: int
    min_eig: float
    condition: float
    correction: np.ndarray
    hessian: np.ndarray

    @property
    def support(self) -> float:
        """``score * known_fraction``: mean occupancy at all end points with unexplored
        cells counting 0.  Competing hypotheses are compared on it, so a pose that
        throws half the scan into unexplored space (a corridor matched the wrong way
        round) loses against one that explains the whole scan a little worse."""
        return self.score * self.known_fraction


def _better(a: MatchResult, b: MatchResult, margin: float = 0.0) -> bool:
    """Is ``a`` a good match that beats ``b`` (which may be a bad one)?"""
    return a.ok and (not b.ok or a.support > b.support + margin)


def wrap_angle(a: float) -> float:
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@nb.njit(cache=True)
def accumulate_kernel(index: np.ndarray, pool: np.ndarray, geo: np.ndarray, res: float,
                      pts: np.ndarray, x: float, y: float, th: float,
                      H: np.ndarray, g: np.ndarray) -> tuple[int, float, float]:
    """Accumulate Gauss-Newton normal equations for robot-frame points ``pts`` (N, 2)
    at pose (x, y, th) on a tiled grid (``index, pool, geo``: see
    :meth:`OccupancyGrid.kernel_args`).  Returns (points inside the map, sum M, sum
    residual^2)."""
    inv = 1.0 / res
    sh, t0x, t0y, ntx = geo[G_SHIFT], geo[G_T0X], geo[G_T0Y], geo[G_NTX]
    x0, y0, x1, y1 = geo[G_X0], geo[G_Y0], geo[G_X1], geo[G_Y1]
    c = math.cos(th)
    s = math.sin(th)
    for a in range(3):
        g[a] = 0.0
        for b in range(3):
            H[a, b] = 0.0
    n_in = 0
    sum_m = 0.0
    sum_r2 = 0.0
    for k in range(pts.shape[0]):
        px = pts[k, 0]
        py = pts[k, 1]
        m, dmx, dmy, inside = interp_point(index, pool, sh, t0x, t0y, ntx, x0, y0, x1, y1, inv,
                                           c * px - s * py + x, s * px + c * py + y)
        if not inside:
            continue
        r = 1.0 - m
        jt = dmx * (-s * px - c * py) + dmy * (c * px - s * py)
        j0 = dmx
        j1 = dmy
        g[0] += j0 * r
        g[1] += j1 * r
        g[2] += jt * r
        H[0, 0] += j0 * j0
        H[0, 1] += j0 * j1
        H[0, 2] += j0 * jt
        H[1, 1] += j1 * j1
        H[1, 2] += j1 * jt
        H[2, 2] += jt * jt
        n_in += 1
        sum_m += m
        sum_r2 += r * r
    H[1, 0] = H[0, 1]
    H[2, 0] = H[0, 2]
    H[2, 1] = H[1, 2]
    return n_in, sum_m, sum_r2


@nb.njit(cache=True)
def search_kernel(index: np.ndarray, pool: np.ndarray, geo: np.ndarray, res: float,
                  pts: np.ndarray, x: float, y: float, th: float, half_xy: float,
                  step_xy: float, half_yaw: float, step_yaw: float
                  ) -> tuple[float, float, float, float]:
    """Exhaustive (correlative) search of the mean occupancy probability at the end
    points over a window around (x, y, th); returns the best pose and its score.  Ties
    go to the candidate nearest the centre (visited first), so a flat map keeps the
    prior."""
    inv = 1.0 / res
    sh, t0x, t0y, ntx = geo[G_SHIFT], geo[G_T0X], geo[G_T0Y], geo[G_NTX]
    x0, y0, x1, y1 = geo[G_X0], geo[G_Y0], geo[G_X1], geo[G_Y1]
    nyaw = int(half_yaw / step_yaw + 0.5)
    nxy = int(half_xy / step_xy + 0.5)
    n = pts.shape[0]
    best = (-1.0, x, y, th)
    # visit yaw offsets 0, +1, -1, +2, -2, ... so ties keep the smallest correction
    for a in range(2 * nyaw + 1):
        k = (a + 1) // 2 * (1 if a % 2 == 1 else -1)
        t = th + k * step_yaw
        c = math.cos(t)
        s = math.sin(t)
        rx = np.empty(n)
        ry = np.empty(n)
        for q in range(n):
            rx[q] = c * pts[q, 0] - s * pts[q, 1]
            ry[q] = s * pts[q, 0] + c * pts[q, 1]
        for bi in range(2 * nxy + 1):
            dx = ((bi + 1) // 2 * (1 if bi % 2 == 1 else -1)) * step_xy
            for bj in range(2 * nxy + 1):
                dy = ((bj + 1) // 2 * (1 if bj % 2 == 1 else -1)) * step_xy
                tot = 0.0
                for q in range(n):
                    m, _, _, _ = interp_point(index, pool, sh, t0x, t0y, ntx, x0, y0, x1, y1, inv,
                                              rx[q] + x + dx, ry[q] + y + dy)
                    tot += m
                sc = tot / n
                if sc > best[0] + 1e-9:
                    best = (sc, x + dx, y + dy, t)
    return best[1], best[2], best[3], best[0]


@nb.njit(cache=True)
def score_kernel(index: np.ndarray, pool: np.ndarray, geo: np.ndarray, res: float,
                 pts: np.ndarray, x: float, y: float, th: float) -> tuple[int, float]:
    """Match quality over *observed* cells: for each end point, the bilinear occupancy
    probability renormalised over the corners that were ever observed (log-odds != 0);
    a point whose observed corners weigh less than half is unknown.  Returns (known
    points, mean probability over them).  Unlike the matching value (unknown = 0.5),
    a scan thrown into unexplored space or onto free space scores low here."""
    inv = 1.0 / res
    sh, t0x, t0y, ntx = geo[G_SHIFT], geo[G_T0X], geo[G_T0Y], geo[G_NTX]
    x0, y0, x1, y1 = geo[G_X0], geo[G_Y0], geo[G_X1], geo[G_Y1]
    c = math.cos(th)
    s = math.sin(th)
    n_known = 0
    total = 0.0
    for k in range(pts.shape[0]):
        wx = c * pts[k, 0] - s * pts[k, 1] + x
        wy = s * pts[k, 0] + c * pts[k, 1] + y
        u = wx * inv - 0.5 - x0
        v = wy * inv - 0.5 - y0
        if not (u >= 0.0 and v >= 0.0 and u < x1 - x0 - 1 and v < y1 - y0 - 1):
            continue
        iu = int(u)
        iv = int(v)
        fu = u - iu
        fv = v - iv
        l00, l10, l01, l11 = _corners(index, pool, sh, t0x, t0y, ntx, iu + x0, iv + y0)
        wsum = 0.0
        psum = 0.0
        for q in range(4):
            l = l00 if q == 0 else (l10 if q == 1 else (l01 if q == 2 else l11))
            if l != 0.0:
                w = (fu if q & 1 else 1.0 - fu) * (fv if q & 2 else 1.0 - fv)
                wsum += w
                psum += w * (1.0 - 1.0 / (1.0 + math.exp(l)))
        if wsum >= 0.5:
            n_known += 1
            total += psum / wsum
    return n_known, (total / n_known if n_known else 0.0)


class ScanMatcher:
    """Coarse-to-fine Gauss-Newton matcher over a :class:`MultiResGrid`."""

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()
        self._H = np.zeros((3, 3))
        self._g = np.zeros(3)

    def _gn_level(self, grid: OccupancyGrid, pts: np.ndarray, pose: np.ndarray,
                  prior: np.ndarray, iterations: int) -> np.ndarray:
        cfg = self.config
        index, pool, geo = grid.kernel_args()
        xi = pose.copy()
        for _ in range(iterations):
            n, _, _ = accumulate_kernel(index, pool, geo, grid.resolution, pts,
                                        xi[0], xi[1], xi[2], self._H, self._g)
            if n < 3:
                break
            H = self._H.copy()
            g = self._g.copy()
            w = np.array([cfg.prior_weight_xy, cfg.prior_weight_xy, cfg.prior_weight_yaw]) * n
            if w.any():
                d = prior - xi
                d[2] = wrap_angle(float(d[2]))
                H[np.diag_indices(3)] += w
                g += w * d
            try:
                step = np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(step)):
                break
            step[2] = float(np.clip(step[2], -cfg.max_step_yaw, cfg.max_step_yaw))
            xi += step
            if (abs(step[0]) < cfg.step_tol_xy and abs(step[1]) < cfg.step_tol_xy
                    and abs(step[2]) < cfg.step_tol_yaw):
                break
        xi[2] = wrap_angle(float(xi[2]))
        return xi

    def match(self, grids: MultiResGrid, pts: np.ndarray, prior: np.ndarray,
              allow_wide: bool = True) -> MatchResult:
        """Match robot-frame end points ``pts`` (N, 2) against ``grids`` from ``prior``.

        ``allow_wide`` False skips the all-headings search: a caller with a trustworthy
        heading prior (fresh, plausible odometry) must not let a near-symmetric corridor
        turn the vehicle round."""
        cfg = self.config
        pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
        prior = np.asarray(prior, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(prior)):
            raise ValueError("match: non-finite prior pose")
        res = self._assess(grids.finest, pts, self._coarse_to_fine(grids, pts, prior, prior),
                           prior)
        if cfg.search_below_score > 0 and (not res.ok or res.score < cfg.search_below_score):
            seed = self._search(grids.levels[-1], pts, prior)
            alt = self._assess(grids.finest, pts,
                               self._coarse_to_fine(grids, pts, seed, prior), prior)
            if _better(alt, res):
                res = alt
        if allow_wide and cfg.wide_search_below_score > 0 and (not res.ok
                                                or res.support < cfg.wide_search_below_score):
            seed = self._search(grids.levels[-1], pts, prior, cfg.wide_search_half_xy, math.pi)
            alt = self._assess(grids.finest, pts,
                               self._coarse_to_fine(grids, pts, seed, prior), prior,
                               check_yaw_jump=False)
            if _better(alt, res, cfg.wide_search_margin):
                res = alt
        return res

    def _coarse_to_fine(self, grids: MultiResGrid, pts: np.ndarray, start: np.ndarray,
                        prior: np.ndarray) -> np.ndarray:
        cfg = self.config
        xi = start.copy()
        for level in range(len(grids) - 1, -1, -1):
            iters = cfg.iterations_fine if level == 0 else cfg.iterations_coarse
            if iters:
                xi = self._gn_level(grids.levels[level], pts, xi, prior, iters)
        return xi

    def _search(self, grid: OccupancyGrid, pts: np.ndarray, prior: np.ndarray,
                half_xy: float | None = None, half_yaw: float | None = None) -> np.ndarray:
        cfg = self.config
        half_xy = cfg.search_half_xy if half_xy is None else half_xy
        half_yaw = cfg.search_half_yaw if half_yaw is None else half_yaw
        step = max(1, -(-len(pts) // cfg.search_max_points))
        sub = np.ascontiguousarray(pts[::step])
        index, pool, geo = grid.kernel_args()
        x, y, th, _ = search_kernel(index, pool, geo, grid.resolution, sub,
                                    float(prior[0]), float(prior[1]), float(prior[2]),
                                    half_xy, cfg.search_step_xy,
                                    half_yaw, cfg.search_step_yaw)
        return np.array([x, y, th])

    def _assess(self, grid: OccupancyGrid, pts: np.ndarray, xi: np.ndarray,
                prior: np.ndarray, check_yaw_jump: bool = True) -> MatchResult:
        cfg = self.config
        index, pool, geo = grid.kernel_args()
        n, sum_m, sum_r2 = accumulate_kernel(index, pool, geo, grid.resolution, pts,
                                             xi[0], xi[1], xi[2], self._H, self._g)
        H = self._H.copy()
        n_known, score = score_kernel(index, pool, geo, grid.resolution, pts,
                                      xi[0], xi[1], xi[2])
        known_fraction = n_known / len(pts) if len(pts) else 0.0
        residual = sum_r2 / n if n else 1.0
        if n:
            eig = np.linalg.eigvalsh(H / n)
            min_eig = float(max(eig[0], 0.0))
            condition = float(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
        else:
            min_eig, condition = 0.0, math.inf
        corr = xi - prior
        corr[2] = wrap_angle(float(corr[2]))
        reason = ""
        if n < cfg.min_points or n_known < cfg.min_points:
            reason = "too_few_points_on_map"
        elif not np.all(np.isfinite(xi)):
            reason = "diverged"
        elif score < cfg.min_score:
            reason = "low_score"
        elif known_fraction < cfg.min_known_fraction:
            reason = "mostly_unknown"
        elif math.hypot(corr[0], corr[1]) > cfg.max_correction_xy:
            reason = "translation_jump"
        elif check_yaw_jump and abs(corr[2]) > cfg.max_correction_yaw:
            reason = "rotation_jump"
        elif cfg.reject_degenerate and min_eig < cfg.min_hessian_eig:
            reason = "degenerate"
        ok = reason == ""
        return MatchResult(pose=xi.copy() if ok else prior.copy(),
                           estimate=xi.copy(), ok=ok, reason=reason,
                           score=float(score), known_fraction=float(known_fraction),
                           residual=float(residual), n_points=int(n),
                           min_eig=min_eig, condition=condition, correction=corr,
                           hessian=H)
