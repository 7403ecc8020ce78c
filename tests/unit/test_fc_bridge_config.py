"""fc_bridge configuration from a [services.fc_bridge] table: FcBridgeSettings, then BridgeConfig."""

from __future__ import annotations

from pathlib import Path

import pytest

from zenav import config as zconfig
from zenav import settings as zsettings
from zenav.services.fc_bridge.bridge import BridgeConfig
from zenav.services.fc_bridge.commands import Timing
from zenav.services.fc_bridge.setpoints import Limits
from zenav.services.fc_bridge.settings import FcBridgeSettings
from zenav.services.fc_bridge.signing import SigningError
from zenav.testing import REPO


def bridge_config(table: dict, base_dir: Path | None = None) -> BridgeConfig:
    st = zsettings.load(FcBridgeSettings, table, "services.fc_bridge")
    return BridgeConfig.from_settings(st, base_dir)


def test_defaults_and_overrides(tmp_path: Path) -> None:
    (tmp_path / "key").write_text("passphrase")
    c = bridge_config({"fc": "/dev/ttyACM0,921600", "rate_hz": 25, "signing_key_file": "key",
                       "limits": {"max_speed_xy": 3.0}, "commands": {"goto_tolerance_m": 0.3},
                       "enu_offset": [1, 2, 0]}, base_dir=tmp_path)
    assert (c.url.kind, c.url.baud, c.rate_hz, c.limits.max_speed_xy, c.enu_offset) == \
        ("serial", 921600, 25, 3.0, (1.0, 2.0, 0.0))
    assert c.timing.goto_tolerance_m == 0.3 and c.limits.max_speed_z == Limits.max_speed_z
    assert c.signing_key is not None and len(c.signing_key) == 32
    d = bridge_config({})
    assert str(d.url) == "udpin:127.0.0.1:14550" and d.rate_hz == 20.0 and d.signing_key is None
    assert d.limits == Limits() and d.timing == Timing() and d.signing_timestamp_file is None


def test_the_shell_defaults() -> None:
    s = FcBridgeSettings()
    assert (s.state_hz, s.land_on_land_setpoint, s.peer) == (20.0, True, None)


def test_code_built_configs_keep_the_settings_ranges() -> None:
    from zenav.services.fc_bridge.url import parse
    assert BridgeConfig(url=parse("udpin:127.0.0.1:1"), reopen_after_s=3.0).reopen_after_s == 3.0
    with pytest.raises(ValueError, match="rate_hz"):
        BridgeConfig(url=parse("udpin:127.0.0.1:1"), rate_hz=1.0)
    with pytest.raises(ValueError, match="max_speed_xy"):
        Limits(max_speed_xy=float("inf"))


@pytest.mark.parametrize("cfg, err, says", [
    ({"fc_url": "udpin:1.2.3.4:5"}, zconfig.ConfigError, "fc_url"),              # typo: unknown key
    ({"max_speed_xy": 3.0}, zconfig.ConfigError, "max_speed_xy"),                # now limits.max_speed_xy
    ({"limits": {"max_sped_xy": 3.0}}, zconfig.ConfigError, "limits setting(s) max_sped_xy"),
    ({"fc": "udp:1.2.3.4:5"}, zconfig.ConfigError, "fc = 'udp:1.2.3.4:5': say udpin:"),   # ambiguous URL
    ({"fc": "udpin:999.1.1.1:14550"}, zconfig.ConfigError, "'999.1.1.1' is not an IPv4 address"),
    ({"rate_hz": 1.0}, zconfig.ConfigError, "rate_hz = 1.0: must be >= 2.5 Hz"),   # too slow for PX4 OFFBOARD
    ({"state_hz": 5}, zconfig.ConfigError, "state_hz"),
    ({"mav_type": "drone"}, zconfig.ConfigError, "mav_type"),
    ({"source_system": 0}, zconfig.ConfigError, "source_system"),
    ({"signing_key_file": "/nonexistent/key"}, SigningError, "cannot read"),
    ({"enu_offset": [0, 0]}, zconfig.ConfigError, "enu_offset"),
    ({"limits": {"max_speed_z": 0}}, zconfig.ConfigError, "limits.max_speed_z"),
    ({"commands": {"arm_backoff_s": []}}, zconfig.ConfigError, "commands.arm_backoff_s"),
    ({"land_on_land_setpoint": "no"}, zconfig.ConfigError, "land_on_land_setpoint"),
])
def test_bad_config_refuses_to_start(cfg: dict, err: type, says: str) -> None:
    with pytest.raises(err, match=None) as e:
        bridge_config(cfg)
    assert says in str(e.value), str(e.value)


def test_shipped_host_files_load() -> None:
    for f in ("onboard.toml", "sim-onboard.toml", "ground.toml", "sim-ground.toml"):
        cfg = zconfig.load(REPO / "deploy" / "hosts" / f)
        st = zsettings.load(FcBridgeSettings, cfg.service("fc_bridge"), "services.fc_bridge")
        BridgeConfig.from_settings(st, cfg.base_dir)


def test_the_service_checks_its_settings_and_reads_the_key_before_the_bus(tmp_path: Path) -> None:
    from zenav.services.fc_bridge.service import FcBridgeService
    assert FcBridgeService.settings_class is FcBridgeSettings
    FcBridgeService.check_settings(zconfig.load(overrides=["services.fc_bridge.rate_hz=50"]))
    with pytest.raises(SigningError):
        FcBridgeService.check_settings(zconfig.load(overrides=['services.fc_bridge.signing_key_file="missing"']))
