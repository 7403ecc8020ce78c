"""fc_bridge's settings (``[services.fc_bridge]``), each with its one default.

:class:`FcBridgeSettings` is the table; its sub-tables are the cores' own settings classes:
``[services.fc_bridge.limits]`` is :class:`~zenav.services.fc_bridge.setpoints.Limits` (what
setpoints the bridge accepts) and ``[services.fc_bridge.commands]`` is
:class:`~zenav.services.fc_bridge.commands.Timing` (how operator commands wait).
:class:`BridgeSettings` holds the part the MAVLink core takes as it is:
:class:`~zenav.services.fc_bridge.bridge.BridgeConfig` extends it with the parsed URL and the
signing key read from its file.  Imports nothing of Zenoh (nor pymavlink)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from zenav.config import ConfigError
from zenav.services.fc_bridge.commands import Timing
from zenav.services.fc_bridge.modes import MAV_TYPE
from zenav.services.fc_bridge.setpoints import Limits
from zenav.services.fc_bridge.url import parse
from zenav.settings import Settings, setting


@dataclass(frozen=True)
class BridgeSettings(Settings):
    """The settings the MAVLink core (``FcBridge``) uses as they are."""

    rate_hz: float = setting(20.0, "how often the setpoint stream sends SET_POSITION_TARGET_LOCAL_NED "
                             "(PX4 leaves OFFBOARD below 2 Hz)", unit="Hz", ge=2.5, le=100)
    heartbeat_hz: float = setting(1.0, "how often the bridge sends its own HEARTBEAT", unit="Hz", gt=0)
    link_timeout_s: float = setting(1.5, "the FC link counts as lost (fc/state `fc_link`) after this long "
                                    "without an autopilot heartbeat", unit="s", gt=0)
    reopen_after_s: float = setting(5.0, "the transport is closed and reopened after this long without an "
                                    "autopilot heartbeat (every kind of link but udpin, which just listens)",
                                    unit="s", gt=0)
    source_system: int = setting(1, "the bridge's MAVLink system id", ge=1, le=255)
    source_component: int = setting(191, "the bridge's MAVLink component id (191: onboard computer)",
                                    ge=0, le=255)
    mav_type: str = setting("onboard", "the type in the bridge's own HEARTBEAT: `onboard` "
                            "(ONBOARD_CONTROLLER) or `gcs`", choices=tuple(MAV_TYPE))
    target_system: int | None = setting(None, "only talk to the autopilot with this system id (unset: the "
                                        "first autopilot heard)", ge=1, le=255,
                                        doc_default="the first autopilot heard")
    signing_link_id: int = setting(0, "the link id in MAVLink 2 signed packets", ge=0, le=255)
    enu_offset: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "world-frame position of the autopilot's "
                                                     "EKF origin: added to fc/state positions, removed from "
                                                     "goto targets", unit="m")
    request_streams: bool = setting(True, "ask the autopilot for the telemetry streams the bridge needs "
                                    "each time the link comes up")

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.enu_offset) != 3 or not all(math.isfinite(v) for v in self.enu_offset):
            raise ConfigError(f"enu_offset = {list(self.enu_offset)!r}: must be 3 finite numbers")


@dataclass(frozen=True)
class FcBridgeSettings(BridgeSettings):
    """``[services.fc_bridge]``."""

    fc: str = setting("udpin:127.0.0.1:14550", "flight-controller connection URL: serial:DEV:BAUD, DEV,BAUD, "
                      "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT (`--fc` overrides it)")
    signing_key_file: str = setting("", "MAVLink 2 signing key file: 32 raw bytes, 64 hex digits or a "
                                    "passphrase (hashed with SHA-256, as MAVProxy does); relative to the host "
                                    "file's folder; empty: no signing", doc_default="none")
    signing_timestamp_file: str = setting("", "where the signing timestamp is saved, so that it survives "
                                          "restarts; relative to the host file's folder; empty: not saved",
                                          doc_default="none")
    state_hz: float = setting(20.0, "how often fc/state is published", unit="Hz", ge=10, le=100)
    land_on_land_setpoint: bool = setting(True, "a `land` setpoint from the local planner (its link-loss "
                                          "policy) switches the autopilot to LAND")
    peer: str | None = setting(None, "the host whose router token is the ground link (fc/state `ground_link`)",
                               doc_default='the other host: "ground" (on "ground": "onboard")')
    description: str = setting("", "a note for whoever reads the host file; not used")
    limits: Limits = setting(help="what setpoints the bridge accepts from the local planner", factory=Limits)
    commands: Timing = setting(help="how operator commands (arm, takeoff, goto, ...) wait and what counts "
                               "as done", factory=Timing)

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            parse(self.fc)
        except ValueError as exc:       # the URL's reason, without the URL it already quotes
            why = str(exc).removeprefix(f"{self.fc.strip()!r}: ") if isinstance(self.fc, str) else str(exc)
            raise ConfigError(f"fc = {self.fc!r}: {why}") from None
