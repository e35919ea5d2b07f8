/* gcs web view: the live view over /ws and the run browser over /api. Read-only: it only
   GETs and listens. window.gcs exposes the live state (for the browser tests). */
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
const withToken = (path) => TOKEN ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(TOKEN)}` : path;
const $ = (id) => document.getElementById(id);
const MAX_SAMPLES = 12000, MAX_EVENTS = 200;
/* redraw at most every RENDER_MS, each curve thinned to DRAW_POINTS: the page's own CPU stays
   small (it may share the station's cores) */
const RENDER_MS = 200, DRAW_POINTS = 1500;
function thin(a) {
  if (a.length <= DRAW_POINTS) return a;
  const k = Math.ceil(a.length / DRAW_POINTS), out = [];
  for (let i = 0; i < a.length; i += k) out.push(a[i]);
  if ((a.length - 1) % k) out.push(a[a.length - 1]);
  return out;
}

const live = { vehicles: {}, order: [], separation: null, separation_m: null, seq: 0,
               inits: 0, frames: 0, dirty: false };
/* the map-tile URL template the station was given (--web-tiles), or null: the grid only */
let TILES = null;
/* what the top views drew last (their frame, grid labels and tiles), for the browser tests */
const drawn = { top: null, replay: null };
window.gcs = { live, drawn, trackLen: (n) => (live.vehicles[n] ? live.vehicles[n].samples.length : 0),
               replay: () => replay };

function fmt(v, d = 2, unit = "") {
  if (v == null || (typeof v === "number" && !isFinite(v))) return "-";
  return (typeof v === "number" ? v.toFixed(d) : String(v)) + (unit ? " " + unit : "");
}
const fvec = (v, d = 2) => v ? v.map((x) => fmt(x, d)).join(" ") : "-";

function setConn(state, text) { const c = $("conn"); c.dataset.state = state; c.textContent = text; }

/* ---------------------------------------------------------------- live */
function applyInit(doc) {
  live.vehicles = {};
  for (const [name, v] of Object.entries(doc.vehicles)) {
    live.vehicles[name] = { scene: v.scene, samples: v.samples, events: v.events, state: v.state };
  }
  live.order = Object.keys(live.vehicles);
  live.separation = doc.separation; live.separation_m = doc.separation_m;
  live.seq = doc.seq; live.inits += 1;
  if (doc.title) $("title").textContent = doc.title;
}

function applyFrame(f) {
  for (const [name, st] of Object.entries(f.vehicles)) {
    let v = live.vehicles[name];
    if (!v) return false; // a vehicle we have no scene for: ask for the whole state
    v.state = st;
    for (const s of f.samples[name] || []) v.samples.push(s);
    if (v.samples.length > MAX_SAMPLES) v.samples.splice(0, v.samples.length - MAX_SAMPLES);
    for (const e of f.events[name] || []) v.events.push(e);
    if (v.events.length > MAX_EVENTS) v.events.splice(0, v.events.length - MAX_EVENTS);
  }
  live.separation = f.separation; live.seq = f.seq; live.frames += 1;
  return true;
}

let ws = null, retry = 500;
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(withToken(`${proto}://${location.host}/ws`));
  setConn("connecting", "connecting");
  ws.onopen = () => { retry = 500; setConn("live", "live"); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "init") applyInit(m);
    else if (m.type === "frame" && !applyFrame(m)) { ws.close(); return; }
    live.dirty = true;
  };
  ws.onclose = (ev) => {
    setConn(ev.code === 1008 ? "refused" : "closed", ev.code === 1008 ? "refused (token?)" : "closed; retrying");
    if (ev.code !== 1008) { setTimeout(connect, retry); retry = Math.min(retry * 2, 5000); }
  };
}

