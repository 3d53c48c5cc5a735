// The editor page: input events -> the stroke model (model.js, image pixels,
// pure) -> rendering on the canvas. A stroke in progress is a draft drawn on top
// of the committed state; it is committed to the history on pointer-up, so undo
// and redo go one stroke at a time.
//
// Conventions: model points are image pixels [x, y] (x = column, y = row down,
// pixel centres at integers); view.js converts to and from the screen.

import * as M from "./model.js";
import { api, pngToBitmap, readFrame } from "./net.js";
import * as V from "./view.js";

const $ = (sel) => document.querySelector(sel);
const TOOLS = { r: "roi", l: "target", g: "edit", k: "skeleton", p: "split", h: "highlight", m: "midtone", e: "erase" };
const COLORS = {
  roi: "#ffd54a", target: "#39d0ff", source: "#ff9e40", skeleton: "#ff9e40", split: "#ffffff",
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
  lightOverride: null,      // [x, y, z] chosen in the widget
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
  latencies: [],            // ms from such a move to the first painted frame showing it (rgbnwarp.server.latency)
  breakdown: [],            // for each such move, where those ms went (phases below; rgbnwarp.server.latency)
  timings: [],              // the last preview round trips (ms, client-side) and server times
  maxUpload: 0,             // the server's upload limit (bytes)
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
  refreshPanels();
  render();
  schedulePreview();
  scheduleAutosave();
  refreshSaveState();
}

// -- autosave: the server keeps the page's work, so that reloading loses nothing ----------

let autosaveTimer = 0;
// The server keeps the page's work (autosave, reload) and gives its sketch to Python
// (rgbnwarp.notebook.Editor.sketch); `seq` lets it ignore a change that arrives late. It grows
// across reloads too (a reloaded page's first change must not look older than the last page's).
let pushSeq = 0;
function autosaveBody() {
  pushSeq = Math.max(pushSeq + 1, Date.now() * 1000);
  return { seq: pushSeq, sketch: M.toSketch(ed.history.present), state: ed.history.present, saved_text: ed.savedText };
}
function scheduleAutosave() {
  if (!ed.session) return;
  clearTimeout(autosaveTimer);
  autosaveTimer = setTimeout(autosave, 250);
}
async function autosave() {
  autosaveTimer = 0;
  const text = sketchText(ed.history.present);
  try {
    await api("/api/sketch/current", { method: "PUT", json: autosaveBody() });
    ed.autosavedText = text;
  } catch (err) {
    ed.problems = [`autosave: ${err.message}`];
    showProblems();
  }
  refreshSaveState();
}
const unsaved = () => ed.session && ed.savedText !== null && sketchText(ed.history.present) !== ed.savedText;
function refreshSaveState() {
  const el = $("#save-state");
  if (!ed.session) { el.textContent = ""; return; }
  const where = ed.session.autosave_path ? "autosaved" : "kept by the editor (uploads have no folder to autosave into)";
  el.textContent = !unsaved() ? "saved" : (ed.autosavedText === sketchText(ed.history.present) ? `not saved (${where})` : "not saved");
  el.title = ed.session.autosave_path ? `autosave: ${ed.session.autosave_path}` : "";
}
window.addEventListener("beforeunload", (e) => {
  if (!unsaved()) return;
  e.preventDefault();
  e.returnValue = "";  // Chromium shows its own words: leave the page with unsaved changes?
});
window.addEventListener("pagehide", () => {
  if (ed.session && autosaveTimer) { clearTimeout(autosaveTimer); api("/api/sketch/current", { method: "PUT", json: autosaveBody(), keepalive: true }).catch(() => {}); }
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

/** Why the canvas shows the original instead of a result, or "" when it shows the result. */
function originalReason() {
  if (ed.before) return "before (release \\ or B for after)";
  if (ed.shown === "original") return "";
  if (!drawable(state())) return "original: nothing to warp yet";
  if (ed.invalid) return "original: the sketch has problems (see Problems)";
  if (!ed.result) return "original: computing…";
  return "";
}

function backgroundBitmap() {
  if (ed.shown === "original" || !ed.result || originalReason()) return ed.original;
  return ed.result.views.get(ed.shown) || ed.original;
}

function draw() {
  frame = 0;
  const dpr = window.devicePixelRatio || 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!ed.session) {
    if (pictureKey !== null) { pctx.setTransform(1, 0, 0, 1, 0, 0); pctx.clearRect(0, 0, picture.width, picture.height); pictureKey = null; }
    ctx.fillStyle = "#777";
    ctx.font = `${14 * dpr}px system-ui`;
    ctx.fillText("Open pictures (O) or the demo scene to start.", 20 * dpr, 30 * dpr);
    return;
  }
  const { width: W, height: H } = ed.session;
  const v = ed.view;
  const bg = backgroundBitmap();
  ed.drawn = bg === ed.original ? "original" : ed.shown;  // what the canvas shows (tests wait on it)
  const ev = parseFloat($("#exposure").value) || 0;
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
  if (bg !== ed.original && ed.result && ed.moves.length && ed.moves[0].seq <= ed.result.seq) {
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
  });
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
  showProblems();
}

