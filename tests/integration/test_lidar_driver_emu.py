"""The RPLidar driver against the emulated device on a real pty.

Covers geometry (analytic off-centre rectangular room, standard and express scan), injected garbage and
truncated frames, an unplugged/replugged device, health errors, mounting config, and
the pybullet lidar of a one-wall world behind the emulator.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from contextlib import closing

import numpy as np
import pytest

from zenav.services.lidar.driver import LidarHealthError, RPLidarConfig, RPLidarDriver
from zenav.services.lidar.scan import Scan, ScanSource
from zenav.sim.rplidar_emu import EmulatedRPLidar

pytestmark = pytest.mark.timeout(60)

BEAMS = 720
from zenav.testing import room_range  # noqa: E402  (the asymmetric room, shared by the lidar tests)


def room_source(beams: int = BEAMS):
    """Analytic source (zenav.sim.lidar's signature): CCW angles in [0, 2 pi), ranges in m."""
    def source() -> tuple[np.ndarray, np.ndarray]:
        a = np.arange(beams) * (2 * math.pi / beams)
        return a, room_range(a)
    return source


@pytest.fixture
def emulator(request: pytest.FixtureRequest) -> Iterator[EmulatedRPLidar]:
    kwargs = getattr(request, "param", {})
    emu = EmulatedRPLidar(kwargs.pop("source", room_source()), **kwargs)
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


def make_driver(emu: EmulatedRPLidar, **kw) -> RPLidarDriver:
    return RPLidarDriver(RPLidarConfig(port=str(emu.device_path), **kw))


def take(driver: RPLidarDriver, n: int, on_scan=None) -> list[Scan]:
    """First ``n`` scans, always releasing the driver."""
    out: list[Scan] = []
    try:
        with closing(driver.scans()) as it:
            for scan in it:
                out.append(scan)
                if on_scan is not None:
                    on_scan(len(out), scan)
                if len(out) >= n:
                    break
    finally:
        driver.close()
    return out


def eventually(predicate, timeout: float = 2.0) -> bool:
    """Poll ``predicate`` (the emulator handles requests on its own thread)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def geometry_error(scan: Scan) -> np.ndarray:
    return np.abs(scan.ranges - room_range(scan.angles.astype(np.float64)))


@pytest.mark.parametrize("mode", ["standard", "express"])
def test_live_samples_are_stamped_at_their_measurement_time(mode: str) -> None:
    """With a live source the emulator measures each batch when it streams it (a spinning
    head, not a revolution rendered after the fact): the host's per-beam times
    (stamp + i * duration / (n - 1)) then match the time each range was measured.  The
    source here is a wall receding at 10 m/s, so a time error of dt shows as 10 * dt metres."""
    speed, t_start = 10.0, time.time()
    measured: list[tuple[float, float]] = []

    def cast(angles: np.ndarray) -> np.ndarray:
        t = time.time()
        measured.append((t, len(angles)))
        return np.full(len(angles), 2.0 + speed * (t - t_start))

    emu = EmulatedRPLidar(room_source(), live_source=(lambda: np.arange(BEAMS) * (2 * math.pi / BEAMS), cast))
    emu.start()
    try:
        scans = take(make_driver(emu, scan_mode=mode), 6)[1:]
    finally:
        emu.stop()
    for sc in scans:
        t = sc.stamp + np.arange(len(sc)) * (sc.duration / max(len(sc) - 1, 1))
        ok = sc.ranges > 0
        implied = 2.0 + speed * (t[ok] - t_start)
        # express capsules carry 32 samples and go out when the next one has begun: ~6 ms
        assert np.median(np.abs(sc.ranges[ok] - implied)) / speed < 0.015
        assert sc.ranges[ok][-1] > sc.ranges[ok][0]             # measured in time order
    assert len(measured) > 10 * len(scans)                      # many small batches per turn


@pytest.mark.parametrize("mode", ["standard", "express"])
def test_driver_reproduces_the_room(emulator: EmulatedRPLidar, mode: str) -> None:
    driver = make_driver(emulator, scan_mode=mode)
    assert isinstance(driver, ScanSource)
    scans = take(driver, 5)
    assert driver.mode == mode and driver.info is not None and driver.info.model_family == "A2"
    for s in scans:
        assert len(s) == BEAMS
        assert geometry_error(s).max() < 0.002            # q2 mm / 1 mm quantisation
        assert ((s.angles >= 0) & (s.angles < 2 * math.pi)).all()
        assert (s.intensities == 47).all()
    # host stamps come from read times and the device's sample period; a busy CI box can
    # delay one read, so judge the median turn
    periods = np.diff([s.stamp for s in scans])
    assert np.median(periods) == pytest.approx(0.1, abs=0.015)
    assert np.median([s.duration for s in scans]) == pytest.approx(0.1, abs=0.015)
    assert [s.seq for s in scans] == [0, 1, 2, 3, 4]
    assert eventually(lambda: not emulator.motor_running)  # close() stopped the motor


def test_auto_mode_picks_express_on_recent_firmware(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator)
    take(driver, 1)
    assert driver.mode == "express"


@pytest.mark.parametrize("emulator", [{"express": False}], indirect=True)
def test_express_falls_back_to_standard_when_unsupported(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator, scan_mode="express")
    scans = take(driver, 2)
    assert driver.mode == "standard" and geometry_error(scans[-1]).max() < 0.002


@pytest.mark.parametrize("mode", ["standard", "express"])
def test_driver_survives_garbage_and_truncated_frames(emulator: EmulatedRPLidar, mode: str) -> None:
    def corrupt(k: int, _scan: Scan) -> None:
        if k in (2, 4, 6):
            emulator.inject_garbage(61, seed=k)
        if k in (3, 5):
            emulator.truncate_next_frames(3)

    driver = make_driver(emulator, scan_mode=mode)
    scans = take(driver, 12, corrupt)
    d = driver.decoder_stats()
    assert d.resyncs >= 3 and d.garbage_bytes > 0
    good = [s for s in scans if len(s) == BEAMS]
    assert len(good) >= 6                                  # undisturbed turns are whole
    for s in scans:                                         # no bogus geometry leaks out
        assert np.mean(geometry_error(s) < 0.01) > 0.99
    assert driver.stats.sessions == 1                      # resync, not reconnect


def test_driver_reconnects_after_unplug(emulator: EmulatedRPLidar) -> None:
    timer: list[threading.Timer] = []

    def yank(k: int, _scan: Scan) -> None:
        if k == 3:
            emulator.unplug()
            t = threading.Timer(0.4, emulator.replug)
            timer.append(t)
            t.start()

    driver = make_driver(emulator, scan_mode="standard", reconnect_min=0.05)
    try:
        scans = take(driver, 8, yank)
    finally:
        for t in timer:
            t.cancel()
    assert driver.stats.reconnects >= 1 and driver.stats.sessions == 2
    assert emulator.stats.plugs == 2
    gap = max(np.diff([s.stamp for s in scans]))
    assert gap >= 0.4                                      # the outage is visible in stamps
    assert geometry_error(scans[-1]).max() < 0.002
    assert driver.health()["reconnects"] >= 1


@pytest.mark.parametrize("emulator", [{"health_status": 2, "health_error_code": 0x8022}],
                         indirect=True)
def test_health_error_is_reported_and_refused(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator)
    with pytest.raises(LidarHealthError, match="ERROR.*0x8022.*refusing"):
        take(driver, 1)
    assert driver.health_status is not None and driver.health_status.status == 2
    assert driver.stats.resets == 1                        # one RESET was tried first
    assert eventually(lambda: emulator.scanning == "" and not emulator.motor_running)


@pytest.mark.parametrize("emulator", [{"health_status": 2, "error_clears_on_reset": True}],
                         indirect=True)
def test_health_error_cleared_by_reset_lets_scanning_start(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator)
    scans = take(driver, 2)
    assert driver.stats.resets == 1 and driver.health_status.status == 0 and len(scans) == 2


@pytest.mark.parametrize("emulator", [{"health_status": 1, "health_error_code": 3}], indirect=True)
def test_health_warning_is_counted_but_scans(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator)
    take(driver, 1)
    assert driver.stats.health_warnings == 1 and driver.health()["device_health"] == "WARNING"


def test_error_during_streaming_stalls_then_refuses(emulator: EmulatedRPLidar) -> None:
    def fail(k: int, _scan: Scan) -> None:
        if k == 2:
            emulator.set_health(2, 0x0042)         # protection stop: the stream goes silent

    driver = make_driver(emulator, stall_timeout=0.3)
    with pytest.raises(LidarHealthError):
        take(driver, 50, fail)
    assert driver.stats.stalls == 1


def test_mounting_offset_and_inversion() -> None:
    yaw = math.radians(30)
    with EmulatedRPLidar(room_source()) as emu:
        shifted = take(make_driver(emu, angle_offset=yaw, origin=(0.1, 0.0, 0.2)), 2)[-1]
        inverted = take(make_driver(emu, inverted=True), 2)[-1]
    # a beam the sensor sees at angle a points at a + yaw in the vehicle frame
    assert np.abs(shifted.ranges - room_range(shifted.angles.astype(float) - yaw)).max() < 0.002
    assert shifted.origin == (0.1, 0.0, 0.2)
    # upside down, the sensor's angle a is the vehicle's -a
    assert np.abs(inverted.ranges - room_range(-inverted.angles.astype(float))).max() < 0.002


def test_close_from_another_thread_ends_scans(emulator: EmulatedRPLidar) -> None:
    driver = make_driver(emulator)
    got: list[Scan] = []
    t = threading.Thread(target=lambda: got.extend(driver.scans()), daemon=True)
    t.start()
    deadline = time.monotonic() + 5
    while not got and time.monotonic() < deadline:
        time.sleep(0.02)
    driver.close()
    t.join(timeout=3)
    assert not t.is_alive() and got
    assert eventually(lambda: emulator.scanning == "")   # STOP was sent on the way out


def test_driver_waits_for_a_missing_device_then_finds_it(tmp_path) -> None:
    path = tmp_path / "rplidar"
    emu = EmulatedRPLidar(room_source(), device_path=path)
    driver = RPLidarDriver(RPLidarConfig(port=str(path), reconnect_min=0.05, reconnect_max=0.1))
    starter = threading.Timer(0.3, emu.start)
    starter.start()
    try:
        scans = take(driver, 1)
    finally:
        starter.cancel()
        emu.stop()
    assert scans and driver.stats.reconnects >= 1


def test_a_port_not_there_yet_at_start_is_waited_for_quietly(tmp_path, caplog) -> None:
    """The simulator's pty (or a device being plugged in) may appear after the lidar service
    starts: within startup_grace that is one INFO line, not a warning per retry; the scans come
    once it appears."""
    import logging

    emu = EmulatedRPLidar(room_source(), device_path=str(tmp_path / "late-rplidar"))
    driver = RPLidarDriver(RPLidarConfig(port=str(tmp_path / "late-rplidar"), reconnect_min=0.05,
                                         reconnect_max=0.1, scan_mode="standard"))
    threading.Timer(0.6, emu.start).start()
    try:
        with caplog.at_level(logging.INFO, logger="zenav.lidar.rplidar"):
            with closing(driver.scans()) as it:
                first = next(it)
        assert first.ranges.size > 0
        waiting = [r for r in caplog.records if "waiting for port" in r.getMessage()]
        assert len(waiting) == 1 and waiting[0].levelno == logging.INFO
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING and "unavailable" in r.getMessage()]
        assert driver.stats.reconnects >= 2
    finally:
        driver.close()
        emu.stop()
