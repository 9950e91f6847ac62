// A Foxglove WebSocket protocol client for the tests (node probe.mjs URL TOPIC... [--count N]
// [--timeout S]): connects with @foxglove/ws-protocol, subscribes to the given topics as
// advertised, decodes each message with its advertised schema (src/decode.js) and prints one
// JSON object: per topic the schema, the message count and the first and last message
// (byte arrays shown as their length). Exit 0 once every topic had N messages, 1 on timeout.
import wsProtocol from '@foxglove/ws-protocol';
import WebSocket from 'ws';

import { SUBPROTOCOLS, makeDecoder } from './src/decode.js';

const { FoxgloveClient } = wsProtocol; // a CommonJS package: no named ESM exports

const args = process.argv.slice(2);
const option = (name, fallback) => {
  const at = args.indexOf(name);
  if (at < 0) return fallback;
  const [value] = args.splice(at, 2).slice(1);
  return Number(value);
};
const count = option('--count', 3);
const timeout = option('--timeout', 30);
const [url, ...topics] = args;

function summarise(value) {
  if (ArrayBuffer.isView(value)) return { bytes: value.byteLength };
  if (Array.isArray(value)) return value.map(summarise);
  if (value && typeof value === 'object') {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, summarise(v)]));
  }
  if (typeof value === 'bigint') return Number(value);
  if (typeof value === 'number' && !Number.isFinite(value)) return String(value);
  return value;
}

const result = { url, topics: {}, errors: [] };
for (const topic of topics) result.topics[topic] = { count: 0 };
const subscriptions = new Map();
const client = new FoxgloveClient({
  ws: new WebSocket(url, SUBPROTOCOLS),
});

let finished = false;
function done(status) {
  if (finished) return; // messages still arrive while stdout drains
  finished = true;
  client.close();
  // exit only once the pipe took everything (a large result outgrows one pipe buffer)
  process.stdout.write(`${JSON.stringify(result)}\n`, () => process.exit(status));
}

const timer = setTimeout(() => done(1), timeout * 1000);
client.on('error', (error) => result.errors.push(String(error?.message ?? error)));
client.on('serverInfo', (info) => {
  result.server = { name: info.name, capabilities: info.capabilities };
});
client.on('advertise', (channels) => {
  for (const channel of channels) {
    const entry = result.topics[channel.topic];
    if (!entry || entry.schemaName) continue;
    Object.assign(entry, {
      schemaName: channel.schemaName,
      encoding: channel.encoding,
      schemaEncoding: channel.schemaEncoding,
    });
    try {
      const decode = makeDecoder(channel);
      subscriptions.set(client.subscribe(channel.id), { entry, decode });
    } catch (error) {
      result.errors.push(`${channel.topic}: ${error.message}`);
    }
  }
});
client.on('message', ({ subscriptionId, data }) => {
  const subscription = subscriptions.get(subscriptionId);
  if (!subscription) return;
  const { entry, decode } = subscription;
  let message;
  try {
    message = summarise(decode(data));
  } catch (error) {
    result.errors.push(`${error.message}`);
    return;
  }
  entry.count += 1;
  if (entry.count === 1) entry.first = message;
  entry.last = message;
  if (Object.values(result.topics).every((t) => t.count >= count)) {
    clearTimeout(timer);
    done(0);
  }
});
