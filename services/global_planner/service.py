"""global_planner service shell: map + vehicle position + goal -> ``path/global``.

Keys: subscribes ``map/grid`` (deltas; the full grid by query on start and after a gap),
``fc/state`` or ``slam/pose`` (vehicle position), ``mission/goal``, ``local/setpoint``
(a local planner stuck in a VFH trap asks for a replan through ``stalled_s``); watches the
vehicle link (``health/router-onboard``); publishes ``path/global`` (with a sequence number)
and ``path/status`` (ok, or the precise refusal: goal outside the map, inside an obstacle,
unreachable, budget exhausted).

Config ``[services.global_planner]`` (defaults):
    planner = "modified_rrt_star_smart"   inflation_radius_m = 1.05 (vehicle radius 0.55
                                          + 0.5 m clearance)         unknown_as = "free"
    occupied_threshold = 50   budget_s = 0.5   seed = 0
    plan_slack_m = 0.3        plans keep this much more than the inflation where they can; only
                              entering the inflation itself counts as "blocked" (hysteresis)
    explore_margin_m = 15.0   a goal up to this far beyond the mapped area is planned towards
                              through unknown (= free) space; farther is "outside the map"
    explore_pad_m = 3.0       unknown space kept around the goal and the vehicle
    pose_source = "fc_state" | "slam"      stalled_replan_s = 8.0     peer = "onboard"
    replan.deviation_m = 2.0  replan.min_interval_s = 1.0  (see replan.ReplanConfig)

All core calls happen on one worker thread: Zenoh callbacks only queue their input, so a
plan that takes its whole budget never blocks Zenoh.
"""

from __future__ import annotations

import queue
import time
from dataclasses import fields
from typing import Any

import numpy as np

from zenav import config as zconfig
from zenav import messages as msg
from zenav.gridsync import MapCopy
from zenav.link import LinkMonitor
from zenav.service import Service
from zenav.services.global_planner.core import REASON_NO_MAP, REASON_NO_POSE, GlobalPlannerCore, PlannerSettings
from zenav.services.global_planner.problem import (
    REASON_GOAL_BLOCKED,
    REASON_GOAL_OUTSIDE,
    REASON_START_BLOCKED,
    REASON_START_OUTSIDE,
    REASON_UNREACHABLE,
    Budget,
)
from zenav.services.global_planner.replan import Reason, ReplanConfig

#: vehicle radius (Tarot S1000 class, 0.55 m) + the 0.5 m clearance the mission requires;
#: the local planner's VFH keeps its own, larger margin (radius + 0.6 m)
INFLATION_M = 1.05

#: failures that are the goal's fault (refused) rather than the planner's (failed)
REFUSALS = {REASON_GOAL_OUTSIDE, REASON_GOAL_BLOCKED, REASON_UNREACHABLE, REASON_START_OUTSIDE,
            REASON_START_BLOCKED}
WAITING = {REASON_NO_MAP, REASON_NO_POSE}


def settings_from(cfg: dict[str, Any]) -> PlannerSettings:
    rp = dict(cfg.get("replan", {}))
    zconfig.check_keys(rp, [f.name for f in fields(ReplanConfig)], "services.global_planner.replan")
    return PlannerSettings(planner=str(cfg.get("planner", "modified_rrt_star_smart")),
                           inflation_radius_m=float(cfg.get("inflation_radius_m", INFLATION_M)),
                           unknown_as=cfg.get("unknown_as", "free"),
                           occupied_threshold=int(cfg.get("occupied_threshold", 50)),
                           budget=Budget(max_time_s=float(cfg.get("budget_s", 0.5))),
                           plan_slack_m=float(cfg.get("plan_slack_m", 0.3)),
                           replan=ReplanConfig(**rp), seed=int(cfg.get("seed", 0)))


