"""The box a transport kernel writes, checked once, and the refusal of maps that read outside
the picture (shared by the masked warp and the fused step).
"""

from __future__ import annotations

from ..errors import InputError


def _box(box_origin, image_shape, shape):
    """(bx, by, H, W, h, w) of buffers of ``shape`` (h, w) covering the box at ``box_origin`` of a picture
    of ``image_shape`` (None: the buffers are the whole picture)."""
    bx, by = (int(v) for v in box_origin)
    if image_shape is None:
        if bx or by:
            raise InputError("box_origin needs image_shape (the whole picture's (H, W))")
        return 0, 0, int(shape[0]), int(shape[1]), int(shape[0]), int(shape[1])
    H, W = int(image_shape[0]), int(image_shape[1])
    if bx < 0 or by < 0 or by + shape[0] > H or bx + shape[1] > W:
        raise InputError(f"buffers of {shape[1]}x{shape[0]} at box_origin=(x={bx}, y={by}) do not "
                         f"fit inside the {W}x{H} picture (image_shape)")
    return bx, by, H, W, int(shape[0]), int(shape[1])


def _refuse_bad(bad):
    if bad.any():
        raise InputError("W(x) reads outside the buffers' box: the box must hold every pixel "
                         "the step reads (rgbnwarp.transport.read_box)")
