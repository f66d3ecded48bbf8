// A still of a recording for the README, drawn from what Foxglove's own libraries decode:
// @mcap/core + protobufjs read the foxglove.RawImage, foxglove.ImageAnnotations and json
// channels; the page draws the camera frame with its annotations (as Foxglove's Image panel
// does), the feature errors e = s - s* and the camera path. It is NOT the Foxglove app.
// Usage: node preview.mjs RECORDING.mcap OUT.html [fraction of the goal, default 0.15]
import { writeFile } from "node:fs/promises";
import { basename } from "node:path";
import { decoderOf, openMcap } from "./mcap_lib.mjs";

const [path, outHtml, fracArg] = process.argv.slice(2);
const frac = Number(fracArg ?? 0.15);
const { reader, close } = await openMcap(path);
const bySuffix = new Map();
for (const ch of reader.channelsById.values()) {
  const suffix = ch.topic.split("/").slice(2).join("/");
  bySuffix.set(suffix, ch);
}
async function all(suffix) {
  const ch = bySuffix.get(suffix);
  if (!ch) return [];
  const dec = decoderOf(reader, ch);
  const out = [];
  for await (const m of reader.readMessages({ topics: [ch.topic] })) out.push({ t: Number(m.logTime) / 1e9, msg: dec(m.data) });
  return out;
}
const images = await all("camera/image");
const ann = await all("foxglove/annotations");
const fb = await all("servo/feedback");
const state = await all("state");
const result = (await all("servo/result")).at(-1)?.msg;
await close();
if (!images.length || !fb.length) throw new Error("the recording needs camera frames and feedback");
const t0 = fb[0].t, t1 = fb.at(-1).t;
const want = t0 + frac * (t1 - t0);
const withGoal = images.filter((im) => ann.some((a) => a.t === im.t && a.msg.points.length >= 2));
const frame = (withGoal.length ? withGoal : images).reduce((a, b) => (Math.abs(b.t - want) < Math.abs(a.t - want) ? b : a));
const overlay = ann.find((a) => a.t === frame.t)?.msg ?? { points: [], texts: [] };
const data = {
  file: basename(path), t: frame.t - t0,
  image: { width: frame.msg.width, height: frame.msg.height, encoding: frame.msg.encoding,
           pixels: Buffer.from(frame.msg.data).toString("base64") },
  overlay,
  errors: fb.map(({ t, msg }) => [t - t0, msg.error.xn, msg.error.yn, msg.error.an, msg.error.theta]),
  path: state.filter(({ t }) => t >= t0 && t <= t1).map(({ t, msg }) => [t - t0, msg.camera.position.x, msg.camera.position.y, msg.camera.position.z]),
  result: result ? `${result.status} in ${result.duration_s.toFixed(2)} s, final |e| ${(result.final_error * 1000).toFixed(2)} mm` : "no result",
};

