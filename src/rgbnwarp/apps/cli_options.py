"""The command line's shared options: the RGBN inputs, the warp and curve options, their parsers
and the checks that keep outputs safe.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import sys
import os
import re
import stat
from pathlib import Path
from .._shared.atomic import atomic_path, check_name, check_writable
from ..errors import CurveError, InputError, LightingError, SketchError
from .._shared.choices import DEFAULT_FILL, DEFAULT_LIGHT_METHOD, DEPTH_MODES, FILL_METHODS, LIGHT_METHODS
from ..io.files import read_image
from ..io.inputs import NAME_STYLES, output_names, resolve_inputs


class _Parser(argparse.ArgumentParser):
    """Usage errors on one line, like every other error of the command (exit status 2)."""

    def error(self, message):
        # a misspelt command or choice: the one it likely is (Python 3.14's suggest_on_error)
        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if m:
            choices = [c.strip().strip("'") for c in m.group(2).split(",")]
            close = difflib.get_close_matches(m.group(1), choices, n=1)
            if close:
                message = f"{message}; did you mean '{close[0]}'?"
        self.exit(2, f"rgbnwarp: error: {message} (see '{self.prog} --help')\n")


_HELP_DEFAULTS = ("coarse_step", "field_tol", "exact_pixels", "seam_width", "depth", "outline",
                  "snap_distance", "spacing", "fixed_spacing")


def _help_defaults(text):
    """The library's defaults that ``text`` names as ``{field_tol}``: read from the library
    (one source), only when help is shown and only from the modules it needs (the field and
    the pipeline load Numba, the curve processing SciPy; ``--version`` and ``--help`` load
    neither)."""
    out = {}
    if any("{" + k in text for k in ("coarse_step", "field_tol", "exact_pixels", "seam_width", "depth",
                                      "outline")):
        from ..field import COARSE_STEP
        from ..warp.options import WarpOptions

        o = WarpOptions()
        out.update(coarse_step=COARSE_STEP, field_tol=o.field_tol, exact_pixels=o.exact_pixels,
                   seam_width=o.seam_width, depth=o.depth, outline=o.outline)
    if any("{" + k in text for k in ("snap_distance", "spacing", "fixed_spacing")):
        from .. import constraints as CV

        out.update(snap_distance=CV.SNAP_DISTANCE, spacing=CV.SPACING, fixed_spacing=CV.FIXED_SPACING)
    return out


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keep hand-wrapped descriptions; show a default only where there is one worth showing;
    fill in the library's defaults (``{field_tol}``) only when help is printed."""

    def _get_help_string(self, action):
        text = action.help or ""
        if any("{" + k in text for k in _HELP_DEFAULTS):
            text = text.format(**_help_defaults(text))
        if "%(default)" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            text += " (default: %(default)s)"
        return text


def _add_encoding_options(p):
    """--colorspace and --normals-y: how the input files are encoded (DESIGN.md conventions)."""
    p.add_argument("--colorspace", choices=("srgb", "linear"), default=None,
                   help="encoding of 8/16-bit colour files (default: srgb; .npy/.exr are linear)")
    p.add_argument("--normals-y", choices=("up", "down"), default=None,
                   help="y axis of the normal map: up (OpenGL) or down (DirectX); outputs follow "
                   "it (default: up, or what a FOLDER's report.json says)")


_FOLDER_HELP = ("a folder (or .ora file) holding the pictures, found by name: shaded, albedo, "
                "normals, mask (input_*, *_albedo, *_n, *_normal, ...; see docs/folders.md) and "
                "sketch.json; the flags below override what it gives")


