// The editor page: input events -> the stroke model (model.js, image pixels,
// pure) -> rendering on the canvas. A stroke in progress is a draft drawn on top
// of the committed state; it is committed to the history on pointer-up, so undo
// and redo go one stroke at a time.
//
// Conventions: model points are image pixels [x, y] (x = column, y = row down,
// pixel centres at integers); view.js converts to and from the screen.

import * as M from "./model.js";
import { api, pngToBitmap } from "./net.js";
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
  timings: [],              // the last preview round trips (ms, client-side) and server times
  maxUpload: 0,             // the server's upload limit (bytes)
};
window.rgbnwarpEditor = ed;   // for the browser tests and for debugging from the console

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
  refreshPanels();
  render();
  schedulePreview();
  pushSketch();
}

// The server keeps the page's sketch, so that Python can read it (rgbnwarp.notebook.Editor.sketch).
let pushSeq = 0;
function pushSketch() {
  if (!ed.session) return;
  api("/api/sketch/current", { method: "PUT", json: { seq: ++pushSeq, sketch: M.toSketch(ed.history.present) } })
    .catch(() => { /* the next change sends it again */ });
}

// -- rendering ---------------------------------------------------------------------

const canvas = $("#canvas");
const ctx = canvas.getContext("2d");
let frame = 0;

function render() {
  if (!frame) frame = requestAnimationFrame(draw);
}

function resizeCanvas() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.max(1, Math.round(canvas.clientWidth * dpr));
  canvas.height = Math.max(1, Math.round(canvas.clientHeight * dpr));
  render();
}

function backgroundBitmap() {
  if (ed.shown === "original" || !ed.result) return ed.original;
  return ed.result.views.get(ed.shown) || ed.original;
}

function draw() {
  frame = 0;
  const dpr = window.devicePixelRatio || 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!ed.session) {
    ctx.fillStyle = "#777";
    ctx.font = `${14 * dpr}px system-ui`;
    ctx.fillText("Open pictures (O) or the demo scene to start.", 20 * dpr, 30 * dpr);
    return;
  }
  const { width: W, height: H } = ed.session;
  const v = ed.view;
  ctx.setTransform(dpr * v.scale, 0, 0, dpr * v.scale, dpr * v.tx, dpr * v.ty);
  const bg = backgroundBitmap();
  ed.drawn = bg === ed.original ? "original" : ed.shown;  // what the canvas shows (tests wait on it)
  // Show pixels as squares when zoomed in on a full-resolution picture; smooth a reduced preview.
  ctx.imageSmoothingEnabled = v.scale < 4 || (bg && bg.width < W);
  if (bg) ctx.drawImage(bg, 0, 0, W, H);
  ctx.strokeStyle = "#555";
  ctx.lineWidth = 1 / v.scale;
  ctx.strokeRect(0, 0, W, H);
  if ($("#show-curves").checked || ed.gesture) drawCurves(state(), dpr);
  const el = $("#view-source");
  if (ed.shown !== "original" && ed.result) {
    el.textContent = previewText(ed.result);
    if (ed.result.sketchText !== sketchText(ed.history.present)) el.textContent += " (out of date)";
  } else el.textContent = "";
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
    ctx.lineWidth = (active ? 2 : 1.5) * px;
    if (st.roi) { ctx.strokeStyle = color(COLORS.roi); path(st.roi, true); ctx.stroke(); }
    for (const sk of st.skeletons) {
      ctx.setLineDash([4 * px, 3 * px]); ctx.strokeStyle = color(COLORS.source); path(sk.source, false); ctx.stroke();
      ctx.setLineDash([]); ctx.strokeStyle = color(COLORS.skeleton); path(sk.target, false); ctx.stroke();
    }
    if (st.pending_source) { ctx.setLineDash([4 * px, 3 * px]); ctx.strokeStyle = color(COLORS.source); path(st.pending_source, false); ctx.stroke(); ctx.setLineDash([]); }
    if (st.target) {
      ctx.strokeStyle = color(COLORS.target); ctx.lineWidth = (active ? 2.5 : 1.5) * px;
      path(st.target, st.target_closed); ctx.stroke();
    }
    ctx.fillStyle = color(COLORS.split);
    for (const q of st.split_points) { ctx.beginPath(); ctx.arc(q[0], q[1], 4 * px, 0, 2 * Math.PI); ctx.fill(); }
  });
  const g = ed.gesture;
  if (g && g.kind === "draw" && g.points.length > 1) {
    ctx.strokeStyle = COLORS[g.tool] || "#fff"; ctx.lineWidth = 2 * px;
    if (g.tool === "highlight" || g.tool === "midtone") ctx.lineWidth = Math.max(2 * s.light.brush_radius, 2 * px);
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
  $("#brush").value = s.light.brush_radius;
  $("#btn-undo").disabled = !M.canUndo(ed.history);
  $("#btn-redo").disabled = !M.canRedo(ed.history);
  document.querySelectorAll("#tools button").forEach((b) => b.setAttribute("aria-pressed", String(b.dataset.tool === ed.tool)));
  showProblems();
}

