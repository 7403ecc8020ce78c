"""The ground station's settings (``[services.ground_station]``), each with its one default.

The page server (:class:`~zenav.services.ground_station.server.PageServer`) takes its defaults
from here.  Imports nothing of Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

from zenav.config import ConfigError
from zenav.services.ground_station import auth
from zenav.settings import Settings, check_vehicle_names, setting


@dataclass(frozen=True)
class GroundStationSettings(Settings):
    host: str = setting("127.0.0.1", "address of the web page; any other address than 127.0.0.1, ::1 or "
                        "localhost (another interface, 0.0.0.0, even 127.0.0.2) needs a token")
    port: int = setting(8080, "port of the web page (0: any free port)", ge=0, le=65535)
    token: str = setting("", f"the page's access token, at least {auth.MIN_TOKEN_LEN} characters; open "
                         "http://HOST:PORT/?token=TOKEN; empty: token_file, else none (loopback only)")
    token_file: str = setting("", "file holding the token (relative to the config file's folder), read when "
                              "token is empty")
    vehicles: tuple[str, ...] = setting((), "vehicles shown from the start (others appear when they publish)")
    max_vehicles: int = setting(16, "at most this many vehicles are shown; more are refused and counted", ge=1)
    period_s: float = setting(0.1, "page update period: high-rate topics are coalesced per page", unit="s", gt=0)
    command_timeout_s: float = setting(8.0, "how long a command from the page (arm, takeoff, ...) may take",
                                       unit="s", ge=0.1, le=120)
    goal_z: float = setting(1.8, "goal altitude when the page gives none", unit="m", ge=0, le=500)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_vehicle_names(self.vehicles)
        if self.token.strip() or not self.token_file:   # a token file is read (and checked) at start
            try:
                auth.check_bind(self.host, self.token)
            except auth.AuthError as exc:
                raise ConfigError(f"token: {exc}") from None
