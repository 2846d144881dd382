// Reads an MCAP file the way Foxglove and Lichtblick do (@mcap/core's McapIndexedReader, which
// needs the chunk and message indexes) and decodes every message it can with the channel's own
// schema: json + jsonschema with ajv (each channel's schema in its own Ajv instance: several
// share an $id). Prints one JSON line: counts per message encoding, decoded, invalid.
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import zstd from "@foxglove/wasm-zstd";
import Ajv2020 from "ajv/dist/2020.js";
import Ajv from "ajv";
import { open } from "node:fs/promises";

await zstd.isLoaded;
const handle = await open(process.argv[2], "r");
const reader = await McapIndexedReader.Initialize({
  readable: new FileHandleReadable(handle),
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) },
});
const validators = new Map();
for (const [id, channel] of reader.channelsById) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (channel.messageEncoding === "json" && schema?.encoding === "jsonschema") {
    const text = JSON.parse(new TextDecoder().decode(schema.data));
    const draft2020 = String(text.$schema ?? "").includes("2020-12");
    const ajv = draft2020 ? new Ajv2020({ strict: false }) : new Ajv({ strict: false });
    validators.set(id, ajv.compile(text));
  }
}
const out = { messages: 0, decoded: 0, invalid: [], by_encoding: {}, topics: {} };
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  out.messages += 1;
  out.by_encoding[channel.messageEncoding] = (out.by_encoding[channel.messageEncoding] ?? 0) + 1;
  out.topics[channel.topic] = (out.topics[channel.topic] ?? 0) + 1;
  const validate = validators.get(message.channelId);
  if (validate === undefined) continue;
  const value = JSON.parse(new TextDecoder().decode(message.data));
  if (validate(value)) out.decoded += 1;
  else if (out.invalid.length < 5) out.invalid.push({ topic: channel.topic, errors: validate.errors });
}
await handle.close();
console.log(JSON.stringify(out));
