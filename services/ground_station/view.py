"""What the page shows, per vehicle (pure core: zenav messages in, JSON-able events out).

:class:`VehicleView` keeps the latest of everything for one vehicle (state, pose and trail,
path, plan status, setpoint, histogram, scan points in the world frame, map, service health)
and turns each message into a page event.  :meth:`VehicleView.snapshot` is what a page gets
when it selects the vehicle.  :class:`Outbox` is one page's send queue: it coalesces
high-rate kinds (only the newest state / scan / histogram is worth sending to a slow page)
while keeping every map delta, and falls back to one full map when deltas pile up.

Events (server -> page), all with ``"vehicle"``:
    state      VehicleState fields (mode, armed, battery, links, position, yaw, ...)
    pose       {x, y, yaw, z, src}           best pose: src vehicle_state (fc/state), else pose (slam/pose), else sim_truth
    trail      {points: [[x, y], ...]}       (snapshot only; the page extends it from poses)
    path       {seq, goal_id, points, planner, cost_m}
    plan       {goal_id, state, code, reason, path_seq}   path/status: the planner's typed outcome
                                             (code, e.g. goal_blocked) and its reason text
    setpoint   {velocity, yaw_rate, mode, reason}
    progress   {mode, stalled_s}
    histogram  {alpha, magnitudes, blocked, chosen, target}
    scan       {points: [[x, y], ...]}       world frame, at most MAX_SCAN_POINTS
    map        {kind: full|delta, epoch, seq, base_seq, resolution, tile, part, parts,
                tiles: [[ix, iy, run-length cells], ...]}
               the sparse map's tiles on the world-anchored lattice (see zenav.occupancy):
               tile (ix, iy) covers [ix, ix+1) * tile * resolution m east (same north);
               cells as base64 of (int8 value, uint8 run length - 1) pairs, row-major
               from the south row.  A full map comes in parts (part 0 replaces the page's
               map); a delta applies to the map base_seq of the same epoch.
    health     {services: {name: {alive, state, host, uptime_s, detail}}}
    goal       {goal_id, x, y, z}            a goal sent (by any ground station)
    slam       {seq, loop_closures, keyframes, shift_m, newest_shift_m, region, age_from}
               the last slam/correction: how many loop closures the mapper has made and how
               far the last correction moved the map (``age_from``: its stamp, epoch s)
"""

from __future__ import annotations

import base64
import math
import time
from collections import deque
from typing import Any

import numpy as np

from zenav import messages as m
from zenav.occupancy import MapCopy

MAX_SCAN_POINTS = 720
TRAIL_LEN = 2000
TRAIL_MIN_STEP_M = 0.05
POSE_SOURCES = (m.VehicleState.TYPE, m.Pose.TYPE, m.SimTruth.TYPE)   # best first
POSE_STALE_S = 1.0
COALESCED = ("state", "pose", "setpoint", "progress", "histogram", "scan", "health", "plan", "path", "goal", "slam")
MAX_PENDING_DELTAS = 64
FULL_MAP_PART_TILES = 1024     # tiles per page event of a full map
STATE_FIELDS = ("seq", "armed", "mode", "landed", "position", "velocity", "yaw", "yaw_rate",
                "battery_v", "battery_pct", "gps_ok", "ekf_ok", "autopilot", "fc_link",
                "ground_link", "statustext")


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def rle_cells(cells: np.ndarray) -> str:
    """A tile's int8 cells (row-major) as base64 of (value, run length - 1) byte pairs."""
    flat = np.ascontiguousarray(cells, dtype=np.int8).ravel()
    if flat.size == 0:
        return ""
    starts = np.concatenate(([0], np.flatnonzero(flat[1:] != flat[:-1]) + 1))
    lengths = np.diff(np.concatenate((starts, [flat.size])))
    reps = (lengths + 255) // 256                           # runs longer than 256 are split
    vals = np.repeat(flat[starts], reps)
    lens = np.full(int(reps.sum()), 256, dtype=np.int64)
    last = np.cumsum(reps) - 1
    lens[last] = lengths - (reps - 1) * 256
    out = np.empty(2 * len(vals), dtype=np.uint8)
    out[0::2] = vals.view(np.uint8)
    out[1::2] = (lens - 1).astype(np.uint8)
    return base64.b64encode(out.tobytes()).decode()


