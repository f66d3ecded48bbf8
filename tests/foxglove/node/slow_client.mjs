// A slow Foxglove client: subscribes to the camera, stops reading its socket after the first frame
// ("paused" on stdout), resumes when a line arrives on stdin, then reports which frames it got.
// Usage: node slow_client.mjs ws://127.0.0.1:PORT ibvs/<robot> RATE_HZ
// Prints {"event": "paused"} then {"event": "report", "before": n, "after": [seq, ...]}; the seq
// of a frame is its log time (sim time) * RATE_HZ.
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: named exports via the default
import WebSocket from "ws";
import { createInterface } from "node:readline";

const { FoxgloveClient } = wsProtocol;
const [url, ns, rateArg] = process.argv.slice(2);
const rate = Number(rateArg);
const emit = (o) => console.log(JSON.stringify(o));
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
let paused = false, resumed = false, before = 0, quietTimer = null;
const after = [];
setTimeout(() => { emit({ event: "timeout" }); process.exit(2); }, 120000);
client.on("advertise", (chs) => {
  const ch = chs.find((c) => c.topic === `${ns}/camera/image`);
  if (ch) client.subscribe(ch.id);
});
client.on("message", ({ timestamp }) => {
  const seq = Math.round((Number(timestamp) / 1e9) * rate);
  if (!paused) {
    before++;
    paused = true;
    ws._socket.pause(); // stop reading: the server's queue and the socket buffers fill up
    emit({ event: "paused", seq });
    return;
  }
  if (!resumed) { before++; return; }
  after.push(seq);
  clearTimeout(quietTimer);
  quietTimer = setTimeout(() => { emit({ event: "report", before, after }); process.exit(0); }, 2000);
});
createInterface({ input: process.stdin }).on("line", () => {
  resumed = true;
  ws._socket.resume();
  quietTimer = setTimeout(() => { emit({ event: "report", before, after }); process.exit(0); }, 3000);
});
