"""zenav messages as Foxglove shows them: the one converter the live server
(``zenav foxglove``, services/foxglove) and the MCAP exporter (``zenav export --foxglove``,
:mod:`zenav.recording.foxglove`) share.

Pure core: a zenav message and its key in, Foxglove schema objects (the ``foxglove-sdk``
package's ``foxglove.messages``, which it encodes as protobuf) or JSON dicts out, each an
:class:`Out` with its topic and log time.  Nothing of Zenoh, nothing of the WebSocket:
:class:`Channels` logs the outputs to whatever sinks a ``foxglove.Context`` has (a WebSocket
server, an MCAP writer).

Channels (``<v>`` is the vehicle name: every vehicle under its own prefix)
-------------------------------------------------------------------------
==========================  ==========================  ==========================================
topic                       schema                      from
==========================  ==========================  ==========================================
``/<v>/scan``               ``foxglove.LaserScan``      ``lidar/scan`` (frame ``<v>/lidar``)
``/<v>/tf``                 ``foxglove.FrameTransforms`` ``fc/state``: world, map, base_link, lidar
``/<v>/vehicle``            ``foxglove.SceneUpdate``    ``fc/state``: the airframe and its label
``/<v>/trajectory``         ``foxglove.SceneUpdate``    ``fc/state``: the positions flown, a line
``/<v>/fc/state``           JSON ``zenav.vehicle_state`` ``fc/state`` and ``derived`` speeds, altitude
``/<v>/link``               JSON ``zenav.link``         ``fc/state``'s link states, and as levels
``/<v>/map``                ``foxglove.Grid``           ``map/grid`` (deltas, or the full map)
``/<v>/slam/pose``          ``foxglove.PoseInFrame``    ``slam/pose``
``/<v>/path``               ``foxglove.SceneUpdate``    ``path/global``: a line at the path's z
``/<v>/setpoint``           ``foxglove.SceneUpdate``    ``local/setpoint``: velocity arrow
``/<v>/local/setpoint``     JSON ``zenav.setpoint``     ``local/setpoint`` (for plots)
``/<v>/histogram``          ``foxglove.SceneUpdate``    ``local/histogram``: VFH sectors around
``/<v>/goal``               ``foxglove.SceneUpdate``    ``mission/goal``: a sphere (and JSON below)
``/<v>/health/<service>``   JSON ``zenav.health``       ``health/<service>``
``/<v>/<area>/<name>``      JSON ``zenav.<type>``       every other key (path/status, sim/truth...)
==========================  ==========================  ==========================================

Time: every output's log time and its schema ``timestamp`` are the zenav message's own
``stamp`` (ns), so scrubbing a recording matches the flight; a message without a stamp (0)
takes the log time it arrived with.  Throttled outputs (the map, the trajectory, the airframe)
carry the stamp of the newest message they show.

Frames (ENU, metres, as zenav's; Foxglove's are right-handed, x forward / z up as well)
  * ``world``: one root for every vehicle; ``world -> <v>/map`` is the identity (zenav does
    not know where one vehicle's EKF origin lies from another's).
  * ``<v>/map``: the vehicle's ENU world frame (x east, y north, z up), where the map, the
    path, the trajectory and ``slam/pose`` are drawn.
  * ``<v>/base_link``: the airframe, x forward, y left, z up (FLU): ``fc/state``'s position and
    attitude.  MAVLink's roll (right side down +) is FLU's roll; its pitch (nose up +) is FLU's
    negative pitch; the yaw is already ENU (counter-clockwise from east).
  * ``<v>/lidar`` (the scan's ``frame``): at base_link's origin; level (base_link without its
    roll and pitch, as hector_mapping's base_stabilized) when the lidar levels its scans (its
    ``level`` setting, on by default), else base_link itself (``scans_levelled=False``).

Scans: Foxglove's LaserScan has equally spaced beams from ``start_angle`` to ``end_angle``
(the first and last beam's bearing).  Evenly spaced zenav angles go as they are; others (an
RPLidar's revolution) are binned onto ``n`` evenly spaced bearings from the smallest to the
largest angle, each bin keeping its nearest return (an obstacle is never thinned away, the
angle error is at most half a step); an empty bin is NaN.  A no-return (+inf, REP 117) stays
+inf, and a finite range outside ``[range_min, range_max]`` (or 0) is not a return either:
+inf.

Grid encoding: the map's int8 cells (-1 unknown, 0..100 occupancy percent) travel as two
``uint8`` fields per cell (``cell_stride`` 2, rows from the south like zenav's):

* ``occupancy``: 0..100 as it is, 255 unknown (costmap_2d's NO_INFORMATION), lossless;
* ``shade``: the ROS ``map_server`` image convention, for display: ``254 - round(2.54 *
  occupancy)`` (free white, occupied black), 205 unknown (light grey).  The shipped layout
  colours the grid by ``shade`` with a black-to-white gradient over 0..254.

A map larger than ``map_max_cells`` is coarsened by the smallest whole factor that fits
(occupied wins over free, free over unknown, :meth:`zenav.occupancy.MapCopy.window`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import layouts as fl
from foxglove import messages as fm

from zenav import keys as zkeys
from zenav import messages as m
from zenav.occupancy import MapCopy

ROOT_FRAME = "world"
#: defaults the live service's settings take as theirs (services/foxglove/settings.py)
MAP_PERIOD_S = 1.0
MAP_MAX_CELLS = 4_000_000
TRAJECTORY_PERIOD_S = 1.0
BODY_PERIOD_S = 1.0
MAX_VEHICLES = 16
TRAJECTORY_STEP_M = 0.05
"""A position is added to the trajectory once it is this far from the last one."""
TRAJECTORY_MAX_POINTS = 20000
"""Beyond this the trajectory is thinned to every other point."""

UNKNOWN_OCCUPANCY = 255
UNKNOWN_SHADE = 205
LINK_LEVEL = {"up": 1.0, "unknown": 0.5, "lost": 0.0}
JSON = "json"
#: the Foxglove schemas the converter writes (``foxglove.<Name>``: ``foxglove.channels.<Name>Channel``)
FOXGLOVE_SCHEMAS = ("LaserScan", "Grid", "SceneUpdate", "FrameTransforms", "PoseInFrame")


# ----------------------------------------------------------------------------- outputs

@dataclass(frozen=True)
class Out:
    """One message for Foxglove: its topic, schema name, the message (a ``foxglove.messages``
    object, or a dict for a JSON channel, whose JSON Schema ``json_schema`` then is) and its
    log time (ns).  A ``latched`` output (the map, the path, the goal, the airframe, the
    trajectory, the plan status) holds until the next one: a live server sends the last one
    again to a client that subscribes after it went out (:meth:`Channels.resend`)."""

    topic: str
    schema: str
    message: Any
    log_time_ns: int
    json_schema: dict[str, Any] | None = None
    latched: bool = False        # state, not a stream: sent again to a client that subscribes later


def topic(vehicle: str, name: str) -> str:
    """``/<vehicle>/<name>``: every vehicle under its own prefix."""
    return f"/{vehicle}/{name}"


def frame(vehicle: str, name: str) -> str:
    """``<vehicle>/<name>``: frame ids carry the vehicle too."""
    return f"{vehicle}/{name}"


def stamp_ns(stamp: float, fallback_ns: int | None = None) -> int:
    """A message's ``stamp`` (s) as ns; the fallback (its arrival) for a stamp of 0."""
    if stamp > 0:      # whole seconds apart: a double times 1e9 would be off by up to 128 ns
        sec = math.floor(stamp)
        return sec * 1_000_000_000 + int(round((stamp - sec) * 1e9))
    return int(fallback_ns) if fallback_ns is not None else 0


def timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(int(ns) // 1_000_000_000, int(ns) % 1_000_000_000)


# ----------------------------------------------------------------------------- geometry

Quat = tuple[float, float, float, float]        # x, y, z, w


def quat_mul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_axis(axis: int, angle: float) -> Quat:
    """A rotation by ``angle`` (rad, right-handed) about x (0), y (1) or z (2)."""
    s, c = math.sin(angle / 2), math.cos(angle / 2)
    v = [0.0, 0.0, 0.0]
    v[axis] = s
    return (v[0], v[1], v[2], c)


def quat_rotate(q: Quat, v: Sequence[float]) -> tuple[float, float, float]:
    """``v`` rotated by ``q`` (tests and the setpoint arrow)."""
    x, y, z, w = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def attitude(yaw: float, pitch: float, roll: float) -> Quat:
    """The airframe's orientation in ENU from zenav's angles (ENU yaw; MAVLink roll, right
    side down +, and pitch, nose up +): ``Rz(yaw) Ry(-pitch) Rx(roll)`` in FLU."""
    return quat_mul(quat_mul(quat_axis(2, yaw), quat_axis(1, -pitch)), quat_axis(0, roll))


def level_from_body(pitch: float, roll: float) -> Quat:
    """base_link -> the level frame at its origin (base_link without roll and pitch)."""
    return quat_mul(quat_axis(0, -roll), quat_axis(1, pitch))


def heading_quat(v: Sequence[float]) -> Quat:
    """The rotation that turns +x onto the direction of ``v`` (identity for a zero vector)."""
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if n < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)
    yaw = math.atan2(v[1], v[0])
    pitch_up = math.asin(max(-1.0, min(1.0, v[2] / n)))
    return quat_mul(quat_axis(2, yaw), quat_axis(1, -pitch_up))


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, q: Quat = (0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)),
                   orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


ORANGE, BLUE, GREEN, RED = _color(1.0, 0.55, 0.0), _color(0.15, 0.45, 1.0), _color(0.2, 0.8, 0.3), _color(0.9, 0.15, 0.1)
GREY, PURPLE, WHITE = _color(0.6, 0.6, 0.6, 0.8), _color(0.6, 0.2, 0.8), _color(1.0, 1.0, 1.0)
MODE_COLORS = {"follow": GREEN, "avoid": ORANGE, "hold": BLUE, "brake": RED, "land": PURPLE, "idle": GREY}


# ----------------------------------------------------------------------------- scans

