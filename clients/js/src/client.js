// An asynchronous client of the MorphoStyle worker (protocol/SPEC.md), for Node 18+.
//
// `await Client.connect(endpoint)` connects a DEALER and says hello (the welcome is kept).
// Requests that have a reply (open_stream, set_*, stats_request, close) resolve with it, matched by
// msg_id / reply_to, or reject with a `WorkerError` carrying the error code. Everything else the
// worker sends (frames, unsolicited errors, ...) is queued for `next()`. `sendWindow` numbers a
// stream's windows itself; a window the worker refuses is not consumed (SPEC 1.1), so the numbering
// goes back to it once. `Subscriber` reads the PUB socket.

import { Dealer, Subscriber as ZmqSubscriber } from "zeromq";

import { PROTOCOL_VERSION, decodeMessage, encodeMessage, pubTopic } from "./codec.js";

export * from "./codec.js";

/** The worker answered with an `error`. */
export class WorkerError extends Error {
  constructor(msg) {
    super(`${msg.content.code}: ${msg.content.message}`);
    this.code = msg.content.code;
    this.reply = msg;
  }
}

export class Client {
  constructor(endpoint, { name = "morphostyle-js 0.1", timeoutMs = 30000 } = {}) {
    this.endpoint = endpoint;
    this.name = name;
    this.timeoutMs = timeoutMs;
    this.sock = new Dealer({ linger: 500 });
    this.sock.connect(endpoint);
    this.seq = 0;
    this.ids = 0;
    this.pending = new Map(); // msg_id -> {resolve, reject, type}
    this.inbox = [];
    this.waiters = [];
    this.nextFrame = new Map(); // stream -> next first_frame
    this.epoch = new Map(); // stream -> numbering epoch
    this.windows = new Map(); // window msg_id -> {stream, first, epoch}
    this.welcome = null;
    this.closed = false;
    this.loop = this.receive();
  }

  static async connect(endpoint, options = {}) {
    const c = new Client(endpoint, options);
    try {
      await c.hello();
    } catch (e) {
      c.close();
      throw e;
    }
    return c;
  }

  msgId() {
    return `j${this.ids++}`;
  }

  /** Send any message; returns its header. */
  async send(type, content = {}, { stream, msgId, replyTo, seq, version } = {}) {
    const header = { type, seq: seq ?? this.seq++, ts: Date.now() / 1000, stream, msg_id: msgId, reply_to: replyTo, version };
    await this.sock.send(encodeMessage(header, content));
    return header;
  }

  /** Send raw frames as they are. */
  async sendRaw(frames) {
    await this.sock.send(frames);
  }

  nextSeq() {
    return this.seq++;
  }

  async receive() {
    try {
      for await (const frames of this.sock) {
        let msg;
        try {
          msg = decodeMessage(frames);
        } catch (e) {
          msg = { header: { type: "undecodable" }, content: { error: String(e) }, frames };
        }
        this.dispatch(msg);
      }
    } catch (e) {
      if (!this.closed) throw e;
    }
  }

  dispatch(msg) {
    const { header, content } = msg;
    if (header.type === "error" && header.reply_to && this.windows.has(header.reply_to)) {
      const w = this.windows.get(header.reply_to);
      this.windows.delete(header.reply_to);
      if (w.epoch === (this.epoch.get(w.stream) ?? 0) && !content.fatal) {
        this.nextFrame.set(w.stream, Math.min(this.nextFrame.get(w.stream) ?? w.first, w.first));
        this.epoch.set(w.stream, w.epoch + 1);
      }
    }
    const want = header.reply_to ? this.pending.get(header.reply_to) : undefined;
    if (want && (header.type === want.type || header.type === "error")) {
      this.pending.delete(header.reply_to);
      if (header.type === "error") want.reject(new WorkerError(msg));
      else want.resolve(msg);
      return;
    }
    if (this.waiters.length) {
      for (let i = 0; i < this.waiters.length; i++) {
        if (this.waiters[i].filter(msg)) {
          const [w] = this.waiters.splice(i, 1);
          clearTimeout(w.timer);
          w.resolve(msg);
          return;
        }
      }
    }
    this.inbox.push(msg);
  }

