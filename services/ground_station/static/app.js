// zenav ground station page: draws what the server streams over /ws, sends goals and commands.
// World frame ENU (x east, y north), metres; the map is drawn north-up.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const canvas = $("map"), ctx = canvas.getContext("2d");
  const hist = $("hist"), hctx = hist.getContext("2d");
  const params = new URLSearchParams(location.search);
  const token = params.get("token");

  const S = {                      // everything shown for the selected vehicle
    vehicle: params.get("vehicle") || "", vehicles: [],
    map: null,                     // {epoch, seq, res, tile, tiles, chunks, box, complete, drawn}
    pose: null, trail: [], path: null, scan: null, setpoint: null, progress: null, histogram: null,
    goal: null, state: null, plan: null, health: {}, slam: null,
    counts: { pose: 0, map: 0, path: 0, state: 0, scan: 0, reply: 0, errors: 0 },
  };
  const view = { cx: 0, cy: 0, scale: 20, auto: true };
  let ws = null, nextId = 1, dirty = true, retry = 500;
  const pending = new Map();       // request id -> description

  // ------------------------------------------------------------------ websocket
  function connect() {
    const q = new URLSearchParams();
    if (token) q.set("token", token);
    if (S.vehicle) q.set("vehicle", S.vehicle);
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(`${proto}//${location.host}/ws?${q}`);
    ws.onopen = () => { setConn(true); retry = 500; };
    ws.onclose = () => { setConn(false); setTimeout(connect, retry); retry = Math.min(retry * 2, 5000); };
    ws.onmessage = (e) => {
      let ev;
      try { ev = JSON.parse(e.data); } catch (err) { S.counts.errors++; return; }
      try { handle(ev); } catch (err) { S.counts.errors++; log(`page error: ${err}`, "bad"); }
      dirty = true;
    };
  }
  function setConn(ok) {
    $("conn").textContent = ok ? "connected" : "disconnected";
    $("conn").className = ok ? "ok" : "bad";
  }
  function send(obj, what) {
    if (!ws || ws.readyState !== WebSocket.OPEN) { log(`not connected: ${what} not sent`, "bad"); return; }
    if (obj.id === undefined && obj.op !== "select" && obj.op !== "map_full") obj.id = nextId++;
    if (obj.id !== undefined) pending.set(obj.id, what);
    ws.send(JSON.stringify(obj));
  }

  // ------------------------------------------------------------------ events
  function handle(ev) {
    if (ev.vehicle !== undefined && ev.t !== "hello" && ev.t !== "selected" && ev.vehicle !== S.vehicle) return;
    switch (ev.t) {
      case "hello": S.vehicles = ev.vehicles; selectVehicle(ev.vehicle, false); break;
      case "vehicles": S.vehicles = ev.vehicles; fillVehicles(); break;
      case "selected": break;
      case "map": onMap(ev); break;
      case "pose": onPose(ev); break;
      case "trail": S.trail = ev.points.slice(); break;
      case "state": onState(ev); break;
      case "path": S.path = ev; S.counts.path++; break;
      case "plan": onPlan(ev); break;
      case "setpoint": S.setpoint = ev; showSetpoint(); break;
      case "progress": S.progress = ev; showSetpoint(); break;
      case "histogram": S.histogram = ev; drawHistogram(); break;
      case "scan": S.scan = ev.points; S.counts.scan++; break;
      case "goal": S.goal = ev; break;
      case "slam": onSlam(ev); break;
      case "health": S.health = ev.services; showHealth(); break;
      case "reply": onReply(ev); break;
      default: break;
    }
  }

  function resetVehicle() {
    Object.assign(S, { map: null, pose: null, trail: [], path: null, scan: null, setpoint: null, progress: null,
                       histogram: null, goal: null, state: null, plan: null, health: {}, slam: null });
    view.auto = true;
    showState(); showSetpoint(); showHealth(); drawHistogram(); showSlam();
  }
  function selectVehicle(name, tell) {
    if (name !== S.vehicle) resetVehicle();
    S.vehicle = name;
    fillVehicles();
    if (tell) send({ op: "select", vehicle: name }, `select ${name}`);
  }
  function fillVehicles() {
    const sel = $("vehicle");
    sel.replaceChildren(...S.vehicles.map((v) => new Option(v, v, false, v === S.vehicle)));
  }
  $("vehicle").addEventListener("change", (e) => selectVehicle(e.target.value, true));

  // ------------------------------------------------------------------ map (sparse tiles)
  // The map is tiles of tile x tile cells on a lattice anchored at the world origin (tile
  // (ix, iy) covers [ix, ix+1) * tile * res m east, the same north; row 0 is south).  They
  // are drawn in chunks of CHUNK x CHUNK tiles, each chunk one small canvas rendered when it
  // is first drawn after a change: full resolution when a cell is at least HIRES_PX pixels
  // on screen, else a coarse canvas of one pixel per LOD x LOD cells (occupied wins).  Only
  // the visible chunks are drawn (and rendered), at most RENDER_BUDGET_MS of rendering per
  // frame, and at most HIRES_MAX full-resolution canvases are kept (least recently drawn go).
  const UNKNOWN = [90, 96, 104];           // the background: unknown cells are transparent
  const CHUNK = 4, LOD = 8, HIRES_PX = 0.5, HIRES_MAX = 384, RENDER_BUDGET_MS = 12;
  let frameNo = 0;
  function unrle(s, n) {                   // (int8 value, run length - 1) byte pairs, base64
    const bin = atob(s), out = new Int8Array(n);
    let k = 0;
    for (let i = 0; i + 1 < bin.length; i += 2) {
      const v = (bin.charCodeAt(i) << 24) >> 24, len = bin.charCodeAt(i + 1) + 1;
      if (k + len > n) return null;
      out.fill(v, k, k + len); k += len;
    }
    return k === n ? out : null;
  }
  function newMap(ev) {
    return { epoch: ev.epoch, seq: ev.seq, res: ev.resolution, tile: ev.tile, tiles: new Map(),
             chunks: new Map(), box: null, complete: false, drawn: 0, hires: 0, rendered: 0 };
  }
  function putTile(m, ix, iy, cells) {
    m.tiles.set(`${ix},${iy}`, cells);
    const cx = Math.floor(ix / CHUNK), cy = Math.floor(iy / CHUNK), key = `${cx},${cy}`;
    let ch = m.chunks.get(key);
    if (!ch) { ch = { cx, cy, hi: null, lo: null, hiDirty: true, loDirty: true, used: 0 }; m.chunks.set(key, ch); }
    ch.hiDirty = ch.loDirty = true;
    const b = m.box;
    if (!b) m.box = [ix, iy, ix, iy];
    else { b[0] = Math.min(b[0], ix); b[1] = Math.min(b[1], iy); b[2] = Math.max(b[2], ix); b[3] = Math.max(b[3], iy); }
  }
  function onMap(ev) {
    let m = S.map;
    if (ev.kind === "full") {
      if (ev.part === 0) { m = newMap(ev); S.map = m; }
      else if (!m || m.epoch !== ev.epoch || m.seq !== ev.seq || m.complete) { send({ op: "map_full" }, "map resync"); return; }
    } else {
      if (m && m.epoch === ev.epoch && ev.seq <= m.seq) return;           // old or repeated
      if (ev.base_seq === 0 && (!m || m.epoch !== ev.epoch)) { m = newMap(ev); m.complete = true; S.map = m; }
      else if (!m || !m.complete || m.epoch !== ev.epoch || ev.base_seq !== m.seq) { send({ op: "map_full" }, "map resync"); return; }
    }
    const n = ev.tile * ev.tile;
    for (const [ix, iy, data] of ev.tiles) {
      const cells = unrle(data, n);
      if (cells) putTile(m, ix, iy, cells); else S.counts.errors++;
    }
    m.seq = ev.seq;
    if (ev.kind === "full" && ev.part === ev.parts - 1) m.complete = true;
    S.counts.map++;
  }
  function shade(img, p, v) {
    if (v < 0) { img[p + 3] = 0; return; }                               // unknown: background
    const k = 255 - Math.round(v * 2.55);
    img[p] = img[p + 1] = img[p + 2] = k; img[p + 3] = 255;
  }
  function renderChunk(m, ch, hi) {
    const t = m.tile, size = t * CHUNK, f = hi ? 1 : LOD, w = Math.ceil(size / f);
    let c = hi ? ch.hi : ch.lo;
    if (!c) { c = document.createElement("canvas"); c.width = c.height = w; }
    const g = c.getContext("2d"), img = g.createImageData(w, w), d = img.data;
    for (let ty = 0; ty < CHUNK; ty++) {
      for (let tx = 0; tx < CHUNK; tx++) {
        const cells = m.tiles.get(`${ch.cx * CHUNK + tx},${ch.cy * CHUNK + ty}`);
        if (!cells) continue;
        for (let r = 0; r < t; r += f) {
          for (let col = 0; col < t; col += f) {
            let v = -1;
            if (f === 1) v = cells[r * t + col];
            else for (let a = r; a < Math.min(t, r + f); a++) for (let b = col; b < Math.min(t, col + f); b++) v = Math.max(v, cells[a * t + b]);
            const py = w - 1 - (ty * t + r) / f, px = (tx * t + col) / f;   // canvas y down = north up
            shade(d, (py * w + px) * 4, v);
          }
        }
      }
    }
    g.putImageData(img, 0, 0);
    if (hi) { if (!ch.hi) m.hires++; ch.hi = c; ch.hiDirty = false; } else { ch.lo = c; ch.loDirty = false; }
    m.rendered++;
    return c;
  }
  function evictHires(m) {
    if (m.hires <= HIRES_MAX) return;
    const old = [...m.chunks.values()].filter((ch) => ch.hi && ch.used < frameNo).sort((a, b) => a.used - b.used);
    for (const ch of old.slice(0, m.hires - HIRES_MAX)) { ch.hi = null; ch.hiDirty = true; m.hires--; }
  }
  function drawMap(m) {
    frameNo++;
    const size = m.tile * CHUNK * m.res;                                  // chunk side, m
    const [wx0, wy1] = s2w(0, 0), [wx1, wy0] = s2w(canvas.width, canvas.height);
    const cx0 = Math.floor(wx0 / size), cx1 = Math.floor(wx1 / size);
    const cy0 = Math.floor(wy0 / size), cy1 = Math.floor(wy1 / size);
    const hi = view.scale * m.res >= HIRES_PX, px = size * view.scale;
    const t0 = performance.now();
    let drawn = 0, late = false;
    const visit = (ch) => {
      let c = hi ? ch.hi : ch.lo;
      if (!c || (hi ? ch.hiDirty : ch.loDirty)) {
        if (performance.now() - t0 < RENDER_BUDGET_MS) c = renderChunk(m, ch, hi);
        else late = true;                                                 // the rest next frame
      }
      if (!c) return;
      ch.used = frameNo;
      const [sx, sy] = w2s(ch.cx * size, (ch.cy + 1) * size);
      ctx.drawImage(c, sx, sy, px, px);
      drawn++;
    };
    ctx.imageSmoothingEnabled = false;
    if ((cx1 - cx0 + 1) * (cy1 - cy0 + 1) < m.chunks.size) {
      for (let cy = cy0; cy <= cy1; cy++) for (let cx = cx0; cx <= cx1; cx++) { const ch = m.chunks.get(`${cx},${cy}`); if (ch) visit(ch); }
    } else {
      for (const ch of m.chunks.values()) if (ch.cx >= cx0 && ch.cx <= cx1 && ch.cy >= cy0 && ch.cy <= cy1) visit(ch);
    }
    m.drawn = drawn;
    m.drawMs = performance.now() - t0;
    if (late) dirty = true;
    if (hi) evictHires(m);
  }

  // ------------------------------------------------------------------ pose, state, plan
  function onPose(ev) {
    S.pose = ev; S.counts.pose++;
    const last = S.trail[S.trail.length - 1];
    if (!last || Math.hypot(ev.x - last[0], ev.y - last[1]) >= 0.05) S.trail.push([ev.x, ev.y]);
    if (S.trail.length > 4000) S.trail.splice(0, S.trail.length - 4000);
  }
  const fmt = (v, n = 2) => (typeof v === "number" ? v.toFixed(n) : "–");
  function setText(id, text, cls) { const e = $(id); e.textContent = text; e.className = cls || ""; }
  // fc/state older than this is stale: the panel says so instead of showing the last values as live
  const STATE_STALE_MS = 2000, STATUSTEXT_SHOWN_MS = 60000;
  function onState(ev) {
    const prev = S.state;
    S.state = ev; S.counts.state++; S.stateAt = Date.now();
    if (ev.statustext && (!prev || prev.statustext !== ev.statustext)) S.statusAt = Date.now();
    showState();
  }
  const ageText = (ms) => (ms < 120000 ? `${Math.round(ms / 1000)} s` : `${Math.round(ms / 60000)} min`);
  function showStale() {                 // once a second: the panel and the header say how old the state is
    const s = S.state;
    if (!s) return;
    const age = Date.now() - S.stateAt;
    const stale = age > STATE_STALE_MS;
    $("state").classList.toggle("stale", stale);
    if (stale) {
      setText("fc_link", `no fc/state for ${ageText(age)} (last: ${s.fc_link})`, "bad");
      setText("armed", `${s.armed ? "ARMED" : "disarmed"}? (${ageText(age)} old)`, "bad");
      if (ws && ws.readyState === 1) { $("conn").textContent = `connected, no vehicle data for ${ageText(age)}`; $("conn").className = "warn"; }
    } else if (ws && ws.readyState === 1 && $("conn").className !== "ok") { setConn(true); }
    showStatusText();
  }
  function showStatusText() {
    const s = S.state;
    const age = Date.now() - (S.statusAt || 0);
    $("statustext").textContent = s && s.statustext && age < STATUSTEXT_SHOWN_MS ? `${s.statustext} (${ageText(age)} ago)` : "";
  }
  function showState() {
    const s = S.state;
    if (!s) { for (const id of ["mode", "armed", "landed", "battery", "fc_link", "ground_link", "autopilot", "position"]) setText(id, "–"); return; }
    setText("mode", s.mode, "warn");
    setText("armed", s.armed ? "ARMED" : "disarmed", s.armed ? "bad" : "ok");
    setText("landed", s.landed);
    setText("battery", s.battery_pct >= 0 ? `${fmt(s.battery_v, 1)} V ${fmt(s.battery_pct, 0)} %` : `${fmt(s.battery_v, 1)} V`,
            s.battery_pct >= 0 && s.battery_pct < 25 ? "bad" : "");
    setText("fc_link", s.fc_link, s.fc_link === "up" ? "ok" : "bad");
    setText("ground_link", s.ground_link, s.ground_link === "up" ? "ok" : s.ground_link === "lost" ? "bad" : "warn");
    setText("autopilot", s.autopilot);
    setText("position", `${fmt(s.position[0])}, ${fmt(s.position[1])}, ${fmt(s.position[2])}`);
    $("state").classList.remove("stale");
    showStatusText();
  }
  function showSetpoint() {
    const sp = S.setpoint;
    const stall = S.progress && S.progress.stalled_s >= 1 ? ` (no progress for ${fmt(S.progress.stalled_s)} s)` : "";
    setText("setpoint", sp ? `${sp.mode} ${fmt(sp.velocity[0])}, ${fmt(sp.velocity[1])}, ${fmt(sp.velocity[2])} m/s${stall}` : "–");
  }
  function onPlan(ev) {
    S.plan = ev;
    const bad = ev.state === "refused" || ev.state === "failed";
    const code = ev.code && ev.code !== "ok" ? ` [${ev.code}]` : "";
    setText("plan", `goal ${ev.goal_id}: ${ev.state}${code}${ev.reason ? " (" + ev.reason + ")" : ""}`, bad ? "bad" : ev.state === "ok" ? "ok" : "warn");
    if (bad) log(`goal ${ev.goal_id} ${ev.state}${code}: ${ev.reason}`, "bad");
  }
  function onSlam(ev) {
    const first = !S.slam || S.slam.seq !== ev.seq;
    S.slam = ev;
    showSlam();
    if (first) log(`loop closure: map corrected by up to ${fmt(ev.shift_m)} m (${ev.loop_closures} closures)`);
  }
  function showSlam() {
    const c = S.slam;
    if (!c) { setText("slam", "no loop closure yet"); return; }
    const age = Math.max(0, Date.now() / 1000 - c.age_from);
    setText("slam", `${c.loop_closures} loop closures, last moved the map ${fmt(c.shift_m)} m ` +
                    `(${age < 120 ? Math.round(age) + " s" : Math.round(age / 60) + " min"} ago)`,
            c.shift_m > 1.0 ? "warn" : "ok");
  }
  function onReply(ev) {
    S.counts.reply++;
    const what = pending.get(ev.id) || "request";
    pending.delete(ev.id);
    if (ev.ok) log(`${what}: ok${ev.goal_id ? " (goal " + ev.goal_id + ")" : ""}${ev.reason ? " – " + ev.reason : ""}`, "ok");
    else log(`${what}: REFUSED – ${ev.error || ev.reason || "no reason"}`, "bad");
  }
  function showHealth() {
    const ul = $("health");
    ul.replaceChildren(...Object.entries(S.health).sort().map(([name, h]) => {
      const li = document.createElement("li");
      li.className = h.alive ? "alive" : "gone";
      li.textContent = `${name} ${h.state || ""}${h.host ? " @" + h.host : ""}`;
      li.title = h.detail || "";
      return li;
    }));
  }
  function log(text, cls) {
    const li = document.createElement("li");
    li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
    li.className = cls || "";
    const ol = $("log");
    ol.prepend(li);
    while (ol.children.length > 200) ol.lastChild.remove();
  }

  // ------------------------------------------------------------------ histogram
  function drawHistogram() {
    const W = hist.width, H = hist.height, cx = W / 2, cy = H / 2, R = W / 2 - 8;
    hctx.clearRect(0, 0, W, H);
    hctx.strokeStyle = "#484f58";
    hctx.beginPath(); hctx.arc(cx, cy, R, 0, 2 * Math.PI); hctx.stroke();
    const h = S.histogram;
    if (!h) { hctx.fillStyle = "#8b949e"; hctx.fillText("no histogram", cx - 30, cy); return; }
    const maxm = Math.max(1e-6, h.threshold_high * 2, ...h.magnitudes);
    h.magnitudes.forEach((mag, k) => {
      const a0 = k * h.alpha, a1 = a0 + h.alpha, r = R * Math.min(1, mag / maxm);
      hctx.fillStyle = h.blocked[k] ? "rgba(248,81,73,.8)" : "rgba(88,166,255,.6)";
      hctx.beginPath(); hctx.moveTo(cx, cy);
      hctx.arc(cx, cy, Math.max(r, 1), -a1, -a0);            // ENU CCW -> canvas (y down)
      hctx.closePath(); hctx.fill();
    });
    const ray = (a, color, dash) => {
      if (a === null || a === undefined) return;
      hctx.setLineDash(dash); hctx.strokeStyle = color; hctx.lineWidth = 2;
      hctx.beginPath(); hctx.moveTo(cx, cy); hctx.lineTo(cx + R * Math.cos(a), cy - R * Math.sin(a)); hctx.stroke();
      hctx.setLineDash([]); hctx.lineWidth = 1;
    };
    ray(h.target, "#58a6ff", [4, 3]);
    ray(h.chosen, "#56d364", []);
  }

  // ------------------------------------------------------------------ drawing
  function w2s(x, y) { return [canvas.width / 2 + (x - view.cx) * view.scale, canvas.height / 2 - (y - view.cy) * view.scale]; }
  function s2w(px, py) { return [view.cx + (px - canvas.width / 2) / view.scale, view.cy - (py - canvas.height / 2) / view.scale]; }
  function fit() {
    let xs = [], ys = [];
    if (S.map && S.map.box) {
      const b = S.map.box, sz = S.map.tile * S.map.res;
      xs.push(b[0] * sz, (b[2] + 1) * sz); ys.push(b[1] * sz, (b[3] + 1) * sz);
    }
    if (S.pose) { xs.push(S.pose.x - 3, S.pose.x + 3); ys.push(S.pose.y - 3, S.pose.y + 3); }
    if (S.path) for (const [x, y] of S.path.points) { xs.push(x); ys.push(y); }
    if (!xs.length) { xs = [-10, 10]; ys = [-10, 10]; }
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    view.cx = (x0 + x1) / 2; view.cy = (y0 + y1) / 2;
    view.scale = 0.92 * Math.min(canvas.width / Math.max(1, x1 - x0), canvas.height / Math.max(1, y1 - y0));
  }
  function resize() {
    const r = canvas.getBoundingClientRect();
    if (canvas.width !== Math.round(r.width) || canvas.height !== Math.round(r.height)) {
      canvas.width = Math.round(r.width); canvas.height = Math.round(r.height); dirty = true;
    }
  }
  function polyline(points, color, width, dash) {
    if (!points || points.length < 2) return;
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []);
    ctx.beginPath();
    points.forEach(([x, y], i) => { const [px, py] = w2s(x, y); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
    ctx.stroke(); ctx.setLineDash([]);
  }
  function draw() {
    resize();
    if (view.auto) fit();
    ctx.fillStyle = `rgb(${UNKNOWN})`;
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    const m = S.map;
    if (m) drawMap(m);
    // 1 m grid ticks around the origin
    const [ox, oy] = w2s(0, 0);
    ctx.strokeStyle = "rgba(255,255,255,.25)"; ctx.beginPath();
    ctx.moveTo(ox - 8, oy); ctx.lineTo(ox + 8, oy); ctx.moveTo(ox, oy - 8); ctx.lineTo(ox, oy + 8); ctx.stroke();
    polyline(S.trail, "#58a6ff", 2);
    if (S.path) polyline(S.path.points, "#f0883e", 3, [8, 4]);
    if (S.scan) {
      ctx.fillStyle = "#ff7b72";
      for (const [x, y] of S.scan) { const [px, py] = w2s(x, y); ctx.fillRect(px - 1, py - 1, 2, 2); }
    }
    if (S.goal) {
      const [gx, gy] = w2s(S.goal.x, S.goal.y);
      ctx.strokeStyle = "#d2a8ff"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(gx, gy, 8, 0, 2 * Math.PI); ctx.moveTo(gx - 12, gy); ctx.lineTo(gx + 12, gy);
      ctx.moveTo(gx, gy - 12); ctx.lineTo(gx, gy + 12); ctx.stroke();
    }
    if (S.pose) {
      const [vx, vy] = w2s(S.pose.x, S.pose.y), a = S.pose.yaw;
      ctx.save(); ctx.translate(vx, vy); ctx.rotate(-a);
      ctx.fillStyle = "#56d364"; ctx.strokeStyle = "#0d1117"; ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.moveTo(14, 0); ctx.lineTo(-8, 8); ctx.lineTo(-4, 0); ctx.lineTo(-8, -8); ctx.closePath();
      ctx.fill(); ctx.stroke(); ctx.restore();
      if (S.setpoint) {        // setpoint velocity vector, 1 m drawn per m/s
        const [sx, sy] = w2s(S.pose.x + S.setpoint.velocity[0], S.pose.y + S.setpoint.velocity[1]);
        ctx.strokeStyle = "#e3b341"; ctx.lineWidth = 3;
        ctx.beginPath(); ctx.moveTo(vx, vy); ctx.lineTo(sx, sy); ctx.stroke(); ctx.lineWidth = 1;
      }
    }
    ctx.fillStyle = "#c9d1d9";
    ctx.fillText(`${S.vehicle}  map seq ${m ? m.seq : "–"}  ${S.pose ? "pose " + S.pose.src : "no pose"}`, 8, canvas.height - 8);
  }
  function frame() { if (dirty) { dirty = false; draw(); } requestAnimationFrame(frame); }

  // ------------------------------------------------------------------ input
  let drag = null;
  canvas.addEventListener("mousedown", (e) => { drag = { x: e.offsetX, y: e.offsetY, moved: false, cx: view.cx, cy: view.cy }; });
  canvas.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
    if (Math.hypot(dx, dy) > 4) drag.moved = true;
    if (drag.moved) { view.auto = false; view.cx = drag.cx - dx / view.scale; view.cy = drag.cy + dy / view.scale; dirty = true; }
  });
  canvas.addEventListener("mouseup", (e) => {
    const d = drag; drag = null;
    if (!d || d.moved) return;
    const [x, y] = s2w(e.offsetX, e.offsetY);
    S.goal = { x, y };
    send({ op: "goal", x: Math.round(x * 100) / 100, y: Math.round(y * 100) / 100 }, `goal (${x.toFixed(2)}, ${y.toFixed(2)})`);
    dirty = true;
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const [wx, wy] = s2w(e.offsetX, e.offsetY), k = Math.exp(-e.deltaY * 0.0015);
    view.auto = false; view.scale = Math.min(2000, Math.max(0.5, view.scale * k));
    const [nx, ny] = s2w(e.offsetX, e.offsetY);
    view.cx += wx - nx; view.cy += wy - ny; dirty = true;
  }, { passive: false });
  $("fit").addEventListener("click", () => { view.auto = true; dirty = true; });
  for (const b of document.querySelectorAll("button[data-action]")) {
    b.addEventListener("click", () => {
      const action = b.dataset.action, req = { op: "command", action };
      if (action === "takeoff") req.altitude = parseFloat($("alt").value);
      send(req, action);
    });
  }
  window.addEventListener("resize", () => { dirty = true; });

  // for tests and the console: read-only view of the page's state
  window.zenav = { S, view, worldToScreen: w2s, screenToWorld: s2w, draw };
  drawHistogram();
  connect();
  requestAnimationFrame(frame);
  setInterval(() => { showSlam(); showStale(); }, 1000);   // ages: the correction, fc/state, STATUSTEXT
})();