def uniform_beams(angles: np.ndarray, ranges: np.ndarray, intensities: np.ndarray | None = None,
                  range_min: float = 0.0, range_max: float = math.inf
                  ) -> tuple[float, float, np.ndarray, np.ndarray | None]:
    """``(start_angle, end_angle, ranges, intensities)`` of equally spaced beams (see the
    module docstring: evenly spaced angles as they are, others binned; non-returns +inf)."""
    a = np.asarray(angles, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64).copy()
    inten = None if intensities is None else np.asarray(intensities, dtype=np.float64)
    r[~np.isfinite(r) | (r <= 0.0) | (r < range_min) | (r > range_max)] = math.inf
    n = len(a)
    if n == 0:
        return 0.0, 0.0, r, inten
    if n == 1:
        return float(a[0]), float(a[0]), r, inten
    step = (a[-1] - a[0]) / (n - 1)
    if step != 0.0 and np.all(np.abs(np.diff(a) - step) <= 1e-5 + 1e-3 * abs(step)):
        return float(a[0]), float(a[-1]), r, inten
    lo, hi = float(a.min()), float(a.max())
    if hi - lo < 1e-12:                          # every beam at one bearing: the nearest
        i = int(np.argmin(r))
        return lo, lo, r[i:i + 1], None if inten is None else inten[i:i + 1]
    step = (hi - lo) / (n - 1)
    idx = np.clip(np.rint((a - lo) / step).astype(np.int64), 0, n - 1)
    out = np.full(n, np.nan)
    np.fmin.at(out, idx, r)                      # fmin: NaN (an empty bin) loses to anything
    out_i = None
    if inten is not None:
        out_i = np.zeros(n)
        won = r == out[idx]
        out_i[idx[won]] = inten[won]
    return lo, hi, out, out_i


def laser_scan(scan: m.Scan, vehicle: str, ns: int) -> fm.LaserScan:
    start, end, r, inten = uniform_beams(scan.angles, scan.ranges, scan.intensities,
                                         scan.range_min, scan.range_max)
    return fm.LaserScan(timestamp=timestamp(ns), frame_id=frame(vehicle, scan.frame), pose=_pose(),
                        start_angle=start, end_angle=end, ranges=r.tolist(),
                        intensities=[] if inten is None else inten.tolist())


# ----------------------------------------------------------------------------- the map

def encode_cells(cells: np.ndarray) -> bytes:
    """int8 occupancy ``[row, col]`` (-1 unknown, 0..100) -> the Grid's bytes: per cell
    ``occupancy`` then ``shade`` (module docstring), row-major, row 0 first."""
    c = np.asarray(cells, dtype=np.int16)
    out = np.empty(c.shape + (2,), dtype=np.uint8)
    unknown = c < 0
    out[..., 0] = np.where(unknown, UNKNOWN_OCCUPANCY, c)
    out[..., 1] = np.where(unknown, UNKNOWN_SHADE, 254 - np.rint(c * 2.54).astype(np.int16))
    return out.tobytes()


def grid_of(copy: MapCopy, vehicle: str, ns: int, max_cells: int = MAP_MAX_CELLS) -> fm.Grid | None:
    """The whole map copy as one ``foxglove.Grid`` in ``<v>/map`` (coarsened to at most
    ``max_cells``); None before a map."""
    ext = copy.extent() if copy.ready else None
    if ext is None:
        return None
    res = copy.resolution
    x0, x1, y0, y1 = ext
    n = (x1 - x0) * (y1 - y0) / (res * res)
    k = max(1, math.ceil(math.sqrt(n / max_cells) - 1e-9))
    if k == 1:
        cells, origin = copy.cells, copy.origin
    else:
        cells, origin = copy.window(x0, y0, x1, y1, resolution=k * res)
    assert cells is not None
    h, w = cells.shape
    return fm.Grid(timestamp=timestamp(ns), frame_id=frame(vehicle, "map"), pose=_pose(origin[0], origin[1]),
                   column_count=int(w), cell_size=fm.Vector2(x=k * res, y=k * res),
                   row_stride=2 * int(w), cell_stride=2,
                   fields=[fm.PackedElementField(name="occupancy", offset=0, type=fm.PackedElementFieldNumericType.Uint8),
                           fm.PackedElementField(name="shade", offset=1, type=fm.PackedElementFieldNumericType.Uint8)],
                   data=encode_cells(cells))


# ----------------------------------------------------------------------------- scene entities

def _scene(ns: int, vehicle: str, frame_name: str, entity_id: str, *, frame_locked: bool = False,
           **primitives: Any) -> fm.SceneUpdate:
    return fm.SceneUpdate(entities=[fm.SceneEntity(
        timestamp=timestamp(ns), frame_id=frame(vehicle, frame_name), id=entity_id,
        frame_locked=frame_locked, metadata=[fm.KeyValuePair(key="vehicle", value=vehicle)], **primitives)])


def _points(xyz: Iterable[Sequence[float]]) -> list[fm.Point3]:
    return [fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in xyz]


def path_scene(path: m.Path, vehicle: str, ns: int) -> fm.SceneUpdate:
    pts = [(p[0], p[1], path.z) for p in np.asarray(path.points)]
    return _scene(ns, vehicle, "map", "path", lines=[fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.06, points=_points(pts),
        color=ORANGE)], spheres=[fm.SpherePrimitive(pose=_pose(*pts[-1]), size=fm.Vector3(x=0.25, y=0.25, z=0.25),
                                                    color=ORANGE)])


def trajectory_scene(points: Sequence[tuple[float, float, float]], vehicle: str, ns: int) -> fm.SceneUpdate:
    return _scene(ns, vehicle, "map", "trajectory", lines=[fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.04, points=_points(points), color=BLUE)])


