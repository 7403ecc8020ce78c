"""lidar service shell: a scan source -> shared filtering -> ``lidar/scan``.

Keys: publishes ``lidar/scan`` (bulk), ``health/lidar`` (heartbeat with source and filter counters).

Settings: ``[services.lidar]``, :class:`.settings.LidarSettings` (source, serial device and
mounting, replay, filter ranges, levelling and deskew).  A beam with no return (or beyond
``max_range``) is published as +inf: a revolution with no return at all is a valid scan
("nothing within range_max"), counted as scans_without_returns; only a revolution with no
usable beam at all is dropped (empty_scans).  Levelling drops ground returns (counted
dropped_ground_or_band) and no-returns tilted out of the height band before range_max
(dropped_no_return_out_of_band); scans pass as they are while no fresh attitude is known
(unlevelled).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from dataclasses import fields, replace

import numpy as np

from zenav import messages as msg
from zenav.history import StampedHistory
from zenav.service import Service
from zenav.services.lidar.filters import FilterConfig, LevelConfig, ScanFilter, beam_times, level_scan, relative_motion
from zenav.services.lidar.scan import Scan, ScanSource
from zenav.services.lidar.settings import SOURCES, LidarSettings
from zenav.services.lidar.settings import sim_device_path as sim_device_path  # re-exported: the simulator's import

ATTITUDE_ERROR_GROUND = 0.0     # rad: on the ground the airframe is still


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
    settings_class = LidarSettings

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
        st: LidarSettings = self.settings
        self.source_kind = st.source
        self.flt_cfg = FilterConfig(min_range=st.min_range, max_range=st.max_range,
                                    angular_resolution=st.angular_resolution)
        self.filter = ScanFilter(self.flt_cfg)
        self.level = st.level
        self.level_cfg = LevelConfig(**{f.name: getattr(st, f.name) for f in fields(LevelConfig)})
        self.attitude_timeout = st.attitude_timeout_s
        self._attitude: tuple[float, float, float, float, bool] | None = None   # roll, pitch, z, t, airborne
        # per-beam attitude and pose, by fc/state stamp: roll, pitch, z, x, y, yaw
        self._history = StampedHistory(6, seconds=2.0, max_extrapolation_s=0.06, angular=(0, 1, 5))
        self.deskew = st.deskew
        if self.level:
            self.bus.subscribe(self.keys.fc_state, msg.VehicleState, self.on_state)
        self.source = self._make_source(st)
        self.published = 0
        self.detail = f"source {self.source_kind}"

    def _make_source(self, st: LidarSettings) -> ScanSource:
        if st.source == "replay":
            from zenav.services.lidar.replay import CarmenReplay, RecordingReplay
            assert st.file is not None                  # LidarSettings requires it for replay
            path = self.host_cfg.resolve(st.file)
            kw = dict(speed=st.speed, loop=st.loop, restamp=True)
            if path.suffix == ".mcap":                  # a zenav recording
                return RecordingReplay(path, vehicle=st.recording_vehicle or self.keys.vehicle, **kw)
            return CarmenReplay(path, **kw)             # a CARMEN log (.clf)
        from zenav.services.lidar.driver import RPLidarConfig, RPLidarDriver
        return RPLidarDriver(RPLidarConfig(port=st.serial_port(self.keys.vehicle), baudrate=st.baudrate,
                                           scan_mode=st.scan_mode, angle_offset=st.angle_offset,
                                           inverted=st.inverted, origin=st.origin))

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
