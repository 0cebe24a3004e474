// cellctl operator screen: state and frames over one WebSocket, actions by POST.
// Plain JavaScript, no build step, no external resource (a line PC is offline).
"use strict";

const $ = (id) => document.getElementById(id);
const hmi = { frames: {}, seq: {}, states: 0, session: null, snap: null, ws: null };
window.hmi = hmi;                     // read by the browser tests
const cams = {};                      // name -> {live, inspected, el, canvas}
let viewer = null;                    // {camera, which} or {gallery: item}
let galleryKey = "";

const LAYER_COLOUR = { upper: "#00c8ff", lower: "#d8d8d8", scrap: "#ff8c00" };

function fmtTime(t) {
  if (t === null || t === undefined) return "-";
  const d = new Date(t * 1000);
  return d.toLocaleTimeString([], { hour12: false });
}
function num(v, digits) {
  return v === null || v === undefined ? "-" : Number(v).toFixed(digits);
}
function text(el, value) { if (el.textContent !== String(value)) el.textContent = value; }
function td(row, value, cls) {
  const c = document.createElement("td");
  c.textContent = value === null || value === undefined ? "" : value;
  if (cls) c.className = cls;
  row.appendChild(c);
  return c;
}

// -- session and actions ----------------------------------------------------------------------
async function loadSession() {
  const r = await fetch("/api/session", { credentials: "same-origin" });
  hmi.session = await r.json();
  const s = hmi.session;
  text($("user-label"), s.user ? `${s.user} (${s.role})` : "not logged in");
  $("login-btn").hidden = !!s.user;
  $("logout-btn").hidden = !s.user;
}

function say(message, refused) {
  const el = $("action-msg");
  el.textContent = message;
  el.className = refused ? "msg refused" : "msg";
}

async function post(url, body) {
  const headers = { "Content-Type": "application/json" };
  if (hmi.session && hmi.session.csrf) headers["X-CSRF-Token"] = hmi.session.csrf;
  const r = await fetch(url, { method: "POST", headers, credentials: "same-origin",
                               body: JSON.stringify(body || {}) });
  let data = {};
  try { data = await r.json(); } catch (e) { data = { error: `HTTP ${r.status}` }; }
  return { ok: r.ok, status: r.status, data };
}

async function act(command, args) {
  const r = await post(`/api/action/${command}`, args || {});
  if (r.ok) say(`${command}: ${r.data.message}`, false);
  else say(`${command} refused: ${r.data.error}`, true);
  return r;
}

function openLogin() {
  $("login-error").textContent = "";
  $("login-dialog").showModal();
  $("login-user").focus();
}

async function submitLogin(ev) {
  ev.preventDefault();
  const r = await post("/api/login", { user: $("login-user").value, password: $("login-pass").value });
  $("login-pass").value = "";
  if (!r.ok) { $("login-error").textContent = r.data.error; return; }
  $("login-dialog").close();
  await loadSession();
  say(`logged in as ${r.data.user} (${r.data.role})`, false);
}

async function logout() {
  await post("/api/logout", {});
  await loadSession();
  say("logged out", false);
}

// -- cameras ------------------------------------------------------------------------------------
function cameraTile(name) {
  if (cams[name]) return cams[name];
  const el = document.createElement("div");
  el.className = "cam";
  el.dataset.camera = name;
  const canvas = document.createElement("canvas");
  canvas.width = 640; canvas.height = 480;
  const label = document.createElement("div");
  label.className = "cam-label";
  label.innerHTML = `<span class="name"></span><span class="info"></span>`;
  label.querySelector(".name").textContent = name;
  el.appendChild(canvas); el.appendChild(label);
  el.addEventListener("click", () => openViewer({ camera: name, which: "live" }));
  $("cams").appendChild(el);
  cams[name] = { el, canvas, label, live: null, inspected: null };
  hmi.frames[name] = 0;
  return cams[name];
}

function drawFrame(canvas, item, overlayMode) {
  if (!item) return;
  const g = canvas.getContext("2d");
  if (canvas.width !== item.bitmap.width || canvas.height !== item.bitmap.height) {
    canvas.width = item.bitmap.width; canvas.height = item.bitmap.height;
  }
  g.drawImage(item.bitmap, 0, 0);
  const h = item.header;
  if (h.overlay && overlayMode !== "none") {
    const own = h.overlay_seq === h.seq;
    drawOverlay(g, h.overlay, h.scale, own);
  }
}

