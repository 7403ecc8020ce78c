"""A Zenoh client for the deployment tests, run inside a namespace host:

    python tests/netns/probe.py open   --connect EP [--tls DIR NAME]          exit 0 | 3
    python tests/netns/probe.py put    --connect EP [--tls ...] --key goal --count 20
    python tests/netns/probe.py listen --connect EP --key goal --key fc_state --seconds 10
    python tests/netns/probe.py query  --connect EP [--tls ...] --key fc_command
    python tests/netns/probe.py serve  --connect EP --key fc_command --seconds 10

``--key`` names a :class:`zenav.keys.Keys` property (goal, fc_state, path, fc_command, ...), so
no key string is spelled here.  ``--tls DIR NAME`` presents ``DIR/NAME.pem`` / ``DIR/NAME.key``
and trusts ``DIR/ca.pem``; ``--ca`` trusts another CA file (a rogue CA in the tests).
``listen`` prints ``ready`` once subscribed, then one JSON line per sample (key name, time, and
``tag``: ``probe`` for a probe's message, else the message type); ``query`` prints the
number of replies.  Exit status 3: the session could not be opened.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from zenav import messages as m  # noqa: E402
from zenav.bus import Bus, BusConfig  # noqa: E402
from zenav.keys import Keys  # noqa: E402


def sample(key_name: str, i: int) -> m.Message:
    """A valid message for the named key."""
    if key_name == "goal":
        return m.Goal(goal_id=i + 1, x=3.0, y=-2.0, source="probe")
    if key_name == "fc_state":
        return m.VehicleState(seq=i, mode="GUIDED", statustext="probe")
    if key_name == "path":
        return m.Path(seq=i + 1, points=np.array([[0.0, 0.0], [3.0, -2.0]]), planner="probe")
    if key_name == "fc_command":
        return m.Command(action="hold", timeout_s=2.0)
    raise SystemExit(f"probe: no sample message for key {key_name!r}")


def tag(payload: bytes) -> str:
    """Who made a sample: ``probe`` for this script's messages, else the message type."""
    try:
        msg = m.decode_any(payload)
    except m.MessageError as exc:
        return f"invalid: {exc}"
    for field in ("statustext", "source", "planner"):
        if getattr(msg, field, "") == "probe":
            return "probe"
    return msg.TYPE


def open_bus(a: argparse.Namespace) -> Bus:
    extra = {}
    if a.tls:
        d, name = Path(a.tls[0]), a.tls[1]
        extra["transport/link/tls"] = {
            "root_ca_certificate": str(Path(a.ca) if a.ca else d / "ca.pem"),
            "enable_mtls": True,
            "connect_certificate": str(d / f"{name}.pem"),
            "connect_private_key": str(d / f"{name}.key")}
    elif a.ca:
        extra["transport/link/tls"] = {"root_ca_certificate": str(a.ca), "enable_mtls": True}
    cfg = BusConfig(connect=a.connect, connect_timeout_ms=a.timeout_ms, extra=extra)
    try:
        return Bus(cfg)
    except Exception as exc:
        print(f"probe: cannot open: {exc}", flush=True)
        raise SystemExit(3) from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("action", choices=["open", "put", "listen", "query", "serve"])
    p.add_argument("--connect", action="append", required=True)
    p.add_argument("--tls", nargs=2, metavar=("DIR", "NAME"))
    p.add_argument("--ca", help="trust this CA file instead of DIR/ca.pem")
    p.add_argument("--vehicle", default="uav1")
    p.add_argument("--key", action="append", default=[])
    p.add_argument("--count", type=int, default=10)
    p.add_argument("--period", type=float, default=0.1)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--timeout-ms", type=int, default=3000)
    a = p.parse_args(argv)
    keys = Keys(a.vehicle)
    with open_bus(a) as bus:
        if a.action == "open":
            print("opened", flush=True)
        elif a.action == "put":
            time.sleep(0.3)       # let the routers propagate the subscriptions first
            for i in range(a.count):
                for name in a.key:
                    bus.put(getattr(keys, name), sample(name, i))
                time.sleep(a.period)
            print("sent", flush=True)
        elif a.action == "listen":
            for name in a.key:
                bus.session.declare_subscriber(
                    getattr(keys, name),
                    lambda s, n=name: print(json.dumps({"key": n, "t": time.time(),
                                                        "tag": tag(s.payload.to_bytes())}), flush=True))
            print("ready", flush=True)
            time.sleep(a.seconds)
        elif a.action == "query":
            n = 0
            for name in a.key:
                n += len(bus.query(getattr(keys, name), sample(name, 0), m.CommandReply, 3.0))
            print(n, flush=True)
        elif a.action == "serve":
            for name in a.key:
                bus.queryable(getattr(keys, name), m.Command,
                              lambda req: m.CommandReply(action=req.action, success=True))
            print("ready", flush=True)
            time.sleep(a.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
