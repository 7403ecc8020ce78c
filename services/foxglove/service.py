"""Foxglove service shell: every vehicle's messages, live, over the Foxglove WebSocket protocol.

Settings: ``[services.foxglove]``, :class:`.settings.FoxgloveSettings`.  Run it as ``zenav
foxglove`` (or ``zenav run foxglove``, or add it to a profile's services) and open
``ws://127.0.0.1:8765`` in Foxglove; deploy/foxglove/zenav-layout.json arranges the panels.

Keys: ``FoxgloveService.interface``: every key of every vehicle (decoded and validated by the
bus), and ``map/grid`` queries for a vehicle's full map when it is first seen and after a gap
in its deltas, as the global planner and the ground station do.  The conversion is
:class:`zenav.foxglove.Converter` (the same one ``zenav export --foxglove`` uses); the
WebSocket server is the foxglove-sdk's.  Zenoh's callbacks only queue; one thread converts and
logs, another fetches maps.  A client that subscribes late gets the latched state (map, path,
goal, airframe, trajectory, plan status) at once, not at its next change.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from typing import Any

import foxglove

from zenav import messages as msg
from zenav.foxglove import Channels, Converter
from zenav.interface import Queries, Subscribes
from zenav.keys import Keys
from zenav.occupancy import fetch_map
from zenav.service import Service, add_listen_arguments, listen_overrides
from zenav.services.foxglove.settings import FoxgloveSettings

MAP_RETRY_S = 5.0


class FoxgloveService(Service):
    name = "foxglove"
    settings_class = FoxgloveSettings
    interface = (
        Subscribes("everything", msg.all_types().values(), handler="on_message", name="all", vehicles="all",
                   doc="every message of every vehicle, converted for Foxglove"),
        Queries("map_grid", vehicles="all", doc="a vehicle's full map when first seen and after a gap"),
    )

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_listen_arguments(p, FoxgloveSettings, "the WebSocket server")

    @classmethod
    def config_overrides(cls, a: argparse.Namespace) -> list[str]:
        return listen_overrides("foxglove", a)

    def configure(self) -> None:
        st: FoxgloveSettings = self.settings
        self._q: queue.Queue[tuple[str, Any, Any]] = queue.Queue(st.max_queue)
        self._map_q: queue.Queue[str | None] = queue.Queue()
        self.conv = Converter(map_period_s=st.map_period_s, map_max_cells=st.map_max_cells,
                              trajectory_period_s=st.trajectory_period_s, scans_levelled=st.scans_levelled,
                              max_vehicles=st.max_vehicles, vehicles=st.vehicles, on_error=self._error)
        self.context = foxglove.Context()
        self.channels = Channels(self.context, on_error=self._error)
        self.server = foxglove.start_server(name=f"zenav {self.host_cfg.host}", host=st.host, port=st.port,
                                            context=self.context, server_listener=_Listener(self))
        self._map_thread = threading.Thread(target=self._map_worker, name="map-fetch", daemon=True)
        self._map_thread.start()
        self.detail = f"ws://{st.host}:{self.server.port}"
        self.log.info("foxglove: open ws://%s:%d in Foxglove", st.host, self.server.port)

    def _error(self, what: str, why: str) -> None:
        self.rlog(logging.WARNING, f"convert.{what}", "cannot convert for foxglove", what=what, reason=why)

    # ------------------------------------------------------------------ Zenoh side (be quick)
    def on_message(self, m: msg.Message, key: str) -> None:
        try:
            self._q.put_nowait(("msg", key, m))
        except queue.Full:
            self.count("dropped")

    # ------------------------------------------------------------------ the converter's thread
    def run(self) -> None:
        while not self.stopping.is_set():
            try:
                kind, what, payload = self._q.get(timeout=0.2)
            except queue.Empty:
                kind = ""
            if kind == "msg":
                self._send(self.conv.convert(what, payload))
            elif kind == "map":
                self._send(self.conv.full_map(what, payload))
            elif kind == "subscribed":
                self.channels.resend(what)
            self._send(self.conv.due(time.time()))
            for vehicle in self.conv.wants_full_map(time.monotonic(), MAP_RETRY_S):
                self._map_q.put(vehicle)

    def _send(self, outs: list[Any]) -> None:
        for o in outs:
            self.channels.log(o)

    def _map_worker(self) -> None:
        """Fetch full maps (a query on map/grid, answered in parts) for the converter."""
        while True:
            vehicle = self._map_q.get()
            if vehicle is None:
                return
            try:
                answer = fetch_map(self.bus, Keys(vehicle).map_grid, timeout_s=3.0)
            except Exception as exc:  # the session closing or the router gone: asked again later
                self.rlog(logging.WARNING, "mapquery", "map query failed", error=repr(exc))
                answer = None
            if answer is not None and not self.stopping.is_set():
                self.count("map_full_fetched")
                self._q.put(("map", vehicle, answer))

    def health_counters(self) -> dict[str, int]:
        out = super().health_counters()
        out.update({k: int(v) for k, v in dict(self.conv.counters).items()})      # copies: another
        out.update({f"channels.{k}": int(v) for k, v in dict(self.channels.counters).items()})  # thread counts
        out["channels"] = len(self.channels)
        return out

    def on_subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic`` (the SDK's thread): its latched state goes again."""
        try:
            self._q.put_nowait(("subscribed", topic, None))
        except queue.Full:
            self.count("dropped")

    def shutdown(self) -> None:
        self._map_q.put(None)
        self.server.stop()


class _Listener:
    """The SDK's server listener (``foxglove.websocket.ServerListener``): subscriptions only."""

    def __init__(self, svc: FoxgloveService):
        self.svc = svc

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.svc.on_subscribed(channel.topic)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """Nothing to undo (the SDK stops sending by itself); without it the SDK logs an
        error per channel when a client leaves."""
