"""Pictures of the data types for notebooks and files: RGBN images, sketches, lightings and warp
results, side by side and titled.
"""

from __future__ import annotations

import html
import math
import cv2
import numpy as np
import base64
from .overlay import backdrop_from_file, draw_constraints, draw_polyline, write_overlay
from ..sketch import validate as validate_sketch
from ..constraints import build_constraints
from ..errors import InputError
from ..io.colour import linear_to_srgb8
from ..io.image import RGBNImage
from ..light import shade


__all__ = ['MAX_SIDE', 'PANEL_SIDE', 'Picture', 'png_bytes', 'to_picture', 'warp_result_picture', 'warp_result_png', 'warp_result_html', 'rgbn_picture', 'rgbn_png', 'sketch_picture', 'sketch_png', 'lighting_picture', 'lighting_png']


#: Largest width and height (pixels) of any PNG this module returns.
MAX_SIDE = 1024


#: Longer side (pixels) of one panel of a side-by-side picture (four fit in MAX_SIDE).
PANEL_SIDE = 248


#: Longer side of a single picture (a sketch over its image).
SINGLE_SIDE = 640


RESIDUE_GAIN = 4.0


_HEAD = 22  # title strip height (px)


_GAP = 4  # between panels (px)


_BG = 28  # grey level of the background


_FONT = cv2.FONT_HERSHEY_SIMPLEX


# BGR: the editor's colours (server/static/main.js), so a sketch looks the same in both
_CURVE = {"roi": (74, 213, 255), "target": (255, 208, 57), "skeleton": (64, 158, 255),
          "split": (255, 255, 255), "highlight": (220, 120, 255), "midtone": (120, 230, 90)}


class Picture:
    """A picture that displays itself in a notebook (PNG), with its pixels at hand.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array
        RGB (not OpenCV's BGR), 8-bit sRGB.

    Attributes
    ----------
    rgb : (H, W, 3) uint8 array
    """

    def __init__(self, rgb):
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"Picture needs an (H, W, 3) uint8 RGB array, got {rgb.dtype} {rgb.shape}")
        self.rgb = np.ascontiguousarray(rgb)

    @property
    def shape(self):
        """(H, W, 3) of the picture."""
        return self.rgb.shape

    def _repr_png_(self):
        return png_bytes(self.rgb)

    def __repr__(self):
        return f"Picture({self.rgb.shape[1]}x{self.rgb.shape[0]})"

    def save(self, path):
        """Write the picture (``.png``, ``.jpg`` or ``.tif``, atomically)."""
        write_overlay(path, cv2.cvtColor(self.rgb, cv2.COLOR_RGB2BGR))


