"""Rendered objects with known 3-D truth for the documentation's pictures (docs/normals.png,
docs/relight_shadows.png), so that no picture in the repository is made from the DiLiGenT
photos (their licence does not clearly allow copies: they are used in tests and benchmarks only).

Each object is a height field over the floor, seen from straight above: ``z = depth *
sqrt(g) + relief``, where ``g > 0`` is the silhouette (so the outline is an occluding contour,
as on a real object) and ``relief`` is a smooth field of bumps and grooves that vanishes toward
the outline. Photos are the package's Blinn-Phong model (:func:`rgbnwarp.light.shade`) times
a cast-shadow test marched through the height field (``tests/capture_scenes.cast_shadow``:
the object shadows itself and the floor), plus a darkening toward the outline that the model
does not know (as a real surface's falloff at grazing view). :func:`truth_strokes` places light
strokes with the render's truth, where a user would place them by eye.

Conventions: pixel (x, y) = (column, row), y down; heights in pixels; normals in the OpenGL
frame (x right, y up, z to the viewer): ``n ∝ (-dz/dx, +dz/drow, 1)``; light directions from
the surface to the light.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from capture_scenes import cast_shadow  # noqa: E402

from rgbnwarp.light import Lighting, shade  # noqa: E402
from rgbnwarp.sketch import LightStrokes  # noqa: E402

FLOOR_ALBEDO = (0.30, 0.31, 0.33)
RIM_DARKENING = 0.15  # photo x (1 - 0.15 (1 - sqrt(n_z))): outside the model


@dataclass
class Scene:
    """One rendered object: height (H, W) px (0 on the floor), unit normals (H, W, 3) (OpenGL frame;
    (0, 0, 1) on the floor), albedo (H, W, 3) linear (the floor's off the mask) and its mask (H, W)."""

    name: str
    height: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray


def _object(name, g, g_x, g_row, depth, relief, albedo):
    """A scene from the silhouette function ``g`` (its derivatives along x and down the rows),
    the depth of the round part (px), a relief height field (px) and the object's albedo."""
    mask = g > 0
    s = np.sqrt(np.clip(g, 0.0, None))
    r_row, r_x = np.gradient(relief)
    # n ∝ (-dz/dx, dz/drow, 1) multiplied through by sqrt(g): finite up to the outline
    n = np.stack([-(0.5 * depth * g_x + s * r_x), 0.5 * depth * g_row + s * r_row, s], axis=-1)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n[~mask] = (0.0, 0.0, 1.0)
    z = np.where(mask, depth * s + relief, 0.0)
    alb = np.where(mask[..., None], albedo, np.array(FLOOR_ALBEDO))
    return Scene(name, z, n.astype(np.float32), alb.astype(np.float32), mask)


def _window(g, width):
    """0 at the outline, rising smoothly to 1 where ``g >= width``: the relief fades before the rim."""
    t = np.clip(g / width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _gauss(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def ball(size=200, texture=False):
    """A sphere (radius 0.42 size), plain cream (DiLiGenT's ball's role) or with a
    longitude/latitude checker (``texture``)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    c, r = size / 2.0, 0.42 * size
    u, v = (x - c) / r, (y - c) / r
    g = 1.0 - u * u - v * v
    nz = np.sqrt(np.clip(g, 0, 1))
    lon, lat = np.arctan2(u, nz + 1e-9), np.arcsin(np.clip(-v, -1, 1))
    t = 0.5 + 0.5 * np.tanh(6 * np.sin(7 * lon)) * np.tanh(6 * np.sin(6 * lat)) if texture else np.zeros_like(g)
    albedo = t[..., None] * np.array([0.72, 0.32, 0.12]) + (1 - t[..., None]) * np.array([0.80, 0.72, 0.56])
    return _object("ball", g, -2 * u / r, -2 * v / r, r, np.zeros_like(g), albedo)


def figure(shape=(230, 200)):
    """A sitting figure (body, head, two ears) with bumps and grooves on its body and dark paint
    (eyes, spots): DiLiGenT's cat's role. Its relief is what no silhouette shows."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    lobes = [  # centre x, y, sigma x, y (fractions of the width / height), weight
        (0.50, 0.66, 0.24, 0.20, 1.0),   # body
        (0.53, 0.32, 0.17, 0.13, 0.9),   # head
        (0.40, 0.17, 0.05, 0.06, 0.55),  # ears
        (0.66, 0.17, 0.05, 0.06, 0.55),
    ]
    f = np.zeros((h, w))
    f_x = np.zeros((h, w))
    f_row = np.zeros((h, w))
    for cx, cy, sx, sy, wt in lobes:
        e = wt * _gauss(x, y, cx * w, cy * h, sx * w, sy * h)
        f += e
        f_x += -e * (x - cx * w) / (sx * w) ** 2
        f_row += -e * (y - cy * h) / (sy * h) ** 2
    t0 = 0.42
    g, g_x, g_row = (f - t0) / t0, f_x / t0, f_row / t0
    bumps = (0.10 * w * _gauss(x, y, 0.36 * w, 0.70 * h, 0.07 * w, 0.07 * w)     # a paw
             + 0.08 * w * _gauss(x, y, 0.64 * w, 0.76 * h, 0.06 * w, 0.06 * w)   # a knee
             + 0.05 * w * _gauss(x, y, 0.53 * w, 0.38 * h, 0.045 * w, 0.03 * w)  # a muzzle
             - 0.025 * w * np.exp(-0.5 * ((y - (0.56 * h + 0.12 * (x - 0.5 * w))) / (0.03 * h)) ** 2)
             * _gauss(x, y, 0.5 * w, 0.56 * h, 0.2 * w, 0.2 * h))                 # a groove
    relief = bumps * _window(g, 0.25)
    spots = (_gauss(x, y, 0.46 * w, 0.30 * h, 0.018 * w, 0.012 * h) + _gauss(x, y, 0.61 * w, 0.30 * h,
             0.018 * w, 0.012 * h) + 0.8 * _gauss(x, y, 0.70 * w, 0.58 * h, 0.06 * w, 0.05 * h))
    paint = np.clip(spots, 0, 1)[..., None]
    albedo = (1 - paint) * np.array([0.78, 0.76, 0.72]) + paint * np.array([0.16, 0.12, 0.10])
    return _object("figure", g, g_x, g_row, 0.45 * w, relief, albedo)


def pot(shape=(170, 260)):
    """A wide, flatter body with a raised collar, a lid knob that casts shadows, ribs and painted
    bands: DiLiGenT's pot1's role."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    cx, cy, a, b = 0.5 * w, 0.55 * h, 0.46 * w, 0.42 * h
    u, v = (x - cx) / a, (y - cy) / b
    g = 1.0 - u * u - v * v
    ring = np.hypot((x - cx) / (0.22 * w), (y - 0.42 * h) / (0.16 * h))
    relief = (0.10 * w * np.exp(-0.5 * ((ring - 1.0) / 0.12) ** 2)         # the collar
              + 0.12 * w * _gauss(x, y, cx, 0.42 * h, 0.035 * w, 0.05 * h)  # the knob
              + 0.006 * w * np.cos(14 * np.arctan2(y - cy, x - cx)) * _window(ring - 1.3, 0.3))  # ribs
    relief = relief * _window(g, 0.3)
    band = 0.5 + 0.5 * np.tanh(8 * np.sin(2 * math.pi * (y / h) * 3.0 + 0.6))
    albedo = band[..., None] * np.array([0.74, 0.64, 0.46]) + (1 - band[..., None]) * np.array([0.42, 0.50, 0.44])
    return _object("pot", g, -2 * u / a, -2 * v / b, 0.30 * w, relief, albedo)


def direction(azimuth, elevation):
    """Unit vector toward a light at ``azimuth`` (degrees from +x toward +y, the image's up) and
    ``elevation`` (degrees above the picture plane)."""
    a, e = math.radians(azimuth), math.radians(elevation)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def render(scene, lighting: Lighting):
    """The photo of ``scene`` under ``lighting``: ambient everywhere, the direct term and the lobe
    where the light is seen (cast shadows from the height field), darker toward the outline.

    Returns
    -------
    photo : (H, W, 3) float32 array
        Linear, clipped to [0, 1].
    lit : (H, W) bool array
        Pixels the light reaches (not in a cast shadow).
    """
    d = lighting.direction
    slope = d[2] / max(math.hypot(d[0], d[1]), 1e-9)
    reach = int(min(float(scene.height.max()) / slope + 3, 2 * max(scene.mask.shape)))
    lit = ~cast_shadow(scene.height, d, steps=max(reach, 2))
    ambient = scene.albedo * lighting.ambient
    direct = shade(scene.albedo, scene.normals, Lighting(ambient=[0, 0, 0], direction=d,
                                                         intensity=lighting.intensity,
                                                         specular=lighting.specular,
                                                         shininess=lighting.shininess))
    photo = ambient + direct * lit[..., None]
    rim = 1.0 - RIM_DARKENING * (1.0 - np.sqrt(np.clip(scene.normals[..., 2], 0, 1)))
    photo = photo * np.where(scene.mask, rim, 1.0)[..., None]
    return np.clip(photo, 0.0, 1.0).astype(np.float32), lit


def truth_strokes(scene, lighting, lit, saturated, spacing=14):
    """Strokes a user would place by eye, placed with the render's truth: a dot on the peak of
    the highlight and dots on a grid over the lit, unclipped mid-tones (0.3 <= n.l <= 0.8)."""
    n = scene.normals.astype(np.float64)
    d = lighting.direction
    half = (d + [0.0, 0.0, 1.0]) / np.linalg.norm(d + [0.0, 0.0, 1.0])
    ok = scene.mask & lit & ~saturated
    nh = np.where(ok, n @ half, -1.0)
    row, col = np.unravel_index(int(np.argmax(nh)), nh.shape)
    nl = n @ d
    mid = ok & (nl >= 0.3) & (nl <= 0.8)
    grid = np.zeros_like(mid)
    grid[spacing // 2::spacing, spacing // 2::spacing] = True
    rr, cc = np.nonzero(mid & grid)
    return LightStrokes(highlight=[[[float(col), float(row)]]],
                        midtone=[[[float(c), float(r)]] for r, c in zip(rr, cc)], brush_radius=2.0)
