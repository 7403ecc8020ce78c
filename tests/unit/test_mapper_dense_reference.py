"""The sparse tiled kernels give the dense implementation's results on the same scans.

The reference below is the dense grid's kernels as they were before the map went sparse
(one float32 array ``lo[iy, ix]`` with its origin, an int64 mark array), kept small and
uncached: ray tracing, bilinear interpolation, the Gauss-Newton accumulation, the match
score and the correlative search.  The sparse kernels must build the same log-odds from the
same scans (free-only rays included) and read the same values, gradients, normal equations,
scores and search results from them (to float rounding)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from zenav.services.mapper import matcher as sparse_matcher
from zenav.services.mapper.grid import GridParams, MultiResGrid, OccupancyGrid
from zenav.services.mapper.synthetic import (
    OFFICE_PLACEMENT,
    beam_angles,
    cast_scan,
    loop_trajectory,
    office_world,
    transform_poses,
)

pytestmark = pytest.mark.timeout(180)


# --------------------------------------------------------------------- dense reference
@nb.njit
def _prob(l):
    return 1.0 - 1.0 / (1.0 + math.exp(l))


@nb.njit
def d_interp(lo, ox, oy, inv, wx, wy):
    ny, nx = lo.shape
    u = (wx - ox) * inv - 0.5
    v = (wy - oy) * inv - 0.5
    if not (u >= 0.0 and v >= 0.0 and u < nx - 1 and v < ny - 1):
        return 0.0, 0.0, 0.0, False
    i = int(u)
    j = int(v)
    fu = u - i
    fv = v - j
    p00 = _prob(lo[j, i])
    p10 = _prob(lo[j, i + 1])
    p01 = _prob(lo[j + 1, i])
    p11 = _prob(lo[j + 1, i + 1])
    m = fv * (fu * p11 + (1.0 - fu) * p01) + (1.0 - fv) * (fu * p10 + (1.0 - fu) * p00)
    dmx = (fv * (p11 - p01) + (1.0 - fv) * (p10 - p00)) * inv
    dmy = (fu * (p11 - p10) + (1.0 - fu) * (p01 - p00)) * inv
    return m, dmx, dmy, True


@nb.njit
def d_update(lo, mark, stamp, ox, oy, res, sx, sy, ends, hit, l_free, l_occ, l_min, l_max):
    ny, nx = lo.shape
    inv = 1.0 / res
    mfree = 2 * stamp
    mocc = 2 * stamp + 1
    x0 = int(math.floor((sx - ox) * inv))
    y0 = int(math.floor((sy - oy) * inv))
    for k in range(ends.shape[0]):
        x1 = int(math.floor((ends[k, 0] - ox) * inv))
        y1 = int(math.floor((ends[k, 1] - oy) * inv))
        dx = abs(x1 - x0)
        dy = -abs(y1 - y0)
        stx = 1 if x0 < x1 else -1
        sty = 1 if y0 < y1 else -1
        err = dx + dy
        x = x0
        y = y0
        while not (x == x1 and y == y1):
            if 0 <= x < nx and 0 <= y < ny and mark[y, x] < mfree:
                mark[y, x] = mfree
                v = lo[y, x] + l_free
                lo[y, x] = l_min if v < l_min else v
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += stx
            if e2 <= dx:
                err += dx
                y += sty
        if 0 <= x1 < nx and 0 <= y1 < ny:
            if hit[k]:
                if mark[y1, x1] < mocc:
                    if mark[y1, x1] == mfree:
                        lo[y1, x1] -= l_free
                    mark[y1, x1] = mocc
                    v = lo[y1, x1] + l_occ
                    lo[y1, x1] = l_max if v > l_max else v
            elif mark[y1, x1] < mfree:
                mark[y1, x1] = mfree
                v = lo[y1, x1] + l_free
                lo[y1, x1] = l_min if v < l_min else v


@nb.njit
def d_accumulate(lo, ox, oy, res, pts, x, y, th, H, g):
    inv = 1.0 / res
    c = math.cos(th)
    s = math.sin(th)
    H[:, :] = 0.0
    g[:] = 0.0
    n_in = 0
    sum_m = 0.0
    sum_r2 = 0.0
    for k in range(pts.shape[0]):
        px = pts[k, 0]
        py = pts[k, 1]
        m, dmx, dmy, inside = d_interp(lo, ox, oy, inv, c * px - s * py + x, s * px + c * py + y)
        if not inside:
            continue
        r = 1.0 - m
        jt = dmx * (-s * px - c * py) + dmy * (c * px - s * py)
        g[0] += dmx * r
        g[1] += dmy * r
        g[2] += jt * r
        H[0, 0] += dmx * dmx
        H[0, 1] += dmx * dmy
        H[0, 2] += dmx * jt
        H[1, 1] += dmy * dmy
        H[1, 2] += dmy * jt
        H[2, 2] += jt * jt
        n_in += 1
        sum_m += m
        sum_r2 += r * r
    H[1, 0] = H[0, 1]
    H[2, 0] = H[0, 2]
    H[2, 1] = H[1, 2]
    return n_in, sum_m, sum_r2


@nb.njit
def d_score(lo, ox, oy, res, pts, x, y, th):
    ny, nx = lo.shape
    inv = 1.0 / res
    c = math.cos(th)
    s = math.sin(th)
    n_known = 0
    total = 0.0
    for k in range(pts.shape[0]):
        u = (c * pts[k, 0] - s * pts[k, 1] + x - ox) * inv - 0.5
        v = (s * pts[k, 0] + c * pts[k, 1] + y - oy) * inv - 0.5
        if not (u >= 0.0 and v >= 0.0 and u < nx - 1 and v < ny - 1):
            continue
        i = int(u)
        j = int(v)
        fu = u - i
        fv = v - j
        wsum = 0.0
        psum = 0.0
        for dj in range(2):
            for di in range(2):
                w = (fu if di else 1.0 - fu) * (fv if dj else 1.0 - fv)
                l = lo[j + dj, i + di]
                if l != 0.0:
                    wsum += w
                    psum += w * _prob(l)
        if wsum >= 0.5:
            n_known += 1
            total += psum / wsum
    return n_known, (total / n_known if n_known else 0.0)


@nb.njit
def d_search(lo, ox, oy, res, pts, x, y, th, half_xy, step_xy, half_yaw, step_yaw):
    inv = 1.0 / res
    nyaw = int(half_yaw / step_yaw + 0.5)
    nxy = int(half_xy / step_xy + 0.5)
    n = pts.shape[0]
    best = (-1.0, x, y, th)
    for a in range(2 * nyaw + 1):
        t = th + (a + 1) // 2 * (1 if a % 2 == 1 else -1) * step_yaw
        c = math.cos(t)
        s = math.sin(t)
        for bi in range(2 * nxy + 1):
            dx = ((bi + 1) // 2 * (1 if bi % 2 == 1 else -1)) * step_xy
            for bj in range(2 * nxy + 1):
                dy = ((bj + 1) // 2 * (1 if bj % 2 == 1 else -1)) * step_xy
                tot = 0.0
                for q in range(n):
                    m, _, _, _ = d_interp(lo, ox, oy, inv, c * pts[q, 0] - s * pts[q, 1] + x + dx,
                                          s * pts[q, 0] + c * pts[q, 1] + y + dy)
                    tot += m
                if tot / n > best[0] + 1e-9:
                    best = (tot / n, x + dx, y + dy, t)
    return best[1], best[2], best[3], best[0]


# --------------------------------------------------------------------- the scans
WORLD = office_world().transformed(OFFICE_PLACEMENT)
ANGLES = beam_angles(720)
TRUTH = transform_poses(OFFICE_PLACEMENT, loop_trajectory(40))
# far from the world origin and on negative coordinates too: the lattice must not care
OFFSETS = ((0.0, 0.0), (-231.7, -88.3))


def _scans(offset):
    rng = np.random.default_rng(11)
    out = []
    for p in TRUTH:
        r = cast_scan(WORLD, p, ANGLES, max_range=30.0, noise_std=0.01, rng=rng).astype(np.float64)
        ends = np.column_stack([p[0] + r * np.cos(ANGLES + p[2]), p[1] + r * np.sin(ANGLES + p[2])])
        hit = r < 30.0
        hit[::37] = False                                   # some free-only rays
        out.append(((p[0] + offset[0], p[1] + offset[1]), ends + offset, hit))
    return out


@pytest.mark.parametrize("offset", OFFSETS)
def test_the_same_scans_build_the_same_log_odds(offset) -> None:
    prm = GridParams()
    res = 0.05
    sparse = OccupancyGrid(res, params=prm)
    n = 1200                                   # a dense reference covering everything
    ox = (round(offset[0] / res) - n // 2) * res
    oy = (round(offset[1] / res) - n // 2) * res
    lo = np.zeros((n, n), np.float32)
    mark = np.zeros((n, n), np.int64)
    for k, (s, ends, hit) in enumerate(_scans(offset), start=1):
        sparse.update(s, ends, hit)
        d_update(lo, mark, k, ox, oy, res, s[0], s[1], ends, hit,
                 prm.l_free, prm.l_occ, prm.l_min, prm.l_max)
    got = sparse.logodds
    cx, cy = sparse.origin_cells
    r0, c0 = cy - round(oy / res), cx - round(ox / res)
    window = lo[r0:r0 + got.shape[0], c0:c0 + got.shape[1]]
    assert np.count_nonzero(lo) == np.count_nonzero(window) > 10_000
    assert np.array_equal(got, window)
    assert np.array_equal(sparse.to_int8() >= 0, window != 0)


@pytest.mark.parametrize("offset", OFFSETS)
def test_matcher_kernels_read_what_the_dense_kernels_read(offset) -> None:
    maps = MultiResGrid(levels=3, finest=0.05)
    for s, ends, hit in _scans(offset):
        maps.update(s, ends, hit)
    rng = np.random.default_rng(5)
    H1, g1, H2, g2 = np.zeros((3, 3)), np.zeros(3), np.zeros((3, 3)), np.zeros(3)
    for grid in maps.levels:
        lo, (ox, oy), res = grid.logodds, grid.origin, grid.resolution
        index, pool, geo = grid.kernel_args()
        pts = rng.uniform(-6, 6, (400, 2))
        wpts = pts + offset + rng.uniform(-12, 12, (400, 2))     # inside, outside, unknown
        out = grid.interpolate(wpts)
        ref = np.array([d_interp(lo, ox, oy, 1.0 / res, x, y)[:3] for x, y in wpts])
        assert np.allclose(out, ref, rtol=1e-9, atol=1e-9)
        for _ in range(20):
            x, y, th = TRUTH[rng.integers(len(TRUTH))] + rng.normal(0, (0.1, 0.1, 0.05))
            x, y = x + offset[0], y + offset[1]
            a = sparse_matcher.accumulate_kernel(index, pool, geo, res, pts, x, y, th, H1, g1)
            b = d_accumulate(lo, ox, oy, res, pts, x, y, th, H2, g2)
            assert a[0] == b[0]
            assert np.allclose(a[1:], b[1:], rtol=1e-9)
            assert np.allclose(H1, H2, rtol=1e-9, atol=1e-9) and np.allclose(g1, g2, rtol=1e-9, atol=1e-9)
            sa = sparse_matcher.score_kernel(index, pool, geo, res, pts, x, y, th)
            sb = d_score(lo, ox, oy, res, pts, x, y, th)
            assert sa[0] == sb[0] and sa[1] == pytest.approx(sb[1], rel=1e-9)
        x, y, th = TRUTH[3]
        sub = np.ascontiguousarray(pts[::4])
        sa = sparse_matcher.search_kernel(index, pool, geo, res, sub, x + offset[0], y + offset[1],
                                          th, 0.3, 0.1, 0.3, 0.05)
        sb = d_search(lo, ox, oy, res, sub, x + offset[0], y + offset[1], th, 0.3, 0.1, 0.3, 0.05)
        assert np.allclose(sa, sb, rtol=1e-9, atol=1e-9)
