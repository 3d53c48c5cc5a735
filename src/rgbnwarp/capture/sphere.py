"""Light directions from a mirror (chrome) sphere seen in the photos.

The classic set-up without a light stage: a chrome ball beside the object;
each distant light makes one small highlight on it. Under the orthographic
view ``v = (0, 0, 1)``, the ball's normal at image point ``(x, y)`` of a circle
with centre ``(cx, cy)`` and radius ``r`` is ``n = ((x − cx)/r, −(y − cy)/r, n_z)``
(y up in the normal frame, image rows go down), and the highlight shows the
light where the mirror reflects the view into it: ``l = 2 (n · v) n − v``.

The highlight's direction is the intensity-weighted mean of the reflection
directions of its pixels (then normalised), not the reflection at its centroid
pixel: on an orthographic mirror sphere every pixel covers the same solid angle
of reflected directions (``dΩ = 4 dA / r²``: the normal's solid angle
``dA / (r² n_z)`` times the mirror's ``4 n_z``), so this mean is the mean of the
light's lobe, unbiased by the sphere's foreshortening.

The circle is given (``(cx, cy, r)`` in pixels) or measured from a mask of the
sphere: centre = centroid of its largest blob, radius = sqrt(area / π).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError

__all__ = ["SphereCircle", "circle_from_mask", "sphere_light", "SphereCalibrator"]


class SphereCircle:
    """Where the mirror sphere is in the photos.

    Parameters
    ----------
    cx, cy : float
        Centre in pixel coordinates (x = column, y = row, y down).
    r : float
        Radius in pixels.
    """

    def __init__(self, cx, cy, r):
        vals = [float(v) for v in (cx, cy, r)]
        if not all(np.isfinite(vals)) or vals[2] < 3:
            raise InputError(f"sphere circle ({cx}, {cy}, {r}): needs a finite centre and a radius "
                             "of at least 3 pixels")
        self.cx, self.cy, self.r = vals

    def to_dict(self):
        return {"cx": self.cx, "cy": self.cy, "r": self.r}

    @classmethod
    def parse(cls, text):
        """From ``"CX,CY,R"``."""
        parts = str(text).split(",")
        try:
            if len(parts) != 3:
                raise ValueError
            return cls(*[float(p) for p in parts])
        except ValueError:
            raise InputError(f"sphere {text!r}: expected CX,CY,R in pixels, e.g. 120,340,45") from None


def circle_from_mask(mask, label="sphere mask"):
    """The circle of the largest blob of a sphere mask.

    Parameters
    ----------
    mask : (H, W) bool array
    label : str
        Name of the mask for messages.

    Returns
    -------
    SphereCircle
    """
    m = np.asarray(mask, bool).astype(np.uint8)
    count, lab, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8)
    if count < 2:
        raise InputError(f"{label}: is empty; paint the mirror sphere white")
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    area = float(stats[big, cv2.CC_STAT_AREA])
    if area < 30:
        raise InputError(f"{label}: the largest white blob has {int(area)} pixels; the sphere "
                         "must be at least ~6 pixels across")
    cx, cy = centroids[big]
    return SphereCircle(cx, cy, np.sqrt(area / np.pi))


def sphere_light(image, circle, *, saturated=None, label="photo", rim=0.9, threshold=0.5):
    """The light direction shown by one photo's highlight on the mirror sphere.

    Parameters
    ----------
    image : (H, W, 3) or (H, W) float array
        Linear photo.
    circle : SphereCircle
    saturated : (H, W) bool array, optional
        Saturated pixels count as the brightest (clipped highlights).
    label : str
        Name of the photo for messages.
    rim : float
        Only pixels within ``rim * r`` of the centre are searched (the rim is
        blurred by the sphere's silhouette and reflects grazing directions).
    threshold : float
        The highlight is the connected region around the brightest pixel above
        ``threshold`` × its value (background subtracted).

    Returns
    -------
    direction : (3,) float64 unit vector
        Toward the light (x right, y up, z toward the viewer).
    info : dict
        ``centre`` (x, y) of the highlight in pixels, ``pixels`` in it, ``peak``.

    Raises
    ------
    InputError
        No highlight on the sphere (it is dark or uniform).
    """
    img = np.asarray(image, dtype=np.float64)
    grey = img.mean(axis=2) if img.ndim == 3 else img
    H, W = grey.shape
    x0, x1 = int(max(0, np.floor(circle.cx - circle.r))), int(min(W, np.ceil(circle.cx + circle.r) + 1))
    y0, y1 = int(max(0, np.floor(circle.cy - circle.r))), int(min(H, np.ceil(circle.cy + circle.r) + 1))
    if x1 <= x0 or y1 <= y0:
        raise InputError(f"{label}: the sphere circle ({circle.cx:g}, {circle.cy:g}, r {circle.r:g}) "
                         "lies outside the photo")
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    u = (xx - circle.cx) / circle.r
    w = -(yy - circle.cy) / circle.r
    inside = u * u + w * w <= rim * rim
    g = grey[y0:y1, x0:x1].copy()
    if saturated is not None:
        g[np.asarray(saturated, bool)[y0:y1, x0:x1]] = max(g.max(), 1.0)
    vals = g[inside]
    if vals.size < 10:
        raise InputError(f"{label}: the sphere circle covers under 10 pixels of the photo")
    base = float(np.median(vals))
    peak = float(vals.max())
    if not peak > base + 1e-6 or not peak > 0:
        raise InputError(f"{label}: no highlight on the mirror sphere (it is uniformly "
                         f"{'dark' if peak <= 0 else 'lit'}); check the sphere circle or the photo")
    above = inside & (g - base > threshold * (peak - base))
    count, lab = cv2.connectedComponents(above.astype(np.uint8), connectivity=8)
    flat = np.where(inside, g, -np.inf)
    top = np.unravel_index(int(np.argmax(flat)), flat.shape)
    region = lab == lab[top]
    weight = (g - base)[region]
    nu, nw = u[region], w[region]
    nz = np.sqrt(np.clip(1.0 - nu * nu - nw * nw, 0.0, None))
    # reflection of v = (0, 0, 1) about n: l = 2 n_z n - v
    refl = np.stack([2 * nz * nu, 2 * nz * nw, 2 * nz * nz - 1.0], axis=1)
    d = (weight[:, None] * refl).sum(axis=0)
    d /= np.linalg.norm(d)
    cxh = float((weight * xx[region]).sum() / weight.sum())
    cyh = float((weight * yy[region]).sum() / weight.sum())
    return d, {"centre": [cxh, cyh], "pixels": int(region.sum()), "peak": peak}


class SphereCalibrator:
    """Collects one light per photo while the photos stream by (``read_stack``'s ``on_photo``).

    Parameters
    ----------
    circle : SphereCircle
    labels : list of str
        Photo names for messages.
    """

    def __init__(self, circle, labels):
        self.circle = circle
        self.labels = labels
        self.directions = np.full((len(labels), 3), np.nan)
        self.info = [None] * len(labels)

    def __call__(self, k, image, saturated):
        self.directions[k], self.info[k] = sphere_light(image, self.circle, saturated=saturated,
                                                        label=self.labels[k])

    def report(self):
        return {"circle": self.circle.to_dict(),
                "highlights": [dict(photo=lbl, **(i or {})) for lbl, i in zip(self.labels, self.info)]}
