"""The memory guard: the peak a warp needs, the memory available, sizes written ``2G``."""

from __future__ import annotations

import math
import numpy as np
from ..errors import InputError


__all__ = ['estimate_peak', 'check_memory', 'available_memory', 'MemoryLimitError', 'SUGGESTED_TILE']


SUGGESTED_TILE = 1024


"""Tile side the memory guard suggests (pixels)."""


class MemoryLimitError(InputError):
    """The warp would need more memory than is available (raised before any work)."""


# Bytes a warp allocates beyond its inputs (measured with tracemalloc on the demo scene
# scaled up; see tests/warp/test_warp_tiled.py). Per picture pixel: only the constraints'
# full-size masks (Λ, Γ and their rasterising); the rest is per pixel of the box the warp
# changes (pipeline._WarpState: Λ's windows, what they read, the fill's and seam's
# margins): the inputs cropped to it (37), the state (colour, result, albedo, residue,
# normals float32 RGB + known: 61), the residue the first step reads (12), the residue
# split (12 float32), alpha, Γ and the coverage (compose.outline); per picture pixel the
# constraints' masks and Γ with the old near field (compose.outline: 2 more).
_PICTURE = 6


_BOX_RELIT = 37 + 5 * 12 + 1 + 12 + 48 + 4 + 1 + 4


_BOX_COLOUR = 12 + 12 + 4 + 1 + 4


# a later step reads a snapshot of the state before it
_SNAPSHOT_RELIT = 5 * 12 + 1


_SNAPSHOT_COLOUR = 12


# per window pixel of an untiled step: F (16) + DF (32) and on_grid's upsampling and
# refinement temporaries, the transport's outside/det rows, and in relit mode the split's
# window-sized warp (map 16 + split 48 + weights 8 + mask)
_WINDOW_FIELD = 48 + 40


_WINDOW_RELIT = 16 + 48 + 8 + 4


# per pixel of Λ in a tiled relit step: the split values kept until every tile has read
_REGION_TILED = 48 + 16


# the scale depth model (transport.depth): per window (or tile) pixel the field's Hessian and
# its lattice (48 + 8), per pixel of the relief's box (about the window) the normals read,
# the height, the relief and the integration's work (measured: +61 B per window pixel at
# 0.5 Mpx untiled, +50 tiled; tracemalloc, tests/transport/test_depth.py)
_WINDOW_HESSIAN = 48 + 8


_HEIGHT_BOX = 64


# the residue split over the box (not held by a one-step tiled warp: step_tiled)
_SPLIT = 48


_BASE = 64 << 20  # interpreter, kernels, small arrays


#: Bytes per picture pixel that loading the buffers holds (:func:`rgbnwarp.io.load_rgbn`:
#: float32 RGB shaded, albedo, normals; the saturated mask and the mask; one file's 16-bit
#: codes while it is decoded), relit or colour only, and that writing the outputs holds
#: (:func:`rgbnwarp.io.result.save_result`: two files' 16-bit RGB codes at once).
LOAD_BYTES_PER_PIXEL = {"relit": 3 * 12 + 2 + 6, "colour": 12 + 1 + 6}


SAVE_BYTES_PER_PIXEL = 12


#: Pixels the estimate pads each window by for what a step reads and fills around it.
BOX_MARGIN = 32


def estimate_peak(shape, windows, *, relit, tile=None, inputs=0, box=None, keep_split=None,
                  depth="scale"):
    """Bytes a warp will hold at its peak, beyond what is already allocated.

    Parameters
    ----------
    shape : (H, W)
        The picture.
    windows : list of (h, w)
        Each step's window (an upper bound on Λ's bounding box; the ROI's is fine).
    relit : bool
        Relit (or global) mode rather than colour only.
    tile : int, optional
        Tile side of a streamed step (``warp(tile=...)``).
    inputs : int
        Bytes of input copies the warp itself makes (0 when the buffers are float32
        already).
    box : (h, w), optional
        The box of the picture the warp changes (every window with what it reads and fills
        around it); default: the whole picture (global relighting; or unknown).
    keep_split : bool, optional
        The state holds the residue split over the box; default: unless a single step is
        tiled (it relights block by block; a new light reads the split: pass True).
    depth : {"scale", "keep"}
        The depth model (``scale``, the warp's default, also holds the field's Hessian and a
        step's relief).

    Returns
    -------
    dict
        ``{"total", "picture", "field"}`` in bytes: the part held for the whole warp (the
        picture's masks, the box's buffers) and the largest step's window (or tile) part.
    """
    h, w = int(shape[0]), int(shape[1])
    n = h * w
    nb = n if box is None else min(int(box[0]) * int(box[1]), n)
    if keep_split is None:
        keep_split = tile is None or len(windows) != 1
    picture = n * _PICTURE + nb * (_BOX_RELIT if relit else _BOX_COLOUR) + inputs
    if relit and not keep_split:
        picture -= nb * _SPLIT
    if len(windows) > 1:
        picture += nb * (_SNAPSHOT_RELIT if relit else _SNAPSHOT_COLOUR)
    step_peak = 0
    scale = relit and depth == "scale"
    field = _WINDOW_FIELD + (_WINDOW_HESSIAN if scale else 0)
    for wh, ww in windows:
        npx = int(wh) * int(ww)
        if tile is None:
            part = npx * (field + (_WINDOW_RELIT if relit else 0))
        else:
            t = int(tile) + 2 * 48  # padded by the refinement halo
            part = min(npx, t * t) * (field + (_WINDOW_RELIT if relit else 0)) * 2
            part += npx * 2  # the window's Λ and outside
            if relit and keep_split:
                part += npx * _REGION_TILED
        if scale:
            part += npx * _HEIGHT_BOX
        step_peak = max(step_peak, part)
    return {"total": _BASE + picture + step_peak, "picture": picture, "field": step_peak}


