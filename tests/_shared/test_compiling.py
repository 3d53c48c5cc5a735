"""rgbnwarp._shared.compiling: one signature per declared kernel, the compile note, and the compile
plans (a first run's line and the second process that compiles beside the command)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from rgbnwarp._shared import compiling as _compiling, parallel as _parallel
from rgbnwarp._shared.kernel_plans import PLANS


def _fresh(fn_source, name, module="rgbnwarp.light._kernels"):
    """A new Python function (so Numba compiles it anew) that the note files under ``module``."""
    scope = {}
    exec(textwrap.dedent(fn_source), scope)
    fn = scope[name]
    fn.__module__ = module
    return fn


def test_a_declared_kernel_compiles_its_signature_and_refuses_others():
    fn = _fresh("""
        def add_one(a, flag):
            for i in range(a.shape[0]):
                a[i] += 1.0 if flag else 2.0
        """, "add_one")
    k = _compiling.declared("void(f8[::1], b1)")(fn)
    a = np.zeros(3)
    k(a, True)  # a literal True goes in as the declared bool
    k(a, False)
    np.testing.assert_array_equal(a, [3.0, 3.0, 3.0])
    assert len(k.signatures) == 1
    with pytest.raises(TypeError):
        k(np.zeros(3, np.float32), True)  # another dtype is a wrapper's bug, not a new compile
    assert len(k.signatures) == 1


class _Fake:
    """What the note reads of a dispatcher: its Python function's module."""

    def __init__(self, module):
        self.py_func = type("F", (), {"__module__": module})()


def _wait_for(out, seconds=10.0):
    import time

    end = time.monotonic() + seconds
    while not out.getvalue() and time.monotonic() < end:
        time.sleep(0.01)
    return out.getvalue()


def test_the_note_names_the_stage_once_compiling_passes_the_limit(monkeypatch, compile_notes):
    out = io.StringIO()
    monkeypatch.setattr(_compiling, "STREAM", out)
    monkeypatch.setattr(_compiling, "NOTE_AFTER", 0.05)
    monkeypatch.setattr(_compiling, "_noted", set())
    monkeypatch.setattr(_compiling, "_spent", {})
    _compiling._on_start(_Fake("rgbnwarp.capture._kernels"))  # a compile that is still going
    text = _wait_for(out)
    _compiling._on_end()
    assert text == ("rgbnwarp: compiling the photometric-stereo kernels for this machine (first "
                    "run only; later runs load them from the cache)...\n")
    # said once per stage: a second compile of the stage stays quiet
    out.truncate(0)
    out.seek(0)
    _compiling._on_start(_Fake("rgbnwarp.capture._kernels"))
    _wait_for(out, 0.3)
    _compiling._on_end()
    assert out.getvalue() == ""


def test_a_short_compile_says_nothing(monkeypatch, compile_notes):
    out = io.StringIO()
    monkeypatch.setattr(_compiling, "STREAM", out)
    monkeypatch.setattr(_compiling, "NOTE_AFTER", 0.5)
    monkeypatch.setattr(_compiling, "_noted", set())
    monkeypatch.setattr(_compiling, "_spent", {})
    _compiling._on_start(_Fake("rgbnwarp.field._kernels"))
    _compiling._on_end()  # done well within the limit: the timer is cancelled
    assert _wait_for(out, 0.8) == ""
    assert 0.0 <= _compiling._spent["field"] < 0.5


def test_numba_compiles_reach_the_note(monkeypatch, compile_notes):
    import numba

    seen = []
    monkeypatch.setattr(_compiling, "_on_start", lambda d: seen.append(d))
    monkeypatch.setattr(_compiling, "_on_end", lambda: seen.append("end"))
    _compiling.install_note()
    k = numba.njit(_fresh("def twice(a):\n    return 2.0 * a.sum()\n", "twice"))
    assert k(np.ones(4)) == 8.0
    assert seen[0] is k and seen[-1] == "end"


def test_quiet_and_announced_kernels_keep_the_note_silent(monkeypatch, compile_notes):
    out = io.StringIO()
    monkeypatch.setattr(_compiling, "STREAM", out)
    monkeypatch.setattr(_compiling, "NOTE_AFTER", 0.0)
    monkeypatch.setattr(_compiling, "_noted", set())
    monkeypatch.setattr(_compiling, "_spent", {})
    with _compiling.quiet():
        _compiling._on_start(_Fake("rgbnwarp.field._kernels"))
        _wait_for(out, 0.3)
        _compiling._on_end()
    announced = _Fake("rgbnwarp.field._kernels")
    monkeypatch.setattr(_compiling, "_expected", {id(announced)})
    _compiling._on_start(announced)
    _wait_for(out, 0.3)
    _compiling._on_end()
    assert out.getvalue() == ""
    _compiling._on_start(_Fake("rgbnwarp.field._kernels"))  # neither: said
    assert "the field kernels" in _wait_for(out)
    _compiling._on_end()