def _fit(rgb, max_side=MAX_SIDE):
    h, w = rgb.shape[:2]
    s = min(1.0, max_side / max(h, w, 1))
    if s >= 1.0:
        return rgb
    size = (max(1, int(w * s)), max(1, int(h * s)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def png_bytes(rgb, *, max_side=MAX_SIDE):
    """PNG bytes of an RGB picture, reduced to at most ``max_side`` pixels a side.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array, RGB
    max_side : int
        Bound on width and height (default :data:`MAX_SIDE`).

    Returns
    -------
    bytes
        A PNG (OpenCV's encoder, zlib level 3: these are shown once, not stored).
    """
    pic = _fit(np.ascontiguousarray(rgb, dtype=np.uint8), max_side)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(pic, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 pictures
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _scale_for(shape, side):
    """Display scale: reduce to ``side``, or enlarge small buffers by a whole factor."""
    longer = max(shape[0], shape[1], 1)
    if longer > side:
        return side / longer
    return float(max(1, side // longer)) if longer * 2 <= side else 1.0


def _resized(array, scale):
    """``array`` (H, W[, C]) resized by ``scale``: area average down, nearest up."""
    if scale == 1.0:
        return np.ascontiguousarray(array)
    h, w = array.shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    method = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_NEAREST
    return cv2.resize(np.ascontiguousarray(array), size, interpolation=method)


def _linear8(image, exposure=None):
    """Linear float (H, W, 3) -> 8-bit sRGB RGB; ``exposure`` None: 1, or 1/p99.5 for HDR buffers."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    img = img[:, :, :3]
    if exposure is None:
        exposure = _exposure(img)
    return linear_to_srgb8(np.nan_to_num(img * exposure))


def _exposure(img):
    """1, or 1 / the 99.5th percentile for buffers brighter than white (HDR, PS albedos)."""
    finite = np.asarray(img)[np.isfinite(img)]
    top = float(np.percentile(finite, 99.5)) if finite.size else 1.0
    return 1.0 / top if top > 1.0 else 1.0


def _normals8(normals):
    n = np.nan_to_num(np.asarray(normals, dtype=np.float32))
    out = np.rint((np.clip(n, -1.0, 1.0) + 1.0) * 127.5).astype(np.uint8)
    out[~np.any(n != 0, axis=2)] = 0
    return out


def _residue8(residue):
    r = np.nan_to_num(np.asarray(residue, dtype=np.float32))
    return np.rint(np.clip(0.5 + RESIDUE_GAIN * r, 0.0, 1.0) * 255.0).astype(np.uint8)


def _titled(panel, title, width=None):
    """The panel under a title strip (RGB), padded to ``width``."""
    h, w = panel.shape[:2]
    width = max(w, width or 0)
    out = np.full((h + _HEAD, width, 3), _BG, np.uint8)
    out[_HEAD:, :w] = panel
    text = title
    while len(text) > 3 and cv2.getTextSize(text, _FONT, 0.42, 1)[0][0] > width - 10:
        text = text[:-4] + ".."  # shortened to fit the panel
    cv2.putText(out, text, (5, 15), _FONT, 0.42, (235, 235, 235), 1, cv2.LINE_AA)
    return out


def _strip(panels):
    """Titled panels side by side, bounded by MAX_SIDE."""
    height = max(p.shape[0] for p in panels)
    cols = []
    for k, p in enumerate(panels):
        col = np.full((height, p.shape[1], 3), _BG, np.uint8)
        col[: p.shape[0]] = p
        cols.append(col)
        if k < len(panels) - 1:
            cols.append(np.full((height, _GAP, 3), _BG, np.uint8))
    return _fit(np.concatenate(cols, axis=1))


_KINDS = ("color", "normals", "residue", "mask")


def to_picture(*buffers, kind="color", titles=None, side=SINGLE_SIDE):
    """A displayable picture of one buffer, or of several side by side.

    Parameters
    ----------
    *buffers : (H, W, 3) or (H, W) arrays
        Linear colour (``kind="color"``), unit normals (``"normals"``), a
        signed residue (``"residue"``, shown as ``0.5 + 4 R``) or a mask in
        [0, 1] / bool (``"mask"``, white = 1).
    kind : str or sequence of str
        One of ``"color"``, ``"normals"``, ``"residue"``, ``"mask"``, or one per buffer.
    titles : sequence of str, optional
        A title strip over each panel.
    side : int
        Longer side of one panel (the whole stays within :data:`MAX_SIDE`).

    Returns
    -------
    Picture

    Raises
    ------
    InputError
        For an unknown kind or a buffer that is not an image.
    """
    if not buffers:
        raise InputError("to_picture: give at least one buffer")
    kinds = [kind] * len(buffers) if isinstance(kind, str) else list(kind)
    if len(kinds) != len(buffers) or any(k not in _KINDS for k in kinds):
        raise InputError(f"kind must be one of {', '.join(_KINDS)} (or one per buffer), got {kind!r}")
    if titles is not None and len(titles) != len(buffers):
        raise InputError(f"titles: give one per buffer ({len(buffers)}), got {len(titles)}")
    side = int(min(side, MAX_SIDE // len(buffers)))
    panels = []
    for k, (buf, kd) in enumerate(zip(buffers, kinds)):
        arr = np.asarray(buf)
        if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (1, 3)) or arr.dtype.kind not in "fiub":
            raise InputError(f"buffer {k}: expected an (H, W) or (H, W, 3) numeric image, got "
                             f"{arr.dtype} {arr.shape}")
        arr = arr.astype(np.float32)
        small = _resized(arr, _scale_for(arr.shape[:2], side))
        if small.ndim == 2:
            small = small[:, :, None]
        if kd == "normals":
            pic = _normals8(np.broadcast_to(small, small.shape[:2] + (3,)))
        elif kd == "residue":
            pic = _residue8(np.repeat(small, 3, axis=2) if small.shape[2] == 1 else small)
        elif kd == "mask":
            grey = np.rint(np.clip(small.mean(axis=2), 0.0, 1.0) * 255.0).astype(np.uint8)
            pic = np.repeat(grey[:, :, None], 3, axis=2)
        else:
            pic = _linear8(small)
        panels.append(_titled(pic, titles[k]) if titles is not None else pic)
    if len(panels) == 1:
        return Picture(_fit(panels[0]))
    return Picture(_strip(panels))


def warp_result_picture(res):
    """Side by side: input | colour-only warp | relit | residue (as many as the result has).

    Parameters
    ----------
    res : rgbnwarp.warp.WarpResult

    Returns
    -------
    (H, W, 3) uint8 RGB array
        Each panel's longer side is at most :data:`PANEL_SIDE` pixels, the
        whole at most :data:`MAX_SIDE` wide. Colour-only results show input |
        colour-only warp; global-mode results title the relit panel with the
        new light. The residue is ``0.5 + 4 R``.
    """
    h, w = np.asarray(res.result).shape[:2]
    s = _scale_for((h, w), PANEL_SIDE)
    original = getattr(res, "original", None)
    first = _resized(original if original is not None else res.color_warp, s)
    # the same exposure for every colour panel (from the first, reduced), so that they compare
    exposure = _exposure(first)
    panels = []
    if original is not None:
        panels.append(_titled(_linear8(first, exposure), "input"))
    relit = res.warped_normals is not None
    panels.append(_titled(_linear8(_resized(res.color_warp, s), exposure), "colour-only warp"))
    if relit:
        mode = (res.report or {}).get("mode")
        title = "relit"
        if mode == "global" and res.new_lighting is not None:
            az, el = res.new_lighting.azimuth_elevation
            title = f"relit, new light {az:.0f}/{el:.0f} deg"
        panels.append(_titled(_linear8(_resized(res.result, s), exposure), title))
        if res.residue is not None:
            panels.append(_titled(_residue8(_resized(res.residue, s)), f"residue x{RESIDUE_GAIN:g}"))
    return _strip(panels)


def warp_result_png(res):
    """PNG bytes of :func:`warp_result_picture` (``WarpResult._repr_png_``)."""
    return png_bytes(warp_result_picture(res))


def _fmt(value, digits=3):
    if value is None:
        return "–"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def warp_result_html(res):
    """The result's picture (inline PNG) and its report's key figures as a compact table.

    Parameters
    ----------
    res : rgbnwarp.warp.WarpResult

    Returns
    -------
    str
        HTML (``WarpResult._repr_html_``): mode, size, steps, samples,
        smallest det(DW), folded and uncovered pixels, fit and grid errors,
        the light used (and the new one in global mode), seconds.
    """
    rep = res.report or {}
    steps = rep.get("steps") or []
    h, w = np.asarray(res.result).shape[:2]
    modes = {"relit": "relit", "color": "colour-only", "global": "relit under a new light"}
    mode = rep.get("mode")
    rows = [("mode", modes.get(mode, mode or "–")), ("size", f"{w} x {h} px")]
    if steps:
        rows.append(("steps", len(steps)))
        rows.append(("samples (values, Hermite)", f"{rep.get('n_values')}, {rep.get('n_hermite')}"))
        rows.append(("smallest det(DW)", _fmt(rep.get("min_det"))))
        rows.append(("folded pixels", rep.get("folded_pixels")))
        rows.append(("uncovered pixels", f"{rep.get('uncovered_pixels')} (fill: {rep.get('fill')})"))
        fit = [((s.get("fit") or {}).get("max_value_residual_px")) for s in steps]
        fit = [f for f in fit if isinstance(f, (int, float))]
        if fit:
            rows.append(("fit residual (px, max)", _fmt(max(fit), 2)))
        grid = max(float(s.get("field_grid_max_error_px") or 0.0) for s in steps)
        rows.append(("field grid error (px, max)", _fmt(grid, 2)))
    for key, label in (("lighting", "light"), ("new_lighting", "new light")):
        light = getattr(res, key, None)
        if light is not None:
            az, el = light.azimuth_elevation
            rows.append((label, f"az {az:.1f}°, el {el:.1f}°, i {light.intensity:.3g}, "
                                f"k_s {light.specular:.3g}, α {light.shininess:.3g}, colour "
                                + ("white" if light.color is None
                                   else " ".join(f"{v:.3g}" for v in light.color))))
    if "seconds_total" in rep:
        rows.append(("seconds", _fmt(float(rep["seconds_total"]), 3)))
    warnings = [n for s in steps for n in s.get("notes", [])]
    body = "".join(f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(str(k))}</th>"
                   f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>" for k, v in rows)
    notes = "".join(f"<li>{html.escape(str(n))}</li>" for n in warnings)
    png = base64.b64encode(warp_result_png(res)).decode("ascii")
    return (f"<div class='rgbnwarp-result'><img alt='rgbnwarp WarpResult' "
            f"src='data:image/png;base64,{png}' style='max-width:100%'/>"
            f"<table style='font-size:90%'>{body}</table>"
            + (f"<ul style='font-size:90%'>{notes}</ul>" if notes else "") + "</div>")


def rgbn_picture(rgbn):
    """The three buffers side by side: shaded | albedo | normals (a plain picture: shaded only).

    Parameters
    ----------
    rgbn : rgbnwarp.io.RGBNImage

    Returns
    -------
    (H, W, 3) uint8 RGB array
        Panels of at most :data:`PANEL_SIDE` pixels; the albedo is shown with
        its own exposure when it exceeds 1 (photometric-stereo albedos may).
    """
    h, w = rgbn.shape
    s = _scale_for((h, w), PANEL_SIDE)
    enc = rgbn.encoding
    title = f"shaded {w}x{h}, {enc.dtype} {enc.colorspace}"
    panels = [_titled(_linear8(_resized(rgbn.shaded, s)), title)]
    if rgbn.has_normals:
        known = int(np.count_nonzero(rgbn.mask))
        panels.append(_titled(_linear8(_resized(rgbn.albedo, s)), "albedo"))
        note = "" if known == h * w else f", known on {100.0 * known / (h * w):.0f}%"
        panels.append(_titled(_normals8(_resized(rgbn.normals, s)), f"normals{note}"))
    else:
        panels[0] = _titled(_linear8(_resized(rgbn.shaded, s)), f"{title} (no albedo/normals)",
                            width=int(PANEL_SIDE * 1.5))
    return _strip(panels)


def rgbn_png(rgbn):
    """PNG bytes of :func:`rgbn_picture` (``RGBNImage._repr_png_``)."""
    return png_bytes(rgbn_picture(rgbn))


def _backdrop(image, side=None):
    """What ``Sketch.show`` accepts -> ((H, W) of the full picture, uint8 sRGB RGB picture).

    With ``side``, linear buffers are reduced to the display size before they are encoded
    (a 12-megapixel picture costs tens of milliseconds, not seconds). None passes as (None, None).
    """
    if image is None:
        return None, None
    linear = None
    if isinstance(image, RGBNImage):
        linear = image.shaded
    elif hasattr(image, "result") and hasattr(image, "color_warp"):  # a WarpResult: its result
        linear = image.result
    elif isinstance(image, Picture):
        return image.rgb.shape[:2], image.rgb
    else:
        arr = _array_backdrop(image)
        if arr.dtype == np.uint8:
            return arr.shape[:2], arr
        linear = arr
    shape = linear.shape[:2]
    small = _resized(linear, min(1.0, _scale_for(shape, side))) if side else linear
    return shape, _linear8(small)


def _array_backdrop(image):
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        return cv2.cvtColor(backdrop_from_file(image), cv2.COLOR_BGR2RGB)
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4):
        raise InputError(f"image must be an (H, W, 3) picture, an RGBNImage, a WarpResult or a "
                         f"file path, got shape {arr.shape}")
    arr = np.repeat(arr, 3, axis=2) if arr.shape[2] == 1 else arr[:, :, :3]
    if arr.dtype == np.uint8:  # already 8-bit sRGB codes
        return np.ascontiguousarray(arr)
    return np.asarray(arr, dtype=np.float32)  # linear


def _extent(sketch):
    pts = []
    for st in sketch.steps:
        pts += [st.roi, st.target, st.split_points]
        for sk in st.skeletons:
            pts += [sk.source, sk.target]
    if sketch.light is not None:
        pts += list(sketch.light.highlight) + list(sketch.light.midtone)
    pts = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pts if np.size(p)]
    if not pts:
        return 64, 64
    top = np.max(np.concatenate(pts), axis=0)
    return int(max(16, math.ceil(top[1]) + 16)), int(max(16, math.ceil(top[0]) + 16))


def _draw_curves(img, sketch, scale):
    """The sketch's curves as drawn (BGR, in place), like the editor: ROI, L, skeletons, strokes."""
    t = 2 if max(img.shape[:2]) >= 400 else 1
    if sketch.light is not None:
        brush = max(1, int(round(2 * sketch.light.brush_radius * scale)))
        for strokes, colour in ((sketch.light.highlight, _CURVE["highlight"]),
                                (sketch.light.midtone, _CURVE["midtone"])):
            for stroke in strokes:
                p = np.asarray(stroke, dtype=np.float64).reshape(-1, 2)
                if len(p) == 1:
                    p = np.vstack([p, p])
                layer = img.copy()
                draw_polyline(layer, p, colour, brush, scale)
                cv2.addWeighted(layer, 0.55, img, 0.45, 0, dst=img)
    for k, st in enumerate(sketch.steps):
        roi = np.asarray(st.roi, dtype=np.float64).reshape(-1, 2)
        target = np.asarray(st.target, dtype=np.float64).reshape(-1, 2)
        draw_polyline(img, roi, _CURVE["roi"], t, scale, closed=True)
        for sk in st.skeletons:
            draw_polyline(img, np.asarray(sk.source).reshape(-1, 2), _CURVE["skeleton"], 1, scale)
            draw_polyline(img, np.asarray(sk.target).reshape(-1, 2), _CURVE["skeleton"], t + 1, scale)
        draw_polyline(img, target, _CURVE["target"], t + 1, scale)
        off = (scale - 1) / 2
        for p in np.asarray(st.split_points, dtype=np.float64).reshape(-1, 2):
            cv2.circle(img, tuple(int(round(v * scale + off)) for v in p), 5, _CURVE["split"], 2, cv2.LINE_AA)
        if len(sketch.steps) > 1 and len(roi):
            x, y = (int(round(v * scale + off)) for v in roi[0])
            cv2.putText(img, str(k + 1), (x + 4, y - 4), _FONT, 0.5, _CURVE["roi"], 1, cv2.LINE_AA)


def _legend(img, sketch):
    rows = [("ROI", "roi"), ("target curve L", "target")]
    if any(st.skeletons for st in sketch.steps):
        rows.append(("skeleton (thin: source)", "skeleton"))
    if any(len(np.asarray(st.split_points).reshape(-1, 2)) for st in sketch.steps):
        rows.append(("split points", "split"))
    if sketch.light is not None and sketch.light.highlight:
        rows.append(("highlight stroke", "highlight"))
    if sketch.light is not None and sketch.light.midtone:
        rows.append(("midtone stroke", "midtone"))
    width = 36 + max(cv2.getTextSize(text, _FONT, 0.4, 1)[0][0] for text, _ in rows)
    box = img[: 8 + 15 * len(rows), : width]
    box[:] = (box * 0.35).astype(np.uint8)
    y = 15
    for text, key in rows:
        cv2.line(img, (6, y - 4), (24, y - 4), _CURVE[key], 3, cv2.LINE_AA)
        cv2.putText(img, text, (30, y), _FONT, 0.4, (245, 245, 245), 1, cv2.LINE_AA)
        y += 15


def sketch_picture(sketch, image=None, *, step=None, side=SINGLE_SIDE):
    """The sketch's curves over a picture (``Sketch.show``).

    Parameters
    ----------
    sketch : rgbnwarp.sketch.Sketch
    image : RGBNImage, WarpResult, Picture, (H, W, 3) array, path, or None
        The picture under the curves (an RGBNImage's shaded buffer, a
        WarpResult's result; float arrays are linear, uint8 arrays sRGB codes).
        None: a dark canvas just large enough to hold the curves.
    step : int, optional
        Draw what the system understood from this step instead (regions,
        fixed and moving arcs, samples; :func:`rgbnwarp.display.overlay.draw_constraints`,
        the picture of ``rgbnwarp sketch show``); needs ``image``.
    side : int
        Longer side of the picture (at most :data:`MAX_SIDE`).

    Returns
    -------
    Picture
        RGB, at most ``side`` pixels a side; the drawing is made at that
        size, so lines stay sharp.

    Raises
    ------
    SketchError
        When the sketch does not fit the picture (:func:`rgbnwarp.sketch.validate`).
    InputError
        For an image that is not a picture, or ``step`` out of range.
    """
    side = int(min(side, MAX_SIDE))
    shape, back = _backdrop(image, None if step is not None else side)
    light = sketch.light
    if sketch.steps or (light is not None and (light.highlight or light.midtone)):
        validate_sketch(sketch, shape)  # (an empty sketch is no sketch file, but it can be shown)
    if step is not None:
        if back is None:
            raise InputError("step: drawing what the system understood needs the picture; pass image=")
        if not isinstance(step, (int, np.integer)) or not 0 <= step < len(sketch.steps):
            raise InputError(f"step must be a step index in 0..{len(sketch.steps) - 1}, got {step!r}")
        cons = build_constraints(sketch.steps[step], shape, step_index=int(step))
        drawn = draw_constraints(cons, cv2.cvtColor(back, cv2.COLOR_RGB2BGR))
        return Picture(_fit(cv2.cvtColor(drawn, cv2.COLOR_BGR2RGB), side))
    if back is None:
        h, w = _extent(sketch)
        back = np.full((h, w, 3), 48, np.uint8)
        for x in range(0, w, 50):  # a faint 50 px grid, since there is no picture to place it
            back[:, x] = 62
        for y in range(0, h, 50):
            back[y, :] = 62
    if shape is None:
        shape = back.shape[:2]
    s = _scale_for(shape, side)
    h, w = shape
    # smooth when enlarging (curves are drawn at the new size; the picture is only a backdrop)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    img = back if back.shape[1::-1] == size else cv2.resize(
        back, size, interpolation=cv2.INTER_AREA if back.shape[1] > size[0] else cv2.INTER_LINEAR)
    img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    img = (img * 0.8).astype(np.uint8)  # darken a little so that the curves stand out
    _draw_curves(img, sketch, s)
    _legend(img, sketch)
    return Picture(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def sketch_png(sketch):
    """PNG bytes of the sketch on a canvas holding it (``Sketch._repr_png_``)."""
    return png_bytes(sketch_picture(sketch).rgb)


def lighting_picture(lighting, *, side=256):
    """A grey sphere lit by ``lighting``, the light's position marked on it.

    Parameters
    ----------
    lighting : rgbnwarp.light.Lighting
    side : int
        Diameter of the sphere's picture (pixels, at most :data:`MAX_SIDE`).

    Returns
    -------
    (side + 40, side, 3) uint8 RGB array
        The sphere (albedo 0.8, the full model: ambient, diffuse in the light's
        colour, specular),
        the light's direction projected on the image plane as a yellow dot
        (a hollow ring when the light is behind the sphere, ``d_z < 0``) joined
        to the centre, and a caption with azimuth, elevation, intensity,
        ``k_s`` and ``alpha``.

    Conventions: the sphere's normals are in the OpenGL frame, so a light up
    and to the right (azimuth 45°) is marked up and to the right.
    """
    side = int(min(max(side, 96), MAX_SIDE))
    r = side / 2 - 6
    c = (side - 1) / 2
    y, x = np.mgrid[0:side, 0:side].astype(np.float64)
    u, v = (x - c) / r, (y - c) / r
    inside = u * u + v * v < 1.0
    nz = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, 1.0))
    normals = (np.stack([u, -v, nz], axis=-1) * inside[..., None]).astype(np.float32)
    albedo = np.where(inside[..., None], 0.8, 0.0).astype(np.float32) * np.ones(3, np.float32)
    lit = shade(albedo, normals, lighting)
    img = np.full((side, side, 3), _BG, np.uint8)
    img[inside] = _linear8(lit, 1.0)[inside]
    img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    cv2.circle(img, (int(round(c)), int(round(c))), int(round(r)), (90, 90, 90), 1, cv2.LINE_AA)
    d = lighting.direction
    p = (int(round(c + r * d[0])), int(round(c - r * d[1])))
    centre = (int(round(c)), int(round(c)))
    cv2.line(img, centre, p, (0, 200, 255), 1, cv2.LINE_AA)
    if d[2] >= 0:
        cv2.circle(img, p, 7, (0, 0, 0), -1, cv2.LINE_AA)
        cv2.circle(img, p, 5, (0, 230, 255), -1, cv2.LINE_AA)
    else:
        cv2.circle(img, p, 6, (0, 230, 255), 2, cv2.LINE_AA)
    az, el = lighting.azimuth_elevation
    cap = np.full((40, side, 3), _BG, np.uint8)
    lines = [f"az {az:.1f}  el {el:.1f} deg{'  (behind)' if d[2] < 0 else ''}",
             f"i {lighting.intensity:.3g}  k_s {lighting.specular:.3g}  alpha {lighting.shininess:.3g}"]
    for k, text in enumerate(lines):
        cv2.putText(cap, text, (5, 15 + 17 * k), _FONT, 0.42, (235, 235, 235), 1, cv2.LINE_AA)
    return cv2.cvtColor(np.concatenate([img, cap], axis=0), cv2.COLOR_BGR2RGB)


def lighting_png(lighting):
    """PNG bytes of :func:`lighting_picture` (``Lighting._repr_png_``)."""
    return png_bytes(lighting_picture(lighting))
