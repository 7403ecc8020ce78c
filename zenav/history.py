"""A short, time-stamped history of a vector signal, read back at arbitrary times.

Sensors and the autopilot sample at their own rates and a consumer needs the value at *its*
time: the lidar service levels and deskews every beam with the attitude and pose of that
beam's acquisition time, the mapper takes the odometry at the scan's stamp rather than
whatever fc/state came last.  :class:`StampedHistory` keeps the last ``seconds`` of samples
and interpolates linearly between them (angles the short way round), extrapolates along the
last rate for at most ``max_extrapolation_s`` past the newest sample, and holds beyond that
(and before the oldest).  That rate is taken over at least ``rate_baseline_s``: two samples
microseconds apart (an autopilot can send its position twice, stamped almost alike) would
otherwise give a rate of thousands of m/s, extrapolated into a jump of hundreds of metres.
Pure: no clock, no Zenoh; the caller supplies every stamp.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence

import numpy as np


class StampedHistory:
    """Samples ``(stamp, v_0 .. v_{k-1})`` with strictly increasing stamps.

    Args:
        fields: k, the length of each sample's value vector.
        seconds: samples older than the newest by more than this are forgotten.
        max_extrapolation_s: how far past the newest sample the last rate is followed.
        angular: indices of fields that are angles (rad): interpolated across the +-pi wrap.
        rate_baseline_s: the extrapolation's rate comes from the newest sample and the newest
            one at least this much older (none that old: no extrapolation).
    """

    def __init__(self, fields: int, seconds: float = 2.0, max_extrapolation_s: float = 0.06,
                 angular: Iterable[int] = (), rate_baseline_s: float = 0.02) -> None:
        if fields < 1:
            raise ValueError("fields must be >= 1")
        if not (math.isfinite(seconds) and seconds > 0 and math.isfinite(max_extrapolation_s)
                and max_extrapolation_s >= 0):
            raise ValueError("seconds must be > 0 and max_extrapolation_s >= 0")
        if not (math.isfinite(rate_baseline_s) and rate_baseline_s > 0):
            raise ValueError("rate_baseline_s must be > 0")
        self.rate_baseline_s = float(rate_baseline_s)
        self.fields = int(fields)
        self.seconds = float(seconds)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.angular = tuple(sorted(set(int(i) for i in angular)))
        if any(not 0 <= i < self.fields for i in self.angular):
            raise ValueError("angular indices must be < fields")
        self._samples: deque[tuple[float, ...]] = deque()

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def newest(self) -> float | None:
        """Stamp of the newest sample (None when empty)."""
        return self._samples[-1][0] if self._samples else None

    def add(self, stamp: float, values: Sequence[float]) -> bool:
        """Append a sample; a non-finite one, a wrong length or a stamp not newer than the last
        is ignored (returns False)."""
        vals = tuple(float(v) for v in values)
        if len(vals) != self.fields or not all(math.isfinite(v) for v in (stamp, *vals)):
            return False
        if self._samples and stamp <= self._samples[-1][0]:
            return False
        self._samples.append((float(stamp), *vals))
        while self._samples[0][0] < stamp - self.seconds:
            self._samples.popleft()
        return True

    def gap_at(self, t: float) -> float:
        """Width (s) of the interval between the samples around ``t``: how far apart the
        values an interpolation at ``t`` blends were taken (0 at or past the newest sample,
        ``inf`` before the oldest or when empty).  A caller can refuse to interpolate across
        an outage."""
        if not self._samples:
            return math.inf
        stamps = [smp[0] for smp in self._samples]
        if t >= stamps[-1]:
            return 0.0
        i = int(np.searchsorted(stamps, t, side="right"))
        if i == 0:
            return math.inf
        return stamps[i] - stamps[i - 1]

    def at(self, times: np.ndarray | Sequence[float] | float) -> np.ndarray:
        """Values at ``times``: shape (len(times), fields) (or (fields,) for a scalar time).
        Raises ``LookupError`` when the history is empty."""
        if not self._samples:
            raise LookupError("no sample yet")
        scalar = np.ndim(times) == 0
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        h = np.asarray(self._samples, dtype=np.float64)
        v = h[:, 1:].copy()
        for i in self.angular:
            v[:, i] = np.unwrap(v[:, i])
        out = np.empty((len(t), self.fields))
        for i in range(self.fields):
            out[:, i] = np.interp(t, h[:, 0], v[:, i])
        ahead = np.clip(t - h[-1, 0], 0.0, self.max_extrapolation_s)
        if len(h) >= 2 and np.any(ahead > 0):
            j = int(np.searchsorted(h[:, 0], h[-1, 0] - self.rate_baseline_s, side="right")) - 1
            if j >= 0:
                dt = h[-1, 0] - h[j, 0]
                out += ahead[:, None] * ((v[-1] - v[j]) / dt)[None, :]
        for i in self.angular:
            out[:, i] = np.mod(out[:, i] + math.pi, 2 * math.pi) - math.pi
        return out[0] if scalar else out
