/* gcs web view: drawing on <canvas>, no library. ENU metres, equal scale; x east, y north.
   TopView.draw(canvas, layers) draws a scaled grid (metres; lat/lon when the scene has an
   origin, by a local flat-earth approximation), fences, obstacles (radius solid, r_s dashed),
   references, tracks, predicted horizons, separation circles and vehicles with headings. */
"use strict";

const COLORS = ["#4fc3f7", "#ffb74d", "#81c784", "#f06292", "#ba68c8", "#fff176", "#90a4ae"];

function niceStep(span, lines) {
  const raw = span / Math.max(lines, 1);
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

class Frame {
  /* world (m) -> canvas (px) with equal scale, fitted to bounds plus a margin */
  constructor(canvas, bounds) {
    this.w = canvas.width; this.h = canvas.height;
    let [x0, y0, x1, y1] = bounds;
    if (!(x1 > x0)) { x0 -= 1; x1 += 1; }
    if (!(y1 > y0)) { y0 -= 1; y1 += 1; }
    const pad = 0.06 * Math.max(x1 - x0, y1 - y0);
    x0 -= pad; x1 += pad; y0 -= pad; y1 += pad;
    this.s = Math.min(this.w / (x1 - x0), this.h / (y1 - y0));
    this.cx = (x0 + x1) / 2; this.cy = (y0 + y1) / 2;
  }
  px(x, y) { return [this.w / 2 + (x - this.cx) * this.s, this.h / 2 - (y - this.cy) * this.s]; }
  world(px, py) { return [this.cx + (px - this.w / 2) / this.s, this.cy - (py - this.h / 2) / this.s]; }
}

function extend(b, x, y) {
  if (x == null || y == null || !isFinite(x) || !isFinite(y)) return;
  b[0] = Math.min(b[0], x); b[1] = Math.min(b[1], y);
  b[2] = Math.max(b[2], x); b[3] = Math.max(b[3], y);
}

function sceneBounds(scenes, extra) {
  const b = [Infinity, Infinity, -Infinity, -Infinity];
  for (const sc of scenes) {
    for (const p of sc.reference || []) extend(b, p[0], p[1]);
    for (const o of sc.obstacles || []) {
      extend(b, o.center[0] - o.r_s, o.center[1] - o.r_s);
      extend(b, o.center[0] + o.r_s, o.center[1] + o.r_s);
    }
    for (const f of sc.fences || []) {
      if (f.kind === "box") continue; // the safety box is drawn, not fitted (often +-20 m)
      if (f.polygon) for (const p of f.polygon) extend(b, p[0], p[1]);
      if (f.center) { extend(b, f.center[0] - f.radius, f.center[1] - f.radius);
                      extend(b, f.center[0] + f.radius, f.center[1] + f.radius); }
    }
    extend(b, sc.home[0], sc.home[1]);
  }
  for (const p of extra || []) extend(b, p[0], p[1]);
  if (!isFinite(b[0])) return [-5, -5, 5, 5];
  return b;
}

function grid(ctx, fr, origin) {
  const [wx0, wy1] = fr.world(0, 0), [wx1, wy0] = fr.world(fr.w, fr.h);
  const step = niceStep(Math.max(wx1 - wx0, wy1 - wy0), 10);
  ctx.strokeStyle = "#222a33"; ctx.fillStyle = "#6b7785"; ctx.lineWidth = 1;
  ctx.font = "10px sans-serif";
  const R = 6371000.0, rad = Math.PI / 180;
  for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) {
    const [px] = fr.px(x, 0);
    ctx.beginPath(); ctx.moveTo(px, 0); ctx.lineTo(px, fr.h); ctx.stroke();
    let label = `${+x.toFixed(3)} m`;
    if (origin) label += ` ${(origin.lon + x / (R * Math.cos(origin.lat * rad)) / rad).toFixed(6)}°`;
    ctx.fillText(label, px + 2, fr.h - 4);
  }
  for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) {
    const [, py] = fr.px(0, y);
    ctx.beginPath(); ctx.moveTo(0, py); ctx.lineTo(fr.w, py); ctx.stroke();
    let label = `${+y.toFixed(3)} m`;
    if (origin) label += ` ${(origin.lat + y / R / rad).toFixed(6)}°`;
    ctx.fillText(label, 2, py - 2);
  }
  ctx.fillText(`grid ${step} m · x east, y north`, fr.w - 150, 12);
}

function polyline(ctx, fr, pts, color, width, dash) {
  if (!pts || pts.length < 2) return;
  ctx.strokeStyle = color; ctx.lineWidth = width || 1; ctx.setLineDash(dash || []);
  ctx.beginPath();
  let first = true;
  for (const p of pts) {
    if (p == null || p[0] == null) continue;
    const [x, y] = fr.px(p[0], p[1]);
    if (first) { ctx.moveTo(x, y); first = false; } else ctx.lineTo(x, y);
  }
  ctx.stroke(); ctx.setLineDash([]);
}

function circle(ctx, fr, c, r, stroke, fill, dash) {
  const [x, y] = fr.px(c[0], c[1]);
  ctx.beginPath(); ctx.arc(x, y, Math.max(r * fr.s, 1), 0, 2 * Math.PI);
  ctx.setLineDash(dash || []);
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 1.5; ctx.stroke(); }
  ctx.setLineDash([]);
}

