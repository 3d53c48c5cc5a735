"""The lazy table: every import made inside a function of the package, and why it is deferred.

``DEFERRED[importer][imported]`` is the reason. Every other import sits at the top of its
module: an import stays inside a function only where it is a fallback (try/except) or
where moving it up would make a start-up load a third-party package it does not load now
(``rgbnwarp --version``, each command's ``--help``, ``rgbnwarp sketch check``, ``import
rgbnwarp``; measured in fresh interpreters by tools/hoist_imports.py, which moves the
others and writes this table). ``<computed>`` is an ``importlib`` load by
name. ``benchmarks/structure.py --check`` (and tests/test_structure.py) fail on an inner
import this table does not list, and on an entry no import matches.
"""

DEFERRED = {
    'rgbnwarp': {
        '<computed>': "the package's lazy face: its submodules and names load on first use (`import rgbnwarp` loads no numerics)",
    },
    'rgbnwarp._shared.atomic': {
        'concurrent.futures': '`rgbnwarp --version` loads rgbnwarp._shared.atomic, and not concurrent.futures',
        'fcntl': 'guarded by try/except (a fallback when it fails)',
        'threading': '`rgbnwarp --version` loads rgbnwarp._shared.atomic, and not threading',
    },
    'rgbnwarp._shared.compiling': {
        '<computed>': "a kernel's module, loaded by name from the recorded compile plan",
        'rgbnwarp._shared.kernel_plans': '`rgbnwarp warp --help` loads rgbnwarp._shared.compiling, and not rgbnwarp._shared.kernel_plans',
    },
    'rgbnwarp._shared.pictures': {
        '<computed>': 'the picture registry loads rgbnwarp.display by name (PLUGIN), which imports the data types that ask it for pictures',
    },
    'rgbnwarp.apps.batch': {
        'distributed': 'guarded by try/except (a fallback when it fails)',
    },
    'rgbnwarp.apps.cli': {
        'rgbnwarp._shared.compiling': '`rgbnwarp --version` loads rgbnwarp.apps.cli, and not numba, scipy, llvmlite',
        'rgbnwarp._shared.numba_cache': '`rgbnwarp --version` loads rgbnwarp.apps.cli, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.apps.cli_checks': {
        'rgbnwarp.apps.animate': '`rgbnwarp --version` loads rgbnwarp.apps.cli_checks, and not numba, scipy, distributed, dask, imageio, PIL, llvmlite',
        'rgbnwarp.apps.server': '`rgbnwarp --version` loads rgbnwarp.apps.cli_checks, and not numba, scipy, fastapi, uvicorn, llvmlite',
        'rgbnwarp.capture': '`rgbnwarp --version` loads rgbnwarp.apps.cli_checks, and not numba, scipy, llvmlite',
        'rgbnwarp.light': '`rgbnwarp --version` loads rgbnwarp.apps.cli_checks, and not numba, scipy, llvmlite',
        'rgbnwarp.warp.memory': '`rgbnwarp --version` loads rgbnwarp.apps.cli_checks, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.apps.cli_commands': {
        'rgbnwarp._shared.compiling': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.apps.animate': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, distributed, dask, imageio, PIL, llvmlite',
        'rgbnwarp.apps.batch': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, distributed, dask, tqdm, llvmlite',
        'rgbnwarp.apps.demo': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.apps.server': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, fastapi, llvmlite',
        'rgbnwarp.capture': 'the name owned_files means different things in different functions of rgbnwarp.apps.cli_commands',
        'rgbnwarp.constraints': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.display.overlay': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.io.openraster': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.io.result': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.light': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.normals': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite; the name owned_files means different things in different functions of rgbnwarp.apps.cli_commands',
        'rgbnwarp.sketch': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not rgbnwarp._shared.jsonsafe, rgbnwarp._shared.polyline, rgbnwarp.sketch ...',
        'rgbnwarp.warp.memory': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
        'rgbnwarp.warp.run': '`rgbnwarp --version` loads rgbnwarp.apps.cli_commands, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.apps.cli_options': {
        'rgbnwarp._shared.jsonsafe': '`rgbnwarp --version` loads rgbnwarp.apps.cli_options, and not rgbnwarp._shared.jsonsafe',
        'rgbnwarp.constraints': '`rgbnwarp --version` loads rgbnwarp.apps.cli_options, and not numba, scipy, llvmlite',
        'rgbnwarp.field': '`rgbnwarp --version` loads rgbnwarp.apps.cli_options, and not numba, scipy, llvmlite',
        'rgbnwarp.warp': '`rgbnwarp --version` loads rgbnwarp.apps.cli_options, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.apps.notebook': {
        'IPython.display': 'guarded by try/except (a fallback when it fails)',
    },
    'rgbnwarp.apps.server': {
        'fcntl': 'guarded by try/except (a fallback when it fails)',
        'struct': 'guarded by try/except (a fallback when it fails)',
    },
    'rgbnwarp.compose.fill': {
        'scipy.ndimage': '`rgbnwarp warp --help` loads rgbnwarp.compose.fill, and not _ni_label, scipy._lib.doccer, scipy.ndimage ...',
    },
    'rgbnwarp.constraints.build': {
        'rgbnwarp.constraints._kernels': '`rgbnwarp warp --help` loads rgbnwarp.constraints.build, and not rgbnwarp.constraints._kernels',
    },
    'rgbnwarp.field._kernels': {
        'llvmlite': 'guarded by try/except (a fallback when it fails)',
    },
    'rgbnwarp.io.colour': {
        'rgbnwarp.io._codec': '`rgbnwarp --version` loads rgbnwarp.io.colour, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.io.files': {
        'OpenEXR': 'guarded by try/except (a fallback when it fails)',
        'rgbnwarp.io._codec': '`rgbnwarp --version` loads rgbnwarp.io.files, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.io.headers': {
        'mmap': '`rgbnwarp --version` loads rgbnwarp.io.headers, and not mmap',
        'rgbnwarp.io._formats': '`rgbnwarp --version` loads rgbnwarp.io.headers, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.io.image': {
        'rgbnwarp.io._codec': '`rgbnwarp --version` loads rgbnwarp.io.image, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.io.inputs': {
        'rgbnwarp.io.openraster': '`rgbnwarp --version` loads rgbnwarp.io.inputs, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.io.maps': {
        'rgbnwarp.io._codec': '`rgbnwarp --version` loads rgbnwarp.io.maps, and not numba, scipy, llvmlite',
    },
    'rgbnwarp.light._fits': {
        'scipy.optimize': '`rgbnwarp warp --help` loads rgbnwarp.light._fits, and not _decimal, _moduleTNC, decimal ...',
    },
    'rgbnwarp.sketch._svg': {
        'svgelements': '`rgbnwarp warp --help` loads rgbnwarp.sketch._svg, and not svgelements',
        'xml.etree.ElementTree': '`rgbnwarp warp --help` loads rgbnwarp.sketch._svg, and not xml.etree.ElementTree',
    },
    'rgbnwarp.warp.memory': {
        'resource': 'guarded by try/except (a fallback when it fails)',
    },
    'rgbnwarp.warp.run': {
        'scipy.ndimage': '`rgbnwarp warp --help` loads rgbnwarp.warp.run, and not _ni_label, scipy._lib.doccer, scipy.ndimage ...',
    },
    'rgbnwarp.warp.step': {
        'rgbnwarp.compose.object_band': '`rgbnwarp warp --help` loads rgbnwarp.warp.step, and not rgbnwarp.compose.object_band',
    },
    'rgbnwarp.warp.tiled': {
        'rgbnwarp.compose.object_band': '`rgbnwarp warp --help` loads rgbnwarp.warp.tiled, and not rgbnwarp.compose.object_band',
        'rgbnwarp.field.tiling': '`rgbnwarp warp --help` loads rgbnwarp.warp.tiled, and not dask',
    },
}
