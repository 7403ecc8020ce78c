"""lidar service shell: a scan source -> shared filtering -> ``lidar/scan``.

Keys: ``LidarService.interface`` (``zenav status --all`` and docs/architecture.md list it): the
scan it publishes, and the autopilot's attitude it reads to level scans.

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
import threading
import time
from dataclasses import fields

from zenav import messages as msg
from zenav.interface import Publishes, Subscribes
from zenav.service import Service
from zenav.services.lidar.filters import FilterConfig, LevelConfig, Leveller, ScanFilter, no_return_range
from zenav.services.lidar.scan import Scan, ScanSource
from zenav.services.lidar.settings import SOURCES, LidarSettings
from zenav.services.lidar.settings import sim_device_path as sim_device_path  # re-exported: the simulator's import


def to_message(scan: Scan, flt: FilterConfig) -> msg.Scan:
    """A filtered scan on the wire; ``range_max`` is :func:`no_return_range`."""
    return msg.Scan(stamp=scan.stamp, seq=scan.seq, frame=scan.frame, angles=scan.angles,
                    ranges=scan.ranges, intensities=scan.intensities,
                    range_min=flt.min_range, range_max=no_return_range(scan, flt),
                    scan_time=min(max(scan.duration, 0.0), 10.0))


class LidarService(Service):
    name = "lidar"
    settings_class = LidarSettings
    interface = (
        Publishes("scan", msg.Scan, attr="pub", bulk=True),
        Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("level", True),
                   doc="attitude, to level scans"),
    )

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
        st: LidarSettings = self.settings
        self.source_kind = st.source
        self.flt_cfg = FilterConfig(min_range=st.min_range, max_range=st.max_range,
                                    angular_resolution=st.angular_resolution)
        self.filter = ScanFilter(self.flt_cfg)
        self.level = st.level
        self.leveller = Leveller(LevelConfig(**{f.name: getattr(st, f.name) for f in fields(LevelConfig)}),
                                 self.flt_cfg, st.attitude_timeout_s, st.deskew)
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
        self.leveller.attitude(st.stamp, st.roll, st.pitch, st.position, st.yaw, st.landed == "in_air",
                               time.monotonic())

    def _publish(self, scan: Scan) -> None:
        try:
            if self.level:
                scan = self.leveller.level(scan, time.monotonic())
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
        out.update(self.leveller.counts)
        out["published"] = self.published
        return out

    def shutdown(self) -> None:
        source = getattr(self, "source", None)     # absent when configure() refused to start
        if source is not None:
            source.close()
