// The editor's stroke model: pure functions on plain objects, no DOM.
//
// Conventions: every point is [x, y] in image pixels, x = column, y = row (down);
// the centre of pixel [row, col] is at (x = col, y = row), as in the sketch file
// and the rest of rgbnwarp. States are never mutated: every edit returns a new
// state, so that the undo history can keep references to old ones.
//
// A state is
//   { steps: [Step, ...], active: index of the step being drawn,
//     light: { highlight: [stroke, ...], midtone: [stroke, ...], brush_radius },
//     new_light: null | [x, y, z] (the light widget's direction: relight the whole result) }
// and a Step is
//   { roi: stroke | null, target: stroke | null, target_closed: bool,
//     skeletons: [{source, target}], pending_source: stroke | null,
//     split_points: [[x, y], ...], pins: [{source: [x, y], target: [x, y]}], fixed: "auto" | ... }
// where a stroke is an array of [x, y] points. `pending_source` holds a skeleton's
// source curve until its target is drawn; it is not part of the sketch file. A pin is one
// skeleton sample: the picture at `source` is carried to `target` (equal: it holds still).

export const FORMAT = "rgbnwarp.sketch";
export const VERSION = 1;

/** A step with nothing drawn yet. */
export function emptyStep() {
  return {
    roi: null, target: null, target_closed: false, skeletons: [],
    pending_source: null, split_points: [], pins: [], fixed: "auto",
  };
}

/** The state of an empty sketch: one empty step, no light strokes, no new light. */
export function emptyState(brushRadius = 2.0) {
  return { steps: [emptyStep()], active: 0, light: { highlight: [], midtone: [], brush_radius: brushRadius }, new_light: null };
}

function replaceStep(state, index, step) {
  const steps = state.steps.slice();
  steps[index] = step;
  return { ...state, steps };
}

function activeStep(state) {
  return state.steps[state.active];
}

/** Round to 1/100 px so that the file stays small and diffs stay readable. */
function round2(v) {
  return Math.round(v * 100) / 100;
}

/**
 * Clean a freehand stroke: round coordinates and drop points closer than
 * `minSpacing` pixels to the previous kept point (pointer events often repeat
 * positions). The last point is always kept so the stroke ends where the hand did.
 */
export function cleanStroke(points, minSpacing = 0.25) {
  const out = [];
  for (const p of points) {
    const q = [round2(p[0]), round2(p[1])];
    if (!Number.isFinite(q[0]) || !Number.isFinite(q[1])) continue;
    if (out.length && Math.hypot(q[0] - out[out.length - 1][0], q[1] - out[out.length - 1][1]) < minSpacing) continue;
    out.push(q);
  }
  if (points.length > 1 && out.length) {
    const last = points[points.length - 1];
    const q = [round2(last[0]), round2(last[1])];
    const tail = out[out.length - 1];
    if ((q[0] !== tail[0] || q[1] !== tail[1]) && Number.isFinite(q[0]) && Number.isFinite(q[1])) {
      if (out.length > 1) out[out.length - 1] = q; else out.push(q);
    }
  }
  return out;
}

/** Length of a polyline in pixels. */
export function strokeLength(points) {
  let s = 0;
  for (let i = 1; i < points.length; i++) s += Math.hypot(points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1]);
  return s;
}

/** Distance from point p to the segment a-b. */
export function segmentDistance(p, a, b) {
  const dx = b[0] - a[0], dy = b[1] - a[1];
  const len2 = dx * dx + dy * dy;
  let t = len2 > 0 ? ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2 : 0;
  t = Math.max(0, Math.min(1, t));
  return Math.hypot(p[0] - (a[0] + t * dx), p[1] - (a[1] + t * dy));
}

/** Distance from p to a polyline (closed: the last point joins the first). */
export function polylineDistance(p, points, closed = false) {
  if (!points || points.length === 0) return Infinity;
  if (points.length === 1) return Math.hypot(p[0] - points[0][0], p[1] - points[0][1]);
  let best = Infinity;
  for (let i = 1; i < points.length; i++) best = Math.min(best, segmentDistance(p, points[i - 1], points[i]));
  if (closed) best = Math.min(best, segmentDistance(p, points[points.length - 1], points[0]));
  return best;
}

/** The point of a polyline nearest to p, and its distance: {point, distance}. */
export function projectOnPolyline(p, points, closed = false) {
  let best = { point: null, distance: Infinity };
  const n = points ? points.length : 0;
  const segs = closed ? n : n - 1;
  for (let i = 0; i < segs; i++) {
    const a = points[i], b = points[(i + 1) % n];
    const dx = b[0] - a[0], dy = b[1] - a[1], len2 = dx * dx + dy * dy;
    const t = len2 > 0 ? Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2)) : 0;
    const q = [a[0] + t * dx, a[1] + t * dy];
    const d = Math.hypot(p[0] - q[0], p[1] - q[1]);
    if (d < best.distance) best = { point: q, distance: d };
  }
  if (n === 1) best = { point: points[0], distance: Math.hypot(p[0] - points[0][0], p[1] - points[0][1]) };
  return best;
}

