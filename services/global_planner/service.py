"""global_planner service shell: map + vehicle position + goal -> ``path/global``.

Keys: ``GlobalPlannerService.interface`` (``zenav status --all`` and docs/architecture.md list
it).  ``map/grid`` deltas keep a map copy (the full grid by query on start and after a gap); a
local planner stuck in a VFH trap asks for a replan on ``local/progress`` (``stalled_s``); a
``slam/correction`` is handed to the core once the map copy holds the delta that completes it,
and re-plans if the map moved under the path; the vehicle link coming back re-plans.
``path/status`` carries the state, the typed outcome ``code`` of :class:`~.problem.PlanCode`
and a human-readable reason: refused only for a goal in a known obstacle, not finite or beyond
the mission radius; failed when no way is found now; planning while waiting for map or position.
While the vehicle flies a path that the time budget ended, the worker improves it in idle time
(:meth:`~.core.GlobalPlannerCore.improve`) and publishes a shorter one with trigger ``improved``.

Settings: ``[services.global_planner]``, :class:`~.settings.PlannerSettings` (every default,
unit and range, loaded and checked by the service base before the bus opens: unknown keys and bad
values are refused).  The shell only translates: the core
(:class:`~.core.GlobalPlannerCore`) decides planning windows, refusals and replans.

All core calls happen on one worker thread: Zenoh callbacks only queue their input, so a
plan that takes its whole budget never blocks Zenoh.  The core (scipy, the numba kernels: a
second from their cache, far more on a first compile) is imported and built by ``load()``,
after the liveliness token: a restarted planner is back at once, and what arrives meanwhile
waits in the inbox for it.
"""

from __future__ import annotations

import queue
import time
from typing import TYPE_CHECKING, Any

from zenav import messages as msg
from zenav.interface import LinkTo, Publishes, Queries, Subscribes
from zenav.occupancy import MapCopy, fetch_map
from zenav.service import Service
from zenav.services.global_planner.replan import Reason
from zenav.services.global_planner.settings import PlannerSettings

if TYPE_CHECKING:
    from zenav.services.global_planner.core import GlobalPlannerCore


URGENT = frozenset({"goal", "link", "correction"})
"""Inputs that end a background improvement round: a new goal, the link back, a loop closure.
Poses (10 Hz and more), map deltas and setpoints would end every round long before its budget."""


