"""Every zenav message schema, its wire encoding and its validation.

Wire format: one msgpack map per message with
  ``"_t"``    the message type name (e.g. ``"scan"``),
  ``"v"``     the schema version of that type,
  ``"stamp"`` seconds (float, wall clock of the producer),
plus the fields of the type.  numpy arrays travel as ``{"dtype": "<f4", "shape": [n], "data": bytes}``
(raw little-endian) and are decoded with :func:`numpy.frombuffer`, i.e. without a copy (the arrays
are read-only views of the payload).

Decoding validates everything: the map's keys, each field's type, array dtype / shape / size,
finite numbers, ranges and string lengths, and cross-field rules.  Any problem raises
:class:`MessageError` with a readable reason naming the field; nothing else escapes
:func:`decode`.  Services never touch raw dicts: they get dataclass instances.

Frames: world ENU (x east, y north, z up, yaw counter-clockwise from east), metres, radians,
seconds.  Only fc_bridge converts to MAVLink's NED.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
"""No zenav message is larger; a bigger payload is refused before unpacking."""


class MessageError(ValueError):
    """A payload that is not a valid zenav message.  ``str(err)`` is the reason."""


# --------------------------------------------------------------------------- field specs

class Spec:
    """How one field is checked on decode and turned into msgpack on encode."""

    def load(self, value: Any, where: str) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def dump(self, value: Any) -> Any:
        return value


def _fail(where: str, why: str) -> MessageError:
    return MessageError(f"{where}: {why}")


class Float(Spec):
    def __init__(self, lo: float | None = None, hi: float | None = None):
        self.lo, self.hi = lo, hi

    def load(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(where, f"expected a number, got {type(value).__name__}")
        v = float(value)
        if not math.isfinite(v):
            raise _fail(where, f"not finite ({v})")
        if self.lo is not None and v < self.lo:
            raise _fail(where, f"{v:g} below minimum {self.lo:g}")
        if self.hi is not None and v > self.hi:
            raise _fail(where, f"{v:g} above maximum {self.hi:g}")
        return v

    def dump(self, value: Any) -> float:
        return float(value)


class Int(Spec):
    def __init__(self, lo: int | None = None, hi: int | None = None):
        self.lo, self.hi = lo, hi

    def load(self, value: Any, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(where, f"expected an integer, got {type(value).__name__}")
        if self.lo is not None and value < self.lo:
            raise _fail(where, f"{value} below minimum {self.lo}")
        if self.hi is not None and value > self.hi:
            raise _fail(where, f"{value} above maximum {self.hi}")
        return value

    def dump(self, value: Any) -> int:
        return int(value)


class Bool(Spec):
    def load(self, value: Any, where: str) -> bool:
        if not isinstance(value, bool):
            raise _fail(where, f"expected true/false, got {type(value).__name__}")
        return value

    def dump(self, value: Any) -> bool:
        return bool(value)


class Str(Spec):
    def __init__(self, max_len: int = 256, choices: Sequence[str] | None = None):
        self.max_len = max_len
        self.choices = tuple(choices) if choices else None

    def load(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise _fail(where, f"expected a string, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise _fail(where, f"string of {len(value)} chars exceeds {self.max_len}")
        if self.choices is not None and value not in self.choices:
            raise _fail(where, f"{value!r} is not one of {', '.join(self.choices)}")
        return value


class Vec(Spec):
    """A fixed-length tuple of finite floats (positions, velocities), or of ``item`` values."""

    def __init__(self, n: int, lo: float | None = None, hi: float | None = None,
                 item: Spec | None = None):
        self.n, self.item = n, item or Float(lo, hi)

    def load(self, value: Any, where: str) -> tuple:
        if not isinstance(value, (list, tuple)) or len(value) != self.n:
            raise _fail(where, f"expected a list of {self.n} values")
        return tuple(self.item.load(v, f"{where}[{i}]") for i, v in enumerate(value))

    def dump(self, value: Any) -> list:
        vals = [self.item.dump(v) for v in value]
        if len(vals) != self.n:
            raise MessageError(f"expected {self.n} values, got {len(vals)}")
        return vals


_ALLOWED_DTYPES = {"<f4", "<f8", "<i1", "<u1", "<i2", "<u2", "<i4", "<u4", "<i8", "|i1", "|u1", "|b1"}


class Array(Spec):
    """A numpy array: fixed dtype, shape pattern (None = any length), size limit, value range.

    Decoding is zero-copy (``np.frombuffer`` on the payload bytes; the result is read-only).
    Encoding converts to the declared dtype (little-endian) and makes it contiguous.
    """

    def __init__(self, dtype: str, shape: tuple[int | None, ...], *, max_elems: int,
                 lo: float | None = None, hi: float | None = None, finite: bool = True,
                 posinf: bool = False):
        self.dtype = np.dtype(dtype).newbyteorder("<") if np.dtype(dtype).itemsize > 1 else np.dtype(dtype)
        self.shape, self.max_elems = shape, max_elems
        #: posinf: +inf is a legal value (a marker, e.g. a lidar beam with no return); NaN and
        #: -inf are still refused, and lo / hi bound the finite values
        self.lo, self.hi, self.finite, self.posinf = lo, hi, finite, posinf

    def load(self, value: Any, where: str) -> np.ndarray:
        if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
            raise _fail(where, "expected an array map {dtype, shape, data}")
        dt, shape, data = value["dtype"], value["shape"], value["data"]
        if not isinstance(dt, str) or dt not in _ALLOWED_DTYPES or np.dtype(dt) != self.dtype:
            raise _fail(where, f"dtype {dt!r}, expected {self.dtype.str}")
        if (not isinstance(shape, list) or len(shape) != len(self.shape)
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
            raise _fail(where, f"shape {shape!r} does not have {len(self.shape)} non-negative dims")
        for i, (got, want) in enumerate(zip(shape, self.shape)):
            if want is not None and got != want:
                raise _fail(where, f"shape {shape}: dim {i} must be {want}")
        n = math.prod(shape)
        if n > self.max_elems:
            raise _fail(where, f"{n} elements exceed the limit of {self.max_elems}")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise _fail(where, "data is not bytes")
        if len(data) != n * self.dtype.itemsize:
            raise _fail(where, f"{len(data)} bytes for shape {shape} of {self.dtype.str}")
        arr = np.frombuffer(data, dtype=self.dtype).reshape(shape)
        self._check_values(arr, where)
        return arr

    def _check_values(self, arr: np.ndarray, where: str) -> None:
        if arr.size == 0:
            return
        if self.finite and arr.dtype.kind == "f":
            ok = np.isfinite(arr)
            if self.posinf:
                ok |= np.isposinf(arr)
            if not ok.all():
                bad = int(np.flatnonzero(~ok.ravel())[0])
                raise _fail(where, f"non-finite value {arr.ravel()[bad]} at flat index {bad}"
                            + (" (only +inf is allowed)" if self.posinf else ""))
            if self.posinf:
                arr = arr[np.isfinite(arr)]
                if arr.size == 0:
                    return
        if self.lo is not None or self.hi is not None:
            lo, hi = arr.min(), arr.max()
            if self.lo is not None and lo < self.lo:
                raise _fail(where, f"value {lo} below minimum {self.lo}")
            if self.hi is not None and hi > self.hi:
                raise _fail(where, f"value {hi} above maximum {self.hi}")

    def dump(self, value: Any) -> dict:
        arr = np.ascontiguousarray(value, dtype=self.dtype)
        if arr.ndim != len(self.shape):
            raise MessageError(f"array has {arr.ndim} dims, schema wants {len(self.shape)}")
        if arr.size > self.max_elems:
            raise MessageError(f"array of {arr.size} elements exceeds {self.max_elems}")
        return {"dtype": self.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}


class Optional(Spec):
    """``None`` or the inner spec."""

    def __init__(self, inner: Spec):
        self.inner = inner

    def load(self, value: Any, where: str) -> Any:
        return None if value is None else self.inner.load(value, where)

    def dump(self, value: Any) -> Any:
        return None if value is None else self.inner.dump(value)


class StrIntMap(Spec):
    """Small ``{name: int}`` maps (health counters)."""

    def __init__(self, max_items: int = 128, max_key: int = 64):
        self.max_items, self.key, self.val = max_items, Str(max_key), Int(-(2**63), 2**63 - 1)

    def load(self, value: Any, where: str) -> dict[str, int]:
        if not isinstance(value, dict):
            raise _fail(where, "expected a map")
        if len(value) > self.max_items:
            raise _fail(where, f"{len(value)} entries exceed {self.max_items}")
        return {self.key.load(k, f"{where} key"): self.val.load(v, f"{where}[{k!r}]")
                for k, v in value.items()}

    def dump(self, value: Any) -> dict:
        return {str(k): int(v) for k, v in value.items()}


@dataclass(frozen=True)
class PackedCells:
    """A tile's int8 cells already zlib-compressed (row-major ``h x w``): what a producer
    that keeps its tiles compressed passes to :class:`Tiles` instead of an array.  Decoding
    always gives arrays."""

    h: int
    w: int
    data: bytes

    @property
    def shape(self) -> tuple[int, int]:
        return (self.h, self.w)


class Tiles(Spec):
    """Map tiles: a list of ``{ix, iy, h, w, data}``; ``(ix, iy)`` is the tile's place on the
    world-anchored tile lattice (any sign; see :class:`GridDelta`), ``data`` the
    zlib-compressed int8 cells (row-major ``h x w``, row 0 south).  Decoded as a list of
    ``(ix, iy, cells)`` with ``cells`` a read-only int8 array.  Decompression is bounded per
    tile and per message, so a zip bomb is refused, not expanded."""

    def __init__(self, max_tiles: int = 65536, max_tile_cells: int = 256 * 256,
                 max_total_cells: int = 1 << 26):
        self.max_tiles, self.max_tile_cells = max_tiles, max_tile_cells
        self.max_total_cells = max_total_cells

    def load(self, value: Any, where: str) -> list[tuple[int, int, np.ndarray]]:
        if not isinstance(value, list):
            raise _fail(where, "expected a list of tiles")
        if len(value) > self.max_tiles:
            raise _fail(where, f"{len(value)} tiles exceed {self.max_tiles}")
        out = []
        total = 0
        lim = Int(-(1 << 30), 1 << 30)
        for i, t in enumerate(value):
            w = f"{where}[{i}]"
            if not isinstance(t, dict) or set(t) != {"ix", "iy", "h", "w", "data"}:
                raise _fail(w, "expected a tile map {ix, iy, h, w, data}")
            ix, iy = lim.load(t["ix"], w + ".ix"), lim.load(t["iy"], w + ".iy")
            h, wd = Int(1, 4096).load(t["h"], w + ".h"), Int(1, 4096).load(t["w"], w + ".w")
            if h * wd > self.max_tile_cells:
                raise _fail(w, f"tile of {h}x{wd} cells exceeds {self.max_tile_cells}")
            total += h * wd
            if total > self.max_total_cells:
                raise _fail(w, f"more than {self.max_total_cells} cells in one message")
            if not isinstance(t["data"], (bytes, bytearray)):
                raise _fail(w, "data is not bytes")
            d = zlib.decompressobj()
            try:
                raw = d.decompress(t["data"], h * wd + 1)
            except zlib.error as exc:
                raise _fail(w, f"corrupt compressed tile ({exc})") from None
            if len(raw) != h * wd or d.unconsumed_tail:
                raise _fail(w, f"tile decompresses to {len(raw)}+ bytes, expected {h * wd}")
            cells = np.frombuffer(raw, dtype=np.int8).reshape(h, wd)
            _check_occupancy(cells, w)
            out.append((ix, iy, cells))
        return out

    def dump(self, value: Any) -> list[dict]:
        out = []
        for ix, iy, cells in value:
            if isinstance(cells, PackedCells):
                out.append({"ix": int(ix), "iy": int(iy), "h": int(cells.h), "w": int(cells.w),
                            "data": bytes(cells.data)})
                continue
            c = np.ascontiguousarray(cells, dtype=np.int8)
            out.append({"ix": int(ix), "iy": int(iy), "h": int(c.shape[0]), "w": int(c.shape[1]),
                        "data": zlib.compress(c.tobytes(), 6)})
        return out


def _check_occupancy(cells: np.ndarray, where: str) -> None:
    if cells.size and (cells.min() < -1 or cells.max() > 100):
        raise _fail(where, "occupancy cells must be -1 (unknown) or 0..100")


def spec(s: Spec, **kw: Any) -> Any:
    """A dataclass field carrying its wire spec."""
    return field(metadata={"spec": s}, **kw)


# --------------------------------------------------------------------------- message base

STAMP = Float(0.0, 1e11)


@dataclass(kw_only=True)
class Message:
    """Base of every zenav message.  Subclasses set TYPE and VERSION and declare fields with
    :func:`spec`; ``check()`` holds cross-field rules."""

    TYPE: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    stamp: float = spec(STAMP, default_factory=time.time)

    def check(self) -> None:
        """Cross-field validation; raise MessageError.  Called on encode and on decode."""

    def encode(self) -> bytes:
        return encode(self)

    def to_jsonable(self) -> dict[str, Any]:
        """Plain Python values (arrays as nested lists) for ``zenav echo --json``."""
        out: dict[str, Any] = {"type": self.TYPE, "v": self.VERSION}
        for f in dataclasses.fields(self):
            out[f.name] = _jsonable(getattr(self, f.name))
        return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, np.generic):
        return v.item()
    return v


M = TypeVar("M", bound=Message)
REGISTRY: dict[str, type[Message]] = {}


def register(cls: type[M]) -> type[M]:
    if not cls.TYPE or cls.TYPE in REGISTRY:
        raise RuntimeError(f"message type {cls.TYPE!r} missing or registered twice")
    cls._specs = {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}  # type: ignore[attr-defined]
    REGISTRY[cls.TYPE] = cls
    return cls


def encode(msg: Message) -> bytes:
    """Validate and serialise.  Raises MessageError for a message that would not decode."""
    msg.check()
    body: dict[str, Any] = {"_t": msg.TYPE, "v": msg.VERSION}
    for name, s in msg._specs.items():  # type: ignore[attr-defined]
        try:
            wire = s.dump(getattr(msg, name))
        except (TypeError, ValueError) as exc:
            raise MessageError(f"{msg.TYPE}.{name}: cannot encode ({exc})") from None
        # The receiver's checks, run at the producer: NaN or out-of-range never leaves.
        s.load(wire, f"{msg.TYPE}.{name}")
        body[name] = wire
    data = msgpack.packb(body, use_bin_type=True)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"{msg.TYPE}: {len(data)} bytes exceed {MAX_PAYLOAD_BYTES}")
    return data


def _unpack(data: bytes | bytearray | memoryview) -> dict:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"payload is {type(data).__name__}, not bytes")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        body = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError(f"not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(body, dict):
        raise MessageError(f"payload is a msgpack {type(body).__name__}, not a map")
    return body


def _load_fields(cls: type[M], body: dict) -> M:
    t = cls.TYPE
    if body.get("_t") != t:
        raise MessageError(f"message type {body.get('_t')!r}, expected {t!r}")
    if body.get("v") != cls.VERSION:
        raise MessageError(f"{t}: schema version {body.get('v')!r}, this build speaks v{cls.VERSION}")
    specs: dict[str, Spec] = cls._specs  # type: ignore[attr-defined]
    extra = set(body) - set(specs) - {"_t", "v"}
    if extra:
        raise MessageError(f"{t}: unknown field(s) {', '.join(sorted(map(str, extra)))}")
    missing = set(specs) - set(body)
    if missing:
        raise MessageError(f"{t}: missing field(s) {', '.join(sorted(missing))}")
    values = {name: s.load(body[name], f"{t}.{name}") for name, s in specs.items()}
    msg = cls(**values)
    try:
        msg.check()
    except MessageError as exc:
        raise MessageError(f"{t}: {exc}") from None
    return msg


def decode(data: bytes | bytearray | memoryview, expected: type[M] | Iterable[type[Message]]
           ) -> M:
    """Decode and validate a payload as one of the expected message types."""
    body = _unpack(data)
    kinds = (expected,) if isinstance(expected, type) else tuple(expected)
    t = body.get("_t")
    for cls in kinds:
        if cls.TYPE == t:
            return _load_fields(cls, body)  # type: ignore[return-value]
    raise MessageError(f"message type {t!r}, expected {' or '.join(c.TYPE for c in kinds)}")


def decode_any(data: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of any registered type (``zenav echo``, recorder)."""
    body = _unpack(data)
    cls = REGISTRY.get(body.get("_t"))  # type: ignore[arg-type]
    if cls is None:
        raise MessageError(f"unknown message type {body.get('_t')!r}")
    return _load_fields(cls, body)  # type: ignore[return-value]