/**
 * Where a split point clicked at p goes: onto the ROI boundary or onto L
 * (whichever is nearer) when one is within `snap` px, else p itself.
 */
export function snapSplitPoint(step, p, snap) {
  const hits = [];
  if (step.roi) hits.push(projectOnPolyline(p, step.roi, true));
  if (step.target) hits.push(projectOnPolyline(p, step.target, step.target_closed));
  hits.sort((a, b) => a.distance - b.distance);
  return hits.length && hits[0].distance <= snap ? hits[0].point : p;
}

/**
 * Commit one drawn stroke with a tool; returns the new state.
 *
 * tool: "roi" (closed freehand; replaces the step's ROI), "target" (the curve L;
 * replaces it; closed when its ends are within `closeDistance` px), "skeleton"
 * (first stroke: source, second: target of the pair), "split" (a split point;
 * only the stroke's first point counts; it snaps onto the ROI or L within
 * `snap` px), "highlight" / "midtone" (light strokes).
 * Strokes too short to mean anything return the state unchanged.
 */
export function applyStroke(state, tool, rawPoints, { closeDistance = 4, snap = 0 } = {}) {
  const step = activeStep(state);
  const first = rawPoints.slice(0, 1).map((p) => snapSplitPoint(step, p, snap));
  const points = tool === "split" ? cleanStroke(first) : cleanStroke(rawPoints);
  if (points.length === 0) return state;
  switch (tool) {
    case "roi":
      if (points.length < 3) return state;
      return replaceStep(state, state.active, { ...step, roi: points });
    case "target": {
      if (points.length < 2) return state;
      const ends = Math.hypot(points[0][0] - points[points.length - 1][0], points[0][1] - points[points.length - 1][1]);
      const closed = points.length >= 3 && ends <= closeDistance && strokeLength(points) > 4 * closeDistance;
      return replaceStep(state, state.active, { ...step, target: points, target_closed: closed });
    }
    case "skeleton":
      if (points.length < 2) return state;
      if (step.pending_source === null) return replaceStep(state, state.active, { ...step, pending_source: points });
      return replaceStep(state, state.active, {
        ...step, pending_source: null, skeletons: [...step.skeletons, { source: step.pending_source, target: points }],
      });
    case "split":
      return replaceStep(state, state.active, { ...step, split_points: [...step.split_points, points[0]] });
    case "highlight":
    case "midtone":
      return { ...state, light: { ...state.light, [tool]: [...state.light[tool], points] } };
    default:
      throw new Error(`unknown tool ${tool}`);
  }
}

/**
 * Every erasable element of the state with its distance to p, nearest first.
 * Elements are {kind, step, index, distance}; kind is one of roi, target,
 * skeleton, pending_source, split, pin, highlight, midtone.
 */
export function elementsNear(state, p) {
  const found = [];
  state.steps.forEach((s, k) => {
    if (s.roi) found.push({ kind: "roi", step: k, index: 0, distance: polylineDistance(p, s.roi, true) });
    if (s.target) found.push({ kind: "target", step: k, index: 0, distance: polylineDistance(p, s.target, s.target_closed) });
    s.skeletons.forEach((sk, i) => found.push({
      kind: "skeleton", step: k, index: i,
      distance: Math.min(polylineDistance(p, sk.source), polylineDistance(p, sk.target)),
    }));
    if (s.pending_source) found.push({ kind: "pending_source", step: k, index: 0, distance: polylineDistance(p, s.pending_source) });
    s.split_points.forEach((q, i) => found.push({ kind: "split", step: k, index: i, distance: Math.hypot(p[0] - q[0], p[1] - q[1]) }));
    (s.pins || []).forEach((q, i) => found.push({
      kind: "pin", step: k, index: i,
      distance: Math.min(Math.hypot(p[0] - q.target[0], p[1] - q.target[1]), Math.hypot(p[0] - q.source[0], p[1] - q.source[1])),
    }));
  });
  for (const kind of ["highlight", "midtone"]) {
    state.light[kind].forEach((st, i) => found.push({ kind, step: -1, index: i, distance: polylineDistance(p, st) }));
  }
  found.sort((a, b) => a.distance - b.distance);
  return found;
}

/**
 * Erase the element nearest to p if it lies within `tolerance` px. Curves of the
 * active step and light strokes are preferred over other steps' curves at equal
 * distance, since those are the ones drawn on screen in full colour.
 */
export function eraseAt(state, p, tolerance) {
  const hits = elementsNear(state, p).filter((e) => e.distance <= tolerance && (e.step === -1 || e.step === state.active));
  if (hits.length === 0) return state;
  return removeElement(state, hits[0]);
}

