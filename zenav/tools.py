"""What every `zenav` command-line tool shares: the common options, the host config they name,
and a short-lived bus session.  deploy/cli.py and the recorder's commands both use it (the
recorder's cli used to import deploy/cli.py, which imports it back)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from zenav import DEFAULT_VEHICLE
from zenav import config as zconfig


def common_arguments(p: argparse.ArgumentParser) -> None:
    """--config, --vehicle, --set and --connect."""
    p.add_argument("--config", help="host config TOML (default: built-in single-host defaults)")
    p.add_argument("--vehicle", default=None, help=f"vehicle name (default {DEFAULT_VEHICLE})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set services.lidar.source=replay")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint for this command (overrides bus.connect)")


def load_config(args: argparse.Namespace, extra: Sequence[str] = ()) -> zconfig.HostConfig:
    """The host config the common options name."""
    over = list(args.overrides) + list(extra)
    if getattr(args, "connect", None):
        over.append("bus.connect=" + json.dumps(args.connect))
    return zconfig.load(args.config, over, vehicle=args.vehicle)


def tool_bus(cfg: zconfig.HostConfig, timeout_ms: int = 3000) -> Any:
    """A short-lived client session for CLI tools: fails fast when no router is up."""
    from zenav.bus import Bus, BusConfig
    bc = BusConfig.from_table(cfg.bus, connect_timeout_ms=timeout_ms)
    try:
        return Bus(bc)
    except Exception as exc:
        raise SystemExit(f"zenav: cannot reach a router at {', '.join(bc.connect)} ({exc}).\n"
                         f"Is `zenav router` (or `zenav up ...`) running?") from None
