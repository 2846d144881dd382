// Reads an MCAP file the way Foxglove and Lichtblick do (@mcap/core's McapIndexedReader, which
// needs the chunk and message indexes) and decodes every message with its channel's own schema:
// json + jsonschema with ajv (each channel's schema in its own Ajv instance: several share an
// $id), protobuf + a FileDescriptorSet with protobufjs. Prints one JSON line: counts per message
// encoding and per topic, decoded, invalid, and the first message of each topic as decoded.
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import zstd from "@foxglove/wasm-zstd";
import Ajv2020 from "ajv/dist/2020.js";
import Ajv from "ajv";
import protobuf from "protobufjs";
import "protobufjs/ext/descriptor/index.js";
import { open } from "node:fs/promises";

await zstd.isLoaded;
const handle = await open(process.argv[2], "r");
const reader = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(handle),
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) },
});
const decoders = new Map();
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding === "json" && schema?.encoding === "jsonschema") {
    const text = JSON.parse(new TextDecoder().decode(schema.data));
    const draft2020 = String(text.$schema ?? "").includes("2020-12");
    const ajv = draft2020 ? new Ajv2020({ strict: false }) : new Ajv({ strict: false });
    const validate = ajv.compile(text);
    decoders.set(id, (data) => {
      const value = JSON.parse(new TextDecoder().decode(data));
      if (!validate(value)) throw new Error(JSON.stringify(validate.errors));
      return value;
    });
  } else if (channel.messageEncoding === "protobuf" && schema?.encoding === "protobuf") {
    const root = protobuf.Root.fromDescriptor(schema.data);
    const type = root.lookupType(schema.name);
    decoders.set(id, (data) => {
      const message = type.decode(data);
      const problem = type.verify(message);
      if (problem) throw new Error(problem);
      return type.toObject(message, { longs: Number, bytes: String, defaults: false, arrays: true });
    });
  }
}
const out = { messages: 0, decoded: 0, invalid: [], by_encoding: {}, topics: {}, schemas: {}, first: {} };
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  out.messages += 1;
  out.by_encoding[channel.messageEncoding] = (out.by_encoding[channel.messageEncoding] ?? 0) + 1;
  out.topics[channel.topic] = (out.topics[channel.topic] ?? 0) + 1;
  out.schemas[channel.topic] = reader.schemasById.get(channel.schemaId)?.name;
  const decode = decoders.get(message.channelId);
  if (decode === undefined) continue;
  try {
    const value = decode(message.data);
    out.decoded += 1;
    if (!(channel.topic in out.first)) out.first[channel.topic] = value;
  } catch (error) {
    if (out.invalid.length < 5) out.invalid.push({ topic: channel.topic, error: String(error) });
  }
}
await handle.close();
console.log(JSON.stringify(out));