/**
 * The state without one element ({kind, step, index} as elementsNear gives them;
 * kind "source" is a skeleton pair's source: the pair goes). Unchanged when there is no such element.
 */
export function removeElement(state, e) {
  if (!e) return state;
  if (e.kind === "highlight" || e.kind === "midtone") {
    if (!state.light[e.kind][e.index]) return state;
    const list = state.light[e.kind].filter((_, i) => i !== e.index);
    return { ...state, light: { ...state.light, [e.kind]: list } };
  }
  const s = state.steps[e.step];
  if (!s) return state;
  const has = {
    roi: !!s.roi, target: !!s.target, skeleton: !!s.skeletons[e.index], source: !!s.skeletons[e.index],
    pending_source: !!s.pending_source, split: !!s.split_points[e.index], pin: !!(s.pins || [])[e.index],
  };
  if (!has[e.kind]) return state;
  const pairs = s.skeletons.filter((_, i) => i !== e.index);
  const edits = {
    roi: { roi: null },
    target: { target: null, target_closed: false },
    skeleton: { skeletons: pairs },
    source: { skeletons: pairs },
    pending_source: { pending_source: null },
    split: { split_points: s.split_points.filter((_, i) => i !== e.index) },
    pin: { pins: s.pins.filter((_, i) => i !== e.index) },
  };
  return replaceStep(state, e.step, { ...s, ...edits[e.kind] });
}

// -- pins: points held still or carried (one skeleton sample each) ---------------------

/** Whether p lies inside the closed polygon `pts` (even-odd rule). */
export function insidePolygon(p, pts) {
  if (!pts || pts.length < 3) return false;
  let inside = false;
  for (let i = 0, j = pts.length - 1; i < pts.length; j = i++) {
    const a = pts[i], b = pts[j];
    if ((a[1] > p[1]) !== (b[1] > p[1]) && p[0] < a[0] + ((p[1] - a[1]) * (b[0] - a[0])) / (b[1] - a[1])) inside = !inside;
  }
  return inside;
}

/** The active step with a pin that holds p still (source = target = p), or the state
 * unchanged when p is not inside the step's ROI (a pin holds a point of the region). */
export function addPin(state, p) {
  const step = activeStep(state);
  if (!insidePolygon(p, step.roi)) return state;
  const q = [round2(p[0]), round2(p[1])];
  return replaceStep(state, state.active, { ...step, pins: [...(step.pins || []), { source: q, target: q }] });
}

/** The active step with pin `index` carried to `target` (its source stays). */
export function movePin(state, index, target) {
  const step = activeStep(state);
  const pin = (step.pins || [])[index];
  if (!pin) return state;
  const pins = step.pins.slice();
  pins[index] = { source: pin.source, target: [round2(target[0]), round2(target[1])] };
  return replaceStep(state, state.active, { ...step, pins });
}

/** The index of the active step's pin whose target (or source) lies within `tolerance` of p, or -1. */
export function pinAt(step, p, tolerance) {
  let best = -1, bd = Infinity;
  (step.pins || []).forEach((q, i) => {
    const d = Math.min(Math.hypot(p[0] - q.target[0], p[1] - q.target[1]), Math.hypot(p[0] - q.source[0], p[1] - q.source[1]) + 1e-6);
    if (d <= tolerance && d < bd) { best = i; bd = d; }
  });
  return best;
}

// -- the new light (global relighting), part of the work --------------------------------

/** The state with the new light's direction (null: relight under the estimated light only). */
export function setNewLight(state, direction) {
  const d = direction ? direction.map((v) => Math.round(v * 1e6) / 1e6) : null;
  const same = (state.new_light || null) === d || (state.new_light && d && state.new_light.every((v, i) => v === d[i]));
  return same ? state : { ...state, new_light: d };
}

/**
 * Drag-edit the target curve L: points near `anchor` move by `delta` with a
 * smooth (cosine) fall-off that reaches zero at `radius` px, so an edit bends L
 * instead of kinking it. Returns the state unchanged when there is no L.
 */
export function dragTarget(state, anchor, delta, radius) {
  const step = activeStep(state);
  if (!step.target || radius <= 0) return state;
  const moved = step.target.map((q) => {
    const d = Math.hypot(q[0] - anchor[0], q[1] - anchor[1]);
    if (d >= radius) return q;
    const w = 0.5 * (1 + Math.cos((Math.PI * d) / radius));
    return [round2(q[0] + w * delta[0]), round2(q[1] + w * delta[1])];
  });
  return replaceStep(state, state.active, { ...step, target: moved });
}

// -- direct manipulation: handles on the curves ---------------------------------

/**
 * The curve a handle or drag refers to: {kind: "roi" | "target" | "source" |
 * "skeleton", index} (index: the skeleton pair; "skeleton" is its target curve).
 * Returns {points, closed} of the active step, or null.
 */