function showProblems() {
  const items = [
    ...ed.problems.map((t) => ({ t, cls: "error" })),
    ...M.localHints(state()).map((t) => ({ t, cls: "hint" })),
    ...ed.notes.map((t) => ({ t, cls: "muted" })),
  ];
  const ul = $("#problems");
  if (items.length === 0) { const li = document.createElement("li"); li.className = "muted"; li.textContent = "none"; ul.replaceChildren(li); return; }
  ul.replaceChildren(...items.map(({ t, cls }) => { const li = document.createElement("li"); li.className = cls; li.textContent = t; return li; }));
}

function fmt(x, d = 3) { return typeof x === "number" ? x.toFixed(d) : String(x); }

function showLighting() {
  const L = ed.lighting;
  const rows = [];
  if (L) {
    const d = ed.lightOverride || L.direction;
    const [az, el] = V.azimuthElevation(d);
    rows.push(["ambient a", L.ambient.map((a) => fmt(a, 2)).join(" ")]);
    rows.push(["direction d", d.map((a) => fmt(a, 2)).join(" ")]);
    rows.push(["az / elev.", `${fmt(az, 1)}° / ${fmt(el, 1)}°`]);
    rows.push(["intensity i", fmt(L.intensity)]);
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
  // A lit sphere as the widget's background shows where the light comes from.
  const d = ed.lightOverride || (ed.lighting && ed.lighting.direction);
  const img = g.createImageData(c.width, c.height);
  for (let y = 0; y < c.height; y++) for (let x = 0; x < c.width; x++) {
    const u = (x - cx) / r, w = (y - cy) / r, rr = u * u + w * w, o = 4 * (y * c.width + x);
    if (rr > 1) continue;
    const n = [u, -w, Math.sqrt(1 - rr)];
    const lam = d ? Math.max(0, n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) : n[2];
    const v = Math.round(40 + 200 * lam);
    img.data[o] = img.data[o + 1] = img.data[o + 2] = v; img.data[o + 3] = 255;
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

function showReport(report, roundTripMs) {
  if (!report) { $("#report").textContent = "nothing computed yet"; return; }
  const lines = [];
  const add = (k, v) => { if (v !== undefined && v !== null) lines.push(`${k}: ${v}`); };
  add("computed", ed.result ? previewText(ed.result) : "");
  add("mode", report.mode);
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
  return body;
}

function drawable(s) {
  return s.steps.some((st) => st.roi && st.target) || (s.light.highlight.length && s.light.midtone.length);
}

function schedulePreview() {
  if (!ed.session || !$("#live").checked) return;
  if (ed.inFlight) { ed.dirty = true; return; }
  const s = state();
  if (!drawable(s)) { ed.problems = []; showProblems(); return; }
  runCompute("preview", s);
}

async function runCompute(kind, s) {
  ed.inFlight = true; ed.dirty = false;
  const busy = $("#busy");
  if (kind === "full") busy.hidden = false;
  const text = sketchText(s);
  const t0 = performance.now();
  try {
    const res = await api(`/api/${kind === "full" ? "apply" : "preview"}`, { method: "POST", json: requestBody(s) });
    const data = await res.json();
    const bitmap = await pngToBitmap(data.png);
    const ms = performance.now() - t0;
    if (kind === "preview") {
      ed.timings.push({ round_trip_ms: ms, server_ms: data.report.server_ms, size: data.report.size });
      if (ed.timings.length > 100) ed.timings.shift();
    }
    ed.result = { id: data.result_id, kind, scale: data.scale, sketchText: text, views: new Map([[data.view, bitmap]]), report: data.report };
    ed.lighting = data.lighting;
    ed.problems = data.problems || [];
    ed.notes = data.notes || [];
    showLighting();
    showReport(data.report, ms);
  } catch (err) {
    ed.problems = err.problems && err.problems.length ? err.problems : [err.message];
    if (kind === "full") ed.problems = ed.problems.map((p) => `Apply: ${p}`);
    ed.notes = [];
  } finally {
    ed.inFlight = false;
    busy.hidden = true;
    showProblems();
    render();
    if (ed.dirty) schedulePreview();
  }
}

async function apply() {
  if (!ed.session) return;
  while (ed.inFlight) await new Promise((r) => setTimeout(r, 20));
  await runCompute("full", ed.history.present);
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
  const exportable = ["result", "color_warp", "warped_albedo", "warped_normals", "residue", "alpha", "uncovered"];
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
  const fixed = $("#fixed");
  fixed.replaceChildren(...(data.fixed_choices || ["auto"]).map((c) => { const o = document.createElement("option"); o.value = o.textContent = String(c); return o; }));
  ed.history = M.createHistory(data.sketch ? M.fromSketch(data.sketch) : M.emptyState());
  ed.view = V.fitView(data.width, data.height, canvas.clientWidth, canvas.clientHeight);
  document.title = `rgbnwarp — ${data.name}`;
  ed.problems = data.problems || [];
  showLighting();
  showReport(null);
  changed();
}

async function refreshSession() {
  const res = await api("/api/session");
  const data = await res.json();
  ed.maxUpload = data.max_upload_bytes;
  if (data.open) await openSession(data);
  else { refreshPanels(); render(); $("#open-dialog").showModal(); }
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
  const tol = 8 / ed.view.scale;
  if (ed.tool === "erase") {
    ed.gesture = { kind: "erase" };
    ed.draft = M.eraseAt(ed.history.present, ip, tol);
  } else if (ed.tool === "edit") {
    const step = ed.history.present.steps[ed.history.present.active];
    if (!step.target) return;
    ed.gesture = { kind: "edit", anchor: ip, radius: Math.max(10, 0.25 * M.strokeLength(step.target)) };
  } else {
    ed.gesture = { kind: "draw", tool: ed.tool, points: [ip] };
    if (ed.tool === "split") { ed.draft = M.applyStroke(ed.history.present, "split", [ip], { snap: tol }); }
  }
  render();
});

canvas.addEventListener("pointermove", (e) => {
  const g = ed.gesture;
  if (!g) return;
  const sp = eventPoint(e);
  const ip = V.screenToImage(ed.view, sp[0], sp[1]);
  if (g.kind === "pan") {
    ed.view = V.panBy(ed.view, sp[0] - g.last[0], sp[1] - g.last[1]);
    g.last = sp;
  } else if (g.kind === "erase") {
    ed.draft = M.eraseAt(ed.draft, ip, 8 / ed.view.scale);
  } else if (g.kind === "edit") {
    ed.draft = M.dragTarget(ed.history.present, g.anchor, [ip[0] - g.anchor[0], ip[1] - g.anchor[1]], g.radius);
    schedulePreview();
  } else if (g.kind === "draw" && g.tool !== "split") {
    g.points.push(ip);
    if (g.tool === "target") {
      // Live preview while L is drawn: the draft state holds the partial curve.
      ed.draft = M.applyStroke(ed.history.present, "target", g.points, { closeDistance: 10 / ed.view.scale });
      schedulePreview();
    }
  }
  render();
});

function endGesture() {
  const g = ed.gesture;
  ed.gesture = null;
  if (!g) return;
  if (g.kind === "pan") { render(); return; }
  if (g.kind === "draw" && g.tool !== "split") {
    commit(M.applyStroke(ed.history.present, g.tool, g.points, { closeDistance: 10 / ed.view.scale }));
  } else {
    commit(ed.draft || ed.history.present);
  }
}
canvas.addEventListener("pointerup", endGesture);
canvas.addEventListener("pointercancel", () => { ed.gesture = null; ed.draft = null; render(); });

canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const sp = eventPoint(e);
  ed.view = V.zoomAt(ed.view, sp[0], sp[1], Math.exp(-e.deltaY * 0.0015));
  render();
}, { passive: false });

