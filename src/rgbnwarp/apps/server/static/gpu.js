// The live preview at the displayed resolution, on the GPU (WebGL2): issue 28, docs/editor-gpu.md.
//
// The server fits the field of the step being edited (server/coefficients.py, a few ms) and sends
// its coefficients with Λ's and Ω's polygons and the light; the picture's buffers come once, reduced
// by a power of two f to about the screen's resolution. Per frame, in fragment shaders:
//   lattice  the field F and its Jacobian DF, exactly (float32), at the nodes of a lattice over Λ's
//            visible part (about 8 screen px apart), as rgbnwarp.field evaluates them;
//   stencil  Λ and Ω rasterised from their polygons at the screen's pixel centres (even-odd rule);
//   Λ        per screen pixel: F and DF interpolated bilinearly between the nodes (field.on_grid
//            refines Catmull-Rom; the lattice is dense enough: docs/editor-gpu.md), W = x + F, the
//            buffers read at W (colour bilinearly; albedo, the residue split and normals from the
//            known corners only, normals carried by g(W) DW, or under the scale depth model by
//            warp_normal_scale with the step's stretch and relief), relit as light.relight_split does;
//   Γ        Ω − Λ: the server's fill (compose.fill_uncovered) once it has sent it for this sketch,
//            else a push-pull fill from the background around it;
//   band     the soft outline beyond L (compose.outline): the distance to L per screen pixel (L's
//            segments drawn as quads, the nearest kept by the depth test), the layer (as Λ) and
//            the picture under it, then coverage · layer + (1 − coverage) · under in linear light
//            with the layer's smooth shading carried (OutlineLayer.composite: the local means'
//            ratio); over the object the coverage alone (compose.object_band);
//   elsewhere the picture (under a new light: relit, known pixels only).
// The residue split (light.split_residue) is made once per picture and light by a shader too.
// A sketch of several steps reads the state after every step but the last from the server
// (/api/gpu/state, its pipeline's result reduced the same way), kept while those steps stay.
// Under the scale depth model the plan carries the step's low-passed stretch (its lattice of log s)
// and /api/gpu/relief the step's relief (transport.source_height), kept while Ω, the fixed arc and
// the steps before stay.
//
// Conventions: image points are pixel (x, y), centres at integers (README "Conventions"); a texel
// [j, i] of the reduced buffers covers pixels [j f, (j + 1) f) x [i f, (i + 1) f), its centre at
// x = (i + 0.5) f - 0.5; normals x right, y up, z to the viewer; colour linear until the output,
// which is 8-bit sRGB like the server's views.

import { api } from "./net.js";

const UNKNOWN = [0, 0, 0, 0];  // the split where nothing is known (premultiplied by known)
const BAND_BIT = 4;            // the stencil's bit of the soft outline's band (Λ: 1, Ω: 2)
const BAND_TILE = 16;          // device px a side of the tiles the band's shading passes are drawn over
const LATTICE_SCREEN_PX = 6;   // screen pixels between lattice nodes (at most LATTICE_MAX_PX image px)
const LATTICE_MAX_PX = 16;
const COEF_WIDTH = 1024;       // texels per row of the coefficient table
const MAX_TEXELS = 8 << 20;    // the reduced picture's texels at most (six float32 RGBA textures: 0.8 GB)
const SETTLE_MS = 150;         // no new plan for this long with the pen up: the exact Γ fill is fetched
// Every frame is drawn at the displayed resolution. With ?gpu_res=auto in the URL, a frame that
// takes longer than LIVE_BUDGET_MS from drawing to the next frame (software GL: SwiftShader shades
// on the CPU) makes the frames of a drag half the resolution (a quarter of the pixels) until the
// drag rests (measured: benchmarks/README.md, 2026-12-24; on the shared machine it did not help).
const LIVE_BUDGET_MS = 24;
const AUTO_RES = typeof location !== "undefined" && new URLSearchParams(location.search).get("gpu_res") === "auto";

const HEAD = `#version 300 es
precision highp float; precision highp int; precision highp sampler2D;
`;

const VS = `#version 300 es
in vec2 aPos;
uniform vec4 uXform;  // clip = aPos * uXform.xy + uXform.zw
void main() { gl_Position = vec4(aPos * uXform.xy + uXform.zw, 0.0, 1.0); }
`;

// -- shared GLSL: the shading model and the split (light/_kernels.py) --------------------------

const GLSL_LIGHT = `
uniform float uP[17];  // Lighting.params(): ambient 0-2, l = i d 3-5, h 6-8, alpha 9, K 10-12, lobe cut 13, colour 14-16
// (max(l.n, 0), lobe) of _shade_terms; (0, 0) for a zero normal
vec2 shadeTerms(vec3 n) {
  if (n == vec3(0.0)) return vec2(0.0);
  float dn = uP[3] * n.x + uP[4] * n.y + uP[5] * n.z;
  float hn = uP[6] * n.x + uP[7] * n.y + uP[8] * n.z;
  float lobe = hn > uP[13] ? pow(hn, uP[9]) : 0.0;
  return vec2(max(dn, 0.0), lobe);
}
vec3 ambientTerm(vec3 rho) { return rho * vec3(uP[0], uP[1], uP[2]); }
vec3 directTerm(vec3 rho, float dn) { return rho * dn * vec3(uP[14], uP[15], uP[16]); }
vec3 lobeTerm(float lobe) { return vec3(uP[10], uP[11], uP[12]) * lobe; }
`;

// relight_split_kernel: max(0, r_a' A + r_d' g D + r_s' S + e') with r' = 1 + c_d (r - 1), e' = c_e e
// (no branches: SwiftShader, Chromium's software GL, runs both sides of every branch)
const GLSL_RELIGHT = GLSL_LIGHT + `
uniform vec2 uCarry;  // (c_d, c_e)
uniform vec2 uGain;   // (c, q) of the direct light's view gain (GAIN only)
uniform sampler2D uShadow;    // the new light's visibility V (SHADOW only)
uniform vec2 uShadowTexel;    // 1 / (its reduction * its size)
// (x: the image point relit; V is the warped picture's, at x)
vec3 relight(vec3 rho, vec3 n, vec4 s0, vec4 s1, vec4 s2, vec2 x) {
  float dn = max(uP[3] * n.x + uP[4] * n.y + uP[5] * n.z, 0.0);
  float hn = uP[6] * n.x + uP[7] * n.y + uP[8] * n.z;
  float lobe = hn > uP[13] ? pow(max(hn, 1e-30), uP[9]) : 0.0;
#if SHADOW
  float v = texture(uShadow, (x + 0.5) * uShadowTexel).r;
  dn *= v; lobe *= v;
#endif
#if GAIN
  dn *= uGain.x * pow(max(n.z, 0.05), uGain.y);
#endif
  vec3 amb = ambientTerm(rho), dir = directTerm(rho, dn), spec = lobeTerm(lobe);
  vec3 ra = 1.0 + uCarry.x * (s0.rgb - 1.0), rd = 1.0 + uCarry.x * (s1.rgb - 1.0), rs = 1.0 + uCarry.x * (s2.rgb - 1.0);
  return max(ra * amb + rd * dir + rs * spec + uCarry.y * vec3(s0.a, s1.a, s2.a), 0.0);
}
#if DEFECT == 2
uniform float uP0[17];  // the split's own light (a changed light's defect is measured under it)
// the split relit under its own light with the view gain taken out of it (carry_defect with
// direct_gain): no visibility, the ratios and e as they are
vec3 relightOwn(vec3 rho, vec3 n, vec4 s0, vec4 s1, vec4 s2) {
  float dn = max(uP0[3] * n.x + uP0[4] * n.y + uP0[5] * n.z, 0.0);
  float hn = uP0[6] * n.x + uP0[7] * n.y + uP0[8] * n.z;
  float lobe = hn > uP0[13] ? pow(max(hn, 1e-30), uP0[9]) : 0.0;
  dn *= uGain.x * pow(max(n.z, 0.05), uGain.y);
  vec3 amb = rho * vec3(uP0[0], uP0[1], uP0[2]), dir = rho * dn * vec3(uP0[14], uP0[15], uP0[16]);
  vec3 spec = vec3(uP0[10], uP0[11], uP0[12]) * lobe;
  return max(s0.rgb * amb + s1.rgb * dir + s2.rgb * spec + vec3(s0.a, s1.a, s2.a), 0.0);
}
#endif
`;

// -- passes --------------------------------------------------------------------------------------

// The residue split of the reduced picture (split_residue_kernel), with global mode's
// unshadow_split_kernel when the light changes.
const FS_SPLIT = HEAD + GLSL_LIGHT + `
uniform sampler2D uColour, uAlbedo, uNormals, uVis;
uniform vec3 uUnshadow;  // (on, gain c, gain q)
uniform float uGainOn;
layout(location = 0) out vec4 o0;
layout(location = 1) out vec4 o1;
layout(location = 2) out vec4 o2;
layout(location = 3) out vec4 o3;  // the split's render under its light (with the gain): P
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  vec4 c = texelFetch(uColour, p, 0);
  if (c.a < 0.5) { o0 = vec4(0.0); o1 = o0; o2 = o0; o3 = vec4(c.rgb, 1.0); return; }  // (premultiplied by known: see sampleState)
  vec3 rho = texelFetch(uAlbedo, p, 0).rgb, n = texelFetch(uNormals, p, 0).xyz;
  vec2 t = shadeTerms(n);
  vec3 A = ambientTerm(rho), D = directTerm(rho, t.x), S = lobeTerm(t.y);
  vec3 ra, rd, rs, e;
  for (int ch = 0; ch < 3; ch++) {
    float amb = A[ch], dire = D[ch], spec = S[ch], I = c[ch], model = amb + dire + spec;
    float a = 1.0, d = 1.0, s = 1.0;
    if (I < model) {
      float rest = I - model;
      if (spec > 1e-9) { float take = max(rest, -spec); s = (spec + take) / spec; rest -= take; }
      if (dire > 1e-9) { float take = max(rest, -dire); d = (dire + take) / dire; rest -= take; }
      if (amb > 1e-9) { float take = max(rest, -amb); a = (amb + take) / amb; }
    } else if (spec > 1e-9 && model > 0.0) {
      s = min(1.0 + (I - model) / model, 2.0);
    }
    if (I <= 0.0) { if (amb != 0.0) a = 0.0; if (dire != 0.0) d = 0.0; if (spec != 0.0) s = 0.0; }
    ra[ch] = a; rd[ch] = d; rs[ch] = s;
    e[ch] = I - (a * amb + d * dire + s * spec);
  }
  float g = 1.0;
  if (uUnshadow.x > 0.5) {
    float v = texelFetch(uVis, p, 0).r;
    g = uGainOn > 0.5 ? uUnshadow.y * pow(max(n.z, 0.05), uUnshadow.z) : 1.0;
    for (int ch = 0; ch < 3; ch++) {
      float r = rd[ch]; bool unknown = false;
      if (v < 1.0 && r < 1.0) { if (v > 0.0 && r < v) r = r / v; else { r = 1.0; unknown = true; } }
      if (g != 1.0 && !unknown) r = r / g;
      rd[ch] = r;
      float q = rs[ch];
      if (v < 1.0 && q < 1.0) { if (v > 0.0 && q < v) q = q / v; else q = 1.0; }
      rs[ch] = q;
    }
  }
  o0 = vec4(ra, e.r); o1 = vec4(rd, e.g); o2 = vec4(rs, e.b);
  // what a changed light's first step reads for its interpolation defect (warp.run's
  // _unshadow_globally): the photo less the old light's cast shadows, the view gain kept
  o3 = vec4(max(ra * A + rd * (g * D) + rs * S + e, 0.0), 1.0);
}
`;