def unrle_cells(text: str, n: int) -> np.ndarray:
    """Inverse of :func:`rle_cells` (tests, tools): ``n`` int8 cells."""
    raw = np.frombuffer(base64.b64decode(text), dtype=np.uint8)
    out = np.repeat(raw[0::2].view(np.int8), raw[1::2].astype(np.int64) + 1)
    if out.size != n:
        raise ValueError(f"{out.size} cells, expected {n}")
    return out


class PageTiles:
    """The page encoding of each tile of a :class:`MapCopy`, made once per tile version."""

    def __init__(self) -> None:
        self._cache: dict[tuple[int, int], tuple[np.ndarray, str]] = {}

    def encode(self, key: tuple[int, int], cells: np.ndarray) -> str:
        hit = self._cache.get(key)
        if hit is not None and hit[0] is cells:     # tiles are replaced, never written to
            return hit[1]
        text = rle_cells(cells)
        self._cache[key] = (cells, text)
        return text

    def clear(self) -> None:
        self._cache.clear()


def tile_event(vehicle: str, kind: str, mc: MapCopy, base_seq: int,
               tiles: list[list[Any]], part: int = 0, parts: int = 1) -> dict[str, Any]:
    return {"t": "map", "vehicle": vehicle, "kind": kind, "epoch": int(mc.epoch or 0),
            "seq": int(mc.seq or 0), "base_seq": int(base_seq), "resolution": float(mc.resolution),
            "tile": int(mc.tile), "part": int(part), "parts": int(parts), "tiles": tiles}


def full_map_events(vehicle: str, mc: MapCopy, page: PageTiles | None = None,
                    part_tiles: int = FULL_MAP_PART_TILES) -> list[dict[str, Any]]:
    """The whole map as page events of at most ``part_tiles`` tiles ([] before a map)."""
    if not mc.ready:
        return []
    enc = page or PageTiles()
    items = [[ix, iy, enc.encode((ix, iy), c)] for (ix, iy), c in sorted(mc.tiles.items())]
    chunks = [items[i:i + part_tiles] for i in range(0, len(items), part_tiles)]
    return [tile_event(vehicle, "full", mc, int(mc.seq or 0), c, i, len(chunks))
            for i, c in enumerate(chunks)]


