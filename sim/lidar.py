"""2-D scanning lidar model (RPLidar A3-like) by pybullet ray casting.

One call casts one revolution: ``samples`` rays in the sensor's horizontal plane, evenly
spaced with a random start phase per revolution (the real motor is not synchronised to
anything), from a mount point above the vehicle's centre; the sensor is rigidly mounted, so
the scan plane tilts with the vehicle.  :meth:`Lidar.scan` casts every ray from one pose;
:meth:`Lidar.scan_sweep` casts each ray from the pose at its own time in the revolution
(the motion distortion a real spinning sensor has: a 0.1 s sweep at 2 m/s spans 0.2 m).  Returns are corrupted by
Gaussian range noise (a floor plus a fraction of the range) and random dropouts; returns
outside ``[min_range, max_range]`` read 0.0 ("no return"), like the RPLidar protocol.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from zenav.sim._pybullet import pb


@dataclass(frozen=True)
class LidarConfig:
    """Sensor parameters (defaults: RPLidar A3 in its 16 kHz mode at 10 Hz)."""

    samples: int = 1600            # per revolution
    rate_hz: float = 10.0          # revolutions per second (used by the runner)
    min_range: float = 0.2         # m
    max_range: float = 25.0        # m
    noise_std: float = 0.005       # m, noise floor
    noise_fraction: float = 0.005  # additional std as a fraction of the range
    dropout: float = 0.01          # probability that a sample has no return
    mount_offset: tuple[float, float, float] = (0.0, 0.0, 0.25)  # body FLU, from the CoM
    sweep_distortion: bool = True  # each sample from the pose at its own time in the revolution

    def __post_init__(self) -> None:
        if not (isinstance(self.samples, int) and 8 <= self.samples <= 100_000):
            raise ValueError(f"samples must be an int in [8, 100000], got {self.samples!r}")
        if not (0.0 < self.min_range < self.max_range and math.isfinite(self.max_range)):
            raise ValueError(f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}")
        for name in ("noise_std", "noise_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")


class Lidar:
    """Ray-casting scanner bound to one pybullet client.  Not thread-safe by itself (the
    :class:`~zenav.sim.simulator.Simulator` serialises access)."""

    def __init__(self, client_id: int, config: LidarConfig, rng: np.random.Generator,
                 collision_mask: int = -1) -> None:
        self.config = config
        self._cid = client_id
        self._rng = rng
        self._mask = collision_mask
        self._step = 2.0 * math.pi / config.samples
        self._index = np.arange(config.samples)

    def scan(self, position: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One revolution from a single vehicle pose (``position`` (3,) ENU of the CoM,
        ``rotation`` (3, 3) body FLU -> ENU).  Returns (angles rad in [0, 2 pi) ascending,
        ranges m)."""
        position = np.asarray(position, dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        if position.shape != (3,) or rotation.shape != (3, 3) or not (
                np.all(np.isfinite(position)) and np.all(np.isfinite(rotation))):
            raise ValueError("scan needs a finite position (3,) and rotation (3, 3)")
        angles, _start = self._angles()
        dirs = self._body_dirs(angles) @ rotation.T
        origin = position + rotation @ np.asarray(self.config.mount_offset)
        return angles, self._cast(np.broadcast_to(origin, dirs.shape), dirs)

    def scan_sweep(self, times: np.ndarray, positions: np.ndarray, rotations: np.ndarray,
                   end_time: float) -> tuple[np.ndarray, np.ndarray]:
        """One revolution ending at ``end_time`` while the vehicle moves: the head turns
        clockwise (as an RPLidar's does), so samples are taken in decreasing angle, one every
        ``1 / (rate_hz * samples)`` s, each from the latest pose of the history (``times``
        (M,) ascending, ``positions`` (M, 3), ``rotations`` (M, 3, 3)) at its own time."""
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        rotations = np.asarray(rotations, dtype=float)
        m = times.shape[0]
        if m == 0 or positions.shape != (m, 3) or rotations.shape != (m, 3, 3) or not (
                np.all(np.isfinite(positions)) and np.all(np.isfinite(rotations))):
            raise ValueError("scan_sweep needs a finite pose history: times (M,), positions (M, 3), "
                             "rotations (M, 3, 3)")
        cfg = self.config
        n = cfg.samples
        angles, start = self._angles()
        order = (start - self._index) % n               # 0 for the first sample of the sweep
        period = 1.0 / cfg.rate_hz
        t = end_time - period + (order + 1) * (period / n)
        j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, m - 1)
        rot = rotations[j]                              # (N, 3, 3)
        dirs = np.einsum("nij,nj->ni", rot, self._body_dirs(angles))
        origins = positions[j] + rot @ np.asarray(cfg.mount_offset)
        return angles, self._cast(origins, dirs)

    def revolution_angles(self) -> np.ndarray:
        """The sample angles of one revolution (rad, [0, 2 pi), ascending; random phase)."""
        return self._angles()[0]

    def cast(self, angles: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Ranges of the given sensor-frame ``angles`` from one vehicle pose: what a spinning
        head measures *now* for the samples it takes now (see :class:`zenav.sim.rplidar_emu.
        EmulatedRPLidar`'s ``live_source``)."""
        position = np.asarray(position, dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        if position.shape != (3,) or rotation.shape != (3, 3) or not (
                np.all(np.isfinite(position)) and np.all(np.isfinite(rotation))):
            raise ValueError("cast needs a finite position (3,) and rotation (3, 3)")
        a = np.asarray(angles, dtype=float).ravel()
        dirs = self._body_dirs(a) @ rotation.T
        origin = position + rotation @ np.asarray(self.config.mount_offset)
        return self._cast(np.broadcast_to(origin, dirs.shape), dirs)

    def _angles(self) -> tuple[np.ndarray, int]:
        """Sample angles (random phase per revolution) and the index where the sweep starts."""
        phase = float(self._rng.uniform(0.0, self._step))
        start = int(self._rng.integers(self.config.samples))
        return phase + self._index * self._step, start

    @staticmethod
    def _body_dirs(angles: np.ndarray) -> np.ndarray:
        return np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])

    def _cast(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ranges along unit ``dirs`` from ``origins`` with noise, limits and dropouts."""
        cfg = self.config
        origins = np.ascontiguousarray(origins, dtype=np.float64)
        to = origins + dirs * cfg.max_range
        # contiguous float64 arrays go to pybullet as they are (its numpy path): a third cheaper
        # than lists for 1600 rays, same hits
        hits = pb.rayTestBatch(origins, to, numThreads=1, collisionFilterMask=self._mask,
                               physicsClientId=self._cid)
        frac = np.fromiter((h[2] if h[0] >= 0 else 2.0 for h in hits), dtype=float, count=len(hits))
        ranges = frac * cfg.max_range
        valid = frac <= 1.0
        noise = self._rng.normal(0.0, 1.0, ranges.shape) * (cfg.noise_std + cfg.noise_fraction * ranges)
        ranges = ranges + noise
        valid &= (ranges >= cfg.min_range) & (ranges <= cfg.max_range)
        valid &= self._rng.random(ranges.shape) >= cfg.dropout
        return np.where(valid, ranges, 0.0)