def _add_rgbn_inputs(p, *, buffers_required=False, sketch_help="sketch file (JSON)"):
    """The RGBN input files, the sketch and their encoding, the same for every command."""
    p.add_argument("folder", nargs="?", metavar="FOLDER", help=_FOLDER_HELP)
    p.add_argument("--albedo", metavar="A",
                   help="diffuse albedo image" + ("" if buffers_required else
                                                 " (omit with --normals for a plain picture: colour-only warp)"))
    p.add_argument("--normals", metavar="N", help="normal map: (n+1)/2 PNG/TIFF or float .npy/.exr")
    p.add_argument("--shaded", metavar="S", help="the shaded photo (required without FOLDER)")
    p.add_argument("--mask", metavar="M", help="where albedo and normals are known (white)")
    p.add_argument("--sketch", metavar="K", help=sketch_help + " (default: FOLDER's sketch.json)")
    p.set_defaults(buffers_required=buffers_required)
    _add_encoding_options(p)


def _resolve_inputs(args, *, need_sketch=True):
    """Fill args.shaded/albedo/normals/mask/sketch/normals_y from FOLDER and the flags (one
    resolver for every command: rgbnwarp.io.inputs); returns the InputFiles. Once per run:
    a second call (the arguments were checked before the work) gives the first's answer."""
    if getattr(args, "resolved_inputs", None) is not None:
        return args.resolved_inputs
    folder = getattr(args, "folder", None)
    if folder is None:
        missing = [f for f, v in (("--shaded", args.shaded), ("--sketch", args.sketch or not need_sketch))
                   if not v]
        if missing:
            raise InputError(f"give a FOLDER, or the pictures with --shaded (and --albedo, "
                             f"--normals): missing {' and '.join(missing)}")
        if (args.albedo is None) != (args.normals is None):
            raise InputError("--albedo and --normals go together: give both (RGBN image) or neither "
                             "(plain picture, colour-only warp)")
    found = resolve_inputs(folder, shaded=args.shaded, albedo=args.albedo, normals=args.normals,
                           mask=args.mask, sketch=args.sketch)
    args.shaded, args.albedo, args.normals, args.mask = (found.shaded, found.albedo, found.normals,
                                                         found.mask)
    args.sketch = found.sketch
    args.normals_y = args.normals_y or found.normals_y or "up"
    if need_sketch and args.sketch is None:
        raise InputError(f"{folder}: holds no sketch.json; give the sketch with --sketch K")
    if getattr(args, "buffers_required", False) and args.albedo is None:
        raise InputError(f"{folder or args.shaded}: needs albedo and normals (an RGBN image); "
                         "give them with --albedo and --normals")
    args.resolved_inputs = found
    return found


def _add_warp_options(p, *, every_frame=False):
    """The options of rgbnwarp.warp.WarpOptions, the same for warp, batch, animate and edit."""
    p.add_argument("--no-relight", action="store_true",
                   help="warp the colours only, without relighting")
    p.add_argument("--lighting", metavar="FILE",
                   help="light and material JSON (from 'rgbnwarp estimate-light --json')"
                   + (" for every frame" if every_frame else "")
                   + " instead of estimating them from the sketch's strokes")
    p.add_argument("--fill", choices=FILL_METHODS, default=DEFAULT_FILL,
                   help="how to fill what the object no longer covers: the background's gradients "
                   "and texture continued (membrane), OpenCV inpainting (telea, ns) or none")
    p.add_argument("--light", metavar="AZIMUTH,ELEVATION",
                   help="relight the whole known region under a new light (degrees: azimuth from "
                   "+x toward +y up, elevation toward the viewer; needs albedo and normals)")
    p.add_argument("--light-color", metavar="R,G,B",
                   help="with --light: the new light's colour, a factor per channel on its direct "
                   "(diffuse) light, e.g. 1,0.9,0.75 for a warm light (not normalised: 0.5,0.5,0.5 "
                   "halves it); default: the estimated light's colour (white unless the strokes "
                   "show a coloured light)")
    p.add_argument("--method", choices=LIGHT_METHODS, default=DEFAULT_LIGHT_METHOD, dest="light_method",
                   help="how the light is estimated from the strokes (joint: robust fit of the whole "
                   "model; paper: the paper's two linear steps)")
    p.add_argument("--specular-color", action="store_true",
                   help="fit a per-channel specular colour")
    _add_fit_light_color(p)
    p.add_argument("--depth", choices=DEPTH_MODES, default=None,
                   help="how the height follows the warp when the normals are carried: keep (the "
                   "paper's: the height is kept, a stretched part flattens, a squeezed one "
                   "steepens) or scale (the height follows the local stretch: a part grown or "
                   "shrunk keeps its shape and shading); default: {depth} (docs/depth.md)")
    _add_outline_option(p)
    g = p.add_argument_group("field evaluation")
    g.add_argument("--field-step", type=int, metavar="N",
                   help="evaluate the field every N pixels and upsample (1: exact; default: exact "
                   "for windows up to --exact-pixels, else {coarse_step})")
    g.add_argument("--field-tol", type=float, metavar="PX",
                   help="largest error of the coarse field before a cell is evaluated exactly "
                   "(default {field_tol:g} px)")
    g.add_argument("--exact-pixels", type=int, metavar="N",
                   help="windows up to N pixels get the exact field (default {exact_pixels})")
    g.add_argument("--seam-width", type=float, metavar="PX",
                   help="fall-off of the seam mask along L (default {seam_width:g} px)")
    g.add_argument("--tile", type=int, metavar="PX",
                   help="stream each step in tiles of PX pixels (field, transport and relighting "
                   "one tile at a time): the same pictures, memory bounded by the tile; for "
                   "regions of several megapixels (1024 is a good size)")
    _add_curve_options(p)


