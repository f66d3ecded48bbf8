// ibvs view: the page. One WebSocket to the view server (protocol: services/view/page.py).
"use strict";

const $ = (id) => document.getElementById(id);
const camera = $("camera");
const ctx = camera.getContext("2d");

// Page state; window.ibvsView is read by the tests and the benchmark.
const V = {
  connected: false, frames: 0, bytes: 0, lastSeq: null, bitmap: null, decoding: false, pending: null,
  tags: null, servo: null, stack: null, state: null, selected: null,
  goal: null, points: [], replies: {}, nextReq: 1,
};
window.ibvsView = V;

// -- frames -----------------------------------------------------------------------------------
function onFrame(buf) {
  // only the newest frame is decoded: one decode at a time, later ones replace the pending one
  if (V.decoding) {
    if (V.pending && ws && ws.readyState === WebSocket.OPEN) ws.send('{"type":"ack"}');  // dropped unseen
    V.pending = buf; return;
  }
  V.decoding = true;
  const n = new DataView(buf).getUint32(0, true);
  const head = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const blob = new Blob([new Uint8Array(buf, 4 + n)], { type: "image/jpeg" });
  createImageBitmap(blob).then((bmp) => {
    if (camera.width !== head.width || camera.height !== head.height) {
      camera.width = head.width; camera.height = head.height;
    }
    if (V.bitmap) V.bitmap.close();
    V.bitmap = bmp; V.frames += 1; V.bytes += buf.byteLength; V.lastSeq = head.seq;
    draw();
  }).catch(() => {}).finally(() => {
    V.decoding = false;
    if (ws && ws.readyState === WebSocket.OPEN) ws.send('{"type":"ack"}');  // ready for the next one
    if (V.pending) { const p = V.pending; V.pending = null; onFrame(p); }
  });
}

// -- drawing ------------------------------------------------------------------------------------
// Pixels follow OpenCV's pixel-centre convention: pixel (u, v) covers [u - .5, u + .5] on the
// canvas' [u, u + 1], so a point (u, v) is drawn at (u + .5, v + .5).
function outline(corners, color, width, dash) {
  ctx.save();
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.setLineDash(dash || []);
  ctx.beginPath();
  corners.forEach(([u, v], i) => (i ? ctx.lineTo(u + 0.5, v + 0.5) : ctx.moveTo(u + 0.5, v + 0.5)));
  ctx.closePath(); ctx.stroke(); ctx.restore();
}

let drawQueued = false;
function draw() {  // at most once per animation frame, however many updates came
  if (!drawQueued) { drawQueued = true; requestAnimationFrame(() => { drawQueued = false; paint(); }); }
}

function paint() {
  const w = camera.width, h = camera.height, k = Math.max(1, w / 640);
  if (V.bitmap) ctx.drawImage(V.bitmap, 0, 0, w, h);
  else { ctx.fillStyle = "#000"; ctx.fillRect(0, 0, w, h); }
  const s = V.servo;
  if (s && s.state === "running" && s.s_star_corners && s.s_star_corners.length === 4) {
    outline(s.s_star_corners, "#3fd0ff", 2 * k, [8 * k, 6 * k]);  // where the tag will be at the goal
  }
  for (const d of (V.tags && V.tags.detections) || []) {
    const sel = d.id === V.selected;
    outline(d.corners, sel ? "#ffd23f" : "#43d17a", (sel ? 4 : 2) * k);
    ctx.save();
    ctx.font = `bold ${Math.round(16 * k)}px sans-serif`; ctx.fillStyle = sel ? "#ffd23f" : "#43d17a";
    ctx.strokeStyle = "#000"; ctx.lineWidth = 3 * k;
    const t = `${d.id}`;
    ctx.strokeText(t, d.center[0] + 0.5 - 5 * k, d.center[1] + 0.5 + 6 * k);
    ctx.fillText(t, d.center[0] + 0.5 - 5 * k, d.center[1] + 0.5 + 6 * k);
    ctx.restore();
  }
  if (!V.connected || !V.stack || !V.stack.up) {
    ctx.fillStyle = "rgba(0,0,0,0.55)"; ctx.fillRect(0, 0, w, h);
    ctx.fillStyle = "#ff5d5d"; ctx.font = `bold ${Math.round(28 * k)}px sans-serif`;
    ctx.fillText(V.connected ? "no stack" : "no view server", 20 * k, 44 * k);
  }
}

// -- clicks: plain scaling from the element box to image pixels ---------------------------------
function inside(poly, u, v) {
  let hit = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [ui, vi] = poly[i], [uj, vj] = poly[j];
    if ((vi > v) !== (vj > v) && u < ((uj - ui) * (v - vi)) / (vj - vi) + ui) hit = !hit;
  }
  return hit;
}

