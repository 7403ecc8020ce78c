"""Flight-controller connection URLs.

==============================  =============================================
``serial:/dev/ttyACM0:921600``  serial / USB port and baud rate
``/dev/ttyACM0,921600``         the same, MAVProxy/pymavlink style
``/dev/ttyACM0``                serial, default baud (115200; ignored by USB CDC)
``udpin:127.0.0.1:14550``       listen for the autopilot (SITL ``udpclient``, telemetry radios)
``udpout:192.168.1.10:14555``   send to an autopilot / companion router that listens
``tcp:127.0.0.1:5760``          connect to a TCP server (SITL's default port)
``tcpin:0.0.0.0:5760``          accept one TCP client
==============================  =============================================
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

DEFAULT_BAUD = 115200
_HOST_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


class UrlError(ValueError):
    pass


@dataclass(frozen=True)
class FcUrl:
    kind: str                 # "serial", "udpin", "udpout", "tcp", "tcpin"
    address: str              # device path or host
    port: int = 0             # UDP/TCP port
    baud: int = DEFAULT_BAUD  # serial only

    @property
    def pymavlink_device(self) -> str:
        """The device string for ``mavutil.mavlink_connection``."""
        if self.kind == "serial":
            return self.address
        return f"{self.kind}:{self.address}:{self.port}"

    @property
    def is_serial(self) -> bool:
        return self.kind == "serial"

    def __str__(self) -> str:
        return f"serial:{self.address}:{self.baud}" if self.is_serial else self.pymavlink_device


def _baud(text: str, url: str) -> int:
    try:
        b = int(text)
    except ValueError:
        raise UrlError(f"{url!r}: baud rate {text!r} is not an integer") from None
    if not 50 <= b <= 12_000_000:
        raise UrlError(f"{url!r}: baud rate {b} out of range")
    return b


def _host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise UrlError(f"{url!r}: expected HOST:PORT")
    if not _HOST_RE.match(host):
        raise UrlError(f"{url!r}: bad host {host!r}")
    if re.fullmatch(r"[0-9.]+", host):          # dotted numbers: an IPv4 address, or nothing
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise UrlError(f"{url!r}: {host!r} is not an IPv4 address") from None
    try:
        p = int(port)
    except ValueError:
        raise UrlError(f"{url!r}: port {port!r} is not an integer") from None
    if not 0 <= p <= 65535:
        raise UrlError(f"{url!r}: port {p} out of range")
    return host, p


def parse(url: str) -> FcUrl:
    """Parse a connection URL (see the module doc); raises :class:`UrlError` with the reason."""
    if not isinstance(url, str) or not url.strip():
        raise UrlError("empty flight-controller URL")
    u = url.strip()
    for kind in ("udpin", "udpout", "tcpin", "tcp"):
        if u.startswith(kind + ":"):
            host, port = _host_port(u[len(kind) + 1:], u)
            if kind in ("udpout", "tcp") and port == 0:
                raise UrlError(f"{u!r}: {kind} needs a port to connect to")
            return FcUrl(kind, host, port)
    if u.startswith("udp:"):
        raise UrlError(f"{u!r}: say udpin: (listen) or udpout: (send) instead of udp:")
    if u.startswith("serial:"):
        rest = u[len("serial:"):]
        dev, sep, baud = rest.rpartition(":")
        if not sep:
            dev, baud = rest, str(DEFAULT_BAUD)
        if not dev.startswith("/") and not dev.upper().startswith("COM"):
            raise UrlError(f"{u!r}: serial device must be a path like /dev/ttyACM0")
        return FcUrl("serial", dev, 0, _baud(baud, u))
    if u.startswith("/") or u.upper().startswith("COM"):
        dev, sep, baud = u.partition(",")
        return FcUrl("serial", dev, 0, _baud(baud, u) if sep else DEFAULT_BAUD)
    raise UrlError(f"{u!r}: not a known URL (serial:DEV:BAUD, DEV,BAUD, udpin:, udpout:, tcp:, tcpin:)")
