"""The ``rgbnwarp`` command.

This module only parses arguments, calls the library and reports. Each
subcommand has an ``_add_<name>(subparsers)`` function that declares its
arguments and sets ``func`` to a ``_run_<name>(args) -> int`` function.

Every :class:`~rgbnwarp.errors.RGBNWarpError` is printed on one line as
``rgbnwarp: error: <message>`` and the command exits with status 2, without a
traceback; argparse's own usage errors exit with 2 as well.
"""

from __future__ import annotations

import argparse
import sys
from .. import __version__
from ..errors import RGBNWarpError
# (imports of the other parts of the former module)
from .cli_checks import check_arguments
from .cli_commands import _add_animate, _add_batch, _add_capture, _add_compile, _add_demo, _add_edit, _add_estimate_light, _add_normals, _add_sketch, _add_warp, _plan_name, _run_animate, _run_batch, _run_capture, _run_compile, _run_demo, _run_edit, _run_estimate_light, _run_normals, _run_warp

from .cli_options import _Formatter, _Parser, _flags_for_parameters
import os
import re
import warnings
from pathlib import Path


DESCRIPTION = """\
Deform pictures from a few sketched curves and relight the result so that
highlights, midtones and shadows follow the new shape.

Input is an RGBN image: a diffuse albedo buffer, a per-pixel normal map and the
shaded photo, plus a sketch file (JSON) with the warping curves and two light
strokes. Run 'rgbnwarp demo' to see the whole method on a bundled scene, and
'rgbnwarp COMMAND --help' for the details of each command.
"""


EPILOG = """\
conventions: pixel coordinates are (x, y) = (column, row), y down; normals are
in the OpenGL frame (x right, y up, z toward the viewer); PNG/JPEG/TIFF colour
is sRGB unless --colorspace linear; .npy and .exr are linear.
"""


_SUBCOMMANDS = [_add_demo, _add_warp, _add_edit, _add_sketch, _add_estimate_light, _add_capture, _add_normals, _add_batch, _add_animate, _add_compile]  # list of _add_<name> functions, in the order shown by --help


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of the ``rgbnwarp`` command."""
    parser = _Parser(
        prog="rgbnwarp",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"rgbnwarp {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    for add in _SUBCOMMANDS:
        add(sub)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings reach the user as one line, like errors (no source file, no code line)."""
    print(f"rgbnwarp: warning: {' '.join(str(message).split())}", file=sys.stderr)


_COMPUTING = {_run_capture, _run_warp, _run_demo, _run_estimate_light, _run_batch, _run_animate, _run_edit, _run_normals, _run_compile}


def _glue_negative_values(argv):
    """``--light -30,40`` -> ``--light=-30,40`` (and ``--light-color``): argparse takes a value
    starting with '-' for an option; a number is meant here (the azimuth of a light from the
    left; a negative colour gets its own message)."""
    out = []
    i = 0
    while i < len(argv):
        if argv[i] in ("--light", "--light-color") and i + 1 < len(argv) and re.match(r"^-[0-9.]", argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv=None) -> int:
    """Run the command line; return the exit status (0 success, 2 user error)."""
    # The package's linear algebra is small (systems of a few hundred unknowns, light fits);
    # OpenBLAS threads only contend for the cores there: on a busy 2-core machine they made
    # `rgbnwarp demo` 2x slower and the field's solve 100x. Set before NumPy is imported.

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

    warnings.showwarning = _show_warning
    parser = build_parser()
    args = parser.parse_args(_glue_negative_values(sys.argv[1:] if argv is None else list(argv)))
    if not hasattr(args, "func"):
        parser.print_help()
        return 0
    prepared = None
    try:
        check_arguments(args)  # every argument before a compile or a file is decoded
        if args.func in _COMPUTING:
            from .._shared import compiling as _compiling, numba_cache as _numba_cache

            _numba_cache.ensure(Path(__file__).parent.parent)  # may move the kernels' cache
            NOTE = _numba_cache.NOTE

            if NOTE:
                print(f"rgbnwarp: note: {NOTE}", file=sys.stderr)
            # a first run: one line saying what is compiled, and a second process compiling
            # the command's kernels on the other core (rgbnwarp._shared.compiling.prepare)
            name = _plan_name(args)
            prepared = _compiling.prepare(name) if name else None
        return int(args.func(args) or 0)
    except RGBNWarpError as exc:
        message = _flags_for_parameters(" ".join(str(exc).split()))
        print(f"rgbnwarp: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rgbnwarp: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("rgbnwarp: error: out of memory; free memory, or give smaller pictures (or, for "
              "'warp', a --tile)", file=sys.stderr)
        return 2
    finally:
        if prepared is not None:
            prepared.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
