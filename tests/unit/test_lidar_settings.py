"""The lidar's settings: one default each, the cores take theirs from them, bad values refused."""

from __future__ import annotations

import logging
import math

import pytest

from zenav import config as zconfig
from zenav import settings as zsettings
from zenav.services.lidar.driver import RPLidarConfig
from zenav.services.lidar.filters import FilterConfig, LevelConfig
from zenav.services.lidar.settings import LidarSettings, sim_device_path
from zenav.testing import REPO


def test_max_range_is_25_m_everywhere() -> None:
    """The filter core once defaulted to 16 m while the service flew 25 m: one default now,
    the one the service, the simulator's lidar and the local planner's VFH (range_max) assume."""
    assert LidarSettings().max_range == FilterConfig().max_range == 25.0
    assert LidarSettings.max_range == 25.0                 # what the cores' signatures read


def test_the_cores_take_their_defaults_from_the_settings() -> None:
    st = LidarSettings()
    assert FilterConfig() == FilterConfig(min_range=st.min_range, max_range=st.max_range,
                                          angular_resolution=st.angular_resolution)
    lv = LevelConfig()
    assert (lv.ground_margin_m, lv.z_band_m, lv.mount_height_m, lv.ground_z_m, lv.attitude_error_rad) == (
        st.ground_margin_m, st.z_band_m, st.mount_height_m, st.ground_z_m, st.attitude_error_rad)
    rp = RPLidarConfig(port="/dev/null")
    assert (rp.baudrate, rp.scan_mode, rp.angle_offset, rp.inverted, rp.origin) == (
        st.baudrate, st.scan_mode, st.angle_offset, st.inverted, st.origin)


def test_shipped_host_files_load() -> None:
    for p in sorted((REPO / "deploy" / "hosts").glob("*.toml")):
        zsettings.load(LidarSettings, zconfig.load(p).service("lidar"), "services.lidar")
    sim = zsettings.load(LidarSettings, zconfig.load(REPO / "deploy/hosts/sim-onboard.toml").service("lidar"),
                         "services.lidar")
    assert sim.source == "sim" and sim.serial_port("uav2") == sim_device_path("uav2")


def test_the_serial_port_defaults_by_source() -> None:
    assert LidarSettings().serial_port("uav1") == "/dev/ttyUSB0"
    assert LidarSettings(source="sim").serial_port("uav1") == "/tmp/zenav-uav1-rplidar"
    assert LidarSettings(source="sim", port="/dev/pts/3").serial_port("uav1") == "/dev/pts/3"


@pytest.mark.parametrize("table,match", [
    ({"source": "lidar"}, r"services\.lidar\.source = 'lidar'"),
    ({"source": "replay"}, r"services\.lidar\.file: required"),
    ({"max_range": 0.1}, r"services\.lidar\.max_range = 0\.1: must be > min_range"),
    ({"max_range": math.inf}, r"services\.lidar\.max_range = inf: must be finite"),
    ({"min_range": -1.0}, r"services\.lidar\.min_range = -1\.0: must be >= 0"),
    ({"angular_resolution": 4.0}, r"angular_resolution = 4\.0: must be < 3\.14"),
    ({"scan_mode": "turbo"}, r"services\.lidar\.scan_mode = 'turbo'"),
    ({"origin": [0.0, 0.0]}, r"services\.lidar\.origin"),
    ({"z_band_m": 0.0}, r"z_band_m = 0\.0: must be > 0"),
    ({"speed": -1.0}, r"speed = -1\.0: must be >= 0"),
    ({"level": "yes"}, r"services\.lidar\.level = 'yes': expected true or false"),
    ({"max_rnage": 30.0}, r"unknown services\.lidar setting\(s\) max_rnage"),
])
def test_bad_settings_are_refused_naming_the_key(table, match) -> None:
    with pytest.raises(zconfig.ConfigError, match=match):
        zsettings.load(LidarSettings, table, "services.lidar")


def test_the_service_reads_its_settings_before_the_bus_opens(tmp_path) -> None:
    from zenav.services.lidar.service import LidarService

    f = tmp_path / "host.toml"
    f.write_text('[services.lidar]\nsource = "replay"\nfile = "a.clf"\nspeed = 2\nmax_range = 80\n')
    svc = LidarService(zconfig.load(f), None, logging.getLogger("t"))   # type: ignore[arg-type]
    assert svc.settings.speed == 2.0 and svc.settings.max_range == 80.0 and svc.settings.file == "a.clf"
    with pytest.raises(zconfig.ConfigError, match="max_range"):
        LidarService(zconfig.load(f, ["services.lidar.max_range=0.1"]), None, logging.getLogger("t"))  # type: ignore[arg-type]
