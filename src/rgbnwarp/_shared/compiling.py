"""Compiling the kernels: one signature per helper kernel, and saying so when it takes a while.

Numba compiles a kernel for every combination of argument types it is called with, each a
full compile (seconds for the big kernels). :func:`declared` gives a kernel the one
signature it is meant to have: compiled on first use (not at import), and every other call
converted to it where Numba can (a literal ``True`` to ``bool``, a ``prange`` index,
``uint64``, to ``int64``) or refused with a ``TypeError`` (a wrapper passing another dtype
or layout is a bug the tests then see).

:func:`install_note` (called by :func:`rgbnwarp._shared.numba_cache.ensure`, so before any kernel
is defined, whichever front end loads them) prints one line on stderr when compiling the
kernels of a stage takes more than a second: Numba broadcasts its compile event only when a
kernel is compiled, not when it is loaded from the on-disk cache, so cached runs stay quiet.
"""

from __future__ import annotations

import sys
import threading
import time
import importlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from numba.core import config, event, sigutils, types
from numba.core.registry import CPUDispatcher
from .parallel import SERIAL_PIXELS, serial

NOTE_AFTER = 1.0
"""Seconds of compiling after which the line is printed."""

NOTES_ENV = "RGBNWARP_COMPILE_NOTES"
"""Set to 0 to print no compile line (the test suite does: a first run's compiling would
otherwise add lines to the output the tests compare)."""

_STAGES = {
    "rgbnwarp.field._kernels": "field",
    "rgbnwarp.transport._kernels": "transport",
    "rgbnwarp.light._kernels": "light",
    "rgbnwarp.light._shadow_kernels": "light",
    "rgbnwarp.capture._kernels": "photometric-stereo",
    "rgbnwarp.normals._kernels": "normal-map",
    "rgbnwarp.constraints._kernels": "curve",
    "rgbnwarp.compose._kernels": "outline",
    "rgbnwarp.io._codec": "picture-encoding",
}


def declared(signature, **options):
    """``numba.njit(**options)`` for a kernel with one signature, compiled on first use.

    Parameters
    ----------
    signature : str or numba signature
        What the kernel is compiled for (e.g. ``"void(float64[:, ::1], int64)"``).
    **options
        ``numba.njit`` options (``cache=True``, ``fastmath=False``, ...).
    """
    def wrap(fn):
        if config.DISABLE_JIT:
            return fn
        targetoptions = {k: v for k, v in options.items() if k != "cache"}
        targetoptions.setdefault("nopython", True)
        disp = _declared_class()(py_func=fn, locals={}, targetoptions=targetoptions)
        disp.declared_signature = signature
        if options.get("cache"):
            disp.enable_caching()
        return disp

    return wrap


_DECLARED = []


def _declared_class():
    """The dispatcher class of :func:`declared` (made once Numba is loaded)."""
    if _DECLARED:
        return _DECLARED[0]

    class Declared(CPUDispatcher):
        """A CPU dispatcher that compiles its declared signature and no other."""

        declared_signature = None

        def _compile_declared(self):
            if self._can_compile:
                self.compile(self.declared_signature)
                self.disable_compile()

        def get_call_template(self, args, kws):  # a call from another kernel
            self._compile_declared()
            return super().get_call_template(args, kws)

        def _compile_for_args(self, *args, **kws):  # a call from Python
            self._compile_declared()
            # Numba calls what this returns with the arguments: the dispatcher again, which
            # now runs the declared signature or raises its TypeError (no match)
            return self

    _DECLARED.append(Declared)
    return Declared


# -- the note on stderr --------------------------------------------------------------------

_lock = threading.Lock()
_spent = {}             # stage -> seconds spent compiling its kernels in this process
_noted = set()          # stages whose line was printed
_depth = 0              # nesting of Numba's compile events (a kernel compiling its callees)
_current = None         # (stage, start time) of the outermost compile in progress
_timer = None
_quiet = 0              # > 0 while a caller has said itself what is being compiled
_expected = set()       # kernels a plan's line has announced (id of their dispatchers)
STREAM = None
"""Where the line goes (None: ``sys.stderr`` at the time)."""


def _stage(dispatcher):
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return _STAGES.get(module, "other")


def _say(stage):
    with _lock:
        if _quiet or stage in _noted or _current is None or _current[0] != stage:
            return
        _noted.add(stage)
    _print(f"rgbnwarp: compiling the {stage} kernels for this machine (first run only; later "
           "runs load them from the cache)...")