def body_scene(state: m.VehicleState, vehicle: str, ns: int) -> fm.SceneUpdate:
    label = f"{vehicle} {state.mode}{' armed' if state.armed else ''}"
    return _scene(ns, vehicle, "base_link", "vehicle", frame_locked=True,
                  cubes=[fm.CubePrimitive(pose=_pose(), size=fm.Vector3(x=0.45, y=0.45, z=0.12),
                                          color=_color(0.2, 0.2, 0.25, 0.9))],
                  arrows=[fm.ArrowPrimitive(pose=_pose(), shaft_length=0.45, shaft_diameter=0.05,
                                            head_length=0.15, head_diameter=0.12, color=RED)],
                  texts=[fm.TextPrimitive(pose=_pose(0.0, 0.0, 0.4), billboard=True, font_size=14.0,
                                          scale_invariant=True, color=WHITE, text=label)])


def setpoint_scene(sp: m.Setpoint, at: tuple[float, float, float], vehicle: str, ns: int) -> fm.SceneUpdate:
    """The commanded ENU velocity as an arrow from the vehicle (1 m per m/s), coloured by mode."""
    speed = math.sqrt(sum(v * v for v in sp.velocity))
    color = MODE_COLORS.get(sp.mode, GREY)
    if speed < 1e-3:
        return _scene(ns, vehicle, "map", "setpoint", spheres=[fm.SpherePrimitive(
            pose=_pose(*at), size=fm.Vector3(x=0.15, y=0.15, z=0.15), color=color)])
    return _scene(ns, vehicle, "map", "setpoint", arrows=[fm.ArrowPrimitive(
        pose=_pose(*at, q=heading_quat(sp.velocity)), shaft_length=speed, shaft_diameter=0.05,
        head_length=0.2, head_diameter=0.15, color=color)])


def histogram_scene(h: m.Histogram, at: tuple[float, float, float], vehicle: str, ns: int) -> fm.SceneUpdate:
    """The VFH polar histogram around the vehicle, in ENU: one spoke per sector (its middle
    bearing), 0.5 m plus up to 2.5 m for its magnitude relative to the high threshold (or the
    largest magnitude), red when blocked; the chosen direction green, the target blue."""
    mags = np.asarray(h.magnitudes, dtype=np.float64)
    scale = max(float(h.threshold_high), float(mags.max()) if mags.size else 0.0, 1e-9)
    ang = (np.arange(len(mags)) + 0.5) * h.alpha
    rad = 0.5 + 2.5 * np.minimum(mags / scale, 1.0)
    pts, cols = [], []
    for a, r, blocked in zip(ang, rad, np.asarray(h.blocked)):
        c = RED if blocked else GREY
        pts += [(0.3 * math.cos(a), 0.3 * math.sin(a), 0.0), (r * math.cos(a), r * math.sin(a), 0.0)]
        cols += [c, c]
    lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, pose=_pose(*at), thickness=0.03,
                              points=_points(pts), colors=cols)] if pts else []
    arrows = [fm.ArrowPrimitive(pose=_pose(*at, q=quat_axis(2, a)), shaft_length=2.0, shaft_diameter=0.04,
                                head_length=0.2, head_diameter=0.12, color=c)
              for a, c in ((h.chosen, GREEN), (h.target, BLUE)) if a is not None]
    return _scene(ns, vehicle, "map", "histogram", lines=lines, arrows=arrows)


def goal_scene(g: m.Goal, vehicle: str, ns: int) -> fm.SceneUpdate:
    return _scene(ns, vehicle, "map", "goal", spheres=[fm.SpherePrimitive(
        pose=_pose(g.x, g.y, g.z), size=fm.Vector3(x=0.4, y=0.4, z=0.4), color=PURPLE)])


# ----------------------------------------------------------------------------- transforms

