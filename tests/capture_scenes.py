"""Rendered photometric-stereo captures with known normals, for the capture tests.

Everything is in the project's frame: normals and lights x right, y up, z toward
the viewer; height gradients ``p = dz/dx = -n_x/n_z``, ``q = dz/drow = +n_y/n_z``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from rgbnwarp import io as B


def lights_ring(count=24, elevations=(35.0, 55.0, 75.0), seed=3):
    """Well spread unit light directions toward the viewer's hemisphere."""
    rng = np.random.default_rng(seed)
    out = []
    per = int(np.ceil(count / len(elevations)))
    for i, el in enumerate(elevations):
        az = np.linspace(0, 360, per, endpoint=False) + 17 * i + rng.uniform(0, 5)
        e = np.radians(el)
        for a in np.radians(az):
            out.append([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return np.array(out[:count])


def bumps(shape=(72, 88), height=22.0):
    """Height field z (pixels) of smooth bumps and a dimple, its normals, a textured albedo."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.zeros(shape)
    for cx, cy, s, a in ((0.3, 0.35, 0.14, 1.0), (0.68, 0.55, 0.18, 0.8), (0.45, 0.75, 0.1, -0.6),
                         (0.8, 0.2, 0.09, 0.7)):
        z += a * height * np.exp(-((x - cx * w) ** 2 + (y - cy * h) ** 2) / (2 * (s * w) ** 2))
    p = np.gradient(z, axis=1)  # dz/dx
    q = np.gradient(z, axis=0)  # dz/drow
    n = np.stack([-p, q, np.ones(shape)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    t = 0.5 + 0.5 * np.sin(x / 5.0) * np.cos(y / 7.0)
    albedo = np.stack([0.3 + 0.5 * t, 0.5 - 0.2 * t, 0.25 + 0.3 * (1 - t)], axis=-1)
    return z, n, albedo


def cast_shadow(z, light, steps=60):
    """Pixels whose ray toward ``light`` passes under the height field (bool (H, W))."""
    lx, ly, lz = light
    horiz = np.hypot(lx, ly)
    if horiz < 1e-6:
        return np.zeros(z.shape, bool)
    dx, drow = lx / horiz, -ly / horiz  # image rows go down, the frame's y up
    slope = lz / horiz
    rows, cols = np.mgrid[0:z.shape[0], 0:z.shape[1]].astype(np.float64)
    shadow = np.zeros(z.shape, bool)
    for s in np.arange(1.0, steps, 0.5):
        zz = ndimage.map_coordinates(z, [rows + s * drow, cols + s * dx], order=1, mode="nearest")
        shadow |= zz > z + s * slope + 1e-6
    return shadow


def render(normals, albedo, lights, *, z=None, specular=0.0, shininess=40.0, ambient=0.0,
           noise=0.0, gain=0.8, seed=0):
    """Photos (K, H, W, 3) linear float, clipped to [0, 1] (1 = saturated).

    Lambertian ``gain * albedo * max(n.l, 0)``, plus Blinn-Phong ``specular * (h.n)^shininess``
    (white) where lit, cast shadows from the height field ``z`` when given, an ambient term
    ``ambient * albedo`` everywhere, and Gaussian noise.
    """
    rng = np.random.default_rng(seed)
    photos = []
    for l in lights:
        nl = np.clip(normals @ l, 0, None)
        img = gain * albedo * nl[..., None]
        if specular:
            hv = l + np.array([0.0, 0.0, 1.0])
            hv /= np.linalg.norm(hv)
            img = img + specular * (np.clip(normals @ hv, 0, None) ** shininess * (nl > 0))[..., None]
        if z is not None:
            img = img * ~cast_shadow(z, l)[..., None]
        img = img + ambient * albedo
        if noise:
            img = img + rng.normal(0, noise, img.shape)
        photos.append(np.clip(img, 0.0, 1.0))
    return np.array(photos, dtype=np.float32)


def mirror_sphere(shape, circle, light, *, width=0.01, peak=1.5):
    """A chrome ball's image under one distant light: a lobe around the reflection of v."""
    h, w = shape
    cx, cy, r = circle
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (x - cx) / r, -(y - cy) / r
    inside = u * u + v * v < 1.0
    nz = np.sqrt(np.clip(1 - u * u - v * v, 0, None))
    refl = np.stack([2 * nz * u, 2 * nz * v, 2 * nz * nz - 1], axis=-1)
    lobe = peak * np.exp((refl @ np.asarray(light) - 1.0) / width)
    return np.where(inside, np.clip(0.03 + lobe, 0, 1), 0.0)


def angles(n, gt, mask):
    """Angular errors in degrees inside ``mask``."""
    c = np.clip((n[mask].astype(np.float64) * gt[mask]).sum(axis=1), -1, 1)
    return np.degrees(np.arccos(c))


def write_diligent(folder, photos, lights, intensities=None, mask=None, bits=16):
    """Write a DiLiGenT-layout capture folder of linear PNGs."""
    folder.mkdir(parents=True, exist_ok=True)
    names = [f"{k + 1:03d}.png" for k in range(len(photos))]
    enc = B.ImageEncoding("uint16" if bits == 16 else "uint8", "linear", 3, ".png")
    for name, img in zip(names, photos):
        B.write_image(folder / name, img, enc)
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", lights, fmt="%.8f")
    if intensities is not None:
        np.savetxt(folder / "light_intensities.txt", intensities, fmt="%.8f")
    if mask is not None:
        B.write_mask(folder / "mask.png", mask)
    return names