# --------------------------------------------------------------------------- helpers

def _same_len(where: str, **arrays: np.ndarray | None) -> None:
    lens = {k: len(a) for k, a in arrays.items() if a is not None}
    if len(set(lens.values())) > 1:
        raise MessageError(f"{where}: lengths differ ({', '.join(f'{k}={n}' for k, n in lens.items())})")


TWO_PI = 2 * math.pi
POS = 1e5          # |position| bound, m: far beyond any mission, catches garbage
VEL = 50.0         # |velocity| bound, m/s
NAME = Str(64)
REASON = Str(512)

LANDED_STATES = ("undefined", "on_ground", "in_air", "takeoff", "landing")
LINK_STATES = ("up", "lost", "unknown")
AUTOPILOTS = ("ardupilot", "px4", "unknown")
SETPOINT_MODES = ("follow", "avoid", "hold", "brake", "land", "idle")
COMMAND_ACTIONS = ("arm", "disarm", "takeoff", "land", "hold", "goto", "resume")
PLAN_STATES = ("planning", "ok", "refused", "failed")
#: ``PlanStatus.code``: the global planner's outcome codes (its ``PlanCode`` enum; a test keeps
#: the two equal), "" = none given (a "planning" acknowledgement)
PLAN_CODES = ("", "ok", "no_map", "no_pose", "no_goal", "goal_not_finite", "goal_beyond_radius",
              "goal_blocked", "start_blocked", "unreachable", "timeout", "too_far", "start_outside_grid",
              "goal_outside_grid", "bad_problem", "internal_error")