function drawScene(ctx, fr, sc) {
  for (const f of sc.fences || []) {
    const color = f.kind === "exclusion" ? "#e57373" : (f.kind === "box" ? "#56606b" : "#66bb6a");
    const dash = f.kind === "box" ? [6, 4] : [];
    if (f.polygon) polyline(ctx, fr, [...f.polygon, f.polygon[0]], color, 1.5, dash);
    else circle(ctx, fr, f.center, f.radius, color, null, dash);
  }
  for (const o of sc.obstacles || []) {
    circle(ctx, fr, o.center, o.r_s, "#c0504d", null, [5, 4]);
    circle(ctx, fr, o.center, o.radius, "#c0504d", "rgba(192,80,77,0.45)");
  }
  polyline(ctx, fr, sc.reference, "#5c7cfa", 1.2, [4, 3]);
}

function drawVehicle(ctx, fr, p, yaw, color, name) {
  const [x, y] = fr.px(p[0], p[1]);
  const a = -(yaw || 0), L = 12;
  ctx.fillStyle = color; ctx.strokeStyle = "#000"; ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(x + L * Math.cos(a), y + L * Math.sin(a));
  ctx.lineTo(x + 0.6 * L * Math.cos(a + 2.5), y + 0.6 * L * Math.sin(a + 2.5));
  ctx.lineTo(x + 0.6 * L * Math.cos(a - 2.5), y + 0.6 * L * Math.sin(a - 2.5));
  ctx.closePath(); ctx.fill(); ctx.stroke();
  ctx.fillStyle = "#dde3ea"; ctx.font = "11px sans-serif";
  ctx.fillText(name, x + 10, y - 10);
}

/* layers: {scenes:[scene], vehicles:[{name, color, track:[[x,y]], pos, yaw, horizon, ref,
   sep_r}], origin} */
function drawTop(canvas, layers) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const extra = [];
  for (const v of layers.vehicles) { if (v.pos) extra.push(v.pos); }
  const fr = new Frame(canvas, sceneBounds(layers.scenes, extra));
  grid(ctx, fr, layers.origin);
  for (const sc of layers.scenes) drawScene(ctx, fr, sc);
  for (const v of layers.vehicles) {
    polyline(ctx, fr, v.track, v.color, 1.6);
    if (v.horizon) polyline(ctx, fr, v.horizon, "#ffa726", 2);
    if (v.ref) circle(ctx, fr, v.ref, 0.05, "#5c7cfa", "#5c7cfa");
    if (v.pos && v.sep_r) circle(ctx, fr, v.pos, v.sep_r, "#b388ff", null, [2, 3]);
    if (v.pos) drawVehicle(ctx, fr, v.pos, v.yaw, v.color, v.name);
  }
  return fr;
}

/* series: [{color, points:[[t, y]], dash}] */
function drawPlot(canvas, title, unit, series) {
  const ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  ctx.clearRect(0, 0, w, h);
  let t0 = Infinity, t1 = -Infinity, y0 = 0, y1 = 0.1;
  for (const s of series) for (const p of s.points) {
    if (p[1] == null) continue;
    t0 = Math.min(t0, p[0]); t1 = Math.max(t1, p[0]);
    y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]);
  }
  ctx.fillStyle = "#8a96a3"; ctx.font = "11px sans-serif";
  ctx.fillText(`${title} (${unit}) over vehicle time (s)`, 40, 12);
  if (!isFinite(t0)) return;
  if (t1 <= t0) t1 = t0 + 1;
  y1 += 0.05 * (y1 - y0);
  const L = 36, B = 16, T = 18;
  const X = t => L + (t - t0) / (t1 - t0) * (w - L - 6);
  const Y = y => h - B - (y - y0) / (y1 - y0) * (h - B - T);
  ctx.strokeStyle = "#222a33";
  const ys = niceStep(y1 - y0, 4);
  for (let y = Math.ceil(y0 / ys) * ys; y <= y1; y += ys) {
    ctx.beginPath(); ctx.moveTo(L, Y(y)); ctx.lineTo(w, Y(y)); ctx.stroke();
    ctx.fillText(+y.toFixed(2), 2, Y(y) + 4);
  }
  const ts = niceStep(t1 - t0, 5);
  for (let t = Math.ceil(t0 / ts) * ts; t <= t1; t += ts) ctx.fillText(+t.toFixed(1), X(t) - 6, h - 3);
  for (const s of series) {
    ctx.strokeStyle = s.color; ctx.lineWidth = 1.4; ctx.setLineDash(s.dash || []);
    ctx.beginPath();
    let pen = false;
    for (const p of s.points) {
      if (p[1] == null) { pen = false; continue; }
      if (pen) ctx.lineTo(X(p[0]), Y(p[1])); else { ctx.moveTo(X(p[0]), Y(p[1])); pen = true; }
    }
    ctx.stroke(); ctx.setLineDash([]);
  }
}

window.GcsDraw = { COLORS, drawTop, drawPlot };
