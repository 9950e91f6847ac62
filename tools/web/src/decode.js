// Decoders made from the schemas a Foxglove WebSocket server advertises: ros2msg definitions
// for CDR data (the graph's own ROS topics) and protobuf FileDescriptorSets (Foxglove's
// schemas: ImageAnnotations, SceneUpdate, Log). Shared by the page and the test probe.
import { parse } from '@foxglove/rosmsg';
import { MessageReader } from '@foxglove/rosmsg2-serialization';
import protobuf from 'protobufjs';
import descriptor from 'protobufjs/ext/descriptor/index.js';

function base64Bytes(text) {
  if (typeof Buffer !== 'undefined') return new Uint8Array(Buffer.from(text, 'base64'));
  const binary = atob(text);
  const bytes = new Uint8Array(binary.length);
  for (let i = 0; i < binary.length; i += 1) bytes[i] = binary.charCodeAt(i);
  return bytes;
}

function asBytes(view) {
  return new Uint8Array(view.buffer, view.byteOffset, view.byteLength);
}

// A function from message bytes (DataView or Uint8Array) to a plain object, for one channel.
export function makeDecoder(channel) {
  if (channel.encoding === 'cdr' && channel.schemaEncoding === 'ros2msg') {
    const reader = new MessageReader(parse(channel.schema, { ros2: true }));
    return (data) => reader.readMessage(asBytes(data));
  }
  if (channel.encoding === 'protobuf') {
    const set = descriptor.FileDescriptorSet.decode(base64Bytes(channel.schema));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (data) =>
      type.toObject(type.decode(asBytes(data)), {
        longs: Number,
        enums: String,
        defaults: true,
      });
  }
  if (channel.encoding === 'json') {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(asBytes(data)));
  }
  throw new Error(`${channel.topic}: no decoder for ${channel.encoding}/${channel.schemaEncoding}`);
}

// Seconds of a ROS builtin_interfaces/Time or a protobuf Timestamp.
export function stampSeconds(stamp) {
  if (!stamp) return NaN;
  if ('sec' in stamp) return stamp.sec + stamp.nanosec * 1e-9;
  return Number(stamp.seconds) + Number(stamp.nanos) * 1e-9;
}

// WebSocket subprotocols the page offers: the view's gate answers either name of the protocol
// (foxglove.sdk.v1, foxglove-sdk's, and foxglove.websocket.v1, @foxglove/ws-protocol's and
// Lichtblick's); offering both also works with a bare foxglove-sdk server.
export const SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1'];