const page = `<!doctype html><html><head><meta charset="utf-8"><style>
body{margin:0;background:#15171c;color:#dfe3ea;font:14px/1.35 system-ui,sans-serif}
.wrap{display:grid;grid-template-columns:auto 1fr;gap:14px;padding:14px}
.panel{background:#1e2128;border:1px solid #2c313b;border-radius:6px;padding:8px}
h2{font-size:13px;margin:0 0 6px;color:#9aa4b5;font-weight:600}
.note{padding:0 14px 12px;color:#8c95a5;font-size:12px}
</style></head><body>
<div class="wrap">
 <div class="panel"><h2>camera/image (foxglove.RawImage) + foxglove/annotations: detected (green), goal (orange); t = ${data.t.toFixed(2)} s after acceptance</h2><canvas id="cam"></canvas></div>
 <div style="display:grid;grid-template-rows:1fr 1fr;gap:14px">
  <div class="panel"><h2>servo/feedback (json): feature errors e = s - s* (thesis Fig. 6.1 a)</h2><canvas id="err" width="620" height="225"></canvas></div>
  <div class="panel"><h2>state (json): camera position, world (Fig. 6.1 d) — ${data.result}</h2><canvas id="pos" width="620" height="225"></canvas></div>
 </div>
</div>
<div class="note">${data.file}, written by the ibvs recorder (<code>ibvs demo</code> / <code>ibvs record</code>): decoded in Node with Foxglove's @mcap/core and protobufjs from the schemas in the file, drawn in headless Chromium. This is a rendering of the decoded data, not a screenshot of the Foxglove app.</div>
<script>
const D = ${JSON.stringify(data)};
const S = 1;
const cam = document.getElementById("cam");
cam.width = D.image.width * S; cam.height = D.image.height * S;
const c = cam.getContext("2d");
const px = Uint8Array.from(atob(D.image.pixels), (ch) => ch.charCodeAt(0));
const img = c.createImageData(D.image.width, D.image.height);
for (let i = 0; i < px.length; i++) { img.data[4*i] = img.data[4*i+1] = img.data[4*i+2] = px[i]; img.data[4*i+3] = 255; }
const tmp = document.createElement("canvas"); tmp.width = D.image.width; tmp.height = D.image.height;
tmp.getContext("2d").putImageData(img, 0, 0);
c.imageSmoothingEnabled = false; c.drawImage(tmp, 0, 0, cam.width, cam.height);
const col = (k) => \`rgba(\${Math.round(255 * (k.r ?? 0))},\${Math.round(255 * (k.g ?? 0))},\${Math.round(255 * (k.b ?? 0))},\${k.a ?? 1})\`;
for (const p of D.overlay.points) {
  c.strokeStyle = col(p.outlineColor); c.lineWidth = (p.thickness || 1) * S; c.beginPath();
  p.points.forEach((q, i) => (i ? c.lineTo : c.moveTo).call(c, (q.x + 0.5) * S, (q.y + 0.5) * S));
  c.closePath(); c.stroke();
}
for (const t of D.overlay.texts) {
  c.font = \`\${(t.fontSize || 12) * S / 1.4}px sans-serif\`; c.fillStyle = col(t.textColor);
  c.fillText(t.text, t.position.x * S, t.position.y * S);
}
function plot(id, xs, series, colors, labels, unit) {
  const cv = document.getElementById(id), g = cv.getContext("2d"), W = cv.width, H = cv.height, L = 48, B = 22;
  let lo = Infinity, hi = -Infinity;
  for (const s of series) for (const v of s) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  const pad = 0.05 * (hi - lo || 1); lo -= pad; hi += pad;
  const x0 = Math.min(...xs), x1 = Math.max(...xs);
  const X = (x) => L + (W - L - 8) * (x - x0) / (x1 - x0 || 1), Y = (y) => 6 + (H - B - 6) * (hi - y) / (hi - lo);
  g.strokeStyle = "#3a404b"; g.fillStyle = "#8c95a5"; g.font = "11px sans-serif";
  for (let k = 0; k <= 4; k++) { const y = lo + (hi - lo) * k / 4; g.beginPath(); g.moveTo(L, Y(y)); g.lineTo(W - 8, Y(y)); g.stroke(); g.fillText(y.toFixed(2), 4, Y(y) + 4); }
  g.fillText(unit, 4, H - 6); g.fillText("sim time since acceptance, s: " + x0.toFixed(1) + " .. " + x1.toFixed(1), L + 4, H - 6);
  series.forEach((s, j) => { g.strokeStyle = colors[j]; g.lineWidth = 1.6; g.beginPath(); s.forEach((v, i) => (i ? g.lineTo : g.moveTo).call(g, X(xs[i]), Y(v))); g.stroke();
    g.fillStyle = colors[j]; g.fillText(labels[j], W - 90, 18 + 14 * j); });
}
const E = D.errors, cs = ["#4fc3f7", "#ffb74d", "#81c784", "#e57373"];
plot("err", E.map((r) => r[0]), [1, 2, 3, 4].map((k) => E.map((r) => r[k])), cs, ["e_xn (m)", "e_yn (m)", "e_an (m)", "e_theta (rad)"], "m, rad");
const P = D.path;
plot("pos", P.map((r) => r[0]), [1, 2, 3].map((k) => P.map((r) => r[k])), cs, ["x (m)", "y (m)", "z (m)"], "m");
</script></body></html>`;
await writeFile(outHtml, page);
console.log(JSON.stringify({ out: outHtml, frameTime: data.t, annotations: overlay.points.length, width: data.image.width, height: data.image.height }));
