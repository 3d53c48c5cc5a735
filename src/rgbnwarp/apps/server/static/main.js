// The editor page: input events -> the stroke model (model.js, image pixels,
// pure) -> rendering on the canvas. A stroke in progress is a draft drawn on top
// of the committed state; it is committed to the history on pointer-up, so undo
// and redo go one stroke at a time.
//
// Conventions: model points are image pixels [x, y] (x = column, y = row down,
// pixel centres at integers); view.js converts to and from the screen.

import { createGpuPreview } from "./gpu.js";
import * as M from "./model.js";
import { CLIENT, TOKEN, api, pngToBitmap, readFrame } from "./net.js";
import * as V from "./view.js";

const $ = (sel) => document.querySelector(sel);
const TOOLS = { r: "roi", l: "target", g: "edit", k: "skeleton", p: "split", i: "pin", h: "highlight", m: "midtone", e: "erase" };
const COLORS = {
  roi: "#ffd54a", target: "#39d0ff", source: "#ff9e40", skeleton: "#ff9e40", split: "#ffffff", pin: "#ff5cf0",
  highlight: "rgba(255,120,220,0.55)", midtone: "rgba(90,230,120,0.55)", inactive: "rgba(200,200,200,0.35)",
};

// -- editor state ------------------------------------------------------------------

const ed = {
  session: null,            // what the server has open: {width, height, name, ...}
  history: M.createHistory(M.emptyState()),
  tool: "roi",
  view: { scale: 1, tx: 0, ty: 0 },
  original: null,           // ImageBitmap of the shaded picture
  draft: null,              // state with the stroke in progress, or null
  gesture: null,            // {kind: draw|pan|edit|erase, ...}
  spaceDown: false,
  result: null,             // {id, kind: preview|full, sketchText, views: Map(name -> bitmap), report}
  shown: "result",          // the chosen view
  lighting: null,           // estimated lighting (dict from the server)
  lastNewLight: null,       // the last direction chosen in the widget (ticking the box again takes it)
  problems: [],             // the server's words for what is wrong with the sketch
  notes: [],                // what the server said about the last result (modes, warnings)
  inFlight: false, dirty: false,
  invalid: false,           // the server refused the current sketch: the canvas shows the original
  applied: false,           // the last result shown was Apply's and only the light changed since
  savedText: null,          // sketch text last saved (or opened): leaving with another asks first
  autosavedText: null,      // sketch text the server last acknowledged (reloading restores it)
  before: false,            // the before/after key is held: show the original
  fitted: true,             // the view is the fitted one (a window resize refits it)
  hover: null,              // pointer position (image pixels) when no gesture runs
  markers: [],              // [{n, point}] problem positions drawn on the canvas
  moveSeq: 0,               // pointer moves that change the sketch, counted
  moves: [],                // [{seq, t}] such moves not yet shown in a painted result
  latencies: [],            // ms from such a move to the first painted frame showing it (rgbnwarp.apps.server.latency)
  breakdown: [],            // for each such move, where those ms went (phases below; rgbnwarp.apps.server.latency)
  timings: [],              // the last preview round trips (ms, client-side) and server times
  maxUpload: 0,             // the server's upload limit (bytes)
  selected: null,           // the element Delete removes: {kind, step, index} (model.removeElement)
  tip: null,                // a word on what the last gesture did not do (a too short stroke)
  revision: 0,              // the server's revision of the work this page started from
  conflict: null,           // another tab changed the work: {revision, writer, session?}
  applyJob: null,           // the Apply running: {id, state, stage, fraction, seconds, cancelling}
  cancelGen: 0,             // bumped when a gesture is cancelled: its previews in flight are dropped
  downloadedText: null,     // sketch text last downloaded (a download is not a save)
  savedPath: null,          // the file Save last wrote
  layers: new Map(),        // input buffers shown by the views of warped ones before a warp: name -> bitmap
};
window.rgbnwarpEditor = ed;   // for the browser tests and for debugging from the console
// Add-on panels (static/normals.js) draw over the picture and may take the pointer through these.
const addons = { overlays: [], pointer: null, render, openSession };
window.rgbnwarpAddons = addons;

const state = () => ed.draft || ed.history.present;
const sketchText = (s = state()) => JSON.stringify(M.toSketch(s));

function commit(next) {
  ed.draft = null;
  if (next !== ed.history.present) {
    ed.history = M.commit(ed.history, next);
    changed();
  } else {
    render();
  }
}

function changed() {
  ed.applied = false;
  showLighting();  // the new light is part of the work: undo and redo move the widget's dot
  refreshPanels();
  render();
  schedulePreview();
  scheduleAutosave();
  refreshSaveState();
}

// -- autosave: the server keeps the page's work, so that reloading loses nothing ----------

let autosaveTimer = 0;
// The server keeps the page's work (autosave, reload) and gives its sketch to Python
// (rgbnwarp.apps.notebook.Editor.sketch); `seq` lets it ignore a change that arrives late. It grows
// across reloads too (a reloaded page's first change must not look older than the last page's).
let pushSeq = 0;
function autosaveBody() {
  pushSeq = Math.max(pushSeq + 1, Date.now() * 1000);
  return { seq: pushSeq, sketch: M.toSketch(ed.history.present), state: ed.history.present, saved_text: ed.savedText,
           base: ed.revision };
}
function scheduleAutosave() {
  if (!ed.session) return;
  clearTimeout(autosaveTimer);
  autosaveTimer = setTimeout(autosave, 250);
  keepHistory();
}
async function autosave() {
  autosaveTimer = 0;
  if (ed.conflict) { refreshSaveState(); return; }  // nothing is written over the other tab's work until the user chose
  const text = sketchText(ed.history.present);
  try {
    const res = await (await api("/api/sketch/current", { method: "PUT", json: autosaveBody() })).json();
    ed.revision = Math.max(ed.revision, res.revision);
    ed.autosavedText = text;
  } catch (err) {
    if (err.status === 409) otherTabChanged(err.detail);
    else { ed.problems = [`autosave: ${err.message}`]; showProblems(); }
  }
  keepHistory();
  refreshSaveState();
}

// The undo history survives reloading the page: kept in this tab's sessionStorage (packed: the
// states share their curves), read back by openSession when the work on the server is the same.
const historyKey = () => ed.session && `rgbnwarp.history:${TOKEN}:${ed.session.name}:${ed.session.width}x${ed.session.height}`;
function keepHistory() {
  const key = historyKey();
  if (!key) return;
  let h = ed.history;
  for (;;) {
    try { sessionStorage.setItem(key, JSON.stringify(M.packHistory(h))); return; } catch (_) { /* full: keep less */ }
    if (!h.past.length && !h.future.length) return;
    h = { ...h, past: h.past.slice(Math.ceil(h.past.length / 2)), future: h.future.slice(0, Math.floor(h.future.length / 2)) };
  }
}
function keptHistory() {
  const key = historyKey();
  try { const raw = key && sessionStorage.getItem(key); return raw ? M.unpackHistory(JSON.parse(raw)) : null; } catch (_) { return null; }
}

const unsaved = () => ed.session && ed.savedText !== null && sketchText(ed.history.present) !== ed.savedText;
function refreshSaveState() {
  const el = $("#save-state");
  if (!ed.session) { el.textContent = ""; return; }
  const text = sketchText(ed.history.present);
  const where = ed.session.autosave_path ? "autosaved" : "kept by the editor (uploads have no folder to autosave into)";
  let words;
  if (!unsaved()) {
    words = ed.savedPath ? `saved to ${ed.savedPath}`
      : (M.isEmpty(ed.history.present) ? "nothing drawn yet" : `saved in ${ed.session.sketch_path}`);
  }
  else if (ed.downloadedText === text) words = "downloaded, not saved by the editor";
  else words = ed.autosavedText === text ? `not saved (${where})` : "not saved";
  if (ed.conflict) words = "not saved: another tab changed the work";
  setText(el, words);
  el.title = ed.session.autosave_path ? `autosave: ${ed.session.autosave_path}` : "";
}
window.addEventListener("beforeunload", (e) => {
  if (!unsaved() || ed.downloadedText === sketchText(ed.history.present)) return;
  e.preventDefault();
  e.returnValue = "";  // Chromium shows its own words: leave the page with unsaved changes?
});
window.addEventListener("pagehide", () => {
  keepHistory();
  if (ed.session && autosaveTimer && !ed.conflict) { clearTimeout(autosaveTimer); api("/api/sketch/current", { method: "PUT", json: autosaveBody(), keepalive: true }).catch(() => {}); }
});

// -- two tabs on one editor: another tab's change is offered, never silently overwritten ---------

async function checkRevision() {
  if (!ed.session || ed.conflict || document.hidden) return;
  try {
    const r = await (await api("/api/sketch/revision")).json();
    if (r.revision > ed.revision && r.writer !== CLIENT) otherTabChanged(r);
  } catch (_) { /* the server is gone: the next call says so */ }
}
setInterval(checkRevision, 1500);
document.addEventListener("visibilitychange", checkRevision);
window.addEventListener("focus", checkRevision);

async function otherTabChanged(r) {
  if (ed.conflict) return;
  let info = null;
  try { info = await (await api("/api/session")).json(); } catch (_) { /* said below */ }
  if (ed.conflict || !info || info.revision <= ed.revision) return;
  const samePicture = info.open && ed.session && info.name === ed.session.name
    && info.width === ed.session.width && info.height === ed.session.height;
  const cur = info.current;
  if (samePicture && cur && cur.sketch && JSON.stringify(cur.sketch) === sketchText(ed.history.present)) {
    ed.revision = info.revision;  // the other tab holds what this one holds (it loaded this tab's version)
    return;
  }
  ed.conflict = { revision: info.revision, writer: r && r.writer, info, samePicture };
  $("#conflict-text").textContent = samePicture
    ? "Another tab (or window) changed this work. Load its version (Undo then goes back to this tab's), or keep this tab's and write it over the other's."
    : `Another tab opened ${info.open ? info.name : "nothing"}; this tab's work belongs to ${ed.session.name}. Load what the other tab opened, or keep this page as it is (nothing of it is written until you reload).`;
  $("#btn-conflict-keep").hidden = !samePicture;
  $("#conflict").hidden = false;
  refreshSaveState();
  refreshPanels();
}

