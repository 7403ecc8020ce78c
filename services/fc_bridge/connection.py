"""The MAVLink transport on pymavlink: open by URL, MAVLink 2 (optionally signed), thread-safe
sends, non-blocking receive with counted garbage, and a clear error when the link breaks.

The caller (:class:`zenav.services.fc_bridge.bridge.FcBridge`) owns the reconnect policy: on
:class:`LinkError` it closes and reopens with back-off.
"""

from __future__ import annotations

import collections
import logging
import select
import threading
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from zenav.services.fc_bridge.settings import BridgeSettings
from zenav.services.fc_bridge.signing import SigningClock
from zenav.services.fc_bridge.url import FcUrl

log = logging.getLogger("fc_bridge.connection")

MSG_ID_RADIO_STATUS = 109
MAX_MSGS_PER_POLL = 2000


def _signed_frame(m: Any) -> bool:
    """The frame carried a signature (whether or not this side could check it)."""
    header = getattr(m, "_header", None)
    return bool(getattr(header, "incompat_flags", 0) & mavlink2.MAVLINK_IFLAG_SIGNED)


class LinkError(ConnectionError):
    """The transport is gone (device unplugged, TCP closed, socket error)."""


class FcConnection:
    """One open MAVLink link to the autopilot."""

    def __init__(self, url: FcUrl, *, source_system: int = BridgeSettings.source_system,
                 source_component: int = BridgeSettings.source_component,
                 signing_key: bytes | None = None, signing_clock: SigningClock | None = None,
                 link_id: int = BridgeSettings.signing_link_id, udp_client_timeout_s: float = 3.0):
        self.url = url
        self.source_system, self.source_component = source_system, source_component
        self.key = signing_key
        self.clock = signing_clock or (SigningClock() if signing_key else None)
        self.link_id = link_id
        self.counters: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()
        self._rx_bytes = 0
        try:
            self.conn = mavutil.mavlink_connection(
                url.pymavlink_device, baud=url.baud, source_system=source_system,
                source_component=source_component, autoreconnect=False, udp_timeout=udp_client_timeout_s,
                retries=0, robust_parsing=True)
        except Exception as exc:  # serial.SerialException, OSError, socket errors ...
            raise LinkError(f"cannot open {url}: {exc}") from None
        self._install_parser()
        self._count_bytes()

    # ------------------------------------------------------------------ setup
    def _install_parser(self) -> None:
        """MAVLink 2 from the first byte (pymavlink would otherwise start in MAVLink 1 and swap
        parsers on the first v2 frame, forgetting the signing state)."""
        mav = mavlink2.MAVLink(self.conn, srcSystem=self.source_system, srcComponent=self.source_component)
        mav.robust_parsing = True
        self.conn.mav = mav
        self.conn.first_byte = False
        if self.key is not None:
            s = mav.signing
            s.secret_key = self.key
            s.sign_outgoing = True
            s.link_id = self.link_id
            s.timestamp = self.clock.initial() if self.clock else 0
            # SiK radios inject unsigned RADIO_STATUS; everything else must be signed
            s.allow_unsigned_callback = lambda _mav, msg_id: msg_id == MSG_ID_RADIO_STATUS

    def _count_bytes(self) -> None:
        orig = self.conn.recv

        def recv(n: int | None = None) -> Any:
            data = orig(n)
            self._rx_bytes += len(data or b"")
            return data
        self.conn.recv = recv  # type: ignore[method-assign]

    @property
    def mav(self) -> Any:
        return self.conn.mav

    @property
    def signing(self) -> bool:
        return self.key is not None

    # ------------------------------------------------------------------ send
    def send(self, name: str, *args: Any) -> None:
        """``send("heartbeat", ...)`` -> ``mav.heartbeat_send(...)``, serialised across threads."""
        with self._lock:
            if self.clock is not None:
                self.mav.signing.timestamp = self.clock.next_base(self.mav.signing.timestamp)
            try:
                getattr(self.mav, f"{name}_send")(*args)
            except (OSError, ValueError) as exc:
                self.counters["tx_error"] += 1
                raise LinkError(f"send {name} failed: {exc}") from None
            except Exception as exc:  # pymavlink raises struct.error for out-of-range fields
                self.counters["tx_error"] += 1
                raise ValueError(f"cannot encode {name}: {exc}") from None
        self.counters["tx"] += 1

    # ------------------------------------------------------------------ receive
    def _fd(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        if fd is None and hasattr(self.conn, "port") and hasattr(self.conn.port, "fileno"):
            try:
                fd = self.conn.port.fileno()
            except Exception:
                fd = None
        return fd

    def poll(self, timeout_s: float) -> list[Any]:
        """Wait up to ``timeout_s`` for data and return every complete valid message.
        Garbage is counted (``rx_bad``, ``rx_bad_signature``), never raised."""
        fd = self._fd()
        readable = True
        if fd is not None:
            try:
                readable = bool(select.select([fd], [], [], timeout_s)[0])
            except (OSError, ValueError) as exc:
                raise LinkError(f"link {self.url} closed: {exc}") from None
        if not readable:
            return []
        self._rx_bytes = 0
        out: list[Any] = []
        try:
            for _ in range(MAX_MSGS_PER_POLL):
                m = self.conn.recv_msg()
                if m is None:
                    break
                if m.get_type() == "BAD_DATA":
                    reason = str(getattr(m, "reason", ""))
                    self.counters["rx_bad_signature" if "signature" in reason.lower() else "rx_bad"] += 1
                    continue
                if self.key is None and _signed_frame(m):
                    self.counters["rx_signed_without_key"] += 1
                out.append(m)
        except Exception as exc:  # noqa: BLE001 - serial.SerialException, socket errors, parser bugs
            if isinstance(exc, (OSError,)) or type(exc).__name__ == "SerialException":
                raise LinkError(f"link {self.url} failed: {exc}") from None
            self.counters["rx_parser_error"] += 1
            log.warning("MAVLink parser error (counted): %r", exc)
            return out
        if fd is not None and self._rx_bytes == 0 and not out and self.url.kind in ("tcp", "tcpin", "serial"):
            raise LinkError(f"link {self.url} closed by the other end")
        self.counters["rx"] += len(out)
        return out

    def close(self) -> None:
        with self._lock:
            try:
                self.conn.close()
            except Exception:  # noqa: BLE001 - closing regardless
                pass