// F and DF (pixel units) at the lattice nodes: the Hermite–Birkhoff RBF sum of
// rgbnwarp.field._kernels in float32, in the field's normalised coordinates.
const FS_LATTICE = HEAD + `
uniform sampler2D uCoef;  // values: (ux, uy, w0, w1); Hermite: (ux, uy, a0, a1), (B00, B01, B10, B11)
uniform int uNV, uNH;
uniform vec4 uGrid;       // (u0x, u0y, du, inv_s): node (i, j) at u0 + (i, j) du (normalised)
uniform vec3 uPolyX, uPolyY;
layout(location = 0) out vec4 oA;
layout(location = 1) out vec4 oB;
vec4 coef(int k) { return texelFetch(uCoef, ivec2(k % ${COEF_WIDTH}, k / ${COEF_WIDTH}), 0); }
void main() {
  vec2 u = uGrid.xy + floor(gl_FragCoord.xy) * uGrid.z;
  float F0 = dot(uPolyX, vec3(u, 1.0)), F1 = dot(uPolyY, vec3(u, 1.0));
  float j00 = uPolyX.x, j01 = uPolyX.y, j10 = uPolyY.x, j11 = uPolyY.y;
  for (int k = 0; k < uNV; k++) {
    vec4 c = coef(k);
    vec2 d = u - c.xy;
    float r2 = dot(d, d), r = sqrt(r2), r3 = r2 * r;
    F0 += c.z * r3; F1 += c.w * r3;
    vec2 g = 3.0 * r * d;
    j00 += c.z * g.x; j01 += c.z * g.y; j10 += c.w * g.x; j11 += c.w * g.y;
  }
  for (int k = 0; k < uNH; k++) {
    vec4 c = coef(uNV + 2 * k), b = coef(uNV + 2 * k + 1);
    vec2 d = u - c.xy;
    float r2 = dot(d, d) + 1e-30, r = sqrt(r2);
    float bd0 = b.x * d.x + b.y * d.y, bd1 = b.z * d.x + b.w * d.y;
    F0 += r * (c.z * r2 - bd0); F1 += r * (c.w * r2 - bd1);
    float s0 = (3.0 * c.z * r2 - bd0) / r, s1 = (3.0 * c.w * r2 - bd1) / r;
    j00 += s0 * d.x - r * b.x; j01 += s0 * d.y - r * b.y;
    j10 += s1 * d.x - r * b.z; j11 += s1 * d.y - r * b.w;
  }
  float inv = uGrid.w;
  oA = vec4(F0, F1, j00 * inv, j01 * inv);
  oB = vec4(j10 * inv, j11 * inv, 0.0, 0.0);
}
`;

// Screen pixel -> image point, the state sampled with the transport kernels' rules
// (transport/_kernels.py: _bilinear_corners, warp_step_buffers_kernel), output encoding.
// Variants are compiled with #defines (MODE: 0 colour only, 1 relit, 2 a new light; BUFFERS,
// PREV_IS_COLOUR, LAT_LINEAR, GAIN, HAVE_FILL) rather than branched on uniforms.
const GLSL_SCREEN = `
uniform vec4 uImg;      // image x = dev.x * uImg.x + uImg.y, y = dev.y * uImg.z + uImg.w (dev: device px, top left)
uniform float uCanvasH;
uniform vec2 uSize;     // the picture (W, H)
uniform float uInvF;    // 1 / f
uniform vec2 uTexel;    // 1 / (f * the reduced buffers' size): texture coordinates of image points
uniform sampler2D uC, uR, uA, uN, uS0, uS1, uS2;  // state: colour+known, result, albedo, normals, split
uniform float uExposure;  // sRGB factor (the page's display exposure)
layout(location = 0) out vec4 oColor;
vec2 imagePoint() {
  vec2 dev = vec2(gl_FragCoord.x, uCanvasH - gl_FragCoord.y);
  return vec2(dev.x * uImg.x + uImg.y, dev.y * uImg.z + uImg.w);
}
struct Sample { vec3 colour; vec3 result; vec3 albedo; vec3 normal; vec4 s0; vec4 s1; vec4 s2; bool known; };
// The state at x, as warp_step_buffers_kernel reads it: colour and result bilinearly; albedo,
// normals and the split from the known corners only (those carrying at least half the weight),
// renormalised. The textures hold albedo, normals and split multiplied by known (0 or 1) and
// colour's alpha is known, so the hardware's bilinear filter gives the sums of the known corners'
// weighted values and weights in one fetch each; clamped to the edge texels as the kernel clamps.
Sample sampleState(vec2 x) {
  vec2 uv = (x + 0.5) * uTexel;
  Sample s;
  vec4 c = texture(uC, uv);
  s.colour = c.rgb;
#if PREV_IS_COLOUR
  s.result = c.rgb;
#else
  s.result = texture(uR, uv).rgb;
#endif
#if BUFFERS
  bool inside = x.x >= -0.5 && x.x <= uSize.x - 0.5 && x.y >= -0.5 && x.y <= uSize.y - 0.5;
  float inv = 1.0 / max(c.a, 1e-6);
  s.albedo = texture(uA, uv).rgb * inv;
  s.s0 = texture(uS0, uv) * inv; s.s1 = texture(uS1, uv) * inv; s.s2 = texture(uS2, uv) * inv;
  vec3 n = texture(uN, uv).xyz;
  float len = length(n);
  s.known = inside && c.a >= 0.5 && len > 1e-12;
  s.normal = n / max(len, 1e-30);
#endif
  return s;
}
// sRGB encoding; above the linear segment a fit in v, v^(1/2), v^(1/4), v^(1/8) (three square roots,
// cheaper than pow in software GL) within 0.011 of an 8-bit code of the exact curve
vec3 srgb(vec3 v) {
  v = clamp(v, 0.0, 1.0);
  vec3 s1 = sqrt(v), s2 = sqrt(s1), s3 = sqrt(s2);
  vec3 hi = -0.017576233 * v + 0.642405127 * s1 + 0.712065846 * s2 - 0.336851632 * s3;
  return mix(hi, 12.92 * v, vec3(lessThanEqual(v, vec3(0.0031308))));
}
void emit(vec3 linear) { oColor = vec4(clamp(srgb(linear) * uExposure, 0.0, 1.0), 1.0); }
`;

// the picture where nothing is drawn over it (under a new light: its known pixels relit)
const GLSL_IDENTITY = `
vec3 identityAt(vec2 x, out bool known) {
  Sample s = sampleState(x);
#if BUFFERS
  known = s.known;
#else
  known = false;
#endif
#if MODE == 2
  return s.known ? relight(s.albedo, s.normal, s.s0, s.s1, s.s2, x) : s.result;
#else
  return s.result;
#endif
}
`;
const FS_IDENTITY = GLSL_SCREEN + GLSL_RELIGHT + GLSL_IDENTITY + `
void main() { bool known; emit(identityAt(imagePoint(), known)); }
`;

// The scale depth model (transport/depth.py, warp_normal_scale): the low-passed stretch s at x
// (depth.Stretch: the smoothed log s on its lattice, read by the same Catmull-Rom spline and its
// gradient), the relief and the base membrane's gradient at W (SourceHeight, reduced like the
// normals: multiplied by known), the base plane's slopes.
const GLSL_DEPTH = `
#if DEPTH
uniform sampler2D uStretch;  // the smoothed log s, lattice[j, i .. i + 3] at texel (i, j): a row's 4 taps in one fetch
uniform vec4 uStretchGrid;   // (1 / h, i0 + 1, j0 + 1, 0): the spline's first tap at floor(x / h) - (i0 + 1)
uniform sampler2D uRelief;   // (rho, dm/dx, dm/drow, 1) * known, texels of the reduced picture
uniform sampler2D uBeyond;   // 1 on the surface beyond an open L's cut (its normals as read), same texels
uniform vec4 uReliefBox;     // (first texel x, y, 1 / width, 1 / height)
uniform vec2 uPlane;         // the base plane's (d/dx, d/drow)
// Catmull-Rom weights of the taps i - 1 .. i + 2 at fraction f (value; d/du): depth._catmull_rom
vec4 crValue(float f) {
  float f2 = f * f, f3 = f2 * f;
  return 0.5 * vec4(-f3 + 2.0 * f2 - f, 3.0 * f3 - 5.0 * f2 + 2.0, -3.0 * f3 + 4.0 * f2 + f, f3 - f2);
}
vec4 crSlope(float f) {
  float f2 = f * f;
  return 0.5 * vec4(-3.0 * f2 + 4.0 * f - 1.0, 9.0 * f2 - 10.0 * f, -9.0 * f2 + 8.0 * f + 1.0, 3.0 * f2 - 2.0 * f);
}
// (1 / s, d log s / dx, d log s / drow) at image point x: stretch_sample_kernel
vec3 stretchAt(vec2 x) {
  vec2 u = x * uStretchGrid.x, i = floor(u), f = u - i;
  ivec2 o = ivec2(i) - ivec2(uStretchGrid.yz), last = textureSize(uStretch, 0) - 1;
  vec4 wx = crValue(f.x), dx = crSlope(f.x), wy = crValue(f.y), dy = crSlope(f.y);
  float v = 0.0, gx = 0.0, gy = 0.0;
  for (int a = 0; a < 4; a++) {
    vec4 t = texelFetch(uStretch, clamp(o + ivec2(0, a), ivec2(0), last), 0);
    float sv = dot(wx, t), sd = dot(dx, t);
    v += wy[a] * sv; gx += wy[a] * sd; gy += dy[a] * sv;
  }
  return vec3(exp(-v), gx * uStretchGrid.x, gy * uStretchGrid.x);
}
// (relief, dm/dx, dm/drow, share) at W from the known texels (height_at: none where they carry
// less than half the weight); a read with weight on the texels beyond an open L's cut and half in
// all straddles it: 0 relief there, share = the part's weight over both (0 beyond the cut alone)
vec4 reliefAt(vec2 w) {
  vec2 uv = ((w + 0.5) * uInvF - uReliefBox.xy) * uReliefBox.zw;
  vec4 z = texture(uRelief, uv);
  float wb = texture(uBeyond, uv).r;
  if (wb > 0.0 && z.a + wb >= 0.5) return vec4(z.rgb / (z.a + wb), z.a / (z.a + wb));
  if (z.a >= 0.5) return vec4(z.rgb / z.a, 1.0);
  return vec4(0.0, 0.0, 0.0, 1.0);
}
#endif
`;

// The warped layer at image point x (Λ, and the soft band beyond L); known: relit from known buffers.
const GLSL_LAYER = `
uniform sampler2D uLatA, uLatB;
uniform vec4 uLat;      // (x0, y0, 1/h, 0): node (i, j) at (x0, y0) + (i, j) h
uniform vec2 uLatSize;  // the lattice textures' size (texels)
vec3 layerAt(vec2 x, out bool known) {
  vec2 g = (x - uLat.xy) * uLat.z;
  // F and DF between the nodes: bilinear (the lattice is dense enough: docs/editor-gpu.md)
#if LAT_LINEAR
  vec4 A = texture(uLatA, (g + 0.5) / uLatSize);
  vec2 B = texture(uLatB, (g + 0.5) / uLatSize).xy;
#else
  ivec2 i = ivec2(floor(g)); vec2 f = g - vec2(i);
  vec4 A = mix(mix(texelFetch(uLatA, i, 0), texelFetch(uLatA, i + ivec2(1, 0), 0), f.x),
               mix(texelFetch(uLatA, i + ivec2(0, 1), 0), texelFetch(uLatA, i + ivec2(1, 1), 0), f.x), f.y);
  vec2 B = mix(mix(texelFetch(uLatB, i, 0).xy, texelFetch(uLatB, i + ivec2(1, 0), 0).xy, f.x),
               mix(texelFetch(uLatB, i + ivec2(0, 1), 0).xy, texelFetch(uLatB, i + ivec2(1, 1), 0).xy, f.x), f.y);
#endif
  vec2 W = x + A.xy;
  Sample s = sampleState(W);
  known = false;
#if MODE == 0
  return s.colour;
#else
  vec3 n = s.normal;
  float j00 = 1.0 + A.z, j01 = A.w, j10 = B.x, j11 = 1.0 + B.y;  // DW = I + DF
#if DEPTH
  // z* = P + m(W) + s rho(W), homogeneous (the normal times n_z / s: warp_normal_scale)
  vec3 st = stretchAt(x);
  vec4 z = reliefAt(W);
  float q = st.x;
  if (z.w < 1.0) {
    // toward (and beyond) an open L's cut, the normal as read: s_eff = 1 + a (s - 1),
    // DW_eff = I + a (DW - I), a the part's share of the read (warp_normal_scale)
    q = q / (q + z.w * (1.0 - q));
    j00 = 1.0 + z.w * (j00 - 1.0); j01 *= z.w; j10 *= z.w; j11 = 1.0 + z.w * (j11 - 1.0);
  }
  float u0 = -n.x - n.z * (uPlane.x + (1.0 - q) * z.y), u1 = n.y - n.z * (uPlane.y + (1.0 - q) * z.z);
  float ax = -n.z * q * uPlane.x - (u0 * j00 + u1 * j10) - n.z * z.x * st.y;
  float ay = n.z * q * uPlane.y + (u0 * j01 + u1 * j11) + n.z * z.x * st.z;
  float az = n.z * q;
#else
  // g* = g(W) DW for g = (-nx/nz, ny/nz), homogeneous (warp_normal)
  float ax = n.x * j00 - n.y * j10;
  float ay = -n.x * j01 + n.y * j11;
  float az = n.z;
#endif
  float len = sqrt(ax * ax + ay * ay + az * az);
  vec3 nw = vec3(ax, ay, az) / max(len, 1e-30);
#if DEFECT
  // the interpolation defect (transport.carry_defect): what relighting the read's one normal
  // misses of the colour it mixes, carried in the additive part (a new light keeps c_e of it).
  // 1: under the plan's own light (or a global mode's unchanged one); 2: a changed light's,
  // measured under the old one against the split's render (uR) with the view gain
#if DEFECT == 2
  vec3 d = s.result - relightOwn(s.albedo, s.normal, s.s0, s.s1, s.s2);
#else
  vec3 d = s.result - relight(s.albedo, s.normal, s.s0, s.s1, s.s2, x);
#endif
  vec3 lit = relight(s.albedo, nw, s.s0 + vec4(0.0, 0.0, 0.0, d.r), s.s1 + vec4(0.0, 0.0, 0.0, d.g),
                     s.s2 + vec4(0.0, 0.0, 0.0, d.b), x);
#else
  vec3 lit = relight(s.albedo, nw, s.s0, s.s1, s.s2, x);
#endif
  known = s.known && len > 1e-12;
  return known ? lit : s.result;
#endif
}
`;
const FS_WARP = GLSL_SCREEN + GLSL_RELIGHT + GLSL_DEPTH + GLSL_LAYER + `
void main() { bool known; emit(layerAt(imagePoint(), known)); }
`;

