"""`zenav sim`: the all-in-one simulated mission.

Starts the ``sim`` profile (both routers, the link, every service, the simulator) under the
real supervisor and flies the mission (deploy/mission.py); exits 0 only on success.

While a part of the profile is still missing, it starts the parts that do exist with the
same supervisor and two-router topology, checks that each one comes up and stays up
(liveliness + heartbeat), says what is missing, and exits 0 when every existing part ran
healthily.  Either way it writes ``OUT/report.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path

from zenav.bus import Bus, BusConfig
from zenav.deploy.supervisor import ProfileError, Supervisor, check_ports_free, load_profile
from zenav.keys import Keys


def host_overrides(args: argparse.Namespace, out: Path) -> dict[str, list[str]]:
    """Per-host config overrides of a sim run: the recorders write into ``OUT/recordings``;
    ``--vehicle`` renames the vehicle (and so its keys and lidar pty); ``--isolated`` takes
    free ports for both routers and the MAVLink link, so a sim runs beside another one; every
    ``--set KEY=VALUE`` goes to both hosts (a service reads only its own section)."""
    import socket

    from zenav.testing import free_port
    rec = f"services.recorder.out_dir={json.dumps(str((out / 'recordings').resolve()))}"
    common = [rec] + ([f'host.vehicle="{args.vehicle}"'] if args.vehicle else []) \
        + list(getattr(args, "overrides", None) or [])
    if not getattr(args, "isolated", False):
        return {"ground": common, "onboard": common}
    g, o, mav = free_port(), free_port(), free_port(socket.SOCK_DGRAM)
    print(f"zenav sim: isolated ports: ground router tcp/127.0.0.1:{g}, onboard router "
          f"tcp/127.0.0.1:{o}, MAVLink udp 127.0.0.1:{mav}")
    ground = [f'router.listen=["tcp/127.0.0.1:{g}"]', f'bus.connect=["tcp/127.0.0.1:{g}"]']
    onboard = [f'router.listen=["tcp/127.0.0.1:{o}"]', f'router.connect=["tcp/127.0.0.1:{g}"]',
               f'bus.connect=["tcp/127.0.0.1:{o}"]', f'services.sim.mavlink_target="127.0.0.1:{mav}"',
               f'services.fc_bridge.fc="udpin:127.0.0.1:{mav}"']
    return {"ground": common + ground, "onboard": common + onboard}


def autopilot_args(args: argparse.Namespace) -> list[str]:
    """The sim service's options for what flies: ``--autopilot ardupilot-sitl`` runs ArduCopter
    SITL (``--sitl PATH``, absolute: the service runs elsewhere) with the simulator as its
    physics, ``--speedup N`` times faster than real time."""
    out: list[str] = []
    if getattr(args, "autopilot", None):
        out += ["--autopilot", args.autopilot]
    if getattr(args, "sitl", None):
        out += ["--sitl", str(Path(args.sitl).expanduser().resolve())]
    if getattr(args, "speedup", None) is not None:
        out += ["--speedup", f"{args.speedup:g}"]
    return out


def check_sitl(args: argparse.Namespace, profile) -> None:
    """With ``--autopilot ardupilot-sitl``, the SITL binary must be there (``--sitl`` or the sim's
    ``sitl`` setting) before anything starts; ProfileError says how to get one otherwise."""
    if getattr(args, "autopilot", None) != "ardupilot-sitl":
        return
    path = args.sitl
    if not path:
        sim = next((c for c in profile.children if c.name.endswith("/sim")), None)
        path = sim.host_config().service("sim").get("sitl", "") if sim is not None else ""
    hint = "build one with ./waf configure --board sitl && ./waf copter in an ArduPilot tree"
    if not path:
        raise ProfileError(f"--autopilot ardupilot-sitl needs the ArduCopter SITL binary: --sitl PATH ({hint})")
    p = Path(path).expanduser()
    if not (p.is_file() and os.access(p, os.X_OK)):
        raise ProfileError(f"--sitl {path}: not an executable file ({hint})")


def instance_names(children: list) -> list[str]:
    """The health names the profile's processes appear under (per-host services carry the host)."""
    from zenav.deploy import registry
    out = []
    for c in children:
        if c.is_router:
            out.append(f"router-{c.host}")
            continue
        svc = c.name.split("/", 1)[1]
        cls = registry.load(registry.SERVICES, svc)
        out.append(f"{svc}-{c.host}" if getattr(cls, "per_host", False) else svc)
    return out


