"""Router configuration generated from host configs: link tuning, TLS, access rules, refusals,
`zenav router --print-config`, and the denial log that reads Zenoh's ACL trace."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from zenav import config as zconfig
from zenav.deploy import certs
from zenav.deploy import routercfg as rc
from zenav.keys import Keys
from zenav.testing import REPO

K = Keys("uav1")


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    certs.issue(d, {"onboard": ["10.42.0.2"], "ground": ["10.42.0.1"]}, days=2)
    return d


def host(tmp: Path, text: str) -> zconfig.HostConfig:
    p = tmp / "host.toml"
    p.write_text(text)
    return zconfig.load(p)


def tls_host(tmp: Path, cert_dir: Path, name: str, listen: list[str], connect: list[str],
             access: bool = True, extra: str = "") -> zconfig.HostConfig:
    return host(tmp, f'[host]\nname = "{name}"\n'
                     f'[router]\nlisten = {json.dumps(listen)}\nconnect = {json.dumps(connect)}\n{extra}'
                     f'[router.tls]\nca = "{cert_dir}/ca.pem"\ncert = "{cert_dir}/{name}.pem"\n'
                     f'key = "{cert_dir}/{name}.key"\n'
                     + ("[router.access]\nenabled = true\n" if access else ""))


def get(c: zenoh.Config, key: str):
    return json.loads(c.get_json(key))


# ----------------------------------------------------------------------------- the link

def test_shipped_sim_onboard_router_retries_forever_on_two_priority_links():
    cfg = zconfig.load(REPO / "deploy/hosts/sim-onboard.toml")
    c = rc.zenoh_router_config(cfg)
    ground = zconfig.load(REPO / "deploy/hosts/sim-ground.toml").router.listen[0]
    assert get(c, "connect/endpoints") == [f"{ground}?prio=1-5", f"{ground}?prio=6-7"]
    assert get(c, "connect/timeout_ms") == -1 and get(c, "connect/exit_on_failure") is False
    assert get(c, "connect/retry")["period_max_ms"] == zconfig.RouterTable().retry_max_ms
    assert get(c, "transport/unicast/max_links") == 2
    assert get(c, "scouting/multicast/enabled") is False and get(c, "scouting/gossip/enabled") is False
    assert get(c, "transport/link/tx/lease") == 1000 and get(c, "transport/link/tx/keep_alive") == 4
    assert get(c, "access_control")["enabled"] is False
    assert get(c, "listen/endpoints") == list(cfg.router.listen)


def test_priority_split_can_be_turned_off_and_metadata_is_kept(tmp_path: Path):
    cfg = host(tmp_path, '[router]\nconnect = ["tcp/10.0.0.1:7447", "tcp/10.0.0.1:7449?prio=1-7"]\n'
                         'priority_links = false\n')
    bc = rc.router_bus_config(cfg)
    assert list(bc.connect) == ["tcp/10.0.0.1:7447", "tcp/10.0.0.1:7449?prio=1-7"]
    assert bc.extra["transport/unicast/max_links"] == 1
    assert rc.link_endpoints(["tls/h:1", "tls/h:2?prio=6-7"], True) == \
        ["tls/h:1?prio=1-5", "tls/h:1?prio=6-7", "tls/h:2?prio=6-7"]


def test_control_and_bulk_priorities_of_the_bus_fall_on_either_side_of_the_split():
    from zenav.bus import BULK, CONTROL
    lo, hi = (int(x) for x in rc.CONTROL_PRIO.split("-"))
    assert lo <= int(CONTROL) <= hi
    lo, hi = (int(x) for x in rc.BULK_PRIO.split("-"))
    assert lo <= int(BULK) <= hi


# ----------------------------------------------------------------------------- TLS

def test_tls_router_presents_its_certificate_both_ways_and_requires_the_peers(tmp_path, cert_dir):
    cfg = tls_host(tmp_path, cert_dir, "onboard", ["tcp/127.0.0.1:7447"], ["tls/10.42.0.1:7448"])
    tls = get(rc.zenoh_router_config(cfg), "transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["root_ca_certificate"] == str(cert_dir / "ca.pem")
    assert tls["listen_certificate"] == tls["connect_certificate"] == str(cert_dir / "onboard.pem")
    assert tls["listen_private_key"] == tls["connect_private_key"] == str(cert_dir / "onboard.key")


@pytest.mark.parametrize("listen, connect, access, match", [
    (["tcp/0.0.0.0:7447"], [], True, "loopback only"),
    (["tcp/10.42.0.1:7447"], [], True, "loopback only"),
    (["tcp/127.0.0.1:7447"], ["tcp/10.42.0.1:7448"], True, "link is tls"),
    (["udp/127.0.0.1:7447"], [], True, "tcp/ or tls/"),
])
def test_configs_that_would_bypass_tls_are_refused(tmp_path, cert_dir, listen, connect, access, match):
    cfg = tls_host(tmp_path, cert_dir, "ground", listen, connect, access)
    with pytest.raises(rc.RouterConfigError, match=match):
        rc.router_bus_config(cfg)


def test_missing_or_incomplete_tls_and_access_tables_are_refused(tmp_path, cert_dir):
    with pytest.raises(rc.RouterConfigError, match="TLS but"):
        rc.router_bus_config(host(tmp_path, '[router]\nlisten = ["tls/127.0.0.1:7448"]\n'))
    with pytest.raises(rc.RouterConfigError, match="configure \\[router.tls\\]"):
        rc.router_bus_config(host(tmp_path, '[host]\nname = "ground"\n[router.access]\nenabled = true\n'))
    with pytest.raises(rc.RouterConfigError, match="lacks key"):
        rc.router_bus_config(host(tmp_path, f'[router.tls]\nca = "{cert_dir}/ca.pem"\n'
                                            f'cert = "{cert_dir}/ground.pem"\n'))
    with pytest.raises(rc.RouterConfigError, match="no such file"):
        rc.router_bus_config(host(tmp_path, '[router.tls]\nca = "nope/ca.pem"\ncert = "a"\nkey = "b"\n'))
    with pytest.raises(rc.RouterConfigError, match="role 'pilot'"):
        rc.router_bus_config(tls_host(tmp_path, cert_dir, "ground", ["tcp/127.0.0.1:1"], [],
                                      access=False,
                                      extra='[router.access]\nrole = "pilot"\n'))
    with pytest.raises(zconfig.ConfigError, match="router.lease_ms = 5: must be >= 100 ms"):
        host(tmp_path, "[router]\nlease_ms = 5\n")     # refused as the host file is loaded


def test_relative_certificate_paths_resolve_against_the_config_file(tmp_path, cert_dir):
    (tmp_path / "certs").symlink_to(cert_dir)
    cfg = host(tmp_path, '[host]\nname = "ground"\n[router.tls]\nca = "certs/ca.pem"\n'
                         'cert = "certs/ground.pem"\nkey = "certs/ground.key"\n')
    assert rc.tls_files(cfg) == rc.TlsFiles(tmp_path / "certs/ca.pem", tmp_path / "certs/ground.pem",
                                            tmp_path / "certs/ground.key")


# ----------------------------------------------------------------------------- access rules

def _allowed(section: dict, subject: str, kind: str, key: str) -> bool:
    """Evaluate the generated ingress policy the way Zenoh does for a concrete key:
    explicit deny > explicit allow > default deny (rule keys here are literal or end in /* or /**)."""
    def matches(expr: str) -> bool:
        if expr.endswith("/**"):
            return key.startswith(expr[:-2])
        if expr.endswith("/*"):
            return key.startswith(expr[:-1]) and "/" not in key[len(expr) - 1:]
        return expr == key
    rules = {r["id"]: r for r in section["rules"]}
    ids = [rid for p in section["policies"] if subject in p["subjects"] for rid in p["rules"]]
    verdicts = [rules[i]["permission"] for i in ids
                if "ingress" in rules[i]["flows"] and kind in rules[i]["messages"]
                and any(matches(e) for e in rules[i]["key_exprs"])]
    return "deny" not in verdicts and "allow" in verdicts


@pytest.mark.parametrize("role", ["ground", "onboard"])
def test_access_rules_give_each_identity_its_keys_only(role):
    sec = rc.access_control_section(rc.AccessSpec(role, rc.ROLES[1 - rc.ROLES.index(role)], ("uav1",)))
    assert sec["default_permission"] == "deny"
    subj = {"ground": "local-services" if role == "ground" else "link-peer",
            "onboard": "local-services" if role == "onboard" else "link-peer"}
    ok = lambda who, kind, key: _allowed(sec, subj[who], kind, key)  # noqa: E731
    assert ok("ground", "put", K.goal) and not ok("onboard", "put", K.goal)
    assert ok("ground", "query", K.fc_command) and not ok("onboard", "query", K.fc_command)
    assert ok("onboard", "put", K.fc_state) and not ok("ground", "put", K.fc_state)
    assert ok("onboard", "declare_queryable", K.fc_command) and not ok("ground", "declare_queryable", K.fc_command)
    assert ok("onboard", "put", K.scan) and ok("ground", "put", K.path) and not ok("onboard", "put", K.path)
    assert ok("ground", "put", K.health("mapper")) and ok("onboard", "liveliness_token", K.health("lidar"))
    assert not ok("ground", "put", Keys("uav2").goal)           # other vehicles are not covered
    assert _allowed(sec, "anyone", "declare_subscriber", K.scan)
    # the subjects the policies use
    subjects = {s["id"]: s for s in sec["subjects"]}
    assert subjects["link-peer"]["cert_common_names"] == [rc.ROLES[1 - rc.ROLES.index(role)]]
    assert subjects["link-peer"]["link_protocols"] == ["tls"]
    assert subjects["local-services"] == {"id": "local-services", "interfaces": ["lo"],
                                          "link_protocols": ["tcp"]}


def test_print_config_is_loadable_json5_with_the_access_rules(tmp_path, cert_dir):
    cfg_path = tmp_path / "ground.toml"
    cfg_path.write_text(f'[host]\nname = "ground"\n[router]\n'
                        f'listen = ["tcp/127.0.0.1:7447", "tls/10.42.0.1:7448"]\n'
                        f'[router.tls]\nca = "{cert_dir}/ca.pem"\ncert = "{cert_dir}/ground.pem"\n'
                        f'key = "{cert_dir}/ground.key"\n[router.access]\nenabled = true\n')
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "router", "--config", str(cfg_path),
                        "--print-config"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "router.json5"
    out.write_text(r.stdout)
    c = zenoh.Config.from_file(str(out))
    acl = get(c, "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:7447", "tls/10.42.0.1:7448"]
    # the receive threads are not Zenoh configuration: the header says what zenohd needs
    assert "// run it with ZENOH_RUNTIME='(rx: (worker_threads: 6))' in the environment" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "router", "--print-config",
                          "--set", 'router.listen=["tls/127.0.0.1:7448"]'],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "[router.tls]" in bad.stderr


def test_shipped_deployment_host_configs_generate_router_configs(tmp_path, cert_dir):
    """onboard.toml / ground.toml (TLS + access on) once the certificates are in place."""
    for name in ("onboard", "ground"):
        over = [f'router.tls.{k}="{cert_dir}/{f}"' for k, f in
                (("ca", "ca.pem"), ("cert", f"{name}.pem"), ("key", f"{name}.key"))]
        cfg = zconfig.load(REPO / f"deploy/hosts/{name}.toml", over)
        c = rc.zenoh_router_config(cfg)
        assert get(c, "access_control")["enabled"] is True
        assert get(c, "transport/link/tls")["enable_mtls"] is True


# ----------------------------------------------------------------------------- denial log

ZID = "de7b6c003af471f4ee051040d1053735"
SUBJ = "Interface(wlan0)+CertCommonName(onboard)+Transport(Tls)"


def line(verdict: str, action: str, key: str, zid: str = ZID) -> str:
    return (f"\x1b[2m2026-12-12T22:06:55.451279Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-0 ThreadId(09) "
            f"zenoh::net::routing::interceptor::access_control: {zid} on {SUBJ}+{zid} is {verdict} "
            f"to {action} (ingress) on {key}\n")


def test_parse_decision_reads_zenoh_acl_trace_lines():
    d = rc.parse_decision(line("unauthorized", "Put", K.goal))
    assert d == rc.Decision(ZID, SUBJ, "Put", "ingress", K.goal, False)
    assert rc.parse_decision(line("authorized", "Declare/Undeclare Queryable", K.fc_command)).allowed
    assert rc.parse_decision(line("unauthorized", "Put", "zenav/uav1/health")) is None   # a prefix
    assert rc.parse_decision("2026 WARN something else\n") is None


def test_denial_log_reports_denials_once_per_interval_and_ignores_allowed_and_bursts(caplog):
    log = logging.getLogger("test.denials")
    dl = rc.DenialLog(log, interval_s=5.0, settle_s=0.2)
    with caplog.at_level(logging.WARNING, logger="test.denials"):
        # allowed: an unauthorized evaluation (deny rules) followed by an authorized one
        dl.feed(line("unauthorized", "Put", K.fc_state), 0.0)
        dl.feed(line("authorized", "Put", K.fc_state), 0.001)
        # a key-expression mapping burst: every action evaluated at once, not a message
        for a in ("Query", "Reply", "Declare/Undeclare Queryable", "Delete"):
            dl.feed(line("unauthorized", a, K.scan), 0.002)
        # a real denial, twice evaluated, repeated
        for t in (0.01, 0.011, 1.0, 1.001, 2.0):
            dl.feed(line("unauthorized", "Put", K.goal), t)
        dl.flush(4.0, force=True)
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and "access denied" in msgs[0] and K.goal in msgs[0] and SUBJ in msgs[0]
    assert dl.denied == {(SUBJ, "Put", "ingress", K.goal): 3}
