/* gcs web view: drawing on <canvas>, no library. ENU metres, equal scale; x east, y north.
   drawTop(canvas, layers) draws map tiles (optional: a geographic scene and a tile URL the
   user gave), a scaled grid (metres; also lat/lon when the scene has an origin, by the
   station's own projection, Geo below), fences, obstacles (radius solid, r_s dashed),
   references, tracks, predicted horizons, separation circles and vehicles with headings. */
"use strict";

const COLORS = ["#4fc3f7", "#ffb74d", "#81c784", "#f06292", "#ba68c8", "#fff176", "#90a4ae"];

/* The station's local plane about a geographic origin: PX4's azimuthal-equidistant map
   projection on a sphere of 6,371,000 m (controller/geodetic.py, the same formulas), so a
   grid label or a map tile lands where the station and the vehicle put that place.
   project(origin, lat, lon) -> [east m, north m]; reproject(origin, east, north) -> [lat, lon]
   (degrees). */
const Geo = {
  R: 6371000.0,
  rad: Math.PI / 180,
  project(o, lat, lon) {
    const r = Geo.rad, la = lat * r, la0 = o.lat * r, dlo = (lon - o.lon) * r;
    const arg = Math.max(-1, Math.min(1, Math.sin(la0) * Math.sin(la) +
                                          Math.cos(la0) * Math.cos(la) * Math.cos(dlo)));
    const c = Math.acos(arg), k = c > 0 ? c / Math.sin(c) : 1;
    const north = k * (Math.cos(la0) * Math.sin(la) - Math.sin(la0) * Math.cos(la) * Math.cos(dlo)) * Geo.R;
    const east = k * Math.cos(la) * Math.sin(dlo) * Geo.R;
    return [east, north];
  },
  reproject(o, east, north) {
    const r = Geo.rad, la0 = o.lat * r, x = north / Geo.R, y = east / Geo.R, c = Math.hypot(x, y);
    if (!(c > 0)) return [o.lat, o.lon];
    const sc = Math.sin(c), cc = Math.cos(c);
    const lat = Math.asin(Math.max(-1, Math.min(1, cc * Math.sin(la0) + x * (sc / c) * Math.cos(la0))));
    let lon = o.lon * r + Math.atan2(y * sc, c * Math.cos(la0) * cc - x * Math.sin(la0) * sc);
    lon = ((lon + Math.PI) % (2 * Math.PI) + 2 * Math.PI) % (2 * Math.PI) - Math.PI;
    return [lat / r, lon / r];
  },
};

/* Slippy-map tiles (Web Mercator, 256 px) from a URL template with {z}, {x}, {y}: the zoom
   whose tile pixel is nearest the canvas's pixel, at most MAX_TILES tiles a drawing (zoomed
   out until they fit), each image fetched once by the browser (no referrer: the page's URL
   carries its token) and kept in a bounded cache; onload asks for a redraw. */
const TILE_PX = 256, MAX_ZOOM = 19, MAX_TILES = 48, TILE_CACHE = 256, WEB_MERCATOR_R = 6378137.0;
const tileCache = new Map();
function tileImage(url, onload) {
  let img = tileCache.get(url);
  if (img) return img;
  img = new Image();
  img.referrerPolicy = "no-referrer";
  img.onload = () => { if (onload) onload(); };
  img.src = url;
  tileCache.set(url, img);
  if (tileCache.size > TILE_CACHE) tileCache.delete(tileCache.keys().next().value);
  return img;
}
const lon2tile = (lon, z) => (lon + 180) / 360 * 2 ** z;
const lat2tile = (lat, z) => {
  const la = lat * Math.PI / 180;
  return (1 - Math.log(Math.tan(la) + 1 / Math.cos(la)) / Math.PI) / 2 * 2 ** z;
};
const tile2lon = (x, z) => x / 2 ** z * 360 - 180;
const tile2lat = (y, z) => Math.atan(Math.sinh(Math.PI * (1 - 2 * y / 2 ** z))) * 180 / Math.PI;

/* draws the tiles under the frame; returns {zoom, tiles: [{url, z, x, y, rect: [x0, y0, x1, y1]
   canvas px]}} (what was drawn or is loading) */