SERVICE_STATES = ("starting", "running", "degraded", "stopping")
SIM_EVENT_KINDS = ("collision", "popup", "scenario", "reset", "goal_reached")


# --------------------------------------------------------------------------- the schemas

@register
@dataclass(kw_only=True)
class Scan(Message):
    """``lidar/scan``: one lidar revolution in the sensor frame (x forward, angles CCW).

    ``ranges[i]`` is a return at that distance (m), or ``+inf``: beam i came back with no
    return, i.e. nothing within ``range_max`` along it (REP 117's convention).  A revolution
    whose beams are all ``+inf`` is a valid scan that says "nothing within range".  NaN and
    -inf are refused on decode; finite values outside ``[range_min, range_max]`` (0 in old
    recordings) are not returns, and consumers ignore them (the lidar service never sends
    them)."""
    TYPE = "scan"
    seq: int = spec(Int(0), default=0)
    frame: str = spec(NAME, default="lidar")
    angles: np.ndarray = spec(Array("<f4", (None,), max_elems=16384, lo=-TWO_PI, hi=2 * TWO_PI))
    ranges: np.ndarray = spec(Array("<f4", (None,), max_elems=16384, lo=0.0, hi=1000.0, posinf=True))
    intensities: np.ndarray | None = spec(Optional(Array("<f4", (None,), max_elems=16384)), default=None)
    range_min: float = spec(Float(0.0, 1000.0), default=0.0)
    range_max: float = spec(Float(0.0, 1000.0), default=100.0)
    scan_time: float = spec(Float(0.0, 10.0), default=0.1)

    def check(self) -> None:
        _same_len("scan", angles=self.angles, ranges=self.ranges, intensities=self.intensities)
        if self.range_max < self.range_min:
            raise MessageError("scan: range_max < range_min")
        if self.range_max <= 0.0 and np.isposinf(np.asarray(self.ranges)).any():
            raise MessageError("scan: no-return (+inf) beams need range_max > 0")

    @property
    def no_return(self) -> np.ndarray:
        """Per beam: True where the beam had no return within ``range_max`` (+inf)."""
        return np.isposinf(np.asarray(self.ranges))

    def to_jsonable(self) -> dict[str, Any]:
        out = super().to_jsonable()       # strict JSON has no infinity: a no-return is null
        out["ranges"] = [None if math.isinf(r) else r for r in out["ranges"]]
        return out


