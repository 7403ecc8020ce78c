"""FC link monitor: the autopilot is "up" while its HEARTBEATs keep coming (1 Hz nominal),
"lost" after ``timeout_s`` (the ``link_timeout_s`` setting) of silence, "unknown" before the first one."""

from __future__ import annotations

import math

from zenav.services.fc_bridge.settings import BridgeSettings


class LinkMonitor:
    def __init__(self, timeout_s: float = BridgeSettings.link_timeout_s):
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self.state = "unknown"
        self.last_beat: float | None = None
        self.lost_count = 0
        self.up_count = 0

    def beat(self, now: float) -> str | None:
        """A heartbeat from the autopilot.  Returns ``"up"`` on a transition, else None."""
        self.last_beat = now
        if self.state != "up":
            self.state = "up"
            self.up_count += 1
            return "up"
        return None

    def update(self, now: float) -> str | None:
        """Call periodically.  Returns ``"lost"`` on the transition, else None."""
        if self.state == "up" and self.last_beat is not None and now - self.last_beat > self.timeout_s:
            self.state = "lost"
            self.lost_count += 1
            return "lost"
        return None

    @property
    def up(self) -> bool:
        return self.state == "up"

    def silent_for(self, now: float) -> float:
        return math.inf if self.last_beat is None else now - self.last_beat
