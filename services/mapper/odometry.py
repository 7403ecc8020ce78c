"""Which odometry a scan is matched with, or why it is not matched now.

The mapper takes the autopilot's pose (fc/state) as the scan matcher's prior, and the first
scan's pose as the map frame.  Across a link outage scans and fc/state arrive late, out of
step with each other; this gate decides, per scan, from the fc/state seen so far:

- a scan stamped within :data:`ODOM_MATCH_S` of the newest fc/state takes the autopilot's pose
  at its own stamp (interpolated in the history), not whatever fc/state came last (0.1-0.3 s
  later, jittered by the link);
- a farther one (a replayed log, a clock step between producers) takes the newest fc/state;
- with odometry in use and a map begun: a scan newer than the newest fc/state by more than
  :data:`ODOM_STALE_S` is not matched (its prior would be where the vehicle was seconds ago),
  nor is one from inside a gap of fc/state (delivered late after an outage: nothing of its
  time to place it by);
- before the map begins, with odometry in use, scans wait for the first fc/state (the map
  frame is the autopilot's).
"""

from __future__ import annotations

from dataclasses import dataclass

from zenav.history import StampedHistory

#: a scan stamped within this of the newest fc/state takes the odometry at its own stamp
ODOM_MATCH_S = 10.0
#: a scan newer than the newest fc/state by more than this (and less than ODOM_MATCH_S) waits
ODOM_STALE_S = 0.3


@dataclass(frozen=True)
class Verdict:
    """``pose``: the autopilot's (x, y, yaw) for the scan (the matcher's prior, and a new map's
    frame), or None; ``skip``: the scan is not matched now; ``counter``: what happened (why it
    was skipped), for the health counters ("" for nothing to count)."""
    pose: tuple[float, float, float] | None
    skip: bool
    counter: str


class OdometryGate:
    def __init__(self, use_odometry: bool):
        self.use_odometry = use_odometry
        self._newest: tuple[float, float, float, float] | None = None      # x, y, yaw, stamp
        self._history = StampedHistory(3, seconds=5.0, max_extrapolation_s=0.1, angular=(2,))

    def state(self, stamp: float, x: float, y: float, yaw: float) -> None:
        """One fc/state."""
        self._newest = (x, y, yaw, stamp)
        self._history.add(stamp, (x, y, yaw))

    def for_scan(self, stamp: float, map_begun: bool) -> Verdict:
        odom = self._newest
        if self.use_odometry and odom is not None and map_begun and ODOM_STALE_S < stamp - odom[3] < ODOM_MATCH_S:
            return Verdict(None, True, "scans_without_fresh_odometry")
        counter = ""
        if odom is not None and abs(stamp - odom[3]) < ODOM_MATCH_S:
            if map_begun and self._history.gap_at(stamp) > ODOM_STALE_S:
                return Verdict(None, True, "scans_in_odometry_gap")
            x, y, yaw = self._history.at(stamp)
            odom = (float(x), float(y), float(yaw), stamp)
            counter = "odometry_at_scan_stamp"
        if not map_begun and self.use_odometry and odom is None:
            return Verdict(None, True, "scans_waiting_for_odometry")
        if odom is None:
            return Verdict(None, False, counter)
        pose = (odom[0], odom[1], odom[2])
        return Verdict(pose, False, counter)