@register
@dataclass(kw_only=True)
class VehicleState(Message):
    """``fc/state``: the autopilot's view of the vehicle, ENU, at >= 10 Hz."""
    TYPE = "vehicle_state"
    seq: int = spec(Int(0), default=0)
    armed: bool = spec(Bool(), default=False)
    mode: str = spec(NAME, default="UNKNOWN")
    landed: str = spec(Str(16, LANDED_STATES), default="undefined")
    position: tuple[float, float, float] = spec(Vec(3, -POS, POS), default=(0.0, 0.0, 0.0))
    velocity: tuple[float, float, float] = spec(Vec(3, -VEL, VEL), default=(0.0, 0.0, 0.0))
    yaw: float = spec(Float(-TWO_PI, TWO_PI), default=0.0)
    yaw_rate: float = spec(Float(-50.0, 50.0), default=0.0)
    roll: float = spec(Float(-math.pi, math.pi), default=0.0)    # right side down +, rad (as MAVLink)
    pitch: float = spec(Float(-math.pi, math.pi), default=0.0)   # nose up +, rad (as MAVLink)
    battery_v: float = spec(Float(0.0, 100.0), default=0.0)
    battery_pct: float = spec(Float(-1.0, 100.0), default=-1.0)   # -1 unknown
    gps_ok: bool = spec(Bool(), default=False)
    ekf_ok: bool = spec(Bool(), default=False)
    autopilot: str = spec(Str(16, AUTOPILOTS), default="unknown")
    fc_link: str = spec(Str(16, LINK_STATES), default="unknown")
    ground_link: str = spec(Str(16, LINK_STATES), default="unknown")
    statustext: str = spec(REASON, default="")


