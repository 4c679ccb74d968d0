// Conformance of a real worker with protocol/SPEC.md, through the JavaScript client.
//
// Starts `python -m morphostyle.cli serve --untrained` on free loopback ports (MORPHOSTYLE_PYTHON
// names the interpreter; default python3) and runs: the handshake, a stream on DEALER and SUB,
// set_style / set_body / set_alpha mid-stream landing on the acknowledged frame, every error code
// the spec lists that a client can provoke, and the named rigs (their order accepted, another
// refused with joint_order).

import assert from "node:assert/strict";
import { spawn } from "node:child_process";
import { readFileSync } from "node:fs";
import { createServer } from "node:net";
import { dirname, join } from "node:path";
import { after, before, test } from "node:test";
import { fileURLToPath } from "node:url";

import { Client, NdArray, Subscriber, WorkerError, encodeMessage, f32, packRaw } from "../src/client.js";

const HERE = dirname(fileURLToPath(import.meta.url));
const REPO = join(HERE, "..", "..", "..");
const SPEC = readFileSync(join(REPO, "protocol", "SPEC.md"), "utf8");
const PYTHON = process.env.MORPHOSTYLE_PYTHON || "python3";
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

let worker;
let bind;
let pub;
let rest; // (22, 3) the neutral body's rest offsets from stream_opened
let parents;

function freePort() {
  return new Promise((resolve, reject) => {
    const srv = createServer();
    srv.once("error", reject);
    srv.listen(0, "127.0.0.1", () => {
      const { port } = srv.address();
      srv.close(() => resolve(port));
    });
  });
}

before(async () => {
  bind = `tcp://127.0.0.1:${await freePort()}`;
  pub = `tcp://127.0.0.1:${await freePort()}`;
  worker = spawn(PYTHON, ["-m", "morphostyle.cli", "serve", "--untrained", "--threads", "1", "--bind", bind, "--pub", pub],
    { cwd: REPO, stdio: ["ignore", "pipe", "pipe"] });
  let err = "";
  worker.stderr.on("data", (d) => { err += d; });
  await new Promise((resolve, reject) => {
    let out = "";
    const timer = setTimeout(() => reject(new Error(`worker did not start: ${err}`)), 120000);
    worker.stdout.on("data", (d) => {
      out += d;
      if (out.includes('"listening"')) { clearTimeout(timer); resolve(); }
    });
    worker.once("exit", (code) => { clearTimeout(timer); reject(new Error(`worker exited ${code}: ${err}`)); });
  });
  const c = await Client.connect(bind); // the neutral body's rest, for the motions below
  const opened = await c.openStream("rest-probe");
  rest = opened.content.rest_offsets;
  parents = opened.content.parents;
  await c.closeStream("rest-probe", { flush: false });
  c.close();
});

after(async () => {
  if (worker && worker.exitCode === null) {
    worker.kill("SIGTERM");
    await new Promise((r) => worker.once("exit", r));
  }
});

// ------------------------------------------------------------------------------------------ motion

/** Rest positions (22, 3) of offsets on parents (identity rotations), pelvis at `root`. */
function restPose(offsets, par, root) {
  const p = [];
  for (let j = 0; j < 22; j++) {
    const o = [offsets.at(j, 0), offsets.at(j, 1), offsets.at(j, 2)];
    p.push(par[j] < 0 ? [...root] : [0, 1, 2].map((k) => p[par[j]][k] + o[k]));
  }
  return p;
}

/** A walk-like motion (F, 22, 3): the rest pose moving forward (+Z) at 1 m/s, legs swinging a little. */
function motion(frames, fps = 20, first = 0) {
  const base = restPose(rest, parents, [0, 0, 0]);
  const lift = -Math.min(...base.map((q) => q[1]));
  const out = new Float32Array(frames * 22 * 3);
  for (let f = 0; f < frames; f++) {
    const t = (first + f) / fps;
    const swing = 0.05 * Math.sin(2 * Math.PI * t);
    for (let j = 0; j < 22; j++) {
      const q = base[j];
      const legSide = [1, 4, 7, 10].includes(j) ? 1 : [2, 5, 8, 11].includes(j) ? -1 : 0;
      const knee = [4, 5, 7, 8, 10, 11].includes(j) ? legSide * swing * Math.max(0, 0.9 - q[1] - lift) : 0;
      out.set([q[0], q[1] + lift, q[2] + t + knee], (f * 22 + j) * 3);
    }
  }
  return new NdArray(out, [frames, 22, 3]);
}

