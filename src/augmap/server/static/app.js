// augmap web editor: the live session's map on a canvas, layer toggles, edit tools, undo/redo.
// Plain script, no build step. Talks to the REST API (/api/...) and the delta stream (/ws).
"use strict";

(function () {
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || sessionStorage.getItem("augmap-token") || "";
  if (params.get("token")) sessionStorage.setItem("augmap-token", token);

  const LAYER_ORDER = ["augmented", "robot", "hmd", "costmap", "keepout", "edits", "objects", "dynamic"];
  const state = {
    version: -1,
    spec: null,            // {resolution, width, height, origin: [x, y, yaw], frame_id}
    layers: {},            // name -> {dtype, data: Int8Array|Uint8Array, canvas, ctx, image}
    visible: {},
    objects: null,         // GeoJSON FeatureCollection
    poses: { robot: null, hmd: null },
    path: null,            // [[x, y], ...]
    edits: [],
    live: false,
    ready: false,
    view: { scale: 4, ox: 0, oy: 0 },
    tool: "pan",
    draft: null,           // shape being drawn: {tool, points: [[x, y] world], cursor}
    deltas: 0,
    legend: null,          // /api/legend: the pictures' colours
    cursor: null,          // [x, y] world under the mouse
    start: null,           // [x, y]: where the Goal tool plans from (else the robot's pose)
    goal: null,            // {x, y, ok}: the last goal asked for (ok false: refused)
    measure: null,         // {a: [x, y], b: [x, y] | null}
    inspected: null,       // the /api/cell answer shown in the inspector
    overlay: {},           // what the last draw put on the canvas (scale bar, grid step, ...)
  };
  window.augmapUI = { state, reload: loadAll, cellAt, worldToScreen: (x, y) => worldToScreen(x, y), worldToCell: (x, y) => worldToGrid(x, y).map(Math.floor), screenToWorld: (x, y) => screenToWorld(x, y) };

  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const $ = (id) => document.getElementById(id);

  // -- messages and HTTP ------------------------------------------------------------------------
  function say(text, ok) {
    const el = $("message");
    el.textContent = text || "";
    el.className = ok ? "ok" : "";
  }

  async function api(method, path, body) {
    const headers = {};
    if (token) headers["Authorization"] = "Bearer " + token;
    const init = { method, headers };
    if (body !== undefined) {
      headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    const r = await fetch(path, init);
    const text = await r.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (e) { data = { error: text }; }
    if (!r.ok) throw new Error((data && (data.error || data.detail)) || r.status + " " + r.statusText);
    return data;
  }

  // -- geometry: world metres <-> grid cells <-> screen pixels ------------------------------------
  function worldToGrid(x, y) {
    const s = state.spec, [ox, oy, yaw] = s.origin, c = Math.cos(yaw), n = Math.sin(yaw);
    const dx = x - ox, dy = y - oy;
    return [(c * dx + n * dy) / s.resolution, (-n * dx + c * dy) / s.resolution];
  }
  function gridToWorld(gx, gy) {
    const s = state.spec, [ox, oy, yaw] = s.origin, c = Math.cos(yaw), n = Math.sin(yaw);
    const px = gx * s.resolution, py = gy * s.resolution;
    return [c * px - n * py + ox, n * px + c * py + oy];
  }
  function gridToScreen(gx, gy) {
    const v = state.view;
    return [gx * v.scale + v.ox, (state.spec.height - gy) * v.scale + v.oy];
  }
  function screenToGrid(sx, sy) {
    const v = state.view;
    return [(sx - v.ox) / v.scale, state.spec.height - (sy - v.oy) / v.scale];
  }
  const worldToScreen = (x, y) => gridToScreen(...worldToGrid(x, y));
  const screenToWorld = (sx, sy) => gridToWorld(...screenToGrid(sx, sy));

  function cellAt(name, ix, iy) {
    const L = state.layers[name];
    if (!L || ix < 0 || iy < 0 || ix >= state.spec.width || iy >= state.spec.height) return undefined;
    return L.data[iy * state.spec.width + ix];
  }

  // -- colours per layer: the pictures' colours, from /api/legend ------------------------------
  let C = null;  // {occ: [[r,g,b] x 101], unknown, cost: [[r,g,b] x 256], overlays, keepout}
  function setLegend(j) {
    state.legend = j;
    C = { occ: j.occupancy.lut, unknown: j.occupancy.unknown, cost: j.costmap.lut, ov: j.overlays, keepout: j.keepout };
    renderLegend();
  }

  function colour(name, v, out, o) {
    let c = null, a = 0;
    if (name === "augmented" || name === "robot") {
      c = v < 0 || v > 100 ? C.unknown : C.occ[v]; a = 255;
    } else if (name === "hmd" || name === "edits" || name === "objects" || name === "dynamic") {
      const ov = C.ov[name];
      if (v >= 65) { c = ov.occupied; a = name === "objects" ? 170 : 220; }
      else if (v >= 0 && v <= 25 && (name === "hmd" || name === "edits")) { c = ov.free; a = name === "edits" ? 190 : 120; }
    } else if (name === "keepout") {
      if (v > 0) { c = C.keepout; a = 115; }
    } else if (name === "costmap") {
      // free and unknown stay transparent (the map shows them); the rest in the picture's shades
      if (v >= 1 && v <= 252) { c = C.cost[v]; a = 60 + Math.round(120 * v / 252); }
      else if (v === 253 || v === 254) { c = C.cost[v]; a = 190; }
    }
    if (c) { out[o] = c[0]; out[o + 1] = c[1]; out[o + 2] = c[2]; out[o + 3] = a; }
    else { out[o] = out[o + 1] = out[o + 2] = out[o + 3] = 0; }
  }

  const css = (c, a) => a === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${a})`;
  function renderLegend() {
    const box = $("legend-items");
    if (!box || !state.legend) return;
    box.textContent = "";
    for (const it of state.legend.items) {
      const row = document.createElement("div");
      row.className = "legend-row";
      row.dataset.group = it.group;
      const sw = document.createElement("span");
      sw.className = "swatch";
      sw.style.background = typeof it.colour === "string" ? it.colour : css(it.colour);
      row.appendChild(sw);
      row.appendChild(document.createTextNode(" " + it.label));
      if (it.group !== "map" && state.visible[it.group] === false) row.classList.add("hidden-layer");
      box.appendChild(row);
    }
  }

  async function loadLegend() {
    setLegend(await api("GET", "/api/legend"));
  }

  function paint(name, ix0, iy0, ix1, iy1) {
    const L = state.layers[name], W = state.spec.width, H = state.spec.height;
    const img = L.image.data;
    for (let iy = iy0; iy < iy1; iy++) {
      const row = (H - 1 - iy) * W;
      for (let ix = ix0; ix < ix1; ix++) colour(name, L.data[iy * W + ix], img, (row + ix) * 4);
    }
    L.ctx.putImageData(L.image, 0, 0, ix0, H - iy1, ix1 - ix0, iy1 - iy0);
  }

  function decode(b64, dtype) {
    const bin = atob(b64), n = bin.length, u = new Uint8Array(n);
    for (let i = 0; i < n; i++) u[i] = bin.charCodeAt(i);
    return dtype === "int8" ? new Int8Array(u.buffer) : u;
  }

  function setLayer(name, dtype, data) {
    const W = state.spec.width, H = state.spec.height;
    let L = state.layers[name];
    if (!L || L.canvas.width !== W || L.canvas.height !== H) {
      const c = document.createElement("canvas");
      c.width = W; c.height = H;
      const cx = c.getContext("2d");
      L = state.layers[name] = { canvas: c, ctx: cx, image: cx.createImageData(Math.max(W, 1), Math.max(H, 1)) };
    }
    L.dtype = dtype;
    L.data = data;
    paint(name, 0, 0, W, H);
  }

  // -- loading -------------------------------------------------------------------------------------
  async function loadLayer(name) {
    const j = await api("GET", `/api/layers/${name}.json?encoding=base64`);
    setLayer(name, j.dtype, decode(j.data, j.dtype));
    return j.version;
  }

  async function loadAll() {
    const info = await api("GET", "/api/map");
    const resized = !state.spec || state.spec.width !== info.spec.width || state.spec.height !== info.spec.height;
    state.spec = info.spec;
    state.instance = info.instance;
    state.poses.robot = info.robot_pose;
    state.poses.hmd = info.hmd_pose;
    $("size").textContent = `${info.spec.width} × ${info.spec.height} cells, ${info.spec.resolution} m`;
    const names = LAYER_ORDER.filter((n) => info.layers.includes(n));
    await loadLegend();
    await Promise.all(names.map(loadLayer));
    await Promise.all([loadObjects(), loadEdits()]);
    state.version = info.version;
    $("version").textContent = String(state.version);
    if (resized) fit();
    draw();
    return info;
  }

  async function loadObjects() {
    try { state.objects = await api("GET", "/api/objects"); } catch (e) { state.objects = null; }
  }

  async function loadEdits() {
    const j = await api("GET", "/api/edits");
    state.edits = j.edits || [];
    const ol = $("edit-list");
    ol.textContent = "";
    for (const e of state.edits.slice(-50)) {
      const li = document.createElement("li");
      li.textContent = `#${e.id} ${e.op} ${e.action} (${e.author})`;
      if (e.active === false) li.className = "undone";
      ol.appendChild(li);
    }
  }

  // -- live deltas ---------------------------------------------------------------------------------
  let ws = null, backoff = 500;
  function connectLive() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const q = new URLSearchParams();
    if (state.version >= 0) q.set("since", String(state.version));
    if (token) q.set("token", token);
    ws = new WebSocket(`${proto}://${location.host}/ws?${q}`);
    ws.onopen = () => { backoff = 500; };
    ws.onmessage = (ev) => onFrame(JSON.parse(ev.data));
    ws.onclose = () => {
      state.live = false;
      $("live").textContent = "reconnecting";
      $("live").className = "off";
      setTimeout(connectLive, backoff);
      backoff = Math.min(5000, backoff * 2);
    };
  }

  let editsDirty = false, objectsDirty = false;
  function onFrame(f) {
    if (f.type === "hello") {
      state.live = true;
      $("live").textContent = "live";
      $("live").className = "on";
      // another run of the server (restarted): versions restarted too, so refetch everything
      const otherRun = state.instance && f.instance !== state.instance;
      state.instance = f.instance;
      if (otherRun || (state.spec && (f.spec.width !== state.spec.width || f.spec.height !== state.spec.height))) {
        loadAll().catch((e) => say(e.message));
      }
      markReady();
    } else if (f.type === "change") {
      if (!state.spec) return;
      for (const d of f.deltas) applyDelta(d);
      if (f.edits || f.deltas.some((d) => d.layer === "edits")) editsDirty = true;
      if (f.objects) objectsDirty = true;
      bump(f.version);
    } else if (f.type === "reset") {
      loadAll().catch((e) => say(e.message));
    } else if (f.type === "pose") {
      state.poses[f.which] = f;
      scheduleDraw();
    } else if (f.type === "path") {
      state.path = f.points;
      scheduleDraw();
    }
  }

  function applyDelta(d) {
    const L = state.layers[d.layer];
    if (!L) return;
    const [ix0, iy0, ix1, iy1] = d.window, W = state.spec.width, w = ix1 - ix0;
    const cells = decode(d.data, d.dtype);
    for (let iy = iy0; iy < iy1; iy++) L.data.set(cells.subarray((iy - iy0) * w, (iy - iy0 + 1) * w), iy * W + ix0);
    paint(d.layer, ix0, iy0, ix1, iy1);
    state.deltas++;
  }

  function bump(v) {
    if (v > state.version) state.version = v;
    $("version").textContent = String(state.version);
    scheduleDraw();
  }

  function markReady() {
    if (!state.ready) {
      state.ready = true;
      document.body.dataset.ready = "1";
    }
  }

  // -- drawing -------------------------------------------------------------------------------------
  let drawPending = false;
  function scheduleDraw() {
    if (drawPending) return;
    drawPending = true;
    requestAnimationFrame(() => {
      drawPending = false;
      if (editsDirty) { editsDirty = false; loadEdits().catch(() => {}); }
      if (objectsDirty) { objectsDirty = false; Promise.all([loadObjects(), loadLegend()]).then(scheduleDraw).catch(() => {}); }
      draw();
    });
  }

  function resize() {
    const r = canvas.getBoundingClientRect();
    canvas.width = Math.max(1, Math.round(r.width));
    canvas.height = Math.max(1, Math.round(r.height));
  }

  function fit() {
    resize();
    if (!state.spec) return;
    const s = Math.min(canvas.width / Math.max(state.spec.width, 1), canvas.height / Math.max(state.spec.height, 1));
    state.view.scale = Math.max(0.05, s * 0.95);
    state.view.ox = (canvas.width - state.spec.width * state.view.scale) / 2;
    state.view.oy = (canvas.height - state.spec.height * state.view.scale) / 2;
    draw();
  }

  function draw() {
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (!state.spec) return;
    const v = state.view, W = state.spec.width, H = state.spec.height;
    ctx.imageSmoothingEnabled = false;
    for (const name of LAYER_ORDER) {
      const L = state.layers[name];
      if (L && state.visible[name]) ctx.drawImage(L.canvas, v.ox, v.oy, W * v.scale, H * v.scale);
    }
    ctx.strokeStyle = "#455a64";
    ctx.lineWidth = 1;
    ctx.strokeRect(v.ox, v.oy, W * v.scale, H * v.scale);
    if (state.visible.objects && state.objects) drawObjects();
    if (state.visible.path && state.path && state.path.length > 1) {
      ctx.strokeStyle = "#1565c0";
      ctx.lineWidth = 3;
      ctx.beginPath();
      state.path.forEach(([x, y], i) => { const [sx, sy] = worldToScreen(x, y); i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); });
      ctx.stroke();
    }
    if (state.visible.poses) {
      if (state.poses.robot) drawPose(state.poses.robot, "#d50000", "robot");
      if (state.poses.hmd) drawPose(state.poses.hmd, "#00838f", "headset");
    }
    if (state.visible.grid) drawGrid(); else state.overlay.grid = null;
    drawOrigin();
    drawMarkers();
    drawDraft();
    drawMeasure();
    drawScaleBar();
    drawReadout();
  }

  // -- scale bar, metre grid, origin, readout ------------------------------------------------------
  const pxPerMetre = () => state.view.scale / state.spec.resolution;
  function niceStep(metres) {
    // the smallest 1, 2 or 5 x 10^k m not below ``metres``
    const k = Math.floor(Math.log10(Math.max(metres, 1e-9)));
    for (const m of [1, 2, 5, 10]) if (m * Math.pow(10, k) >= metres - 1e-12) return m * Math.pow(10, k);
    return 10 * Math.pow(10, k);
  }
  const fmtM = (m) => (m >= 1 ? String(+m.toFixed(2)) : String(+m.toPrecision(2))) + " m";

  function mapCorners() {
    const W = state.spec.width, H = state.spec.height;
    return [[0, 0], [W, 0], [W, H], [0, H]].map(([gx, gy]) => gridToWorld(gx, gy));
  }

  function box(x, y, w, h) {
    ctx.fillStyle = "rgba(255,255,255,0.85)";
    ctx.fillRect(x, y, w, h);
    ctx.strokeStyle = "rgba(0,0,0,0.35)";
    ctx.lineWidth = 1;
    ctx.strokeRect(x + 0.5, y + 0.5, w - 1, h - 1);
  }

  function drawScaleBar() {
    const len = niceStep(90 / pxPerMetre()), px = len * pxPerMetre();
    const x = 12, y = canvas.height - 14;
    box(x - 6, y - 26, px + 12 + 44, 34);
    ctx.fillStyle = "#111";
    ctx.fillRect(x, y - 6, px, 6);
    ctx.fillStyle = "#fff";
    ctx.fillRect(x + px / 2, y - 5, px / 2 - 1, 4);  // alternating halves, as on a map
    ctx.fillStyle = "#111";
    ctx.font = "12px sans-serif";
    ctx.fillText("0", x - 3, y - 10);
    ctx.fillText(fmtM(len), x + px - 8, y - 10);
    state.overlay.scaleBar = { metres: len, px };
  }

  function drawGrid() {
    const step = niceStep(48 / pxPerMetre());
    const cs = mapCorners(), xs = cs.map((c) => c[0]), ys = cs.map((c) => c[1]);
    const x0 = Math.ceil(Math.min(...xs) / step), x1 = Math.floor(Math.max(...xs) / step);
    const y0 = Math.ceil(Math.min(...ys) / step), y1 = Math.floor(Math.max(...ys) / step);
    const [lo, hi] = [[Math.min(...xs), Math.min(...ys)], [Math.max(...xs), Math.max(...ys)]];
    ctx.lineWidth = 1;
    ctx.font = "10px sans-serif";
    let n = 0;
    const line = (a, b, label, at) => {
      const [ax, ay] = worldToScreen(...a), [bx, by] = worldToScreen(...b);
      ctx.strokeStyle = label === "0" ? "rgba(21,101,192,0.55)" : "rgba(38,50,56,0.22)";
      ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
      // labels along the visible edges of the view (clamped inside the canvas), on white
      let [lx, ly] = worldToScreen(...at);
      lx = Math.min(Math.max(lx, 4), canvas.width - 40);
      ly = Math.min(Math.max(ly, 14), canvas.height - 44);
      const w = ctx.measureText(label).width + 4;
      ctx.fillStyle = "rgba(255,255,255,0.8)";
      ctx.fillRect(lx, ly - 11, w, 13);
      ctx.fillStyle = "rgba(38,50,56,0.95)";
      ctx.fillText(label, lx + 2, ly - 1);
      n++;
    };
    if (x1 - x0 < 400 && y1 - y0 < 400) {
      for (let i = x0; i <= x1; i++) { const x = i * step; line([x, lo[1]], [x, hi[1]], fmtNum(x), [x, lo[1]]); }
      for (let j = y0; j <= y1; j++) { const y = j * step; line([lo[0], y], [hi[0], y], fmtNum(y), [lo[0], y]); }
    }
    state.overlay.grid = { step, lines: n };
  }
  const fmtNum = (v) => String(+v.toFixed(6));

  function drawOrigin() {
    // the map frame's origin (0, 0) with its x (red) and y (green) axes, as RViz and Foxglove draw
    const [sx, sy] = worldToScreen(0, 0);
    if (sx < -40 || sy < -40 || sx > canvas.width + 40 || sy > canvas.height + 40) return;
    const L = 28;
    const [ex, ey] = worldToScreen(L / pxPerMetre(), 0), [nx, ny] = worldToScreen(0, L / pxPerMetre());
    ctx.lineWidth = 2;
    for (const [tx, ty, col] of [[ex, ey, "#d32f2f"], [nx, ny, "#388e3c"]]) {
      ctx.strokeStyle = col;
      ctx.beginPath(); ctx.moveTo(sx, sy); ctx.lineTo(tx, ty); ctx.stroke();
    }
    ctx.fillStyle = "#263238";
    ctx.font = "10px sans-serif";
    ctx.fillText("origin", sx + 3, sy + 12);
  }

  function drawReadout() {
    const c = state.cursor;
    let text = "move over the map";
    if (c) {
      const [gx, gy] = worldToGrid(c[0], c[1]);
      text = `x ${c[0].toFixed(2)} m  y ${c[1].toFixed(2)} m  cell (${Math.floor(gx)}, ${Math.floor(gy)})`;
    }
    ctx.font = "12px monospace";
    const w = ctx.measureText(text).width + 12;
    box(canvas.width - w - 8, canvas.height - 28, w, 22);
    ctx.fillStyle = "#111";
    ctx.fillText(text, canvas.width - w - 2, canvas.height - 12);
    state.overlay.readout = text;
  }

  function marker(x, y, col, label, cross) {
    const [sx, sy] = worldToScreen(x, y);
    ctx.strokeStyle = col;
    ctx.fillStyle = col;
    ctx.lineWidth = 3;
    ctx.beginPath();
    if (cross) { ctx.moveTo(sx - 7, sy - 7); ctx.lineTo(sx + 7, sy + 7); ctx.moveTo(sx + 7, sy - 7); ctx.lineTo(sx - 7, sy + 7); }
    else ctx.arc(sx, sy, 6, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.font = "bold 12px sans-serif";
    ctx.fillText(label, sx + 9, sy - 8);
  }

  function drawMarkers() {
    if (state.start) marker(state.start[0], state.start[1], "#2e7d32", "start");
    const g = state.goal;
    if (g) marker(g.x, g.y, g.ok ? "#1565c0" : "#c62828", g.ok ? "goal" : "refused", !g.ok);
    const q = state.inspected;
    if (q && q.inside) {
      const [ix, iy] = q.cell, v = state.view;
      const [sx, sy] = gridToScreen(ix, iy + 1);
      ctx.strokeStyle = "#6a1b9a";
      ctx.lineWidth = 2;
      ctx.strokeRect(sx - 2, sy - 2, v.scale + 4, v.scale + 4);
    }
  }

  function drawMeasure() {
    const m = state.measure;
    if (!m) return;
    const b = m.b || state.cursor;
    if (!b) return;
    const [ax, ay] = worldToScreen(...m.a), [bx, by] = worldToScreen(...b);
    ctx.strokeStyle = "#6a1b9a";
    ctx.lineWidth = 2;
    ctx.setLineDash(m.b ? [] : [5, 4]);
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
    ctx.setLineDash([]);
    for (const [x, y] of [[ax, ay], [bx, by]]) { ctx.beginPath(); ctx.arc(x, y, 3, 0, 2 * Math.PI); ctx.fill(); }
    const d = Math.hypot(b[0] - m.a[0], b[1] - m.a[1]);
    const text = `${d.toFixed(2)} m`;
    ctx.font = "bold 13px sans-serif";
    const w = ctx.measureText(text).width + 8;
    box((ax + bx) / 2 + 6, (ay + by) / 2 - 20, w, 18);
    ctx.fillStyle = "#4a148c";
    ctx.fillText(text, (ax + bx) / 2 + 10, (ay + by) / 2 - 7);
  }

  function drawPose(p, col, label) {
    const [sx, sy] = worldToScreen(p.x, p.y);
    const yaw = p.yaw - state.spec.origin[2];
    const len = Math.max(14, 0.5 / state.spec.resolution * state.view.scale);
    ctx.strokeStyle = col;
    ctx.fillStyle = col;
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.arc(sx, sy, 6, 0, 2 * Math.PI);
    ctx.moveTo(sx, sy);
    ctx.lineTo(sx + len * Math.cos(yaw), sy - len * Math.sin(yaw));
    ctx.stroke();
    ctx.font = "12px sans-serif";
    ctx.fillText(label, sx + 8, sy + 16);
  }

  function drawObjects() {
    ctx.lineWidth = 2;
    ctx.font = "12px sans-serif";
    for (const f of state.objects.features || []) {
      const g = f.geometry || {}, props = f.properties || {};
      const label = props.label || props.class || props.name || "";
      let rings = [];
      if (g.type === "Polygon") rings = g.coordinates;
      else if (g.type === "MultiPolygon") rings = g.coordinates.flat();
      const cls = props.class || props.label || "";
      const colHex = (state.legend && state.legend.classes[cls]) || "#ad1457";
      ctx.strokeStyle = colHex;
      let lx = null, ly = null;
      for (const ring of rings) {
        ctx.beginPath();
        ring.forEach(([x, y], i) => { const [sx, sy] = worldToScreen(x, y); i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); if (lx === null) { lx = sx; ly = sy; } });
        ctx.closePath();
        ctx.stroke();
      }
      if (g.type === "Point") { [lx, ly] = worldToScreen(...g.coordinates); ctx.fillStyle = colHex; ctx.fillRect(lx - 3, ly - 3, 6, 6); }
      const c = props.centroid;
      if (c) [lx, ly] = worldToScreen(c[0], c[1]);
      if (label && lx !== null) {
        ctx.fillStyle = "rgba(255,255,255,0.8)";
        const w = ctx.measureText(label).width;
        ctx.fillRect(lx - 2, ly - 13, w + 4, 16);
        ctx.fillStyle = "#880e4f";
        ctx.fillText(label, lx, ly);
      }
    }
  }

  function drawDraft() {
    const d = state.draft;
    if (!d) return;
    const pts = d.points.concat(d.cursor ? [d.cursor] : []).map(([x, y]) => worldToScreen(x, y));
    if (!pts.length) return;
    ctx.strokeStyle = d.tool === "keepout" ? "#e53935" : d.tool === "erase" ? "#43a047" : d.tool === "clear" ? "#1e88e5" : "#ff8f00";
    ctx.lineWidth = 2;
    ctx.setLineDash([6, 4]);
    ctx.beginPath();
    if (d.tool === "robot") {
      ctx.strokeStyle = "#d50000";
    }
    if (d.tool === "rectangle" || d.tool === "clear") {
      const [a, b] = [pts[0], pts[pts.length - 1]];
      ctx.rect(a[0], a[1], b[0] - a[0], b[1] - a[1]);
    } else {
      pts.forEach(([sx, sy], i) => (i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy)));
      if (d.tool === "polygon" || d.tool === "keepout") ctx.closePath();
    }
    ctx.stroke();
    ctx.setLineDash([]);
  }

  // -- edits ---------------------------------------------------------------------------------------
  const width = () => Math.max(0, Number($("width").value) || 0);
  const author = () => ($("author").value || "web").slice(0, 60);
  const round = (p) => [Math.round(p[0] * 1e4) / 1e4, Math.round(p[1] * 1e4) / 1e4];

  async function submit(edit) {
    try {
      const r = await api("POST", "/api/edits", { edits: [{ ...edit, author: author() }] });
      say(`edit #${r.ids.join(", #")} saved (version ${r.version})`, true);
      if (r.version > state.version) bump(r.version);
    } catch (e) {
      say("edit refused: " + e.message);
    }
  }

  function finishDraft() {
    const d = state.draft;
    state.draft = null;
    canvas.classList.remove("drawing");
    if (!d) return;
    const pts = d.points.map(round);
    if (d.tool === "brush" || d.tool === "erase") {
      if (pts.length) submit({ op: "stroke", action: d.tool === "brush" ? "occupy" : "free", points: pts, width: width() });
    } else if (d.tool === "line") {
      if (pts.length >= 2) submit({ op: "line", action: "occupy", points: [pts[0], pts[pts.length - 1]], thickness: width() });
    } else if (d.tool === "rectangle" || d.tool === "clear") {
      if (pts.length >= 2) submit({ op: "rectangle", action: d.tool === "rectangle" ? "occupy" : "clear", points: [pts[0], pts[pts.length - 1]] });
    } else if (d.tool === "polygon" || d.tool === "keepout") {
      if (pts.length >= 3) submit({ op: "polygon", action: d.tool === "polygon" ? "occupy" : "keepout", points: pts });
      else say("a polygon needs at least 3 points");
    }
    draw();
  }

  async function undoRedo(which) {
    try {
      const r = await api("POST", `/api/${which}`, { author: null });
      say(r.edit ? `${which}: edit #${r.edit.id}` : `nothing to ${which}`, true);
      if (r.version > state.version) bump(r.version);
    } catch (e) {
      say(`${which} failed: ${e.message}`);
    }
  }

  const NO_POSE_HINT = "set a start with the Start tool [S], or the robot's pose with the Robot tool [O]";
  async function planTo(x, y) {
    const body = { goal: [x, y] };
    if (state.start) body.start = state.start;
    try {
      const r = await api("POST", "/api/plan", body);
      state.path = r.path;
      state.goal = { x, y, ok: true };
      say(`path: ${r.length_m.toFixed(2)} m, ${r.path.length} points` + (state.start ? " (from the start you set)" : ""), true);
    } catch (e) {
      state.path = null;
      state.goal = { x, y, ok: false, why: e.message };
      const hint = /no robot pose/.test(e.message) ? ": " + NO_POSE_HINT : "";
      say("no path: " + e.message + hint);
    }
    draw();
  }

  function setStart(w) {
    state.start = [Math.round(w[0] * 1e4) / 1e4, Math.round(w[1] * 1e4) / 1e4];
    say(`start set at ${w[0].toFixed(2)}, ${w[1].toFixed(2)} m: the Goal tool [N] plans from here (Esc clears it)`, true);
    draw();
  }

  async function setRobotPose(a, b) {
    // the drag from a to b gives the heading; a click keeps the current heading (or 0)
    const moved = b && Math.hypot(b[0] - a[0], b[1] - a[1]) > 1e-6;
    const yaw = moved ? Math.atan2(b[1] - a[1], b[0] - a[0]) : (state.poses.robot ? state.poses.robot.yaw : 0);
    try {
      const r = await api("POST", "/api/robot/pose", { x: a[0], y: a[1], yaw });
      state.start = null;  // the Goal tool plans from the robot again
      say(`robot pose set: ${a[0].toFixed(2)}, ${a[1].toFixed(2)} m, heading ${(yaw * 180 / Math.PI).toFixed(0)}° (version ${r.version})`, true);
      if (r.version > state.version) bump(r.version);
    } catch (e) {
      say("robot pose refused: " + e.message);
    }
    draw();
  }

  function measureAt(w) {
    const m = state.measure;
    if (!m || m.b) state.measure = { a: w, b: null };
    else {
      m.b = w;
      const d = Math.hypot(w[0] - m.a[0], w[1] - m.a[1]);
      $("measured").textContent = `${d.toFixed(3)} m`;
      say(`distance ${d.toFixed(3)} m (dx ${(w[0] - m.a[0]).toFixed(3)}, dy ${(w[1] - m.a[1]).toFixed(3)})`, true);
    }
    draw();
  }

  async function inspectAt(w) {
    try {
      const q = await api("GET", `/api/cell?x=${encodeURIComponent(w[0])}&y=${encodeURIComponent(w[1])}`);
      state.inspected = q;
      showInspector(q);
    } catch (e) {
      say("inspect failed: " + e.message);
    }
    draw();
  }

  function showInspector(q) {
    const el = $("inspector");
    el.textContent = "";
    const add = (tag, text, cls) => { const n = document.createElement(tag); n.textContent = text; if (cls) n.className = cls; el.appendChild(n); return n; };
    add("div", `cell (${q.cell[0]}, ${q.cell[1]})` + (q.centre ? ` at ${q.centre[0].toFixed(2)}, ${q.centre[1].toFixed(2)} m` : ""), "cell");
    add("div", q.why, "why");
    if (!q.inside) return;
    add("div", `source: ${q.source.name}`, "source");
    const e = q.edit || q.keepout_edit;
    if (e) add("div", `edit #${e.id} (${e.op} ${e.action}) by ${e.author}`, "edit");
    const ol = add("ol", "");
    for (const step of q.chain) { const li = document.createElement("li"); li.textContent = step; ol.appendChild(li); }
  }

  // -- input ---------------------------------------------------------------------------------------
  let panning = null;
  const TWO_POINT = new Set(["line", "rectangle", "clear"]);  // drag, or click start then end
  const CLICK_PX = 4;  // a press and release closer than this (screen px) is a click
  function pos(ev) {
    const r = canvas.getBoundingClientRect();
    return [ev.clientX - r.left, ev.clientY - r.top];
  }

  canvas.addEventListener("contextmenu", (ev) => ev.preventDefault());
  canvas.addEventListener("mousedown", (ev) => {
    if (!state.spec) return;
    canvas.focus();
    const [sx, sy] = pos(ev);
    const w = screenToWorld(sx, sy);
    if (state.tool === "pan" || ev.button !== 0) {
      panning = { sx, sy, ox: state.view.ox, oy: state.view.oy };
      return;
    }
    const t = state.tool;
    if (t === "goal") { planTo(w[0], w[1]); return; }
    if (t === "start") { setStart(w); return; }
    if (t === "measure") { measureAt(w); return; }
    if (t === "inspect") { inspectAt(w); return; }
    if (t === "robot") { state.draft = { tool: t, points: [w], down: [sx, sy] }; draw(); return; }
    const d = state.draft;
    if (TWO_POINT.has(t) && d && d.tool === t && d.waiting) {
      // click, click: this press is the second point
      d.points.push(w);
      d.cursor = null;
      finishDraft();
      return;
    }
    if (t === "polygon" || t === "keepout") {
      if (!state.draft) state.draft = { tool: t, points: [] };
      state.draft.points.push(w);
      canvas.classList.add("drawing");
    } else {
      state.draft = { tool: t, points: [w], down: [sx, sy] };
      canvas.classList.add("drawing");
    }
    draw();
  });
  canvas.addEventListener("mousemove", (ev) => {
    if (!state.spec) return;
    const [sx, sy] = pos(ev);
    const w = screenToWorld(sx, sy);
    const [gx, gy] = screenToGrid(sx, sy);
    $("cursor").textContent = `${w[0].toFixed(2)}, ${w[1].toFixed(2)} m  [${Math.floor(gx)}, ${Math.floor(gy)}]`;
    state.cursor = w;
    if (panning) {
      state.view.ox = panning.ox + sx - panning.sx;
      state.view.oy = panning.oy + sy - panning.sy;
      draw();
      return;
    }
    const d = state.draft;
    if (!d) { scheduleDraw(); return; }  // the readout and the measure line follow the cursor
    if ((d.tool === "brush" || d.tool === "erase") && (ev.buttons & 1)) d.points.push(w);
    else d.cursor = w;
    draw();
  });
  canvas.addEventListener("mouseleave", () => { state.cursor = null; scheduleDraw(); });
  window.addEventListener("mouseup", (ev) => {
    if (panning) { panning = null; return; }
    const d = state.draft;
    if (!d || !state.spec) return;
    const [sx, sy] = pos(ev);
    const w = screenToWorld(sx, sy);
    if (d.tool === "robot") {
      state.draft = null;
      const dragged = d.down && Math.hypot(sx - d.down[0], sy - d.down[1]) >= CLICK_PX;
      setRobotPose(d.points[0], dragged ? w : null);
      return;
    }
    if (d.tool === "brush" || d.tool === "erase") finishDraft();
    else if (TWO_POINT.has(d.tool) && !d.waiting) {
      if (d.down && Math.hypot(sx - d.down[0], sy - d.down[1]) < CLICK_PX) {
        // a click, not a drag: wait for the second point (the cursor shows the shape)
        d.waiting = true;
        d.cursor = w;
        say(d.tool === "line" ? "wall: click the end point (Esc cancels)" : "click the opposite corner (Esc cancels)", true);
        draw();
        return;
      }
      d.points.push(w);
      finishDraft();
    }
  });
  canvas.addEventListener("dblclick", (ev) => {
    const d = state.draft;
    if (d && (d.tool === "polygon" || d.tool === "keepout")) {
      // the double click added two points at the same place: keep one
      if (d.points.length >= 2) {
        const [a, b] = d.points.slice(-2);
        if (Math.hypot(a[0] - b[0], a[1] - b[1]) < 1e-9) d.points.pop();
      }
      finishDraft();
    }
    ev.preventDefault();
  });
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    if (!state.spec) return;
    const [sx, sy] = pos(ev);
    const k = Math.exp(-ev.deltaY * 0.0015);
    const v = state.view;
    const s = Math.min(200, Math.max(0.05, v.scale * k));
    v.ox = sx - (sx - v.ox) * (s / v.scale);
    v.oy = sy - (sy - v.oy) * (s / v.scale);
    v.scale = s;
    draw();
  }, { passive: false });

  const KEYS = { p: "pan", b: "brush", l: "line", g: "polygon", r: "rectangle", e: "erase", k: "keepout", c: "clear", n: "goal", s: "start", o: "robot", m: "measure", i: "inspect" };
  window.addEventListener("keydown", (ev) => {
    if (ev.target instanceof HTMLInputElement) return;
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z") { ev.preventDefault(); undoRedo(ev.shiftKey ? "redo" : "undo"); return; }
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "y") { ev.preventDefault(); undoRedo("redo"); return; }
    if (ev.key === "Enter") { finishDraft(); return; }
    if (ev.key === "Escape") {
      if (!state.draft && state.tool === "start" && state.start) { state.start = null; say("start cleared: the Goal tool plans from the robot", true); }
      state.draft = null; state.measure = null;
      canvas.classList.remove("drawing"); draw(); return;
    }
    const t = KEYS[ev.key.toLowerCase()];
    if (t && !ev.ctrlKey && !ev.metaKey) selectTool(t);
  });

  function selectTool(t) {
    state.tool = t;
    state.draft = null;
    for (const b of document.querySelectorAll("#tools button")) b.classList.toggle("active", b.dataset.tool === t);
    canvas.style.cursor = t === "pan" ? "grab" : "crosshair";
    draw();
  }
  for (const b of document.querySelectorAll("#tools button")) b.addEventListener("click", () => selectTool(b.dataset.tool));
  for (const cb of document.querySelectorAll("#layers input")) {
    state.visible[cb.dataset.layer] = cb.checked;
    cb.addEventListener("change", () => { state.visible[cb.dataset.layer] = cb.checked; renderLegend(); draw(); });
  }
  $("undo").addEventListener("click", () => undoRedo("undo"));
  $("redo").addEventListener("click", () => undoRedo("redo"));
  $("fit").addEventListener("click", fit);
  if (token) $("export").href = "/api/export?token=" + encodeURIComponent(token);
  window.addEventListener("resize", () => { resize(); draw(); });

  resize();
  loadAll().then(connectLive).catch((e) => { say("could not load the session: " + e.message); setTimeout(() => location.reload(), 3000); });
})();