@register
@dataclass(kw_only=True)
class Setpoint(Message):
    """``local/setpoint``: ENU velocity + yaw rate with a time-to-live.  fc_bridge turns an
    expired setpoint into zero velocity (brake and hover).  v2: ``stalled_s`` moved to
    :class:`Progress` (a replan request does not travel inside a control message)."""
    TYPE = "setpoint"
    VERSION = 2
    seq: int = spec(Int(0), default=0)
    velocity: tuple[float, float, float] = spec(Vec(3, -20.0, 20.0), default=(0.0, 0.0, 0.0))
    yaw_rate: float = spec(Float(-6.0, 6.0), default=0.0)
    ttl_s: float = spec(Float(0.01, 5.0), default=0.5)
    mode: str = spec(Str(16, SETPOINT_MODES), default="hold")
    reason: str = spec(REASON, default="")


@register
@dataclass(kw_only=True)
class Progress(Message):
    """``local/progress``: how the local planner is getting on along the path, at 2 Hz: its
    mode, and ``stalled_s``, how long it has followed without progress (a VFH trap; 0 while it
    moves on).  The global planner replans out of a trap on it; the ground station shows it."""
    TYPE = "progress"
    seq: int = spec(Int(0), default=0)
    mode: str = spec(Str(16, SETPOINT_MODES), default="hold")
    stalled_s: float = spec(Float(0.0, 1e6), default=0.0)


