"""The command line's subcommands: each ``_add_<name>`` builds its parser, each ``_run_<name>``
parses, calls the library and reports.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
from ..errors import RGBNWarpError
from .._shared.choices import DEFAULT_LIGHT_METHOD, DEPTH_MODES, LIGHT_METHODS
# (imports of the other parts of the former module)
from .cli_checks import check_edit_arguments, check_light_strokes, this_command
from .cli_options import _Formatter, _add_big_picture_options, _add_curve_options, _add_encoding_options, _add_fit_light_color, _add_frame_options, _add_layers_option, _add_normal_map_options, _add_outline_option, _add_rgbn_inputs, _add_warp_options, _canvas, _curve_options, _edit_options, _fit_light_color, _image_shape, _layers_target, _lighting_summary, _name_options, _naming_sketch, _print_warnings, _refuse_overwriting, _refuse_replacing_non_sketch, _resolve_inputs, _staged, _stderr_progress, _warp_options, _warp_summary
import json
import os
import warnings
from pathlib import Path
from .._shared.atomic import check_writable, claim_output
from ..errors import InputError, RGBNWarpWarning
from ..io.files import read_colour
from ..io.headers import check_headers, header_size
from ..io.inputs import output_names, resolve_inputs
from ..io.maps import read_mask
from ..io.png import png_params
from ..io.rgbn import load_rgbn


def _add_sketch(sub):
    p = sub.add_parser(
        "sketch",
        help="import, check and show sketch files",
        description="Work with sketch files (JSON): import an SVG drawing, validate a sketch and\n"
        "print what it will do, or draw what the system understood over the picture.",
        epilog="examples (in the folder 'rgbnwarp demo' writes):\n"
        "  rgbnwarp sketch check sketch.json --image input_shaded.png\n"
        "  rgbnwarp sketch show sketch.json --image input_shaded.png -o overlay.png",
        formatter_class=_Formatter,
    )
    ss = p.add_subparsers(title="sketch commands", metavar="SKETCH_COMMAND")
    q = ss.add_parser(
        "from-svg",
        help="convert an SVG drawing (Inkscape, Illustrator) to a sketch file",
        description="Paths are picked by id or inkscape:label: roi, target, skeleton-source-N /\n"
        "skeleton-target-N, and names starting with highlight, midtone or split (see\n"
        "docs/formats.md).",
        formatter_class=_Formatter,
    )
    q.add_argument("svg", help="the SVG drawing")
    q.add_argument("-o", "--output", required=True, help="sketch file to write (JSON)")
    q.add_argument("--image", help="the picture the drawing was made over (gives the pixel size)")
    q.set_defaults(func=_run_sketch_from_svg)
    for name, func, text, image_text in (
        ("check", _run_sketch_check, "validate a sketch and print a summary of its steps",
         "picture the sketch belongs to (checks coordinates and sizes the masks)"),
        ("show", _run_sketch_show, "draw the ROI, L, fixed and moving arcs, samples and regions over the picture",
         "backdrop picture (shaded photo)"),
    ):
        q = ss.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".",
                          formatter_class=_Formatter)
        q.add_argument("sketch", help="sketch file (JSON)")
        q.add_argument("--image", help=image_text)
        _add_curve_options(q)
        q.set_defaults(func=func)
        if name == "show":
            q.add_argument("-o", "--output", required=True,
                           help="overlay picture to write (.png, .jpg or .tif)")
            q.add_argument("--step", type=int, default=0, metavar="I",
                           help="which step to draw, counting from 0 (default: 0)")
            q.add_argument("--colorspace", choices=("srgb", "linear"), default=None,
                           help="how the --image file's 8/16-bit values are encoded (default srgb; "
                           "'linear' for photometric-stereo photos, which are drawn dark otherwise)")
    p.set_defaults(func=lambda args: p.print_help() or 0)


def _run_sketch_from_svg(args) -> int:
    from .. import sketch as sk

    size = None
    if args.image:
        h, w = _image_shape(args.image)
        size = (w, h)
    _refuse_overwriting(args.output, args.svg, args.image)
    _refuse_replacing_non_sketch(args.output)
    drawing = sk.from_svg(args.svg, image_size=size)
    sk.save(drawing, args.output)
    n_light = 0 if drawing.light is None else len(drawing.light.highlight) + len(drawing.light.midtone)
    print(f"wrote {args.output}: {len(drawing.steps)} step(s), {n_light} light stroke(s)")
    return 0


def _run_sketch_check(args) -> int:
    from .. import sketch as sk
    from ..constraints import summarize

    drawing = sk.load(args.sketch)
    shape = _image_shape(args.image) if args.image else _canvas(drawing)
    sk.validate(drawing, shape, source=args.sketch)
    check_light_strokes(drawing, shape, args.sketch)
    print(summarize(drawing, shape, **_curve_options(args)))
    if not drawing.steps:
        print("note: no warping steps; this sketch serves 'rgbnwarp estimate-light' only "
              "('rgbnwarp warp' needs at least one step)")
    return 0


def _run_sketch_show(args) -> int:
    from .. import sketch as sk
    from ..constraints import build_constraints
    from ..display.overlay import backdrop_from_file, draw_constraints, write_overlay

    _refuse_overwriting(args.output, args.sketch, args.image)
    drawing = sk.load(args.sketch)
    backdrop = backdrop_from_file(args.image, colorspace=args.colorspace) if args.image else None
    shape = backdrop.shape[:2] if backdrop is not None else _canvas(drawing)
    sk.validate(drawing, shape, source=args.sketch)
    check_light_strokes(drawing, shape, args.sketch)
    has_light = drawing.light is not None and bool(drawing.light.highlight or drawing.light.midtone)
    if not drawing.steps:
        if not has_light:
            raise InputError(f"{args.sketch}: has nothing to show (no warping steps, no light strokes)")
        from ..display.overlay import blank_overlay, draw_light_strokes

        img, scale = blank_overlay(backdrop, shape)
        write_overlay(args.output, draw_light_strokes(img, drawing.light, scale))
        print(f"wrote {args.output}: light strokes only ({len(drawing.light.highlight)} highlight, "
              f"{len(drawing.light.midtone)} midtone)")
        return 0
    if not 0 <= args.step < len(drawing.steps):
        raise InputError(f"--step {args.step}: the sketch has steps 0 to {len(drawing.steps) - 1}")
    wc = build_constraints(drawing.steps[args.step], shape, step_index=args.step, **_curve_options(args))
    from ..display.overlay import blank_overlay, draw_light_strokes

    _, scale = blank_overlay(None, shape)
    write_overlay(args.output, draw_light_strokes(draw_constraints(wc, backdrop, scale=scale),
                                                  drawing.light, scale))
    print(f"wrote {args.output}: steps[{args.step}] (step {args.step + 1} of {len(drawing.steps)}), "
          f"{len(wc.points)} samples, "
          f"{len(wc.fixed)} fixed")
    return 0


def _add_edit(sub):
    p = sub.add_parser(
        "edit",
        help="draw sketches in the browser and see the relit result live",
        description="Open the sketch editor: a local web page that draws the ROI, the target curve,\n"
        "skeletons and light strokes on the picture, previews the relit result while you draw, and\n"
        "saves the sketch file that 'rgbnwarp warp' reads. The URL (with its access token) is the\n"
        "first line printed.",
        epilog="example:\n"
        "  rgbnwarp edit rgbnwarp-demo        # opens rgbnwarp-demo/sketch.json; Save writes it back",
        formatter_class=_Formatter,
    )
    p.add_argument("folder", nargs="?", help="folder (or .ora file) holding shaded.*, albedo.*, "
                   "normals.* (optional mask.*, sketch.json; more names in docs/folders.md), e.g. "
                   "what 'rgbnwarp demo' or 'capture' writes; the flags below override it")
    p.add_argument("--albedo", metavar="A", help="albedo picture")
    p.add_argument("--normals", metavar="N", help="normal map (OpenGL frame unless --normals-y down)")
    p.add_argument("--shaded", metavar="S", help="shaded picture (alone: colour-only warping)")
    p.add_argument("--mask", metavar="M", help="mask of the pixels where albedo and normals are known")
    p.add_argument("--sketch", metavar="K", help="sketch file to open; Save writes it back (atomically)")
    p.add_argument("--demo", action="store_true", help="open the bundled demo scene")
    _add_encoding_options(p)
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (others than loopback "
                   "make your pictures reachable from the network)")
    p.add_argument("--port", type=int, default=0, help="port (default 0: any free port)")
    p.add_argument("--allow-host", action="append", default=None, metavar="NAME",
                   help="another name of this machine the page may be opened under (repeatable); "
                   "the editor answers only requests addressed to loopback, the --host address and, "
                   "with --host 0.0.0.0, this machine's names and addresses")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument("--max-upload-mb", type=float, default=64.0, metavar="MB",
                   help="largest picture the page may upload")
    p.add_argument("--preview-size", type=int, default=256, metavar="PX",
                   help="longer side (pixels) of the reduced picture used by the live preview")
    p.add_argument("--depth", choices=DEPTH_MODES, default=None,
                   help="the depth model the page starts with (its 'depth' menu changes it; "
                   "default: {depth}; docs/depth.md)")
    _add_outline_option(p, "in every preview and Apply: how far")
    _add_curve_options(p)
    p.set_defaults(func=_run_edit)


def _edit_files_said(session):
    """What `rgbnwarp edit` tells the terminal at start: the files it will write, the autosave it restored."""
    lines = []
    auto = session.autosave_path
    if session.restored_from:
        lines.append(f"restored unsaved work from {session.restored_from} (newer than "
                     + (f"{session.sketch_path}" if session.sketch_path and session.sketch_path.exists()
                        else "the sketch file") + "); Save keeps it")
    if session.sketch_path is not None:
        lines.append(f"Save writes {session.sketch_path.resolve()}; unsaved work is autosaved to "
                     f"{auto.resolve()}")
    elif auto is not None:
        lines.append(f"no sketch file (--sketch): Save downloads the sketch; unsaved work is autosaved "
                     f"to {auto.resolve()}")
    elif session.rgbn is not None:
        lines.append("no sketch file (--sketch): Save downloads the sketch; unsaved work is kept while "
                     "the editor runs")
    return lines


def _cannot_listen(args, exc):
    """The refusal of an --host/--port the editor cannot listen on (the probe's or serve's)."""
    return InputError(f"edit: cannot listen on {args.host}:{args.port} ({exc.strerror}); "
                      "choose another --port or --host")


def _run_edit(args) -> int:
    from .server import EditorSession, bind, serve

    named = [args.albedo, args.normals, args.shaded, args.mask]
    check_edit_arguments(args)
    from .server.session import sketch_file_problem

    sketch_path = args.sketch
    files = None
    normals_y = args.normals_y or "up"
    if args.folder or any(named):
        if not args.folder and not args.shaded:
            raise InputError("edit: --shaded is required with --albedo/--normals/--mask")
        found = resolve_inputs(args.folder, shaded=args.shaded, albedo=args.albedo,
                               normals=args.normals, mask=args.mask, sketch=args.sketch)
        files = found.as_dict()
        sketch_path = found.sketch
        if sketch_path is None and args.folder and Path(args.folder).is_dir():
            # a folder without a sketch: Save writes FOLDER/sketch.json (the one the folder is read with)
            sketch_path = Path(args.folder) / "sketch.json"
        normals_y = args.normals_y or found.normals_y or "up"
    if sketch_path:
        # Save writes the sketch back here: never over a picture, an input or any other file
        flag = "--sketch " if args.sketch else ""
        suffix = Path(sketch_path).suffix.lower()
        if suffix in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy", ".svg", ".csv",
                      ".webp", ".bmp", ".gif", ".ora"):
            raise InputError(f"{flag}{sketch_path}: is a {suffix[1:].upper()} file, and "
                             "Save would replace it with the sketch's JSON; give a .json file")
        pictures = {k: v for k, v in (files or {}).items() if k != "sketch"}  # the sketch is it
        for item in pictures.values():
            if item and Path(sketch_path).exists() and Path(item).exists() \
                    and Path(item).samefile(sketch_path):
                raise InputError(f"{flag}{sketch_path}: is also the input {item}; Save "
                                 "would replace it; give another sketch file")
        problem = sketch_file_problem(sketch_path)
        if problem:
            raise InputError(f"{flag}{problem}")
    session = EditorSession(sketch_path=sketch_path, max_upload_bytes=int(args.max_upload_mb * 2**20),
                            preview_side=args.preview_size, options=_edit_options(args))
    try:
        if files is not None:
            session.open_files(files["shaded"], files["albedo"], files["normals"], files["mask"],
                               colorspace=args.colorspace, normals_y=normals_y,
                               name=Path(files["shaded"]).name)
        elif args.demo:
            session.open_demo()
        session.load_initial_sketch()
        session.restore_autosave()  # unsaved work of an earlier run, when newer than the sketch file
    except BaseException:
        session.close()
        raise
    try:  # the port first (a probe): one line when it is taken, before the files are described
        if args.port:
            bind(args.host, args.port).close()
    except OSError as exc:
        session.close()
        raise _cannot_listen(args, exc) from None
    for line in _edit_files_said(session):
        print(f"rgbnwarp: {line}", file=sys.stderr, flush=True)
    try:
        return serve(session, host=args.host, port=args.port, open_browser=not args.no_browser,
                     allow_hosts=args.allow_host or ())
    except OSError as exc:
        session.close()
        raise _cannot_listen(args, exc) from None
    except RGBNWarpError:
        session.close()
        raise
    except KeyboardInterrupt:
        return 0


def _add_estimate_light(sub):
    p = sub.add_parser(
        "estimate-light",
        help="estimate the light and the material from a sketch's light strokes",
        description="Estimate one directional light, an ambient term and a Blinn-Phong material\n"
        "(k_s, alpha) from the sketch's highlight and midtone strokes. Prints a summary, or with\n"
        "--json the object that 'rgbnwarp warp --lighting FILE' reads.",
        epilog="example:\n"
        "  rgbnwarp estimate-light rgbnwarp-demo --json > light.json\n"
        "  rgbnwarp warp rgbnwarp-demo --lighting light.json --out relit",
        formatter_class=_Formatter,
    )
    _add_rgbn_inputs(p, buffers_required=True, sketch_help="sketch file (JSON) with light strokes")
    p.add_argument("--method", choices=LIGHT_METHODS, default=DEFAULT_LIGHT_METHOD,
                   help="'joint': highlight cue + robust joint fit; 'paper': the paper's least squares")
    p.add_argument("--specular-color", action="store_true", help="fit a per-channel specular colour")
    _add_fit_light_color(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_run_estimate_light)


def _run_estimate_light(args) -> int:
    from ..light import confidence_warnings, estimate_lighting, stroke_pixels
    from ..sketch import load as load_sketch
    from ..sketch import validate

    _resolve_inputs(args)
    fit_colour = _fit_light_color(args, args.method)
    sketch = load_sketch(args.sketch)
    light = sketch.light
    if light is None or not (light.highlight or light.midtone):
        raise InputError(f"{args.sketch}: has no light strokes; add a 'light' object with 'midtone' "
                         "(and 'highlight') strokes")
    if not light.midtone:
        raise InputError(f"{args.sketch}: light.midtone is empty; draw at least one midtone stroke")
    image = load_rgbn(args.albedo, args.normals, args.shaded, args.mask, colorspace=args.colorspace,
                      normals_y=args.normals_y)
    validate(sketch, image.shape, source=args.sketch)
    with _naming_sketch(args.sketch), warnings.catch_warnings():
        # one stroke at a time, so that a warning names the stroke to redraw
        highlight, midtone = stroke_pixels(light, image.shape, per_stroke=True)
        normals = image.normals.copy()
        normals[~image.mask] = 0.0  # unknown normals are never used
        warnings.simplefilter("ignore", RGBNWarpWarning)  # printed below, from the diagnostics
        result = estimate_lighting(image.albedo, normals, image.shaded, highlight, midtone,
                                   saturated=image.saturated, method=args.method,
                                   specular_color=args.specular_color, light_color=fit_colour)
    unsure = confidence_warnings(result)
    for text in unsure:
        print(f"rgbnwarp: warning: {' '.join(text.split())}", file=sys.stderr)
    if args.json:
        print(json.dumps(dict(result.to_dict(), warnings=unsure), indent=2))
        return 0
    print(_lighting_summary(result))
    return 0


_PROGRESS_PIXELS = 250_000  # report stages on stderr from this image size on


def _add_warp(sub):
    p = sub.add_parser(
        "warp",
        help="warp an RGBN image by a sketch and relight it",
        description="Warp the picture by the sketch's steps, transport albedo and normals, relight\n"
        "the deformed region with the light estimated from the sketch's strokes (or --lighting),\n"
        "add the residue back and compose it over the untouched rest. Without --albedo/--normals\n"
        "the colours alone are warped. Writes result, color_warp, warped_albedo, warped_normals,\n"
        "residue, seam, uncovered (.png; --float adds float32 .npy) and report.json into --out;\n"
        "--layers adds an OpenRaster file for Krita/GIMP. The pictures and the sketch come from a\n"
        "FOLDER (or .ora file) by name (docs/folders.md) or from the flags, which override it.\n"
        "A --shaded picture with an alpha channel (a sprite) is warped with its transparency and\n"
        "gives RGBA result, color_warp and warped_albedo files (docs/rgba.md).",
        epilog="example:\n"
        "  rgbnwarp warp rgbnwarp-demo --out bulged --layers bulged/layers.ora",
        formatter_class=_Formatter,
    )
    _add_rgbn_inputs(p)
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--float", action="store_true", dest="float_arrays",
                   help="also write float32 .npy arrays of every output")
    _add_layers_option(p)
    _add_warp_options(p)
    _add_big_picture_options(p)
    p.set_defaults(func=_run_warp)


def _run_warp(args) -> int:
    from .. import sketch as sk
    from ..io.result import save_result
    from ..warp.run import warp
    from ..light import Lighting

    found = _resolve_inputs(args)
    options = _warp_options(args)
    if args.memory_limit is not None:
        options = options.replace(memory_limit=args.memory_limit)
    from ..io.result import OUTPUT_NAMES

    protect = [args.albedo, args.normals, args.shaded, args.mask, args.sketch, args.lighting]
    layers, layers_name = _layers_target(args.layers, args.out, protect)
    owned = OUTPUT_NAMES | ({layers_name} if layers_name else set())
    # the folder is locked, recovered and checked before the work, and held until published
    with claim_output(args.out, owned, protect=protect), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")

        png_params(args.png_compression)  # a bad level is refused before the work
        # every input's header first (damaged, over the pixel limit, sizes that differ), then
        # a picture that will not fit is refused from its size, before anything is decoded
        size = check_headers({f"{name} '{path}'": path for name, path in
                              (("shaded", args.shaded), ("albedo", args.albedo),
                               ("normals", args.normals), ("mask", args.mask))})
        if size:
            from ..warp.run import check_warp_memory
            from ..warp.memory import MemoryLimitError

            with _naming_sketch(args.sketch):
                try:
                    check_warp_memory(size, sk.load(args.sketch), options,
                                      relit=args.albedo is not None)
                except MemoryLimitError as exc:
                    # the input as the user named it: the folder, unless --shaded was given
                    named = (f"--shaded {args.shaded}" if found.found.get("shaded") == "given"
                             else str(found.source))
                    raise MemoryLimitError(f"{named} ({size[1]}x{size[0]}): {exc}") from None
        big = bool(size) and size[0] * size[1] >= _PROGRESS_PIXELS
        if big:
            _stderr_progress("reading the inputs")
        rgbn = load_rgbn(args.albedo, args.normals, args.shaded, args.mask,
                         colorspace=args.colorspace, normals_y=args.normals_y)
        drawing = sk.load(args.sketch)
        lighting = Lighting.load(args.lighting) if args.lighting else None
        big = rgbn.shape[0] * rgbn.shape[1] >= _PROGRESS_PIXELS
        with _naming_sketch(args.sketch):
            res = warp(rgbn, drawing, options, lighting=lighting,
                       progress=_stderr_progress if big else None)
        if big:
            _stderr_progress(f"writing the outputs to {args.out}")
        from ..io.openraster import save_layers

        def write_layers(path):
            return save_layers(res, path, normals_y=args.normals_y,
                               png_compression=args.png_compression)

        # a .ora outside --out is written first and renamed after the folder is published:
        # both or neither
        with _staged(layers if not layers_name else None, "--layers") as layers_tmp:
            if layers_tmp is not None:
                write_layers(layers_tmp)
            written = save_result(res, args.out, float_arrays=args.float_arrays,
                                  normals_y=args.normals_y, protect=protect,
                                  png_compression=args.png_compression,
                                  extra={layers_name: write_layers} if layers_name else None)
    _print_warnings(caught)
    print(_warp_summary(res, args.out, written))
    if layers is not None:
        print(f"layers: {layers} (open it in Krita or GIMP; docs/layers.md)")
    return 0


def _add_demo(sub):
    p = sub.add_parser(
        "demo",
        help="run the whole method on a bundled scene",
        description="Render a glossy, textured ball (albedo, normals and a shaded picture made by\n"
        "the package itself), bulge its right side with a sketch that has a skeleton and light\n"
        "strokes, warp and relight it, and write every output plus demo.png:\n"
        "original | colour-only warp | relit result | residue.",
        epilog="example:\n"
        "  rgbnwarp demo --out rgbnwarp-demo    # then: rgbnwarp edit rgbnwarp-demo",
        formatter_class=_Formatter,
    )
    p.add_argument("--out", metavar="DIR", default="rgbnwarp-demo", help="output folder")
    _add_layers_option(p, "the demo's warp")
    p.set_defaults(func=_run_demo)


def _run_demo(args) -> int:
    from .demo import run_demo

    if not args.out.strip():
        raise InputError("--out '': give the folder to write the demo into, e.g. --out rgbnwarp-demo")
    from ..io.result import OUTPUT_NAMES
    from .demo import DEMO_FILES

    layers, layers_name = _layers_target(args.layers, args.out, ())
    owned = OUTPUT_NAMES | DEMO_FILES | ({layers_name} if layers_name else set())
    # the folder is locked and checked (it can be written, it holds only a demo's files)
    # before the work, and held until published
    with claim_output(args.out, owned), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res, written = run_demo(args.out, layers=layers)
    _print_warnings(caught)
    print(_warp_summary(res, args.out, written))
    print(f"side-by-side picture: {written['demo.png']}")
    if layers is not None:
        print(f"layers: {layers} (open it in Krita or GIMP; docs/layers.md)")
    print(f"rerun it yourself: {this_command()} warp {shlex.quote(args.out)} "
          f"--out {shlex.quote(args.out + '/again')}")
    return 0


def _add_batch(sub):
    p = sub.add_parser(
        "batch",
        help="warp many RGBN frames listed in a manifest, on a Dask cluster",
        description="Run 'rgbnwarp warp' on every frame of a manifest (CSV with a header row, or\n"
        "JSON) with the columns albedo, normals, shaded, sketch and optional mask and name\n"
        "(paths relative to the manifest). One Dask task per frame, on a local cluster\n"
        "(--workers) or an existing one (--scheduler). Frame NAME is written to DIR/NAME/ (the\n"
        "files of 'warp') atomically: a frame folder exists only when complete. A bad frame is\n"
        "reported and the others finish; the exit status is 2 if any frame failed.",
        epilog="example (frames.csv: a header 'folder,name', then one row per frame):\n"
        "  rgbnwarp batch frames.csv --out frames-out --workers 2 --resume",
        formatter_class=_Formatter,
    )
    p.add_argument("manifest", help="manifest file (.csv or .json)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder (one folder per frame)")
    p.add_argument("--sketch", metavar="K", help="one sketch for every frame (the manifest's "
                   "sketch column, if any, wins)")
    p.add_argument("--resume", action="store_true",
                   help="skip frames whose output folder is already complete")
    p.add_argument("--float", action="store_true", dest="float_arrays",
                   help="also write float32 .npy arrays of every output")
    p.add_argument("--layers", action="store_true",
                   help="also write each frame's layers.ora (OpenRaster, see docs/layers.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    _add_encoding_options(p)
    _add_frame_options(p)
    p.set_defaults(func=_run_batch)


def _run_batch(args) -> int:
    from .batch import FrameOptions, run_batch
    from ..light import Lighting

    if args.lighting:
        Lighting.load(args.lighting)  # a bad file fails here, not once per frame
    options = FrameOptions(warp=_warp_options(args), colorspace=args.colorspace,
                           normals_y=args.normals_y, float_arrays=args.float_arrays,
                           layers=args.layers,
                           lighting=str(Path(args.lighting).resolve()) if args.lighting else None)
    report = run_batch(args.manifest, args.out, workers=args.workers, scheduler=args.scheduler,
                       resume=args.resume, options=options, sketch=args.sketch,
                       progress=not args.no_progress)
    print(report.table())
    for frame in report.frames:  # the table's note is cut short: each warning in full
        for text in frame.warnings:
            print(f"rgbnwarp: warning: {frame.name}: {' '.join(text.split())}", file=sys.stderr)
    failed = report.failed
    if failed:
        which = "; ".join(f"{f.name} ({f.where}): {f.message}" for f in failed)
        rest = (f"The other frames are in {args.out}/; fix the failed ones and rerun with --resume"
                if len(failed) < len(report.frames) else "No frame was written by this run; fix them and rerun")
        raise InputError(f"batch: {len(failed)} of {len(report.frames)} frame(s) failed: {which}. {rest}")
    return 0


def _add_animate(sub):
    p = sub.add_parser(
        "animate",
        help="play a sketch's deformation as a relit animation (GIF or MP4)",
        description="Grow the sketch's deformation from none to full over --frames frames (the\n"
        "target curve moves from the ROI's moving arc to L, skeleton targets from their source),\n"
        "relight every frame with the light estimated once from the sketch's strokes, and write\n"
        "them with imageio. Frame 0 is the input; the last frame is what 'rgbnwarp warp' gives.",
        epilog="example:\n"
        "  rgbnwarp animate rgbnwarp-demo --frames 24 --fps 12 -o bulge.gif",
        formatter_class=_Formatter,
    )
    _add_rgbn_inputs(p)
    p.add_argument("--frames", type=int, default=24, help="number of frames (at least 2)")
    p.add_argument("--fps", type=float, default=12.0, help="frames per second")
    # (--out as the other commands spell it: an abbreviation of --output no longer is one,
    # with --outline beside it)
    p.add_argument("-o", "--output", "--out", required=True, metavar="anim.gif|anim.mp4",
                   help="animation file to write (.gif or .mp4)")
    _add_layers_option(p, "the last frame")
    _add_frame_options(p)
    p.set_defaults(func=_run_animate)


def _run_animate(args) -> int:
    from . import animate as A
    from .. import sketch as sk
    from ..light import Lighting

    _resolve_inputs(args)
    options = _warp_options(args)
    out = A.check_output(args.output, args.fps)
    inputs = (args.albedo, args.normals, args.shaded, args.mask, args.sketch, args.lighting)
    _refuse_overwriting(args.output, *inputs)
    layers, _ = _layers_target(args.layers, None, (*inputs, args.output))
    check_writable(out, "-o ")  # every output's folder takes a file, before the frames are made
    with warnings.catch_warnings(record=True) as caught, contextlib.ExitStack() as stack:
        warnings.simplefilter("always")
        rgbn = load_rgbn(args.albedo, args.normals, args.shaded, args.mask,
                         colorspace=args.colorspace, normals_y=args.normals_y)
        drawing = sk.load(args.sketch)
        lighting = Lighting.load(args.lighting) if args.lighting else None
        client = None
        if args.workers is not None or args.scheduler:
            from .batch import dask_client

            client = stack.enter_context(dask_client(args.workers, args.scheduler))
        with _naming_sketch(args.sketch):
            anim = A.animate(rgbn, drawing, args.frames, options, lighting=lighting, client=client,
                             progress=lambda done, total: _stderr_progress(f"frame {done}/{total}"))
        with _staged(layers, "--layers") as layers_tmp:  # the .ora with the animation, or neither
            if layers_tmp is not None:
                from ..io.openraster import save_layers

                save_layers(anim.final, layers_tmp, normals_y=args.normals_y)
            A.write_animation(out, anim.frames, fps=args.fps)
    _print_warnings(caught)
    h, w = anim.frames[0].shape[:2]
    print(f"wrote {out}: {len(anim.frames)} frames of {w}x{h} at {args.fps:g} fps "
          f"({anim.final.report['mode']} mode)")
    return 0


def _add_normals(sub):
    p = sub.add_parser(
        "normals",
        help="estimate normals and albedo for one photo from the object's mask (no normal map)",
        description="Make an RGBN image from a single photo: inflate the mask's silhouette into a\n"
        "smooth surface (normals in the image plane at the outline), refine it by the photo's\n"
        "shading under the light estimated from the sketch's strokes (or --lighting, or pixels\n"
        "chosen by brightness when neither is given), and divide the photo by the shading for\n"
        "the albedo. Writes shaded, albedo, normals, mask (.png), inflated_normals, residue,\n"
        "lighting.json and report.json into --out: open it with 'rgbnwarp edit DIR' or warp\n"
        "it with 'rgbnwarp warp DIR --sketch K'. An RGBA photo (a sprite) needs no --mask: its\n"
        "alpha is the silhouette, and shaded.png keeps it, so the warp writes RGBA.",
        formatter_class=_Formatter,
    )
    p.add_argument("--shaded", metavar="S", required=True, help="the photo")
    p.add_argument("--mask", metavar="M",
                   help="the object's silhouette (white on black); default for an RGBA photo: its\n"
                   "alpha (alpha > 0), which also goes on into DIR/shaded.png (required otherwise)")
    light = p.add_mutually_exclusive_group()
    light.add_argument("--sketch", metavar="K", help="sketch file whose light strokes give the light")
    light.add_argument("--lighting", metavar="FILE",
                       help="known light (JSON, as 'rgbnwarp estimate-light --json' writes)")
    p.add_argument("--curves", metavar="C", help="ridge / crease / fixed-height curves (JSON, see docs/normals.md)")
    p.add_argument("--profile", default="round",
                   help="inflation profile: round (a disc gives a sphere), flat, or an exponent in (0, 1]")
    p.add_argument("--height-scale", type=float, default=1.0, help="multiplies the inflated height")
    p.add_argument("--no-refine", action="store_true", help="keep the silhouette's normals (no shading step)")
    p.add_argument("--keep-height", action="store_true",
                   help="keep the inflated height (by default the shading chooses a scale of it between\n"
                   "0.5 and 1: flatter objects than round are common, deeper ones rare)")
    p.add_argument("--colorspace", choices=("srgb", "linear"), default=None,
                   help="encoding of an 8/16-bit photo (default: srgb; .npy/.exr are linear)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--float", action="store_true", dest="float_arrays",
                   help="also write float32 .npy albedo, normals and residue")
    _add_normal_map_options(p)
    p.set_defaults(func=_run_normals)


def _run_normals(args) -> int:
    from .. import sketch as sk
    from ..light import Lighting
    from ..normals import RefineSettings, estimate_normals, load_curves, save_normals_result

    try:
        profile = float(args.profile)
    except ValueError:
        profile = args.profile
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise InputError(f"--out {args.out}: exists and is not a folder; give a folder for the outputs")

    from ..normals import check_normals_memory
    from ..normals.io import owned_files

    names, stem = _name_options(args, Path(args.shaded).stem)
    protect = [args.shaded, args.mask, args.sketch, args.lighting, args.curves]
    # the folder is locked, recovered and checked before the work, and held until published
    with claim_output(args.out, owned_files(names, stem), protect=protect), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # the headers first: damaged files and sizes that differ fail before any decoding
        size = check_headers({f"--shaded {args.shaded}": args.shaded})
        mask = None
        if args.mask is not None:
            msize = check_headers({f"--mask {args.mask}": args.mask})
            if size and msize and size != msize:
                raise InputError(f"--mask {args.mask}: is {msize[1]}x{msize[0]} but --shaded "
                                 f"{args.shaded} is {size[1]}x{size[0]}: give the mask of this "
                                 "photo, the same size")
            mask = read_mask(args.mask)
            if size:  # a run that would not fit is refused before the photo is decoded
                check_normals_memory(size, mask, label=f"--mask {args.mask}")
        photo, encoding, saturated = read_colour(args.shaded, args.colorspace, None)
        if photo.shape[2] not in (1, 2, 3, 4):
            raise InputError(f"--shaded {args.shaded}: has {photo.shape[2]} channels; expected RGB, "
                             "RGBA or grey")
        if mask is None:  # a sprite: its alpha is the silhouette (and goes on into the folder)
            if photo.shape[2] not in (2, 4):
                raise InputError(f"--shaded {args.shaded}: has no alpha channel to take the object's "
                                 "silhouette from; give it with --mask M (white on black)")
            mask = photo[:, :, -1] > 0
            check_normals_memory(photo.shape[:2], mask, label=f"--shaded {args.shaded} (its alpha)")
        if mask.shape != photo.shape[:2]:
            raise InputError(f"--mask {args.mask}: is {mask.shape[1]}x{mask.shape[0]} but --shaded "
                             f"{args.shaded} is {photo.shape[1]}x{photo.shape[0]}: give the mask of this "
                             "photo, the same size")
        strokes = None
        if args.sketch:
            drawing = sk.load(args.sketch)
            sk.validate(drawing, photo.shape[:2], source=args.sketch)
            if drawing.light is None or not drawing.light.midtone:
                raise InputError(f"--sketch {args.sketch}: has no midtone light stroke; draw one on the "
                                 "object's lit, matte part (or leave --sketch out to choose pixels by brightness)")
            strokes = drawing.light
        lighting = Lighting.load(args.lighting) if args.lighting else None
        curves = load_curves(args.curves) if args.curves else None
        try:
            res = estimate_normals(photo, mask, lighting=lighting, light_strokes=strokes,
                                   saturated=saturated, profile=profile, height_scale=args.height_scale,
                                   refine=not args.no_refine, curves=curves, encoding=encoding,
                                   settings=RefineSettings(scales=None) if args.keep_height else None,
                                   progress=_stderr_progress if mask.sum() >= _PROGRESS_PIXELS else None)
        except InputError as exc:
            # library errors name parameters; say which file they are about
            text = str(exc)
            mask_flag = f"--mask {args.mask}:" if args.mask else f"--shaded {args.shaded} (its alpha, the mask):"
            for name, flag in (("mask:", mask_flag), ("shaded:", f"--shaded {args.shaded}:")):
                if text.startswith(name):
                    text = flag + text[len(name):]
                    if name == "mask:" and not args.mask:
                        text += " (or give the silhouette with --mask M)"
            raise InputError(text) from None
        written = save_normals_result(res, args.out, float_arrays=args.float_arrays,
                                      normals_y=args.normals_y, names=names, stem=stem,
                                      protect=protect)
    _print_warnings(caught)
    rep = res.report
    ref = rep["refinement"]
    lines = [f"wrote {len(written)} files to {args.out}/: " + ", ".join(sorted(written))]
    az, el = res.lighting.azimuth_elevation
    lines.append(f"light ({rep['light_source']}): azimuth {az:.1f} deg, elevation {el:.1f} deg")
    if ref.get("ran") and ref.get("kept") == "inflated":
        lines.append(f"shading refinement: not kept, it did not lower the shading error "
                     f"({ref['data_error_before']:.3f} at the silhouette's normals, "
                     f"{ref['data_error_refined']:.3f} refined): the silhouette's normals are written")
    elif ref.get("ran"):
        lines.append(f"shading refinement: height scale {ref['height_scale']:.2f}, {ref['iterations']} "
                     f"Gauss-Newton steps, shading error {ref['data_error_before']:.3f} -> "
                     f"{ref['data_error_after']:.3f}, normals moved {ref['mean_change_deg']:.1f} deg on average")
    roi = rep["roi"]
    lines.append(f"ROI {roi['width']}x{roi['height']} at ({roi['x']}, {roi['y']}), {roi['mask_pixels']} "
                 f"pixels; {rep['seconds']['total']:.2f} s")
    if args.normals_y == "down" or names != "rgbnwarp":
        lines.append(f"normal map: {output_names(names, stem)['normals']}.png, "
                     f"{'DirectX (y down)' if args.normals_y == 'down' else 'OpenGL (y up)'}")
    lines.append(f"next: rgbnwarp edit {args.out}")  # its pictures are sRGB, whatever the photo's encoding
    print("\n".join(lines))
    return 0


def _add_capture(sub):
    p = sub.add_parser(
        "capture",
        help="make an RGBN image from photos under known lights (photometric stereo)",
        description="Recover per-pixel normals and albedo from photos of one object taken by a\n"
        "fixed camera, one distant light per photo, and write a folder that 'rgbnwarp edit FOLDER'\n"
        "and 'rgbnwarp warp' open: albedo.png, normals.png, shaded.png (the most frontally lit\n"
        "photo unless --shaded), mask.png, lights.json, report.json and preview.png.\n\n"
        "Inputs: a DiLiGenT-layout folder (filenames.txt, light_directions.txt, optional\n"
        "light_intensities.txt and mask.png); a manifest (.json: {\"photos\": [{\"file\",\n"
        "\"direction\": [x, y, z], \"intensity\"}], \"mask\"}, or .csv with columns file,x,y,z\n"
        "[,intensity | ,r,g,b]); or photos (files or a folder) with --lights FILE (one 'x y z' row\n"
        "per photo, in order). Without a light file, --sphere / --sphere-mask calibrate every\n"
        "photo's light from the highlight on a mirror sphere in the picture.\n\n"
        "The robust estimator drops saturated and black observations, keeps each pixel's\n"
        "--dark .. 1 - --bright band of values (shadows below, highlights above), and refines it\n"
        "with Cauchy-weighted least squares; --method ls gives plain least squares.",
        epilog="example (a DiLiGenT object folder):\n"
        "  rgbnwarp capture DiLiGenT/pmsData/catPNG --out cat    # then: rgbnwarp edit cat",
        formatter_class=_Formatter,
    )
    p.add_argument("inputs", nargs="+", metavar="PHOTOS|FOLDER|MANIFEST",
                   help="a DiLiGenT-layout folder, a manifest (.json/.csv), a folder of photos, or photos")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--lights", metavar="FILE", help="light directions, one 'x y z' row per photo "
                   "(text, JSON rows, or a lights.json written by capture)")
    p.add_argument("--intensities", metavar="FILE", help="light intensities, one 'r g b' (or one "
                   "number) row per photo (default: all 1)")
    p.add_argument("--mask", metavar="M", help="the object's pixels (white); default: the folder's "
                   "mask.png, else every pixel")
    p.add_argument("--colorspace", choices=("srgb", "linear"), default=None,
                   help="encoding of 8/16-bit photos (default: linear for a DiLiGenT folder, else srgb; "
                   "photometric stereo needs linear values, so prefer raw/linear captures)")
    p.add_argument("--quantization", choices=("round", "floor"), default="round",
                   help="'floor' for bit-shifted data (e.g. 16-bit raw kept as its high byte, like the "
                   "8-bit DiLiGenT crops): code c then means [c, c+1) and is read as c + 1/2")
    p.add_argument("--method", choices=("robust", "ls"), default="robust",
                   help="robust estimator or plain least squares")
    p.add_argument("--dark", type=float, default=0.1,
                   help="fraction of each pixel's darkest observations treated as shadow")
    p.add_argument("--bright", type=float, default=0.5,
                   help="fraction of each pixel's brightest observations treated as highlight")
    p.add_argument("--shaded", metavar="PHOTO", help="photo for shaded.png: file name or 1-based number "
                   "(default: the one lit most frontally)")
    sph = p.add_mutually_exclusive_group()
    sph.add_argument("--sphere", metavar="CX,CY,R", help="calibrate the lights from a mirror sphere "
                     "with this circle (pixels)")
    sph.add_argument("--sphere-mask", metavar="FILE", help="calibrate the lights from a mirror sphere "
                     "painted white in this mask")
    p.add_argument("--albedo-scale", default="auto", metavar="auto|none|S",
                   help="factor for albedo.png (auto: 99.9th percentile to 1); lights.json compensates")
    p.add_argument("--float", action="store_true", dest="float_arrays",
                   help="also write float32 .npy arrays (albedo, normals, shaded, residual)")
    _add_normal_map_options(p)
    p.set_defaults(func=_run_capture)


def _run_capture(args) -> int:
    from ..capture import RobustOptions, SphereCircle, capture_files, default_stem, owned_files

    names, stem = _name_options(args, None)
    if names != "rgbnwarp" and stem is None:
        shaded_name = args.shaded if args.shaded and not str(args.shaded).isdigit() else None
        stem = default_stem(args.inputs, shaded_name)
        _name_options(args, stem)  # checked now, before the work
    owned = owned_files(names, stem)
    protect = [*args.inputs, *(x for x in (args.lights, args.intensities, args.mask, args.sphere_mask) if x)]
    options = RobustOptions(dark=args.dark, bright=args.bright)
    sphere = SphereCircle.parse(args.sphere) if args.sphere else None
    # locked, recovered and checked before the work, held until the outputs are published
    with claim_output(args.out, owned, protect=protect), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cap, written = capture_files(args.inputs, args.out, lights=args.lights,
                                     intensities=args.intensities, mask=args.mask,
                                     colorspace=args.colorspace, quantization=args.quantization,
                                     method=args.method, options=options, shaded=args.shaded,
                                     sphere=sphere, sphere_mask=args.sphere_mask,
                                     float_arrays=args.float_arrays, albedo_scale=args.albedo_scale,
                                     progress=_stderr_progress, normals_y=args.normals_y,
                                     names=names, stem=stem)
    _print_warnings(caught)
    rep = cap.report
    obs = rep["observations"]
    res = rep["residual"]
    integ = rep["integrability"]
    print(f"wrote {len(written)} files to {args.out}/: " + ", ".join(sorted(written)))
    print(f"{rep['photos']} photos of {rep['width']}x{rep['height']}, {rep['solved_pixels']:,} pixels "
          f"solved ({rep['unsolved_pixels']} without enough usable observations), method "
          f"{rep['method']}, lights {rep['lights']['source']}")
    print(f"observations rejected: {100 * obs['outlier_fraction']:.1f}% (shadowed "
          f"{obs['shadowed']:,}, saturated {obs['saturated']:,}, highlights {obs['bright_outliers']:,})"
          + (f"; residual median {res['median']:.3g} of the albedo" if res["median"] is not None else ""))
    if integ["mean_abs_curl"] is not None:
        print(f"integrability: mean |curl| {integ['mean_abs_curl']:.3g} /px (gradient RMS "
              f"{integ['gradient_rms']:.3g}); {rep['seconds']['total']:.2f} s")
    return 0


def _add_compile(sub):
    p = sub.add_parser(
        "compile",
        help="compile the kernels now, once (what a first run would compile)",
        description="Compile the kernels of the given commands (all of them when none is given)\n"
        "into Numba's on-disk cache, in two processes where two cores are free, so that their\n"
        "first run loads them instead (docs/install.md). Kernels already cached are skipped.",
        epilog="example:\n"
        "  rgbnwarp compile warp demo",
        formatter_class=_Formatter,
    )
    p.add_argument("commands", nargs="*", metavar="COMMAND",
                   help="demo, warp, warp-global (warp --light), capture, edit (default: all)")
    p.set_defaults(func=_run_compile)


def _run_compile(args) -> int:
    from .._shared import compiling as _compiling

    known = _compiling.plans()
    unknown = [c for c in args.commands if c not in known]
    if unknown:
        raise InputError(f"compile: no compile plan for {', '.join(unknown)}; choose from "
                         f"{', '.join(known)} (or none: all of them)")
    with _compiling.quiet():
        count, seconds = _compiling.precompile(args.commands or None)
    folders = _compiling.cache_folders(args.commands or None)
    where = folders[0] if len(folders) == 1 else f"{len(folders)} folders under {_common_parent(folders)}"
    if count:
        print(f"compiled {count} kernels in {seconds:.1f} s; cached in {where}")
    else:
        print(f"every kernel was compiled already; cached in {where}")
    return 0


def _common_parent(folders):
    return os.path.commonpath(folders) if folders else "?"


def _plan_name(args):
    """The compile plan of this command (rgbnwarp._shared.kernel_plans; None: none recorded);
    ``warp``'s is chosen by its input pictures' size (rgbnwarp._shared.compiling.choose)."""
    if args.func is _run_warp:
        from .._shared.compiling import choose

        try:  # the sizes of the pictures it will read (it says itself what is wrong with them)
            found = resolve_inputs(args.folder, shaded=args.shaded, albedo=args.albedo,
                                   normals=args.normals, mask=args.mask, sketch=args.sketch)
            sizes = [header_size(p) for p in (found.shaded, found.albedo, found.normals) if p is not None]
        except (RGBNWarpError, OSError):
            sizes = []
        return choose("warp-global" if getattr(args, "light", None) is not None else "warp", sizes)
    return {_run_demo: "demo", _run_capture: "capture", _run_edit: "edit"}.get(args.func)