def _add_outline_option(p, what="how far"):
    p.add_argument("--outline", type=float, metavar="PX", default=None,
                   help=f"{what} the warped picture reaches beyond the new outline L, its coverage "
                   "falling softly to 0 (pixels, 0 to 16; 0: the hard outline of the target "
                   "region's pixels); default: {outline:g} (docs/compose.md)")


_FIT_LIGHT_COLOR = {"auto": None, "always": True, "never": False}


def _add_fit_light_color(p):
    p.add_argument("--fit-light-color", choices=tuple(_FIT_LIGHT_COLOR), default="auto",
                   help="the light's colour from the strokes: 'auto' keeps a fitted colour only "
                   "where it explains the strokes significantly better and tints a channel by 2 %% "
                   "or more; 'always' keeps it; 'never' fits a white light (joint method)")


def _fit_light_color(args, method):
    """The estimator's light_color for ``--fit-light-color`` (refused with the paper's method
    here, so that the message names the flags: the library's says light_color=)."""
    if args.fit_light_color == "always" and method == "paper":
        raise InputError("--fit-light-color always needs --method joint; the paper's estimator "
                         "has a white light")
    return _FIT_LIGHT_COLOR[args.fit_light_color]


def _warp_options(args):
    """The rgbnwarp.warp.WarpOptions of a command line (checked; errors name the flags)."""
    from ..warp.options import WarpOptions

    return WarpOptions(relight=not args.no_relight, fill=args.fill,
                       light=_parse_light(args.light) if args.light is not None else None,
                       light_color=(_parse_light_color(args.light_color) if args.light_color is not None
                                    else None),
                       light_method=args.light_method, specular_color=args.specular_color,
                       fit_light_color=_fit_light_color(args, args.light_method),
                       field_step=args.field_step, tile=args.tile, **_curve_options(args),
                       **{k: getattr(args, k) for k in ("field_tol", "exact_pixels", "seam_width",
                                                         "depth", "outline")
                          if getattr(args, k, None) is not None})


