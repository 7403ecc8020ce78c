"""Settings as frozen dataclasses: each setting's one default, unit, range and help in one place.

A service's ``[services.<name>]`` table maps 1:1 onto a frozen dataclass whose fields are the
config keys; a nested dataclass field is a sub-table (``[services.local_planner.vfh]``).
Declare each field with :func:`setting`::

    @dataclass(frozen=True)
    class RecorderSettings(Settings):
        flush_period_s: float = setting(0.5, "a crash loses at most this much", unit="s", gt=0)
        compression: str = setting("zstd", "MCAP chunk compression", choices=("zstd", "lz4", "none"))

:func:`load` builds one from a config table: unknown keys are refused (a typo must not fall
back to a default silently), values are coerced to the field's type and checked against its
range, absent keys keep their defaults; every error is a :class:`ConfigError` (also importable
as ``zenav.config.ConfigError``) naming the key, its value and what was expected.
:func:`markdown` writes the table of a settings class for the docs (``docs/configuration.md``
is generated from them, the host file's tables included: ``python -m zenav.deploy.docgen
--write``, and a test fails when it is stale).

This module imports nothing of Zenoh: cores may hold their settings classes.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import MISSING, Field, dataclass, fields, is_dataclass
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that cannot be used: the message names the key, the value and
    what was expected."""


_META = "zenav"


@dataclass(frozen=True)
class Meta:
    """What :func:`setting` records about one field."""
    help: str
    unit: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple[Any, ...] | None = None
    parse: Callable[[Any], Any] | None = None      # a custom reader of the raw config value
    doc_default: str | None = None                  # the default as the docs should show it


