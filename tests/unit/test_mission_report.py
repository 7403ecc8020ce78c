"""The mission report's map check: ghost walls in the mapper's grid against the world's truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from zenav import messages as m
from zenav.deploy.mission import map_quality
from zenav.sim.world import load_world, rasterize


def _grid(cells: np.ndarray, origin: tuple[float, float], res: float) -> m.Grid:
    return m.Grid(seq=1, resolution=res, origin=origin, cells=cells.astype(np.int8))


def test_a_true_map_has_no_ghosts_and_a_ground_strike_is_measured():
    world = load_world("paper-truck")
    res, start = 0.05, world.start_xy
    lo = (-10.0, -10.0)                                         # local frame: start at (0, 0)
    truth = rasterize(world, res, bounds=((lo[0] + start[0], lo[1] + start[1]),
                                          (lo[0] + start[0] + 40.0, lo[1] + start[1] + 20.0)))
    cells = np.where(truth.occupied, 100, -1).astype(np.int8)
    q = map_quality(_grid(cells, lo, res), world, (float(start[0]), float(start[1])))
    assert q["map_ghost_m2"] == 0.0 and q["map_occupied_m2"] > 5.0
    # the truck drawn 0.2 m off (a small pose error) is not a ghost; a ground strike 6 m away is
    shifted = np.roll(cells, 4, axis=1)
    assert map_quality(_grid(shifted, lo, res), world, tuple(start))["map_ghost_m2"] == 0.0
    ghost = cells.copy()
    ghost[100:120, 100:110] = 100                               # 1.0 m x 0.5 m at local (-5..-4.5, -5..-4)
    assert map_quality(_grid(ghost, lo, res), world, tuple(start))["map_ghost_m2"] == 0.5


def test_slam_error_against_interpolated_truth():
    from zenav.deploy.mission import slam_errors
    truth = np.array([[0.0, 0.0, 0.0, 1.8, 5.0], [10.0, 10.0, 0.0, 1.8, 5.0]])   # 1 m/s east
    slam = np.array([[5.0, 5.0, 0.3, 0.0], [8.0, 8.4, 0.0, 0.0], [12.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(slam_errors(truth, slam), [0.3, 0.4])                # outside: skipped
    assert len(slam_errors(truth[:1], slam)) == 0


# --------------------------------------------------------------------------- figures at scale


class _FakeBus:
    """Enough of a Bus for a Mission to be built and its report computed without Zenoh."""

    def __init__(self) -> None:
        self.counters: dict[str, int] = {}
        self.subscriptions: dict[str, object] = {}

    def subscribe(self, key, types, callback, **kw):
        self.subscriptions[key] = callback

    def watch_alive(self, key, callback, **kw):
        pass


def test_flight_timeout_follows_the_route_with_a_floor():
    from zenav.deploy.mission import FLIGHT_TIMEOUT_MIN_S, flight_timeout
    assert flight_timeout(20.0, 1.5) == FLIGHT_TIMEOUT_MIN_S
    assert flight_timeout(None, 1.5) == FLIGHT_TIMEOUT_MIN_S
    assert flight_timeout(float("inf"), 1.5) == FLIGHT_TIMEOUT_MIN_S
    assert flight_timeout(240.0, 1.5) == 400.0                     # 2.5 x 160 s at cruise speed
    assert flight_timeout(240.0, 1.5, factor=2.0, floor_s=60.0) == 320.0


def test_realtime_factor_over_the_whole_flight_and_its_worst_window():
    from zenav.deploy.mission import realtime_factors
    t = np.arange(0.0, 60.0, 0.05)
    sim = np.where(t < 30.0, t, 30.0 + 0.5 * (t - 30.0))           # half speed after 30 s
    sim = np.where(t < 40.0, sim, sim[t < 40.0][-1] + (t - 40.0))  # back to real time at 40 s
    whole, worst = realtime_factors(np.column_stack([t, sim]))
    assert whole == pytest.approx((sim[-1] - sim[0]) / (t[-1] - t[0]))
    assert worst == pytest.approx(0.5, abs=0.01)
    assert realtime_factors(np.zeros((1, 2))) == (None, None)
    short = np.column_stack([t[:50], t[:50]])                      # 2.5 s: the whole is the worst
    assert realtime_factors(short) == pytest.approx((1.0, 1.0))


def test_mapper_figures_come_from_its_health_counters_when_it_has_them():
    from zenav.deploy.mission import mapper_health_figures
    none = {"mapper_cpu_ms_per_scan": None, "mapper_map_mb": None}
    assert mapper_health_figures(None) == none
    assert mapper_health_figures({"scans_processed": 12, "map_updates": 3}) == none
    got = mapper_health_figures({"slam.scan_cpu_us_median": 12345, "map_bytes": 25_000_000})
    assert got == {"mapper_cpu_ms_per_scan": 12.35, "mapper_map_mb": 25.0}
    assert mapper_health_figures({"scan_cpu_ms_median": 7})["mapper_cpu_ms_per_scan"] == 7.0


def test_report_judges_a_synthetic_flight_against_the_optimal_route(tmp_path):
    """A flight around the truck, fed straight into the observations: the report's optimal
    route, path ratio, real-time factor, sim overruns and mapper figures."""
    import os

    from zenav.deploy.mission import Mission, MissionConfig, process_figures, write_plots
    from zenav.keys import Keys
    world = load_world("paper-truck")
    mission = Mission(_FakeBus(), Keys("uav1"), world, MissionConfig(inflation_m=1.05, cruise_speed_mps=1.5),
                      say=lambda s: None)
    try:
        mission.plan_reference()
        assert mission.optimal_m == pytest.approx(22.15, abs=0.1)    # around the truck's end, 1.05 m clear
        assert mission.flight_timeout_s == 240.0                       # the floor: a short route
        o = mission.obs
        # the flight: 0-30 s host time; the simulator runs at 0.9 x real time; the vehicle
        # weaves about the optimal route, so it flies farther
        pts = np.vstack([mission.optimal_path[:1], mission.optimal_path])
        seg = np.linspace(0.0, 1.0, 300)
        path = np.array([np.interp(seg, np.linspace(0, 1, len(pts)), pts[:, k]) for k in (0, 1)]).T
        path[:, 1] += 1.5 * np.sin(np.pi * seg)
        ts = np.linspace(1.0, 29.0, len(path))
        for t, (x, y) in zip(ts, path):
            o.truth.append((t, x, y, 1.8, 2.0))
            o.sim_clock.append((t, 100.0 + 0.9 * t))
        me = os.getpid()
        # heartbeats before, during and after the flight (landed at 29.9 s: cheap scans)
        for t, overruns, scans, cpu_us in ((0.5, 3, 10, 9000), (15.0, 4, 160, 8500), (29.5, 5, 290, 8000),
                                           (31.0, 5, 300, 300)):
            o.health.setdefault("sim", []).append((t, m.Health(service="sim", counters={"sim.overruns": overruns})))
            o.health.setdefault("mapper", []).append(
                (t, m.Health(service="mapper", pid=me, counters={"scans_processed": scans, "scan_cpu_us_median": cpu_us,
                                                                 "map_bytes": 4_000_000 + 100 * scans})))
        mission.t_takeoff, mission.t_landed, mission.phase = 0.9, 29.9, "done"
        mission.mapper_at_takeoff = (process_figures(me)[0] - 1.0, 10)   # 1 s of CPU for 290 scans
        rep = mission.report("")
        o.slam.append((20.0, 500.0, 500.0, 0.0))                          # a diverged pose: clipped
        (png,) = write_plots(tmp_path, mission, None)
    finally:
        mission.link.close()
    assert png.name == "trajectory.png" and png.stat().st_size > 20_000
    flown = float(np.sum(np.hypot(*np.diff(path, axis=0).T)))
    assert rep["optimal_length_m"] == pytest.approx(mission.optimal_m, abs=0.01)
    assert rep["optimal_inflation_m"] == 1.05
    assert rep["path_length_m"] == pytest.approx(flown, abs=0.01)
    assert rep["path_ratio"] == pytest.approx(flown / mission.optimal_m, abs=1e-3) and rep["path_ratio"] > 1.02
    assert rep["realtime_factor"] == pytest.approx(0.9) and rep["realtime_factor_min_10s"] == pytest.approx(0.9)
    assert rep["sim_overruns"] == 1                                       # 4 -> 5 while flying (0.5 s is before)
    assert rep["mapper_cpu_ms_per_scan"] == 8.25                      # median of the flight's beats
    assert rep["mapper_map_mb"] == 4.03                               # the map at the end
    assert rep["mapper_process_cpu_ms_per_scan"] >= 3.4
    assert rep["mapper_rss_mb"] > 10.0
    assert rep["flight_timeout_s"] == 240.0


def test_a_world_too_tight_for_the_planners_inflation_is_judged_with_the_airframe_only():
    from zenav.deploy.mission import Mission, MissionConfig
    from zenav.keys import Keys
    world = load_world("corridor")                      # a 2.0 m gap: no route 1.05 m clear
    mission = Mission(_FakeBus(), Keys("uav1"), world, MissionConfig(inflation_m=1.05), say=lambda s: None)
    try:
        mission.plan_reference()
    finally:
        mission.link.close()
    assert mission.optimal_inflation_m == pytest.approx(0.55) and mission.optimal_m > 32.0
    rep = mission.scale_figures(None)
    assert rep["path_ratio"] is None and rep["realtime_factor"] is None and rep["mapper_rss_mb"] is None


def test_zenav_sim_set_reaches_both_hosts() -> None:
    """`zenav sim --set KEY=VALUE` overrides go into both hosts' configs (before, they were
    parsed and dropped), next to the recorder and vehicle overrides."""
    import argparse

    from zenav.deploy.simcmd import host_overrides

    args = argparse.Namespace(vehicle="uavx", isolated=True,
                              overrides=["services.local_planner.follower.cruise_speed=2.5"])
    over = host_overrides(args, Path("/tmp/out"))
    for host in ("ground", "onboard"):
        assert "services.local_planner.follower.cruise_speed=2.5" in over[host]
        assert 'host.vehicle="uavx"' in over[host]


def test_the_popup_counts_where_the_sim_placed_it():
    """From #21 (8): the popup spawned on the path at (8, 0) was drawn (and judged) at its world
    file default (12, 0), so the correctly mapped obstacle counted as 1.84 m2 of ghost.  The
    sim/events popup position and yaw now place it."""
    from zenav.deploy.mission import spawned_obstacles
    from zenav.sim.world import moved_obstacle

    world = load_world("popup")
    assert world.popup is not None
    placed = moved_obstacle(world.popup.obstacle, (8.0 + world.start_xy[0], world.start_xy[1]), yaw=1.2)
    ev = m.SimEvent(kind="popup", position=(*placed.center[:2], 1.0), yaw=1.2)
    spawned = spawned_obstacles(world, [ev, m.SimEvent(kind="collision", position=(0.0, 0.0, 0.0))])
    assert len(spawned) == 1 and spawned[0].center[:2] == placed.center[:2] and spawned[0].yaw == 1.2
    res, start = 0.05, world.start_xy
    lo = (-5.0, -10.0)
    bounds = ((lo[0] + start[0], lo[1] + start[1]), (lo[0] + start[0] + 30.0, lo[1] + start[1] + 20.0))
    mapped = rasterize(world, res, bounds=bounds, extra=[placed])      # the mapper saw it where it was
    cells = np.where(mapped.occupied, 100, -1).astype(np.int8)
    grid = _grid(cells, lo, res)
    assert map_quality(grid, world, tuple(start), spawned=spawned)["map_ghost_m2"] == 0.0
    assert map_quality(grid, world, tuple(start))["map_ghost_m2"] > 0.5       # not spawned: a ghost
    assert spawned_obstacles(world, []) == []                                   # never appeared
