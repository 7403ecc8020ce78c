"""Real ArduCopter firmware in the pybullet world: ArduPilot SITL with zenav's physics.

ArduCopter SITL runs with its JSON physics interface (``--model JSON:127.0.0.1``): every
physics frame it sends its servo outputs to the physics' UDP port and waits for the state
(:mod:`zenav.sim.jsonphysics`).  :class:`SitlRunner` is that physics:

* **Lockstep.**  The world steps only when SITL sends a servo packet with a new
  ``frame_count``: the motor model (:mod:`zenav.sim.motors`) turns the PWM into a force and a
  torque, pybullet steps once (``1 / rate_hz``), and the IMU, attitude, position and velocity
  go back at once.  A packet with the same count (SITL re-sends after a second without an
  answer) gets the same answer again.  SITL's clock is the physics' timestamps, so the flight
  does not depend on how fast either side computes, and ``--speedup N`` (SITL's own pacing)
  flies it N times faster than real time when the machine keeps up.
* Everything else is the emulator's: the same hooks (truth, events, scans), the pop-up, the
  emulated RPLidar on its pty (:meth:`SimRunner.attach_rplidar`).  MAVLink goes from SITL
  straight to whoever listens at ``mavlink_target`` (``--serial0 udpclient:HOST:PORT``;
  fc_bridge ``udpin:HOST:PORT``).

:class:`SitlProcess` runs the binary in a temporary working directory (it writes
``eeprom.bin``, ``logs/`` and ``terrain/`` there) with ``-I N``: N shifts every port SITL opens
by 10 N (TCP 5760-5763, UDP 5501), and is taken under a lock file after checking those ports
are free, so two runs never collide.  Its parameters are ``--defaults`` ArduPilot's
``copter.parm`` (found beside the binary or in its ArduPilot tree), then
``sim/ardupilot/zenav-quad.parm`` (the frame), then a file of the run's own values (the physics
rate, ``autopilot_params``).  It is stopped by its process group, and dies with its parent.

Frames: home (NED zero, the EKF origin) is the vehicle's centre of mass at rest on the world's
start, so LOCAL_POSITION_NED is in the frame the emulated autopilot reports too.
"""

from __future__ import annotations

import collections
import ctypes
import fcntl
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from zenav.proc import stop_group
from zenav.sim.jsonphysics import encode_state, fdm_state_world, heading_deg, parse_servo_packet
from zenav.sim.motors import QuadConfig, QuadMotors
from zenav.sim.runner import RunLoop, RunnerConfig, RunStats, SimRunner
from zenav.sim.settings import SimSettings
from zenav.sim.simulator import Simulator, VehicleConfig

log = logging.getLogger("zenav.sim.sitl")

#: the frame's parameters, loaded after ArduPilot's copter.parm
QUAD_PARAMS = Path(__file__).resolve().parent / "ardupilot" / "zenav-quad.parm"
#: where ArduPilot's SITL defaults sit: beside the binary, or in the tree it was built in
#: (<tree>/build/sitl/bin/arducopter -> <tree>/Tools/autotest/default_params/copter.parm)
COPTER_PARM = "copter.parm"
TREE_PARM = Path("Tools/autotest/default_params/copter.parm")
#: SITL's ports at instance 0; -I N adds 10 N to each
TCP_PORTS = (5760, 5761, 5762, 5763)
UDP_PORTS = (5501,)
INSTANCES = range(1, 100)
EARTH_RADIUS = 6378137.0


@dataclass(frozen=True)
class SitlConfig:
    """How to run ArduCopter SITL against the pybullet world."""

    binary: str                             # the arducopter SITL executable
    defaults: tuple[str, ...] = ()          # param files before zenav-quad.parm; empty: copter.parm near the binary
    speedup: float = SimSettings.sitl_speedup
    rate_hz: float = SimSettings.sitl_rate_hz   # physics frames per simulated second (SIM_RATE_HZ)
    instance: int | None = None             # -I N; None: the first free one
    mavlink_target: tuple[str, int] = SimSettings.mavlink_target   # --serial0 udpclient:HOST:PORT
    params: Mapping[str, float] = field(default_factory=dict)       # loaded last (autopilot_params)
    quad: QuadConfig = field(default_factory=QuadConfig)
    start_timeout_s: float = 30.0           # no servo packet from SITL for this long: it failed

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup must be > 0, got {self.speedup}")
        if not 50.0 <= self.rate_hz <= 2000.0:
            raise ValueError(f"rate_hz must be in [50, 2000], got {self.rate_hz}")
        if self.instance is not None and not 0 <= self.instance < 100:
            raise ValueError(f"instance must be in [0, 100), got {self.instance}")


