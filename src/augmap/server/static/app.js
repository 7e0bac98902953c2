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
  };
  window.augmapUI = { state, reload: loadAll, cellAt, worldToScreen: (x, y) => worldToScreen(x, y), worldToCell: (x, y) => worldToGrid(x, y).map(Math.floor) };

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

  // -- colours per layer -------------------------------------------------------------------------
  function colour(name, v, out, o) {
    let r = 0, g = 0, b = 0, a = 0;
    if (name === "augmented" || name === "robot") {
      if (v < 0) { r = g = b = 205; a = 255; } else { r = g = b = Math.round(254 - v * 2.54); a = 255; }
    } else if (name === "hmd") {
      if (v >= 65) { r = 0; g = 151; b = 167; a = 210; } else if (v >= 0 && v <= 25) { r = 128; g = 222; b = 234; a = 70; }
    } else if (name === "edits") {
      if (v >= 65) { r = 255; g = 143; b = 0; a = 230; } else if (v >= 0 && v <= 25) { r = 102; g = 187; b = 106; a = 150; }
    } else if (name === "keepout") {
      if (v > 0) { r = 229; g = 57; b = 53; a = 110; }
    } else if (name === "objects") {
      if (v > 0) { r = 216; g = 27; b = 96; a = 170; }
    } else if (name === "dynamic") {
      if (v > 0) { r = 253; g = 216; b = 53; a = 210; }
    } else if (name === "costmap") {
      if (v === 254) { r = 106; g = 27; b = 154; a = 170; } else if (v === 253) { r = 0; g = 131; b = 143; a = 110; }
      else if (v >= 1 && v <= 252) { const t = v / 252; r = 255; g = Math.round(200 * (1 - t)); b = 0; a = 30 + Math.round(90 * t); }
    }
    out[o] = r; out[o + 1] = g; out[o + 2] = b; out[o + 3] = a;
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
      if (objectsDirty) { objectsDirty = false; loadObjects().then(scheduleDraw).catch(() => {}); }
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
    drawDraft();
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
      ctx.strokeStyle = "#ad1457";
      let lx = null, ly = null;
      for (const ring of rings) {
        ctx.beginPath();
        ring.forEach(([x, y], i) => { const [sx, sy] = worldToScreen(x, y); i ? ctx.lineTo(sx, sy) : ctx.moveTo(sx, sy); if (lx === null) { lx = sx; ly = sy; } });
        ctx.closePath();
        ctx.stroke();
      }
      if (g.type === "Point") { [lx, ly] = worldToScreen(...g.coordinates); ctx.fillStyle = "#ad1457"; ctx.fillRect(lx - 3, ly - 3, 6, 6); }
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

  async function planTo(x, y) {
    try {
      const r = await api("POST", "/api/plan", { goal: [x, y] });
      state.path = r.path;
      say(`path: ${r.length_m.toFixed(2)} m, ${r.path.length} points`, true);
    } catch (e) {
      state.path = null;
      say("no path: " + e.message);
    }
    draw();
  }

  // -- input ---------------------------------------------------------------------------------------
  let panning = null;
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
    if (t === "polygon" || t === "keepout") {
      if (!state.draft) state.draft = { tool: t, points: [] };
      state.draft.points.push(w);
      canvas.classList.add("drawing");
    } else {
      state.draft = { tool: t, points: [w] };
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
    if (panning) {
      state.view.ox = panning.ox + sx - panning.sx;
      state.view.oy = panning.oy + sy - panning.sy;
      draw();
      return;
    }
    const d = state.draft;
    if (!d) return;
    if ((d.tool === "brush" || d.tool === "erase") && (ev.buttons & 1)) d.points.push(w);
    else d.cursor = w;
    draw();
  });
  window.addEventListener("mouseup", (ev) => {
    if (panning) { panning = null; return; }
    const d = state.draft;
    if (!d || !state.spec) return;
    const [sx, sy] = pos(ev);
    const w = screenToWorld(sx, sy);
    if (d.tool === "brush" || d.tool === "erase") finishDraft();
    else if (d.tool === "line" || d.tool === "rectangle" || d.tool === "clear") {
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

  const KEYS = { p: "pan", b: "brush", l: "line", g: "polygon", r: "rectangle", e: "erase", k: "keepout", c: "clear", n: "goal" };
  window.addEventListener("keydown", (ev) => {
    if (ev.target instanceof HTMLInputElement) return;
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "z") { ev.preventDefault(); undoRedo(ev.shiftKey ? "redo" : "undo"); return; }
    if ((ev.ctrlKey || ev.metaKey) && ev.key.toLowerCase() === "y") { ev.preventDefault(); undoRedo("redo"); return; }
    if (ev.key === "Enter") { finishDraft(); return; }
    if (ev.key === "Escape") { state.draft = null; canvas.classList.remove("drawing"); draw(); return; }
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
    cb.addEventListener("change", () => { state.visible[cb.dataset.layer] = cb.checked; draw(); });
  }
  $("undo").addEventListener("click", () => undoRedo("undo"));
  $("redo").addEventListener("click", () => undoRedo("redo"));
  $("fit").addEventListener("click", fit);
  if (token) $("export").href = "/api/export?token=" + encodeURIComponent(token);
  window.addEventListener("resize", () => { resize(); draw(); });

  resize();
  loadAll().then(connectLive).catch((e) => { say("could not load the session: " + e.message); setTimeout(() => location.reload(), 3000); });
})();