/** A point of the element a problem names ("steps[0].target: the start of L ..."), or null. */
function namedPoint(text) {
  const m = /steps\[(\d+)\]\.(roi|target|skeletons\[(\d+)\]|split_points\[(\d+)\])/.exec(text);
  const st = m && ed.history.present.steps.filter((s) => s.roi || s.target || s.skeletons.length || s.split_points.length)[+m[1]];
  if (!st) return null;
  const ends = (pts) => (pts && pts.length ? (/\bend\b/.test(text) && !/\bstart\b/.test(text) ? pts[pts.length - 1] : pts[0]) : null);
  if (m[2] === "roi") return st.roi ? st.roi[0] : null;
  if (m[2] === "target") return ends(st.target);
  if (m[3] !== undefined) { const sk = st.skeletons[+m[3]]; return sk ? ends(/source/.test(text) && !/target/.test(text) ? sk.source : sk.target) : null; }
  return st.split_points[+m[4]] || null;
}

const COORDS = /\((-?\d+(?:\.\d+)?),\s*(-?\d+(?:\.\d+)?)\)/g;

let shownProblems = null;  // the items the list shows (JSON)

function showProblems() {
  const warnings = ed.result && !ed.invalid && drawable(state()) ? (ed.result.report.warnings || []) : [];
  const items = [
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
  const key = JSON.stringify([L, ed.lightOverride]);
  if (key === shownLighting) return;
  shownLighting = key;
  const rows = [];
  if (L) {
    const d = ed.lightOverride || L.direction;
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
  const d = ed.lightOverride || (ed.lighting && ed.lighting.direction);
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
  if (ed.lightOverride) dot(ed.lightOverride, "#4aa3ff");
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
  const body = { sketch: M.toSketch(s), view: ed.shown === "original" ? "result" : ed.shown };
  if (ed.lightOverride && $("#relight-global").checked) body.light_direction = ed.lightOverride;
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
  if (ed.inFlight) { ed.dirty = true; return; }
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

async function runCompute(kind, s) {
  const serial = ++computeSerial;
  ed.inFlight = true; ed.dirty = false;
  const what = ed.session && ed.session.warming ? "loading the compiled kernels (first start only)…"
    : (kind === "full" ? "computing at full resolution…" : "computing the preview…");
  const busyTimer = setTimeout(() => setBusy(what), kind === "full" ? 0 : 200);
  const t0 = performance.now();
  const times = kind === "preview" ? { start: t0 } : null;  // phases of this preview (see phases())
  const text = sketchText(s);
  const seq = ed.moveSeq;
  try {
    const body = requestBody(s);
    if (kind === "preview") body.image_format = "raw";  // RGBA bytes: no PNG to encode and decode
    if (times) times.sent = performance.now();
    const res = await api(`/api/${kind === "full" ? "apply" : "preview"}`, { method: "POST", json: body });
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
    else { data = await res.json(); bitmap = await pngToBitmap(data.png); }
    const ms = performance.now() - t0;
    if (serial < shownSerial) return;  // a newer answer is on screen already (not seen: they come in order)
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
    if (kind === "preview" && serial !== computeSerial) return;  // stale: the newer request tells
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
  if (!ed.session) return;
  while (ed.inFlight) await new Promise((r) => setTimeout(r, 20));
  await runCompute("full", ed.history.present);
}

/** After a light change: at full resolution when the shown result was Apply's, else a preview. */
function lightChanged() {
  if (ed.applied) apply(); else schedulePreview();
}

async function showView(name) {
  ed.shown = name;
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

async function saveSketch() {
  try {
    const res = await api("/api/sketch/save", { method: "POST", json: { sketch: M.toSketch(ed.history.present) } });
    const data = await res.json();
    download(new Blob([data.text], { type: "application/json" }), data.filename || "sketch.json");
    ed.problems = data.problems || [];
    ed.savedText = sketchText(ed.history.present);
    // at once, not debounced: a reload right after Save must find the saved state on the server
    clearTimeout(autosaveTimer);
    ed.autosavedText = null;
    await autosave();
  } catch (err) {
    ed.problems = err.problems && err.problems.length ? err.problems : [err.message];
  }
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
  ed.result = null;
  ed.lighting = null;
  ed.lightOverride = null;
  ed.notes = [];
  ed.maxUpload = data.max_upload_bytes;
  $("#relight-global").checked = false;
  $("#depth").value = data.depth === "scale" ? "scale" : "keep";  // the session's default (--depth)
  const fixed = $("#fixed");
  fixed.replaceChildren(...(data.fixed_choices || ["auto"]).map((c) => { const o = document.createElement("option"); o.value = o.textContent = String(c); return o; }));
  const opened = data.sketch ? M.fromSketch(data.sketch) : M.emptyState();
  ed.savedText = sketchText(opened);
  let start = opened;
  const cur = data.current;
  if (cur && (cur.state || cur.sketch)) {
    // the work this page (or another tab, or an earlier run) left: reloading loses nothing
    start = cur.state && Array.isArray(cur.state.steps) ? cur.state : M.fromSketch(cur.sketch);
    if (typeof cur.saved_text === "string") ed.savedText = cur.saved_text;
    ed.autosavedText = sketchText(start);
  }
  ed.history = M.createHistory(start);
  ed.view = V.fitView(data.width, data.height, canvas.clientWidth, canvas.clientHeight);
  if (start.light.highlight.length + start.light.midtone.length) {
    $("#brush").value = String(Math.min(200, Math.max(0.5, Math.round(2 * start.light.brush_radius * ed.view.scale) / 2)));
  }
  ed.fitted = true;
  document.title = `rgbnwarp — ${data.name}`;
  ed.problems = data.problems || [];
  ed.invalid = false;
  if (data.restored_from) ed.notes = [`restored the unsaved work autosaved in ${data.restored_from}; Save keeps it`];
  showLighting();
  showReport(null);
  changed();
  if (data.warming) watchWarmUp();
}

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

canvas.addEventListener("pointerdown", (e) => {
  if (!ed.session) return;
  canvas.focus();
  canvas.setPointerCapture(e.pointerId);
  const sp = eventPoint(e);
  const ip = V.screenToImage(ed.view, sp[0], sp[1]);
  if (e.button === 1 || ed.tool === "pan" || ed.spaceDown) { ed.gesture = { kind: "pan", last: sp }; return; }
  if (e.button !== 0) return;
  if (addons.pointer && addons.pointer.down(ip)) { ed.gesture = { kind: "addon" }; render(); return; }
  const tol = 8 / ed.view.scale;
  if (ed.tool === "erase") {
    ed.gesture = { kind: "erase" };
    ed.draft = M.eraseAt(ed.history.present, ip, tol);
  } else if (ed.tool === "edit") {
    const step = ed.history.present.steps[ed.history.present.active];
    // a handle under the pointer (10 screen px), else the nearest point of L
    const h = M.handleAt(step, ip, handleSpacing(), 10 / ed.view.scale);
    if (h) {
      const c = M.curveOf(step, h);
      const len = M.strokeLength(c.points);
      ed.gesture = { kind: "handle", handle: h, anchor: h.end ? h.point : ip,
                     radius: Math.max(10, (h.end ? 0.5 : 0.25) * len) };
      if (!h.end) ed.gesture.anchor = h.point;
      ed.gesture.start = ip;
    } else {
      if (!step.target) return;
      ed.gesture = { kind: "edit", anchor: ip, radius: Math.max(10, 0.25 * M.strokeLength(step.target)) };
    }
  } else {
    ed.gesture = { kind: "draw", tool: ed.tool, points: [ip] };
    if (ed.tool === "split") { ed.draft = M.applyStroke(ed.history.present, "split", [ip], { snap: tol }); }
  }
  render();
});

// A move that changes the previewed sketch is taken from pointerrawupdate where the browser has
// it (Chromium, on http://localhost): it comes as the input arrives, while pointermove waits for
// the next frame, so the preview can be asked for up to a frame sooner. While a preview is in
// flight only the latest such move is kept; it is applied when the answer comes (and the next
// preview is asked for with it), or by the pointermove that follows it, whichever is first.
const previewGesture = (g) => g && (g.kind === "handle" || g.kind === "edit" || (g.kind === "draw" && g.tool === "target"));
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
  } else if (g.kind === "erase") {
    ed.draft = M.eraseAt(ed.draft, ip, 8 / ed.view.scale);
  } else if (g.kind === "edit") {
    ed.draft = M.dragTarget(ed.history.present, g.anchor, [ip[0] - g.anchor[0], ip[1] - g.anchor[1]], g.radius);
    timed();
    schedulePreview();
  } else if (g.kind === "draw" && g.tool !== "split") {
    g.points.push(ip);
    if (g.tool === "target") {
      // Live preview while L is drawn: the draft state holds the partial curve.
      ed.draft = M.applyStroke(ed.history.present, "target", g.points, { closeDistance: 10 / ed.view.scale });
      timed();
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
  if (g.kind === "draw" && (g.tool === "highlight" || g.tool === "midtone")) {
    const next = M.applyStroke(ed.history.present, g.tool, g.points);
    commit(next === ed.history.present ? next : M.setBrushRadius(next, brushImage()));
  } else if (g.kind === "draw" && g.tool !== "split") {
    commit(M.applyStroke(ed.history.present, g.tool, g.points, { closeDistance: 10 / ed.view.scale }));
  } else {
    commit(ed.draft || ed.history.present);
  }
}
canvas.addEventListener("pointerup", endGesture);
canvas.addEventListener("pointercancel", () => { ed.gesture = null; ed.draft = null; rawPending = null; render(); });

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
const isButtonLike = (t) => t instanceof HTMLButtonElement
  || (t instanceof HTMLInputElement && ["checkbox", "radio", "button", "range"].includes(t.type));

window.addEventListener("keydown", (e) => {
  if (dialogOpen()) return;
  if (e.key === "Enter" && !e.ctrlKey && !e.metaKey && !e.altKey) {
    // Enter applies wherever the focus is; the focused button must not also be clicked
    e.preventDefault();
    if (e.target instanceof HTMLInputElement && e.target.type === "number") e.target.blur();  // commits the value
    apply();
    return;
  }
  if (e.key === " " && isButtonLike(e.target)) e.preventDefault();  // Space pans; it must not click buttons
  const typing = (e.target instanceof HTMLInputElement && ["text", "number"].includes(e.target.type))
    || e.target instanceof HTMLSelectElement;
  if (typing) return;
  const k = e.key.toLowerCase();
  const mod = e.ctrlKey || e.metaKey;
  if (mod && k === "z") { e.preventDefault(); ed.history = e.shiftKey ? M.redo(ed.history) : M.undo(ed.history); changed(); }
  else if (mod && k === "y") { e.preventDefault(); ed.history = M.redo(ed.history); changed(); }
  else if (mod && k === "s") { e.preventDefault(); saveSketch(); }
  else if (mod) return;
  else if (k === " ") { ed.spaceDown = true; e.preventDefault(); }
  else if (k === "\\" || k === "b") { if (!ed.before) { ed.before = true; render(); } }
  else if (TOOLS[k]) setTool(TOOLS[k]);
  else if (k === "0") fit();
  else if (k === "+" || k === "=") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 1.25); ed.fitted = false; render(); }
  else if (k === "-") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 0.8); ed.fitted = false; render(); }
  else if (k === "o") $("#open-dialog").showModal();
  else if (k === "escape" && ed.gesture) { ed.gesture = null; ed.draft = null; rawPending = null; render(); }
});
window.addEventListener("keyup", (e) => {
  if (e.key === " ") { ed.spaceDown = false; if (isButtonLike(e.target)) e.preventDefault(); }
  if (e.key === "\\" || e.key.toLowerCase() === "b") { ed.before = false; render(); }
});
window.addEventListener("blur", () => { if (ed.before) { ed.before = false; render(); } });

document.querySelectorAll("#tools button").forEach((b) => b.addEventListener("click", () => setTool(b.dataset.tool)));
$("#btn-undo").addEventListener("click", () => { ed.history = M.undo(ed.history); changed(); });
$("#btn-redo").addEventListener("click", () => { ed.history = M.redo(ed.history); changed(); });
$("#btn-fit").addEventListener("click", fit);
$("#btn-apply").addEventListener("click", apply);
$("#btn-save").addEventListener("click", saveSketch);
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

// Light widget: drag to choose a new light direction (global relighting).
const widget = $("#light-widget");
function widgetDirection(e) {
  const r = widget.getBoundingClientRect(), rad = widget.width / 2 - 4;
  return V.discToDirection((e.clientX - r.left - widget.width / 2) / rad, (e.clientY - r.top - widget.height / 2) / rad);
}
let widgetDrag = false;
// (On a picture with a mask the server relights the pixels inside it; the others keep their light.)
widget.addEventListener("pointerdown", (e) => {
  if (!ed.lighting) {
    ed.problems = ["draw a highlight (H) and a midtone (M) stroke first: the new light keeps the estimated material"];
    showProblems();
    return;
  }
  widget.setPointerCapture(e.pointerId); widgetDrag = true; ed.wasApplied = ed.applied;
  ed.lightOverride = widgetDirection(e); $("#relight-global").checked = true; showLighting(); schedulePreview();
});
widget.addEventListener("pointermove", (e) => { if (!widgetDrag) return; ed.lightOverride = widgetDirection(e); showLighting(); schedulePreview(); });
// during the drag previews follow the pen; at its end a result that was Apply's is computed again at full resolution
widget.addEventListener("pointerup", () => { if (widgetDrag) { widgetDrag = false; if (ed.applied || ed.wasApplied) { ed.wasApplied = false; apply(); } } });
$("#relight-global").addEventListener("change", lightChanged);
$("#depth").addEventListener("change", lightChanged);
$("#btn-light-reset").addEventListener("click", () => { ed.lightOverride = null; $("#relight-global").checked = false; showLighting(); lightChanged(); });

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
