"""The package's layout (benchmarks/structure.py): no import cycle, counting the imports made
inside functions, no module over 900 lines and no function over 120."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import structure  # noqa: E402 - benchmarks/structure.py

M = structure.measure(ROOT / "src" / "rgbnwarp")


def test_the_package_has_no_import_cycle():
    cycles = [" -> ".join(c) for g in M["groups"] for c in g["cycles"]]
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


#: Modules still over 900 lines, each with what keeps it so. A module that grows past 900 fails
#: here; one listed that shrank below fails too (take it off the list).
OVER_900 = {}


def test_no_module_is_over_900_lines():
    big = {k: n for k, n in M["sizes"].items() if n > 900}
    assert set(big) <= set(OVER_900), {k: n for k, n in big.items() if k not in OVER_900}
    assert set(OVER_900) <= set(big), f"no longer over 900 lines: {set(OVER_900) - set(big)}"


#: Functions still over 120 lines, each with what keeps it so (the house rule is 120). One that
#: grows past 120 fails here. Take an entry off once it is 120 or less (not asserted: other
#: branches split some of these, and either may be merged first).
OVER_120 = {}


def test_no_function_is_over_120_lines():
    long = {name: n for n, name, _, _ in M["functions"] if n > 120}
    assert set(long) <= set(OVER_120), {k: n for k, n in long.items() if k not in OVER_120}


def test_the_measure_sees_a_cycle_and_an_import_inside_a_function(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from . import a\n    return a\n")
    m = structure.measure(pkg)
    assert [g["modules"] for g in m["groups"]] == [["pkg.a", "pkg.b"]]
    assert [(i.importer, i.function) for i, _ in m["inner"]] == [("pkg.b", "f")]


def test_every_import_inside_a_function_is_in_the_lazy_table():
    # src/rgbnwarp/_shared/lazy.py says why each is deferred; `python tools/hoist_imports.py`
    # moves any other to its module's top and writes the table again
    unlisted = [f"{i.importer}:{i.line} {i.target}" for i, entry in M["inner"] if entry is None]
    assert not unlisted, "imports inside functions not in the lazy table:\n" + "\n".join(unlisted)
    assert not M["stale"], f"lazy-table entries that match no import: {M['stale']}"
