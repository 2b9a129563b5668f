// The view's picture: what the shipped layout shows, drawn from the view's own channels with
// @foxglove/ws-protocol's client in a browser (tools/view_picture.py bundles this with esbuild,
// opens it in headless Chromium and saves docs/view.png). Left: the top view of the 3D panel
// (map, each robot's model placed by /tf, its odom and ground-truth tracks, reference path,
// scans); right: the layout's plots (v, omega, tracking error, wheel speeds).
import { FoxgloveClient } from '@foxglove/ws-protocol';
import { parse } from '@foxglove/rosmsg';
import { MessageReader } from '@foxglove/rosmsg2-serialization';

const params = new URLSearchParams(location.search);
const url = params.get('url');
const seconds = Number(params.get('seconds') || '20');
const readers = new Map();   // channel id -> {topic, reader}
const topics = new Map();    // subscription id -> channel
const latest = new Map();    // topic -> last message
const series = { v: [], vt: [], w: [], wt: [], ex: [], ey: [], ez: [], wl: [], wr: [] };
const poses = new Map();     // child frame -> {x, y, yaw}
let t0 = null;
let count = 0;

const ws = new WebSocket(url, ['foxglove.sdk.v1']);
const client = new FoxgloveClient({ ws });
client.on('advertise', (channels) => {
  for (const ch of channels) {
    if (ch.encoding !== 'cdr' || ch.schemaEncoding !== 'ros2msg') continue;
    readers.set(ch.id, { topic: ch.topic, reader: new MessageReader(parse(ch.schema, { ros2: true })) });
    topics.set(client.subscribe(ch.id), ch);
  }
});
const secs = (st) => st.sec + st.nanosec * 1e-9;
const yaw = (q) => Math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z));
client.on('message', ({ subscriptionId, data }) => {
  const ch = topics.get(subscriptionId);
  const r = readers.get(ch.id);
  const msg = r.reader.readMessage(data);
  latest.set(ch.topic, msg);
  count++;
  const name = ch.topic.split('/').pop();
  if (name === 'tf' || name === 'tf_static') {
    for (const t of msg.transforms) {
      poses.set(t.child_frame_id, { parent: t.header.frame_id, x: t.transform.translation.x,
        y: t.transform.translation.y, yaw: yaw(t.transform.rotation) });
    }
  }
  const stamp = msg.header ? secs(msg.header.stamp) : null;
  if (stamp !== null && t0 === null && (name === 'odom')) t0 = stamp;
  if (t0 === null || stamp === null) return;
  const t = stamp - t0;
  if (ch.topic === '/odom') { series.v.push([t, msg.twist.twist.linear.x]); series.w.push([t, msg.twist.twist.angular.z]); }
  if (ch.topic === '/ground_truth') { series.vt.push([t, msg.twist.twist.linear.x]); series.wt.push([t, msg.twist.twist.angular.z]); }
  if (ch.topic === '/tracking_error') { series.ex.push([t, msg.vector.x]); series.ey.push([t, msg.vector.y]); series.ez.push([t, msg.vector.z]); }
  if (ch.topic === '/joint_states') { series.wl.push([t, msg.velocity[0]]); series.wr.push([t, msg.velocity[1]]); }
});

const canvas = document.getElementById('c');
const ctx = canvas.getContext('2d');
const W = canvas.width, H = canvas.height;
const SPLIT = 760;

function world(view) {
  const s = view.scale;
  return (x, y) => [view.cx + x * s, view.cy - y * s];
}

