"""The compiled (numba) segment and point checks behind :class:`.problem.ValidityChecker`.

A segment is free when every grid cell it crosses is free (exact supercover traversal), found
fast: a segment whose two end discs of guaranteed clearance cover it is free outright; otherwise
it is "sphere traced" from both ends along the clearance field, and only the part left near
obstacles goes through the exact cell traversal.  Accepted parts are free by construction and
the exact part crosses a subset of the whole segment's cells, so the answer is the exact one;
``tests/unit/test_global_planner_problem.py`` checks it against a plain vectorised supercover.
Arguments are the checker's arrays (``free`` bool (H, W), ``clear`` guaranteed clearance in
cells) and its origin and resolution; points are ENU metres.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_EXACT_PIECE = 64  # cell crossings per piece when a long exact traversal is split
TRACE_STEPS = 12  # sphere-tracing steps per end before the exact traversal takes over


@nb.njit(cache=True)
def _exact_piece(free, ax, ay, bx, by):  # pragma: no cover - compiled
    """The exact traversal of one piece, without building and sorting the
    parameter array: the border crossings along x and along y are each monotone in t, so the
    four sorted streams {0}, x crossings, y crossings, {1} are merged on the fly; that visits the
    same sorted values, hence the same piece midpoints and cells, and stops at the first blocked
    cell."""
    h, w = free.shape
    x0, x1 = (ax, bx) if ax <= bx else (bx, ax)
    y0, y1 = (ay, by) if ay <= by else (by, ay)
    kx0, ky0 = math.floor(x0) + 1, math.floor(y0) + 1
    nx, ny = max(0, math.ceil(x1) - kx0), max(0, math.ceil(y1) - ky0)
    if nx + ny == 0:
        return free[min(int(ay), h - 1), min(int(ax), w - 1)]
    dx, dy = bx - ax, by - ay
    # crossing i of x (i = 0 .. nx-1) in increasing t: border kx0 + i if dx > 0, else from the top
    ix, iy, z, o = 0, 0, 0, 0  # taken from each stream ({0} and {1} have one element each)
    prev = 0.0
    first = True
    for _ in range(nx + ny + 2):
        # candidates of the four streams (inf when exhausted); ties: any order, same values
        cz = 0.0 if z == 0 else math.inf
        cx = math.inf
        if ix < nx:
            k = kx0 + ix if dx > 0 else kx0 + nx - 1 - ix
            cx = (float(k) - ax) / dx
        cy = math.inf
        if iy < ny:
            k = ky0 + iy if dy > 0 else ky0 + ny - 1 - iy
            cy = (float(k) - ay) / dy
        co = 1.0 if o == 0 else math.inf
        t = cz
        which = 0
        if cx < t:
            t, which = cx, 1
        if cy < t:
            t, which = cy, 2
        if co < t:
            t, which = co, 3
        if which == 0:
            z = 1
        elif which == 1:
            ix += 1
        elif which == 2:
            iy += 1
        else:
            o = 1
        if not first:
            mid = 0.5 * (prev + t)
            col = min(int(ax + dx * mid), w - 1)
            row = min(int(ay + dy * mid), h - 1)
            if not free[row, col]:
                return False
        first = False
        prev = t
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
def _clear_along(clear, ax, ay, dx, dy, f):  # pragma: no cover - compiled
    """Guaranteed clearance (cells) at fraction f of the segment (ax, ay) + f (dx, dy), cells."""
    h, w = clear.shape
    return clear[min(int(ay + dy * f), h - 1), min(int(ax + dx * f), w - 1)]


@nb.njit(cache=True)
def segment_free(free, clear, ox, oy, res, a0, a1, b0, b1):  # pragma: no cover - compiled
    """Whether segment (a0, a1) -> (b0, b1) (ENU metres) lies in free space."""
    ax, ay = (a0 - ox) / res, (a1 - oy) / res
    bx, by = (b0 - ox) / res, (b1 - oy) / res
    h, w = free.shape
    if not (0.0 <= ax < w and 0.0 <= bx < w and 0.0 <= ay < h and 0.0 <= by < h):
        return False  # also catches NaN
    if not (free[int(ay), int(ax)] and free[int(by), int(bx)]):
        return False
    dx, dy = bx - ax, by - ay
    length = math.hypot(dx, dy)
    # sphere tracing: [0, ta] and [tb, length] (cells along a -> b) are known free; grow them
    # alternately by the clearance at their inner ends until they meet, or an end nears an obstacle
    ta, tb = clear[int(ay), int(ax)], length - clear[int(by), int(bx)]
    for _ in range(TRACE_STEPS):
        if ta >= tb:
            return True
        r = _clear_along(clear, ax, ay, dx, dy, ta / length)
        if r < 1.0:
            break
        ta += r
        if ta >= tb:
            return True
        r = _clear_along(clear, ax, ay, dx, dy, tb / length)
        if r < 1.0:
            break
        tb -= r
    if ta >= tb:
        return True
    fa, fb = ta / length, tb / length
    return _exact(free, ax + dx * fa, ay + dy * fa, ax + dx * fb, ay + dy * fb)


@nb.njit(cache=True)
def segments_free(free, clear, ox, oy, res, a, b):  # pragma: no cover - compiled
    """Mask (M,) of free segments a[i] -> b[i] (a is (1, 2) or (M, 2), b is (M, 2))."""
    m = b.shape[0]
    out = np.empty(m, dtype=np.bool_)
    one = a.shape[0] == 1
    for i in range(m):
        j = 0 if one else i
        out[i] = segment_free(free, clear, ox, oy, res, a[j, 0], a[j, 1], b[i, 0], b[i, 1])
    return out


@nb.njit(cache=True)
def first_free(free, clear, ox, oy, res, a0, a1, b, order):  # pragma: no cover - compiled
    """Index into ``order`` of the first b[order[i]] with a free segment from (a0, a1), or -1."""
    for i in range(order.shape[0]):
        k = order[i]
        if segment_free(free, clear, ox, oy, res, a0, a1, b[k, 0], b[k, 1]):
            return i
    return -1


@nb.njit(cache=True)
def point_free(free, ox, oy, res, x, y):  # pragma: no cover - compiled
    """Whether ENU point (x, y) is in the map and in a free cell."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    c = math.floor((x - ox) / res)
    r = math.floor((y - oy) / res)
    if r < 0 or c < 0 or r >= free.shape[0] or c >= free.shape[1]:
        return False
    return free[r, c]


