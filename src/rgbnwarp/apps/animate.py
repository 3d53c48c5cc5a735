"""A deformation played as an animation, relit at every frame: ``rgbnwarp animate``.

The sketch's deformation is grown from none to full: at time ``t`` in [0, 1]
every step's target curve is ``(1 − t) · A + t · L``, where A is the step's
processed moving arc (Ω₂^b; the whole ROI for a closed L) and L its processed
target curve, paired as the constraint samples are (uniform in arc length
between corresponding split positions, unit speed at L's feet, paper section
5.1; :func:`rgbnwarp.constraints.pair_curves`); skeleton targets likewise move
from their source to their target. The fixed arc is pinned to the full
deformation's, so it cannot switch sides on the way. Each intermediate sketch
is warped and relit by :func:`rgbnwarp.warp.warp` with the light and
material estimated once for the full deformation, so the shading follows the
shape (paper section 7) and does not flicker.

Frame 0 is the input picture itself (no deformation) and the last frame is
exactly the result of ``rgbnwarp warp`` with the same sketch and options.
Steps after the first are grown at the same ``t``, on the picture the earlier
steps have partly deformed (their curves were drawn for the fully deformed
picture).

Conventions: pixel (x, y) = (column, row), y down; frames are linear float32
internally and written as 8-bit sRGB (GIF, MP4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, RGBNWarpError
import imageio.v3 as iio
from PIL import Image
from distributed import as_completed
from .. import sketch as S
from .._shared.atomic import atomic_path
from ..constraints import arc_length, build_constraints, pair_curves, point_at, project
from ..io.colour import linear_to_srgb8
from ..io.image import RGBNImage
from ..sketch import Pin, Skeleton, Sketch, Step
from ..warp.options import WarpOptions
from ..warp.run import as_rgbn, warp

#: Frames are kept in memory (float32 RGB) until the file is written; refuse more than this.
MAX_FRAMES_BYTES = 4 * 2**30

__all__ = ["FORMATS", "Animation", "grow_sketches", "animate", "to_display", "check_output",
           "write_animation"]

FORMATS = (".gif", ".mp4")

# Lengths are the step's own (rgbnwarp.constraints.CurveLengths): the interpolated curves are
# sampled as densely as the processed ones, and a split pair closer than the close-sheet
# distance (early frames) is dropped, since it cannot tell L from the arc yet.


@dataclass
class Animation:
    """The frames of a grown deformation.

    Attributes
    ----------
    frames : list of (H, W, 3) float32 arrays
        Linear pictures; ``frames[0]`` is the input, ``frames[-1]`` the full warp's result.
        (H, W, 4) straight RGBA for a picture with an alpha channel (docs/rgba.md).
    times : (N,) float array
        The growth ``t`` of each frame, 0 to 1.
    final : rgbnwarp.warp.WarpResult
        The full deformation's result (what ``rgbnwarp warp`` writes).
    reports : list of dict
        The pipeline report of each frame (empty for frame 0).
    """

    frames: list
    times: np.ndarray
    final: object
    reports: list = field(default_factory=list)


# -- growing the sketch --------------------------------------------------------------



def _grown_skeletons(skeletons, t, dense):
    out = []
    for sk in skeletons:
        ls, lt = arc_length(sk.source)[-1], arc_length(sk.target)[-1]
        n = max(2, int(math.ceil(max(ls, lt) / dense)))
        src = point_at(sk.source, np.linspace(0.0, ls, n + 1))
        tgt = point_at(sk.target, np.linspace(0.0, lt, n + 1))
        out.append(Skeleton(source=sk.source.copy(), target=(1.0 - t) * src + t * tgt))
    return out


def grow_sketches(sketch, shape, times, *, curve_options=None):
    """The sketch grown to each time in ``times``.

    Parameters
    ----------
    sketch : rgbnwarp.sketch.Sketch
    shape : (H, W)
        Size of the picture (for the constraints' regions).
    times : sequence of float in [0, 1]
        1 gives the sketch itself (the same object); 0 a sketch whose target
        curves lie on the moving arcs (no deformation).
    curve_options : dict, optional
        ``snap_distance``, ``spacing``, ``fixed_spacing`` of
        :func:`rgbnwarp.constraints.build_constraints`.

    Returns
    -------
    list of Sketch
        Light strokes are kept as they are.

    Raises
    ------
    CurveError
        When a step's curves cannot be processed (the message names the step).
    """
    per_step = []
    for index, step in enumerate(sketch.steps):
        cons = build_constraints(step, shape, step_index=index, **(curve_options or {}))
        curves = cons.curves
        on_l, on_m = pair_curves(cons, cons.lengths.supersample)
        moving = curves.roi if curves.closed else curves.moving_arc
        # explicit split points: those on the moving arc stay, those on L move with their pair
        splits = np.asarray(step.split_points, dtype=np.float64).reshape(-1, 2)
        pairs = np.asarray(curves.splits, dtype=np.float64).reshape(-1, 2, 2)
        roles = []  # (on L?, index of its pair in curves.splits) per raw split point
        for p in splits:
            dl = project(curves.target, p[None], closed=bool(curves.closed))[0][0]
            dm = project(moving, p[None], closed=bool(curves.closed))[0][0]
            side = 0 if dl < dm else 1
            j = int(np.argmin(np.hypot(*(pairs[:, side] - p).T))) if len(pairs) else -1
            roles.append((side == 0, j))
        fixed = step.fixed
        if not curves.closed and curves.fixed_arc is not None:
            mid = curves.fixed_arc[len(curves.fixed_arc) // 2]
            fixed = (float(mid[0]), float(mid[1]))  # "the arc nearer this point": the same arc
        per_step.append((step, curves, on_l, on_m, splits, roles, pairs, fixed, cons.lengths))

    out = []
    for t in times:
        t = float(t)
        if not 0.0 <= t <= 1.0:
            raise InputError(f"times: every t must be in [0, 1], got {t}")
        if t == 1.0:
            out.append(sketch)
            continue
        steps = []
        for step, curves, on_l, on_m, splits, roles, pairs, fixed, lengths in per_step:
            target = (1.0 - t) * on_m + t * on_l
            if curves.closed:
                target = np.vstack([target, target[:1]])
            new_splits = []
            for p, (on_target, j) in zip(splits, roles):
                if j < 0:
                    new_splits.append(p)  # on neither curve: build_constraints will say so
                    continue
                if t * np.hypot(*(pairs[j, 0] - pairs[j, 1])) < lengths.close:
                    continue  # the pair has not come apart yet: nothing to partition
                new_splits.append((1.0 - t) * pairs[j, 1] + t * pairs[j, 0] if on_target else p)
            steps.append(Step(roi=step.roi.copy(), target=target,
                              skeletons=_grown_skeletons(step.skeletons, t, lengths.supersample),
                              split_points=np.asarray(new_splits, dtype=np.float64).reshape(-1, 2),
                              fixed=fixed,
                              # a pin goes from where it is to where it is dragged, as L does
                              pins=[Pin(p.source, (1.0 - t) * p.source + t * p.target)
                                    for p in step.pins]))
        out.append(Sketch(steps=steps, light=sketch.light, new_light=sketch.new_light))
    return out


# -- the frames ----------------------------------------------------------------------


def _frame_result(rgbn, sketch, lighting, options):
    """One intermediate frame (a task when run on Dask): the relit picture and its report."""
    res = warp(rgbn, sketch, options, lighting=lighting)
    return _with_opacity(res.result, res.opacity), res.report


def _with_opacity(picture, opacity):
    """A frame: the picture, with its alpha as a fourth channel when it has one."""
    if opacity is None:
        return picture
    return np.concatenate([np.asarray(picture, np.float32),
                           np.asarray(opacity, np.float32)[:, :, None]], axis=2)


def animate(rgbn, sketch, frames=24, options=None, *, lighting=None, client=None, progress=None,
            **changes) -> Animation:
    """Grow the sketch's deformation over ``frames`` frames, relighting each.

    Parameters
    ----------
    rgbn : RGBNImage or (H, W, 3) float array
        As for :func:`rgbnwarp.warp.warp`.
    sketch : rgbnwarp.sketch.Sketch or path
    frames : int
        Number of frames, at least 2 (``t = i / (frames - 1)``).
    lighting : rgbnwarp.light.Lighting, optional
        Light and material; default: estimated once from the sketch's strokes
        (by the full warp) and used for every frame.
    options : rgbnwarp.warp.WarpOptions, optional
        The warp options of every frame (``**changes`` apply over them, as for
        :func:`rgbnwarp.warp.warp`).
    client : distributed.Client, optional
        Run the intermediate frames as Dask tasks on this client's cluster.
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    Animation

    Raises
    ------
    InputError, SketchError, CurveError, FieldError, LightingError
        As :func:`rgbnwarp.warp.warp`; an intermediate frame's failure
        names the frame.
    """
    options = WarpOptions.build(options, **changes)
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 2:
        raise InputError(f"frames={frames}: need at least 2 frames (the input and the full warp)")
    frames = int(frames)
    if not isinstance(rgbn, RGBNImage):
        rgbn = as_rgbn(rgbn)  # a plain picture, checked as warp checks it
    h, w = rgbn.shape
    need = frames * h * w * 3 * 4  # every frame is held as float32 RGB until it is written
    if need > MAX_FRAMES_BYTES:
        most = max(2, MAX_FRAMES_BYTES // (h * w * 3 * 4))
        raise InputError(f"frames={frames}: {frames} frames of {w}x{h} would take "
                         f"{need / 2**30:.1f} GiB of memory; use at most {most} frames "
                         "(or a smaller picture)")
    if isinstance(sketch, (str, Path)):
        sketch = S.load(sketch)
    if not sketch.steps:
        raise InputError("the sketch has no warping steps: there is no deformation to animate")
    final = warp(rgbn, sketch, options, lighting=lighting)
    lighting = final.lighting
    times = np.linspace(0.0, 1.0, frames)
    middle = grow_sketches(sketch, rgbn.shape, times[1:-1], curve_options=options.curve_options)
    done = [2]
    if progress is not None:
        progress(1, frames)

    def tick():
        done[0] += 1
        if progress is not None:
            progress(done[0] - 1, frames)

    results = []
    if client is None:
        for i, sk in enumerate(middle, start=1):
            results.append(_checked(lambda sk=sk: _frame_result(rgbn, sk, lighting, options), i,
                                    frames))
            tick()
    else:
        shared = client.scatter(rgbn, broadcast=True)
        futs = [client.submit(_frame_result, shared, sk, lighting, options, pure=False)
                for sk in middle]
        index = {f.key: i for i, f in enumerate(futs, start=1)}
        got = {}
        try:
            for fut in as_completed(futs):
                got[index[fut.key]] = _checked(fut.result, index[fut.key], frames)
                tick()
        except BaseException:
            client.cancel(futs)
            raise
        results = [got[i] for i in range(1, frames - 1)]
    if progress is not None:
        progress(frames, frames)
    pictures = ([_with_opacity(rgbn.shaded.copy(), rgbn.alpha)] + [r for r, _ in results]
                + [_with_opacity(final.result, final.opacity)])
    return Animation(pictures, times, final, [{}] + [rep for _, rep in results] + [final.report])


def _checked(fn, i, frames):
    """``fn()``; an RGBNWarpError becomes one that names the frame."""
    try:
        return fn()
    except RGBNWarpError as exc:
        raise InputError(f"frame {i} of {frames} (t = {i / (frames - 1):.3f}): "
                         f"{' '.join(str(exc).split())}") from None


# -- writing -------------------------------------------------------------------------


def to_display(picture):
    """8-bit sRGB (H, W, 3) uint8 of a linear picture (clipped to [0, 1])."""
    return linear_to_srgb8(picture)


MIN_FPS = 0.01
"""Slowest frame rate (100 s a frame; GIF stores frame times in hundredths of a second)."""
MAX_FPS = 1000.0
"""Fastest frame rate accepted."""


def check_output(path, fps=12.0):
    """Validate an animation's file name and frame rate before any work; return the Path."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise InputError(f"-o {path}: unsupported animation format '{path.suffix}'; use .gif or .mp4")
    if path.is_dir():
        raise InputError(f"-o {path}: is a folder; give a file name ending in .gif or .mp4")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise InputError(f"fps={fps}: must be a positive number of frames per second, from "
                         f"{MIN_FPS:g} to {MAX_FPS:g}")
    return path


def write_animation(path, frames, *, fps=12.0, loop=True):
    """Write linear frames as an 8-bit sRGB GIF or MP4 (H.264), atomically.

    Parameters
    ----------
    path : str or Path
        ``.gif`` or ``.mp4``.
    frames : sequence of (H, W, 3) float arrays
        Linear pictures; (H, W, 4) straight RGBA keeps its transparency in a GIF (a pixel
        at least half opaque is shown) and is composited over black in an MP4, which has
        no alpha.
    fps : float
        Frames per second.
    loop : bool
        GIF only: loop forever (else play once).

    Returns
    -------
    Path

    Notes
    -----
    GIF frames are quantised to 256 colours per frame (Pillow); MP4 frames are
    converted to YUV 4:2:0 (a frame of odd width or height is padded by one
    repeated edge row or column). Use ``rgbnwarp batch`` or the library for
    exact per-frame pictures.
    """
    path = check_output(path, fps)
    suffix = path.suffix.lower()
    frames = [np.asarray(f) for f in frames]
    rgba = bool(frames) and frames[0].ndim == 3 and frames[0].shape[2] == 4
    if rgba and suffix == ".gif":
        pictures = np.stack([np.concatenate(
            [to_display(f[:, :, :3]),
             np.where(f[:, :, 3:] >= 0.5, np.uint8(255), np.uint8(0))], axis=2) for f in frames])
    elif rgba:
        pictures = np.stack([to_display(f[:, :, :3] * f[:, :, 3:]) for f in frames])
    else:
        pictures = np.stack([to_display(f) for f in frames])
    try:
        with atomic_path(path, error=lambda why: f"-o {path}: cannot write the animation ({why})") as tmp:
            if suffix == ".gif":
                # Pillow directly, as imageio's Pillow plugin would: a failed write (a full
                # disk) then raises once, instead of being retried and printed by a finaliser

                images = [Image.fromarray(p) for p in pictures]
                with open(tmp, "wb") as fh:
                    images[0].save(fh, format="GIF", save_all=True, append_images=images[1:],
                                   duration=1000.0 / fps, loop=0 if loop else 1,
                                   **({"disposal": 2} if rgba else {}))
            else:
                h, w = pictures.shape[1:3]
                pictures = np.pad(pictures, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
                iio.imwrite(tmp, pictures, extension=".mp4", plugin="FFMPEG", fps=float(fps),
                            codec="libx264", pixelformat="yuv420p", macro_block_size=1,
                            quality=8)
    except OSError as exc:
        raise InputError(f"-o {path}: cannot write the animation ({exc.strerror or exc})") from None
    return path