@pytest.mark.parametrize("text", ["(float32[:, :, ::1], int64, b1)",
                                  "(float64[::1], uint8[:, ::1], float64[:, :], int32)",
                                  "(Array(float64, 2, 'C', readonly=True), uint8[::1])",
                                  "(b1[:, ::1],)"])
def test_plan_argument_types_spell_back(text):
    assert _compiling.spell(_compiling.parse(text)) == text


def test_every_plan_entry_names_a_kernel_of_the_package():
    for name, rows in PLANS.items():
        assert rows, name
        for row in rows:
            entry = _compiling._Entry(*row)
            disp = entry.dispatcher()
            assert hasattr(disp, "compile"), entry.key
            assert entry.cost >= 0.0
            _compiling.parse(entry.args)  # the argument types read back
    # a serial twin is the kernel's own Python function under its own cache name
    entry = _compiling._Entry("rgbnwarp.light._kernels", "shade_kernel" + _compiling.SERIAL_SUFFIX, "()", 0)
    from rgbnwarp.light import _kernels as LK

    assert entry.dispatcher() is _parallel.serial(LK.shade_kernel)
    assert entry.dispatcher().py_func.__code__ is LK.shade_kernel.py_func.__code__


def test_every_plan_entry_gives_its_kernel_all_its_arguments():
    # a kernel that gained an argument since the plans were recorded would be compiled for
    # the old one (a typing error the helper swallows, and the command compiles it itself):
    # record the plans again (docs/install.md, "For developers")
    import inspect

    stale = []
    for name in PLANS:
        for entry in _compiling.plan(name):
            disp = entry.dispatcher()
            if getattr(disp, "declared_signature", None) is not None:
                continue  # compiled for its declared signature, whatever the plan says
            wanted = len(inspect.signature(disp.py_func).parameters)
            if len(_compiling.parse(entry.args)) != wanted:
                stale.append(f"{name}: {entry.name} takes {wanted}")
    assert stale == []


def test_warp_has_a_plan_for_large_pictures_of_parallel_kernels():
    # pictures above SERIAL_PIXELS run the row loops' parallel kernels, not their serial twins
    small, large = _compiling.plan("warp"), _compiling.plan("warp" + _compiling.LARGE)
    assert any(e.name.endswith(_compiling.SERIAL_SUFFIX) for e in small)
    twins = {e.name[: -len(_compiling.SERIAL_SUFFIX)] for e in small
             if e.name.endswith(_compiling.SERIAL_SUFFIX)}
    parallel = twins & {e.name for e in large}
    assert {"_decode_lut", "read_box_kernel", "defect_kernel"} <= parallel, sorted(parallel)
    # both depths' codecs (an 8-bit photo, a 16-bit capture folder) in both plans
    for entries in (small, large):
        decoders = {str(_compiling.parse(e.args)[0].dtype) for e in entries
                    if e.name.startswith("_decode_lut")}
        assert decoders == {"uint8", "uint16"}, decoders
    assert _compiling.variants("warp") == ["warp", "warp-large"]
    assert _compiling.variants("capture") == ["capture"]
    assert "warp" in _compiling.plans() and "warp-large" not in _compiling.plans()


def test_the_helper_takes_the_kernels_only_some_pictures_need_last():
    rows = [("m", "a", "()", 1.0), ("m", "b", "()", 1.0, _compiling.SOME), ("m", "c", "()", 1.0),
            ("m", "d", "()", 1.0, _compiling.SOME)]
    entries = [_compiling._Entry(*row) for row in rows]
    assert [e.name for e in _compiling.helper_order(entries)] == ["c", "a", "d", "b"]
    # the recorded small warp marks what only its 16-bit or its pinching run compiled
    some = {e.name for e in _compiling.plan("warp") if e.sometimes}
    assert {"membrane_sweeps_kernel", "_decode_lut__serial"} <= some, sorted(some)
    assert not any(e.sometimes for e in _compiling.plan("demo"))


def _png(path, height, width, dtype=np.uint8):
    import cv2

    assert cv2.imwrite(str(path), np.zeros((height, width, 3), dtype))
    return path


def test_the_plan_is_chosen_by_the_input_picture_size():
    from rgbnwarp._shared.parallel import SERIAL_PIXELS

    assert 512 * 512 == SERIAL_PIXELS
    assert _compiling.choose("warp", [(240, 320)]) == "warp"
    assert _compiling.choose("warp", [(512, 512)]) == "warp"  # at most SERIAL_PIXELS: the serial twins
    assert _compiling.choose("warp", [(240, 320), (513, 512)]) == "warp-large"
    assert _compiling.choose("warp", []) == "warp"
    assert _compiling.choose("warp", [None]) == "warp"  # a header that could not be read
    assert _compiling.choose("capture", [(960, 1280)]) == "capture"  # no large plan recorded


