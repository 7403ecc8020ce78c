"""The Foxglove server's settings (``[services.foxglove]``), each with its one default.

The converter's defaults are :mod:`zenav.foxglove`'s (the exporter uses them too).  Imports
nothing of Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

from zenav import foxglove as zfox
from zenav.settings import Settings, check_vehicle_names, setting


@dataclass(frozen=True)
class FoxgloveSettings(Settings):
    host: str = setting("127.0.0.1", "address the Foxglove WebSocket server listens on (ws://HOST:PORT); the "
                        "protocol has no authentication: any other address shows every vehicle to its network")
    port: int = setting(8765, "port of the WebSocket server (Foxglove's default; 0: any free port)", ge=0, le=65535)
    vehicles: tuple[str, ...] = setting((), "only these vehicles; empty: every vehicle that publishes")
    max_vehicles: int = setting(zfox.MAX_VEHICLES, "at most this many vehicles are shown; more are refused and "
                                "counted", ge=1)
    map_period_s: float = setting(zfox.MAP_PERIOD_S, "the map (a whole foxglove.Grid) goes out at most this often "
                                  "while it changes", unit="s", gt=0)
    map_max_cells: int = setting(zfox.MAP_MAX_CELLS, "a larger map is coarsened by a whole factor to fit (occupied "
                                 "wins)", ge=1024)
    trajectory_period_s: float = setting(zfox.TRAJECTORY_PERIOD_S, "the trajectory line goes out at most this "
                                         "often", unit="s", gt=0)
    scans_levelled: bool = setting(True, "the lidar levels its scans (its `level` setting): the lidar frame is "
                                   "then base_link without roll and pitch, else base_link itself")
    max_queue: int = setting(5000, "messages waiting for the converter; beyond this they are dropped and "
                             "counted", ge=1)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_vehicle_names(self.vehicles)