function slice(arr, a, b) {
  const per = arr.shape.slice(1).reduce((x, y) => x * y, 1);
  return new NdArray(arr.data.slice(a * per, b * per), [b - a, ...arr.shape.slice(1)]);
}

function pick(arr, joints) {
  const [F] = arr.shape;
  const out = new Float32Array(F * joints.length * 3);
  for (let f = 0; f < F; f++) {
    joints.forEach((j, i) => { for (let k = 0; k < 3; k++) out[(f * joints.length + i) * 3 + k] = arr.at(f, j, k); });
  }
  return new NdArray(out, [F, joints.length, 3]);
}

/** Frames of a stream concatenated: {index: number[], positions: number[][][], rotations, root, rest} */
function gather(frameMsgs) {
  const out = { index: [], positions: [], rotations: [], root: [], rest: [] };
  for (const m of frameMsgs) {
    const c = m.content;
    const n = c.frame_index.shape[0];
    for (let i = 0; i < n; i++) {
      out.index.push(c.frame_index.at(i));
      out.positions.push([...Array(22)].map((_, j) => [0, 1, 2].map((k) => c.positions.at(i, j, k))));
      out.rotations.push([...Array(22)].map((_, j) => [0, 1, 2, 3].map((k) => c.rotations.at(i, j, k))));
      out.root.push([0, 1, 2].map((k) => c.root.at(i, k)));
      out.rest.push(c.rest_offsets);
    }
  }
  return out;
}

function qmul(a, b) {
  const [aw, ax, ay, az] = a;
  const [bw, bx, by, bz] = b;
  return [aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw];
}

function qrot(q, v) {
  const r = qmul(qmul(q, [0, ...v]), [q[0], -q[1], -q[2], -q[3]]);
  return r.slice(1);
}

function boneLengths(pos) {
  return parents.map((p, j) => (p < 0 ? 0 : Math.hypot(...[0, 1, 2].map((k) => pos[j][k] - pos[p][k]))));
}

function maxDiff(a, b) {
  let d = 0;
  for (let i = 0; i < a.length; i++) for (let j = 0; j < 22; j++) for (let k = 0; k < 3; k++) d = Math.max(d, Math.abs(a[i][j][k] - b[i][j][k]));
  return d;
}

async function play(c, sid, arr, n = 20) {
  for (let i = 0; i < arr.shape[0]; i += n) await c.sendWindow(sid, { positions: slice(arr, i, Math.min(i + n, arr.shape[0])) });
}

async function runStream(c, sid, arr, { change, at = 60, ...open } = {}) {
  await c.openStream(sid, { mode: "stream", hop: 16, lookahead: 16, ...open });
  await play(c, sid, slice(arr, 0, at));
  const ack = change ? await change(c, sid) : null;
  await play(c, sid, slice(arr, at, arr.shape[0]));
  const closed = await c.closeStream(sid);
  const { frames } = await c.collect(sid, closed);
  return { got: gather(frames), ack, closed };
}

async function refused(promise) {
  try {
    await promise;
  } catch (e) {
    assert.ok(e instanceof WorkerError, String(e));
    return e.code;
  }
  assert.fail("the worker accepted it");
}

// ------------------------------------------------------------------------------------------ tests

test("handshake: welcome, hello once, nothing before hello", async () => {
  const c = await Client.connect(bind);
  const w = c.welcome;
  assert.equal(w.protocol, "1.1");
  assert.equal(w.beta_dim, 6);
  assert.equal(w.fps, 20);
  assert.ok(w.limits.max_joints >= 22);
  assert.deepEqual(Object.keys(w.rig_joints), w.rigs);
  assert.equal(w.rig_joints.bandai.length, 21);
  for (const [rig, joints] of Object.entries(w.rig_joints)) {
    const row = SPEC.split("\n").find((l) => l.startsWith(`| \`${rig}\` |`));
    assert.ok(row, `SPEC lists rig ${rig}`);
    assert.equal(row.split("|")[3].trim(), joints.join(", "), `SPEC joint order of ${rig}`);
  }
  assert.equal(await refused(c.hello()), "hello_repeated");
  const early = new Client(bind);
  const hb = await early.send("heartbeat", {}, { msgId: "early" });
  const err = await early.next((m) => m.header.type === "error");
  assert.equal(err.content.code, "hello_required");
  assert.equal(err.header.reply_to, "early");
  assert.equal(err.content.offending_seq, hb.seq);
  const hello = await early.request("hello", { client: "late" }, "welcome");
  assert.equal(hello.header.reply_to !== undefined, true);
  const beat = await early.request("heartbeat", {}, "heartbeat");
  assert.equal(beat.header.reply_to !== undefined, true);
  early.close();
  c.close();
});

