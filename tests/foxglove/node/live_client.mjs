// Talk to `ibvs foxglove` with Foxglove's own client (@foxglove/ws-protocol's FoxgloveClient on
// the `ws` package): list the advertised channels and services, receive camera frames and tags,
// read the parameters, call the goal service and wait for the goal's result on servo/result.
// Usage: node live_client.mjs ws://127.0.0.1:PORT ibvs/<robot> GOAL_JSON [timeout_s]
// Prints JSON lines ({"event": ...}) on stdout; exit 0 when the result is SUCCEEDED.
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: named exports via the default
const { FoxgloveClient } = wsProtocol;
import WebSocket from "ws";

const [url, ns, goalJson, timeoutArg] = process.argv.slice(2);
const timeoutS = Number(timeoutArg ?? 120);
const emit = (obj) => console.log(JSON.stringify(obj));
// The SDK's server speaks foxglove.sdk.v1; ws-protocol 0.8 offers foxglove.websocket.v1 only.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const text = new TextDecoder();
const channels = new Map(); // topic -> channel
const subs = new Map(); // subscription id -> topic
const got = { image: 0, annotations: 0, tags: 0, feedback: 0 };
let goalId = null;
let called = false;
let servicesByName = new Map();
let sawParams = false;

const done = (code, why) => {
  emit({ event: "end", code, why, got });
  client.close();
  process.exit(code);
};
setTimeout(() => done(2, `timeout after ${timeoutS} s`), timeoutS * 1000);

client.on("error", (e) => emit({ event: "error", error: String(e) }));
client.on("close", () => done(3, "connection closed"));
client.on("serverInfo", (info) => emit({ event: "serverInfo", name: info.name, capabilities: info.capabilities }));
client.on("status", (s) => emit({ event: "status", level: s.level, message: s.message }));
client.on("advertise", (chs) => {
  for (const ch of chs) channels.set(ch.topic, ch);
  emit({ event: "advertise", channels: chs.map((c) => ({ topic: c.topic, encoding: c.encoding, schemaName: c.schemaName })) });
  for (const s of ["camera/image", "foxglove/annotations", "tags", "servo/feedback", "servo/result", "foxglove/tf"]) {
    const ch = channels.get(`${ns}/${s}`);
    if (ch && ![...subs.values()].includes(ch.topic)) subs.set(client.subscribe(ch.id), ch.topic);
  }
  client.getParameters([], "get-1");
});
client.on("advertiseServices", (svcs) => {
  for (const s of svcs) servicesByName.set(s.name, s);
  emit({ event: "services", names: svcs.map((s) => s.name) });
});
client.on("parameterValues", (ev) => {
  if (sawParams) return;
  sawParams = true;
  emit({ event: "parameters", id: ev.id, count: ev.parameters.length, names: ev.parameters.map((p) => p.name).slice(0, 50) });
});
client.on("serviceCallResponse", (resp) => {
  const body = JSON.parse(text.decode(resp.data));
  emit({ event: "serviceResponse", callId: resp.callId, body });
  if (resp.callId === 1) {
    if (!body.accepted) done(4, `goal not accepted: ${body.reason}`);
    goalId = body.goal_id;
  }
});
client.on("serviceCallFailure", (f) => { emit({ event: "serviceFailure", message: f.message }); done(5, f.message); });

function maybeCallGoal() {
  const svc = servicesByName.get(`${ns}/servo/goal`);
  if (called || !svc || got.image < 1 || got.tags < 1) return;
  called = true;
  emit({ event: "callGoal", request: JSON.parse(goalJson) });
  client.sendServiceCallRequest({ serviceId: svc.id, callId: 1, encoding: "json", data: new TextEncoder().encode(goalJson) });
}

client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = subs.get(subscriptionId);
  const suffix = topic.slice(ns.length + 1);
  if (suffix === "camera/image") {
    if (got.image++ === 0) emit({ event: "firstImage", bytes: data.byteLength, timestamp: Number(timestamp) });
  } else if (suffix === "foxglove/annotations") {
    got.annotations++;
  } else if (suffix === "foxglove/tf") {
    got.tf = (got.tf ?? 0) + 1;
  } else {
    const msg = JSON.parse(text.decode(data));
    if (suffix === "tags") {
      if (got.tags++ === 0) emit({ event: "firstTags", detections: msg.detections.length, ids: msg.detections.map((d) => d.id) });
    } else if (suffix === "servo/feedback") {
      got.feedback++;
    } else if (suffix === "servo/result") {
      emit({ event: "result", result: msg });
      if (goalId && msg.goal_id === goalId) done(msg.status === "SUCCEEDED" ? 0 : 6, msg.status);
    }
  }
  maybeCallGoal();
});
