// Open an MCAP file with Foxglove's @mcap/core (zstd/lz4 chunks through Foxglove's wasm codecs) and
// decode messages from the schemas embedded in the file, as the Foxglove app does.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import * as zstd from "@foxglove/wasm-zstd";
import lz4 from "@foxglove/wasm-lz4";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

export async function openMcap(path) {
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
  return { reader, close: () => fh.close() };
}

// (Uint8Array) => object for one channel: JSON.parse for json, protobufjs for protobuf.
export function decoderOf(reader, channel) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.messageEncoding === "protobuf" && schema?.encoding === "protobuf") {
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    const type = root.lookupType(schema.name);
    return (data) => type.toObject(type.decode(data), { longs: Number, bytes: Uint8Array });
  }
  throw new Error(`no decoder for ${channel.messageEncoding} / ${schema?.encoding}`);
}
