"""The recorder's settings (``[services.recorder]``), each with its one default.

``zenav record`` and the live recorder use the same defaults; the file's own (flush period,
compression) are the MCAP writer's (:mod:`zenav.recording.mcapio`).  Imports nothing of Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

from zenav.recording.mcapio import COMPRESSION, COMPRESSIONS, FLUSH_PERIOD_S
from zenav.settings import Settings, setting


@dataclass(frozen=True)
class RecorderSettings(Settings):
    out_dir: str = setting("", "folder of the recordings, relative to the config file's folder; one "
                           "file per run: `<out_dir>/<vehicle>-<host>-<UTC>.mcap`",
                           doc_default="$XDG_DATA_HOME/zenav/recordings (~/.local/share/zenav/recordings)")
    flush_period_s: float = setting(FLUSH_PERIOD_S, "chunks are closed and the file flushed this often: a crash "
                                    "loses at most this much", unit="s", gt=0)
    max_queue: int = setting(20000, "samples waiting for the disk; beyond this they are dropped and "
                             "counted", ge=1)
    compression: str = setting(COMPRESSION, "MCAP chunk compression", choices=COMPRESSIONS)
