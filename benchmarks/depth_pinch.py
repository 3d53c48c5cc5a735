"""Point artefacts of the scale depth model on the bundled demo (2026-12-24, helper pinch).

Measures, with the step's own fitted field evaluated exactly at every pixel and plain NumPy
(no compiled kernel), the largest angle between neighbouring scale-mode normals around

- the skeleton's start (the cone-like dimple of the relit demo), with log s exact and
  low-passed (Gaussian, sigma a fraction of sqrt(area of the ROI)), and keep's for reference;
- the fixed arc's staircase pixel (156, 129), the relief read there;
- with ``--built``: the pipeline's own scale normals (the low-passed stretch,
  ``transport.Stretch``) at the skeleton's start for several ``STRETCH_SIGMA``, and keep's
  (2026-12-24, helper pinch2).

Usage::

    python benchmarks/depth_pinch.py [--built [FRACTION ...]]

Conventions: pixel (x, y) = (column, row), y down; normals in the OpenGL frame.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import map_coordinates

from rgbnwarp.apps import demo
from rgbnwarp.constraints import build_constraints
from rgbnwarp.field import HBRBFField
from rgbnwarp.transport import depth as D


def _read(a, known, origin, W):
    """Bilinear read of a box array at picture points W from its known pixels."""
    c = [W[..., 1] - origin[1], W[..., 0] - origin[0]]
    num = map_coordinates(a * known, c, order=1, mode="constant")
    den = map_coordinates(known.astype(np.float64), c, order=1, mode="constant")
    return np.where(den >= 0.5, num / np.maximum(den, 1e-12), 0.0)


def _spike(n, ok):
    a = np.zeros(n.shape[:2])
    for ax in (0, 1):
        d = np.clip((n * np.roll(n, 1, axis=ax)).sum(-1), -1, 1)
        a = np.maximum(a, np.degrees(np.arccos(d)) * (ok & np.roll(ok, 1, axis=ax)))
    a[0], a[:, 0] = 0, 0
    return a


def run():
    scene, _ = demo.render_scene()
    cons = build_constraints(demo.demo_sketch().steps[0], demo.SHAPE)
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed if len(cons.fixed) else None)
    h, w = demo.SHAPE
    N = scene.normals.astype(np.float64)
    x0, y0, x1, y1 = D.height_box(cons.source_region, (h, w))
    ht = D.source_height(np.ascontiguousarray(N[y0:y1, x0:x1]), np.ascontiguousarray(scene.mask[y0:y1, x0:x1]),
                         np.ascontiguousarray(cons.source_region[y0:y1, x0:x1]), origin=(x0, y0),
                         fixed=cons.curves.fixed_arc)
    X0, Y0, X1, Y1 = 120, 70, 240, 175
    yy, xx = np.mgrid[Y0:Y1, X0:X1].astype(np.float64)
    q = np.stack([xx.ravel(), yy.ravel()], 1)
    F, J = fld.evaluate(q)
    H = fld.hessian(q).reshape(yy.shape + (2, 3))
    DW = J.reshape(yy.shape + (2, 2)) + np.eye(2)
    Wm = np.stack([xx, yy], -1) + F.reshape(yy.shape + (2,))
    nW = np.stack([map_coordinates(N[..., k], [Wm[..., 1], Wm[..., 0]], order=1) for k in range(3)], -1)
    nW /= np.maximum(np.linalg.norm(nW, axis=-1, keepdims=True), 1e-12)
    kn = ht.known.astype(np.float64)
    rel = _read(ht.relief, kn, ht.origin, Wm)
    bend = np.stack([_read(ht.bend[..., k], kn, ht.origin, Wm) for k in range(2)], -1)
    ok = (nW[..., 2] > 0.05) & (rel != 0)
    a, b, c, d = DW[..., 0, 0], DW[..., 0, 1], DW[..., 1, 0], DW[..., 1, 1]
    det = a * d - b * c
    ddx = H[..., 0, 0] * d + a * H[..., 1, 1] - H[..., 0, 1] * c - b * H[..., 1, 0]
    ddy = H[..., 0, 1] * d + a * H[..., 1, 2] - H[..., 0, 2] * c - b * H[..., 1, 1]
    dc = np.maximum(det, D.MIN_DET)
    ls = -0.5 * np.log(dc)
    nz = np.where(ok, nW[..., 2], 1.0)
    g = np.stack([-nW[..., 0] / nz, nW[..., 1] / nz], -1)
    p = ht.base[1:3]

    def normals(ls_, t):  # t = grad log s
        s = np.exp(ls_)[..., None]
        G = p + np.einsum("...i,...ij->...j", s * (g - p) - (s - 1) * bend, DW) + rel[..., None] * s * t
        o = np.stack([-G[..., 0], G[..., 1], np.ones(G.shape[:-1])], -1)
        return o / np.linalg.norm(o, axis=-1, keepdims=True)

    keep = np.stack([nW[..., 0] * a - nW[..., 1] * c, -nW[..., 0] * b + nW[..., 1] * d, nW[..., 2]], -1)
    keep /= np.maximum(np.linalg.norm(keep, axis=-1, keepdims=True), 1e-12)
    exact = normals(ls, np.stack([-0.5 * ddx / dc, -0.5 * ddy / dc], -1))
    size = float(np.sqrt(cons.source_region.sum()))
    sk = (slice(110 - Y0, 135 - Y0), slice(160 - X0, 181 - X0))  # around the skeleton's start
    fx = (slice(125 - Y0, 134 - Y0), slice(152 - X0, 163 - X0))  # around the staircase pixel
    rows = [("keep", keep, None), ("scale, exact log s", exact, None)]
    for frac in (0.02, 0.04, 0.06):
        sm = cv2.GaussianBlur(ls, (0, 0), frac * size, borderType=cv2.BORDER_REFLECT)
        gy, gx = np.gradient(sm)
        rows.append((f"scale, log s low-passed at {frac:.2f} sqrt(area) = {frac * size:.1f} px",
                     normals(sm, np.stack([gx, gy], -1)), exact))
    print(f"demo step, sqrt(area of the ROI) = {size:.1f} px; largest angle between neighbouring "
          "normals (degrees)")
    print(f"{'normals':58s} | skeleton start | fixed-arc pixel | mean / p99 vs exact")
    for name, n, ref in rows:
        dev = "" if ref is None else "%.3f / %.3f" % (
            np.degrees(np.arccos(np.clip((n * ref).sum(-1), -1, 1)))[ok].mean(),
            np.percentile(np.degrees(np.arccos(np.clip((n * ref).sum(-1), -1, 1)))[ok], 99))
        sp = _spike(n, ok)
        print(f"{name:58s} | {sp[sk].max():14.2f} | {sp[fx].max():15.2f} | {dev}")
    print(f"relief read at the staircase pixel (156, 129): {rel[129 - Y0, 156 - X0]:.2f} px")


def _neighbour_angles(n):
    n = np.asarray(n, np.float64)
    ok = np.linalg.norm(n, axis=-1) > 0.5
    out = np.zeros(n.shape[:2])
    for sl, a, b, oa, ob in [((slice(None), slice(0, -1)), n[:, :-1], n[:, 1:], ok[:, :-1], ok[:, 1:]),
                             ((slice(0, -1), slice(None)), n[:-1], n[1:], ok[:-1], ok[1:])]:
        ang = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))
        out[sl] = np.maximum(out[sl], np.where(oa & ob, ang, 0.0))
    return out


def built(fractions):
    """The pipeline's normals (demo, one step) at the skeleton's start: keep, and scale for
    each STRETCH_SIGMA in ``fractions``."""
    import warnings

    from rgbnwarp.warp.run import warp

    scene, _ = demo.render_scene()
    sk = demo.demo_sketch()
    start = (slice(110, 135), slice(160, 181))
    kept = D.STRETCH_SIGMA
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        print(f"{'normals (pipeline, demo)':40s} | largest neighbour angle at the skeleton start")
        n = warp(scene, sk, depth="keep").warped_normals
        print(f"{'keep':40s} | {_neighbour_angles(n)[start].max():.2f}")
        try:
            for fr in fractions:
                D.STRETCH_SIGMA = fr
                n = warp(scene, sk, depth="scale").warped_normals
                print(f"{'scale, STRETCH_SIGMA = %.3f' % fr:40s} | {_neighbour_angles(n)[start].max():.2f}")
        finally:
            D.STRETCH_SIGMA = kept


if __name__ == "__main__":
    import sys

    if len(sys.argv) > 1 and sys.argv[1] == "--built":
        built([float(v) for v in sys.argv[2:]] or [0.01, 0.02, 0.025, 0.03, 0.04, 0.06])
    else:
        run()
