"""Serial and TCP transports: the bridge opens a real pty (through pyserial) or a real TCP
socket; a relay thread carries the bytes to and from the emulated autopilot's UDP port.
Dropping the transport is detected; a TCP server that comes back is reconnected."""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable, Iterator

import pytest

from zenav.services.fc_bridge.bridge import BridgeConfig, FcBridge
from zenav.services.fc_bridge.simlink import emulated_autopilot
from zenav.services.fc_bridge.url import parse
from zenav.testing import free_port, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]


class Relay:
    """Copies bytes between a stream endpoint (pty master / TCP connection) and the emulator."""

    def __init__(self, udp_port: int, ap_addr: Callable[[], tuple[str, int]]):
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", udp_port))
        self.ap_addr = ap_addr
        self.stop = threading.Event()
        self.read: Callable[[], bytes] | None = None
        self.write: Callable[[bytes], None] | None = None
        self.fd: int | None = None
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def attach(self, fd: int | None, read: Callable[[], bytes] | None, write: Callable[[bytes], None] | None) -> None:
        self.fd, self.read, self.write = fd, read, write

    def _loop(self) -> None:
        while not self.stop.is_set():
            fds = [self.udp] + ([self.fd] if self.fd is not None else [])
            try:
                ready = select.select(fds, [], [], 0.05)[0]
            except (OSError, ValueError):
                time.sleep(0.02)
                continue
            for r in ready:
                try:
                    if r is self.udp:
                        data = self.udp.recv(65535)
                        if self.write is not None:
                            self.write(data)
                    elif self.read is not None:
                        data = self.read()
                        if data:
                            self.udp.sendto(data, self.ap_addr())
                except OSError:
                    self.attach(None, None, None)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.udp.close()


@contextlib.contextmanager
def relayed_autopilot() -> Iterator[tuple[Relay, object]]:
    port = free_port(socket.SOCK_DGRAM)
    with emulated_autopilot(port, ekf_ready_s=0.5, time_scale=2.0) as runner:
        relay = Relay(port, lambda: runner.autopilot.address)
        try:
            yield relay, runner
        finally:
            relay.close()


@contextlib.contextmanager
def bridge(url: str) -> Iterator[FcBridge]:
    b = FcBridge(BridgeConfig(url=parse(url), reopen_after_s=3.0)).start()
    try:
        yield b
    finally:
        b.stop()


def test_serial_pty_link_and_device_loss() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    try:
        with relayed_autopilot() as (relay, _runner):
            relay.attach(master, lambda: os.read(master, 4096), lambda d: os.write(master, d))
            with bridge(f"serial:{name}:921600") as b:
                assert wait_for(lambda: b.vehicle_state()["fc_link"] == "up", 10.0)
                r = b.command("arm")
                assert r.success, r.reason
                relay.attach(None, None, None)
                os.close(master)                                   # the device goes away
                master = -1
                assert wait_for(lambda: b.vehicle_state()["fc_link"] == "lost", 4.0)
                assert wait_for(lambda: b.health().get("link.dropped", 0) + b.health().get("link.open_failed", 0)
                                + b.health().get("link.reopened_silent", 0) >= 1, 6.0)
                assert b.vehicle_state()["armed"] is True            # last known state, flagged by fc_link
    finally:
        for fd in (master, slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)


def test_tcp_link_reconnects_after_the_connection_drops() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(10.0)
    tcp_port = server.getsockname()[1]
    conns: list[socket.socket] = []
    try:
        with relayed_autopilot() as (relay, _runner):
            def accept() -> socket.socket:
                c, _ = server.accept()
                conns.append(c)
                relay.attach(c.fileno(), lambda: c.recv(4096), c.sendall)
                return c

            with bridge(f"tcp:127.0.0.1:{tcp_port}") as b:
                first = accept()
                assert wait_for(lambda: b.vehicle_state()["fc_link"] == "up", 10.0)
                relay.attach(None, None, None)
                first.shutdown(socket.SHUT_RDWR)
                first.close()                                       # the autopilot side hangs up
                assert wait_for(lambda: b.vehicle_state()["fc_link"] == "lost", 4.0)
                accept()                                            # the bridge dials again
                assert wait_for(lambda: b.vehicle_state()["fc_link"] == "up", 10.0)
                assert b.health()["link.opened"] >= 2
                r = b.command("arm")
                assert r.success, r.reason
    finally:
        for c in conns:
            with contextlib.suppress(OSError):
                c.close()
        server.close()