@nb.njit(cache=True)
def segment_cost(unknown, k, ox, oy, res, a0, a1, b0, b1):  # pragma: no cover - compiled
    """Objective of segment (a0, a1) -> (b0, b1): its length, with the part through unknown
    cells (``unknown`` bool (H, W)) times ``k``.  The segment is cut into pieces no longer than a
    cell, each weighted at its midpoint (exact for runs of cells with one weight, and never below
    the length, since k >= 1); points outside the grid count as known."""
    dx, dy = b0 - a0, b1 - a1
    length = math.hypot(dx, dy)
    if length == 0.0 or k == 1.0:
        return length
    n = int(math.ceil(length / res))
    h, w = unknown.shape
    hits = 0
    for i in range(n):
        f = (i + 0.5) / n
        c = int(math.floor((a0 + dx * f - ox) / res))
        r = int(math.floor((a1 + dy * f - oy) / res))
        if 0 <= r < h and 0 <= c < w and unknown[r, c]:
            hits += 1
    return length * (1.0 + (k - 1.0) * hits / n)


@nb.njit(cache=True)
def path_cost(unknown, k, ox, oy, res, path):  # pragma: no cover - compiled
    """Sum of :func:`segment_cost` over an (N, 2) polyline."""
    total = 0.0
    for i in range(path.shape[0] - 1):
        total += segment_cost(unknown, k, ox, oy, res, path[i, 0], path[i, 1], path[i + 1, 0], path[i + 1, 1])
    return total


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels once per process, outside timed loops."""
    free = np.ones((4, 4), dtype=np.bool_)
    clear = np.zeros((4, 4))
    b = np.array([[3.5, 3.5], [0.5, 3.9]])
    segments_free(free, clear, 0.0, 0.0, 1.0, np.array([[0.1, 0.2]]), b)
    first_free(free, clear, 0.0, 0.0, 1.0, 0.1, 0.2, b, np.arange(2))
    point_free(free, 0.0, 0.0, 1.0, 0.5, 0.5)
    path_cost(~free, 2.0, 0.0, 0.0, 1.0, b)
    segment_cost(~free, 2.0, 0.0, 0.0, 1.0, 0.1, 0.2, 3.5, 3.5)