$("#btn-conflict-load").addEventListener("click", async () => {
  const c = ed.conflict;
  if (!c) return;
  $("#conflict").hidden = true;
  ed.conflict = null;
  // the work as it is now: the other tab may have gone on since this one first heard of it
  let info = c.info;
  try { info = await (await api("/api/session")).json(); } catch (_) { /* the version first heard of */ }
  if (!c.samePicture) { await openSession(info); return; }
  const cur = info.current;
  const theirs = cur && cur.state && Array.isArray(cur.state.steps) ? M.normalizeState(cur.state)
    : (cur && cur.sketch ? M.fromSketch(cur.sketch) : M.emptyState());
  ed.revision = info.revision;
  if (cur && typeof cur.saved_text === "string") ed.savedText = cur.saved_text;
  ed.selected = null;
  commit(theirs);  // one step in this tab's history: Undo brings this tab's work back
  ed.notes = ["loaded the other tab's version; Undo goes back to this tab's"];
  showProblems();
});
$("#btn-conflict-keep").addEventListener("click", async () => {
  const c = ed.conflict;
  if (!c) return;
  $("#conflict").hidden = true;
  ed.conflict = null;
  ed.revision = c.revision;  // written over the other's, knowingly
  await autosave();
});

// -- rendering ---------------------------------------------------------------------

const canvas = $("#canvas");
const ctx = canvas.getContext("2d");
// The picture is drawn on a canvas of its own under #canvas (the curves, handles and markers),
// and only when it changes: scaling it onto the screen costs several times what the curves do,
// and a drag redraws the curves at every pointer move.
const picture = $("#picture");
const pctx = picture.getContext("2d");
let pictureKey = null;  // what the picture canvas shows (bitmap, view, exposure, size)
let frame = 0;

// The live preview at the displayed resolution, drawn on the GPU (static/gpu.js, a canvas of its
// own over #picture); null without WebGL2 or with ?preview=server in the URL, and the server's
// reduced preview is used instead.
const gpu = new URLSearchParams(location.search).get("preview") === "server" ? null
  : createGpuPreview(ed, picture, { render, onPlan: gpuPlan, onError: gpuError, again: () => schedulePreview() });
ed.gpu = gpu;
/** A plan of the GPU preview came: the page's state as a preview's answer sets it (runCompute). */
function gpuPlan(plan, seq, text) {
  const st = plan.step;
  const report = { mode: plan.mode, size: [plan.width, plan.height], server_ms: plan.server_ms,
                   samples: st ? `${st.n_values}, ${st.n_hermite}` : null, min_det: st ? st.min_det : null,
                   folded: st ? st.folded_nodes : null, warnings: plan.warnings };
  // (no views: the page's canvas shows the original under the GPU's, which draws what changed)
  ed.result = { id: null, kind: "gpu", scale: 1, sketchText: text, views: new Map(), report, seq };
  ed.lighting = plan.lighting_dict;
  ed.problems = [];
  ed.notes = [...plan.notes, ...plan.warnings];
  ed.invalid = false;
  ed.applied = false;
  showLighting();
  showReport(report, plan.times.answered - plan.times.start);
  showProblems();
}
function gpuError(err) {
  ed.problems = err.problems && err.problems.length ? err.problems : [err.message];
  ed.notes = [];
  ed.invalid = err.status === 422;
  if (ed.invalid) showReport(null, undefined, "the sketch has problems (see Problems): the original is shown");
  showProblems();
}

function render() {
  if (!frame) frame = requestAnimationFrame(draw);
}

function resizeCanvas() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = picture.width = Math.max(1, Math.round(canvas.clientWidth * dpr));
  canvas.height = picture.height = Math.max(1, Math.round(canvas.clientHeight * dpr));
  pictureKey = null;
  render();
}

// Views of the warped buffers show the input's own buffer while nothing is warped (after a
// normals estimate, "normals" shows the estimated normals at once).
const INPUT_LAYER = { warped_albedo: "albedo", warped_normals: "normals" };

/** Why the canvas shows the original (or an input buffer) instead of a result, or "". */
function originalReason() {
  if (ed.before) return "before (release \\ or B for after)";
  if (ed.shown === "original") return "";
  const what = inputLayer() ? `input ${inputLayer()}` : "original";
  if (!drawable(state())) return `${what}: nothing to warp yet`;
  if (ed.invalid) return `${what}: the sketch has problems (see Problems)`;
  if (!ed.result) return `${what}: computing…`;
  return "";
}

/** The input buffer the chosen view shows while there is no result ("albedo", "normals"), or null. */
function inputLayer() {
  const name = INPUT_LAYER[ed.shown];
  return name && ed.session && ed.session.has_normals ? name : null;
}

function layerBitmap(name) {
  if (!ed.layers.has(name)) {
    ed.layers.set(name, null);  // asked for once per picture
    const session = ed.session;
    api(`/api/image/${name}.png`).then((r) => r.blob()).then(createImageBitmap).then((b) => {
      if (ed.session === session) { ed.layers.set(name, b); render(); }
    }).catch((err) => { ed.problems = [err.message]; showProblems(); });
  }
  return ed.layers.get(name);
}

function backgroundBitmap() {
  if (ed.before || ed.shown === "original") return ed.original;
  if (!ed.result || originalReason()) {
    const layer = inputLayer();
    return (layer && layerBitmap(layer)) || ed.original;
  }
  return ed.result.views.get(ed.shown) || ed.original;
}

function draw() {
  frame = 0;
  const dpr = window.devicePixelRatio || 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!ed.session) {
    if (pictureKey !== null) { pctx.setTransform(1, 0, 0, 1, 0, 0); pctx.clearRect(0, 0, picture.width, picture.height); pictureKey = null; }
    ctx.fillStyle = "#a8acb3";
    ctx.font = `${14 * dpr}px system-ui`;
    ctx.fillText("Open pictures (O) or the demo scene to start.", 20 * dpr, 30 * dpr);
    return;
  }
  const { width: W, height: H } = ed.session;
  const v = ed.view;
  const bg = backgroundBitmap();
  // what the canvas shows (tests wait on it)
  ed.drawn = bg === ed.original ? "original" : ([...ed.layers].find(([, b]) => b === bg) || [])[0] ? `input ${[...ed.layers].find(([, b]) => b === bg)[0]}` : ed.shown;
  const ev = parseFloat($("#exposure").value) || 0;
  if (gpu && gpu.draw(!!ed.result && ed.result.kind === "gpu" && !originalReason() && ed.shown === "result", v,
                      Math.pow(2, ev / 2.2), sketchText(state()))) ed.drawn = "gpu";
  const key = [bg, v.scale, v.tx, v.ty, ev, W, H];
  if (!pictureKey || key.some((k, i) => k !== pictureKey[i])) {
    pictureKey = key;
    pctx.setTransform(1, 0, 0, 1, 0, 0);
    pctx.clearRect(0, 0, picture.width, picture.height);
    pctx.setTransform(dpr * v.scale, 0, 0, dpr * v.scale, dpr * v.tx, dpr * v.ty);
    // Show pixels as squares when zoomed in on a full-resolution picture; smooth a reduced preview.
    pctx.imageSmoothingEnabled = v.scale < 4 || (bg && bg.width < W);
    // display exposure: sRGB codes times 2^(ev/2.2) is about linear light times 2^ev
    pctx.filter = ev ? `brightness(${Math.pow(2, ev / 2.2).toFixed(4)})` : "none";
    if (bg) pctx.drawImage(bg, 0, 0, W, H);
    pctx.filter = "none";
    pctx.strokeStyle = "#555";
    pctx.lineWidth = 1 / v.scale;
    pctx.strokeRect(0, 0, W, H);
  }
  ctx.setTransform(dpr * v.scale, 0, 0, dpr * v.scale, dpr * v.tx, dpr * v.ty);
  ctx.imageSmoothingEnabled = v.scale < 4 || (bg && bg.width < W);
  for (const f of addons.overlays) f(ctx, dpr);  // over the picture, under the curves
  if (bg !== ed.original && !ed.drawn.startsWith("input") && ed.result && ed.moves.length && ed.moves[0].seq <= ed.result.seq) {
    // these moves are on screen once this frame is painted: timed at the next frame's start
    const shown = ed.moves.filter((m) => m.seq <= ed.result.seq);
    ed.moves = ed.moves.filter((m) => m.seq > ed.result.seq);
    const times = ed.result.times, drawn = performance.now();
    requestAnimationFrame(() => {
      const now = performance.now();
      for (const m of shown) {
        ed.latencies.push(now - m.t);
        if (times) ed.breakdown.push(phases(m, times, drawn, now));
      }
      if (ed.latencies.length > 1000) ed.latencies.splice(0, ed.latencies.length - 1000);
      if (ed.breakdown.length > 1000) ed.breakdown.splice(0, ed.breakdown.length - 1000);
    });
  }
  if (($("#show-curves").checked || ed.gesture) && !ed.before) drawCurves(state(), dpr);
  drawMarkers(dpr);
  const why = originalReason();
  let source = why;
  if (!why && ed.shown !== "original" && ed.result) {
    source = previewText(ed.result);
    if (ed.result.sketchText !== sketchText(ed.history.present)) source += " (out of date)";
  }
  // written only when they change: a write costs a style and layout pass every frame
  setText($("#view-source"), source);
  setText($("#zoom"), `${Math.round(100 * v.scale)} %`);
}

/**
 * Where the time from a pointer move to the painted frame showing it went (ms): `dispatch` (event
 * to its handler), `queue` (handler to this preview's request: the wait for the one in flight),
 * `request` (building and sending it until the answer's headers; `server` of it computed, using
 * `server_cpu` of the server's CPU),
 * `body` (the rest of the bytes), `decode` (the frame's JSON and bitmap), `handle` (the page's
 * state and panels), `to_draw` (until the frame that draws it), `paint` (drawing and painting it).
 */
function phases(m, t, drawn, painted) {
  return {
    total: painted - m.t, dispatch: m.h - m.t, queue: t.start - m.h, request: t.headers - t.start,
    server: t.server_ms, server_cpu: t.server_cpu_ms, up: t.up, server_wall: t.server_wall, down: t.down,
    body: t.body - t.headers, decode: t.decoded - t.body,
    handle: t.handled - t.decoded, to_draw: drawn - t.handled, paint: painted - drawn,
  };
}

function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

/** Numbered rings at the positions the problems name, e.g. "(113.1, 5.4)". */
function drawMarkers(dpr) {
  const v = ed.view;
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.font = "bold 11px system-ui";
  for (const m of ed.markers) {
    const [x, y] = V.imageToScreen(v, m.point[0], m.point[1]);
    ctx.lineWidth = 4; ctx.strokeStyle = "rgba(0,0,0,0.75)";
    ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.stroke();
    ctx.lineWidth = 2; ctx.strokeStyle = "#ff4d4d";
    ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.stroke();
    ctx.fillStyle = "#ff4d4d"; ctx.strokeStyle = "rgba(0,0,0,0.85)"; ctx.lineWidth = 3;
    ctx.strokeText(String(m.n), x + 11, y - 8); ctx.fillText(String(m.n), x + 11, y - 8);
  }
}

function previewText(r) {
  if (r.kind === "full") return "full resolution";
  if (r.kind === "gpu") return gpu && gpu.g.res < 1 ? "GPU preview, half resolution while dragging" : "GPU preview at the displayed resolution";
  return r.scale < 1 ? `preview at ${Math.round(100 * r.scale)} %` : "preview";
}