let K = 1;                            // overlay size: canvas px per 640 px of width

function cross(g, x, y, size, angleDeg) {
  size *= K;
  const a = (angleDeg || 0) * Math.PI / 180, c = Math.cos(a) * size, s = Math.sin(a) * size;
  g.beginPath();
  g.moveTo(x - c, y - s); g.lineTo(x + c, y + s);
  g.moveTo(x + s, y - c); g.lineTo(x - s, y + c);
  g.stroke();
}

function label(g, str, x, y, colour) {
  g.font = `bold ${Math.round(13 * K)}px sans-serif`;
  g.lineWidth = 3 * K; g.strokeStyle = "#000"; g.strokeText(str, x, y);
  g.fillStyle = colour || "#fff"; g.fillText(str, x, y);
}

function drawOverlay(g, ov, scale, own) {
  g.save();
  K = Math.max(1, g.canvas.width / 640);
  const lw = (w) => w * K;
  g.globalAlpha = own ? 1.0 : 0.55;
  if (!own) g.setLineDash([6, 4]);
  const S = (v) => v * scale;
  const bad = ov.ok === false;
  if (ov.recipe === "dp" || ov.recipe === "log") {
    if (ov.window_px) {
      const [x0, y0, x1, y1] = ov.window_px;
      g.strokeStyle = "#bbb"; g.lineWidth = lw(1);
      g.setLineDash([4 * K, 4 * K]); g.strokeRect(S(x0), S(y0), S(x1 - x0), S(y1 - y0));
      g.setLineDash(own ? [] : [6, 4]);
    }
    g.strokeStyle = "#ddd"; g.lineWidth = lw(1);
    for (const c of ov.candidates || []) cross(g, S(c.x_px), S(c.y_px), 5, 45);
    if (ov.goal_px) {
      const [gx, gy] = ov.goal_px;
      g.strokeStyle = "#fff"; g.lineWidth = lw(2);
      g.beginPath(); g.arc(S(gx), S(gy), 10 * K, 0, 2 * Math.PI); g.stroke();
      cross(g, S(gx), S(gy), 16, 0);
      if (ov.found) {
        g.beginPath(); g.moveTo(S(ov.found.x_px), S(ov.found.y_px)); g.lineTo(S(gx), S(gy)); g.stroke();
      }
      label(g, `target; residual ${num(ov.residual_mm * 1000, 1)} um ${num(ov.residual_deg, 4)} deg`,
            S(gx) + 14 * K, S(gy) + 26 * K);
    }
    if (ov.found) {
      const f = ov.found;
      g.strokeStyle = bad ? "#ff2020" : "#fff"; g.lineWidth = lw(3);
      cross(g, S(f.x_px), S(f.y_px), 22, f.angle_deg);
      label(g, `${ov.what || "corner"} ${num(f.score, 3)}  ${num(f.angle_deg, 2)} deg`,
            S(f.x_px) + 14 * K, S(f.y_px) - 12 * K, bad ? "#ff4040" : "#fff");
    }
  } else if (ov.recipe === "drip") {
    for (const p of ov.parts || []) {
      const col = LAYER_COLOUR[p.layer] || "#fff";
      g.strokeStyle = col; g.lineWidth = lw(p.order === 1 ? 3 : 2);
      g.beginPath();
      p.outline_px.forEach(([x, y], i) => (i ? g.lineTo(S(x), S(y)) : g.moveTo(S(x), S(y))));
      g.closePath(); g.stroke();
      if (p.order) {
        g.fillStyle = col;
        g.beginPath(); g.arc(S(p.x_px), S(p.y_px), 11 * K, 0, 2 * Math.PI); g.fill();
        g.fillStyle = "#000"; g.font = `bold ${Math.round(13 * K)}px sans-serif`;
        g.textAlign = "center";
        g.fillText(String(p.order), S(p.x_px), S(p.y_px) + 5 * K); g.textAlign = "start";
      } else {
        label(g, p.layer, S(p.x_px) + 8 * K, S(p.y_px), col);
      }
    }
  }
  if (ov.message) label(g, ov.message, 8 * K, 20 * K, bad ? "#ff4040" : "#fff");
  g.restore();
}

