// Talking to the editor's server: the access token, JSON errors, base64 pictures. No DOM.

/** The access token from the page's URL (?token=...), sent with every API call. */
export const TOKEN = new URLSearchParams(location.search).get("token") || "";

/**
 * This page's own id (random per page load), sent with previews and Apply: the
 * server keeps each page's results apart, so two tabs never push out each
 * other's results.
 */
export const CLIENT = Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, "0")).join("");

export class ApiError extends Error {
  constructor(message, problems, status, detail) {
    super(message); this.problems = problems || []; this.status = status; this.detail = detail || {};
  }
}

/** fetch() with the token; throws ApiError with the server's words when the answer is not OK. */
export async function api(path, { method = "GET", json, body, headers = {}, keepalive = false } = {}) {
  const init = { method, keepalive, headers: { "X-RGBNWarp-Token": TOKEN, "X-RGBNWarp-Client": CLIENT, ...headers } };
  if (json !== undefined) { init.body = JSON.stringify(json); init.headers["Content-Type"] = "application/json"; }
  else if (body !== undefined) init.body = body;
  const res = await fetch(path, init);
  if (!res.ok) {
    let detail = {};
    try { detail = await res.json(); } catch (_) { /* not JSON */ }
    const message = detail.error || (typeof detail.detail === "string" ? detail.detail : `${res.status} ${res.statusText}`);
    throw new ApiError(message, detail.problems, res.status, detail);
  }
  return res;
}

/** Bytes of a base64 string (the preview's PNG travels inside its JSON answer). */
export function decodeBase64(b64) {
  if (typeof Uint8Array.fromBase64 === "function") return Uint8Array.fromBase64(b64);
  const bin = atob(b64);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);  // (Array.from with a callback is 6x slower)
  return out;
}

/** An ImageBitmap of a base64 PNG. */
export function pngToBitmap(b64) {
  return createImageBitmap(new Blob([decodeBase64(b64)], { type: "image/png" }));
}

/**
 * The answer of a preview asked for with image_format "raw" (one binary frame, see
 * rgbnwarp.apps.server.app): {data, bitmap}, data being the JSON part. The picture comes
 * as RGBA bytes, so that neither side spends time on an image codec. `times`, when
 * given, gets `body` (all bytes received) and `decoded` (the bitmap made), performance.now() ms.
 */
export async function readFrame(res, times = null) {
  const buf = await res.arrayBuffer();
  if (times) times.body = performance.now();
  const n = new DataView(buf).getUint32(0, true);
  const data = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const pixels = new Uint8ClampedArray(buf, 4 + n, data.width * data.height * 4);
  const bitmap = await createImageBitmap(new ImageData(pixels, data.width, data.height));
  if (times) times.decoded = performance.now();
  return { data, bitmap };
}