function drawTiles(ctx, fr, origin, template, onload) {
  const corners = [[0, 0], [fr.w, 0], [0, fr.h], [fr.w, fr.h]].map(([px, py]) => {
    const [e, n] = fr.world(px, py); return Geo.reproject(origin, e, n);
  });
  const lats = corners.map((c) => c[0]), lons = corners.map((c) => c[1]);
  const lat0 = Math.max(-85, Math.min(...lats)), lat1 = Math.min(85, Math.max(...lats));
  const lon0 = Math.min(...lons), lon1 = Math.max(...lons);
  const mppTile0 = 2 * Math.PI * WEB_MERCATOR_R * Math.cos(origin.lat * Math.PI / 180) / TILE_PX;
  let z = Math.max(0, Math.min(MAX_ZOOM, Math.round(Math.log2(mppTile0 * fr.s))));
  let xs, ys;
  for (;; z--) {
    const n = 2 ** z, clamp = (v) => Math.max(0, Math.min(n - 1, Math.floor(v)));
    xs = [clamp(lon2tile(lon0, z)), clamp(lon2tile(lon1, z))];
    ys = [clamp(lat2tile(lat1, z)), clamp(lat2tile(lat0, z))];
    if ((xs[1] - xs[0] + 1) * (ys[1] - ys[0] + 1) <= MAX_TILES || z === 0) break;
  }
  const out = [];
  for (let x = xs[0]; x <= xs[1]; x++) {
    for (let y = ys[0]; y <= ys[1]; y++) {
      const url = template.replaceAll("{z}", z).replaceAll("{x}", x).replaceAll("{y}", y);
      const [e0, n0] = Geo.project(origin, tile2lat(y, z), tile2lon(x, z));
      const [e1, n1] = Geo.project(origin, tile2lat(y + 1, z), tile2lon(x + 1, z));
      const [px0, py0] = fr.px(e0, n0), [px1, py1] = fr.px(e1, n1);
      const img = tileImage(url, onload);
      if (img.complete && img.naturalWidth > 0) ctx.drawImage(img, px0, py0, px1 - px0, py1 - py0);
      out.push({ url, z, x, y, rect: [px0, py0, px1, py1] });
    }
  }
  ctx.fillStyle = "rgba(11,13,16,0.45)"; // dim the map: the flight's lines stay readable
  ctx.fillRect(0, 0, fr.w, fr.h);
  let host = template;
  try { host = new URL(template.replaceAll(/[{}]/g, "")).host; } catch (e) { /* as given */ }
  ctx.fillStyle = "#8a96a3"; ctx.font = "10px sans-serif";
  ctx.fillText(`map tiles: ${host}`, fr.w - 8 - ctx.measureText(`map tiles: ${host}`).width, fr.h - 16);
  return { zoom: z, tiles: out };
}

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
  const labels = { x: [], y: [], step };
  for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) {
    const [px] = fr.px(x, 0);
    ctx.beginPath(); ctx.moveTo(px, 0); ctx.lineTo(px, fr.h); ctx.stroke();
    let label = `${+x.toFixed(3)} m`;
    if (origin) label += ` ${Geo.reproject(origin, x, 0)[1].toFixed(6)}°`;  // lon on y = 0
    ctx.fillText(label, px + 2, fr.h - 4);
    labels.x.push(label);
  }
  for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) {
    const [, py] = fr.px(0, y);
    ctx.beginPath(); ctx.moveTo(0, py); ctx.lineTo(fr.w, py); ctx.stroke();
    let label = `${+y.toFixed(3)} m`;
    if (origin) label += ` ${Geo.reproject(origin, 0, y)[0].toFixed(6)}°`;  // lat on x = 0
    ctx.fillText(label, 2, py - 2);
    labels.y.push(label);
  }
  ctx.fillText(`grid ${step} m · x east, y north`, fr.w - 150, 12);
  return labels;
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
   sep_r}], origin, tiles (URL template or null), onTile (called when a tile has loaded)}.
   Returns {frame, labels (the grid's), map ({zoom, tiles} drawn; null without tiles or
   without an origin)}. */
function drawTop(canvas, layers) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const extra = [];
  for (const v of layers.vehicles) { if (v.pos) extra.push(v.pos); }
  const fr = new Frame(canvas, sceneBounds(layers.scenes, extra));
  let map = null;
  if (layers.tiles && layers.origin) map = drawTiles(ctx, fr, layers.origin, layers.tiles, layers.onTile);
  const labels = grid(ctx, fr, layers.origin);
  if (layers.tiles && !layers.origin) {
    ctx.fillStyle = "#8a96a3"; ctx.font = "10px sans-serif";
    ctx.fillText("map tiles: the mission has no geographic origin", 8, 12);
  }
  for (const sc of layers.scenes) drawScene(ctx, fr, sc);
  for (const v of layers.vehicles) {
    polyline(ctx, fr, v.track, v.color, 1.6);
    if (v.horizon) polyline(ctx, fr, v.horizon, "#ffa726", 2);
    if (v.ref) circle(ctx, fr, v.ref, 0.05, "#5c7cfa", "#5c7cfa");
    if (v.pos && v.sep_r) circle(ctx, fr, v.pos, v.sep_r, "#b388ff", null, [2, 3]);
    if (v.pos) drawVehicle(ctx, fr, v.pos, v.yaw, v.color, v.name);
  }
  return { frame: fr, labels, map };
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

window.GcsDraw = { COLORS, Geo, drawTop, drawPlot };
