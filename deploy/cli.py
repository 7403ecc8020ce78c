"""The `zenav` command.

    zenav up PROFILE [--config FILE]        start a host profile under the supervisor
    zenav run SERVICE [--config FILE]       run one service in the foreground
    zenav router [--config FILE]            this host's Zenoh router (--print-config: its JSON5)
    zenav certs [--out DIR] [--days N]      CA + onboard/ground certificates for the TLS link
    zenav status [--watch] [--json]         which services are alive, on which host
    zenav echo KEY [--count N] [--json]     decode and print live messages
    zenav foxglove [--port P] [--layout F]  every vehicle live in Foxglove (ws://127.0.0.1:8765)
    zenav cmd arm|disarm|takeoff ALT|land|hold|goto X Y [Z]|resume
    zenav bench NAME [...]                  benchmarks ({benches})
    zenav record | replay FILE | export FILE | plot FILE    MCAP recordings
    zenav sim [--scenario NAME] [--seed N]  the all-in-one simulated mission
    zenav chaos --scenario NAME|FILE        the mission under link faults; zenav faultproxy

Every command takes --vehicle (default uav1), --config (a host TOML) and --set KEY=VALUE.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from zenav import config as zconfig
from zenav import tools

DEFAULT_GOTO_ALT_M = 1.8     # the mission altitude default (issue 12)


# ----------------------------------------------------------------------------- helpers

# the options, config and bus every command shares (zenav/tools.py)
_common, _load_cfg, _tool_bus = tools.common_arguments, tools.load_config, tools.tool_bus


# ----------------------------------------------------------------------------- run / router / up

def cmd_run(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy import registry
    from zenav.service import run_service
    try:
        cls = registry.load(registry.SERVICES, args.service)
    except registry.Missing as exc:
        print(f"zenav run: {exc}", file=sys.stderr)
        return 3
    sp = argparse.ArgumentParser(prog=f"zenav run {args.service}")
    cls.add_arguments(sp)
    sargs = sp.parse_args(rest)
    cfg = _load_cfg(args, cls.config_overrides(sargs))
    return run_service(cls, cfg)


def cmd_router(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy.router import run_router
    cfg = _load_cfg(args)
    if args.print_config:
        from zenav.deploy.routercfg import router_json5
        print(router_json5(cfg, args.listen, args.router_connect), end="")
        return 0
    return run_router(cfg, args.listen, args.router_connect)


def cmd_certs(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy import certs
    return certs.main(rest)


def cmd_up(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy.supervisor import ProfileError, run_profile
    try:
        return run_profile(args.profile, args.config, args.duration, args.log_dir)
    except (ProfileError, zconfig.ConfigError) as exc:
        print(f"zenav up: {exc}", file=sys.stderr)
        return 2


# ----------------------------------------------------------------------------- status

def _health_snapshot(bus: Any, vehicle_expr: str, listen_s: float) -> dict[str, dict]:
    """Alive services from liveliness, enriched with their last heartbeat."""
    from zenav import keys
    from zenav import messages as m
    beats: dict[str, m.Health] = {}
    expr = keys.all_vehicles("health/*") if vehicle_expr == "*" else keys.Keys(vehicle_expr).health_all
    bus.subscribe(expr, m.Health, lambda h, k: beats.__setitem__(k, h), name="status")
    alive = bus.alive(expr, timeout_s=min(1.0, listen_s))
    deadline = time.monotonic() + listen_s
    while time.monotonic() < deadline and not all(k in beats for k in alive):
        time.sleep(0.05)
    out = {}
    for k in alive:
        veh, _, svc = keys.parse(k)
        h = beats.get(k)
        host = h.host if h else (svc.split("-", 1)[1] if svc.startswith("router-") else "?")
        out[k] = {"vehicle": veh, "service": svc, "host": host, "alive": True,
                  "state": h.state if h else ("running" if svc.startswith("router-") else "?"),
                  "pid": h.pid if h else None, "uptime_s": round(h.uptime_s, 1) if h else None,
                  "detail": h.detail if h else "", "counters": dict(h.counters) if h else {}}
    return out


def _service_class(instance: str) -> Any:
    """The class of a live service named ``instance`` (``recorder-ground`` is the recorder),
    imported with the C libraries' start-up chatter on stdout (pybullet's build time) muted;
    None for a router or an unknown name."""
    from zenav.deploy import registry
    name = instance if instance in registry.SERVICES else instance.rsplit("-", 1)[0]
    if name not in registry.SERVICES or not registry.available(registry.SERVICES[name]):
        return None
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            return registry.load(registry.SERVICES, name)
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _interface(instance: str, counters: dict[str, int]) -> list[dict[str, Any]]:
    """The declared ports of a live service (zenav.interface), each with the heartbeat's
    message count for it (``tx.<key>`` for a publisher, ``rx.<name>`` for a subscriber)."""
    from zenav import interface as zif
    cls = _service_class(instance)
    if cls is None:
        return []
    out = []
    for p, (kind, key, types, notes) in zip(cls.interface, zif.rows(cls.interface), strict=True):
        n = None
        if p.kind == "pub":
            n = counters.get(f"tx.{p.suffix()}")
        elif p.kind == "sub":
            n = counters.get(f"rx.{getattr(p, 'name', '') or p.suffix()}")
        out.append({"kind": kind, "key": key, "types": types, "notes": notes, "messages": n})
    return out


def cmd_status(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav import keys
    cfg = _load_cfg(args)
    veh = "*" if args.all else cfg.vehicle
    with _tool_bus(cfg) as bus:
        if args.watch:
            return _status_watch(bus, veh, args)
        snap = _health_snapshot(bus, veh, args.listen)
    if args.all:
        for r in snap.values():
            r["interface"] = _interface(r["service"], r["counters"])
    if args.json:
        print(json.dumps(sorted(snap.values(), key=lambda r: (r["vehicle"], r["host"], r["service"]))))
        return 0
    if not snap:
        print(f"no zenav service alive for vehicle {veh!r} (is a router and a service running?)")
        return 1
    print(f"{'vehicle':<8} {'host':<10} {'service':<18} {'state':<9} {'pid':>7} {'uptime':>8}  detail")
    for r in sorted(snap.values(), key=lambda r: (r["vehicle"], r["host"], r["service"])):
        up = f"{r['uptime_s']:.0f}s" if r["uptime_s"] is not None else "-"
        print(f"{r['vehicle']:<8} {r['host']:<10} {r['service']:<18} {r['state']:<9} "
              f"{r['pid'] or '-':>7} {up:>8}  {r['detail']}")
        for port in r.get("interface", []):
            n = "" if port["messages"] is None else f"{port['messages']} msgs"
            print(f"{'':<8}   {port['kind']:<6} {port['key']:<22} {port['types']:<15} {n:>11}  {port['notes']}")
    del keys
    return 0


def _status_watch(bus: Any, veh: str, args: argparse.Namespace) -> int:
    from zenav import keys
    expr = keys.all_vehicles("health/*") if veh == "*" else keys.Keys(veh).health_all
    done = threading.Event()
    t_end = None if args.duration is None else time.monotonic() + args.duration

    def on_change(k: str, alive: bool) -> None:
        v, _, svc = keys.parse(k)
        if args.json:
            print(json.dumps({"t": time.time(), "vehicle": v, "service": svc, "alive": alive}), flush=True)
        else:
            print(f"{time.strftime('%H:%M:%S')} {'UP  ' if alive else 'DOWN'} {v}/{svc}", flush=True)

    bus.watch_alive(expr, on_change, history=True)
    try:
        while not done.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            done.wait(0.1)
    except KeyboardInterrupt:
        pass
    return 0


# ----------------------------------------------------------------------------- echo

def _summarise(v: Any) -> str:
    if isinstance(v, np.ndarray):
        if v.size == 0:
            return f"array{list(v.shape)} {v.dtype}"
        return f"array{list(v.shape)} {v.dtype} [{v.min():.4g} .. {v.max():.4g}]"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, tuple):
        return "(" + ", ".join(_summarise(x) for x in v) + ")"
    if isinstance(v, list) and len(v) > 4:
        return f"[{len(v)} items]"
    return repr(v)


def format_message(key: str, msg: Any) -> str:
    import dataclasses
    lines = [f"--- {key}  ({msg.TYPE} v{msg.VERSION}, stamp {msg.stamp:.3f})"]
    for f in dataclasses.fields(msg):
        if f.name != "stamp":
            lines.append(f"  {f.name}: {_summarise(getattr(msg, f.name))}")
    return "\n".join(lines)


def cmd_echo(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav import keys
    from zenav import messages as m
    cfg = _load_cfg(args)
    k = keys.Keys(cfg.vehicle)
    key = k.expand(args.key)
    types: tuple = tuple(m.REGISTRY.values())
    try:
        types = keys.info(key).types
    except keys.KeyNameError:
        pass  # a wildcard expression: accept any zenav message
    got: list[tuple[str, Any]] = []
    cond = threading.Condition()

    def on_msg(msg: Any, key_: str) -> None:
        with cond:
            got.append((key_, msg))
            cond.notify_all()

    printed = 0
    with _tool_bus(cfg) as bus:
        bus.subscribe(key, types, on_msg, name="echo")
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        try:
            while args.count is None or printed < args.count:
                with cond:
                    while not got:
                        left = None if deadline is None else deadline - time.monotonic()
                        if left is not None and left <= 0:
                            print(f"zenav echo: no message on {key} within {args.timeout} s",
                                  file=sys.stderr)
                            return 1
                        cond.wait(0.2 if left is None else min(0.2, left))
                    batch, got[:] = list(got), []
                for key_, msg in batch:
                    if args.count is not None and printed >= args.count:
                        break
                    if args.json:
                        d = msg.to_jsonable()
                        d["key"] = key_
                        print(json.dumps(d, allow_nan=False), flush=True)
                    else:
                        print(format_message(key_, msg), flush=True)
                    printed += 1
        except KeyboardInterrupt:
            pass
    return 0


# ----------------------------------------------------------------------------- foxglove

def cmd_foxglove(args: argparse.Namespace, rest: list[str]) -> int:
    """The foxglove service in the foreground (as `zenav run foxglove`), or --layout: write
    the Foxglove layout of --vehicle and exit."""
    if args.layout:
        from pathlib import Path

        from zenav.foxglove import layout_json
        vehicle = _load_cfg(args).vehicle
        Path(args.layout).write_text(layout_json(vehicle))
        print(f"{args.layout}: Foxglove layout of {vehicle}")
        return 0
    from zenav.deploy import registry
    from zenav.service import run_service
    cls = registry.load(registry.SERVICES, "foxglove")
    return run_service(cls, _load_cfg(args, cls.config_overrides(args)))


# ----------------------------------------------------------------------------- cmd

def cmd_cmd(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav import keys
    from zenav import messages as m
    cfg = _load_cfg(args)
    a = args.action
    vals = [float(v) for v in args.values]
    try:
        if a == "takeoff":
            if len(vals) != 1:
                raise ValueError("takeoff needs an altitude: zenav cmd takeoff 2.0")
            c = m.Command(action=a, altitude=vals[0], timeout_s=args.timeout)
        elif a == "goto":
            if len(vals) not in (2, 3):
                raise ValueError("goto needs X Y [Z] (ENU metres)")
            z = vals[2] if len(vals) == 3 else DEFAULT_GOTO_ALT_M
            c = m.Command(action=a, target=(vals[0], vals[1], z), timeout_s=args.timeout)
        else:
            if vals:
                raise ValueError(f"{a} takes no values")
            c = m.Command(action=a, timeout_s=args.timeout)
        c.encode()
    except (ValueError, m.MessageError) as exc:
        print(f"zenav cmd: {exc}", file=sys.stderr)
        return 2
    from zenav import commands
    with _tool_bus(cfg) as bus:
        r, attempts = commands.send(bus, keys.Keys(cfg.vehicle).fc_command, c)
    if r is None:
        print(f"zenav cmd {a}: no reply from fc_bridge within {args.timeout + commands.REPLY_MARGIN_S:.0f} s, "
              f"{attempts} attempt(s) (is fc_bridge running for vehicle {cfg.vehicle!r}?)", file=sys.stderr)
        return 2
    print(f"{a}: {'ok' if r.success else 'REFUSED'}" + (f" ({r.reason})" if r.reason else ""))
    return 0 if r.success else 1


# ----------------------------------------------------------------------------- bench / sim

def cmd_bench(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy import registry
    try:
        fn = registry.load(registry.BENCHES, args.name)
    except registry.Missing as exc:
        print(f"zenav bench: {exc}", file=sys.stderr)
        return 3
    return int(fn(rest) or 0)


def cmd_chaos(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy.chaos import run_chaos
    try:
        return run_chaos(args)
    except ValueError as exc:
        print(f"zenav chaos: {exc}", file=sys.stderr)
        return 2


def cmd_faultproxy(args: argparse.Namespace, rest: list[str]) -> int:
    import logging
    import signal as _signal

    from zenav.deploy.faultproxy import FaultProxy, load_schedule
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    host, _, port = args.target.rpartition(":")
    proxy = FaultProxy(("127.0.0.1", args.listen), (host or "127.0.0.1", int(port)),
                       on_transition=lambda ev: print(json.dumps(ev), flush=True)).start()
    done = threading.Event()
    _signal.signal(_signal.SIGTERM, lambda *_: done.set())
    _signal.signal(_signal.SIGINT, lambda *_: done.set())
    try:
        if args.mode:
            proxy.set(args.mode)
        if args.schedule:
            t = proxy.run_schedule(load_schedule(args.schedule))
            while t.is_alive() and not done.wait(0.2):
                pass
        done.wait()
    finally:
        proxy.close()
    return 0


def cmd_sim(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.deploy.simcmd import run_sim
    return run_sim(args)


# ----------------------------------------------------------------------------- main

def _autopilot_options(s: argparse.ArgumentParser) -> None:
    """What flies the simulated vehicle (zenav sim, zenav chaos): zenav.deploy.simcmd.autopilot_args."""
    s.add_argument("--autopilot", choices=["emulated", "ardupilot-sitl"], default=None,
                   help="what flies: the emulated autopilot (default) or real ArduCopter firmware, SITL, "
                        "with the simulator as its physics")
    s.add_argument("--sitl", default=None, metavar="PATH",
                   help="the ArduCopter SITL binary (default: [services.sim] sitl)")
    s.add_argument("--speedup", type=float, default=None,
                   help="SITL's --speedup: fly N times faster than real time (lockstep)")


def build_parser() -> argparse.ArgumentParser:
    from zenav.deploy import registry
    benches = ", ".join(registry.BENCHES)      # the registry is the one list of them
    p = argparse.ArgumentParser(prog="zenav", description=(__doc__ or "").replace("{benches}", benches),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("up", help="start a host profile (onboard, ground, sim or a file)")
    s.add_argument("profile")
    s.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    s.add_argument("--log-dir", default=None, help="write each child's output to DIR/<name>.log")
    _common(s)
    s.set_defaults(fn=cmd_up)

    s = sub.add_parser("run", help="run one service in the foreground", add_help=True)
    s.add_argument("service")
    _common(s)
    s.set_defaults(fn=cmd_run, passthrough=True)

    s = sub.add_parser("router", help="run this host's Zenoh router")
    s.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    s.add_argument("--router-connect", action="append", default=None, metavar="ENDPOINT",
                   help="another router to connect to (the inter-host link)")
    s.add_argument("--print-config", action="store_true",
                   help="print the generated Zenoh router configuration (JSON5) and exit")
    _common(s)
    s.set_defaults(fn=cmd_router)

    # certs parses its own options (and --help), like bench: building this parser must not
    # import cryptography, since every service process starts through it
    s = sub.add_parser("certs", help="create a CA and the onboard/ground certificates for TLS",
                       add_help=False)
    s.set_defaults(fn=cmd_certs, passthrough=True)

    s = sub.add_parser("status", help="which services are alive on which host")
    s.add_argument("--watch", action="store_true", help="print services appearing / disappearing")
    s.add_argument("--duration", type=float, default=None, help="with --watch: stop after S seconds")
    s.add_argument("--json", action="store_true")
    s.add_argument("--all", action="store_true",
                   help="every vehicle on the network, and under each service the keys it declares "
                        "(publishes, subscribes, serves, queries, watches) with its message counts")
    s.add_argument("--listen", type=float, default=1.2, help="seconds to gather heartbeats")
    _common(s)
    s.set_defaults(fn=cmd_status)

    s = sub.add_parser("echo", help="decode and print live messages on a key")
    s.add_argument("key", help="e.g. fc/state or zenav/uav1/fc/state (wildcards allowed)")
    s.add_argument("--count", type=int, default=None)
    s.add_argument("--json", action="store_true")
    s.add_argument("--timeout", type=float, default=None, help="give up after S seconds without a message")
    _common(s)
    s.set_defaults(fn=cmd_echo)

    s = sub.add_parser("foxglove", help="serve every vehicle live to Foxglove (WebSocket protocol)")
    s.add_argument("--host", help="address to listen on (default 127.0.0.1)")
    s.add_argument("--port", type=int, help="port to listen on (default 8765; 0: any free port)")
    s.add_argument("--layout", metavar="FILE", help="write the Foxglove layout of --vehicle to FILE and exit")
    _common(s)
    s.set_defaults(fn=cmd_foxglove)

    s = sub.add_parser("cmd", help="operator command to the flight controller bridge")
    s.add_argument("action", choices=["arm", "disarm", "takeoff", "land", "hold", "goto", "resume"],
                   help="resume: hand control back to the local planner after hold / goto")
    s.add_argument("values", nargs="*")
    s.add_argument("--timeout", type=float, default=15.0)
    _common(s)
    s.set_defaults(fn=cmd_cmd)

    s = sub.add_parser("bench", help=f"benchmarks: {benches}",
                       add_help=False)   # --help goes to the benchmark itself
    s.add_argument("name")
    s.set_defaults(fn=cmd_bench, passthrough=True)

    s = sub.add_parser("chaos", help="a sim mission under link faults (dropouts, flapping, kills)")
    s.add_argument("--scenario", required=True,
                   help="dropout-1s, dropout-5s, dropout-30s, flapping, degraded, ground-restart, "
                        "kill-each, or a JSON/TOML scenario file")
    s.add_argument("--mission", default="paper-truck", help="the sim world to fly")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--out", default="out/chaos")
    s.add_argument("--timeout", type=float, default=240.0, help="flight time limit (s)")
    _autopilot_options(s)
    _common(s)
    s.set_defaults(fn=cmd_chaos)

    s = sub.add_parser("faultproxy", help="a TCP fault proxy for the router link, on its own")
    s.add_argument("--listen", type=int, required=True, help="port on 127.0.0.1 the onboard router connects to")
    s.add_argument("--target", required=True, help="HOST:PORT of the ground router")
    s.add_argument("--schedule", default=None, help="JSON/TOML schedule file; without: pass until Ctrl-C")
    s.add_argument("--mode", default=None, help="a fixed mode instead (blackhole, reset, ...)")
    s.set_defaults(fn=cmd_faultproxy)

    from zenav.services.recorder.cli import add_parsers as add_recorder_parsers
    add_recorder_parsers(sub)           # record, replay, export, plot

    s = sub.add_parser("sim", help="the all-in-one simulated mission")
    s.add_argument("--scenario", default="paper-truck")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--out", default="out/sim")
    s.add_argument("--ui", action="store_true")
    s.add_argument("--return-home", action="store_true",
                   help="after the goal, fly back to the take-off point and land there (a loop: "
                        "the mapper closes it, see loop_closures in the report)")
    s.add_argument("--chaos", default=None)
    s.add_argument("--duration", type=float, default=15.0,
                   help="how long to run the parts that exist while the mission is incomplete")
    s.add_argument("--isolated", action="store_true",
                   help="free ports for the routers and MAVLink (run beside another sim)")
    _autopilot_options(s)
    _common(s)
    s.set_defaults(fn=cmd_sim)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = build_parser()
    args, rest = p.parse_known_args(argv)
    if rest and not getattr(args, "passthrough", False):
        p.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        return int(args.fn(args, rest) or 0)
    except zconfig.ConfigError as exc:
        print(f"zenav: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # `zenav echo ... | head`: the reader left; end quietly (as cat does), not with a
        # traceback, and keep the interpreter's final flush from raising again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def script() -> None:
    """The ``zenav`` command (and ``python -m zenav.deploy.cli``, as which the supervisor starts
    every service): :func:`main`, then the process ends without the interpreter's teardown.
    Everything is closed by then (the bus, the files, the children); what the teardown would
    still do is free memory, and for the numba kernels of the mapper and the planner that takes
    half a second, at every service stop and at the end of every ``zenav sim`` (a good part of a
    SITL flight at ``--speedup``).  A command that leaves a non-daemon thread running gets the
    ordinary exit, which waits for it."""
    status = main()
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(status)
    import logging
    logging.shutdown()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):     # a closed pipe: nothing more can be said
            pass
    os._exit(status)


if __name__ == "__main__":
    script()