@register
@dataclass(kw_only=True)
class LocalTarget(Message):
    """``local/target``: the operator's direct target (``goto``), handed by fc_bridge to the
    local planner, which flies straight to it with its obstacle avoidance and stops there
    (world ENU, m).  ``active`` False: back to the global path (``resume``).  Newer ``seq``
    wins."""
    TYPE = "local_target"
    seq: int = spec(Int(0))
    active: bool = spec(Bool())
    position: tuple[float, float, float] = spec(Vec(3, -POS, POS), default=(0.0, 0.0, 0.0))


@register
@dataclass(kw_only=True)
class Pose(Message):
    """``slam/pose``: the mapper's 2-D pose estimate in the map frame (ENU)."""
    TYPE = "pose"
    seq: int = spec(Int(0), default=0)
    x: float = spec(Float(-POS, POS))
    y: float = spec(Float(-POS, POS))
    yaw: float = spec(Float(-TWO_PI, TWO_PI))
    covariance: np.ndarray | None = spec(Optional(Array("<f8", (3, 3), max_elems=9)), default=None)
    quality: float = spec(Float(0.0, 1.0), default=1.0)
    scan_stamp: float = spec(STAMP, default=0.0)


@register
@dataclass(kw_only=True)
class SlamCorrection(Message):
    """``slam/correction``: a loop closure moved the map.  Sent once the corrected map has gone
    out on ``map/grid`` (``map_seq``: the first delta seq that holds all of it), so a receiver
    that has applied delta ``map_seq`` plans on the corrected map.  ``shift_m``: the largest move
    of any keyframe since the map was last drawn (translation plus yaw times 5 m); ``region``
    (xmin, ymin, xmax, ymax): the keyframes that moved more than a cell, before and after;
    ``newest_shift_m``: how far the loop closure moved the newest pose (the jump in
    ``slam/pose``); ``closed_at``: the stamp of the scan that closed the first of the loops
    this correction carries (its pose is the first corrected one); ``trajectory``: every
    keyframe's corrected pose (x, y, yaw), oldest first, thinned evenly to at most 4096."""
    TYPE = "slam_correction"
    seq: int = spec(Int(1))
    loop_closures: int = spec(Int(0))
    keyframes: int = spec(Int(0))
    shift_m: float = spec(Float(0.0, 1e6))
    newest_shift_m: float = spec(Float(0.0, 1e6))
    region: tuple[float, float, float, float] = spec(Vec(4, -POS, POS))
    map_seq: int = spec(Int(0))
    closed_at: float = spec(STAMP, default=0.0)
    trajectory: np.ndarray = spec(Array("<f4", (None, 3), max_elems=3 * 4096, lo=-POS, hi=POS))

    def check(self) -> None:
        x0, y0, x1, y1 = self.region
        if x0 > x1 or y0 > y1:
            raise MessageError(f"slam_correction: region {self.region} has min > max")


@register
@dataclass(kw_only=True)
class Grid(Message):
    """A dense occupancy grid (small maps: tools, tests, a dense window of the map).
    ``cells[row, col]``, row 0 at ``origin`` y, col 0 at ``origin`` x; -1 unknown, 0..100
    occupancy percent (ROS convention).  The mapper answers ``map/grid`` queries with
    :class:`MapTiles`, never with a dense array."""
    TYPE = "grid"
    seq: int = spec(Int(0), default=0)
    resolution: float = spec(Float(1e-3, 100.0))
    origin: tuple[float, float] = spec(Vec(2, -POS, POS))
    cells: np.ndarray = spec(Array("|i1", (None, None), max_elems=8192 * 8192, lo=-1, hi=100))


