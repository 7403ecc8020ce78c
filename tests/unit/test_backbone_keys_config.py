"""Key expressions, the one-place rule for key strings, and host configuration."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from zenav import config as zconfig
from zenav import keys
from zenav import messages as m

REPO = Path(__file__).resolve().parents[2]


def test_keys_follow_the_design_layout():
    k = keys.Keys("uav1")
    assert k.scan == "zenav/uav1/lidar/scan"
    assert k.fc_state == "zenav/uav1/fc/state"
    assert k.setpoint == "zenav/uav1/local/setpoint"
    assert k.histogram == "zenav/uav1/local/histogram"
    assert k.slam_pose == "zenav/uav1/slam/pose"
    assert k.map_grid == "zenav/uav1/map/grid"
    assert k.goal == "zenav/uav1/mission/goal"
    assert k.path == "zenav/uav1/path/global"
    assert k.fc_command == "zenav/uav1/fc/command"
    assert k.health("lidar") == "zenav/uav1/health/lidar"
    assert k.sim_truth == "zenav/uav1/sim/truth"
    assert keys.Keys("uav7").expand("fc/state") == "zenav/uav7/fc/state"
    assert keys.parse("zenav/uav2/map/grid") == ("uav2", "map", "grid")


def test_every_table_entry_has_a_property_and_known_types():
    k = keys.Keys()
    built = {getattr(k, p) for p in dir(type(k)) if isinstance(getattr(type(k), p), property)}
    for e in keys.TABLE:
        if "*" in e.suffix:
            continue
        assert f"zenav/uav1/{e.suffix}" in built, e.suffix
        assert all(t.TYPE in m.REGISTRY for t in e.types)
    assert keys.info("zenav/uav1/health/mapper").types == (m.Health,)


@pytest.mark.parametrize("bad", ["", "uav 1", "uav/1", "uav*", "a" * 65, "$x"])
def test_names_with_key_syntax_are_refused(bad):
    with pytest.raises(keys.KeyNameError):
        keys.Keys(bad)


def test_no_other_source_file_spells_a_key_string():
    """docs/architecture.md: one module defines every key expression.  Flags string literals
    (not docstrings) that look like zenav keys anywhere in the shipped packages."""
    suffixes = {e.suffix for e in keys.TABLE if "*" not in e.suffix}
    offenders = []
    for pkg in ("zenav", "services", "sim", "deploy"):
        for path in (REPO / pkg).rglob("*.py"):
            if path.name == "keys.py" and path.parent.name == "zenav":
                continue
            tree = ast.parse(path.read_text(), str(path))
            docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                          if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                          and n.body and isinstance(n.body[0], ast.Expr)
                          and isinstance(n.body[0].value, ast.Constant)}
            for node in ast.walk(tree):
                if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                        and id(node) not in docstrings):
                    s = node.value
                    if s.startswith("zenav/") or s in suffixes:
                        offenders.append(f"{path.relative_to(REPO)}:{node.lineno}: {s!r}")
    assert not offenders, "key strings outside zenav/keys.py:\n" + "\n".join(offenders)


def test_architecture_doc_key_table_is_the_generated_one():
    from zenav.deploy import docgen
    doc = (REPO / "docs" / "architecture.md").read_text()
    assert docgen.key_table() in doc
    assert docgen.key_table().startswith(keys.markdown_table().split("\n")[0][:40])


def test_config_defaults_file_and_overrides(tmp_path):
    d = zconfig.load()
    assert d.vehicle == "uav1" and d.bus.connect == ("tcp/127.0.0.1:7447",)
    f = tmp_path / "host.toml"
    f.write_text('[host]\nname = "onboard"\nvehicle = "uav3"\n'
                 '[services.lidar]\nsource = "replay"\nfile = "logs/a.clf"\n')
    c = zconfig.load(f, ["services.lidar.speed=2.5", "services.lidar.loop=true",
                         'router.connect=["tcp/10.0.0.2:7447"]', "services.x.name=plain words"])
    assert c.host == "onboard" and c.vehicle == "uav3"
    lid = c.service("lidar")
    assert lid == {"source": "replay", "file": "logs/a.clf", "speed": 2.5, "loop": True}
    assert c.router.connect == ("tcp/10.0.0.2:7447",)
    assert c.service("x")["name"] == "plain words"
    assert c.resolve(lid["file"]) == tmp_path / "logs/a.clf"
    assert zconfig.load(f, vehicle="uav9").vehicle == "uav9"


def test_config_errors_are_clear(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[hots]\nname = 1\n")
    with pytest.raises(zconfig.ConfigError, match="unknown table.*hots"):
        zconfig.load(f)
    f.write_text("[host\n")
    with pytest.raises(zconfig.ConfigError, match="bad.toml"):
        zconfig.load(f)
    with pytest.raises(zconfig.ConfigError, match="not found"):
        zconfig.load(tmp_path / "missing.toml")
    with pytest.raises(zconfig.ConfigError, match="KEY=VALUE"):
        zconfig.load(None, ["novalue"])
    with pytest.raises(zconfig.ConfigError, match="bus.connect = 7447: expected an array"):
        zconfig.load(None, ["bus.connect=7447"])
    with pytest.raises(zconfig.ConfigError, match="bus: bad endpoint '7447'"):
        zconfig.load(None, ['bus.connect=["7447"]'])
    with pytest.raises(zconfig.ConfigError, match="host: invalid vehicle name"):
        zconfig.load(None, vehicle="bad/name")


@pytest.mark.parametrize("item, error", [
    ("router.lease_m=500", r"unknown router setting\(s\) lease_m \(known: .*lease_ms"),
    ("router.lease_ms=50", r"router.lease_ms = 50: must be >= 100 ms"),
    ("router.lease_ms=fast", r"router.lease_ms = 'fast': expected an integer"),
    ("router.priority_links=1", r"router.priority_links = 1: expected true or false"),
    ("router.tls.cafile=x", r"unknown router.tls setting\(s\) cafile"),
    ("router.access.role=5", r"router.access.role = 5: expected a string"),
    ("router.access=true", r"router.access: expected a table"),
    ("bus.mode=peers", r"bus.mode = 'peers': must be one of"),
    ("bus.shared_mem=true", r"unknown bus setting\(s\) shared_mem"),
    ("host.nmae=x", r"unknown host setting\(s\) nmae"),
    ("hots.name=x", r"unknown table 'hots'"),
])
def test_host_tables_refuse_typos_and_bad_values(item, error):
    # [host], [router] and [bus] are settings classes too: a typo must not fall back to a default
    with pytest.raises(zconfig.ConfigError, match=error):
        zconfig.load(None, [item])


def test_router_defaults_by_role():
    one = zconfig.load()
    assert one.router.lease() == zconfig.ACCEPTOR_LEASE_MS and one.router.split_repair() == 3.0
    onboard = zconfig.load(None, ['router.connect=["tcp/127.0.0.1:7448"]'])
    assert onboard.router.lease() == zconfig.CONNECTOR_LEASE_MS and onboard.router.split_repair() == 0.0
    # the command line's connect endpoints decide the role when they are given
    assert one.router.lease(["tcp/127.0.0.1:7448"]) == zconfig.CONNECTOR_LEASE_MS
    assert onboard.router.split_repair([]) == 3.0
    set_ = zconfig.load(None, ["router.lease_ms=1500", "router.split_repair_s=0"])
    assert set_.router.lease() == 1500 and set_.router.split_repair() == 0.0


def test_shipped_host_configs_and_profiles_load():
    from zenav.deploy.supervisor import load_profile
    for name in ("onboard", "ground", "sim"):
        prof = load_profile(name)
        routers = [c for c in prof.children if c.is_router]
        assert routers, name
    sim = load_profile("sim")
    hosts = {c.host for c in sim.children}
    assert hosts == {"onboard", "ground"}
    ob = zconfig.load(REPO / "deploy/hosts/sim-onboard.toml")
    gr = zconfig.load(REPO / "deploy/hosts/sim-ground.toml")
    # the onboard router's link goes to the ground router; each host's services use their own
    assert ob.router.connect == gr.router.listen
    assert ob.bus.connect == ob.router.listen and gr.bus.connect == gr.router.listen


def _registered() -> list[tuple[str, str]]:
    from zenav.deploy.registry import SERVICES
    return [(e.module, e.attr) for e in SERVICES.values()]


SERVICE_CLASSES = _registered()


def _service_class(module: str, name: str):
    import importlib

    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("module,cls_name", SERVICE_CLASSES)
def test_a_typo_in_a_service_setting_is_refused(module, cls_name):
    """docs/configuration.md: unknown service settings are refused, not silently replaced by
    their defaults."""
    import logging

    from zenav import settings as zsettings

    cls = _service_class(module, cls_name)
    known = zsettings.keys(cls.settings_class)
    good = sorted(known)[0]
    cls(zconfig.load(), None, logging.getLogger("t"))                                # defaults: fine
    with pytest.raises(zconfig.ConfigError, match=rf"services\.{cls.name}.*{good}x"):
        cls(zconfig.load(overrides=[f"services.{cls.name}.{good}x=1"]), None, logging.getLogger("t"))


def test_global_planner_replan_table_is_checked():
    from zenav import settings as zsettings
    from zenav.services.global_planner.settings import PlannerSettings

    def load(t):
        return zsettings.load(PlannerSettings, t, "services.global_planner")
    assert load({"replan": {"deviation_m": 3.0}}).replan.deviation_m == 3.0
    with pytest.raises(zconfig.ConfigError, match="replan.*deviaton_m"):
        load({"replan": {"deviaton_m": 3.0}})


def test_shipped_host_configs_pass_every_service_check():
    """Every [services.*] table of deploy/hosts/*.toml is accepted by its service."""
    from zenav.testing import REPO

    classes = {c.name: c for c in (_service_class(m, n) for m, n in SERVICE_CLASSES)}
    seen = set()
    for f in sorted((REPO / "deploy" / "hosts").glob("*.toml")):
        cfg = zconfig.load(f)
        for name in cfg.data["services"]:
            seen.add(name)
            assert name in classes, f"{f.name}: [services.{name}] is no service"
            classes[name].check_settings(cfg)
    assert {"lidar", "fc_bridge", "mapper"} <= seen


def test_zenav_run_reports_a_typo_before_it_opens_the_bus():
    """`zenav run` with a misspelt setting exits 2 and says which key, even with no router."""
    import subprocess
    import sys

    from zenav.testing import REPO, free_port

    port = free_port()  # nothing listens there
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "run", "recorder",
                        "--set", f'bus.connect=["tcp/127.0.0.1:{port}"]', "--set", "services.recorder.flush_period=1"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "unknown services.recorder setting(s) flush_period" in r.stderr + r.stdout
    assert "flush_period_s" in r.stderr + r.stdout  # the known ones are listed
