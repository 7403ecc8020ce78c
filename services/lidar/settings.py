"""The lidar service's settings (``[services.lidar]``), each with its one default.

The cores take their defaults from here: :class:`~.filters.FilterConfig` (``min_range``,
``max_range``, ``angular_resolution``), :class:`~.filters.LevelConfig` (the levelling
geometry), :class:`~.driver.RPLidarConfig` (the serial device and mounting) and the replay
sources (``speed``, ``loop``).  Imports nothing of Zenoh, nothing of the service shell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

from zenav.config import ConfigError
from zenav.settings import Settings, setting

SOURCES = ("rplidar", "sim", "replay")
ScanMode = Literal["auto", "express", "standard"]
SCAN_MODES: tuple[str, ...] = get_args(ScanMode)
DEFAULT_PORT = "/dev/ttyUSB0"


def sim_device_path(vehicle: str) -> str:
    """Where the simulator's emulated RPLidar appears (a symlink to its pty)."""
    return f"/tmp/zenav-{vehicle}-rplidar"


@dataclass(frozen=True)
class LidarSettings(Settings):
    source: str = setting("rplidar", "where scans come from: `rplidar` (a serial device), `sim` (the simulator's "
                          "emulated RPLidar, read with the same driver), `replay` (a log, see `file`)", choices=SOURCES)
    # -- the serial device (rplidar and sim)
    port: str | None = setting(None, "serial device of the RPLidar; unset: /dev/ttyUSB0, or for source = sim "
                               "the simulator's pty", doc_default=f'"{DEFAULT_PORT}"; sim: "/tmp/zenav-<vehicle>-rplidar"')
    baudrate: int = setting(115200, "serial speed (A1/A2: 115200, A3: 256000)", unit="baud", ge=1)
    scan_mode: ScanMode = setting("auto", "RPLidar scan mode; `auto` takes express when the firmware has it",
                             choices=SCAN_MODES)
    angle_offset: float = setting(0.0, "added to every counter-clockwise beam angle: the sensor's zero "
                                  "direction in the vehicle frame (finite)", unit="rad")
    inverted: bool = setting(False, "the sensor is mounted upside down (its clockwise sweep is counter-clockwise "
                             "for the vehicle)")
    origin: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "sensor position in the body frame (x forward, "
                                                 "y left, z up), carried in every scan (finite)", unit="m")
    # -- replay
    file: str | None = setting(None, "source = replay (required there): a CARMEN log (`.clf`, `.clf.gz`) or a "
                               "zenav `.mcap` recording's lidar/scan, relative to the config file's folder")
    speed: float = setting(1.0, "replay speed factor; 0 replays as fast as the consumers take the scans", ge=0)
    loop: bool = setting(False, "replay: start the log again when it ends")
    recording_vehicle: str | None = setting(None, "replay of an `.mcap`: whose lidar/scan to take; unset: this "
                                            "vehicle's", doc_default="this vehicle")
    # -- filter (every source)
    min_range: float = setting(0.15, "returns nearer than this are dropped: the blind zone, where the sensor cannot "
                               "tell what is there (RPLidar A1/A2: 0.15 m)", unit="m", ge=0)
    max_range: float = setting(25.0, "no-returns and returns beyond this are published as +inf: nothing within "
                               "`range_max`, which is this or the source's own limit when shorter (RPLidar nodes: "
                               "16.383 m); 25 m, as the service has always flown and as the simulator's lidar and "
                               "the local planner's VFH `range_max` assume; finite, > min_range", unit="m", gt=0)
    angular_resolution: float = setting(0.0, "downsampling bin width: each bin keeps its nearest return "
                                        "(an obstacle is never thinned away); 0 keeps every beam", unit="rad",
                                        ge=0, lt=math.pi)
    # -- levelling and deskew (filters.LevelConfig, filters.level_scan)
    level: bool = setting(True, "project every beam into the level plane with fc/state's roll and pitch at that "
                          "beam's time and drop ground returns (as hector_mapping's base_stabilized frame); "
                          "scans pass unchanged, counted `unlevelled`, while no fresh attitude is known")
    ground_margin_m: float = setting(0.3, "a levelled return this close to the ground is the ground, and dropped",
                                     unit="m", ge=0)
    z_band_m: float = setting(1.0, "levelled returns farther than this above or below the sensor are dropped; "
                              "a no-return beam tilted out of this band before `range_max` is dropped too (it saw "
                              "nothing of the flight level beyond the band)", unit="m", gt=0)
    mount_height_m: float = setting(0.25, "sensor height above the autopilot's reference point (finite)", unit="m")
    ground_z_m: float = setting(-0.2, "ground height in the autopilot's frame, z at rest being about 0 (finite)",
                                unit="m")
    attitude_error_rad: float = setting(0.08, "attitude error allowed for in the air (fc/state lags, the head "
                                        "sweeps while the airframe rotates): the ground margin grows by range x "
                                        "sin(this); none while landed", unit="rad", ge=0, lt=math.pi / 2)
    attitude_timeout_s: float = setting(0.5, "an fc/state attitude older than this is not used", unit="s", gt=0)
    deskew: bool = setting(True, "move every beam into the frame of the first beam's pose (fc/state position and "
                           "yaw at each beam's time): a sweep taken at 1.5 m/s while turning at 30 deg/s is "
                           "otherwise smeared by 0.15 m and 3 deg")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("angle_offset", "mount_height_m", "ground_z_m", "ground_margin_m", "max_range"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ConfigError(f"{name} = {v!r}: must be finite")
        if not all(math.isfinite(v) for v in self.origin):
            raise ConfigError(f"origin = {list(self.origin)!r}: must be finite")
        if not self.min_range < self.max_range:
            raise ConfigError(f"max_range = {self.max_range!r}: must be > min_range ({self.min_range:g} m)")
        if self.source == "replay" and not self.file:
            raise ConfigError("file: required for source = replay (a .clf, .clf.gz or .mcap log)")

    def serial_port(self, vehicle: str) -> str:
        """The device the RPLidar driver opens: ``port``, else the default of the source."""
        if self.port is not None:
            return self.port
        return sim_device_path(vehicle) if self.source == "sim" else DEFAULT_PORT
