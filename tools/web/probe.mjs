// A Foxglove WebSocket protocol client for the tests (node probe.mjs URL TOPIC... [--count N]
// [--timeout S] [--subprotocol NAME]...): connects with @foxglove/ws-protocol, offering the
// given subprotocols (default: both names the page offers; `--subprotocol default`: the
// library's own, foxglove.websocket.v1, as Lichtblick and Foxglove Studio 1.x offer it),
// subscribes to the given topics as advertised, decodes each message with its advertised
// schema (src/decode.js) and prints one JSON object: the negotiated subprotocol, the server's
// capabilities, every advertised channel, per topic the schema, the message count and the
// first and last message (byte arrays shown as their length; with --keep every message, up to
// N). Exit 0 once every topic had N messages, 1 on timeout.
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
const offered = [];
for (let at = args.indexOf('--subprotocol'); at >= 0; at = args.indexOf('--subprotocol')) {
  const [name] = args.splice(at, 2).slice(1);
  offered.push(name === 'default' ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : name);
}
const keep = args.includes('--keep') && args.splice(args.indexOf('--keep'), 1).length > 0;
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

const result = { url, topics: {}, channels: [], errors: [] };
for (const topic of topics) result.topics[topic] = { count: 0 };
const subscriptions = new Map();
const ws = new WebSocket(url, offered.length ? offered : SUBPROTOCOLS);
const client = new FoxgloveClient({ ws });
ws.on('open', () => {
  result.subprotocol = ws.protocol;
});
ws.on('unexpected-response', (request, response) => {
  result.errors.push(`HTTP ${response.statusCode}`);
  request.destroy();
  done(1);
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
    const { topic, schemaName, encoding } = channel;
    result.channels.push({ topic, schemaName, encoding });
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
  if (keep && entry.count <= count) (entry.messages ??= []).push(message);
  if (Object.values(result.topics).every((t) => t.count >= count)) {
    clearTimeout(timer);
    done(0);
  }
});
