"""Synthetic 2-D world for the mapper's tests and benchmark (pure numpy).

A world is a set of wall segments; :func:`cast_scan` ray-casts a planar lidar exactly
(nearest segment intersection per beam), with optional Gaussian range noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class World:
    """Wall segments ``(M, 4)`` as ``x0, y0, x1, y1`` in metres (world frame)."""

    segments: np.ndarray

    def __post_init__(self) -> None:
        seg = np.asarray(self.segments, dtype=np.float64)
        if seg.ndim != 2 or seg.shape[1] != 4 or not np.all(np.isfinite(seg)):
            raise ValueError("segments must be a finite (M, 4) array")

    def transformed(self, pose: tuple[float, float, float]) -> World:
        """The world moved by the rigid transform ``pose`` (x, y, yaw)."""
        seg = np.asarray(self.segments, dtype=np.float64)
        p0 = transform_points(pose, seg[:, :2])
        p1 = transform_points(pose, seg[:, 2:])
        return World(np.hstack([p0, p1]))


def transform_points(pose: tuple[float, float, float], pts: np.ndarray) -> np.ndarray:
    """Apply the rigid transform ``pose`` (x, y, yaw) to points (N, 2)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return p @ np.array([[c, s], [-s, c]]) + np.asarray(pose[:2], dtype=np.float64)


def transform_poses(pose: tuple[float, float, float], poses: np.ndarray) -> np.ndarray:
    """Apply the rigid transform ``pose`` to poses (N, 3) (x, y, yaw)."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    xy = transform_points(pose, p[:, :2])
    yaw = (p[:, 2] + pose[2] + math.pi) % (2 * math.pi) - math.pi
    return np.column_stack([xy, yaw])


def _box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


#: A generic placement of the office: walls then cross grid cells at odd angles and
#: offsets, as real walls do (walls on cell boundaries would bias every match by the
#: same half cell).
OFFICE_PLACEMENT = (0.37, -0.21, 0.31)


def office_world() -> World:
    """An asymmetric 16 x 10 m floor with rooms, doorways and furniture-like boxes
    (axis-aligned; see :data:`OFFICE_PLACEMENT`)."""
    s: list[tuple[float, float, float, float]] = []
    s += _box(-8.0, -5.0, 8.0, 5.0)                      # outer walls
    s += [(-4.0, -5.0, -4.0, -1.5), (-4.0, -0.3, -4.0, 5.0)]   # wall with a doorway
    s += [(3.0, 2.5, 8.0, 2.5), (3.0, 2.5, 3.0, 4.0)]      # room corner, north-east
    s += [(4.5, -5.0, 4.5, -3.9)]                         # stub wall, south-east
    s += _box(-6.0, 2.0, -4.8, 3.1)                       # boxes (pillars, shelves)
    s += _box(0.0, -4.6, 0.8, -4.0)
    s += _box(6.5, -1.0, 7.2, -0.3)
    s += _box(-1.0, 3.4, 0.2, 4.2)
    s += [(-7.0, -4.0, -5.5, -2.8)]                       # a slanted cabinet
    return World(np.array(s, dtype=np.float64))


def beam_angles(n: int, fov: float = 2.0 * math.pi) -> np.ndarray:
    """``n`` beam angles (float32) evenly over ``fov``, centred on the x axis."""
    if n < 2:
        raise ValueError("need at least 2 beams")
    if fov >= 2.0 * math.pi - 1e-9:
        return (-math.pi + np.arange(n) * (2.0 * math.pi / n)).astype(np.float32)
    return (-fov / 2 + np.arange(n) * (fov / (n - 1))).astype(np.float32)


def cast_scan(world: World, pose: np.ndarray, angles: np.ndarray, max_range: float = 30.0,
              noise_std: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Ranges (float32) from ``pose`` (x, y, yaw) along ``angles`` (laser frame).

    A beam that hits nothing within ``max_range`` reads ``max_range`` (no return).
    """
    seg = np.asarray(world.segments, dtype=np.float64)
    x, y, th = (float(v) for v in pose)
    a = np.asarray(angles, dtype=np.float64) + th
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]          # (N, 1)
    px, py = seg[:, 0][None, :], seg[:, 1][None, :]          # (1, M)
    ex, ey = (seg[:, 2] - seg[:, 0])[None, :], (seg[:, 3] - seg[:, 1])[None, :]
    den = dx * ey - dy * ex
    qx, qy = px - x, py - y
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qx * ey - qy * ex) / den                          # distance along the beam
        u = (qx * dy - qy * dx) / den                          # position on the segment
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    t = np.where(ok, t, np.inf).min(axis=1)
    if noise_std > 0:
        g = rng or np.random.default_rng(0)
        t = t + g.normal(0.0, noise_std, size=t.shape)
    return np.where(np.isfinite(t) & (t < max_range), t, max_range).astype(np.float32)


def loop_trajectory(n: int, radius_x: float = 4.0, radius_y: float = 2.4,
                    center: tuple[float, float] = (1.5, -0.8)) -> np.ndarray:
    """``n`` poses (x, y, yaw) on an ellipse through the office world, heading along it."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    x = center[0] + radius_x * np.cos(t)
    y = center[1] + radius_y * np.sin(t)
    yaw = np.arctan2(radius_y * np.cos(t), -radius_x * np.sin(t))
    return np.column_stack([x, y, yaw])
