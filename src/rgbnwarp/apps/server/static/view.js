// View transform and light-widget geometry: pure functions, no DOM.
//
// Conventions: image points are [x, y] pixels with the centre of pixel
// [row, col] at (x = col, y = row). The picture is drawn with its pixel (0, 0)
// covering canvas [tx, tx + scale) x [ty, ty + scale), so the centre of pixel c
// sits at canvas x = tx + (c + 0.5) * scale; hence the 0.5 offsets below.
// Light directions are in the normal frame: x right, y UP, z toward the viewer.

/** The transform that shows a w x h picture whole and centred in a cw x ch canvas. */
export function fitView(w, h, cw, ch, margin = 16) {
  const scale = Math.max(1e-3, Math.min((cw - 2 * margin) / w, (ch - 2 * margin) / h));
  return { scale, tx: (cw - w * scale) / 2, ty: (ch - h * scale) / 2 };
}

export function screenToImage(v, sx, sy) {
  return [(sx - v.tx) / v.scale - 0.5, (sy - v.ty) / v.scale - 0.5];
}

export function imageToScreen(v, x, y) {
  return [v.tx + (x + 0.5) * v.scale, v.ty + (y + 0.5) * v.scale];
}

/** Zoom by `factor` keeping the image point under screen (sx, sy) in place. */
export function zoomAt(v, sx, sy, factor, minScale = 0.05, maxScale = 64) {
  const scale = Math.min(maxScale, Math.max(minScale, v.scale * factor));
  const f = scale / v.scale;
  return { scale, tx: sx - (sx - v.tx) * f, ty: sy - (sy - v.ty) * f };
}

export function panBy(v, dx, dy) {
  return { ...v, tx: v.tx + dx, ty: v.ty + dy };
}

/**
 * Light direction (unit, z >= 0) for a point of the widget's disc: (u, v) in
 * [-1, 1] with u right and v DOWN on screen (so v = -y). Points outside the
 * disc are pulled onto its rim (a grazing light).
 */
export function discToDirection(u, v) {
  let x = u, y = -v;
  const r = Math.hypot(x, y);
  if (r > 1) { x /= r; y /= r; }
  const z = Math.sqrt(Math.max(0, 1 - x * x - y * y));
  return [x, y, z];
}

/** The widget point (u right, v down, in [-1, 1]) of a light direction. */
export function directionToDisc(d) {
  const n = Math.hypot(d[0], d[1], d[2]) || 1;
  return [d[0] / n, -d[1] / n];
}

/** Azimuth (degrees, counter-clockwise from +x on screen) and elevation (degrees above the picture plane). */
export function azimuthElevation(d) {
  const n = Math.hypot(d[0], d[1], d[2]) || 1;
  const az = (Math.atan2(d[1], d[0]) * 180) / Math.PI;
  const el = (Math.asin(Math.max(-1, Math.min(1, d[2] / n))) * 180) / Math.PI;
  return [(az + 360) % 360, el];
}

/**
 * The light widget's sphere at one point: 8-bit [r, g, b] for the direct light's cosine
 * `lam` (>= 0) under a light of colour `color` ([r, g, b] factors on the direct light;
 * null: white). A grey base stands for the ambient, so the unlit side stays visible.
 */
export function sphereShade(lam, color) {
  const c = color || [1, 1, 1];
  return c.map((k) => Math.min(255, Math.round(40 + 200 * lam * k)));
}
