"""Path post-processing that never leaves free space.

* :func:`shortcut` - triangle-inequality node removal (RRT*-Smart's "path optimisation"):
  from each kept node jump to the farthest later node in direct line of sight.
* :func:`smooth` - the optional final pass: shortcut, then rounds of densify + "pull"
  (each interior vertex slides toward the midpoint of its neighbours while both adjacent
  segments stay free) + shortcut.  The path tightens around obstacle corners toward the
  locally shortest path of its homotopy class.  Every accepted move is segment-checked, so the
  result is collision-free whenever the input is, and its length never increases.
"""

from __future__ import annotations

import numpy as np

from .problem import ValidityChecker, path_length


def shortcut(path: np.ndarray, checker: ValidityChecker) -> np.ndarray:
    """Greedy triangle-inequality pruning: keep only nodes needed for line of sight."""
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


def densify(path: np.ndarray, spacing: float) -> np.ndarray:
    """Insert evenly spaced points so no segment is longer than ``spacing`` metres."""
    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return p.copy()
    seg = np.diff(p, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing).astype(int))
    parts = [p[i] + seg[i] * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))]
    parts.append(p[-1:])
    return np.concatenate(parts)


def _pull_sweep(p: np.ndarray, checker: ValidityChecker, parity: int, backoffs: int) -> float:
    """Move interior vertices of one parity toward their neighbours' midpoint, in place.

    Returns the largest distance a vertex moved (metres).
    """
    idx = np.arange(1 + parity, len(p) - 1, 2)
    if len(idx) == 0:
        return 0.0
    move = 0.5 * (p[idx - 1] + p[idx + 1]) - p[idx]
    moved = 0.0
    alpha = 1.0
    pending = idx
    for _ in range(backoffs + 1):
        if len(pending) == 0:
            break
        cand = p[pending] + alpha * move
        k = len(pending)
        ok2 = checker.segments_valid(np.concatenate([p[pending - 1], cand]),
                                     np.concatenate([cand, p[pending + 1]]))
        ok = ok2[:k] & ok2[k:]
        if ok.any():
            moved = max(moved, alpha * float(np.max(np.hypot(*move[ok].T))))
        p[pending[ok]] = cand[ok]
        pending = pending[~ok]
        move = move[~ok]
        alpha *= 0.5
    return moved


def smooth(path: np.ndarray, checker: ValidityChecker, rounds: int = 3, sweeps: int = 8,
           spacing_m: float | None = None, backoffs: int = 3, tol_m: float = 1e-3) -> np.ndarray:
    """Shorten a free path toward the locally shortest one without leaving free space.

    Args:
        path: (N, 2) collision-free path.
        checker: validity checker of the problem.
        rounds: densify/pull/shortcut rounds; each halves the densification spacing.
        sweeps: red-black pull sweeps per round.
        spacing_m: initial densification spacing (default 8 cells).
        backoffs: step halvings tried when a pull would collide.
        tol_m: a round stops sweeping once no vertex moves more than this.
    """
    p = shortcut(path, checker)
    if len(p) <= 2:
        return p
    spacing = spacing_m if spacing_m is not None else 8.0 * checker.resolution
    best = p
    best_len = path_length(p)
    for _ in range(rounds):
        q = densify(best, spacing)
        for _ in range(sweeps):
            moved = _pull_sweep(q, checker, 0, backoffs)
            moved = max(moved, _pull_sweep(q, checker, 1, backoffs))
            if moved < tol_m:
                break
        q = shortcut(q, checker)
        q_len = path_length(q)
        if q_len < best_len:
            best, best_len = q, q_len
        spacing *= 0.5
    return best
