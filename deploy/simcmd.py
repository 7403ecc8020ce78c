"""`zenav sim`: the all-in-one simulated mission.

Until every part of the sim profile exists (the mission is issue 12), this starts the parts
that do exist with the real supervisor and the real two-router topology, checks that each
one comes up and stays up (liveliness + heartbeat), says what is missing, and writes
``OUT/report.json``.  It exits 0 when every existing part ran healthily.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

from deploy.supervisor import Supervisor, load_profile
from zenav import config as zconfig
from zenav.bus import Bus, BusConfig
from zenav.keys import Keys


def run_sim(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    extra = {"sim": ["--scenario", args.scenario, "--seed", str(args.seed)]}
    profile = load_profile("sim", extra_args=extra)
    missing = profile.missing
    present = [c for c in profile.children if not c.missing]
    print(f"zenav sim: scenario {args.scenario}, seed {args.seed}")
    if missing:
        print("zenav sim: the full mission is not available yet; missing parts:")
        for c in missing:
            print(f"  - {c.name}: {c.missing}")
        print(f"zenav sim: running the {len(present)} parts that exist for {args.duration:.0f} s "
              f"(logs in {out / 'logs'})")
    sup = Supervisor(profile, log_dir=out / "logs")
    t = threading.Thread(target=sup.run, name="supervisor", daemon=True)
    t.start()
    onboard = next(h for h in profile.children if h.name == "onboard/router")
    cfg = zconfig.load(onboard.config)
    keys = Keys(cfg.vehicle)
    expected = {keys.health(c.name.split("/", 1)[1] if not c.is_router else f"router-{c.host}")
                for c in present}
    seen: dict[str, bool] = {}
    try:
        time.sleep(0.5)
        with Bus(BusConfig.from_section(cfg.bus, connect_timeout_ms=10000)) as bus:
            bus.watch_alive(keys.health_all, lambda k, alive: seen.__setitem__(k, alive))
            t_end = time.monotonic() + args.duration
            last: list[str] = []
            while time.monotonic() < t_end and t.is_alive():
                time.sleep(0.5)
                up = sorted(k.rsplit("/", 1)[1] for k, a in seen.items() if a)
                if up != last:
                    left = t_end - time.monotonic()
                    print(f"  alive: {', '.join(up) or '-'}  ({left:.0f} s left)", flush=True)
                    last = up
            alive_at_end = {k for k, a in seen.items() if a}
    finally:
        sup.stopping.set()
        t.join(timeout=30)
    restarts = {c.spec.name: c.restarts for c in sup.children if c.restarts}
    not_up = sorted(k.rsplit("/", 1)[1] for k in expected - alive_at_end)
    healthy = not not_up and not restarts
    report = {
        "success": False, "mission": "not available" if missing else "not run",
        "scenario": args.scenario, "seed": args.seed,
        "missing": [{"part": c.name, "why": c.missing} for c in missing],
        "ran": [c.name for c in present], "not_alive": not_up, "restarts": restarts,
        "parts_healthy": healthy,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(f"zenav sim: {len(present) - len(not_up)}/{len(present)} existing parts alive at the end"
          + (f"; not alive: {', '.join(not_up)}" if not_up else "")
          + (f"; restarted: {restarts}" if restarts else ""))
    print(f"zenav sim: report in {out / 'report.json'}"
          + ("; mission not flown (parts missing)" if missing else ""))
    return 0 if healthy else 1
