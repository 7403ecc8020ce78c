"""The simulator's settings (``[services.sim]``), each with its one default.

``zenav run sim`` loads them; the emulated autopilot (:class:`~zenav.sim.autopilot.AutopilotConfig`),
the runner (:class:`~zenav.sim.runner.RunnerConfig`) and ``python -m zenav.sim.runner`` take their
defaults from here.  Imports nothing of Zenoh and nothing of the simulator (the autopilot and the
runner import this module).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from zenav.settings import Settings, setting


class Personality(enum.Enum):
    """The flight stack the emulated autopilot plays (:mod:`zenav.sim.autopilot`)."""

    ARDUCOPTER = "arducopter"
    PX4 = "px4"


PERSONALITIES: tuple[str, ...] = tuple(p.value for p in Personality)

#: what plays the flight controller: the emulated autopilot (:mod:`zenav.sim.autopilot`, its
#: ``personality``) or real ArduCopter firmware, SITL, with the simulator as its physics
#: (:mod:`zenav.sim.sitl`)
AUTOPILOTS: tuple[str, ...] = ("emulated", "ardupilot-sitl")

#: the autopilot parameters docs/autopilots.md ("ArduPilot (Copter 4.x)") tells users to set, so
#: sim mode flies the configuration a real vehicle flies: a dead fc_bridge's last velocity target
#: expires after 1 s, not ArduCopter's default 3 s.  What ``autopilot_params`` defaults to.
RECOMMENDED_PARAMS: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "arducopter": MappingProxyType({"GUID_TIMEOUT": 1.0}), "px4": MappingProxyType({})})


def host_port(text: Any) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port); an empty host means 127.0.0.1.  ValueError otherwise."""
    if not isinstance(text, str):
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    host, _, port = text.rpartition(":")
    try:
        value = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise ValueError(f"port out of range in {text!r}")
    return host or "127.0.0.1", value


def param_table(raw: Any) -> Mapping[str, float]:
    """An ``autopilot_params`` table: parameter name -> finite number (read-only)."""
    if not isinstance(raw, Mapping):
        raise ValueError("expected a table of parameter name = number")
    out: dict[str, float] = {}
    for name, value in raw.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"bad parameter name {name!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"parameter {name} = {value!r}: expected a finite number")
        out[name] = float(value)
    return MappingProxyType(out)


@dataclass(frozen=True)
class SimSettings(Settings):
    scenario: str = setting("paper-truck", "the world: a built-in name (sim/worlds) or a .toml/.json world file")
    seed: int = setting(0, "seed of the world's random parts (forest, campus, orchard), the wind gusts and the lidar noise",
                        ge=0)
    density: float | None = setting(None, "forest density override; none: the world file's", unit="trees/m^2",
                                    ge=0)
    time_scale: float = setting(1.0, "simulated seconds per wall second (inf: as fast as possible)", gt=0)
    truth_hz: float = setting(20.0, "rate of the ground truth on sim/truth (simulation time)", unit="Hz", gt=0,
                              le=1000)
    goal_radius: float = setting(1.0, "sim/events says goal_reached when the vehicle is this close to the "
                                 "world's goal (horizontally)", unit="m", gt=0)
    autopilot: str = setting("emulated", "what flies the vehicle: the emulated autopilot (its `personality`) or "
                             "ArduCopter SITL with the simulator as its physics (`sitl`)", choices=AUTOPILOTS)
    personality: str = setting("arducopter", "the emulated autopilot", choices=PERSONALITIES)
    sitl: str = setting("", "autopilot = \"ardupilot-sitl\": the ArduCopter SITL binary (`./waf configure --board "
                        "sitl && ./waf copter` in an ArduPilot tree builds build/sitl/bin/arducopter)",
                        doc_default="none")
    sitl_defaults: tuple[str, ...] = setting((), "parameter files SITL loads before sim/ardupilot/zenav-quad.parm; "
                                             "empty: the copter.parm beside the binary or in its ArduPilot tree "
                                             "(Tools/autotest/default_params)")
    sitl_speedup: float = setting(1.0, "SITL's --speedup: simulated seconds per wall second it paces the "
                                  "lockstep physics to (`time_scale` is the emulated autopilot's)", gt=0, le=100)
    sitl_rate_hz: float = setting(800.0, "physics frames per simulated second (SITL's SIM_RATE_HZ; one "
                                  "pybullet step each); at least 1.8 x ArduCopter's 400 Hz loop, or its gyro-rate "
                                  "pre-arm check refuses to arm", unit="Hz", ge=50, le=2000)
    sitl_instance: int | None = setting(None, "SITL's -I N (its ports shift by 10 N); unset: the first N whose "
                                        "ports are free", ge=0, lt=100, doc_default="the first free one")
    sitl_nice: int = setting(-10, "nice value of the lockstep physics and SITL (the vehicle's physics and "
                             "autopilot, which in flight share no CPU with the navigation stack): they go first "
                             "when the machine is busy; below 0 needs root or CAP_SYS_NICE, without it they keep "
                             "the default (said in the log)", ge=-20, le=19)
    mavlink_target: tuple[str, int] = setting(("127.0.0.1", 14550), "HOST:PORT the emulated autopilot sends "
                                              "MAVLink to (SITL udpclient); fc_bridge listens with udpin:HOST:PORT",
                                              parse=host_port, doc_default='"127.0.0.1:14550"')
    mavlink_bind: tuple[str, int] = setting(("127.0.0.1", 0), "HOST:PORT of the autopilot's own UDP socket "
                                            "(port 0: any free port)", parse=host_port, doc_default='"127.0.0.1:0"')
    signing_key: str = setting("", "file of the MAVLink 2 signing key (32 bytes, 64 hex digits or a passphrase); "
                               "signing is then required; empty: no signing")
    ekf_ready_s: float = setting(8.0, "the emulated autopilot refuses to arm (an Arm: STATUSTEXT) for this long "
                                 "after start", unit="s", ge=0)
    autopilot_params: Mapping[str, float] | None = setting(
        None, "autopilot parameters (a table NAME = number) loaded over the personality's defaults, like the "
        "param file of a real Pixhawk; unknown names are refused (SITL: passed on, loaded last); absent: the "
        "values docs/autopilots.md recommends", parse=param_table,
        doc_default="{GUID_TIMEOUT = 1.0} (arducopter), {} (px4)")
    rplidar: bool = setting(True, "serve the emulated RPLidar on a pty (what the lidar service's source = "
                            "\"sim\" reads)")
    rplidar_device: str = setting("", "symlink to the RPLidar pty; empty: where the lidar service's source = "
                                  "\"sim\" looks", doc_default="/tmp/zenav-<vehicle>-rplidar")

    def params(self) -> dict[str, float]:
        """The parameter table the autopilot boots with: ``autopilot_params``, or the
        recommended values of the personality."""
        table = self.autopilot_params if self.autopilot_params is not None else RECOMMENDED_PARAMS[self.personality]
        return dict(table)
