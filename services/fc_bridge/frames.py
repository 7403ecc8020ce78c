"""ENU <-> NED conversions: the only place in zenav where MAVLink's frame appears.

zenav's world frame is ENU (x east, y north, z up; yaw counter-clockwise from east).
MAVLink's ``MAV_FRAME_LOCAL_NED`` is x north, y east, z down, with yaw clockwise from north;
its origin is the autopilot's EKF origin.  Both conversions are the same swap-and-negate
(the map is its own inverse); yaw maps as ``yaw_ned = pi/2 - yaw_enu`` and a yaw *rate*
simply changes sign.
"""

from __future__ import annotations

import math

import numpy as np


class FrameError(ValueError):
    """A vector that cannot be converted (wrong shape, not finite)."""


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    a = float(angle)
    if not math.isfinite(a):
        raise FrameError(f"angle {a} is not finite")
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _as_vec3(v: object, what: str) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FrameError(f"{what}: not numeric ({exc})") from None
    if arr.shape[-1:] != (3,):
        raise FrameError(f"{what}: expected shape (..., 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise FrameError(f"{what}: not finite ({arr.tolist()})")
    return arr


def enu_to_ned(v: object) -> np.ndarray:
    """ENU vector(s) (..., 3) -> NED: (east, north, up) -> (north, east, down)."""
    a = _as_vec3(v, "ENU vector")
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v: object) -> np.ndarray:
    """NED vector(s) (..., 3) -> ENU: (north, east, down) -> (east, north, up)."""
    a = _as_vec3(v, "NED vector")
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """ENU yaw (CCW from east) -> NED yaw (CW from north), wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - float(yaw_enu))


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """NED yaw (CW from north) -> ENU yaw (CCW from east), wrapped to [-pi, pi)."""
    return wrap_pi(math.pi / 2.0 - float(yaw_ned))


def yaw_rate_enu_to_ned(rate: float) -> float:
    """Yaw rate about up (CCW positive) -> about down (CW positive)."""
    r = float(rate)
    if not math.isfinite(r):
        raise FrameError(f"yaw rate {r} is not finite")
    return -r


def yaw_rate_ned_to_enu(rate: float) -> float:
    return yaw_rate_enu_to_ned(rate)