async function onFrame(buf) {
  const view = new DataView(buf);
  const n = view.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const blob = new Blob([new Uint8Array(buf, 4 + n)], { type: "image/jpeg" });
  const bitmap = await createImageBitmap(blob);
  const cam = cameraTile(header.camera);
  const item = { header, bitmap };
  if (header.which === "inspected") {
    if (cam.inspected) cam.inspected.bitmap.close();
    cam.inspected = item;
  } else {
    if (cam.live) cam.live.bitmap.close();
    cam.live = item;
    drawFrame(cam.canvas, item);
    hmi.frames[header.camera] += 1;
    hmi.seq[header.camera] = header.seq;
    cam.canvas.dataset.seq = header.seq;
  }
  if (viewer && viewer.camera === header.camera && viewer.which === header.which) {
    drawFrame($("viewer-canvas"), item);
  }
}

function cameraLabels(snap) {
  for (const [name, info] of Object.entries(snap.cameras)) {
    const cam = cameraTile(name);
    const el = cam.label.querySelector(".info");
    const ov = info.overlay;
    let s = info.age_s === null ? "no image" : `${num(info.age_s, 1)} s`;
    let cls = info.age_s === null || info.age_s > 3 ? "stale" : "";
    if (ov) {
      s += ` | ${ov.recipe} ${ov.step}${ov.ok === false ? " NG" : ""} ${num(info.inspected_age_s, 0)} s ago`;
      if (ov.ok === false && !cls) cls = "ng";
    }
    if (snap.live_errors && snap.live_errors[name]) { s += ` | ${snap.live_errors[name]}`; cls = "stale"; }
    text(el, s);
    el.className = "info " + cls;
  }
}

// -- the viewer (large view) -----------------------------------------------------------------------
function openViewer(v) {
  viewer = v;
  const d = $("viewer");
  $("viewer-live").classList.toggle("active", v.which === "live");
  $("viewer-insp").classList.toggle("active", v.which === "inspected");
  $("viewer-live").hidden = $("viewer-insp").hidden = !v.camera;
  if (v.camera) {
    text($("viewer-title"), `camera ${v.camera}`);
    const item = cams[v.camera] && cams[v.camera][v.which];
    $("viewer-info").textContent = item ? "" : `no ${v.which} frame yet`;
    if (item) drawFrame($("viewer-canvas"), item);
  } else {
    const it = v.gallery;
    text($("viewer-title"), `cycle ${it.cycle_index} (SEQ ${it.seq}) ${it.status.toUpperCase()} - ${it.camera}`);
    $("viewer-info").textContent = it.message || "";
    showGalleryImage(it);
  }
  if (!d.open) d.showModal();
}

async function showGalleryImage(it) {
  const r = await fetch(`/api/gallery/${it.image_id}.jpg?w=1600`, { credentials: "same-origin" });
  if (!r.ok) { $("viewer-info").textContent = (await r.json()).error; return; }
  const scale = parseFloat(r.headers.get("X-Image-Scale") || "1");
  const bitmap = await createImageBitmap(await r.blob());
  drawFrame($("viewer-canvas"), { bitmap, header: { overlay: it.overlay, scale, seq: 1, overlay_seq: 1 } });
}