def _add_curve_options(q):
    """Options of rgbnwarp.constraints.build_constraints; by default every length is relative to the ROI
    (_Formatter fills in their defaults when help is printed)."""
    g = q.add_argument_group(
        "curve processing",
        "By default every length is a fraction of the step's size (the square root of the\n"
        "area its ROI encloses), so a sketch gives the same shape at any picture size.")
    g.add_argument("--density", type=float, default=1.0,
                   help="sample density relative to the default (2: twice as many samples; the shape "
                   "does not change)")
    g.add_argument("--snap-distance", type=float, metavar="PX",
                   help="largest distance (px) of L's ends, split points and skeleton ends from the "
                   "boundary (default: {snap_distance:.3g} x the step size)")
    g.add_argument("--spacing", type=float, metavar="PX", help="sample spacing along L and the "
                   "skeletons, in px (default: {spacing:.3g} x the step size)")
    g.add_argument("--fixed-spacing", type=float, metavar="PX", help="sample spacing along the fixed "
                   "arc, in px (default: {fixed_spacing:.3g} x the step size)")


def _curve_options(args):
    """The curve options given on the command line, as rgbnwarp.constraints.build_constraints keywords."""
    names = ("snap_distance", "spacing", "fixed_spacing")
    out = {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}
    if getattr(args, "density", 1.0) != 1.0:
        out["density"] = args.density
    return out


# Library errors name parameters (``fill='x'``, ``out=results``, ``spacing``); on the command
# line they are these flags. One table for every command.
_PARAMETER_FLAGS = {
    "snap_distance": "--snap-distance", "fixed_spacing": "--fixed-spacing", "spacing": "--spacing",
    "density": "--density", "field_step": "--field-step", "field_tol": "--field-tol",
    "exact_pixels": "--exact-pixels", "seam_width": "--seam-width", "tile": "--tile",
    "light_method": "--method", "specular_color": "--specular-color", "fill": "--fill",
    "fit_light_color": "--fit-light-color", "depth": "--depth", "outline": "--outline",
    "light": "--light", "light_color": "--light-color", "lighting": "--lighting", "albedo": "--albedo", "normals": "--normals",
    "shaded": "--shaded", "mask": "--mask", "sketch": "--sketch", "out": "--out",
    "frames": "--frames", "fps": "--fps", "workers": "--workers", "scheduler": "--scheduler",
    "image_size": "--image", "lights": "--lights", "intensities": "--intensities",
    "sphere": "--sphere/--sphere-mask", "memory_limit": "--memory-limit",
    "png_compression": "--png-compression", "height_scale": "--height-scale",
    "allow_hosts": "--allow-host",
    "names": "--names", "stem": "--stem", "layers": "--layers", "normals_y": "--normals-y",
}


def _flags_for_parameters(message):
    """A library message with its parameter names as command-line flags.

    ``name=value`` becomes ``--flag value``, a bare ``name=`` becomes ``--flag``,
    ``relight=False`` becomes ``--no-relight``, and underscored names standing alone
    (``snap_distance``) and the curve options ``spacing`` and ``density`` become their flags.
    """
    # the pixel limit has no flag: on the command line it is raised by its environment variable
    message = message.replace("raise it with max_pixels=... or the environment variable",
                              "raise it with the environment variable")
    message = re.sub(r"(?<![\w.-])relight=(False|True)\b",
                     lambda m: "--no-relight" if m.group(1) == "False" else "relighting on", message)

    def assign(m):
        flag, rest = _PARAMETER_FLAGS[m.group(1)], m.group(2)
        return flag + ("" if not rest or rest in " ,;:)" else " ") + rest

    names = "|".join(sorted(_PARAMETER_FLAGS, key=len, reverse=True))
    message = re.sub(r"(?<![\w.-])(" + names + r")=(.?)", assign, message)
    underscored = "|".join(n for n in _PARAMETER_FLAGS if "_" in n or n in ("spacing", "density"))
    return re.sub(r"(?<![\w.-])(" + underscored + r")(?![\w=-])",
                  lambda m: _PARAMETER_FLAGS[m.group(1)], message)


def _canvas(drawing):
    """canvas_shape of a sketch given without its picture; the error then names --image."""
    from ..constraints import canvas_shape

    try:
        return canvas_shape(drawing)
    except CurveError as exc:
        raise CurveError([f"{' '.join(str(exc).split())} (--image)"]) from None


