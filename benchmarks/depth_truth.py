"""The depth models against rendered 3-D truth (issue 25, item 1).

A Blinn–Phong dome (a ball half sunk in a textured plane: its rim at the plane's height) is
rendered in float64, 4x4 supersampled and box-filtered; each edit is drawn as a sketch and
its 3-D truth rendered the same way:

    stretch   closed L: the outline stretched in x by 1.2, the depth kept (an ellipsoid):
              keep's truth
    grow      closed L: the outline grown by 15 % (a bigger ball): scale's truth
    shrink    closed L: shrunk by 15 % (a smaller ball, the plane uncovered): scale's truth
    push      open L: the right side pushed out (the left arc fixed). Its 3-D truth moves
              every surface point with the sketch's own warp (the forward map of the
              fitted field, evaluated exactly at every sub-pixel sample) and scales its
              height above the plane by det(DW)^(-1/2) -- scale's truth (``push/keep``:
              the height carried instead, keep's truth, for reference)

The light is given to the warp (``lighting=``), so no estimate enters. For each case and
mode the table gives the mean absolute error (linear values, all channels) of the relit
result against the truth over the interior (inside the new silhouette, more than 2.5 px from
it), the same for the colour-only warp, and the error in the band of +-2.5 px around the new
silhouette.

    python benchmarks/depth_truth.py [--radius 40] [--field-step N] [--tile PX]
                                     [--pictures DIR] [--figure PNG] [--cases a,b]

``--pictures`` writes, per case, input | truth | keep | scale | colour-only and the error maps
(x8), zoomed 3x; ``--figure`` the stretch, grow and push cases cropped into one picture.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

SS = 4  # supersampling per axis
BAND_PX = 2.5


def lighting():
    from rgbnwarp.light import Lighting
    from rgbnwarp.warp.options import light_direction

    return Lighting(ambient=np.array([0.10, 0.10, 0.11]), direction=light_direction(35.0, 45.0),
                    intensity=0.85, specular=0.35, shininess=40.0)


def shade64(albedo, normals, light):
    """Blinn–Phong in float64: rho a + rho i max(d.n, 0) + k_s i max(h.n, 0)^alpha."""
    d = np.asarray(light.direction, np.float64)
    hv = d + np.array([0.0, 0.0, 1.0])
    hv /= np.linalg.norm(hv)
    dn = np.clip(normals @ d, 0.0, None)
    hn = np.clip(normals @ hv, 0.0, None)
    return (albedo * (np.asarray(light.ambient) + light.intensity * dn[..., None])
            + light.specular * light.intensity * (hn ** light.shininess)[..., None])


class Scene:
    """The dome of radius ``radius`` px on the plane, in a picture sized to hold every edit."""

    def __init__(self, radius=40.0, contact=90.0, object_mask=False):
        self.R = float(radius)
        # the dome is a cap of a ball of radius Rs meeting the plane at ``contact`` degrees
        # (90: a half-sunk ball, its rim a silhouette)
        self.Rs = self.R / math.sin(math.radians(contact))
        self.z0 = math.sqrt(max(self.Rs ** 2 - self.R ** 2, 0.0))
        self.object_mask = object_mask  # albedo and normals known on the object only
        self.h = int(round(4.0 * self.R))
        self.w = int(round(5.0 * self.R))
        self.c = np.array([0.5 * self.w - 0.5, 0.5 * self.h - 0.5])

    # -- textures (in the surface's own image coordinates) -----------------------------
    def dome_albedo(self, p):
        u = (p[..., 0] - self.c[0]) / self.R
        v = (p[..., 1] - self.c[1]) / self.R
        t = 0.5 + 0.5 * np.sin(2.2 * math.pi * u) * np.cos(1.7 * math.pi * v)
        return (np.array([0.70, 0.36, 0.18]) * t[..., None]
                + np.array([0.78, 0.72, 0.55]) * (1 - t[..., None]))

    def plane_albedo(self, p):
        s = 0.5 + 0.5 * np.sin((p[..., 0] + 0.6 * p[..., 1]) * 2 * math.pi / (0.45 * self.R))
        return np.array([0.40, 0.45, 0.50]) * (0.85 + 0.15 * s[..., None])

    # -- the dome's surface at source points p ------------------------------------------
    def height(self, p):
        """Height above the plane (0 off the dome) and whether p is on the dome."""
        q2 = ((p - self.c) ** 2).sum(-1)
        on = q2 < self.R ** 2
        return np.where(on, np.sqrt(np.clip(self.Rs ** 2 - q2, 0.0, None)) - self.z0, 0.0), on

    def normal(self, p):
        u = (p[..., 0] - self.c[0]) / self.Rs
        v = (p[..., 1] - self.c[1]) / self.Rs
        nz = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
        return np.stack([u, -v, nz], -1)  # y up: image rows go down

    # -- rendering ------------------------------------------------------------------------
    def fine_points(self):
        off = (np.arange(SS) + 0.5) / SS - 0.5
        ys = (np.arange(self.h)[:, None] + off[None, :]).ravel()
        xs = (np.arange(self.w)[:, None] + off[None, :]).ravel()
        X, Y = np.meshgrid(xs, ys)
        return np.stack([X, Y], -1)  # (h*SS, w*SS, 2)

    def box(self, a):
        h, w = self.h, self.w
        return a.reshape(h, SS, w, SS, *a.shape[2:]).mean(axis=(1, 3))

    def render(self, on, albedo, normals, light, plane=None):
        """(RGBN image, coverage) from fine-sample buffers: the object where ``on``, the
        plane elsewhere (normals up; its albedo ``plane``, by default where it lies)."""
        from rgbnwarp.io.image import RGBNImage

        p = self.fine_points()
        up = np.zeros(p.shape[:2] + (3,))
        up[..., 2] = 1.0
        n = np.where(on[..., None], normals, up)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        rho = np.where(on[..., None], albedo, self.plane_albedo(p) if plane is None else plane)
        shaded = self.box(shade64(rho, n, light))
        nb = self.box(n)
        nb /= np.linalg.norm(nb, axis=-1, keepdims=True)
        cover = self.box(on.astype(np.float64))
        mask = cover >= 0.5 if self.object_mask else np.ones((self.h, self.w), bool)
        img = RGBNImage(self.box(rho).astype(np.float32), (nb * mask[..., None]).astype(np.float32),
                        shaded.astype(np.float32), mask=mask)
        return img, cover

    def original(self, light):
        p = self.fine_points()
        _, on = self.height(p)
        return self.render(on, self.dome_albedo(p), self.normal(p), light)

    # -- sketches -------------------------------------------------------------------------
    def circle(self, sx=1.0, sy=1.0, n=240):
        t = np.linspace(0, 2 * math.pi, n, endpoint=False)
        return np.stack([self.c[0] + sx * self.R * np.cos(t), self.c[1] + sy * self.R * np.sin(t)], 1)

    def push_target(self, amount=0.25, half_angle=70.0, n=61):
        a = math.radians(half_angle)
        t = np.linspace(-a, a, n)
        r = self.R * (1.0 + amount * np.cos(t * math.pi / (2 * a)) ** 2)
        return np.stack([self.c[0] + r * np.cos(t), self.c[1] + r * np.sin(t)], 1)


def affine_case(scene, light, sx, sy, depth_kept, splits=0):
    """Truth and sketch of a closed L scaling the outline by (sx, sy) about the centre.

    The truth's surface point at x comes from W(x) = c + (x - c) / (sx, sy); its height is
    kept (``depth_kept``: an ellipsoid) or scaled by sqrt(sx sy) (a uniform scale: a ball).
    ``splits`` pairs of split points mark corresponding angles on the ROI and on L (arc-length
    pairing alone does not map a circle onto an ellipse affinely)."""
    from rgbnwarp import sketch as S

    p = scene.fine_points()
    src = scene.c + (p - scene.c) / np.array([sx, sy])
    _, on = scene.height(src)
    n = scene.normal(src)
    # the height z(W) (kept) or k z(W) for k = sx = sy: the gradient g(W) DW, times k
    gx, gy = -n[..., 0], n[..., 1]  # times n_z
    k = 1.0 if depth_kept else math.sqrt(sx * sy)
    nn = np.stack([-gx * k / sx, gy * k / sy, n[..., 2]], -1)
    truth, cover = scene.render(on, scene.dome_albedo(src), nn, light)
    split = np.zeros((0, 2))
    if splits:
        t = np.linspace(0, 2 * math.pi, splits, endpoint=False) + 0.1
        on_roi = np.stack([scene.c[0] + scene.R * np.cos(t), scene.c[1] + scene.R * np.sin(t)], 1)
        on_l = scene.c + (on_roi - scene.c) * [sx, sy]
        split = np.concatenate([on_roi, on_l])
    step = S.Step(roi=scene.circle(), target=scene.circle(sx, sy), split_points=split)
    return truth, cover, S.Sketch(steps=[step])


def turn_case(scene, light, degrees=40.0):
    """Truth and sketch of a closed L turning the dome and the plane around it by ``degrees``
    (counter-clockwise on screen) about the centre: the surface point at x comes from
    W(x) = c + R^T (x - c) and its normal turns with it, under the same light (both models'
    truth: det DW = 1). The ROI is a rectangle around the dome whose corners are split points
    paired with the turned corners (a circle turned onto itself would pair with itself
    unturned), and a skeleton across the dome turns with it."""
    from rgbnwarp import sketch as S

    a = math.radians(degrees)
    rot = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])  # y down

    def turned(q):
        return scene.c + (q - scene.c) @ rot.T

    p = scene.fine_points()
    src = scene.c + (p - scene.c) @ rot  # R^T (p - c), row vectors
    _, on = scene.height(src)
    n = scene.normal(src)
    c, s = math.cos(a), math.sin(a)  # y up: the same turn is a positive rotation about z
    nn = np.stack([c * n[..., 0] - s * n[..., 1], s * n[..., 0] + c * n[..., 1], n[..., 2]], -1)
    truth, cover = scene.render(on, scene.dome_albedo(src), nn, light, plane=scene.plane_albedo(src))
    corners = scene.c + scene.R * np.array([[-1.4, -1.2], [1.4, -1.2], [1.4, 1.2], [-1.4, 1.2]])
    roi = np.concatenate([np.linspace(q, corners[(k + 1) % 4], 24, endpoint=False)
                          for k, q in enumerate(corners)])
    across = scene.c + np.linspace(-0.8, 0.8, 9)[:, None] * [scene.R, 0.0]
    step = S.Step(roi=roi, target=turned(roi), skeletons=[S.Skeleton(across, turned(across))],
                  split_points=np.concatenate([corners, turned(corners)]), fixed="none")
    return truth, cover, S.Sketch(steps=[step])


def inside_polygon(p, poly):
    """Even-odd rule: whether each point p (..., 2) lies inside the closed polygon (N, 2)."""
    x, y = p[..., 0], p[..., 1]
    inside = np.zeros(x.shape, bool)
    a = np.asarray(poly, np.float64)
    b = np.roll(a, -1, axis=0)
    for (ax, ay), (bx, by) in zip(a, b):
        if ay == by:
            continue
        cross = (ay > y) != (by > y)
        xi = ax + (y - ay) * (bx - ax) / (by - ay)
        inside ^= cross & (x < xi)
    return inside


def push_case(scene, light, depth="scale", amount=0.25):
    """Truth and sketch of the open L pushing the right side out, from the fitted field itself."""
    from rgbnwarp import sketch as S
    from rgbnwarp.constraints import build_constraints
    from rgbnwarp.field import HBRBFField

    step = S.Step(roi=scene.circle(), target=scene.push_target(amount), fixed=(float(scene.c[0] - scene.R), float(scene.c[1])))
    cons = build_constraints(step, (scene.h, scene.w))
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed if len(cons.fixed) else None)
    p = scene.fine_points()
    inside = inside_polygon(p, cons.curves.target_boundary)
    eps = 0.01

    def zstar(q):
        F, J = fld.evaluate(q)
        W = q + F
        z, on = scene.height(W)
        if depth == "scale":
            det = (1 + J[..., 0, 0]) * (1 + J[..., 1, 1]) - J[..., 0, 1] * J[..., 1, 0]
            z = z / np.sqrt(det)
        return z, on, W

    z0, on, W = zstar(p)
    on &= inside
    # the truth's slopes straight from finite differences of its height (no formula shared
    # with the transport): central, eps = 0.01 px
    gx = (zstar(p + [eps, 0])[0] - zstar(p - [eps, 0])[0]) / (2 * eps)
    gy = (zstar(p + [0, eps])[0] - zstar(p - [0, eps])[0]) / (2 * eps)
    nn = np.stack([-gx, gy, np.ones_like(gx)], -1)
    nn /= np.linalg.norm(nn, axis=-1, keepdims=True)
    # outside Λ the picture is the original (the plane, or the uncovered plane in Γ)
    p_src = np.where(inside[..., None], W, p)
    truth, cover = scene.render(on, scene.dome_albedo(p_src), nn, light)
    return truth, cover, S.Sketch(steps=[step])


def regions(cover):
    """(interior, band) masks of a truth's coverage: inside the new silhouette more than
    BAND_PX from it, and within BAND_PX of it."""
    import cv2

    obj = (cover >= 0.5).astype(np.uint8)
    d_in = cv2.distanceTransform(obj, cv2.DIST_L2, 5)
    d_out = cv2.distanceTransform(1 - obj, cv2.DIST_L2, 5)
    interior = (cover >= 1.0) & (d_in > BAND_PX)
    band = ((obj == 1) & (d_in <= BAND_PX)) | ((obj == 0) & (d_out <= BAND_PX))
    return interior, band


def errors(img, truth, interior, band):
    e = np.abs(np.asarray(img, np.float64) - truth.shaded)
    return float(e[interior].mean()), float(e[band].mean())


CASES = ("stretch", "stretch/arc", "grow", "shrink", "push", "push/keep", "push/cap60", "turn")
TRUTH_OF = {"stretch": "keep", "stretch/arc": "keep", "grow": "scale", "shrink": "scale",
            "push": "scale", "push/keep": "keep", "push/cap60": "scale", "turn": "both"}
HELP = {"stretch": "closed L x1.2 in x, 16 split point pairs; an ellipsoid (depth kept)",
        "stretch/arc": "the same drawn without split points (arc-length pairing only)",
        "grow": "closed L x1.15; a bigger ball",
        "shrink": "closed L x0.85; a smaller ball",
        "push": "open L, right side pushed out by 0.25 R; height x det(DW)^-1/2",
        "push/keep": "the same edit, its height carried",
        "push/cap60": "push on a cap meeting the plane at 60 degrees (no vertical rim)",
        "turn": "closed L (a rectangle around the dome) turned by 40 degrees, corners split"}


def case(name, radius, light):
    """(scene, truth, coverage, sketch) of a case."""
    scene = Scene(radius, 60.0 if name == "push/cap60" else 90.0)
    if name == "stretch":
        return (scene,) + affine_case(scene, light, 1.2, 1.0, True, splits=16)
    if name == "stretch/arc":
        return (scene,) + affine_case(scene, light, 1.2, 1.0, True)
    if name == "grow":
        return (scene,) + affine_case(scene, light, 1.15, 1.15, False)
    if name == "shrink":
        return (scene,) + affine_case(scene, light, 0.85, 0.85, False)
    if name in ("push", "push/cap60"):
        return (scene,) + push_case(scene, light, "scale")
    if name == "push/keep":
        return (scene,) + push_case(scene, light, "keep")
    if name == "turn":
        return (scene,) + turn_case(scene, light)
    raise ValueError(f"unknown case {name!r}; known: {', '.join(CASES)}")


def run(radius=40.0, cases=CASES, field_step=None, tile=None, pictures=None, figure=None):
    """Rows (case, truth of, keep, scale, colour-only, band keep, band scale, band colour, px)."""
    from rgbnwarp import warp as P

    light = lighting()
    rows = []
    crops = []
    for name in cases:
        scene, truth, cover, sketch = case(name, radius, light)
        img, _ = scene.original(light)
        interior, band = regions(cover)
        out = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for depth in ("keep", "scale"):
                out[depth] = P.warp(img, sketch, lighting=light, depth=depth,
                                    field_step=field_step, tile=tile)
        e = {d: errors(out[d].result, truth, interior, band) for d in out}
        ec = errors(out["keep"].color_warp, truth, interior, band)
        rows.append((name, TRUTH_OF[name], e["keep"][0], e["scale"][0], ec[0], e["keep"][1],
                     e["scale"][1], ec[1], int(interior.sum())))
        if pictures is not None:
            _pictures(Path(pictures), name.replace("/", "_"), img, truth, out, interior | band)
        if figure is not None and name in FIGURE_CASES:
            crops.append(_crop_row(name, scene, truth, out))
    if figure is not None and crops:
        _figure(Path(figure), crops)
    return rows


FIGURE_CASES = ("stretch", "grow", "push")


def _crop_row(name, scene, truth, out, zoom=2):
    """truth | keep | scale | colour-only around the object, and their |error| x8 below."""
    import cv2

    from rgbnwarp.io.colour import linear_to_srgb8

    rx, ry = int(1.32 * scene.R), int(1.15 * scene.R)
    cx, cy = int(round(scene.c[0])), int(round(scene.c[1]))
    sl = (slice(max(cy - ry, 0), cy + ry), slice(max(cx - rx, 0), cx + rx))
    pics = [truth.shaded, out["keep"].result, out["scale"].result, out["keep"].color_warp]
    top = [linear_to_srgb8(np.clip(np.asarray(p, np.float64), 0, 1))[sl] for p in pics]
    bottom = [np.zeros_like(top[0])] + [
        linear_to_srgb8(np.clip(8 * np.abs(np.asarray(p, np.float64) - truth.shaded), 0, 1))[sl]
        for p in pics[1:]]
    grid = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    grid = cv2.resize(grid, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
    head = np.full((26, grid.shape[1], 3), 32, np.uint8)
    w = grid.shape[1] // 4
    for k, title in enumerate((f"{name}: truth ({TRUTH_OF[name]}'s)", "keep", "scale",
                               "colour-only")):
        cv2.putText(head, title, (6 + k * w, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235),
                    1, cv2.LINE_AA)
    return np.concatenate([head, grid], 0)


def _figure(path, rows):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, w - r.shape[1]), (0, 0))) for r in rows]
    cv2.imwrite(str(path), np.concatenate(rows, 0)[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {path}  (per case: truth | keep | scale | colour-only; below: |error| x8)")


def _pictures(folder, name, img, truth, out, where):
    import cv2

    from rgbnwarp.io.colour import linear_to_srgb8

    folder.mkdir(parents=True, exist_ok=True)
    panels = [img.shaded, truth.shaded, out["keep"].result, out["scale"].result, out["keep"].color_warp]
    errs = [np.zeros_like(img.shaded)] + [np.clip(8 * np.abs(np.asarray(p, np.float64) - truth.shaded), 0, 1)
                                          for p in panels[1:]]
    top = np.concatenate([linear_to_srgb8(np.clip(p, 0, 1)) for p in panels], 1)
    bottom = np.concatenate([linear_to_srgb8(e) for e in errs], 1)
    pic = np.concatenate([top, bottom], 0)
    pic = cv2.resize(pic, None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)
    path = folder / f"depth_{name}.png"
    cv2.imwrite(str(path), pic[:, :, ::-1])
    print(f"wrote {path}  (input | truth | keep | scale | colour-only; below: |error| x8)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--radius", type=float, default=40.0)
    ap.add_argument("--field-step", type=int)
    ap.add_argument("--tile", type=int)
    ap.add_argument("--pictures", help="folder for one picture per case")
    ap.add_argument("--figure", help="PNG of the stretch, grow and push cases, cropped, side by side")
    ap.add_argument("--cases", default=",".join(CASES))
    a = ap.parse_args(argv)
    rows = run(a.radius, a.cases.split(","), a.field_step, a.tile, a.pictures, a.figure)
    print(f"dome radius {a.radius:g} px, {SS}x{SS} supersampled; mean |error| (linear) against the "
          f"rendered truth; field_step={a.field_step}, tile={a.tile}")
    print(f"{'case':11} {'truth of':8} | {'interior keep':>13} {'scale':>8} {'colour':>8} | "
          f"{'band keep':>9} {'scale':>8} {'colour':>8} | {'px':>6}")
    for r in rows:
        print(f"{r[0]:11} {r[1]:8} | {r[2]:13.4f} {r[3]:8.4f} {r[4]:8.4f} | {r[5]:9.4f} {r[6]:8.4f} "
              f"{r[7]:8.4f} | {r[8]:6d}")
    print()
    for r in rows:
        print(f"  {r[0]:11} {HELP[r[0]]}")


if __name__ == "__main__":
    main()