class GlobalPlannerService(Service):
    name = "global_planner"
    settings_class = PlannerSettings
    settings: PlannerSettings
    interface = (
        Publishes("path", msg.Path, attr="path_pub", cache=1, doc="late joiners get the last"),
        Publishes("path_status", msg.PlanStatus, attr="status_pub"),
        Subscribes("slam_pose", msg.Pose, handler="on_pose", when=("pose_source", "slam")),
        Subscribes("fc_state", msg.VehicleState, handler="on_state", when=("pose_source", "fc_state")),
        Subscribes("map_grid", msg.GridDelta, handler="on_delta"),
        Queries("map_grid", doc="the whole map, on start and after a gap"),
        # recover: a restarted planner fetches the operator's current goal from the publisher's cache
        Subscribes("goal", msg.Goal, handler="on_goal", recover=True),
        Subscribes("progress", msg.Progress, handler="on_progress", doc="a stall asks for a replan"),
        Subscribes("slam_correction", msg.SlamCorrection, handler="on_correction"),
        LinkTo(handler="on_link", doc="the link back re-plans"),
    )

    def configure(self) -> None:
        self.core: GlobalPlannerCore | None = None          # load() builds it
        self.map = MapCopy()
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=1000)
        self._urgent = 0                      # URGENT inputs queued so far (ends an improvement round)
        self.goal: msg.Goal | None = None     # the last goal message received
        self._recheck_at: float | None = None
        self._correction: msg.SlamCorrection | None = None    # received, its map not yet all in

    # Zenoh callbacks: queue the input for the worker thread.
    def on_pose(self, p: msg.Pose, key: str) -> None:
        self._put("pose", (p.x, p.y))

    def on_state(self, s: msg.VehicleState, key: str) -> None:
        self._put("pose", s.position[:2])

    def on_delta(self, d: msg.GridDelta, key: str) -> None:
        self._put("delta", d)

    def on_goal(self, g: msg.Goal, key: str) -> None:
        self._put("goal", g)

    def on_progress(self, p: msg.Progress, key: str) -> None:
        self._put("progress", p)

    def on_correction(self, c: msg.SlamCorrection, key: str) -> None:
        self._put("correction", c)

    def on_link(self, up: bool, t: float) -> None:
        if up:
            self._put("link", None)

    def load(self) -> None:
        """The core, with its compiled planners warmed up (after the token; inputs queue)."""
        from zenav.services.global_planner.core import GlobalPlannerCore
        self.core = GlobalPlannerCore(self.settings)

    def _put(self, kind: str, item: Any) -> None:
        try:
            self.inbox.put_nowait((kind, item))
        except queue.Full:
            self.count("inbox_overflow")
            return
        if kind in URGENT:
            self._urgent += 1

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
                # A blocked path, a stray or a correction found within min_interval_s of the last
                # replan was rate-limited, not forgotten: look again now.
                self._recheck_at = None
                if self.map.ready and (self._map_changed(time.time(), None) | self._corrected(time.time())):
                    self._plan()
            if self.core is not None and self.core.wants_improvement and self.inbox.empty():
                # anytime: improve the path being flown while nothing else needs the planner; an
                # operator's input ends the round at once, poses and map deltas wait for its end
                # (at most improve_budget_s, like the replan rate limit)
                seen = self._urgent
                out = self.core.improve(time.time(), cancel=lambda seen=seen: self._urgent != seen)
                if out is not None:
                    self._publish(out)
                else:
                    self.log.debug("improvement %s", self.core.improve_detail)
                continue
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
            return self._noted(self.core.set_pose((float(item[0]), float(item[1])), now)).replan
        if kind == "delta":
            if not self.map.apply(item):
                if not self.map.needs_full:
                    return False                      # an old or repeated delta: nothing new
                self.count("map_gaps")
                if not self._fetch_full_grid():
                    return False
                return self._map_changed(now, None)
            return self._map_changed(now, self.map.changed_bounds(item)) | self._corrected(now)
        if kind == "goal":
            prev, self.goal = self.goal, item
            new = prev is None or prev.goal_id != item.goal_id
            d = self.core.set_goal((item.x, item.y), now, tag=item)
            if new:
                self.status_pub.put(msg.PlanStatus(goal_id=item.goal_id, state="planning"))
                self.log.info("goal #%d (%.2f, %.2f)", item.goal_id, item.x, item.y)
            return d.replan or new      # a new goal always gets an answer; a re-send only if needed
        if kind == "link":
            return self.core.link_returned(now).replan
        if kind == "correction":
            self._correction = item
            self.count("corrections")
            return self._corrected(now)
        if kind == "progress":
            d = self.core.set_stalled(item.stalled_s, now)
            if d.replan:
                self.count("stall_replans")
                self.log.info("%s: replanning", d.detail)
            return d.replan
        return False

    def _map_changed(self, now: float, bounds: Any) -> bool:
        """Hand the copy itself to the core: it cuts its planning window (and nothing more) out of
        the sparse tiles, now and at every re-plan.  Deltas are applied on this same thread."""
        return self._noted(self.core.set_map_source(self.map, now, changed_region=bounds)).replan

    def _corrected(self, now: float) -> bool:
        """Hand a received correction to the core once the copy holds its map (``map_seq``)."""
        c = self._correction
        if c is None or not self.map.ready or (self.map.seq or 0) < c.map_seq:
            return False
        d = self._noted(self.core.map_corrected(c.region, c.shift_m, now))
        if d.reason is not Reason.RATE_LIMITED:
            self._correction = None
        if d.replan:
            self.count("correction_replans")
            self.log.info("%s: replanning", d.detail)
        return d.replan

    def _noted(self, d: Any) -> Any:
        if d.reason is Reason.RATE_LIMITED and self._recheck_at is None:
            self._recheck_at = time.monotonic() + self.settings.replan.min_interval_s
        return d

    def _fetch_full_grid(self) -> bool:
        answer = fetch_map(self.bus, self.keys.map_grid, timeout_s=2.0)   # all parts, newest
        if not answer:
            return False
        self.map.set_full(answer)
        self.count("full_grids")
        return True

    def _plan(self) -> None:
        self._plan_once()
        if self.core.wants_plan:        # a goal refused on receipt was answered first
            self._plan_once()

    def _plan_once(self) -> None:
        self._publish(self.core.plan(time.time()))

    def _publish(self, out: Any) -> None:
        goal = out.tag if isinstance(out.tag, msg.Goal) else self.goal
        goal_id = goal.goal_id if goal is not None else 0
        r, code = out.result, out.code
        if out.kept:        # blocked beyond the horizon: the new plan goes the same way, or finds none yet
            self.log.debug("path #%d kept (%s, new plan %s): blocked beyond the %.0f m horizon", out.seq,
                           out.trigger, out.code.value, self.settings.replan.blocked_horizon_m)
            return
        if r.success:
            z = goal.z if goal is not None else 1.8
            length = r.length_m
            w = self.core.window
            where = "" if w is None else (f", window {w.bounds[2] - w.bounds[0]:.0f} x {w.bounds[3] - w.bounds[1]:.0f} m "
                                          f"at {w.resolution:.2f} m")
            self.path_pub.put(msg.Path(seq=out.seq, goal_id=goal_id, points=r.path, z=z,
                                       planner=self.settings.planner, cost_m=float(length)))
            self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state="ok", code=code.value, path_seq=out.seq,
                                               reason=f"{out.trigger}: {len(r.path)} points, {length:.2f} m "
                                                      f"(cost {r.cost:.2f}), {r.nodes} nodes, "
                                                      f"{r.time_s * 1000:.0f} ms{where}"))
            self.count("paths")
            self.detail = f"path #{out.seq} ({out.trigger}) {length:.1f} m"
            self.log.info("path #%d for goal #%d (%s): %.2f m, %d nodes, %.0f ms%s", out.seq, goal_id,
                          out.trigger, length, r.nodes, r.time_s * 1000, where)
            return
        state = code.state
        if state == "planning":                 # waiting for a map or a position
            if goal is not None:
                self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state=state, code=code.value,
                                                   reason=r.reason[:512]))
            return
        self.count(f"plans_{state}")
        self.status_pub.put(msg.PlanStatus(goal_id=goal_id, state=state, code=code.value, reason=r.reason[:512]))
        self.detail = f"goal #{goal_id} {state} ({code.value}): {r.reason[:100]}"
        self.log.warning("goal #%d %s (%s): %s", goal_id, state, code.value, r.reason)

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        out["map_deltas_applied"] = self.map.applied
        if self.core is not None:
            out["bad_maps"] = self.core.bad_maps
            out["window_builds"] = self.core.window_builds
            out["wide_windows"] = self.core.wide_windows
            out["slack_fallbacks"] = self.core.slack_fallbacks
            out["paths_kept"] = self.core.kept_paths
            out["paths_improved"] = self.core.improved_paths
            out["improve_rounds"] = self.core.improve_runs
        return out
