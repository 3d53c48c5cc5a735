"""Rendered 3-D truth for the soft outline and Γ's fill (issue 25): an ellipsoid on a backdrop
with its contact shadow, rendered 4x supersampled, before and after an edit.

Shared by tests/compose/test_outline.py, tests/compose/test_fill.py and benchmarks/outline.py.

Conventions: pixel (x, y) = (column, row), y down, pixel ``[r, c]`` the unit square around
(x=c, y=r); normals in the OpenGL frame (x right, y up, z to the viewer).
"""

from __future__ import annotations

import cv2
import numpy as np

from rgbnwarp.io.image import RGBNImage
from rgbnwarp.light import Lighting, shade
from rgbnwarp.sketch import Sketch, Step

LIGHT = Lighting(ambient=[0.12, 0.12, 0.13], direction=[-0.35, 0.45, 0.82], intensity=0.85,
                 specular=0.25, shininess=30.0)
OBJECT_ALBEDO = (0.80, 0.46, 0.22)
SHADOW_DEPTH, SHADOW_REACH = 0.55, 3.0  # darkening at the outline, its fall-off (px)
SS = 4


def backdrop(shape, seed=3, level=0.32, texture=0.08):
    """A rendered backdrop (linear RGB): a lit plane whose albedo has a gradient and a fine
    texture (correlated noise, about 1.5 px grain) -- what a photo's wall or table shows."""
    h, w = shape
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    grain = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 0.8)
    grain /= grain.std()
    tint = np.array([0.92, 1.0, 1.12])
    light = 0.75 + 0.35 * (x / w) - 0.20 * (y / h)  # falls off across the plane
    return (level * light[..., None] * tint * (1.0 + texture * grain[..., None])).astype(np.float32)


def render(background, centre, axes, *, light=LIGHT, shadow=True):
    """An ellipsoid with semi-axes ``axes`` = (a, b, c) (x, y, depth; px) at ``centre`` over
    ``background`` (an (H, W, 3) linear picture, kept as it is where the object and its shadow
    are not), rendered with 4x4 samples a pixel.

    Returns
    -------
    rgbn : RGBNImage
        The supersampled picture; albedo, normals and the mask at pixel centres.
    inside : (H, W) float array
        The object's exact coverage of each pixel (4x4 samples).
    """
    h, w = background.shape[:2]
    cx, cy = centre
    a, b, c = axes
    o = (np.arange(SS) + 0.5) / SS - 0.5
    ys = (np.arange(h)[:, None] + o[None, :]).reshape(-1)
    xs = (np.arange(w)[:, None] + o[None, :]).reshape(-1)
    Y, X = np.meshgrid(ys, xs, indexing="ij")
    obj, inside, dark = _surface(X, Y, cx, cy, a, b, c, light, shadow)

    def box(v):
        return v.reshape(h, SS, w, SS, *v.shape[2:]).mean(axis=(1, 3))

    cover = box(inside.astype(np.float64))
    picture = box(obj * inside[..., None]) + background * box((1.0 - inside) * dark)[..., None]
    yc, xc = np.mgrid[0:h, 0:w].astype(np.float64)
    obj1, inside1, _ = _surface(xc, yc, cx, cy, a, b, c, light, False, normals_only=True)
    albedo = np.where(inside1[..., None], np.array(OBJECT_ALBEDO), 0.0).astype(np.float32)
    normals = np.where(inside1[..., None], obj1, 0.0).astype(np.float32)
    rgbn = RGBNImage(albedo, normals, np.clip(picture, 0, None).astype(np.float32), mask=inside1)
    return rgbn, cover


def _surface(X, Y, cx, cy, a, b, c, light, shadow, normals_only=False):
    u, v = (X - cx) / a, (Y - cy) / b
    rho2 = u * u + v * v
    inside = rho2 < 1.0
    nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0)) / c
    n = np.stack([u / a, -v / b, nz], axis=-1)  # the gradient of the implicit surface, y up
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~inside] = (0.0, 0.0, 1.0)
    if normals_only:
        return n, inside, None
    alb = np.broadcast_to(np.array(OBJECT_ALBEDO, np.float32), n.shape).copy()
    obj = shade(alb, n.astype(np.float32), light).astype(np.float64)
    dark = np.ones(X.shape)
    if shadow:
        rho = np.sqrt(rho2)
        grad = np.sqrt((u / a) ** 2 + (v / b) ** 2) / np.maximum(rho, 1e-9)
        dist = np.maximum((rho - 1.0) / np.maximum(grad, 1e-9), 0.0)  # to the outline, px
        dark = 1.0 - SHADOW_DEPTH * np.exp(-dist / SHADOW_REACH)
    return obj, inside, dark


def ellipse(centre, ra, rb, n=256):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre[0] + ra * np.cos(t), centre[1] + rb * np.sin(t)], axis=1)


def edit(background, centre, r, sx, sy=1.0, *, margin=0.0, depth="keep"):
    """A sphere of radius ``r`` reshaped to the ellipsoid (sx r, sy r, depth): the input, the
    truth and the sketch (a closed ROI ``margin`` px outside the outline, L the ROI scaled).

    ``depth``: "keep" (the height is kept: depth r) or "scale" (depth scaled like the outline,
    by sqrt(sx sy)).

    Returns
    -------
    (rgbn, truth, sketch, cover_new)
    """
    src, _ = render(background, centre, (r, r, r))
    c = r if depth == "keep" else r * np.sqrt(sx * sy)
    truth, cover = render(background, centre, (sx * r, sy * r, c))
    roi = ellipse(centre, r + margin, r + margin)
    L = ellipse(centre, sx * (r + margin), sy * (r + margin))
    sketch = Sketch(steps=[Step(roi=roi, target=np.vstack([L, L[:1]]))])
    return src, truth, sketch, cover


def band(shape, centre, ra, rb, half_width=2.5):
    """Pixels whose centre lies within ``half_width`` px of the ellipse (the new outline)."""
    from rgbnwarp.compose.outline import polyline_distance

    dist = polyline_distance(ellipse(centre, ra, rb, n=2048), shape, reach=half_width + 1.0,
                             closed=True)[0]
    return dist <= half_width
