// `ibvs foxglove`'s services and parameters through Foxglove's own client, as the Service Call and
// Parameters panels use them. Steps (each prints a JSON line {"step": ..., ...}):
// params (read all), badParam (out of range: rejected with a status, value unchanged), goodParam,
// restoreParam, reset, cancelIdle, goalRejected (depth out of range), goal (accepted), cancel,
// canceled (CANCELED seen on servo/result). Usage: node services_client.mjs URL NS PARAM [timeout_s]
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: named exports via the default
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [url, ns, param, timeoutArg] = process.argv.slice(2);
const emit = (obj) => console.log(JSON.stringify(obj));
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const enc = new TextEncoder();
const dec = new TextDecoder();
setTimeout(() => { emit({ step: "timeout" }); process.exit(2); }, Number(timeoutArg ?? 120) * 1000);

const waiters = [];
const waitFor = (pred) => new Promise((resolve) => waiters.push({ pred, resolve }));
const feed = (ev) => {
  for (let i = waiters.length - 1; i >= 0; i--) {
    if (waiters[i].pred(ev)) { waiters[i].resolve(ev); waiters.splice(i, 1); }
  }
};
const services = new Map();
const channels = new Map();
const subs = new Map();
client.on("advertiseServices", (s) => { for (const x of s) services.set(x.name, x); feed({ kind: "services" }); });
client.on("advertise", (chs) => { for (const c of chs) channels.set(c.topic, c); feed({ kind: "channels" }); });
client.on("parameterValues", (ev) => feed({ kind: "params", ...ev }));
client.on("status", (s) => feed({ kind: "status", ...s }));
client.on("serviceCallResponse", (r) => feed({ kind: "response", callId: r.callId, body: JSON.parse(dec.decode(r.data)) }));
client.on("serviceCallFailure", (f) => feed({ kind: "response", callId: f.callId, failure: f.message }));
client.on("message", ({ subscriptionId, data }) => feed({ kind: "message", topic: subs.get(subscriptionId), body: JSON.parse(dec.decode(data)) }));

let callId = 0;
async function call(name, body) {
  const id = ++callId;
  const svc = services.get(`${ns}/${name}`);
  client.sendServiceCallRequest({ serviceId: svc.id, callId: id, encoding: "json", data: enc.encode(JSON.stringify(body)) });
  return (await waitFor((e) => e.kind === "response" && e.callId === id)).body;
}
const value = (ev, name) => ev.parameters.find((p) => p.name === name)?.value;

await Promise.all([waitFor((e) => e.kind === "services"), waitFor((e) => e.kind === "channels")]);
const result = channels.get(`${ns}/servo/result`);
subs.set(client.subscribe(result.id), result.topic);

client.getParameters([], "all");
const all = await waitFor((e) => e.kind === "params" && e.id === "all");
const original = value(all, param);
emit({ step: "params", count: all.parameters.length, [param]: original });

client.setParameters([{ name: param, value: -1.0 }], "bad");
const [badStatus, bad] = await Promise.all([waitFor((e) => e.kind === "status"), waitFor((e) => e.kind === "params" && e.id === "bad")]);
emit({ step: "badParam", status: badStatus.message, level: badStatus.level, [param]: value(bad, param) });

client.setParameters([{ name: param, value: original + 0.05 }], "good");
const good = await waitFor((e) => e.kind === "params" && e.id === "good");
emit({ step: "goodParam", [param]: value(good, param) });
client.setParameters([{ name: param, value: original }], "restore");
const restored = await waitFor((e) => e.kind === "params" && e.id === "restore");
emit({ step: "restoreParam", [param]: value(restored, param) });

emit({ step: "reset", body: await call("sim/reset", { x: -0.9, y: -0.5, z: 2.0, yaw: 18.0 }) });
emit({ step: "cancelIdle", body: await call("servo/cancel", {}) });
emit({ step: "goalRejected", body: await call("servo/goal", { tag_id: 0, depth: 50.0 }) });
const accepted = await call("servo/goal", { tag_id: 0, depth: 1.0 });
emit({ step: "goal", body: accepted });
const canceledMsg = waitFor((e) => e.kind === "message" && e.body.goal_id === accepted.goal_id);
emit({ step: "cancel", body: await call("servo/cancel", { goal_id: accepted.goal_id }) });
emit({ step: "canceled", body: (await canceledMsg).body });
client.close();
process.exit(0);