def setting(default: Any = MISSING, help: str = "", *, unit: str = "", ge: float | None = None,
            gt: float | None = None, le: float | None = None, lt: float | None = None,
            choices: tuple[Any, ...] | None = None, parse: Callable[[Any], Any] | None = None,
            factory: Callable[[], Any] | None = None, doc_default: str | None = None) -> Any:
    """A settings field: its default (or ``factory`` for a nested table), a one-line ``help``,
    its ``unit`` and its range (``ge``/``gt``/``le``/``lt``, ``choices``), checked by
    :func:`check` whether the settings come from a file or from code.  ``parse`` turns the
    raw config value into the field's value (for a value with several spellings)."""
    if not help:
        raise TypeError("a setting needs its help text")
    meta = {_META: Meta(help=help, unit=unit, ge=ge, gt=gt, le=le, lt=lt,
                        choices=tuple(choices) if choices is not None else None, parse=parse,
                        doc_default=doc_default)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    if isinstance(default, (list, dict, set)):
        raise TypeError("a mutable default is shared by every instance: use a tuple")
    return dataclasses.field(default=default, metadata=meta)


def meta(f: Field) -> Meta:
    m = f.metadata.get(_META)
    if m is None:
        raise TypeError(f"field {f.name!r} is not declared with zenav.settings.setting()")
    return m


class Settings:
    """Base of the settings dataclasses: checks every field's range on construction."""

    def __post_init__(self) -> None:
        check(self)


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _table(tp: Any) -> type | None:
    """The settings class of a sub-table field: ``tp`` itself, or ``X`` of an optional ``X |
    None`` (a table that is off unless present); None for a plain value."""
    if isinstance(tp, type) and is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and isinstance(args[0], type) and is_dataclass(args[0]):
            return args[0]
    return None


def check(obj: Any, where: str = "") -> None:
    """Raise ConfigError when a field is outside its declared range or choices."""
    for f in fields(obj):
        m = f.metadata.get(_META)
        if m is None:
            continue
        v = getattr(obj, f.name)
        name = f"{where}{f.name}"
        if m.choices is not None and v not in m.choices:
            raise ConfigError(f"{name} = {v!r}: must be one of {', '.join(map(repr, m.choices))}")
        bounds = [(m.ge, ">=", lambda a, b: a >= b), (m.gt, ">", lambda a, b: a > b),
                  (m.le, "<=", lambda a, b: a <= b), (m.lt, "<", lambda a, b: a < b)]
        for bound, word, ok in bounds:
            if bound is None or v is None:
                continue
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if isinstance(x, bool) or not isinstance(x, (int, float)):
                    continue
                if math.isnan(x) or not ok(x, bound):
                    unit = f" {m.unit}" if m.unit else ""
                    raise ConfigError(f"{name} = {v!r}: must be {word} {bound:g}{unit}")


def check_vehicle_names(names: tuple[str, ...], key: str = "vehicles") -> None:
    """A setting that lists vehicles: ConfigError naming the list when a name is not a valid
    vehicle name (:func:`zenav.keys.check_name`)."""
    from zenav import keys as zkeys
    for v in names:
        try:
            zkeys.check_name(v, "vehicle name")
        except zkeys.KeyNameError as exc:
            raise ConfigError(f"{key} = {list(names)!r}: {exc}") from None


def keys(cls: type) -> frozenset[str]:
    """The config keys of a settings class (its field names)."""
    return frozenset(f.name for f in fields(cls))


def load(cls: type[T], table: Mapping[str, Any] | None, where: str) -> T:
    """Settings of class ``cls`` from a config table (``where`` names it in errors, e.g.
    ``services.lidar``).  Unknown keys, values of the wrong type and values out of range raise
    ConfigError; absent keys keep their defaults."""
    table = dict(table or {})
    known = keys(cls)
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"unknown {where} setting(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    hints = _hints(cls)
    kw: dict[str, Any] = {}
    for f in fields(cls):
        if f.name not in table or not f.init:
            continue
        raw, tp, key = table[f.name], hints[f.name], f"{where}.{f.name}"
        m = f.metadata.get(_META)
        sub = _table(tp)
        if sub is not None:
            if not isinstance(raw, Mapping):
                raise ConfigError(f"{key}: expected a table, got {raw!r}")
            kw[f.name] = load(sub, raw, key)
        elif m is not None and m.parse is not None:
            try:
                kw[f.name] = m.parse(raw)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{key} = {raw!r}: {exc}") from None
        else:
            kw[f.name] = coerce(raw, tp, key)
    try:
        out = cls(**kw)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return out


def coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` (a TOML value) as type ``tp`` (bool, int, float, str, a Literal, an optional,
    a tuple of those), or ConfigError naming ``where``."""
    def bad(what: str) -> ConfigError:
        return ConfigError(f"{where} = {value!r}: expected {what}")

    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(value, a, where)
            except ConfigError:
                pass
        raise bad(" or ".join(_type_name(a) for a in args if a is not type(None)))
    if origin is typing.Literal:
        if value not in args:
            raise bad("one of " + ", ".join(map(repr, args)))
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad("an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise bad(f"an array of {len(args)}")
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))) if args else tuple(value)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise bad("a table")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
            raise bad("an integer")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    return value


def _type_name(tp: Any) -> str:
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


# --------------------------------------------------------------------------- documentation

def rows(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key, default, unit, help) of every setting, nested tables flattened as ``table.key``."""
    out: list[tuple[str, str, str, str]] = []
    hints = _hints(cls)
    for f in fields(cls):
        m = f.metadata.get(_META)
        if m is None:
            continue
        sub = _table(hints[f.name])
        if sub is not None:
            out += rows(sub, f"{prefix}{f.name}.")
            continue
        default = f.default if f.default is not MISSING else (
            f.default_factory() if f.default_factory is not MISSING else None)  # type: ignore[misc]
        shown = m.doc_default if m.doc_default is not None else _toml(default)
        rng = _range(m)
        out.append((f"{prefix}{f.name}", shown, m.unit, m.help + (f" ({rng})" if rng else "")))
    return out


def _range(m: Meta) -> str:
    if m.choices is not None:
        return "one of " + ", ".join(_toml(c) for c in m.choices)
    parts = [f"{w} {b:g}" for b, w in ((m.ge, ">="), (m.gt, ">"), (m.le, "<="), (m.lt, "<")) if b is not None]
    return ", ".join(parts)


def _toml(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"' if v else '""'
    if isinstance(v, float):
        return "inf" if v == math.inf else f"{v:g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return str(v)


def markdown(cls: type) -> str:
    """The settings of ``cls`` as a markdown table (key, default, unit, meaning)."""
    lines = ["| key | default | unit | meaning |", "|---|---|---|---|"]
    for key, default, unit, help_ in rows(cls):
        cell = help_.replace("|", "\\|")
        lines.append(f"| `{key}` | `{default}` | {unit} | {cell} |")
    return "\n".join(lines)
