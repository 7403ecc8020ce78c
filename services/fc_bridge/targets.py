"""SET_POSITION_TARGET_LOCAL_NED: type masks and target construction (ENU in, NED out).

A type_mask bit set means "ignore this field".  ArduPilot and PX4 both accept the masks
below in ``MAV_FRAME_LOCAL_NED`` (PX4 accepts only LOCAL_NED and BODY_NED), which is the
only frame zenav uses: positions are relative to the EKF origin, velocities are world-fixed.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from zenav.services.fc_bridge.frames import FrameError, enu_to_ned, yaw_enu_to_ned, yaw_rate_enu_to_ned

MAV_FRAME_LOCAL_NED = 1


class Ignore(enum.IntFlag):
    """POSITION_TARGET_TYPEMASK bits (MAVLink common.xml)."""

    X = 1
    Y = 2
    Z = 4
    VX = 8
    VY = 16
    VZ = 32
    AX = 64
    AY = 128
    AZ = 256
    FORCE_SET = 512
    YAW = 1024
    YAW_RATE = 2048


POSITION = Ignore.X | Ignore.Y | Ignore.Z
VELOCITY = Ignore.VX | Ignore.VY | Ignore.VZ
ACCEL = Ignore.AX | Ignore.AY | Ignore.AZ

MASK_VELOCITY = int(POSITION | ACCEL | Ignore.YAW | Ignore.YAW_RATE)            # 3527
MASK_VELOCITY_YAW_RATE = int(POSITION | ACCEL | Ignore.YAW)                      # 1479
MASK_POSITION = int(VELOCITY | ACCEL | Ignore.YAW | Ignore.YAW_RATE)             # 3576
MASK_POSITION_YAW = int(VELOCITY | ACCEL | Ignore.YAW_RATE)                      # 2552
MASK_POSITION_VELOCITY = int(ACCEL | Ignore.YAW | Ignore.YAW_RATE)               # 3520


@dataclass(frozen=True)
class LocalNedTarget:
    """One SET_POSITION_TARGET_LOCAL_NED payload (NED, the fields the mask ignores are 0)."""

    type_mask: int
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    yaw_rate: float = 0.0
    kind: str = "velocity"          # "velocity", "position", "brake" (for counters and logs)

    def uses_position(self) -> bool:
        return not self.type_mask & int(POSITION)

    def uses_velocity(self) -> bool:
        return not self.type_mask & int(VELOCITY)

    def send_args(self, time_boot_ms: int, target_system: int, target_component: int) -> tuple:
        """Positional arguments of pymavlink's ``set_position_target_local_ned_send``."""
        return (int(time_boot_ms) & 0xFFFFFFFF, int(target_system), int(target_component), MAV_FRAME_LOCAL_NED,
                int(self.type_mask), *map(float, self.position), *map(float, self.velocity),
                0.0, 0.0, 0.0, float(self.yaw), float(self.yaw_rate))


def velocity_target(velocity_enu: object, yaw_rate_enu: float | None = None) -> LocalNedTarget:
    """Velocity (ENU, m/s) and optional yaw rate (rad/s, CCW) -> velocity target."""
    v = enu_to_ned(velocity_enu)
    if yaw_rate_enu is None:
        return LocalNedTarget(MASK_VELOCITY, velocity=tuple(v.tolist()), kind="velocity")
    return LocalNedTarget(MASK_VELOCITY_YAW_RATE, velocity=tuple(v.tolist()),
                          yaw_rate=yaw_rate_enu_to_ned(yaw_rate_enu), kind="velocity")


def brake_target() -> LocalNedTarget:
    """Zero velocity and zero yaw rate: the autopilot stops and hovers where it is."""
    return LocalNedTarget(MASK_VELOCITY_YAW_RATE, kind="brake")


def position_target(position_enu: object, yaw_enu: float | None = None) -> LocalNedTarget:
    """Position (ENU relative to the EKF origin, m) and optional yaw -> position target."""
    p = enu_to_ned(position_enu)
    if yaw_enu is None:
        return LocalNedTarget(MASK_POSITION, position=tuple(p.tolist()), kind="position")
    if not math.isfinite(float(yaw_enu)):
        raise FrameError("yaw is not finite")
    return LocalNedTarget(MASK_POSITION_YAW, position=tuple(p.tolist()), yaw=yaw_enu_to_ned(yaw_enu),
                          kind="position")