// Γ: the server's fill (texels of the reduced picture over Γ's box: mean colour of Γ's pixels,
// their share), else the push-pull fill of the screen's background.
const GLSL_FILL = `
uniform sampler2D uFill, uPull;
uniform ivec4 uFillBox;  // texel box (x0, y0, x1, y1)
uniform vec4 uPullBox;   // device px of the push-pull texture: (x0, y0, 1/width, 1/height)
vec3 fillAt(vec2 x) {
#if HAVE_FILL
  vec2 t = (x + 0.5) * uInvF - 0.5 - vec2(uFillBox.xy);
  ivec2 n = uFillBox.zw - uFillBox.xy;
  vec2 tc = clamp(t, vec2(0.0), vec2(n - 1));
  ivec2 a = min(ivec2(floor(tc)), max(n - 2, ivec2(0))), b = min(a + 1, n - 1);
  vec2 f = tc - vec2(a);
  vec4 w = vec4((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
  vec4 c0 = texelFetch(uFill, a, 0), c1 = texelFetch(uFill, ivec2(b.x, a.y), 0);
  vec4 c2 = texelFetch(uFill, ivec2(a.x, b.y), 0), c3 = texelFetch(uFill, b, 0);
  vec4 ww = w * vec4(c0.a, c1.a, c2.a, c3.a);
  float s = ww.x + ww.y + ww.z + ww.w;
  if (s > 1e-6) return (ww.x * c0.rgb + ww.y * c1.rgb + ww.z * c2.rgb + ww.w * c3.rgb) / s;
#endif
  vec2 dev = vec2(gl_FragCoord.x, uCanvasH - gl_FragCoord.y);
  vec2 uv = (dev - uPullBox.xy) * uPullBox.zw;
  return texture(uPull, vec2(uv.x, 1.0 - uv.y)).rgb;  // (the pyramid's rows go up, as GL's)
}
`;
const FS_FILL = GLSL_SCREEN + GLSL_FILL + `
void main() { emit(fillAt(imagePoint())); }
`;

// -- the soft outline beyond L (compose.outline) -------------------------------------------------

// L's segments, each a quad reaching the band's width beyond it, every vertex with the segment's ends
const VS_SEGMENT = `#version 300 es
in vec2 aPos;
in vec4 aSeg;  // the segment (x0, y0, x1, y1), image px
uniform vec4 uXform;
flat out vec4 vSeg;
void main() { vSeg = aSeg; gl_Position = vec4(aPos * uXform.xy + uXform.zw, 0.0, 1.0); }
`;
// the distance from the pixel centre to the segment and the unit vector's absolute components from
// its nearest point (polyline_distance_kernel; on the segment: its normal); the depth test keeps
// the nearest segment's
const FS_SEGMENT = GLSL_SCREEN + `
flat in vec4 vSeg;
uniform float uReach;
void main() {
  vec2 x = imagePoint(), p = vSeg.xy, e = vSeg.zw - vSeg.xy;
  float l2 = dot(e, e);
  float t = l2 > 0.0 ? clamp(dot(x - p, e) / l2, 0.0, 1.0) : 0.0;
  vec2 d = x - (p + t * e);
  float dist = length(d);
  if (dist >= uReach) discard;
  vec2 a = dist > 1e-12 ? abs(d) / dist : (l2 > 0.0 ? abs(vec2(e.y, e.x)) / sqrt(l2) : vec2(1.0, 0.0));
  oColor = vec4(dist, a, 1.0);
  gl_FragDepth = dist / uReach;
}
`;
// The band's layer and the picture under it at the pixels outside Λ that the band reaches: the
// coverage (compose.outline.half_plane_coverage of rim - d, over the screen pixel's footprint: the
// exact area at scale 1) and the carry (carry_weight less the coverage's share); over what is known
// object the coverage alone where the layer is known too, else the picture under it is kept
// (OutlineLayer.keep_hard, compose.object_band). Drawn over the band's tiles where the distance
// pass set the stencil's band bit. Outputs (layer, 1) and (under, coverage) times the band's flag
// (the means' weights: the band is where coverage or carry is above 0), and (under, carry).
const FS_BAND = GLSL_SCREEN + GLSL_RELIGHT + GLSL_DEPTH + GLSL_LAYER + GLSL_IDENTITY + GLSL_FILL + `
uniform sampler2D uDist;
uniform vec4 uBand;  // (rim, reach, device px per image px, 0)
layout(location = 1) out vec4 oUnder;
layout(location = 2) out vec4 oCarry;
float halfPlane(float t, float ax, float ay) {
  float a = max(max(ax, ay), 1e-12), b = min(ax, ay);
  float lo = 0.5 * (a + b), mid = 0.5 * (a - b), v;
  if (b < 1e-9) v = t / a + 0.5;
  else if (t <= -mid) v = (t + lo) * (t + lo) / (2.0 * a * b);
  else if (t < mid) v = 0.5 * b / a + (t + mid) / a;
  else v = 1.0 - (lo - t) * (lo - t) / (2.0 * a * b);
  return t <= -lo ? 0.0 : t >= lo ? 1.0 : clamp(v, 0.0, 1.0);
}
void main() {
  vec4 D = texelFetch(uDist, ivec2(gl_FragCoord.xy), 0);
  float d = D.x, rim = uBand.x, reach = uBand.y;
  float a = halfPlane((rim - d) * uBand.z, D.y, D.z);
  float q = clamp((reach - d) / (0.5 * reach), 0.0, 1.0), k = q * q * (3.0 - 2.0 * q);
  float flag = a > 0.0 || k > 0.0 ? 1.0 : 0.0;  // (the band: what the means are taken over)
  float c = max(k - a, 0.0);
  vec2 x = imagePoint();
  bool lk, uk;
  vec3 layer = layerAt(x, lk);
#if UNDER_FILL
  vec3 under = fillAt(x);
  uk = false;
#else
  vec3 under = identityAt(x, uk);
#endif
  if (uk) { c = 0.0; if (!(lk && a > 0.0)) a = 0.0; }
  oColor = vec4(layer, 1.0) * flag; oUnder = vec4(under * flag, a); oCarry = vec4(under, c);
}
`;
// The band composited (OutlineLayer.composite): a layer + (1 - a) under, then where carried the
// local means' ratio (darker) or difference (brighter) of the layer and the picture under it,
// Gaussian (sigma 1 image px, to 3 sigma) over the band's pixels, normalised by the weight they hold.
const FS_BANDMIX = GLSL_SCREEN + `
uniform sampler2D uT0, uT1, uT2;
uniform float uTap;  // device px between the means' taps (one image px)
const float G[4] = float[4](1.0, 0.60653066, 0.13533528, 0.011108997);  // exp(-d^2 / 2)
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  vec4 t0 = texelFetch(uT0, p, 0), t2 = texelFetch(uT2, p, 0);
  if (t0.a < 0.5) discard;  // (not the band: Λ, or beyond it)
  float a = texelFetch(uT1, p, 0).a, c = t2.a;
  vec3 v = a * t0.rgb + (1.0 - a) * t2.rgb;
  if (c > 0.0) {
    vec2 size = vec2(textureSize(uT0, 0));
    vec4 sl = vec4(0.0);
    vec3 su = vec3(0.0);
    for (int dy = -3; dy <= 3; dy++) {
      for (int dx = -3; dx <= 3; dx++) {
        float wgt = G[abs(dx)] * G[abs(dy)];
        vec2 uv = (gl_FragCoord.xy + vec2(dx, dy) * uTap) / size;
        sl += wgt * texture(uT0, uv);
        su += wgt * texture(uT1, uv).rgb;
      }
    }
    vec3 ml = max(sl.rgb / sl.a, 0.0), mu = max(su / sl.a, 0.0);
    vec3 dark = vec3(lessThan(ml, mu));
    vec3 gain = 1.0 + c * (ml / mix(vec3(1.0), mu, dark) - 1.0);
    v = mix(v + c * (ml - mu), v * gain, dark);
  }
  emit(v);
}
`;

// push-pull: the background (a = 1) of the picture around Γ, reduced 2x2 at a time, then filled
// back level by level: a fill smooth across Γ and exact on the background.
const FS_PULL_BASE = GLSL_SCREEN + `
uniform vec4 uBase;  // device px of the texture's texel (0, 0) and device px per texel
uniform float uBaseH;
void main() {
  vec2 dev = uBase.xy + (vec2(gl_FragCoord.x, uBaseH - gl_FragCoord.y) - 0.5) * uBase.z + 0.5 * uBase.z;
  vec2 x = vec2(dev.x * uImg.x + uImg.y, dev.y * uImg.z + uImg.w);
  oColor = vec4(sampleState(x).result, 1.0);
}
`;
const FS_DOWN = HEAD + `
uniform sampler2D uSrc;
out vec4 oColor;
void main() {
  ivec2 p = 2 * ivec2(gl_FragCoord.xy), n = textureSize(uSrc, 0) - 1;
  vec4 s = texelFetch(uSrc, min(p, n), 0) + texelFetch(uSrc, min(p + ivec2(1, 0), n), 0)
         + texelFetch(uSrc, min(p + ivec2(0, 1), n), 0) + texelFetch(uSrc, min(p + ivec2(1, 1), n), 0);
  oColor = 0.25 * s;
}
`;
const FS_UP = HEAD + `
uniform sampler2D uFine, uCoarse;  // this level's premultiplied (rgb a, a); the filled level above
uniform bool uTop;
out vec4 oColor;
void main() {
  vec4 c = texelFetch(uFine, ivec2(gl_FragCoord.xy), 0);
  if (uTop) { oColor = vec4(c.a > 0.0 ? c.rgb / c.a : vec3(0.0), 1.0); return; }
  vec3 up = texture(uCoarse, gl_FragCoord.xy / vec2(textureSize(uFine, 0))).rgb;
  oColor = vec4(c.rgb + (1.0 - c.a) * up, 1.0);
}
`;
// the half-resolution frame over the canvas (premultiplied: transparent stays transparent)
const FS_COPY = HEAD + `
uniform sampler2D uSrc;  // drawn with the view's pixel (0, 0) at its top left, half the canvas's pixels
uniform float uCanvasH;
out vec4 oColor;
void main() {
  vec2 n = vec2(textureSize(uSrc, 0));
  oColor = texture(uSrc, vec2(gl_FragCoord.x / (2.0 * n.x), 1.0 - (uCanvasH - gl_FragCoord.y) / (2.0 * n.y)));
}
`;
const FS_FLAT = HEAD + `
out vec4 oColor;
uniform vec4 uValue;
void main() { oColor = uValue; }
`;

// -- WebGL helpers -----------------------------------------------------------------------------

function compile(gl, fs, vs = VS) {
  const prog = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const sh = gl.createShader(type);
    gl.shaderSource(sh, src);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(`shader: ${gl.getShaderInfoLog(sh)}`);
    gl.attachShader(prog, sh);
  }
  gl.bindAttribLocation(prog, 0, "aPos");
  if (vs !== VS) gl.bindAttribLocation(prog, 1, "aSeg");
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(`program: ${gl.getProgramInfoLog(prog)}`);
  const loc = {};
  const n = gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const info = gl.getActiveUniform(prog, i);
    const name = info.name.replace(/\[0\]$/, "");
    loc[name] = gl.getUniformLocation(prog, info.name);
  }
  return { prog, loc };
}

function texture(gl, w, h, internal, format, type, data = null, filter = gl.NEAREST) {
  const t = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, t);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, filter);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, filter);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, w, h, 0, format, type, data);
  t.width = w; t.height = h;
  return t;
}

const half = (gl, w, h, data = null, filter) => texture(gl, w, h, gl.RGBA16F, gl.RGBA, gl.HALF_FLOAT, data, filter);
// The state is float32: SwiftShader (Chromium's software GL) filters float32 textures about twice
// as fast as float16 ones (benchmarks/README.md, 2026-12-24); the server sends float16, widened here.
const full = (gl, w, h, data = null, filter) => texture(gl, w, h, gl.RGBA32F, gl.RGBA, gl.FLOAT, data && widen(data), filter);

