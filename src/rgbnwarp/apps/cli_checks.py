"""The command line's checks before the work: every argument parsed and checked before a
compile or a decoded file (:func:`check_arguments`), the editor's flags, the light strokes'
size checks of ``sketch check``, and how to run the command again (``demo``'s rerun line).
"""

from __future__ import annotations

import math
import shlex
import shutil
import sys
from pathlib import Path

from ..errors import InputError
from ..io.png import png_params
from .cli_options import _fit_light_color, _layers_target, _naming_sketch, _resolve_inputs, _warp_options


def check_arguments(args):
    """Parse and check a command's arguments before anything is compiled or decoded, so that
    a typo (``--light 30``) is reported at once, not after a first run's compile. The run
    functions parse them again (cheap) where they use them."""
    command = getattr(args.func, "__name__", "").removeprefix("_run_")
    if command in ("warp", "animate", "estimate_light"):
        _resolve_inputs(args)
    if command in ("warp", "animate", "batch"):
        _warp_options(args)
    if command == "warp":
        if args.memory_limit is not None:
            from ..warp.memory import parse_size

            parse_size(args.memory_limit)
        png_params(args.png_compression)
        _layers_target(args.layers, args.out, [args.albedo, args.normals, args.shaded, args.mask,
                                               args.sketch, args.lighting])
    elif command == "animate":
        from . import animate as A

        A.check_output(args.output, args.fps)
        if args.frames < 2:
            raise InputError(f"--frames {args.frames}: need at least 2 frames (the input and the "
                             "full warp)")
    elif command == "estimate_light":
        _fit_light_color(args, args.method)
    elif command == "demo":
        if not args.out.strip():
            raise InputError("--out '': give the folder to write the demo into, e.g. --out rgbnwarp-demo")
    elif command == "edit":
        check_edit_arguments(args)
    elif command == "capture" and args.sphere:
        from ..capture import SphereCircle

        SphereCircle.parse(args.sphere)


def check_edit_arguments(args):
    """The editor's own flags (before a picture is opened or anything is said)."""
    from .server import allowed_hosts_for

    named = [args.albedo, args.normals, args.shaded, args.mask]
    if args.demo and (args.folder or any(named)):
        raise InputError("edit: give a FOLDER (and --albedo/--normals/--shaded), or --demo, not several")
    if not (math.isfinite(args.max_upload_mb) and 0 < args.max_upload_mb <= 1 << 20) \
            or args.preview_size < 16:
        raise InputError("edit: --max-upload-mb must be a finite number of megabytes above 0 (at "
                         "most 1048576) and --preview-size at least 16")
    if not 0 <= args.port <= 65535:
        raise InputError(f"edit: --port {args.port} is not a port number (0 to 65535)")
    allowed_hosts_for(args.host, args.allow_host or ())  # a bad --allow-host before anything is said


def check_light_strokes(drawing, shape, source):
    """The light strokes' checks of 'warp' that need only the picture's size (a stroke that
    covers no pixel of it), so that 'sketch check' passes no sketch 'warp' refuses for them."""
    light = drawing.light
    if light is None or not (light.highlight or light.midtone):
        return
    from ..light import stroke_pixels

    with _naming_sketch(source):
        stroke_pixels(light, shape, per_stroke=True)


def this_command():
    """How the shell that ran this command runs it again: ``rgbnwarp`` when that name on PATH
    is this program, else the path it was started by (``.venv/bin/rgbnwarp`` after the
    README's quick start), else ``PYTHON -m rgbnwarp``."""
    started = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    if started is not None and started.name == "rgbnwarp" and started.is_file():
        on_path = shutil.which("rgbnwarp")
        if on_path and Path(on_path).resolve() == started.resolve():
            return "rgbnwarp"
        return shlex.quote(str(started))
    return f"{shlex.quote(sys.executable)} -m rgbnwarp"
