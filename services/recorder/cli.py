"""``zenav record | replay | export | plot`` (wired into deploy/cli.py by :func:`add_parsers`).

    zenav record [--out FILE] [--duration S]            every key of the vehicle to MCAP
    zenav record --foxglove [--out FILE]                the same, in the form Foxglove opens
    zenav replay FILE [--speed X] [--key K ...]         re-publish, same order, original timing / X
    zenav export FILE --key K --csv OUT                 CSV of one key
    zenav export FILE --png OUT                         map + trajectory
    zenav export FILE --foxglove OUT                    an MCAP that Foxglove opens as it is
    zenav plot FILE --out PNG                           map + trajectory, setpoints, link state
    zenav record --info FILE                            what a recording holds

Also runnable as ``python -m zenav.services.recorder.cli ...``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from zenav import keys as zkeys
from zenav import tools
from zenav.services.recorder.settings import RecorderSettings

# ------------------------------------------------------------------------------ record

def cmd_record(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.recording.mcapio import McapRecorder
    from zenav.services.recorder.live import LiveRecorder, default_path
    cfg = tools.load_config(args)
    out = Path(args.out) if args.out else default_path("recordings", cfg.vehicle, cfg.host)
    if args.duration is not None and not (args.duration > 0):
        print("zenav record: --duration must be > 0", file=sys.stderr)
        return 2
    if args.foxglove and not args.out:
        out = out.with_name(f"{out.stem}-foxglove.mcap")
    bus = tools.tool_bus(cfg)
    stop = threading.Event()
    prev = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        meta = {"vehicle": cfg.vehicle, "host": cfg.host}
        if args.foxglove:        # converted as it arrives (zenav.recording.foxglove)
            from zenav.recording.foxglove import FoxgloveMcapWriter
            writer: Any = FoxgloveMcapWriter(out, flush_period_s=args.flush_period, metadata=meta)
        else:
            writer = McapRecorder(out, flush_period_s=args.flush_period, metadata=meta)
        rec = LiveRecorder(bus.session, zkeys.Keys(cfg.vehicle).everything, writer)
        print(f"recording {zkeys.Keys(cfg.vehicle).everything} to {out}"
              f"{' for Foxglove' if args.foxglove else ''} (Ctrl-C to stop)", flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.2):
            if deadline is not None and time.monotonic() >= deadline:
                break
        rec.close()
        print(f"{out}: {rec.written} messages, {rec.dropped} dropped", flush=True)
        return 0 if not rec.write_errors else 1
    finally:
        for s, h in prev.items():
            signal.signal(s, h)
        bus.close()


def cmd_info(path: str) -> int:
    from zenav.recording.mcapio import RecordingError, read_all, summarize
    try:
        recs, res = read_all(path)
    except (RecordingError, OSError) as exc:
        print(f"zenav record --info: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"file": path, "messages": len(recs), "truncated": res.truncated,
                      "reason": res.reason, "metadata": res.metadata,
                      "keys": summarize(recs)}, indent=2))
    return 0


# ------------------------------------------------------------------------------ replay

def cmd_replay(args: argparse.Namespace, rest: list[str]) -> int:
    import zenoh

    from zenav.bus import BULK, CONTROL
    from zenav.recording.mcapio import read_all
    from zenav.recording.replay import check_speed, replay
    try:
        check_speed(args.speed)
        recs, res = read_all(args.file)
    except (ValueError, OSError) as exc:
        print(f"zenav replay: {exc}", file=sys.stderr)
        return 2
    if res.truncated:
        print(f"zenav replay: {args.file} ends early ({res.reason}); replaying the "
              f"{len(recs)} messages before the cut", file=sys.stderr)
    wanted = list(args.key or [])
    if wanted:
        recs = [r for r in recs if any(r.key == k or r.key.split("/", 2)[-1] == k.strip("/")
                                       for k in wanted)]
    if args.as_vehicle:
        try:
            zkeys.check_name(args.as_vehicle, "vehicle name")
        except zkeys.KeyNameError as exc:
            print(f"zenav replay: {exc}", file=sys.stderr)
            return 2
    cfg = tools.load_config(args)
    bus = tools.tool_bus(cfg)
    pubs: dict[str, Any] = {}
    stop = threading.Event()
    prev = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}

    def publish(r: Any) -> None:
        key = _retarget(r.key, args.as_vehicle)
        pub = pubs.get(key)
        if pub is None:
            prio = zenoh.Priority.DATA           # one priority: Zenoh keeps the global order
            if args.key_priorities:              # live-like: control ahead of bulk (per-key order only)
                try:
                    prio = BULK if zkeys.info(key).traffic == "bulk" else CONTROL
                except zkeys.KeyNameError:
                    prio = BULK
            pub = bus.session.declare_publisher(key, priority=prio,
                                                congestion_control=zenoh.CongestionControl.BLOCK)
            pubs[key] = pub
        pub.put(r.payload)

    try:
        if args.wait_s > 0:   # let subscribers' routes establish before the first sample
            stop.wait(args.wait_s)
        progress = _progress(len(recs), args.quiet)
        st = replay(recs, publish, speed=args.speed, should_stop=stop.is_set,
                    on_progress=progress.update if progress else None)
        if progress:
            progress.close()
        print(f"replayed {st.published}/{len(recs)} messages in {st.duration_s:.2f} s "
              f"(speed {args.speed:g}, max lateness {st.late_max_s * 1e3:.1f} ms, "
              f"{st.failed} failed)", flush=True)
        return 0 if st.failed == 0 else 1
    finally:
        for s, h in prev.items():
            signal.signal(s, h)
        for p in pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        bus.close()


def _retarget(key: str, vehicle: str | None) -> str:
    """The key with another vehicle name (``--as-vehicle``)."""
    if not vehicle:
        return key
    parts = key.split("/", 2)
    return "/".join([parts[0], vehicle, parts[2]]) if len(parts) == 3 else key


def _progress(total: int, quiet: bool) -> Any:
    if quiet or total < 1 or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="msg", desc="replay")


# ------------------------------------------------------------------------------ export / plot

def cmd_export(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.recording.mcapio import RecordingError, read_all
    from zenav.services.recorder import export
    if not args.csv and not args.png and not args.foxglove:
        print("zenav export: give --csv OUT (with --key K), --png OUT and/or --foxglove OUT", file=sys.stderr)
        return 2
    if args.csv and not args.key:
        print("zenav export: --csv needs --key K (e.g. fc/state)", file=sys.stderr)
        return 2
    try:
        recs, res = read_all(args.file)
    except (RecordingError, OSError) as exc:
        print(f"zenav export: {exc}", file=sys.stderr)
        return 2
    if res.truncated:
        print(f"zenav export: {args.file} ends early ({res.reason})", file=sys.stderr)
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            n = export.to_csv(recs, args.key, fh)
        print(f"{args.csv}: {n} rows of {args.key}")
        if n == 0:
            keys = sorted({r.key for r in recs})
            print(f"zenav export: no samples of {args.key!r}; the file has: {', '.join(keys)}",
                  file=sys.stderr)
            return 1
    if args.png:
        export.map_png(export.extract_tracks(recs), args.png, title=Path(args.file).name)
        print(f"{args.png}: map and trajectory")
    if args.foxglove:
        from zenav.recording.foxglove import export as foxglove_export
        r = foxglove_export(recs, args.foxglove)
        print(f"{args.foxglove}: {r.outputs} Foxglove messages on {r.channels} channels from {r.messages} "
              f"samples ({r.invalid} invalid) in {r.seconds:.2f} s, {r.bytes / 1e6:.2f} MB")
        bad = {k: v for k, v in r.counters.items() if k.startswith(("unconvertible.", "channels.log_errors"))}
        if bad:
            print(f"zenav export: not converted: {bad}", file=sys.stderr)
    return 0


def cmd_plot(args: argparse.Namespace, rest: list[str]) -> int:
    from zenav.recording.mcapio import RecordingError, read_all
    from zenav.services.recorder import export
    try:
        recs, res = read_all(args.file)
    except (RecordingError, OSError) as exc:
        print(f"zenav plot: {exc}", file=sys.stderr)
        return 2
    out = args.out or str(Path(args.file).with_suffix(".png"))
    tr = export.extract_tracks(recs)
    export.plot_png(tr, out, title=Path(args.file).name + (" (cut off)" if res.truncated else ""))
    src, traj = tr.trajectory()
    print(f"{out}: {len(traj)} trajectory points ({src or 'none'}), {len(tr.setpoints)} setpoints, "
          f"{len(tr.links)} states, map {'yes' if tr.map.ready else 'no'}")
    return 0


# ------------------------------------------------------------------------------ wiring

def add_parsers(subparsers: Any) -> None:
    """Add record, replay, export and plot to the ``zenav`` sub-command parser."""
    common = tools.common_arguments
    s = subparsers.add_parser("record", help="record every key of the vehicle to an MCAP file")
    s.add_argument("--out", help="MCAP file (default recordings/<vehicle>-<host>-<UTC>.mcap)")
    s.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    s.add_argument("--flush-period", type=float, default=RecorderSettings.flush_period_s,
                   help="close a chunk at least this often (s): what a crash can lose")
    s.add_argument("--info", metavar="FILE", help="print what a recording holds and exit")
    s.add_argument("--foxglove", action="store_true",
                   help="record in the form Foxglove opens (its schemas, stamps as times) instead of raw")
    common(s)
    s.set_defaults(fn=lambda a, r: cmd_info(a.info) if a.info else cmd_record(a, r))

    s = subparsers.add_parser("replay", help="re-publish a recording (same order, original timing)")
    s.add_argument("file")
    s.add_argument("--speed", type=float, default=1.0, help="time scale (2: twice as fast; 0: flat out)")
    s.add_argument("--key", action="append", help="only this key (repeatable; area/name or full)")
    s.add_argument("--as-vehicle", default=None, help="publish under another vehicle name")
    s.add_argument("--wait-s", type=float, default=0.5, help="pause before the first sample")
    s.add_argument("--key-priorities", action="store_true",
                   help="publish control keys ahead of bulk ones as live (order then kept per key "
                        "only); default: one priority, so the order of all samples is kept")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    common(s)
    s.set_defaults(fn=cmd_replay)

    s = subparsers.add_parser("export", help="CSV of a key, PNG of map and trajectory, MCAP for Foxglove")
    s.add_argument("file")
    s.add_argument("--key", help="key for --csv, e.g. fc/state")
    s.add_argument("--csv", metavar="OUT")
    s.add_argument("--png", metavar="OUT")
    s.add_argument("--foxglove", metavar="OUT", help="an MCAP that Foxglove opens as it is (its schemas)")
    s.set_defaults(fn=cmd_export)

    s = subparsers.add_parser("plot", help="trajectory over the map, setpoints and link state")
    s.add_argument("file")
    s.add_argument("--out", metavar="PNG", help="default: FILE with .png")
    s.set_defaults(fn=cmd_plot)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zenav", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_parsers(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(argv)
    return int(args.fn(args, []) or 0)


if __name__ == "__main__":
    sys.exit(main())
