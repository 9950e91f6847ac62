// What Foxglove's parameter, service-call and teleop panels do, scripted for the tests:
//   node call.mjs URL STEPS_JSON [--timeout S] [--subprotocol NAME]
// connects with @foxglove/ws-protocol and runs the steps in order, each one of
//   {"get": [names]}                       getParameters ([] : all), waits for the values
//   {"set": [{"name": n, "value": v}]}      setParameters, waits for the values sent back
//   {"watch": [names]}                     subscribeParameterUpdates
//   {"call": name, "request": {...}}       waits until the service is advertised, encodes the
//                                          request as CDR with the advertised request schema,
//                                          calls it and decodes the response with the
//                                          response schema
//   {"publish": {"topic", "schemaName", "encoding": "json", "messages": [...]}}
//   {"wait": seconds}                      keeps listening (parameter updates, statuses)
//   {"advertised": name}                   waits until the service is advertised (the view
//                                          has discovered its node)
// and prints one JSON object: the negotiated subprotocol, the server's capabilities, each
// step's outcome, every status message and every parameter update. Exit 0 when every step
// finished, 1 on a timeout.
import { parse } from '@foxglove/rosmsg';
import { MessageReader, MessageWriter } from '@foxglove/rosmsg2-serialization';
import wsProtocol from '@foxglove/ws-protocol';
import WebSocket from 'ws';

const { FoxgloveClient } = wsProtocol;

const args = process.argv.slice(2);
let timeout = 30;
const offered = [];
for (let at = args.indexOf('--timeout'); at >= 0; at = args.indexOf('--timeout')) {
  timeout = Number(args.splice(at, 2)[1]);
}
for (let at = args.indexOf('--subprotocol'); at >= 0; at = args.indexOf('--subprotocol')) {
  offered.push(args.splice(at, 2)[1]);
}
const [url, stepsText] = args;
const steps = JSON.parse(stepsText);

const result = { url, steps: [], statuses: [], updates: [], errors: [] };
const ws = new WebSocket(url, offered.length ? offered : [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const services = new Map();
const waiters = [];

let finished = false;
function plain(_key, value) {
  if (typeof value === 'bigint') return Number(value);
  if (ArrayBuffer.isView(value)) return { bytes: value.byteLength };
  return value;
}
function finish(status) {
  if (finished) return;
  finished = true;
  client.close();
  process.stdout.write(`${JSON.stringify(result, plain)}\n`, () => process.exit(status));
}
const timer = setTimeout(() => finish(1), timeout * 1000);

// The next event for which `match(event)` gives a value (the value resolves the promise).
function next(match) {
  return new Promise((resolve) => waiters.push({ match, resolve }));
}
function offer(kind, event) {
  for (let i = 0; i < waiters.length; i += 1) {
    const value = waiters[i].match(kind, event);
    if (value !== undefined) {
      waiters.splice(i, 1)[0].resolve(value);
      return;
    }
  }
}

ws.on('open', () => {
  result.subprotocol = ws.protocol;
});
ws.on('unexpected-response', (request, response) => {
  result.errors.push(`HTTP ${response.statusCode}`);
  request.destroy();
  finish(1);
});
client.on('error', (error) => result.errors.push(String(error?.message ?? error)));
client.on('close', () => {
  if (finished) return;
  result.errors.push('the server closed the connection');
  finish(1);
});
client.on('serverInfo', (info) => {
  result.capabilities = info.capabilities;
  offer('serverInfo', info);
});
client.on('status', (status) => result.statuses.push(status));
client.on('advertiseServices', (advertised) => {
  for (const service of advertised) services.set(service.name, service);
  offer('services', null);
});
client.on('parameterValues', (event) => {
  if (!event.id) result.updates.push(...event.parameters);
  offer('parameterValues', event);
});
client.on('serviceCallResponse', (event) => offer('serviceCall', event));
client.on('serviceCallFailure', (event) => offer('serviceCall', { failure: event.message, ...event }));

function schemaOf(service, part) {
  const described = service[part];
  const text = described?.schema ?? service[`${part}Schema`];
  return parse(text ?? '', { ros2: true });
}

async function run(step, index) {
  const id = `step${index}`;
  if (step.get) {
    client.getParameters(step.get, id);
    const event = await next((kind, e) => (kind === 'parameterValues' && e.id === id ? e : undefined));
    return { parameters: event.parameters };
  }
  if (step.set) {
    client.setParameters(step.set, id);
    const event = await next((kind, e) => (kind === 'parameterValues' && e.id === id ? e : undefined));
    return { parameters: event.parameters };
  }
  if (step.watch) {
    client.subscribeParameterUpdates(step.watch);
    return {};
  }
  if (step.advertised) {
    while (!services.has(step.advertised)) {
      await next((kind) => (kind === 'services' ? true : undefined));
    }
    return { advertised: step.advertised };
  }
  if (step.call) {
    while (!services.has(step.call)) {
      await next((kind) => (kind === 'services' ? true : undefined));
    }
    const service = services.get(step.call);
    const writer = new MessageWriter(schemaOf(service, 'request'));
    const callId = index + 1;
    client.sendServiceCallRequest({
      serviceId: service.id,
      callId,
      encoding: 'cdr',
      data: new DataView(writer.writeMessage(step.request ?? {}).buffer),
    });
    const event = await next((kind, e) => (kind === 'serviceCall' && e.callId === callId ? e : undefined));
    if (event.failure !== undefined) return { type: service.type, failure: event.failure };
    const reader = new MessageReader(schemaOf(service, 'response'));
    const bytes = new Uint8Array(event.data.buffer, event.data.byteOffset, event.data.byteLength);
    return { type: service.type, encoding: event.encoding, response: reader.readMessage(bytes) };
  }
  if (step.publish) {
    const { topic, schemaName, encoding = 'json', messages = [] } = step.publish;
    const channel = client.advertise({ topic, encoding, schemaName });
    const text = new TextEncoder();
    for (const message of messages) {
      client.sendMessage(channel, text.encode(JSON.stringify(message)));
      await new Promise((resolve) => setTimeout(resolve, 50));
    }
    return { channel, sent: messages.length };
  }
  if (step.wait) {
    await new Promise((resolve) => setTimeout(resolve, step.wait * 1000));
    return {};
  }
  throw new Error(`unknown step ${JSON.stringify(step)}`);
}

await new Promise((resolve) => client.on('serverInfo', resolve));
for (const [index, step] of steps.entries()) {
  result.steps.push(await run(step, index));
}
clearTimeout(timer);
finish(0);
