"""fc_bridge pure cores: frames, type masks, setpoint gate and stream decision, modes, link
monitor, URLs, command refusal reasons.  No sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zenav.services.fc_bridge import commands, frames, modes, setpoints, targets, url
from zenav.services.fc_bridge.link import LinkMonitor
from zenav.services.fc_bridge.telemetry import StatusText

finite = st.floats(-1e4, 1e4, allow_nan=False)


# ----------------------------------------------------------------------------- frames
def test_enu_ned_axes() -> None:
    assert frames.enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]   # east 1, north 2, up 3
    assert frames.ned_to_enu([2.0, 1.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    assert frames.enu_to_ned(np.zeros((5, 3))).shape == (5, 3)


@given(st.tuples(finite, finite, finite))
def test_enu_ned_round_trip(v: tuple[float, float, float]) -> None:
    assert np.allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)


def test_yaw_conventions() -> None:
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)          # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)          # facing north
    assert frames.yaw_ned_to_enu(math.pi / 2) == pytest.approx(0.0)
    assert abs(frames.yaw_ned_to_enu(math.pi)) == pytest.approx(math.pi / 2)  # facing south
    assert frames.yaw_rate_enu_to_ned(0.3) == -0.3


@given(st.floats(-20, 20, allow_nan=False))
def test_yaw_round_trip_wrapped(y: float) -> None:
    back = frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(y))
    assert -math.pi <= back < math.pi
    assert math.cos(back - y) == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [[1.0, 2.0], [1.0, float("nan"), 0.0], "abc", [[1, 2]]])
def test_frames_refuse_bad_vectors(bad: object) -> None:
    with pytest.raises(frames.FrameError):
        frames.enu_to_ned(bad)


# ----------------------------------------------------------------------------- type masks
def test_type_masks_match_ardupilot_and_px4_docs() -> None:
    assert targets.MASK_VELOCITY == 3527 == 0x0DC7
    assert targets.MASK_VELOCITY_YAW_RATE == 1479
    assert targets.MASK_POSITION == 3576
    assert targets.MASK_POSITION_VELOCITY == 3520


def test_velocity_target_is_ned() -> None:
    t = targets.velocity_target((1.0, 0.5, 0.2), 0.4)
    assert t.type_mask == targets.MASK_VELOCITY_YAW_RATE and t.uses_velocity() and not t.uses_position()
    assert t.velocity == (0.5, 1.0, -0.2) and t.yaw_rate == -0.4
    args = t.send_args(1234, 1, 1)
    assert args[:5] == (1234, 1, 1, targets.MAV_FRAME_LOCAL_NED, 1479) and len(args) == 16


def test_position_target_and_brake() -> None:
    p = targets.position_target((3.0, 4.0, 2.0), yaw_enu=0.0)
    assert p.uses_position() and not p.uses_velocity()
    assert p.position == (4.0, 3.0, -2.0) and p.yaw == pytest.approx(math.pi / 2)
    b = targets.brake_target()
    assert b.uses_velocity() and b.velocity == (0.0, 0.0, 0.0) and b.yaw_rate == 0.0


# ----------------------------------------------------------------------------- setpoint gate
def test_gate_ttl() -> None:
    g = setpoints.SetpointGate()
    assert g.fresh(0.0) is None
    g.offer((1.0, 0.0, 0.0), 0.0, 0.5, now=10.0)
    assert g.fresh(10.49) is not None and g.fresh(10.5) is None
    g.offer((1.0, 0.0, 0.0), 0.0, 60.0, now=20.0)          # TTL capped by max_ttl_s
    assert g.fresh(20.0 + g.limits.max_ttl_s + 0.01) is None


@pytest.mark.parametrize("vel, yr, ttl, why", [
    ((float("nan"), 0, 0), 0.0, 0.5, "non-finite"),
    ((0, 0, 0), float("inf"), 0.5, "non-finite"),
    ((9.0, 0, 0), 0.0, 0.5, "horizontal speed"),
    ((0, 0, -3.0), 0.0, 0.5, "vertical speed"),
    ((0, 0, 0), 3.0, 0.5, "yaw rate"),
    ((0, 0), 0.0, 0.5, "3 components"),
    ((0, 0, 0), 0.0, 0.0, "ttl"),
])
def test_gate_refuses_bad_setpoints(vel: object, yr: float, ttl: float, why: str) -> None:
    g = setpoints.SetpointGate()
    g.offer((0.5, 0, 0), 0.0, 1.0, now=0.0)
    with pytest.raises(setpoints.SetpointError, match=why):
        g.offer(vel, yr, ttl, now=0.1)
    assert g.refused == 1 and g.fresh(0.2).velocity == (0.5, 0.0, 0.0)   # the good one stays


def _view(**kw: bool) -> setpoints.VehicleView:
    base = dict(link_up=True, armed=True, airborne=True, offboard_mode=True, taking_off=False)
    base.update(kw)
    return setpoints.VehicleView(**base)


def _fresh() -> setpoints.ActiveSetpoint:
    return setpoints.ActiveSetpoint((1.0, 0.0, 0.0), 0.1, 0.0, 1.0)


@pytest.mark.parametrize("px4", [False, True])
def test_decide_setpoint_brake_operator(px4: bool) -> None:
    d = setpoints.decide(px4, _view(), _fresh(), None)
    assert d.why == "setpoint" and d.target.velocity == (0.0, 1.0, 0.0)
    d = setpoints.decide(px4, _view(), None, None)
    assert d.why == "brake" and d.target.velocity == (0.0, 0.0, 0.0)
    d = setpoints.decide(px4, _view(), _fresh(), np.array([1.0, 2.0, 3.0]))
    assert d.why == "operator" and d.target.uses_position() and d.target.position == (2.0, 1.0, -3.0)
    assert setpoints.decide(px4, _view(link_up=False), _fresh(), None).target is None


def test_decide_ardupilot_quiet_unless_airborne_in_guided() -> None:
    assert setpoints.decide(False, _view(offboard_mode=False), _fresh(), None).target is None
    assert setpoints.decide(False, _view(airborne=False), _fresh(), None).target is None
    # a guided target during ArduCopter's takeoff would cancel the takeoff
    assert setpoints.decide(False, _view(taking_off=True, airborne=False), None, None).target is None


def test_decide_px4_keeps_the_offboard_stream_alive() -> None:
    for view in (_view(offboard_mode=False, airborne=False, armed=False), _view(offboard_mode=False)):
        d = setpoints.decide(True, view, _fresh(), None)
        assert d.why == "idle-stream" and d.target.velocity == (0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- modes
def test_mode_names() -> None:
    A = modes.Autopilot
    assert modes.detect(3) is A.ARDUPILOT and modes.detect(12) is A.PX4 and modes.detect(0) is A.UNKNOWN
    assert modes.mode_name(A.ARDUPILOT, 4) == "GUIDED" and modes.mode_name(A.ARDUPILOT, 99) == "MODE(99)"
    assert modes.mode_name(A.PX4, 393216) == "OFFBOARD" == modes.mode_name(A.PX4, modes.px4_custom_mode(6))
    assert modes.mode_name(A.PX4, modes.px4_custom_mode(4, 3)) == "AUTO.LOITER"
    r = modes.offboard_request(A.PX4)
    assert (r.param1, r.param2) == (1, 6)
    r = modes.offboard_request(A.ARDUPILOT)
    assert (r.name, r.param2) == ("GUIDED", 4)


def test_mode_keeper_reasserts_on_ground_only() -> None:
    k = modes.ModeKeeper(period_s=1.0, max_tries=2)
    k.want(modes.offboard_request(modes.Autopilot.ARDUPILOT))
    assert k.observe("GUIDED", True, 0.0) is None
    assert k.observe("STABILIZE", True, 1.0) == "reassert"       # boot-time RC fall-back
    assert k.observe("STABILIZE", True, 1.5) is None             # rate limited
    assert k.observe("STABILIZE", True, 2.1) == "reassert"
    assert k.observe("STABILIZE", True, 9.0) is None             # max tries
    k.want(modes.offboard_request(modes.Autopilot.ARDUPILOT))
    assert k.observe("LOITER", False, 10.0) == "released"       # pilot took over in flight
    assert k.wanted is None and k.observe("LOITER", True, 20.0) is None


def test_stream_watch_needs_more_than_a_second_above_2hz() -> None:
    w = modes.StreamWatch()
    for i in range(30):                    # 20 Hz for 1.45 s
        w.sent(i * 0.05)
    assert w.ready(1.45) and w.streaming_for(1.45) == pytest.approx(1.45)
    w2 = modes.StreamWatch()
    for i in range(8):                     # 1 Hz: never a stream
        w2.sent(float(i))
    assert not w2.ready(7.0)
    assert not w.ready(3.0)                # broken by silence


# ----------------------------------------------------------------------------- link monitor
def test_link_monitor_transitions() -> None:
    m = LinkMonitor(1.5)
    assert m.state == "unknown" and m.update(5.0) is None
    assert m.beat(0.0) == "up" and m.beat(1.0) is None
    assert m.update(2.4) is None and m.update(2.6) == "lost" and m.update(3.0) is None
    assert m.state == "lost" and m.silent_for(3.0) == pytest.approx(2.0)
    assert m.beat(4.0) == "up" and (m.lost_count, m.up_count) == (1, 2)


# ----------------------------------------------------------------------------- URLs
@pytest.mark.parametrize("text, kind, addr, port, baud", [
    ("serial:/dev/ttyACM0:921600", "serial", "/dev/ttyACM0", 0, 921600),
    ("/dev/ttyACM0,921600", "serial", "/dev/ttyACM0", 0, 921600),
    ("/dev/ttyUSB1", "serial", "/dev/ttyUSB1", 0, 115200),
    ("udpin:127.0.0.1:14550", "udpin", "127.0.0.1", 14550, 115200),
    ("udpout:10.0.0.2:14555", "udpout", "10.0.0.2", 14555, 115200),
    ("tcp:localhost:5760", "tcp", "localhost", 5760, 115200),
])
def test_urls(text: str, kind: str, addr: str, port: int, baud: int) -> None:
    u = url.parse(text)
    assert (u.kind, u.address, u.port, u.baud) == (kind, addr, port, baud)
    assert url.parse(str(u)) == u


@pytest.mark.parametrize("bad", ["", "udp:1.2.3.4:5", "udpin:nohost", "tcp:h:99999", "serial:/dev/x:fast",
                                 "bogus:1", "udpout:1.2.3.4:0", "ttyACM0"])
def test_bad_urls(bad: str) -> None:
    with pytest.raises(url.UrlError):
        url.parse(bad)


# ----------------------------------------------------------------------------- refusal reasons
def _t(*texts: str) -> list[StatusText]:
    return [StatusText(0.0, 2, t) for t in texts]


def test_ack_reasons() -> None:
    assert commands.ack_reason(4, _t("PreArm: Need Position Estimate"), "arming") == \
        "not armable yet: PreArm: Need Position Estimate"
    assert commands.ack_reason(4, _t("Arm: Mode not armable"), "arming") == "denied: Arm: Mode not armable"
    # ArduCopter 4.7 SITL while its IMUs and estimator settle: worth trying again, not a denial
    for text in ("Arm: Accels inconsistent", "Arm: Gyros inconsistent", "Need Alt Estimate"):
        assert commands.ack_reason(4, _t(text), "arming") == f"not armable yet: {text}"
    assert commands.ack_reason(2, [], "takeoff").startswith("denied: takeoff denied")
    assert commands.ack_reason(3, [], "mode X").startswith("unsupported")
    assert commands.ack_reason(1, _t("Switching to Offboard is currently not available"), "mode OFFBOARD") == \
        "temporarily rejected: Switching to Offboard is currently not available"


def test_state_is_stamped_when_the_attitude_was_measured():
    """fc/state describes the vehicle when its ATTITUDE arrived, not when it was published; the
    position (its own stream) is carried to that time with the velocity; stale data falls back
    to the publish time."""
    from dataclasses import replace

    from zenav.services.fc_bridge.bridge import MEASUREMENT_MAX_AGE_S, measurement_time
    from zenav.services.fc_bridge.telemetry import Snapshot

    s = replace(Snapshot(), position=(1.0, 2.0, 3.0), velocity=(2.0, 0.0, -1.0),
                attitude_stamp=100.00, position_stamp=99.98)
    t, pos = measurement_time(s, now=100.04)
    assert t == 100.00
    assert np.allclose(pos, (1.0 + 2.0 * 0.02, 2.0, 3.0 - 0.02))
    t, pos = measurement_time(s, now=100.0 + MEASUREMENT_MAX_AGE_S + 0.01)   # stale attitude
    assert t == pytest.approx(100.0 + MEASUREMENT_MAX_AGE_S + 0.01)
    t, pos = measurement_time(replace(s, attitude_stamp=None, position_stamp=None), now=5.0)
    assert t == 5.0 and np.allclose(pos, (1.0, 2.0, 3.0))
