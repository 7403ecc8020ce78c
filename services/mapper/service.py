"""mapper service shell: lidar scans (+ autopilot odometry) -> SLAM pose and occupancy grid.

Keys: ``MapperService.interface`` (``zenav status --all`` and docs/architecture.md list it):
``slam/pose`` per scan (recoverable after a link outage), ``map/grid`` as deltas of changed
tiles within a link budget (bulk; see tiles.TilePublisher), ``slam/correction`` after a loop
closure, and the whole published map as its tiles, in samples of bounded size, on a query on
``map/grid``.

The SLAM is :class:`~.backend.GraphSlam`: the Hector front end and the loop-closing pose graph.
``slam/pose`` is the corrected pose; the published map is the corrected map (the graph's
live map): each keyframe is drawn into it from its optimised pose, and after a loop closure
that moved keyframes by more than ``backend.redraw_shift_m`` the whole map is drawn again
from the optimised poses (at most every ``redraw_interval_s``, on a thread of its own while
the SLAM goes on).  The changed tiles go out as
ordinary deltas; once all of them are out, ``slam/correction`` says how far and where the map
moved, and at which map seq the corrected map is complete.

Settings: ``[services.mapper]``, :class:`.settings.MapperSettings` (the SLAM front end's keys, the
map publisher's, the shell's; sub-tables ``matcher``, ``grid``, ``backend`` and ``backend.window``).
The data folder is :func:`zenav.config.data_dir` (``$ZENAV_DATA``, else ``~/.local/share/zenav``).

The SLAM (numba kernels) is imported, configured and resumed by ``load()``, after the
liveliness token: a restarted mapper is back at once, and the scans that arrive meanwhile
queue for it.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from zenav import messages as msg
from zenav.config import data_dir
from zenav.interface import Publishes, Serves, Subscribes
from zenav.service import Service
from zenav.services.mapper.odometry import OdometryGate
from zenav.services.mapper.settings import MapperSettings
from zenav.services.mapper.tiles import TilePublisher

if TYPE_CHECKING:
    from zenav.services.mapper.backend import Correction, GraphSlam, RedrawJob

#: scans over which the median CPU time per scan is taken (health counter scan_cpu_us_median)
CPU_WINDOW = 100


#: slam/correction goes out once the corrected map's tiles are all sent, or after this long
CORRECTION_ANNOUNCE_MAX_S = 15.0
#: keyframes carried by slam/correction (thinned evenly; the message's limit)
CORRECTION_TRAJECTORY_MAX = 4096


class MapperService(Service):
    name = "mapper"
    settings_class = MapperSettings
    interface = (
        Publishes("slam_pose", msg.Pose, attr="pose_pub", cache=1000),
        Publishes("slam_correction", msg.SlamCorrection, attr="correction_pub", cache=1),
        Publishes("map_grid", msg.GridDelta, attr="delta_pub", bulk=True),
        Subscribes("scan", msg.Scan, handler="on_scan"),
        Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("use_odometry", True),
                   doc="odometry: each scan's prior"),
        Serves("map_grid", None, handler="on_grid_query", name="grid", doc="the whole map as tiles, in parts"),
    )
    settings: MapperSettings

    def configure(self) -> None:
        self.tiles: TilePublisher | None = None             # load() makes it, for the SLAM's grid
        self._cpu_us: deque[int] = deque(maxlen=CPU_WINDOW)
        sf = self.settings.state_file or f"mapper-{self.keys.vehicle}.npz"
        self.state_file = Path(sf) if Path(sf).is_absolute() else data_dir() / sf
        self.slam: GraphSlam | None = None
        self._last_redraw = -math.inf
        self._announce: tuple[Correction, float] | None = None   # redrawn, not yet announced
        self._redraw_job: RedrawJob | None = None                # drawing on its thread
        self._correction_seq = 0
        self.scans: queue.Queue[msg.Scan] = queue.Queue(maxsize=50)
        self.odometry = OdometryGate(self.settings.use_odometry)      # fc/state -> each scan's prior
        self._lock = threading.Lock()
        self._pose_seq = 0

    def load(self) -> None:
        """The SLAM settings (numba kernels behind them) and the saved map, after the token:
        scans queue meanwhile, and a query finds no map yet, as before the first delta."""
        from zenav.services.mapper.persist import load_graph_state
        st = self.settings
        self.slam_cfg = st.slam_config()
        self.tiles = TilePublisher(st.finest_resolution, st.grow_chunk, epoch=time.time_ns() // 1_000_000,
                                   config=st.publish_config())
        if st.resume and self.state_file.exists():
            try:
                slam = load_graph_state(self.state_file, self.slam_cfg, st.backend,
                                        draw_map=True, keep_trajectory=False)
                self.tiles.prime(slam.live_map)              # receivers query it whole
                self.log.info("resumed the map from %s (%d scans, %d keyframes, %d loop closures)",
                              self.state_file, slam.scans_processed, len(slam.node_front), slam.loop_closures)
                self.slam = slam
            except (OSError, ValueError) as exc:
                self.log.error("cannot resume from %s (%s): starting a new map", self.state_file, exc)

    # ------------------------------------------------------------- inputs (Zenoh threads)
    def on_scan(self, s: msg.Scan, key: str) -> None:
        try:
            self.scans.put_nowait(s)
        except queue.Full:                    # SLAM lags: drop the oldest, keep the newest
            self.count("scans_dropped_backlog")
            try:
                self.scans.get_nowait()
                self.scans.put_nowait(s)
            except (queue.Empty, queue.Full):
                pass

    def on_state(self, s: msg.VehicleState, key: str) -> None:
        with self._lock:
            self.odometry.state(s.stamp, s.position[0], s.position[1], s.yaw)

    def on_grid_query(self, _req: None) -> list[msg.MapTiles] | None:
        """The published map (what the deltas built) in parts; None before the first delta."""
        return None if self.tiles is None else self.tiles.answer()

    # ------------------------------------------------------------- loop
    def run(self) -> None:
        next_pub = time.monotonic() + self.settings.publish_period_s
        next_save = time.monotonic() + self.settings.save_period_s
        while not self.stopping.is_set():
            try:
                scan = self.scans.get(timeout=0.1)
            except queue.Empty:
                scan = None
            if scan is not None:
                self._process(scan)
            now = time.monotonic()
            self._redraw(now)
            if now >= next_pub:
                next_pub = now + self.settings.publish_period_s
                self._publish_map()
            if now >= next_save:
                next_save = now + self.settings.save_period_s
                self._save()

    def _process(self, s: msg.Scan) -> None:
        with self._lock:
            v = self.odometry.for_scan(s.stamp, map_begun=self.slam is not None)
        if v.counter:
            self.count(v.counter)
        if v.skip:
            return
        odom = v.pose
        if self.slam is None:
            # The first scan defines the map frame: the autopilot's pose when it has one, so
            # the map, slam/pose, fc/state, goals and paths share one frame.
            from zenav.services.mapper.backend import GraphSlam
            start = odom if odom is not None else (0.0, 0.0, 0.0)
            self.slam = GraphSlam(self.slam_cfg, self.settings.backend, initial_pose=start, draw_map=True,
                                  keep_trajectory=False)
            self.log.info("new map at pose (%.2f, %.2f, %.1f deg)", start[0], start[1], math.degrees(start[2]))
        prior = odom if self.settings.use_odometry else None
        t0 = time.thread_time()
        pose, quality, _updated = self.slam.process(np.asarray(s.ranges), np.asarray(s.angles), s.stamp,
                                                    odom_prior=prior, max_range=s.range_max)
        self._cpu_us.append(int((time.thread_time() - t0) * 1e6))
        if not quality.ok:
            self.reject("scan_match", quality.reason)
            if quality.score == 0.0 and quality.n_points == 0:
                return                        # the scan itself was refused: no pose for it
        self._pose_seq += 1
        self.pose_pub.put(msg.Pose(seq=self._pose_seq, x=float(pose[0]), y=float(pose[1]),
                                   yaw=float(math.remainder(pose[2], 2 * math.pi)),
                                   quality=float(min(max(quality.score, 0.0), 1.0)), scan_stamp=s.stamp))

    def _redraw(self, now: float) -> None:
        """Draw the corrected map again after a loop closure moved it: paced, on a thread of
        its own (the SLAM goes on meanwhile), swapped in here once drawn."""
        slam = self.slam
        if slam is None:
            return
        job = self._redraw_job
        if job is not None:
            if not job.done:
                return
            self._redraw_job = None
            moved = slam.finish_redraw(job)
            self.count("map_redraws")
            if moved is not None:
                self.log.info("loop closure #%d: map redrawn from %d keyframes in %.0f ms (moved up to "
                              "%.2f m, newest pose %.2f m)", moved.loop_closures, moved.keyframes, job.ms,
                              moved.shift_m, moved.newest_shift_m)
                self._announce = (moved, now + CORRECTION_ANNOUNCE_MAX_S)
            return
        if now - self._last_redraw < self.settings.redraw_interval_s or not slam.redraw_due:
            return
        self._last_redraw = now
        self._redraw_job = slam.redraw_job()
        threading.Thread(target=self._redraw_job.run, name="mapper-redraw", daemon=True).start()

    def _publish_map(self) -> None:
        if self.slam is None or self.tiles is None:
            return
        g = self.slam.live_map
        now = time.monotonic()
        delta = self.tiles.collect(g, now)
        if delta is not None:
            self.delta_pub.put(delta)
            self.count("map_deltas")
            cpu = self._cpu_median_us()
            self.detail = (f"map {g.n_tiles} tiles ({(self.slam.maps.nbytes + g.nbytes) / 1e6:.1f} MB), seq {delta.seq}, "
                           f"{self.slam.scans_processed} scans, {self.slam.loop_closures} loop closures, "
                           f"cpu/scan {cpu / 1000:.1f} ms")
        if self._announce is not None and (self.tiles.waiting == 0 or now >= self._announce[1]):
            self._announce_correction(self._announce[0])
            self._announce = None

    def _announce_correction(self, c: Correction) -> None:
        traj = np.asarray(self.slam.est, dtype=np.float32).reshape(-1, 3)
        if len(traj) > CORRECTION_TRAJECTORY_MAX:
            traj = traj[np.linspace(0, len(traj) - 1, CORRECTION_TRAJECTORY_MAX).astype(np.int64)]
        traj = traj.copy()
        traj[:, 2] = np.remainder(traj[:, 2] + math.pi, 2 * math.pi) - math.pi
        self._correction_seq += 1
        self.correction_pub.put(msg.SlamCorrection(
            seq=self._correction_seq, loop_closures=c.loop_closures, keyframes=c.keyframes,
            shift_m=c.shift_m, newest_shift_m=c.newest_shift_m, region=c.region,
            map_seq=self.tiles.seq, closed_at=c.closed_at, trajectory=traj))
        self.count("corrections_announced")

    def _cpu_median_us(self) -> int:
        return int(np.median(self._cpu_us)) if self._cpu_us else 0

    def _save(self) -> None:
        if self.slam is None:
            return
        from zenav.services.mapper.persist import save_state
        try:
            self.state_file.parent.mkdir(parents=True, exist_ok=True)
            save_state(self.slam, self.state_file)
            self.count("saves")
        except OSError as exc:
            self.rlog(40, "save", "cannot save the map", path=str(self.state_file), error=str(exc))

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        if self.slam is not None:
            out["scans_processed"] = self.slam.scans_processed
            out["map_updates"] = self.slam.map_updates
            out["scan_cpu_us_median"] = self._cpu_median_us()     # CPU per scan, last CPU_WINDOW scans
            live = self.slam.live_map
            # allocated tiles + index: the front end's levels and the corrected map
            out["map_bytes"] = self.slam.maps.nbytes + (live.nbytes if live is not None else 0)
            out["map_tiles"] = live.n_tiles if live is not None else self.slam.maps.finest.n_tiles
            for k, v in self.slam.rejected.items():
                out[f"slam_rejected.{k}"] = int(v)
            s = self.slam
            out["keyframes"] = len(s.node_front)
            out["loop_closures"] = s.loop_closures
            out["loop_searches"] = s.loop_searches
            for k, v in s.loop_rejected.items():
                out[f"loop_rejected.{k}"] = int(v)
            out["odometry_disagreements"] = s.disagreements
            out["last_correction_mm"] = int(round(s.last_correction_m * 1000))
            out["redraw_ms_last"] = int(round(s.redraw_ms[-1])) if s.redraw_ms else 0
            recent = s.optimisation_ms[-CPU_WINDOW:]
            out["optimisation_us_median"] = int(np.median(recent) * 1000) if recent else 0
        if self.tiles is not None:
            out["map_published_bytes"] = self.tiles.sent_bytes    # compressed, what a query answers
            out["map_delta_bytes"] = self.tiles.bytes_sent        # tile payload sent so far
            out["map_tiles_waiting"] = self.tiles.waiting         # held back by the link budget
        return out

    def shutdown(self) -> None:
        if getattr(self, "slam", None) is None:
            return
        self._save()
        if self.settings.export_dir:
            from zenav.services.mapper.persist import export_map_server, export_png
            d = self.host_cfg.resolve(self.settings.export_dir)
            d.mkdir(parents=True, exist_ok=True)
            grid = self.slam.corrected_map(levels=1).finest
            export_map_server(grid, d / "map.yaml")
            export_png(grid, d / "map.png")
            self.log.info("map exported to %s", d)