def _image_shape(path):
    """(H, W) of a picture, read through rgbnwarp.io."""
    return read_image(path)[0].shape[:2]


def _edit_options(args):
    from ..warp.options import WarpOptions

    return WarpOptions(**_curve_options(args),
                       **{k: getattr(args, k) for k in ("depth", "outline")
                          if getattr(args, k) is not None})


def _lighting_summary(result) -> str:
    """Readable summary of an estimated Lighting (azimuth/elevation: docs/conventions.md)."""
    d = result.diagnostics or {}
    az, el = result.azimuth_elevation
    x, y, z = result.direction
    lines = [
        f"light direction   ({x:+.4f}, {y:+.4f}, {z:+.4f})  azimuth {az:.1f} deg, elevation {el:.1f} deg",
        f"intensity         {result.intensity:.4f}",
        "ambient (RGB)     " + ", ".join(f"{v:.4f}" for v in result.ambient),
        "light colour      " + ("white" if result.color is None else ", ".join(f"{v:.3f}" for v in result.color))
        + (f"  ({d['light_color']['why']})" if d.get("light_color", {}).get("why") else ""),
        f"specular k_s      {result.specular:.4f}",
        f"shininess alpha   {result.shininess:.2f}",
    ]
    if result.specular_color is not None:
        lines.append("specular colour   " + ", ".join(f"{v:.3f}" for v in result.specular_color))
    mid, hl = d.get("midtone", {}), d.get("highlight", {})
    lines.append(f"residual RMS      {d.get('residual_rms', float('nan')):.5f}  (midtone "
                 f"{mid.get('residual_rms', float('nan')):.5f}, highlight {hl.get('residual_rms', float('nan')):.5f})")
    for name, part in (("midtone", mid), ("highlight", hl)):
        excluded = ", ".join(f"{v} {k}" for k, v in (part.get("excluded") or {}).items())
        lines.append(f"{name + ' pixels':<18}{part.get('used', 0)} used of {part.get('under_stroke', 0)}"
                     + (f" (excluded: {excluded})" if excluded else ""))
    if "shadow" in d:
        lines.append(f"shadow pixels     {d['shadow']['used']} (attached shadow, for the ambient)")
    conf = d.get("confidence")
    if conf:
        lines.append(f"confidence        {conf['level']}"
                     + (f" ({len(conf['warnings'])} warning(s) above: redraw the stroke(s) they name)"
                        if conf["warnings"] else ""))
    lines.append(f"method            {d.get('method', '?')}")
    return "\n".join(lines)


def _add_layers_option(p, what="the result"):
    p.add_argument("--layers", metavar="FILE.ora",
                   help=f"also write {what} as an OpenRaster file for Krita/GIMP: original, "
                   "colour-only warp, relit result, seam and uncovered masks, warped normals "
                   "(see docs/layers.md)")


def _layers_target(path, out, protect):
    """(path, name inside ``out`` or None) of --layers, checked before the work."""
    if path is None:
        return None, None
    target = Path(path)
    if target.suffix.lower() != ".ora":
        raise InputError(f"--layers {path}: an OpenRaster file's name ends in .ora; give e.g. "
                         f"{target.with_suffix('.ora').name}")
    if target.is_dir():
        raise InputError(f"--layers {path}: is a folder; give the .ora file to write")
    _refuse_overwriting(str(target), *protect, flag="--layers")
    if out is not None and target.parent.resolve() == Path(out).resolve():
        return target, target.name  # written with the folder's files, all together
    check_writable(target, "--layers ")  # elsewhere: its folder must take it, before the work
    return target, None


@contextlib.contextmanager
def _staged(path, flag):
    """An output file written with the command's others, all or none: yields a temporary
    file beside ``path`` (None for no path) to write; the block's end renames it to ``path``,
    an error in the block removes it."""
    if path is None:
        yield None
        return
    stage = atomic_path(path)
    try:
        tmp = stage.__enter__()
    except InputError as exc:
        raise InputError(f"{flag} {' '.join(str(exc).split())}") from None
    try:
        yield tmp
    except BaseException:
        if not stage.__exit__(*sys.exc_info()):
            raise
    else:
        stage.__exit__(None, None, None)


