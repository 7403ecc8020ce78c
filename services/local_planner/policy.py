"""Onboard safety state machine of the local planner, pure core (no clock, no Zenoh).

The vehicle never depends on the link: this module decides, from what the planner knows at
time ``now`` (seconds, one monotonic clock chosen by the caller), which *mode* the setpoint
comes from and why.

Modes, by priority (the first that applies wins):

1. ``land``   -- latched once decided by the link-loss policy; only :meth:`SafetyPolicy.cancel_landing`
   (a ground command) clears it, so a flapping link cannot bounce the vehicle between landing and
   flying.
2. ``brake``  -- the vehicle state or the lidar scan is missing or older than its timeout: without
   eyes, stop (zero velocity; the autopilot hovers).
3. link lost -- per ``on_link_lost``:
   ``"continue"``: keep following the last path with avoidance, hold at its end;
   ``"hold"``: hold where it is;  ``"land"``: land at once.
   With ``continue`` and ``hold``, after ``link_lost_land_after_s`` of continuous loss the
   vehicle lands (``None`` disables landing).  Defaults: :class:`PolicyConfig`.
   A link that was never up (not reported yet, or down since start) is not a loss: there is
   nothing to lose, and the vehicle may still be on the pad.
4. ``hold``   -- no path yet, or its goal is reached.
5. ``follow`` -- follow the path with VFH avoidance.

Path acceptance: a path is taken only if it is *newer* than the one held, ordered by
``(stamp, seq)``: the stamp (set by the ground planner) survives a planner restart that resets
its sequence counter, the sequence number orders paths that share a stamp.  A duplicate or an
older path (e.g. a late delivery after a reconnect) is rejected.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from zenav.settings import Settings, setting


class Mode(str, enum.Enum):
    """Where the setpoint comes from."""

    FOLLOW = "follow"
    HOLD = "hold"
    LAND = "land"
    BRAKE = "brake"


class LinkLostAction(str, enum.Enum):
    """What to do when the link to the ground is lost."""

    CONTINUE = "continue"
    HOLD = "hold"
    LAND = "land"


def link_lost_action(value: object) -> LinkLostAction:
    """``on_link_lost`` from its name (``"continue"``, ``"hold"``, ``"land"``) or the enum."""
    try:
        return LinkLostAction(value)
    except ValueError:
        allowed = ", ".join(repr(a.value) for a in LinkLostAction)
        raise ValueError(f"on_link_lost must be one of {allowed}, got {value!r}") from None


def land_after(value: object) -> float | None:
    """``link_lost_land_after_s`` as read from a config file: a number of seconds, or ``false``
    / ``"never"`` (TOML has no null): never land."""
    if value is None or value is False or value == "never":
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError('expected a number of seconds, false or "never"')
    return float(value)


@dataclass(frozen=True)
class PolicyConfig(Settings):
    """Safety policy (``[services.local_planner.policy]``)."""

    on_link_lost: LinkLostAction = setting(
        LinkLostAction.CONTINUE, "what the vehicle does when the ground link is lost: continue the last path "
        "with avoidance and hold at its end, hold in place, or land at once",
        choices=tuple(a.value for a in LinkLostAction), parse=link_lost_action, doc_default='"continue"')
    link_lost_land_after_s: float | None = setting(
        30.0, "with continue and hold: land after this long without link, 0: as soon as it is lost (a 0 in a "
        'config file once meant never, by an accident of 0 == false); false or "never": never land',
        unit="s", ge=0, lt=math.inf, parse=land_after)
    scan_timeout_s: float = setting(0.5, "a lidar scan older than this brakes the vehicle (5 periods of a 10 Hz "
                                    "lidar)", unit="s", gt=0, lt=math.inf)
    state_timeout_s: float = setting(0.5, "a vehicle state older than this brakes the vehicle", unit="s",
                                     gt=0, lt=math.inf)

    def __post_init__(self) -> None:
        object.__setattr__(self, "on_link_lost", link_lost_action(self.on_link_lost))
        super().__post_init__()


@dataclass(frozen=True)
class PathVerdict:
    accepted: bool
    reason: str


@dataclass(frozen=True)
class LinkTransition:
    """A change of the link state, for the service to log and publish."""

    up: bool
    stamp: float
    """When it happened (s)."""
    previous_for_s: float | None
    """How long the previous state lasted (s); None for the first report."""


@dataclass(frozen=True)
class PolicyDecision:
    mode: Mode
    reason: str
    link_up: bool | None
    """None until the link state was reported once."""
    link_lost_for_s: float | None
    """Seconds since the link was lost (None while up or never up)."""


def _finite(name: str, value: float) -> float:
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


class SafetyPolicy:
    """Path acceptance, link state and mode selection."""

    def __init__(self, config: PolicyConfig | None = None) -> None:
        self.config = config or PolicyConfig()
        self._path_key: tuple[float, int] | None = None
        self._link_up: bool | None = None
        self._link_since: float | None = None
        self._was_ever_up = False
        self._landing_reason: str | None = None

    # ------------------------------------------------------------------ paths
    @property
    def path_key(self) -> tuple[float, int] | None:
        """``(stamp, seq)`` of the path held, None before the first."""
        return self._path_key

    def offer_path(self, seq: int, stamp: float) -> PathVerdict:
        """Accept a path only if it is newer than the one held (see module doc)."""
        key = (_finite("path stamp", stamp), int(seq))
        if self._path_key is not None and key <= self._path_key:
            return PathVerdict(False, f"path {key} is not newer than the current {self._path_key}")
        first = self._path_key is None
        self._path_key = key
        return PathVerdict(True, "first path" if first else "newer path")

    # ------------------------------------------------------------------ link
    @property
    def link_up(self) -> bool | None:
        return self._link_up

    def link_update(self, up: bool, now: float) -> LinkTransition | None:
        """Report the link state at ``now``; returns the transition if the state changed."""
        now = _finite("now", now)
        up = bool(up)
        if self._link_up is up:
            return None
        previous_for = None if self._link_since is None else now - self._link_since
        self._link_up, self._link_since = up, now
        self._was_ever_up = self._was_ever_up or up
        return LinkTransition(up, now, previous_for)

    def link_lost_for(self, now: float) -> float | None:
        """Seconds since the link went down after having been up (None otherwise)."""
        if self._link_up is False and self._was_ever_up and self._link_since is not None:
            return max(now - self._link_since, 0.0)
        return None

    # ------------------------------------------------------------------ landing latch
    @property
    def landing(self) -> bool:
        return self._landing_reason is not None

    def cancel_landing(self) -> None:
        """Clear the landing latch (a ground command: the operator takes over again)."""
        self._landing_reason = None

    # ------------------------------------------------------------------ decision
    def evaluate(
        self,
        now: float,
        *,
        scan_stamp: float | None,
        state_stamp: float | None,
        has_path: bool,
        goal_reached: bool,
    ) -> PolicyDecision:
        """The mode at ``now`` given the freshness of the inputs and the path status."""
        now = _finite("now", now)
        cfg = self.config
        lost_for = self.link_lost_for(now)

        def decision(mode: Mode, reason: str) -> PolicyDecision:
            return PolicyDecision(mode, reason, self._link_up, lost_for)

        if lost_for is not None and self._landing_reason is None:
            self._landing_reason = self._link_loss_landing(lost_for)
        if self._landing_reason is not None:
            return decision(Mode.LAND, self._landing_reason)

        stale = self._staleness(now, scan_stamp, state_stamp)
        if stale is not None:
            return decision(Mode.BRAKE, stale)

        if lost_for is not None and cfg.on_link_lost is LinkLostAction.HOLD:
            return decision(Mode.HOLD, f"link lost {lost_for:.1f} s ago: policy hold")
        suffix = f" (link lost {lost_for:.1f} s ago: policy continue)" if lost_for is not None else ""
        if not has_path:
            return decision(Mode.HOLD, "no path" + suffix)
        if goal_reached:
            return decision(Mode.HOLD, "goal reached" + suffix)
        return decision(Mode.FOLLOW, "following the path" + suffix)

    def _link_loss_landing(self, lost_for: float) -> str | None:
        cfg = self.config
        if cfg.on_link_lost is LinkLostAction.LAND:
            return "link lost: policy land"
        after = cfg.link_lost_land_after_s
        if after is not None and lost_for >= after:
            return f"link lost for {lost_for:.1f} s >= {after:g} s: landing"
        return None

    def _staleness(self, now: float, scan_stamp: float | None, state_stamp: float | None) -> str | None:
        cfg = self.config
        if state_stamp is None:
            return "no vehicle state yet"
        if now - state_stamp > cfg.state_timeout_s:
            return f"vehicle state stale ({now - state_stamp:.2f} s > {cfg.state_timeout_s:g} s)"
        if scan_stamp is None:
            return "no scan yet"
        if now - scan_stamp > cfg.scan_timeout_s:
            return f"scan stale ({now - scan_stamp:.2f} s > {cfg.scan_timeout_s:g} s)"
        return None