def available_memory():
    """Bytes this process may still allocate: the smaller of the system's available memory
    (``MemAvailable``) and what an address-space or data limit (``ulimit -v``) leaves."""
    free = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    free = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    try:
        import resource

        for which in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
            soft, _ = resource.getrlimit(which)
            if soft != resource.RLIM_INFINITY:
                used = _vm_size()
                if used is not None:
                    left = max(soft - used, 0)
                    free = left if free is None else min(free, left)
    except (ImportError, OSError, ValueError):
        pass
    return free


def _vm_size():
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _gb(nbytes):
    return f"{nbytes / 1e9:.2f} GB" if nbytes < 10e9 else f"{nbytes / 1e9:.0f} GB"


def _gb_up(nbytes):
    """A size to ask for, rounded up (a limit of the figure shown fits)."""
    if nbytes < 10e9:
        return f"{math.ceil(nbytes / 1e7) / 100:.2f} GB"
    return f"{math.ceil(nbytes / 1e9):.0f} GB"


#: Tile sides a refusal tries, largest first (the first that fits is suggested).
_TILES = (SUGGESTED_TILE, 512, 256, 128)


def check_memory(shape, windows, *, relit, tile=None, memory_limit=None, inputs=0, box=None,
                 keep_split=None, depth="scale"):
    """Refuse a warp that will not fit, before any work, with what fits and how to tile.

    Parameters
    ----------
    shape, windows, relit, tile, inputs, box, keep_split, depth :
        As in :func:`estimate_peak`.
    memory_limit : int, float, str or None
        Bytes the warp may use (``"8G"``, ``"500M"`` and plain numbers of bytes are
        accepted); None: :func:`available_memory`; 0 or ``"off"``: no check.

    Returns
    -------
    dict
        :func:`estimate_peak`'s estimate, with ``"limit"`` (bytes, or None).

    Raises
    ------
    MemoryLimitError
        One line: the estimate, the limit, and ``tile=`` (with the estimate it gives) or a
        smaller ROI / picture.
    InputError
        ``memory_limit`` is not a size.
    """
    limit = parse_size(memory_limit) if memory_limit is not None else available_memory()
    est = estimate_peak(shape, windows, relit=relit, tile=tile, inputs=inputs, box=box,
                        keep_split=keep_split, depth=depth)
    est["limit"] = limit
    if not limit or est["total"] <= limit:
        return est
    h, w = int(shape[0]), int(shape[1])
    what = (f"a {w}x{h} warp needs about {_gb_up(est['total'])} ({_gb(est['picture'])} for the "
            f"picture's buffers, {_gb(est['field'])} for the field and transport of the largest "
            f"window{'' if tile is None else f' in tiles of {tile} px'}, {_gb(_BASE)} for the "
            f"program) but {_gb(limit)} are available (memory_limit)")
    # the largest tile that fits (a smaller tile holds less of the window at once), else the
    # setting that needs least: its total is the limit to ask for
    best_tile, best = tile, est
    fits = None
    for t in _TILES:
        if tile is not None and t >= tile:
            continue
        tiled = estimate_peak(shape, windows, relit=relit, tile=t, inputs=inputs, box=box,
                              keep_split=keep_split, depth=depth)
        if tiled["total"] <= limit:
            fits = (t, tiled)
            break
        if tiled["total"] < best["total"]:
            best_tile, best = t, tiled
    with_tile = "" if best_tile is None or best_tile == tile else f" with tile={best_tile}"
    if fits is not None:
        fix = (f"pass tile={fits[0]} (about {_gb_up(fits[1]['total'])}, the same pictures), "
               "or draw a smaller ROI")
    elif est["picture"] + _BASE <= limit:
        fix = (f"draw a smaller ROI (its window sets the rest), or raise memory_limit to at least "
               f"{_gb_up(best['total'])}{with_tile}")
    else:
        fix = (f"the picture alone needs {_gb_up(est['picture'] + _BASE)}: free memory or raise "
               f"memory_limit to at least {_gb_up(best['total'])}{with_tile}, or warp a smaller "
               "picture (colour only needs less: relight=False)")
    raise MemoryLimitError(f"{what}; {fix}")


_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1 << 10, "m": 1 << 20, "mb": 1 << 20,
          "g": 1 << 30, "gb": 1 << 30, "t": 1 << 40, "tb": 1 << 40}


def parse_size(value):
    """Bytes of a memory size: a number of bytes, or text such as ``"8G"``, ``"750M"``;
    0, ``"0"`` or ``"off"`` give 0 (no limit)."""
    if isinstance(value, bool):
        raise InputError(f"memory_limit must be a size such as '8G' or a number of bytes, got {value!r}")
    if isinstance(value, (int, float, np.integer, np.floating)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(f"memory_limit must be a size such as '8G' or a number of bytes, "
                             f"got {value!r}")
        return int(value)
    text = str(value).strip().lower()
    if text in ("off", "none", "0"):
        return 0
    num = text.rstrip("kmgtb")
    unit = text[len(num):]
    try:
        size = float(num)
    except ValueError:
        size = -1.0
    if unit not in _UNITS or not (math.isfinite(size) and size >= 0) or not num:
        raise InputError(f"memory_limit must be a size such as '8G', '750M' or a number of bytes "
                         f"('off': no check), got {value!r}")
    return int(size * _UNITS[unit])