export function curveOf(step, ref) {
  if (ref.kind === "roi") return step.roi ? { points: step.roi, closed: true } : null;
  if (ref.kind === "target") return step.target ? { points: step.target, closed: step.target_closed } : null;
  const sk = step.skeletons[ref.index];
  if (!sk) return null;
  return { points: ref.kind === "source" ? sk.source : sk.target, closed: false };
}

function withCurve(step, ref, points) {
  if (ref.kind === "roi") return { ...step, roi: points };
  if (ref.kind === "target") return { ...step, target: points };
  const skeletons = step.skeletons.slice();
  skeletons[ref.index] = { ...skeletons[ref.index], [ref.kind === "source" ? "source" : "target"]: points };
  return { ...step, skeletons };
}

/**
 * The handles of the active step, in image pixels: the ends of L and of the
 * skeletons' curves (targets and sources), and points spread along L, the ROI
 * and the skeleton curves every `spacing` px of arc (at least one per curve).
 * Each is {kind, index, point, end}: `end` is "start", "end" or null; kind is
 * "roi", "target", "skeleton" (a pair's target curve) or "source" (its source).
 * A source's handles come after its target's, so that where the two coincide
 * (a joint that stays) the target is the one picked up.
 */
export function handles(step, spacing) {
  const out = [];
  const along = (ref, pts, closed) => {
    const len = strokeLength(pts) + (closed ? Math.hypot(pts[0][0] - pts[pts.length - 1][0], pts[0][1] - pts[pts.length - 1][1]) : 0);
    const n = Math.max(1, Math.round(len / spacing));
    const ring = closed ? [...pts, pts[0]] : pts;
    let k = 0, acc = 0;
    for (let i = 1; i < ring.length && k < n; i++) {
      const seg = Math.hypot(ring[i][0] - ring[i - 1][0], ring[i][1] - ring[i - 1][1]);
      while (k < n && acc + seg >= (k + (closed ? 0 : 0.5)) * (len / n)) {
        const t = seg > 0 ? ((k + (closed ? 0 : 0.5)) * (len / n) - acc) / seg : 0;
        out.push({ ...ref, end: null, point: [ring[i - 1][0] + t * (ring[i][0] - ring[i - 1][0]), ring[i - 1][1] + t * (ring[i][1] - ring[i - 1][1])] });
        k++;
      }
      acc += seg;
    }
  };
  if (step.roi && step.roi.length > 2) along({ kind: "roi", index: 0 }, step.roi, true);
  if (step.target && step.target.length > 1) {
    along({ kind: "target", index: 0 }, step.target, step.target_closed);
    if (!step.target_closed) {
      out.push({ kind: "target", index: 0, end: "start", point: step.target[0] });
      out.push({ kind: "target", index: 0, end: "end", point: step.target[step.target.length - 1] });
    }
  }
  step.skeletons.forEach((sk, i) => {
    if (sk.target.length > 1) {
      along({ kind: "skeleton", index: i }, sk.target, false);
      out.push({ kind: "skeleton", index: i, end: "start", point: sk.target[0] });
      out.push({ kind: "skeleton", index: i, end: "end", point: sk.target[sk.target.length - 1] });
    }
  });
  step.skeletons.forEach((sk, i) => {
    if (sk.source.length > 1) {
      along({ kind: "source", index: i }, sk.source, false);
      out.push({ kind: "source", index: i, end: "start", point: sk.source[0] });
      out.push({ kind: "source", index: i, end: "end", point: sk.source[sk.source.length - 1] });
    }
  });
  return out;
}

/** The handle within `tolerance` px of p (ends first, then the nearest), or null. */
export function handleAt(step, p, spacing, tolerance) {
  let best = null;
  for (const h of handles(step, spacing)) {
    const d = Math.hypot(h.point[0] - p[0], h.point[1] - p[1]) - (h.end ? tolerance * 0.5 : 0);
    if (d <= tolerance && (!best || d < best.d)) best = { ...h, d };
  }
  return best;
}

/**
 * Drag a curve of the active step: points near `anchor` move by `delta` with
 * the cosine fall-off of dragTarget (zero at `radius` px from the anchor).
 * A curve's end (`end` = "start" | "end") moves with the
 * fall-off measured along the curve from that end, so the other end stays; with
 * `snap` > 0 a dragged end of L or of a skeleton lands on the ROI when it comes
 * within `snap` px of it.
 */
