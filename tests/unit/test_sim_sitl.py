"""The SITL shell (zenav.sim.sitl) without SITL: the lockstep loop against a stand-in that sends
servo packets as SITL does, the command line it would start SITL with, and the instance lock."""

from __future__ import annotations

import os
import socket
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from zenav.sim import sitl as zs
from zenav.sim.jsonphysics import GRAVITY, ServoPacket, decode_state, encode_servo_packet
from zenav.sim.motors import QuadConfig, pwm_for_thrust
from zenav.sim.runner import SimRunner
from zenav.sim.settings import SimSettings
from zenav.sim.world import load_world

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def fake_binary(tmp_path: Path) -> Path:
    b = tmp_path / "ardupilot" / "build" / "sitl" / "bin" / "arducopter"
    b.parent.mkdir(parents=True)
    b.write_text("#!/bin/sh\nexit 0\n")
    b.chmod(b.stat().st_mode | stat.S_IXUSR)
    parm = tmp_path / "ardupilot" / zs.TREE_PARM
    parm.parent.mkdir(parents=True)
    parm.write_text("FRAME_CLASS 1\n")
    return b


@pytest.fixture
def lockstep(fake_binary: Path) -> Iterator[tuple[zs.SitlRunner, socket.socket]]:
    """The runner's loop (not SITL) and a socket playing SITL's JSON side."""
    runner = zs.make_sitl_runner(load_world("paper-truck", seed=0), 0,
                                 zs.SitlConfig(binary=str(fake_binary), rate_hz=1200.0))
    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(5.0)
    SimRunner.start(runner)             # the loop only: no SITL process behind it
    try:
        yield runner, fake
    finally:
        runner.close()
        fake.close()


def exchange(runner: zs.SitlRunner, fake: socket.socket, count: int, pwm: float) -> bytes:
    fake.sendto(encode_servo_packet(ServoPacket(1200, count, (int(pwm),) * 4 + (1000,) * 12)), runner.physics_address)
    return fake.recvfrom(4096)[0]


def test_one_step_per_new_frame_and_a_resend_gets_the_same_answer(lockstep) -> None:
    runner, fake = lockstep
    dt = runner.sim.dt
    assert dt == pytest.approx(1 / 1200)
    first = decode_state(exchange(runner, fake, 0, 1000))
    second = exchange(runner, fake, 1, 1000)
    assert decode_state(second).timestamp == pytest.approx(first.timestamp + dt)
    again = exchange(runner, fake, 1, 1000)          # SITL re-sends after a second without an answer
    assert again == second and runner.duplicates == 1 and runner.frames == 2
    assert runner.sim.time == pytest.approx(2 * dt)
    fake.sendto(b"not a servo packet", runner.physics_address)
    exchange(runner, fake, 2, 1000)
    assert runner.bad_packets == 1 and runner.frames == 3


def test_the_physics_answers_with_the_world_as_sitl_expects_it(lockstep) -> None:
    runner, fake = lockstep
    truths = []
    runner.add_truth_hook(truths.append)
    s = None
    for n in range(600):                             # 0.5 s idle on the ground
        s = decode_state(exchange(runner, fake, n, 1000))
    assert s is not None
    assert s.position == pytest.approx((0.0, 0.0, 0.0), abs=2e-3)     # home: the centre of mass at rest
    assert s.accel_body == pytest.approx((0.0, 0.0, -GRAVITY), abs=0.05)
    assert s.quaternion[0] == pytest.approx(2 ** -0.5, abs=1e-3)        # facing east: heading 90 deg
    assert 9 <= len(truths) <= 11                                       # truth_hz 20, in simulated time
    full = pwm_for_thrust(QuadConfig().max_thrust, QuadConfig())
    for n in range(600, 1800):                       # 1 s at full thrust: thrust to weight 2 climbs
        s = decode_state(exchange(runner, fake, n, full))
    assert s.position[2] < -2.0 and s.velocity[2] < -3.0
    assert abs(s.position[0]) < 0.05 and abs(s.position[1]) < 0.05
    assert runner.sim.truth().position[2] == pytest.approx(runner.sim.rest_height - s.position[2], abs=1e-6)


def test_the_same_servo_frames_give_the_same_flight(fake_binary: Path) -> None:
    """Lockstep makes the physics a function of the servo frames alone: two runs fed the same
    frames answer byte for byte the same, however fast each side is."""
    rng = np.random.default_rng(3)
    hover = pwm_for_thrust(QuadConfig().mass * GRAVITY / 4, QuadConfig())
    frames = [tuple(int(hover + d) for d in rng.normal(0, 40, 4)) for _ in range(800)]
    answers = []
    for _ in range(2):
        runner = zs.make_sitl_runner(load_world("paper-truck", seed=0), 0, zs.SitlConfig(binary=str(fake_binary)))
        fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fake.bind(("127.0.0.1", 0))
        fake.settimeout(5.0)
        SimRunner.start(runner)
        try:
            out = []
            for n, pwm in enumerate(frames):
                fake.sendto(encode_servo_packet(ServoPacket(800, n, pwm + (1000,) * 12)), runner.physics_address)
                out.append(fake.recvfrom(4096)[0])
            answers.append(out)
        finally:
            runner.close()
            fake.close()
    assert answers[0] == answers[1]
    assert decode_state(answers[0][-1]).position != (0.0, 0.0, 0.0)


