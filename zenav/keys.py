"""Every zenav key expression: ``zenav/<vehicle>/<area>/<name>``.

No other file spells a key string: services build keys with :class:`Keys`, and
:data:`TABLE` (also rendered into docs/architecture.md) says what travels on each key, who
publishes it, on which host, and whether it is control or bulk traffic (the two go
on separate links between the hosts, see docs/architecture.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from zenav import DEFAULT_VEHICLE
from zenav import messages as m

ROOT = "zenav"
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class KeyNameError(ValueError):
    """A vehicle/service name or key that zenav does not accept."""


def check_name(name: str, what: str = "name") -> str:
    """Vehicle and service names: letters, digits, ``_`` and ``-`` (no key-expression syntax)."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise KeyNameError(f"invalid {what} {name!r}: use 1-64 of [A-Za-z0-9_-]")
    return name


@dataclass(frozen=True)
class KeyInfo:
    suffix: str                 # "<area>/<name>", ``*`` for a service name
    types: tuple[type[m.Message], ...]
    kind: str                   # "pub", "queryable", "liveliness+pub"
    producer: str
    host: str                   # "onboard", "ground", "sim"
    traffic: str                # "control" or "bulk"
    doc: str


TABLE: tuple[KeyInfo, ...] = (
    KeyInfo("lidar/scan", (m.Scan,), "pub", "lidar", "onboard", "bulk",
            "lidar revolution: angles, ranges (sensor frame)"),
    KeyInfo("fc/state", (m.VehicleState,), "pub", "fc_bridge", "onboard", "control",
            "armed, mode, ENU position/velocity/yaw, battery, links, >= 10 Hz"),
    KeyInfo("fc/command", (m.Command, m.CommandReply), "queryable", "fc_bridge", "onboard", "control",
            "arm, disarm, takeoff, land, hold, goto; replies success or reason"),
    KeyInfo("local/setpoint", (m.Setpoint,), "pub", "local_planner", "onboard", "control",
            "ENU velocity + yaw rate with a time-to-live"),
    KeyInfo("local/progress", (m.Progress,), "pub", "local_planner", "onboard", "control",
            "mode and seconds without progress along the path, 2 Hz: the global planner replans out of a trap"),
    KeyInfo("local/histogram", (m.Histogram,), "pub", "local_planner", "onboard", "bulk",
            "VFH polar histogram, blocked sectors, chosen direction"),
    KeyInfo("local/target", (m.LocalTarget,), "pub", "fc_bridge", "onboard", "control",
            "the operator's goto, flown by the local planner with avoidance; inactive: back to the path"),
    KeyInfo("slam/pose", (m.Pose,), "pub", "mapper", "ground", "control",
            "SLAM pose estimate per scan"),
    KeyInfo("slam/correction", (m.SlamCorrection,), "pub", "mapper", "ground", "control",
            "a loop closure moved the map: how far, where, the corrected keyframes"),
    KeyInfo("map/grid", (m.GridDelta, m.MapTiles), "pub+queryable", "mapper", "ground", "bulk",
            "changed tiles of the sparse map; the whole map as tiles, in parts, on query"),
    KeyInfo("mission/goal", (m.Goal,), "pub", "ground_station", "ground", "control",
            "operator goal (ENU)"),
    KeyInfo("path/global", (m.Path,), "pub", "global_planner", "ground", "control",
            "global path with sequence number"),
    KeyInfo("path/status", (m.PlanStatus,), "pub", "global_planner", "ground", "control",
            "planning result for a goal: ok, refused (with reason), failed"),
    KeyInfo("health/*", (m.Health,), "liveliness+pub", "every service", "both", "control",
            "liveliness token + 1 Hz heartbeat with counters"),
    KeyInfo("sim/truth", (m.SimTruth,), "pub", "sim", "sim", "control",
            "ground-truth vehicle state (sim only)"),
    KeyInfo("sim/events", (m.SimEvent,), "pub", "sim", "sim", "control",
            "collisions, pop-up obstacles, milestones (sim only)"),
)
_BY_SUFFIX = {k.suffix: k for k in TABLE}