function path(points, closed) {
  ctx.beginPath();
  points.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])));
  if (closed) ctx.closePath();
}

/** Stroke the current path over a dark outline, so that curves show on any texture. */
function outlined(color, width, px, dash = null) {
  ctx.setLineDash([]);
  ctx.strokeStyle = "rgba(0,0,0,0.7)"; ctx.lineWidth = width + 2 * px; ctx.stroke();
  if (dash) ctx.setLineDash(dash);
  ctx.strokeStyle = color; ctx.lineWidth = width; ctx.stroke();
  ctx.setLineDash([]);
}

/** Arrowheads along an open curve: its direction (skeletons pair start to start). */
function arrows(points, color, px) {
  const len = M.strokeLength(points);
  if (len < 12 * px) return;
  const size = 9 * px;
  for (const f of [0.5, 1.0]) {
    let s = 0, i = 1;
    const at = f * len - (f === 1.0 ? 0 : 0);
    while (i < points.length - 1 && s + Math.hypot(points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1]) < at) {
      s += Math.hypot(points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1]); i++;
    }
    const a = points[i - 1], b = points[i];
    const seg = Math.hypot(b[0] - a[0], b[1] - a[1]) || 1;
    const t = Math.min(1, Math.max(0, (at - s) / seg));
    const tip = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
    const ux = (b[0] - a[0]) / seg, uy = (b[1] - a[1]) / seg;
    ctx.beginPath();
    ctx.moveTo(tip[0], tip[1]);
    ctx.lineTo(tip[0] - size * ux - 0.6 * size * uy, tip[1] - size * uy + 0.6 * size * ux);
    ctx.lineTo(tip[0] - size * ux + 0.6 * size * uy, tip[1] - size * uy - 0.6 * size * ux);
    ctx.closePath();
    ctx.fillStyle = color; ctx.strokeStyle = "rgba(0,0,0,0.7)"; ctx.lineWidth = 1.5 * px;
    ctx.stroke(); ctx.fill();
  }
}

const handleSpacing = () => 60 / ed.view.scale;  // handles about 60 screen px apart at any zoom

// The light brush is set in screen pixels, so that it feels the same at any zoom; the
// sketch file holds one radius in image pixels for all light strokes (light.brush_radius),
// which painting a stroke (or changing the setting) sets to the brush at the current zoom.
const brushScreen = () => Math.min(200, Math.max(0.5, parseFloat($("#brush").value) || 4));
const brushImage = () => Math.max(0.05, Math.round(100 * brushScreen() / ed.view.scale) / 100);

function drawCurves(s, dpr) {
  const v = ed.view;
  // Curves are drawn in image coordinates: shift by half a pixel so that the
  // point (x, y) lands on the centre of pixel [y, x] (see view.js).
  ctx.setTransform(dpr * v.scale, 0, 0, dpr * v.scale, dpr * (v.tx + 0.5 * v.scale), dpr * (v.ty + 0.5 * v.scale));
  ctx.lineJoin = ctx.lineCap = "round";
  const px = 1 / v.scale;
  for (const kind of ["highlight", "midtone"]) {
    ctx.strokeStyle = COLORS[kind];
    ctx.lineWidth = Math.max(2 * s.light.brush_radius, 2 * px);
    for (const st of s.light[kind]) { path(st, false); ctx.stroke(); if (st.length === 1) { ctx.fillStyle = COLORS[kind]; ctx.fillRect(st[0][0] - s.light.brush_radius, st[0][1] - s.light.brush_radius, 2 * s.light.brush_radius, 2 * s.light.brush_radius); } }
  }
  s.steps.forEach((st, k) => {
    const active = k === s.active;
    const color = (c) => (active ? c : COLORS.inactive);
    const lw = (active ? 2 : 1.5) * px;
    if (st.roi) { path(st.roi, true); outlined(color(COLORS.roi), lw, px); }
    for (const sk of st.skeletons) {
      path(sk.source, false); outlined(color(COLORS.source), lw, px, [5 * px, 4 * px]);
      path(sk.target, false); outlined(color(COLORS.skeleton), lw, px);
      if (active) { arrows(sk.source, COLORS.source, px); arrows(sk.target, COLORS.skeleton, px); }
    }
    if (st.pending_source) {
      path(st.pending_source, false); outlined(color(COLORS.source), lw, px, [5 * px, 4 * px]);
      if (active) arrows(st.pending_source, COLORS.source, px);
    }
    if (st.target) { path(st.target, st.target_closed); outlined(color(COLORS.target), (active ? 2.5 : 1.5) * px, px); }
    for (const q of st.split_points) {
      ctx.beginPath(); ctx.arc(q[0], q[1], 4 * px, 0, 2 * Math.PI);
      ctx.fillStyle = color(COLORS.split); ctx.strokeStyle = "rgba(0,0,0,0.8)"; ctx.lineWidth = 1.5 * px; ctx.fill(); ctx.stroke();
    }
    // pins: a filled disc where the point goes; a moved one also a ring where it comes from
    for (const q of st.pins || []) {
      const moved = Math.hypot(q.target[0] - q.source[0], q.target[1] - q.source[1]) > 1e-9;
      if (moved) {
        path([q.source, q.target], false); outlined(color(COLORS.pin), 1.5 * px, px, [3 * px, 3 * px]);
        ctx.beginPath(); ctx.arc(q.source[0], q.source[1], 4 * px, 0, 2 * Math.PI);
        ctx.lineWidth = 2 * px; ctx.strokeStyle = color(COLORS.pin); ctx.stroke();
      }
      ctx.beginPath(); ctx.arc(q.target[0], q.target[1], 5 * px, 0, 2 * Math.PI);
      ctx.fillStyle = color(COLORS.pin); ctx.strokeStyle = "rgba(0,0,0,0.85)"; ctx.lineWidth = 1.5 * px; ctx.fill(); ctx.stroke();
      ctx.beginPath(); ctx.arc(q.target[0], q.target[1], 1.5 * px, 0, 2 * Math.PI); ctx.fillStyle = "#000"; ctx.fill();
    }
  });
  drawSelected(s, px);
  if (ed.tool === "edit") {
    // handles of the active step: squares on L's and the skeletons' ends, discs along the curves
    const g = ed.gesture;
    for (const h of M.handles(s.steps[s.active], handleSpacing())) {
      const hot = g && g.kind === "handle" && Math.hypot(g.handle.point[0] - h.point[0], g.handle.point[1] - h.point[1]) < 1e-6;
      const r = (h.end ? 5 : 4) * px;
      ctx.beginPath();
      if (h.end) ctx.rect(h.point[0] - r, h.point[1] - r, 2 * r, 2 * r); else ctx.arc(h.point[0], h.point[1], r, 0, 2 * Math.PI);
      if (h.kind === "source") {
        // a source's handles are hollow, like its dashed line: the part of the picture a skeleton reads
        ctx.fillStyle = hot ? "#ffffff" : "rgba(0,0,0,0.55)"; ctx.strokeStyle = COLORS.source; ctx.lineWidth = 2 * px;
      } else {
        ctx.fillStyle = hot ? "#ffffff" : (h.kind === "roi" ? COLORS.roi : h.kind === "target" ? COLORS.target : COLORS.skeleton);
        ctx.strokeStyle = "rgba(0,0,0,0.85)"; ctx.lineWidth = 1.5 * px;
      }
      ctx.fill(); ctx.stroke();
    }
  }
  if (ed.hover && !ed.gesture && (ed.tool === "highlight" || ed.tool === "midtone")) {
    // the brush: the width the stroke will have, at any zoom
    ctx.beginPath(); ctx.arc(ed.hover[0], ed.hover[1], Math.max(brushImage(), px), 0, 2 * Math.PI);
    ctx.strokeStyle = "rgba(255,255,255,0.8)"; ctx.lineWidth = px; ctx.stroke();
  }
  const g = ed.gesture;
  if (g && g.kind === "draw" && g.points.length > 1) {
    ctx.strokeStyle = COLORS[g.tool] || "#fff"; ctx.lineWidth = 2 * px;
    if (g.tool === "highlight" || g.tool === "midtone") ctx.lineWidth = Math.max(2 * brushImage(), 2 * px);
    path(g.points, false); ctx.stroke();
  }
}

/** The selected element (Delete removes it): a white dashed outline over it. */
function drawSelected(s, px) {
  const e = ed.selected;
  if (!e || ed.before) return;
  const st = e.step >= 0 ? s.steps[e.step] : null;
  const curves = [];
  if (e.kind === "roi" && st && st.roi) curves.push([st.roi, true]);
  else if (e.kind === "target" && st && st.target) curves.push([st.target, st.target_closed]);
  else if ((e.kind === "skeleton" || e.kind === "source") && st && st.skeletons[e.index]) {
    curves.push([st.skeletons[e.index].source, false], [st.skeletons[e.index].target, false]);
  } else if ((e.kind === "highlight" || e.kind === "midtone") && s.light[e.kind][e.index]) curves.push([s.light[e.kind][e.index], false]);
  for (const [pts, closed] of curves) { path(pts, closed); outlined("#ffffff", 1.5 * px, px, [6 * px, 4 * px]); }
  const dot = (q) => { ctx.beginPath(); ctx.arc(q[0], q[1], 8 * px, 0, 2 * Math.PI); ctx.setLineDash([3 * px, 2 * px]); ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 1.5 * px; ctx.stroke(); ctx.setLineDash([]); };
  if (e.kind === "pin" && st && st.pins[e.index]) dot(st.pins[e.index].target);
  if (e.kind === "split" && st && st.split_points[e.index]) dot(st.split_points[e.index]);
}

// -- panels ------------------------------------------------------------------------

