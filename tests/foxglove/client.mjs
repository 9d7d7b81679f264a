// Connects to the console's Foxglove endpoint with Foxglove's own client library
// (@foxglove/ws-protocol), subscribes to every advertised channel, decodes what arrives for a
// while, reads every parameter, sets one, and prints what it saw as JSON for tests/foxglove.rs.
//
//   node client.mjs WS_URL HTTP_BASE PARAM VALUE
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;
const [url, http, param, value] = process.argv.slice(2);
const out = { serverInfo: null, channels: [], messages: {}, statuses: [], get: null, set: null, updates: [] };
const topics = new Map();
const decoder = new TextDecoder();
const client = new FoxgloveClient({ ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]) });
const fail = (e) => { console.error(String(e?.stack ?? e)); process.exit(1); };
setTimeout(() => fail("timed out"), 20000);
client.on("error", fail);
client.on("serverInfo", (info) => { out.serverInfo = info; });
client.on("status", (s) => out.statuses.push(s));
client.on("advertise", (channels) => {
  for (const c of channels) {
    out.channels.push({ ...c, schema: JSON.parse(c.schema) });
    topics.set(client.subscribe(c.id), c.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topics.get(subscriptionId);
  const doc = JSON.parse(decoder.decode(data));
  const m = (out.messages[topic] ??= { count: 0, first: doc, first_ns: String(timestamp) });
  m.count += 1;
  m.last_ns = String(timestamp);
});
const answers = new Map();
client.on("parameterValues", (p) => {
  if (p.id && answers.has(p.id)) answers.get(p.id)(p);
  else out.updates.push(p);
});
const ask = (id, send) => new Promise((resolve) => { answers.set(id, resolve); send(); });
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

await new Promise((resolve) => client.on("open", resolve));
await sleep(1500);
out.get = await ask("all", () => client.getParameters([], "all"));
client.subscribeParameterUpdates([param]);
out.set = await ask("set", () => client.setParameters([{ name: param, value: Number(value) }], "set"));
await sleep(500);
out.gains = await (await fetch(`${http}/api/gains`)).json();
client.close();
console.log(JSON.stringify(out));
process.exit(0);