def raise_priority(nice: int) -> str:
    """Set this thread's nice value (Linux: per thread; threads and processes started from it
    afterwards inherit it), so the lockstep physics and SITL go first on a busy machine.  A
    value the process may not take (below 0 without root or CAP_SYS_NICE) leaves it as it is.
    Returns what happened, for the log."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    if nice == before:
        return f"physics and SITL at nice {before}"
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        return f"physics and SITL stay at nice {before} (nice {nice} needs root or CAP_SYS_NICE)"
    return f"physics and SITL at nice {nice} (was {before})"


def find_copter_parm(binary: str | Path) -> Path | None:
    """ArduPilot's ``copter.parm`` for a SITL binary: beside it, or in its ArduPilot tree."""
    b = Path(binary).resolve()
    for cand in (b.parent / COPTER_PARM, *(p / TREE_PARM for p in b.parents)):
        if cand.is_file():
            return cand
    return None


def vehicle_config(quad: QuadConfig, rate_hz: float) -> VehicleConfig:
    """The simulator's airframe for the quad: its mass and inertia, light drag, the emulated
    vehicle's collision envelope (so clearances and collisions are judged alike), one physics
    step per SITL frame."""
    return VehicleConfig(mass=quad.mass, inertia=quad.inertia, drag_linear=0.05, drag_quadratic=0.05,
                         physics_hz=rate_hz)