def test_the_command_line_chooses_warp_s_plan_from_its_folder(tmp_path):
    from rgbnwarp.apps.cli import build_parser
    from rgbnwarp.apps.cli_commands import _plan_name

    def name(*argv):
        return _plan_name(build_parser().parse_args(["warp", *argv, "--out", str(tmp_path / "o")]))

    big, small = tmp_path / "big", tmp_path / "small"
    big.mkdir()
    small.mkdir()
    _png(big / "shaded.png", 960, 1280, np.uint16)
    _png(small / "shaded.png", 240, 320, np.uint16)
    assert name(str(big)) == "warp-large"
    assert name(str(big), "--light", "150,40") == ("warp-global-large" if "warp-global-large" in PLANS
                                                  else "warp-global")
    assert name(str(small)) == "warp"
    assert name("--shaded", str(big / "shaded.png"), "--sketch", "k.json") == "warp-large"
    assert name(str(tmp_path / "no-such-folder")) == "warp"  # the command then refuses it
    (small / "shaded.png").write_bytes(b"\x89PNG\r\n\x1a\nshort")
    assert name(str(small)) == "warp"  # a damaged header: the command says what is wrong


def test_prepare_says_nothing_without_a_plan_or_when_cached():
    assert _compiling.prepare("no-such-command") is None


HELPER_RUN = """
import json, sys
from rgbnwarp._shared import compiling as _compiling, kernel_plans as _kernel_plans
_kernel_plans.PLANS["t"] = [
    ("rgbnwarp.constraints._kernels", "shift_cost_kernel", "(float64[:, ::1], float64[::1], float64[:, ::1], int64[::1], float64[::1])", 3.0),
    ("rgbnwarp.normals._kernels", "prolong_add", "(float64[:, ::1], bool[:, ::1], float64[:, ::1])", 3.0),
]
entries = _compiling.plan("t")
before = [_compiling.cached(e) for e in entries]
prepared = _compiling.prepare("t", helper=True)
helper_started = prepared is not None and prepared.helper is not None
for e in entries:  # what the command does: compile (or load what the helper compiled)
    e.compile()
prepared.close()
after = [_compiling.cached(e) for e in entries]
again = _compiling.prepare("t", helper=True)
print(json.dumps({"before": before, "after": after, "helper": helper_started, "again": again is None}))
"""


COMPILE_RUN = """
import json
from rgbnwarp._shared import compiling as _compiling, kernel_plans as _kernel_plans
_kernel_plans.PLANS["t"] = [
    ("rgbnwarp.constraints._kernels", "shift_cost_kernel", "(float64[:, ::1], float64[::1], float64[:, ::1], int64[::1], float64[::1])", 3.0),
]
_kernel_plans.PLANS["t-large"] = [
    ("rgbnwarp.normals._kernels", "prolong_add", "(float64[:, ::1], bool[:, ::1], float64[:, ::1])", 3.0),
]
entries = _compiling.plan("t") + _compiling.plan("t-large")
before = [_compiling.cached(e) for e in entries]
count, _ = _compiling.precompile(["t"])
print(json.dumps({"before": before, "count": count, "after": [_compiling.cached(e) for e in entries],
                  "again": _compiling.precompile(["t"])[0]}))
"""


@pytest.mark.subprocess
def test_compiling_a_command_ahead_compiles_its_large_picture_plan_too(tmp_path):
    from rgbnwarp.normals import _kernels as NK

    if not hasattr(NK, "prolong_add"):
        pytest.skip("the normal-map kernels changed names")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.run([sys.executable, "-c", COMPILE_RUN], capture_output=True, text=True,
                          env=env, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got == {"before": [False, False], "count": 2, "after": [True, True], "again": 0}


@pytest.mark.subprocess
def test_a_first_run_says_what_it_compiles_and_shares_it_with_a_helper(tmp_path):
    from rgbnwarp.normals import _kernels as NK

    if not hasattr(NK, "prolong_add"):
        pytest.skip("the normal-map kernels changed names")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), RGBNWARP_COMPILE_NOTES="1")
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.run([sys.executable, "-c", HELPER_RUN], capture_output=True, text=True,
                          env=env, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got == {"before": [False, False], "after": [True, True], "helper": True, "again": True}
    assert "rgbnwarp: compiling 2 kernels for this machine, once (first run only; about 3 s)" in proc.stderr
    # the plan's line says it for these kernels: no stage note besides
    assert "compiling the curve kernels" not in proc.stderr


def test_the_compile_command_names_its_plans_on_a_wrong_one(capsys):
    from rgbnwarp.apps.cli import main

    assert main(["compile", "demo", "no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "no compile plan for no-such-command; choose from demo, warp, warp-global, capture" in err


def test_every_kernel_module_has_a_stage_name_for_the_note():
    import pkgutil

    import rgbnwarp

    modules = [m.name for m in pkgutil.walk_packages(rgbnwarp.__path__, "rgbnwarp.")
               if m.name.rsplit(".", 1)[-1].endswith("_kernels") or m.name.endswith("._codec")]
    assert "rgbnwarp.compose._kernels" in modules
    assert "rgbnwarp.light._shadow_kernels" in modules
    assert [m for m in modules if m not in _compiling._STAGES] == []
