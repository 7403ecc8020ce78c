"""zenav.settings: one default per setting, loaded and checked by one function."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from zenav.config import ConfigError
from zenav.settings import Settings, load, markdown, rows, setting


@dataclass(frozen=True)
class Inner(Settings):
    gain: float = setting(0.5, "a gain", unit="1/s", ge=0)
    names: tuple[str, ...] = setting((), "some names")


def _never(v: object) -> float | None:
    if v is False or v == "never":
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError("expected seconds, false or \"never\"")
    return float(v)


@dataclass(frozen=True)
class Outer(Settings):
    rate_hz: float = setting(10.0, "how often", unit="Hz", gt=0)
    count: int = setting(3, "how many", ge=1, le=10)
    mode: Literal["a", "b"] = setting("a", "which", choices=("a", "b"))
    on: bool = setting(True, "whether")
    origin: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "where", unit="m")
    land_after_s: float | None = setting(30.0, "land after", unit="s", gt=0, parse=_never)
    inner: Inner = setting(help="the inner table", factory=Inner)


def test_defaults_come_from_the_fields_and_absent_keys_keep_them():
    s = load(Outer, {}, "services.x")
    assert s == Outer() and s.inner.gain == 0.5 and s.origin == (0.0, 0.0, 0.0)


def test_values_are_coerced_to_the_field_types_and_nested_tables_load():
    s = load(Outer, {"rate_hz": 20, "count": 5.0, "origin": [1, 2, 3], "land_after_s": "never",
                     "inner": {"gain": 2, "names": ["p", "q"]}}, "services.x")
    assert s.rate_hz == 20.0 and isinstance(s.rate_hz, float) and s.count == 5 and isinstance(s.count, int)
    assert s.origin == (1.0, 2.0, 3.0) and s.land_after_s is None
    assert s.inner == Inner(gain=2.0, names=("p", "q"))


@pytest.mark.parametrize("table, says", [
    ({"rate": 1}, "unknown services.x setting(s) rate"),
    ({"inner": {"gian": 1}}, "unknown services.x.inner setting(s) gian"),
    ({"rate_hz": "fast"}, "services.x.rate_hz = 'fast': expected a number"),
    ({"rate_hz": True}, "services.x.rate_hz = True: expected a number"),
    ({"count": 2.5}, "services.x.count = 2.5: expected an integer"),
    ({"on": 1}, "services.x.on = 1: expected true or false"),
    ({"origin": [1, 2]}, "services.x.origin = [1, 2]: expected an array of 3"),
    ({"mode": "c"}, "services.x.mode = 'c': expected one of 'a', 'b'"),
    ({"rate_hz": 0}, "services.x.rate_hz = 0.0: must be > 0 Hz"),
    ({"rate_hz": float("nan")}, "services.x.rate_hz = nan: must be > 0 Hz"),
    ({"count": 11}, "services.x.count = 11: must be <= 10"),
    ({"land_after_s": "soon"}, "services.x.land_after_s = 'soon': expected seconds"),
    ({"land_after_s": -1}, "services.x.land_after_s = -1.0: must be > 0 s"),
    ({"inner": 3}, "services.x.inner: expected a table"),
    ({"inner": {"gain": -1}}, "services.x.inner.gain = -1.0: must be >= 0 1/s"),
])
def test_a_bad_value_is_refused_naming_the_key_the_value_and_what_was_expected(table, says):
    with pytest.raises(ConfigError) as e:
        load(Outer, table, "services.x")
    assert says in str(e.value), str(e.value)


def test_ranges_hold_for_settings_made_in_code_too():
    with pytest.raises(ConfigError, match="count = 0: must be >= 1"):
        Outer(count=0)


def test_a_setting_needs_help_and_an_immutable_default():
    with pytest.raises(TypeError, match="help"):
        setting(1.0)
    with pytest.raises(TypeError, match="tuple"):
        setting([1.0], "a list")


def test_the_docs_table_lists_every_setting_with_default_unit_and_range():
    keys = [r[0] for r in rows(Outer)]
    assert keys == ["rate_hz", "count", "mode", "on", "origin", "land_after_s", "inner.gain", "inner.names"]
    table = markdown(Outer)
    assert "| `rate_hz` | `10` | Hz | how often (> 0) |" in table
    assert "| `mode` | `\"a\"` |  | which (one of \"a\", \"b\") |" in table
    assert "| `inner.gain` | `0.5` | 1/s | a gain (>= 0) |" in table
    assert "| `origin` | `[0, 0, 0]` | m | where |" in table
