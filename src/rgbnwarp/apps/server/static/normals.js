// "No normal map: estimate one". A silhouette brush paints the object's mask over the
// picture (paint / erase, radius in screen pixels, so it feels the same at any zoom); Estimate
// sends it with the page's light strokes to POST /api/normals/estimate (rgbnwarp.normals: the
// silhouette inflated, refined by the shading, the photo divided by the shading), and the
// estimated normals, albedo and mask become the session's RGBN image: warp and relight as usual.
//
// Kept apart from main.js, which lends it the hooks in window.rgbnwarpAddons (an overlay
// drawn over the picture, the pointer while the brush is on, and openSession).
//
// Conventions: image points are [x, y] pixels, pixel centres at integers (view.js); the mask
// canvas has one canvas pixel per picture pixel.

import * as M from "./model.js";
import { api } from "./net.js";

const A = window.rgbnwarpAddons;
const ed = window.rgbnwarpEditor;
const $ = (sel) => document.querySelector(sel);
const PAINT = "rgb(60, 220, 255)";  // opaque and bright (what the server reads as "object"); cyan shows on skin and wood

const nm = {
  active: false,     // the brush has the pointer
  erase: false,
  radius: 12,        // screen pixels
  canvas: null,      // the painted mask (picture size)
  key: "",           // the picture the mask belongs to (size)
  painted: false,    // anything painted since the mask was made or cleared
  last: null,        // the stroke's previous point
  busy: false,
  report: null,      // the last estimate's report (server words)
};
window.rgbnwarpNormals = nm;  // for the browser tests and the console

// -- the panel ------------------------------------------------------------------------

const panel = document.createElement("section");
panel.id = "normals-panel";
panel.innerHTML = `
  <h2>Normals</h2>
  <p id="normals-hint" class="muted"></p>
  <div class="row">
    <button id="btn-silhouette" aria-pressed="false" title="Silhouette brush: paint the object's mask on the picture (N)">Silhouette brush</button>
    <label title="Paint the object"><input type="radio" name="sil-mode" value="paint" checked> paint</label>
    <label title="Erase what is not the object"><input type="radio" name="sil-mode" value="erase"> erase</label>
  </div>
  <div class="row">
    <label title="Brush radius on the screen (the same at any zoom)">radius <input type="number" id="sil-radius" min="1" max="400" step="1" value="12"> screen px</label>
    <button id="btn-sil-clear" title="Clear the painted mask">clear</button>
  </div>
  <div class="row">
    <label title="round: a disc becomes a sphere; flat: a cushion">profile <select id="sil-profile"><option>round</option><option>flat</option></select></label>
    <label title="Adjust the inflated surface to the photo's shading"><input type="checkbox" id="sil-refine" checked> refine by the shading</label>
  </div>
  <div class="row"><button id="btn-estimate" class="primary" title="Estimate normals and albedo from the painted silhouette and the light strokes">Estimate normals</button></div>
  <div id="normals-status" class="muted wrap"></div>`;
const side = $("#side");
side.insertBefore(panel, side.children[1] || null);

function hint() {
  const s = ed.session;
  $("#normals-hint").textContent = !s ? "Open a photo first."
    : !s.has_normals ? "No normal map: estimate one. Paint the object with the silhouette brush, draw a highlight (H) and a midtone (M) stroke if you like (else the light is chosen by brightness), then Estimate."
      : "Replace the normals by ones estimated from a painted silhouette.";
  $("#btn-estimate").disabled = !s || nm.busy;
  $("#btn-silhouette").setAttribute("aria-pressed", String(nm.active));
}

function status(text, cls = "muted") {
  const el = $("#normals-status");
  el.textContent = text;
  el.className = `${cls} wrap`;
}

/** Which picture a mask belongs to: its size and name (an estimate keeps the photo's mask). */
const pictureKey = (s) => `${s.width}x${s.height}:${String(s.name).replace(/ \(estimated normals\)$/, "")}`;

/** The mask canvas of the open picture (a new, empty one for another picture). */
function maskCanvas() {
  const s = ed.session;
  if (!s) return null;
  const key = pictureKey(s);
  if (!nm.canvas || nm.key !== key) {
    nm.canvas = document.createElement("canvas");
    nm.canvas.width = s.width;
    nm.canvas.height = s.height;
    nm.key = key;
    nm.painted = false;
  }
  return nm.canvas;
}

function setActive(on) {
  nm.active = on && !!ed.session;
  A.pointer = nm.active ? brush : null;
  hint();
  A.render();
}

// -- painting -------------------------------------------------------------------------

/** Paint (or erase) a round-capped segment from a to b, radius in picture pixels. */
function dab(a, b) {
  const g = maskCanvas().getContext("2d");
  const r = Math.max(0.5, nm.radius / ed.view.scale);
  g.save();
  g.globalCompositeOperation = nm.erase ? "destination-out" : "source-over";
  g.strokeStyle = g.fillStyle = PAINT;
  g.lineCap = g.lineJoin = "round";
  g.lineWidth = 2 * r;
  // canvas pixel [row, col] covers [col, col + 1): the pixel centre (x, y) is at (x + 0.5, y + 0.5)
  g.beginPath();
  g.moveTo(a[0] + 0.5, a[1] + 0.5);
  if (a === b) { g.arc(a[0] + 0.5, a[1] + 0.5, r, 0, 2 * Math.PI); g.fill(); }
  else { g.lineTo(b[0] + 0.5, b[1] + 0.5); g.stroke(); }
  g.restore();
  if (!nm.erase) nm.painted = true;
}

