"""lidar service shell: a scan source -> shared filtering -> ``lidar/scan``.

Keys: publishes ``lidar/scan`` (bulk), ``health/lidar`` (heartbeat with source and filter counters).

Config ``[services.lidar]`` (defaults in brackets):
    source = "rplidar" | "sim" | "replay"          ["rplidar"]
    port = "/dev/ttyUSB0"   baudrate = 115200      (rplidar; "sim" reads the simulator's
                                                    emulated RPLidar, default device below)
    scan_mode = "auto"      angle_offset = 0.0      inverted = false   origin = [0, 0, 0]
    file = "log.clf"        speed = 1.0             loop = false        (replay: a CARMEN log,
                                                    or a zenav .mcap recording's lidar/scan)
    min_range = 0.15        max_range = 25.0        angular_resolution = 0.0   (filter, m / rad)
                            a beam with no return (or beyond max_range) is published as +inf:
                            a revolution with no return at all is a valid scan ("nothing within
                            range_max"), counted as scans_without_returns; only a revolution
                            with no usable beam at all is dropped (empty_scans)
    level = true            project each scan into the level plane with fc/state's roll and pitch
                            and drop ground returns (see filters.LevelConfig; scans pass as they
                            are while no fresh attitude is known, counted as "unlevelled")
    ground_margin_m = 0.3   z_band_m = 1.0   mount_height_m = 0.25   ground_z_m = -0.2
    attitude_error_rad = 0.08  attitude error allowed for in the air: the ground margin grows by
                            range x sin(this) (none while landed); a no-return beam tilted out of
                            the z band before range_max is dropped too (it saw nothing of the
                            flight level beyond the band), counted as dropped_no_return_out_of_band
    attitude_timeout_s = 0.5
    deskew = true           move every beam into the frame of the first beam's pose (fc/state
                            position and yaw at each beam's time): a sweep taken while flying
                            at 1.5 m/s and turning at 30 deg/s is otherwise smeared by 0.15 m
                            and 3 deg (0.5 m at 10 m range)
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from zenav import messages as msg
from zenav.history import StampedHistory
from zenav.service import Service
from zenav.services.lidar.filters import FilterConfig, LevelConfig, ScanFilter, beam_times, level_scan, relative_motion
from zenav.services.lidar.scan import Scan, ScanSource

SOURCES = ("rplidar", "sim", "replay")
ATTITUDE_ERROR_GROUND = 0.0     # rad: on the ground the airframe is still


def sim_device_path(vehicle: str) -> str:
    """Where the simulator's emulated RPLidar appears (a symlink to its pty)."""
    return f"/tmp/zenav-{vehicle}-rplidar"


def no_return_range(scan: Scan, flt: FilterConfig) -> float:
    """How far a no-return (+inf) beam saw nothing: the filter's max_range, or less when the
    source cannot report that far (the RPLidar protocol stops at 16.383 m)."""
    src_max = float(scan.meta.get("max_range", math.inf))
    return min(flt.max_range, src_max) if src_max > flt.min_range else flt.max_range


def to_message(scan: Scan, flt: FilterConfig) -> msg.Scan:
    """A filtered scan on the wire; ``range_max`` is :func:`no_return_range`."""
    return msg.Scan(stamp=scan.stamp, seq=scan.seq, frame=scan.frame, angles=scan.angles,
                    ranges=scan.ranges, intensities=scan.intensities,
                    range_min=flt.min_range, range_max=no_return_range(scan, flt),
                    scan_time=min(max(scan.duration, 0.0), 10.0))