export function dragCurve(state, ref, anchor, delta, radius, { end = null, snap = 0 } = {}) {
  const step = activeStep(state);
  const c = curveOf(step, ref);
  if (!c || radius <= 0) return state;
  const pts = c.points;
  let weights;
  if (end) {
    // fall-off along the curve from the dragged end
    const n = pts.length, w = new Array(n).fill(0);
    let s = 0;
    for (let j = 0; j < n; j++) {
      const i = end === "start" ? j : n - 1 - j;
      if (j) { const q = end === "start" ? pts[i - 1] : pts[i + 1]; s += Math.hypot(pts[i][0] - q[0], pts[i][1] - q[1]); }
      w[i] = s >= radius ? 0 : 0.5 * (1 + Math.cos((Math.PI * s) / radius));
    }
    weights = w;
  } else {
    weights = pts.map((q) => {
      const d = Math.hypot(q[0] - anchor[0], q[1] - anchor[1]);
      return d >= radius ? 0 : 0.5 * (1 + Math.cos((Math.PI * d) / radius));
    });
  }
  let d = delta;
  if (end && snap > 0 && step.roi && ref.kind !== "roi") {
    const tip = end === "start" ? pts[0] : pts[pts.length - 1];
    const hit = projectOnPolyline([tip[0] + delta[0], tip[1] + delta[1]], step.roi, true);
    if (hit.distance <= snap) d = [hit.point[0] - tip[0], hit.point[1] - tip[1]];
  }
  const moved = pts.map((q, i) => (weights[i] > 0 ? [round2(q[0] + weights[i] * d[0]), round2(q[1] + weights[i] * d[1])] : q));
  return replaceStep(state, state.active, withCurve(step, ref, moved));
}

// -- grabbing any point of a curve (direct manipulation, as in Puppet Warp) -------------------

const GRAB_ORDER = { target: 0, skeleton: 1, roi: 2, source: 3 };

/**
 * The point of the active step's curves nearest to p within `tolerance` px, or null:
 * {kind, index, point, i, t, end, distance}: the point lies on segment i (vertex i to the next) at
 * t in [0, 1]; `end` is "start" / "end" when it is within `tolerance` of an open curve's end
 * (L, a skeleton's target or source), else null. `kinds` limits the curves looked at. On a tie
 * L wins over a skeleton, which wins over the ROI (L's feet lie on the ROI). A point within
 * `vertexSnap` px of a vertex is that vertex.
 */
export function grabCurve(step, p, tolerance, kinds = null, vertexSnap = 0) {
  const curves = [];
  if (step.roi && step.roi.length > 2) curves.push({ kind: "roi", index: 0, points: step.roi, closed: true });
  if (step.target && step.target.length > 1) curves.push({ kind: "target", index: 0, points: step.target, closed: step.target_closed });
  step.skeletons.forEach((sk, i) => {
    if (sk.target.length > 1) curves.push({ kind: "skeleton", index: i, points: sk.target, closed: false });
    if (sk.source.length > 1) curves.push({ kind: "source", index: i, points: sk.source, closed: false });
  });
  let best = null;
  for (const c of curves) {
    if (kinds && !kinds.includes(c.kind)) continue;
    const pts = c.points, n = pts.length, segs = c.closed ? n : n - 1;
    for (let i = 0; i < segs; i++) {
      const a = pts[i], b = pts[(i + 1) % n];
      const dx = b[0] - a[0], dy = b[1] - a[1], len2 = dx * dx + dy * dy;
      const t = len2 > 0 ? Math.max(0, Math.min(1, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2)) : 0;
      const q = [a[0] + t * dx, a[1] + t * dy];
      const d = Math.hypot(p[0] - q[0], p[1] - q[1]);
      if (d > tolerance) continue;
      if (!best || d < best.distance - 1e-9 || (Math.abs(d - best.distance) <= 1e-9 && GRAB_ORDER[c.kind] < GRAB_ORDER[best.kind])) {
        best = { kind: c.kind, index: c.index, point: q, i, t, end: null, distance: d, closed: c.closed };
      }
    }
  }
  // the ends of open curves come first (an end of L lies on the ROI: grabbing it there means L's end)
  for (const c of curves) {
    if (c.closed || (kinds && !kinds.includes(c.kind))) continue;
    const pts = c.points, n = pts.length;
    for (const [end, q, i, t] of [["start", pts[0], 0, 0], ["end", pts[n - 1], n - 2, 1]]) {
      const d = Math.hypot(p[0] - q[0], p[1] - q[1]);
      if (d > tolerance) continue;
      if (!best || d - 0.5 * tolerance < best.distance || (best.end && d < best.distance)) {
        best = { kind: c.kind, index: c.index, point: q.slice(), i, t, end, distance: d, closed: false };
      }
    }
  }
  if (best && best.end) return best;
  if (best && vertexSnap > 0) {
    // within `vertexSnap` px of a vertex: that vertex (no new point between two close ones)
    const pts = curveOf(step, best).points, n = pts.length;
    const a = pts[best.i], b = pts[(best.i + 1) % n];
    const da = Math.hypot(best.point[0] - a[0], best.point[1] - a[1]), db = Math.hypot(best.point[0] - b[0], best.point[1] - b[1]);
    if (Math.min(da, db) <= vertexSnap) { best.t = da <= db ? 0 : 1; best.point = (da <= db ? a : b).slice(); }
  }
  if (best && !best.closed) {
    const pts = curveOf(step, best).points;
    const a = pts[0], z = pts[pts.length - 1];
    const da = Math.hypot(p[0] - a[0], p[1] - a[1]), dz = Math.hypot(p[0] - z[0], p[1] - z[1]);
    if (Math.min(da, dz) <= tolerance) best.end = da <= dz ? "start" : "end";
  }
  return best;
}