def _print(line):
    """One line on stderr (a closed stream: the note is not worth an error)."""
    if os.environ.get(NOTES_ENV, "1") == "0":
        return
    try:
        print(line, file=STREAM or sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def _on_start(dispatcher):
    global _depth, _current, _timer
    with _lock:
        _depth += 1
        if _depth != 1:
            return
        stage = _stage(dispatcher)
        _current = (stage, time.perf_counter())
        if stage in _noted or _quiet or id(dispatcher) in _expected:
            return
        # said once the stage's compiling in this process passes NOTE_AFTER seconds
        _timer = threading.Timer(max(0.0, NOTE_AFTER - _spent.get(stage, 0.0)), _say, args=(stage,))
        _timer.daemon = True
        _timer.start()


def _on_end():
    global _depth, _current, _timer
    with _lock:
        _depth = max(0, _depth - 1)
        if _depth or _current is None:
            return
        stage, t0 = _current
        _spent[stage] = _spent.get(stage, 0.0) + time.perf_counter() - t0
        _current = None
        if _timer is not None:
            _timer.cancel()
            _timer = None


_installed = False


def install_note():
    """Register the compile-event listener (once per process)."""
    global _installed
    if _installed:
        return
    _installed = True

    class _Listener(event.Listener):
        def on_start(self, ev):
            _on_start(ev.data.get("dispatcher") if ev.data else None)

        def on_end(self, ev):
            _on_end()

    event.register("numba:compile", _Listener())


class quiet:
    """Context: no compile note (the caller says itself what is being compiled)."""

    def __enter__(self):
        global _quiet
        with _lock:
            _quiet += 1
        return self

    def __exit__(self, *exc):
        global _quiet
        with _lock:
            _quiet -= 1


# -- plans: what a command compiles on its first run, shared with a second process --------------
#
# A plan (rgbnwarp._shared.kernel_plans.PLANS) lists the kernels a command calls from Python, with
# their argument types, in the order of first use. On a first run the command (this process)
# compiles them as it reaches them; a helper process started on the other core compiles them
# from the end of the list backwards and writes them to Numba's on-disk cache, from which this
# process then loads them. The two never compile the same kernel twice: each takes a kernel
# by creating a claim file (O_EXCL) first, and this process waits for a kernel the helper has
# taken (its ".done" file, or the helper's exit: then it compiles it itself). Anything the plan
# does not name is compiled as usual; a helper that fails or is missing only costs time.

SERIAL_SUFFIX = "__serial"
"""How rgbnwarp._shared.parallel.serial names a kernel's serial twin."""

HELPER_ENV = "RGBNWARP_COMPILE_HELPER"
"""Set to 0 to compile everything in the command's own process."""


def spell(argtypes) -> str:
    """Numba argument types as the plan writes them: ``"(f4[:, :, ::1], i8, b1)"``."""
    parts = [_spell(t) for t in argtypes]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def _spell(t):
    if isinstance(t, types.Array) and t.layout in "CA" and t.aligned and not t.mutable:
        # a read-only view (np.broadcast_to, a constant table): Numba's own constructor
        return f"Array({_spell(t.dtype)}, {t.ndim}, {t.layout!r}, readonly=True)"
    if isinstance(t, types.Array) and t.layout in "CA" and t.aligned:
        dims = [":"] * t.ndim
        if t.layout == "C":
            dims[-1] = "::1"
        return f"{_spell(t.dtype)}[{', '.join(dims)}]"
    if isinstance(t, types.Boolean):
        return "b1"
    if isinstance(t, (types.Integer, types.Float)) and not isinstance(t, types.Literal):
        return str(t)
    raise ValueError(f"the plan cannot spell the argument type {t}")


def parse(text):
    """The argument types (a tuple of Numba types) :func:`spell` wrote as ``text``."""
    args, _ = sigutils.normalize_signature(text)
    return tuple(args)


SOME = "some"
"""The fifth field of a plan's row whose kernel only some of the plan's recorded runs compiled
(a 16-bit picture's decoder, the fill of an uncovered area): the helper takes these last."""


class _Entry:
    """One kernel of a plan: where it lives, its arguments, its recorded compile time, and
    whether every recorded run of the plan needed it."""

    def __init__(self, module, name, args, cost, needed=None):
        self.module, self.name, self.args, self.cost = module, name, args, float(cost)
        self.sometimes = needed == SOME

    @property
    def key(self):
        return f"{self.module}.{self.name}"

    def dispatcher(self):
        module = importlib.import_module(self.module)
        if self.name.endswith(SERIAL_SUFFIX):  # a kernel's serial twin (rgbnwarp._shared.parallel.serial)

            return serial(getattr(module, self.name[: -len(SERIAL_SUFFIX)]))
        return getattr(module, self.name)

    def signature(self, disp):
        """What ``disp.compile`` is given (the cache is keyed by it, as Numba's own calls give it)."""
        declared = getattr(disp, "declared_signature", None)
        return declared if declared is not None else parse(self.args)

    def compile(self):
        disp = self.dispatcher()
        if getattr(disp, "declared_signature", None) is not None:
            disp._compile_declared()
        else:
            disp.compile(self.signature(disp))


LARGE = "-large"
"""Suffix of a command's plan recorded on a picture above ``SERIAL_PIXELS`` (the parallel
kernels: rgbnwarp._shared.parallel), beside the plan of the demo's small picture."""


def plan(name):
    """The entries of plan ``name`` (``[]`` for a command without one)."""
    from .kernel_plans import PLANS

    return [_Entry(*row) for row in PLANS.get(name, ())]


def plans():
    """The commands that have plans (a command's ``-large`` plan goes under its name)."""
    from .kernel_plans import PLANS

    return [name for name in PLANS if not (name.endswith(LARGE) and name[: -len(LARGE)] in PLANS)]


def variants(name):
    """The plans of command ``name``: its small picture's and, where recorded, its large one's."""
    from .kernel_plans import PLANS

    return [n for n in (name, name + LARGE) if n in PLANS]


def choose(name, sizes=()):
    """The plan of command ``name`` for input pictures of ``sizes`` ((height, width) pairs from
    their headers; None for one that could not be read): its ``-large`` plan when one covers
    more than ``SERIAL_PIXELS`` pixels (where the row loops run their parallel kernels), else
    ``name``."""
    from .kernel_plans import PLANS

    if name + LARGE in PLANS and any(s and s[0] * s[1] > SERIAL_PIXELS for s in sizes):
        return name + LARGE
    return name


def cached(entry):
    """Whether Numba's on-disk cache holds ``entry`` for this machine (None: cannot tell)."""
    try:
        disp = entry.dispatcher()
        cache = disp._cache
        disp.targetctx.refresh()
        key = cache._index_key(entry.signature(disp), disp.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # Numba's private cache layout changed: say nothing rather than guess
        return None


class _Claims:
    """Who compiles which kernel: claim files in a folder both processes see."""

    def __init__(self, folder, helper=None):
        self.folder = folder
        self.helper = helper            # the helper's Popen, in this process
        self.ours = set()

    def _path(self, key, suffix):
        return os.path.join(self.folder, key + suffix)

    def claim(self, key):
        """True when this process compiles ``key`` (it has it, or just took it)."""
        if key in self.ours:
            return True
        try:
            os.close(os.open(self._path(key, ".claim"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return False
        except OSError:  # the folder is gone (the helper's side ended): compile it here
            return True
        self.ours.add(key)
        return True

    def done(self, key):
        try:
            with open(self._path(key, ".done"), "w"):
                pass
        except OSError:
            pass

    def wait(self, key, limit=600.0):
        """Until the other process has compiled ``key``, has exited, or ``limit`` seconds passed."""
        end = time.monotonic() + limit
        while not os.path.exists(self._path(key, ".done")) and time.monotonic() < end:
            if self.helper is not None and self.helper.poll() is not None:
                return
            time.sleep(0.02)


def _hook(disp, key, claims):
    """Route ``disp``'s cache misses through the claims (this process's side)."""
    cache = getattr(disp, "_cache", None)
    if cache is None or getattr(cache, "_rgbnwarp_claims", None) is claims:
        return
    load, save = cache.load_overload, cache.save_overload

    def load_overload(sig, target_context):
        data = load(sig, target_context)
        if data is not None or claims.claim(key):
            return data  # loaded, or ours to compile now (save_overload then marks it done)
        claims.wait(key)
        return load(sig, target_context)  # the helper's, or None: compiled here after all

    def save_overload(sig, data):
        save(sig, data)
        claims.done(key)

    cache.load_overload, cache.save_overload = load_overload, save_overload
    cache._rgbnwarp_claims = claims


def _cores():
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class Prepared:
    """What :func:`prepare` started: the helper process and its claim folder."""

    def __init__(self, entries, helper, folder):
        self.entries, self.helper, self.folder = entries, helper, folder

    def close(self):
        """Stop the helper (if still compiling) and remove the claim folder."""
        if self.helper is not None:
            if self.helper.poll() is None:
                self.helper.kill()
            self.helper.wait()
            for f in (self.helper.stdin,):
                try:
                    f.close()
                except OSError:
                    pass
            self.helper = None
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)
            self.folder = None


def estimate(entries, helper):
    """Seconds the entries take to compile (recorded CPU times; halved with a helper)."""
    total = sum(e.cost for e in entries)
    if helper and entries:
        total = max(total / 2.0, max(e.cost for e in entries))
    return total


def prepare(name, *, helper=None, say=True):
    """Before command ``name`` runs: say what its first run compiles and start the helper.

    Returns None when everything is cached (or nothing is known), else a :class:`Prepared`
    whose ``close()`` the caller calls when the command is done. ``helper`` None: a second
    process when this one may use two cores and ``$RGBNWARP_COMPILE_HELPER`` is not 0.
    """
    entries = plan(name)
    if not entries:
        return None
    state = [cached(e) for e in entries]
    if any(s is None for s in state):
        return None
    missing = [e for e, s in zip(entries, state) if not s]
    if not missing:
        return None
    if helper is None:
        helper = _cores() >= 2 and os.environ.get(HELPER_ENV, "1") != "0"
    seconds = estimate(missing, helper)
    if seconds < NOTE_AFTER:
        return None
    _announce(missing)
    if say:
        _print(f"rgbnwarp: compiling {len(missing)} kernels for this machine, once (first run only; "
               f"about {max(1, round(seconds))} s)...")
    if not helper:
        return Prepared(missing, None, None)
    return _start_helper(missing)


def _announce(entries):
    """The stage notes stay quiet for these kernels (a line has said they are compiled)."""
    for e in entries:
        try:
            disp = e.dispatcher()
        except Exception:
            continue
        with _lock:
            _expected.add(id(disp))


def helper_order(entries):
    """The order the helper compiles ``entries`` in: from the end of the plan, as the command
    works from its start; a kernel only some pictures need after all the others (a run that
    does not need it then loses no help)."""
    back = list(reversed(entries))
    return [e for e in back if not e.sometimes] + [e for e in back if e.sometimes]


def _start_helper(missing):
    folder = tempfile.mkdtemp(prefix="rgbnwarp-compile-")
    env = dict(os.environ)
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env[HELPER_ENV] = "0"
    rows = [f"{e.module}:{e.name}:{e.args}" for e in helper_order(missing)]
    try:
        proc = subprocess.Popen([sys.executable, "-m", "rgbnwarp._shared.compiling", folder, *rows],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, env=env, close_fds=True)
    except OSError:
        os.rmdir(folder)
        return Prepared(missing, None, None)
    claims = _Claims(folder, proc)
    for e in missing:
        try:
            _hook(e.dispatcher(), e.key, claims)
        except Exception:  # a kernel the plan names but the package no longer has
            pass
    return Prepared(missing, proc, folder)


def _helper_main(argv):
    """The helper process: compile the given kernels, claim by claim, until the parent is gone."""
    folder, rows = argv[0], argv[1:]

    def watch_parent():
        sys.stdin.read()  # EOF: the command ended (or died): stop at once
        os._exit(0)

    threading.Thread(target=watch_parent, daemon=True).start()
    claims = _Claims(folder)
    kernels = {}  # key -> its entries: every signature of a kernel before its ".done"
    for row in rows:
        module, name, args = row.split(":", 2)
        entry = _Entry(module, name, args, 0.0)
        kernels.setdefault(entry.key, []).append(entry)
    with quiet():
        for key, entries in kernels.items():
            if not claims.claim(key):
                continue
            for entry in entries:
                try:
                    entry.compile()
                except Exception:  # the parent compiles it itself when it gets there
                    pass
            claims.done(key)
    return 0


def precompile(names=None, *, stream=None):
    """Compile the kernels of the plans ``names`` (all when None) into Numba's on-disk cache,
    in two processes where two cores are there; a command's name stands for all its plans
    (:func:`variants`: the small and the large picture's). Returns (kernels compiled, seconds)."""
    seen, entries = set(), []
    for name in (v for n in names or plans() for v in variants(n)):
        for e in plan(name):
            if (e.key, e.args) not in seen:
                seen.add((e.key, e.args))
                entries.append(e)
    missing = [e for e in entries if not cached(e)]
    t0 = time.perf_counter()
    if not missing:
        return 0, 0.0
    prepared = prepare_entries(missing)
    try:
        for e in missing:
            e.compile()
    finally:
        prepared.close()
    return len(missing), time.perf_counter() - t0


def cache_folders(names=None):
    """The folders Numba's on-disk cache keeps the kernels of the plans ``names`` in."""
    out = set()
    for name in (v for n in names or plans() for v in variants(n)):
        for e in plan(name):
            try:
                out.add(e.dispatcher()._cache._cache_path)
            except Exception:
                pass
    return sorted(out)


def prepare_entries(missing, helper=None):
    """:func:`prepare`'s helper for a given list of entries (``--precompile``)."""
    if helper is None:
        helper = _cores() >= 2 and os.environ.get(HELPER_ENV, "1") != "0"
    return _start_helper(missing) if helper else Prepared(missing, None, None)


if __name__ == "__main__":
    from rgbnwarp._shared.compiling import _helper_main as _main

    sys.exit(_main(sys.argv[1:]))
