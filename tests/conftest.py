"""Fixtures shared by the whole suite: real routers, real zenav processes, bus clients.

Everything a test starts is stopped in teardown, by PID (the process group), even when the
test fails.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from zenav.testing import Procs, free_port


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.stop_all()


@pytest.fixture
def router_port(procs: Procs) -> int:
    port = free_port()
    procs.router(port)
    return port


@pytest.fixture
def bus_factory() -> Iterator[Callable[..., object]]:
    from zenav.bus import Bus, BusConfig
    made: list[Bus] = []

    def make(port: int, **kw: object) -> Bus:
        b = Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_ms=5000, **kw))
        made.append(b)
        return b

    try:
        yield make
    finally:
        for b in made:
            b.close()