class Keys:
    """Key expressions of one vehicle."""

    def __init__(self, vehicle: str = DEFAULT_VEHICLE):
        self.vehicle = check_name(vehicle, "vehicle name")
        self.prefix = f"{ROOT}/{self.vehicle}"

    def _k(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    # One property per entry of TABLE.
    @property
    def scan(self) -> str: return self._k("lidar/scan")
    @property
    def fc_state(self) -> str: return self._k("fc/state")
    @property
    def fc_command(self) -> str: return self._k("fc/command")
    @property
    def setpoint(self) -> str: return self._k("local/setpoint")
    @property
    def progress(self) -> str: return self._k("local/progress")
    @property
    def histogram(self) -> str: return self._k("local/histogram")
    @property
    def local_target(self) -> str: return self._k("local/target")
    @property
    def slam_pose(self) -> str: return self._k("slam/pose")
    @property
    def slam_correction(self) -> str: return self._k("slam/correction")
    @property
    def map_grid(self) -> str: return self._k("map/grid")
    @property
    def goal(self) -> str: return self._k("mission/goal")
    @property
    def path(self) -> str: return self._k("path/global")
    @property
    def path_status(self) -> str: return self._k("path/status")
    @property
    def sim_truth(self) -> str: return self._k("sim/truth")
    @property
    def sim_events(self) -> str: return self._k("sim/events")

    @staticmethod
    def area_name(key: str) -> str:
        """``zenav/uav1/fc/state`` -> ``fc/state``: how counters and reports name a key."""
        return "/".join(key.split("/")[-2:])

    def health(self, service: str) -> str:
        return self._k(f"health/{check_name(service, 'service name')}")

    @property
    def health_all(self) -> str:
        return self._k("health/*")

    @property
    def everything(self) -> str:
        return self._k("**")

    def expand(self, key: str) -> str:
        """``fc/state`` -> ``zenav/<vehicle>/fc/state``; a full key is returned as it is."""
        return key if key.startswith(ROOT + "/") else self._k(key.strip("/"))


def all_vehicles_health() -> str:
    """Liveliness key expression of every service of every vehicle."""
    return f"{ROOT}/*/health/*"


def all_vehicles(suffix: str) -> str:
    return f"{ROOT}/*/{suffix}"


def parse(key: str) -> tuple[str, str, str]:
    """``zenav/uav1/fc/state`` -> ``("uav1", "fc", "state")``."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        raise KeyNameError(f"{key!r} is not a zenav key (zenav/<vehicle>/<area>/<name>)")
    return parts[1], parts[2], parts[3]


def info(key: str) -> KeyInfo:
    """What travels on a concrete key."""
    _, area, name = parse(key)
    found = _BY_SUFFIX.get(f"{area}/{name}") or _BY_SUFFIX.get(f"{area}/*")
    if found is None:
        raise KeyNameError(f"{key!r}: no zenav key {area}/{name}")
    return found


def markdown_table(consumers: dict[str, list[str]] | None = None) -> str:
    """The key-expression table of docs/architecture.md; ``consumers`` (suffix -> services, from
    the services' declared interfaces: :func:`zenav.interface.consumers`) adds its column."""
    head = "| key (`zenav/<vehicle>/...`) | message | kind | producer | host | traffic |"
    rows = [head + (" consumers |" if consumers is not None else "") + " content |",
            "|---|---|---|---|---|---|" + ("---|" if consumers is not None else "") + "---|"]
    for k in TABLE:
        types = ", ".join(t.__name__ for t in k.types)
        cons = f" {', '.join(consumers.get(k.suffix, [])) or '-'} |" if consumers is not None else ""
        rows.append(f"| `{k.suffix}` | {types} | {k.kind} | {k.producer} | {k.host} | {k.traffic} |{cons} {k.doc} |")
    return "\n".join(rows)
