"""The house's walls: every import of the package points down the layers, and no modules import each other round.

Layers, bottom to top: ``core`` < ``laws`` < ``parts`` < ``runner`` < ``apps``. A module may import its own layer
or a lower one; ``tfservo/__init__.py`` (the public API) and ``tfservo/__main__.py`` sit above all. Every import
counts: at module level, inside functions, under ``if TYPE_CHECKING:``. The graph is read with :mod:`ast`, so
nothing is imported to check it. The registry's ``"module:attribute"`` strings (its built-in factories in
:mod:`tfservo.runner.adapters`) are looked up on use, not imported by a statement, and are not edges.

Counted this way, before issue 16's restructuring 20 modules formed one cycle (parts <-> builder <-> schema <->
simulation <-> apps), 3 another (the public API, the API, run.json's version), 2 a third (the sweep and its
report), and 19 imports pointed up.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tfservo"
LAYERS = ("core", "laws", "parts", "runner", "apps")
#: Above every layer: the public API and ``python -m tfservo``.
TOP = ("tfservo", "tfservo.__main__")


def module_name(path: Path) -> str:
    """``tfservo/parts/worlds/kinematic.py`` -> ``tfservo.parts.worlds.kinematic`` (a package is its ``__init__``)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of the package, by name."""
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imported(node: ast.Import | ast.ImportFrom, name: str, is_package: bool, known: set[str]) -> Iterator[str]:
    """The package's modules one import statement names (``from a import b``: ``a.b`` when it is a module)."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name == "tfservo" or alias.name.startswith("tfservo."):
                yield alias.name
        return
    if node.level:  # relative: resolve against the importing module's package
        base = name.split(".") if is_package else name.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target != "tfservo" and not target.startswith("tfservo."):
        return
    subs = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
    if subs:
        yield from subs
    if len(subs) < len(node.names):
        yield target


def graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (anywhere in its source), itself left out."""
    mods = modules()
    known = set(mods)
    edges: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        out: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target in _imported(node, name, path.name == "__init__.py", known):
                    while target not in known and "." in target:  # an attribute path: its module
                        target = target.rsplit(".", 1)[0]
                    if target in known and target != name:
                        out.add(target)
        edges[name] = out
    return edges


def layer(name: str) -> int:
    """The layer's rank (0 = core); the top-level modules rank above every layer."""
    if name in TOP:
        return len(LAYERS)
    return LAYERS.index(name.split(".")[1])


def upward_imports(edges: dict[str, set[str]]) -> list[str]:
    """``importer -> imported`` for every import of a higher layer."""
    return sorted(f"{a} -> {b}" for a, bs in edges.items() for b in bs if layer(b) > layer(a))


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def test_every_module_is_in_a_layer() -> None:
    for name in modules():
        assert name in TOP or (name.count(".") >= 1 and name.split(".")[1] in LAYERS), name


def test_no_upward_import() -> None:
    up = upward_imports(graph())
    assert not up, f"{len(up)} imports of a higher layer (core < laws < parts < runner < apps):\n" + "\n".join(up)


def test_no_import_cycle() -> None:
    found = cycles(graph())
    assert not found, f"{len(found)} import cycle(s):\n" + "\n".join(" <-> ".join(c) for c in found)


def test_imports_are_absolute() -> None:
    """``from tfservo.laws import kernels``, never ``from ..laws import kernels``: a line names its module's room
    (the public API, ``tfservo/__init__.py``, is the one exception)."""
    relative = []
    for name, path in modules().items():
        if name == "tfservo":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                relative.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not relative, "relative imports: " + ", ".join(relative)


def test_the_checker_sees_hidden_imports(tmp_path: Path) -> None:
    """A TYPE_CHECKING import and an in-function import are both edges (the checker is not blind to them)."""
    src = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from tfservo.runner.scenario import Scenario\n"
        "def f():\n    from tfservo.apps import cli\n    import tfservo.laws.se2\n"
    )
    tree = ast.parse(src)
    known = {"tfservo.runner.scenario", "tfservo.apps", "tfservo.apps.cli", "tfservo.laws.se2"}
    got = {
        t
        for node in ast.walk(tree)
        if isinstance(node, (ast.Import, ast.ImportFrom))
        for t in _imported(node, "tfservo.parts.x", False, known)
    }
    assert got == {"tfservo.runner.scenario", "tfservo.apps.cli", "tfservo.laws.se2"}
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(edges) == [["a", "b", "c"]]
