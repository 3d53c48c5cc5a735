"""Move the imports made inside functions to the top of their module where no start-up needs
them deferred, and write the lazy table (src/rgbnwarp/_shared/lazy.py) for the rest, each with
its measured reason.

    python tools/hoist_imports.py [TREE] [--dry-run] [--cache FILE] [--only P,...] [--skip P,...]

An import inside a function of module M stays there when
  - it is inside a try/except (a fallback), or its name means something else at M's top; or
  - moving it up would make one of the start-ups (``rgbnwarp --version``, ``--help``, every
    command's ``--help``, ``rgbnwarp sketch check FILE``, ``import rgbnwarp``) load a module it
    does not load now: a third-party package or a submodule of one, a standard-library module
    or a module of the package. What each start-up loads is measured in a fresh interpreter
    (PYTHONPATH=TREE/src); what a moved import adds is followed through the package's top-level
    imports (as they are after the moves decided so far) and the measured closures of the
    third-party imports.
Everything else moves to the top (merged per module, standard library, third party, the
package). No cycle can appear: benchmarks/structure.py counts imports inside functions as edges
too, and moving one adds no edge. A name bound early stops a test's monkeypatch of the source
module from reaching it: patch where the name is used.
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

STDLIB = frozenset(sys.stdlib_module_names)
PKG = "rgbnwarp"


def discover(src: Path):
    mods = {}
    for p in sorted((src / PKG).rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        parts = list(p.relative_to(src).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        mods[".".join(parts)] = (p, is_pkg)
    return mods


def resolve(modname, is_pkg, node):
    """Absolute module of an ImportFrom's ``from`` part."""
    if node.level == 0:
        return node.module
    base = modname.split(".") if is_pkg else modname.split(".")[:-1]
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def top_imports(modname, path, is_pkg, mods):
    """(internal modules, external modules) that ``modname`` imports outside functions."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    internal, external = set(), set()

    def visit(node):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(ch, ast.Import):
                for a in ch.names:
                    (internal if a.name.startswith(PKG) else external).add(a.name)
            elif isinstance(ch, ast.ImportFrom):
                if ch.module == "__future__":
                    continue
                base = resolve(modname, is_pkg, ch)
                if base.startswith(PKG):
                    internal.add(base)
                    internal.update(f"{base}.{a.name}" for a in ch.names if f"{base}.{a.name}" in mods)
                else:
                    external.add(base)
            visit(ch)

    visit(tree)
    return internal, external


def with_parents(names, mods):
    out = set()
    for n in names:
        parts = n.split(".")
        for k in range(1, len(parts) + 1):
            q = ".".join(parts[:k])
            if q in mods:
                out.add(q)
    return out


class Graph:
    """The package's top-level imports, as hoists add to them, and what a set of modules loads."""

    def __init__(self, mods, clos):
        self.mods, self.clos = mods, clos
        self.internal, self.external = {}, {}
        for m, (p, is_pkg) in mods.items():
            i, e = top_imports(m, p, is_pkg, mods)
            self.internal[m] = with_parents(i, mods) - {m}
            self.external[m] = set(e)
        self._ext3 = {}

    def ext_third(self, name):
        if name not in self._ext3:
            if name.split(".")[0] in STDLIB:
                self._ext3[name] = set()
            else:
                c = self.clos.get(name)
                self._ext3[name] = third_party(c) if c is not None else {name.split(".")[0]}
        return self._ext3[name]

    def externals(self):
        return {e for es in self.external.values() for e in es}

    def third_party_of(self, start, extra=None):
        """Third-party packages loaded when the modules ``start`` are (``extra``: {module:
        (internal, external)} edges added)."""
        seen, todo, out = set(), list(start), set()
        while todo:
            m = todo.pop()
            if m in seen or m not in self.mods:
                continue
            seen.add(m)
            ins, exs = self.internal[m], self.external[m]
            if extra and m in extra:
                ins, exs = ins | extra[m][0], exs | extra[m][1]
            todo.extend(ins)
            for e in exs:
                out |= self.ext_third(e)
        return out, seen

    def add(self, m, internal, external):
        self.internal[m] |= with_parents(internal, self.mods) - {m}
        self.external[m] |= set(external)


class Inner:
    def __init__(self, mod, node, func, in_try_import, targets, bindings):
        self.mod, self.node, self.func = mod, node, func
        self.in_try_import = in_try_import
        self.targets = targets      # absolute modules the statement loads
        self.bindings = bindings    # [(name bound, what it is: "mod:X" or "attr:X.y")]


