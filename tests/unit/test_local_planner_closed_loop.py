"""Closed-loop tests of the local planner in the kinematic 2-D harness
(services/local_planner/sim2d.py): a point vehicle with acceleration limits, a ray-cast lidar
at 10 Hz, circles and boxes.

Clearance here is *surface clearance*: distance from the vehicle centre to the nearest obstacle
surface minus the vehicle radius (0.55 m), i.e. the gap between the props' circle and the
obstacle.  The issue asks for >= 0.5 m.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.local_planner.planner import LocalPlanner, LocalPlannerConfig
from zenav.services.local_planner.policy import PolicyConfig
from zenav.services.local_planner.sim2d import (
    Box,
    Circle,
    ClosedLoopResult,
    Lidar2D,
    PointVehicle,
    World2D,
    run_closed_loop,
)

ALTITUDE = 2.0
MIN_CLEARANCE = 0.5


def fly(
    world: World2D,
    path: list[list[float]],
    *,
    n_beams: int = 720,
    noise: float = 0.02,
    duration_s: float = 60.0,
    policy: PolicyConfig | None = None,
    link_up=None,
    stop_on_goal: bool = True,
) -> ClosedLoopResult:
    planner = LocalPlanner(LocalPlannerConfig(policy=policy or PolicyConfig()))
    assert planner.set_path(np.array(path, dtype=float), seq=1, stamp=1.0, altitude=ALTITUDE).accepted
    start = np.array([path[0][0], path[0][1], ALTITUDE])
    return run_closed_loop(
        planner, world, PointVehicle(position=start),
        lidar=Lidar2D(n_beams=n_beams, noise_std=noise, seed=11),
        duration_s=duration_s, link_up=link_up, stop_on_goal=stop_on_goal,
    )


def cross_track_after(result: ClosedLoopResult, x_min: float) -> float:
    """Largest distance from the x axis once the vehicle is beyond ``x_min``."""
    beyond = result.positions[:, 0] > x_min
    return float(np.abs(result.positions[beyond, 1]).max())


@pytest.mark.parametrize("n_beams", [360, 1600])
@pytest.mark.parametrize("offset", [0.0, 0.25, -0.4])
def test_pole_on_straight_path_passed_with_clearance_and_return(n_beams: int, offset: float) -> None:
    world = World2D((Circle(10.0, offset, 0.5),))
    r = fly(world, [[0.0, 0.0], [20.0, 0.0]], n_beams=n_beams)
    assert r.goal_reached
    assert r.min_clearance >= MIN_CLEARANCE
    assert np.abs(r.positions[:, 1]).max() > 1.0, "it did go round"
    assert cross_track_after(r, 16.0) < 0.15, "back on the path after the obstacle"
    assert np.all(np.abs(r.positions[:, 2] - ALTITUDE) < 0.05), "altitude held"


def test_wall_across_path_passed_round_its_nearer_end() -> None:
    world = World2D((Box(9.5, -5.0, 10.0, 1.5),))  # its nearer end is to the north
    r = fly(world, [[0.0, 0.0], [20.0, 0.0]])
    assert r.goal_reached and r.min_clearance >= MIN_CLEARANCE
    assert r.positions[:, 1].max() > 1.5 and r.positions[:, 1].min() > -0.5
    assert cross_track_after(r, 16.0) < 0.15


def test_slalom_between_poles() -> None:
    poles = (Circle(6.0, 0.3, 0.4), Circle(11.0, -0.3, 0.4), Circle(16.0, 0.3, 0.4))
    r = fly(World2D(poles), [[0.0, 0.0], [22.0, 0.0]])
    assert r.goal_reached and r.min_clearance >= MIN_CLEARANCE


@pytest.mark.parametrize("half_width", [1.6, 2.0])
def test_straight_corridor_is_traversed(half_width: float) -> None:
    walls = (Box(2.0, half_width, 20.0, half_width + 0.5), Box(2.0, -half_width - 0.5, 20.0, -half_width))
    r = fly(World2D(walls), [[0.0, 0.0], [22.0, 0.0]])
    assert r.goal_reached and r.min_clearance >= MIN_CLEARANCE
    assert np.abs(r.positions[:, 1]).max() < half_width - 0.55, "through it, not round it"


def test_l_shaped_corridor_is_traversed() -> None:
    walls = (Box(-1.0, -2.5, 12.0, -2.0), Box(-1.0, 2.0, 8.0, 2.5),
             Box(12.0, -2.5, 12.5, 20.0), Box(7.5, 2.0, 8.0, 20.0))
    r = fly(World2D(walls), [[0.0, 0.0], [10.0, 0.0], [10.0, 18.0]])
    assert r.goal_reached and r.min_clearance >= MIN_CLEARANCE
    assert r.positions[-1, 1] > 17.0


def test_link_loss_continue_then_hold_at_end_then_land() -> None:
    """Link lost at t = 5 s: the vehicle keeps flying the last path round the obstacle, holds
    at its end, and lands link_lost_land_after_s = 30 s after the loss."""
    world = World2D((Circle(10.0, 0.2, 0.5),))
    r = fly(world, [[0.0, 0.0], [20.0, 0.0]], duration_s=40.0, link_up=lambda t: t < 5.0,
            policy=PolicyConfig(on_link_lost="continue", link_lost_land_after_s=30.0),
            stop_on_goal=False)
    modes = np.array(r.modes)
    t_hold = r.times[np.argmax(modes == "hold")]
    t_land = r.times[np.argmax(modes == "land")]
    assert np.all(modes[r.times < t_hold] == "follow")
    assert 15.0 < t_hold < 35.0
    assert np.all(modes[(r.times >= t_hold) & (r.times < t_land)] == "hold")
    assert t_land == pytest.approx(35.0, abs=0.11)
    assert np.all(modes[r.times >= t_land] == "land")
    assert r.min_clearance >= MIN_CLEARANCE
    assert math.hypot(*(r.positions[-1, :2] - [20.0, 0.0])) < 0.6, "held at the path's end"
    assert r.positions[-1, 2] < ALTITUDE - 1.0, "descending"


def test_link_loss_hold_stops_where_it_is() -> None:
    r = fly(World2D(()), [[0.0, 0.0], [20.0, 0.0]], duration_s=12.0, link_up=lambda t: t < 3.0,
            policy=PolicyConfig(on_link_lost="hold", link_lost_land_after_s=30.0), stop_on_goal=False)
    assert set(r.modes[r.times.tolist().index(3.0):]) == {"hold"}
    assert r.positions[-1, 0] < 8.0 and r.speeds[-1] < 0.05


class PopUp:
    """A pole that appears ``ahead`` metres in front of the vehicle once it passes x = 8 m."""

    def __init__(self, ahead: float) -> None:
        self.ahead = ahead
        self.world: World2D | None = None

    def __call__(self, t: float, position: np.ndarray) -> World2D:
        if self.world is None and position[0] >= 8.0:
            self.world = World2D((Circle(float(position[0]) + self.ahead, 0.1, 0.4),))
        return self.world or World2D(())


def test_pop_up_obstacle_in_braking_range_is_avoided() -> None:
    popup = PopUp(ahead=2.6)  # surface 2.2 m ahead of the centre at 1.5 m/s
    r = fly(popup, [[0.0, 0.0], [25.0, 0.0]])  # type: ignore[arg-type]
    assert popup.world is not None and r.goal_reached
    assert r.min_clearance >= MIN_CLEARANCE


def test_start_inside_the_safety_radius_backs_off_and_goes_on() -> None:
    """Hovering with a pole 0.39 m from the vehicle's surface, ahead on the path: no deadlock;
    it never gets closer, works its way round and reaches the goal."""
    pole = Circle(1.2, 0.3, 0.3)
    start_gap = pole.distance(0.0, 0.0) - 0.55
    r = fly(World2D((pole,)), [[0.0, 0.0], [15.0, 0.0]])
    assert r.goal_reached
    assert r.min_clearance >= start_gap - 0.02
    assert r.clearances[-1] > MIN_CLEARANCE


def test_u_trap_reports_a_stall_and_stays_safe() -> None:
    """A U-shaped obstacle open towards the vehicle is VFH's classic local minimum: the
    planner must stay clear of it and say it is stalled (the ground then replans)."""
    trap = (Box(8.0, -3.0, 8.5, 3.0), Box(4.0, 3.0, 8.5, 3.5), Box(4.0, -3.5, 8.5, -3.0))
    planner = LocalPlanner()
    planner.set_path(np.array([[0.0, 0.0], [16.0, 0.0]]), seq=1, stamp=1.0, altitude=ALTITUDE)
    vehicle = PointVehicle(position=np.array([0.0, 0.0, ALTITUDE]))
    stalls = []
    world = World2D(trap)
    lidar = Lidar2D(n_beams=720)

    from zenav.services.local_planner.planner import ScanData, VehicleState

    for i in range(400):
        t = i * 0.1
        planner.update_link(True, t)
        angles, ranges = lidar.scan(world, vehicle.position[0], vehicle.position[1], vehicle.yaw)
        out = planner.step(ScanData(angles, ranges, t),
                           VehicleState(vehicle.position.copy(), vehicle.velocity.copy(), vehicle.yaw, t), t)
        stalls.append(out.stalled_s)
        assert world.surface_distance(vehicle.position[0], vehicle.position[1]) - 0.55 >= MIN_CLEARANCE
        vehicle.step(out.velocity, out.yaw_rate, 0.1)
    assert max(stalls) > 10.0


def _fly_direct(world: World2D, target: tuple[float, float, float], duration_s: float = 40.0,
                path: list[list[float]] | None = None) -> tuple[LocalPlanner, ClosedLoopResult]:
    """An operator's goto as the local planner flies it: from hover at the origin (on the
    global ``path``, when given), straight to ``target`` with the avoidance in the loop."""
    planner = LocalPlanner(LocalPlannerConfig())
    if path is not None:
        assert planner.set_path(np.array(path, float), seq=1, stamp=1.0, altitude=ALTITUDE).accepted
    assert planner.set_direct_target(np.array(target, float)).startswith("direct to")
    vehicle = PointVehicle(position=np.array([0.0, 0.0, ALTITUDE]))
    return planner, run_closed_loop(planner, world, vehicle, lidar=Lidar2D(n_beams=720, noise_std=0.02, seed=3),
                                    duration_s=duration_s)


def test_a_goto_into_a_truck_stops_short_of_it_with_clearance():
    """Issue: `goto 10 0 1.8` in paper-truck, a point inside the truck, flew into it at 3.6 m/s.
    Flown by the local planner, the avoidance keeps the vehicle clear; it never gets there."""
    truck = World2D((Box(6.5, -0.75, 13.5, 0.75),))
    _, r = _fly_direct(truck, (10.0, 0.0, ALTITUDE))
    assert r.min_clearance >= MIN_CLEARANCE, r.min_clearance
    assert not r.goal_reached                            # it looks for a way in, and stays clear


def test_a_goto_past_an_obstacle_goes_round_it_and_stops_there_and_resume_rejoins_the_path():
    box = World2D((Box(4.0, -1.0, 5.0, 1.0),))
    planner, r = _fly_direct(box, (9.0, 0.0, ALTITUDE), path=[[0.0, 0.0], [0.0, 8.0]])
    assert r.goal_reached and r.min_clearance >= MIN_CLEARANCE
    assert math.hypot(r.positions[-1, 0] - 9.0, r.positions[-1, 1]) < 0.5
    assert r.speeds[-1] < 0.05
    # a global path that comes meanwhile waits; resume hands the vehicle back to it
    assert planner.set_path(np.array([[9.0, 0.0], [9.0, 6.0]]), seq=2, stamp=2.0, altitude=ALTITUDE).accepted
    np.testing.assert_allclose(planner.direct_target, [9.0, 0.0, ALTITUDE])
    assert planner.set_direct_target(None) == "back to the global path"
    assert planner.direct_target is None
    np.testing.assert_allclose(planner.follower.path[-1], [9.0, 6.0])
    with pytest.raises(ValueError, match="three finite"):
        planner.set_direct_target(np.array([1.0, math.nan, 2.0]))



def test_a_gap_the_histogram_closes_is_flown_along_a_path_clear_in_the_scan():
    """paper-room's west room, where the vehicle shuttled for 240 s: below a shelf's end, a
    partition's end 3 m away and the door beyond.  Seen at an angle from here the gap is closed
    in the histogram (anything within 3.6 m blocks its sector): every sector but the way back is
    blocked, and VFH+ turns back.  The global path through the gap keeps 1.05 m from every
    return of this very scan, so the vehicle flies along it, towards a point of the path whose
    line keeps that clearance too."""
    from zenav.services.local_planner.vfh import VectorFieldHistogram, VfhConfig, VfhStatus
    world = World2D((Box(1.0, 3.6, 5.0, 4.4), Box(8.0, -2.0, 8.1, 3.5), Box(8.0, 6.5, 8.1, 12.0),
                     Box(-2.0, -2.1, 18.0, -2.0)))
    here = np.array([4.95, 1.96])
    path = np.array([[4.95, 2.2], [5.9, 2.55], [6.3, 3.1], [6.6, 4.0], [7.0, 4.6], [8.0, 4.9]])
    carrots = np.array([[6.3, 3.1], [5.9, 2.55], [5.4, 2.35]])           # 2 m, 1 m, 0.5 m ahead
    target = math.atan2(*(carrots[0] - here)[::-1])
    angles, ranges = Lidar2D(n_beams=1600, noise_std=0.0).scan(world, *here, 0.7)
    pose = (*here, 0.7)
    plain = VectorFieldHistogram(VfhConfig()).decide(angles, ranges, pose, (0.5, 0.0), target, 1.0)
    assert plain.status is VfhStatus.AVOIDING and math.cos(plain.direction - target) < 0.0, "it turns back"
    d = VectorFieldHistogram(VfhConfig()).decide(angles, ranges, pose, (0.5, 0.0), target, 1.0,
                                                 path_ahead=path, carrots=carrots)
    assert d.status is VfhStatus.CLEAR and d.speed > 0.0 and "path clear in the scan" in d.reason
    assert math.cos(d.direction - target) > 0.9                          # on along the path
    assert d.free_travel >= 1.0
    # a path that runs into the partition is not flown through its blocked sector
    into_wall = np.array([[4.95, 2.2], [7.0, 2.6], [9.0, 3.0]])
    w = VectorFieldHistogram(VfhConfig()).decide(angles, ranges, pose, (0.5, 0.0), target, 1.0,
                                                 path_ahead=into_wall, carrots=carrots)
    assert w.status is not VfhStatus.CLEAR
