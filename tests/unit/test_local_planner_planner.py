"""Unit tests of LocalPlanner.step (services/local_planner/planner.py): the combination of
VFH, follower and safety policy the Zenoh shell drives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from zenav import settings as zsettings
from zenav.config import ConfigError
from zenav.services.local_planner.planner import LocalPlanner, LocalPlannerConfig, ScanData, VehicleState
from zenav.services.local_planner.policy import LinkLostAction, Mode, PolicyConfig
from zenav.services.local_planner.settings import LocalPlannerSettings
from zenav.services.local_planner.sim2d import Circle, Lidar2D, World2D
from zenav.services.local_planner.vfh import VectorFieldHistogram, VfhStatus

PATH = np.array([[0.0, 0.0], [20.0, 0.0]])
LIDAR = Lidar2D(n_beams=360)


def scan(world: World2D, t: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> ScanData:
    angles, ranges = LIDAR.scan(world, x, y, yaw)
    return ScanData(angles, ranges, t)


def state(t: float, x: float = 0.0, y: float = 0.0, z: float = 3.0, yaw: float = 0.0) -> VehicleState:
    return VehicleState(np.array([x, y, z]), np.zeros(3), yaw, t)


def planner_with_path(**policy) -> LocalPlanner:
    p = LocalPlanner(LocalPlannerConfig(policy=PolicyConfig(**policy)))
    p.update_link(True, 0.0)
    assert p.set_path(PATH, seq=1, stamp=1.0, altitude=3.0).accepted
    return p


def test_follow_in_open_space() -> None:
    p = planner_with_path()
    out = p.step(scan(World2D(()), 1.0), state(1.0, z=2.5), 1.0)
    assert out.mode is Mode.FOLLOW and out.vfh_status is VfhStatus.CLEAR
    assert out.vx > 1.0 and out.vy == pytest.approx(0.0, abs=1e-9)
    assert out.vz == pytest.approx(0.5), "climbs to the mission altitude"
    assert out.ttl_s == p.config.setpoint_ttl_s
    assert out.histogram.shape == (p.config.vfh.n_sectors,) and out.sector_deg == 5.0
    assert out.progress == pytest.approx(0.0)


def test_hold_without_path_and_no_motion() -> None:
    p = LocalPlanner()
    p.update_link(True, 0.0)
    out = p.step(scan(World2D(()), 1.0), state(1.0), 1.0)
    assert out.mode is Mode.HOLD and "no path" in out.reason
    assert (out.vx, out.vy, out.vz, out.yaw_rate) == (0.0, 0.0, 0.0, 0.0)
    assert out.vfh_status is VfhStatus.HOLD, "the histogram is still computed for display"


def test_obstacle_ahead_is_avoided() -> None:
    p = planner_with_path()
    world = World2D((Circle(3.0, 0.2, 0.5),))
    out = p.step(scan(world, 1.0), state(1.0), 1.0)
    assert out.mode is Mode.FOLLOW and out.vfh_status is VfhStatus.AVOIDING
    assert out.vy < 0.0, "the pole is left of the path: pass it on the right"
    assert not out.blocked[int((out.direction % (2 * math.pi)) / math.radians(5.0))]


def test_all_blocked_brakes_with_zero_velocity() -> None:
    p = planner_with_path()
    ring = World2D(tuple(Circle(1.4 * math.cos(a), 1.4 * math.sin(a), 0.25)
                         for a in np.linspace(0.0, 2 * math.pi, 20, endpoint=False)))
    out = p.step(scan(ring, 1.0), state(1.0, z=3.0), 1.0)
    assert out.mode is Mode.BRAKE and out.vfh_status is VfhStatus.BLOCKED
    assert (out.vx, out.vy, out.yaw_rate) == (0.0, 0.0, 0.0)
    assert out.vz == pytest.approx(0.0)


def test_stale_scan_brakes_and_timer_ticks_keep_last_decision() -> None:
    p = planner_with_path(scan_timeout_s=0.5)
    world = World2D(())
    first = p.step(scan(world, 1.0), state(1.0), 1.0)
    tick = p.step(None, state(1.2), 1.2)
    assert tick.mode is Mode.FOLLOW and "last avoidance decision" in tick.reason
    assert (tick.vx, tick.vy) == (first.vx, first.vy)
    late = p.step(None, state(1.6), 1.6)
    assert late.mode is Mode.BRAKE and "scan stale" in late.reason
    assert (late.vx, late.vy, late.vz) == (0.0, 0.0, 0.0)


def test_malformed_inputs_are_counted_not_raised() -> None:
    p = planner_with_path()
    good = p.step(scan(World2D(()), 1.0), state(1.0), 1.0)
    assert good.mode is Mode.FOLLOW
    bad_scan = ScanData(np.zeros(3), np.zeros(4), 1.1)
    bad_state = VehicleState(np.array([np.nan, 0.0, 0.0]), np.zeros(3), 0.0, 1.1)
    out = p.step(bad_scan, bad_state, 1.1)
    assert p.stats.rejected_scans == 1 and p.stats.rejected_states == 1
    assert out.mode is Mode.FOLLOW, "the last good inputs are still fresh"
    out = p.step(bad_scan, bad_state, 2.0)
    assert out.mode is Mode.BRAKE, "then they go stale"
    with pytest.raises(ValueError):
        p.step(None, None, math.nan)


def test_path_accepted_only_if_newer_and_valid() -> None:
    p = planner_with_path()
    other = np.array([[0.0, 0.0], [0.0, 20.0]])
    assert not p.set_path(other, seq=1, stamp=1.0, altitude=3.0).accepted
    assert not p.set_path(other, seq=0, stamp=0.5, altitude=3.0).accepted
    verdict = p.set_path(np.array([[0.0, np.nan]]), seq=9, stamp=9.0, altitude=3.0)
    assert not verdict.accepted and "invalid" in verdict.reason
    assert p.stats.rejected_paths == 3
    np.testing.assert_array_equal(p.follower.path, PATH)
    assert p.set_path(other, seq=2, stamp=2.0, altitude=4.0).accepted
    np.testing.assert_array_equal(p.follower.path, other)
    out = p.step(scan(World2D(()), 3.0), state(3.0), 3.0)
    assert out.vy > 1.0 and out.vz == pytest.approx(1.0)


def test_link_loss_land_output() -> None:
    p = planner_with_path(on_link_lost="land")
    p.update_link(False, 1.0)
    out = p.step(scan(World2D(()), 1.5), state(1.5), 1.5)
    assert out.mode is Mode.LAND
    assert (out.vx, out.vy) == (0.0, 0.0) and out.vz == -p.config.land_descent_speed
    assert out.vfh_status is None


def test_scan_gap_resets_the_avoidance_memory() -> None:
    """Hysteresis memory from before a gap describes another place: it is dropped."""
    def blocked_ahead(p: LocalPlanner, pole_x: float, t: float) -> bool:
        out = p.step(scan(World2D((Circle(pole_x, 0.0, 0.05),)), t), state(t), t)
        return bool(out.blocked[0])

    # magnitude 1 - d / 6: 3 m -> 0.5 blocked; 4.2 m -> 0.3, between the thresholds
    steady = planner_with_path()
    assert blocked_ahead(steady, 3.0, 1.0) and blocked_ahead(steady, 4.2, 1.1), "memory holds"
    gap = planner_with_path()
    assert blocked_ahead(gap, 3.0, 1.0)
    assert not blocked_ahead(gap, 4.2, 3.0), "after a 2 s gap the memory is gone"


def load(table: dict) -> LocalPlannerSettings:
    return zsettings.load(LocalPlannerSettings, table, "services.local_planner")


def test_config_from_toml_table() -> None:
    table = {
        "setpoint_ttl_s": 0.4,
        "tick_hz": 20,  # the shell's own keys
        "peer": "base",
        "vfh": {"safety_margin": 0.7, "blind_sectors_deg": [[170, -170]]},
        "follower": {"cruise_speed": 1, "near_lookaheads": [1.5]},
        "policy": {"on_link_lost": "hold", "link_lost_land_after_s": False},
    }
    cfg = load(table)
    assert cfg.setpoint_ttl_s == 0.4 and cfg.vfh.safety_margin == 0.7
    assert cfg.vfh.blind_sectors_deg == ((170.0, -170.0),)
    assert cfg.follower.cruise_speed == 1.0 and cfg.follower.near_lookaheads == (1.5,)
    assert cfg.policy.on_link_lost is LinkLostAction.HOLD and cfg.policy.link_lost_land_after_s is None
    assert cfg.tick_hz == 20.0 and cfg.peer == "base"
    assert isinstance(LocalPlanner(cfg).config, LocalPlannerConfig)
    assert load({}) == LocalPlannerSettings()
    assert load({}).tick_hz == 10.0 and load({}).peer is None  # the shell's effective defaults
    with pytest.raises(ConfigError, match="safety_marign"):
        load({"vfh": {"safety_marign": 0.7}})
    with pytest.raises(ConfigError, match="rate_hz"):
        load({"rate_hz": 10})
    with pytest.raises(ConfigError, match=r"follower\.cruise_speed = 'wide'"):
        load({"follower": {"cruise_speed": "wide"}})
    with pytest.raises(ConfigError, match="on_link_lost"):
        load({"policy": {"on_link_lost": "panic"}})
    with pytest.raises(ConfigError, match="tick_hz"):
        load({"tick_hz": 0})


@pytest.mark.parametrize("raw,expected", [(False, None), ("never", None), (12, 12.0), (0, 0.0), (0.0, 0.0)])
def test_link_lost_land_after_spellings(raw, expected) -> None:
    """A number of seconds, or false / "never" for never.  0 is a number: land as soon as the
    link is lost (the old reader took a 0 for false, by Python's 0 == False)."""
    assert load({"policy": {"link_lost_land_after_s": raw}}).policy.link_lost_land_after_s == expected


@pytest.mark.parametrize("raw", [True, "soon", -1.0, math.inf])
def test_link_lost_land_after_refuses_other_values(raw) -> None:
    with pytest.raises(ConfigError, match="link_lost_land_after_s"):
        load({"policy": {"link_lost_land_after_s": raw}})


def test_link_lost_land_after_zero_lands_at_once() -> None:
    p = planner_with_path(link_lost_land_after_s=0.0)
    p.update_link(True, 0.0)
    p.update_link(False, 1.0)
    assert p.step(scan(World2D(()), 1.0), state(1.0), 1.0).mode is Mode.LAND


def test_wire_mode_and_histogram_fields() -> None:
    p = planner_with_path()
    out = p.step(scan(World2D((Circle(3.0, 0.2, 0.5),)), 1.0), state(1.0), 1.0)
    assert out.wire_mode == "avoid"
    fields = p.histogram_fields(out)
    assert fields["alpha"] == pytest.approx(math.radians(5.0))
    assert fields["magnitudes"].dtype == np.float32 and fields["blocked"].dtype == np.uint8
    assert fields["chosen"] == pytest.approx(out.direction) and fields["target"] == pytest.approx(0.0)
    clear = planner_with_path().step(scan(World2D(()), 1.0), state(1.0), 1.0)
    assert clear.wire_mode == "follow"
    held = LocalPlanner().step(scan(World2D(()), 1.0), state(1.0), 1.0)
    assert held.wire_mode == "hold" and p.histogram_fields(held)["chosen"] is None


def test_hold_pulls_back_against_drift() -> None:
    p = LocalPlanner()
    p.update_link(True, 0.0)
    world = World2D(())
    first = p.step(scan(world, 1.0), state(1.0, x=1.0, y=1.0), 1.0)
    assert first.mode is Mode.HOLD and (first.vx, first.vy) == (0.0, 0.0)
    drifted = p.step(scan(world, 1.1), state(1.1, x=1.4, y=1.0), 1.1)
    assert drifted.vx == pytest.approx(-0.5 * 0.4) and drifted.vy == pytest.approx(0.0)
    far = p.step(scan(world, 1.2), state(1.2, x=9.0, y=1.0), 1.2)
    assert math.hypot(far.vx, far.vy) == pytest.approx(p.config.hold_speed_max)


def test_goal_hold_settles_on_the_path_end() -> None:
    p = planner_with_path()
    out = p.step(scan(World2D(()), 1.0), state(1.0, x=19.7, y=0.2), 1.0)
    assert out.mode is Mode.HOLD and out.goal_reached
    assert out.vx > 0.0 and out.vy < 0.0, "towards (20, 0)"


def test_out_of_order_scan_is_ignored() -> None:
    p = planner_with_path()
    world = World2D(())
    p.step(scan(world, 2.0), state(2.0), 2.0)
    p.step(scan(World2D((Circle(2.0, 0.0, 0.5),)), 1.9), state(2.05), 2.05)
    assert p.stats.rejected_scans == 1
    assert not p.step(None, state(2.1), 2.1).blocked.any(), "the late scan's pole never counted"


def test_a_scan_with_no_return_at_all_is_fresh_and_every_direction_is_free() -> None:
    """Open ground: the lidar's scans have no return at all (+inf on every beam).  Each is a
    fresh scan: the planner follows the path at cruise speed, the no-returns are counted as
    free space (not as invalid returns), and the stale-scan brake fires only once such scans
    stop arriving."""
    p = planner_with_path(scan_timeout_s=0.5)
    angles = np.linspace(-math.pi, math.pi, 1600, endpoint=False)
    empty = np.full(1600, np.inf)
    for k in range(30):                                        # 3 s of 10 Hz open-field scans
        t = 1.0 + 0.1 * k
        out = p.step(ScanData(angles, empty, t, range_max=16.383), state(t, x=0.15 * k), t)
        assert out.mode is Mode.FOLLOW and out.vfh_status is VfhStatus.CLEAR, out.reason
        assert not out.blocked.any() and not out.histogram.any()
        assert out.vx == pytest.approx(p.config.follower.cruise_speed) and out.vy == pytest.approx(0.0)
    assert p.stats.invalid_returns == 0 and p.stats.no_return_beams == 30 * 1600
    assert p.stats.rejected_scans == 0
    t_last = 1.0 + 0.1 * 29
    assert p.step(None, state(t_last + 0.3), t_last + 0.3).mode is Mode.FOLLOW
    late = p.step(None, state(t_last + 0.7), t_last + 0.7)        # the scans really stopped
    assert late.mode is Mode.BRAKE and "scan stale" in late.reason


def test_a_no_return_is_free_only_up_to_the_scans_range() -> None:
    """A no-return beam says nothing lies within the scan's range_max; a sensor that sees less
    far than the avoidance range cannot vouch for what is beyond, so there it counts as an
    obstacle at range_max (the returns themselves are untouched)."""
    vfh = VectorFieldHistogram()
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    ranges = np.full(360, np.inf)
    far = vfh.decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 1.5, no_return_range=25.0)
    assert far.n_no_return == 360 and far.n_invalid == 0 and not far.histogram.any()
    short = VectorFieldHistogram().decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 1.5,
                                          no_return_range=2.0)
    assert short.blocked.all() and short.status is VfhStatus.BLOCKED
    with pytest.raises(ValueError):
        vfh.decide(angles, ranges, (0, 0, 0), (0, 0), 0.0, 1.5, no_return_range=math.nan)
