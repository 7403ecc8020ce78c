"""Ground station service shell: Zenoh <-> the operator's web page.

Settings: ``[services.ground_station]``, :class:`.settings.GroundStationSettings`.

Keys: ``GroundStationService.interface`` (``zenav status --all`` and docs/architecture.md list
it).  It listens to every key of every vehicle and the liveliness tokens of every service; it
sends ``mission/goal`` puts and ``fc/command`` queries of the selected vehicle on operator
request, and ``map/grid`` queries when a vehicle's map has a gap.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
from typing import Any

from zenav import commands
from zenav import keys as zkeys
from zenav import messages as msg
from zenav.bus import Publisher
from zenav.interface import Publishes, Queries, Subscribes, Watches
from zenav.keys import Keys
from zenav.occupancy import fetch_map
from zenav.service import Service, add_listen_arguments, listen_overrides
from zenav.services.ground_station import protocol as proto
from zenav.services.ground_station.auth import AuthError
from zenav.services.ground_station.server import PageServer
from zenav.services.ground_station.settings import GroundStationSettings
from zenav.services.ground_station.view import VehicleView

MAP_RETRY_S = 5.0


class GroundStationService(Service):
    name = "ground_station"
    settings_class = GroundStationSettings
    interface = (
        Subscribes("everything", msg.all_types().values(), handler="_on_message", name="all",
                   vehicles="all", doc="state, poses, scans, setpoints, paths, map deltas, health"),
        Watches("health_all", handler="_on_alive", vehicles="all"),
        Publishes("goal", msg.Goal, attr="goal_pub", cache=1, per_vehicle=True, doc="on operator request"),
        Queries("fc_command", msg.Command, vehicles="all", doc="on operator request"),
        Queries("map_grid", vehicles="all", doc="when a vehicle's map has a gap"),
    )

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_listen_arguments(p, GroundStationSettings, "the web page")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        return listen_overrides("ground_station", a)

    # ------------------------------------------------------------------ setup
    def configure(self) -> None:
        st: GroundStationSettings = self.settings
        self._lock = threading.Lock()
        self.views: dict[str, VehicleView] = {}
        self.max_vehicles = st.max_vehicles
        self.command_timeout_s = st.command_timeout_s
        self.goal_z = st.goal_z
        self._goal_pubs: dict[str, Publisher[msg.Goal]] = {}
        self._last_goal_id = 0
        self._map_q: queue.Queue[str | None] = queue.Queue()
        self._map_pending: set[str] = set()
        self.configured = list(st.vehicles)
        for v in self.configured or [self.keys.vehicle]:
            self._view(v)
        token = st.token
        if not token and st.token_file:
            token = self.host_cfg.resolve(st.token_file).read_text().strip()
        try:
            self.server = PageServer(self, host=st.host, port=st.port, token=token or None,
                                     period_s=st.period_s, log=self.log, count=self.count)
        except AuthError as exc:
            raise RuntimeError(str(exc)) from None
        self._map_thread = threading.Thread(target=self._map_worker, name="map-fetch", daemon=True)
        self._map_thread.start()
        self.server.start()
        self.detail = f"page on {self.server.host}:{self.server.port}"
        self.log.info("ground station page: http://%s:%d/%s", self.server.host, self.server.port,
                      " (token required)" if self.server.token else "")

    # ------------------------------------------------------------------ Backend protocol
    def vehicles(self) -> list[str]:
        with self._lock:
            return sorted(self.views)

    def default_vehicle(self) -> str:
        """What a page without ``?vehicle=`` opens on: this host's vehicle, else the first one
        configured, else the first seen in name order ("" with none).  Not simply the first
        name: a replayed recording's vehicle (or any other that sorts first) took the page."""
        with self._lock:
            seen = set(self.views)
            for name in [self.keys.vehicle, *self.configured]:
                if name in seen:
                    return name
            return sorted(seen)[0] if seen else ""

    def view(self, vehicle: str) -> VehicleView:
        return self.views[vehicle]

    def lock(self) -> threading.Lock:
        return self._lock

    def send_goal(self, vehicle: str, req: proto.GoalReq) -> dict[str, Any]:
        with self._lock:
            # small numbers an operator can read ("goal 3"), after every goal id seen on the
            # bus (another station's, the mission's, the planner's answers): they were
            # 13-digit timestamps
            gid = self._last_goal_id + 1
            self._last_goal_id = gid
            pub = self._goal_pubs.get(vehicle)
            if pub is None:
                pub = self._goal_pubs[vehicle] = self.publisher_for("goal_pub", vehicle)
        try:
            goal = proto.to_goal(req, gid, self.goal_z)
        except msg.MessageError as exc:
            self.reject("goal", str(exc))
            return proto.reply(req.id, False, error=str(exc))
        if not pub.put(goal):
            return proto.reply(req.id, False, error="goal refused by validation")
        self.count("goals_sent")
        self.log.info("goal %d to %s: (%.2f, %.2f, %.2f)", gid, vehicle, goal.x, goal.y, goal.z)
        return proto.reply(req.id, True, goal_id=gid, x=goal.x, y=goal.y, z=goal.z)

    def send_command(self, vehicle: str, req: proto.CommandReq) -> dict[str, Any]:
        try:
            cmd = proto.to_command(req, self.command_timeout_s)
        except msg.MessageError as exc:
            self.reject("command", str(exc))
            return proto.reply(req.id, False, error=str(exc))
        self.count(f"commands.{req.action}")
        r, attempts = commands.send(self.bus, Keys(vehicle).fc_command, cmd, wait_s=self.command_timeout_s + 1.0)
        if attempts > 1:
            self.count("command_retries", attempts - 1)
        if r is None:
            return proto.reply(req.id, False, action=req.action,
                               error=f"no answer to {req.action} from {vehicle}'s fc_bridge "
                                     f"(is it running?)")
        self.log.info("command %s to %s: %s %s", req.action, vehicle,
                      "ok" if r.success else "REFUSED", r.reason)
        return proto.reply(req.id, r.success, action=r.action, reason=r.reason,
                           **({} if r.success else {"error": r.reason or "refused"}))

    def request_full_map(self, vehicle: str) -> None:
        with self._lock:
            if vehicle in self._map_pending:
                return
            self._map_pending.add(vehicle)
        self._map_q.put(vehicle)

    # ------------------------------------------------------------------ Zenoh side
    def _view(self, vehicle: str) -> VehicleView | None:
        """The view of ``vehicle``, created on first sight (bounded); call with or without lock."""
        v = self.views.get(vehicle)
        if v is None:
            try:
                zkeys.check_name(vehicle, "vehicle name")
            except zkeys.KeyNameError:
                return None
            if len(self.views) >= self.max_vehicles:
                self.count("rejected.too_many_vehicles")
                return None
            v = self.views[vehicle] = VehicleView(vehicle)
            if hasattr(self, "server"):
                self.server.publish("*", [{"t": "vehicles", "vehicles": sorted(self.views)}])
            self.request_full_map_later(vehicle)
        return v

    def request_full_map_later(self, vehicle: str) -> None:
        self._map_pending.add(vehicle)
        self._map_q.put(vehicle)

    def _on_message(self, m: msg.Message, key: str) -> None:
        try:
            vehicle = zkeys.parse(key)[0]
        except zkeys.KeyNameError:
            self.reject("key", key)
            return
        with self._lock:
            view = self._view(vehicle)
            if view is None:
                return
            events = view.on_message(m)
            gap = view.map.needs_full and isinstance(m, msg.GridDelta)
            if isinstance(m, (msg.Goal, msg.PlanStatus, msg.Path)):
                self._last_goal_id = max(self._last_goal_id, int(m.goal_id))
        self.server.publish(vehicle, events)
        if gap:
            self.count("map_gaps")
            self.request_full_map(vehicle)

    def _on_alive(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        if len(parts) != 4:
            return
        vehicle, service = parts[1], parts[3]
        with self._lock:
            view = self._view(vehicle)
            if view is None:
                return
            ev = view.on_health(service, alive)
        self.server.publish(vehicle, [ev])

    def _map_worker(self) -> None:
        """Fetch full maps (query on map/grid, answered in parts) for vehicles whose map has a gap."""
        while not self.stopping.is_set():
            try:
                vehicle = self._map_q.get(timeout=MAP_RETRY_S)
            except queue.Empty:
                with self._lock:
                    waiting = [v for v, view in self.views.items() if view.map.needs_full]
                for v in waiting:
                    self.request_full_map(v)
                continue
            if vehicle is None:
                return
            try:
                answer = fetch_map(self.bus, Keys(vehicle).map_grid, timeout_s=3.0)
            except Exception as exc:  # session closing or the router gone: retry later
                self.rlog(logging.WARNING, "mapquery", "map query failed", error=repr(exc))
                answer = None
            with self._lock:
                self._map_pending.discard(vehicle)
                view = self.views.get(vehicle)
                applied = answer is not None and view is not None and view.set_full_map(answer)
                events = []
                if applied and view is not None:
                    from zenav.services.ground_station.view import full_map_events
                    events = full_map_events(vehicle, view.map, view.page_tiles)
            if events:
                self.count("map_full_fetched")
                self.server.publish(vehicle, events)

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        out["pages"] = len(self.server.clients)
        return out

    def shutdown(self) -> None:
        self._map_q.put(None)
        self.server.stop()
