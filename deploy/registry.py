"""What `zenav run NAME` and `zenav bench NAME` can start, and where the code lives.

Modules are imported lazily so that `zenav status` does not pay for pybullet or numba, and
so that a service whose shell has not landed yet is reported as missing (with the issue that
brings it) instead of breaking the command."""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Entry:
    module: str
    attr: str
    issue: int
    doc: str
    settings: str = ""     # a service's settings dataclass, "module:Class" (docs/configuration.md)


SERVICES: dict[str, Entry] = {
    "lidar": Entry("zenav.services.lidar.service", "LidarService", 5, "RPLidar / sim / replay -> lidar/scan",
                   "zenav.services.lidar.settings:LidarSettings"),
    "fc_bridge": Entry("zenav.services.fc_bridge.service", "FcBridgeService", 4, "MAVLink bridge to the autopilot",
                       "zenav.services.fc_bridge.settings:FcBridgeSettings"),
    "local_planner": Entry("zenav.services.local_planner.service", "LocalPlannerService", 6,
                           "VFH + path follower -> setpoints",
                           "zenav.services.local_planner.settings:LocalPlannerSettings"),
    "mapper": Entry("zenav.services.mapper.service", "MapperService", 8, "Hector-style SLAM -> slam/pose, map/grid",
                    "zenav.services.mapper.settings:MapperSettings"),
    "global_planner": Entry("zenav.services.global_planner.service", "GlobalPlannerService", 7,
                            "RRT*-Smart family -> path/global",
                            "zenav.services.global_planner.settings:PlannerSettings"),
    "sim": Entry("zenav.sim.service", "SimService", 3, "pybullet vehicle, lidar, emulated autopilot",
                 "zenav.sim.settings:SimSettings"),
    "ground_station": Entry("zenav.services.ground_station.service", "GroundStationService", 11, "web page for the operator",
                            "zenav.services.ground_station.settings:GroundStationSettings"),
    "recorder": Entry("zenav.services.recorder.service", "RecorderService", 11, "records every key to MCAP",
                      "zenav.services.recorder.settings:RecorderSettings"),
    "foxglove": Entry("zenav.services.foxglove.service", "FoxgloveService", 24,
                      "every vehicle live in Foxglove (WebSocket protocol)",
                      "zenav.services.foxglove.settings:FoxgloveSettings"),
}

BENCHES: dict[str, Entry] = {
    "vfh": Entry("zenav.services.local_planner.bench", "main", 6, "VFH decision time at 360/720/1600 beams"),
    "planners": Entry("zenav.services.global_planner.bench", "main", 7, "the seed's Table 1 protocol + OMPL"),
    "slam": Entry("zenav.services.mapper.bench", "main", 8, "SLAM scans/s and relations error on CARMEN logs"),
    "maplink": Entry("zenav.services.mapper.bench_link", "main", 8, "map bytes/s on the link, mapper memory, over a long flight"),
    "lidar": Entry("zenav.services.lidar.bench", "main", 5, "CPU time per 1600-beam revolution"),
    "sim": Entry("zenav.sim.bench", "main", 3, "simulator real-time factor with the lidar at 10 Hz"),
    "fc_bridge": Entry("zenav.services.fc_bridge.bench", "main", 4, "setpoint stream period, TTL brake latency, command times"),
    "missions": Entry("zenav.deploy.bench_missions", "main", 12, "the sim mission over random worlds"),
    "chaos": Entry("zenav.deploy.bench_chaos", "main", 25, "every chaos scenario N times: delays and samples missing as statistics"),
    "sitl": Entry("zenav.deploy.bench_sitl", "main", 23, "a mission on ArduCopter SITL in real time and at --speedup: the wall-time ratio"),
    "recorder": Entry("zenav.services.recorder.bench", "main", 11, "MCAP write/read throughput, replay lateness"),
}


class Missing(RuntimeError):
    pass


def available(entry: Entry) -> bool:
    try:
        return importlib.util.find_spec(entry.module) is not None
    except ModuleNotFoundError:      # the parent package itself is missing
        return False


def load(table: dict[str, Entry], name: str) -> Any:
    if name not in table:
        raise Missing(f"unknown name {name!r}; known: {', '.join(sorted(table))}")
    e = table[name]
    if not available(e):
        raise Missing(f"{name} is not implemented yet (module {e.module}, issue {e.issue})")
    return getattr(importlib.import_module(e.module), e.attr)
