"""The mapper's settings: ``[services.mapper]`` as :class:`MapperSettings`, its sub-tables the
cores' own configuration classes, loaded and checked before any SLAM kernel is imported."""

from __future__ import annotations

import subprocess
import sys

import pytest

from zenav import config as zconfig
from zenav import settings as zsettings
from zenav.services.mapper.settings import BackendConfig, MapperSettings, PublishConfig, SlamConfig
from zenav.testing import REPO


def _load(table: dict) -> MapperSettings:
    return zsettings.load(MapperSettings, table, "services.mapper")


def test_the_sim_host_file_sets_the_front_end_back_end_and_matcher():
    st = _load(zconfig.load(REPO / "deploy" / "hosts" / "sim-ground.toml").service("mapper"))
    assert st.resume is False and st.use_odometry is True
    slam = st.slam_config()
    assert type(slam) is SlamConfig and slam.max_range == 15.0 and slam.levels == SlamConfig.levels
    assert slam.matcher.prior_weight_xy == slam.matcher.prior_weight_yaw == 5.0
    assert st.backend.odom_prior_sigma_xy == 0.3 and st.backend.odom_sigma_xy_per_m == 0.005
    assert st.backend.window == BackendConfig().window
    assert st.publish_config() == PublishConfig()


def test_the_cores_classes_are_the_sub_tables_and_keep_their_names():
    from zenav.services.mapper import backend, grid, loopsearch, matcher, slam, tiles

    st = _load({"grid": {"p_occ": 0.8}, "backend": {"loop_closure": False, "window": {"xy_m": 2}},
                "laser_offset": [0.1, 0, 0], "link_budget_bytes_s": 0})
    assert type(st.grid) is grid.GridParams and st.grid.p_occ == 0.8
    assert type(st.backend) is backend.BackendConfig and not st.backend.loop_closure
    assert type(st.backend.window) is loopsearch.SearchWindow and st.backend.window.xy_m == 2.0
    assert type(st.matcher) is matcher.MatcherConfig and slam.SlamConfig is SlamConfig
    assert st.laser_offset == (0.1, 0.0, 0.0) and st.publish_config() == tiles.PublishConfig(link_budget_bytes_s=0)


@pytest.mark.parametrize("table,match", [
    ({"backend": {"window": {"xy": 2.0}}}, r"unknown services\.mapper\.backend\.window setting\(s\) xy"),
    ({"matcher": {"prior_weight": 1.0}}, r"unknown services\.mapper\.matcher setting\(s\) prior_weight"),
    ({"grid": {"p_free": 0.6}}, r"services\.mapper\.grid\.p_free = 0\.6: must be < 0\.5"),
    ({"grow_chunk": 48}, r"grow_chunk = 48: must be a power of two"),
    ({"min_range": 20.0, "max_range": 15.0}, r"min_range = 20\.0: must be below max_range"),
    ({"link_budget_bytes_s": -1}, r"link_budget_bytes_s = -1: must be >= 0"),
])
def test_a_bad_value_is_refused_with_its_key(table, match):
    with pytest.raises(zconfig.ConfigError, match=match):
        _load(table)


def test_the_settings_load_without_the_slam_kernels():
    """The shell checks its settings before the bus opens and imports numba and gtsam only in
    load(), after the liveliness token: the settings module must not pull them in."""
    code = ("import sys, zenav.services.mapper.service; "
            "print(sorted(m for m in ('numba', 'gtsam') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "[]"
