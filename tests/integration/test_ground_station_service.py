"""The ground station service for real: router + `zenav run ground_station` + an aiohttp
WebSocket client in the test.  Token enforcement on a non-default bind, server-side
validation of everything the page sends, goals and commands reaching Zenoh, map deltas and
the full-map fetch after a gap."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import aiohttp
import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.services.ground_station.view import unrle_cells
from zenav.testing import free_port, wait_for, wait_port

pytestmark = pytest.mark.slow          # real router + service processes: 5-15 s each

K = Keys("uav1")
TOKEN = "integration-token-0123456789"


def _start_gs(procs: Any, router_port: int, port: int, *extra: str) -> Any:
    return procs.start("run", "ground_station", "--connect", f"tcp/127.0.0.1:{router_port}",
                       "--set", f"services.ground_station.port={port}",
                       "--set", "services.ground_station.period_s=0.05", *extra, name="gs")


async def _recv_until(ws: aiohttp.ClientWebSocketResponse, pred: Any, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("no matching event")
        msg = await ws.receive(timeout=left)
        if msg.type != aiohttp.WSMsgType.TEXT:
            raise ConnectionError(f"socket closed: {msg.type}")
        ev = json.loads(msg.data)
        if pred(ev):
            return ev


def _run(coro: Any) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 60))


@pytest.mark.timeout(60)
def test_non_loopback_bind_needs_a_token(procs, router_port) -> None:
    port = free_port()
    p = _start_gs(procs, router_port, port, "--set", 'services.ground_station.host="127.0.0.2"')
    assert p.wait(timeout=30) != 0
    assert "token" in procs.output(p)

    p = _start_gs(procs, router_port, port, "--set", 'services.ground_station.host="127.0.0.2"',
                  "--set", f'services.ground_station.token="{TOKEN}"')
    deadline = time.monotonic() + 20
    import socket
    while True:
        try:
            socket.create_connection(("127.0.0.2", port), timeout=0.2).close()
            break
        except OSError:
            assert time.monotonic() < deadline and p.poll() is None, procs.output(p)
            time.sleep(0.1)
    base = f"http://127.0.0.2:{port}"

    async def check() -> None:
        # unsafe=True: aiohttp's client keeps cookies of IP-address hosts only when told to
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as s:
            for path in ("/", "/static/app.js", f"/?token={TOKEN[:-1]}x"):
                async with s.get(base + path) as r:
                    assert r.status == 401, path
            with pytest.raises(aiohttp.WSServerHandshakeError) as ei:
                await s.ws_connect(base + "/ws")
            assert ei.value.status == 401
            async with s.get(f"{base}/?token={TOKEN}") as r:      # sets the cookie
                assert r.status == 200 and "zenav" in await r.text()
            async with s.get(base + "/static/app.js") as r:       # cookie is enough now
                assert r.status == 200
            async with s.get(base + "/favicon.ico") as r:         # was a 404 in every log
                assert r.status == 200 and r.headers["Content-Type"].startswith("image/svg+xml")
        async with aiohttp.ClientSession() as s:
            with pytest.raises(aiohttp.WSServerHandshakeError) as ei:   # a foreign page
                await s.ws_connect(f"{base}/ws?token={TOKEN}", origin="http://evil.example")
            assert ei.value.status == 403
            async with s.ws_connect(f"{base}/ws?token={TOKEN}") as ws:
                hello = await _recv_until(ws, lambda e: e["t"] == "hello")
                assert hello["vehicles"] == ["uav1"]

    _run(check())


@pytest.mark.timeout(90)
def test_page_requests_validated_and_bridged(procs, router_port, bus_factory) -> None:
    port = free_port()
    gs = _start_gs(procs, router_port, port)
    wait_port(port, 30)
    bus = bus_factory(router_port)
    goals: list[m.Goal] = []
    bus.subscribe(K.goal, m.Goal, lambda g, k: goals.append(g))
    commands: list[m.Command] = []

    def fc(cmd: m.Command | None) -> m.CommandReply:
        assert cmd is not None
        commands.append(cmd)
        if cmd.action == "arm":
            return m.CommandReply(action="arm", success=False, reason="pre-arm: no GPS lock")
        return m.CommandReply(action=cmd.action, success=True)

    grids: list[int] = []

    def grid_query(_: None) -> list[m.MapTiles]:
        """The mapper's answer: the whole map as tiles, in parts (here 3 parts of 2 tiles)."""
        grids.append(1)
        tiles = [(ix, iy, np.zeros((2, 2), np.int8)) for ix in (-1, 0, 1) for iy in (-1, 0)]
        return [m.MapTiles(seq=7, epoch=42, resolution=0.5, tile=2, part=i, parts=3,
                           tiles=tiles[2 * i:2 * i + 2]) for i in range(3)]

    state_pub = bus.publisher(K.fc_state, m.VehicleState)
    map_pub = bus.publisher(K.map_grid, m.GridDelta, bulk=True)
    status_pub = bus.publisher(K.path_status, m.PlanStatus)
    assert wait_for(lambda: bus.alive(K.health("ground_station"), 0.5), 30), procs.output(gs)

    async def scenario() -> None:
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
            await _recv_until(ws, lambda e: e["t"] == "hello")
            # ---- invalid requests: an error reply each, the socket stays usable
            bad = ['{"op":"goal","id":1,"x":"north","y":0}', "garbage", '{"op":"command","id":2,"action":"disarm"}',
                   '{"op":"goal","id":3,"x":1,"y":2,"z":1000}', '{"op":"select","vehicle":"../etc"}',
                   '{"op":"select","vehicle":"uav9"}']
            for frame in bad:
                await ws.send_str(frame)
                r = await _recv_until(ws, lambda e: e["t"] == "reply")
                assert r["ok"] is False and r["error"], frame
            await ws.send_bytes(b"\x00\x01")
            r = await _recv_until(ws, lambda e: e["t"] == "reply")
            assert not r["ok"] and "binary" in r["error"]
            # ---- a command with nobody answering: refused with the reason
            await ws.send_str('{"op":"command","id":4,"action":"hold"}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 4, 20)
            assert not r["ok"] and "no answer" in r["error"]
            bus.queryable(K.fc_command, m.Command, fc, name="fc")
            bus.queryable(K.map_grid, None, grid_query, name="grid")
            await asyncio.sleep(0.5)
            await ws.send_str('{"op":"command","id":5,"action":"land"}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 5, 20)
            assert r["ok"] and r["action"] == "land"
            await ws.send_str('{"op":"command","id":6,"action":"arm"}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 6, 20)
            assert not r["ok"] and "GPS" in r["error"]
            await ws.send_str('{"op":"command","id":7,"action":"takeoff","altitude":2.5}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 7, 20)
            assert r["ok"]
            # ---- a goal reaches mission/goal; a refusal comes back
            await ws.send_str('{"op":"goal","id":8,"x":3.25,"y":-1.5}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 8)
            assert r["ok"] and r["z"] == pytest.approx(1.8)
            assert wait_for(lambda: goals, 5)
            status_pub.put(m.PlanStatus(goal_id=r["goal_id"], state="refused", reason="goal in obstacle"))
            pl = await _recv_until(ws, lambda e: e["t"] == "plan")
            assert pl["state"] == "refused" and pl["goal_id"] == r["goal_id"]
            # goal ids are small numbers that follow every goal id seen (they were timestamps)
            assert r["goal_id"] < 1000
            status_pub.put(m.PlanStatus(goal_id=41, state="ok", reason="another station's goal"))
            await _recv_until(ws, lambda e: e["t"] == "plan" and e["goal_id"] == 41)
            await ws.send_str('{"op":"goal","id":9,"x":3.0,"y":-1.0}')
            r2 = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 9)
            assert r2["ok"] and r2["goal_id"] == 42, r2
            # ---- another vehicle (a replayed recording's, whose name sorts first) appears: a
            # fresh page still opens on this station's own vehicle
            m_pub = bus.publisher(Keys("aaa-replay").fc_state, m.VehicleState)
            m_pub.put(m.VehicleState(mode="GUIDED", position=(0, 0, 1)))
            await _recv_until(ws, lambda e: e["t"] == "vehicles" and "aaa-replay" in e["vehicles"])
            async with s.ws_connect(f"http://127.0.0.1:{port}/ws") as ws2:
                hello = await _recv_until(ws2, lambda e: e["t"] == "hello")
                assert hello["vehicle"] == "uav1" and "aaa-replay" in hello["vehicles"], hello
            # ---- state and map deltas flow to the page
            state_pub.put(m.VehicleState(mode="LAND", armed=True, position=(1, 2, 3)))
            st = await _recv_until(ws, lambda e: e["t"] == "state")
            assert st["mode"] == "LAND" and st["position"] == [1, 2, 3]
            assert await asyncio.get_running_loop().run_in_executor(
                None, wait_for, lambda: grids, 15), "no full-grid query (retried every 5 s)"
            got: set[tuple[int, int]] = set()
            while len(got) < 6:                      # every part of the answer reaches the page
                ev = await _recv_until(ws, lambda e: e["t"] == "map" and e["seq"] == 7, 10)
                assert ev["kind"] == "full" and ev["epoch"] == 42
                got |= {(t[0], t[1]) for t in ev["tiles"]}
            assert got == {(ix, iy) for ix in (-1, 0, 1) for iy in (-1, 0)}
            tile = np.full((2, 2), 100, np.int8)
            map_pub.put(m.GridDelta(seq=8, base_seq=7, epoch=42, resolution=0.5, tile=2,
                                    tiles=[(1, 1, tile)]))
            ev = await _recv_until(ws, lambda e: e["t"] == "map" and e["seq"] == 8, 15)
            assert ev["kind"] == "delta" and ev["tiles"][0][:2] == [1, 1]
            assert unrle_cells(ev["tiles"][0][2], 4).tolist() == [100] * 4
            await ws.send_str('{"op":"ping","id":9}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply" and e["id"] == 9)
            assert r["ok"]
            # ---- an oversized frame is refused with a reason; a flood is rate limited
            await asyncio.sleep(1.1)
            await ws.send_str('{"op":"ping","id":10,"pad":"' + "x" * 8000 + '"}')
            r = await _recv_until(ws, lambda e: e["t"] == "reply")
            assert not r["ok"] and "exceeds" in r["error"]
            for i in range(40):
                await ws.send_str(json.dumps({"op": "ping", "id": 100 + i}))
            answers = [await _recv_until(ws, lambda e: e["t"] == "reply") for _ in range(40)]
            assert any(a["ok"] for a in answers)
            assert any(not a["ok"] and "slow down" in a["error"] for a in answers)

    _run(scenario())
    assert goals[0].x == 3.25 and goals[0].y == -1.5 and goals[0].source == "ground_station"
    assert [c.action for c in commands] == ["land", "arm", "takeoff"]
    assert commands[2].altitude == 2.5
    assert grids, "the service fetched the full grid (vehicle appeared / gap)"
    assert gs.poll() is None, procs.output(gs)
    # the flood's refusals are counted, and logged a few lines at most, not one per request
    refused_lines = [x for x in procs.output(gs).splitlines() if "page request refused" in x]
    assert 1 <= len(refused_lines) <= 4, refused_lines
