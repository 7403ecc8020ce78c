"""local_planner service shell: scans + vehicle state + global path -> setpoints.

Keys: ``LocalPlannerService.interface`` (``zenav status --all`` and docs/architecture.md list
it).  ``local/target`` is the operator's ``goto`` from fc_bridge: flown straight, with
avoidance, ahead of the path until it is released.  ``local/setpoint`` (control, with a TTL)
goes out once per scan and on a timer, ``local/histogram`` (bulk) once per scan, and
``local/progress`` at ``progress_hz``.

Settings: ``[services.local_planner]``, :class:`.settings.LocalPlannerSettings` (the core's
:class:`.planner.LocalPlannerConfig`, sub-tables ``vfh``, ``follower``, ``policy``, plus the
shell's ``tick_hz`` and ``peer``).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from zenav import messages as msg
from zenav.interface import LinkTo, Publishes, Subscribes
from zenav.service import Service
from zenav.services.local_planner.planner import LocalPlanner, ScanData, VehicleState
from zenav.services.local_planner.settings import LocalPlannerSettings


class LocalPlannerService(Service):
    name = "local_planner"
    settings_class = LocalPlannerSettings
    interface = (
        Publishes("setpoint", msg.Setpoint, attr="setpoint_pub"),
        Publishes("progress", msg.Progress, attr="progress_pub"),
        Publishes("histogram", msg.Histogram, attr="hist_pub", bulk=True),
        Subscribes("scan", msg.Scan, handler="on_scan"),
        Subscribes("fc_state", msg.VehicleState, handler="on_state"),
        # recover: a restarted local planner fetches the current path and target from their caches
        Subscribes("path", msg.Path, handler="on_path", recover=True),
        Subscribes("local_target", msg.LocalTarget, handler="on_target", recover=True),
        LinkTo(handler="on_link", doc="the link-loss policy"),
    )

    def configure(self) -> None:
        st: LocalPlannerSettings = self.settings
        self._progress_due = 0.0
        self.planner = LocalPlanner(st)
        self.tick_s = 1.0 / st.tick_hz
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._scan: ScanData | None = None
        self._state: VehicleState | None = None
        self._seq = 0
        self._target_seq = -1
        self._mode: str | None = None

    # ------------------------------------------------------------- inputs (Zenoh threads)
    def on_scan(self, s: msg.Scan, key: str) -> None:
        with self._lock:
            # +inf beams (no return) are free up to range_max: a scan of nothing but them is
            # a fresh scan of open ground, not a missing one
            self._scan = ScanData(np.asarray(s.angles, np.float64), np.asarray(s.ranges, np.float64),
                                  s.stamp, s.range_max if s.range_max > 0 else math.inf)
        self._wake.set()

    def on_state(self, s: msg.VehicleState, key: str) -> None:
        with self._lock:
            self._state = VehicleState(np.asarray(s.position, float), np.asarray(s.velocity, float),
                                       s.yaw, s.stamp)

    def on_path(self, p: msg.Path, key: str) -> None:
        with self._lock:
            verdict = self.planner.set_path(p.points, seq=p.seq, stamp=p.stamp, altitude=p.z)
        if verdict.accepted:
            self.count("paths_accepted")
            self.log.info("path #%d accepted (%d points, %s)", p.seq, len(p.points), verdict.reason)
        else:
            self.reject("path", f"#{p.seq}: {verdict.reason}")

    def on_target(self, t: msg.LocalTarget, key: str) -> None:
        with self._lock:
            if t.seq <= self._target_seq:
                self.reject("target", f"#{t.seq}: not newer than #{self._target_seq}")
                return
            self._target_seq = t.seq
            what = self.planner.set_direct_target(np.asarray(t.position, float) if t.active else None)
        self.count("targets")
        self.log.info("operator target #%d: %s", t.seq, what)

    def on_link(self, up: bool, _t: float) -> None:
        with self._lock:
            tr = self.planner.update_link(up, time.time())
        if tr is not None:
            (self.log.info if up else self.log.warning)(
                "ground link %s; policy now %s", "up" if up else "LOST",
                "following the path" if up else self.planner.config.policy.on_link_lost.value)

    # ------------------------------------------------------------- loop
    def run(self) -> None:
        while not self.stopping.is_set():
            fresh = self._wake.wait(self.tick_s)
            self._wake.clear()
            with self._lock:
                scan = None
                if fresh:                      # a new scan: hand it over exactly once
                    scan, self._scan = self._scan, None
                state = self._state
                out = self.planner.step(scan, state, time.time())
                hist = msg.Histogram(**self.planner.histogram_fields(out)) if scan is not None else None
            self._seq += 1
            self.setpoint_pub.put(msg.Setpoint(
                seq=self._seq, velocity=(out.vx, out.vy, out.vz), yaw_rate=out.yaw_rate,
                ttl_s=out.ttl_s, mode=out.wire_mode, reason=out.reason[:512]))
            now = time.monotonic()
            if now >= self._progress_due:
                self._progress_due = now + 1.0 / self.settings.progress_hz
                self.progress_pub.put(msg.Progress(
                    seq=self._seq, mode=out.wire_mode,
                    stalled_s=min(out.stalled_s, 1e6) if math.isfinite(out.stalled_s) else 0.0))
            if hist is not None:
                self.hist_pub.put(hist)
            self.detail = f"{out.wire_mode}: {out.reason[:120]}"
            if out.mode.value != self._mode:      # why the vehicle stopped or went on, once per change
                self.log.info("mode %s -> %s: %s", self._mode or "start", out.mode.value, out.reason[:200])
                self._mode = out.mode.value

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        st = self.planner.stats
        out.update(rejected_scans=st.rejected_scans, rejected_states=st.rejected_states,
                   rejected_paths=st.rejected_paths, invalid_returns=st.invalid_returns,
                   no_return_beams=st.no_return_beams, steps=st.steps)
        return out