let HALVES = null;  // float16 bits -> value
function widen(bits) {
  if (!HALVES) {
    HALVES = new Float32Array(65536);
    for (let b = 0; b < 65536; b++) {
      const s = b & 0x8000 ? -1 : 1, e = (b >> 10) & 0x1f, m = b & 0x3ff;
      HALVES[b] = e === 0 ? s * m * 2 ** -24 : e === 31 ? (m ? NaN : s * Infinity) : s * (1 + m / 1024) * 2 ** (e - 15);
    }
  }
  const out = new Float32Array(bits.length);
  for (let i = 0; i < bits.length; i++) out[i] = HALVES[bits[i]];
  return out;
}

function framebuffer(gl, textures, stencil = null) {
  const fb = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
  textures.forEach((t, i) => gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0 + i, gl.TEXTURE_2D, t, 0));
  if (stencil) gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_STENCIL_ATTACHMENT, gl.RENDERBUFFER, stencil);
  gl.drawBuffers(textures.map((_, i) => gl.COLOR_ATTACHMENT0 + i));
  const ok = gl.checkFramebufferStatus(gl.FRAMEBUFFER) === gl.FRAMEBUFFER_COMPLETE;
  gl.bindFramebuffer(gl.FRAMEBUFFER, null);
  if (!ok) throw new Error("framebuffer incomplete (float render targets are needed)");
  return fb;
}

/** {header, arrays: {name: Uint16Array of (h, w, 4) float16}} of a binary frame (coefficients.frame). */
export function parseFrame(buf) {
  const n = new DataView(buf).getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const start = 4 + n, arrays = {};
  for (const t of header.textures) arrays[t.name] = new Uint16Array(buf, start + t.offset, t.bytes / 2);
  return { header, arrays };
}

/**
 * A closed polygon with the vertices dropped that lie within `tol` of the chord of their
 * neighbours (Douglas–Peucker, iterative): the regions are rasterised from a few dozen triangles
 * instead of a thousand (a software rasteriser's set-up per triangle costs more than its pixels).
 */
export function simplify(points, tol) {
  const n = points.length;
  if (n <= 8) return points;
  // split the loop at its first point and the point farthest from it
  let far = 0, best = -1;
  for (let i = 1; i < n; i++) {
    const d = (points[i][0] - points[0][0]) ** 2 + (points[i][1] - points[0][1]) ** 2;
    if (d > best) { best = d; far = i; }
  }
  const keep = new Uint8Array(n);
  keep[0] = keep[far] = 1;
  const stack = [[0, far], [far, n]];
  const t2 = tol * tol;
  while (stack.length) {
    const [a, b] = stack.pop();
    const pa = points[a], pb = points[b % n];
    const dx = pb[0] - pa[0], dy = pb[1] - pa[1], len2 = dx * dx + dy * dy;
    let idx = -1, dmax = t2;
    for (let i = a + 1; i < b; i++) {
      const px = points[i][0] - pa[0], py = points[i][1] - pa[1];
      const c = px * dy - py * dx;
      const d = len2 > 0 ? (c * c) / len2 : px * px + py * py;
      if (d > dmax) { dmax = d; idx = i; }
    }
    if (idx >= 0) { keep[idx] = 1; stack.push([a, idx], [idx, b]); }
  }
  return points.filter((_, i) => keep[i]);
}

/** Largest power of two f (1 to 64) whose reduced picture still has a texel per screen pixel. */
export function factorFor(scale) {
  let f = 1;
  while (f < 64 && 1 / (2 * f) >= scale * 0.999) f *= 2;
  return f;
}

/** The new light's numbers in JS (pipeline.warp's global mode): Lighting.params() with the
 *  direction replaced, and light_change_carry. `p` is the estimate's params, `d` the new direction. */
export function newLight(p, d) {
  const n = Math.hypot(d[0], d[1], d[2]) || 1, dir = d.map((v) => v / n);
  const inten = Math.hypot(p[3], p[4], p[5]);
  const old = inten > 0 ? [p[3] / inten, p[4] / inten, p[5] / inten] : [0, 0, 1];
  const hv = [dir[0], dir[1], dir[2] + 1], hl = Math.hypot(...hv);
  const q = p.slice();
  for (let k = 0; k < 3; k++) { q[3 + k] = inten * dir[k]; q[6 + k] = hl > 1e-12 ? hv[k] / hl : 0; }
  const c = Math.min(1, Math.max(0, old[0] * dir[0] + old[1] * dir[1] + old[2] * dir[2]));
  return { params: q, carry: [c ** 4, c ** 8] };
}

// -- the preview -----------------------------------------------------------------------------

/**
 * The GPU preview of one editor page. `hooks`: {onPlan(plan, seq, sketchText), onError(err, seq),
 * render(), again() (ask for the preview of the current sketch again)} tell the page what the
 * server said; `picture` is the 2-D canvas the GPU's own canvas
 * is laid over. Returns null where WebGL2 with float render targets is missing (the page then
 * keeps the server's preview).
 */
