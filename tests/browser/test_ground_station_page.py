"""The operator's page in headless Chromium against a running sim.

Real processes through one real router: ``sim`` (pybullet vehicle, emulated ArduCopter,
emulated RPLidar), ``lidar`` (source sim), ``fc_bridge`` (MAVLink to the sim's autopilot),
``mapper`` (the map the page shows, as deltas), ``global_planner`` (the path for the clicked
goal, and the refusal of a goal inside the truck), ``local_planner`` (setpoints, VFH histogram,
following the path), a ``recorder`` (the flight is then exported and plotted) and
``ground_station``.

Chromium is Debian's ``chromium`` driven by Debian's ``chromium-driver`` (Selenium); nothing
is downloaded at test time.  The page is checked through its DOM and ``window.zenav`` state,
and a screenshot is saved (``ZENAV_SCREENSHOT`` names the file; default in tmp_path).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zenav import messages as m
from zenav.keys import Keys
from zenav.recording.mcapio import read_all
from zenav.services.recorder.export import extract_tracks, plot_png
from zenav.testing import free_port, stop_process, wait_for, wait_port

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(240)]

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
VEHICLE = "gsb1"
K = Keys(VEHICLE)
CHROME_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               "--disable-dev-shm-usage", "--window-size=1400,900")


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    if not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)):
        pytest.fail("needs Debian's chromium and chromium-driver: apt-get install -y chromium chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service as ChromeService
    opts = Options()
    opts.binary_location = CHROMIUM
    for a in CHROME_ARGS:
        opts.add_argument(a)
    opts.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    svc = ChromeService(executable_path=CHROMEDRIVER, log_output=str(tmp_path / "chromedriver.log"))
    drv = webdriver.Chrome(service=svc, options=opts)
    try:
        yield drv
    finally:
        try:
            drv.quit()
        finally:
            svc.stop()


class Watch:
    """What the test needs to see on the bus besides the page: vehicle states and goals."""

    def __init__(self, bus: Any):
        self.states: list[m.VehicleState] = []
        self.goals: list[m.Goal] = []
        self.running: set[str] = set()       # services whose heartbeat says they finished load()
        bus.subscribe(K.fc_state, m.VehicleState, lambda s, _k: self.states.append(s))
        bus.subscribe(K.goal, m.Goal, lambda g, _k: self.goals.append(g))
        bus.subscribe(K.health_all, m.Health,
                      lambda h, _k: self.running.add(h.service) if h.state == "running" else None)


def _js(drv: Any, expr: str) -> Any:
    return drv.execute_script(f"return {expr};")


def _click(drv: Any, by_id: str) -> None:
    drv.find_element("id", by_id).click()


def _texts(drv: Any, selector: str) -> list[str]:
    """Texts of the elements matching ``selector``, read in one script: the page re-renders its
    lists, so elements found by one WebDriver call can be stale by the next."""
    return drv.execute_script("return Array.from(document.querySelectorAll(arguments[0]))"
                              ".map(e => e.textContent);", selector)


def _log_has(drv: Any, text: str) -> bool:
    return any(text in t for t in _texts(drv, "#log li"))


def test_page_against_running_sim(procs, router_port, bus_factory, browser, tmp_path: Path) -> None:
    connect = ("--connect", f"tcp/127.0.0.1:{router_port}", "--vehicle", VEHICLE)
    udp = free_port(socket.SOCK_DGRAM)
    web = free_port()
    dev = tmp_path / "rplidar"
    sim = procs.start("run", "sim", *connect, "--scenario", "paper-truck", "--ekf-ready", "0.5",
                      "--mavlink-target", f"127.0.0.1:{udp}",
                      "--set", f'services.sim.rplidar_device="{dev}"', name="sim")
    fc = procs.start("run", "fc_bridge", *connect, "--fc", f"udpin:127.0.0.1:{udp}", name="fc_bridge")
    lidar = procs.start("run", "lidar", *connect, "--source", "sim", "--port", str(dev), name="lidar")
    lp = procs.start("run", "local_planner", *connect, name="local_planner")
    rec = procs.start("run", "recorder", *connect, "--out-dir", str(tmp_path / "rec"), name="recorder")
    procs.start("run", "mapper", *connect, name="mapper")
    procs.start("run", "global_planner", *connect, name="global_planner")
    gs = procs.start("run", "ground_station", *connect, "--port", str(web),
                     "--set", f'services.ground_station.vehicles=["{VEHICLE}", "uav9"]', name="gs")
    bus = bus_factory(router_port)
    helpers = Watch(bus)
    wait_port(web, 60)
    assert wait_for(lambda: helpers.states and helpers.states[-1].fc_link == "up", 60), \
        procs.output(fc)[-2000:] + procs.output(sim)[-2000:]

    browser.get(f"http://127.0.0.1:{web}/?vehicle={VEHICLE}")
    # ---- the page is connected, shows the mapper's map (built from deltas) and the state
    assert wait_for(lambda: (_js(browser, "window.zenav && window.zenav.S.map && window.zenav.S.map.seq")
                             or 0) >= 2, 40)
    assert wait_for(lambda: browser.find_element("id", "fc_link").text == "up", 20)
    assert browser.find_element("id", "conn").text == "connected"
    # ---- a loop closure (slam/correction) shows in the SLAM row and the log (its region far
    # from the flight: the running global planner, which hears it too, has nothing to re-plan)
    assert "no loop closure yet" in browser.find_element("id", "slam").text
    bus.publisher(Keys(VEHICLE).slam_correction, m.SlamCorrection).put(m.SlamCorrection(
        seq=1, loop_closures=4, keyframes=30, shift_m=0.42, newest_shift_m=0.1, region=(300.0, 300.0, 305.0, 305.0),
        map_seq=1, trajectory=np.zeros((0, 3), np.float32)))
    assert wait_for(lambda: "4 loop closures, last moved the map 0.42 m" in browser.find_element("id", "slam").text, 10)
    assert wait_for(lambda: _log_has(browser, "loop closure: map corrected by up to 0.42 m"), 5)
    opts = _texts(browser, "#vehicle option")
    assert {VEHICLE, "uav9"} <= set(opts)        # configured; the router's uav1 shows up too
    assert wait_for(lambda: any(t.startswith("fc_bridge") for t in _texts(browser, "#health li.alive")), 15)
    assert wait_for(lambda: (_js(browser, "window.zenav.S.scan ? window.zenav.S.scan.length : 0") or 0) > 50, 30), \
        procs.output(lidar)[-2000:]

    # ---- arm and take off from the buttons (real fc_bridge -> sim autopilot)
    _click(browser, "btn-arm")
    assert wait_for(lambda: browser.find_element("id", "armed").text == "ARMED", 20), procs.output(fc)[-2000:]
    _click(browser, "btn-takeoff")
    assert wait_for(lambda: helpers.states[-1].position[2] > 1.5, 30)
    assert wait_for(lambda: _log_has(browser, "takeoff: ok"), 20)
    x0 = _js(browser, "window.zenav.S.pose.x")

    # ---- click a goal on the map: a path is drawn, the vehicle moves along it
    goal = (6.0, 4.0)
    # the view follows the vehicle and the growing map: hold it still, or the click lands
    # where the point was a frame ago (a goal meant for 9.4 m was sent to 11.0 m)
    _js(browser, "(window.zenav.view.auto = false, true)")
    sx, sy = _js(browser, f"window.zenav.worldToScreen({goal[0]}, {goal[1]})")
    cw, ch = _js(browser, "[document.getElementById('map').width, document.getElementById('map').height]")
    from selenium.webdriver.common.action_chains import ActionChains
    ActionChains(browser).move_to_element_with_offset(
        browser.find_element("id", "map"), int(sx - cw / 2), int(sy - ch / 2)).click().perform()
    assert wait_for(lambda: helpers.goals, 10)
    g = helpers.goals[-1]
    assert math.hypot(g.x - goal[0], g.y - goal[1]) < 0.3          # the click became this goal
    assert wait_for(lambda: _js(browser, "window.zenav.S.path && window.zenav.S.path.goal_id") == g.goal_id, 10)
    assert wait_for(lambda: "ok" in browser.find_element("id", "plan").text, 10)
    # the real local planner follows that path: setpoints, histogram, the vehicle moves
    assert wait_for(lambda: _js(browser, "window.zenav.S.pose.x") - x0 > 1.5, 30), procs.output(lp)[-2000:]
    assert _js(browser, "window.zenav.S.histogram && window.zenav.S.histogram.magnitudes.length") > 0
    assert _js(browser, "window.zenav.S.setpoint && window.zenav.S.setpoint.mode") in ("follow", "avoid")
    assert _js(browser, "window.zenav.S.trail.length") > 10

    # ---- a goal on the truck (mapped face at x = 9.25 m) is refused by the real planner
    _js(browser, "(window.zenav.view.auto = false, true)")
    sx, sy = _js(browser, "window.zenav.worldToScreen(9.4, 0.0)")
    ActionChains(browser).move_to_element_with_offset(
        browser.find_element("id", "map"), int(sx - cw / 2), int(sy - ch / 2)).click().perform()
    assert wait_for(lambda: "refused" in browser.find_element("id", "plan").text, 15)
    assert _log_has(browser, "goal_blocked")                    # the planner's typed code, shown
    shot = Path(os.environ.get("ZENAV_SCREENSHOT", tmp_path / "ground_station.png"))
    browser.save_screenshot(str(shot))
    if os.environ.get("ZENAV_SCREENSHOT") is None:
        shutil.copy(shot, tmp_path / "ground_station_flying.png")

    # ---- select another vehicle by name and back: the page shows each one's own state
    from selenium.webdriver.support.ui import Select
    Select(browser.find_element("id", "vehicle")).select_by_visible_text("uav9")
    assert wait_for(lambda: browser.find_element("id", "mode").text == "–", 10)
    assert _js(browser, "window.zenav.S.map") is None
    Select(browser.find_element("id", "vehicle")).select_by_visible_text(VEHICLE)
    assert wait_for(lambda: browser.find_element("id", "mode").text == "GUIDED", 10)
    assert wait_for(lambda: (_js(browser, "window.zenav.S.map && window.zenav.S.map.seq") or 0) >= 2, 10)

    # ---- hold, then resume from the page: the local planner flies again
    _click(browser, "btn-hold")
    assert wait_for(lambda: _log_has(browser, "hold: ok"), 30), procs.output(fc)[-2000:]
    _click(browser, "btn-resume")
    assert wait_for(lambda: _log_has(browser, "resume: ok"), 30), procs.output(fc)[-2000:]

    # ---- land from the page: the autopilot's mode changes on the page
    _click(browser, "btn-land")
    assert wait_for(lambda: browser.find_element("id", "mode").text == "LAND", 20), procs.output(fc)[-2000:]
    assert wait_for(lambda: _log_has(browser, "land: ok"), 30)
    for p in (sim, fc, lidar, lp, gs):
        assert p.poll() is None, procs.output(p)[-2000:]
    assert not _js(browser, "window.zenav.S.counts.errors")
    # ---- the vehicle's side goes silent: the panel and the header say the state is stale
    stop_process(fc)
    assert wait_for(lambda: "no fc/state for" in browser.find_element("id", "fc_link").text, 10)
    assert "?" in browser.find_element("id", "armed").text
    assert "no vehicle data" in browser.find_element("id", "conn").text
    # ---- the recording of that flight: complete, plotted
    stop_process(rec)
    assert rec.returncode == 0, procs.output(rec)[-2000:]
    (f,) = (tmp_path / "rec").glob(f"{VEHICLE}-*.mcap")
    recs, res = read_all(f)
    assert not res.truncated
    keys = {r.key for r in recs}
    assert {K.fc_state, K.scan, K.setpoint, K.histogram, K.map_grid, K.goal, K.path} <= keys
    tr = extract_tracks(recs)
    src, traj = tr.trajectory()
    assert src == m.VehicleState.TYPE and np.ptp(traj[:, 1]) > 1.5
    assert tr.map.ready and tr.map.seq >= 2
    plot = plot_png(tr, tmp_path / "flight.png")
    assert plot.stat().st_size > 20_000


def _lawnmower_map(n_lanes: int = 13, lane_m: float = 40.0, swath_tiles: int = 8,
                   length_m: float = 500.0, res: float = 0.05, tile: int = 64
                   ) -> dict[tuple[int, int], np.ndarray]:
    """A 500 x 500 m survey's sparse map: lanes 40 m apart, each a swath of known tiles, free
    with round obstacles (trees) every few metres, and the turns between lanes."""
    span = tile * res
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:tile, 0:tile]
    keys: set[tuple[int, int]] = set()
    n_along = int(length_m / span)
    for lane in range(n_lanes):
        iy0 = int(lane * lane_m / span)
        keys |= {(ix, iy0 + k) for ix in range(n_along) for k in range(swath_tiles)}
        end = 0 if lane % 2 else n_along - 1                  # the turn to the next lane
        keys |= {(end + k, iy) for k in range(-2, 3)
                 for iy in range(iy0, iy0 + int(lane_m / span) + swath_tiles)}
    out = {}
    for ix, iy in sorted(keys):
        c = np.full((tile, tile), 2, np.int8)
        for _ in range(int(rng.integers(0, 3))):
            cx, cy, r = rng.uniform(5, tile - 5, 2).tolist() + [float(rng.uniform(3, 8))]
            c[(xx - cx) ** 2 + (yy - cy) ** 2 < r * r] = 100
        out[(ix - n_along // 2, iy - 80)] = c                 # around the origin, negative too
    return out


def test_a_500_m_sparse_map_reaches_the_page_and_is_drawn_by_visible_tiles(
        procs, router_port, bus_factory, browser, tmp_path: Path) -> None:
    """A fake mapper serves a 500 x 500 m survey map (~16 000 tiles, in parts); the page gets
    every tile, draws only the visible chunks (coarse ones when zoomed out), keeps drawing
    while it is panned and zoomed, and shows a delta's change."""
    import statistics
    import zlib

    vehicle = "gsbig"
    keys = Keys(vehicle)
    tiles = _lawnmower_map()
    packed = {k: m.PackedCells(64, 64, zlib.compress(c.tobytes(), 6)) for k, c in tiles.items()}
    queried: list[int] = []

    def answer(_: None) -> list[m.MapTiles]:
        queried.append(1)
        items = sorted(packed.items())
        n = 6
        return [m.MapTiles(seq=3, epoch=77, resolution=0.05, tile=64, part=i, parts=n,
                           tiles=[(ix, iy, c) for (ix, iy), c in items[i::n]]) for i in range(n)]

    bus = bus_factory(router_port)
    bus.queryable(keys.map_grid, None, answer, name="grid")
    deltas = bus.publisher(keys.map_grid, m.GridDelta, bulk=True)
    web = free_port()
    procs.start("run", "ground_station", "--connect", f"tcp/127.0.0.1:{router_port}", "--vehicle",
                vehicle, "--port", str(web), name="gs")
    wait_port(web, 60)
    browser.get(f"http://127.0.0.1:{web}/?vehicle={vehicle}")
    assert wait_for(lambda: queried, 30)
    assert wait_for(lambda: _js(browser, "window.zenav.S.map && window.zenav.S.map.complete"
                                         " && window.zenav.S.map.tiles.size") == len(tiles), 60)
    info = _js(browser, "(() => { const m = window.zenav.S.map; return [m.seq, m.epoch, m.chunks.size, m.box]; })()")
    assert info[:2] == [3, 77]
    n_chunks, box = info[2], info[3]
    assert (box[2] - box[0] + 1) * 3.2 > 490 and (box[3] - box[1] + 1) * 3.2 > 490
    # ---- the whole map in view: every chunk drawn, coarse (no full-resolution canvas)
    draw = "(() => { window.zenav.draw(); const m = window.zenav.S.map; return [m.drawn, m.hires, m.drawMs]; })()"
    for _ in range(200):                   # rendering is spread over frames (budget per frame)
        drawn, hires, _ = _js(browser, draw)
        if drawn == n_chunks:
            break
    assert drawn == n_chunks and hires == 0
    # ---- zoomed in on a lane: only the visible chunks, at full resolution
    (ix, iy), cells = next((k, c) for k, c in sorted(tiles.items()) if (c == 100).any() and k[1] > 0)
    r, c = np.argwhere(cells == 100)[0]
    wx, wy = (ix * 64 + c + 0.5) * 0.05, (iy * 64 + r + 0.5) * 0.05          # an obstacle cell
    _js(browser, f"(() => {{ const v = window.zenav.view; v.auto = false; v.scale = 80; v.cx = {wx}; v.cy = {wy}; }})()")
    for _ in range(20):
        drawn, hires, _ = _js(browser, draw)
    assert 0 < drawn < n_chunks / 20 and hires >= drawn
    sx, sy = _js(browser, f"window.zenav.worldToScreen({wx}, {wy})")
    pix = _js(browser, f"Array.from(document.getElementById('map').getContext('2d').getImageData({int(sx)}, {int(sy)}, 1, 1).data)")
    assert pix[:3] == [0, 0, 0], pix                                         # occupied is black
    # ---- pan and zoom across the map: every frame draws, none needs more than the visible
    times = _js(browser, """(() => {
        const v = window.zenav.view, m = window.zenav.S.map, out = [];
        for (let k = 0; k < 120; k++) {
          v.scale = [0.6, 2, 8, 30, 120][k % 5]; v.cx = -250 + 4 * k; v.cy = -120 + 3 * k;
          const t0 = performance.now(); window.zenav.draw(); out.push(performance.now() - t0);
        }
        return out; })()""")
    shot = tmp_path / "large_map.png"
    _js(browser, "(() => { const v = window.zenav.view; v.auto = true; window.zenav.draw(); })()")
    browser.save_screenshot(str(shot))
    (tmp_path / "large_map_frames.json").write_text(json.dumps(
        {"tiles": len(tiles), "chunks": n_chunks, "frame_ms_median": statistics.median(times),
         "frame_ms_max": max(times)}))
    # ---- a delta changes one tile: the page shows it
    changed = np.full((64, 64), 100, np.int8)
    deltas.put(m.GridDelta(seq=4, base_seq=3, epoch=77, resolution=0.05, tile=64,
                           tiles=[(ix, iy, changed)]))
    assert wait_for(lambda: _js(browser, f"window.zenav.S.map.seq === 4 && window.zenav.S.map.tiles.get('{ix},{iy}')[5]") == 100, 15)
    assert not _js(browser, "window.zenav.S.counts.errors")
