// The MorphoStyle wire format (protocol/SPEC.md sections 3-4), written from the spec alone.
//
// One message is one ZeroMQ multipart message: frame 0 the header (a msgpack map), frame 1 the
// content (a msgpack map), frames 2.. raw little-endian array buffers that the content references
// with descriptors {buffer, dtype, shape}. Arrays are given and returned as `NdArray`s
// (a typed array and a shape, C order): Float32Array for "<f4", BigInt64Array for "<i8".

import { decode as unpack, encode as pack } from "@msgpack/msgpack";

export const PROTOCOL_VERSION = "1.1";

/** A typed array with a shape (C order). */
export class NdArray {
  constructor(data, shape) {
    const n = shape.reduce((a, b) => a * b, 1);
    if (data.length !== n) throw new Error(`array of ${data.length} items cannot have shape [${shape}]`);
    this.data = data;
    this.shape = shape;
  }

  get dtype() {
    if (this.data instanceof Float32Array) return "<f4";
    if (this.data instanceof BigInt64Array) return "<i8";
    throw new Error("arrays are Float32Array (<f4) or BigInt64Array (<i8)");
  }

  /** Item at a multi-index (numbers; int64 items as Number). */
  at(...index) {
    let flat = 0;
    for (let i = 0; i < this.shape.length; i++) flat = flat * this.shape[i] + (index[i] ?? 0);
    const v = this.data[flat];
    return typeof v === "bigint" ? Number(v) : v;
  }
}

export function f32(shape, values) {
  const data = values instanceof Float32Array ? values : Float32Array.from(values ?? new Array(shape.reduce((a, b) => a * b, 1)).fill(0));
  return new NdArray(data, shape);
}

const DESCRIPTOR_KEYS = ["buffer", "dtype", "shape"];

function isDescriptor(v) {
  if (v === null || typeof v !== "object" || Array.isArray(v) || v instanceof Uint8Array) return false;
  const keys = Object.keys(v).sort();
  return keys.length === 3 && keys.every((k, i) => k === DESCRIPTOR_KEYS[i]);
}

function toWire(value, buffers) {
  if (value instanceof NdArray) {
    const bytes = new Uint8Array(value.data.buffer, value.data.byteOffset, value.data.byteLength);
    buffers.push(Buffer.from(bytes)); // little-endian on every platform Node runs on
    return { buffer: buffers.length - 1, dtype: value.dtype, shape: value.shape };
  }
  if (Array.isArray(value)) return value.map((v) => toWire(v, buffers));
  if (value !== null && typeof value === "object") {
    const out = {};
    for (const [k, v] of Object.entries(value)) if (v !== undefined && v !== null) out[k] = toWire(v, buffers);
    return out;
  }
  return value;
}

function fromWire(value, buffers) {
  if (isDescriptor(value)) {
    const buf = buffers[value.buffer];
    if (buf === undefined) throw new Error(`array descriptor names missing buffer ${value.buffer}`);
    const copy = new Uint8Array(buf.byteLength);
    copy.set(buf);
    const data = value.dtype === "<i8" ? new BigInt64Array(copy.buffer) : new Float32Array(copy.buffer);
    return new NdArray(data, value.shape);
  }
  if (Array.isArray(value)) return value.map((v) => fromWire(v, buffers));
  if (value !== null && typeof value === "object" && !(value instanceof Uint8Array)) {
    const out = {};
    for (const [k, v] of Object.entries(value)) out[k] = fromWire(v, buffers);
    return out;
  }
  return value;
}

/**
 * Frames of one message. `header`: {type, seq, ts, stream?, msg_id?, reply_to?, version?};
 * `content`: the message's fields (NdArray values become array buffers; null/undefined fields are left out).
 */
export function encodeMessage(header, content = {}) {
  const head = { version: header.version ?? PROTOCOL_VERSION, type: header.type, seq: header.seq, ts: header.ts };
  for (const k of ["stream", "msg_id", "reply_to"]) if (header[k] !== undefined && header[k] !== null) head[k] = header[k];
  const buffers = [];
  const body = toWire(content, buffers);
  return [Buffer.from(pack(head)), Buffer.from(pack(body)), ...buffers];
}

/** {header, content} of received frames (arrays as NdArray). Throws on anything malformed. */
export function decodeMessage(frames) {
  if (frames.length < 2) throw new Error(`${frames.length} frame(s): a message has a header and a content frame`);
  const header = unpack(frames[0]);
  const raw = unpack(frames[1]);
  if (header === null || typeof header !== "object" || Array.isArray(header)) throw new Error("header is not a map");
  const [major] = String(header.version).split(".");
  if (major !== PROTOCOL_VERSION.split(".")[0]) throw new Error(`message of protocol ${header.version}`);
  return { header, content: fromWire(raw, frames.slice(2)) };
}

/** The PUB topic of a stream: its id in UTF-8 and a NUL byte. */
export function pubTopic(stream) {
  return Buffer.concat([Buffer.from(stream, "utf8"), Buffer.from([0])]);
}

/** Raw msgpack of any value (for tests that build frames by hand). */
export function packRaw(value) {
  return Buffer.from(pack(value));
}
