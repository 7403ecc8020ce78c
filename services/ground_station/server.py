"""The web server of the ground station: static page + one WebSocket per page (aiohttp).

It knows nothing of Zenoh: a :class:`Backend` gives it the vehicles, their views and the
operator actions; the Zenoh side pushes page events with :meth:`PageServer.publish` (thread
safe).  aiohttp runs on its own thread and event loop.  Each page has an :class:`Outbox`
flushed every ``period_s`` (:class:`.settings.GroundStationSettings`), so a fast topic never floods a slow browser.

Routes: ``GET /`` (index.html), ``GET /static/<file>``, ``GET /ws`` (WebSocket).  With a
token configured (see :mod:`auth`), all three require it.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from zenav.log import RateLimited
from zenav.services.ground_station import auth
from zenav.services.ground_station import protocol as proto
from zenav.services.ground_station.settings import GroundStationSettings
from zenav.services.ground_station.view import Outbox, VehicleView

STATIC = Path(__file__).resolve().parent / "static"
MAX_CLIENTS = 32
MAX_REQUESTS_PER_S = 20


class Backend(Protocol):
    """What the page server needs from the Zenoh side."""

    def vehicles(self) -> list[str]: ...
    def default_vehicle(self) -> str: ...
    def view(self, vehicle: str) -> VehicleView: ...
    def lock(self) -> threading.Lock: ...
    def send_goal(self, vehicle: str, req: proto.GoalReq) -> dict[str, Any]: ...
    def send_command(self, vehicle: str, req: proto.CommandReq) -> dict[str, Any]: ...
    def request_full_map(self, vehicle: str) -> None: ...


@dataclass(eq=False)
class Client:
    ws: web.WebSocketResponse
    vehicle: str
    outbox: Outbox = field(default_factory=Outbox)
    sent: int = 0
    rejected: int = 0
    window_start: float = 0.0
    window_count: int = 0

    def over_rate(self, now: float, limit: int = MAX_REQUESTS_PER_S) -> bool:
        """True when this page sent more than ``limit`` requests in the current second."""
        if now - self.window_start >= 1.0:
            self.window_start, self.window_count = now, 0
        self.window_count += 1
        return self.window_count > limit


class PageServer:
    """Serves the page and bridges page events; start() / stop() from any thread."""

    def __init__(self, backend: Backend, host: str = GroundStationSettings.host,
                 port: int = GroundStationSettings.port, token: str | None = None,
                 period_s: float = GroundStationSettings.period_s,
                 log: logging.Logger | None = None,
                 count: Callable[[str], None] | None = None):
        self.token = auth.check_bind(host, token)
        self.backend, self.host, self.port, self.period_s = backend, host, int(port), period_s
        self.log = log or logging.getLogger("zenav.ground_station")
        self.rlog = RateLimited(self.log, interval_s=5.0)   # refusals: one line per 5 s, with a count
        self.count = count or (lambda name: None)
        self.clients: set[Client] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout_s: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._run, name="ground-station-http", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("web server did not start")
        if self._error is not None:
            raise RuntimeError(f"web server failed to start on {self.host}:{self.port}: "
                               f"{self._error}") from self._error

    def _run(self) -> None:
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported through start()
            self._error = exc
            self._ready.set()
        finally:
            self.loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        app = web.Application(middlewares=[self._auth_mw], client_max_size=64 * 1024)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        # browsers ask for /favicon.ico whatever the page links (it was a 404 in every log)
        app.router.add_get("/favicon.ico", lambda _r: web.FileResponse(STATIC / "favicon.svg",
                                                                        headers={"Content-Type": "image/svg+xml"}))
        app.router.add_static("/static/", STATIC, show_index=False, follow_symlinks=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        if self.port == 0:
            self.port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        self._ready.set()
        ticker = asyncio.ensure_future(self._tick())
        await self._stop.wait()
        ticker.cancel()
        for c in list(self.clients):
            await c.ws.close()
        await self._runner.cleanup()

    def stop(self) -> None:
        if self.loop is not None and self._stop is not None and not self.loop.is_closed():
            try:
                self.loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    # ------------------------------------------------------------------ events in
    def publish(self, vehicle: str, events: list[dict[str, Any]]) -> None:
        """From any thread: queue events for the pages showing ``vehicle`` ("*": every page)."""
        if not events or self.loop is None or self.loop.is_closed():
            return
        try:
            self.loop.call_soon_threadsafe(self._fanout, vehicle, events)
        except RuntimeError:   # loop closing
            pass

    def _fanout(self, vehicle: str, events: list[dict[str, Any]]) -> None:
        for c in self.clients:
            if c.vehicle == vehicle or vehicle == "*":
                for e in events:
                    c.outbox.put(e)
                if c.outbox.need_full_map:
                    self._queue_full_map(c)

    def _queue_full_map(self, c: Client) -> None:
        from zenav.services.ground_station.view import full_map_events
        with self.backend.lock():
            view = self.backend.view(c.vehicle)
            events = full_map_events(c.vehicle, view.map, view.page_tiles)
        c.outbox.need_full_map = False
        for ev in events:
            c.outbox.put(ev)

    async def _tick(self) -> None:
        while True:
            await asyncio.sleep(self.period_s)
            for c in list(self.clients):
                if len(c.outbox):
                    await self._flush(c)

    async def _flush(self, c: Client) -> None:
        for ev in c.outbox.drain():
            try:
                await c.ws.send_str(proto.dumps(ev))
                c.sent += 1
            except (ConnectionError, RuntimeError, ValueError) as exc:
                self.count("ws_send_error")
                self.log.debug("send failed: %r", exc)
                return

    # ------------------------------------------------------------------ http
    @web.middleware
    async def _auth_mw(self, request: web.Request, handler: Callable[[web.Request], Awaitable[Any]]) -> Any:
        presented = auth.presented_tokens(request.query, request.cookies, request.headers)
        if not auth.token_ok(self.token, presented):
            self.count("rejected.http_token")
            return web.Response(status=401, text="401: this ground station needs its token "
                                "(open the URL the service printed, with ?token=...)\n")
        resp = await handler(request)
        if self.token and isinstance(resp, web.StreamResponse) and not isinstance(
                resp, web.WebSocketResponse) and request.query.get("token"):
            resp.set_cookie(auth.COOKIE, self.token, httponly=True, samesite="Strict")
        return resp

    async def _index(self, request: web.Request) -> web.StreamResponse:
        resp = web.FileResponse(STATIC / "index.html")
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["Content-Security-Policy"] = (
            "default-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data:; "
            "style-src 'self'; script-src 'self'; frame-ancestors 'none'")
        resp.headers["X-Content-Type-Options"] = "nosniff"
        return resp

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not auth.origin_ok(request.headers.get("Origin"), request.headers.get("Host")):
            self.count("rejected.ws_origin")
            return web.Response(status=403, text="403: foreign origin\n")
        if len(self.clients) >= MAX_CLIENTS:
            return web.Response(status=503, text="503: too many pages open\n")
        # frames up to 64 KiB get a validation error reply; larger ones close the socket
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        vehicles = self.backend.vehicles()
        want = request.query.get("vehicle")
        vehicle = want if want in vehicles else self.backend.default_vehicle()
        c = Client(ws, vehicle)
        self.clients.add(c)
        self.count("ws_connect")
        try:
            await ws.send_str(proto.dumps({"t": "hello", "vehicles": vehicles, "vehicle": vehicle,
                                           "period_s": self.period_s}))
            await self._send_snapshot(c)
            async for frame in ws:
                if frame.type == WSMsgType.TEXT:
                    await self._on_text(c, frame.data)
                elif frame.type == WSMsgType.BINARY:
                    await self._refuse(c, proto.ProtocolError("binary frames are not accepted"))
                elif frame.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(c)
        return ws

    async def _send_snapshot(self, c: Client) -> None:
        if not c.vehicle:
            return
        with self.backend.lock():
            events = self.backend.view(c.vehicle).snapshot()
        for ev in events:
            await c.ws.send_str(proto.dumps(ev))

    async def _refuse(self, c: Client, err: proto.ProtocolError) -> None:
        c.rejected += 1
        self.count("rejected.page_request")
        # a page over its rate would log a line per request (hundreds a second): rate-limited,
        # the count of the suppressed ones on the next line; the counter has every one
        self.rlog(logging.INFO, "refused", "page request refused", error=str(err))
        await c.ws.send_str(proto.dumps(proto.reply(err.req_id, False, error=str(err))))

    async def _on_text(self, c: Client, text: str) -> None:
        if c.over_rate(asyncio.get_running_loop().time()):
            await self._refuse(c, proto.ProtocolError(
                f"more than {MAX_REQUESTS_PER_S} requests per second; slow down"))
            return
        try:
            req = proto.parse_request(text)
        except proto.ProtocolError as err:
            await self._refuse(c, err)
            return
        if isinstance(req, proto.Select):
            if req.vehicle not in self.backend.vehicles():
                await self._refuse(c, proto.ProtocolError(f"unknown vehicle {req.vehicle!r}"))
                return
            c.vehicle = req.vehicle
            c.outbox.drain()
            await c.ws.send_str(proto.dumps({"t": "selected", "vehicle": c.vehicle}))
            await self._send_snapshot(c)
        elif isinstance(req, proto.MapFull):
            self._queue_full_map(c)
            self.backend.request_full_map(c.vehicle)
        elif isinstance(req, proto.Ping):
            await c.ws.send_str(proto.dumps(proto.reply(req.id, True, pong=True)))
        elif not c.vehicle:
            await self._refuse(c, proto.ProtocolError("no vehicle selected", getattr(req, "id", None)))
        elif isinstance(req, proto.GoalReq):
            self._spawn(c, self.backend.send_goal, req)
        elif isinstance(req, proto.CommandReq):
            self._spawn(c, self.backend.send_command, req)

    def _spawn(self, c: Client, fn: Callable[[str, Any], dict[str, Any]], req: Any) -> None:
        """Run a (blocking, Zenoh) operator action off the loop; the reply goes to the page
        when it is done, while the page's other requests keep being served."""
        loop = asyncio.get_running_loop()
        vehicle = c.vehicle

        async def run() -> None:
            try:
                r = await loop.run_in_executor(None, fn, vehicle, req)
            except Exception as exc:  # a backend bug answers the page, never kills the socket
                self.count("handler_error.page_action")
                r = proto.reply(req.id, False, error=f"internal error: {exc!r}")
            if not c.ws.closed:
                await c.ws.send_str(proto.dumps(r))

        task = loop.create_task(run())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