camera.addEventListener("click", (ev) => {
  const r = camera.getBoundingClientRect();
  const u = ((ev.clientX - r.left) * camera.width) / r.width - 0.5;
  const v = ((ev.clientY - r.top) * camera.height) / r.height - 0.5;
  const hit = ((V.tags && V.tags.detections) || []).find((d) => inside(d.corners, u, v));
  V.selected = hit ? hit.id : null;
  V.selectedFamily = hit ? hit.family : null;
  $("selected-tag").textContent = hit ? `tag ${hit.id}` : "none";
  draw();
});

// -- status line --------------------------------------------------------------------------------
const sign = (x, n) => (x >= 0 ? "+" : "") + x.toFixed(n);

function errorText(s) {
  return (s.names || []).map((name, i) => {
    const unit = s.units[i], e = s.e[i];
    return unit === "rad" ? `${name} ${sign((e * 180) / Math.PI, 2)} deg` : `${name} ${sign(e, 4)} ${unit}`;
  }).join("  ");
}

function statusText() {
  if (!V.connected) return "no view server: reconnecting…";
  const st = V.stack;
  if (!st || !st.up) {
    if (!st || !st.router) return `no stack: no zenoh router at ${st ? st.endpoint : "?"}`;
    return `no stack: not running: ${st.missing.join(", ")}`;
  }
  const s = V.servo;
  if (!s || s.state === "idle") return "idle: click a tag in the picture, then Servo";
  if (s.state === "running") {
    const tag = s.tag_id == null ? "" : `tag ${s.tag_id}  `;
    const norm = s.error_norm == null ? "" : `  |e| ${s.error_norm.toFixed(4)} m`;
    return `${s.phase}  ${tag}${errorText(s)}${norm}${s.tag_visible === false ? "  (tag not seen)" : ""}`;
  }
  // a rejected goal never ran: its reason is all there is (from the stream or servo/result alike)
  if (s.status === "REJECTED" || s.final_error == null) return `${s.status}: ${s.message}`;
  const deg = ((s.final_error_rotation || 0) * 180) / Math.PI;
  const msg = s.message ? `  (${s.message})` : "";
  return `${s.status}  final error ${s.final_error.toFixed(4)} m, ${deg.toFixed(2)} deg  duration ${
    (s.duration_s || 0).toFixed(2)} s${msg}`;
}

function renderStatus() {
  $("status").textContent = statusText();
  const st = V.stack, up = V.connected && st && st.up;
  $("stack").textContent = !V.connected ? "no view server" : up ? "stack up" : "no stack";
  $("stack").classList.toggle("up", !!up);
  $("robot").textContent = st ? `robot ${st.robot} · ${st.endpoint}` : "";
}

function renderTruth() {
  const s = V.state, st = V.stack;
  // a real robot has no ground truth and no reset (robot/info's provides): say so, offer no Reset
  const real = st && st.up && !st.ground_truth;
  $("reset").disabled = !!(st && st.up && !st.resettable);
  if (real && !s) {
    $("truth").textContent = `this robot has no ground truth${st.kind ? ` (${st.kind})` : ""}`;
    return;
  }
  $("truth").textContent = s ? `x ${s.x.toFixed(3)} m  y ${s.y.toFixed(3)} m  z ${s.z.toFixed(3)} m  ` +
    `yaw ${s.yaw_deg.toFixed(1)} deg  (t = ${s.stamp.toFixed(2)} s)` : "–";
}

// -- charts (the thesis' Figure 6.1 a and c, and |e|), drawn at most 5 times a second -----------
const COLORS = ["#ff6b6b", "#4dabf7", "#51cf66", "#fcc419", "#cc5de8"];

// at most ~2 points per pixel column are drawn: a long goal costs the page no more than a short one
function thin(pts, n) {
  if (pts.length <= n) return pts;
  const step = pts.length / n, out = [];
  for (let i = 0; i < n; i++) out.push(pts[Math.floor(i * step)]);
  out.push(pts[pts.length - 1]);
  return out;
}