def transforms(state: m.VehicleState, vehicle: str, ns: int, lidar_frame: str = "lidar",
               levelled: bool = True) -> fm.FrameTransforms:
    """``world -> <v>/map -> <v>/base_link -> <v>/<lidar>`` at this state (module docstring)."""
    t = timestamp(ns)
    ident = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    zero = fm.Vector3(x=0.0, y=0.0, z=0.0)
    q = attitude(state.yaw, state.pitch, state.roll)
    ql = level_from_body(state.pitch, state.roll) if levelled else (0.0, 0.0, 0.0, 1.0)
    x, y, z = state.position
    return fm.FrameTransforms(transforms=[
        fm.FrameTransform(timestamp=t, parent_frame_id=ROOT_FRAME, child_frame_id=frame(vehicle, "map"),
                          translation=zero, rotation=ident),
        fm.FrameTransform(timestamp=t, parent_frame_id=frame(vehicle, "map"), child_frame_id=frame(vehicle, "base_link"),
                          translation=fm.Vector3(x=x, y=y, z=z),
                          rotation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
        fm.FrameTransform(timestamp=t, parent_frame_id=frame(vehicle, "base_link"),
                          child_frame_id=frame(vehicle, lidar_frame), translation=zero,
                          rotation=fm.Quaternion(x=ql[0], y=ql[1], z=ql[2], w=ql[3]))])


def pose_in_frame(p: m.Pose, vehicle: str, ns: int) -> fm.PoseInFrame:
    return fm.PoseInFrame(timestamp=timestamp(ns), frame_id=frame(vehicle, "map"),
                          pose=_pose(p.x, p.y, 0.0, q=quat_axis(2, p.yaw)))


# ----------------------------------------------------------------------------- JSON channels

def _json_spec(s: m.Spec) -> dict[str, Any]:
    if isinstance(s, m.Float):
        return {"type": "number"}
    if isinstance(s, m.Bool):
        return {"type": "boolean"}
    if isinstance(s, m.Int):
        return {"type": "integer"}
    if isinstance(s, m.Str):
        return {"type": "string", **({"enum": list(s.choices)} if s.choices else {})}
    if isinstance(s, m.Vec):
        return {"type": "array", "items": _json_spec(s.item), "minItems": s.n, "maxItems": s.n}
    if isinstance(s, m.Array):
        out: dict[str, Any] = {"type": "number", **({"description": "null: +inf"} if s.posinf else {})}
        for _ in s.shape:
            out = {"type": "array", "items": out}
        return out
    if isinstance(s, m.Optional):                # null when absent: not in "required" (json_schema)
        return _json_spec(s.inner)
    if isinstance(s, m.StrIntMap):
        return {"type": "object", "properties": {}, "additionalProperties": {"type": "integer"}}
    return {"type": "array"}                     # Tiles: lists of (ix, iy, cells)


def json_schema(cls: type[m.Message], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON Schema of ``cls``'s :meth:`~zenav.messages.Message.to_jsonable` form (plus
    ``extra`` properties), titled ``zenav.<type>``: the JSON channel's schema name.

    Written for Foxglove's reader of JSON Schemas, which lists a channel's fields for its panels
    and refuses a schema whose every property does not name one "type" (a ``const`` alone, an
    ``anyOf``, a list of types): an optional field has its value's type and is not required,
    an array that may hold +inf holds numbers (+inf is null in JSON)."""
    props: dict[str, Any] = {"type": {"type": "string", "const": cls.TYPE},
                             "v": {"type": "integer", "const": cls.VERSION}}
    required = list(props)
    for f in dataclasses.fields(cls):
        spec = f.metadata["spec"]
        props[f.name] = _json_spec(spec)
        if not isinstance(spec, m.Optional):
            required.append(f.name)
    props.update(extra or {})
    required += list(extra or {})
    return {"title": f"zenav.{cls.TYPE}", "type": "object", "description": (cls.__doc__ or "").strip(),
            "properties": props, "required": required}


_NUM = {"type": "number"}
DERIVED = {"derived": {"type": "object", "description": "computed for plots: speeds (m/s), altitude (m), yaw (deg)",
                       "properties": {k: _NUM for k in ("speed_mps", "horizontal_speed_mps", "climb_mps",
                                                        "altitude_m", "yaw_deg")}}}
LINK_SCHEMA = {"title": "zenav.link", "type": "object",
               "description": "fc/state's link states, and as levels for plots (up 1, unknown 0.5, lost 0)",
               "properties": {"fc_link": {"type": "string"}, "ground_link": {"type": "string"},
                              "fc_link_level": _NUM, "ground_link_level": _NUM},
               "required": ["fc_link", "ground_link", "fc_link_level", "ground_link_level"]}
_SCHEMAS: dict[type[m.Message], dict[str, Any]] = {}


def schema_of(cls: type[m.Message]) -> dict[str, Any]:
    s = _SCHEMAS.get(cls)
    if s is None:
        s = _SCHEMAS[cls] = json_schema(cls, DERIVED if cls is m.VehicleState else None)
    return s


def state_json(s: m.VehicleState) -> dict[str, Any]:
    d = s.to_jsonable()
    vx, vy, vz = s.velocity
    d["derived"] = {"speed_mps": math.sqrt(vx * vx + vy * vy + vz * vz), "horizontal_speed_mps": math.hypot(vx, vy),
                    "climb_mps": vz, "altitude_m": s.position[2], "yaw_deg": math.degrees(s.yaw)}
    return d


def link_json(s: m.VehicleState) -> dict[str, Any]:
    return {"fc_link": s.fc_link, "ground_link": s.ground_link,
            "fc_link_level": LINK_LEVEL.get(s.fc_link, 0.5), "ground_link_level": LINK_LEVEL.get(s.ground_link, 0.5)}


# ----------------------------------------------------------------------------- the converter

@dataclass
class _Vehicle:
    """What the converter keeps of one vehicle between messages."""

    map: MapCopy = field(default_factory=MapCopy)
    map_sent_version: int = 0
    map_ns: int = 0
    map_sent_s: float = -math.inf
    full_asked_s: float = -math.inf
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    traj: list[tuple[float, float, float]] = field(default_factory=list)
    traj_ns: int = 0
    traj_dirty: bool = False
    traj_sent_s: float = -math.inf
    body_sent_s: float = -math.inf
    body_label: str = ""
    lidar_frame: str = "lidar"


class Converter:
    """zenav messages -> :class:`Out` for Foxglove, for every vehicle (module docstring).

    Not thread-safe: one thread feeds it.  :meth:`convert` never raises on a message: one that
    cannot be converted is counted (``unconvertible.<type>``) and reported to ``on_error``.
    Throttled outputs are due on a later message of the vehicle, on :meth:`due` (a live
    server's idle loop) or on :meth:`finish` (the end of an export).  A vehicle whose map has a
    gap (or that was just seen) is listed by :meth:`wants_full_map` until :meth:`full_map` gets
    its full map; an exporter, which cannot ask, passes ``merge_map_gaps`` and takes the
    deltas as they come (newest tiles win, :meth:`zenav.occupancy.MapCopy.merge`)."""

    def __init__(self, *, map_period_s: float = MAP_PERIOD_S, map_max_cells: int = MAP_MAX_CELLS,
                 trajectory_period_s: float = TRAJECTORY_PERIOD_S, body_period_s: float = BODY_PERIOD_S,
                 scans_levelled: bool = True, merge_map_gaps: bool = False, max_vehicles: int = MAX_VEHICLES,
                 vehicles: Sequence[str] = (), on_error: Callable[[str, str], None] | None = None):
        self.map_period_s, self.map_max_cells = map_period_s, map_max_cells
        self.trajectory_period_s, self.body_period_s = trajectory_period_s, body_period_s
        self.scans_levelled, self.merge_map_gaps = scans_levelled, merge_map_gaps
        self.max_vehicles, self.only = max_vehicles, frozenset(vehicles)
        self.on_error = on_error
        self.vehicles: dict[str, _Vehicle] = {}
        self.counters: Counter[str] = Counter()

    # ------------------------------------------------------------------ input
    def convert(self, key: str, msg: m.Message, fallback_ns: int | None = None) -> list[Out]:
        """The outputs of one message that arrived on ``key`` (a full zenav key)."""
        try:
            vehicle = zkeys.parse(key)[0]
        except zkeys.KeyNameError:
            self.counters["rejected.key"] += 1
            return []
        v = self._vehicle(vehicle)
        if v is None:
            return []
        ns = stamp_ns(msg.stamp, fallback_ns)
        try:
            outs = self._convert(v, vehicle, key, msg, ns)
            outs += self._due(v, vehicle, ns / 1e9)
        except Exception as exc:  # a message no converter rule expected: counted, never fatal
            self.counters[f"unconvertible.{msg.TYPE}"] += 1
            if self.on_error is not None:
                self.on_error(msg.TYPE, f"{type(exc).__name__}: {exc}")
            return []
        self.counters[f"converted.{msg.TYPE}"] += 1
        self.counters["outputs"] += len(outs)
        return outs

    def full_map(self, vehicle: str, answer: Sequence[m.Message], fallback_ns: int | None = None) -> list[Out]:
        """A vehicle's full map (the parts of a ``map/grid`` query answer): its Grid at once."""
        v = self.vehicles.get(vehicle)
        if v is None or not answer:
            return []
        try:
            v.map.set_full(answer)
        except ValueError as exc:
            self.counters["unconvertible.map_tiles"] += 1
            if self.on_error is not None:
                self.on_error("map_tiles", str(exc))
            return []
        self.counters["full_maps"] += 1
        v.map_ns = max(stamp_ns(p.stamp, fallback_ns) for p in answer)
        v.map_sent_s = -math.inf
        return self._due(v, vehicle, v.map_ns / 1e9)

    def wants_full_map(self, now_s: float, retry_s: float) -> list[str]:
        """Vehicles whose map copy needs the full map, at most once per ``retry_s`` each."""
        out = []
        for name, v in self.vehicles.items():
            if v.map.needs_full and now_s - v.full_asked_s >= retry_s:
                v.full_asked_s = now_s
                out.append(name)
        return out

    def due(self, now_s: float) -> list[Out]:
        """Throttled outputs whose period has passed by ``now_s`` (the stamps' clock)."""
        return [o for name, v in self.vehicles.items() for o in self._due(v, name, now_s)]

    def finish(self) -> list[Out]:
        """Every throttled output still pending (the end of an export)."""
        return [o for name, v in self.vehicles.items() for o in self._due(v, name, math.inf, force=True)]

    # ------------------------------------------------------------------ rules
    def _vehicle(self, name: str) -> _Vehicle | None:
        v = self.vehicles.get(name)
        if v is None:
            if self.only and name not in self.only:
                self.counters["ignored.vehicle"] += 1
                return None
            if len(self.vehicles) >= self.max_vehicles:
                self.counters["rejected.too_many_vehicles"] += 1
                return None
            v = self.vehicles[name] = _Vehicle()
        return v

    def _convert(self, v: _Vehicle, vehicle: str, key: str, msg: m.Message, ns: int) -> list[Out]:
        T = lambda name: topic(vehicle, name)  # noqa: E731
        if isinstance(msg, m.Scan):
            v.lidar_frame = msg.frame
            return [Out(T("scan"), "foxglove.LaserScan", laser_scan(msg, vehicle, ns), ns)]
        if isinstance(msg, m.VehicleState):
            return self._state(v, vehicle, msg, ns)
        if isinstance(msg, m.Pose):
            return [Out(T(zkeys.Keys.area_name(key)), "foxglove.PoseInFrame", pose_in_frame(msg, vehicle, ns), ns)]
        if isinstance(msg, m.GridDelta):
            if v.map.apply(msg):
                v.map_ns = ns
            elif v.map.needs_full:
                self.counters["map_gaps"] += 1
                if self.merge_map_gaps:
                    v.map.merge(msg)
                    v.map_ns = ns
            return []
        if isinstance(msg, (m.MapTiles, m.Grid)):
            if isinstance(msg, m.MapTiles) and msg.parts != 1:
                self.counters["map_parts_ignored"] += 1    # a multi-part answer: full_map() takes it
                return []
            return self.full_map(vehicle, [msg], ns)
        if isinstance(msg, m.Path):
            return [Out(T("path"), "foxglove.SceneUpdate", path_scene(msg, vehicle, ns), ns, latched=True)]
        if isinstance(msg, m.Setpoint):
            return [Out(T("setpoint"), "foxglove.SceneUpdate", setpoint_scene(msg, v.position, vehicle, ns), ns),
                    self._json(vehicle, key, msg, ns)]
        if isinstance(msg, m.Histogram):
            return [Out(T("histogram"), "foxglove.SceneUpdate", histogram_scene(msg, v.position, vehicle, ns), ns)]
        if isinstance(msg, m.Goal):
            return [Out(T("goal"), "foxglove.SceneUpdate", goal_scene(msg, vehicle, ns), ns, latched=True),
                    self._json(vehicle, key, msg, ns, latched=True)]
        # health/<service> and every other key; the plan status and a goto target are states
        return [self._json(vehicle, key, msg, ns, latched=isinstance(msg, (m.PlanStatus, m.LocalTarget)))]

    def _json(self, vehicle: str, key: str, msg: m.Message, ns: int, latched: bool = False) -> Out:
        s = schema_of(type(msg))
        return Out(topic(vehicle, zkeys.Keys.area_name(key)), s["title"], msg.to_jsonable(), ns, s, latched)

    def _state(self, v: _Vehicle, vehicle: str, s: m.VehicleState, ns: int) -> list[Out]:
        v.position = (float(s.position[0]), float(s.position[1]), float(s.position[2]))
        last = v.traj[-1] if v.traj else None
        if last is None or math.dist(last, v.position) >= TRAJECTORY_STEP_M:
            v.traj.append(v.position)
            if len(v.traj) > TRAJECTORY_MAX_POINTS:
                v.traj = v.traj[::2]
            v.traj_dirty = True
        v.traj_ns = ns
        sch = schema_of(m.VehicleState)
        outs = [Out(topic(vehicle, "tf"), "foxglove.FrameTransforms",
                    transforms(s, vehicle, ns, v.lidar_frame, self.scans_levelled), ns),
                Out(topic(vehicle, zkeys.Keys.area_name(zkeys.Keys(vehicle).fc_state)), sch["title"], state_json(s), ns, sch),
                Out(topic(vehicle, "link"), LINK_SCHEMA["title"], link_json(s), ns, LINK_SCHEMA)]
        label = f"{s.mode} {s.armed}"
        now = ns / 1e9
        if label != v.body_label or now - v.body_sent_s >= self.body_period_s:
            v.body_label, v.body_sent_s = label, now
            outs.append(Out(topic(vehicle, "vehicle"), "foxglove.SceneUpdate", body_scene(s, vehicle, ns), ns,
                            latched=True))
        return outs

    def _due(self, v: _Vehicle, vehicle: str, now_s: float, force: bool = False) -> list[Out]:
        outs = []
        if (v.map.ready and v.map.version != v.map_sent_version
                and (force or now_s - v.map_sent_s >= self.map_period_s)):
            g = grid_of(v.map, vehicle, v.map_ns, self.map_max_cells)
            v.map_sent_version, v.map_sent_s = v.map.version, now_s
            if g is not None:
                outs.append(Out(topic(vehicle, "map"), "foxglove.Grid", g, v.map_ns, latched=True))
        if v.traj_dirty and (force or now_s - v.traj_sent_s >= self.trajectory_period_s):
            v.traj_dirty, v.traj_sent_s = False, now_s
            outs.append(Out(topic(vehicle, "trajectory"), "foxglove.SceneUpdate",
                            trajectory_scene(v.traj, vehicle, v.traj_ns), v.traj_ns, latched=True))
        return outs


# ----------------------------------------------------------------------------- the SDK's channels

class Channels:
    """The SDK channels of one ``foxglove.Context``: one per topic, made on its first output
    (Foxglove schemas: ``foxglove.channels.<Name>Channel``, protobuf; JSON: a JSON-encoded
    ``foxglove.Channel`` with the output's JSON Schema).  A failed log is counted, not raised."""

    def __init__(self, context: foxglove.Context, on_error: Callable[[str, str], None] | None = None):
        self.context = context
        self.on_error = on_error
        self._channels: dict[str, Any] = {}
        self._latched: dict[str, Out] = {}
        self.counters: Counter[str] = Counter()

    def log(self, out: Out) -> None:
        try:
            ch = self._channels.get(out.topic)
            if ch is None:
                ch = self._channels[out.topic] = self._make(out)
            ch.log(out.message, log_time=out.log_time_ns)
            self.counters["logged"] += 1
            if out.latched:
                self._latched[out.topic] = out
        except Exception as exc:  # the SDK refusing one message must not stop the stream
            self.counters["log_errors"] += 1
            if self.on_error is not None:
                self.on_error(out.topic, f"{type(exc).__name__}: {exc}")

    def resend(self, topic_name: str) -> bool:
        """Log the last latched output of a topic again (a client subscribed after it went out;
        the other subscribers get it twice, which changes nothing they show)."""
        out = self._latched.get(topic_name)
        if out is None:
            return False
        self._channels[topic_name].log(out.message, log_time=out.log_time_ns)
        self.counters["resent"] += 1
        return True

    def _make(self, out: Out) -> Any:
        meta = {"vehicle": out.topic.split("/")[1]}
        if out.json_schema is not None:
            return foxglove.Channel(out.topic, schema=out.json_schema, message_encoding=JSON,
                                    context=self.context, metadata=meta)
        name = out.schema.removeprefix("foxglove.")
        if name not in FOXGLOVE_SCHEMAS:
            raise ValueError(f"no Foxglove channel for schema {out.schema!r}")
        return getattr(fch, f"{name}Channel")(out.topic, context=self.context, metadata=meta)

    def __len__(self) -> int:
        return len(self._channels)


# ----------------------------------------------------------------------------- the layout

def layout(vehicle: str) -> fl.Layout:
    """The Foxglove layout of one vehicle, built with the SDK's layout builder
    (``foxglove.layouts``): a 3D panel (map, scan, path, trajectory, airframe,
    setpoint, histogram, goal, SLAM pose), plots of altitude and speed, and fc/state raw."""
    zkeys.check_name(vehicle, "vehicle name")
    T = lambda name: topic(vehicle, name)  # noqa: E731
    state_name = zkeys.Keys.area_name(zkeys.Keys(vehicle).fc_state)
    state = T(state_name)
    scene = {T(n): fl.BaseRendererSceneUpdateTopicSettings(visible=True)
             for n in ("vehicle", "path", "trajectory", "setpoint", "histogram", "goal")}
    three_d = fl.ThreeDeePanel(title=f"{vehicle}: map, scan, path", config=fl.ThreeDeeConfig(
        follow_tf=frame(vehicle, "base_link"), fixed_frame=frame(vehicle, "map"), follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=30.0),
        topics={T("map"): fl.BaseRendererGridTopicSettings(
                    visible=True, color_mode="gradient", color_field="shade",
                    gradient=("#000000ff", "#ffffffff"), min_value=0.0, max_value=254.0),
                T("scan"): fl.BaseRendererLaserScanTopicSettings(
                    # a colour field too: Foxglove 1.x colours by intensity without one, whatever the mode
                    visible=True, point_size=4.0, color_mode="flat", flat_color="#ff3030ff", color_field="range"),
                T(zkeys.Keys.area_name(zkeys.Keys(vehicle).slam_pose)): fl.BaseRendererPoseTopicSettings(
                    visible=True, type="arrow", color="#30c0ffff"),
                **scene}))
    alt = fl.PlotPanel(title="altitude (m)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{state}.position[2]", label="z (ENU)", enabled=True),
        fl.PlotSeries(value=f"{state}.derived.altitude_m", label="altitude", enabled=False)]))
    speed = fl.PlotPanel(title="speed (m/s)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{state}.derived.speed_mps", label="speed", enabled=True),
        fl.PlotSeries(value=f"{state}.derived.horizontal_speed_mps", label="horizontal", enabled=True),
        fl.PlotSeries(value=f"{state}.derived.climb_mps", label="climb", enabled=True)]))
    raw = fl.RawMessagesPanel(title=state_name, config=fl.RawMessagesConfig(topic_path=state))
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=alt), fl.SplitItem(content=speed),
                                                         fl.SplitItem(proportion=1.5, content=raw)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_d), fl.SplitItem(proportion=1, content=side)]))


