"""JSON Schemas of the zenav message types, embedded in every MCAP recording.

MCAP stores one schema per channel.  zenav payloads are msgpack maps (see zenav/messages.py);
the schema embedded for a type is a JSON Schema (draft 2020-12) of that decoded map, derived
from the field specs of the message class, so a recording can be understood (and decoded by
any msgpack reader) without the zenav code that wrote it.  The type name and its schema
version travel with it (``zenav.<type>.v<N>``).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from zenav import messages as m

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "msgpack"


def schema_name(cls: type[m.Message]) -> str:
    """``zenav.vehicle_state.v1``."""
    return f"zenav.{cls.TYPE}.v{cls.VERSION}"


def _spec_schema(spec: m.Spec) -> dict[str, Any]:
    if isinstance(spec, m.Float):
        out: dict[str, Any] = {"type": "number"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if isinstance(spec, m.Int):
        out = {"type": "integer"}
        if spec.lo is not None:
            out["minimum"] = spec.lo
        if spec.hi is not None:
            out["maximum"] = spec.hi
        return out
    if isinstance(spec, m.Bool):
        return {"type": "boolean"}
    if isinstance(spec, m.Str):
        out = {"type": "string", "maxLength": spec.max_len}
        if spec.choices:
            out["enum"] = list(spec.choices)
        return out
    if isinstance(spec, m.Vec):
        return {"type": "array", "items": _spec_schema(spec.item), "minItems": spec.n,
                "maxItems": spec.n}
    if isinstance(spec, m.Array):
        return {"type": "object", "description":
                f"numpy array: raw little-endian {spec.dtype.str} bytes, shape "
                f"{[s if s is not None else 'n' for s in spec.shape]}, at most {spec.max_elems} elements"
                + ("; +inf is a legal value (a marker, e.g. no return)" if spec.posinf else ""),
                "properties": {"dtype": {"const": spec.dtype.str},
                               "shape": {"type": "array", "items": {"type": "integer"},
                                         "minItems": len(spec.shape), "maxItems": len(spec.shape)},
                               "data": {"type": "string", "contentEncoding": "binary"}},
                "required": ["dtype", "shape", "data"]}
    if isinstance(spec, m.Optional):
        return {"anyOf": [{"type": "null"}, _spec_schema(spec.inner)]}
    if isinstance(spec, m.StrIntMap):
        return {"type": "object", "additionalProperties": {"type": "integer"},
                "maxProperties": spec.max_items}
    if isinstance(spec, m.Tiles):
        return {"type": "array", "maxItems": spec.max_tiles, "description":
                "map tiles (ix, iy) on the world-anchored tile lattice; data is the "
                "zlib-compressed int8 cells (row-major h x w, row 0 south)",
                "items": {"type": "object", "required": ["ix", "iy", "h", "w", "data"],
                          "properties": {k: {"type": "integer"} for k in ("ix", "iy", "h", "w")}
                          | {"data": {"type": "string", "contentEncoding": "binary"}}}}
    return {"description": type(spec).__name__}


def json_schema(cls: type[m.Message]) -> dict[str, Any]:
    """The JSON Schema of one message type's msgpack map."""
    props: dict[str, Any] = {"_t": {"const": cls.TYPE}, "v": {"const": cls.VERSION}}
    for f in dataclasses.fields(cls):
        sch = _spec_schema(f.metadata["spec"])
        props[f.name] = sch
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": schema_name(cls),
            "description": (cls.__doc__ or "").strip(),
            "type": "object", "properties": props,
            "required": list(props), "additionalProperties": False}


def schema_bytes(cls: type[m.Message]) -> bytes:
    return json.dumps(json_schema(cls), sort_keys=True).encode()
