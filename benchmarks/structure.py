"""The package's structure: module sizes, long functions, imports inside functions, import cycles.

    python benchmarks/structure.py [ROOT] [--top N] [--max-module 900] [--max-function 120]
                                   [--lazy PATH] [--check] [--json]

ROOT is the package folder (default ``src/rgbnwarp``). Every figure is read from the source with
:mod:`ast`; nothing is imported, so it runs on a broken tree too.

What it prints:

- the modules (count, lines) and those over ``--max-module`` lines, and the ``--top`` largest;
- the functions and methods over ``--max-function`` lines, and the ``--top`` largest
  (``module.Class.method``; a nested function counts on its own and inside its parent);
- every import made inside a function, per module: line, function, what it imports, and whether
  the lazy table lists it (``lazy``) or not (``UNLISTED``); entries of the table that match no
  import (``stale``); ``importlib.import_module`` calls (``dynamic``);
- the import cycles: each strongly connected group of modules, and in it every shortest cycle
  with the edges that close it (``a -> b`` at ``file:line``, ``[top]`` or ``[in f()]``), and the
  edges that most cycles go through (the ones to cut).

The graph counts every import of the package's own modules, at the top of a module or inside a
function; importing ``a.b.c`` also imports the packages ``a`` and ``a.b`` (their ``__init__``),
except those the importer itself lies in. Two kinds of edge are left out, and listed: a
package's lazy face loading its own submodules on first use (``attach(__name__, {...})`` in an
``__init__``: the package is initialised by then), and the plugin loads the lazy table declares
(``PLUGINS``: a registry that loads, by name, the module that registers itself into it).

The lazy table is the module ``_shared/lazy.py`` of ROOT (or ``--lazy PATH``), read with
``ast.literal_eval``: ``DEFERRED = {importer: {imported (prefix): why}}`` lists the imports
allowed inside functions, ``PLUGINS = {loader: {plugin: why}}`` the plugin loads. Without one,
every import inside a function is UNLISTED.

``--check`` exits with status 1 when there is a cycle, an UNLISTED import, a stale entry, a
module over ``--max-module`` lines or a function over ``--max-function`` lines (``tests/test_structure.py`` asserts the cycles and the module sizes).
``--json`` prints the figures as JSON (for before/after tables).
"""
from __future__ import annotations

import argparse
import ast
import json
import sys
from collections import Counter, defaultdict, deque
from pathlib import Path

STDLIB = frozenset(getattr(sys, "stdlib_module_names", ()))


# -- reading the package --------------------------------------------------------------------