def run_sim(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not os.environ.get("ZENAV_DATA"):
        # everything the run writes goes under --out (the map's state too), not into the
        # user's data folder; ZENAV_DATA, when set, still wins
        os.environ["ZENAV_DATA"] = str((out / "data").resolve())
    extra = {"sim": ["--scenario", args.scenario, "--seed", str(args.seed), *autopilot_args(args)]}
    profile = load_profile("sim", extra_args=extra, host_overrides=host_overrides(args, out))
    missing = profile.missing
    present = [c for c in profile.children if not c.missing]
    print(f"zenav sim: scenario {args.scenario}, seed {args.seed}"
          + (f", autopilot {args.autopilot}" if getattr(args, "autopilot", None) else "")
          + (f", speedup {args.speedup:g}" if getattr(args, "speedup", None) is not None else ""))
    if missing:
        print("zenav sim: the full mission is not available yet; missing parts:")
        for c in missing:
            print(f"  - {c.name}: {c.missing}")
        print(f"zenav sim: running the {len(present)} parts that exist for {args.duration:.0f} s "
              f"(logs in {out / 'logs'})")
    try:
        check_ports_free(profile)
        check_sitl(args, profile)
    except ProfileError as exc:
        print(f"zenav sim: {exc}", flush=True)
        (out / "report.json").write_text(json.dumps({"success": False, "error": str(exc)}, indent=2))
        return 2
    sup = Supervisor(profile, log_dir=out / "logs")
    t = threading.Thread(target=sup.run, name="supervisor", daemon=True)
    t.start()
    if not missing:
        return _fly(args, out, profile, sup, t)
    onboard = next(h for h in profile.children if h.name == "onboard/router")
    cfg = onboard.host_config()
    keys = Keys(cfg.vehicle)
    expected = {keys.health(n) for n in instance_names(present)}
    seen: dict[str, bool] = {}
    try:
        time.sleep(0.5)
        with Bus(BusConfig.from_table(cfg.bus, connect_timeout_ms=10000)) as bus:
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


def _fly(args: argparse.Namespace, out: Path, profile, sup: Supervisor, t: threading.Thread) -> int:
    from zenav.deploy.mission import Mission, MissionConfig, map_quality, save_report, spawned_obstacles, write_plots
    from zenav.occupancy import fetch_copy
    from zenav.sim.world import load_world

    ground = next(c for c in profile.children if c.name == "ground/router")
    cfg = ground.host_config()
    keys = Keys(cfg.vehicle)
    world = load_world(args.scenario, seed=args.seed)
    onboard = next(c for c in profile.children if c.name == "onboard/router").host_config()
    inflation = cfg.service("global_planner").get("inflation_radius_m")      # None: the planner's default
    cruise = onboard.service("local_planner").get("follower", {}).get("cruise_speed")
    services = instance_names([c for c in profile.children if not c.is_router])
    report: dict = {}
    try:
        time.sleep(0.5)
        with Bus(BusConfig.from_table(cfg.bus, connect_timeout_ms=10000)) as bus:
            mission = Mission(bus, keys, world, MissionConfig(scenario=args.scenario, seed=args.seed,
                                                              inflation_m=inflation, cruise_speed_mps=cruise,
                                                              return_home=args.return_home))
            report = mission.run(services)
            grid = fetch_copy(bus, keys.map_grid, timeout_s=5.0)     # the sparse map, dense views
            mission.link.close()
        sup.stopping.set()           # everything is fetched: the processes stop while the plots are drawn
        if grid is not None:
            report.update(map_quality(grid, world, mission.start,
                                      spawned=spawned_obstacles(world, mission.obs.events)))
        plots = write_plots(out, mission, grid)
    finally:
        sup.stopping.set()
        t.join(timeout=60)
    report["restarts"] = {c.spec.name: c.restarts for c in sup.children if c.restarts}
    path = save_report(out, report)
    keys_shown = ("success", "reached_goal", "goal_error_m", "collisions", "min_clearance_m",
                  "flight_time_s", "path_length_m", "optimal_length_m", "path_ratio", "replans",
                  "link_dropouts", "samples_lost", "slam_error_m_max", "map_ghost_m2", "realtime_factor",
                  "realtime_factor_min_10s", "sim_overruns", "mapper_cpu_ms_per_scan", "mapper_map_mb",
                  "mapper_process_cpu_ms_per_scan", "mapper_rss_mb", "loop_closures",
                  "slam_error_before_closure_m", "slam_error_end_m")
    print("zenav sim: " + ("SUCCESS" if report.get("success") else "FAILED")
          + (f" ({report['error']})" if report.get("error") else ""))
    for k in keys_shown:
        print(f"  {k:<30} {report.get(k)}")
    print(f"zenav sim: report {path}; plots {', '.join(str(p) for p in plots)}; logs {out / 'logs'}")
    return 0 if report.get("success") else 1