function vehicleTable(name, v, color) {
  const s = v.state || {};
  const rows = [
    ["link", s.link], ["mode", s.mode], ["armed", s.armed == null ? "-" : (s.armed ? "yes" : "no")],
    ["phase", s.phase], ["position", fvec(s.pos)], ["velocity", fvec(s.vel)],
    ["yaw", s.yaw == null ? "-" : fmt(s.yaw * 180 / Math.PI, 1, "°")],
    ["battery", s.battery_v == null ? "-" : `${fmt(s.battery_v, 2, "V")} ${s.battery_pct ?? "-"} %`],
    ["solve", `${fmt(s.solve_ms_median, 2)} / ${fmt(s.solve_ms_p99, 2)} ms`],
    ["fallbacks", s.fallbacks], ["|u|/u_max", fvec(s.u_ratio)], ["steps", s.steps],
    ["missed", s.missed_periods], ["error", fmt(s.err, 3, "m")], ["t", fmt(s.t, 2, "s")],
    ["result", s.result ? `${s.result}: ${s.reason}` : "-"],
  ];
  const key = { position: "pos", velocity: "vel", "|u|/u_max": "u_ratio", missed: "missed_periods", error: "err" };
  let html = `<div class="vehicle" style="--c:${color}" data-vehicle="${escapeHtml(name)}"><strong>${escapeHtml(name)}</strong>`;
  html += ` <span>${escapeHtml(v.scene.mission)}</span><table>`;
  for (const [k, val] of rows) {
    html += `<tr><td>${k}</td><td data-field="${key[k] || k}">${escapeHtml(val ?? "-")}</td></tr>`;
  }
  return html + "</table></div>";
}

function renderLive() {
  if (!live.dirty) return;
  live.dirty = false;
  const names = live.order;
  const layers = { scenes: [], vehicles: [], origin: null, tiles: TILES,
                   onTile: () => { live.dirty = true; } };
  let html = "";
  const alt = [], err = [], events = [];
  names.forEach((name, i) => {
    const v = live.vehicles[name], color = GcsDraw.COLORS[i % GcsDraw.COLORS.length];
    const s = v.state || {}, pts = thin(v.samples);
    layers.scenes.push(v.scene);
    layers.origin = layers.origin || v.scene.origin;
    layers.vehicles.push({ name, color, track: pts.map((p) => [p[1], p[2]]), pos: s.pos,
      yaw: s.yaw, horizon: s.horizon, ref: s.ref,
      sep_r: live.separation_m ? live.separation_m / 2 : null });
    html += vehicleTable(name, v, color);
    alt.push({ color, points: pts.map((p) => [p[0], p[3]]) });
    alt.push({ color: "#5c7cfa", dash: [4, 3], points: pts.map((p) => [p[0], p[4]]) });
    err.push({ color, points: pts.map((p) => [p[0], p[5]]) });
    for (const e of v.events) events.push([name, e]);
  });
  drawn.top = GcsDraw.drawTop($("top"), layers);
  GcsDraw.drawPlot($("alt"), "altitude", "m", alt);
  GcsDraw.drawPlot($("err"), "tracking error", "m", err);
  $("vehicles").innerHTML = html;
  const sep = live.separation;
  $("separation").textContent = sep ? "separation (min " + sep.min_separation_m + " m): " +
    Object.entries(sep.pairs).map(([k, d]) => `${k} ${fmt(d, 2)} m`).join(", ") : "";
  events.sort((a, b) => (a[1].t ?? 0) - (b[1].t ?? 0));
  $("events").innerHTML = events.slice(-20).reverse().map(([n, e]) =>
    `<li class="${e.severity}">${fmt(e.t, 2)} ${n}: ${e.kind}: ${escapeHtml(e.message)}</li>`).join("");
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
}

/* ---------------------------------------------------------------- runs */
async function getJson(path) {
  const r = await fetch(withToken(path));
  if (!r.ok) throw new Error(`${path}: ${r.status}`);
  return r.json();
}