class GlobalPlannerService(Service):
    name = "global_planner"
    setting_keys = frozenset({"planner", "inflation_radius_m", "unknown_as", "occupied_threshold", "budget_s",
                              "plan_slack_m", "replan", "seed", "stalled_replan_s", "explore_margin_m",
                              "explore_pad_m", "pose_source", "peer"})

    def configure(self) -> None:
        self.settings = settings_from(self.cfg)
        self.core = GlobalPlannerCore(self.settings)
        self.path_pub = self.bus.publisher(self.keys.path, msg.Path, cache=1)   # late joiners get the last
        self.status_pub = self.bus.publisher(self.keys.path_status, msg.PlanStatus)
        self.map = MapCopy()
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=1000)
        self.goal: msg.Goal | None = None
        self.waiting = False                  # a goal waits for the first map / position
        self.stalled_replan_s = float(self.cfg.get("stalled_replan_s", 8.0))
        self._stall_asked = False
        self._recheck_at: float | None = None
        self.last_xy: tuple[float, float] | None = None
        self.explore_margin_m = float(self.cfg.get("explore_margin_m", 15.0))
        self.explore_pad_m = float(self.cfg.get("explore_pad_m", 3.0))
        src = self.cfg.get("pose_source", "fc_state")
        if src == "slam":
            self.bus.subscribe(self.keys.slam_pose, msg.Pose, lambda p, k: self._put("pose", (p.x, p.y)))
        elif src == "fc_state":
            self.bus.subscribe(self.keys.fc_state, msg.VehicleState,
                               lambda s, k: self._put("pose", s.position[:2]))
        else:
            raise ValueError(f"services.global_planner.pose_source {src!r}: use fc_state or slam")
        self.bus.subscribe(self.keys.map_grid, msg.GridDelta, lambda d, k: self._put("delta", d))
        # recover: a restarted planner fetches the operator's current goal from the publisher's cache
        self.bus.subscribe(self.keys.goal, msg.Goal, lambda g, k: self._put("goal", g), recover=True)
        self.bus.subscribe(self.keys.setpoint, msg.Setpoint, lambda s, k: self._put("setpoint", s))
        self.link = LinkMonitor(self.bus, self.keys, str(self.cfg.get("peer", "onboard")),
                                on_change=lambda up, t: up and self._put("link", None), log=self.log)

    def _put(self, kind: str, item: Any) -> None:
        try:
            self.inbox.put_nowait((kind, item))
        except queue.Full:
            self.count("inbox_overflow")

    # ------------------------------------------------------------- worker
    def run(self) -> None:
        last_fetch = -1e9
        while not self.stopping.is_set():
            if not self.map.ready and time.monotonic() - last_fetch > 2.0:
                # No grid yet (the mapper starts later, or its first answer was lost): ask again.
                last_fetch = time.monotonic()
                if self._fetch_full_grid() and self._map_changed(time.time(), None):
                    self._plan()
            if self._recheck_at is not None and time.monotonic() >= self._recheck_at:
                # A blocked path or a stray found within min_interval_s of the last replan was
                # rate-limited, not forgotten: look again now.
                self._recheck_at = None
                if self.map.ready and self._map_changed(time.time(), None):
                    self._plan()
            try:
                kind, item = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            replan = self._apply(kind, item)
            # Coalesce what queued up meanwhile (pose at 10+ Hz, map deltas): one plan for all.
            while True:
                try:
                    kind, item = self.inbox.get_nowait()
                except queue.Empty:
                    break
                replan = self._apply(kind, item) or replan
            if replan:
                self._plan()

    def _apply(self, kind: str, item: Any) -> bool:
        now = time.time()
        if kind == "pose":
            self.last_xy = (float(item[0]), float(item[1]))
            d = self._noted(self.core.set_pose(self.last_xy, now))
            return d.replan or self._retry_waiting()
        if kind == "delta":
            if not self.map.apply(item):
                self.count("map_gaps")
                if not self._fetch_full_grid():
                    return False
                return self._map_changed(now, None)
            return self._map_changed(now, self.map.changed_bounds(item))
        if kind == "goal":
            prev, self.goal = self.goal, item
            self._stall_asked = False
            new = prev is None or prev.goal_id != item.goal_id
            if new and self.map.ready:
                self._map_changed(now, None)          # the planning area follows the goal
            d = self.core.set_goal((item.x, item.y), now)
            if new:
                self.status_pub.put(msg.PlanStatus(goal_id=item.goal_id, state="planning"))
                self.log.info("goal #%d (%.2f, %.2f)", item.goal_id, item.x, item.y)
            return d.replan or new      # a new goal always gets an answer; a re-send only if needed
        if kind == "link":
            return self.core.link_returned(now).replan
        if kind == "setpoint":
            return self._stalled(item)
        return False

    def _map_changed(self, now: float, bounds: Any) -> bool:
        assert self.map.cells is not None
        cells, origin = self._planning_grid()
        d = self._noted(self.core.set_map(cells, self.map.resolution, origin, now, changed_region=bounds))
        return d.replan or self._retry_waiting()

    def _planning_grid(self) -> tuple[np.ndarray, tuple[float, float]]:
        """The mapper's grid, grown with unknown cells to take in the goal and the vehicle
        (plus ``explore_pad_m``) when unknown space counts as free: a goal beyond the mapped
        area but within ``explore_margin_m`` of it is explored towards, not refused.  A goal
        farther out stays outside the map and is refused."""
        cells, (ox, oy), res = self.map.cells, self.map.origin, self.map.resolution
        assert cells is not None
        if self.settings.unknown_as != "free" or self.goal is None:
            return cells, (ox, oy)
        h, w = cells.shape
        x0, y0, x1, y1 = ox, oy, ox + w * res, oy + h * res
        gx, gy, m = self.goal.x, self.goal.y, self.explore_margin_m
        if not (x0 - m <= gx <= x1 + m and y0 - m <= gy <= y1 + m):
            return cells, (ox, oy)
        pad = self.explore_pad_m
        pts = [(gx, gy)] + ([tuple(self.last_xy)] if self.last_xy is not None else [])
        nx0 = min([x0] + [p[0] - pad for p in pts])
        ny0 = min([y0] + [p[1] - pad for p in pts])
        nx1 = max([x1] + [p[0] + pad for p in pts])
        ny1 = max([y1] + [p[1] + pad for p in pts])
        left, bottom = int(np.ceil((x0 - nx0) / res)), int(np.ceil((y0 - ny0) / res))
        right, top = int(np.ceil((nx1 - x1) / res)), int(np.ceil((ny1 - y1) / res))
        if not (left or bottom or right or top):
            return cells, (ox, oy)
        grown = np.pad(cells, ((bottom, top), (left, right)), constant_values=-1)
        return grown, (ox - left * res, oy - bottom * res)

    def _noted(self, d: Any) -> Any:
        if d.reason is Reason.RATE_LIMITED and self._recheck_at is None:
            self._recheck_at = time.monotonic() + self.settings.replan.min_interval_s
        return d

    def _retry_waiting(self) -> bool:
        return self.waiting and self.goal is not None

    def _stalled(self, sp: msg.Setpoint) -> bool:
        """The local planner follows without progress (a VFH trap): replan once per stall."""
        if sp.stalled_s < self.stalled_replan_s:
            self._stall_asked = False
            return False
        if self._stall_asked or self.goal is None:
            return False
        self._stall_asked = True
        self.count("stall_replans")
        self.log.info("local planner stalled for %.1f s: replanning", sp.stalled_s)
        return True

    def _fetch_full_grid(self) -> bool:
        grids = self.bus.query(self.keys.map_grid, None, msg.Grid, timeout_s=2.0)
        if not grids:
            return False
        self.map.set_full(max(grids, key=lambda g: g.seq))
        self.count("full_grids")
        return True

    def _plan(self) -> None:
        out = self.core.plan(time.time())
        goal_id = self.goal.goal_id if self.goal is not None else 0
        r = out.result
        if r.success:
            self.waiting = False
            z = self.goal.z if self.goal is not None else 1.8
            self.path_pub.put(msg.Path(seq=out.seq, goal_id=goal_id, points=r.path, z=z,
                                       planner=self.settings.planner, cost_m=float(r.cost)))
            self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state="ok", path_seq=out.seq,
                                               reason=f"{out.trigger}: {len(r.path)} points, {r.cost:.2f} m, "
                                                      f"{r.nodes} nodes, {r.time_s * 1000:.0f} ms"))
            self.count("paths")
            self.detail = f"path #{out.seq} ({out.trigger}) {r.cost:.1f} m"
            self.log.info("path #%d for goal #%d (%s): %.2f m, %d nodes, %.0f ms", out.seq, goal_id,
                          out.trigger, r.cost, r.nodes, r.time_s * 1000)
            return
        code = r.reason_code
        if code in WAITING:
            self.waiting = True
            if self.goal is not None:
                self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state="planning", reason=r.reason[:512]))
            return
        state = "refused" if code in REFUSALS else "failed"
        self.count(f"plans_{state}")
        self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state=state, reason=r.reason[:512]))
        self.detail = f"goal #{goal_id} {state}: {r.reason[:100]}"
        self.log.warning("goal #%d %s: %s", goal_id, state, r.reason)

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        out["bad_maps"] = self.core.bad_maps
        out["map_deltas_applied"] = self.map.applied
        return out

    def shutdown(self) -> None:
        link = getattr(self, "link", None)
        if link is not None:
            link.close()