function chart(cv, series, unit) {
  const c = cv.getContext("2d"), W = cv.width, H = cv.height, L = 46, R = 8, T = 8, B = 20;
  series = series.map((s) => ({ ...s, pts: thin(s.pts, 2 * W) }));
  c.fillStyle = "#0c0f12"; c.fillRect(0, 0, W, H);
  const pts = series.flatMap((s) => s.pts);
  if (!pts.length) { c.fillStyle = "#8a94a0"; c.font = "12px sans-serif"; c.fillText("no goal yet", L, H / 2); return; }
  let t1 = 1e-6, y0 = 0, y1 = 0;
  for (const [t, y] of pts) { t1 = Math.max(t1, t); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
  if (y1 - y0 < 1e-9) { y1 += 1e-3; y0 -= 1e-3; }
  const X = (t) => L + ((W - L - R) * t) / t1, Y = (y) => T + ((H - T - B) * (y1 - y)) / (y1 - y0);
  c.strokeStyle = "#2c333d"; c.lineWidth = 1; c.beginPath();
  c.moveTo(L, Y(0)); c.lineTo(W - R, Y(0)); c.moveTo(L, T); c.lineTo(L, H - B); c.stroke();
  c.fillStyle = "#8a94a0"; c.font = "10px sans-serif";
  c.fillText(y1.toPrecision(2), 2, T + 8); c.fillText(y0.toPrecision(2), 2, H - B);
  c.fillText(`${t1.toFixed(1)} s`, W - R - 34, H - 6); c.fillText(unit, 2, H - 6);
  series.forEach((s, i) => {
    c.strokeStyle = COLORS[i % COLORS.length]; c.lineWidth = 1.5; c.beginPath();
    s.pts.forEach(([t, y], j) => (j ? c.lineTo(X(t), Y(y)) : c.moveTo(X(t), Y(y))));
    c.stroke();
    c.fillStyle = COLORS[i % COLORS.length];
    c.fillText(s.name, L + 6 + i * 64, T + 10);
  });
}

let chartsDirty = false, textDirty = false;
// the text lines follow at 10 Hz: re-laying out the page per feedback costs a software-rendered
// browser more than the picture itself
setInterval(() => { if (textDirty) { textDirty = false; renderStatus(); renderTruth(); } }, 100);
function renderCharts() {
  chartsDirty = false;
  const P = V.points, t0 = P.length ? P[0].t : 0, names = P.length ? P[0].names : [];
  const units = P.length ? P[0].units : [];
  chart($("chart-e"), names.map((n, i) => ({ name: `${n} (${units[i]})`, pts: P.map((p) => [p.t - t0, p.e[i]]) })), "e");
  chart($("chart-v"), ["vx", "vy", "vz", "wz"].map((n) => ({
    name: n === "wz" ? "wz (rad/s)" : `${n} (m/s)`, pts: P.map((p) => [p.t - t0, p.v[n]]) })), "v");
  chart($("chart-n"), [{ name: "|e| (m)", pts: P.map((p) => [p.t - t0, p.error_norm]) }], "m");
}
setInterval(() => { if (chartsDirty) renderCharts(); }, 200);

function addPoint(p) {
  if (p.goal_id !== V.goal) { V.goal = p.goal_id; V.points = []; }
  V.points.push(p);
  if (V.points.length > 6000) V.points.splice(0, V.points.length - 6000);
  chartsDirty = true;
}

function note(text) {
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  $("log").prepend(li);
  while ($("log").children.length > 30) $("log").lastChild.remove();
}

// -- messages from the server -------------------------------------------------------------------
function onUpdate(m) {
  const sl = m.slots || {};
  if ("tags" in sl) V.tags = sl.tags;
  if ("servo" in sl) V.servo = sl.servo;
  if ("stack" in sl) V.stack = sl.stack;
  if ("state" in sl) { V.state = sl.state; textDirty = true; }
  for (const ev of m.events || []) {
    if (ev.kind === "fb") addPoint(ev);
    else if (ev.kind === "history") { V.goal = ev.goal_id; V.points = ev.points.slice(); chartsDirty = true; }
    else if (ev.kind === "notice") note(ev.text);
    else if (ev.kind === "reply") {
      const cb = V.replies[ev.req]; delete V.replies[ev.req];
      if (cb) cb(ev); else note(ev.message);
    }
  }
  if ("servo" in sl || "stack" in sl) textDirty = true;
  if ("servo" in sl && sl.servo.state === "done") {
    const key = `${sl.servo.goal_id} ${sl.servo.status}`;
    if (key !== V.lastNoted) { V.lastNoted = key; note(statusText()); }
  }
  if ("tags" in sl || "servo" in sl || "stack" in sl) draw();
}

let ws = null;
function connect() {
  ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { V.connected = true; renderStatus(); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") onUpdate(JSON.parse(ev.data));
    else onFrame(ev.data);
  };
  ws.onclose = () => {
    V.connected = false; renderStatus(); draw();
    setTimeout(connect, 1000);
  };
}

function request(kind, fields, msgEl) {
  const el = $(msgEl);
  if (!ws || ws.readyState !== WebSocket.OPEN) {
    el.textContent = "no connection to the view server"; el.className = "message bad"; return;
  }
  const req = V.nextReq++;
  el.textContent = "…"; el.className = "message";
  V.replies[req] = (r) => { el.textContent = r.message; el.className = `message ${r.ok ? "ok" : "bad"}`; };
  ws.send(JSON.stringify({ type: kind, req, ...fields }));
}

const values = (form) => Object.fromEntries(new FormData(form).entries());

$("goal-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const family = V.selectedFamily ? { tag_family: V.selectedFamily } : {};
  request("goal", { tag_id: V.selected, ...family, ...values(ev.target) }, "message");
});
$("cancel").addEventListener("click", () => request("cancel", {}, "message"));
$("reset-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  request("reset", values(ev.target), "reset-message");
});

// frames drawn per second, for the person watching
let lastFrames = 0;
setInterval(() => { $("fps").textContent = `${V.frames - lastFrames} frames/s`; lastFrames = V.frames; }, 1000);

renderCharts(); renderStatus(); draw(); connect();
