// Read an MCAP file with Foxglove's own stack (@mcap/core, @foxglove/rosmsg2-serialization) and
// print one JSON line per message: {"topic", "log_time", "schema", "message"} (zstd and lz4 chunks).
//
//   node read_mcap.js FILE.mcap
"use strict";
const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const fzstd = require("fzstd");
const { decoder, plain } = require("./common");

class FileReadable {
  constructor(buffer) {
    this.buffer = buffer;
  }
  async size() {
    return BigInt(this.buffer.byteLength);
  }
  async read(offset, length) {
    const start = Number(offset);
    return new Uint8Array(this.buffer.buffer, this.buffer.byteOffset + start, Number(length));
  }
}

async function main() {
  const buffer = fs.readFileSync(process.argv[2]);
  const reader = await McapIndexedReader.Initialize({
    readable: new FileReadable(buffer),
    decompressHandlers: { zstd: (data) => fzstd.decompress(data) },
  });
  for await (const msg of reader.readMessages()) {
    const channel = reader.channelsById.get(msg.channelId);
    const schema = reader.schemasById.get(channel.schemaId);
    const read = decoder(channel.messageEncoding, schema.name, schema.encoding,
      new TextDecoder().decode(schema.data));
    process.stdout.write(JSON.stringify({
      topic: channel.topic, log_time: msg.logTime.toString(), schema: schema.name,
      message: plain(read(msg.data)),
    }) + "\n");
  }
}

main().catch((err) => {
  process.stderr.write(`read_mcap.js: ${err.message}\n`);
  process.exit(1);
});