async function loadRuns() {
  const runs = await getJson("api/runs");
  const body = $("run-list").querySelector("tbody");
  body.innerHTML = runs.map((r) => `<tr data-path="${escapeHtml(r.path)}"><td>${escapeHtml(r.path)}</td>
    <td>${escapeHtml(r.mission)}</td><td>${r.result ?? "-"}</td><td>${fmt(r.rmse_m, 3)}</td>
    <td>${r.missed_periods ?? "-"}</td></tr>`).join("");
  for (const tr of body.querySelectorAll("tr")) tr.onclick = () => openRun(tr.dataset.path);
}

const encPath = (p) => p.split("/").map(encodeURIComponent).join("/");
let replay = null;
async function openRun(path) {
  const info = await getJson(`api/run/${encPath(path)}`);
  $("run-name").textContent = path;
  const s = info.summary || {};
  $("run-summary").textContent = ["result", "reason", "rmse_m", "max_err_m", "fallbacks",
    "missed_periods", "steps"].filter((k) => k in s).map((k) => `${k}: ${s[k]}`).join(" · ");
  $("run-images").innerHTML = info.images.map((f) =>
    `<img alt="${escapeHtml(f)}" src="${withToken(`runs/${encPath(path)}/${encodeURIComponent(f)}`)}">`).join("");
  $("run-report").textContent = info.report_md || "(no report.md: `gcs report RUN_DIR` makes one)";
  $("replay-box").hidden = !info.has_tlog;
  replay = null;
  if (info.has_tlog) {
    replay = await getJson(`api/replay/${encPath(path)}`);
    replay.k = replay.t.length - 1;
    $("replay-t").value = 1000;
    drawReplay();
  }
}

function drawReplay() {
  if (!replay || !replay.t.length) return;
  const k = replay.k, p = replay.p[k];
  drawn.replay = GcsDraw.drawTop($("replay"), { scenes: replay.scene ? [replay.scene] : [],
    origin: replay.scene ? replay.scene.origin : null, tiles: TILES, onTile: drawReplay,
    vehicles: [{ name: "vehicle", color: GcsDraw.COLORS[0], track: replay.p.slice(0, k + 1), pos: p,
      yaw: replay.yaw[k] }] });
  $("replay-clock").textContent = `t = ${fmt(replay.t[k], 1)} s of ${fmt(replay.t[replay.t.length - 1], 1)} s, z ${fmt(p[2], 2)} m`;
}

let playing = null;
function setupReplay() {
  $("replay-t").oninput = (e) => {
    if (!replay) return;
    replay.k = Math.round(e.target.value / 1000 * (replay.t.length - 1)); drawReplay();
  };
  $("replay-play").onclick = () => {
    if (playing) { clearInterval(playing); playing = null; return; }
    if (!replay) return;
    if (replay.k >= replay.t.length - 1) replay.k = 0;
    const t0 = performance.now() / 1000 - replay.t[replay.k];
    playing = setInterval(() => {
      const t = performance.now() / 1000 - t0;
      while (replay.k < replay.t.length - 1 && replay.t[replay.k + 1] <= t) replay.k++;
      $("replay-t").value = Math.round(1000 * replay.k / Math.max(replay.t.length - 1, 1));
      drawReplay();
      if (replay.k >= replay.t.length - 1) { clearInterval(playing); playing = null; }
    }, 50);
  };
}

/* ---------------------------------------------------------------- tabs */
function show(tab) {
  for (const t of ["live", "runs"]) { $(t).hidden = t !== tab; $(`tab-${t}`).classList.toggle("on", t === tab); }
  if (tab === "runs") loadRuns().catch((e) => { $("run-name").textContent = String(e); });
}

async function main() {
  setupReplay();
  for (const b of document.querySelectorAll("nav button")) b.onclick = () => show(b.dataset.tab);
  let info;
  try { info = await getJson("api/info"); } catch (e) { setConn("refused", `refused: ${e.message}`); return; }
  $("tab-live").hidden = !info.live; $("tab-runs").hidden = !info.runs;
  TILES = info.tiles || null;
  if (info.live) { show("live"); connect(); setInterval(() => requestAnimationFrame(renderLive), RENDER_MS); }
  else show("runs");
}
main();
