// Reads an MCAP file with @mcap/core (CRCs checked), prints a JSON summary on stdout:
// the header, each channel with its schema, the message count per topic, and every
// message of a json channel parsed. Exits 1 on any error.
// Usage: node validate-mcap.mjs FILE.mcap
import { readFile } from "node:fs/promises";
import { McapStreamReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";

const [file] = process.argv.slice(2);
await zstd.isLoaded;
const reader = new McapStreamReader({
  validateCrcs: true,
  decompressHandlers: {
    zstd: (buffer, size) => zstd.decompress(buffer, Number(size)),
  },
});
reader.append(new Uint8Array(await readFile(file)));
const schemas = new Map();
const channels = new Map();
const counts = {};
const summary = { header: null, channels: [], counts, footer: false, errors: [] };
const decoder = new TextDecoder();
for (let record; (record = reader.nextRecord()); ) {
  switch (record.type) {
    case "Header":
      summary.header = { profile: record.profile, library: record.library };
      break;
    case "Schema":
      schemas.set(record.id, record);
      break;
    case "Channel": {
      if (channels.has(record.id)) break; // the summary section repeats the channels
      const schema = schemas.get(record.schemaId);
      channels.set(record.id, record);
      summary.channels.push({
        topic: record.topic,
        messageEncoding: record.messageEncoding,
        schemaName: schema?.name ?? null,
        schemaEncoding: schema?.encoding ?? null,
        schemaTitle: schema && schema.encoding === "jsonschema"
          ? JSON.parse(decoder.decode(schema.data)).title ?? null : null,
      });
      break;
    }
    case "Message": {
      const channel = channels.get(record.channelId);
      counts[channel.topic] = (counts[channel.topic] ?? 0) + 1;
      if (channel.messageEncoding === "json") {
        try {
          JSON.parse(decoder.decode(record.data));
        } catch (error) {
          summary.errors.push(`${channel.topic}: ${error.message}`);
        }
      }
      break;
    }
    case "Footer":
      summary.footer = true;
      break;
  }
}
if (!reader.done()) summary.errors.push("the file ended inside a record");
console.log(JSON.stringify(summary));
process.exit(summary.errors.length === 0 && summary.footer ? 0 : 1);