/** Arc positions (px from the first point) of a polyline's vertices; closed: plus the closing side. */
function arcPositions(pts, closed) {
  const s = [0];
  for (let i = 1; i < pts.length; i++) s.push(s[i - 1] + Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]));
  const total = s[s.length - 1] + (closed && pts.length > 1 ? Math.hypot(pts[0][0] - pts[pts.length - 1][0], pts[0][1] - pts[pts.length - 1][1]) : 0);
  return { s, total };
}

const falloff = (d, r) => (d >= r ? 0 : 0.5 * (1 + Math.cos((Math.PI * d) / r)));

/**
 * Drag the point of a curve that `grab` (grabCurve) names by `delta`: the point follows the pen
 * exactly (it becomes a vertex of the curve when it lies between two), and the curve around it
 * bends with a cosine fall-off measured along the curve that reaches zero `radius` px away. The
 * ends of an open curve stay where they are (the fall-off is shortened to reach them no sooner);
 * drag an end itself with dragCurve. When the ROI is dragged, L's ends that lie on it go with it,
 * so that L still starts and ends on the ROI.
 */
export function dragAt(state, grab, delta, radius) {
  const step = activeStep(state);
  const c = curveOf(step, grab);
  if (!c || !(radius > 0)) return state;
  const n = c.points.length;
  let pts = c.points, k;
  if (grab.t <= 1e-6) k = grab.i;
  else if (grab.t >= 1 - 1e-6) k = (grab.i + 1) % n;
  else {
    pts = [...pts.slice(0, grab.i + 1), [round2(grab.point[0]), round2(grab.point[1])], ...pts.slice(grab.i + 1)];
    k = grab.i + 1;
  }
  const { s, total } = arcPositions(pts, c.closed);
  let r = radius;
  if (c.closed) r = Math.min(r, 0.5 * total);
  else r = Math.max(1e-6, Math.min(r, s[k], total - s[k]));
  const dist = (j) => {
    const d = Math.abs(s[j] - s[k]);
    return c.closed ? Math.min(d, total - d) : d;
  };
  const moved = pts.map((q, j) => {
    const w = j === k ? 1 : falloff(dist(j), r);
    return w > 0 ? [round2(q[0] + w * delta[0]), round2(q[1] + w * delta[1])] : q;
  });
  let next = withCurve(step, grab, moved);
  if (grab.kind === "roi" && step.target && !step.target_closed) {
    // L's feet on the ROI move as the ROI does where they stand
    let L = step.target;
    for (const e of ["start", "end"]) {
      const tip = e === "start" ? L[0] : L[L.length - 1];
      const hit = projectOnPolyline(tip, pts, true);
      if (hit.distance > 0.5) continue;
      // the arc position of the foot: along the segment it projects onto
      let best = { d: Infinity, sf: 0 };
      for (let j = 0; j < pts.length; j++) {
        const a = pts[j], b = pts[(j + 1) % pts.length];
        const seg = Math.hypot(b[0] - a[0], b[1] - a[1]);
        const sd = segmentDistance(tip, a, b);
        if (sd < best.d) {
          const t = seg > 0 ? Math.max(0, Math.min(1, ((tip[0] - a[0]) * (b[0] - a[0]) + (tip[1] - a[1]) * (b[1] - a[1])) / (seg * seg))) : 0;
          best = { d: sd, sf: s[j] + t * seg };
        }
      }
      const d0 = Math.abs(best.sf - s[k]);
      const w = falloff(Math.min(d0, total - d0), r);
      if (w <= 0) continue;
      const lenL = strokeLength(L);
      L = dragCurve({ ...state, steps: state.steps.map((st, i) => (i === state.active ? { ...next, target: L } : st)) },
        { kind: "target", index: 0 }, tip, [w * delta[0], w * delta[1]], Math.max(1e-6, 0.25 * lenL), { end: e }).steps[state.active].target;
    }
    next = { ...next, target: L };
  }
  return replaceStep(state, state.active, next);
}

/**
 * What a short stroke of the ROI or L tool means, so that a small drag never replaces a whole
 * curve: `length` is the stroke's length and `short` the length below which it is not a new
 * curve (both px). Returns "draw" (a new curve), "drag" (it started on the curve: reshape it
 * there) or "ignore".
 */
export function shortStroke(length, short, startedOnCurve) {
  if (length >= short) return "draw";
  return startedOnCurve ? "drag" : "ignore";
}

/**
 * Split points of a step counted by what they lie nearer to: {roi, target}.
 * The library pairs each split on the moving part of the ROI with one on L.
 */