test("a stream on DEALER and SUB; rotations on rest_offsets give the positions", async () => {
  const c = await Client.connect(bind);
  const sub = new Subscriber(pub, ["s1"]);
  await sleep(500); // the subscription reaches the PUB socket
  const opened = await c.openStream("s1", { mode: "stream", hop: 16, lookahead: 16 });
  assert.deepEqual(opened.content.rest_offsets.shape, [22, 3]);
  assert.deepEqual(opened.content.parents, parents);
  assert.equal(parents.length, 22);
  assert.equal(parents[0], -1);
  const walk = motion(120);
  await play(c, "s1", walk);
  const closed = await c.closeStream("s1");
  assert.equal(closed.content.reason, "client");
  assert.equal(closed.content.frames_in, 120);
  const { frames } = await c.collect("s1", closed);
  const got = gather(frames);
  assert.equal(closed.content.frames_out, got.index.length);
  assert.equal(got.index.length, 120);
  got.index.forEach((k, i) => assert.equal(k, i));
  // FK of rotations on the frames' rest offsets from root reproduces positions
  for (let i = 0; i < got.index.length; i += 7) {
    const G = [];
    const p = [];
    for (let j = 0; j < 22; j++) {
      const q = got.rotations[i][j];
      if (parents[j] < 0) {
        G.push(q);
        p.push(got.root[i]);
      } else {
        const off = [0, 1, 2].map((k) => got.rest[i].at(j, k));
        const d = qrot(G[parents[j]], off);
        p.push([0, 1, 2].map((k) => p[parents[j]][k] + d[k]));
        G.push(qmul(G[parents[j]], q));
      }
    }
    assert.ok(maxDiff([p], [got.positions[i]]) < 1e-3, `frame ${i}: FK on rest_offsets`);
  }
  await sleep(300);
  const types = sub.msgs.map((m) => m.header.type);
  assert.equal(types[0], "stream_opened");
  assert.equal(types.at(-1), "closed");
  const pubFrames = sub.msgs.filter((m) => m.header.type === "frames");
  assert.equal(pubFrames.reduce((n, m) => n + m.content.frame_index.shape[0], 0), 120);
  assert.ok(sub.msgs.every((m) => m.topic.equals(Buffer.from("s1\0"))));
  sub.msgs.forEach((m, i) => i > 0 && assert.equal(m.header.seq, sub.msgs[i - 1].header.seq + 1));
  sub.close();
  c.close();
});

test("set_alpha, set_style and set_body land on the acknowledged frame", async () => {
  const c = await Client.connect(bind);
  const walk = motion(140);
  const { got: ref } = await runStream(c, "ref", walk);
  const styles = c.welcome.style_presets;
  const bodies = c.welcome.body_presets.filter((b) => b !== "neutral");
  const changes = {
    alpha: (cl, sid) => cl.setAlpha(sid, 1.5, { crossfade: 0 }),
    style: (cl, sid) => cl.setStyle(sid, { kind: "preset", name: styles.find((s) => s !== "proud") }, { crossfade: 0 }),
    body: (cl, sid) => cl.setBody(sid, { kind: "preset", name: bodies[0] }, { crossfade: 0 }),
  };
  for (const [what, change] of Object.entries(changes)) {
    const { got, ack } = await runStream(c, `chg-${what}`, walk, { change });
    const eff = ack.content.effective_frame;
    assert.equal(ack.content.of, `set_${what}`);
    assert.ok(eff > 0 && eff < got.index.length - 16, `${what}: effective frame ${eff}`);
    assert.ok(maxDiff(got.positions.slice(0, eff), ref.positions.slice(0, eff)) < 1e-4, `${what}: frames before ${eff} unchanged`);
    const first = got.rotations.findIndex((r, i) => maxDiff([got.positions[i]], [ref.positions[i]]) > 1e-4);
    assert.equal(first, eff, `${what}: the first changed frame is the acknowledged one`);
    if (what === "body") {
      const newRest = ack.content.rest_offsets;
      const want = restPose(newRest, parents, [0, 0, 0]);
      const lengthsNew = boneLengths(want);
      const lengthsAt = boneLengths(got.positions[eff + 2]);
      const lengthsBefore = boneLengths(got.positions[eff - 1]);
      const err = Math.max(...lengthsNew.map((l, j) => Math.abs(l - lengthsAt[j])));
      assert.ok(err < 1e-3, `body: new bone lengths from frame ${eff} (${err})`);
      assert.ok(Math.max(...lengthsNew.map((l, j) => Math.abs(l - lengthsBefore[j]))) > 1e-3, "body: old lengths before");
    }
  }
  c.close();
});