const brush = {
  down(ip) {
    if (!nm.active || !maskCanvas()) return false;
    nm.last = ip;
    dab(ip, ip);
    return true;
  },
  move(ip) {
    if (!nm.last) return;
    dab(nm.last, ip);
    nm.last = ip;
  },
  up() { nm.last = null; status(nm.painted ? "silhouette painted: Estimate when it covers the object" : ""); },
};

A.overlays.push((ctx) => {
  if (!nm.canvas || !ed.session || nm.key !== pictureKey(ed.session)) return;
  // the mask shows while the brush is on (and until the first estimate, so it is not forgotten)
  if (nm.active || (nm.painted && !ed.session.has_normals)) {
    ctx.save();
    ctx.globalAlpha = 0.4;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(nm.canvas, 0, 0, ed.session.width, ed.session.height);
    ctx.restore();
  }
  if (nm.active && ed.hover && !ed.gesture) {
    const r = Math.max(0.5, nm.radius / ed.view.scale);
    ctx.save();
    ctx.beginPath();
    ctx.arc(ed.hover[0] + 0.5, ed.hover[1] + 0.5, r, 0, 2 * Math.PI);
    ctx.lineWidth = 1.5 / ed.view.scale;
    ctx.strokeStyle = nm.erase ? "rgba(255,255,255,0.9)" : "rgba(60,220,255,0.95)";
    ctx.stroke();
    ctx.restore();
  }
});

// -- estimating -----------------------------------------------------------------------

function canvasBase64(c) {
  return new Promise((resolve, reject) => c.toBlob((blob) => {
    if (!blob) { reject(new Error("the painted mask could not be encoded")); return; }
    const reader = new FileReader();
    reader.onload = () => resolve(String(reader.result).split(",", 2)[1]);
    reader.onerror = () => reject(reader.error);
    reader.readAsDataURL(blob);
  }, "image/png"));
}

async function estimate() {
  if (!ed.session || nm.busy) return;
  if (!nm.painted && !ed.session.has_normals) {
    // (with normals open, an unpainted Estimate re-estimates them on the picture's own mask)
    status("paint the object with the silhouette brush first (N)", "error");
    return;
  }
  nm.busy = true;
  hint();
  status("estimating normals and albedo…");
  const busy = $("#busy");
  busy.textContent = "estimating normals…";
  busy.hidden = false;
  try {
    const body = { profile: $("#sil-profile").value, refine: $("#sil-refine").checked };
    if (nm.painted) body.mask_png = await canvasBase64(maskCanvas());
    const present = ed.history.present;
    const sk = M.toSketch(present);
    if (sk.light && sk.light.midtone.length) body.sketch = { ...sk, steps: [] };  // the light strokes only
    const info = await (await api("/api/normals/estimate", { method: "POST", json: body })).json();
    nm.report = info.normals_report;
    // the page's sketch goes on with the new RGBN image (same size): as if autosaved
    info.current = { state: present, sketch: M.toSketch(present), saved_text: ed.savedText };
    setActive(false);
    await A.openSession(info);
    const r = nm.report, ref = r.refinement || {};
    status(`estimated from ${r.roi.mask_pixels} pixels, light from ${r.light_source}`
      + (ref.ran ? `, height scale ${ref.height_scale.toFixed(2)}, normals moved ${ref.mean_change_deg.toFixed(1)}° by the shading` : "")
      + ` (${r.seconds.total.toFixed(2)} s). Warp it as usual; "normals" in View shows them.`);
  } catch (err) {
    status(err.message, "error");
  } finally {
    nm.busy = false;
    busy.hidden = true;
    hint();
  }
}

// -- wiring ---------------------------------------------------------------------------

$("#btn-silhouette").addEventListener("click", () => setActive(!nm.active));
document.querySelectorAll('input[name="sil-mode"]').forEach((r) => r.addEventListener("change", () => {
  nm.erase = $('input[name="sil-mode"]:checked').value === "erase";
  if (!nm.active) setActive(true); else A.render();
}));
$("#sil-radius").addEventListener("change", (e) => {
  const v = parseFloat(e.target.value);
  if (Number.isFinite(v) && v > 0) nm.radius = v; else e.target.value = nm.radius;
  A.render();
});
$("#btn-sil-clear").addEventListener("click", () => {
  const c = maskCanvas();
  if (c) c.getContext("2d").clearRect(0, 0, c.width, c.height);
  nm.painted = false;
  status("");
  A.render();
});
$("#btn-estimate").addEventListener("click", estimate);
// another tool hands the pointer back to main.js
document.querySelectorAll("#tools button").forEach((b) => b.addEventListener("click", () => { if (nm.active) setActive(false); }));
window.addEventListener("keydown", (e) => {
  const typing = (e.target instanceof HTMLInputElement && ["text", "number"].includes(e.target.type))
    || e.target instanceof HTMLSelectElement;
  if (typing || e.ctrlKey || e.metaKey || e.altKey || [...document.querySelectorAll("dialog")].some((d) => d.open)) return;
  const k = e.key.toLowerCase();
  if (k === "n") setActive(!nm.active);
  else if ("rlgkpihe".includes(k) && k.length === 1 && nm.active) setActive(false);
});
// the hint follows the open picture (main.js names each one in the page's title)
new MutationObserver(hint).observe(document.querySelector("title"), { childList: true, characterData: true, subtree: true });
hint();
