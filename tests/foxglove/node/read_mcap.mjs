// Read an `ibvs record` file with Foxglove's own TypeScript MCAP reader and decode the first
// message of every channel from the schema embedded in the file (protobufjs for protobuf,
// JSON.parse for json), as the Foxglove app does. Prints one JSON object on stdout:
// {profile, channels: {topic: {schema, encoding, count, decoded, error?, sample?}}, image}.
// Exit 0 when every channel with messages decoded, 1 otherwise.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import * as zstd from "@foxglove/wasm-zstd";
import lz4 from "@foxglove/wasm-lz4";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const path = process.argv[2];
await zstd.isLoaded;
await lz4.isLoaded;
const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, size) => {
    const buf = new Uint8Array(Number(size));
    await fh.read(buf, 0, Number(size), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: {
    zstd: (data, size) => zstd.decompress(data, Number(size)),
    lz4: (data, size) => lz4(data, Number(size)),
  },
});

const decoders = new Map(); // channel id -> (Uint8Array) => object
function decoderOf(channel) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.messageEncoding === "protobuf" && schema?.encoding === "protobuf") {
    const fds = descriptor.FileDescriptorSet.decode(schema.data);
    const root = protobuf.Root.fromDescriptor(fds);
    const type = root.lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { longs: Number, bytes: Uint8Array });
  }
  throw new Error(`no decoder for ${channel.messageEncoding} / ${schema?.encoding}`);
}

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
    decoders.set(ch.id, decoderOf(ch));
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
await fh.close();
console.log(JSON.stringify(out));
process.exit(ok ? 0 : 1);
