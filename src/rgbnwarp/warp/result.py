"""What a warp returns: :class:`WarpResult`, and :class:`WindowedResult` whose full-size layers
are filled from the boxes on first read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np
from .._shared.jsonsafe import jsonable
from ..io.colour import LINEAR_FLOAT
# (imports of the other parts of the former module)
from .state import _crop
from .._shared.pictures import draw


__all__ = ['WarpResult', 'WindowedResult']


@dataclass
class WarpResult:
    """Everything one warp produces.

    Attributes
    ----------
    result : (H, W, 3) float32
        The final picture, linear (straight: not multiplied by ``opacity``).
    color_warp : (H, W, 3) float32
        The plain colour warp of the shaded picture, for comparison.
    warped_albedo, warped_normals, residue : (H, W, 3) float32 or None
        The warped buffers (None in colour-only mode); normals are zero where
        unknown; ``residue`` is the transported R.
    seam : (H, W) float32
        Seam mask in [0, 1] (along L and where W read outside the picture): where the
        composite may break and a user may refine it. Not the picture's transparency
        (that is ``opacity``); written as ``seam.png``.
    uncovered : (H, W) bool
        Γ: what the deformed objects no longer cover (filled in ``result``
        unless ``fill="none"``).
    coverage : (H, W) float32
        How much of each pixel the warped pictures cover (:mod:`rgbnwarp.compose.outline`):
        1 on the target regions, falling to 0 over the soft band beyond each new outline L,
        0 on Γ and where nothing moved; ``result = coverage · layer + (1 − coverage) ·
        under`` along L. The alpha of the new outline for a picture with transparency.
    known : (H, W) bool
        Where the warped albedo and normals are known.
    lighting : Lighting or None
        The light and material used for relighting.
    new_lighting : Lighting or None
        The new light of global mode.
    report : dict
        JSON-ready: mode, lighting, per-step sample counts, fit residuals,
        smallest det(DW), folded pixels, grid error, and seconds per stage.
    encoding : ImageEncoding
        The shaded input's encoding (outputs are written the same way).
    residue_split : (H, W, 12) float32 or None
        The transported residue split (:func:`rgbnwarp.light.split_residue`)
        that relit the result (``residue`` is the plain ``I - model``, for
        looking at). A one-step warp with ``tile`` relights block by block and
        does not keep it: it is made again (the field evaluated again, the same
        bits) when first read.
    original : (H, W, 3) float32 or None
        The shaded input itself (not a copy), for comparison.
    opacity : (H, W) float32 or None
        The picture's alpha, warped (docs/rgba.md), for an input with an alpha channel
        (:attr:`rgbnwarp.io.RGBNImage.alpha`); None for an opaque one. Carried with the
        colours (premultiplied, so that transparent pixels' colours do not bleed), times
        ``coverage`` along the new outline, and Γ's filled like its colours: transparent
        where the background was. ``result``, ``color_warp``, ``warped_albedo`` and
        ``residue`` are straight (divided by it; 0 where it is 0).
    original_opacity : (H, W) float32 or None
        The input's alpha itself (not a copy), beside ``original``.

    In a notebook the result displays itself (:mod:`rgbnwarp.display`):
    input | colour-only | relit | residue, and the report's key figures.

    :func:`warp` returns a :class:`WindowedResult` (a subclass) when it changed only a box
    of the picture: the same fields, made full-size when first read.
    """

    result: np.ndarray
    color_warp: np.ndarray
    warped_albedo: np.ndarray | None
    warped_normals: np.ndarray | None
    residue: np.ndarray | None
    seam: np.ndarray
    uncovered: np.ndarray
    known: np.ndarray
    lighting: object = None
    new_lighting: object = None
    report: dict = field(default_factory=dict)
    encoding: object = LINEAR_FLOAT
    residue_split: np.ndarray | None = None
    original: np.ndarray | None = field(default=None, repr=False)
    coverage: np.ndarray | None = None
    opacity: np.ndarray | None = None
    original_opacity: np.ndarray | None = field(default=None, repr=False)

    def _repr_png_(self):
        return draw("warp_result_png", self)

    def _repr_html_(self):
        return draw("warp_result_html", self)


def _jsonable(value):
    return jsonable(value, max_array=64)


class _Lazy:
    """A WarpResult field held as the input's picture with the warp's box pasted in,
    made into a full array only when it is read (then kept)."""

    def __init__(self, name):
        self.name = name

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        d = obj.__dict__
        if self.name not in d:
            d[self.name] = obj._materialise(self.name)
        return d[self.name]

    def __set__(self, obj, value):
        if value is not _PENDING:
            obj.__dict__[self.name] = value


_PENDING = object()


_LAZY_FIELDS = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                "uncovered", "known", "residue_split", "coverage", "opacity")


class WindowedResult(WarpResult):
    """A :class:`WarpResult` whose pictures are held as the input plus the box the warp
    changed (``report["box"]``): every field reads as the full array (made on first use,
    then kept), and :func:`save_result` writes the files straight from the input and the
    box, so a small region on a big picture costs memory in proportion to the region.
    """

    def __init__(self, state=None, rgbn=None, lighting=None, new_lighting=None, report=None,
                 **fields):
        if fields:  # dataclasses.replace(): every field given, as a plain WarpResult's
            self._state = None
            super().__init__(lighting=lighting, new_lighting=new_lighting, report=report, **fields)
            return
        self._state = state
        relit = state.relit
        super().__init__(
            result=_PENDING, color_warp=_PENDING,
            warped_albedo=_PENDING if relit else None, warped_normals=_PENDING if relit else None,
            residue=_PENDING if relit else None, seam=_PENDING, uncovered=_PENDING,
            known=_PENDING, lighting=lighting, new_lighting=new_lighting, report=report,
            encoding=rgbn.encoding, residue_split=_PENDING if relit else None,
            original=state.original_shaded, coverage=_PENDING,
            opacity=_PENDING if state.opacity is not None else None,
            original_opacity=state.opacity)

    def pending(self, name):
        """True while field ``name`` is still held as input + box (not made full yet)."""
        return name in _LAZY_FIELDS and name not in self.__dict__

    def parts(self, name):
        """``(outside, box, window)`` of a pending field: the full-size picture outside the
        box (an input array, None for zeros, or a callable ``rows(r0, r1)`` for the
        original's residue and split, made band by band), the box (x0, y0, x1, y1), and
        the window's values."""
        s = self._state
        relit = s.relit
        win = {"result": s.buf.result if relit else s.color, "color_warp": s.color,
               "seam": s.seam, "uncovered": s.uncovered, "coverage": s.coverage,
               "known": s.buf.known if relit else np.zeros(s.seam.shape, bool)}
        base = {"result": s.shaded, "color_warp": s.shaded, "seam": None, "uncovered": None,
                "coverage": None, "known": s.mask if relit else None}
        if relit:
            win.update(warped_albedo=s.buf.albedo, warped_normals=s.buf.normals,
                       residue=s.buf.residue)
            if name == "residue_split":  # made now when the state does not hold it
                win["residue_split"] = s.transported_split()
            base.update(warped_albedo=s.albedo, warped_normals=s.normals,
                        residue=s.residue_rows,
                        residue_split=(s.initial_split if s.initial_split is not None else
                                       (lambda r0, r1: s.original_split((0, r0, s.shape[1], r1))[0])))
        if s.opacity is not None:
            return _straight_parts(s, name, base[name], win[name]) if name != "opacity" else (
                s.opacity, s.box, s.ta[:, :, 0])
        return base[name], s.box, win[name]

    def _materialise(self, name):
        outside, box, window = self.parts(name)
        h, w = self._state.shape
        full = np.zeros((h, w) + window.shape[2:], window.dtype)
        if callable(outside):
            for r0 in range(0, h, _BAND):
                r1 = min(r0 + _BAND, h)
                full[r0:r1] = outside(r0, r1)
        elif outside is not None:
            full[...] = outside
        _crop(full, box)[...] = window
        return full


for _n in _LAZY_FIELDS:
    setattr(WindowedResult, _n, _Lazy(_n))


del _n


_BAND = 64  # rows of the original's residue and split made at a time


class _SplitOnRead(WarpResult):
    """A WarpResult of the whole picture whose ``residue_split`` is made when first read
    (a one-step tiled warp does not hold it: :meth:`_WarpState.transported_split`)."""

    def __init__(self, state=None, **fields):
        self._state = state
        if state is None:  # dataclasses.replace(): every field given
            super().__init__(**fields)
            return
        super().__init__(residue_split=_PENDING, **fields)

    def _materialise(self, name):
        return self._state.transported_split()


_SplitOnRead.residue_split = _Lazy("residue_split")


def _result(state, rgbn, lighting, new_lighting, report):
    """The WarpResult of a warp's state: plain full arrays when the box is the picture,
    else a WindowedResult (the input plus the box)."""
    h, w = state.shape
    if state.box != (0, 0, w, h):
        return WindowedResult(state, rgbn, lighting, new_lighting, report)
    relit = state.relit
    buf = state.buf
    fields = dict(
        result=buf.result if relit else state.color, color_warp=state.color,
        warped_albedo=buf.albedo if relit else None, warped_normals=buf.normals if relit else None,
        residue=buf.residue if relit else None, seam=state.seam, uncovered=state.uncovered,
        known=buf.known if relit else np.zeros((h, w), bool), lighting=lighting,
        new_lighting=new_lighting, report=report, encoding=rgbn.encoding,
        original=state.original_shaded, coverage=state.coverage,
        original_opacity=state.opacity)
    if state.opacity is not None:  # the premultiplied state divided by the warped alpha
        a = state.ta[:, :, 0]
        for name in _PREMULTIPLIED:
            if fields[name] is not None:
                fields[name] = _unpremultiply(fields[name], a)
        fields["opacity"] = np.ascontiguousarray(a)
    if relit and state.split is None:  # the split made when it is read
        return _SplitOnRead(state, **fields)
    return WarpResult(residue_split=state.split if relit else None, **fields)


#: The fields a warp of a picture with an alpha channel holds premultiplied (colour times
#: alpha) while it runs, and gives straight.
_PREMULTIPLIED = ("result", "color_warp", "warped_albedo", "residue")


#: Below this opacity a pixel's colour is not divided out (0): nothing of it is seen, and
#: the quotient of two vanishing numbers would be noise.
_MIN_OPACITY = 1e-6


def _unpremultiply(values, alpha):
    """Straight colour ``values / alpha`` ((h, w, 3) by (h, w)) where ``alpha`` is at least
    :data:`_MIN_OPACITY`, 0 elsewhere; a new float32 array."""
    a = np.asarray(alpha, dtype=np.float32)[:, :, None]
    out = np.zeros(np.shape(values), np.float32)
    np.divide(values, a, out=out, where=a >= np.float32(_MIN_OPACITY))
    return out


def _straight_parts(s, name, base, window):
    """:meth:`WindowedResult.parts` of a picture with an alpha channel: the premultiplied
    fields straight (the input's straight pictures outside the box, 0 where transparent;
    the box's divided by its warped alpha), the others as they are."""
    if name not in _PREMULTIPLIED:
        return base, s.box, window
    a_box = s.ta[:, :, 0]
    if name in ("result", "color_warp", "warped_albedo"):
        full = s.original_albedo if name == "warped_albedo" else s.original_shaded

        def rows(r0, r1):
            # the input's own straight values outside the box (not re-divided: bit for bit)
            return np.where(s.opacity[r0:r1, :, None] > 0, full[r0:r1], np.float32(0.0))
    else:  # the residue, made from the premultiplied inputs band by band

        def rows(r0, r1):
            return _unpremultiply(base(r0, r1), s.opacity[r0:r1])
    return rows, s.box, _unpremultiply(window, a_box)
