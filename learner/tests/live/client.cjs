// A live-view client for learner/tests/live.rs, built on Foxglove's own
// WebSocket client (@foxglove/ws-protocol) and protobufjs.
//
//   node client.cjs ws://HOST:PORT[/?token=T] SECONDS TOPIC...
//
// First a bad client (raw garbage on the TCP port, then a WebSocket that
// sends junk and subscribes to channels that do not exist) and then a good
// one: it subscribes to every TOPIC, decodes each message with the schema
// the server advertised for it, prints one JSON line per message, and exits
// 0 once every TOPIC has given at least two messages (1 past SECONDS, 2 on
// a schema that does not decode).
"use strict";
const net = require("net");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");
const { FoxgloveClient } = require("@foxglove/ws-protocol");

const [url, seconds, ...topics] = process.argv.slice(2);
// The subprotocols of the Foxglove SDK's server (0.30).
const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

function fail(code, message) {
  console.error(`client: ${message}`);
  process.exit(code);
}
setTimeout(() => fail(1, `not every topic of ${topics.join(" ")} within ${seconds} s`), seconds * 1000);

function badClient() {
  return new Promise((done) => {
    const u = new URL(url);
    const raw = net.connect(Number(u.port), u.hostname, () => {
      raw.write("\x00\x01 this is not HTTP \r\n\r\n\xff\xfe");
      setTimeout(() => raw.destroy(), 100);
    });
    raw.on("error", () => {});
    raw.on("close", () => {
      const ws = new WebSocket(url, SUBPROTOCOLS);
      ws.on("error", () => done());
      ws.on("close", () => done());
      ws.on("open", () => {
        ws.send("{ not json");
        ws.send(Buffer.from([0xde, 0xad, 0xbe, 0xef, 1, 2, 3]));
        ws.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 7, channelId: 424242 }] }));
        ws.send(JSON.stringify({ op: "unsubscribe", subscriptionIds: [99] }));
        ws.send(JSON.stringify({ op: "no-such-op" }));
        setTimeout(() => ws.close(), 300);
      });
    });
  });
}

function goodClient() {
  const client = new FoxgloveClient({ ws: new WebSocket(url, SUBPROTOCOLS) });
  const decoders = new Map(); // subscription id -> { topic, type }
  const counts = new Map(topics.map((t) => [t, 0]));
  client.on("error", (e) => fail(1, `connection: ${e && e.message ? e.message : e}`));
  client.on("close", (e) => fail(1, `closed by the server (${e && e.code})`));
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      if (!counts.has(ch.topic)) continue;
      if (ch.encoding !== "protobuf" || ch.schemaEncoding !== "protobuf") {
        fail(2, `${ch.topic}: encoding ${ch.encoding}/${ch.schemaEncoding}, not protobuf`);
      }
      const set = descriptor.FileDescriptorSet.decode(Buffer.from(ch.schema, "base64"));
      const type = protobuf.Root.fromDescriptor(set).lookupType(ch.schemaName);
      decoders.set(client.subscribe(ch.id), { topic: ch.topic, type });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const d = decoders.get(subscriptionId);
    if (!d) return;
    let message;
    try {
      message = d.type.toObject(d.type.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength)), {
        longs: Number,
      });
    } catch (e) {
      fail(2, `${d.topic}: does not decode as ${d.type.fullName}: ${e.message}`);
    }
    console.log(JSON.stringify({ topic: d.topic, schema: d.type.fullName.replace(/^\./, ""), log_time: Number(timestamp), message }));
    counts.set(d.topic, counts.get(d.topic) + 1);
    if ([...counts.values()].every((c) => c >= 2)) {
      client.close();
      process.exit(0);
    }
  });
}

badClient().then(goodClient);