function drawScene() {
  ctx.fillStyle = '#15181d'; ctx.fillRect(0, 0, SPLIT, H);
  const view = { cx: SPLIT / 2, cy: H / 2 + 10, scale: 170 };
  const P = world(view);
  ctx.strokeStyle = '#2a3a55'; ctx.lineWidth = 1;
  for (let g = -5; g <= 5; g++) {
    let [a, b] = P(g * 0.5, -2.5), [c, d] = P(g * 0.5, 2.5);
    ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.stroke();
    [a, b] = P(-2.5, g * 0.5); [c, d] = P(2.5, g * 0.5);
    ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.stroke();
  }
  const map = latest.get('/map');
  if (map) {
    const info = map.info;
    for (let j = 0; j < info.height; j++) for (let i = 0; i < info.width; i++) {
      const v = map.data[j * info.width + i];
      if (v <= 50) continue;
      const [x, y] = P(info.origin.position.x + i * info.resolution, info.origin.position.y + (j + 1) * info.resolution);
      ctx.fillStyle = '#8899aa'; ctx.fillRect(x, y, info.resolution * view.scale + 0.5, info.resolution * view.scale + 0.5);
    }
  }
  const line = (topic, color, width) => {
    const path = latest.get(topic);
    if (!path || !path.poses.length) return;
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.beginPath();
    path.poses.forEach((p, k) => { const [x, y] = P(p.pose.position.x, p.pose.position.y); k ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
  };
  line('/reference_path', '#9b59b6', 2);
  line('/ground_truth_path', '#2ecc71', 3);
  line('/odom_path', '#f5a623', 2);
  const base = poses.get('base_link');
  const scan = latest.get('/scan');
  if (base && scan) {
    ctx.fillStyle = '#e74c3c';
    scan.ranges.forEach((r, k) => {
      if (!(r > scan.range_min && r < scan.range_max)) return;
      const a = base.yaw + scan.angle_min + k * scan.angle_increment;
      const [x, y] = P(base.x + r * Math.cos(a), base.y + r * Math.sin(a));
      ctx.fillRect(x - 1.5, y - 1.5, 3, 3);
    });
  }
  if (base) {  // the model: chassis box and two wheels, from the URDF's sizes
    const urdf = latest.get('/robot_description');
    let L = 0.4, Wd = 0.24, r = 0.05, sep = 0.3;
    if (urdf) {
      const doc = new DOMParser().parseFromString(urdf.data, 'application/xml');
      const box = doc.querySelector('link box'); if (box) [L, Wd] = box.getAttribute('size').split(' ').map(Number);
      const cyl = doc.querySelector('link cylinder'); if (cyl) r = Number(cyl.getAttribute('radius'));
      const j = doc.querySelector('joint[type=continuous] origin'); if (j) sep = 2 * Math.abs(Number(j.getAttribute('xyz').split(' ')[1]));
    }
    const rect = (cx, cy, l, w, fill) => {
      const c = Math.cos(base.yaw), s = Math.sin(base.yaw);
      ctx.fillStyle = fill; ctx.strokeStyle = '#000'; ctx.lineWidth = 1; ctx.beginPath();
      [[-l / 2, -w / 2], [l / 2, -w / 2], [l / 2, w / 2], [-l / 2, w / 2]].forEach(([u, v], k) => {
        const [x, y] = P(base.x + c * (cx + u) - s * (cy + v), base.y + s * (cx + u) + c * (cy + v));
        k ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
      });
      ctx.closePath(); ctx.fill(); ctx.stroke();
    };
    rect(0, 0, L, Wd, '#3373bf');
    rect(0, sep / 2, 2 * r, 0.04, '#222');
    rect(0, -sep / 2, 2 * r, 0.04, '#222');
  }
  ctx.fillStyle = '#dde'; ctx.font = '16px sans-serif';
  ctx.fillText('3D panel, from above (frame odom)', 14, 24);
  const legend = [['reference_path', '#9b59b6'], ['ground_truth_path', '#2ecc71'], ['odom_path', '#f5a623'], ['scan', '#e74c3c'], ['robot model (robot_description + /tf)', '#3373bf']];
  legend.forEach(([n, c], k) => { ctx.fillStyle = c; ctx.fillRect(14, H - 24 - 20 * k, 14, 4); ctx.fillStyle = '#dde'; ctx.font = '13px sans-serif'; ctx.fillText(n, 34, H - 19 - 20 * k); });
}

function plot(x, y, w, h, title, lines) {
  ctx.fillStyle = '#1b1f26'; ctx.fillRect(x, y, w, h);
  ctx.fillStyle = '#dde'; ctx.font = '14px sans-serif'; ctx.fillText(title, x + 10, y + 18);
  const all = lines.flatMap((l) => l.data);
  if (!all.length) return;
  const tmin = Math.min(...all.map((p) => p[0])), tmax = Math.max(...all.map((p) => p[0]));
  let vmin = Math.min(...all.map((p) => p[1])), vmax = Math.max(...all.map((p) => p[1]));
  if (vmax - vmin < 1e-6) { vmin -= 1; vmax += 1; }
  const pad = 0.08 * (vmax - vmin); vmin -= pad; vmax += pad;
  const X = (t) => x + 50 + (t - tmin) / Math.max(tmax - tmin, 1e-9) * (w - 60);
  const Y = (v) => y + h - 20 - (v - vmin) / (vmax - vmin) * (h - 45);
  ctx.strokeStyle = '#444'; ctx.beginPath(); ctx.moveTo(X(tmin), Y(0)); ctx.lineTo(X(tmax), Y(0)); ctx.stroke();
  ctx.fillStyle = '#99a'; ctx.font = '11px sans-serif';
  ctx.fillText(vmax.toFixed(2), x + 4, Y(vmax) + 4); ctx.fillText(vmin.toFixed(2), x + 4, Y(vmin));
  ctx.fillText(`${tmin.toFixed(0)} s`, X(tmin), y + h - 5); ctx.fillText(`${tmax.toFixed(0)} s`, X(tmax) - 24, y + h - 5);
  lines.forEach((l, k) => {
    ctx.strokeStyle = l.color; ctx.lineWidth = 1.5; ctx.beginPath();
    l.data.forEach(([t, v], i) => (i ? ctx.lineTo(X(t), Y(v)) : ctx.moveTo(X(t), Y(v))));
    ctx.stroke();
    ctx.fillStyle = l.color; ctx.fillText(l.label, x + w - 110, y + 18 + 14 * k);
  });
}

function draw() {
  drawScene();
  const x = SPLIT + 8, w = W - SPLIT - 16, h = (H - 40) / 4;
  plot(x, 8, w, h, 'v (m/s)', [{ data: series.v, color: '#f5a623', label: 'odom' }, { data: series.vt, color: '#2ecc71', label: 'ground truth' }]);
  plot(x, 16 + h, w, h, 'omega (rad/s)', [{ data: series.w, color: '#f5a623', label: 'odom' }, { data: series.wt, color: '#2ecc71', label: 'ground truth' }]);
  plot(x, 24 + 2 * h, w, h, 'tracking error (m, rad)', [{ data: series.ex, color: '#3498db', label: 'along-track' }, { data: series.ey, color: '#e67e22', label: 'cross-track' }, { data: series.ez, color: '#e84393', label: 'heading' }]);
  plot(x, 32 + 3 * h, w, h, 'wheel speeds (rad/s)', [{ data: series.wl, color: '#1abc9c', label: 'left' }, { data: series.wr, color: '#c0392b', label: 'right' }]);
}

const started = performance.now();
const timer = setInterval(() => {
  draw();
  const t = series.v.length ? series.v[series.v.length - 1][0] : 0;
  if (t >= seconds || performance.now() - started > 1000 * (seconds + 120)) {
    clearInterval(timer);
    draw();
    window.viewDone = { messages: count, topics: [...latest.keys()].sort(), seconds: t };
  }
}, 250);
