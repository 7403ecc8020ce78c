"""Telemetry aggregation from real pymavlink-encoded frames, and the MAVLink 2 signing rules.
No sockets: frames are packed by one pymavlink MAVLink object and parsed by another."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from zenav.services.fc_bridge import signing
from zenav.services.fc_bridge.modes import Autopilot
from zenav.services.fc_bridge.telemetry import Telemetry


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def frames(src: int, comp: int, *msgs: object, key: bytes | None = None) -> list:
    """Pack messages as system ``src`` and parse them back (a wire round trip)."""
    tx = mavlink.MAVLink(None, src, comp)
    rx = mavlink.MAVLink(None, 0, 0)
    rx.robust_parsing = True
    if key is not None:
        tx.signing.secret_key, tx.signing.sign_outgoing = key, True
        tx.signing.timestamp = signing.unix_to_timestamp(time.time())
    out = []
    for m in msgs:
        out += rx.parse_buffer(m.pack(tx)) or []
    return out


ENC = mavlink.MAVLink(None, 1, 1)


def heartbeat(autopilot: int = 3, custom: int = 4, armed: bool = False, mav_type: int = 2) -> object:
    base = 1 | (128 if armed else 0)
    return ENC.heartbeat_encode(mav_type, autopilot, base, custom, 3)


def test_telemetry_from_ardupilot_frames() -> None:
    clk = Clock()
    tel = Telemetry(clock=clk)
    msgs = frames(1, 1, heartbeat(armed=True),
                  ENC.local_position_ned_encode(0, 4.0, 3.0, -2.0, 1.0, 0.5, -0.1),
                  ENC.attitude_encode(0, 0.0, 0.0, math.pi / 2, 0, 0, 0.2),
                  ENC.extended_sys_state_encode(0, 2),
                  ENC.sys_status_encode(32, 32, 32, 0, 24500, 0, 77, 0, 0, 0, 0, 0, 0),
                  ENC.ekf_status_report_encode(1 | 2 | 4 | 8 | 16 | 32, 0, 0, 0, 0, 0),
                  ENC.global_position_int_encode(0, 0, 0, 502000, 2000, 0, 0, 0, 0),
                  ENC.statustext_encode(4, b"PreArm: Need Position Estimate"))
    for m in msgs:
        tel.handle(m)
    s = tel.snapshot()
    assert s.autopilot is Autopilot.ARDUPILOT and s.mode == "GUIDED" and s.armed
    assert s.position == (3.0, 4.0, 2.0) and s.velocity == pytest.approx((0.5, 1.0, 0.1))    # NED -> ENU
    assert s.yaw == pytest.approx(0.0, abs=1e-6) and s.yaw_rate == pytest.approx(-0.2)   # facing east
    assert s.landed == "in_air" and s.airborne and not s.on_ground
    assert s.battery_v == pytest.approx(24.5) and s.battery_pct == 77
    assert s.gps_ok(clk.t) and s.ekf_ok(clk.t) and not s.ekf_ok(clk.t + 10)   # stale estimator report
    assert s.home_amsl_m == pytest.approx(500.0)
    assert s.statustext == "PreArm: Need Position Estimate"


def test_telemetry_locks_to_the_autopilot() -> None:
    tel = Telemetry(clock=Clock())
    gcs = frames(255, 190, heartbeat(autopilot=8, mav_type=6))
    assert tel.handle(gcs[0]) is None and tel.snapshot().system is None      # a GCS is not an autopilot
    tel.handle(frames(1, 1, heartbeat(autopilot=12, custom=6 << 16))[0])
    other = frames(2, 1, heartbeat(), ENC.local_position_ned_encode(0, 9, 9, 9, 0, 0, 0))
    for m in other:
        tel.handle(m)
    s = tel.snapshot()
    assert (s.system, s.autopilot, s.mode, s.position) == (1, Autopilot.PX4, "OFFBOARD", (0.0, 0.0, 0.0))
    assert tel.counters["rx_other_system"] + tel.counters["rx_other_source"] == 2


def test_acks_for_another_gcs_are_ignored_and_waits_time_out() -> None:
    clk = Clock()
    tel = Telemetry(clock=clk, own_system=1)
    tel.handle(frames(1, 1, heartbeat())[0])
    for m in frames(1, 1, ENC.command_ack_encode(400, 4, 0, 0, 255, 190), ENC.command_ack_encode(400, 0, 0, 0, 1, 191)):
        tel.handle(m)
    assert [a.result for a in tel.acks] == [0]
    assert tel.wait_ack(400, since=0.0, timeout_s=0.0).result == 0
    assert tel.wait_ack(22, since=0.0, timeout_s=0.0) is None


def test_non_finite_position_is_counted_not_stored() -> None:
    tel = Telemetry(clock=Clock())
    tel.handle(frames(1, 1, heartbeat())[0])
    bad = frames(1, 1, ENC.local_position_ned_encode(0, float("nan"), 0, 0, 0, 0, 0))[0]
    with pytest.raises(ValueError):
        tel.handle(bad)
    assert tel.snapshot().position == (0.0, 0.0, 0.0) and tel.counters["rx_bad_content.LOCAL_POSITION_NED"] == 1


# ----------------------------------------------------------------------------- signing
def test_key_file_formats(tmp_path: Path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "pass").write_text("correct horse\n")
    (tmp_path / "empty").write_text("\n")
    assert signing.load_key(tmp_path / "raw") == raw == signing.load_key(tmp_path / "hex")
    import hashlib
    assert signing.load_key(tmp_path / "pass") == hashlib.sha256(b"correct horse").digest()
    with pytest.raises(signing.SigningError, match="empty"):
        signing.load_key(tmp_path / "empty")
    with pytest.raises(signing.SigningError, match="cannot read"):
        signing.load_key(tmp_path / "missing")



def test_timestamp_units() -> None:
    assert signing.unix_to_timestamp(signing.SIGNING_EPOCH) == 0
    assert signing.unix_to_timestamp(signing.SIGNING_EPOCH + 1.5) == 150_000
    assert signing.unix_to_timestamp(0) == 0                       # clamped, never negative
    assert signing.timestamp_to_unix(150_000) == signing.SIGNING_EPOCH + 1.5


def test_clock_is_monotonic_even_when_the_wall_clock_steps_back() -> None:
    now = [signing.SIGNING_EPOCH + 1000.0]
    c = signing.SigningClock(clock=lambda: now[0])
    a = c.next_base(0)
    now[0] -= 500.0                          # NTP step backwards
    b = c.next_base(0)
    assert b > a
    assert c.next_base(a + 10**9) == a + 10**9   # pulled forward by a newer accepted incoming timestamp


def test_clock_persists_across_restarts(tmp_path: Path) -> None:
    f = tmp_path / "ts"
    now = [signing.SIGNING_EPOCH + 5000.0]
    c = signing.SigningClock(f, clock=lambda: now[0])
    sent = c.next_base(0)
    c.save()
    now[0] -= 3600.0                         # rebooted with a wrong clock
    c2 = signing.SigningClock(f, clock=lambda: now[0])
    assert c2.initial() > sent
    f.write_text("garbage")
    with pytest.raises(signing.SigningError):
        signing.SigningClock(f)


def test_new_stream_window() -> None:
    local = 10 * signing.NEW_STREAM_WINDOW
    assert signing.new_stream_acceptable(local - signing.NEW_STREAM_WINDOW, local)
    assert not signing.new_stream_acceptable(local - signing.NEW_STREAM_WINDOW - 1, local)


def test_signed_frames_need_the_key() -> None:
    key = bytes(32)
    assert frames(1, 1, heartbeat(), key=key)[0].get_type() == "HEARTBEAT"   # keyless parsers read signed frames
    rx = mavlink.MAVLink(None, 0, 0)
    rx.robust_parsing = True
    rx.signing.secret_key = b"\x01" * 32                          # the wrong key
    tx = mavlink.MAVLink(None, 1, 1)
    tx.signing.secret_key, tx.signing.sign_outgoing = key, True
    tx.signing.timestamp = signing.unix_to_timestamp(time.time())
    got = rx.parse_buffer(heartbeat().pack(tx))
    assert got[0].get_type() == "BAD_DATA" and "signature" in got[0].reason.lower()