def test_sitl_starts_with_the_frames_parameters_after_arducopters(fake_binary: Path) -> None:
    cfg = zs.SitlConfig(binary=str(fake_binary), speedup=4.0, rate_hz=400.0, mavlink_target=("127.0.0.1", 14999))
    p = zs.SitlProcess(cfg, 9102, (47.3977, 8.5456, 488.0, 90.0))
    argv = p.argv(7, Path("/tmp/run.parm"))
    assert argv[0] == str(fake_binary.resolve())
    opts = dict(zip(argv[1::2], argv[2::2]))
    assert opts["--model"] == "JSON:127.0.0.1" and opts["--speedup"] == "4" and opts["--rate"] == "400"
    assert opts["-I"] == "7" and opts["--sim-port-out"] == "9102"
    assert opts["--serial0"] == "udpclient:127.0.0.1:14999"
    assert opts["--defaults"].split(",") == [str(fake_binary.parents[3] / zs.TREE_PARM), str(zs.QUAD_PARAMS),
                                             "/tmp/run.parm"]
    assert opts["--home"].split(",")[3] == "90.0"


def test_the_frame_parameter_file_matches_the_motor_model() -> None:
    params = {}
    for line in zs.QUAD_PARAMS.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, value = line.split()
            params[name] = float(value)
    q = QuadConfig()
    assert (params["FRAME_CLASS"], params["FRAME_TYPE"]) == (1, 1)
    assert (params["MOT_PWM_MIN"], params["MOT_PWM_MAX"]) == (q.pwm_min, q.pwm_max)
    assert (params["MOT_SPIN_MIN"], params["MOT_SPIN_MAX"], params["MOT_THST_EXPO"]) == (q.spin_min, q.spin_max, q.expo)
    assert params["MOT_THST_HOVER"] == pytest.approx(q.hover_throttle)
    assert params["GUID_TIMEOUT"] == SimSettings().params()["GUID_TIMEOUT"]


def test_copter_parm_is_found_beside_the_binary_or_in_its_tree(tmp_path: Path, fake_binary: Path) -> None:
    assert zs.find_copter_parm(fake_binary) == fake_binary.parents[3] / zs.TREE_PARM
    (fake_binary.parent / "copter.parm").write_text("")
    assert zs.find_copter_parm(fake_binary) == fake_binary.parent / "copter.parm"
    lone = tmp_path / "elsewhere" / "arducopter"
    lone.parent.mkdir()
    lone.write_text("")
    assert zs.find_copter_parm(lone) is None


def test_a_missing_binary_says_how_to_build_one(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="waf"):
        zs.SitlProcess(zs.SitlConfig(binary=str(tmp_path / "nothing")), 9002, (0.0, 0.0, 0.0, 0.0))


def test_two_runs_never_share_an_instance() -> None:
    a, fd_a = zs.claim_instance()
    try:
        b, fd_b = zs.claim_instance()
        os.close(fd_b)
        assert b != a
        with pytest.raises(RuntimeError, match="no free SITL instance"):
            zs.claim_instance(a)                     # held: refused, not shared
    finally:
        os.close(fd_a)
    tcp, udp = zs.instance_ports(a)
    assert tcp[0] == 5760 + 10 * a and udp == [5501 + 10 * a]


def test_the_home_is_the_worlds_start() -> None:
    lat, lon, alt = zs.home_location((47.0, 8.0, 400.0), (0.0, 111.32))
    assert lat == pytest.approx(47.001, abs=1e-4) and lon == 8.0 and alt == 400.0
    assert np.isclose(zs.home_location((47.0, 8.0, 400.0), (0.0, 0.0))[:2], (47.0, 8.0)).all()


def test_zenav_sim_hands_the_autopilot_options_to_the_sim_service(fake_binary: Path) -> None:
    import argparse

    from zenav.deploy.simcmd import autopilot_args
    from zenav.sim.service import SimService
    a = argparse.Namespace(autopilot="ardupilot-sitl", sitl=str(fake_binary), speedup=4.0)
    args = autopilot_args(a)
    assert args == ["--autopilot", "ardupilot-sitl", "--sitl", str(fake_binary.resolve()), "--speedup", "4"]
    assert autopilot_args(argparse.Namespace(autopilot=None, sitl=None, speedup=None)) == []
    p = argparse.ArgumentParser()
    SimService.add_arguments(p)
    sets = SimService.config_overrides(p.parse_args(args))
    assert 'services.sim.autopilot="ardupilot-sitl"' in sets and "services.sim.sitl_speedup=4.0" in sets
    assert f'services.sim.sitl="{fake_binary.resolve()}"' in sets
    st = SimSettings(autopilot="ardupilot-sitl", sitl=str(fake_binary), sitl_speedup=4.0)
    assert st.sitl_rate_hz >= 1.8 * 400          # ArduCopter's gyro-rate pre-arm check


def test_the_lockstep_pair_takes_its_priority_per_thread_or_says_why_not(monkeypatch):
    """raise_priority sets the calling thread's nice (Linux nice is per thread: the sim service
    calls it before its runner threads and SITL start, and they inherit it); a value the
    process may not take leaves it as it was, and the log line says so."""
    import os
    import threading

    from zenav.sim.sitl import raise_priority

    main_before = os.getpriority(os.PRIO_PROCESS, 0)
    seen = {}

    def worker():
        seen["said"] = raise_priority(main_before + 1)          # always allowed: nicer
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, 0)

    t = threading.Thread(target=worker)
    t.start()
    t.join(10)
    assert seen["nice"] == main_before + 1 and f"at nice {main_before + 1}" in seen["said"]
    assert os.getpriority(os.PRIO_PROCESS, 0) == main_before    # this thread untouched
    assert raise_priority(main_before) == f"physics and SITL at nice {main_before}"

    def refuse(*_a):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(os, "setpriority", refuse)
    said = raise_priority(main_before - 5)
    assert said.startswith(f"physics and SITL stay at nice {main_before}") and "CAP_SYS_NICE" in said