def _check_map_tiles(where: str, tiles: list, tile: int, resolution: float) -> None:
    """Every tile ``tile x tile`` cells, once, inside the world's bounds."""
    seen = set()
    span = tile * resolution
    for ix, iy, cells in tiles:
        if cells.shape != (tile, tile):
            raise MessageError(f"{where}: tile ({ix}, {iy}) has {cells.shape[0]}x{cells.shape[1]} "
                               f"cells, expected {tile}x{tile}")
        if (ix, iy) in seen:
            raise MessageError(f"{where}: tile ({ix}, {iy}) appears twice")
        seen.add((ix, iy))
        if (max(abs(ix), abs(iy)) + 1) * span > POS:
            raise MessageError(f"{where}: tile ({ix}, {iy}) lies beyond {POS:g} m")


@register
@dataclass(kw_only=True)
class GridDelta(Message):
    """``map/grid``, published on change: the tiles of map ``seq`` that differ from map
    ``base_seq`` of the same mapper run ``epoch`` (``base_seq`` 0: from an empty map, the
    first delta of a run).  The map is sparse: square tiles of ``tile x tile`` int8 cells
    (-1 unknown, 0..100) on a lattice anchored at the world origin; tile ``(ix, iy)`` covers
    ``x`` in ``[ix, ix + 1) * tile * resolution`` (and the same in y), cell ``[row, col]`` of
    it the world cell ``(ix * tile + col, iy * tile + row)``, whatever the map grows to.
    Nothing ever shifts: applying the tiles to map ``base_seq`` gives map ``seq``; a tile
    not listed is unchanged, a tile never sent is unknown."""
    TYPE = "grid_delta"
    VERSION = 2
    seq: int = spec(Int(1))
    base_seq: int = spec(Int(0))
    epoch: int = spec(Int(0))
    resolution: float = spec(Float(1e-3, 100.0))
    tile: int = spec(Int(1, 1024))
    tiles: list = spec(Tiles())

    def check(self) -> None:
        if self.base_seq >= self.seq:
            raise MessageError(f"grid_delta: base_seq {self.base_seq} is not before seq {self.seq}")
        _check_map_tiles("grid_delta", self.tiles, self.tile, self.resolution)


@register
@dataclass(kw_only=True)
class MapTiles(Message):
    """``map/grid`` query answer: map ``seq`` of run ``epoch`` as its set of known tiles (same
    lattice as :class:`GridDelta`), in ``parts`` samples of a bounded size (``part`` = 0 ..
    parts - 1, all of one ``seq``); the map is the union of the parts' tiles."""
    TYPE = "map_tiles"
    seq: int = spec(Int(1))
    epoch: int = spec(Int(0))
    resolution: float = spec(Float(1e-3, 100.0))
    tile: int = spec(Int(1, 1024))
    part: int = spec(Int(0, 1 << 20), default=0)
    parts: int = spec(Int(1, 1 << 20), default=1)
    tiles: list = spec(Tiles())

    def check(self) -> None:
        if self.part >= self.parts:
            raise MessageError(f"map_tiles: part {self.part} of {self.parts}")
        _check_map_tiles("map_tiles", self.tiles, self.tile, self.resolution)


@register
@dataclass(kw_only=True)
class Goal(Message):
    """``mission/goal``: where the operator wants the vehicle (ENU, m)."""
    TYPE = "goal"
    goal_id: int = spec(Int(0))
    x: float = spec(Float(-POS, POS))
    y: float = spec(Float(-POS, POS))
    z: float = spec(Float(0.0, 500.0), default=1.8)
    source: str = spec(NAME, default="operator")


@register
@dataclass(kw_only=True)
class Path(Message):
    """``path/global``: the global plan, ENU waypoints ``points[i] = (x, y)`` at altitude ``z``.
    Onboard accepts a path only if ``seq`` is newer than the one it holds."""
    TYPE = "path"
    seq: int = spec(Int(0))
    goal_id: int = spec(Int(0), default=0)
    points: np.ndarray = spec(Array("<f8", (None, 2), max_elems=2 * 20000, lo=-POS, hi=POS))
    z: float = spec(Float(0.0, 500.0), default=1.8)
    planner: str = spec(NAME, default="")
    cost_m: float = spec(Float(0.0, 1e7), default=0.0)

    def check(self) -> None:
        if len(self.points) < 1:
            raise MessageError("path: no points")