class LidarService(Service):
    name = "lidar"
    setting_keys = frozenset({"source", "min_range", "max_range", "angular_resolution", "level", "ground_margin_m",
                              "z_band_m", "mount_height_m", "ground_z_m", "attitude_error_rad", "attitude_timeout_s",
                              "deskew", "file", "speed", "loop", "recording_vehicle", "port", "baudrate",
                              "scan_mode", "angle_offset", "inverted", "origin"})

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--source", choices=SOURCES)
        p.add_argument("--port", help="serial device of the RPLidar")
        p.add_argument("--file", help="CARMEN log to replay (source=replay)")
        p.add_argument("--speed", type=float, help="replay speed factor (0: as fast as possible)")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        out = []
        for k in ("source", "port", "file"):
            if getattr(a, k):
                out.append(f"services.lidar.{k}={json.dumps(getattr(a, k))}")
        if a.speed is not None:
            out.append(f"services.lidar.speed={a.speed}")
        return out

    def configure(self) -> None:
        self.pub = self.bus.publisher(self.keys.scan, msg.Scan, bulk=True)
        c = self.cfg
        self.source_kind = c.get("source", "rplidar")
        if self.source_kind not in SOURCES:
            raise ValueError(f"services.lidar.source {self.source_kind!r} is not one of {SOURCES}")
        self.flt_cfg = FilterConfig(min_range=float(c.get("min_range", 0.15)),
                                    max_range=float(c.get("max_range", 25.0)),
                                    angular_resolution=float(c.get("angular_resolution", 0.0)))
        self.filter = ScanFilter(self.flt_cfg)
        self.level = bool(c.get("level", True))
        self.level_cfg = LevelConfig(**{k: float(c[k]) for k in ("ground_margin_m", "z_band_m",
                                                                 "mount_height_m", "ground_z_m",
                                                                 "attitude_error_rad") if k in c})
        self.attitude_timeout = float(c.get("attitude_timeout_s", 0.5))
        self._attitude: tuple[float, float, float, float, bool] | None = None   # roll, pitch, z, t, airborne
        # per-beam attitude and pose, by fc/state stamp: roll, pitch, z, x, y, yaw
        self._history = StampedHistory(6, seconds=2.0, max_extrapolation_s=0.06, angular=(0, 1, 5))
        self.deskew = bool(c.get("deskew", True))
        if self.level:
            self.bus.subscribe(self.keys.fc_state, msg.VehicleState, self.on_state)
        self.source = self._make_source(c)
        self.published = 0
        self.detail = f"source {self.source_kind}"

    def _make_source(self, c: dict[str, Any]) -> ScanSource:
        if self.source_kind == "replay":
            from zenav.services.lidar.replay import CarmenReplay, RecordingReplay
            if "file" not in c:
                raise ValueError("services.lidar.file is required for source = replay")
            path = self.host_cfg.resolve(c["file"])
            kw = dict(speed=float(c.get("speed", 1.0)), loop=bool(c.get("loop", False)), restamp=True)
            if path.suffix == ".mcap":                  # a zenav recording
                return RecordingReplay(path, vehicle=str(c.get("recording_vehicle", self.keys.vehicle)), **kw)
            return CarmenReplay(path, **kw)             # a CARMEN log (.clf)
        from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver
        default_port = sim_device_path(self.keys.vehicle) if self.source_kind == "sim" else "/dev/ttyUSB0"
        return RPLidarDriver(RPLidarConfig(
            port=str(c.get("port", default_port)), baudrate=int(c.get("baudrate", 115200)),
            scan_mode=c.get("scan_mode", "auto"), angle_offset=float(c.get("angle_offset", 0.0)),
            inverted=bool(c.get("inverted", False)),
            origin=tuple(float(v) for v in c.get("origin", (0.0, 0.0, 0.0)))))

    def run(self) -> None:
        # close() from another thread makes scans() return: wire it to the stop request.
        threading.Thread(target=lambda: (self.stopping.wait(), self.source.close()),
                         name="lidar-stop", daemon=True).start()
        from zenav.services.lidar.driver import LidarHealthError
        try:
            for scan in self.source.scans():
                if self.stopping.is_set():
                    break
                self._publish(scan)
        except LidarHealthError as exc:
            # A sensor in protection stop must not be RESET in a loop by supervisor restarts:
            # stay up, say why in health, and let an operator power-cycle it.
            self.state, self.detail = "degraded", f"lidar refused: {exc}"[:512]
            self.log.error(self.detail)
            self.stopping.wait()
            return
        if not self.stopping.is_set():
            self.detail = f"source {self.source_kind} ended after {self.published} scans"
            self.log.info(self.detail)
            self.stopping.wait()

    def on_state(self, st: msg.VehicleState, key: str) -> None:
        self._attitude = (st.roll, st.pitch, st.position[2], time.monotonic(), st.landed == "in_air")
        self._history.add(st.stamp, (st.roll, st.pitch, st.position[2], st.position[0], st.position[1], st.yaw))

    def _levelled(self, scan: Scan) -> Scan:
        att = self._attitude
        if att is None or time.monotonic() - att[3] > self.attitude_timeout:
            self.count("unlevelled")
            return scan
        # In the air the attitude applied is not every beam's (fc/state lags, the head sweeps
        # while the airframe rotates): allow attitude_error_rad at range.  On the ground the
        # airframe is still and the sensor only ~0.45 m up: that allowance would blind it.
        err = self.level_cfg.attitude_error_rad if att[4] else ATTITUDE_ERROR_GROUND
        roll, pitch, z, motion = att[0], att[1], att[2], None
        newest = self._history.newest
        if newest is not None and scan.duration > 0 and abs(scan.stamp - newest) < self.attitude_timeout:
            # each beam with the attitude of its own time, and moved into the frame of the
            # first beam's pose (a scan whose stamp is far from fc/state's, e.g. a replayed
            # log, falls back to the latest attitude for all beams and no deskew)
            h = self._history.at(beam_times(scan))
            roll, pitch, z = h[:, 0], h[:, 1], h[:, 2]
            self.count("levelled_per_beam")
            if self.deskew:
                motion = relative_motion(h[:, 3:6])
                self.count("deskewed")
        out, dropped = level_scan(scan, roll, pitch, z, replace(self.level_cfg, attitude_error_rad=err), motion,
                                  no_return_range=no_return_range(scan, self.flt_cfg))
        self.count("levelled")
        self.count("dropped_ground_or_band", dropped)
        # no-returns tilted out of the height band within range_max: not free at flight level
        self.count("dropped_no_return_out_of_band",
                   int(np.count_nonzero(np.isnan(out.ranges)) - np.count_nonzero(np.isnan(scan.ranges))) - dropped)
        return out

    def _publish(self, scan: Scan) -> None:
        try:
            if self.level:
                scan = self._levelled(scan)
            out = self.filter.apply(scan)
        except ValueError as exc:
            self.reject("scan", str(exc))
            return
        if len(out) == 0:
            # not one usable beam (all invalid or in the blind zone): this says nothing, not
            # "nothing within range" (that is a scan of +inf beams, published like any other)
            self.count("empty_scans")
            return
        if self.pub.put(to_message(out, self.flt_cfg)):
            self.published += 1

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        for src in (self.source.health(), self.filter.health()):
            for k, v in src.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    continue
                if isinstance(v, float):
                    out[f"{k}_milli"] = int(round(v * 1000))   # counters are integers
                else:
                    out[k] = v
        out["published"] = self.published
        return out

    def shutdown(self) -> None:
        source = getattr(self, "source", None)     # absent when configure() refused to start
        if source is not None:
            source.close()
