"""Unit tests of the carrot path follower (services/local_planner/follower.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav.services.local_planner.follower import FollowerConfig, PathFollower, validate_path

STRAIGHT = np.array([[0.0, 0.0], [10.0, 0.0]])


def follower_on(path: np.ndarray, altitude: float = 3.0, **cfg) -> PathFollower:
    f = PathFollower(FollowerConfig(**cfg))
    f.set_path(path, altitude)
    return f


def walk_to(f: PathFollower, x: float, y: float = 0.0, z: float = 3.0):
    """Fly along the x axis to ``(x, y)`` in 1 m steps (progress moves by a window per step)."""
    cmd = None
    for xi in list(np.arange(0.0, x, 1.0)) + [x]:
        cmd = f.step(np.array([xi, y, z]))
    return cmd


def test_carrot_is_lookahead_ahead_and_pulls_back_to_the_path() -> None:
    f = follower_on(STRAIGHT, lookahead=2.0)
    cmd = f.step(np.array([3.0, 1.0, 3.0]))
    assert cmd.progress == pytest.approx(3.0)
    assert cmd.cross_track == pytest.approx(1.0)
    np.testing.assert_allclose(cmd.carrot, [5.0, 0.0])
    assert cmd.target_direction == pytest.approx(math.atan2(-1.0, 2.0))
    assert cmd.desired_speed == pytest.approx(f.config.cruise_speed)
    assert not cmd.goal_reached


def test_progress_never_jumps_backward() -> None:
    f = follower_on(STRAIGHT)
    walk_to(f, 6.0)
    cmd = f.step(np.array([2.0, 0.5, 3.0]))  # pushed back (e.g. a detour): progress stays
    assert cmd.progress == pytest.approx(6.0)


def test_progress_window_ignores_a_later_part_of_a_looping_path() -> None:
    """A U-shaped path whose return leg passes 1 m from the start: the projection must stay on
    the first leg instead of jumping to the return leg."""
    u_path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 1.0], [0.0, 1.0]])
    f = follower_on(u_path, progress_window=5.0)
    f.step(np.array([0.0, 0.0, 3.0]))
    cmd = f.step(np.array([1.0, 0.9, 3.0]))  # nearer to the return leg
    assert cmd.progress == pytest.approx(1.0)
    assert cmd.cross_track == pytest.approx(0.9)


def test_goal_reached_within_tolerance_latches_hold() -> None:
    f = follower_on(STRAIGHT, goal_tolerance=0.5)
    far = walk_to(f, 9.0)
    assert not far.goal_reached and 0.0 < far.desired_speed < f.config.cruise_speed
    near = f.step(np.array([9.7, 0.1, 3.0]))
    assert near.goal_reached and near.desired_speed == 0.0 and math.isnan(near.target_direction)
    again = f.step(np.array([9.0, 0.0, 3.0]))  # drifted off: still held until a new path
    assert again.goal_reached
    f.set_path(STRAIGHT + [0.0, 5.0], 3.0)
    assert not f.step(np.array([9.0, 0.0, 3.0])).goal_reached


def test_progress_window_limits_a_jump_per_step() -> None:
    f = follower_on(STRAIGHT, progress_window=5.0)
    f.step(np.array([0.0, 0.0, 3.0]))
    assert f.step(np.array([9.0, 0.0, 3.0])).progress == pytest.approx(5.0)
    assert f.step(np.array([9.0, 0.0, 3.0])).progress == pytest.approx(9.0)


def test_new_path_is_joined_where_the_vehicle_is() -> None:
    """A path re-sent (or replanned) while the vehicle is 7 m along it: no carrot behind."""
    f = follower_on(STRAIGHT)
    walk_to(f, 7.0)
    f.set_path(STRAIGHT, 3.0)
    cmd = f.step(np.array([7.0, 0.2, 3.0]))
    assert cmd.progress == pytest.approx(7.0)
    assert abs(cmd.target_direction) < 0.2


def test_end_of_loop_path_is_not_reached_at_the_start() -> None:
    """A closed loop ends where it starts: the goal is reached only after flying it."""
    loop = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0], [0.0, 5.0], [0.0, 0.1]])
    f = follower_on(loop)
    assert not f.step(np.array([0.0, 0.0, 3.0])).goal_reached


def test_approach_speed_decreases_towards_the_end() -> None:
    f = follower_on(np.array([[0.0, 0.0], [30.0, 0.0]]))
    speeds = [walk_to(f, x).desired_speed for x in (20.0, 28.5, 29.2, 29.45)]
    assert speeds[0] == pytest.approx(f.config.cruise_speed)
    assert all(a > b for a, b in zip(speeds, speeds[1:]))


def test_altitude_held_by_p_control() -> None:
    f = follower_on(STRAIGHT, altitude=3.0, kp_z=1.0, vz_max=1.0)
    assert f.step(np.array([0.0, 0.0, 2.7])).vz == pytest.approx(0.3)
    assert f.step(np.array([0.0, 0.0, 8.0])).vz == pytest.approx(-1.0)


def test_single_point_path_goes_to_the_point() -> None:
    f = follower_on(np.array([[4.0, 3.0]]))
    cmd = f.step(np.array([0.0, 0.0, 3.0]))
    assert cmd.target_direction == pytest.approx(math.atan2(3.0, 4.0))
    assert f.step(np.array([4.0, 3.2, 3.0])).goal_reached


def test_duplicate_points_removed() -> None:
    path = validate_path(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_array_equal(path, [[0.0, 0.0], [1.0, 0.0]])


@pytest.mark.parametrize(
    "points",
    [np.zeros((0, 2)), np.zeros((3, 3)), np.zeros(4), np.array([[0.0, np.nan]])],
)
def test_bad_paths_rejected(points: np.ndarray) -> None:
    with pytest.raises(ValueError):
        PathFollower().set_path(points, 3.0)


def test_step_without_path_or_with_bad_position_raises() -> None:
    with pytest.raises(RuntimeError):
        PathFollower().step(np.zeros(3))
    f = follower_on(STRAIGHT)
    with pytest.raises(ValueError):
        f.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        f.step(np.zeros(2))