def _add_big_picture_options(p):
    """--memory-limit, --png-compression (issue 19: photo- and poster-sized pictures)."""
    g = p.add_argument_group(
        "big pictures",
        "Before any work the peak memory is estimated; a warp that would not fit is refused\n"
        "with the size that fits and the --tile that makes it fit (exit status 2).")
    g.add_argument("--memory-limit", metavar="SIZE",
                   help="memory the warp may use, e.g. 8G or 750M ('off': no check; default: "
                   "what the system has available)")
    g.add_argument("--png-compression", type=int, metavar="0-9",
                   help="PNG compression level: 9 gives the smallest files, several times "
                   "slower (default: OpenCV's speed setting, level 1)")


def _parse_light(text):
    """(azimuth, elevation) from ``--light AZ,EL``, checked by the pipeline's one rule
    (:func:`rgbnwarp.warp.light_direction`) and reported with the text as typed."""
    from ..warp.options import light_direction

    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        az, el = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"--light {text!r}: expected AZIMUTH,ELEVATION in degrees, e.g. 30,45") from None
    try:
        light_direction(az, el)
    except InputError as exc:
        why = str(exc).split(": ", 1)[-1]
        raise InputError(f"--light {text!r}: {why}") from None
    return az, el


def _parse_light_color(text):
    """(r, g, b) from ``--light-color R,G,B``, checked by the pipeline's rule and reported with
    the text as typed."""
    from ..warp import check_light_color

    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        values = tuple(float(v) for v in parts)
    except ValueError:
        raise InputError(f"--light-color {text!r}: expected R,G,B, three finite numbers >= 0 and not "
                         "all 0, e.g. 1,0.9,0.75") from None
    try:
        check_light_color(values)
    except InputError as exc:
        if "at most" in str(exc):  # the bound on a factor: the library's words
            raise InputError(f"--light-color {text!r}: {str(exc).split(': ', 1)[-1]}") from None
        raise InputError(f"--light-color {text!r}: expected R,G,B, three finite numbers >= 0 and not "
                         "all 0, e.g. 1,0.9,0.75") from None
    return values


def _refuse_overwriting(output, *inputs, flag="-o"):
    """Refuse an output path that names one of the command's own inputs (it would be lost)."""
    for item in inputs:
        if item and os.path.exists(item) and os.path.exists(output) and os.path.samefile(item, output):
            raise InputError(f"{flag} {output}: is also an input of this command ({item}) and would be "
                             "overwritten; write to another file")


def _refuse_replacing_non_sketch(output):
    """A sketch file is written over an existing file only when that file is a sketch too
    (``"format": "rgbnwarp.sketch"``): a picture or notes given by mistake are kept."""
    from .._shared.jsonsafe import JSONTextError, loads

    check_name(output, "-o ")
    try:
        st = os.stat(output)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(f"-o {output}: cannot be checked ({exc.strerror}); choose another "
                         "file name") from None
    why = None
    if stat.S_ISDIR(st.st_mode):
        why = "is a folder"
    elif not stat.S_ISREG(st.st_mode):
        why = "is not a regular file"
    elif st.st_size > 64 << 20:
        why = "is a large file, not a sketch"
    else:
        try:
            with open(output, "rb") as fh:
                data = loads(fh.read().decode("utf-8"))
            if not (isinstance(data, dict) and data.get("format") == "rgbnwarp.sketch"):
                why = "holds JSON that is not a sketch (no \"format\": \"rgbnwarp.sketch\")"
        except (OSError, UnicodeDecodeError, JSONTextError):
            why = "exists and is not a sketch file (not JSON)"
    if why:
        raise InputError(f"-o {output}: {why}, and writing the sketch would replace it; choose "
                         "a new file name (or remove the file first)")