function refreshPanels() {
  const s = ed.history.present;
  const list = $("#steps");
  list.replaceChildren(...s.steps.map((st, k) => {
    const li = document.createElement("li");
    const parts = [];
    if (st.roi || st.target) {
      parts.push(st.roi ? "ROI" : "no ROI");
      parts.push(st.target ? (st.target_closed ? "closed L" : "L") : "no L");
    } else parts.push("empty: draw the ROI");
    if (st.skeletons.length) parts.push(`${st.skeletons.length} skeleton${st.skeletons.length > 1 ? "s" : ""}`);
    if (st.split_points.length) parts.push(`${st.split_points.length} split`);
    if (st.pins && st.pins.length) parts.push(`${st.pins.length} pin${st.pins.length > 1 ? "s" : ""}`);
    li.textContent = parts.join(", ");
    li.className = k === s.active ? "active" : "";
    li.addEventListener("click", () => commit(M.selectStep(ed.history.present, k)));
    return li;
  }));
  const fixed = $("#fixed"), f = s.steps[s.active].fixed;
  let custom = fixed.querySelector('option[value="contains"]');
  if (typeof f === "string") { if (custom) custom.remove(); fixed.value = f; }
  else {
    // {"contains": [x, y]}: the arc nearer that point stays fixed (set in the file).
    if (!custom) { custom = document.createElement("option"); custom.value = "contains"; fixed.append(custom); }
    custom.textContent = `near (${f.contains.map((v) => v.toFixed(0)).join(", ")})`;
    fixed.value = "contains";
  }
  const r = s.light.brush_radius;
  setText($("#brush-image"), `= ${+r.toFixed(2)} image px in the sketch`
    + (s.light.highlight.length + s.light.midtone.length ? " (one radius for all light strokes)" : ""));
  $("#btn-undo").disabled = !M.canUndo(ed.history);
  $("#btn-redo").disabled = !M.canRedo(ed.history);
  document.querySelectorAll("#tools button").forEach((b) => b.setAttribute("aria-pressed", String(b.dataset.tool === ed.tool)));
  // nothing open: nothing to apply, save or export (the Normals panel disables its Estimate)
  const none = !ed.session;
  const running = !!(ed.applyJob && ed.applyJob.state === "running");
  $("#btn-apply").disabled = none || running;
  $("#btn-apply").setAttribute("aria-busy", String(running));
  $("#btn-save").disabled = none || !!ed.conflict;
  $("#btn-save").title = ed.conflict ? "Another tab changed the work: load its version or keep this tab's first"
    : (ed.session && ed.session.sketch_path ? `Save the sketch to ${ed.session.sketch_path} (Ctrl+S)`
      : "No sketch file was named (rgbnwarp edit --sketch FILE): Save downloads the sketch (Ctrl+S)");
  $("#btn-save").textContent = ed.session && !ed.session.sketch_path ? "Download sketch" : "Save";
  $("#btn-download").disabled = none;
  $("#btn-download").hidden = !(ed.session && ed.session.sketch_path);
  for (const id of ["#btn-export", "#btn-export-all", "#btn-load", "#btn-fit", "#btn-add-step", "#btn-del-step"]) $(id).disabled = none;
  $("#relight-global").checked = !!s.new_light;
  $("#relight-global").disabled = none;
  $("#btn-light-reset").disabled = none || !s.new_light;
  showProblems();
  refreshSaveState();
}

/** A point of the element a problem names ("steps[0].target: the start of L ..."), or null. */
function namedPoint(text) {
  const m = /steps\[(\d+)\]\.(roi|target|skeletons\[(\d+)\]|split_points\[(\d+)\]|pins\[(\d+)\])/.exec(text);
  // the file's steps are the drawn ones (model.toSketch leaves empty steps out)
  const st = m && ed.history.present.steps.filter((s) => s.roi || s.target || s.skeletons.length || s.split_points.length
    || (s.pins && s.pins.length) || s.pending_source)[+m[1]];
  if (!st) return null;
  // "the end of L", "the source's end", "both ends": the end the words name, as drawn
  const named = /\b(start|end)s?\b/.exec(text);
  const ends = (pts) => (pts && pts.length ? (named && named[1] === "end" ? pts[pts.length - 1] : pts[0]) : null);
  if (m[2] === "roi") return st.roi ? st.roi[0] : null;
  if (m[2] === "target") return ends(st.target);
  if (m[3] !== undefined) { const sk = st.skeletons[+m[3]]; return sk ? ends(/source/.test(text) && !/target/.test(text) ? sk.source : sk.target) : null; }
  if (m[5] !== undefined) { const q = (st.pins || [])[+m[5]]; return q ? (/\bsource\b/.test(text) ? q.source : q.target) : null; }
  return st.split_points[+m[4]] || null;
}

const COORDS = /\((-?\d+(?:\.\d+)?),\s*(-?\d+(?:\.\d+)?)\)/g;

let shownProblems = null;  // the items the list shows (JSON)

function showProblems() {
  const warnings = ed.result && !ed.invalid && drawable(state()) ? (ed.result.report.warnings || []) : [];
  const items = [
    ...(ed.tip ? [{ t: ed.tip, cls: "hint" }] : []),
    ...ed.problems.map((t) => ({ t, cls: "error" })),
    ...warnings.map((t) => ({ t: `warning: ${t}`, cls: "warning" })),
    ...M.localHints(state()).map((t) => ({ t, cls: "hint" })),
    ...ed.notes.filter((t) => !warnings.includes(t)).map((t) => ({ t, cls: "muted" })),
  ];
  // Every position a problem names gets a numbered marker on the canvas.
  ed.markers = [];
  for (const it of items) {
    if (it.cls !== "error" && it.cls !== "warning") continue;
    const before = ed.markers.length;
    it.t = it.t.replace(COORDS, (all, x, y) => {
      const n = ed.markers.length + 1;
      ed.markers.push({ n, point: [parseFloat(x), parseFloat(y)] });
      return `${all} [${n}]`;
    });
    if (ed.markers.length === before) {
      // no position in the words: mark the element they name
      const p = namedPoint(it.t);
      if (p) { ed.markers.push({ n: before + 1, point: p }); it.t += ` [${before + 1}]`; }
    }
  }
  const ul = $("#problems");
  render();
  // every preview calls this: the list is rebuilt (a style and layout pass) only when it changes
  const key = JSON.stringify(items);
  if (key === shownProblems) return;
  shownProblems = key;
  if (items.length === 0) { const li = document.createElement("li"); li.className = "muted"; li.textContent = "none"; ul.replaceChildren(li); return; }
  ul.replaceChildren(...items.map(({ t, cls }) => { const li = document.createElement("li"); li.className = cls; li.textContent = t; return li; }));
}

function fmt(x, d = 3) { return typeof x === "number" ? x.toFixed(d) : String(x); }

let shownLighting = null;  // what the table and the widget show (JSON)

function showLighting() {
  const L = ed.lighting;
  // every preview brings the lighting back: redrawn (the widget pixel by pixel) only when it changes
  const chosen = state().new_light;
  const key = JSON.stringify([L, chosen]);
  if (key === shownLighting) return;
  shownLighting = key;
  const rows = [];
  if (L) {
    const d = chosen || L.direction;
    const [az, el] = V.azimuthElevation(d);
    rows.push(["ambient a", L.ambient.map((a) => fmt(a, 2)).join(" ")]);
    rows.push(["direction d", d.map((a) => fmt(a, 2)).join(" ")]);
    rows.push(["az / elev.", `${fmt(az, 1)}° / ${fmt(el, 1)}°`]);
    rows.push(["intensity i", fmt(L.intensity)]);
    // the light's colour (a factor on the direct light; absent or null: white)
    rows.push(["light colour", L.color ? L.color.map((c) => fmt(c, 2)).join(" ") : "white"]);
    rows.push(["specular k_s", fmt(L.specular)]);
    rows.push(["shininess α", fmt(L.shininess, 1)]);
  } else rows.push(["", "draw a highlight (H) and a midtone (M) stroke"]);
  $("#light-table tbody").replaceChildren(...rows.map(([k, val]) => {
    const tr = document.createElement("tr");
    const a = document.createElement("td"); a.textContent = k;
    const b = document.createElement("td"); b.textContent = val;
    if (!k) b.className = "wrap";
    tr.append(a, b); return tr;
  }));
  drawLightWidget();
}

function drawLightWidget() {
  const c = $("#light-widget"), g = c.getContext("2d"), r = c.width / 2 - 4, cx = c.width / 2, cy = c.height / 2;
  g.clearRect(0, 0, c.width, c.height);
  // A lit sphere as the widget's background shows where the light comes from, in its colour.
  const chosen = state().new_light;
  const d = chosen || (ed.lighting && ed.lighting.direction);
  const colour = ed.lighting && ed.lighting.color;
  const img = g.createImageData(c.width, c.height);
  for (let y = 0; y < c.height; y++) for (let x = 0; x < c.width; x++) {
    const u = (x - cx) / r, w = (y - cy) / r, rr = u * u + w * w, o = 4 * (y * c.width + x);
    if (rr > 1) continue;
    const n = [u, -w, Math.sqrt(1 - rr)];
    const lam = d ? Math.max(0, n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) : n[2];
    const [cr, cg, cb] = V.sphereShade(lam, colour);
    img.data[o] = cr; img.data[o + 1] = cg; img.data[o + 2] = cb; img.data[o + 3] = 255;
  }
  g.putImageData(img, 0, 0);
  const dot = (dir, color) => {
    const [u, v] = V.directionToDisc(dir);
    g.beginPath(); g.arc(cx + u * r, cy + v * r, 5, 0, 2 * Math.PI); g.fillStyle = color; g.fill();
    g.strokeStyle = "#000"; g.stroke();
  };
  if (ed.lighting) dot(ed.lighting.direction, "#ffd54a");
  if (chosen) dot(chosen, "#4aa3ff");
}

function showReport(report, roundTripMs, why) {
  if (!report) { $("#report").textContent = why || "nothing computed yet"; return; }
  const lines = [];
  const add = (k, v) => { if (v !== undefined && v !== null) lines.push(`${k}: ${v}`); };
  add("computed", ed.result ? previewText(ed.result) : "");
  add("mode", report.mode);
  add("depth", report.depth);
  add("size", report.size ? report.size.join(" × ") : undefined);
  add("samples (value, Hermite)", report.samples);
  add("min det(DW)", typeof report.min_det === "number" ? fmt(report.min_det) : report.min_det);
  add("folded pixels", report.folded);
  add("server", report.server_ms !== undefined ? `${fmt(report.server_ms, 1)} ms` : undefined);
  if (roundTripMs !== undefined) add("round trip", `${fmt(roundTripMs, 1)} ms`);
  if (report.stages) add("stages", Object.entries(report.stages).map(([k, v]) => `${k} ${fmt(1000 * v, 1)}`).join(", ") + " ms");
  for (const w of report.warnings || []) lines.push(`warning: ${w}`);
  $("#report").textContent = lines.join("\n");
}

// -- preview, apply ----------------------------------------------------------------

function requestBody(s) {
  const g = ed.gesture;
  if (g && g.kind === "draw" && g.tool === "target") s = M.completeTargetForPreview(s, 12 / ed.view.scale);
  // the new light travels in the sketch (new_light), as the saved file holds it
  const body = { sketch: M.toSketch(s), view: ed.shown === "original" ? "result" : ed.shown };
  body.depth = $("#depth").value;  // the depth model (previews and Apply alike)
  return body;
}

function drawable(s) {
  return s.steps.some((st) => st.roi && st.target) || (s.light.highlight.length && s.light.midtone.length);
}

function schedulePreview() {
  if (!ed.session) return;
  const s = state();
  if (!drawable(s)) {
    ed.problems = []; ed.invalid = false;
    showReport(null, undefined, "nothing to warp yet: the original is shown");
    showProblems(); render(); return;
  }
  if (!$("#live").checked) return;
  if (gpu && ed.shown === "result" && gpu.request(requestBody(s), ed.moveSeq, sketchText(s))) { gpuAsked = ++askSerial; return; }
  // one computation at a time: previews wait while a preview or Apply runs
  if (ed.inFlight || (ed.applyJob && ed.applyJob.state === "running")) { ed.dirty = true; return; }
  runCompute("preview", s);
}

