// The ground-station page of `delfly view`: a Foxglove WebSocket client (@foxglove/ws-protocol)
// that draws the camera with the view's ImageAnnotations, plots the front estimate against the
// ground truth and the learner's running correlation, and lists near collisions and the
// controller mode. Counters are kept in `window.delflyView` (the browser test reads them).
import { FoxgloveClient } from '@foxglove/ws-protocol';

import { SUBPROTOCOLS, makeDecoder, stampSeconds } from './decode.js';

const WINDOW_S = 90; // seconds of history in the plots
const state = {
  frames: 0,
  annotations: 0,
  estimates: [],
  truth: [],
  correlation: [],
  nearCollisions: 0,
  mode: null,
  events: 0,
  connected: false,
};
window.delflyView = state;

const $ = (id) => document.getElementById(id);
const camera = $('camera');
const cameraContext = camera.getContext('2d');
const frameCanvas = document.createElement('canvas');
let lastAnnotations = null;

function drawImage(image) {
  if (image.encoding !== 'rgb8' && image.encoding !== 'bgr8') return;
  const { width, height, step, data } = image;
  frameCanvas.width = width;
  frameCanvas.height = height;
  const context = frameCanvas.getContext('2d');
  const pixels = context.createImageData(width, height);
  const bgr = image.encoding === 'bgr8';
  for (let y = 0; y < height; y += 1) {
    for (let x = 0; x < width; x += 1) {
      const i = y * step + x * 3;
      const o = (y * width + x) * 4;
      pixels.data[o] = data[bgr ? i + 2 : i];
      pixels.data[o + 1] = data[i + 1];
      pixels.data[o + 2] = data[bgr ? i : i + 2];
      pixels.data[o + 3] = 255;
    }
  }
  context.putImageData(pixels, 0, 0);
  cameraContext.imageSmoothingEnabled = false;
  cameraContext.drawImage(frameCanvas, 0, 0, camera.width, camera.height);
  drawAnnotations(camera.width / width, camera.height / height);
  state.frames += 1;
  $('frames').textContent = state.frames;
}

const css = (c) => `rgba(${c.r * 255}, ${c.g * 255}, ${c.b * 255}, ${c.a})`;

function drawAnnotations(sx, sy) {
  if (!lastAnnotations) return;
  const ctx = cameraContext;
  for (const shape of lastAnnotations.points) {
    ctx.strokeStyle = css(shape.outlineColor);
    ctx.lineWidth = shape.thickness * Math.min(sx, sy) * 0.6;
    const pts = shape.points.map((p) => [p.x * sx, p.y * sy]);
    ctx.beginPath();
    if (shape.type === 'LINE_LIST') {
      for (let i = 0; i + 1 < pts.length; i += 2) {
        ctx.moveTo(...pts[i]);
        ctx.lineTo(...pts[i + 1]);
      }
    } else {
      pts.forEach((p, i) => (i ? ctx.lineTo(...p) : ctx.moveTo(...p)));
      if (shape.type === 'LINE_LOOP') ctx.closePath();
    }
    ctx.stroke();
  }
  for (const text of lastAnnotations.texts) {
    const size = text.fontSize * sy * 0.5; // a readable size on the enlarged image
    ctx.font = `${size}px system-ui, sans-serif`;
    const width = ctx.measureText(text.text).width;
    const x = text.position.x * sx;
    const y = text.position.y * sy;
    ctx.fillStyle = css(text.backgroundColor);
    ctx.fillRect(x - 2, y - size, width + 4, size * 1.25);
    ctx.fillStyle = css(text.textColor);
    ctx.fillText(text.text, x, y);
  }
}

function trim(series, now) {
  while (series.length && series[0][0] < now - WINDOW_S) series.shift();
}

function plot(canvas, lines, yRange) {
  const ctx = canvas.getContext('2d');
  const { width, height } = canvas;
  const pad = { left: 44, right: 10, top: 10, bottom: 24 };
  ctx.clearRect(0, 0, width, height);
  const all = lines.flatMap((l) => l.points);
  if (!all.length) return;
  const t1 = Math.max(...all.map((p) => p[0]));
  const t0 = Math.min(t1 - 5, Math.max(t1 - WINDOW_S, Math.min(...all.map((p) => p[0]))));
  const finite = all.map((p) => p[1]).filter(Number.isFinite);
  const [y0, y1] = yRange ?? [0, Math.max(1, ...finite) * 1.1];
  const X = (t) => pad.left + ((t - t0) / (t1 - t0)) * (width - pad.left - pad.right);
  const Y = (v) => height - pad.bottom - ((v - y0) / (y1 - y0)) * (height - pad.top - pad.bottom);
  ctx.strokeStyle = '#333a42';
  ctx.fillStyle = '#8a94a0';
  ctx.font = '11px system-ui, sans-serif';
  for (let k = 0; k <= 4; k += 1) {
    const v = y0 + ((y1 - y0) * k) / 4;
    ctx.beginPath();
    ctx.moveTo(pad.left, Y(v));
    ctx.lineTo(width - pad.right, Y(v));
    ctx.stroke();
    ctx.fillText(v.toFixed(1), 4, Y(v) + 4);
  }
  ctx.fillText(`t = ${t1.toFixed(0)} s`, width - 80, height - 6);
  lines.forEach((line, index) => {
    ctx.strokeStyle = line.colour;
    ctx.lineWidth = 1.6;
    ctx.beginPath();
    let pen = false;
    for (const [t, v] of line.points) {
      if (!Number.isFinite(v)) {
        pen = false;
        continue;
      }
      const y = Y(Math.min(Math.max(v, y0), y1));
      if (pen) ctx.lineTo(X(t), y);
      else ctx.moveTo(X(t), y);
      pen = true;
    }
    ctx.stroke();
    ctx.fillStyle = line.colour;
    ctx.fillText(line.label, pad.left + 8 + index * 150, pad.top + 12);
  });
}

