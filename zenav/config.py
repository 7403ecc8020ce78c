"""Host configuration: one TOML file per host, plus ``--set a.b.c=value`` overrides.

    [host]
    name = "onboard"            # shown by `zenav status`
    vehicle = "uav1"

    [router]                    # this host's Zenoh router (`zenav router`)
    listen = ["tcp/127.0.0.1:7447"]
    connect = []                # onboard: the ground router's endpoint(s)
    lease_ms = 1000             # announced link lease (default: 1000 connecting, 2000 accepting;
                                # deploy/routercfg.py says why)

    [bus]                       # how this host's services reach their router
    connect = ["tcp/127.0.0.1:7447"]

    [services.<name>]           # one table per service, read by that service only
    ...

Missing keys take the defaults below; unknown top-level tables are an error (a typo must
not silently fall back to a default), and so are unknown keys of a service's table (each
service's settings class names its keys: :func:`zenav.settings.load`).
"""

from __future__ import annotations

import copy
import os
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav import DEFAULT_VEHICLE
from zenav.keys import check_name

DEFAULT_ROUTER_PORT = 7447

DEFAULTS: dict[str, Any] = {
    "host": {"name": "local", "vehicle": DEFAULT_VEHICLE},
    # router.lease_ms: its default depends on the router's role (zenav.deploy.routercfg)
    "router": {"listen": [f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"], "connect": []},
    "bus": {"connect": [f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"], "mode": "client",
            "lease_ms": 1000, "shared_memory": False},
    "services": {},
}


class ConfigError(ValueError):
    pass


def data_dir() -> Path:
    """Where services keep state (the mapper's map, recordings without an ``out_dir``):
    ``$ZENAV_DATA``, else ``$XDG_DATA_HOME/zenav``, else ``~/.local/share/zenav``.  ``zenav sim``
    points it into its ``--out`` folder unless it is set."""
    if os.environ.get("ZENAV_DATA"):
        return Path(os.environ["ZENAV_DATA"])
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "zenav"


def coerce(value: Any, like: Any, where: str) -> Any:
    """``value`` as the type of ``like`` (a setting's default: bool, int, float or str; any
    other default passes the value through), or ConfigError naming ``where`` (the key) and
    the value: a setting of the wrong type must say which setting it is."""
    try:
        if isinstance(like, bool):
            if not isinstance(value, bool):
                raise TypeError("expected true/false")
            return value
        if isinstance(like, int):
            if isinstance(value, bool) or float(value) != int(value):
                raise TypeError("expected an integer")
            return int(value)
        if isinstance(like, float):
            if isinstance(value, bool):
                raise TypeError("expected a number")
            return float(value)
        if isinstance(like, str):
            if not isinstance(value, str):
                raise TypeError("expected a string")
            return value
        return value
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{where}: {value!r}: {exc}") from None


def _merge(base: dict, over: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v, f"{where}{k}.")
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_override(item: str) -> tuple[list[str], Any]:
    """``services.lidar.rate_hz=10`` -> (["services", "lidar", "rate_hz"], 10).  The value is
    read as a TOML value (numbers, booleans, quoted strings, arrays); anything else is a string."""
    if "=" not in item:
        raise ConfigError(f"override {item!r} is not KEY=VALUE")
    path, raw = item.split("=", 1)
    keys = [p for p in path.strip().split(".") if p]
    if not keys:
        raise ConfigError(f"override {item!r} has an empty key")
    try:
        value = tomllib.loads(f"x = {raw.strip()}")["x"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return keys, value


def _set(d: dict, keys: list[str], value: Any) -> None:
    for k in keys[:-1]:
        d = d.setdefault(k, {})
        if not isinstance(d, dict):
            raise ConfigError(f"cannot set {'.'.join(keys)}: {k} is not a table")
    d[keys[-1]] = value


@dataclass
class HostConfig:
    data: dict[str, Any]
    path: Path | None = None
    base_dir: Path = field(default_factory=Path.cwd)

    @property
    def host(self) -> str:
        return str(self.data["host"]["name"])

    @property
    def vehicle(self) -> str:
        return str(self.data["host"]["vehicle"])

    @property
    def router(self) -> dict[str, Any]:
        return self.data["router"]

    @property
    def bus(self) -> dict[str, Any]:
        return self.data["bus"]

    def service(self, name: str) -> dict[str, Any]:
        """The ``[services.<name>]`` table (empty when absent)."""
        return copy.deepcopy(self.data["services"].get(name, {}))

    def resolve(self, p: str | Path) -> Path:
        """A path from the config, relative to the config file's folder."""
        p = Path(p).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)


def load(path: str | Path | None = None, overrides: Iterable[str] = (),
         vehicle: str | None = None) -> HostConfig:
    data: dict[str, Any] = {}
    base_dir = Path.cwd()
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        base_dir = path.resolve().parent
    unknown = set(data) - set(DEFAULTS)
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {', '.join(sorted(unknown))} "
                          f"(known: {', '.join(DEFAULTS)})")
    merged = _merge(DEFAULTS, data)
    for item in overrides:
        keys, value = parse_override(item)
        _set(merged, keys, value)
    if vehicle:
        merged["host"]["vehicle"] = vehicle
    check_name(merged["host"]["vehicle"], "vehicle name")
    for sect in ("router", "bus"):
        for k in ("listen", "connect"):
            v = merged[sect].get(k, [])
            if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
                raise ConfigError(f"{sect}.{k} must be a list of endpoint strings")
    return HostConfig(merged, Path(path) if path else None, base_dir)