@register
@dataclass(kw_only=True)
class PlanStatus(Message):
    """``path/status``: what the global planner did with a goal: ``state`` (ok, planning,
    refused, failed), the typed outcome ``code`` to switch on, and ``reason`` for people.
    v2: ``code`` added."""
    TYPE = "plan_status"
    VERSION = 2
    goal_id: int = spec(Int(0))
    state: str = spec(Str(16, PLAN_STATES))
    reason: str = spec(REASON, default="")
    path_seq: int = spec(Int(0), default=0)
    code: str = spec(Str(32, PLAN_CODES), default="")

    def check(self) -> None:
        if (self.code == "ok") != (self.state == "ok") and self.code:
            raise MessageError(f"plan_status: code {self.code!r} does not go with state {self.state!r}")


@register
@dataclass(kw_only=True)
class Command(Message):
    """Payload of a query on ``fc/command``."""
    TYPE = "command"
    action: str = spec(Str(16, COMMAND_ACTIONS))
    altitude: float | None = spec(Optional(Float(0.1, 500.0)), default=None)
    target: tuple[float, float, float] | None = spec(Optional(Vec(3, -POS, POS)), default=None)
    timeout_s: float = spec(Float(0.1, 120.0), default=10.0)

    def check(self) -> None:
        if self.action == "takeoff" and self.altitude is None:
            raise MessageError("command: takeoff needs an altitude")
        if self.action == "goto" and self.target is None:
            raise MessageError("command: goto needs a target")


@register
@dataclass(kw_only=True)
class CommandReply(Message):
    TYPE = "command_reply"
    action: str = spec(Str(16, COMMAND_ACTIONS))
    success: bool = spec(Bool())
    reason: str = spec(REASON, default="")


@register
@dataclass(kw_only=True)
class Histogram(Message):
    """``local/histogram``: the VFH polar histogram for the ground station.  Sector k covers
    angles [k*alpha, (k+1)*alpha) counter-clockwise from ENU east."""
    TYPE = "histogram"
    alpha: float = spec(Float(1e-3, math.pi))
    magnitudes: np.ndarray = spec(Array("<f4", (None,), max_elems=4096, lo=0.0))
    blocked: np.ndarray = spec(Array("|u1", (None,), max_elems=4096, lo=0, hi=1))
    chosen: float | None = spec(Optional(Float(-TWO_PI, TWO_PI)), default=None)
    target: float | None = spec(Optional(Float(-TWO_PI, TWO_PI)), default=None)
    threshold_low: float = spec(Float(0.0), default=0.0)
    threshold_high: float = spec(Float(0.0), default=0.0)

    def check(self) -> None:
        _same_len("histogram", magnitudes=self.magnitudes, blocked=self.blocked)


@register
@dataclass(kw_only=True)
class Health(Message):
    """``health/<service>``: the 1 Hz heartbeat of a service (its liveliness token is on the same key)."""
    TYPE = "health"
    service: str = spec(NAME)
    host: str = spec(NAME, default="")
    pid: int = spec(Int(0), default=0)
    state: str = spec(Str(16, SERVICE_STATES), default="running")
    uptime_s: float = spec(Float(0.0), default=0.0)
    counters: dict = spec(StrIntMap(), default_factory=dict)
    detail: str = spec(REASON, default="")


@register
@dataclass(kw_only=True)
class SimTruth(Message):
    """``sim/truth`` (sim only): the simulator's ground truth of the vehicle."""
    TYPE = "sim_truth"
    sim_time: float = spec(Float(0.0))
    position: tuple[float, float, float] = spec(Vec(3, -POS, POS))
    velocity: tuple[float, float, float] = spec(Vec(3, -1e3, 1e3))
    yaw: float = spec(Float(-TWO_PI, TWO_PI))
    roll: float = spec(Float(-TWO_PI, TWO_PI), default=0.0)
    pitch: float = spec(Float(-TWO_PI, TWO_PI), default=0.0)
    clearance_m: float = spec(Float(0.0, 1e6), default=1e6)   # airframe edge to nearest obstacle
    realtime_factor: float = spec(Float(0.0, 1e4), default=1.0)


@register
@dataclass(kw_only=True)
class SimEvent(Message):
    """``sim/events`` (sim only): collisions, pop-up obstacles, scenario milestones."""
    TYPE = "sim_event"
    kind: str = spec(Str(16, SIM_EVENT_KINDS))
    sim_time: float = spec(Float(0.0), default=0.0)
    position: tuple[float, float, float] | None = spec(Optional(Vec(3, -POS, POS)), default=None)
    detail: str = spec(REASON, default="")
    #: ``popup``: the obstacle's heading as placed (it is turned across the path it blocks)
    yaw: float | None = spec(Optional(Float(-10.0, 10.0)), default=None)


def all_types() -> Mapping[str, type[Message]]:
    return dict(REGISTRY)