  /** The next received message passing `filter` (kept ones first). */
  next(filter = () => true, timeoutMs = this.timeoutMs) {
    const i = this.inbox.findIndex(filter);
    if (i >= 0) return Promise.resolve(this.inbox.splice(i, 1)[0]);
    return new Promise((resolve, reject) => {
      const w = { filter, resolve };
      w.timer = setTimeout(() => {
        this.waiters.splice(this.waiters.indexOf(w), 1);
        reject(new Error(`no matching message within ${timeoutMs} ms`));
      }, timeoutMs);
      this.waiters.push(w);
    });
  }

  /** Send a request and wait for the reply of type `reply` answering it (or reject on its error). */
  async request(type, content, reply, { stream } = {}) {
    const msgId = this.msgId();
    const answer = new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.pending.delete(msgId);
        reject(new Error(`no ${reply} answering ${type} within ${this.timeoutMs} ms`));
      }, this.timeoutMs);
      this.pending.set(msgId, {
        type: reply,
        resolve: (m) => (clearTimeout(timer), resolve(m)),
        reject: (e) => (clearTimeout(timer), reject(e)),
      });
    });
    await this.send(type, content, { stream, msgId });
    return answer;
  }

  async hello(capabilities = []) {
    const w = await this.request("hello", { client: this.name, capabilities }, "welcome");
    this.welcome = w.content;
    return w;
  }

  async openStream(stream, { source = { kind: "canonical" }, fps = 20.0, target = { kind: "preset", name: "neutral" },
    style = { kind: "preset", name: "proud" }, alpha, caption, mode, hop, lookahead } = {}) {
    const opened = await this.request("open_stream", { source, fps, target, style, alpha, caption, mode, hop, lookahead },
      "stream_opened", { stream });
    this.nextFrame.set(stream, 0);
    return opened;
  }

  /** A window: {positions} or {rotations, root} or {features} as NdArrays; numbered unless firstFrame is given. */
  async sendWindow(stream, arrays, { firstFrame } = {}) {
    const first = firstFrame ?? this.nextFrame.get(stream) ?? 0;
    const arr = arrays.positions ?? arrays.rotations ?? arrays.features;
    const msgId = this.msgId();
    this.nextFrame.set(stream, first + arr.shape[0]);
    this.windows.set(msgId, { stream, first, epoch: this.epoch.get(stream) ?? 0 });
    if (this.windows.size > 4096) this.windows.delete(this.windows.keys().next().value);
    return this.send("window", { first_frame: first, ...arrays }, { stream, msgId });
  }

  setStyle(stream, style, { caption, crossfade } = {}) {
    return this.request("set_style", { style, caption, crossfade }, "ack", { stream });
  }

  setBody(stream, target, { crossfade } = {}) {
    return this.request("set_body", { target, crossfade }, "ack", { stream });
  }

  setAlpha(stream, alpha, { crossfade } = {}) {
    return this.request("set_alpha", { alpha, crossfade }, "ack", { stream });
  }

  stats(stream) {
    return this.request("stats_request", {}, "stats_reply", { stream });
  }

  /** close; resolves with the `closed` answering it (after every frame of the stream). */
  closeStream(stream, { flush = true } = {}) {
    return this.request("close", { flush }, "closed", { stream });
  }

  /** Every `frames` of `stream` received so far and until its `closed` (which is returned too). */
  async collect(stream, closedMsg) {
    const frames = [];
    const take = (m) => m.header.stream === stream && m.header.type === "frames";
    for (let i = this.inbox.length - 1; i >= 0; i--) if (take(this.inbox[i])) frames.unshift(this.inbox.splice(i, 1)[0]);
    return { frames, closed: closedMsg };
  }

  close() {
    this.closed = true;
    for (const w of this.waiters) clearTimeout(w.timer);
    this.sock.close();
  }
}

/** A SUB socket on the worker's PUB endpoint: `next()` gives {topic, header, content}. */
export class Subscriber {
  constructor(endpoint, streams = [""]) {
    this.sock = new ZmqSubscriber({ linger: 0 });
    this.sock.connect(endpoint);
    for (const s of streams) this.sock.subscribe(s === "" ? Buffer.alloc(0) : pubTopic(s));
    this.msgs = [];
    this.closed = false;
    this.loop = (async () => {
      try {
        for await (const [topic, ...frames] of this.sock) this.msgs.push({ topic, ...decodeMessage(frames) });
      } catch (e) {
        if (!this.closed) throw e;
      }
    })();
  }

  close() {
    this.closed = true;
    this.sock.close();
  }
}

export { PROTOCOL_VERSION };
