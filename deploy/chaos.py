"""`zenav chaos --scenario NAME|FILE [--out DIR]`: a sim mission under link faults.

The sim profile runs as in `zenav sim --isolated`, except that the onboard router reaches the
ground router through a :class:`~zenav.deploy.faultproxy.FaultProxy`.  When the vehicle starts
flying to the goal, the scenario's faults begin: a schedule on the proxy (dropouts, flapping,
a degraded link), the ground host killed and restarted, or every service killed in turn.
The mission (deploy/mission.py) keeps playing the operator throughout.

``OUT/report.json``: ``faults`` (what was applied, with times), ``detect_delay_s`` (link
cut -> the onboard fc_bridge reports ``ground_link`` lost, from the fc/state samples the
ground recovers after the outage; the ground host killed counts as a cut), ``brake_s`` (per
killed local planner or fc_bridge: kill -> the vehicle's horizontal speed at most half its
speed at the kill, or under 0.3 m/s, before the next fault; None: it did not brake),
``brake_delay_s`` (the longest of them), ``fc_link_back_s`` (a killed fc_bridge -> fc/state
from a new bridge that talks to the autopilot: it streams setpoints again),
``resume_delay_s`` (link back -> the ground receives a live fc/state sample again), ``samples_missing`` (fc/state and slam/pose sequence gaps on the
ground, plus unrecoverable misses), ``onboard_bus_gap_s`` (the longest silence of sim/truth at
the onboard recorder while the faults ran: the vehicle's own bus must not stall),
``onboard_stalls`` (each silence of sim/truth over 1.5 s on the onboard router during the
faults, with the router's native stacks taken meanwhile: :mod:`zenav.deploy.stallwatch`),
``respawn_s`` (kill -> back on liveliness, per service), ``collisions`` and ``success``; plus ``timeline.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zenav.deploy.faultproxy import FaultProxy, Step, load_schedule, parse_schedule
from zenav.link import STALE_S

#: built-in scenarios; ``at_s`` is the delay after the flight to the goal begins
SCENARIOS: dict[str, dict[str, Any]] = {
    "dropout-1s": {"at_s": 4.0, "schedule": [{"mode": "blackhole", "duration_s": 1.0}]},
    "dropout-5s": {"at_s": 4.0, "schedule": [{"mode": "blackhole", "duration_s": 5.0}]},
    "dropout-30s": {"at_s": 4.0, "schedule": [{"mode": "blackhole", "duration_s": 30.0}]},
    "flapping": {"at_s": 3.0, "schedule": [{"mode": "flap", "count": 10, "down_s": 1.0, "up_s": 1.0}]},
    "degraded": {"at_s": 2.0, "schedule": [{"mode": "degraded", "delay_ms": 300, "jitter_ms": 50,
                                             "rate_bps": 50_000, "duration_s": 20.0}]},
    "ground-restart": {"at_s": 4.0, "kill_host": "ground", "down_s": 3.0},
    "kill-each": {"at_s": 2.0, "kill_each": ["lidar", "local_planner", "fc_bridge", "mapper",
                                             "global_planner", "recorder"], "gap_s": 4.0},
}

SPEED_BRAKED = 0.3          # m/s: "the vehicle brakes" means it gets slower than this


@dataclass
class Scenario:
    name: str
    at_s: float = 4.0
    schedule: list[Step] = field(default_factory=list)
    kill_host: str | None = None
    down_s: float = 3.0
    kill_each: list[str] = field(default_factory=list)
    gap_s: float = 4.0


def load_scenario(name_or_file: str) -> Scenario:
    if name_or_file in SCENARIOS:
        d, name = dict(SCENARIOS[name_or_file]), name_or_file
    else:
        p = Path(name_or_file)
        if not p.exists():
            raise ValueError(f"no chaos scenario {name_or_file!r} (built in: {', '.join(SCENARIOS)})")
        d, name = json.loads(p.read_text()) if p.suffix == ".json" else _toml(p), p.stem
        if "schedule" not in d and "kill_host" not in d and "kill_each" not in d:
            d = {"schedule": load_schedule(p)}
    steps = d.get("schedule", [])
    if steps and isinstance(steps[0], dict):
        steps = parse_schedule(steps)
    return Scenario(name=name, at_s=float(d.get("at_s", 4.0)), schedule=list(steps),
                    kill_host=d.get("kill_host"), down_s=float(d.get("down_s", 3.0)),
                    kill_each=list(d.get("kill_each", [])), gap_s=float(d.get("gap_s", 4.0)))


def _toml(p: Path) -> dict:
    import tomllib
    return tomllib.loads(p.read_text())


class FaultDriver:
    """Applies a scenario's faults once the mission is flying, and timestamps them."""

    def __init__(self, sc: Scenario, proxy: FaultProxy, sup: Any, bus: Any, keys: Any):
        self.sc, self.proxy, self.sup, self.bus, self.keys = sc, proxy, sup, bus, keys
        self.faults: list[dict[str, Any]] = []
        self.kills: list[dict[str, Any]] = []
        self.alive_events: list[tuple[float, str, bool]] = []
        self.done = threading.Event()
        self.t0: float | None = None            # when the faults began
        bus.watch_alive(keys.health_all, lambda k, a: self.alive_events.append((time.time(), k.rsplit("/", 1)[1], a)))

    def run(self, mission: Any, stop: threading.Event) -> None:
        while mission.phase != "flying" and not stop.is_set():
            time.sleep(0.1)
        if stop.wait(self.sc.at_s):
            return
        t0 = self.t0 = time.time()
        if self.sc.schedule:
            self.proxy.run_schedule(self.sc.schedule, block=True)
        if self.sc.kill_host:
            self._kill_host(self.sc.kill_host, stop)
        for svc in self.sc.kill_each:
            if stop.is_set():
                break
            self._kill(svc)
            stop.wait(self.sc.gap_s)
        self.faults += [{"t": tr["t"], "t_rel_s": round(tr["t"] - t0, 3), "mode": tr["mode"]}
                        for tr in self.proxy.transitions if tr["t"] >= t0 - 0.01]
        self.done.set()

    def _children(self, pred) -> list[Any]:
        return [c for c in self.sup.children if pred(c.spec) and c.proc is not None and c.proc.poll() is None]

    def _kill(self, svc: str) -> None:
        from zenav.deploy.simcmd import instance_names
        for c in self._children(lambda s: s.name.split("/", 1)[1] == svc and not s.is_router):
            t = time.time()
            os.kill(c.proc.pid, signal.SIGKILL)
            self.kills.append({"t": t, "service": c.spec.name, "instance": instance_names([c.spec])[0]})
            self.faults.append({"t": t, "mode": f"kill -9 {c.spec.name}"})

    def _kill_host(self, host: str, stop: threading.Event) -> None:
        """kill -9 every process of a host, keep them down ``down_s``, let them come back."""
        t = time.time()
        self.faults.append({"t": t, "mode": f"kill -9 host {host}"})
        self.sup.hold(host, True)
        for c in self._children(lambda s: s.host == host):
            os.kill(c.proc.pid, signal.SIGKILL)
        stop.wait(self.sc.down_s)
        self.sup.hold(host, False)
        self.faults.append({"t": time.time(), "mode": f"restart host {host}"})

    def respawn_times(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for k in self.kills:
            ups = [t for t, n, a in self.alive_events if a and n == k["instance"] and t > k["t"] + 0.05]
            out[k["service"]] = round(min(ups) - k["t"], 3) if ups else None
        return out


def braked_after(states: list[Any], t_kill: float, until: float = math.inf) -> float | None:
    """Seconds from a kill to the vehicle braked: its horizontal speed at most half what it was
    at the kill, or under SPEED_BRAKED (a service back within a second may resume before the
    vehicle is at rest), at a sample stamped before ``until``.  None: it did not brake."""
    last = max((s for s in states if s.stamp <= t_kill), key=lambda s: s.stamp, default=None)
    limit = max(SPEED_BRAKED, 0.5 * math.hypot(*last.velocity[:2])) if last is not None else SPEED_BRAKED
    slow = [s.stamp for s in states if t_kill <= s.stamp < until and math.hypot(*s.velocity[:2]) < limit]
    return min(slow) - t_kill if slow else None


def fc_link_back_after(states: list[Any], t_kill: float, until: float = math.inf) -> float | None:
    """Seconds from an fc_bridge kill to the first fc/state of a bridge with the autopilot link
    up again (it streams the local planner's setpoints from then on).  None: not before ``until``."""
    up = [s.stamp for s in states if t_kill < s.stamp < until and s.fc_link == "up"]
    return min(up) - t_kill if up else None


def _link_cuts(faults: list[dict]) -> list[tuple[float, float | None]]:
    """(cut time, restore time) of every outage: proxy blackholes and resets, and the ground
    host killed (its router is the other end of the link) until it is restarted."""
    cuts, start = [], None
    for f in faults:
        if f["mode"].startswith(("blackhole", "reset", "kill -9 host ground")) and start is None:
            start = f["t"]
        elif f["mode"].startswith(("pass", "restart host ground")) and start is not None:
            cuts.append((start, f["t"]))
            start = None
    if start is not None:
        cuts.append((start, None))
    return cuts


def missing_ranges(seqs: list[int]) -> list[tuple[int, int]]:
    """The sequence numbers absent from ``seqs`` (in arrival order), as inclusive ranges.  A
    restarted publisher starts its sequence again: a number more than 5 below the highest of
    the run that was seen already, or below all of it, starts a new run, judged on its own.  A
    late sample (recovered after newer ones) fills its gap wherever it arrives."""
    runs: list[set[int]] = []
    top = low = 0
    for s in seqs:
        if not runs or (s < top - 5 and (s in runs[-1] or s < low)):
            runs.append(set())
            top = low = s
        runs[-1].add(s)
        top, low = max(top, s), min(low, s)
    out: list[tuple[int, int]] = []
    for r in runs:
        u = sorted(r)
        out += [(a + 1, b - 1) for a, b in zip(u, u[1:]) if b > a + 1]
    return out


def detect_delays(lost: list[float], cuts: list[tuple[float, float | None]]) -> list[float]:
    """Per cut the onboard noticed: seconds from the cut to the first fc/state stamped with
    ``ground_link`` lost (``lost``: those stamps).  The loss a cut caused is seen before the
    link's return, or within the heartbeat staleness of a short cut the link rode out; a
    loss seen later belongs to a later cut, not to this one."""
    out = []
    for cut, back in cuts:
        until = max(back if back is not None else math.inf, cut + STALE_S) + 0.5
        seen = [t for t in lost if cut <= t <= until]
        if seen:
            out.append(min(seen) - cut)
    return out


def onboard_bus_gap(files: list[Path], keys: Any, span: tuple[float, float]) -> float | None:
    """The longest silence (s) of sim/truth (20 Hz, from the simulator, never killed) at the
    onboard recorder within ``span`` (wall clock): a link fault must never stall the vehicle's
    own bus.  A killed onboard recorder shows as a gap of about its respawn time.  None: no
    recording."""
    from zenav.recording.mcapio import RecordingError, read_records
    t: list[float] = []
    for f in files:
        try:
            t += [r.log_time_ns / 1e9 for r in read_records(f) if r.key == keys.sim_truth]
        except (OSError, RecordingError):
            continue
    t = sorted(x for x in t if span[0] <= x <= span[1])
    if len(t) < 2:
        return None
    return round(max(b - a for a, b in zip(t, t[1:])), 3)


def analyse(mission: Any, driver: FaultDriver) -> dict[str, Any]:
    """The chaos metrics from what the ground saw (recovered samples included)."""
    o = mission.obs
    with o.lock:
        states = list(o.state_log)
        rx = list(o.state_rx)
        poses = [p for p in o.pose_seqs]
    cuts = _link_cuts(driver.faults)
    resume: list[float] = []
    detect = detect_delays([s.stamp for s in states if s.ground_link == "lost"], cuts)
    for _cut, back in cuts:
        if back is not None:
            # resumed = the ground hears the vehicle live again: an fc/state sample stamped
            # after the restore (recovered ones from the outage do not count); a link that
            # rode out a short cut without dropping resumes as soon as its bytes flow
            fresh = [t for s, t in zip(states, rx) if s.stamp >= back]
            if fresh:
                resume.append(max(0.0, min(fresh) - back))
    # the onboard policy in the trajectory: how fast the vehicle went while the link was down
    during = [math.hypot(*s.velocity[:2]) for cut, back in cuts for s in states
              if s.stamp >= cut + 1.5 and (back is None or s.stamp <= back)]
    during.sort()
    # each killed control service is judged on what the vehicle did before the next fault
    brake_s: dict[str, float | None] = {}
    fc_back_s: dict[str, float | None] = {}
    kills = sorted(driver.kills, key=lambda k: k["t"])
    for i, k in enumerate(kills):
        svc = k["service"]
        if not svc.startswith("onboard/") or svc.endswith(("recorder", "lidar")):
            continue
        until = kills[i + 1]["t"] if i + 1 < len(kills) else math.inf
        brake_s[svc] = braked_after(states, k["t"], until)
        if svc.endswith("/fc_bridge"):
            fc_back_s[svc] = fc_link_back_after(states, k["t"], until)
    brake = [v for v in brake_s.values() if v is not None]

    gaps_state, gaps_pose = missing_ranges([s.seq for s in states]), missing_ranges(poses)
    missed = {k.removeprefix("rx_missed."): int(v) for k, v in mission.bus.counters.items()
              if k.startswith("rx_missed.") and v}
    # what Zenoh gave up on and the cache gave again (zenav.bus.Refill): arrived, late
    refilled = {k.removeprefix("rx_refilled."): int(v) for k, v in mission.bus.counters.items()
                if k.startswith("rx_refilled.") and v}
    # a sample Zenoh reported missed on fc/state or slam/pose is one of their gaps already
    st_label, pose_label = (mission.keys.area_name(k) for k in (mission.keys.fc_state, mission.keys.slam_pose))
    missing = sum(b - a + 1 for a, b in gaps_state + gaps_pose) + \
        sum(v for k, v in missed.items() if k not in (st_label, pose_label))
    return {
        "detect_delay_s": round(max(detect), 3) if detect else None,
        "resume_delay_s": round(max(resume), 3) if resume else None,
        "brake_delay_s": round(max(brake), 3) if brake else None,
        "brake_s": {k: None if v is None else round(v, 3) for k, v in brake_s.items()},
        "fc_link_back_s": {k: None if v is None else round(v, 3) for k, v in fc_back_s.items()},
        "respawn_s": driver.respawn_times(),
        "samples_missing": int(missing),
        # which: sequence ranges absent on the ground (first 20 per key), samples lost for good,
        # and samples fetched again from the publisher's cache after Zenoh gave up on them
        "samples_missing_detail": {st_label: gaps_state[:20], pose_label: gaps_pose[:20], "misses": missed,
                                   "refilled": refilled},
        "speed_while_link_down_mps": round(during[len(during) // 2], 3) if during else None,
        "link_cuts": len(cuts),
    }


def timeline_png(out: Path, mission: Any, driver: FaultDriver, t_ref: float) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    o = mission.obs
    with o.lock:
        states = list(o.state_log)
    # in the order they were stamped: the samples recovered after an outage arrive last
    states = sorted({(s.stamp, s.seq): s for s in states}.values(), key=lambda s: (s.stamp, s.seq))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    if states:
        t = np.array([s.stamp - t_ref for s in states])
        sp = np.array([math.hypot(*s.velocity[:2]) for s in states])
        ax1.plot(t, sp, "b-", label="horizontal speed (m/s)")
        ax1.plot(t, [s.position[2] for s in states], "g-", label="altitude (m)")
        ax2.plot(t, [1 if s.ground_link == "up" else 0 for s in states], "k-", drawstyle="steps-post",
                 label="onboard: ground link up")
    for f in driver.faults:
        for ax in (ax1, ax2):
            ax.axvline(f["t"] - t_ref, color="r", alpha=0.4, lw=1)
        ax2.text(f["t"] - t_ref, 1.05, f["mode"][:18], rotation=60, fontsize=7, color="r")
    ax1.legend(loc="upper right", fontsize=8)
    ax2.set_ylim(-0.1, 1.6)
    ax2.set_xlabel("time (s)")
    ax2.legend(loc="lower right", fontsize=8)
    ax1.set_title(f"chaos {driver.sc.name}: {mission.cfg.scenario}")
    p = out / "timeline.png"
    fig.savefig(p, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return p


def run_chaos(args: argparse.Namespace) -> int:
    from zenav.bus import Bus, BusConfig
    from zenav.deploy.mission import Mission, MissionConfig, map_quality, save_report, spawned_obstacles, write_plots
    from zenav.deploy.simcmd import autopilot_args, check_sitl, host_overrides, instance_names
    from zenav.deploy.stallwatch import StallWatch
    from zenav.deploy.supervisor import Supervisor, load_profile
    from zenav.keys import Keys
    from zenav.occupancy import fetch_copy
    from zenav.sim.world import load_world
    from zenav.testing import free_port

    sc = load_scenario(args.scenario)
    if os.environ.get("RUST_LOG"):          # Zenoh's own log of this process (the ground observer)
        import zenoh
        zenoh.init_log_from_env_or("error")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.isolated = True
    over = host_overrides(args, out)
    ground_port = int(next(o for o in over["ground"] if o.startswith("router.listen")).rsplit(":", 1)[1][:-2])
    proxy = FaultProxy(("127.0.0.1", free_port()), ("127.0.0.1", ground_port)).start()
    over["onboard"] = [o for o in over["onboard"] if not o.startswith("router.connect")] + \
        [f'router.connect=["tcp/127.0.0.1:{proxy.port}"]']
    extra = {"sim": ["--scenario", args.mission, "--seed", str(args.seed), *autopilot_args(args)]}
    profile = load_profile("sim", extra_args=extra, host_overrides=over)
    if profile.missing:
        print(f"zenav chaos: parts missing: {', '.join(c.name for c in profile.missing)}")
        return 2
    check_sitl(args, profile)           # ProfileError: cmd_chaos prints it
    print(f"zenav chaos {sc.name}: mission {args.mission}, link through fault proxy :{proxy.port}"
          + (f", autopilot {args.autopilot}" if getattr(args, "autopilot", None) else ""))
    sup = Supervisor(profile, log_dir=out / "logs")
    t_sup = threading.Thread(target=sup.run, name="supervisor", daemon=True)
    t_sup.start()
    ground = next(c for c in profile.children if c.name == "ground/router")
    cfg = ground.host_config()
    onboard_bus = next(c for c in profile.children if c.name == "onboard/router").host_config().bus
    keys = Keys(cfg.vehicle)
    stop = threading.Event()
    report: dict[str, Any] = {}
    t_ref = time.time()
    try:
        time.sleep(0.5)
        with Bus(BusConfig.from_table(cfg.bus, connect_timeout_ms=10000)) as bus:
            mission = Mission(bus, keys, load_world(args.mission, seed=args.seed),
                              MissionConfig(scenario=args.mission, seed=args.seed, flight_timeout_s=args.timeout))
            driver = FaultDriver(sc, proxy, sup, bus, keys)
            # the vehicle's own bus must not stall: if it does, the onboard router's stacks say why
            with Bus(BusConfig.from_table(onboard_bus, connect_timeout_ms=10000)) as ob:
                watch = StallWatch(ob, keys.sim_truth, lambda: sup.pids().get("onboard/router"), out / "logs",
                                   name="onboard_router",
                                   active=lambda: driver.t0 is not None and not stop.is_set())
                t_f = threading.Thread(target=driver.run, args=(mission, stop), name="faults", daemon=True)
                t_f.start()
                services = instance_names([c for c in profile.children if not c.is_router])
                try:
                    report = mission.run(services)
                finally:
                    stop.set()
                    watch.close()
            t_f.join(timeout=60)
            report["onboard_stalls"] = [{"t_s": round(s["t"] - t_ref, 3), "silent_s": s["silent_s"],
                                         "file": os.path.relpath(s["file"], out), "digest": s["digest"]}
                                        for s in watch.stalls]
            time.sleep(1.0)                       # the last recovered samples
            report.update(analyse(mission, driver))
            report["faults"] = [{k: v for k, v in f.items() if k != "t"} | {"t_s": round(f["t"] - t_ref, 3)}
                                for f in driver.faults]
            report["chaos_scenario"] = sc.name
            grid = fetch_copy(bus, keys.map_grid, timeout_s=5.0)     # the sparse map, dense views
            if grid is not None:
                report.update(map_quality(grid, mission.world, mission.start,
                                          spawned=spawned_obstacles(mission.world, mission.obs.events)))
            mission.link.close()
            write_plots(out, mission, grid)
            timeline_png(out, mission, driver, t_ref)
    finally:
        stop.set()
        sup.stopping.set()
        t_sup.join(timeout=60)
        proxy.close()
    report["restarts"] = {c.spec.name: c.restarts for c in sup.children if c.restarts}
    if report.get("faults"):
        span = (t_ref + report["faults"][0]["t_s"], t_ref + report["faults"][-1]["t_s"] + 5.0)
        report["onboard_bus_gap_s"] = onboard_bus_gap(sorted(out.glob("recordings/*-onboard-*.mcap")), keys, span)
    save_report(out, report)
    keys_shown = ("success", "collisions", "detect_delay_s", "brake_s", "fc_link_back_s", "resume_delay_s",
                  "samples_missing", "respawn_s", "link_dropouts", "min_clearance_m")
    print(f"zenav chaos {sc.name}: " + ("SUCCESS" if report.get("success") else "FAILED")
          + (f" ({report['error']})" if report.get("error") else ""))
    for k in keys_shown:
        print(f"  {k:<16} {report.get(k)}")
    print(f"zenav chaos: report {out / 'report.json'}, timeline {out / 'timeline.png'}")
    return 0 if report.get("success") else 1