def inner_imports(modname, path, is_pkg, mods):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []

    def visit(node, func, try_import):
        for child in ast.iter_child_nodes(node):
            f = func
            t = try_import
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                f = child
            if isinstance(child, ast.Try):
                names = []
                for h in child.handlers:
                    if h.type is None:
                        names.append("*")
                    else:
                        names += [ast.unparse(h.type)]
                if any("ImportError" in n or "ModuleNotFoundError" in n or n == "*" or "Exception" in n
                       for n in names):
                    # only the try body is guarded
                    for b in child.body:
                        visit_stmt(b, f, True)
                    for part in child.handlers + child.orelse + child.finalbody:
                        visit_stmt(part, f, t)
                    continue
            visit_stmt(child, f, t)

    def visit_stmt(child, f, t):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            visit(child, child, t)
            return
        if isinstance(child, (ast.Import, ast.ImportFrom)) and f is not None:
            targets, bindings = [], []
            if isinstance(child, ast.Import):
                for a in child.names:
                    targets.append(a.name)
                    if a.asname:
                        bindings.append((a.asname, "mod:" + a.name))
                    else:
                        bindings.append((a.name.split(".")[0], "mod:" + a.name.split(".")[0]))
            else:
                base = resolve(modname, is_pkg, child)
                for a in child.names:
                    sub = f"{base}.{a.name}"
                    if sub in mods or (not base.startswith(PKG) and a.name[:1].islower() and _is_module(sub)):
                        targets.append(sub)
                        bindings.append((a.asname or a.name, "mod:" + sub))
                    else:
                        targets.append(base)
                        bindings.append((a.asname or a.name, f"attr:{base}.{a.name}"))
            out.append(Inner(modname, child, f, t, targets, bindings))
            return
        visit(child, f, t)

    visit(tree, None, False)
    return tree, out


_MODULE_CACHE = {}


def _is_module(name):
    if name not in _MODULE_CACHE:
        import importlib.util
        try:
            _MODULE_CACHE[name] = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError, AttributeError):
            _MODULE_CACHE[name] = False
    return _MODULE_CACHE[name]


DUMP = "import sys, json, importlib; importlib.import_module(sys.argv[1]); print(json.dumps(sorted(sys.modules)))"


def closure(src, target, env):
    r = subprocess.run([sys.executable, "-c", DUMP, target], capture_output=True, text=True,
                       env=env, cwd=src.parent)
    if r.returncode:
        return None
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


STARTUP = """
import sys, json, atexit, io, contextlib
atexit.register(lambda: sys.__stdout__.write("\\nMODS" + json.dumps(sorted(sys.modules)) + "\\n"))
sys.argv = ["rgbnwarp"] + sys.argv[1:]
from rgbnwarp.apps.cli import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        main(sys.argv[1:])
    except SystemExit:
        pass
"""


def startup_set(src, env):
    """{entry: modules it loads} for the entry points whose start-up time counts: the command
    line's --version and --help (each command's too), `sketch check` (the curve checks, which
    load no Numba) and `import rgbnwarp`."""
    import re
    import tempfile
    cmds = [["--version"], ["--help"]]
    help_text = subprocess.run([sys.executable, "-m", PKG, "--help"], capture_output=True, text=True,
                               env=env).stdout
    for c in re.findall(r"^    ([a-z][a-z-]+)\s{2,}", help_text, flags=re.M):
        cmds.append([c, "--help"])
    tmp = Path(tempfile.mkdtemp()) / "sketch.json"
    subprocess.run([sys.executable, "-c", "import sys; from rgbnwarp.apps.demo import demo_sketch; "
                    "from rgbnwarp import sketch; sketch.save(demo_sketch(), sys.argv[1])", str(tmp)],
                   check=True, env=env)
    cmds.append(["sketch", "check", str(tmp)])
    out = {}
    for c in cmds:
        r = subprocess.run([sys.executable, "-c", STARTUP, *c], capture_output=True, text=True, env=env)
        line = [ln for ln in r.stdout.splitlines() if ln.startswith("MODS")]
        if not line:
            raise SystemExit(f"start-up set: {c} printed no module list: {r.stderr[-500:]}")
        name = "rgbnwarp " + " ".join(c if c[:2] != ["sketch", "check"] else ["sketch", "check", "FILE"])
        out[name] = set(json.loads(line[-1][4:]))
    out["import rgbnwarp"] = closure(src, PKG, env)
    return out, cmds


HEAVY = ("numba", "scipy", "cv2", "numpy", "fastapi", "uvicorn", "distributed", "dask", "svgelements",
         "imageio", "PIL", "tqdm", "playwright", "OpenEXR", "llvmlite")