function redraw() {
  plot($('distance-plot'), [
    { label: 'front estimate (filtered)', colour: '#1aa6ff', points: state.estimates },
    { label: 'ground truth', colour: '#f0f0f0', points: state.truth },
  ]);
  plot($('correlation-plot'), [{ label: 'r', colour: '#6fdc8c', points: state.correlation }], [
    -1, 1,
  ]);
  requestAnimationFrame(redraw);
}

function addEvent(text, warn) {
  const item = document.createElement('li');
  item.textContent = text;
  if (warn) item.className = 'warn';
  const list = $('events');
  list.prepend(item);
  while (list.children.length > 50) list.lastChild.remove();
  state.events += 1;
}

const handlers = {
  'camera/image_raw': drawImage,
  'camera/annotations': (m) => {
    lastAnnotations = m;
    state.annotations += 1;
  },
  'distance/estimates': (m) => {
    const t = stampSeconds(m.header.stamp);
    for (const e of m.estimates) {
      if (e.region === 'front') state.estimates.push([t, e.distance_filtered]);
      if (e.region === 'front' || e.region === 'left') {
        const v = e.distance_filtered;
        $(e.region).textContent = Number.isFinite(v) ? `${v.toFixed(2)} m` : 'no samples';
      }
    }
    $('samples').textContent = m.training_samples;
    trim(state.estimates, t);
  },
  'ground_truth/range': (m) => {
    const t = stampSeconds(m.header.stamp);
    state.truth.push([t, m.range]);
    trim(state.truth, t);
  },
  'learner/status': (m) => {
    const t = stampSeconds(m.header.stamp);
    state.correlation.push([t, m.correlation]);
    trim(state.correlation, t);
  },
  near_collision: () => {
    state.nearCollisions += 1;
    $('near-count').textContent = state.nearCollisions;
  },
  'view/events': (m) => addEvent(`${stampSeconds(m.timestamp).toFixed(1)} s  ${m.message}`, m.level === 'WARNING'),
  diagnostics: (m) => {
    for (const status of m.status) {
      const mode = status.values.find((kv) => kv.key === 'mode');
      if (status.name.includes('avoidance') && mode) {
        state.mode = mode.value;
        $('mode').textContent = mode.value;
      }
    }
  },
};

function handlerFor(topic) {
  const name = Object.keys(handlers).find((key) => topic === `/${key}` || topic.endsWith(`/${key}`));
  return name ? handlers[name] : null;
}

function connect(url) {
  const client = new FoxgloveClient({
    ws: new WebSocket(url, SUBPROTOCOLS),
  });
  const subscriptions = new Map();
  const status = $('connection');
  client.on('open', () => {
    state.connected = true;
    status.textContent = `live: ${url}`;
    status.className = 'live';
  });
  client.on('close', () => {
    state.connected = false;
    status.textContent = 'disconnected, retrying…';
    status.className = 'down';
    setTimeout(() => connect(url), 2000);
  });
  client.on('advertise', (channels) => {
    for (const channel of channels) {
      const handler = handlerFor(channel.topic);
      if (!handler) continue;
      try {
        subscriptions.set(client.subscribe(channel.id), {
          decode: makeDecoder(channel),
          handler,
          topic: channel.topic,
        });
      } catch (error) {
        addEvent(`${channel.topic}: ${error.message}`, true);
      }
    }
  });
  client.on('message', ({ subscriptionId, data }) => {
    const subscription = subscriptions.get(subscriptionId);
    if (!subscription) return;
    try {
      subscription.handler(subscription.decode(data));
    } catch (error) {
      // a message that does not decode is counted and shown once per topic; the page goes on
      state.rejected = (state.rejected ?? 0) + 1;
      if (!subscription.failed) addEvent(`${subscription.topic}: ${error.message}`, true);
      subscription.failed = true;
    }
  });
}

async function start() {
  const params = new URLSearchParams(location.search);
  let url = params.get('ws');
  if (!url) {
    const config = await (await fetch('config.json')).json();
    url = `ws://${location.host.replace(/:\d+$/, '')}:${config.port}/`;
  }
  // A view with a token (docs/trust.md) is opened as http://HOST:8080/?token=...: the page
  // hands it on; the page server never gives it out.
  const token = params.get('token');
  if (token && !url.includes('token=')) {
    url += `${url.includes('?') ? '&' : '?'}token=${encodeURIComponent(token)}`;
  }
  connect(url);
  requestAnimationFrame(redraw);
}

start();