test("named rigs: their joint order is accepted, another refused with joint_order", async () => {
  const c = await Client.connect(bind);
  const joints = c.welcome.rig_joints.bandai;
  // bandai's joints are the canonical ones in canonical order without spine2 (SPEC section 6)
  const canonicalOf = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21];
  assert.equal(joints.length, canonicalOf.length);
  const walk = motion(60, 30);
  await c.openStream("rig", { source: { kind: "rig", name: "bandai", scale: 0.01 }, fps: 30,
    mode: "stream", hop: 16, lookahead: 16 });
  const bvhOrder = ["Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
    "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"];
  const cm = (a) => new NdArray(a.data.map((v) => v * 100), a.shape);
  const wrong = cm(pick(walk, bvhOrder.map((n) => canonicalOf[joints.indexOf(n)])));
  const sent = await c.sendWindow("rig", { positions: slice(wrong, 0, 20) });
  const err = await c.next((m) => m.header.type === "error" && m.header.stream === "rig");
  assert.equal(err.content.code, "joint_order");
  assert.equal(err.content.offending_seq, sent.seq);
  assert.equal(c.nextFrame.get("rig"), 0, "a refused window is not consumed");
  const right = cm(pick(walk, canonicalOf));
  await play(c, "rig", right);
  const closed = await c.closeStream("rig");
  assert.equal(closed.content.frames_in, 60);
  assert.ok(closed.content.frames_out > 30);
  c.close();
});