/** The busy indicator: what the server is doing, shown when it takes a moment. */
function setBusy(text) {
  const busy = $("#busy");
  busy.textContent = text || "";
  busy.hidden = !text;
}

let computeSerial = 0;  // the newest request; an older one's ending leaves the busy state to it
let shownSerial = 0;    // the request whose answer is shown
// Requests to the server and to the GPU preview, in the order they were made: a server preview
// asked for before the GPU could draw (its buffers loading) may answer after the GPU's plan,
// and must not replace the GPU's newer picture (nothing would draw it again)
let askSerial = 0, gpuAsked = 0;

async function runCompute(kind, s) {
  const serial = ++computeSerial, asked = ++askSerial;
  const gen = ed.cancelGen;  // a cancelled gesture's previews are not shown when they come
  ed.inFlight = true; ed.dirty = false;
  const what = ed.session && ed.session.warming ? "loading the compiled kernels (first start only)…"
    : (kind === "full" ? "computing at full resolution…" : "computing the preview…");
  const busyTimer = kind === "full" ? 0 : setTimeout(() => setBusy(what), 200);
  if (kind === "full") setBusy(what);
  const t0 = performance.now();
  const times = kind === "preview" ? { start: t0 } : null;  // phases of this preview (see phases())
  const text = sketchText(s);
  const seq = ed.moveSeq;
  try {
    const body = requestBody(s);
    if (kind === "preview") body.image_format = "raw";  // RGBA bytes: no PNG to encode and decode
    if (times) times.sent = performance.now();
    const res = kind === "full" ? await applyJob(body) : await api("/api/preview", { method: "POST", json: body });
    if (kind === "full" && !res) return;  // cancelled: the canvas keeps what it showed
    if (times) times.headers = performance.now();
    if (kind === "preview") {
      if (rawPending) applyRawMove();  // a move that came meanwhile: in the next preview
      if (ed.dirty) {
        // the pen moved meanwhile: ask for the next preview as soon as this answer's headers are
        // in, so that the server computes it while this one's pixels arrive and are drawn
        ed.inFlight = false;
        schedulePreview();
      }
    }
    let data, bitmap;
    if (kind === "preview") ({ data, bitmap } = await readFrame(res, times));
    else { data = res; bitmap = await pngToBitmap(data.png); }
    const ms = performance.now() - t0;
    if (serial < shownSerial) return;  // a newer answer is on screen already (not seen: they come in order)
    if (gen !== ed.cancelGen) return;  // the gesture it showed was cancelled (Escape)
    if (kind === "preview" && gpuAsked > asked) return;  // the GPU previews a sketch asked for since
    // (Apply's answer is shown; a sketch changed meanwhile, which the GPU drew, is previewed again after it)
    if (kind === "full" && gpuAsked > asked && sketchText(ed.history.present) !== text) ed.dirty = true;
    shownSerial = serial;
    if (kind === "preview") {
      ed.timings.push({ round_trip_ms: ms, server_ms: data.report.server_ms, size: data.report.size });
      if (ed.timings.length > 100) ed.timings.shift();
    }
    if (times) {
      times.server_ms = data.report.server_ms;
      times.server_cpu_ms = data.report.server_cpu_ms;
      const clock = data.report.server_clock;  // [received, answered] (Unix ms, the server's clock)
      if (clock) {
        const at = (ms) => ms - performance.timeOrigin;
        times.up = at(clock[0]) - times.sent; times.server_wall = clock[1] - clock[0]; times.down = times.headers - at(clock[1]);
      }
    }
    ed.result = { id: data.result_id, kind, scale: data.scale, sketchText: text, views: new Map([[data.view, bitmap]]), report: data.report, seq, times };
    ed.lighting = data.lighting;
    ed.problems = data.problems || [];
    ed.notes = data.notes || [];
    ed.invalid = false;
    ed.applied = kind === "full";
    showLighting();
    showReport(data.report, ms);
    if (times) times.handled = performance.now();
  } catch (err) {
    if (kind === "preview" && (serial !== computeSerial || gpuAsked > asked)) return;  // stale: the newer request tells
    if (gen !== ed.cancelGen) return;  // the cancelled gesture's problems are not the sketch's
    ed.problems = err.problems && err.problems.length ? err.problems : [err.message];
    if (kind === "full") ed.problems = ed.problems.map((p) => `Apply: ${p}`);
    ed.notes = [];
    // a refused sketch: show the original, not the last (or a torn) result
    ed.invalid = err.status === 422;
    if (ed.invalid) showReport(null, undefined, "the sketch has problems (see Problems): the original is shown");
  } finally {
    clearTimeout(busyTimer);
    if (serial === computeSerial) {
      ed.inFlight = false;
      setBusy(ed.session && ed.session.warming ? "loading the compiled kernels (first start only)…" : "");
    }
    showProblems();
    render();
    if (serial === computeSerial && rawPending) applyRawMove();
    if (serial === computeSerial && ed.dirty) schedulePreview();
  }
}

async function apply() {
  if (!ed.session || (ed.applyJob && ed.applyJob.state === "running")) return;
  ed.applyJob = { state: "running", stage: "waiting for the preview", fraction: 0, seconds: 0 };  // disabled at once
  showApplyProgress();
  try {
    while (ed.inFlight) await new Promise((r) => setTimeout(r, 20));
    await runCompute("full", ed.history.present);
  } finally {
    // (a request refused before the job started leaves the placeholder running)
    if (ed.applyJob && ed.applyJob.state === "running") ed.applyJob = { ...ed.applyJob, state: "failed" };
    showApplyProgress();
  }
}

/**
 * Apply as a job on the server (POST /api/jobs/apply): its progress is polled and shown, the
 * Cancel button stops it. Resolves to Apply's answer, or null when it was cancelled; throws the
 * server's error (an ApiError, as a refused request would) when it failed.
 */
async function applyJob(body) {
  let job = await (await api("/api/jobs/apply", { method: "POST", json: body })).json();
  ed.applyJob = job;
  showApplyProgress();
  try {
    while (job.state === "running") {
      await new Promise((r) => setTimeout(r, 100));
      job = await (await api(`/api/jobs/${job.id}`)).json();
      if (ed.applyJob && ed.applyJob.cancelling && job.state === "running") job.cancelling = true;
      ed.applyJob = job;
      showApplyProgress();
    }
  } finally {
    if (ed.applyJob === job || (ed.applyJob && ed.applyJob.id === job.id)) ed.applyJob = { ...job, state: job.state === "running" ? "failed" : job.state };
    showApplyProgress();
  }
  if (job.state === "done") return job.answer;
  if (job.state === "cancelled") { ed.notes = ["Apply cancelled: the canvas shows what it showed before"]; showProblems(); return null; }
  const err = new Error(job.error || "Apply failed");
  err.problems = job.problems; err.status = job.status;
  throw err;
}

/** The progress bar and the Cancel button of a running Apply; the Apply button is disabled meanwhile. */
function showApplyProgress() {
  const job = ed.applyJob, running = !!(job && job.state === "running");
  $("#apply-progress").hidden = !running;
  $("#btn-cancel-apply").hidden = !running;
  $("#btn-cancel-apply").disabled = !running || !!job.cancelling;
  if (running) {
    $("#apply-bar").value = job.fraction || 0;
    setText($("#apply-stage"), job.cancelling ? "cancelling…" : `${job.stage} (${(job.seconds || 0).toFixed(1)} s)`);
    setBusy(job.cancelling ? "cancelling Apply…" : `Apply: ${Math.round(100 * (job.fraction || 0))} % — ${job.stage}`);
  }
  $("#btn-apply").disabled = !ed.session || running;
  $("#btn-apply").setAttribute("aria-busy", String(running));
}

async function cancelApply() {
  const job = ed.applyJob;
  if (!job || job.state !== "running" || !job.id) return;
  ed.applyJob = { ...job, cancelling: true };
  showApplyProgress();
  try { await api(`/api/jobs/${job.id}/cancel`, { method: "POST" }); } catch (err) { ed.problems = [err.message]; showProblems(); }
}

/** After a light change: at full resolution when the shown result was Apply's, else a preview. */
function lightChanged() {
  if (ed.applied) apply(); else schedulePreview();
}

async function showView(name) {
  ed.shown = name;
  if (ed.result && ed.result.kind === "gpu" && name !== "original" && name !== "result") { schedulePreview(); render(); return; }
  if (ed.result && name !== "original" && !ed.result.views.has(name)) {
    const r = ed.result;
    try {
      const res = await api(`/api/view/${r.id}/${name}.png`);
      r.views.set(name, await createImageBitmap(await res.blob()));
    } catch (err) {
      ed.problems = [err.message];
      showProblems();
    }
  }
  render();
}

// -- files -------------------------------------------------------------------------

function download(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

/**
 * Save: the server writes the sketch file it was started with (--sketch, or FOLDER/sketch.json)
 * and the page says where. Without one, the sketch is downloaded, and the page says that it is
 * downloaded, not saved. `download` true downloads in any case (a copy; not a save either).
 */
async function saveSketch(download_ = false) {
  if (!ed.session) return;
  if (ed.conflict && !download_) return;  // the other tab's change first (the banner asks)
  const text = sketchText(ed.history.present);
  try {
    if (download_ || !ed.session.sketch_path) {
      // the server's canonical text (validated), nothing written on its side
      const canonical = await (await api("/api/sketch/save", { method: "POST", json: { sketch: M.toSketch(ed.history.present), download: true } })).json();
      download(new Blob([canonical.text], { type: "application/json" }), canonical.filename || "sketch.json");
      ed.downloadedText = text;
      ed.problems = [];
      ed.notes = [`downloaded ${canonical.filename || "sketch.json"} to the browser's downloads; the editor saved no file`];
    } else {
      const res = await api("/api/sketch/save", { method: "POST", json: { sketch: M.toSketch(ed.history.present), base: ed.revision } });
      const data = await res.json();
      ed.problems = data.problems || [];
      ed.savedText = text;
      ed.savedPath = data.path;
      ed.notes = [`saved to ${data.path}`];
      // at once, not debounced: a reload right after Save must find the saved state on the server
      clearTimeout(autosaveTimer);
      ed.autosavedText = null;
      await autosave();
    }
  } catch (err) {
    if (err.status === 409) otherTabChanged(err.detail);
    ed.problems = err.problems && err.problems.length ? err.problems.map((p) => `Save: ${p}`) : [`Save: ${err.message}`];
  }
  refreshSaveState();
  showProblems();
}

async function loadSketchText(text) {
  try {
    const res = await api("/api/sketch/parse", { method: "POST", body: text, headers: { "Content-Type": "application/json" } });
    const data = await res.json();
    commit(M.fromSketch(data.sketch));
    ed.problems = data.problems || [];
  } catch (err) {
    ed.problems = err.problems && err.problems.length ? err.problems : [err.message];
  }
  showProblems();
}

async function ensureApplied() {
  if (!ed.result || ed.result.kind !== "full" || ed.result.sketchText !== sketchText(ed.history.present)) await apply();
  return ed.result && ed.result.kind === "full" && ed.result.sketchText === sketchText(ed.history.present);
}

async function exportPng(all) {
  if (!(await ensureApplied())) return;
  const r = ed.result;
  const exportable = ["result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam", "uncovered"];
  const name = all ? "all" : (exportable.includes(ed.shown) ? ed.shown : "result");
  try {
    const res = await api(`/api/export/${r.id}/${name}`);
    const cd = res.headers.get("Content-Disposition") || "";
    const m = /filename="([^"]+)"/.exec(cd);
    download(await res.blob(), m ? m[1] : `${name}.png`);
  } catch (err) {
    ed.problems = [err.message];
    showProblems();
  }
}

