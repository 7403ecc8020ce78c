"""The worlds at real scale (campus, orchard): seeded layouts, each seed solvable with the
mission's clearance, sizes as documented; the vectorised geometry they rely on."""

from __future__ import annotations

import functools
import math

import numpy as np
import pybullet as pb
import pytest

from zenav.sim.world import (
    Box,
    Cylinder,
    WorldError,
    _cells_touching,
    _footprint_distance,
    clearance,
    load_world,
    parse_world,
    rasterize,
    route_problem,
)

#: the documented sizes (sim/README.md): bounds, straight start-goal distance, obstacle counts
DOCUMENTED = {"campus": {"size": (200.0, 150.0), "straight_m": 150.0, "obstacles": (80, 220)},
              "orchard": {"size": (150.0, 70.0), "straight_m": 140.0, "obstacles": (180, 280)}}
SEEDS = range(1, 11)


@functools.cache
def _world(name: str, seed: int):
    return load_world(name, seed=seed)


def _planner_inflation() -> float:
    from zenav.deploy.mission import planner_inflation
    return planner_inflation()


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_world_loads_with_the_documented_size_and_seeds_vary_the_layout(name: str) -> None:
    doc = DOCUMENTED[name]
    a, b, c = load_world(name, seed=3), _world(name, 3), _world(name, 4)
    assert a.obstacles == b.obstacles and a.obstacles != c.obstacles
    assert np.subtract(a.bounds_max, a.bounds_min) == pytest.approx(doc["size"])
    assert math.dist(a.start_xy, a.goal_xy) >= doc["straight_m"]
    for seed in SEEDS:
        w = _world(name, seed)
        lo, hi = doc["obstacles"]
        assert lo <= len(w.obstacles) <= hi, (seed, len(w.obstacles))
        for o in w.obstacles:
            # every obstacle stands above the flight altitude (the 2-D lidar sees it, with
            # margin for a tilted scan plane) and inside the bounds
            assert o.z_range[0] <= 0.0 and o.z_range[1] >= w.mission_altitude + 0.8, o
            assert np.all(np.asarray(w.bounds_min) <= o.center[:2]) and np.all(o.center[:2] <= np.asarray(w.bounds_max))


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_every_seed_has_a_route_with_the_missions_clearance(name: str) -> None:
    inflation = _planner_inflation()
    for seed in SEEDS:
        w = _world(name, seed)
        why = route_problem(w.obstacles, w.start_xy, w.goal_xy, (w.bounds_min, w.bounds_max),
                            w.mission_altitude, inflation, require_turns=name == "campus")
        assert why == "", (seed, why)


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_the_optimal_route_is_long_and_turns(name: str) -> None:
    from zenav.deploy.mission import optimal_route
    w = _world(name, 1)
    length, path = optimal_route(w, inflation_m=_planner_inflation(), resolution=0.25)
    straight = math.dist(w.start_xy, w.goal_xy)
    assert straight <= length < 1.3 * straight and len(path) >= 3
    assert length >= 150.0 or name != "campus"
    np.testing.assert_allclose(path[0], w.start_xy)
    np.testing.assert_allclose(path[-1], w.goal_xy)


def test_campus_has_buildings_with_long_walls_vehicles_and_trees() -> None:
    for seed in (1, 2, 3):
        w = _world("campus", seed)
        names = [o.name for o in w.obstacles]
        walls = [o for o in w.obstacles if isinstance(o, Box) and "building" in o.name and max(o.size[:2]) >= 15.0]
        assert len(walls) >= 4, seed                                  # walls long enough for SLAM
        assert any("van" in n or "truck" in n for n in names)
        assert sum(isinstance(o, Cylinder) for o in w.obstacles) >= 30
        # several buildings are more than one box (an L, a U or a pair of wings)
        lots = {n.split("-")[0] for n in names if n.endswith("buildingb")}
        assert lots or seed != 1


def test_orchard_rows_have_gaps_and_keep_their_lanes() -> None:
    w = _world("orchard", 2)
    ys = sorted({round(o.center[1] / 7.0) for o in w.obstacles})
    assert len(ys) == 8                                               # eight rows, 7 m apart
    per_row = [sum(1 for o in w.obstacles if round(o.center[1] / 7.0) == y) for y in ys]
    assert all(25 <= n < 35 for n in per_row)                         # 35 planting spots, some missing
    # a lane between two rows is free at the flight altitude, with the mission's clearance
    lane_y = 10.0 + 3.5 + 7.0 * 3
    assert clearance(w, (75.0, lane_y, w.mission_altitude)) > _planner_inflation() - 0.55 + 0.5


