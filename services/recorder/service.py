"""Recorder service shell: every zenav key of this host's vehicle to an MCAP file.

    [services.recorder]
    out_dir = "recordings"       # relative to the config file's folder; default
                                 # $XDG_DATA_HOME/zenav/recordings (~/.local/share/...)
    flush_period_s = 0.5         # a crash loses at most this much
    max_queue = 20000            # samples waiting for the disk; beyond: dropped, counted
    compression = "zstd"         # zstd | lz4 | none

One file per run: ``<out_dir>/<vehicle>-<host>-<UTC>.mcap``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from zenav.service import Service


class RecorderService(Service):
    name = "recorder"
    setting_keys = frozenset({"out_dir", "flush_period_s", "compression", "max_queue"})
    per_host = True          # one per host: health/recorder-<host>

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--out-dir", help="folder of the recordings")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        return [f'services.recorder.out_dir="{a.out_dir}"'] if a.out_dir else []

    def configure(self) -> None:
        self.rec = None
        self.path: Path | None = None

    def load(self) -> None:
        # the MCAP writer (mcap, zstd) loads after the liveliness token: a restarted recorder
        # is seen again sooner, and both hosts' recorders restart at once in a host restart
        from zenav.services.recorder.live import LiveRecorder, default_dir, default_path
        from zenav.services.recorder.mcapio import McapRecorder
        out = self.cfg.get("out_dir")
        out_dir = self.host_cfg.resolve(str(out)) if out else default_dir()
        self.path = default_path(out_dir, self.keys.vehicle, self.host_cfg.host)
        writer = McapRecorder(self.path, flush_period_s=float(self.cfg.get("flush_period_s", 0.5)),
                              compression=str(self.cfg.get("compression", "zstd")),
                              metadata={"vehicle": self.keys.vehicle, "host": self.host_cfg.host})
        self.rec = LiveRecorder(self.bus.session, self.keys.everything, writer,
                                max_queue=int(self.cfg.get("max_queue", 20000)), log=self.log)
        self.detail = f"recording to {self.path}"
        self.log.info("recording %s to %s", self.keys.everything, self.path)

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        if self.rec is None:
            return out
        out.update({"recorded": self.rec.written, "received": self.rec.received,
                    "dropped": self.rec.dropped, "write_errors": self.rec.write_errors})
        return out

    def run(self) -> None:
        while self.sleep(1.0):
            self.state = "degraded" if (self.rec.dropped or self.rec.write_errors) else "running"

    def shutdown(self) -> None:
        if self.rec is None:
            return
        self.rec.close()
        self.log.info("recording closed: %s (%d messages)", self.path, self.rec.written)
