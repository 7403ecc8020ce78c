"""Recorder service shell: every zenav key of this host's vehicle to an MCAP file.

Settings: ``[services.recorder]``, :class:`.settings.RecorderSettings`.  One file per run:
``<out_dir>/<vehicle>-<host>-<UTC>.mcap``.

Keys: ``RecorderService.interface``: every key of the vehicle, as the raw samples, wired by
:class:`~.live.LiveRecorder` in ``load()`` (the MCAP writer loads after the token).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from zenav.interface import Subscribes
from zenav.service import Service
from zenav.services.recorder.settings import RecorderSettings


class RecorderService(Service):
    name = "recorder"
    settings_class = RecorderSettings
    per_host = True          # one per host: health/recorder-<host>
    interface = (
        Subscribes("everything", wired_by="LiveRecorder", doc="raw samples, every message type, to MCAP"),
    )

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
        from zenav.recording.mcapio import McapRecorder
        from zenav.services.recorder.live import LiveRecorder, default_dir, default_path
        st: RecorderSettings = self.settings
        out_dir = self.host_cfg.resolve(st.out_dir) if st.out_dir else default_dir()
        self.path = default_path(out_dir, self.keys.vehicle, self.host_cfg.host)
        writer = McapRecorder(self.path, flush_period_s=st.flush_period_s, compression=st.compression,
                              metadata={"vehicle": self.keys.vehicle, "host": self.host_cfg.host})
        self.rec = LiveRecorder(self.bus.session, self.keys.everything, writer,
                                max_queue=st.max_queue, log=self.log)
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
