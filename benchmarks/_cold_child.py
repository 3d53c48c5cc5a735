"""The child process of cold_start.py: run one command and log what Numba compiled in it.

    python benchmarks/_cold_child.py LOG.json -m rgbnwarp ARGS...
    python benchmarks/_cold_child.py LOG.json -c CODE

It imports nothing heavy itself: a hook on the import of ``numba.core.event`` installs a
listener for Numba's ``numba:compile`` events (broadcast only when a kernel is compiled, not
when it is loaded from the on-disk cache), so a command that never loads Numba (``--version``)
is timed as it is. At exit the log holds every compile: the kernel, its argument types, the
seconds it took (a kernel that calls another non-inlined kernel includes that one's compile;
``depth`` 0 marks the outermost compiles, whose times add up) and which modules were imported.
"""

from __future__ import annotations

import atexit
import importlib.abc
import importlib.util
import json
import runpy
import sys
import time

T0 = time.perf_counter()
LOG = sys.argv[1]
EVENTS = []
_STACK = []


def _listener(event_module):
    class Compiles(event_module.Listener):
        def on_start(self, event):
            d = event.data["dispatcher"]
            _STACK.append((time.perf_counter(), time.process_time(),
                           f"{d.py_func.__module__}.{d.py_func.__qualname__}"))

        def on_end(self, event):
            t0, c0, name = _STACK.pop()
            d = event.data["dispatcher"]
            EVENTS.append({
                "kernel": name,
                "module": d.py_func.__module__,
                "name": d.py_func.__qualname__,
                "spelled": _spelled(event.data["args"]),
                "parent": _STACK[-1][2] if _STACK else None,
                "start": t0 - T0,
                "args": str(tuple(event.data["args"])),
                "parallel": bool(d.targetoptions.get("parallel")),
                "seconds": time.perf_counter() - t0,
                "cpu": time.process_time() - c0,
                "depth": len(_STACK),
            })

    event_module.register("numba:compile", Compiles())


class _Hook(importlib.abc.MetaPathFinder):
    """Installs the listener right after ``numba.core.event`` is first imported."""

    def find_spec(self, name, path, target=None):
        if name != "numba.core.event":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _listener(module)

        spec.loader.exec_module = exec_module
        return spec


def _spelled(args):
    try:
        from rgbnwarp._shared.compiling import spell

        return spell(args)
    except Exception:  # an older rgbnwarp (no _compiling) or an argument the plan cannot spell
        return None


def _called():
    """(module, name, spelled argument types) of every rgbnwarp kernel that has a compiled or
    loaded signature now: the kernels the command called from Python (a kernel loaded from the
    cache loads its callees' code with it, without their dispatchers)."""
    if "numba" not in sys.modules:
        return []
    import gc

    from numba.core.dispatcher import Dispatcher

    out = []
    for obj in gc.get_objects():
        try:
            if not isinstance(obj, Dispatcher) or not obj.py_func.__module__.startswith("rgbnwarp"):
                continue
        except ReferenceError:
            continue
        for sig in obj.signatures:
            out.append([obj.py_func.__module__, obj.py_func.__qualname__, _spelled(sig)])
    return sorted(out, key=str)


def _write():
    heavy = [m for m in ("numpy", "scipy", "numba", "cv2", "dask", "distributed", "fastapi",
                         "uvicorn", "svgelements", "imageio", "llvmlite", "OpenEXR")
             if m in sys.modules]
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(LOG, "w") as f:
        # own: the command's process; helper: its compile helper (a reaped child), when it had one
        json.dump({"compiles": EVENTS, "imported": heavy, "called": _called(),
                   "own_cpu": own.ru_utime + own.ru_stime, "helper_cpu": kids.ru_utime + kids.ru_stime}, f)


sys.meta_path.insert(0, _Hook())
atexit.register(_write)
if sys.argv[2] == "-m":
    sys.argv = [sys.argv[3], *sys.argv[4:]]
    runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
elif sys.argv[2] == "-c":
    code = sys.argv[3]
    sys.argv = ["-c", *sys.argv[4:]]
    exec(compile(code, "<cold_start>", "exec"), {"__name__": "__main__"})
else:
    sys.exit("usage: _cold_child.py LOG -m MODULE ARGS... | -c CODE")