def discover(root: Path):
    """{module name: path} of every ``.py`` file under ``root`` (a package folder)."""
    mods = {}
    for p in sorted(root.rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _resolve(module, level, name, is_pkg):
    """The absolute module of ``from <level dots><name> import ...`` written in ``module``."""
    if level == 0:
        return name or ""
    base = module.split(".")
    if not is_pkg:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _known(target, mods):
    """The nearest module of the package that ``target`` names (``a.b.name`` -> ``a.b``)."""
    while target and target not in mods:
        target = target.rpartition(".")[0]
    return target


class Import:
    """One import statement's target: who imports what, where, and whether inside a function."""

    __slots__ = ("importer", "target", "line", "function", "internal", "names", "dynamic")

    def __init__(self, importer, target, line, function, internal, names=(), dynamic=False):
        self.importer, self.target, self.line, self.function = importer, target, line, function
        self.internal, self.names, self.dynamic = internal, tuple(names), dynamic

    @property
    def kind(self):
        if self.internal:
            return "internal"
        top = self.target.split(".")[0]
        return "stdlib" if top in STDLIB else "third-party"


def read_module(name, path, mods, pkg):
    """(lines, functions, imports, face) of one module.

    functions: list of (lines, qualified name, first line, last line); imports: list of Import;
    face: the submodules its ``attach(__name__, {...})`` table loads lazily (or ())."""
    src = path.read_text()
    tree = ast.parse(src, filename=str(path))
    is_pkg = path.name == "__init__.py"
    functions, imports, face = [], [], []

    def visit(node, qual, func):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)):
                q = f"{qual}.{ch.name}" if qual else ch.name
                functions.append((ch.end_lineno - ch.lineno + 1, f"{name}.{q}", ch.lineno, ch.end_lineno))
                visit(ch, q, q)
                continue
            if isinstance(ch, ast.ClassDef):
                visit(ch, f"{qual}.{ch.name}" if qual else ch.name, func)
                continue
            if isinstance(ch, ast.Import):
                for a in ch.names:
                    internal = a.name == pkg or a.name.startswith(pkg + ".")
                    imports.append(Import(name, a.name, ch.lineno, func, internal))
            elif isinstance(ch, ast.ImportFrom):
                tgt = _resolve(name, ch.level, ch.module, is_pkg)
                internal = ch.level > 0 or tgt == pkg or tgt.startswith(pkg + ".")
                if internal:
                    # ``from pkg import sub`` imports the module pkg.sub when there is one
                    subs = [f"{tgt}.{a.name}" for a in ch.names if f"{tgt}.{a.name}" in mods]
                    rest = [a.name for a in ch.names if f"{tgt}.{a.name}" not in mods]
                    for s in subs:
                        imports.append(Import(name, s, ch.lineno, func, True))
                    if rest or not subs:
                        imports.append(Import(name, tgt, ch.lineno, func, True, rest))
                elif tgt != "__future__":
                    imports.append(Import(name, tgt, ch.lineno, func, False, [a.name for a in ch.names]))
            elif isinstance(ch, ast.Call):
                f = ch.func
                called = (f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else "")
                if called == "import_module" and func is not None:
                    arg = ch.args[0] if ch.args else None
                    lit = arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else None
                    tgt = lit if lit is not None else "<computed>"
                    internal = lit is not None and (lit == pkg or lit.startswith(pkg + "."))
                    imports.append(Import(name, tgt, ch.lineno, func, internal, dynamic=True))
                if called == "attach" and is_pkg and len(ch.args) >= 2 and isinstance(ch.args[1], ast.Dict):
                    for k in ch.args[1].keys:
                        if isinstance(k, ast.Constant) and isinstance(k.value, str):
                            face.append(f"{name}.{k.value}")
            visit(ch, qual, func)

    visit(tree, "", None)
    return src.count("\n"), functions, imports, face


def read_lazy_table(path: Path):
    """(DEFERRED, PLUGINS) of the lazy table module, or ({}, {}) when there is none."""
    if path is None or not path.is_file():
        return {}, {}
    tables = {"DEFERRED": {}, "PLUGINS": {}}
    for node in ast.parse(path.read_text()).body:
        targets = [node.target] if isinstance(node, ast.AnnAssign) else getattr(node, "targets", [])
        for t in targets:
            if isinstance(t, ast.Name) and t.id in tables and node.value is not None:
                tables[t.id] = ast.literal_eval(node.value)
    return tables["DEFERRED"], tables["PLUGINS"]


def _listed(table, imp):
    """The table's entry (prefix) for an import inside a function, or None."""
    for prefix in table.get(imp.importer, {}):
        if imp.target == prefix or imp.target.startswith(prefix + "."):
            return prefix
    return None


# -- the graph --------------------------------------------------------------------------------


def build_graph(mods, imports, faces, plugins):
    """{module: {target: [Import, ...]}} of the package's own imports, with the packages a target
    lies in; lazy-face and plugin edges left out (returned apart)."""
    graph = defaultdict(lambda: defaultdict(list))
    left_out = []
    face_edges = {(pkg, sub) for pkg, subs in faces.items() for sub in subs}
    for imp in imports:
        if not imp.internal or imp.target == "<computed>":
            continue
        tgt = _known(imp.target, mods)
        if not tgt or tgt == imp.importer:
            continue
        if imp.target in plugins.get(imp.importer, {}) or tgt in plugins.get(imp.importer, {}):
            left_out.append(("plugin", imp))
            continue
        if (imp.importer, tgt) in face_edges:
            left_out.append(("face", imp))
            continue
        parts = tgt.split(".")
        for i in range(1, len(parts) + 1):
            pre = ".".join(parts[:i])
            if pre not in mods or pre == imp.importer or imp.importer.startswith(pre + "."):
                continue
            graph[imp.importer][pre].append(imp)
    return graph, left_out