// -- the state ------------------------------------------------------------------------------------
function render(snap) {
  hmi.snap = snap;
  hmi.states += 1;
  const st = snap.state;
  text($("cell-name"), snap.cell_name || "cell");
  const stEl = $("state");
  text(stEl, st.state);
  const faulted = ["Aborting", "Aborted", "Clearing"].includes(st.state);
  const attention = !faulted && ["Held", "Holding", "Stopped", "Stopping"].includes(st.state);
  stEl.className = "state" + (faulted ? " faulted" : attention ? " attention" : "");
  text($("mode"), st.mode);
  $("mode").className = "mode" + (st.mode === "AUTO" ? "" : " maintenance");
  for (const c of ["red", "amber", "green"]) {
    document.querySelector(`#stacklight .lamp.${c}`).classList.toggle("on", st.stack_light === c);
  }
  const banner = $("banner");
  banner.hidden = !faulted;
  if (faulted) text(banner, `FAULT ${st.fault_code}: ${st.fault_message}`);

  text($("st-state"), `${st.state} (PackML ${st.packml}) since ${fmtTime(st.since)}`);
  text($("st-mode"), st.mode === "AUTO" ? "AUTO (the PLC runs the line)" : "MAINTENANCE (the PLC's AUTO is off)");
  text($("st-recipe"), `${st.recipe || "-"} / ${st.product || "-"}` +
       (st.selected_recipe || st.selected_product ? `  (for 0: ${st.selected_recipe || "-"} / ${st.selected_product || "-"})` : ""));
  text($("st-current"), st.current && st.current.cycle ? `cycle ${st.current.cycle}, SEQ ${st.current.seq}, ${st.current.recipe}` : "none");
  const plc = st.plc || {};
  const plcEl = $("st-plc");
  text(plcEl, plc.connected ? `connected (CMD ${(plc.bits || []).join(" ")})` : `DOWN ${plc.error || ""}`);
  plcEl.className = plc.connected ? "" : "bad";
  const hbEl = $("st-hb");
  text(hbEl, `${num(plc.heartbeat_age_s, 1)} s`);
  hbEl.className = plc.heartbeat_ok ? "" : "bad";
  const rb = st.robot || {};
  const rEl = $("st-robot");
  text(rEl, rb.state ? `${rb.state}${rb.tcp_mm ? ` at (${rb.tcp_mm.join(", ")}) mm` : ""}` : "-");
  rEl.className = ["protective_stop", "emergency_stop", "disconnected"].includes(rb.state) ? "bad" : "";
  text($("st-safety"), `${rb.mode ?? "-"} / ${rb.safety ?? "-"}`);
  text($("st-screen"), st.screen_stop ? "STOP" : st.screen_hold ? "HOLD" : "nothing");
  $("st-screen").className = st.screen_stop || st.screen_hold ? "ng" : "";

  cameraLabels(snap);
  renderAlarms(snap.alarms);
  renderStats(snap);
  renderResults(snap.results);
  renderCalibration(snap);
  const key = `${snap.counts.start.ng}/${snap.counts.start.fault}`;
  if (key !== galleryKey) {          // the images are written a moment after the cycle ends
    galleryKey = key;
    loadGallery(); setTimeout(loadGallery, 3000); setTimeout(loadGallery, 10000);
  }
}

function renderAlarms(alarms) {
  const body = $("alarms-active").querySelector("tbody");
  body.textContent = "";
  for (const a of alarms.active) {
    const tr = document.createElement("tr");
    tr.className = a.acked_at ? "" : "unacked";
    tr.dataset.alarm = a.id;
    td(tr, a.code, a.cleared_at ? "" : "bad");
    td(tr, `${a.text}: ${a.message}`);
    td(tr, fmtTime(a.raised_at));
    td(tr, (a.cleared_at ? "cleared" : "ACTIVE") + (a.acked_at ? `, acked by ${a.acked_by}` : ", unacknowledged"));
    const cell = td(tr, "");
    if (!a.acked_at) {
      const b = document.createElement("button");
      b.type = "button"; b.className = "small ack"; b.textContent = "Acknowledge";
      b.addEventListener("click", () => act("ack", { alarm: a.id }));
      cell.appendChild(b);
    }
    body.appendChild(tr);
  }
  $("alarms-none").hidden = alarms.active.length > 0;
  const hist = $("alarms-history").querySelector("tbody");
  hist.textContent = "";
  for (const a of alarms.history.slice(0, 50)) {
    const tr = document.createElement("tr");
    td(tr, a.code); td(tr, a.message); td(tr, fmtTime(a.raised_at));
    td(tr, a.acked_at ? `${fmtTime(a.acked_at)} ${a.acked_by}` : "-");
    td(tr, a.cleared_at ? fmtTime(a.cleared_at) : "active");
    hist.appendChild(tr);
  }
}

function renderStats(snap) {
  const s = snap.stats, c = snap.counts;
  for (const [id, counts, y] of [["counts-start", c.start, s.yield_start], ["counts-reset", c.reset, s.yield_reset]]) {
    const cells = $(id).querySelectorAll("td");
    text(cells[0], counts.ok); text(cells[1], counts.ng); text(cells[2], counts.fault);
    text(cells[3], y === null ? "-" : `${num(y * 100, 1)} %`);
  }
  text($("s-ct"), `${num(s.cycle_s.last, 2)} / ${num(s.cycle_s.median, 2)} / ${num(s.cycle_s.worst, 2)} s`);
  text($("s-ppm"), num(s.parts_per_min, 2));
  text($("s-vis"), `${num(s.vision_ms.last, 0)} / ${num(s.vision_ms.median, 0)} ms`);
  text($("s-it"), `${s.iterations.last ?? "-"} / ${s.iterations.median ?? "-"}`);
  text($("s-res"), `${num(s.residual_mm.last === null ? null : s.residual_mm.last * 1000, 1)} / ` +
       `${num(s.residual_mm.median === null ? null : s.residual_mm.median * 1000, 1)} um`);
  drawTrend(snap.trend);
}

