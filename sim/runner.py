"""Real-time loop of the simulator: physics + emulated autopilot + lidar, with hooks.

:class:`SimRunner` steps the :class:`~zenav.sim.simulator.Simulator` in fixed ticks
(``control_hz``), lets the :class:`~zenav.sim.autopilot.EmulatedAutopilot` read MAVLink and send
telemetry every tick, paces itself to wall time (``time_scale`` simulation seconds per wall
second; ``inf`` runs flat out) and logs the real-time factor.  A service shell stays thin
by registering hooks:

* ``on_truth(truth)`` at ``truth_hz`` (simulation time),
* ``on_event(event)`` for every :class:`~zenav.sim.simulator.SimEvent`,
* ``on_scan(stamp, angles, ranges)`` at the lidar rate (only if registered; the RPLidar
  emulator pulls scans itself through :meth:`Simulator.lidar_scan`),

plus :meth:`SimRunner.attach_rplidar` (the pty device fed by ``Simulator.lidar_scan``) and
the thread-safe :meth:`SimRunner.request_popup`.  Hooks run on the loop thread: keep them
short.  An exception in a hook is logged and counted, never fatal.

Command line (``python -m zenav.sim.runner --scenario paper-truck --seed 0``): runs in real time
and prints where its MAVLink UDP port and RPLidar pty are.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zenav.services.fc_bridge.signing import load_key
from zenav.sim.autopilot import AutopilotConfig, EmulatedAutopilot, Personality
from zenav.sim.lidar import LidarConfig
from zenav.sim.settings import SimSettings, host_port
from zenav.sim.simulator import SimEvent, Simulator, Truth
from zenav.sim.world import load_world

log = logging.getLogger("zenav.sim.runner")

TruthHook = Callable[[Truth], None]
EventHook = Callable[[SimEvent], None]
ScanHook = Callable[[float, np.ndarray, np.ndarray], None]


@dataclass(frozen=True)
class RunnerConfig:
    """Loop rates and pacing."""

    time_scale: float = SimSettings.time_scale  # simulation seconds per wall second; math.inf: as fast as possible
    control_hz: float = 100.0  # autopilot I/O + physics chunk
    truth_hz: float = SimSettings.truth_hz
    lidar_hz: float = 10.0
    log_every_s: float = 5.0   # wall seconds between real-time-factor log lines

    def __post_init__(self) -> None:
        if not (self.time_scale > 0 and not math.isnan(self.time_scale)):
            raise ValueError(f"time_scale must be > 0, got {self.time_scale}")
        for name in ("control_hz", "truth_hz", "lidar_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= 1000):
                raise ValueError(f"{name} must be in (0, 1000], got {v}")


@dataclass
class RunStats:
    """What the loop measured: simulated, wall and busy (non-sleeping) seconds."""

    sim_time: float = 0.0
    wall_time: float = 0.0
    busy_time: float = 0.0
    ticks: int = 0
    scans: int = 0
    hook_errors: int = 0
    overruns: int = 0  # times the loop fell behind wall time by more than 0.5 s and re-based
    rtf_samples: list[float] = field(default_factory=list)

    @property
    def rtf(self) -> float:
        """Achieved real-time factor (simulated / wall seconds)."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else 0.0

    @property
    def headroom(self) -> float:
        """Simulated seconds per second of computation: how much faster than real time it could run."""
        return self.sim_time / self.busy_time if self.busy_time > 0 else 0.0


class RunLoop:
    """The bookkeeping after each physics step that every runner's loop shares: truth and
    scans at their own rates, the run's statistics, and the real-time factor in the log."""

    def __init__(self, runner: SimRunner) -> None:
        self.runner = runner
        self.sim0, self.wall0 = runner.sim.time, time.perf_counter()
        self.next_truth = self.next_scan = runner.sim.time
        self.last_wall, self.last_sim, self.last_busy = self.wall0, self.sim0, 0.0

    def after_step(self, truth: Truth, now: float, t_busy: float) -> None:
        r, cfg, stats = self.runner, self.runner.config, self.runner.stats
        if now + 1e-9 >= self.next_truth:
            self.next_truth = max(self.next_truth + 1.0 / cfg.truth_hz, now)
            r._call(r._truth_hooks, truth)
        if r._scan_hooks and now + 1e-9 >= self.next_scan:
            self.next_scan = max(self.next_scan + 1.0 / cfg.lidar_hz, now)
            angles, ranges = r.sim.lidar_scan()
            stats.scans += 1
            r._call(r._scan_hooks, now, angles, ranges)
        wall = time.perf_counter()
        stats.busy_time += wall - t_busy
        stats.ticks += 1
        stats.sim_time, stats.wall_time = now - self.sim0, wall - self.wall0
        if wall - self.last_wall >= cfg.log_every_s:
            rtf = (now - self.last_sim) / (wall - self.last_wall)
            busy = stats.busy_time - self.last_busy
            stats.rtf_samples.append(rtf)
            r._log_pace(now, rtf, (now - self.last_sim) / busy if busy > 0 else math.inf)
            self.last_wall, self.last_sim, self.last_busy = wall, now, stats.busy_time