test("every error code of the spec", async () => {
  const codes = [...SPEC.split("## 8. Error codes")[1].split("## 9.")[0].matchAll(/^\| `(\w+)` \|/gm)].map((m) => m[1]);
  const notProvokable = new Set(["overloaded", "shutting_down", "internal", "stream_lost"]); // load, a stopping worker, a bug, a broker whose worker died
  const seen = new Set();
  const c = await Client.connect(bind);
  const expect = async (code, frames, stream) => {
    if (process.env.CONFORMANCE_DEBUG) console.error("expect", code);
    await c.sendRaw(frames);
    const e = await c.next((m) => m.header.type === "error" && (stream === undefined || m.header.stream === stream))
      .catch((x) => { throw new Error(`${code}: ${x.message}; kept: ${c.inbox.map((m) => m.header.type + ":" + (m.content.code ?? m.content.reason ?? "") + ":" + m.header.stream).join(" ")}`); });
    assert.equal(e.content.code, code, e.content.message);
    assert.ok(!/Error:|Traceback|exceeds max_/.test(e.content.message), `no internal text: ${e.content.message}`);
    seen.add(code);
    return e;
  };
  const head = (type, extra = {}) => ({ version: "1.1", type, seq: c.nextSeq(), ts: Date.now() / 1000, msg_id: `e${c.seq}`, ...extra });
  const pos = f32([4, 22, 3], motion(4).data);

  // codec codes
  const e1 = await expect("malformed", [packRaw(head("heartbeat"))]);
  assert.ok(e1.header.reply_to && e1.content.offending_seq !== undefined, "a one-frame message is answered by id");
  await expect("malformed", [packRaw(head("heartbeat")), packRaw({ x: new Uint8Array([1, 2]) })]);
  await expect("bad_version", encodeMessage({ ...head("heartbeat"), version: "2.0" }));
  await expect("unknown_type", encodeMessage(head("dance")));
  await expect("unexpected_type", encodeMessage(head("welcome")));
  await expect("missing_field", encodeMessage(head("open_stream", { stream: "x" }), { source: { kind: "canonical" } }));
  await expect("unknown_field", encodeMessage(head("heartbeat"), { extra: 1 }));
  await expect("bad_field", encodeMessage(head("set_alpha", { stream: "x" }), { alpha: 5 }));
  const bad = encodeMessage(head("window", { stream: "x" }), { first_frame: 0, positions: pos });
  const content = { first_frame: 0, positions: { buffer: 0, dtype: "<f8", shape: [4, 22, 3] } };
  await expect("bad_array", [bad[0], packRaw(content), bad[2]]);
  const nan = f32([4, 22, 3], pos.data.map((v, i) => (i === 5 ? NaN : v)));
  await expect("non_finite", encodeMessage(head("window", { stream: "x" }), { first_frame: 0, positions: nan }));
  await expect("too_large", encodeMessage(head("open_stream", { stream: "x" }), {
    source: { kind: "canonical" }, fps: 20, target: { kind: "preset", name: "neutral" },
    style: { kind: "preset", name: "proud" }, caption: "y".repeat(c.welcome.limits.max_text_len + 1) }));
  const many = encodeMessage(head("heartbeat"));
  await expect("too_many_buffers", [...many, ...Array(c.welcome.limits.max_buffers + 1).fill(Buffer.alloc(4))]);
  const skel = { joint_names: ["a", "b"], parents: [-1, 1], offsets: f32([2, 3]) };
  await expect("bad_skeleton", encodeMessage(head("open_stream", { stream: "x" }), {
    source: { kind: "declared", skeleton: skel }, fps: 20, target: { kind: "preset", name: "neutral" },
    style: { kind: "preset", name: "proud" } }));
  await expect("bad_field", encodeMessage(head("open_stream", { stream: "x" }), {
    source: { kind: "canonical" }, fps: 20, target: { kind: "beta", beta: [0.5, 0.5, 0.5, 0.5] },
    style: { kind: "preset", name: "proud" } }));

  // worker codes
  const open = (sid, extra = {}) => encodeMessage(head("open_stream", { stream: sid }), {
    source: { kind: "canonical" }, fps: 20, target: { kind: "preset", name: "neutral" },
    style: { kind: "preset", name: "proud" }, ...extra });
  await expect("unknown_stream", encodeMessage(head("set_alpha", { stream: "nope" }), { alpha: 1 }));
  await c.openStream("e1");
  await expect("stream_exists", open("e1"));
  await expect("out_of_order", encodeMessage(head("window", { stream: "e1" }), { first_frame: 5, positions: pos }));
  await expect("out_of_order", encodeMessage({ ...head("heartbeat"), seq: 0 }));
  await expect("hello_repeated", encodeMessage(head("hello"), { client: "again" }));
  const fresh = new Client(bind);
  await fresh.send("stats_request", {}, { msgId: "s" });
  assert.equal((await fresh.next((m) => m.header.type === "error")).content.code, "hello_required");
  seen.add("hello_required");
  fresh.close();
  await expect("unknown_preset", open("e2", { style: { kind: "preset", name: "sassy-nope" } }));
  await expect("unknown_style_id", open("e2", { style: { kind: "cached", style_id: "ref:nope" } }));
  await expect("unknown_rig", open("e2", { source: { kind: "rig", name: "nope" } }));
  await c.openStream("rig2", { source: { kind: "rig", name: "bandai" } });
  await expect("input_mismatch", encodeMessage(head("window", { stream: "rig2" }), { first_frame: 0,
    features: f32([4, 263]) }), "rig2");
  const e2 = await expect("input_mismatch", encodeMessage(head("window", { stream: "rig2" }), { first_frame: 0,
    positions: pos }), "rig2");
  assert.match(e2.content.message, /joints/);
  const jumbled = pick(motion(4), [...Array(21).keys()]); // canonical joints 0-20 where bandai wants its own
  await expect("joint_order", encodeMessage(head("window", { stream: "rig2" }), { first_frame: 0, positions: jumbled }),
    "rig2");
  const lim = c.welcome.limits.max_streams_per_client;
  for (let i = 0; i < lim; i++) if (!["e1", "rig2"].includes(`m${i}`)) await c.openStream(`m${i}`).catch(() => {});
  await expect("too_many_streams", open("one-too-many"));

  for (const code of codes) {
    if (notProvokable.has(code)) continue;
    assert.ok(seen.has(code), `error code ${code} was not exercised`);
  }
  c.close();
});