export function splitCounts(step) {
  let roi = 0, target = 0;
  for (const p of step.split_points) {
    const dr = step.roi ? polylineDistance(p, step.roi, true) : Infinity;
    const dt = step.target ? polylineDistance(p, step.target, step.target_closed) : Infinity;
    if (dt < dr) target++; else roi++;
  }
  return { roi, target };
}

/**
 * The state to preview while L is still being drawn: when the active step's L
 * starts on the ROI boundary but its end is not (yet) within `snap` px of it, L
 * is completed, for the preview only, by the nearest point of the boundary, so
 * that the result can follow the pen. Returns the state unchanged otherwise.
 */
export function completeTargetForPreview(state, snap) {
  const step = activeStep(state);
  if (!step.roi || !step.target || step.target.length < 2 || step.target_closed) return state;
  const t = step.target;
  const start = projectOnPolyline(t[0], step.roi, true);
  const end = projectOnPolyline(t[t.length - 1], step.roi, true);
  if (start.distance > snap || end.distance <= snap) return state;
  const q = [round2(end.point[0]), round2(end.point[1])];
  return replaceStep(state, state.active, { ...step, target: [...t, q] });
}

/** Append an empty step after the others and make it active. */
export function addStep(state) {
  return { ...state, steps: [...state.steps, emptyStep()], active: state.steps.length };
}

/** Remove step k (an empty step stays when it was the only one). */
export function removeStep(state, k) {
  if (k < 0 || k >= state.steps.length) return state;
  const steps = state.steps.filter((_, i) => i !== k);
  if (steps.length === 0) steps.push(emptyStep());
  return { ...state, steps, active: Math.min(state.active > k ? state.active - 1 : state.active, steps.length - 1) };
}

export function selectStep(state, k) {
  if (k < 0 || k >= state.steps.length || k === state.active) return state;
  return { ...state, active: k };
}

export function setFixed(state, k, fixed) {
  if (k < 0 || k >= state.steps.length) return state;
  return replaceStep(state, k, { ...state.steps[k], fixed });
}

export function setBrushRadius(state, r) {
  if (!(r > 0)) return state;
  return { ...state, light: { ...state.light, brush_radius: r } };
}

function stepIsEmpty(s) {
  return !s.roi && !s.target && s.skeletons.length === 0 && s.split_points.length === 0 && !s.pending_source
    && !(s.pins && s.pins.length);
}

/** Whether the state has anything drawn at all (or a new light chosen). */
export function isEmpty(state) {
  return state.steps.every(stepIsEmpty) && state.light.highlight.length === 0 && state.light.midtone.length === 0
    && !state.new_light;
}

/**
 * The sketch file object (format rgbnwarp.sketch, version 1) for a state.
 *
 * Steps with nothing drawn are left out; partly drawn steps are kept, so that the
 * server can say what is missing. A closed L is written with its first point
 * repeated at the end, which is how the file marks a closed target curve.
 * A skeleton source still waiting for its target is not written.
 */
export function toSketch(state) {
  const steps = state.steps.filter((s) => !stepIsEmpty(s)).map((s) => {
    const out = { roi: s.roi || [], target: s.target || [] };
    if (s.target && s.target_closed) {
      const a = s.target[0], b = s.target[s.target.length - 1];
      if (a[0] !== b[0] || a[1] !== b[1]) out.target = [...s.target, a];
    }
    out.skeletons = s.skeletons.map((sk) => ({ source: sk.source, target: sk.target }));
    out.split_points = s.split_points;
    if (s.pins && s.pins.length) out.pins = s.pins.map((q) => ({ source: q.source, target: q.target }));
    out.fixed = s.fixed;
    return out;
  });
  const sketch = { format: FORMAT, version: VERSION, steps };
  const l = state.light;
  if (l.highlight.length || l.midtone.length) {
    sketch.light = { highlight: l.highlight, midtone: l.midtone, brush_radius: l.brush_radius };
  }
  if (state.new_light) sketch.new_light = { direction: state.new_light };
  return sketch;
}

/** The state for a sketch file object (the inverse of toSketch). */
export function fromSketch(sketch) {
  const steps = (sketch.steps || []).map((s) => {
    let target = s.target && s.target.length ? s.target.map((p) => [p[0], p[1]]) : null;
    let closed = false;
    if (target && target.length >= 4) {
      // Closed when the ends are within the file format's tolerance (1 px, rgbnwarp.sketch).
      const a = target[0], b = target[target.length - 1];
      if (Math.hypot(a[0] - b[0], a[1] - b[1]) <= 1.0) { closed = true; target = target.slice(0, -1); }
    }
    return {
      roi: s.roi && s.roi.length ? s.roi.map((p) => [p[0], p[1]]) : null,
      target, target_closed: closed,
      skeletons: (s.skeletons || []).map((sk) => ({ source: sk.source, target: sk.target })),
      pending_source: null,
      split_points: (s.split_points || []).map((p) => [p[0], p[1]]),
      pins: (s.pins || []).map((q) => ({ source: [q.source[0], q.source[1]], target: [q.target[0], q.target[1]] })),
      fixed: s.fixed === undefined ? "auto" : s.fixed,
    };
  });
  if (steps.length === 0) steps.push(emptyStep());
  const l = sketch.light || {};
  const d = sketch.new_light && sketch.new_light.direction;
  return {
    steps, active: 0,
    light: { highlight: l.highlight || [], midtone: l.midtone || [], brush_radius: l.brush_radius || 2.0 },
    new_light: Array.isArray(d) && d.length === 3 ? d.slice() : null,
  };
}

