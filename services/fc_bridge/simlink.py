"""The sim's emulated autopilot as a flight controller for fc_bridge tests and benchmarks.

It is the real emulator (pybullet physics + MAVLink over UDP), started in this process and
sending to ``udpin:127.0.0.1:<port>`` like ArduCopter SITL's ``--serial0 udpclient:...``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from zenav.sim.autopilot import AutopilotConfig, Personality
from zenav.sim.runner import RunnerConfig, SimRunner, make_runner


@contextlib.contextmanager
def emulated_autopilot(port: int, personality: str = "arducopter", *, signing_key: bytes | None = None,
                       ekf_ready_s: float = 1.0, rc_fallback_s: float | None = None,
                       scenario: str = "paper-room", time_scale: float = 1.0) -> Iterator[SimRunner]:
    """Run the emulator (real time by default) until the block ends; always closed."""
    cfg = AutopilotConfig(personality=Personality(personality), target=("127.0.0.1", port),
                          signing_key=signing_key, ekf_ready_s=ekf_ready_s, rc_fallback_s=rc_fallback_s)
    runner = make_runner(scenario, 0, autopilot=cfg, runner=RunnerConfig(time_scale=time_scale))
    try:
        runner.start()
        yield runner
    finally:
        runner.close()
