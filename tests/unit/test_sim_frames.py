"""Pure helpers: ENU/NED conversions, PX4 mode packing, runner options, clearance, raster properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zenav import settings as zsettings
from zenav.config import ConfigError
from zenav.sim.autopilot import Personality, enu_to_ned, ned_to_enu, px4_custom_mode, yaw_enu_to_ned, yaw_ned_to_enu
from zenav.sim.runner import RunnerConfig, parse_host_port
from zenav.sim.settings import PERSONALITIES, SimSettings
from zenav.sim.world import clearance, load_world, parse_world, rasterize


def test_enu_ned_conversions_are_inverse_and_swap_axes() -> None:
    v = np.array([1.0, 2.0, 3.0])  # east, north, up
    assert np.allclose(enu_to_ned(v), [2.0, 1.0, -3.0])
    assert np.allclose(ned_to_enu(enu_to_ned(v)), v)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)      # facing east
    assert yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)      # facing north
    for yaw in np.linspace(-3.0, 3.0, 13):
        assert math.cos(yaw_ned_to_enu(yaw_enu_to_ned(yaw)) - yaw) == pytest.approx(1.0)


def test_px4_custom_mode_packing_matches_the_documented_offboard_value() -> None:
    assert px4_custom_mode(6) == 393216
    assert px4_custom_mode(4, 3) == (4 << 16) | (3 << 24)


def test_runner_options_are_validated() -> None:
    assert parse_host_port("127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_host_port(":0") == ("127.0.0.1", 0)
    for bad in ("localhost", "h:99999", "h:x"):
        with pytest.raises(Exception, match="HOST:PORT|out of range"):
            parse_host_port(bad)
    for kwargs in ({"time_scale": 0.0}, {"time_scale": float("nan")}, {"control_hz": 0.0}, {"lidar_hz": 1e6}):
        with pytest.raises(ValueError):
            RunnerConfig(**kwargs)
    assert RunnerConfig(time_scale=math.inf).time_scale == math.inf


def test_sim_settings_read_host_ports_and_a_param_table() -> None:
    def load(**table):
        return zsettings.load(SimSettings, table, "services.sim")

    assert PERSONALITIES == tuple(p.value for p in Personality)
    st = load(mavlink_target=":14560", autopilot_params={"GUID_TIMEOUT": 2, "WPNAV_SPEED": 300.0})
    assert st.mavlink_target == ("127.0.0.1", 14560) and st.mavlink_bind == ("127.0.0.1", 0)
    assert st.params() == {"GUID_TIMEOUT": 2.0, "WPNAV_SPEED": 300.0}
    # absent: the recommended values of the personality; an empty table: the personality's own
    assert load().params() == {"GUID_TIMEOUT": 1.0}
    assert load(personality="px4").params() == {}
    assert load(autopilot_params={}).params() == {}
    for table, match in (({"autopilot_params": {"GUID_TIMEOUT": "1"}}, "finite number"),
                         ({"autopilot_params": {"GUID_TIMEOUT": True}}, "finite number"),
                         ({"autopilot_params": 1.0}, "table"),
                         ({"mavlink_target": "localhost"}, "HOST:PORT"),
                         ({"mavlink_bind": "h:70000"}, "out of range"),
                         ({"personality": "inav"}, "one of"),
                         ({"truth_hz": 0.0}, "truth_hz")):
        with pytest.raises(ConfigError, match=rf"services\.sim\..*{match}"):
            load(**table)


def test_clearance_to_the_truck() -> None:
    world = load_world("paper-truck")
    assert clearance(world, (0.0, 0.0, 1.8)) == pytest.approx(9.25)
    assert clearance(world, (10.0, 0.0, 1.8)) == 0.0
    assert math.isinf(clearance(world, (0.0, 0.0, 3.5)))   # above the roof
    with pytest.raises(ValueError):
        clearance(world, (0.0, float("nan"), 1.0))


@settings(max_examples=60, deadline=None)
@given(cx=st.floats(2.0, 8.0), cy=st.floats(-3.0, 3.0), sx=st.floats(0.05, 3.0), sy=st.floats(0.05, 3.0),
       yaw=st.floats(-math.pi, math.pi), res=st.sampled_from([0.1, 0.25, 0.5, 1.0]),
       u=st.floats(-0.5, 0.5), v=st.floats(-0.5, 0.5))
def test_every_point_of_a_box_lies_in_an_occupied_cell(cx, cy, sx, sy, yaw, res, u, v) -> None:
    doc = {"name": "t", "mission_altitude": 1.0, "start": {"position": [-4.0, -4.0]},
           "goal": {"position": [-4.0, 4.0]}, "bounds": {"min": [-5.0, -5.0], "max": [12.0, 6.0]},
           "box": [{"center": [cx, cy, 1.0], "size": [sx, sy, 2.0], "yaw": yaw}]}
    grid = rasterize(parse_world(doc), res)
    px = cx + u * sx * math.cos(yaw) - v * sy * math.sin(yaw)
    py = cy + u * sx * math.sin(yaw) + v * sy * math.cos(yaw)
    iy, ix = grid.cell_of((px, py))
    # a point exactly on a cell edge belongs to either neighbour
    near = grid.occupied[max(iy - 1, 0):iy + 2, max(ix - 1, 0):ix + 2]
    assert grid.occupied[iy, ix] or (near.any() and (abs(px / res - round(px / res)) < 1e-6
                                                     or abs(py / res - round(py / res)) < 1e-6))
    # and the raster is no larger than the box grown by one cell diagonal
    area = grid.occupied.sum() * res * res
    assert area <= (sx + 2 * res * 1.5) * (sy + 2 * res * 1.5) + 1e-9