def test_a_world_without_a_route_is_refused_loudly() -> None:
    doc = {"name": "t", "mission_altitude": 1.8, "start": {"position": [2.0, 10.0]},
           "goal": {"position": [38.0, 10.0]}, "bounds": {"min": [0.0, 0.0], "max": [40.0, 20.0]},
           "orchard": {"rows": 2, "first_row": [8.0, 6.0], "row_length": 24.0, "route_clearance": 1.3},
           # a wall across the whole orchard: no seed can draw a way round it
           "wall": [{"from": [36.0, 0.0], "to": [36.0, 20.0], "height": 5.0}]}
    with pytest.raises(WorldError, match="no layout in .* draws has a route"):
        parse_world(doc, seed=1)


def test_route_problem_names_what_is_wrong() -> None:
    wall = [Box(name="w", center=(10.0, 0.0, 1.5), size=(0.2, 40.0, 3.0))]
    bounds = ((-2.0, -5.0), (22.0, 5.0))
    assert "no route" in route_problem(wall, (0.0, 0.0), (20.0, 0.0), bounds, 1.8, 1.05)
    assert "within" in route_problem(wall, (10.5, 0.0), (20.0, 0.0), bounds, 1.8, 1.05)
    assert "outside" in route_problem(wall, (0.0, 0.0), (30.0, 0.0), bounds, 1.8, 1.05)
    assert route_problem(wall, (0.0, 0.0), (20.0, 0.0), bounds, 3.5, 1.05) == ""     # above the wall
    assert "no turns" in route_problem([], (0.0, 0.0), (20.0, 0.0), bounds, 1.8, 1.05, require_turns=True)


def test_windowed_rasterisation_and_vectorised_distances_match_the_direct_ones() -> None:
    w = _world("campus", 5)
    res = 0.5
    grid = rasterize(w, res, inflate=0.3)
    nx, ny = grid.shape[1], grid.shape[0]
    cx = (w.bounds_min[0] + (np.arange(nx) + 0.5) * res)[None, :]
    cy = (w.bounds_min[1] + (np.arange(ny) + 0.5) * res)[:, None]
    direct = np.zeros_like(grid.occupied)
    for o in w.obstacles:
        if o.z_range[0] <= w.mission_altitude <= o.z_range[1]:
            direct |= _cells_touching(o, cx, cy, res / 2.0, 0.3)
    np.testing.assert_array_equal(grid.occupied, direct)
    rng = np.random.default_rng(0)
    pts = rng.uniform(w.bounds_min, w.bounds_max, (50, 2))
    for p in pts:
        want = min(float(_footprint_distance(o, p.reshape(1, 2))[0]) for o in w.obstacles)
        assert clearance(w, (*p, w.mission_altitude)) == pytest.approx(want, abs=1e-9)


def test_the_simulator_holds_a_large_world_in_one_static_body_and_names_contacts() -> None:
    from zenav.sim.lidar import LidarConfig
    from zenav.sim.simulator import Simulator
    w = _world("campus", 1)
    with Simulator(w, seed=0, lidar=LidarConfig(dropout=0.0, noise_std=0.0, noise_fraction=0.0)) as sim:
        assert pb.getNumBodies(physicsClientId=sim._cid) == 3               # ground, world, vehicle
        # a ray from a point beside a building hits its wall where the geometry says
        b = next(o for o in w.obstacles if isinstance(o, Box) and "building" in o.name)
        x = b.center[0] - b.size[0] / 2.0 - 5.0
        hits = pb.rayTestBatch([[x, b.center[1], 2.0]], [[x + 20.0, b.center[1], 2.0]], physicsClientId=sim._cid)
        assert hits[0][2] * 20.0 == pytest.approx(5.0, abs=1e-3)
        assert w.obstacles[w.footprints.nearest(hits[0][3])].name == b.name


@pytest.mark.parametrize("table,match", [
    ({"lots": [4.5, 3], "route_clearance": 1.3}, "campus.lots"),
    ({"lots": [4, 3]}, "route_clearance"),
    ({"route_clearance": 1.3, "street_width": [16.0, 12.0]}, "campus.street_width"),
])
def test_a_malformed_layout_table_names_the_field(table: dict, match: str) -> None:
    doc = {"name": "t", "mission_altitude": 1.8, "start": {"position": [6.0, 6.0]},
           "goal": {"position": [194.0, 144.0]}, "bounds": {"min": [0.0, 0.0], "max": [200.0, 150.0]},
           "campus": table}
    with pytest.raises(WorldError, match=match):
        parse_world(doc, seed=1)