function drawTrend(points) {
  const cv = $("trend"), g = cv.getContext("2d");
  const W = cv.width, H = cv.height, L = 40, R = 40, T = 10, B = 20;
  g.clearRect(0, 0, W, H);
  g.strokeStyle = "#999"; g.lineWidth = 1; g.strokeRect(L, T, W - L - R, H - T - B);
  if (!points.length) return;
  const ct = points.map((p) => p.cycle_s || 0);
  const res = points.map((p) => (p.residual_mm === null ? null : p.residual_mm * 1000));
  const ctMax = Math.max(1, ...ct) * 1.1;
  const resMax = Math.max(1, ...res.filter((v) => v !== null)) * 1.1;
  const n = Math.max(points.length, 2);
  const X = (i) => L + (W - L - R) * (i / (n - 1));
  g.fillStyle = "#333"; g.font = "11px sans-serif";
  g.fillText(`${ctMax.toFixed(1)} s`, 2, T + 8); g.fillText("0", 2, H - B);
  g.fillText(`${resMax.toFixed(0)} um`, W - R + 3, T + 8);
  g.strokeStyle = "#222"; g.lineWidth = 1.5; g.beginPath();
  ct.forEach((v, i) => { const y = H - B - (H - T - B) * v / ctMax; i ? g.lineTo(X(i), y) : g.moveTo(X(i), y); });
  g.stroke();
  g.fillStyle = "#555";
  res.forEach((v, i) => { if (v === null) return; const y = H - B - (H - T - B) * v / resMax; g.fillRect(X(i) - 2, y - 2, 4, 4); });
  g.fillStyle = "#d20000";
  points.forEach((p, i) => { if (p.status === "ok") return; g.beginPath(); g.moveTo(X(i), H - B - 8); g.lineTo(X(i) - 4, H - B); g.lineTo(X(i) + 4, H - B); g.fill(); });
}

function renderResults(rows) {
  const body = $("results").querySelector("tbody");
  body.textContent = "";
  for (const r of rows) {
    const tr = document.createElement("tr");
    tr.dataset.status = r.status;
    td(tr, r.id); td(tr, r.cycle_index); td(tr, r.seq); td(tr, r.recipe); td(tr, r.product);
    td(tr, r.status.toUpperCase(), r.status === "fault" ? "bad" : r.status === "ng" ? "ng" : "");
    td(tr, r.fault_code || r.result_code);
    td(tr, num(r.cycle_s, 2)); td(tr, r.iterations ?? "");
    td(tr, r.residual_mm === null ? "" : num(r.residual_mm * 1000, 1));
    td(tr, r.residual_deg === null ? "" : num(r.residual_deg, 4));
    td(tr, num(r.x_mm, 2)); td(tr, num(r.y_mm, 2)); td(tr, num(r.theta_deg, 3));
    td(tr, r.parts_found === null ? "" : `${r.parts_found}/${r.parts_upper}`);
    td(tr, num(r.vision_ms, 0)); td(tr, fmtTime(r.ended_at)); td(tr, r.message || "");
    body.appendChild(tr);
  }
}