export function createGpuPreview(ed, picture, hooks) {
  const canvas = document.createElement("canvas");
  canvas.id = "gpu-picture";
  const gl = canvas.getContext("webgl2", { stencil: true, depth: false, antialias: false, alpha: true,
                                            premultipliedAlpha: true, preserveDrawingBuffer: false });
  if (!gl || !gl.getExtension("EXT_color_buffer_float")) return null;
  const floatLinear = !!gl.getExtension("OES_texture_float_linear");
  let P;
  const variants = new Map();
  try {
    P = { split: compile(gl, FS_SPLIT), lattice: compile(gl, FS_LATTICE), down: compile(gl, FS_DOWN),
          up: compile(gl, FS_UP), flat: compile(gl, FS_FLAT), copy: compile(gl, FS_COPY) };
    variant("warp", { MODE: 1, BUFFERS: 1, LAT_LINEAR: 1, DEFECT: 1 });  // (the others compile when first drawn)
  } catch (err) {
    console.warn(`GPU preview off: ${err.message}`);
    return null;
  }
  // the screen passes' variants, compiled on first use: SwiftShader runs both sides of a branch
  function variant(name, defines) {
    const all = { MODE: 1, BUFFERS: 0, PREV_IS_COLOUR: 1, LAT_LINEAR: 1, GAIN: 0, SHADOW: 0, HAVE_FILL: 0, DEPTH: 0,
                  UNDER_FILL: 0, DEFECT: 0, ...defines };
    const key = name + JSON.stringify(all);
    if (!variants.has(key)) {
      const src = { identity: FS_IDENTITY, warp: FS_WARP, fill: FS_FILL, base: FS_PULL_BASE, segment: FS_SEGMENT,
                    band: FS_BAND, bandmix: FS_BANDMIX }[name];
      const defs = Object.entries(all).map(([k, v]) => `#define ${k} ${v}\n`).join("");
      variants.set(key, compile(gl, HEAD + defs + src, name === "segment" ? VS_SEGMENT : VS));
    }
    return variants.get(key);
  }
  for (const [k, v] of Object.entries({ position: "absolute", inset: "0", width: "100%", height: "100%",
                                        pointerEvents: "none", visibility: "hidden" })) canvas.style[k] = v;
  picture.after(canvas);

  const quad = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, quad);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  const polyBuf = gl.createBuffer();
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  gl.enableVertexAttribArray(0);

  const g = {
    canvas, gl,
    buffers: null,       // {session, factor, width, height, tw, th, colour, albedo, normals, hasNormals}
    loading: null,       // the factor being fetched
    split: null,         // {key, s0, s1, s2}: the split of the reduced picture under a light
    vis: null,           // {key, tex, gain}: the old light's visibility (global mode)
    prefix: null,        // {key, factor, state textures}
    prefixLoading: null,
    plan: null,          // the last plan the server sent, with its sketch text
    fill: null,          // {text, factor, box, tex}: the server's fill of the last step's Γ
    shadow: null,        // {key, factor, tex}: the new light's cast shadows (global mode, once it rests)
    light: null,         // the new light of the newest request (global mode)
    fillLoading: null,
    relief: null,        // {key, factor, box, base, tex}: the last step's relief (scale depth model)
    reliefLoading: null,
    stretch: null,       // {of: the plan's step, tex}: its low-passed stretch's lattice
    inFlight: false, pending: null, // one plan request at a time; the newest body waits
    shown: false,        // the GPU canvas shows the picture
    lattice: null, coef: null, pull: [],
    frames: [],          // [{seq, t, ms, res}] drawn frames (for the benchmark)
    res: 1,              // the resolution of the last frame (1, or 0.5 while a slow drag runs)
    paints: { 1: [], 0.5: [] },  // recent times from drawing a frame to the next one, by resolution
    slow: false,         // frames at full resolution take longer than LIVE_BUDGET_MS
    lastRequest: -1e9,   // when the page last asked for a preview (a drag or the light moving)
    errors: [],
  };

  // -- textures of the picture and the light ---------------------------------------------

  async function loadBuffers(factor, session) {
    if (g.loading === factor && g.loadingFor === session) return;
    g.loading = factor;
    g.loadingFor = session;
    try {
      const res = await api(`/api/gpu/buffers?factor=${factor}`);
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      if (g.loading !== factor || g.loadingFor !== session || ed.session !== session) return;
      const [, , tw, th] = header.box;
      const old = g.buffers;
      g.buffers = { session, factor, width: header.width, height: header.height, tw, th, hasNormals: header.has_normals,
                    colour: full(gl, tw, th, arrays.colour, gl.LINEAR), albedo: full(gl, tw, th, arrays.albedo, gl.LINEAR),
                    normals: full(gl, tw, th, arrays.normals, gl.LINEAR) };
      if (old) for (const k of ["colour", "albedo", "normals"]) gl.deleteTexture(old[k]);
      dropSplit(); dropPrefix(); dropFill(); dropRelief();
      hooks.again();  // the picture the server previewed meanwhile: now drawn here
    } catch (err) {
      g.errors.push(`buffers: ${err.message}`);
    } finally {
      if (g.loading === factor) g.loading = null;
    }
  }

  function dropSplit() {
    if (g.split) for (const k of ["s0", "s1", "s2", "p"]) gl.deleteTexture(g.split[k]);
    g.split = null;
  }
  function dropPrefix() {
    if (g.prefix) for (const t of Object.values(g.prefix.tex)) gl.deleteTexture(t);
    g.prefix = null;
  }
  const shadowKey = (plan, light) => `${plan.sketchText}|${JSON.stringify(light)}`;

  async function loadShadow(body, key) {
    if (g.shadowLoading === key) return;
    g.shadowLoading = key;
    try {
      const res = await api("/api/gpu/shadow", { method: "POST", json: { sketch: body.sketch, light_direction: body.light_direction } });
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      const [, , w, h] = header.box;
      if (g.shadow && g.shadow.tex) gl.deleteTexture(g.shadow.tex);
      g.shadow = { key, factor: header.factor, size: [w, h],
                   tex: w > 0 && h > 0 ? full(gl, w, h, arrays.visibility, gl.LINEAR) : null };
      hooks.render();
    } catch (err) {
      g.errors.push(`shadow: ${err.message}`);
    } finally {
      if (g.shadowLoading === key) g.shadowLoading = null;
    }
  }

  function dropRelief() {
    if (g.relief && g.relief.tex) { gl.deleteTexture(g.relief.tex); gl.deleteTexture(g.relief.beyond); }
    g.relief = null;
  }

  /** The last step's relief under the scale depth model (coefficients.relief_map), fetched when
   *  the plan's relief_key changes (Ω, the fixed arc, the steps before: not while L alone moves). */
  async function loadRelief(body, plan) {
    const factor = g.buffers.factor, key = `${plan.step.depth.relief_key}|${factor}`;
    if (g.reliefLoading === key) return;
    if (g.reliefLoading) { g.reliefNext = [body, plan]; return; }  // one at a time: the newest waits
    g.reliefLoading = key;
    try {
      const res = await api("/api/gpu/relief", { method: "POST", json: { ...body, factor } });
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      if (!g.buffers || g.buffers.factor !== factor) return;
      const [x0, y0, x1, y1] = header.box;
      dropRelief();
      const some = x1 > x0 && y1 > y0;
      g.relief = { key: header.key, factor, box: header.box, base: header.base,
                   tex: some ? full(gl, x1 - x0, y1 - y0, arrays.relief, gl.LINEAR) : null,
                   beyond: some ? full(gl, x1 - x0, y1 - y0, arrays.beyond, gl.LINEAR) : null };
      hooks.render();
    } catch (err) {
      g.errors.push(`relief: ${err.message}`);
      hooks.onError(err, -1);
    } finally {
      if (g.reliefLoading === key) g.reliefLoading = null;
      const next = g.reliefNext;
      g.reliefNext = null;
      if (next && next[1] === g.plan) loadRelief(...next);
    }
  }
  const haveRelief = (plan) => g.relief && g.relief.key === plan.step.depth.relief_key && g.relief.factor === g.buffers.factor;

  /** The step's stretch lattice as a texture (made once per plan's step): texel (i, j) holds
   *  lattice[j, i .. i + 3] (the last of a row repeated past its end), so that the spline's four
   *  taps along x are one fetch (software GL pays per fetch: 4 instead of 16 per pixel). */
  function stretchTexture(step) {
    if (g.stretch && g.stretch.of === step) return g.stretch.tex;
    if (g.stretch) gl.deleteTexture(g.stretch.tex);
    const d = step.depth, bytes = Uint8Array.from(atob(d.lattice), (c) => c.charCodeAt(0));
    const lat = new Float32Array(bytes.buffer), [nx, ny] = d.size, packed = new Float32Array(nx * ny * 4);
    for (let j = 0; j < ny; j++) {
      for (let i = 0; i < nx; i++) {
        for (let b = 0; b < 4; b++) packed[4 * (j * nx + i) + b] = lat[j * nx + Math.min(i + b, nx - 1)];
      }
    }
    const tex = texture(gl, nx, ny, gl.RGBA32F, gl.RGBA, gl.FLOAT, packed);
    g.stretch = { of: step, tex };
    return tex;
  }

  function dropFill() {
    if (g.fill && g.fill.tex) gl.deleteTexture(g.fill.tex);
    g.fill = null;
  }

  /** The split of the reduced picture under the plan's light (remade when the light changes). */
  function ensureSplit(plan, unshadow) {
    const b = g.buffers;
    const key = `${plan.light_key}|${unshadow ? g.vis.key : ""}|${b.factor}`;
    if (g.split && g.split.key === key) return g.split;
    dropSplit();
    const s = { key, s0: full(gl, b.tw, b.th, null, gl.LINEAR), s1: full(gl, b.tw, b.th, null, gl.LINEAR),
                s2: full(gl, b.tw, b.th, null, gl.LINEAR), p: full(gl, b.tw, b.th, null, gl.LINEAR) };
    const fb = framebuffer(gl, [s.s0, s.s1, s.s2, s.p]);
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.viewport(0, 0, b.tw, b.th);
    use(P.split, { uP: plan.lighting, uUnshadow: [unshadow ? 1 : 0, ...(unshadow ? plan.gain : [1, 0])],
                   uGainOn: unshadow ? 1 : 0 },
        { uColour: b.colour, uAlbedo: b.albedo, uNormals: b.normals, uVis: unshadow ? g.vis.tex : b.colour });
    gl.disable(gl.STENCIL_TEST);
    drawQuad([1, 1, 0, 0]);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteFramebuffer(fb);
    g.split = s;
    return s;
  }

  async function loadVisibility(body, key) {
    if (g.visLoading === key) return;
    g.visLoading = key;
    try {
      const res = await api("/api/gpu/unshadow", { method: "POST", json: { sketch: body.sketch, factor: g.buffers.factor } });
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      const [, , w, h] = header.box;
      if (g.vis) gl.deleteTexture(g.vis.tex);
      g.vis = { key, factor: header.factor, gain: header.gain, tex: full(gl, w, h, arrays.visibility) };
      const p = g.plan;  // a prefix waits for the split it is merged over
      if (p && p.prefix_key && g.body) loadPrefix(g.body, p);
      hooks.render();
    } catch (err) {
      g.errors.push(`unshadow: ${err.message}`);
    } finally {
      if (g.visLoading === key) g.visLoading = null;
    }
  }

  /** The state the last step reads: the picture's own, or the server's after the steps before it. */
  function state(plan) {
    const b = g.buffers;
    if (plan.prefix_key && g.prefix && g.prefix.key === plan.prefix_key && g.prefix.factor === b.factor) {
      return { ...g.prefix.tex, prevIsColour: false, box: g.prefix.imageBox };
    }
    const split = plan.mode === "color" || plan.mode === "none" || !plan.lighting
      ? neutralSplit() : ensureSplit(plan, plan.unshadow);
    // (a changed light's first step reads the unshadowed split's render as the result so far,
    // as warp.run does: its interpolation defect is the footprint's mix alone)
    const rendered = plan.mode === "global" && !!plan.unshadow;
    return { C: b.colour, R: rendered ? split.p : b.colour, A: b.albedo, N: b.normals, S0: split.s0, S1: split.s1,
             S2: split.s2, prevIsColour: !rendered, own: true };
  }

  let neutral = null;
  function neutralSplit() {
    if (!neutral) {
      neutral = { s0: full(gl, 1, 1, new Uint16Array([0, 0, 0, 0])) };
      neutral.s1 = neutral.s0; neutral.s2 = neutral.s0;
    }
    return neutral;
  }

  async function loadPrefix(body, plan) {
    const key = `${plan.prefix_key}|${g.buffers.factor}`;
    if (g.prefixLoading === key) return;
    if (g.prefixLoading) { g.prefixNext = [body, plan]; return; }  // one at a time: the newest waits
    if (plan.unshadow && !(g.vis && g.vis.key === plan.light_key && g.vis.factor === g.buffers.factor)) return;
    g.prefixLoading = key;
    try {
      const factor = g.buffers.factor;
      const res = await api("/api/gpu/state", { method: "POST", json: { ...body, factor } });
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      if (!g.buffers || g.buffers.factor !== factor) return;
      const b = g.buffers;
      const base = state({ ...plan, prefix_key: null });  // the picture's own, under this light
      const [x0, y0, x1, y1] = header.box;
      const tex = {};
      const names = { C: "colour", R: "result", A: "albedo", N: "normals", S0: "split0", S1: "split1", S2: "split2" };
      for (const [k, name] of Object.entries(names)) {
        tex[k] = full(gl, b.tw, b.th, null, gl.LINEAR);
        copyTexture(base[k], tex[k]);
        const data = arrays[name];
        if (data && x1 > x0 && y1 > y0) {
          gl.bindTexture(gl.TEXTURE_2D, tex[k]);
          gl.texSubImage2D(gl.TEXTURE_2D, 0, x0, y0, x1 - x0, y1 - y0, gl.RGBA, gl.FLOAT, widen(data));
        }
      }
      dropPrefix();
      const f = factor;  // the image pixels of the box's texels
      g.prefix = { key: plan.prefix_key, factor, tex,
                   imageBox: [x0 * f, y0 * f, Math.min(x1 * f, b.width) - 1, Math.min(y1 * f, b.height) - 1] };
      hooks.render();
    } catch (err) {
      g.errors.push(`state: ${err.message}`);
      hooks.onError(err, -1);
    } finally {
      if (g.prefixLoading === key) g.prefixLoading = null;
      const next = g.prefixNext;
      g.prefixNext = null;
      if (next && next[1] === g.plan) loadPrefix(...next);
    }
  }

  function copyTexture(src, dst) {
    const a = framebuffer(gl, [src]), b = framebuffer(gl, [dst]);
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, a);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, b);
    if (src.width === dst.width && src.height === dst.height) {
      gl.blitFramebuffer(0, 0, src.width, src.height, 0, 0, dst.width, dst.height, gl.COLOR_BUFFER_BIT, gl.NEAREST);
    } else {  // a 1x1 constant (the neutral split): filled
      gl.bindFramebuffer(gl.FRAMEBUFFER, b);
      gl.viewport(0, 0, dst.width, dst.height);
      use(P.flat, { uValue: UNKNOWN });
      gl.disable(gl.STENCIL_TEST);
      drawQuad([1, 1, 0, 0]);
    }
    gl.bindFramebuffer(gl.READ_FRAMEBUFFER, null);
    gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteFramebuffer(a); gl.deleteFramebuffer(b);
  }

  async function loadFill(body, text) {
    if (g.fillLoading === text) return;
    g.fillLoading = text;
    try {
      const factor = g.buffers.factor;
      const res = await api("/api/gpu/fill", { method: "POST", json: { ...body, factor } });
      const { header, arrays } = parseFrame(await res.arrayBuffer());
      // (an answer for a sketch the page has left, arriving after the newer one's, must not
      // replace it: the plan's own fill would then never be asked for again)
      if (!g.plan || g.plan.sketchText !== text) return;
      const [x0, y0, x1, y1] = header.box;
      dropFill();
      g.fill = { text, factor, box: header.box,
                 tex: x1 > x0 && y1 > y0 ? full(gl, x1 - x0, y1 - y0, arrays.fill) : null };
      g.fillFailures = 0;
      hooks.render();
    } catch (err) {
      g.errors.push(`fill: ${err.message}`);
      g.fillFailures = (g.fillFailures || 0) + 1;
      const p = g.plan;  // asked again a few times (a busy server), while the sketch is the same
      if (g.fillFailures <= 3 && p) setTimeout(() => settle(p), 4 * SETTLE_MS);
    } finally {
      if (g.fillLoading === text) g.fillLoading = null;
      const p = g.plan;  // the sketch moved on while this ran: its fill, if nobody asks for it
      if (p && p.sketchText !== text && !g.fillLoading) setTimeout(() => settle(p), SETTLE_MS);
    }
  }

  // -- drawing helpers -------------------------------------------------------------------------

  let units = 0, current = null;
  function use(prog, uniforms = {}, textures = {}) {
    gl.useProgram(prog.prog);
    current = prog;
    units = 0;
    for (const [name, t] of Object.entries(textures)) {
      const loc = prog.loc[name];
      if (loc === undefined || loc === null) continue;
      gl.activeTexture(gl.TEXTURE0 + units);
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.uniform1i(loc, units++);
    }
    for (const [name, v] of Object.entries(uniforms)) {
      const loc = prog.loc[name];
      if (loc === undefined || loc === null) continue;
      const info = typeof v;
      if (info === "boolean") gl.uniform1i(loc, v ? 1 : 0);
      else if (info === "number") gl.uniform1f(loc, v);
      else if (v.int) (v.length === 2 ? gl.uniform2iv : v.length === 4 ? gl.uniform4iv : gl.uniform1iv).call(gl, loc, v);
      else if (name === "uP" || name === "uP0") gl.uniform1fv(loc, v.map((x) => (x === null ? Infinity : x)));
      else [, gl.uniform1fv, gl.uniform2fv, gl.uniform3fv, gl.uniform4fv][v.length].call(gl, loc, v);
    }
  }
  const ints = (...v) => Object.assign(v, { int: true });
  const int1 = (prog, name, v) => { const loc = prog.loc[name]; if (loc) gl.uniform1i(loc, v); };

  function drawQuad(xform) {
    gl.bindBuffer(gl.ARRAY_BUFFER, quad);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    gl.uniform4fv(current.loc.uXform, xform);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  }

  /** Clip transform of a rectangle in device px (x0, y0, x1, y1; y down) on a target of w x h. */
  const rectXform = (r, w, h) => {
    const cx = (r[0] + r[2]) / 2, cy = (r[1] + r[3]) / 2;
    return [(r[2] - r[0]) / w, -(r[3] - r[1]) / h, 2 * cx / w - 1, 1 - 2 * cy / h];
  };

  function polygon(points, xform) {
    const data = new Float32Array(points.length * 2);
    points.forEach((p, i) => { data[2 * i] = p[0]; data[2 * i + 1] = p[1]; });
    gl.bindBuffer(gl.ARRAY_BUFFER, polyBuf);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.STREAM_DRAW);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    use(P.flat, { uValue: [0, 0, 0, 0] });
    gl.uniform4fv(P.flat.loc.uXform, xform);
    gl.drawArrays(gl.TRIANGLE_FAN, 0, points.length);
  }

  /** Λ (stencil bit 1) and Ω (bit 2, where Γ = Ω − Λ is not empty) at the target's pixel
   *  centres, even-odd; the polygons simplified to a tenth of a screen pixel. */
  function stencilRegions(step, imgXform, perImagePx) {
    const tol = 0.1 / perImagePx;
    if (!step.simple || step.simple.tol !== tol) {
      step.simple = { tol, lambda: simplify(step.lambda, tol), omega: step.gamma ? simplify(step.omega, tol) : null };
    }
    gl.enable(gl.STENCIL_TEST);
    gl.colorMask(false, false, false, false);
    gl.stencilFunc(gl.ALWAYS, 0, 0xff);
    gl.stencilOp(gl.KEEP, gl.KEEP, gl.INVERT);
    gl.stencilMask(1);
    polygon(step.simple.lambda, imgXform);
    gl.stencilMask(2);
    if (step.simple.omega) polygon(step.simple.omega, imgXform);
    gl.stencilMask(0xff);
    gl.colorMask(true, true, true, true);
    gl.stencilOp(gl.KEEP, gl.KEEP, gl.KEEP);
  }

  function coefficients(step) {
    const nv = step.values.length, nh = step.hermite.length, n = nv + 2 * nh;
    const w = Math.min(COEF_WIDTH, Math.max(1, n)), h = Math.max(1, Math.ceil(n / COEF_WIDTH));
    const data = new Float32Array(w * h * 4);
    step.values.forEach((v, k) => data.set(v, 4 * k));
    step.hermite.forEach((v, k) => { data.set(v.slice(0, 4), 4 * (nv + 2 * k)); data.set(v.slice(4, 8), 4 * (nv + 2 * k + 1)); });
    if (g.coef) gl.deleteTexture(g.coef);
    g.coef = texture(gl, w, h, gl.RGBA32F, gl.RGBA, gl.FLOAT, data);
    return { nv, nh };
  }

  /** F and DF at the nodes of a lattice over the visible part of Λ's window (image px box). */
  function lattice(step, box, spacing) {
    const h = spacing;
    const x0 = box[0] - h, y0 = box[1] - h;
    const nx = Math.ceil((box[2] - box[0]) / h) + 3, ny = Math.ceil((box[3] - box[1]) / h) + 3;
    if (!g.lattice || g.lattice.nx < nx || g.lattice.ny < ny) {
      if (g.lattice) { gl.deleteTexture(g.lattice.a); gl.deleteTexture(g.lattice.b); gl.deleteFramebuffer(g.lattice.fb); }
      const W = Math.max(nx, g.lattice ? g.lattice.nx : 0), H = Math.max(ny, g.lattice ? g.lattice.ny : 0);
      const filter = floatLinear ? gl.LINEAR : gl.NEAREST;
      const a = texture(gl, W, H, gl.RGBA32F, gl.RGBA, gl.FLOAT, null, filter);
      const b = texture(gl, W, H, gl.RGBA32F, gl.RGBA, gl.FLOAT, null, filter);
      g.lattice = { a, b, nx: W, ny: H, fb: framebuffer(gl, [a, b]) };
    }
    const { nv, nh } = g.coefCount;
    const [cx, cy, inv] = step.norm;
    gl.bindFramebuffer(gl.FRAMEBUFFER, g.lattice.fb);
    gl.viewport(0, 0, nx, ny);
    gl.disable(gl.STENCIL_TEST);
    use(P.lattice, { uGrid: [(x0 - cx) * inv, (y0 - cy) * inv, h * inv, inv], uPolyX: step.poly[0], uPolyY: step.poly[1] },
        { uCoef: g.coef });
    int1(P.lattice, "uNV", nv); int1(P.lattice, "uNH", nh);
    drawQuad([1, 1, 0, 0]);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return { x0, y0, h, nx, ny };
  }

  function stencilBuffer(w, h) {
    const rb = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, rb);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH24_STENCIL8, w, h);
    return rb;
  }

  /** The push-pull fill of Γ's box (device px rect r): a texture over r at half resolution. */
  function pushPull(r, common, st, step, view) {
    const w = Math.max(1, Math.ceil((r[2] - r[0]) / 2)), h = Math.max(1, Math.ceil((r[3] - r[1]) / 2));
    const levels = [];
    let lw = w, lh = h;
    for (;;) { levels.push([lw, lh]); if (lw === 1 && lh === 1) break; lw = Math.ceil(lw / 2); lh = Math.ceil(lh / 2); }
    const key = `${w}x${h}`;
    if (g.pullKey !== key) {
      for (const p of g.pull) {
        gl.deleteTexture(p.down); gl.deleteTexture(p.up); gl.deleteFramebuffer(p.fbDown); gl.deleteFramebuffer(p.fbUp);
        if (p.rb) gl.deleteRenderbuffer(p.rb);
      }
      g.pull = levels.map(([a, b], i) => {
        const down = half(gl, a, b), up = half(gl, a, b, null, gl.LINEAR), rb = i === 0 ? stencilBuffer(a, b) : null;
        return { w: a, h: b, down, up, rb, fbDown: framebuffer(gl, [down], rb), fbUp: framebuffer(gl, [up]) };
      });
      g.pullKey = key;
    }
    // level 0: the picture where it is background (outside Λ and Ω), transparent elsewhere
    const L0 = g.pull[0];
    gl.bindFramebuffer(gl.FRAMEBUFFER, L0.fbDown);
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 0); gl.clearStencil(0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);
    stencilRegions(step, imageXform(view, w, h, [r[0], r[1]], 2), view.scale * view.dpr);
    gl.stencilFunc(gl.EQUAL, 0, 3);
    use(variant("base", { PREV_IS_COLOUR: common.uPrevIsColour ? 1 : 0 }), { ...common, uBase: [r[0], r[1], 2, 0], uBaseH: h }, st);
    drawQuad([1, 1, 0, 0]);
    gl.disable(gl.STENCIL_TEST);
    for (let i = 1; i < g.pull.length; i++) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, g.pull[i].fbDown);
      gl.viewport(0, 0, g.pull[i].w, g.pull[i].h);
      use(P.down, {}, { uSrc: g.pull[i - 1].down });
      drawQuad([1, 1, 0, 0]);
    }
    const top = g.pull[g.pull.length - 1];
    gl.bindFramebuffer(gl.FRAMEBUFFER, top.fbUp);
    gl.viewport(0, 0, 1, 1);
    use(P.up, { uTop: true }, { uFine: top.down, uCoarse: top.down });
    drawQuad([1, 1, 0, 0]);
    for (let i = g.pull.length - 2; i >= 0; i--) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, g.pull[i].fbUp);
      gl.viewport(0, 0, g.pull[i].w, g.pull[i].h);
      use(P.up, { uTop: false }, { uFine: g.pull[i].down, uCoarse: g.pull[i + 1].up });
      drawQuad([1, 1, 0, 0]);
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return { tex: L0.up, box: [r[0], r[1], 1 / (2 * w), 1 / (2 * h)] };
  }

  /** Clip transform of image points on a w x h target whose pixel (0, 0) is at device `origin`,
   *  `per` device px per target pixel. */
  function imageXform(view, w, h, origin = [0, 0], per = 1) {
    const k = view.scale * view.dpr / per;
    const ox = ((0.5 * view.scale + view.tx) * view.dpr - origin[0]) / per;
    const oy = ((0.5 * view.scale + view.ty) * view.dpr - origin[1]) / per;
    return [2 * k / w, -2 * k / h, 2 * ox / w - 1, 1 - 2 * oy / h];
  }

  // -- one frame -------------------------------------------------------------------------------

  /**
   * Draw the current plan for `view` ({scale, tx, ty} CSS px, dpr) on a w x h target (the GPU
   * canvas, or the framebuffer bound by the caller). Returns false when something it needs is
   * missing (the buffers, the light's visibility, the prefix state).
   */
  function render(view, w, h, exposure, target = null, opaque = false) {
    const plan = g.plan, b = g.buffers;
    if (!plan || !b || b.width !== plan.width || b.height !== plan.height) return false;
    const global = plan.mode === "global";
    const unshadow = global && plan.unshadow;
    if (unshadow && (!g.vis || g.vis.key !== plan.light_key || g.vis.factor !== b.factor)) return false;
    if (plan.prefix_key && !(g.prefix && g.prefix.key === plan.prefix_key && g.prefix.factor === b.factor)) return false;
    const depth = plan.step && plan.step.depth && plan.mode !== "color" ? plan.step.depth : null;
    if (depth && !haveRelief(plan)) return false;
    const st = state(plan);
    const mode = plan.mode === "color" ? 0 : global ? 2 : plan.mode === "none" ? 0 : 1;
    const k = 1 / (view.scale * view.dpr);
    const common = {
      uImg: [k, -view.tx / view.scale - 0.5, k, -view.ty / view.scale - 0.5], uCanvasH: h,
      uSize: [b.width, b.height], uInvF: 1 / b.factor, uTexel: [1 / (b.factor * b.tw), 1 / (b.factor * b.th)], uExposure: exposure,
      uP: global ? plan.new_lighting : (plan.lighting || new Array(17).fill(0)),
      uCarry: global ? plan.carry : [1, 1], uGain: unshadow ? plan.gain : [1, 0],
      uP0: plan.lighting || new Array(17).fill(0),
      uPrevIsColour: st.prevIsColour,
    };
    // the new light's cast shadows, once the server has sent them for this sketch and light
    const shadow = unshadow && g.light && g.shadow && g.shadow.tex && g.shadow.key === shadowKey(plan, g.light) ? g.shadow : null;
    if (shadow) common.uShadowTexel = [1 / (shadow.factor * shadow.size[0]), 1 / (shadow.factor * shadow.size[1])];
    // the interpolation defect: under the plan's own light (or an unchanged one), or a changed
    // light's measured under the old one on the picture's own state (not over a prefix: the
    // server's holds the new light's picture, not the old light's render of the steps before)
    const defect = mode === 1 || (mode === 2 && !unshadow) ? 1 : mode === 2 && st.own ? 2 : 0;
    const defs = { MODE: mode, PREV_IS_COLOUR: st.prevIsColour ? 1 : 0, GAIN: unshadow ? 1 : 0, SHADOW: shadow ? 1 : 0,
                   DEFECT: defect };
    const tex = { uC: st.C, uR: st.R, uA: st.A, uN: st.N, uS0: st.S0, uS1: st.S1, uS2: st.S2 };
    if (shadow) tex.uShadow = shadow.tex;
    const imgX = imageXform(view, w, h);
    // device px rectangle of an image box (x0, y0, x1, y1), clipped to the target
    const devRect = (bx) => {
      const s = view.scale * view.dpr;
      const r = [(bx[0] + view.tx / view.scale) * s, (bx[1] + view.ty / view.scale) * s,
                 (bx[2] + 1 + view.tx / view.scale) * s, (bx[3] + 1 + view.ty / view.scale) * s];
      return [Math.max(0, Math.floor(r[0])), Math.max(0, Math.floor(r[1])), Math.min(w, Math.ceil(r[2])), Math.min(h, Math.ceil(r[3]))];
    };
    const pic = devRect([0, 0, b.width - 1, b.height - 1]);
    const step = plan.step;
    const outline = step && step.outline && mode >= 0 ? step.outline : null;
    let pull = null, lat = null;
    if (step && mode >= 0) {
      // the lattice over Λ's window (and the soft outline's band beyond L) where it is on screen
      const win = outline ? [Math.min(step.window[0], outline.box[0]), Math.min(step.window[1], outline.box[1]),
                             Math.max(step.window[2], outline.box[2]), Math.max(step.window[3], outline.box[3])] : step.window;
      const vis = [Math.max(win[0], (0 - view.tx) / view.scale - 1), Math.max(win[1], (0 - view.ty) / view.scale - 1),
                   Math.min(win[2], (w / view.dpr - view.tx) / view.scale + 1), Math.min(win[3], (h / view.dpr - view.ty) / view.scale + 1)];
      if (vis[2] > vis[0] && vis[3] > vis[1]) {
        const spacing = Math.min(LATTICE_MAX_PX, LATTICE_SCREEN_PX / (view.scale * view.dpr));
        if (g.coefFor !== step) { g.coefCount = coefficients(step); g.coefFor = step; }
        lat = lattice(step, vis, spacing);
      }
      const haveFill = g.fill && g.fill.text === plan.sketchText && g.fill.factor === b.factor && g.fill.tex;
      if (step.gamma && !haveFill) {
        const r = devRect([step.gamma[0] - 1, step.gamma[1] - 1, step.gamma[2], step.gamma[3]]);
        if (r[2] > r[0] && r[3] > r[1]) pull = pushPull([r[0] - 8, r[1] - 8, r[2] + 8, r[3] + 8], common, tex, step, view);
      }
    }
    // what the layer (Λ, the band) and Γ's fill read: textures, uniforms, variants
    let layer = null, fill = null;
    if (step && lat) {
      const warpTex = { ...tex, uLatA: g.lattice.a, uLatB: g.lattice.b };
      const warpUni = { ...common, uLat: [lat.x0, lat.y0, 1 / lat.h, 0], uLatSize: [g.lattice.nx, g.lattice.ny] };
      const scaled = !!(depth && g.relief.tex);  // (a relief box with no texel: Ω is empty)
      if (scaled) {
        warpTex.uStretch = stretchTexture(step);
        warpTex.uRelief = g.relief.tex;
        warpTex.uBeyond = g.relief.beyond;
        const rb = g.relief.box;
        Object.assign(warpUni, { uStretchGrid: [1 / depth.spacing, depth.node0[0] + 1, depth.node0[1] + 1, 0],
                                 uReliefBox: [rb[0], rb[1], 1 / (rb[2] - rb[0]), 1 / (rb[3] - rb[1])],
                                 uPlane: [g.relief.base[1], g.relief.base[2]] });
      }
      layer = { tex: warpTex, uni: warpUni,
                defs: { ...defs, BUFFERS: mode === 0 ? 0 : 1, LAT_LINEAR: floatLinear ? 1 : 0, DEPTH: scaled && mode !== 0 ? 1 : 0 } };
    }
    if (step && step.gamma) {
      const f = g.fill && g.fill.text === plan.sketchText && g.fill.factor === b.factor ? g.fill : null;
      const fb = f && f.tex ? f.box : [0, 0, 1, 1];
      fill = { defs: { ...defs, HAVE_FILL: f && f.tex ? 1 : 0 }, uni: { uFillBox: ints(...fb), uPullBox: pull ? pull.box : [0, 0, 1, 1] },
               tex: { uFill: f && f.tex ? f.tex : st.C, uPull: pull ? pull.tex : st.C } };
    }
    // the soft outline beyond L: its layer and the picture under it, into the band's targets
    const band = outline && layer ? bandPasses(step, view, w, h, imgX, devRect, layer, fill) : null;
    // the part of the target drawn on (device px), for a half-resolution frame's copy
    g.drawnRect = null;
    const grow = (r) => {
      if (r[2] <= r[0] || r[3] <= r[1]) return;
      const d = g.drawnRect;
      g.drawnRect = d ? [Math.min(d[0], r[0]), Math.min(d[1], r[1]), Math.max(d[2], r[2]), Math.max(d[3], r[3])] : r.slice();
    };
    gl.bindFramebuffer(gl.FRAMEBUFFER, target);
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 0); gl.clearStencil(0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);
    if (step) stencilRegions(step, imgX, view.scale * view.dpr);
    else gl.disable(gl.STENCIL_TEST);
    // everything but Λ and Γ: the picture, which the page's own canvas under this one shows
    // (left transparent), except under a new light (every known pixel relit), over the box the
    // steps before the last one changed, and for an opaque picture (readPixels)
    const idRect = global || opaque ? pic : (st.box ? devRect(st.box) : null);
    if (idRect && idRect[2] > idRect[0] && idRect[3] > idRect[1]) {
      if (step) gl.stencilFunc(gl.EQUAL, 0, 3);
      use(variant("identity", { ...defs, BUFFERS: mode === 2 ? 1 : 0 }), common, tex);
      drawQuad(rectXform(idRect, w, h));
      grow(idRect);
    }
    if (layer) {
      gl.stencilFunc(gl.EQUAL, 1, 1);
      use(variant("warp", layer.defs), layer.uni, layer.tex);
      const win = step.window;  // (half-open: x1, y1 exclusive; a pixel of margin for the polygon)
      const r = devRect([win[0] - 1, win[1] - 1, win[2], win[3]]);
      drawQuad(rectXform(r, w, h));
      grow(r);
    }
    if (fill) {
      gl.stencilFunc(gl.EQUAL, 2, 3);
      use(variant("fill", fill.defs), { ...common, ...fill.uni }, { ...tex, ...fill.tex });
      const gb = step.gamma;
      const r = devRect([gb[0] - 1, gb[1] - 1, gb[2], gb[3]]);
      drawQuad(rectXform(r, w, h));
      grow(r);
    }
    if (band) {  // the band composited over what lies under it (the band's targets hold both)
      const B = g.band;
      gl.disable(gl.STENCIL_TEST);
      use(variant("bandmix", defs), { ...common, uTap: view.scale * view.dpr }, { uT0: B.t0, uT1: B.t1, uT2: B.t2 });
      drawTiles(band.tiles, w, h);
      grow(band.rect);
    }
    gl.disable(gl.STENCIL_TEST);
    return true;
  }

  /** The band's targets (w x h, as the frame's): the distance to L, then the layer, the picture
   *  under it with the coverage, and the carry, all with one depth-stencil buffer. */
  function bandTargets(w, h) {
    if (g.band && g.band.w === w && g.band.h === h) return g.band;
    if (g.band) {
      for (const k of ["dist", "t0", "t1", "t2"]) gl.deleteTexture(g.band[k]);
      gl.deleteFramebuffer(g.band.fbDist); gl.deleteFramebuffer(g.band.fbBand); gl.deleteRenderbuffer(g.band.rb);
    }
    const filter = floatLinear ? gl.LINEAR : gl.NEAREST;
    const mk = (f) => texture(gl, w, h, gl.RGBA32F, gl.RGBA, gl.FLOAT, null, f);
    const dist = mk(gl.NEAREST), t0 = mk(filter), t1 = mk(filter), t2 = mk(gl.NEAREST), rb = stencilBuffer(w, h);
    g.band = { w, h, dist, t0, t1, t2, rb, fbDist: framebuffer(gl, [dist], rb), fbBand: framebuffer(gl, [t0, t1, t2], rb) };
    return g.band;
  }

  /** L's segments as quads reaching `reach` image px beyond them (two triangles each, every
   *  vertex with the segment's ends), made once per plan and reach. */
  function segmentQuads(outline, reach) {
    if (outline.quads && outline.quads.reach === reach) return outline.quads;
    const p = outline.target, n = p.length, nseg = outline.closed ? n : n - 1;
    const data = new Float32Array(nseg * 6 * 6);
    let o = 0;
    for (let i = 0; i < nseg; i++) {
      const a = p[i], q = p[(i + 1) % n];
      const len = Math.hypot(q[0] - a[0], q[1] - a[1]);
      const ux = len > 0 ? (q[0] - a[0]) / len : 1, uy = len > 0 ? (q[1] - a[1]) / len : 0;
      const c = [[a[0] - reach * (ux + uy), a[1] - reach * (uy - ux)], [q[0] + reach * (ux - uy), q[1] + reach * (uy + ux)],
                 [q[0] + reach * (ux + uy), q[1] + reach * (uy - ux)], [a[0] - reach * (ux - uy), a[1] - reach * (uy + ux)]];
      for (const k of [0, 1, 2, 0, 2, 3]) { data.set([c[k][0], c[k][1], a[0], a[1], q[0], q[1]], o); o += 6; }
    }
    if (!g.segBuf) g.segBuf = gl.createBuffer();
    outline.quads = { reach, data, count: nseg * 6 };
    return outline.quads;
  }

  /** L's segment quads into the bound target: the stencil's BAND_BIT set within `reach` of L
   *  (and the distance written, where a depth test keeps the nearest). Leaves the stencil test on. */
  function bandStencil(ol, reach, s, imgX, layer) {
    const quads = segmentQuads(ol, reach * 1.001 + 1 / s);
    gl.enable(gl.STENCIL_TEST);
    gl.stencilFunc(gl.ALWAYS, BAND_BIT, BAND_BIT);
    gl.stencilOp(gl.KEEP, gl.KEEP, gl.REPLACE);
    gl.stencilMask(BAND_BIT);
    use(variant("segment", layer.defs), { ...layer.uni, uReach: reach });
    drawSegments(quads, imgX);
    gl.stencilMask(0xff);
    gl.stencilOp(gl.KEEP, gl.KEEP, gl.KEEP);
    return quads;
  }

  /** L's quads drawn with the current program (its uXform: `imgX`). */
  function drawSegments(quads, imgX) {
    gl.uniform4fv(current.loc.uXform, imgX);
    gl.bindBuffer(gl.ARRAY_BUFFER, g.segBuf);
    if (g.segData !== quads.data) { gl.bufferData(gl.ARRAY_BUFFER, quads.data, gl.STREAM_DRAW); g.segData = quads.data; }
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 24, 0);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 4, gl.FLOAT, false, 24, 8);
    gl.drawArrays(gl.TRIANGLES, 0, quads.count);
    gl.disableVertexAttribArray(1);
  }

  /**
   * The tiles (BAND_TILE device px, clipped to `r`) within `reach` image px of L's segments, as
   * triangles in device px: the band's shading passes are drawn over them. (SwiftShader shades
   * the fragments that the stencil test then drops: over L's overlapping quads or the band's
   * whole box every pixel would be shaded several times, or far from L.) `only`: a device rect
   * the tiles must meet (Γ's), or null.
   */
  function bandTiles(ol, reach, view, r, only) {
    const s = view.scale * view.dpr, T = BAND_TILE;
    const nx = Math.ceil((r[2] - r[0]) / T), ny = Math.ceil((r[3] - r[1]) / T);
    const hit = new Uint8Array(nx * ny), p = ol.target, n = p.length, nseg = ol.closed ? n : n - 1;
    const ox = view.tx * view.dpr + 0.5 * s - r[0], oy = view.ty * view.dpr + 0.5 * s - r[1];
    const R = reach * s + 1, near = (R + 0.7072 * T) ** 2;
    for (let i = 0; i < nseg; i++) {
      const ax = p[i][0] * s + ox, ay = p[i][1] * s + oy, bx = p[(i + 1) % n][0] * s + ox, by = p[(i + 1) % n][1] * s + oy;
      const ex = bx - ax, ey = by - ay, l2 = ex * ex + ey * ey;
      const i0 = Math.max(0, Math.floor((Math.min(ax, bx) - R) / T)), i1 = Math.min(nx - 1, Math.floor((Math.max(ax, bx) + R) / T));
      const j0 = Math.max(0, Math.floor((Math.min(ay, by) - R) / T)), j1 = Math.min(ny - 1, Math.floor((Math.max(ay, by) + R) / T));
      for (let j = j0; j <= j1; j++) {
        for (let k = i0; k <= i1; k++) {
          if (hit[j * nx + k]) continue;
          const cx = (k + 0.5) * T, cy = (j + 0.5) * T;
          const t = l2 > 0 ? Math.min(1, Math.max(0, ((cx - ax) * ex + (cy - ay) * ey) / l2)) : 0;
          if ((cx - ax - t * ex) ** 2 + (cy - ay - t * ey) ** 2 <= near) hit[j * nx + k] = 1;
        }
      }
    }
    const out = [];
    for (let j = 0; j < ny; j++) {
      for (let k = 0; k < nx; k++) {
        if (!hit[j * nx + k]) continue;
        const x0 = r[0] + k * T, y0 = r[1] + j * T, x1 = Math.min(r[2], x0 + T), y1 = Math.min(r[3], y0 + T);
        if (only && (x1 <= only[0] || x0 >= only[2] || y1 <= only[1] || y0 >= only[3])) continue;
        out.push(x0, y0, x1, y0, x1, y1, x0, y0, x1, y1, x0, y1);
      }
    }
    return new Float32Array(out);
  }

  /** Triangles in device px (bandTiles') drawn with the current program on a w x h target. */
  function drawTiles(data, w, h) {
    if (!data.length) return;
    gl.uniform4fv(current.loc.uXform, [2 / w, -2 / h, -1, 1]);
    gl.bindBuffer(gl.ARRAY_BUFFER, polyBuf);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.STREAM_DRAW);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    gl.drawArrays(gl.TRIANGLES, 0, data.length / 2);
  }

  /**
   * The soft outline's first passes (compose.outline), into the band's targets over the band's
   * box on screen: the distance to L per screen pixel (each segment's quad, the nearest kept by
   * the depth test), then, at the pixels outside Λ within reach, the layer (as Λ draws it) and
   * the picture under it (Γ's fill in Γ, else the picture) with the coverage and the carry,
   * drawn over the tiles within reach of L (bandTiles). Returns {rect: the band's device rect,
   * reach, tiles} (the composite is drawn over the same tiles), or null when it is off screen.
   */
  function bandPasses(step, view, w, h, imgX, devRect, layer, fill) {
    const ol = step.outline, s = view.scale * view.dpr;
    const r = devRect([ol.box[0], ol.box[1], ol.box[2] - 1, ol.box[3] - 1]);
    if (r[2] <= r[0] || r[3] <= r[1]) return null;
    const B = bandTargets(w, h);
    // (the band: coverage up to rim + 0.71 footprints, carry up to reach)
    const reach = Math.max(ol.reach, ol.rim + 0.75 / Math.min(s, 1));
    gl.enable(gl.SCISSOR_TEST);
    gl.scissor(r[0], h - r[3], r[2] - r[0], r[3] - r[1]);
    gl.bindFramebuffer(gl.FRAMEBUFFER, B.fbDist);
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 0); gl.clearDepth(1); gl.clearStencil(0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);
    stencilRegions(step, imgX, s);
    gl.enable(gl.DEPTH_TEST); gl.depthFunc(gl.LESS); gl.depthMask(true);
    bandStencil(ol, reach, s, imgX, layer);  // (with the distance, the nearest by the depth test)
    gl.disable(gl.DEPTH_TEST);
    gl.bindFramebuffer(gl.FRAMEBUFFER, B.fbBand);
    gl.clear(gl.COLOR_BUFFER_BIT);
    const uBand = [ol.rim, ol.reach, s, 0];
    const tiles = bandTiles(ol, reach, view, r, null);
    gl.stencilFunc(gl.EQUAL, BAND_BIT, BAND_BIT | 3);  // outside Λ and Ω: over the picture
    use(variant("band", { ...layer.defs, UNDER_FILL: 0 }), { ...layer.uni, uBand }, { ...layer.tex, uDist: B.dist });
    drawTiles(tiles, w, h);
    if (fill) {  // in Γ: over its fill (the tiles that meet Γ's box)
      const gb = step.gamma;
      gl.stencilFunc(gl.EQUAL, BAND_BIT | 2, BAND_BIT | 3);
      use(variant("band", { ...layer.defs, ...fill.defs, UNDER_FILL: 1 }), { ...layer.uni, ...fill.uni, uBand },
          { ...layer.tex, ...fill.tex, uDist: B.dist });
      drawTiles(bandTiles(ol, reach, view, r, devRect([gb[0] - 1, gb[1] - 1, gb[2], gb[3]])), w, h);
    }
    gl.disable(gl.STENCIL_TEST);
    gl.disable(gl.SCISSOR_TEST);
    return { rect: r, reach, tiles };
  }

  // -- the page's side -------------------------------------------------------------------------

  /** Whether the GPU draws previews of this page now (else the server's preview is used). */
  function ready() {
    return !!g.buffers && !!ed.session && g.buffers.session === ed.session;
  }

  /** The picture opened (or the view zoomed): fetch the buffers at the resolution the view needs. */
  function opened() {
    if (!ed.session) return;
    const { width: W, height: H } = ed.session, most = gl.getParameter(gl.MAX_TEXTURE_SIZE);
    let want = factorFor(ed.view.scale * (window.devicePixelRatio || 1));
    while (want < 64 && (Math.ceil(W / want) * Math.ceil(H / want) > MAX_TEXELS
                         || Math.ceil(W / want) > most || Math.ceil(H / want) > most)) want *= 2;
    const b = g.buffers, same = b && b.session === ed.session;
    if (same && b.factor <= want) return;  // (a finer one than needed is kept)
    const session = ed.session;
    loadBuffers(want, session);
  }

  /**
   * Draw the preview of `body` ({sketch, light_direction?}): the server's plan is asked for
   * (one at a time; the newest body waits), or, when only the light moved, made here. Returns
   * false when the GPU cannot (the page asks the server for its preview).
   */
  function request(body, seq, pageText) {
    if (!ready()) return false;
    // The GPU draws the last step over the server's result of the steps before it: while those
    // change (a drag of an earlier step), the server's preview follows them faster than their
    // result could be made and sent each time
    const steps = (body.sketch && body.sketch.steps) || [];
    const prefix = steps.length > 1 ? JSON.stringify(steps.slice(0, -1)) : null;
    const changing = prefix !== null && prefix !== g.prefixText && prefix !== g.lastPrefix;
    g.lastPrefix = prefix;
    if (changing && g.prefixText !== undefined) return false;
    if (prefix !== null) g.prefixText = prefix;
    g.lastRequest = performance.now();
    if (AUTO_RES) setTimeout(hooks.render, SETTLE_MS + 10);  // (a drag that rests: full resolution again)
    const text = shapeText(body.sketch);
    const p = g.plan;
    const light = body.light_direction || (body.sketch && body.sketch.new_light && body.sketch.new_light.direction) || null;
    if (p && p.sketchText === text && light && p.mode === "global") {
      // only the new light moved: its numbers are made here (global mode keeps the estimate's
      // material and the old light's unshadowed split: pipeline.warp)
      const nl = newLight(p.lighting, light);
      if ((nl.carry.join() !== "1,1") === !!p.unshadow) {
        g.plan = { ...p, new_lighting: nl.params, carry: nl.carry, seq, pageText };
        g.light = light;
        const mine = g.plan;
        setTimeout(() => settle(mine), SETTLE_MS);
        hooks.onPlan(g.plan, seq, pageText);
        hooks.render();
        return true;
      }
    }
    g.light = light;
    if (g.inFlight) { g.pending = { body, seq, pageText }; return true; }
    send(body, seq, pageText);
    return true;
  }

  async function send(body, seq, pageText) {
    g.inFlight = true;
    const text = shapeText(body.sketch);
    const t0 = performance.now();
    try {
      const res = await api("/api/gpu/plan", { method: "POST", json: { sketch: body.sketch, light_direction: body.light_direction, depth: body.depth } });
      const plan = await res.json();
      plan.sketchText = text;
      plan.pageText = pageText;
      plan.seq = seq;
      plan.times = { start: t0, answered: performance.now() };
      if (plan.unshadow && !(g.vis && g.vis.key === plan.light_key && g.vis.factor === g.buffers.factor)) loadVisibility(body, plan.light_key);
      if (plan.prefix_key && !(g.prefix && g.prefix.key === plan.prefix_key && g.prefix.factor === g.buffers.factor)) loadPrefix(body, plan);
      if (plan.step && plan.step.depth && !haveRelief(plan)) loadRelief(body, plan);
      g.plan = plan;
      g.body = body;
      hooks.onPlan(plan, seq, pageText);
    } catch (err) {
      hooks.onError(err, seq);
    } finally {
      g.inFlight = false;
      const next = g.pending;
      g.pending = null;
      if (next) send(next.body, next.seq, next.pageText);
      else setTimeout(settle, SETTLE_MS);
      hooks.render();
    }
  }

  /** The sketch as far as the plan's field and regions go: the new light is left out (it moves alone). */
  function shapeText(sketch) {
    return JSON.stringify(sketch ? { ...sketch, new_light: undefined } : sketch);
  }

  /** The pen is up and no plan is coming: the server's exact Γ fill of this sketch. */
  function settle(seen) {
    const p = g.plan;
    if (seen !== undefined && seen !== p) return;  // the light moved since: its own timer comes
    // a request still running when the timer fires: look again once it has had time to end
    // (returning would leave the exact fill unasked until something else changes)
    if ((g.inFlight || g.pending) && !ed.gesture && p) { setTimeout(() => settle(p), SETTLE_MS); return; }
    if (g.inFlight || g.pending || ed.gesture || !p || !g.body) return;
    if (p.step && p.step.gamma && !(g.fill && g.fill.text === p.sketchText && g.fill.factor === g.buffers.factor)) {
      loadFill(g.body, p.sketchText);
    }
    if (p.mode === "global" && p.unshadow && g.light) {
      const key = shadowKey(p, g.light);
      if (!(g.shadow && g.shadow.key === key)) loadShadow({ sketch: g.body.sketch, light_direction: g.light }, key);
    }
  }

  /**
   * Called from the page's draw(): show the GPU's picture (true) or hide the GPU canvas
   * (false: the 2-D picture canvas shows what the page chose). `text`: the page's current sketch
   * (JSON of the file form), to notice a change no preview was asked for.
   */
  function draw(show, view, exposure, text) {
    const dpr = window.devicePixelRatio || 1;
    opened();
    if (show && g.plan && text !== undefined && text !== g.plan.pageText && !g.inFlight && !g.pending
        && g.askedFor !== text) {
      // the sketch changed without a preview asked for (a stroke cancelled): ask once
      g.askedFor = text;
      hooks.again();
    }
    if (show && ready()) {
      const moving = performance.now() - g.lastRequest < SETTLE_MS;
      const res = moving && g.slow && AUTO_RES ? 0.5 : 1;
      const w = picture.width, h = picture.height;
      const key = [g.plan, view.scale, view.tx, view.ty, dpr, exposure, w, h, g.buffers, g.prefix, g.fill, g.vis, g.shadow, res, g.relief];
      if (g.shown && g.key && key.every((k, i) => k === g.key[i])) return true;  // the canvas keeps its frame
      if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
      const t = performance.now();
      let ok = false;
      try {
        ok = res === 1 ? render({ ...view, dpr }, w, h, exposure) : renderHalf(view, dpr, w, h, exposure);
      } catch (err) {
        g.errors.push(`render: ${err.message}`);
      }
      if (ok) {
        g.key = key;
        g.res = res;
        const drawn = performance.now(), plan = g.plan;
        g.frames.push({ seq: plan.seq, t, ms: drawn - t, res });
        if (g.frames.length > 1000) g.frames.shift();
        canvas.style.visibility = "visible";
        g.shown = true;
        timeMoves(plan, t, drawn);
        if (AUTO_RES) requestAnimationFrame(() => paced(res, performance.now() - t));
        return true;
      }
      if (g.shown && g.key && g.key[8] === g.buffers) return true;  // the last frame stays until this one can be drawn
    }
    if (g.shown) { canvas.style.visibility = "hidden"; g.shown = false; }
    g.key = null;
    return false;
  }

  /** A frame at half resolution: drawn into a texture of half the canvas's size, then laid over
   *  the canvas with the hardware's bilinear filter (the canvas itself keeps its size: resizing
   *  it reallocates its buffers and waits for the GPU). */
  function renderHalf(view, dpr, w, h, exposure) {
    const hw = Math.max(1, Math.ceil(w / 2)), hh = Math.max(1, Math.ceil(h / 2));
    if (!g.half || g.half.w !== hw || g.half.h !== hh) {
      if (g.half) { gl.deleteTexture(g.half.tex); gl.deleteRenderbuffer(g.half.rb); gl.deleteFramebuffer(g.half.fb); }
      const tex = texture(gl, hw, hh, gl.RGBA8, gl.RGBA, gl.UNSIGNED_BYTE, null, gl.LINEAR), rb = stencilBuffer(hw, hh);
      g.half = { w: hw, h: hh, tex, rb, fb: framebuffer(gl, [tex], rb) };
    }
    if (!render({ ...view, dpr: dpr / 2 }, hw, hh, exposure, g.half.fb)) return false;
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, w, h);
    gl.disable(gl.STENCIL_TEST);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT);
    const d = g.drawnRect;  // (only what was drawn: a pass over the whole canvas costs as much)
    if (d) {
      use(P.copy, { uCanvasH: h }, { uSrc: g.half.tex });
      drawQuad(rectXform([2 * d[0], 2 * d[1], Math.min(w, 2 * d[2]), Math.min(h, 2 * d[3])], w, h));
    }
    return true;
  }

  /** A frame's time from drawing to the next frame: whether full-resolution frames keep up. */
  function paced(res, ms) {
    const list = g.paints[res];
    list.push(ms);
    if (list.length > 5) list.shift();
    const median = [...list].sort((a, b) => a - b)[list.length >> 1];
    if (res === 1 && list.length >= 3) g.slow = median > LIVE_BUDGET_MS;
    // at half resolution a quarter of the pixels: full resolution again once four of these fit
    if (res === 0.5 && list.length >= 3 && 4 * median < LIVE_BUDGET_MS) { g.slow = false; g.paints[1] = []; }
  }

  /** The pointer moves this frame shows are on screen once it is painted: timed at the next
   *  frame's start, as the page times its server previews (main.js draw(), phases()). */
  function timeMoves(plan, started, drawn) {
    const seq = plan.seq;
    if (!ed.moves.length || ed.moves[0].seq > seq) return;
    const shown = ed.moves.filter((m) => m.seq <= seq);
    ed.moves = ed.moves.filter((m) => m.seq > seq);
    const t = plan.times;
    requestAnimationFrame(() => {
      const now = performance.now();
      for (const m of shown) {
        ed.latencies.push(now - m.t);
        ed.breakdown.push({ total: now - m.t, dispatch: m.h - m.t, queue: t.start - m.h, request: t.answered - t.start,
                            server: plan.server_ms, server_cpu: plan.server_cpu_ms, to_draw: started - t.answered,
                            render: drawn - started, paint: now - drawn });
      }
      if (ed.latencies.length > 1000) ed.latencies.splice(0, ed.latencies.length - 1000);
      if (ed.breakdown.length > 1000) ed.breakdown.splice(0, ed.breakdown.length - 1000);
    });
  }

  /** 8-bit RGBA pixels of the preview for `view` on a w x h target, rows top to bottom (tests);
   *  opaque: the whole picture drawn (else, as on screen, only what differs from the original). */
  function readPixels(view, w, h, exposure = 1, opaque = true) {
    const rb = gl.createRenderbuffer();
    gl.bindRenderbuffer(gl.RENDERBUFFER, rb);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, w, h);
    const srb = stencilBuffer(w, h);
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, rb);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_STENCIL_ATTACHMENT, gl.RENDERBUFFER, srb);
    const out = new Uint8Array(w * h * 4);
    try {
      if (!render({ ...view, dpr: 1 }, w, h, exposure, fb, opaque)) return null;
      gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
      gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, out);
    } finally {
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.deleteFramebuffer(fb);
      gl.deleteRenderbuffer(rb);
      gl.deleteRenderbuffer(srb);
    }
    const flipped = new Uint8Array(w * h * 4);
    for (let y = 0; y < h; y++) flipped.set(out.subarray((h - 1 - y) * w * 4, (h - y) * w * 4), y * w * 4);
    return flipped;
  }

  return { g, ready, opened, request, draw, readPixels,
           busy: () => g.inFlight || !!g.loading || !!g.prefixLoading || !!g.fillLoading || !!g.visLoading || !!g.shadowLoading
                 || !!g.reliefLoading,
           plan: () => g.plan };
}