async function openSession(data) {
  const res = await api("/api/image/original.png");
  const original = await createImageBitmap(await res.blob());
  // Everything about the new picture changes at once (no await below this line).
  ed.session = data;
  ed.original = original;
  ed.layers = new Map();
  ed.result = null;
  ed.lighting = null;
  ed.lastNewLight = null;
  ed.notes = [];
  ed.selected = null;
  ed.tip = null;
  ed.conflict = null;
  $("#conflict").hidden = true;
  ed.savedPath = null;
  ed.downloadedText = null;
  ed.revision = data.revision || 0;
  ed.maxUpload = data.max_upload_bytes;
  $("#depth").value = data.depth === "scale" ? "scale" : "keep";  // the session's default (--depth)
  const fixed = $("#fixed");
  fixed.replaceChildren(...(data.fixed_choices || ["auto"]).map((c) => { const o = document.createElement("option"); o.value = o.textContent = String(c); return o; }));
  const opened = data.sketch ? M.fromSketch(data.sketch) : M.emptyState();
  ed.savedText = sketchText(opened);
  let start = opened;
  const cur = data.current;
  if (cur && (cur.state || cur.sketch)) {
    // the work this page (or another tab, or an earlier run) left: reloading loses nothing
    start = cur.state && Array.isArray(cur.state.steps) ? M.normalizeState(cur.state) : M.fromSketch(cur.sketch);
    if (typeof cur.saved_text === "string") ed.savedText = cur.saved_text;
    ed.autosavedText = sketchText(start);
  }
  // this tab's undo history, kept across a reload; when the work changed meanwhile (another tab,
  // an autosave restored), the work is one more step on top of it, so Undo still goes back
  const kept = keptHistory();
  if (kept && sketchText(kept.present) === sketchText(start)) ed.history = { ...kept, present: { ...kept.present, active: Math.min(kept.present.active, kept.present.steps.length - 1) } };
  else if (kept && !M.isEmpty(kept.present)) ed.history = M.commit(kept, start);
  else ed.history = M.createHistory(start);
  ed.view = V.fitView(data.width, data.height, canvas.clientWidth, canvas.clientHeight);
  if (start.light.highlight.length + start.light.midtone.length) {
    $("#brush").value = String(Math.min(200, Math.max(0.5, Math.round(2 * start.light.brush_radius * ed.view.scale) / 2)));
  }
  ed.fitted = true;
  document.title = `rgbnwarp — ${data.name}`;
  ed.problems = data.problems || [];
  ed.invalid = false;
  // said until the user has seen it (OK), not only until the first preview
  if (data.restored_from) showNotice(`Restored the unsaved work autosaved in ${data.restored_from} (newer than the sketch file); Save keeps it.`);
  else showNotice(null);
  showLighting();
  showReport(null);
  changed();
  if (data.warming) watchWarmUp();
}

/** A note that stays until the user dismisses it (OK; this tab then does not show it again); null hides it. */
function showNotice(text) {
  const seen = text && sessionStorage.getItem(`rgbnwarp.seen:${TOKEN}:${text}`);
  $("#notice-text").textContent = seen ? "" : (text || "");
  $("#notice").hidden = !text || !!seen;
}
$("#btn-notice-ok").addEventListener("click", () => {
  const text = $("#notice-text").textContent;
  try { sessionStorage.setItem(`rgbnwarp.seen:${TOKEN}:${text}`, "1"); } catch (_) { /* it shows again after a reload */ }
  showNotice(null);
  $("#canvas").focus();
});

/** While the server loads its compiled kernels, say so (a first preview waits for it). */
async function watchWarmUp() {
  setBusy("loading the compiled kernels (first start only)…");
  while (ed.session && ed.session.warming) {
    await new Promise((r) => setTimeout(r, 500));
    try { ed.session.warming = (await (await api("/api/session")).json()).warming; } catch (_) { break; }
  }
  if (!ed.inFlight) setBusy("");
}

async function refreshSession() {
  const res = await api("/api/session");
  const data = await res.json();
  ed.maxUpload = data.max_upload_bytes;
  if (data.open) await openSession(data);
  else { refreshPanels(); render(); $("#open-dialog").showModal(); if (data.warming) watchWarmUp(); }
}

function guessSlot(name) {
  const n = name.toLowerCase();
  if (n.includes("albedo")) return "albedo";
  if (n.includes("normal")) return "normals";
  if (n.includes("mask")) return "mask";
  return "shaded";
}

async function uploadAndOpen(files, options) {
  const err = $("#open-error");
  err.textContent = "";
  const big = Object.entries(files).find(([, f]) => ed.maxUpload && f.size > ed.maxUpload);
  if (big) {
    // The server refuses it too (413); saying so here saves sending it.
    err.textContent = `${big[0]} picture ${big[1].name} is larger than the editor's upload limit of `
      + `${Math.round(ed.maxUpload / 1048576)} MiB; start it with a larger --max-upload-mb`;
    if (!$("#open-dialog").open) $("#open-dialog").showModal();
    return;
  }
  try {
    await api("/api/upload/reset", { method: "POST" });
    for (const [slot, file] of Object.entries(files)) {
      await api(`/api/upload/${slot}?filename=${encodeURIComponent(file.name)}`, { method: "PUT", body: file });
    }
    const res = await api("/api/open/upload", { method: "POST", json: options });
    $("#open-dialog").close();
    await openSession(await res.json());
  } catch (e) {
    err.textContent = e.message;
    if (!$("#open-dialog").open) $("#open-dialog").showModal();
  }
}

// -- input -------------------------------------------------------------------------

function setTool(t) {
  ed.tool = t;
  refreshPanels();
}

function eventPoint(e) {
  const r = canvas.getBoundingClientRect();
  return [e.clientX - r.left, e.clientY - r.top];
}

const SHORT_STROKE = 24;  // screen px: a shorter ROI or L stroke never replaces the curve (it reshapes it, or is ignored)
const GRAB = 10;          // screen px: how near a curve or pin the pointer must be to take it

/** The element a drawn stroke made (what Delete removes right after drawing it). */
function drawnElement(tool, s) {
  const k = s.active, st = s.steps[k];
  if (tool === "roi" || tool === "target") return { kind: tool, step: k, index: 0 };
  if (tool === "skeleton") return st.pending_source ? { kind: "pending_source", step: k, index: 0 } : { kind: "skeleton", step: k, index: st.skeletons.length - 1 };
  if (tool === "split") return { kind: "split", step: k, index: st.split_points.length - 1 };
  if (tool === "highlight" || tool === "midtone") return { kind: tool, step: -1, index: s.light[tool].length - 1 };
  return null;
}

/** The fall-off reach of a drag along a curve: a quarter of it (at least GRAB screen px). */
function dragRadius(step, grab) {
  const c = M.curveOf(step, grab);
  return Math.max(GRAB / ed.view.scale, 0.25 * (M.strokeLength(c.points) + (c.closed ? Math.hypot(c.points[0][0] - c.points[c.points.length - 1][0], c.points[0][1] - c.points[c.points.length - 1][1]) : 0)));
}

canvas.addEventListener("pointerdown", (e) => {
  if (!ed.session) return;
  canvas.focus();
  canvas.setPointerCapture(e.pointerId);
  const sp = eventPoint(e);
  const ip = V.screenToImage(ed.view, sp[0], sp[1]);
  if (e.button === 1 || ed.tool === "pan" || ed.spaceDown) { ed.gesture = { kind: "pan", last: sp }; return; }
  if (e.button !== 0) return;
  if (addons.pointer && addons.pointer.down(ip)) { ed.gesture = { kind: "addon" }; render(); return; }
  ed.tip = null;
  const before = ed.result;  // what the canvas shows: Escape puts it back
  const tol = 8 / ed.view.scale, grabTol = GRAB / ed.view.scale;
  const present = ed.history.present, step = present.steps[present.active];
  if (ed.tool === "erase") {
    ed.gesture = { kind: "erase" };
    ed.draft = M.eraseAt(present, ip, tol);
  } else if (ed.tool === "edit" || ed.tool === "pin") {
    const pin = M.pinAt(step, ip, grabTol);
    if (pin >= 0) {
      ed.gesture = { kind: "pin", index: pin, start: ip, from: step.pins[pin].target };
      ed.selected = { kind: "pin", step: present.active, index: pin };
    } else if (ed.tool === "pin") {
      const added = M.addPin(present, ip);
      if (added === present) { ed.tip = "a pin holds a point of the region: put it inside the ROI (draw the ROI first, R)"; showProblems(); return; }
      const index = added.steps[added.active].pins.length - 1;
      ed.draft = added;
      // press and drag: the new pin goes where the pointer does; a click leaves it holding still
      ed.gesture = { kind: "pin", index, start: ip, from: ip, base: added };
      ed.selected = { kind: "pin", step: present.active, index };
      schedulePreview();
    } else {
      // any point of L, the ROI or a skeleton (ends: as ends, snapping onto the ROI)
      const grab = M.grabCurve(step, ip, grabTol, null, 1.5 / ed.view.scale);
      if (!grab) { ed.selected = null; render(); return; }
      ed.selected = { kind: grab.kind, step: present.active, index: grab.index };
      if (grab.end) {
        const c = M.curveOf(step, grab).points;
        const tip = grab.end === "start" ? c[0] : c[c.length - 1];
        ed.gesture = { kind: "handle", handle: { kind: grab.kind, index: grab.index, end: grab.end, point: tip }, anchor: tip,
                       radius: Math.max(10, 0.5 * M.strokeLength(c)), start: ip };
      } else {
        ed.gesture = { kind: "grab", grab, start: ip, radius: dragRadius(step, grab) };
      }
    }
  } else {
    ed.gesture = { kind: "draw", tool: ed.tool, points: [ip] };
    if (ed.tool === "split") { ed.draft = M.applyStroke(present, "split", [ip], { snap: tol }); }
    if (ed.tool === "roi" || ed.tool === "target") {
      // a short stroke that starts on the curve it would replace reshapes it there instead
      const g = M.grabCurve(step, ip, grabTol, [ed.tool], 1.5 / ed.view.scale);
      if (g && !g.end) ed.gesture.onCurve = { grab: g, radius: dragRadius(step, g) };
      else if (g) ed.gesture.onCurve = { end: g };
    }
  }
  if (ed.gesture) ed.gesture.before = before;
  render();
});

