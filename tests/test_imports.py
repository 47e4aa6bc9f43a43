"""The import graph of the project's modules, read from their source (every import, at module level or inside a
function): imports never go upward through the layers, the live path never imports ``rl``, nothing imports the
application, and no two modules import each other (directly or round a longer loop)."""

import ast
import importlib
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("rtcore", "estimation", "shared_control", "safety", "rl", "live", "dualtrain")
# the core's binding and estimation at the bottom (neither imports the other), the application on top
LAYER = {"rtcore": 0, "estimation": 0, "shared_control": 1, "safety": 2, "rl": 3, "live": 3, "dualtrain": 4}


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(target: str, name: str | None) -> str:
    """The module an ``import target`` / ``from target import name`` reaches (a package's re-export: its
    defining module)."""
    if name is not None:
        try:
            pkg = importlib.import_module(target)
        except ImportError:
            return target
        obj = getattr(pkg, name, None)
        if obj is not None and type(obj).__name__ == "module":
            return obj.__name__
        defining = getattr(obj, "__module__", None)
        if isinstance(defining, str) and defining.split(".")[0] in PACKAGES:
            return defining
    return target


def graph() -> dict[str, set[str]]:
    """Each project module → the project modules it imports."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mod = _module_name(path)
            is_pkg = path.name == "__init__.py"
            edges = set()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    edges |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom):
                    base = mod.split(".")
                    if node.level:
                        base = base[: len(base) - node.level + int(is_pkg)]
                        target = ".".join(base + ([node.module] if node.module else []))
                    else:
                        target = node.module or ""
                    edges |= {_resolve(target, a.name) for a in node.names}
            out[mod] = {e for e in edges if e.split(".")[0] in PACKAGES and e != mod}
    return out


def test_imports_never_go_upward_and_the_live_path_never_imports_rl():
    g = graph()
    bad = [(m, t) for m, ts in g.items() for t in ts
           if LAYER[t.split(".")[0]] > LAYER[m.split(".")[0]]
           or (m.split(".")[0] == "live" and t.split(".")[0] == "rl")
           or (m.split(".")[0] == "rl" and t.split(".")[0] == "live")
           or (m.split(".")[0], t.split(".")[0]) in (("rtcore", "estimation"), ("estimation", "rtcore"))]
    assert len(g) > 60 and sum(map(len, g.values())) > 150  # the walk found the project
    assert bad == [], bad


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The import loops of a graph: its strongly connected components of more than one module (Tarjan)."""
    found, index, low, stack, on, counter = [], {}, {}, [], set(), [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_the_loop_finder_finds_every_planted_loop_and_nothing_else():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a", "e"}, "e": {"d"}, "f": {"a"}, "g": set()}
    assert sorted(cycles(g)) == [["a", "b", "c"], ["d", "e"]]  # f and g reach loops or nothing, and are on none
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_two_modules_import_each_other():
    g = graph()
    modules = {m for m in g if not (ROOT / m.replace(".", "/") / "__init__.py").exists()}  # packages re-export
    assert cycles({m: {t for t in g[m] if t in modules} for m in modules}) == []


def test_the_command_line_is_the_applications_alone():
    """No module below ``dualtrain/`` builds a parser or adds a command or a flag (a value type such as
    ``argtypes.length`` is not command-line code: the rig files' and the tests' checks share it)."""
    calls = {"ArgumentParser", "add_argument", "add_parser", "add_subparsers", "add_argument_group"}
    found, checked, in_application = [], 0, 0
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            checked += 1
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call):
                    f = node.func
                    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
                    if name in calls and pkg != "dualtrain":
                        found.append(f"{_module_name(path)}:{node.lineno} {name}")
                    in_application += name in calls and pkg == "dualtrain"
    assert checked > 60 and in_application > 120  # the walk sees the application's every flag...
    assert found == [], found  # ...and none elsewhere


def _is_constant(stmt: ast.stmt, kind) -> bool:
    return isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant) and (
        isinstance(stmt.value.value, str) if kind is str else stmt.value.value is kind)


def _stubs(tree: ast.AST) -> list[str]:
    """Methods of the classes in ``tree`` whose body (past a docstring) is only ``pass``, ``...`` or ``return``
    of one of its own parameters."""
    out = []
    for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):
        for fn in (n for n in cls.body if isinstance(n, ast.FunctionDef)):
            body = fn.body[1:] if fn.body and _is_constant(fn.body[0], str) else fn.body
            params = {a.arg for a in fn.args.args + fn.args.kwonlyargs}
            only = body[0] if len(body) == 1 else None
            stub = only is not None and (isinstance(only, ast.Pass) or _is_constant(only, ...) or (
                isinstance(only, ast.Return) and isinstance(only.value, ast.Name) and only.value.id in params))
            if stub and not fn.decorator_list:
                out.append(f"{cls.name}.{fn.name}")
    return out


def test_layers_implement_only_what_they_are_and_the_session_sniffs_no_attribute():
    """No safety layer carries a no-op method (a stub kept for a wide protocol), and the session finds what a
    layer does by the protocols it implements, never by ``getattr`` on it; the stub finder finds planted ones."""
    planted = ast.parse("class L:\n    def a(self):\n        pass\n    def b(self, x):\n        '''d'''\n"
                        "        return x\n    def c(self, x):\n        return x + 1\n")
    assert _stubs(planted) == ["L.a", "L.b"]
    found, classes = [], 0
    for path in sorted((ROOT / "safety").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        classes += sum(isinstance(n, ast.ClassDef) for n in ast.walk(tree))
        found += [f"{path.name}: {s}" for s in _stubs(tree)]
    assert classes >= 8 and found == [], found
    session = (ROOT / "shared_control" / "session.py").read_text(encoding="utf-8")
    assert not any(f"{f}(layer" in session for f in ("getattr", "hasattr")) and "isinstance(layer, Resets)" in session