function fit() {
  if (ed.session) ed.view = V.fitView(ed.session.width, ed.session.height, canvas.clientWidth, canvas.clientHeight);
  render();
}

window.addEventListener("keydown", (e) => {
  const typing = (e.target instanceof HTMLInputElement && ["text", "number"].includes(e.target.type))
    || e.target instanceof HTMLSelectElement;
  if (typing || $("#open-dialog").open) return;
  const k = e.key.toLowerCase();
  const mod = e.ctrlKey || e.metaKey;
  if (mod && k === "z") { e.preventDefault(); ed.history = e.shiftKey ? M.redo(ed.history) : M.undo(ed.history); changed(); }
  else if (mod && k === "y") { e.preventDefault(); ed.history = M.redo(ed.history); changed(); }
  else if (mod && k === "s") { e.preventDefault(); saveSketch(); }
  else if (mod) return;
  else if (k === " ") { ed.spaceDown = true; e.preventDefault(); }
  else if (TOOLS[k]) setTool(TOOLS[k]);
  else if (k === "enter" && !(e.target instanceof HTMLButtonElement)) { e.preventDefault(); apply(); }
  else if (k === "0") fit();
  else if (k === "+" || k === "=") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 1.25); render(); }
  else if (k === "-") { ed.view = V.zoomAt(ed.view, canvas.clientWidth / 2, canvas.clientHeight / 2, 0.8); render(); }
  else if (k === "o") $("#open-dialog").showModal();
  else if (k === "escape" && ed.gesture) { ed.gesture = null; ed.draft = null; render(); }
});
window.addEventListener("keyup", (e) => { if (e.key === " ") ed.spaceDown = false; });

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
$("#brush").addEventListener("change", (e) => commit(M.setBrushRadius(ed.history.present, parseFloat(e.target.value))));
document.querySelectorAll('#views input[name="view"]').forEach((r) => r.addEventListener("change", () => showView(r.value)));