def heavy(packages):
    """The packages worth naming (what the rest come with)."""
    named = [p for p in HEAVY if p in packages]
    return named or sorted(packages)


def third_party(names):
    return {n.split(".")[0] for n in names
            if n.split(".")[0] not in STDLIB and not n.startswith(PKG) and not n.startswith("_")}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("tree", type=Path, nargs="?", default=Path("."), help="the repository (default: here)")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", type=Path, help="closures measured before (JSON), reused and updated")
    ap.add_argument("--only", default="", help="comma-separated module prefixes to rewrite (default all)")
    ap.add_argument("--skip", default="", help="comma-separated module prefixes (or module names) left alone")
    args = ap.parse_args(argv)
    src = (args.tree / "src").resolve()
    env = dict(os.environ, PYTHONPATH=str(src), RGBNWARP_COMPILE_NOTES="0")
    sys.path.insert(0, str(src))
    mods = discover(src)
    found = {}
    trees = {}
    for m, (p, is_pkg) in mods.items():
        trees[m], found[m] = inner_imports(m, p, is_pkg, mods)
    targets = sorted({t for lst in found.values() for i in lst for t in i.targets} | set(mods))
    cache = {}
    if args.cache and args.cache.exists():
        cache = {k: (set(v) if v is not None else None) for k, v in json.loads(args.cache.read_text()).items()}
    todo = [t for t in targets if t not in cache]
    with ThreadPoolExecutor(args.jobs) as ex:
        cache.update(zip(todo, ex.map(lambda t: closure(src, t, env), todo)))
    if args.cache:
        args.cache.write_text(json.dumps({k: (sorted(v) if v is not None else None) for k, v in cache.items()}))
    clos = cache
    startup, cmds = startup_set(src, env)
    print(f"start-up entries: {len(startup)}", file=sys.stderr)

    graph = Graph(mods, clos)
    todo = sorted(e for e in graph.externals() if e not in clos and e.split(".")[0] not in STDLIB)
    with ThreadPoolExecutor(args.jobs) as ex:
        clos.update(zip(todo, ex.map(lambda t: closure(src, t, env), todo)))
    if args.cache:
        args.cache.write_text(json.dumps({k: (sorted(v) if v is not None else None) for k, v in clos.items()}))
    # what each entry point loads now (measured), and the third-party packages among it
    entry_mods = {e: {n for n in loaded if n in mods} for e, loaded in startup.items()}
    entry_third = {e: third_party(loaded) for e, loaded in startup.items()}
    decisions = []  # (inner, hoist?, why)
    for m, lst in found.items():
        tree = trees[m]
        top_bound = {}
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                top_bound.setdefault(node.name, set()).add("def")
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                for t in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                    for n in ast.walk(t):
                        if isinstance(n, ast.Name):
                            top_bound.setdefault(n.id, set()).add("assign")
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                if isinstance(node, ast.ImportFrom) and node.module == "__future__":
                    continue
                _, binds = _bindings(m, mods[m][1], node, mods)
                for n, what in binds:
                    top_bound.setdefault(n, set()).add(what)
        inner_bound = {}
        for i in lst:
            for n, what in i.bindings:
                inner_bound.setdefault(n, set()).add(what)
        for i in lst:
            why = None
            if i.in_try_import:
                why = "guarded by try/except (a fallback when it fails)"
            missing = [t for t in i.targets if clos.get(t) is None]
            if why is None and missing:
                why = f"{missing[0]} does not import on its own here"
            if why is None:
                for n, what in i.bindings:
                    if top_bound.get(n, set()) - {what}:
                        why = f"the name {n} means something else at the top of {m}"
                        break
                    if len(inner_bound[n]) > 1:
                        why = f"the name {n} means different things in different functions of {m}"
                        break
            if why is None:
                ins = {t for t in i.targets if t.startswith(PKG)}
                exs = {t for t in i.targets if not t.startswith(PKG)}
                extra = {m: (with_parents(ins, mods), exs)}
                for e in startup:
                    _, reach = graph.third_party_of(entry_mods[e])
                    if m not in reach:
                        continue
                    now, reach2 = graph.third_party_of(entry_mods[e], extra)
                    more = now - entry_third[e]
                    if more:
                        why = f"`{e}` loads {m}, and not {', '.join(heavy(more))}"
                        break
                    # nor more of the package, of the standard library or of a third-party
                    # package already loaded (scipy.optimize beside scipy: start-up is ~0.1 s)
                    more = sorted(reach2 - entry_mods[e] - reach)
                    more += sorted({x for x in exs if x.split(".")[0] in STDLIB} - startup[e])
                    more += sorted(set().union(*(graph.clos.get(x) or set() for x in exs
                                                 if x.split(".")[0] not in STDLIB)) - startup[e]
                                   - {x for x in startup[e]})
                    if more:
                        why = f"`{e}` loads {m}, and not {', '.join(more[:3])}" + (" ..." if len(more) > 3 else "")
                        break
            if why is None:
                graph.add(m, ins, exs)
            decisions.append((i, why is None, why))
    hoisted = [d for d in decisions if d[1]]
    kept = [d for d in decisions if not d[1]]
    print(f"inner imports: {len(decisions)}; hoisted {len(hoisted)}, kept {len(kept)}", file=sys.stderr)
    if args.dry_run:
        for i, h, why in kept:
            print(f"KEEP {i.mod}:{i.node.lineno} {ast.unparse(i.node)}  -- {why}")
        return
    only = [p for p in args.only.split(",") if p]
    skip = [p for p in args.skip.split(",") if p]

    def chosen(m):
        match = lambda p: m == p or m.startswith(p + ".")  # noqa: E731
        return (not only or any(match(p) for p in only)) and not any(match(p) for p in skip)

    by_mod = {}
    for i, h, why in hoisted:
        if chosen(i.mod):
            by_mod.setdefault(i.mod, []).append(i)
    kept = [d for d in kept if chosen(d[0].mod)]
    for m, lst in by_mod.items():
        rewrite(mods[m][0], trees[m], lst)
    write_table(src / PKG / "_shared" / "lazy.py", kept, mods)


