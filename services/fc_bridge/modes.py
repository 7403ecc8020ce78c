"""Autopilot personalities: mode numbers and names, GUIDED re-assertion, PX4 OFFBOARD gating.

* ArduPilot (HEARTBEAT.autopilot 3, ARDUPILOTMEGA): ``custom_mode`` is the Copter mode number
  (GUIDED 4).  Right after boot a mode set before RC came up falls back to the RC switch
  position; :class:`ModeKeeper` re-asserts the wanted mode while the vehicle is on the ground,
  and never in the air (a pilot or a failsafe that changes the mode in flight has authority).
* PX4 (autopilot 12): ``custom_mode = main << 16 | sub << 24``; OFFBOARD is main mode 6.
  OFFBOARD may only be entered (or armed in) after setpoints have streamed at > 2 Hz for more
  than 1 s: :class:`StreamWatch` measures the bridge's own stream.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
#: MAV_TYPE of the bridge's own HEARTBEAT, by its ``mav_type`` setting
MAV_TYPE = {"onboard": 18, "gcs": 6}     # ONBOARD_CONTROLLER, GCS


class Autopilot(enum.Enum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    UNKNOWN = "unknown"


def detect(heartbeat_autopilot: int) -> Autopilot:
    """Personality from HEARTBEAT.autopilot."""
    if heartbeat_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot.ARDUPILOT
    if heartbeat_autopilot == MAV_AUTOPILOT_PX4:
        return Autopilot.PX4
    return Autopilot.UNKNOWN


COPTER_MODES: dict[int, str] = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                                15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                                20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW",
                                24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
COPTER_NUMBERS = {v: k for k, v in COPTER_MODES.items()}

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                9: "PRECLAND"}
PX4_MAIN_OFFBOARD = 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


def mode_name(autopilot: Autopilot, custom_mode: int, base_mode: int = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> str:
    """Readable mode name, e.g. ``GUIDED``, ``OFFBOARD``, ``AUTO.LOITER`` (``MODE(n)`` if unknown)."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"BASE({base_mode})"
    if autopilot is Autopilot.ARDUPILOT:
        return COPTER_MODES.get(int(custom_mode), f"MODE({custom_mode})")
    if autopilot is Autopilot.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"MAIN({main})")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB.get(sub, f'SUB({sub})')}"
        return name
    return f"MODE({custom_mode})"


@dataclass(frozen=True)
class ModeRequest:
    """Arguments of MAV_CMD_DO_SET_MODE (176): param1 base mode flags, param2 main/custom, param3 sub."""

    name: str
    param1: float
    param2: float
    param3: float = 0.0


def offboard_request(autopilot: Autopilot) -> ModeRequest:
    """GUIDED (ArduPilot) or OFFBOARD (PX4)."""
    if autopilot is Autopilot.PX4:
        return ModeRequest("OFFBOARD", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)
    return ModeRequest("GUIDED", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_NUMBERS["GUIDED"], 0)


def land_request(autopilot: Autopilot) -> ModeRequest:
    if autopilot is Autopilot.PX4:
        return ModeRequest("AUTO.LAND", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)
    return ModeRequest("LAND", MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_NUMBERS["LAND"], 0)


def is_offboard(autopilot: Autopilot, mode: str) -> bool:
    return mode == ("OFFBOARD" if autopilot is Autopilot.PX4 else "GUIDED")


def is_landing(autopilot: Autopilot, mode: str) -> bool:
    return mode in ("AUTO.LAND", "AUTO.PRECLAND") if autopilot is Autopilot.PX4 else mode == "LAND"


class ModeKeeper:
    """Re-asserts a wanted mode while the vehicle is on the ground (ArduCopter's boot-time
    fall-back to the RC switch mode), at most once per ``period_s`` and ``max_tries`` times.

    In the air it never fights a mode change: it forgets the wish instead (the pilot, a
    failsafe or an operator took the vehicle), reported by :meth:`observe` as ``"released"``.
    """

    def __init__(self, period_s: float = 1.0, max_tries: int = 10):
        self.period_s, self.max_tries = period_s, max_tries
        self.wanted: ModeRequest | None = None
        self._last_try = -math.inf
        self._tries = 0
        self.reasserted = 0

    def want(self, request: ModeRequest | None) -> None:
        self.wanted = request
        self._tries, self._last_try = 0, -math.inf

    def observe(self, mode: str, on_ground: bool, now: float) -> str | None:
        """``"reassert"`` when the caller should send the wanted mode again now, ``"released"``
        when the wish was dropped because the mode changed in flight, else None."""
        w = self.wanted
        if w is None or mode == w.name:
            return None
        if not on_ground:
            self.wanted = None
            return "released"
        if self._tries >= self.max_tries or now - self._last_try < self.period_s:
            return None
        self._tries += 1
        self._last_try = now
        self.reasserted += 1
        return "reassert"


class StreamWatch:
    """Measures the bridge's own setpoint stream: PX4 accepts OFFBOARD only after setpoints
    have arrived at more than 2 Hz for more than 1 s.  ``ready`` uses a margin on both."""

    def __init__(self, min_rate_hz: float = 2.0, min_duration_s: float = 1.0, margin: float = 1.25):
        self.max_gap_s = 1.0 / (min_rate_hz * margin)
        self.min_duration_s = min_duration_s * margin
        self._start: float | None = None
        self._last: float | None = None

    def sent(self, now: float) -> None:
        if self._last is None or now - self._last > self.max_gap_s:
            self._start = now
        self._last = now

    def streaming_for(self, now: float) -> float:
        """Seconds of unbroken stream up to ``now`` (0 when it is broken)."""
        if self._start is None or self._last is None or now - self._last > self.max_gap_s:
            return 0.0
        return now - self._start

    def ready(self, now: float) -> bool:
        return self.streaming_for(now) > self.min_duration_s

    def reset(self) -> None:
        self._start = self._last = None
