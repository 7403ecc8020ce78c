"""The independent PyPI ``rplidar`` library (unchanged) reads the emulated RPLidar.

A Linux pty has no modem-control lines: its tty driver implements no TIOCMBIS/TIOCMBIC,
so pyserial's ``setDTR`` raises OSError(ENOTTY), and ``rplidar.RPLidar.start_motor``
(which drives the A1 motor through DTR) would crash.  On the real hardware the Slamtec
USB adapter's CP2102 implements DTR and wires it to the motor controller.
:class:`AdapterSerial` plays that adapter: it is pyserial's own Serial, it still issues
the ioctl, and only when the kernel answers ENOTTY does it deliver the line level to the
emulator's ``set_dtr`` wire.  The library's code is untouched; a subclass only tells it
which serial class to open (its ``connect`` is three lines), and every protocol byte
still travels through the real pty.  The emulator stays honest: it honours DTR exactly
like an A1 adapter (asserted = motor stopped) and SET_MOTOR_PWM like an A2.
"""

from __future__ import annotations

import errno
import math
from collections.abc import Iterator

import numpy as np
import pytest
import serial
from rplidar import RPLidar, RPLidarException

from zenav.sim.rplidar_emu import DEFAULT_INFO, EmulatedRPLidar

pytestmark = pytest.mark.timeout(60)

from zenav.testing import room_range  # noqa: E402  (the asymmetric room, shared by the lidar tests)


def room_source(beams: int = 360):
    def source() -> tuple[np.ndarray, np.ndarray]:
        a = np.arange(beams) * (2 * math.pi / beams)
        return a, room_range(a)
    return source


def adapter_for(emu: EmulatedRPLidar) -> type[serial.Serial]:
    class AdapterSerial(serial.Serial):
        """pyserial Serial whose DTR reaches the emulator when the tty has no modem lines."""

        def _update_dtr_state(self) -> None:
            try:
                super()._update_dtr_state()
            except OSError as exc:
                if exc.errno != errno.ENOTTY:
                    raise
                emu.set_dtr(bool(self._dtr_state))

    return AdapterSerial


def library_client(emu: EmulatedRPLidar) -> RPLidar:
    serial_cls = adapter_for(emu)

    class AdapterRPLidar(RPLidar):
        def connect(self) -> None:      # the library's connect(), with the adapter's class
            if self._serial_port is not None:
                self.disconnect()
            self._serial_port = serial_cls(self.port, self.baudrate, timeout=self.timeout)

    return AdapterRPLidar(str(emu.device_path))


@pytest.fixture
def emulator(request: pytest.FixtureRequest) -> Iterator[EmulatedRPLidar]:
    kwargs = getattr(request, "param", {})
    emu = EmulatedRPLidar(room_source(), rate_hz=5.0, **kwargs)
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


def test_pty_really_has_no_modem_lines(emulator: EmulatedRPLidar) -> None:
    port = serial.Serial(str(emulator.device_path), 115200, timeout=0.1)
    try:
        with pytest.raises(OSError) as info:
            port.dtr = False
        assert info.value.errno == errno.ENOTTY
    finally:
        port.close()


def test_library_reads_info_health_and_scans(emulator: EmulatedRPLidar) -> None:
    lidar = library_client(emulator)
    try:
        assert emulator.motor_running                         # DTR released + PWM 660
        info = lidar.get_info()
        assert info["model"] == DEFAULT_INFO.model
        assert info["firmware"] == (DEFAULT_INFO.firmware_major, DEFAULT_INFO.firmware_minor)
        assert info["hardware"] == DEFAULT_INFO.hardware
        assert info["serialnumber"] == DEFAULT_INFO.serial_hex
        assert lidar.get_health() == ("Good", 0)
        scans = []
        for scan in lidar.iter_scans(max_buf_meas=3000):
            scans.append(scan)
            if len(scans) == 3:
                break
    finally:
        lidar.stop()
        lidar.stop_motor()
        lidar.disconnect()
    assert not emulator.motor_running                         # DTR asserted + PWM 0
    for scan in scans[1:]:                                    # the first may be partial
        q, deg, mm = (np.array(c, dtype=float) for c in zip(*scan))
        assert len(scan) >= 350 and (q == 47).all()
        # the library reports the device's clockwise degrees; zenav's CCW angle is -deg
        expected = room_range(-np.radians(deg)) * 1000.0
        assert np.abs(mm - expected).max() < 1.0


@pytest.mark.parametrize("emulator", [{"health_status": 2, "health_error_code": 7}], indirect=True)
def test_library_sees_the_health_error(emulator: EmulatedRPLidar) -> None:
    lidar = library_client(emulator)
    try:
        # The SDK's error_code is a little-endian u16 (rplidar_response_device_health_t);
        # rplidar 0.9.2 assembles it big-endian, so code 7 reads as 0x0700 there.
        assert lidar.get_health() == ("Error", 7 << 8)
        with pytest.raises(RPLidarException, match="hardware failure"):
            next(lidar.iter_scans())
    finally:
        lidar.stop_motor()
        lidar.disconnect()