// A move that changes the previewed sketch is taken from pointerrawupdate where the browser has
// it (Chromium, on http://localhost): it comes as the input arrives, while pointermove waits for
// the next frame, so the preview can be asked for up to a frame sooner. While a preview is in
// flight only the latest such move is kept; it is applied when the answer comes (and the next
// preview is asked for with it), or by the pointermove that follows it, whichever is first.
const previewGesture = (g) => g && (g.kind === "handle" || g.kind === "grab" || g.kind === "pin"
  || (g.kind === "draw" && (g.tool === "target" || (g.tool === "roi" && g.onCurve))));
let rawPending = null;  // {clientX, clientY, timeStamp} of the latest raw move not applied yet

canvas.addEventListener("pointerrawupdate", (e) => {
  if (!previewGesture(ed.gesture)) return;
  rawPending = { clientX: e.clientX, clientY: e.clientY, timeStamp: e.timeStamp, handled: performance.now() };
  if (!ed.inFlight) applyRawMove();  // the server is free: ask now, not at the next frame
});

function applyRawMove() {
  const e = rawPending;
  rawPending = null;
  if (e && previewGesture(ed.gesture)) pointerMoved(e);
}

canvas.addEventListener("pointermove", (e) => {
  const g = ed.gesture;
  if (previewGesture(g)) {
    applyRawMove();
    // the same position as the last move applied (its raw twin): nothing new
    if (g.client && g.client[0] === e.clientX && g.client[1] === e.clientY) return;
  }
  pointerMoved(e);
});

/** The draft of a short ROI / L stroke that started on that curve: the curve reshaped there. */
function shortStrokeDraft(g, ip) {
  const present = ed.history.present;
  const d = [ip[0] - g.points[0][0], ip[1] - g.points[0][1]];
  if (g.onCurve.grab) return M.dragAt(present, g.onCurve.grab, d, g.onCurve.radius);
  const end = g.onCurve.end;
  const c = M.curveOf(present.steps[present.active], end).points;
  const tip = end.end === "start" ? c[0] : c[c.length - 1];
  return M.dragCurve(present, end, tip, d, Math.max(10, 0.5 * M.strokeLength(c)), { end: end.end, snap: 12 / ed.view.scale });
}

/** A pointer move (an event, or a raw move's {clientX, clientY, timeStamp, handled}). */
function pointerMoved(e) {
  const g = ed.gesture;
  if (g) g.client = [e.clientX, e.clientY];
  const sp = eventPoint(e);
  const ip = V.screenToImage(ed.view, sp[0], sp[1]);
  if (!g) {
    ed.hover = ip;
    if (ed.tool === "highlight" || ed.tool === "midtone" || addons.pointer) render();
    return;
  }
  if (g.kind === "addon") { addons.pointer.move(ip); render(); return; }
  const timed = () => {  // a move that changes the previewed sketch: timed until it is painted
    ed.moves.push({ seq: ++ed.moveSeq, t: e.timeStamp, h: e.handled || performance.now() });
    if (ed.moves.length > 1000) ed.moves.shift();
  };
  if (g.kind === "pan") {
    ed.view = V.panBy(ed.view, sp[0] - g.last[0], sp[1] - g.last[1]);
    ed.fitted = false;
    g.last = sp;
  } else if (g.kind === "handle") {
    ed.draft = M.dragCurve(ed.history.present, g.handle, g.anchor, [ip[0] - g.start[0], ip[1] - g.start[1]], g.radius,
                           { end: g.handle.end, snap: 12 / ed.view.scale });
    timed();
    schedulePreview();
  } else if (g.kind === "grab") {
    ed.draft = M.dragAt(ed.history.present, g.grab, [ip[0] - g.start[0], ip[1] - g.start[1]], g.radius);
    timed();
    schedulePreview();
  } else if (g.kind === "pin") {
    g.moved = g.moved || Math.hypot(ip[0] - g.start[0], ip[1] - g.start[1]) * ed.view.scale > 2;
    if (g.moved) {
      ed.draft = M.movePin(g.base || ed.history.present, g.index, [g.from[0] + ip[0] - g.start[0], g.from[1] + ip[1] - g.start[1]]);
      timed();
      schedulePreview();
    }
  } else if (g.kind === "erase") {
    ed.draft = M.eraseAt(ed.draft, ip, 8 / ed.view.scale);
  } else if (g.kind === "draw" && g.tool !== "split") {
    g.points.push(ip);
    const screenLength = M.strokeLength(g.points) * ed.view.scale;
    if (g.onCurve && screenLength < SHORT_STROKE) {
      // so far a small drag on the curve: shown as the reshaped curve, not as a new stub
      ed.draft = shortStrokeDraft(g, ip);
      timed();
      schedulePreview();
    } else if (g.tool === "target") {
      // Live preview while L is drawn: the draft state holds the partial curve.
      ed.draft = M.applyStroke(ed.history.present, "target", g.points, { closeDistance: 10 / ed.view.scale });
      timed();
      schedulePreview();
    } else if (g.onCurve) {
      ed.draft = null;  // a new ROI is being drawn: the old one stays until it is done
      schedulePreview();
    }
  }
  render();
}

function endGesture() {
  applyRawMove();  // where the pointer was last
  const g = ed.gesture;
  ed.gesture = null;
  if (!g) return;
  if (g.kind === "pan") { render(); return; }
  if (g.kind === "addon") { if (addons.pointer) addons.pointer.up(); render(); return; }
  const present = ed.history.present;
  if (g.kind === "draw" && (g.tool === "highlight" || g.tool === "midtone")) {
    const next = M.applyStroke(present, g.tool, g.points);
    commit(next === present ? next : M.setBrushRadius(next, brushImage()));
    if (next !== present) ed.selected = drawnElement(g.tool, ed.history.present);
  } else if (g.kind === "draw" && (g.tool === "roi" || g.tool === "target")) {
    const what = M.shortStroke(M.strokeLength(g.points) * ed.view.scale, SHORT_STROKE, !!g.onCurve);
    if (what === "drag") {
      commit(shortStrokeDraft(g, g.points[g.points.length - 1]));
    } else if (what === "ignore") {
      ed.draft = null;
      const name = g.tool === "roi" ? "ROI" : "L";
      ed.tip = `a stroke this short (${Math.round(M.strokeLength(g.points) * ed.view.scale)} screen px) is not a new ${name}: `
        + (g.tool === "roi" ? "draw a closed loop around the region" : "draw L from the ROI boundary to the boundary")
        + `, or drag the ${name} with Handles (G)`;
      ed.cancelGen++;  // the stub's previews in flight are not shown
      if (g.before !== ed.result && g.before && g.before.sketchText === sketchText(present)) ed.result = g.before;
      commit(present);
      showProblems();
      schedulePreview();
    } else {
      const next = M.applyStroke(present, g.tool, g.points, { closeDistance: 10 / ed.view.scale });
      commit(next);
      if (next !== present) ed.selected = drawnElement(g.tool, next);
    }
  } else if (g.kind === "draw" && g.tool !== "split") {
    const next = M.applyStroke(present, g.tool, g.points, { closeDistance: 10 / ed.view.scale });
    commit(next);
    if (next !== present) ed.selected = drawnElement(g.tool, next);
  } else {
    const next = ed.draft || present;
    commit(next);
    if (g.kind === "draw" && g.tool === "split" && next !== present) ed.selected = drawnElement("split", next);
  }
  render();
}
canvas.addEventListener("pointerup", endGesture);
canvas.addEventListener("pointercancel", () => cancelGesture());

/**
 * Cancel the gesture in progress (Escape, a cancelled pointer, Ctrl+Z during a drag): the sketch
 * stays as it was, and the canvas shows its result again, not the cancelled draft's.
 */
function cancelGesture() {
  const g = ed.gesture;
  if (!g) return false;
  ed.gesture = null; ed.draft = null; rawPending = null;
  ed.cancelGen++;  // previews of the draft still in flight are dropped when they come
  ed.moves = [];
  const text = sketchText(ed.history.present);
  if (g.before && g.before.sketchText === text) ed.result = g.before;  // what it showed before the gesture
  else if (ed.result && ed.result.sketchText !== text) { ed.result = null; }
  if (!ed.result || ed.result.sketchText !== text) schedulePreview();
  showProblems();
  render();
  return true;
}

canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const sp = eventPoint(e);
  ed.view = V.zoomAt(ed.view, sp[0], sp[1], Math.exp(-e.deltaY * 0.0015));
  ed.fitted = false;
  render();
}, { passive: false });

function fit() {
  if (ed.session) ed.view = V.fitView(ed.session.width, ed.session.height, canvas.clientWidth, canvas.clientHeight);
  ed.fitted = true;
  render();
}

const dialogOpen = () => [...document.querySelectorAll("dialog")].some((d) => d.open);

function undoRedo(redo) {
  // during a drag Ctrl+Z cancels the drag: it must not undo the steps under it
  if (cancelGesture()) return;
  if (widgetDrag) { widgetDrag = false; ed.draft = null; showLighting(); schedulePreview(); return; }
  ed.history = redo ? M.redo(ed.history) : M.undo(ed.history);
  ed.selected = null;
  changed();
}

