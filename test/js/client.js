// A Foxglove WebSocket client for the view's tests: @foxglove/ws-protocol's FoxgloveClient over
// the `ws` package's WebSocket, offering the SDK's subprotocol `foxglove.sdk.v1` (the library
// names only `foxglove.websocket.v1`, which the SDK server refuses with HTTP 400; the messages
// are the same). One JSON line per event on stdout:
//   {"event":"open","protocol":...}
//   {"event":"advertise","id":..,"topic":..,"encoding":..,"schemaName":..,"schemaEncoding":..}
//   {"event":"message","topic":..,"logTime":"<ns>","data":"<base64 CDR>"}
//   {"event":"status","level":..,"message":..}  {"event":"close","code":..}
// Usage: node client.js URL [--subscribe TOPIC]... [--subscribe-all] [--garbage-after-open]
//   --count prints, instead of each message, the running count once a second (bench/view.py).
//   --garbage-after-open writes bytes that are no WebSocket frame on the socket once open.
'use strict';
const WebSocket = require('ws');
const { FoxgloveClient } = require('@foxglove/ws-protocol');

const args = process.argv.slice(2);
const url = args[0];
const wanted = new Set();
let all = false;
let garbage = false;
let garbageText = false;
let countOnly = false;  // --count: one {"event":"count","messages":n,"bytes":b} line a second
let counted = 0;
let bytes = 0;
for (let i = 1; i < args.length; i++) {
  if (args[i] === '--subscribe') wanted.add(args[++i]);
  else if (args[i] === '--subscribe-all') all = true;
  else if (args[i] === '--garbage-after-open') garbage = true;
  else if (args[i] === '--garbage-text') garbageText = true;
  else if (args[i] === '--count') countOnly = true;
}
const out = (obj) => process.stdout.write(JSON.stringify(obj) + '\n');

const ws = new WebSocket(url, ['foxglove.sdk.v1']);
ws.on('unexpected-response', (_req, res) => { out({ event: 'http', status: res.statusCode }); process.exit(3); });
const client = new FoxgloveClient({ ws });
const topics = new Map();  // subscription id -> topic
client.on('open', () => {
  out({ event: 'open', protocol: ws.protocol });
  if (garbageText) {
    ws.send('{"op": "subscribe", "subscriptions": [garbage');
    ws.send(Buffer.from([0xde, 0xad, 0xbe, 0xef]));
  }
  if (garbage) ws._socket.write(Buffer.from('garbage, not a WebSocket frame\r\n'));
});
client.on('advertise', (channels) => {
  for (const ch of channels) {
    out({ event: 'advertise', id: ch.id, topic: ch.topic, encoding: ch.encoding,
      schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding });
    byId.set(ch.id, ch);
    if (all || wanted.has(ch.topic)) topics.set(client.subscribe(ch.id), ch.topic);
  }
});
client.on('message', (m) => {
  if (countOnly) { counted++; bytes += m.data.byteLength; return; }
  const data = Buffer.from(m.data.buffer, m.data.byteOffset, m.data.byteLength);
  out({ event: 'message', topic: topics.get(m.subscriptionId), logTime: String(m.timestamp),
    data: data.toString('base64') });
});
const byId = new Map();  // channel id -> channel
client.on('status', (m) => {
  out({ event: 'status', level: m.level, message: m.message });
  // foxglove-sdk 0.30.3 can advertise a channel created while a client is connected a moment
  // before it takes subscriptions to it ("Unknown channel ID: N"): subscribe again shortly.
  const unknown = /Unknown channel ID: (\d+)/.exec(m.message);
  const ch = unknown && byId.get(Number(unknown[1]));
  if (ch) setTimeout(() => topics.set(client.subscribe(ch.id), ch.topic), 200);
});
client.on('error', (e) => out({ event: 'error', message: String(e) }));
client.on('close', (e) => { out({ event: 'close', code: e.code }); process.exit(0); });
process.on('SIGTERM', () => process.exit(0));
if (countOnly) setInterval(() => out({ event: 'count', messages: counted, bytes }), 1000);