/**
 * A state from an older page (or an autosave) with every field today's states have: steps
 * without pins get an empty list, a state without new_light gets null.
 */
export function normalizeState(state) {
  return {
    ...state,
    steps: state.steps.map((st) => (Array.isArray(st.pins) ? st : { ...st, pins: [] })),
    new_light: Array.isArray(state.new_light) ? state.new_light : null,
  };
}

// -- the history across a reload: states share their curves, and so does the packed form -----

/**
 * A JSON-ready form of `history` that writes each curve (an array of points) and each object
 * once however many states share it (the states of a history share everything that did not
 * change): {root, table}, where an interned value is written as {"$": index into table}.
 */
export function packHistory(history) {
  const ids = new Map(), table = [];
  const isPoint = (v) => Array.isArray(v) && v.length <= 3 && v.every((x) => typeof x === "number");
  const enc = (v) => {
    if (v === null || typeof v !== "object" || isPoint(v)) return v;
    if (ids.has(v)) return { $: ids.get(v) };
    const id = table.length;
    ids.set(v, id);
    table.push(null);
    table[id] = Array.isArray(v) ? v.map(enc) : Object.fromEntries(Object.entries(v).map(([k, x]) => [k, enc(x)]));
    return { $: id };
  };
  const root = enc({ past: history.past, present: history.present, future: history.future });
  return { root, table, limit: history.limit };
}

/** The history packHistory packed (shared values shared again). */
export function unpackHistory(packed) {
  const out = new Array(packed.table.length);
  const dec = (v) => {
    if (v === null || typeof v !== "object") return v;
    if (!Array.isArray(v) && typeof v.$ === "number" && Object.keys(v).length === 1) {
      const id = v.$;
      if (out[id] === undefined) {
        const raw = packed.table[id];
        out[id] = Array.isArray(raw) ? [] : {};
        const value = Array.isArray(raw) ? raw.map(dec) : Object.fromEntries(Object.entries(raw).map(([k, x]) => [k, dec(x)]));
        if (Array.isArray(raw)) out[id].push(...value); else Object.assign(out[id], value);
      }
      return out[id];
    }
    return Array.isArray(v) ? v.slice() : v;
  };
  const h = dec(packed.root);
  return { past: h.past.map(normalizeState), present: normalizeState(h.present), future: h.future.map(normalizeState), limit: packed.limit || 200 };
}

// -- history: one entry per committed stroke ---------------------------------

/** A history holding one state. */
export function createHistory(state, limit = 200) {
  return { past: [], present: state, future: [], limit };
}

/** Record a new present state (no-op when it is the same object). */
export function commit(history, state) {
  if (state === history.present) return history;
  const past = [...history.past, history.present];
  if (past.length > history.limit) past.shift();
  return { ...history, past, present: state, future: [] };
}

export function undo(history) {
  if (history.past.length === 0) return history;
  const past = history.past.slice(0, -1);
  return { ...history, past, present: history.past[history.past.length - 1], future: [history.present, ...history.future] };
}

export function redo(history) {
  if (history.future.length === 0) return history;
  const [next, ...future] = history.future;
  return { ...history, past: [...history.past, history.present], present: next, future };
}

export const canUndo = (h) => h.past.length > 0;
export const canRedo = (h) => h.future.length > 0;

/**
 * Words for what the active step still needs, checked on the page before asking
 * the server (which reports the geometric problems).
 */
export function localHints(state) {
  const hints = [];
  state.steps.forEach((s, k) => {
    if (stepIsEmpty(s)) return;
    const name = `step ${k + 1}`;
    if (!s.roi) hints.push(`${name}: draw the region of interest (tool R) as a closed curve`);
    if (!s.target) hints.push(`${name}: draw the target curve L (tool L); it must start and end on the ROI boundary, or be closed`);
    if (s.pending_source) hints.push(`${name}: the skeleton needs its target curve; draw it with the skeleton tool (K), starting at the source's start (the arrows show each curve's direction)`);
    if (s.split_points.length) {
      const c = splitCounts(s);
      if (c.roi !== c.target) {
        hints.push(`${name}: split points pair up: each one on the ROI is carried to one on L, in the same order `
          + `along both; there are ${c.roi} on the ROI and ${c.target} on L, so add ${c.roi > c.target ? "one on L" : "one on the ROI"}`);
      }
    }
  });
  return hints;
}
