"""The page <-> ground-station WebSocket protocol (pure core: JSON in, typed requests out).

Page -> server (one JSON object per text frame, at most :data:`MAX_FRAME` bytes)::

    {"op": "select",  "vehicle": "uav1"}
    {"op": "goal",    "id": 7, "x": 3.5, "y": -1.0, "z": 1.8}          # z optional
    {"op": "command", "id": 8, "action": "takeoff", "altitude": 2.0}    # arm|takeoff|land|hold
    {"op": "map_full"}                                                  # page lost a delta
    {"op": "ping", "id": 9}

Every request is validated like any other input: unknown ops or fields, wrong types,
non-finite or out-of-range numbers, bad vehicle names raise :class:`ProtocolError` with a
readable reason, which the server sends back as ``{"t": "reply", "id": .., "ok": false,
"error": reason}`` (``id`` echoed when it could be read).

Server -> page: ``{"t": <kind>, "vehicle": <name>, ...}``; see :mod:`zenav.services.ground_station.view`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from zenav import keys as zkeys
from zenav import messages as m

MAX_FRAME = 4096
PAGE_ACTIONS = ("arm", "takeoff", "land", "hold", "resume")
GOAL_LIMIT_M = 1e4
TAKEOFF_ALT_M = (0.3, 120.0)
GOAL_Z_M = (0.2, 120.0)


class ProtocolError(ValueError):
    """A page request the server refuses; ``str(err)`` is sent back to the page."""

    def __init__(self, reason: str, req_id: int | None = None):
        super().__init__(reason)
        self.req_id = req_id


@dataclass(frozen=True)
class Select:
    vehicle: str


@dataclass(frozen=True)
class GoalReq:
    id: int
    x: float
    y: float
    z: float | None


@dataclass(frozen=True)
class CommandReq:
    id: int
    action: str
    altitude: float | None


@dataclass(frozen=True)
class MapFull:
    pass


@dataclass(frozen=True)
class Ping:
    id: int


Request = Select | GoalReq | CommandReq | MapFull | Ping

_FIELDS: dict[str, tuple[set[str], set[str]]] = {      # op -> (required, optional)
    "select": ({"vehicle"}, set()),
    "goal": ({"id", "x", "y"}, {"z"}),
    "command": ({"id", "action"}, {"altitude"}),
    "map_full": (set(), set()),
    "ping": ({"id"}, set()),
}


def _number(d: dict, name: str, lo: float, hi: float, rid: int | None) -> float:
    v = d.get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"{name} must be a number", rid)
    v = float(v)
    if not math.isfinite(v):
        raise ProtocolError(f"{name} is not finite", rid)
    if not lo <= v <= hi:
        raise ProtocolError(f"{name} = {v:g} is outside [{lo:g}, {hi:g}]", rid)
    return v


def _req_id(d: dict) -> int | None:
    v = d.get("id")
    if isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**53:
        return v
    return None


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number zenav accepts")


def parse_request(text: str | bytes) -> Request:
    """Decode and validate one frame from the page."""
    if isinstance(text, (bytes, bytearray)):
        raise ProtocolError("binary frames are not accepted; send JSON text")
    if not isinstance(text, str):
        raise ProtocolError("frame is not text")
    if len(text) > MAX_FRAME:
        raise ProtocolError(f"frame of {len(text)} bytes exceeds {MAX_FRAME}")
    try:
        d = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"not JSON ({exc})") from None
    if not isinstance(d, dict):
        raise ProtocolError("a request is a JSON object")
    rid = _req_id(d)
    op = d.get("op")
    if not isinstance(op, str) or op not in _FIELDS:
        raise ProtocolError(f"unknown op {op!r}; known: {', '.join(_FIELDS)}", rid)
    required, optional = _FIELDS[op]
    got = set(d) - {"op"}
    if missing := required - got:
        raise ProtocolError(f"{op}: missing {', '.join(sorted(missing))}", rid)
    if extra := got - required - optional:
        raise ProtocolError(f"{op}: unknown field(s) {', '.join(sorted(map(str, extra)))}", rid)
    if "id" in required and rid is None:
        raise ProtocolError(f"{op}: id must be a non-negative integer")
    if op == "select":
        v = d["vehicle"]
        try:
            return Select(zkeys.check_name(v, "vehicle name"))
        except zkeys.KeyNameError as exc:
            raise ProtocolError(str(exc), rid) from None
    if op == "goal":
        z = None if d.get("z") is None else _number(d, "z", *GOAL_Z_M, rid)
        return GoalReq(rid, _number(d, "x", -GOAL_LIMIT_M, GOAL_LIMIT_M, rid),
                       _number(d, "y", -GOAL_LIMIT_M, GOAL_LIMIT_M, rid), z)  # type: ignore[arg-type]
    if op == "command":
        a = d["action"]
        if not isinstance(a, str) or a not in PAGE_ACTIONS:
            raise ProtocolError(f"action {a!r} is not one of {', '.join(PAGE_ACTIONS)}", rid)
        alt = None if d.get("altitude") is None else _number(d, "altitude", *TAKEOFF_ALT_M, rid)
        if a == "takeoff" and alt is None:
            raise ProtocolError("takeoff needs an altitude", rid)
        if a != "takeoff" and alt is not None:
            raise ProtocolError(f"{a} takes no altitude", rid)
        return CommandReq(rid, a, alt)  # type: ignore[arg-type]
    if op == "map_full":
        return MapFull()
    return Ping(rid)  # type: ignore[arg-type]


def to_goal(req: GoalReq, goal_id: int, default_z: float) -> m.Goal:
    return m.Goal(goal_id=goal_id, x=req.x, y=req.y, z=default_z if req.z is None else req.z,
                  source="ground_station")


def to_command(req: CommandReq, timeout_s: float) -> m.Command:
    return m.Command(action=req.action, altitude=req.altitude, timeout_s=timeout_s)


def reply(req_id: int | None, ok: bool, **extra: Any) -> dict[str, Any]:
    return {"t": "reply", "id": req_id, "ok": ok, **extra}


def dumps(event: dict[str, Any]) -> str:
    """Server -> page frame (NaN never reaches the page)."""
    return json.dumps(event, allow_nan=False, separators=(",", ":"))