window.addEventListener("keydown", (e) => {
  if (dialogOpen()) return;
  const onCanvas = e.target === canvas;
  const typing = (e.target instanceof HTMLInputElement && ["text", "number"].includes(e.target.type))
    || e.target instanceof HTMLSelectElement || e.target instanceof HTMLTextAreaElement;
  // a focused control (button, checkbox, radio, link) takes Enter and Space itself, as everywhere;
  // Enter applies only when the canvas has the focus
  const control = !onCanvas && e.target !== document.body && e.target instanceof HTMLElement && !typing;
  if (e.key === "Enter" && !e.ctrlKey && !e.metaKey && !e.altKey) {
    if (onCanvas) { e.preventDefault(); apply(); }
    else if (e.target instanceof HTMLInputElement && e.target.type === "number") e.target.blur();  // commits the value
    return;
  }
  if (typing || (control && (e.key === " " || e.key === "Enter"))) return;
  const k = e.key.toLowerCase();
  const mod = e.ctrlKey || e.metaKey;
  if (mod && k === "z") { e.preventDefault(); undoRedo(e.shiftKey); }
  else if (mod && k === "y") { e.preventDefault(); undoRedo(true); }
  else if (mod && k === "s") { e.preventDefault(); saveSketch(); }
  else if (mod) return;
  else if (k === " ") { if (onCanvas || e.target === document.body) { ed.spaceDown = true; e.preventDefault(); } }
  else if (k === "escape") { if (ed.gesture) { e.preventDefault(); cancelGesture(); } }
  else if (k === "delete" || k === "backspace") {
    if (!ed.session || ed.gesture || !ed.selected) return;
    e.preventDefault();
    const next = M.removeElement(ed.history.present, ed.selected);
    ed.selected = null;
    commit(next);
  }
  else if (k === "\\" || k === "b") { if (!ed.before) { ed.before = true; render(); } }
  else if (TOOLS[k]) setTool(TOOLS[k]);
  else if (k === "0") fit();
  else if (k === "+" || k === "=") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 1.25); ed.fitted = false; render(); }
  else if (k === "-") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 0.8); ed.fitted = false; render(); }
  else if (k === "o") $("#open-dialog").showModal();
});
window.addEventListener("keyup", (e) => {
  if (e.key === " ") ed.spaceDown = false;
  if (e.key === "\\" || e.key.toLowerCase() === "b") { ed.before = false; render(); }
});
window.addEventListener("blur", () => { if (ed.before) { ed.before = false; render(); } });

document.querySelectorAll("#tools button").forEach((b) => b.addEventListener("click", () => setTool(b.dataset.tool)));
$("#btn-undo").addEventListener("click", () => undoRedo(false));
$("#btn-redo").addEventListener("click", () => undoRedo(true));
$("#btn-fit").addEventListener("click", fit);
$("#btn-apply").addEventListener("click", apply);
$("#btn-cancel-apply").addEventListener("click", cancelApply);
$("#btn-save").addEventListener("click", () => saveSketch());
$("#btn-download").addEventListener("click", () => saveSketch(true));
$("#btn-load").addEventListener("click", () => $("#sketch-file").click());
$("#btn-export").addEventListener("click", (e) => exportPng(e.shiftKey));
$("#btn-export-all").addEventListener("click", () => exportPng(true));
$("#sketch-file").addEventListener("change", async (e) => { const f = e.target.files[0]; if (f) await loadSketchText(await f.text()); e.target.value = ""; });
$("#live").addEventListener("change", schedulePreview);
$("#show-curves").addEventListener("change", render);
$("#btn-add-step").addEventListener("click", () => commit(M.addStep(ed.history.present)));
$("#btn-del-step").addEventListener("click", () => commit(M.removeStep(ed.history.present, ed.history.present.active)));
$("#fixed").addEventListener("change", (e) => { if (e.target.value !== "contains") commit(M.setFixed(ed.history.present, ed.history.present.active, e.target.value)); });
$("#brush").addEventListener("change", () => {
  const s = ed.history.present;
  // the strokes drawn take the new radius at this zoom; without strokes only the next ones do
  if (s.light.highlight.length + s.light.midtone.length) commit(M.setBrushRadius(s, brushImage()));
  else render();
});
document.querySelectorAll('#views input[name="view"]').forEach((r) => r.addEventListener("change", () => showView(r.value)));

// Light widget: drag to choose a new light direction (global relighting). The direction is part of
// the work (the sketch's new_light): the drag is a draft, its end one step of the history.
const widget = $("#light-widget");
function widgetDirection(e) {
  const r = widget.getBoundingClientRect(), rad = widget.width / 2 - 4;
  return V.discToDirection((e.clientX - r.left - widget.width / 2) / rad, (e.clientY - r.top - widget.height / 2) / rad);
}
let widgetDrag = false;
// (On a picture with a mask the server relights the pixels inside it; the others keep their light.)
widget.addEventListener("pointerdown", (e) => {
  if (!ed.session || ed.gesture) return;
  if (!ed.lighting) {
    ed.problems = ["draw a highlight (H) and a midtone (M) stroke first: the new light keeps the estimated material"];
    showProblems();
    return;
  }
  widget.setPointerCapture(e.pointerId); widgetDrag = true; ed.wasApplied = ed.applied;
  ed.draft = M.setNewLight(ed.history.present, widgetDirection(e));
  showLighting(); schedulePreview(); render();
});
widget.addEventListener("pointermove", (e) => {
  if (!widgetDrag) return;
  ed.draft = M.setNewLight(ed.history.present, widgetDirection(e));
  showLighting(); schedulePreview();
});
// during the drag previews follow the pen; at its end a result that was Apply's is computed again at full resolution
widget.addEventListener("pointerup", () => {
  if (!widgetDrag) return;
  widgetDrag = false;
  const next = ed.draft || ed.history.present;
  if (next.new_light) ed.lastNewLight = next.new_light;
  const wasApplied = ed.applied || ed.wasApplied;
  ed.wasApplied = false;
  commit(next);
  if (wasApplied) apply();
});
widget.addEventListener("pointercancel", () => { if (widgetDrag) { widgetDrag = false; ed.draft = null; showLighting(); schedulePreview(); } });
// the light widget from the keyboard: arrows move the light (5° a press)
widget.tabIndex = 0;
widget.addEventListener("keydown", (e) => {
  const steps = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1] };
  if (!steps[e.key] || !ed.lighting) return;
  e.preventDefault();
  const d = ed.history.present.new_light || ed.lighting.direction;
  let [az, el] = V.azimuthElevation(d);
  const [dx, dy] = steps[e.key];
  if (dx) az += 5 * dx; else el = Math.max(0, Math.min(90, el + 5 * dy));
  const r = (Math.PI / 180);
  const dir = [Math.cos(el * r) * Math.cos(az * r), Math.cos(el * r) * Math.sin(az * r), Math.sin(el * r)];
  ed.lastNewLight = dir;
  const wasApplied = ed.applied;
  commit(M.setNewLight(ed.history.present, dir));
  if (wasApplied) apply();
});
function relightToggled() {
  const on = $("#relight-global").checked;
  const present = ed.history.present;
  if (on && !ed.lighting) {
    $("#relight-global").checked = false;
    ed.problems = ["draw a highlight (H) and a midtone (M) stroke first: the new light keeps the estimated material"];
    showProblems();
    return;
  }
  const dir = on ? (ed.lastNewLight || ed.lighting.direction) : null;
  if (!on && present.new_light) ed.lastNewLight = present.new_light;
  const wasApplied = ed.applied;
  commit(M.setNewLight(present, dir));
  if (wasApplied) apply();
}
$("#relight-global").addEventListener("change", relightToggled);
$("#btn-light-reset").addEventListener("click", () => {
  const wasApplied = ed.applied;
  ed.lastNewLight = null;
  commit(M.setNewLight(ed.history.present, null));
  if (wasApplied) apply();
});
$("#depth").addEventListener("change", lightChanged);

// Opening pictures: dialog, or drag-and-drop on the page.
$("#btn-open").addEventListener("click", () => $("#open-dialog").showModal());
$("#btn-open-cancel").addEventListener("click", () => $("#open-dialog").close());
async function openDemo(withSketch) {
  $("#open-error").textContent = "opening the demo scene…";
  try {
    const res = await api("/api/open/demo", { method: "POST" });
    const data = await res.json();
    data.sketch = withSketch ? data.demo_sketch : null;
    $("#open-dialog").close();
    $("#open-error").textContent = "";
    await openSession(data);
  } catch (e) { $("#open-error").textContent = e.message; }
}
$("#btn-demo").addEventListener("click", () => openDemo(false));
$("#btn-demo-sketch").addEventListener("click", () => openDemo(true));
$("#btn-open-files").addEventListener("click", () => {
  const form = $("#open-form"), files = {};
  for (const slot of ["albedo", "normals", "shaded", "mask"]) { const f = form.elements[slot].files[0]; if (f) files[slot] = f; }
  if (!files.shaded) { $("#open-error").textContent = "choose at least the shaded picture"; return; }
  uploadAndOpen(files, { colorspace: form.elements.colorspace.value || null, normals_y: form.elements.normals_y.value });
});
const stage = $("#stage");
window.addEventListener("dragover", (e) => { e.preventDefault(); stage.classList.add("dragging"); });
window.addEventListener("dragleave", (e) => { if (e.target === document.documentElement || !e.relatedTarget) stage.classList.remove("dragging"); });
/** Ask before dropped pictures replace the open session; resolves true to go on. */
function confirmReplace(files) {
  const dlg = $("#replace-dialog");
  const s = ed.history.present;
  const strokes = s.light.highlight.length + s.light.midtone.length;
  const drawn = s.steps.filter((st) => st.roi || st.target).length;
  const slots = Object.entries(files).map(([slot, f]) => `${f.name} (${slot})`).join(", ");
  $("#replace-text").textContent = `Open ${slots} instead of ${ed.session.name}`
    + (ed.session.has_normals && !files.albedo ? " (a colour-only session: no albedo and normals)" : "") + "? "
    + (M.isEmpty(s) ? "" : `The sketch (${drawn} step${drawn === 1 ? "" : "s"}, ${strokes} light stroke${strokes === 1 ? "" : "s"}) and its undo history go with the old picture`
      + (ed.session.autosave_path ? ` (its last state stays in ${ed.session.autosave_path})` : "")
      + (unsaved() ? "; it is not saved: Cancel and Save first to keep it." : "."));
  dlg.showModal();
  return new Promise((resolve) => {
    const done = (ok) => { dlg.close(); $("#btn-replace-ok").onclick = $("#btn-replace-cancel").onclick = null; resolve(ok); };
    $("#btn-replace-ok").onclick = () => done(true);
    $("#btn-replace-cancel").onclick = () => done(false);
    dlg.oncancel = () => done(false);
  });
}

window.addEventListener("drop", async (e) => {
  e.preventDefault();
  stage.classList.remove("dragging");
  const dropped = [...e.dataTransfer.files];
  const sketch = dropped.find((f) => f.name.toLowerCase().endsWith(".json"));
  const pictures = dropped.filter((f) => f !== sketch);
  if (pictures.length) {
    const files = {};
    for (const f of pictures) files[guessSlot(f.name)] = f;
    if (ed.session && !(await confirmReplace(files))) return;
    const form = $("#open-form");
    await uploadAndOpen(files, { colorspace: form.elements.colorspace.value || null, normals_y: form.elements.normals_y.value });
  }
  if (sketch && ed.session) await loadSketchText(await sketch.text());
});

window.addEventListener("resize", () => {
  resizeCanvas();
  if (!ed.session) return;
  if (ed.fitted) fit();
  else render();
});
$("#exposure").addEventListener("input", () => { $("#exposure-value").textContent = `${(+$("#exposure").value).toFixed(1)} EV`; render(); });
resizeCanvas();
refreshPanels();
showLighting();
refreshSession().catch((err) => { ed.problems = [err.message]; showProblems(); });