def strongly_connected(nodes, graph):
    """Tarjan's strongly connected groups of more than one module (iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in nodes:
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, {}))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, {})))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def _shortest_path(graph, start, goal, inside):
    """Shortest path start -> ... -> goal through modules of ``inside`` (BFS), or None."""
    prev = {start: None}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        if v == goal:
            path = []
            while v is not None:
                path.append(v)
                v = prev[v]
            return path[::-1]
        for w in sorted(graph.get(v, {})):
            if w in inside and w not in prev:
                prev[w] = v
                queue.append(w)
    return None


def cycles_of(group, graph):
    """Every shortest cycle through each edge of a strongly connected group (deduplicated)."""
    inside = set(group)
    seen, out = set(), []
    for u in group:
        for v in sorted(graph.get(u, {})):
            if v not in inside:
                continue
            back = _shortest_path(graph, v, u, inside)
            if back is None:
                continue
            cyc = [u] + back  # u -> v -> ... -> u
            ring = cyc[:-1]
            k = ring.index(min(ring))
            key = tuple(ring[k:] + ring[:k])
            if key not in seen:
                seen.add(key)
                out.append(list(key) + [key[0]])
    return sorted(out, key=lambda c: (len(c), c))


def _where(imp, mods, root):
    path = mods[imp.importer]
    loc = f"{path.relative_to(root.parent)}:{imp.line}"
    return loc + (" [top]" if imp.function is None else f" [in {imp.function}()]")


# -- the report -------------------------------------------------------------------------------


def measure(root: Path, lazy_path: Path | None = None):
    """Every figure of the report, as plain data."""
    pkg = root.name
    mods = discover(root)
    sizes, functions, imports, faces = {}, [], [], {}
    for name, path in mods.items():
        n, fns, imps, face = read_module(name, path, mods, pkg)
        sizes[name] = n
        functions += fns
        imports += imps
        if face:
            faces[name] = face
    if lazy_path is None:
        lazy_path = root / "_shared" / "lazy.py"
    deferred, plugins = read_lazy_table(lazy_path)
    graph, left_out = build_graph(mods, imports, faces, plugins)
    groups = strongly_connected(list(mods), graph)
    inner = [i for i in imports if i.function is not None]
    used = set()
    rows = []
    for imp in inner:
        entry = _listed(deferred, imp) or (imp.target if imp.target in plugins.get(imp.importer, {}) else None)
        if entry is not None:
            used.add((imp.importer, entry))
        rows.append((imp, entry))
    stale = sorted((m, p) for m, ps in deferred.items() for p in ps if (m, p) not in used)
    cyc = []
    for g in groups:
        cs = cycles_of(g, graph)
        through = Counter((c[i], c[i + 1]) for c in cs for i in range(len(c) - 1))
        cyc.append({"modules": g, "cycles": cs, "through": through})
    return {"root": root, "mods": mods, "sizes": sizes, "functions": functions, "imports": imports,
            "inner": rows, "stale": stale, "graph": graph, "groups": cyc, "left_out": left_out,
            "lazy_path": lazy_path, "has_table": lazy_path.is_file()}


def report(m, *, top=15, max_module=900, max_function=120):
    root, sizes, mods = m["root"], m["sizes"], m["mods"]
    out = []
    say = out.append
    say(f"modules: {len(sizes)}, lines: {sum(sizes.values())}")
    big = sorted(((n, k) for k, n in sizes.items() if n > max_module), reverse=True)
    say(f"modules over {max_module} lines: {len(big)}" + (": " + ", ".join(f"{k} {n}" for n, k in big) if big else ""))
    say(f"largest modules: " + ", ".join(f"{k} {n}" for k, n in sorted(sizes.items(), key=lambda x: -x[1])[:top]))
    fns = sorted(m["functions"], reverse=True)
    long_ = [f for f in fns if f[0] > max_function]
    say(f"functions over {max_function} lines: {len(long_)}")
    for n, q, a, b in long_:
        say(f"  {n:5d}  {q}  ({mods[q.rsplit('.', 1)[0]] if q.rsplit('.', 1)[0] in mods else ''}:{a}-{b})"
            .replace(f"{root.parent}/", ""))
    say(f"largest functions: " + ", ".join(f"{q.split('.', 1)[1]} {n}" for n, q, _, _ in fns[:top]))

    rows = m["inner"]
    by_mod = defaultdict(list)
    for imp, entry in rows:
        by_mod[imp.importer].append((imp, entry))
    kinds = Counter(imp.kind for imp, _ in rows)
    unlisted = [r for r in rows if r[1] is None]
    say(f"imports inside functions: {len(rows)} ({kinds['internal']} of the package's modules, "
        f"{kinds['third-party']} third-party, {kinds['stdlib']} standard library) in {len(by_mod)} modules; "
        f"listed in the lazy table: {len(rows) - len(unlisted)}, UNLISTED: {len(unlisted)}"
        + ("" if m["has_table"] else f" (no lazy table at {m['lazy_path']})"))
    for mod in sorted(by_mod, key=lambda k: (-len(by_mod[k]), k)):
        items = by_mod[mod]
        say(f"  {mod} ({len(items)}, {sum(1 for _, e in items if e is None)} unlisted)")
        for imp, entry in sorted(items, key=lambda r: r[0].line):
            tag = ("lazy" if entry is not None else "UNLISTED") + (" dynamic" if imp.dynamic else "")
            say(f"      {imp.line:5d} {imp.function}(): {imp.target} [{imp.kind}] {tag}")
    if m["stale"]:
        say(f"stale lazy-table entries (no such import): {len(m['stale'])}")
        for mod, p in m["stale"]:
            say(f"      {mod}: {p}")
    for why, imp in m["left_out"]:
        say(f"left out of the graph ({why}): {imp.importer} -> {imp.target} at {_where(imp, mods, root)}")

    groups = m["groups"]
    say(f"import cycles (strongly connected groups): {len(groups)}")
    graph = m["graph"]
    for g in groups:
        say(f"  group of {len(g['modules'])}: " + ", ".join(g["modules"]))
        for c in g["cycles"]:
            say("    cycle: " + " -> ".join(c))
            for a, b in zip(c, c[1:]):
                imp = graph[a][b][0]
                what = imp.target if imp.target == b else f"{imp.target} (so {b})"
                say(f"        {a} -> {what}  at {_where(imp, mods, root)}")
        cut = g["through"].most_common(5)
        say("    edges most cycles go through: " + "; ".join(
            f"{a} -> {b} ({k} cycle{'s' * (k != 1)}, {_where(graph[a][b][0], mods, root)})" for (a, b), k in cut))
    return "\n".join(out)


def figures(m, max_module=900, max_function=120):
    """The JSON figures (for before/after tables)."""
    return {
        "modules": len(m["sizes"]), "lines": sum(m["sizes"].values()),
        "modules_over": {k: n for k, n in m["sizes"].items() if n > max_module},
        "functions_over": {q: n for n, q, _, _ in m["functions"] if n > max_function},
        "largest_functions": [[q, n] for n, q, _, _ in sorted(m["functions"], reverse=True)[:20]],
        "imports_inside_functions": len(m["inner"]),
        "imports_inside_functions_by_kind": dict(Counter(i.kind for i, _ in m["inner"])),
        "unlisted": [[i.importer, i.line, i.target] for i, e in m["inner"] if e is None],
        "stale": m["stale"],
        "cycles": [{"modules": g["modules"], "cycles": g["cycles"]} for g in m["groups"]],
    }


def problems(m, max_module=900, max_function=120):
    """What ``--check`` refuses, one line each."""
    out = []
    out += [f"import cycle: {' <-> '.join(g['modules'])}" for g in m["groups"]]
    out += [f"import inside a function not in the lazy table: {i.importer}:{i.line} {i.function}() imports {i.target}"
            for i, e in m["inner"] if e is None]
    out += [f"stale lazy-table entry: {mod}: {p}" for mod, p in m["stale"]]
    out += [f"module over {max_module} lines: {k} ({n})" for k, n in m["sizes"].items() if n > max_module]
    out += [f"function over {max_function} lines: {q} ({n})" for n, q, _, _ in m["functions"] if n > max_function]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", nargs="?", default="src/rgbnwarp")
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--max-module", type=int, default=900)
    ap.add_argument("--max-function", type=int, default=120)
    ap.add_argument("--lazy", type=Path, default=None, help="the lazy table (default ROOT/_shared/lazy.py)")
    ap.add_argument("--check", action="store_true", help="exit 1 on any problem (listed on stderr)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    m = measure(Path(a.root).resolve(), a.lazy)
    if a.json:
        print(json.dumps(figures(m, a.max_module, a.max_function), indent=1))
    else:
        print(report(m, top=a.top, max_module=a.max_module, max_function=a.max_function))
    if a.check:
        bad = problems(m, a.max_module, a.max_function)
        for line in bad:
            print(line, file=sys.stderr)
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
