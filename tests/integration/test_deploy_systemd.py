"""The systemd units: what they start, restart policy, hardening, and systemd's own verdict."""

from __future__ import annotations

import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from zenav.deploy.cli import build_parser
from zenav.deploy.supervisor import load_profile
from zenav.testing import REPO

UNITS = REPO / "deploy/systemd"
HARDENING = ("NoNewPrivileges=yes", "ProtectSystem=strict", "ProtectHome=yes", "PrivateTmp=yes",
             "CapabilityBoundingSet=", "RestrictNamespaces=yes", "ProtectKernelModules=yes",
             "SystemCallFilter=@system-service", "UMask=0077")


def unit(host: str) -> dict[str, list[str]]:
    """``key -> [values]`` of a unit file (repeated keys kept, sections flattened)."""
    out: dict[str, list[str]] = {}
    for line in (UNITS / f"zenav-{host}.service").read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            out.setdefault(k, []).append(v)
    return out


@pytest.mark.parametrize("host", ["onboard", "ground"])
def test_unit_starts_the_host_profile_with_its_config_and_restarts_on_failure(host):
    u = unit(host)
    argv = shlex.split(u["ExecStart"][0])
    assert Path(argv[0]).name == "zenav"
    assert argv[1:5] == ["up", host, "--config", f"/etc/zenav/{host}.toml"]
    args = build_parser().parse_args(argv[1:])            # the CLI accepts exactly this line
    # no --log-dir: the services' output goes to the journal through the supervisor, rotated
    assert args.profile == host and args.log_dir is None
    assert load_profile(host).children                      # the profile exists and loads
    assert (REPO / f"deploy/hosts/{host}.toml").exists()    # the config to copy to /etc/zenav
    assert u["Restart"] == ["on-failure"] and u["StartLimitIntervalSec"] == ["0"]
    assert u["User"] == ["zenav"] and u["KillMode"] == ["mixed"]
    text = (UNITS / f"zenav-{host}.service").read_text()
    for h in HARDENING:
        assert f"\n{h}\n" in text, h


def test_only_the_onboard_unit_reaches_serial_devices():
    onboard, ground = unit("onboard"), unit("ground")
    assert onboard["DevicePolicy"] == ["closed"] and "dialout" in onboard["SupplementaryGroups"][0]
    assert {"char-ttyUSB rw", "char-ttyACM rw"} <= set(onboard["DeviceAllow"])
    assert ground["PrivateDevices"] == ["yes"] and "DeviceAllow" not in ground


# Directives the units may use (systemd.unit(5), systemd.service(5), systemd.exec(5),
# systemd.resource-control(5)): the check when systemd's own tools are not installed.
KNOWN = {"Description", "Wants", "After", "StartLimitIntervalSec", "Type", "User", "Group",
         "SupplementaryGroups", "ExecStart", "Restart", "RestartSec", "KillMode", "TimeoutStopSec",
         "Environment", "WorkingDirectory", "StateDirectory", "LogsDirectory",
         "ConfigurationDirectory", "UMask", "NoNewPrivileges", "CapabilityBoundingSet",
         "AmbientCapabilities", "ProtectSystem", "ProtectHome", "PrivateTmp", "ProtectKernelTunables",
         "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups", "ProtectClock",
         "ProtectHostname", "ProtectProc", "RestrictSUIDSGID", "RestrictNamespaces",
         "RestrictRealtime", "LockPersonality", "RemoveIPC", "RestrictAddressFamilies",
         "SystemCallArchitectures", "SystemCallFilter", "SystemCallErrorNumber", "DevicePolicy",
         "DeviceAllow", "PrivateDevices", "WantedBy"}


def test_systemd_accepts_the_units(tmp_path: Path):
    """`systemd-analyze verify` on copies whose ExecStart points at this checkout's zenav; where
    systemd's tools are missing, every directive must at least be one systemd knows."""
    for host in ("onboard", "ground"):
        assert set(unit(host)) <= KNOWN, set(unit(host)) - KNOWN
    analyze = shutil.which("systemd-analyze")
    zenav = shutil.which("zenav", path=str(REPO / ".venv/bin")) or shutil.which("zenav")
    if analyze is None or zenav is None:
        return
    copies = []
    for host in ("onboard", "ground"):
        text = (UNITS / f"zenav-{host}.service").read_text()
        dst = tmp_path / f"zenav-{host}.service"
        dst.write_text(text.replace("/opt/zenav/venv/bin/zenav", zenav))
        copies.append(str(dst))
    r = subprocess.run([analyze, "verify", *copies], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "zenav" not in r.stderr, r.stderr
