"""Kuemmerle et al. 2009 relations metric and log replay for the mapper (pure core).

For each ground-truth relation ``(t1, t2, rel)`` the estimated relative pose
``est = inverse(pose(t1)) ∘ pose(t2)`` is compared as ``err = est ∘ inverse(rel)``:
translational error ``|(err.x, err.y)|`` (m), rotational ``|err.yaw|`` (deg), as
tests/data/slam/README.md states it (the other order, ``inverse(rel) ∘ est``, is kept
as ``trans_in_t2`` for comparison: it does not charge a heading error at t2 as
translation); the metric is
the mean and standard deviation over all relations whose two stamps match a scan
(within ``tol`` seconds, see tests/data/slam/README.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from zenav.services.mapper.slam import compose, inverse, relative


@dataclass(frozen=True)
class RelationErrors:
    """Per-relation errors and their summary."""

    trans: np.ndarray       # m, one per used relation (tests/data/slam/README.md: est ∘ inverse(rel))
    rot_deg: np.ndarray     # deg
    unmatched: int          # relations with a stamp that matched no scan
    trans_in_t2: np.ndarray  # m, the other order inverse(rel) ∘ est (for comparison)

    @property
    def used(self) -> int:
        return int(self.trans.size)

    def summary(self) -> dict[str, float | int]:
        """The JSON contract keys of ``zenav bench slam`` (errors part)."""
        def stat(a: np.ndarray, f) -> float:
            return float(f(a)) if a.size else math.nan
        return {
            "relations_used": self.used,
            "trans_error_m_mean": stat(self.trans, np.mean),
            "trans_error_m_std": stat(self.trans, np.std),
            "rot_error_deg_mean": stat(self.rot_deg, np.mean),
            "rot_error_deg_std": stat(self.rot_deg, np.std),
        }


def _nearest(stamps: np.ndarray, t: float, tol: float) -> int:
    i = int(np.searchsorted(stamps, t))
    best, best_d = -1, tol
    for j in (i - 1, i):
        if 0 <= j < stamps.size:
            d = abs(float(stamps[j]) - t)
            if d <= best_d:
                best, best_d = j, d
    return best


def relation_errors(stamps: Sequence[float], poses: np.ndarray,
                    relations: Iterable, tol: float = 1e-3) -> RelationErrors:
    """Errors of estimated ``poses`` (N, 3) at ``stamps`` (N, increasing) against
    relations with attributes ``t1, t2, x, y, yaw``."""
    st = np.asarray(stamps, dtype=np.float64)
    P = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if st.shape[0] != P.shape[0]:
        raise ValueError("one pose per stamp")
    if st.size > 1 and np.any(np.diff(st) <= 0):
        raise ValueError("stamps must increase")
    trans: list[float] = []
    trans2: list[float] = []
    rot: list[float] = []
    unmatched = 0
    for rel in relations:
        i, j = _nearest(st, rel.t1, tol), _nearest(st, rel.t2, tol)
        if i < 0 or j < 0:
            unmatched += 1
            continue
        est = relative(P[i], P[j])
        ref = np.array([rel.x, rel.y, rel.yaw])
        err = compose(est, inverse(ref))
        trans.append(math.hypot(err[0], err[1]))
        err2 = compose(inverse(ref), est)
        trans2.append(math.hypot(err2[0], err2[1]))
        rot.append(math.degrees(abs(err[2])))
    return RelationErrors(np.array(trans), np.array(rot), unmatched, np.array(trans2))
