"""fc_bridge configuration from a [services.fc_bridge] table."""

from __future__ import annotations

from pathlib import Path

import pytest

from zenav.services.fc_bridge.bridge import BridgeConfig
from zenav.services.fc_bridge.signing import SigningError


def test_defaults_and_overrides(tmp_path: Path) -> None:
    (tmp_path / "key").write_text("passphrase")
    c = BridgeConfig.from_dict({"fc": "/dev/ttyACM0,921600", "rate_hz": 25, "signing_key_file": "key",
                                "max_speed_xy": 3.0, "enu_offset": [1, 2, 0]}, base_dir=tmp_path)
    assert (c.url.kind, c.url.baud, c.rate_hz, c.limits.max_speed_xy, c.enu_offset) == \
        ("serial", 921600, 25, 3.0, (1.0, 2.0, 0.0))
    assert c.signing_key is not None and len(c.signing_key) == 32
    d = BridgeConfig.from_dict({})
    assert str(d.url) == "udpin:127.0.0.1:14550" and d.rate_hz == 20.0 and d.signing_key is None


@pytest.mark.parametrize("cfg, err", [
    ({"fc_url": "udpin:1.2.3.4:5"}, ValueError),           # typo: unknown key
    ({"fc": "udp:1.2.3.4:5"}, ValueError),                 # ambiguous URL
    ({"fc": "udpin:999.1.1.1:14550"}, ValueError),        # not an address: was retried for ever
    ({"rate_hz": 1.0}, ValueError),                        # too slow for PX4 OFFBOARD
    ({"mav_type": "drone"}, ValueError),
    ({"signing_key_file": "/nonexistent/key"}, SigningError),
    ({"enu_offset": [0, 0]}, ValueError),
])
def test_bad_config_refuses_to_start(cfg: dict, err: type) -> None:
    with pytest.raises(err):
        BridgeConfig.from_dict(cfg)
