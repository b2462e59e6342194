// Decoding as the Foxglove app does: ros2msg schemas through @foxglove/rosmsg, CDR through
// @foxglove/rosmsg2-serialization, JSON as text.
"use strict";
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const readers = new Map();

function decoder(encoding, schemaName, schemaEncoding, schemaText) {
  const key = `${encoding}\0${schemaName}\0${schemaText}`;
  let read = readers.get(key);
  if (read) {
    return read;
  }
  if (encoding === "cdr" && schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parse(schemaText, { ros2: true }));
    read = (bytes) => reader.readMessage(bytes);
  } else if (encoding === "json") {
    const text = new TextDecoder();
    read = (bytes) => JSON.parse(text.decode(bytes));
  } else {
    throw new Error(`cannot decode ${encoding} with ${schemaEncoding} schema ${schemaName}`);
  }
  readers.set(key, read);
  return read;
}

function plain(value) {
  if (typeof value === "bigint") {
    return value.toString();
  }
  if (ArrayBuffer.isView(value)) {
    return Array.from(value, plain);
  }
  if (Array.isArray(value)) {
    return value.map(plain);
  }
  if (value && typeof value === "object") {
    const out = {};
    for (const [k, v] of Object.entries(value)) {
      out[k] = plain(v);
    }
    return out;
  }
  return value;
}

module.exports = { decoder, plain };
