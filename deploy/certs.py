"""`zenav certs`: a certificate authority and the two host certificates for the TLS link.

    zenav certs --out /etc/zenav/certs --days 825 \\
        --onboard 10.42.0.2,nuc.local --ground 10.42.0.1,laptop.local

writes ``ca.pem`` / ``ca.key`` (the CA, keep ``ca.key`` off the vehicle), ``onboard.pem`` /
``onboard.key`` and ``ground.pem`` / ``ground.key``.  Each host certificate has

- subject common name = the host's identity (``onboard``, ``ground``): the Zenoh access-control
  rules (deploy/routercfg.py) match it with ``cert_common_names``;
- subject alternative names: the host name itself plus the IP addresses and DNS names given on
  the command line.  The onboard router dials the ground router by address and checks that the
  address is in the ground certificate's SAN (``verify_name_on_connect``), so give the ground
  laptop's link IP (Wi-Fi / radio) to ``--ground``;
- extended key usage serverAuth *and* clientAuth: each router is a TLS server for one side and
  a client for the other (mutual TLS).

Keys are ECDSA P-256, written with mode 0600; certificates 0644.  An existing CA in ``--out`` is
reused (so a host can be re-issued without re-deploying the other); existing host files are not
overwritten without ``--force``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

try:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
except ImportError:            # the rest of the zenav CLI must keep working without it
    x509 = None  # type: ignore[assignment]

DEFAULT_DAYS = 825           # the longest validity common TLS stacks accept for leaf certificates
CA_DAYS_FACTOR = 4           # the CA outlives the host certificates it signs
ORG = "zenav"
CA_NAME = "zenav link CA"


class CertError(RuntimeError):
    pass


@dataclass(frozen=True)
class Issued:
    """Paths written for one identity."""
    name: str
    cert: Path
    key: Path


# ----------------------------------------------------------------------------- primitives

def new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORG),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def parse_sans(items: Sequence[str]) -> list[x509.GeneralName]:
    """``["10.0.0.1", "nuc.local"]`` -> IP and DNS subject alternative names (deduplicated)."""
    out: list[x509.GeneralName] = []
    for raw in items:
        item = raw.strip()
        if not item:
            continue
        try:
            gn: x509.GeneralName = x509.IPAddress(ipaddress.ip_address(item))
        except ValueError:
            if any(c.isspace() for c in item) or "/" in item:
                raise CertError(f"{item!r} is neither an IP address nor a DNS name") from None
            gn = x509.DNSName(item)
        if gn not in out:
            out.append(gn)
    return out


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    if days < 1:
        raise CertError(f"--days {days}: a certificate must be valid for at least one day")
    now = dt.datetime.now(dt.UTC)
    return now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)   # 5 min of clock skew


def make_ca(days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = new_key()
    start, end = _validity(days)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (x509.CertificateBuilder()
            .subject_name(_name(CA_NAME)).issuer_name(_name(CA_NAME))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(ski, critical=False)
            .sign(key, hashes.SHA256()))
    return cert, key


def make_host(cn: str, sans: Sequence[str], ca_cert: x509.Certificate,
              ca_key: ec.EllipticCurvePrivateKey, days: int
              ) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A leaf certificate for one host: CN = identity, SAN = identity + addresses, server+client."""
    key = new_key()
    start, end = _validity(days)
    end = min(end, ca_cert.not_valid_after_utc)
    names = parse_sans([cn, *sans])
    cert = (x509.CertificateBuilder()
            .subject_name(_name(cn)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False,
                                         key_agreement=True, content_commitment=False,
                                         data_encipherment=False, key_cert_sign=False, crl_sign=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    return cert, key


# ----------------------------------------------------------------------------- files

def _write(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with ``mode`` from the start (a key is never world-readable, not even
    for an instant), replacing an existing file."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.write(fd, data)
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    _write(path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                   serialization.NoEncryption()), 0o600)


def write_cert(path: Path, cert: x509.Certificate) -> None:
    _write(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def load_ca(out: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey] | None:
    cert_p, key_p = out / "ca.pem", out / "ca.key"
    if not cert_p.exists() and not key_p.exists():
        return None
    if not (cert_p.exists() and key_p.exists()):
        raise CertError(f"{out} holds only one of ca.pem / ca.key: restore the other or remove both")
    cert = x509.load_pem_x509_certificate(cert_p.read_bytes())
    key = serialization.load_pem_private_key(key_p.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey) or \
            key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise CertError(f"{key_p} does not belong to {cert_p}")
    if cert.not_valid_after_utc <= dt.datetime.now(dt.UTC):
        raise CertError(f"{cert_p} has expired: move the folder away and issue a new CA")
    return cert, key


def issue(out: Path, hosts: dict[str, Sequence[str]], days: int = DEFAULT_DAYS,
          force: bool = False) -> list[Issued]:
    """Create (or reuse) the CA in ``out`` and a certificate per ``hosts`` entry (name -> SANs)."""
    if x509 is None:
        raise CertError("zenav certs needs the cryptography package: pip install cryptography")
    for name in hosts:
        if not name or any(c.isspace() or c in "/\\" for c in name):
            raise CertError(f"host name {name!r}: use a plain name such as onboard or ground")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    existing = [n for n in hosts if (out / f"{n}.pem").exists() or (out / f"{n}.key").exists()]
    if existing and not force:
        raise CertError(f"{out} already holds certificates for {', '.join(existing)} "
                        f"(use --force to replace them)")
    ca = load_ca(out)
    if ca is None:
        ca = make_ca(days * CA_DAYS_FACTOR)
        write_key(out / "ca.key", ca[1])
        write_cert(out / "ca.pem", ca[0])
    done: list[Issued] = []
    for name, sans in hosts.items():
        cert, key = make_host(name, sans, ca[0], ca[1], days)
        issued = Issued(name, out / f"{name}.pem", out / f"{name}.key")
        write_key(issued.key, key)
        write_cert(issued.cert, cert)
        done.append(issued)
    return done


def describe(path: Path) -> str:
    """One line about a certificate: CN, SANs, validity."""
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        names = [str(v) for v in san.get_values_for_type(x509.DNSName)] + \
                [str(v) for v in san.get_values_for_type(x509.IPAddress)]
    except x509.ExtensionNotFound:
        names = []
    return (f"{path.name}: CN={cn} SAN={','.join(names) or '-'} "
            f"valid until {cert.not_valid_after_utc:%Y-%m-%d}")


# ----------------------------------------------------------------------------- CLI

def _split(values: Sequence[str] | None) -> list[str]:
    return [x for v in (values or []) for x in v.split(",") if x.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="certs", help="folder for the PEM files (default ./certs)")
    p.add_argument("--days", type=int, default=DEFAULT_DAYS,
                   help=f"validity of the host certificates in days (default {DEFAULT_DAYS})")
    p.add_argument("--onboard", action="append", metavar="ADDR[,ADDR]",
                   help="IP addresses / DNS names of the onboard computer (repeatable)")
    p.add_argument("--ground", action="append", metavar="ADDR[,ADDR]",
                   help="IP addresses / DNS names of the ground laptop (its link IP!)")
    p.add_argument("--host", action="append", default=[], metavar="NAME=ADDR[,ADDR]",
                   help="another identity, e.g. a second ground station (repeatable)")
    p.add_argument("--only", action="append", choices=None, metavar="NAME",
                   help="issue only these identities (e.g. re-issue onboard)")
    p.add_argument("--force", action="store_true", help="replace existing host certificates")


def run(args: argparse.Namespace) -> int:
    hosts: dict[str, list[str]] = {"onboard": _split(args.onboard), "ground": _split(args.ground)}
    for item in args.host:
        name, _, addrs = item.partition("=")
        hosts[name.strip()] = _split([addrs])
    if args.only:
        unknown = set(args.only) - set(hosts)
        if unknown:
            print(f"zenav certs: --only {', '.join(sorted(unknown))}: not an identity "
                  f"({', '.join(hosts)})", file=sys.stderr)
            return 2
        hosts = {n: v for n, v in hosts.items() if n in args.only}
    try:
        done = issue(Path(args.out), hosts, args.days, args.force)
    except CertError as exc:
        print(f"zenav certs: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print(describe(out / "ca.pem") + "  (keep ca.key off the vehicle)")
    for d in done:
        print(describe(d.cert) + f"  key {d.key.name} (0600)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="zenav certs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
