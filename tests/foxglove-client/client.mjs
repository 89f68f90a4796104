// The Foxglove WebSocket protocol's own client (@foxglove/ws-protocol) against an nrb server,
// for tests/tests/foxglove.rs: prints what it sees as JSON lines on stdout.
//
//   node client.mjs ws://HOST:PORT [--subscribe all|TOPIC,...] [--exit-on-close]
//        [--duration-ms N] [--stall] [--try-publish] [--seek-after K [--seek-speed S]]
//        [--seek-at-end [--seek-speed S]] [--exit-after-ends K]
//
// --stall: subscribes to every channel, then stops reading its socket (a client that is
//   connected but never reads), until killed.
// --try-publish: asks to advertise a channel and to set a parameter; the server must refuse.
// --seek-after K: after the K-th estimate, asks the server to seek back to the start of its
//   data (the server info's dataStartTime, as the Foxglove app's start of the timeline; the
//   first message's log time where the server gives none) at speed S (a playback control
//   request, which this client library does not offer: sent by hand in the protocol's binary
//   form), and prints the playback states the server answers with.
// --seek-at-end: the same seek, once the first end-of-run estimate has come.
// --exit-after-ends K: exits once K end-of-run estimates (t = 2^64 - 1) have come.

import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;

const args = process.argv.slice(2);
const url = args[0];
const flag = (name) => args.includes(name);
const value = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 && i + 1 < args.length ? args[i + 1] : fallback;
};
const subscribe = value("--subscribe", "all");
const durationMs = Number(value("--duration-ms", "0"));
const seekAfter = Number(value("--seek-after", "0"));
const seekSpeed = Number(value("--seek-speed", "1"));
const exitAfterEnds = Number(value("--exit-after-ends", "0"));
let ends = 0;

const out = (obj) =>
  process.stdout.write(
    JSON.stringify(obj, (_k, v) => (typeof v === "bigint" ? v.toString() : v)) + "\n",
  );

// The Foxglove SDK's server speaks the protocol under its new name, `foxglove.sdk.v1` (the same
// protocol as `foxglove.websocket.v1`, which this library names); the library leaves the name to
// the socket.
// Exits once everything written has reached the pipe (an exit drops what a pipe has not taken).
function finish(event) {
  process.stdout.write(JSON.stringify(event) + "\n", () => process.exit(0));
}

const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const topicOf = new Map();
const decoder = new TextDecoder();
let estimates = 0;
let firstLogTime = null;
// The server's start of data (nanoseconds), from its server info.
let dataStart = null;
let sought = false;

// Playback states (opcode 5) are not parsed by this client library: read here from the socket.
ws.addEventListener("message", (event) => {
  const data = event.data;
  if (!(data instanceof ArrayBuffer)) return;
  const view = new DataView(data);
  if (view.getUint8(0) !== 5) return;
  const idLen = view.getUint32(15, true);
  out({
    event: "playbackState",
    status: view.getUint8(1),
    currentTime: view.getBigUint64(2, true),
    speed: view.getFloat32(10, true),
    didSeek: view.getUint8(14) !== 0,
    requestId: decoder.decode(new Uint8Array(data, 19, idLen)),
  });
});

function seek(to) {
  const id = new TextEncoder().encode("nrb-test-seek");
  const buf = new ArrayBuffer(1 + 1 + 4 + 1 + 8 + 4 + id.length);
  const v = new DataView(buf);
  v.setUint8(0, 3); // PlaybackControlRequest
  v.setUint8(1, 0); // play
  v.setFloat32(2, seekSpeed, true);
  v.setUint8(6, 1); // has a seek time
  v.setBigUint64(7, to, true);
  v.setUint32(15, id.length, true);
  new Uint8Array(buf, 19).set(id);
  ws.send(buf);
  out({ event: "seekSent", to });
}

client.on("error", (e) => {
  // The playback states above are not this library's to parse.
  if (!String(e?.message ?? e).includes("opcode: 5") && !String(e).includes("opcode 5")) {
    out({ event: "error", message: String(e?.message ?? e) });
  }
});
client.on("serverInfo", (info) => {
  const t = info.dataStartTime;
  if (t && typeof t.sec === "number" && typeof t.nsec === "number") {
    dataStart = BigInt(t.sec) * 1000000000n + BigInt(t.nsec);
  }
  out({ event: "serverInfo", name: info.name, capabilities: info.capabilities, dataStart });
});
client.on("status", (s) => out({ event: "status", level: s.level, message: s.message }));
client.on("time", (t) => out({ event: "time", timestamp: t.timestamp }));
client.on("advertise", (channels) => {
  out({
    event: "advertise",
    channels: channels.map((c) => ({
      topic: c.topic,
      encoding: c.encoding,
      schemaName: c.schemaName,
      schemaEncoding: c.schemaEncoding,
      schema: c.schema,
    })),
  });
  for (const c of channels) {
    if (subscribe === "all" || subscribe.split(",").includes(c.topic)) {
      topicOf.set(client.subscribe(c.id), c.topic);
    }
  }
  if (flag("--stall")) {
    // Let the subscriptions go out, then never read again.
    setTimeout(() => {
      ws._socket.pause();
      out({ event: "stalled" });
      // A paused socket does not keep node alive: this does, until the process is killed.
      setInterval(() => {}, 1000);
    }, 200);
  }
  if (flag("--try-publish")) {
    client.advertise({ topic: "/nrb_test/in", encoding: "json", schemaName: "x" });
    client.setParameters([{ name: "x", value: 1 }], "nrb-test");
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topicOf.get(subscriptionId);
  const rec = { event: "message", topic, logTime: timestamp };
  if (firstLogTime === null) firstLogTime = timestamp;
  try {
    const msg = JSON.parse(decoder.decode(data));
    if (typeof msg.t === "number") rec.t = msg.t;
    if (Array.isArray(msg.entities)) rec.ids = msg.entities.map((e) => e.id);
    if (msg !== null && typeof msg === "object") rec.keys = Object.keys(msg);
  } catch (e) {
    rec.unparsed = String(e);
  }
  out(rec);
  if (topic === "/perception/estimate") {
    estimates += 1;
    // The end marker, 2^64 - 1, as a JSON number here.
    if (rec.t > 1e19) {
      ends += 1;
      if (flag("--seek-at-end") && !sought) {
        sought = true;
        seek(dataStart ?? firstLogTime);
      }
      if (exitAfterEnds > 0 && ends >= exitAfterEnds) {
        client.close();
        finish({ event: "done" });
      }
    }
    if (seekAfter > 0 && estimates === seekAfter && !sought) {
      sought = true;
      seek(dataStart ?? firstLogTime);
    }
  }
});
client.on("close", (e) => {
  if (flag("--exit-on-close")) finish({ event: "close", code: e?.code });
  else out({ event: "close", code: e?.code });
});
if (durationMs > 0) {
  setTimeout(() => {
    client.close();
    finish({ event: "done" });
  }, durationMs);
}
