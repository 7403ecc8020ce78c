"""`zenav certs`: CA and host certificates with the right names, usages and file modes."""

from __future__ import annotations

import ipaddress
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from zenav.deploy import certs
from zenav.testing import REPO


def load(p: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(p.read_bytes())


def cn(c: x509.Certificate) -> str:
    return c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


def mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_issue_writes_a_ca_and_both_hosts_with_names_usages_and_modes(tmp_path: Path):
    out = tmp_path / "certs"
    done = certs.issue(out, {"onboard": ["10.42.0.2", "nuc.local"], "ground": ["10.42.0.1"]}, days=30)
    assert [d.name for d in done] == ["onboard", "ground"]
    ca = load(out / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name, ip, dns in (("onboard", "10.42.0.2", "nuc.local"), ("ground", "10.42.0.1", None)):
        c = load(out / f"{name}.pem")
        c.verify_directly_issued_by(ca)
        assert cn(c) == name
        san = c.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert ipaddress.ip_address(ip) in san.get_values_for_type(x509.IPAddress)
        assert name in san.get_values_for_type(x509.DNSName)
        if dns:
            assert dns in san.get_values_for_type(x509.DNSName)
        eku = c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.SERVER_AUTH in eku and ExtendedKeyUsageOID.CLIENT_AUTH in eku
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        days = (c.not_valid_after_utc - c.not_valid_before_utc).days
        assert 29 <= days <= 30
        assert mode(out / f"{name}.key") == 0o600 and mode(out / f"{name}.pem") == 0o644
    assert mode(out / "ca.key") == 0o600 and mode(out) == 0o700


def test_the_ca_is_reused_and_hosts_are_not_overwritten_without_force(tmp_path: Path):
    out = tmp_path / "c"
    certs.issue(out, {"onboard": [], "ground": []}, days=10)
    ca_before = (out / "ca.pem").read_bytes()
    ground_before = (out / "ground.pem").read_bytes()
    with pytest.raises(certs.CertError, match="--force"):
        certs.issue(out, {"onboard": ["10.0.0.9"]}, days=10)
    certs.issue(out, {"onboard": ["10.0.0.9"]}, days=10, force=True)
    assert (out / "ca.pem").read_bytes() == ca_before            # same CA: ground stays valid
    assert (out / "ground.pem").read_bytes() == ground_before
    load(out / "onboard.pem").verify_directly_issued_by(load(out / "ca.pem"))


@pytest.mark.parametrize("hosts, days, match", [
    ({"onboard": ["not an address"]}, 10, "neither an IP"),
    ({"on/board": []}, 10, "plain name"),
    ({"onboard": []}, 0, "at least one day"),
])
def test_bad_input_is_refused_clearly(tmp_path: Path, hosts, days, match):
    with pytest.raises(certs.CertError, match=match):
        certs.issue(tmp_path / "x", hosts, days=days)


def test_a_half_present_ca_is_refused(tmp_path: Path):
    out = tmp_path / "c"
    certs.issue(out, {"onboard": []}, days=5)
    (out / "ca.key").unlink()
    with pytest.raises(certs.CertError, match="only one of"):
        certs.issue(out, {"ground": []}, days=5)


def test_zenav_certs_command(tmp_path: Path):
    out = tmp_path / "cli"
    r = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "certs", "--out", str(out), "--days", "7",
                        "--onboard", "10.1.0.2", "--ground", "10.1.0.1,laptop.local",
                        "--host", "ground2=10.1.0.3"],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "CN=ground SAN=ground,laptop.local,10.1.0.1" in r.stdout
    assert {p.name for p in out.iterdir()} == {"ca.pem", "ca.key", "onboard.pem", "onboard.key",
                                               "ground.pem", "ground.key", "ground2.pem", "ground2.key"}
    again = subprocess.run([sys.executable, "-m", "zenav.deploy.cli", "certs", "--out", str(out)],
                           cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "--force" in again.stderr