def _bindings(modname, is_pkg, node, mods):
    if isinstance(node, ast.Import):
        return None, [(a.asname or a.name.split(".")[0], "mod:" + (a.name if a.asname else a.name.split(".")[0]))
                      for a in node.names]
    base = resolve(modname, is_pkg, node)
    out = []
    for a in node.names:
        sub = f"{base}.{a.name}"
        if sub in mods or (not base.startswith(PKG) and a.name[:1].islower() and _is_module(sub)):
            out.append((a.asname or a.name, "mod:" + sub))
        else:
            out.append((a.asname or a.name, f"attr:{base}.{a.name}"))
    return base, out


def rewrite(path: Path, tree, inners):
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    new_top = []
    remove = set()
    pass_at = {}
    top_names = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            top_names |= {("import", a.name, None, a.asname) for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            top_names |= {("from", node.module or "", node.level, (a.name, a.asname)) for a in node.names}
    for i in inners:
        node = i.node
        first, last = node.lineno, node.end_lineno
        seg_start = lines[first - 1][: node.col_offset]
        if seg_start.strip():
            continue
        tail = lines[last - 1][node.end_col_offset:]
        if tail.strip() and not tail.strip().startswith("#"):
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                key = ("import", a.name, None, a.asname)
                if key not in top_names and key not in new_top:
                    new_top.append(key)
        else:
            for a in node.names:
                key = ("from", node.module or "", node.level, (a.name, a.asname))
                if key not in top_names and key not in new_top:
                    new_top.append(key)
        remove.update(range(first, last + 1))
        # the blank line that set the import apart goes with it, where nothing is left to set apart
        before = first - 1
        while before in remove:
            before -= 1
        prev = lines[before - 1].rstrip() if before >= 1 else ""
        nxt = lines[last].strip() if last < len(lines) else "x"
        if nxt == "" and (prev.strip() == "" or prev.endswith(":") or prev.endswith('"""') or prev.endswith("'''")):
            remove.add(last + 1)
    # a block left empty gets a pass
    for node in ast.walk(tree):
        for field in ("body", "orelse", "finalbody"):
            body = getattr(node, field, None)
            if not isinstance(body, list) or not body or not isinstance(body[0], ast.stmt):
                continue
            if all(set(range(b.lineno, b.end_lineno + 1)) <= remove for b in body):
                b = body[0]
                pass_at[b.lineno] = " " * b.col_offset + "pass\n"
    out = []
    for k, line in enumerate(lines, start=1):
        if k in pass_at:
            out.append(pass_at[k])
        if k in remove:
            continue
        out.append(line)
    # where the top imports end
    body = tree.body
    insert_after = 0
    k = 0
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        insert_after = body[0].end_lineno
        k = 1
    while k < len(body) and isinstance(body[k], (ast.Import, ast.ImportFrom)):
        insert_after = body[k].end_lineno
        k += 1
    # count kept lines up to insert_after (removed lines are inside functions, after the header)
    kept_before = sum(1 for n in range(1, insert_after + 1) if n not in remove) + \
        sum(1 for n in pass_at if n <= insert_after)
    block = "".join(line + "\n" for line in _format(new_top))
    if insert_after == 0 or (k > 0 and not any(isinstance(b, (ast.Import, ast.ImportFrom)) for b in body[:k])):
        block = "\n" + block
    out.insert(kept_before, block)
    path.write_text("".join(out), encoding="utf-8")


def _group(module, level):
    if level:
        return 2
    top = module.split(".")[0]
    return 0 if top in STDLIB else (2 if top == PKG else 1)


def _format(keys):
    """Import lines for the hoisted bindings: ``import`` lines, then ``from`` lines merged per
    module; standard library, third party, the package (absolute, then relative)."""
    plain = sorted({(k[1], k[3]) for k in keys if k[0] == "import"})
    froms = {}
    for k in keys:
        if k[0] == "from":
            froms.setdefault((k[2], k[1]), []).append(k[3])
    rows = []
    for name, asname in plain:
        rows.append((_group(name, 0), 0, name, f"import {name}" + (f" as {asname}" if asname else "")))
    for (level, module), names in froms.items():
        names = sorted(set(names), key=lambda n: (n[0].lower(), n[1] or ""))
        parts = [n + (f" as {a}" if a else "") for n, a in names]
        head = f"from {'.' * level}{module} import "
        line = head + ", ".join(parts)
        if len(line) > 100:
            line = head + "(" + ",\n    ".join(parts) + ")"
            line = head + "(\n    " + ",\n    ".join(parts) + ",\n)"
        rows.append((_group(module, level), 1, f"{level}{module}", line))
    return [r[3] for r in sorted(rows)]


COMPUTED = {
    "rgbnwarp": "the package's lazy face: its submodules and names load on first use "
                "(`import rgbnwarp` loads no numerics)",
    "rgbnwarp._shared.compiling": "a kernel's module, loaded by name from the recorded compile plan",
    "rgbnwarp._shared.pictures": "the picture registry loads rgbnwarp.display by name (PLUGIN), which "
                                 "imports the data types that ask it for pictures",
}


def table_key(i, mods):
    """The imported module as benchmarks/structure.py names it."""
    node = i.node
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = resolve(i.mod, mods[i.mod][1], node)
    if not base.startswith(PKG):
        return [base]
    subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
    rest = [a.name for a in node.names if f"{base}.{a.name}" not in mods]
    return subs + ([base] if rest or not subs else [])


def computed_imports(mods):
    out = []
    for m, (p, _) in mods.items():
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for c in ast.walk(fn):
                if isinstance(c, ast.Call):
                    f = c.func
                    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
                    arg = c.args[0] if c.args else None
                    if name == "import_module" and not (isinstance(arg, ast.Constant) and isinstance(arg.value, str)):
                        out.append(m)
    return sorted(set(out))


def write_table(path: Path, kept, mods):
    table = {}
    for i, _, why in kept:
        for t in table_key(i, mods):
            reasons = table.setdefault(i.mod, {}).setdefault(t, [])
            if why not in reasons:
                reasons.append(why)
    # one entry per prefix (benchmarks/structure.py matches the first prefix)
    for m, d in table.items():
        for t in sorted(d, key=len, reverse=True):
            parent = next((q for q in d if q != t and t.startswith(q + ".")), None)
            if parent is not None:
                for r in d.pop(t):
                    if r not in d[parent]:
                        d[parent].append(r)
    for m in computed_imports(mods):
        table.setdefault(m, {})["<computed>"] = [COMPUTED.get(m, "a module loaded by name")]
    table = {m: {t: "; ".join(r) for t, r in d.items()} for m, d in table.items()}
    lines = ['"""The lazy table: every import made inside a function of the package, and why it is deferred.',
             "",
             "``DEFERRED[importer][imported]`` is the reason. Every other import sits at the top of its",
             "module: an import stays inside a function only where it is a fallback (try/except) or",
             "where moving it up would make a start-up load a third-party package it does not load now",
             "(``rgbnwarp --version``, each command's ``--help``, ``rgbnwarp sketch check``, ``import",
             "rgbnwarp``; measured in fresh interpreters by tools/hoist_imports.py, which moves the",
             "others and writes this table). ``<computed>`` is an ``importlib`` load by",
             "name. ``benchmarks/structure.py --check`` (and tests/test_structure.py) fail on an inner",
             "import this table does not list, and on an entry no import matches.",
             '"""',
             "",
             "DEFERRED = {"]
    for imp in sorted(table):
        lines.append(f"    {imp!r}: {{")
        for t in sorted(table[imp]):
            lines.append(f"        {t!r}: {table[imp][t]!r},")
        lines.append("    },")
    lines.append("}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