def home_location(origin_lla: tuple[float, float, float], start_xy: Sequence[float]) -> tuple[float, float, float]:
    """Latitude, longitude [deg] and altitude [m] of the world point ``start_xy`` (ENU from the
    world's origin), as the emulated autopilot places its GPS."""
    lat0, lon0, alt0 = origin_lla
    lat = lat0 + math.degrees(start_xy[1] / EARTH_RADIUS)
    lon = lon0 + math.degrees(start_xy[0] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
    return lat, lon, alt0


def instance_ports(n: int) -> tuple[list[int], list[int]]:
    """The TCP and UDP ports SITL opens at instance ``n``."""
    return [p + 10 * n for p in TCP_PORTS], [p + 10 * n for p in UDP_PORTS]


def _child_setup() -> None:
    """``preexec_fn`` of SITL: its own process group, and SIGKILL when its parent dies.  Not
    zenav.proc's SIGTERM: SITL acts on SIGTERM only between physics frames, and with its physics
    gone it waits for the next one for ever."""
    os.setpgrp()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def claim_instance(wanted: int | None = None) -> tuple[int, int]:
    """An instance number whose ports are free, held by a lock file in the temporary folder
    (so a second run that probes at the same moment takes another): (N, the lock's fd)."""
    for n in ([wanted] if wanted is not None else INSTANCES):
        fd = os.open(os.path.join(tempfile.gettempdir(), f"zenav-sitl-instance-{n}.lock"), os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        tcp, udp = instance_ports(n)
        if all(_port_free(p, socket.SOCK_STREAM) for p in tcp) and all(_port_free(p, socket.SOCK_DGRAM) for p in udp):
            return n, fd
        os.close(fd)
    raise RuntimeError(f"no free SITL instance ({'-I ' + str(wanted) if wanted is not None else 'tried -I 1-99'}): "
                       "its ports are taken")


class SitlProcess:
    """One ArduCopter SITL process in its own temporary folder."""

    def __init__(self, cfg: SitlConfig, physics_port: int, home: tuple[float, float, float, float]) -> None:
        self.cfg = cfg
        self.physics_port = physics_port
        self.home = home                      # lat, lon, alt, heading (deg)
        self.binary = Path(cfg.binary).expanduser().resolve()
        if not (self.binary.is_file() and os.access(self.binary, os.X_OK)):
            raise FileNotFoundError(f"ArduCopter SITL binary {cfg.binary!r} is not an executable file "
                                    "(build one: ./waf configure --board sitl && ./waf copter in an ArduPilot tree)")
        if cfg.defaults:
            self.defaults = [Path(d).expanduser().resolve() for d in cfg.defaults]
        else:
            found = find_copter_parm(self.binary)
            if found is None:
                raise FileNotFoundError(f"no {COPTER_PARM} beside {self.binary} nor in its ArduPilot tree "
                                        f"({TREE_PARM}): name it with sitl_defaults")
            self.defaults = [found]
        for d in self.defaults:
            if not d.is_file():
                raise FileNotFoundError(f"SITL parameter file {d} not found")
        self.instance: int | None = None
        self.workdir: Path | None = None
        self.proc: subprocess.Popen | None = None
        self.output: collections.deque[str] = collections.deque(maxlen=200)
        self._lock_fd: int | None = None
        self._reader: threading.Thread | None = None

    def argv(self, instance: int, run_parm: Path) -> list[str]:
        host, port = self.cfg.mavlink_target
        lat, lon, alt, hdg = self.home
        return [str(self.binary), "--model", "JSON:127.0.0.1", "--speedup", f"{self.cfg.speedup:g}",
                "--rate", f"{self.cfg.rate_hz:g}", "-I", str(instance),
                "--defaults", ",".join(str(p) for p in [*self.defaults, QUAD_PARAMS, run_parm]),
                "--sim-port-out", str(self.physics_port), "--serial0", f"udpclient:{host}:{port}",
                "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}"]

    def start(self) -> SitlProcess:
        """Start SITL (call from a thread that lives as long as it: it dies with that thread)."""
        if self.proc is not None:
            raise RuntimeError("SITL already started")
        self.instance, self._lock_fd = claim_instance(self.cfg.instance)
        # a run killed outright leaves its folder; with the instance's lock ours, none is in use
        for stale in Path(tempfile.gettempdir()).glob(f"zenav-sitl-{self.instance}-*"):
            shutil.rmtree(stale, ignore_errors=True)
        self.workdir = Path(tempfile.mkdtemp(prefix=f"zenav-sitl-{self.instance}-"))
        run_parm = self.workdir / "zenav-run.parm"
        values = {"SIM_RATE_HZ": self.cfg.rate_hz, **self.cfg.params}
        run_parm.write_text("# this run's values (zenav.sim.sitl)\n"
                            + "".join(f"{k} {v:g}\n" for k, v in values.items()))
        argv = self.argv(self.instance, run_parm)
        log.info("starting ArduCopter SITL -I %d in %s: %s", self.instance, self.workdir, " ".join(argv))
        self.proc = subprocess.Popen(argv, cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, preexec_fn=_child_setup)
        self._reader = threading.Thread(target=self._read, name="sitl-output", daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            if line:
                self.output.append(line)
                log.info("sitl: %s", line)

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def describe(self) -> str:
        host, port = self.cfg.mavlink_target
        return (f"ArduCopter SITL -I {'?' if self.instance is None else self.instance} (JSON physics udp 127.0.0.1:{self.physics_port}, "
                f"speedup {self.cfg.speedup:g}) -> MAVLink udp {host}:{port} (udpin:{host}:{port})")

    def stop(self, grace_s: float = 2.0) -> int | None:
        """Stop the process group (SIGTERM, SIGKILL after ``grace_s``), remove the working
        folder, release the instance.  SITL acts on SIGTERM only while its physics answers: it
        waits for the physics inside its main loop."""
        code = None
        if self.proc is not None:
            code = stop_group(self.proc, grace_s)
            if self._reader is not None:
                self._reader.join(timeout=5)
            if self.proc.stdout is not None:
                self.proc.stdout.close()
        if self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
            self.workdir = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
        return code


class SitlRunner(SimRunner):
    """The simulator as ArduCopter SITL's physics, in lockstep (see the module docstring)."""

    def __init__(self, sim: Simulator, sitl: SitlConfig, home_lla: tuple[float, float, float],
                 config: RunnerConfig | None = None) -> None:
        super().__init__(sim, None, config)
        self.sitl = sitl
        self.motors = QuadMotors(sitl.quad)
        world = sim.world
        self.home_enu = np.array([world.start_xy[0], world.start_xy[1], sim.rest_height])
        self.home_xyz = self.home_enu.tolist()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.2)
        self.process = SitlProcess(sitl, self.physics_address[1], (*home_lla, heading_deg(world.start_yaw)))
        self.frames = 0          # servo packets answered with a new step
        self.duplicates = 0      # re-sent servo packets answered again
        self.bad_packets = 0
        self.restarts = 0        # frame_count went backwards (SITL restarted)
        self.frame_rate = 0      # what SITL asks for (its SIM_RATE_HZ)
        self._closing = False
        self._addr: tuple[str, int] = ("127.0.0.1", 0)   # the frame being answered: where it came from
        self._prev_v: Sequence[float] = (0.0, 0.0, 0.0)  # velocity of the last answer, for the accelerometer
        self._reply = b""

    @property
    def physics_address(self) -> tuple[str, int]:
        """Where SITL sends its servo packets (``--sim-port-out``)."""
        return self._sock.getsockname()

    #: the interpreter's thread switch interval while the loop runs: it answers 3000+ packets a
    #: second, and with Python's default 5 ms a busy thread (the RPLidar emulator's ray casts,
    #: Zenoh callbacks) could hold each answer back that long
    SWITCH_INTERVAL_S = 0.001

    def start(self, duration: float | None = None) -> SitlRunner:
        """Start SITL (from the calling thread, which it dies with), then the lockstep loop."""
        sys.setswitchinterval(min(sys.getswitchinterval(), self.SWITCH_INTERVAL_S))
        if self.process.proc is None:
            self.process.start()
        super().start(duration)
        return self

    def close(self) -> None:
        """Stop SITL while the loop still answers it (so it can act on SIGTERM), then the loop."""
        self._closing = True
        self.process.stop()
        self.stop()
        self._sock.close()
        self.sim.close()

    def run(self, duration: float | None = None) -> RunStats:
        sim = self.sim
        dt = sim.dt
        loop = RunLoop(self)
        last_count: int | None = None
        reply = b""
        waited_since = time.monotonic()
        self._prev_v = sim.truth().velocity.tolist()
        while not self._stop.is_set():
            if duration is not None and sim.time - loop.sim0 >= duration - 1e-9:
                break
            try:
                data, addr = self._sock.recvfrom(1024)
            except (TimeoutError, BlockingIOError):
                self._check_sitl(last_count, waited_since)
                continue
            except OSError:
                if self._stop.is_set():
                    break
                raise
            t_busy = time.perf_counter()
            try:
                pkt = parse_servo_packet(data)
            except ValueError as exc:
                self.bad_packets += 1
                log.warning("bad servo packet from %s: %s", addr, exc)
                continue
            waited_since = time.monotonic()
            if pkt.frame_count == last_count and reply:
                self.duplicates += 1
                self._sock.sendto(reply, addr)
                continue
            if last_count is None:
                log.info("SITL connected from %s:%d, %d Hz frames", *addr, pkt.frame_rate)
            elif pkt.frame_count < last_count:
                self.restarts += 1
                log.warning("SITL frame count went back from %d to %d (SITL restarted)", last_count, pkt.frame_count)
            if pkt.frame_rate != self.frame_rate:
                # SITL starts at its default 1200 Hz and takes SIM_RATE_HZ once its parameters load
                if abs(pkt.frame_rate - 1.0 / dt) > 1.5 and self.frames * dt > 2.0:
                    log.warning("SITL asks for %d Hz frames; the physics steps %.0f Hz", pkt.frame_rate, 1.0 / dt)
                self.frame_rate = pkt.frame_rate
            last_count = pkt.frame_count
            self._serve_popups()
            force, torque = self.motors.step(pkt.pwm, dt)
            self._addr = addr
            truth = sim.step_wrench(force, torque, self._answer)   # answers SITL from inside the step
            reply = self._reply
            # SITL computes its next frame meanwhile
            for ev in sim.drain_events():
                log.info("event %s %s at (%.2f, %.2f, %.2f) speed %.2f", ev.kind, ev.obstacle, *ev.position, ev.speed)
                self._call(self._event_hooks, ev)
            loop.after_step(truth, sim.time, t_busy)
        self.stats.wall_time = time.perf_counter() - loop.wall0
        return self.stats

    def _log_pace(self, now: float, rtf: float, headroom: float) -> None:
        log.info("t=%.1f s real-time factor %.2f (physics headroom %.1fx), %d frames, %d re-sent",
                 now, rtf, headroom, self.frames, self.duplicates)

    def _answer(self, t: float, pos: tuple, orn: tuple, lin: tuple, ang: tuple) -> None:
        """The state line for SITL, sent as soon as pybullet has stepped (floats: numpy's
        overhead on 3-vectors is most of a frame's cost)."""
        dt = self.sim.dt
        accel = [(a - b) / dt for a, b in zip(lin, self._prev_v)]
        self._prev_v = lin
        self._reply = encode_state(fdm_state_world(t, pos, lin, orn, ang, accel, self.home_xyz))
        self.frames += 1
        self._sock.sendto(self._reply, self._addr)

    def _check_sitl(self, last_count: int | None, waited_since: float) -> None:
        if self.process.proc is not None and not self.process.alive and not self._closing:
            tail = "; ".join(list(self.process.output)[-5:])
            raise RuntimeError(f"ArduCopter SITL exited with status "
                               f"{self.process.proc.returncode if self.process.proc else None}: {tail}")
        if last_count is None and time.monotonic() - waited_since > self.sitl.start_timeout_s:
            raise RuntimeError(f"no servo packet from ArduCopter SITL within {self.sitl.start_timeout_s:.0f} s")


def make_sitl_runner(world, seed: int, sitl: SitlConfig, *, runner: RunnerConfig | None = None,
                     lidar=None) -> SitlRunner:
    """World + simulator (the quad's airframe at SITL's frame rate) + the lockstep runner."""
    sim = Simulator(world, seed=seed, vehicle=vehicle_config(sitl.quad, sitl.rate_hz), lidar=lidar)
    try:
        return SitlRunner(sim, sitl, home_location(world.origin_lla, world.start_xy), runner)
    except Exception:
        sim.close()
        raise