class SimRunner:
    """Drives a simulator (and optionally an emulated autopilot) in real time."""

    def __init__(self, sim: Simulator, autopilot: EmulatedAutopilot | None = None,
                 config: RunnerConfig | None = None, *, on_truth: TruthHook | None = None,
                 on_event: EventHook | None = None, on_scan: ScanHook | None = None) -> None:
        self.sim = sim
        self.autopilot = autopilot
        self.config = config or RunnerConfig()
        self.stats = RunStats()
        self._truth_hooks: list[TruthHook] = [on_truth] if on_truth else []
        self._event_hooks: list[EventHook] = [on_event] if on_event else []
        self._scan_hooks: list[ScanHook] = [on_scan] if on_scan else []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._popup_requests: list[np.ndarray | None] = []
        self._req_lock = threading.Lock()
        self._devices: list[Any] = []
        self.rplidar: Any = None

    # ------------------------------------------------------------------ wiring

    def add_truth_hook(self, fn: TruthHook) -> None:
        self._truth_hooks.append(fn)

    def add_event_hook(self, fn: EventHook) -> None:
        self._event_hooks.append(fn)

    def add_scan_hook(self, fn: ScanHook) -> None:
        self._scan_hooks.append(fn)

    def attach_rplidar(self, **kwargs: Any) -> Any:
        """Start the emulated RPLidar on a pty, fed by :meth:`Simulator.lidar_scan` at the
        lidar rate; it is stopped with the runner.  Returns the emulator (``.device_path``)."""
        from zenav.sim.rplidar_emu import EmulatedRPLidar  # written separately; imported on demand

        kwargs.setdefault("rate_hz", self.sim.lidar_config.rate_hz)
        # 1600 samples at 10 Hz is an S2-class unit, whose UART runs at 1 Mbaud (115200 baud,
        # the A1's, carries a quarter of that stream and made every sim warn about it)
        kwargs.setdefault("baudrate", 1_000_000)
        kwargs.setdefault("live_source", (self.sim.lidar_angles, self.sim.lidar_cast))
        emu = EmulatedRPLidar(self.sim.lidar_scan, **kwargs).start()
        self._devices.append(emu)
        self.rplidar = emu
        return emu

    def request_popup(self, path: np.ndarray | Sequence[Sequence[float]] | None = None) -> None:
        """Ask the loop to spawn the pop-up obstacle (on ``path`` if given) at its next tick.
        Safe from any thread; ignored (logged) if the world has none or it already appeared."""
        with self._req_lock:
            self._popup_requests.append(None if path is None else np.asarray(path, dtype=float))

    # ------------------------------------------------------------------ running

    def start(self, duration: float | None = None) -> SimRunner:
        """Run the loop in a background thread."""
        if self._thread is not None:
            raise RuntimeError("runner already started")
        self._thread = threading.Thread(target=self.run, args=(duration,), name="sim-runner", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the loop (and attached devices), waiting for the thread to end."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        for dev in self._devices:
            try:
                dev.stop()
            except Exception:  # noqa: BLE001 - shutting down regardless
                log.exception("stopping %r failed", dev)
        self._devices.clear()

    def close(self) -> None:
        """Stop, then release the autopilot socket and the physics engine."""
        self.stop()
        if self.autopilot is not None:
            self.autopilot.close()
        self.sim.close()

    def __enter__(self) -> SimRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def run(self, duration: float | None = None) -> RunStats:
        """Blocking loop until :meth:`stop` or ``duration`` simulated seconds have passed."""
        cfg = self.config
        tick = 1.0 / cfg.control_hz
        loop = RunLoop(self)
        base_sim, base_wall = loop.sim0, loop.wall0
        while not self._stop.is_set():
            if duration is not None and self.sim.time - loop.sim0 >= duration - 1e-9:
                break
            t_busy = time.perf_counter()
            truth = self._tick(tick)
            now = self.sim.time
            loop.after_step(truth, now, t_busy)
            if math.isfinite(cfg.time_scale):
                target = base_wall + (now - base_sim) / cfg.time_scale
                delay = target - time.perf_counter()
                if delay > 0:
                    self._stop.wait(delay)
                elif delay < -0.5:  # too slow for the requested pace: re-base instead of racing
                    self.stats.overruns += 1
                    base_sim, base_wall = now, time.perf_counter()
        self.stats.wall_time = time.perf_counter() - loop.wall0
        return self.stats

    def _log_pace(self, now: float, rtf: float, headroom: float) -> None:
        log.info("t=%.1f s real-time factor %.2f (headroom %.1fx)", now, rtf, headroom)

    def _tick(self, dt: float) -> Truth:
        sim, ap = self.sim, self.autopilot
        if ap is not None:
            sim.command(ap.process(sim.time, sim.truth()))
        self._serve_popups()
        truth = sim.step(dt)
        if ap is not None:
            ap.send_telemetry(sim.time, truth)
        for ev in sim.drain_events():
            log.info("event %s %s at (%.2f, %.2f, %.2f) speed %.2f", ev.kind, ev.obstacle, *ev.position, ev.speed)
            self._call(self._event_hooks, ev)
        return truth

    def _serve_popups(self) -> None:
        with self._req_lock:
            requests, self._popup_requests = self._popup_requests, []
        for path in requests:
            try:
                self.sim.spawn_popup(path)
            except (RuntimeError, ValueError) as exc:
                log.warning("popup request ignored: %s", exc)

    def _call(self, hooks: list[Callable[..., None]], *args: Any) -> None:
        for fn in hooks:
            try:
                fn(*args)
            except Exception:  # noqa: BLE001 - a hook must never stop the vehicle's world
                self.stats.hook_errors += 1
                log.exception("hook %r failed", fn)


def make_runner(scenario: str, seed: int = SimSettings.seed, *, density: float | None = None,
                autopilot: AutopilotConfig | None = None, runner: RunnerConfig | None = None,
                lidar: LidarConfig | None = None, with_autopilot: bool = True) -> SimRunner:
    """Build world + simulator + autopilot + runner for a scenario (name or world file)."""
    world = load_world(scenario, seed=seed, density=density)
    sim = Simulator(world, seed=seed, lidar=lidar)
    ap = None
    if with_autopilot:
        home = np.array([world.start_xy[0], world.start_xy[1], sim.rest_height])
        ap = EmulatedAutopilot(home, world.origin_lla, autopilot)
    return SimRunner(sim, ap, runner)


def parse_host_port(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port) for the command line (:func:`zenav.sim.settings.host_port`)."""
    try:
        return host_port(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _default_rplidar_device() -> str:
    from zenav import DEFAULT_VEHICLE
    from zenav.services.lidar.settings import sim_device_path

    return sim_device_path(DEFAULT_VEHICLE)


def build_arg_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m zenav.sim.runner", description=__doc__.split("\n\n")[0])
    d = SimSettings
    p.add_argument("--scenario", default=d.scenario, help="built-in world name or a .toml/.json file")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--density", type=float, default=d.density, help="forest density override (trees per m^2)")
    p.add_argument("--personality", choices=[x.value for x in Personality], default=d.personality)
    p.add_argument("--mavlink-target", type=parse_host_port, default=d.mavlink_target,
                   help="where the autopilot sends (SITL udpclient); connect with udpin:HOST:PORT")
    p.add_argument("--mavlink-bind", type=parse_host_port, default=d.mavlink_bind,
                   help="local address of the autopilot's socket (port 0: ephemeral)")
    p.add_argument("--signing-key", default=None, help="file with the MAVLink 2 signing key (requires signing)")
    p.add_argument("--ekf-ready", type=float, default=d.ekf_ready_s, help="seconds after start before arming is allowed")
    p.add_argument("--time-scale", type=float, default=d.time_scale, help="simulated seconds per wall second")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--no-rplidar", action="store_true", help="do not start the emulated RPLidar pty")
    p.add_argument("--rplidar-device", default=None,
                   help="symlink to the RPLidar pty (default: where `lidar --source sim` looks)")
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    key = load_key(args.signing_key) if args.signing_key else None
    ap_cfg = AutopilotConfig(personality=Personality(args.personality), target=args.mavlink_target,
                             bind=args.mavlink_bind, signing_key=key, ekf_ready_s=args.ekf_ready)
    runner = make_runner(args.scenario, args.seed, density=args.density, autopilot=ap_cfg,
                         runner=RunnerConfig(time_scale=args.time_scale))
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()
        runner.stop(timeout=0)

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        assert runner.autopilot is not None
        host, port = runner.autopilot.address
        th, tp = ap_cfg.target
        print(f"MAVLink: udp {host}:{port} -> {th}:{tp} (connect with udpin:{th}:{tp})", flush=True)
        if not args.no_rplidar:
            emu = runner.attach_rplidar(device_path=args.rplidar_device or _default_rplidar_device())
            print(f"RPLidar: {emu.device_path}", flush=True)
        runner.start(args.duration)
        while runner.running and not stop.is_set():
            stop.wait(0.2)
    finally:
        runner.close()
    s = runner.stats
    print(f"simulated {s.sim_time:.1f} s in {s.wall_time:.1f} s: real-time factor {s.rtf:.2f}, "
          f"headroom {s.headroom:.1f}x", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
