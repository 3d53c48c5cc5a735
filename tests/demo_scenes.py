"""Scenes built from the package's demo that several test modules share."""

from __future__ import annotations

import dataclasses

from rgbnwarp.io.image import RGBNImage
from rgbnwarp.apps.demo import render_scene
from rgbnwarp.light import shade


def full_rgbn(color=None):
    """Albedo and normals known everywhere: the demo's ball on a flat backdrop, rendered by the
    model under the demo's light, of colour ``color`` (None: white). Returns (rgbn, lighting)."""
    rgbn, lighting = render_scene()
    normals = rgbn.normals.copy()
    normals[~rgbn.mask] = [0.0, 0.0, 1.0]
    albedo = rgbn.albedo.copy()
    albedo[~rgbn.mask] = [0.4, 0.45, 0.5]
    if color is not None:
        lighting = dataclasses.replace(lighting, color=color)
    return RGBNImage(albedo, normals, shade(albedo, normals, lighting)), lighting


def demo_photo_folder(folder):
    """The demo's ball saved into ``folder`` as a photo (photo.png, its 8-bit sRGB encoding)
    and a mask (mask.png), with the demo's sketch (sketch.json); returns (rgbn, lighting)."""
    from rgbnwarp import io as B
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch

    rgbn, lighting = render_scene()
    B.write_image(folder / "photo.png", rgbn.shaded, rgbn.encoding)
    B.write_mask(folder / "mask.png", rgbn.mask)
    S.save(demo_sketch(), folder / "sketch.json")
    return rgbn, lighting
