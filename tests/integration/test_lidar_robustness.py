"""Driver and emulator against hostile peers: silent ports, noise, broken sources, restarts."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
import serial

from zenav.services.lidar import rplidar_protocol as proto
from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver
from zenav.services.lidar.scan import Scan
from zenav.sim.rplidar_emu import EmulatedRPLidar

pytestmark = pytest.mark.timeout(60)
REPO = Path(__file__).resolve().parents[2]


def circle(beams: int = 360, radius: float = 3.0):
    def source() -> tuple[np.ndarray, np.ndarray]:
        return np.arange(beams) * (2 * math.pi / beams), np.full(beams, radius)
    return source


@pytest.fixture
def emulator() -> Iterator[EmulatedRPLidar]:
    emu = EmulatedRPLidar(circle())
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


class Runner:
    """Runs ``driver.scans()`` on a thread and always stops it."""

    def __init__(self, driver: RPLidarDriver) -> None:
        self.driver = driver
        self.scans: list[Scan] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            for s in self.driver.scans():
                self.scans.append(s)
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            self.error = exc

    def __enter__(self) -> Runner:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.driver.close()
        self.thread.join(timeout=5)
        assert not self.thread.is_alive()

    def wait_for(self, predicate, timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()


@pytest.fixture
def silent_pty() -> Iterator[str]:
    """A tty with nobody behind it (the master end is held open, never answers)."""
    master, slave = os.openpty()
    name = os.ttyname(slave)
    try:
        yield name
    finally:
        os.close(slave)
        os.close(master)


def test_silent_port_counts_handshake_failures_and_closes(silent_pty: str) -> None:
    driver = RPLidarDriver(RPLidarConfig(port=silent_pty, reply_timeout=0.1,
                                         reconnect_min=0.05, reconnect_max=0.1))
    with Runner(driver) as run:
        assert run.wait_for(lambda: driver.stats.handshake_failures >= 2)
    assert run.error is None and not run.scans
    assert "no valid answer" in driver.health()["last_error"]


def test_port_that_only_spews_noise() -> None:
    master, slave = os.openpty()
    stop = threading.Event()

    def spew() -> None:
        rng = np.random.default_rng(5)
        while not stop.is_set():
            try:
                os.write(master, rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
            except OSError:
                return
            time.sleep(0.005)

    t = threading.Thread(target=spew, daemon=True)
    t.start()
    try:
        driver = RPLidarDriver(RPLidarConfig(port=os.ttyname(slave), reply_timeout=0.1,
                                             reconnect_min=0.05, reconnect_max=0.1))
        with Runner(driver) as run:
            assert run.wait_for(lambda: driver.stats.handshake_failures >= 2)
        assert run.error is None and not run.scans
    finally:
        stop.set()
        t.join(timeout=2)
        os.close(slave)
        os.close(master)


def test_handshake_through_noise_and_a_stale_stream(emulator: EmulatedRPLidar) -> None:
    # a previous client left the device streaming (crashed without STOP), plus line noise
    first = RPLidarDriver(RPLidarConfig(port=str(emulator.device_path)))
    with closing(first.scans()) as it:
        next(it)
        first._close_port()                    # crash: no STOP, no motor off
    assert emulator.scanning
    emulator.inject_garbage(300, seed=9)
    second = RPLidarDriver(RPLidarConfig(port=str(emulator.device_path)))
    with Runner(second) as run:
        assert run.wait_for(lambda: len(run.scans) >= 2)
    assert run.error is None and second.stats.handshake_failures == 0
    assert np.allclose(run.scans[-1].ranges, 3.0, atol=0.002)


def test_emulator_survives_host_noise_and_keeps_answering(emulator: EmulatedRPLidar) -> None:
    port = serial.Serial(str(emulator.device_path), 115200, timeout=0.5)
    try:
        port.write(bytes(range(256)) * 4)                     # junk requests
        port.write(proto.encode_request(proto.Cmd.GET_HEALTH))
        data = b""
        deadline = time.monotonic() + 2
        while proto.find_descriptor(data, proto.HEALTH_DESCRIPTOR) < 0 and time.monotonic() < deadline:
            data += port.read(64)
        i = proto.find_descriptor(data, proto.HEALTH_DESCRIPTOR)
        assert i >= 0
        data += port.read(max(0, i + 10 - len(data)))
        assert proto.decode_health(data[i + 7:i + 10]).status == 0
    finally:
        port.close()
    assert emulator.stats.requests >= 1


def test_broken_scan_source_is_counted_not_fatal() -> None:
    calls = [0]

    def flaky() -> tuple[np.ndarray, np.ndarray]:
        calls[0] += 1
        if calls[0] % 3 == 0:
            raise RuntimeError("ray cast failed")
        if calls[0] % 3 == 1:
            return np.zeros(10), np.zeros(7)                 # mismatched arrays
        return circle()()

    with EmulatedRPLidar(flaky) as emu:
        driver = RPLidarDriver(RPLidarConfig(port=str(emu.device_path), scan_mode="standard"))
        with Runner(driver) as run:
            assert run.wait_for(lambda: len(run.scans) >= 2)
        assert emu.stats.source_errors >= 2
    assert run.error is None


def test_emulator_stop_is_clean_even_while_streaming(emulator: EmulatedRPLidar) -> None:
    driver = RPLidarDriver(RPLidarConfig(port=str(emulator.device_path)))
    with Runner(driver) as run:
        assert run.wait_for(lambda: len(run.scans) >= 1)
        emulator.stop()                                       # device gone for good
        assert run.wait_for(lambda: driver.stats.reconnects >= 1)
    assert not emulator.device_path.exists()


def test_emulator_as_a_separate_process(tmp_path) -> None:
    link = tmp_path / "rplidar"
    proc = subprocess.Popen([sys.executable, "-m", "zenav.sim.rplidar_emu", "--path", str(link),
                             "--beams", "360"], cwd=str(REPO),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        driver = RPLidarDriver(RPLidarConfig(port=str(link)))
        with Runner(driver) as run:
            assert run.wait_for(lambda: len(run.scans) >= 2, timeout=10)
        assert len(run.scans[-1]) == 360
        proc.terminate()
        assert proc.wait(timeout=10) == 0
        assert not link.exists()                      # SIGTERM removes the device link
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


@pytest.mark.parametrize("port", ["/dev/null", "/", "/nonexistent/ttyUSB9"])
def test_wrong_ports_are_retried_quietly(port: str, caplog: pytest.LogCaptureFixture) -> None:
    # past the start-up grace (a port may appear a moment after the service: see
    # test_a_port_not_there_yet_at_start_is_waited_for_quietly), a bad port is a warning, once
    driver = RPLidarDriver(RPLidarConfig(port=port, reconnect_min=0.02, reconnect_max=0.04, startup_grace=0.0))
    with caplog.at_level("WARNING", logger="zenav.lidar.rplidar"):
        with Runner(driver) as run:
            assert run.wait_for(lambda: driver.stats.reconnects >= 5)
    assert run.error is None
    assert len(caplog.records) == 1                  # the same error is logged once
    assert port in driver.health()["last_error"]


def test_emulator_restarts_after_stop() -> None:
    emu = EmulatedRPLidar(circle())
    try:
        for _ in range(2):
            emu.start()
            driver = RPLidarDriver(RPLidarConfig(port=str(emu.device_path)))
            with Runner(driver) as run:
                assert run.wait_for(lambda: len(run.scans) >= 1)
            emu.stop()
            assert not emu.device_path.exists()
        emu.stop()                                      # idempotent
    finally:
        emu.stop()


def test_health_can_be_polled_from_another_thread_through_faults(emulator: EmulatedRPLidar) -> None:
    driver = RPLidarDriver(RPLidarConfig(port=str(emulator.device_path), reconnect_min=0.05))
    errors: list[BaseException] = []
    done = threading.Event()

    def poll() -> None:
        while not done.is_set():
            try:
                driver.health()
            except BaseException as exc:  # noqa: BLE001 - the assertion below reports it
                errors.append(exc)
                return

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        with Runner(driver) as run:
            assert run.wait_for(lambda: len(run.scans) >= 1)
            emulator.inject_garbage(200)
            emulator.unplug()
            time.sleep(0.2)
            emulator.replug()
            assert run.wait_for(lambda: driver.stats.sessions >= 2 and len(run.scans) >= 3)
    finally:
        done.set()
        poller.join(timeout=2)
    assert not errors and run.error is None