// Light widget: drag to choose a new light direction (global relighting).
const widget = $("#light-widget");
function widgetDirection(e) {
  const r = widget.getBoundingClientRect(), rad = widget.width / 2 - 4;
  return V.discToDirection((e.clientX - r.left - widget.width / 2) / rad, (e.clientY - r.top - widget.height / 2) / rad);
}
let widgetDrag = false;
widget.addEventListener("pointerdown", (e) => {
  if (ed.session && !ed.session.global_relight) {
    ed.problems = ["relighting under a new light needs albedo and normals everywhere; this picture has "
      + "them only inside its mask, so it keeps its own light (the widget shows the estimate)"];
    showProblems();
    return;
  }
  widget.setPointerCapture(e.pointerId); widgetDrag = true;
  ed.lightOverride = widgetDirection(e); $("#relight-global").checked = true; showLighting(); schedulePreview();
});
widget.addEventListener("pointermove", (e) => { if (!widgetDrag) return; ed.lightOverride = widgetDirection(e); showLighting(); schedulePreview(); });
widget.addEventListener("pointerup", () => { widgetDrag = false; });
$("#relight-global").addEventListener("change", schedulePreview);
$("#btn-light-reset").addEventListener("click", () => { ed.lightOverride = null; $("#relight-global").checked = false; showLighting(); schedulePreview(); });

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
window.addEventListener("drop", async (e) => {
  e.preventDefault();
  stage.classList.remove("dragging");
  const dropped = [...e.dataTransfer.files];
  const sketch = dropped.find((f) => f.name.toLowerCase().endsWith(".json"));
  const pictures = dropped.filter((f) => f !== sketch);
  if (pictures.length) {
    const files = {};
    for (const f of pictures) files[guessSlot(f.name)] = f;
    const form = $("#open-form");
    await uploadAndOpen(files, { colorspace: form.elements.colorspace.value || null, normals_y: form.elements.normals_y.value });
  }
  if (sketch && ed.session) await loadSketchText(await sketch.text());
});

window.addEventListener("resize", resizeCanvas);
resizeCanvas();
refreshPanels();
showLighting();
refreshSession().catch((err) => { ed.problems = [err.message]; showProblems(); });
