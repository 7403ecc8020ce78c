"""Loop-closure search: where does a scan fit in an old submap?  (pure core, numba; no Zenoh)

A branch-and-bound correlative scan matcher over a window of poses, as Cartographer's
``FastCorrelativeScanMatcher2D`` (Hess et al. 2016, "Real-time loop closure in 2D LIDAR SLAM",
Sec. V) does it, on a likelihood image as in Olson's correlative matcher (Olson 2009):

* :class:`LikelihoodImage`: a submap's scan end points rasterised at ``resolution`` (in the
  submap's own frame), each hit cell 1.0 and its neighbours within ``blur_cells`` a falling
  value, stored as uint8 (0..255).  The score of a pose is the mean value under the scan's end
  points moved by that pose (0..1).
* :meth:`LikelihoodImage.pyramid`: level ``h`` holds, at each cell, the maximum of the
  ``2^h x 2^h`` block whose lower corner it is: a scan's score on level ``h`` at an offset is an
  upper bound of its score at every finer offset inside the block.
* :func:`search`: every rotation in the window (angular step from the scan's extent), every
  offset on the coarsest level, then depth first, best child first, pruning every branch whose
  bound cannot beat the best leaf found.  The result is exact for the window on the image's
  lattice (within half a cell, half an angular step).
* **Structure.**  A scan whose surface normals all point one way (a bare corridor: nothing
  fixes the position along it) cannot close a loop: the smaller eigenvalue of the normals'
  scatter (:func:`structure`, 0 for parallel walls, 0.5 for a room) must reach
  ``min_structure``, or the search is not run ("degenerate").
* **Ambiguity.**  A second search, from the same candidates, looks for any pose farther than
  ``ambiguity_xy_m`` or ``ambiguity_yaw_rad`` from the best that scores within
  ``ambiguity_margin`` of it.  A scan of a long featureless corridor fits all along it: such a
  match is refused, however well it scores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from zenav.services.mapper.settings import BackendConfig, SearchWindow

#: levels above the image in every pyramid (a block of 128 cells: 6.4 m at 0.05 m)
MAX_DEPTH = 7


@dataclass(frozen=True)
class SearchResult:
    """``pose``: the scan's pose in the submap frame (x, y, yaw); ``score`` its mean likelihood
    (0..1); ``rival``: the best score of a pose beyond the ambiguity distance (-1 when none
    came within the margin); ``ok`` / ``reason``: the verdict ("" when ok); ``leaves``: leaf
    poses scored (the work done)."""

    pose: np.ndarray
    score: float
    rival: float
    ok: bool
    reason: str
    leaves: int


class LikelihoodImage:
    """The likelihood of a hit at each cell of a submap, uint8, with its pyramid built on demand.

    Args:
        points: (N, 2) end points in the submap frame (m).
        resolution: cell size (m).
        blur_cells: hits spread over this many neighbouring cells (value falls linearly to
            1 / (blur_cells + 1) of a hit at that distance).
        margin_m: the image extends this far beyond the points (where a scan may fall).
    """

    def __init__(self, points: np.ndarray, resolution: float = BackendConfig.resolution,
                 blur_cells: int = BackendConfig.blur_cells, margin_m: float = 1.0) -> None:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError("resolution must be > 0")
        self.resolution = float(resolution)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            p = np.zeros((1, 2))
        lo = np.floor((p.min(axis=0) - margin_m) / resolution).astype(np.int64)
        hi = np.ceil((p.max(axis=0) + margin_m) / resolution).astype(np.int64)
        self.cell0 = (int(lo[0]), int(lo[1]))             # lattice index of image cell [0, 0]
        w, h = int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1
        self.image = np.zeros((h, w), dtype=np.uint8)
        _rasterise(p, self.resolution, self.cell0[0], self.cell0[1], int(blur_cells), self.image)
        self._pyramid: list[np.ndarray] | None = None

    @property
    def nbytes(self) -> int:
        return self.image.nbytes + (sum(a.nbytes for a in self._pyramid) if self._pyramid else 0)

    #: image cell (0, 0) is pyramid cell (PAD, PAD) on every level
    pad = 1 << MAX_DEPTH

    def pyramid(self) -> list[np.ndarray]:
        """Levels 0..MAX_DEPTH (level 0 is the image), each padded by :attr:`pad` cells; built on
        first use and kept with the image (a cache of recent submaps holds them)."""
        if self._pyramid is None:
            self._pyramid = _build_pyramid(self.image, MAX_DEPTH)
        return self._pyramid


@nb.njit(cache=True)
def _rasterise(p: np.ndarray, res: float, cx0: int, cy0: int, blur: int, img: np.ndarray) -> None:
    h, w = img.shape
    for i in range(p.shape[0]):
        cx = int(math.floor(p[i, 0] / res)) - cx0
        cy = int(math.floor(p[i, 1] / res)) - cy0
        for dy in range(-blur, blur + 1):
            for dx in range(-blur, blur + 1):
                x, y = cx + dx, cy + dy
                if 0 <= x < w and 0 <= y < h:
                    d = max(abs(dx), abs(dy))
                    v = 255 * (blur + 1 - d) // (blur + 1)
                    if v > img[y, x]:
                        img[y, x] = v


def _build_pyramid(img: np.ndarray, depth: int) -> list[np.ndarray]:
    """Level h: max over the 2^h x 2^h block from each cell, on an image padded by the block
    size (cells beyond the image are 0), so level h's cell (y, x) covers image cells
    [y - P, y - P + 2^h) x [x - P, x - P + 2^h) with P = 2^depth (the same offset at every level)."""
    pad = 1 << depth
    h, w = img.shape
    base = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.uint8)
    base[pad:pad + h, pad:pad + w] = img
    levels = [base]
    cur = base
    for k in range(1, depth + 1):
        s = 1 << (k - 1)                      # the previous level covers s cells: two of them cover 2s
        nxt = cur.copy()
        nxt[:, :-s] = np.maximum(cur[:, :-s], cur[:, s:])
        nxt2 = nxt.copy()
        nxt2[:-s, :] = np.maximum(nxt[:-s, :], nxt[s:, :])
        levels.append(nxt2)
        cur = nxt2
    return levels


@nb.njit(cache=True)
def _score(level: np.ndarray, cx: np.ndarray, cy: np.ndarray, ox: int, oy: int) -> float:
    h, w = level.shape
    s = 0
    n = cx.shape[0]
    for i in range(n):
        x, y = cx[i] + ox, cy[i] + oy
        if 0 <= x < w and 0 <= y < h:
            s += level[y, x]
    return s / (255.0 * n)


@nb.njit(cache=True)
def _bnb(levels: tuple, cxs: np.ndarray, cys: np.ndarray, depth: int, wx: int, wy: int,
         threshold: float, excl_x: int, excl_y: int, excl_r: int, excl_cx: int, excl_cy: int,
         excl_cr: int) -> tuple[float, int, int, int, int]:
    """Depth-first branch and bound.  ``cxs[r]`` / ``cys[r]``: the scan's cells (padded lattice)
    at rotation r and offset 0; offsets range over [-wx, wx] x [-wy, wy].  Returns (best score,
    rotation, ox, oy, leaves).  With ``excl_r >= 0`` leaves within (excl_cx, excl_cy) cells and
    excl_cr rotations of (excl_x, excl_y, excl_r) are skipped (the rival search)."""
    n_rot = cxs.shape[0]
    step = 1 << depth
    # candidate stack: (level, rot, ox, oy, bound)
    nx = (2 * wx) // step + 1
    ny = (2 * wy) // step + 1
    tops = n_rot * nx * ny
    cap = tops + 8 * (depth + 1)
    st_l = np.empty(cap, np.int64)
    st_r = np.empty(cap, np.int64)
    st_x = np.empty(cap, np.int64)
    st_y = np.empty(cap, np.int64)
    st_b = np.empty(cap, np.float64)
    best, br, bx, by = threshold, -1, 0, 0
    leaves = 0
    # the top level, all of it, sorted by bound (push in ascending order: best popped first)
    tb = np.empty(tops, np.float64)
    tr = np.empty(tops, np.int64)
    tx = np.empty(tops, np.int64)
    ty = np.empty(tops, np.int64)
    k = 0
    top = levels[depth]
    for r in range(n_rot):
        for j in range(ny):
            for i in range(nx):
                ox, oy = -wx + i * step, -wy + j * step
                tb[k] = _score(top, cxs[r], cys[r], ox, oy)
                tr[k], tx[k], ty[k] = r, ox, oy
                k += 1
    order = np.argsort(tb)
    sp = 0
    for q in range(tops):
        o = order[q]
        if tb[o] > best:
            if sp >= cap:
                break
            st_l[sp], st_r[sp], st_x[sp], st_y[sp], st_b[sp] = depth, tr[o], tx[o], ty[o], tb[o]
            sp += 1
    while sp > 0:
        sp -= 1
        lv, r, ox, oy, b = st_l[sp], st_r[sp], st_x[sp], st_y[sp], st_b[sp]
        if b <= best:
            continue
        if excl_r >= 0 and abs(r - excl_r) <= excl_cr and ox >= excl_x - excl_cx \
                and ox + (1 << lv) - 1 <= excl_x + excl_cx and oy >= excl_y - excl_cy \
                and oy + (1 << lv) - 1 <= excl_y + excl_cy:
            continue                   # wholly inside the best's neighbourhood: no rival there
        if lv == 0:
            leaves += 1
            best, br, bx, by = b, r, ox, oy
            continue
        half = 1 << (lv - 1)
        lvl = levels[lv - 1]
        # four children, pushed worst first so the best is popped next
        cb = np.empty(4, np.float64)
        cx4 = np.empty(4, np.int64)
        cy4 = np.empty(4, np.int64)
        n4 = 0
        for dy in (0, half):
            for dx in (0, half):
                x, y = ox + dx, oy + dy
                if x > wx or y > wy:
                    continue
                cb[n4] = _score(lvl, cxs[r], cys[r], x, y)
                cx4[n4], cy4[n4] = x, y
                n4 += 1
        idx = np.argsort(cb[:n4])
        for t in range(n4):
            c = idx[t]
            if cb[c] > best and sp < cap:
                st_l[sp], st_r[sp], st_x[sp], st_y[sp], st_b[sp] = lv - 1, r, cx4[c], cy4[c], cb[c]
                sp += 1
    return best, br, bx, by, leaves


def structure(points: np.ndarray, max_gap_m: float = 0.5) -> float:
    """The smaller eigenvalue of the mean outer product of the scan's surface normals (0..0.5):
    how well its surfaces fix a position in every direction.  Normals come from each point's
    neighbours in scan order (pairs farther apart than ``2 max_gap_m`` are skipped)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(p) < 3:
        return 0.0
    t = p[2:] - p[:-2]
    n = np.hypot(t[:, 0], t[:, 1])
    ok = (n > 1e-9) & (n < 2.0 * max_gap_m)
    if not ok.any():
        return 0.0
    nn = np.column_stack([-t[ok, 1], t[ok, 0]]) / n[ok, None]
    return float(np.linalg.eigvalsh(nn.T @ nn / len(nn))[0])


