"""World files: every built-in scenario loads and validates; rasterisation matches geometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from zenav.sim.world import (
    BUILTIN_WORLDS,
    Box,
    Cylinder,
    WorldError,
    hidden_obstacles,
    load_world,
    parse_world,
    rasterize,
)


def _minimal(**extra: object) -> dict:
    doc = {"name": "t", "mission_altitude": 2.0, "start": {"position": [0.0, 0.0]},
           "goal": {"position": [10.0, 0.0]}, "bounds": {"min": [-2.0, -5.0], "max": [12.0, 5.0]}}
    doc.update(extra)
    return doc


@pytest.mark.parametrize("name", BUILTIN_WORLDS)
def test_each_builtin_world_loads(name: str) -> None:
    world = load_world(name, seed=3)
    assert world.name == name
    assert world.mission_altitude > 0
    assert len(world.obstacles) > 0
    grid = rasterize(world, 0.5)
    assert not grid.is_occupied(world.start_xy) and not grid.is_occupied(world.goal_xy)


def test_truck_world_matches_the_paper() -> None:
    world = load_world("paper-truck")
    truck = next(o for o in world.obstacles if o.name == "truck")
    assert isinstance(truck, Box)
    assert sorted(truck.size) == [1.5, 3.0, 7.0]
    assert 1.5 <= world.mission_altitude <= 2.0 < truck.z_range[1]
    # the truck blocks the straight line from start to goal
    grid = rasterize(world, 0.25)
    xs = np.linspace(world.start_xy[0], world.goal_xy[0], 200)
    assert any(grid.is_occupied((x, 0.0)) for x in xs)


def test_popup_world_has_a_popup_absent_from_the_static_obstacles() -> None:
    world = load_world("popup")
    assert world.popup is not None and world.popup.trigger == "first_plan"
    assert all(o.name != "popup" for o in world.obstacles)
    with_popup = rasterize(world, 0.25, include_popup=True)
    without = rasterize(world, 0.25)
    assert with_popup.occupied.sum() > without.occupied.sum()


def test_forest_is_seeded_and_density_scales_tree_count() -> None:
    a, b, c = load_world("forest", seed=7), load_world("forest", seed=7), load_world("forest", seed=8)
    assert a.obstacles == b.obstacles and a.obstacles != c.obstacles
    sparse, dense = load_world("forest", seed=1, density=0.01), load_world("forest", seed=1, density=0.06)
    assert len(dense.obstacles) > 3 * len(sparse.obstacles)
    assert all(isinstance(o, Cylinder) for o in dense.obstacles)
    for o in dense.obstacles:  # clearance around start and goal is respected
        assert math.dist(o.center, dense.start_xy) > 2.5 and math.dist(o.center, dense.goal_xy) > 2.5


def test_corridor_gaps_are_two_to_three_metres() -> None:
    world = load_world("corridor")
    for x in (8.0, 16.0, 24.0):
        column = rasterize(world, 0.05, bounds=((x - 0.02, -7.9), (x + 0.02, 7.9))).occupied[:, 0]
        free = np.flatnonzero(~column)
        assert free.size > 0
        gap = (free[-1] - free[0] + 1) * 0.05
        assert 2.0 - 0.06 <= gap <= 3.0 + 0.06


def test_rasterize_is_exact_for_an_axis_aligned_box_and_respects_altitude() -> None:
    world = parse_world(_minimal(box=[{"center": [5.0, 0.0, 1.0], "size": [1.0, 2.0, 2.0]}]))
    grid = rasterize(world, 0.5, bounds=((0.0, -5.0), (10.0, 5.0)), altitude=1.0)
    assert grid.occupied.sum() == 2 * 4
    assert grid.is_occupied((5.0, 0.0)) and not grid.is_occupied((6.0, 0.0))
    assert rasterize(world, 0.5, altitude=2.5).occupied.sum() == 0
    inflated = rasterize(world, 0.5, bounds=((0.0, -5.0), (10.0, 5.0)), altitude=1.0, inflate=0.5)
    assert inflated.occupied.sum() == 4 * 6


def test_thin_rotated_wall_is_never_lost_between_cell_centres() -> None:
    world = parse_world(_minimal(wall=[{"from": [2.0, -4.0], "to": [8.0, 3.0], "thickness": 0.05}]))
    grid = rasterize(world, 1.0)
    for t in np.linspace(0.01, 0.99, 50):
        assert grid.is_occupied((2.0 + 6.0 * t, -4.0 + 7.0 * t))


def test_cylinder_rasterisation_area_is_close_to_pi_r_squared() -> None:
    world = parse_world(_minimal(cylinder=[{"center": [5.0, 0.0], "radius": 1.5, "height": 3.0}]))
    grid = rasterize(world, 0.02, altitude=1.0)
    area = grid.occupied.sum() * 0.02**2
    assert area == pytest.approx(math.pi * 1.5**2, rel=0.03)


@pytest.mark.parametrize("bad, message", [
    ({"mission_altitude": -1.0}, "mission_altitude"),
    ({"start": {"position": [0.0]}}, "start.position"),
    ({"goal": {"position": [100.0, 0.0]}}, "outside the bounds"),
    ({"box": [{"center": [0.0, 0.0, 1.0], "size": [1.0, 1.0, 2.0]}]}, "inside"),
    ({"box": [{"center": [5.0, 0.0, 1.0], "size": [1.0, -1.0, 2.0]}]}, "size"),
    ({"cylinder": [{"center": [5.0, 0.0], "radius": float("nan"), "height": 2.0}]}, "radius"),
    ({"wall": [{"from": [5.0, 0.0], "to": [5.0, 0.0]}]}, "coincide"),
    ({"popup": {"shape": "sphere", "position": [5.0, 0.0]}}, "popup.shape"),
])
def test_invalid_documents_raise_a_clear_error(bad: dict, message: str) -> None:
    with pytest.raises(WorldError, match=message):
        parse_world(_minimal(**bad))


def test_unknown_world_name_and_bad_resolution_raise() -> None:
    with pytest.raises(WorldError, match="built-in worlds"):
        load_world("no-such-world")
    world = load_world("paper-truck")
    for res in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="resolution"):
            rasterize(world, res)


def test_user_json_world_file_loads(tmp_path) -> None:
    import json
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(_minimal(box=[{"center": [5.0, 0.0, 1.0], "size": [1.0, 1.0, 2.0]}])))
    world = load_world(path)
    assert world.name == "t" and len(world.obstacles) == 1


@pytest.mark.parametrize("name", sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "sim" / "worlds").glob("*.toml")))
def test_every_world_is_seen_by_the_lidar_or_flown_over(name: str) -> None:
    """At the world's mission altitude each obstacle is either in the lidar's scan plane (with a
    margin for tilt) or below the vehicle's body: paper-room's 1.8 m table stood between the
    body's bottom (1.5 m) and the scan plane (1.93 m), and the vehicle flew into it unseen."""
    from zenav.sim.lidar import LidarConfig
    from zenav.sim.simulator import VehicleConfig
    v = VehicleConfig()
    for seed in (1, 2, 3):
        world = load_world(name, seed=seed)
        bottom = world.mission_altitude                      # the autopilot's altitude is the CoM's above its rest
        scan_z = bottom + v.height / 2.0 + LidarConfig().mount_offset[2]
        assert hidden_obstacles(world, (bottom, bottom + v.height), scan_z) == [], (name, seed)
