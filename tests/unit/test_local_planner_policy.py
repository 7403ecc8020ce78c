"""Unit tests of the onboard safety policy (services/local_planner/policy.py)."""

from __future__ import annotations

import pytest

from zenav.services.local_planner.policy import LinkLostAction, Mode, PolicyConfig, SafetyPolicy


def fresh(policy: SafetyPolicy, now: float, *, has_path: bool = True, goal_reached: bool = False):
    """Evaluate with scan and state that are fresh at ``now``."""
    return policy.evaluate(now, scan_stamp=now, state_stamp=now, has_path=has_path,
                           goal_reached=goal_reached)


# ---------------------------------------------------------------- path acceptance
def test_path_accepted_only_if_newer() -> None:
    p = SafetyPolicy()
    assert p.offer_path(seq=1, stamp=10.0).accepted
    assert not p.offer_path(seq=1, stamp=10.0).accepted, "duplicate"
    assert not p.offer_path(seq=0, stamp=9.0).accepted, "older, e.g. late after a reconnect"
    assert not p.offer_path(seq=5, stamp=9.5).accepted, "higher seq but older stamp"
    assert p.offer_path(seq=2, stamp=10.0).accepted, "same stamp, higher seq"
    assert p.offer_path(seq=0, stamp=11.0).accepted, "ground planner restarted: seq reset"
    assert p.path_key == (11.0, 0)


def test_path_with_nan_stamp_raises() -> None:
    with pytest.raises(ValueError):
        SafetyPolicy().offer_path(seq=1, stamp=float("nan"))


# ---------------------------------------------------------------- normal modes
def test_modes_with_link_up() -> None:
    p = SafetyPolicy()
    p.link_update(True, 0.0)
    assert fresh(p, 1.0, has_path=False).mode is Mode.HOLD
    assert fresh(p, 1.0).mode is Mode.FOLLOW
    assert fresh(p, 1.0, goal_reached=True).mode is Mode.HOLD


def test_stale_or_missing_scan_or_state_brakes() -> None:
    p = SafetyPolicy(PolicyConfig(scan_timeout_s=0.5, state_timeout_s=0.5))
    p.link_update(True, 0.0)
    ev = lambda scan, state: p.evaluate(10.0, scan_stamp=scan, state_stamp=state,  # noqa: E731
                                        has_path=True, goal_reached=False)
    assert ev(9.8, 9.8).mode is Mode.FOLLOW
    assert ev(9.4, 9.8).mode is Mode.BRAKE and "scan stale" in ev(9.4, 9.8).reason
    assert ev(9.8, 9.4).mode is Mode.BRAKE and "state stale" in ev(9.8, 9.4).reason
    assert ev(None, 9.8).mode is Mode.BRAKE
    assert ev(9.8, None).mode is Mode.BRAKE


def test_link_transitions_reported_once() -> None:
    p = SafetyPolicy()
    first = p.link_update(True, 1.0)
    assert first is not None and first.up and first.previous_for_s is None
    assert p.link_update(True, 2.0) is None
    down = p.link_update(False, 5.0)
    assert down is not None and not down.up and down.previous_for_s == pytest.approx(4.0)
    assert p.link_lost_for(7.5) == pytest.approx(2.5)


def test_link_never_up_is_not_a_loss() -> None:
    """Before the ground was ever seen there is nothing to lose: no landing on the pad."""
    p = SafetyPolicy()
    p.link_update(False, 0.0)
    d = fresh(p, 1000.0, has_path=False)
    assert d.mode is Mode.HOLD and d.link_lost_for_s is None


# ---------------------------------------------------------------- link-loss policies
def test_policy_continue_follows_then_holds_at_end_then_lands() -> None:
    p = SafetyPolicy(PolicyConfig(on_link_lost="continue", link_lost_land_after_s=30.0))
    p.link_update(True, 0.0)
    p.link_update(False, 100.0)
    assert fresh(p, 101.0).mode is Mode.FOLLOW, "keeps following the last path"
    assert "continue" in fresh(p, 101.0).reason
    assert fresh(p, 115.0, goal_reached=True).mode is Mode.HOLD, "holds at its end"
    assert fresh(p, 129.9, goal_reached=True).mode is Mode.HOLD
    landing = fresh(p, 130.0, goal_reached=True)
    assert landing.mode is Mode.LAND and landing.link_lost_for_s == pytest.approx(30.0)


def test_policy_continue_lands_after_timeout_even_while_following() -> None:
    p = SafetyPolicy(PolicyConfig(on_link_lost="continue", link_lost_land_after_s=30.0))
    p.link_update(True, 0.0)
    p.link_update(False, 10.0)
    assert fresh(p, 39.0).mode is Mode.FOLLOW
    assert fresh(p, 40.5).mode is Mode.LAND


def test_policy_hold_holds_then_lands() -> None:
    p = SafetyPolicy(PolicyConfig(on_link_lost=LinkLostAction.HOLD, link_lost_land_after_s=10.0))
    p.link_update(True, 0.0)
    assert fresh(p, 1.0).mode is Mode.FOLLOW
    p.link_update(False, 2.0)
    assert fresh(p, 2.1).mode is Mode.HOLD
    assert fresh(p, 11.9).mode is Mode.HOLD
    assert fresh(p, 12.0).mode is Mode.LAND


def test_policy_land_lands_at_once() -> None:
    p = SafetyPolicy(PolicyConfig(on_link_lost="land"))
    p.link_update(True, 0.0)
    p.link_update(False, 2.0)
    assert fresh(p, 2.0).mode is Mode.LAND


def test_link_back_before_timeout_resumes_and_resets_the_clock() -> None:
    p = SafetyPolicy(PolicyConfig(link_lost_land_after_s=30.0))
    p.link_update(True, 0.0)
    p.link_update(False, 10.0)
    assert fresh(p, 35.0).mode is Mode.FOLLOW
    p.link_update(True, 36.0)
    p.link_update(False, 50.0)
    assert fresh(p, 79.0).mode is Mode.FOLLOW, "the 30 s count from the last loss"
    assert fresh(p, 80.0).mode is Mode.LAND


def test_landing_is_latched_until_cancelled() -> None:
    p = SafetyPolicy(PolicyConfig(link_lost_land_after_s=5.0))
    p.link_update(True, 0.0)
    p.link_update(False, 1.0)
    assert fresh(p, 6.0).mode is Mode.LAND
    p.link_update(True, 7.0)
    assert fresh(p, 8.0).mode is Mode.LAND, "a flapping link does not bounce the vehicle"
    # landing wins over a stale scan: descending needs no avoidance
    assert p.evaluate(30.0, scan_stamp=None, state_stamp=30.0, has_path=True,
                      goal_reached=False).mode is Mode.LAND
    p.cancel_landing()
    assert fresh(p, 9.0).mode is Mode.FOLLOW


def test_land_after_none_never_lands() -> None:
    p = SafetyPolicy(PolicyConfig(link_lost_land_after_s=None))
    p.link_update(True, 0.0)
    p.link_update(False, 1.0)
    assert fresh(p, 1e6, goal_reached=True).mode is Mode.HOLD


def test_default_config_is_the_documented_one() -> None:
    cfg = PolicyConfig()
    assert cfg.on_link_lost is LinkLostAction.CONTINUE
    assert cfg.link_lost_land_after_s == 30.0


@pytest.mark.parametrize(
    "kwargs",
    [{"on_link_lost": "panic"}, {"link_lost_land_after_s": -1.0}, {"scan_timeout_s": 0.0},
     {"state_timeout_s": float("nan")}],
)
def test_bad_config_rejected(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        PolicyConfig(**kwargs)