function renderCalibration(snap) {
  const cal = snap.calibration || {};
  text($("cal-file"), cal.error ? `calibration: ${cal.error}` : `file ${cal.file || "-"}`);
  const body = $("calib").querySelector("tbody");
  body.textContent = "";
  for (const [name, c] of Object.entries(cal.cameras || {})) {
    const tr = document.createElement("tr");
    td(tr, name); td(tr, (c.date || "").replace("T", " ").slice(0, 19));
    td(tr, num(c.rms_mm, 4)); td(tr, num(c.max_mm, 4));
    td(tr, c.rotation_centre_mm ? c.rotation_centre_mm.map((v) => v.toFixed(2)).join(", ") : "-");
    td(tr, c.passed === false ? "FAILED" : c.passed ? "passed" : "-", c.passed === false ? "bad" : "");
    body.appendChild(tr);
  }
  const v = cal.verify;
  const el = $("verify-result");
  if (snap.state.verifying) { text(el, "verify running: the robot moves"); el.className = "msg"; }
  else if (v) {
    const cams = Object.entries(v.cameras || {}).map(([n, d]) => `${n} ${num(d.drift_mm, 4)} mm`).join(", ");
    text(el, v.error ? `verify did not finish: ${v.error}` :
         `verify ${v.ok ? "passed" : "FAILED"} at ${fmtTime(v.at)}: drift ${cams}; plate geometry ${num(v.geometry_mm, 4)} mm (limit ${v.limit_mm} mm)`);
    el.className = v.ok ? "msg" : "msg refused";
  }
  fillSelect($("sel-recipe"), Object.keys(snap.recipes || {}));
  fillSelect($("sel-product"), Object.entries(snap.products || {}).map(([k, n]) => [k, `${k} ${n}`]));
}

function fillSelect(sel, items) {
  const want = JSON.stringify(items);
  if (sel.dataset.items === want) return;
  sel.dataset.items = want;
  sel.textContent = "";
  for (const it of items) {
    const [value, label] = Array.isArray(it) ? it : [it, it];
    const o = document.createElement("option");
    o.value = value; o.textContent = label; sel.appendChild(o);
  }
}

async function loadGallery() {
  const r = await fetch("/api/gallery?n=40", { credentials: "same-origin" });
  if (!r.ok) return;
  const items = (await r.json()).images;
  const box = $("gallery");
  box.textContent = "";
  for (const it of items) {
    const d = document.createElement("div");
    d.className = "thumb"; d.dataset.image = it.image_id;
    const img = document.createElement("img");
    img.alt = `cycle ${it.cycle_index} ${it.camera}`;
    img.src = `/api/gallery/${it.image_id}.jpg?w=240`;
    const cap = document.createElement("div");
    cap.className = "cap";
    const stSpan = document.createElement("span");
    stSpan.className = `st ${it.status}`;
    stSpan.textContent = it.status.toUpperCase();
    cap.appendChild(stSpan);
    cap.appendChild(document.createTextNode(` cycle ${it.cycle_index} ${it.camera} ${fmtTime(it.at)} ${it.message || ""}`));
    d.appendChild(img); d.appendChild(cap);
    d.addEventListener("click", () => openViewer({ gallery: it }));
    box.appendChild(d);
  }
  $("gallery-none").hidden = items.length > 0;
}

// -- the WebSocket ---------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  hmi.ws = ws;
  ws.onopen = () => { text($("conn"), "live"); $("conn").className = "conn"; };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const msg = JSON.parse(ev.data);
      if (msg.type === "state") render(msg);
    } else {
      onFrame(ev.data);
    }
  };
  ws.onclose = () => {
    text($("conn"), "connection lost: reconnecting"); $("conn").className = "conn down";
    setTimeout(connect, 1000);
  };
}

function init() {
  for (const b of document.querySelectorAll("button[data-action]")) {
    b.addEventListener("click", () => act(b.dataset.action, {}));
  }
  $("btn-ack-all").addEventListener("click", () => act("ack", { alarm: "all" }));
  $("btn-reset-counts").addEventListener("click", () => act("reset_counts", {}));
  $("btn-sel-recipe").addEventListener("click", () => act("select_recipe", { recipe: $("sel-recipe").value }));
  $("btn-sel-product").addEventListener("click", () => act("select_product", { product: $("sel-product").value }));
  $("login-btn").addEventListener("click", openLogin);
  $("logout-btn").addEventListener("click", logout);
  $("login-form").addEventListener("submit", submitLogin);
  $("login-cancel").addEventListener("click", () => $("login-dialog").close());
  $("viewer-close").addEventListener("click", () => { viewer = null; $("viewer").close(); });
  $("viewer").addEventListener("close", () => { viewer = null; });
  $("viewer-live").addEventListener("click", () => openViewer({ camera: viewer.camera, which: "live" }));
  $("viewer-insp").addEventListener("click", () => openViewer({ camera: viewer.camera, which: "inspected" }));
  loadSession().then(connect);
}

document.addEventListener("DOMContentLoaded", init);