def search(image: LikelihoodImage, points: np.ndarray, initial: np.ndarray,
           window: SearchWindow = SearchWindow()) -> SearchResult:
    """The best pose of ``points`` (N, 2, scan frame) in ``image``'s submap frame within
    ``window`` of ``initial`` (x, y, yaw), with the ambiguity check (see the module docstring)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    r = np.hypot(p[:, 0], p[:, 1])
    p = p[np.isfinite(r) & (r <= window.max_range_m)]
    x0 = np.asarray(initial, dtype=np.float64).reshape(3)
    res = image.resolution
    if len(p) < 10:
        return SearchResult(x0.copy(), 0.0, -1.0, False, "too_few_points", 0)
    if structure(p) < window.min_structure:
        return SearchResult(x0.copy(), 0.0, -1.0, False, "degenerate", 0)
    d_max = float(np.percentile(np.hypot(p[:, 0], p[:, 1]), 95))
    d_max = max(d_max, 4.0 * res)
    dtheta = math.acos(max(-1.0, 1.0 - res * res / (2.0 * d_max * d_max)))
    n_half = max(1, int(math.ceil(window.yaw_rad / dtheta)))
    angles = x0[2] + dtheta * np.arange(-n_half, n_half + 1)
    wx = int(math.ceil(window.xy_m / res))
    depth = max(0, min(MAX_DEPTH, int(math.floor(math.log2(max(1, 2 * wx))))))
    levels = image.pyramid()[:depth + 1]
    pad = image.pad
    c, s = np.cos(angles), np.sin(angles)
    X = c[:, None] * p[None, :, 0] - s[:, None] * p[None, :, 1] + x0[0]
    Y = s[:, None] * p[None, :, 0] + c[:, None] * p[None, :, 1] + x0[1]
    cxs = (np.floor(X / res).astype(np.int64) - image.cell0[0] + pad)
    cys = (np.floor(Y / res).astype(np.int64) - image.cell0[1] + pad)
    lv = tuple(levels)
    best, br, bx, by, leaves = _bnb(lv, cxs, cys, depth, wx, wx, window.min_score, 0, 0, -1, 0, 0, 0)
    if br < 0:
        return SearchResult(x0.copy(), 0.0, -1.0, False, "low_score", leaves)
    pose = np.array([x0[0] + bx * res, x0[1] + by * res, float(angles[br])])
    # the rival: anything beyond the ambiguity distance within the margin of the best
    ex = int(math.floor(window.ambiguity_xy_m / res))
    er = int(math.floor(window.ambiguity_yaw_rad / dtheta))
    rival, rr, _, _, l2 = _bnb(lv, cxs, cys, depth, wx, wx, best - window.ambiguity_margin,
                               bx, by, br, ex, ex, er)
    leaves += l2
    if rr >= 0:
        return SearchResult(pose, float(best), float(rival), False, "ambiguous", leaves)
    return SearchResult(pose, float(best), -1.0, True, "", leaves)
