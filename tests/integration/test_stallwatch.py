"""StallWatch on a real router: the router is frozen (SIGSTOP), the stream through it falls
silent, and the watch takes the router's native stacks while it is frozen, once per silence
and only while it is active."""

from __future__ import annotations

import os
import signal
import threading
import time

from zenav.deploy.stallwatch import StallWatch
from zenav.testing import free_port, wait_for

KEY = "zenav/uav1/sim/truth"


def test_a_frozen_router_is_caught_with_its_thread_stacks(procs, bus_factory, tmp_path):
    port = free_port()
    router = procs.router(port)
    src, seen = bus_factory(port), bus_factory(port)
    stop = threading.Event()

    def stream() -> None:
        while not stop.wait(0.02):
            src.session.put(KEY, b"truth")

    t = threading.Thread(target=stream, daemon=True)
    t.start()
    active = [True]
    w = StallWatch(seen, KEY, lambda: router.pid if router.poll() is None else None, tmp_path / "logs",
                   name="r", silent_s=0.5, min_samples=20, active=lambda: active[0])

    def freeze(for_s: float) -> None:
        os.kill(router.pid, signal.SIGSTOP)
        try:
            time.sleep(for_s)
        finally:
            os.kill(router.pid, signal.SIGCONT)

    try:
        assert wait_for(lambda: w._n >= 30, 10.0), "no stream through the router"
        os.kill(router.pid, signal.SIGSTOP)
        try:
            assert wait_for(lambda: w.stalls, 60.0), "the silence was not caught"
        finally:
            os.kill(router.pid, signal.SIGCONT)
        (s,) = w.stalls
        assert s["silent_s"] >= 0.5
        text = open(s["file"]).read()
        assert text.startswith(f"r pid {router.pid}: silent ")
        assert "Thread " in text and '"rx-' in text, text[:2000]       # Zenoh's RX runtime, by name
        assert isinstance(s["digest"], list)
        # the stream comes back; a silence while inactive takes nothing
        n = w._n
        assert wait_for(lambda: w._n > n + 20, 10.0)
        active[0] = False
        freeze(1.2)
        assert wait_for(lambda: w._n > n + 40, 10.0)
        assert len(w.stalls) == 1
        # active again: the next silence is a stall of its own
        active[0] = True
        freeze(1.2)
        assert wait_for(lambda: len(w.stalls) == 2, 60.0)
    finally:
        stop.set()
        t.join(timeout=2)
        w.close()