@contextlib.contextmanager
def _naming_sketch(sketch_path):
    """Errors from curve processing and light strokes name the sketch file they came from."""
    try:
        yield
    except SketchError as exc:
        if exc.source is None and sketch_path:
            raise type(exc)(exc.problems, str(sketch_path)) from None
        raise
    except LightingError as exc:
        if sketch_path and str(sketch_path) not in str(exc):
            raise LightingError(f"{sketch_path}: {exc}") from None
        raise


def _stderr_progress(message):
    print(f"rgbnwarp: {message}", file=sys.stderr, flush=True)


def _print_warnings(caught):
    for w in caught:
        print(f"rgbnwarp: warning: {' '.join(str(w.message).split())}", file=sys.stderr)


def _warp_summary(res, out, written) -> str:
    rep = res.report
    lines = [f"wrote {len(written)} files to {out}/ ({rep['mode']} mode): "
             + ", ".join(sorted(p.name for p in written.values()))]
    if res.lighting is not None:
        az, el = res.lighting.azimuth_elevation
        lines.append(f"light: azimuth {az:.1f} deg, elevation {el:.1f} deg, intensity "
                     f"{res.lighting.intensity:.3g}, k_s {res.lighting.specular:.3g}, "
                     f"shininess {res.lighting.shininess:.3g}"
                     + ("" if res.lighting.color is None
                        else ", colour " + ",".join(f"{v:.3g}" for v in res.lighting.color)))
    if getattr(res, "new_lighting", None) is not None:
        az, el = res.new_lighting.azimuth_elevation
        lines.append(f"new light: azimuth {az:.1f} deg, elevation {el:.1f} deg"
                     + (" (the sketch's new_light; --light overrides it)"
                        if rep.get("new_light_from") == "sketch" else ""))
    min_det = rep.get("min_det")
    lines.append(f"samples: {rep['n_values']} ({rep['n_hermite']} Hermite); smallest det(DW) "
                 f"{'n/a' if min_det is None else f'{min_det:.3g}'}; folded pixels "
                 f"{rep['folded_pixels']}; uncovered pixels {rep['uncovered_pixels']}; "
                 f"{rep['seconds_total']:.2f} s")
    return "\n".join(lines)


def _add_frame_options(p):
    """The per-frame warp options shared by batch and animate (same meaning as in 'warp')."""
    _add_warp_options(p, every_frame=True)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local Dask cluster")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="submit to this running dask.distributed scheduler instead")


def _add_normal_map_options(p):
    """--normals-y, --names, --stem of the commands that write RGBN folders (capture, normals)."""
    g = p.add_argument_group(
        "normal maps for game engines",
        "Tangent-space maps in either convention; the folder's report.json records it and\n"
        "'rgbnwarp edit/warp FOLDER' read the maps that way (see docs/folders.md).")
    g.add_argument("--normals-y", choices=("up", "down"), default="up",
                   help="y axis of the written normal maps: up = OpenGL (Unity, Godot, Blender), "
                   "down = DirectX (Unreal Engine)")
    g.add_argument("--names", choices=NAME_STYLES, default="rgbnwarp",
                   help="file names: rgbnwarp (shaded.png, albedo.png, normals.png, mask.png), "
                   "stem_normal (STEM.png, STEM_albedo.png, STEM_normal.png, STEM_mask.png) or "
                   "stem_n (... STEM_n.png, the _N of Unreal-style names)")
    g.add_argument("--stem", metavar="NAME", help="STEM of the engine-style names (default: the "
                   "photo's name; for capture, the input folder's or manifest's name)")


def _name_options(args, default_stem):
    """(names, stem) of --names/--stem; the stem checked now (before the work)."""
    if args.stem and args.names == "rgbnwarp":
        raise InputError("--stem names engine-style files: give it with --names stem_normal or "
                         "--names stem_n")
    stem = args.stem or default_stem
    if args.names != "rgbnwarp" and stem is not None:
        output_names(args.names, stem)
    return args.names, stem