def scan_points(scan: m.Scan, x: float, y: float, yaw: float,
                max_points: int = MAX_SCAN_POINTS) -> list[list[float]]:
    """Valid returns of a scan in the world frame (sensor at (x, y) facing ``yaw``)."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    a = np.asarray(scan.angles, dtype=np.float64)
    ok = (r > max(scan.range_min, 1e-3)) & (r <= scan.range_max)
    r, a = r[ok], a[ok]
    if len(r) > max_points:
        idx = np.linspace(0, len(r) - 1, max_points).astype(int)
        r, a = r[idx], a[idx]
    px = x + r * np.cos(yaw + a)
    py = y + r * np.sin(yaw + a)
    return np.round(np.stack([px, py], axis=1), 3).tolist()


class VehicleView:
    """Everything the page shows about one vehicle."""

    def __init__(self, name: str, clock: Any = time.monotonic):
        self.name = name
        self.clock = clock
        self.map = MapCopy()
        self.page_tiles = PageTiles()
        self.latest: dict[str, dict[str, Any]] = {}
        self.trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_LEN)
        self.pose: tuple[float, float, float, float] | None = None    # x, y, yaw, z
        self._pose_seen: dict[str, float] = {}
        self.health: dict[str, dict[str, Any]] = {}

    # ------------------------------------------------------------------ pose
    def _pose_source_ok(self, src: str) -> bool:
        """Use ``src`` unless a better source was seen recently."""
        now = self.clock()
        self._pose_seen[src] = now
        for better in POSE_SOURCES[:POSE_SOURCES.index(src)]:
            t = self._pose_seen.get(better)
            if t is not None and now - t < POSE_STALE_S:
                return False
        return True

    def _pose_event(self, src: str, x: float, y: float, yaw: float, z: float) -> dict[str, Any] | None:
        if not self._pose_source_ok(src):
            return None
        self.pose = (x, y, yaw, z)
        if not self.trail or math.hypot(x - self.trail[-1][0], y - self.trail[-1][1]) >= TRAIL_MIN_STEP_M:
            self.trail.append((_r(x), _r(y)))
        ev = {"t": "pose", "vehicle": self.name, "x": _r(x), "y": _r(y), "yaw": _r(yaw, 4),
              "z": _r(z), "src": src}
        self.latest["pose"] = ev
        return ev

    # ------------------------------------------------------------------ messages
    def on_message(self, msg: m.Message) -> list[dict[str, Any]]:
        """Page events for one zenav message of this vehicle (after a ``GridDelta``, check
        ``map.needs_full``: a gap means the full grid must be fetched)."""
        v = self.name
        out: list[dict[str, Any]] = []
        if isinstance(msg, m.VehicleState):
            ev = {"t": "state", "vehicle": v, **{k: getattr(msg, k) for k in STATE_FIELDS}}
            ev["position"] = [_r(c) for c in msg.position]
            ev["velocity"] = [_r(c) for c in msg.velocity]
            self.latest["state"] = ev
            out.append(ev)
            p = self._pose_event(m.VehicleState.TYPE, *msg.position[:2], msg.yaw, msg.position[2])
            if p:
                out.append(p)
        elif isinstance(msg, m.Pose):
            z = self.pose[3] if self.pose else 0.0
            p = self._pose_event(m.Pose.TYPE, msg.x, msg.y, msg.yaw, z)
            if p:
                out.append(p)
        elif isinstance(msg, m.SimTruth):
            p = self._pose_event(m.SimTruth.TYPE, msg.position[0], msg.position[1], msg.yaw, msg.position[2])
            if p:
                out.append(p)
        elif isinstance(msg, m.Path):
            ev = {"t": "path", "vehicle": v, "seq": msg.seq, "goal_id": msg.goal_id,
                  "points": np.round(np.asarray(msg.points, float), 3).tolist(),
                  "planner": msg.planner, "cost_m": _r(msg.cost_m), "z": _r(msg.z)}
            self.latest["path"] = ev
            out.append(ev)
        elif isinstance(msg, m.PlanStatus):
            ev = {"t": "plan", "vehicle": v, "goal_id": msg.goal_id, "state": msg.state,
                  "code": msg.code, "reason": msg.reason, "path_seq": msg.path_seq}
            self.latest["plan"] = ev
            out.append(ev)
        elif isinstance(msg, m.Setpoint):
            ev = {"t": "setpoint", "vehicle": v, "velocity": [_r(c) for c in msg.velocity],
                  "yaw_rate": _r(msg.yaw_rate), "mode": msg.mode, "reason": msg.reason}
            self.latest["setpoint"] = ev
            out.append(ev)
        elif isinstance(msg, m.Progress):
            ev = {"t": "progress", "vehicle": v, "mode": msg.mode, "stalled_s": _r(msg.stalled_s)}
            self.latest["progress"] = ev
            out.append(ev)
        elif isinstance(msg, m.Histogram):
            ev = {"t": "histogram", "vehicle": v, "alpha": msg.alpha,
                  "magnitudes": np.round(np.asarray(msg.magnitudes, float), 3).tolist(),
                  "blocked": np.asarray(msg.blocked, int).tolist(),
                  "chosen": msg.chosen, "target": msg.target,
                  "threshold_low": msg.threshold_low, "threshold_high": msg.threshold_high}
            self.latest["histogram"] = ev
            out.append(ev)
        elif isinstance(msg, m.Scan):
            if self.pose is not None:
                x, y, yaw, _ = self.pose
                ev = {"t": "scan", "vehicle": v, "points": scan_points(msg, x, y, yaw)}
                self.latest["scan"] = ev
                out.append(ev)
        elif isinstance(msg, m.GridDelta):
            before = (self.map.epoch, self.map.seq)
            if self.map.apply(msg):
                if before[0] != self.map.epoch:
                    self.page_tiles.clear()          # a new mapper run: old tiles are gone
                if self.map.seq == msg.seq and (before == (msg.epoch, msg.base_seq)
                                                or msg.base_seq == 0):    # a run's first delta
                    tiles = [[ix, iy, self.page_tiles.encode((ix, iy), self.map.tiles[(ix, iy)])]
                             for ix, iy, _ in msg.tiles]
                    out.append(tile_event(v, "delta", self.map, msg.base_seq, tiles))
                else:                  # kept deltas applied after it: the whole map
                    out.extend(full_map_events(v, self.map, self.page_tiles))
        elif isinstance(msg, m.Goal):
            ev = {"t": "goal", "vehicle": v, "goal_id": msg.goal_id, "x": msg.x, "y": msg.y,
                  "z": msg.z, "source": msg.source}
            self.latest["goal"] = ev
            out.append(ev)
        elif isinstance(msg, m.SlamCorrection):
            ev = {"t": "slam", "vehicle": v, "seq": msg.seq, "loop_closures": msg.loop_closures,
                  "keyframes": msg.keyframes, "shift_m": _r(msg.shift_m), "newest_shift_m": _r(msg.newest_shift_m),
                  "region": [_r(c) for c in msg.region], "age_from": _r(msg.stamp)}
            self.latest["slam"] = ev
            out.append(ev)
        elif isinstance(msg, m.Health):
            out.append(self.on_health(msg.service, True, msg))
        return out

    def set_full_map(self, answer: Any) -> bool:
        """A full map (query answer parts from :func:`zenav.occupancy.fetch_map`); ignored
        when older than what is held of the same mapper run."""
        first = answer[0] if isinstance(answer, (list, tuple)) else answer
        if (self.map.seq is not None and getattr(first, "epoch", None) == self.map.epoch
                and first.seq < self.map.seq):
            return False
        epoch = self.map.epoch
        self.map.set_full(answer)
        if epoch != self.map.epoch:
            self.page_tiles.clear()
        return True

    def on_health(self, service: str, alive: bool, beat: m.Health | None = None) -> dict[str, Any]:
        h = self.health.setdefault(service, {"alive": alive, "state": "", "host": "",
                                             "uptime_s": 0.0, "detail": ""})
        h["alive"] = alive
        if beat is not None:
            h.update(state=beat.state, host=beat.host, uptime_s=_r(beat.uptime_s, 1),
                     detail=beat.detail[:200])
        if not alive:
            h["state"] = "gone"
        ev = {"t": "health", "vehicle": self.name, "services": {k: dict(v) for k, v in self.health.items()}}
        self.latest["health"] = ev
        return ev

    def snapshot(self) -> list[dict[str, Any]]:
        """Everything a page needs when it selects this vehicle, map first."""
        out: list[dict[str, Any]] = full_map_events(self.name, self.map, self.page_tiles)
        out.append({"t": "trail", "vehicle": self.name, "points": [list(p) for p in self.trail]})
        for kind in COALESCED:
            if kind in self.latest:
                out.append(self.latest[kind])
        return out


class Outbox:
    """One page's pending events: coalesced by kind, map deltas kept in order."""

    def __init__(self, max_deltas: int = MAX_PENDING_DELTAS):
        self.max_deltas = max_deltas
        self._latest: dict[str, dict[str, Any]] = {}
        self._order: list[dict[str, Any]] = []     # map events and replies, in order
        self.need_full_map = False
        self.coalesced = 0

    def put(self, ev: dict[str, Any]) -> None:
        t = ev.get("t")
        if t == "map":
            if ev.get("kind") == "full":
                if ev.get("part", 0) == 0:       # a new full map replaces everything queued
                    self._order = [e for e in self._order if e.get("t") != "map"]
                    self.need_full_map = False
                self._order.append(ev)
            elif not self.need_full_map:
                self._order.append(ev)
                if sum(1 for e in self._order if e.get("kind") == "delta") > self.max_deltas:
                    self._order = [e for e in self._order if e.get("t") != "map"]
                    self.need_full_map = True      # the caller sends one full map instead
        elif t in COALESCED and t not in ("plan", "goal", "path"):
            if t in self._latest:
                self.coalesced += 1
            self._latest[t] = ev
        else:
            self._order.append(ev)

    def drain(self) -> list[dict[str, Any]]:
        out = self._order + list(self._latest.values())
        self._order, self._latest = [], {}
        return out

    def __len__(self) -> int:
        return len(self._order) + len(self._latest)
