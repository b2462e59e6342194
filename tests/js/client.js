// A Foxglove WebSocket protocol client (@foxglove/ws-protocol over ws, subprotocol foxglove.sdk.v1).
//
//   node client.js URL [--topics a,b,...] [--stall] [--retry-s S]
//
// Connects (retrying for up to --retry-s seconds), prints one JSON line per event on stdout:
//   {"kind":"advertise","channels":[{topic, encoding, schemaName, schemaEncoding, schema}]}
//   {"kind":"subscribed","topics":[...]}
//   {"kind":"message","topic":..,"log_time":"<ns>","data":"<base64>","message":<decoded>}
//   {"kind":"stalled"}  (--stall: subscribed, then never reads again)
//   {"kind":"closed"}   when the server goes away (then exits 0).
// --count: decode every message as above but print none; at the end
//   {"kind":"counts","counts":{topic: n}} before "closed".
"use strict";
const WebSocket = require("ws");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { decoder, plain } = require("./common");

const args = process.argv.slice(2);
const url = args[0];
const opt = (name, fallback) => {
  const k = args.indexOf(name);
  return k >= 0 ? args[k + 1] : fallback;
};
const wanted = opt("--topics", "") ? opt("--topics", "").split(",") : null;
const stall = args.includes("--stall");
const countOnly = args.includes("--count");
const counts = {};
const retryUntil = Date.now() + 1000 * Number(opt("--retry-s", "30"));
const SUBPROTOCOL = "foxglove.sdk.v1";

function say(obj) {
  process.stdout.write(JSON.stringify(obj) + "\n");
}

function connect() {
  const ws = new WebSocket(url, [SUBPROTOCOL]);
  let opened = false;
  ws.on("open", () => {
    opened = true;
  });
  ws.on("error", () => {
    if (!opened) {
      ws.terminate();
      if (Date.now() > retryUntil) {
        say({ kind: "error", error: `cannot connect to ${url}` });
        process.exit(1);
      }
      setTimeout(connect, 50);
    }
  });
  ws.on("close", () => {
    if (opened) {
      if (countOnly) {
        say({ kind: "counts", counts });
      }
      say({ kind: "closed" });
      process.exit(0);
    }
  });
  const client = new FoxgloveClient({ ws });
  const subs = new Map();
  client.on("advertise", (channels) => {
    say({
      kind: "advertise",
      channels: channels.map((c) => ({
        topic: c.topic, encoding: c.encoding, schemaName: c.schemaName,
        schemaEncoding: c.schemaEncoding, schema: c.schema,
      })),
    });
    const topics = [];
    for (const c of channels) {
      if (wanted !== null && !wanted.includes(c.topic)) {
        continue;
      }
      const read = decoder(c.encoding, c.schemaName, c.schemaEncoding, c.schema);
      subs.set(client.subscribe(c.id), { topic: c.topic, read });
      topics.push(c.topic);
    }
    say({ kind: "subscribed", topics });
    if (stall && topics.length) {
      // never read again: the server's queue for this client fills (its problem, not the run's)
      setTimeout(() => {
        ws._socket.pause();
        say({ kind: "stalled" });
      }, 0);
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const sub = subs.get(subscriptionId);
    if (!sub) {
      return;
    }
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    if (countOnly) {
      sub.read(bytes);
      counts[sub.topic] = (counts[sub.topic] || 0) + 1;
      return;
    }
    say({
      kind: "message", topic: sub.topic, log_time: timestamp.toString(),
      data: Buffer.from(bytes).toString("base64"), message: plain(sub.read(bytes)),
    });
  });
}

process.on("SIGTERM", () => process.exit(0));
connect();