#: the app's panel ids (``<type>!<id>``) of the SDK's panel types
APP_PANEL_TYPES = {"ThreeDee": "3D", "Plot": "Plot", "RawMessages": "RawMessages"}


def app_layout(vehicle: str) -> dict[str, Any]:
    """:func:`layout` in the form the Foxglove app exports and imports (*Layouts*, *Import
    from file*): the panels' configs by id (``3D!...``), and a binary split tree of ids."""
    import json
    config_by_id: dict[str, Any] = {}

    def walk(node: dict[str, Any]) -> Any:
        if node.get("type") == "split":
            items = node["items"]
            if len(items) == 1:
                return walk(items[0]["content"])
            first, rest = items[0], items[1:]
            total = sum(float(i.get("proportion", 1)) for i in items)
            return {"first": walk(first["content"]),
                    "second": walk({"type": "split", "direction": node["direction"], "items": rest}),
                    "direction": node["direction"],
                    "splitPercentage": round(100.0 * float(first.get("proportion", 1)) / total, 3)}
        kind = APP_PANEL_TYPES.get(node["panelType"], node["panelType"])
        pid = f"{kind}!{vehicle}{len(config_by_id) + 1}"
        config_by_id[pid] = dict(node.get("config") or {}, **({"foxglovePanelTitle": node["title"]}
                                                              if node.get("title") else {}))
        return pid

    tree = walk(json.loads(layout(vehicle).to_json())["content"])
    return {"configById": config_by_id, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": tree}


def layout_json(vehicle: str) -> str:
    """:func:`app_layout` as the file Foxglove imports (deploy/foxglove/zenav-layout.json is
    ``layout_json("uav1")``)."""
    import json
    return json.dumps(app_layout(vehicle), indent=2, sort_keys=True) + "\n"
