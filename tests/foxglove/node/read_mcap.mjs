// Read an `ibvs record` file with Foxglove's own TypeScript MCAP reader and decode the first
// message of every channel from the schema embedded in the file (protobufjs for protobuf,
// JSON.parse for json), as the Foxglove app does. Prints one JSON object on stdout:
// {profile, channels: {topic: {schema, encoding, count, decoded, error?, sample?}}, image}.
// Exit 0 when every channel with messages decoded, 1 otherwise.
import { decoderOf, openMcap } from "./mcap_lib.mjs";

const path = process.argv[2];
const { reader, close } = await openMcap(path);
const decoders = new Map(); // channel id -> (Uint8Array) => object

const counts = new Map();
for (const [id, stat] of reader.statistics?.channelMessageCounts ?? []) counts.set(id, Number(stat));
const out = { profile: reader.header.profile, channels: {}, image: null, metadata: {} };
for (const ch of reader.channelsById.values()) {
  const schema = reader.schemasById.get(ch.schemaId);
  out.channels[ch.topic] = {
    schema: schema?.name ?? "", encoding: ch.messageEncoding, count: counts.get(ch.id) ?? 0, decoded: false,
  };
}
let ok = true;
for (const ch of reader.channelsById.values()) {
  const entry = out.channels[ch.topic];
  if (entry.count === 0) continue;
  try {
    decoders.set(ch.id, decoderOf(reader, ch));
    for await (const msg of reader.readMessages({ topics: [ch.topic] })) {
      const obj = decoders.get(ch.id)(msg.data);
      entry.decoded = true;
      entry.logTime = Number(msg.logTime);
      entry.publishTime = Number(msg.publishTime);
      entry.keys = Object.keys(obj);
      if (entry.schema === "foxglove.RawImage") {
        out.image = { width: obj.width, height: obj.height, step: obj.step, encoding: obj.encoding,
                      frameId: obj.frameId ?? obj.frame_id, bytes: obj.data.length };
      } else if (entry.schema === "foxglove.ImageAnnotations" && (obj.points ?? []).length === 0) {
        continue; // a frame without tags: look for one with an outline
      } else if (entry.schema === "foxglove.FrameTransforms" && (obj.transforms ?? []).length <= 2) {
        continue; // before the world's reply (a query) came: no tag frames yet
      } else {
        entry.sample = JSON.parse(JSON.stringify(obj, (_k, v) => (v instanceof Uint8Array ? v.length : v)));
      }
      break;
    }
  } catch (err) {
    entry.error = String(err);
    ok = false;
  }
  if (!entry.decoded) ok = false;
}
await close();
console.log(JSON.stringify(out));
process.exit(ok ? 0 : 1);
