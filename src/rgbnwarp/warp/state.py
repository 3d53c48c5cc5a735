"""The warp's state between steps: the picture, its layers and the box each step changed, read
and replaced through the state's methods.
"""

from __future__ import annotations

import numpy as np
from .. import compose as C
from ..transport import RelitBuffers, start as start_buffers
from .tiled import first_step_split
from ..light import NEUTRAL_SPLIT, SPLIT_CHANNELS, residue as light_residue, split_residue, unshadow_split


def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def _pad_box(box, pad, shape):
    h, w = shape
    return (max(box[0] - pad, 0), max(box[1] - pad, 0), min(box[2] + pad, w), min(box[3] + pad, h))


def _inside(inner, outer):
    return (outer is not None and inner[0] >= outer[0] and inner[1] >= outer[1]
            and inner[2] <= outer[2] and inner[3] <= outer[3])


def _crop(a, box):
    return a[box[1]:box[3], box[0]:box[2]]


class _WarpState:
    """What a warp changes, held over a box of the picture that grows as steps need it.

    Outside ``box`` every buffer is the input's own (colour and result the shaded picture,
    albedo, normals and known the inputs, the residue and its split those of the original,
    alpha 0, nothing uncovered), so only the box is stored: the memory and the work are
    the region's, not the picture's. Everything per pixel (the residue, its split, the
    relighting) gives the same bits on a box as on the picture; the transport reads the
    box with the picture's coordinates (``box_origin``/``image_shape`` of
    :func:`rgbnwarp.transport.warp_relit_step`); the box holds every pixel a step reads
    (:func:`rgbnwarp.transport.read_box`), writes, fills and blends.
    """

    def __init__(self, shaded, albedo, normals, mask, lighting, initial_split, relit, *,
                 keep_split=True, opacity=None, straight=None):
        self.shaded, self.albedo, self.normals, self.mask = shaded, albedo, normals, mask
        # a picture with an alpha channel: ``shaded`` and ``albedo`` are premultiplied,
        # ``straight`` the inputs' own (shaded, albedo); ``ta`` the alpha over the box,
        # (h, w, 1), transported and filled like the colours, ``ta_src`` what a step reads
        self.opacity = opacity
        self.original_shaded, self.original_albedo = straight if straight is not None else (shaded, albedo)
        self.ta = self.ta_src = None
        self.lighting, self.initial_split, self.relit = lighting, initial_split, relit
        # False: the residue split is not held (``split`` None; a one-step tiled warp relights
        # block by block); ``split_recipe`` says how transported_split makes it again
        self.keep_split = keep_split
        self.split_recipe = None
        self.split_patches = []  # (rows, cols, split) of blended band pixels (compose.object_band)
        self.shape = shaded.shape[:2]
        self.box = None
        self.src = self.buf = self.split = self.src_color = self.color = None
        self._known_f = (None, None)  # (src.known, it as float32): see src_known_f
        self.seam = self.uncovered = self.coverage = None
        self.step = 0  # index of the step running (0: src is the original itself)
        self.unshadow = None  # (old light's visibility, direct gain) the original split is taken by
        self.layers = []  # global mode: each step's soft band, relit under the new light at the end

    @property
    def origin(self):
        return self.box[0], self.box[1]

    def original(self, box):
        """(src, out, split) of the original picture over ``box``: relit, ``out`` holds
        copies (:func:`rgbnwarp.transport.start`); colour only, (src, copy, None)."""
        # the inputs' crops are views (read only): the box's copies are the outputs' alone
        sh = _crop(self.shaded, box)
        if not self.relit:
            return sh, np.array(sh, order="C"), None
        al, nr, mk = (_crop(a, box) for a in (self.albedo, self.normals, self.mask))
        if not self.keep_split:
            split = None
            src, out = start_buffers(sh, al, nr, mk, self.lighting)
        elif self.initial_split is None:
            split = np.empty(sh.shape[:2] + (SPLIT_CHANNELS,), np.float32)
            src, out = start_buffers(sh, al, nr, mk, self.lighting, split=split)
        else:
            split = np.array(_crop(self.initial_split, box), dtype=np.float32, order="C")
            src, out = start_buffers(sh, al, nr, mk, self.lighting)
        return src, out, split

    def original_split(self, box):
        """(split, known as float32) of the original over ``box``: what the first step reads
        (:func:`rgbnwarp.light.split_residue`, the values the state starts from)."""
        known = np.ascontiguousarray(_crop(self.mask, box), dtype=np.float32)
        if self.initial_split is not None:
            split = np.array(_crop(self.initial_split, box), dtype=np.float32, order="C")
        else:
            split = split_residue(*(_crop(a, box) for a in (self.shaded, self.albedo, self.normals)),
                                     self.lighting, mask=_crop(self.mask, box))
        if self.unshadow is not None:  # global mode under a changed light (see warp)
            seen, gain = self.unshadow
            unshadow_split(split, _crop(seen, box), normals=_crop(self.normals, box), direct_gain=gain)
        return split, known

    def src_known_f(self):
        """``src.known`` as float32 (the corner weights the split's transports read), made
        once per snapshot of the state (``src`` is read only during a step)."""
        known = self.src.known
        if self._known_f[0] is not known:
            self._known_f = (known, known.astype(np.float32))
        return self._known_f[1]

    def source_normals(self, box):
        """(normals, known) over ``box`` as the running step reads them: the state it reads
        (``src``) inside the state's box, the input's outside it (where no step changed a
        thing). Copies."""
        normals = np.array(_crop(self.normals, box), dtype=np.float32, order="C")
        known = np.array(_crop(self.mask, box), dtype=bool, order="C")
        ob = self.box
        if self.src is not None and ob is not None:
            ov = (max(box[0], ob[0]), max(box[1], ob[1]), min(box[2], ob[2]), min(box[3], ob[3]))
            if ov[0] < ov[2] and ov[1] < ov[3]:
                dst = (ov[0] - box[0], ov[1] - box[1], ov[2] - box[0], ov[3] - box[1])
                src = (ov[0] - ob[0], ov[1] - ob[1], ov[2] - ob[0], ov[3] - ob[1])
                _crop(normals, dst)[...] = _crop(self.src.normals, src)
                _crop(known, dst)[...] = _crop(self.src.known, src)
        return normals, known

    def residue_rows(self, r0, r1):
        """The original's residue on rows r0:r1 (what the state holds outside the box)."""
        rows = slice(r0, r1)
        res = light_residue(self.shaded[rows], self.albedo[rows], self.normals[rows], self.lighting)
        np.copyto(res, 0.0, where=~self.mask[rows, :, None])  # exactly 0 where unknown
        return res

    def ensure(self, need):
        """Grow the box to hold ``need`` = (x0, y0, x1, y1); the state outside the old box is
        the original's, so the new part is made from the inputs and the old box pasted in."""
        if _inside(need, self.box):
            return False
        new = _union(self.box, need)
        old, ob = self, self.box
        src0, buf, split = self.original(new)
        seam = np.zeros((new[3] - new[1], new[2] - new[0]), np.float32)
        uncovered = np.zeros(seam.shape, bool)
        coverage = np.zeros(seam.shape, np.float32)

        def paste(dst, a):
            _crop(dst, (ob[0] - new[0], ob[1] - new[1], ob[2] - new[0], ob[3] - new[1]))[...] = a

        def paste_state(dst, state):
            if self.relit:
                for name in RelitBuffers.__dataclass_fields__:
                    paste(getattr(dst, name), getattr(state, name))
            else:
                paste(dst, state)

        if ob is None or self.step == 0:
            src = src0
        elif (old.src if self.relit else old.src_color) is None:
            src = None  # a snapshot is taken next (snapshot())
        else:
            # a later step's snapshot of the state before it, grown the same way: outside the
            # old box it is the original's, which the new outputs hold before the old box is
            # pasted into them
            src = buf.copy()
        ta = ta_src = None
        if self.opacity is not None:
            ta = np.array(_crop(self.opacity, new)[:, :, None], dtype=np.float32, order="C")
            if ob is None or self.step == 0:
                ta_src = _crop(self.opacity, new)[:, :, None]  # (a view: read only)
            elif old.ta_src is not None:
                ta_src = ta.copy()  # (the state before the step, pasted below)
        if ob is not None:
            if ta is not None:
                paste(ta, old.ta)
                if ta_src is not None and self.step > 0:
                    paste(ta_src, old.ta_src)
            paste(seam, old.seam)
            paste(uncovered, old.uncovered)
            paste(coverage, old.coverage)
            paste_state(buf, old.buf if self.relit else old.color)
            if self.relit and split is not None:
                paste(split, old.split)
            if src is not None and src is not src0:
                paste_state(src, old.src if self.relit else old.src_color)
        self.box, self.seam, self.uncovered, self.coverage = new, seam, uncovered, coverage
        self.ta, self.ta_src = ta, ta_src
        if self.relit:
            self.src, self.buf, self.split, self.color = src, buf, split, buf.color
        else:
            self.src_color, self.color = src, buf
        return True

    def transported_split(self):
        """The residue split over the box after the warp, for a state that did not hold it
        (a one-step tiled warp): the original's, transported over Λ
        (:func:`rgbnwarp.warp.first_step_split`, the field evaluated again) and neutral
        on Γ, as the pipeline's fill leaves it -- the bits of the split the state would hold."""
        if self.split is not None:
            return self.split
        split = first_step_split(self.split_recipe, self)
        split[self.uncovered] = NEUTRAL_SPLIT  # one step: what is uncovered is its Γ
        bx, by = self.origin
        for rows, cols, values in self.split_patches:  # the band blended over the object
            split[rows - by, cols - bx] = values
        return split

    def snapshot(self):
        """A later step reads a copy of the state before it."""
        if self.relit:
            self.src = self.buf.copy()
        else:
            self.src_color = self.color.copy()
        if self.ta is not None:
            self.ta_src = self.ta.copy()
