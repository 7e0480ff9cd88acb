"""Package layout: no import cycle between the package's modules (imports inside functions
included) and no private name (leading underscore) imported from another module."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxdeblur"

ALLOWED_CYCLES: set[frozenset[str]] = set()
ALLOWED_PRIVATE: set[tuple[str, str]] = set()


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: pathlib.Path, known: set[str]):
    """`(imported module, imported name or None)` for every import statement of a module,
    at any depth (function bodies included); only modules of the package."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    yield alias.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target not in known:
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in known:
                    yield sub, None
                else:
                    yield target, alias.name


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    graph = {m: set() for m in mods}
    for name, path in mods.items():
        for target, _ in _imports(name, path, known):
            # A package's own `__init__` runs first anyway: importing a submodule from it, or
            # the package from a submodule's parent chain, is not a cycle.
            if target != name and not name.startswith(target + ".") and target != "jaxdeblur":
                graph[name].add(target)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert find_cycles(graph) == [frozenset({"a", "b", "c"})]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    cycles = [c for c in find_cycles(_graph()) if c not in ALLOWED_CYCLES]
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"


def test_no_private_import_across_modules():
    mods = _modules()
    known = set(mods)
    bad = []
    for name, path in mods.items():
        for target, imported in _imports(name, path, known):
            if imported is None or not imported.startswith("_") or imported.startswith("__"):
                continue
            if target != name and (name, target) not in ALLOWED_PRIVATE:
                bad.append(f"{name}: from {target} import {imported}")
    assert not bad, "\n".join(bad)


def _dotted(node) -> str | None:
    """`a.b.c` of a chain of attribute accesses on a name, else None."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return ".".join([node.id, *reversed(parts)])


def _private_uses(tree: ast.AST, known: set[str]) -> list[str]:
    """Private names of the package's modules that a test imports (`from m import _x`) or reads
    as an attribute of a module it imported (`m._x`, `jaxdeblur.m._x`); private modules
    themselves (`from jaxdeblur import _batch`) are allowed, their private names are not."""
    bad = []
    alias: dict[str, str] = {}  # local name -> package module
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known:
                    alias[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module in known:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                if sub in known:
                    alias[a.asname or a.name] = sub
                elif a.name.startswith("_") and not a.name.startswith("__"):
                    bad.append(f"from {node.module} import {a.name}")
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not node.attr.startswith("_") or node.attr.startswith("__"):
            continue
        dotted = _dotted(node.value)
        if dotted is None:
            continue
        head, _, rest = dotted.partition(".")
        if head not in alias:
            continue
        module = alias[head] + (f".{rest}" if rest else "")
        if module in known and f"{module}.{node.attr}" not in known:
            bad.append(f"line {node.lineno}: {dotted}.{node.attr}")
    return bad


def test_private_use_finder():
    known = {"jaxdeblur", "jaxdeblur._batch", "jaxdeblur._deconv", "jaxdeblur._deconv._fft"}
    code = (
        "import jaxdeblur\nfrom jaxdeblur import _batch as b, _deconv\n"
        "from jaxdeblur._batch import _x, y\n"
        "b._solve(); b.solve(); jaxdeblur._batch._z; _deconv._fft.ok; obj._private\n"
    )
    assert sorted(_private_uses(ast.parse(code), known)) == [
        "from jaxdeblur._batch import _x", "line 4: b._solve", "line 4: jaxdeblur._batch._z",
    ]


@pytest.mark.parametrize("test_file", sorted((ROOT / "tests").glob("test_*.py")), ids=lambda p: p.name)
def test_tests_use_no_private_name(test_file):
    bad = _private_uses(ast.parse(test_file.read_text()), set(_modules()))
    assert not bad, "\n".join(bad)
