"""Simulator core: the vehicle flies its cascaded controllers, collides, and the lidar sees geometry."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from zenav.sim.control import Setpoint, sqrt_controller
from zenav.sim.lidar import LidarConfig
from zenav.sim.simulator import MotorState, Simulator, VehicleCommand
from zenav.sim.world import load_world, parse_world


def _world(**extra: object):
    doc = {"name": "t", "mission_altitude": 2.0, "start": {"position": [0.0, 0.0]},
           "goal": {"position": [10.0, 0.0]}, "bounds": {"min": [-12.0, -12.0], "max": [12.0, 12.0]}}
    doc.update(extra)
    return parse_world(doc)


@pytest.fixture
def sim():
    s = Simulator(_world(), seed=1)
    try:
        yield s
    finally:
        s.close()


def _fly(sim: Simulator, sp: Setpoint, seconds: float) -> None:
    sim.command(VehicleCommand(MotorState.ACTIVE, sp))
    sim.step(seconds)


def test_vehicle_rests_on_the_ground_when_motors_are_off(sim: Simulator) -> None:
    sim.step(1.0)
    t = sim.truth()
    assert t.on_ground and abs(t.position[2] - sim.rest_height) < 0.01
    assert np.linalg.norm(t.velocity) < 0.01


def test_position_setpoint_reaches_altitude_and_holds(sim: Simulator) -> None:
    _fly(sim, Setpoint(position=(0.0, 0.0, 2.0 + sim.rest_height)), 8.0)
    t = sim.truth()
    assert abs(t.position[2] - sim.rest_height - 2.0) < 0.1
    assert np.linalg.norm(t.position[:2]) < 0.05 and not t.on_ground


def test_velocity_setpoint_is_tracked_within_limits_then_hold_stops(sim: Simulator) -> None:
    _fly(sim, Setpoint(position=(0.0, 0.0, 2.0)), 5.0)
    _fly(sim, Setpoint(velocity=(2.0, -1.0, 0.0)), 4.0)
    assert np.allclose(sim.truth().velocity, [2.0, -1.0, 0.0], atol=0.15)
    _fly(sim, Setpoint(velocity=(50.0, 0.0, 0.0)), 6.0)  # beyond WPNAV_SPEED
    assert sim.truth().velocity[0] <= sim.vehicle.limits.speed_xy + 0.2
    max_tilt = 0.0
    sim.command(VehicleCommand(MotorState.ACTIVE, Setpoint.hold()))
    for _ in range(60):
        max_tilt = max(max_tilt, float(np.max(np.abs(sim.step(0.05).rpy[:2]))))
    assert np.linalg.norm(sim.truth().velocity) < 0.2
    assert max_tilt <= sim.vehicle.limits.max_tilt + math.radians(3)


def test_yaw_target_turns_the_vehicle_counter_clockwise(sim: Simulator) -> None:
    _fly(sim, Setpoint(position=(0.0, 0.0, 2.0), yaw=1.2), 5.0)
    assert sim.truth().yaw == pytest.approx(1.2, abs=0.03)
    _fly(sim, Setpoint(position=(0.0, 0.0, 2.0), yaw_rate=-0.5), 1.0)
    assert sim.truth().yaw < 1.0


def test_flight_into_the_truck_is_a_collision_event() -> None:
    with Simulator(load_world("paper-truck"), seed=0) as sim:
        _fly(sim, Setpoint(position=(0.0, 0.0, 1.8)), 4.0)
        assert sim.drain_events() == []
        _fly(sim, Setpoint(velocity=(3.0, 0.0, 0.0)), 6.0)
        events = sim.drain_events()
        hits = [e for e in events if e.kind == "collision"]
        assert hits and hits[0].obstacle == "truck"
        assert 8.0 < hits[0].position[0] < 9.5 and hits[0].speed > 1.0


def test_popup_spawns_on_the_path_ahead_of_the_vehicle() -> None:
    with Simulator(load_world("popup"), seed=0) as sim:
        path = np.array([[0.0, 0.0, 1.8], [10.0, 10.0, 1.8], [25.0, 0.0, 1.8]])
        ev = sim.spawn_popup(path)
        assert ev.kind == "popup" and sim.popup_spawned
        assert ev.position[0] == pytest.approx(8 / math.sqrt(2), abs=0.01)
        assert ev.position[1] == pytest.approx(8 / math.sqrt(2), abs=0.01)
        assert sim.drain_events() == [ev]
        with pytest.raises(RuntimeError, match="already"):
            sim.spawn_popup()
    with Simulator(load_world("paper-truck")) as sim, pytest.raises(RuntimeError, match="no popup"):
        sim.spawn_popup()


def test_popup_obstacle_is_seen_by_the_lidar() -> None:
    with Simulator(load_world("popup"), seed=0, lidar=LidarConfig(dropout=0.0)) as sim:
        _fly(sim, Setpoint(position=(0.0, 0.0, 1.8)), 4.0)
        ang, rng = sim.lidar_scan()
        ahead = (ang < 0.05) | (ang > 2 * math.pi - 0.05)
        assert np.all(rng[ahead] == 0.0)
        sim.spawn_popup()  # default position x = 12 m, 1 m thick: near face at 11.5 m
        ang, rng = sim.lidar_scan()
        assert np.allclose(rng[ahead], 11.5, atol=0.2)


def test_lidar_reads_a_wall_at_five_metres_and_nothing_else() -> None:
    world = _world(wall=[{"from": [5.0, -10.0], "to": [5.0, 10.0], "thickness": 0.2, "height": 4.0}])
    with Simulator(world, seed=2) as sim:
        _fly(sim, Setpoint(position=(0.0, 0.0, 1.5)), 4.0)
        x0 = sim.truth().position[0]
        ang, rng = sim.lidar_scan()
        assert ang.shape == rng.shape == (1600,)
        assert np.all((ang >= 0) & (ang < 2 * math.pi)) and np.all(np.diff(ang) > 0)
        front = (ang < 0.1) | (ang > 2 * math.pi - 0.1)
        good = rng[front][rng[front] > 0]
        expected = (4.9 - x0) / np.cos(ang[front][rng[front] > 0])
        assert np.abs(good - expected).max() < 0.1
        assert abs(float(np.median(good - expected))) < 0.02
        back = np.abs(ang - math.pi) < 1.0  # the wall is only in front: no self-hits behind
        assert np.all(rng[back] == 0.0)
        dropped = np.count_nonzero(rng[np.abs(ang) < 1.0] == 0.0)
        assert dropped < 60


def test_lidar_angles_are_in_the_sensor_frame() -> None:
    world = _world(wall=[{"from": [5.0, -10.0], "to": [5.0, 10.0], "thickness": 0.2, "height": 4.0}])
    with Simulator(world, seed=2, lidar=LidarConfig(dropout=0.0)) as sim:
        _fly(sim, Setpoint(position=(0.0, 0.0, 1.5), yaw=math.pi / 2), 6.0)  # face north
        ang, rng = sim.lidar_scan()
        right = np.abs(ang - 1.5 * math.pi) < 0.02  # the wall (east) is on the vehicle's right
        assert np.allclose(rng[right], 4.9, atol=0.1)
        assert np.all(rng[np.abs(ang - 0.5 * math.pi) < 0.5] == 0.0)


def test_lidar_is_seeded() -> None:
    world = _world(wall=[{"from": [5.0, -10.0], "to": [5.0, 10.0]}])
    scans = []
    for _ in range(2):
        with Simulator(world, seed=9) as sim:
            sim.step(0.5)
            scans.append(sim.lidar_scan())
    assert np.array_equal(scans[0][0], scans[1][0]) and np.array_equal(scans[0][1], scans[1][1])


def test_lidar_scan_is_safe_while_another_thread_steps(sim: Simulator) -> None:
    sim.command(VehicleCommand(MotorState.ACTIVE, Setpoint(position=(0.0, 0.0, 2.0))))
    errors: list[BaseException] = []
    stop = threading.Event()

    def stepper() -> None:
        try:
            while not stop.is_set():
                sim.step(0.02)
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    th = threading.Thread(target=stepper, daemon=True)
    th.start()
    try:
        for _ in range(20):
            ang, rng = sim.lidar_scan()
            assert ang.shape == (1600,)
    finally:
        stop.set()
        th.join(timeout=10)
    assert not errors and not th.is_alive()


def test_bad_inputs_raise_clear_errors(sim: Simulator) -> None:
    for dt in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="dt"):
            sim.step(dt)
    with pytest.raises(ValueError, match="samples"):
        LidarConfig(samples=0)
    with pytest.raises(ValueError, match="min_range"):
        LidarConfig(min_range=30.0)


def test_sqrt_controller_is_linear_near_and_sqrt_far() -> None:
    assert sqrt_controller(0.1, 1.0, 2.5, 0.01) == pytest.approx(0.1)
    far = sqrt_controller(20.0, 1.0, 2.5, 0.01)
    assert far == pytest.approx(math.sqrt(2 * 2.5 * (20.0 - 1.25)))
    assert sqrt_controller(-20.0, 1.0, 2.5, 0.01) == pytest.approx(-far)
    assert sqrt_controller(0.001, 1.0, 2.5, 0.1) == pytest.approx(0.001)


def test_the_position_hold_rejects_steady_wind_and_gusts_are_seeded() -> None:
    world = _world(wind={"mean": [4.0, 0.0, 0.0], "gust_std": 0.8, "gust_tau": 1.5})
    finals = []
    for _ in range(2):
        with Simulator(world, seed=5) as sim:
            _fly(sim, Setpoint(position=(0.0, 0.0, 2.0)), 12.0)
            t = sim.truth()
            assert np.linalg.norm(t.position[:2]) < 0.4          # the integrator holds against it
            assert t.rpy[1] < -0.005                              # leaning west, into the wind
            assert np.linalg.norm(t.wind - [4.0, 0.0, 0.0]) < 4.0
            finals.append(t.position.copy())
    assert np.array_equal(finals[0], finals[1])


def test_vehicle_config_is_validated() -> None:
    from zenav.sim.simulator import VehicleConfig
    for kwargs in ({"mass": 0.0}, {"radius": float("nan")}, {"physics_hz": 10.0}, {"idle_thrust": 1.5},
                   {"drag_linear": -1.0}):
        with pytest.raises(ValueError, match="VehicleConfig"):
            VehicleConfig(**kwargs)


def _wall_world():
    return _world(wall=[{"from": [8.1, -10.0], "to": [8.1, 10.0], "thickness": 0.2, "height": 4.0}])


def test_sweeping_lidar_sees_the_motion_of_one_revolution() -> None:
    """Flying at 3 m/s toward a wall: each sample is taken from where the vehicle was when
    the head pointed that way, so ranges spread over the 0.3 m flown during the sweep."""
    errors = {}
    for distortion in (False, True):
        cfg = LidarConfig(dropout=0.0, noise_std=0.0, noise_fraction=0.0, sweep_distortion=distortion)
        with Simulator(_wall_world(), seed=4, lidar=cfg) as sim:
            _fly(sim, Setpoint(position=(0.0, 0.0, 1.5)), 4.0)
            _fly(sim, Setpoint(velocity=(3.0, 0.0, 0.0)), 2.0)
            t = sim.truth()
            assert t.velocity[0] == pytest.approx(3.0, abs=0.1)
            ang, rng = sim.lidar_scan()
            front = (np.abs(np.angle(np.exp(1j * ang))) < 0.3) & (rng > 0)
            lidar_x = t.position[0] + 0.25 * math.sin(t.rpy[1])  # mount 0.25 m above the CoM, pitched
            expected_now = (8.0 - lidar_x) / np.cos(ang[front])
            errors[distortion] = rng[front] - expected_now
    assert np.abs(errors[False]).max() < 0.02           # one pose: exact geometry
    assert errors[True].min() > -0.02                   # never shorter than from the latest pose
    assert 0.15 < errors[True].max() < 0.35             # up to ~0.1 s x 3 m/s longer
