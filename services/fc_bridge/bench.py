"""``zenav bench fc_bridge``: the bridge's timing on the wire against the emulated autopilot.

A tap between the bridge and the sim's emulated ArduCopter (its own process, real UDP) timestamps
every SET_POSITION_TARGET_LOCAL_NED the bridge sends.  Each run flies one sortie: arm,
takeoff to 2 m, ``--expiries`` rounds of "stream 1 m/s velocity setpoints with a 0.3 s TTL
for 1 s, then stop", land.  Reported (medians over ``--runs`` runs of each run's value):

* stream period median / p99 / max gap (ms) at the default ``rate_hz``;
* brake latency: from a setpoint's TTL expiry to the first zero-velocity target on the wire (ms);
* command latency: arm, takeoff to 2 m, land (until the autopilot shows LAND), in seconds.

    zenav bench fc_bridge [--runs 3] [--expiries 5] [--json OUT] [--plot PNG] [--quiet]

JSON output (:func:`zenav.benchmark.write_json`'s envelope): ``medians`` and each run's values (``runs``).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from zenav import benchmark
from zenav.services.fc_bridge.bridge import BridgeConfig, FcBridge
from zenav.services.fc_bridge.settings import FcBridgeSettings
from zenav.services.fc_bridge.url import parse

REPO = Path(__file__).resolve().parents[2]
RATE_HZ = FcBridgeSettings.rate_hz      # the bridge's setpoint stream, as configured by default


class Tap:
    """UDP relay bridge <-> emulator that timestamps the bridge's position targets."""

    def __init__(self, emulator_side_port: int) -> None:
        self.to_bridge = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)    # the emulator sends here
        self.to_bridge.bind(("127.0.0.1", emulator_side_port))
        self.bridge_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the bridge sends here
        self.bridge_side.bind(("127.0.0.1", 0))
        self.emulator: tuple[str, int] | None = None
        self.bridge: tuple[str, int] | None = None
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.targets: list[tuple[float, tuple[float, float, float]]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    @property
    def port(self) -> int:
        return self.bridge_side.getsockname()[1]

    def _loop(self) -> None:
        while not self.stop.is_set():
            for s in select.select([self.to_bridge, self.bridge_side], [], [], 0.05)[0]:
                data, addr = s.recvfrom(65535)
                now = time.monotonic()
                if s is self.to_bridge:
                    self.emulator = addr
                    if self.bridge is not None:
                        self.bridge_side.sendto(data, self.bridge)
                else:
                    self.bridge = addr
                    for m in self.parser.parse_buffer(data) or []:
                        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                            self.targets.append((now, (m.vx, m.vy, m.vz)))
                    if self.emulator is not None:
                        self.to_bridge.sendto(data, self.emulator)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.to_bridge.close()
        self.bridge_side.close()


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def emulator_process(port: int) -> Iterator[subprocess.Popen]:
    """The emulated ArduCopter in its own process (as in deployment: no shared GIL)."""
    p = subprocess.Popen([sys.executable, "-m", "zenav.sim.runner", "--scenario", "paper-room", "--no-rplidar",
                          "--ekf-ready", "0.5", "--mavlink-target", f"127.0.0.1:{port}", "--log-level", "WARNING"],
                         cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        yield p
    finally:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def one_run(expiries: int, ttl: float = 0.3) -> dict[str, Any]:
    port = _free_udp()
    tap = Tap(port)
    try:
        with emulator_process(port):
            b = FcBridge(BridgeConfig(url=parse(f"udpout:127.0.0.1:{tap.port}"))).start()
            try:
                deadline = time.monotonic() + 10
                while b.vehicle_state()["fc_link"] != "up" and time.monotonic() < deadline:
                    time.sleep(0.02)
                t = time.monotonic()
                ok = b.command("arm").success
                t_arm = time.monotonic() - t
                t = time.monotonic()
                ok &= b.command("takeoff", altitude=2.0).success
                t_takeoff = time.monotonic() - t
                if not ok:
                    raise RuntimeError("arm/takeoff failed: see the log")
                brakes, stream_start = [], time.monotonic()
                for _ in range(expiries):
                    end = time.monotonic() + 1.0
                    while time.monotonic() < end:
                        b.offer_setpoint((1.0, 0.0, 0.0), 0.0, ttl)
                        last = time.monotonic()
                        time.sleep(0.1)
                    expiry = last + ttl
                    time.sleep(ttl + 0.4)
                    zero = [ts for ts, v in tap.targets if ts > expiry - 0.2 and np.allclose(v, 0.0)]
                    if zero:
                        brakes.append(max(0.0, zero[0] - expiry))
                stream_end = time.monotonic()
                t = time.monotonic()
                b.command("land")
                t_land = time.monotonic() - t
            finally:
                b.stop()
    finally:
        tap.close()
    stamps = np.array([ts for ts, _ in tap.targets if stream_start <= ts <= stream_end])
    gaps = np.diff(stamps) * 1000.0
    return {"period_median_ms": benchmark.median(gaps), "period_p99_ms": benchmark.percentile(gaps, 99),
            "max_gap_ms": float(gaps.max()),
            "brake_latency_ms": benchmark.median(brakes) * 1000.0 if brakes else float("nan"),
            "arm_s": t_arm, "takeoff_2m_s": t_takeoff, "land_s": t_land, "gaps_ms": gaps.tolist()}


def main(argv: list[str] | None = None) -> int:
    p = benchmark.parser("fc_bridge", __doc__, runs=3, json="write the medians (and each run) as JSON here",
                         plot="histogram of stream periods (PNG)")
    p.add_argument("--expiries", type=int, default=5)
    a = p.parse_args(argv)
    if a.expiries < 1:
        p.error("--expiries must be >= 1")
    runs = benchmark.repeat(lambda _i: one_run(a.expiries), a.runs, "sorties", unit="sortie", progress=not a.quiet)
    keys = ["period_median_ms", "period_p99_ms", "max_gap_ms", "brake_latency_ms", "arm_s", "takeoff_2m_s", "land_s"]
    # a quantity no run measured (no brake seen) prints and is written as nan
    med = {k: math.nan if v is None else v for k, v in benchmark.medians(runs, keys).items()}
    print(f"fc_bridge on the wire (emulated ArduCopter, real UDP), medians of {a.runs} runs:")
    print(f"  setpoint stream period   {med['period_median_ms']:7.1f} ms (p99 {med['period_p99_ms']:.1f} ms, "
          f"max gap {med['max_gap_ms']:.1f} ms; {RATE_HZ:g} Hz = {1000.0 / RATE_HZ:g} ms)")
    print(f"  TTL expiry -> brake      {med['brake_latency_ms']:7.1f} ms (on the wire; requirement < 300 ms)")
    print(f"  arm                      {med['arm_s']:7.2f} s (incl. GUIDED, ACK and the armed bit in a 1 Hz heartbeat)")
    print(f"  takeoff to 2 m           {med['takeoff_2m_s']:7.2f} s")
    print(f"  land (mode LAND)         {med['land_s']:7.2f} s")
    if a.json:
        benchmark.write_json(a.json, "fc_bridge", a, {"medians": med, "runs": [{k: r[k] for k in keys} for r in runs]})
    if a.plot:
        benchmark.plot_histogram(a.plot, {"stream": np.concatenate([r["gaps_ms"] for r in runs])},
                                 xlabel="interval between SET_POSITION_TARGET_LOCAL_NED (ms)",
                                 title=f"fc_bridge setpoint stream at {RATE_HZ:g} Hz", target=1000.0 / RATE_HZ,
                                 figsize=(6, 3.5))
    return 0


if __name__ == "__main__":
    sys.exit(main())
