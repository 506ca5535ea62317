"""The documentation (docs/, the API reference in docs/api/): every public name has a docstring, every module is on a
page, every trajectory.csv column is described, and the Sphinx build has no warnings."""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import inspect
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: The modules the reference documents (an ``automodule::`` each in docs/**/*.rst), backends included.
MODULES = (
    "tfservo",
    "tfservo.core",
    "tfservo.laws",
    "tfservo.parts",
    "tfservo.runner",
    "tfservo.apps",
    "tfservo.apps.api",
    "tfservo.runner.build",
    "tfservo.runner.scenario",
    "tfservo.runner.simulation",
    "tfservo.runner.loop",
    "tfservo.runner.observers",
    "tfservo.apps.observers",
    "tfservo.apps.rundir",
    "tfservo.runner.trajectory",
    "tfservo.core.interfaces",
    "tfservo.core.version",
    "tfservo.core.types",
    "tfservo.core.inputs",
    "tfservo.parts.estimators",
    "tfservo.parts.calibration",
    "tfservo.parts.control",
    "tfservo.laws.transverse",
    "tfservo.parts.motion",
    "tfservo.parts.camera",
    "tfservo.laws.sensor",
    "tfservo.parts.vision",
    "tfservo.parts.faults",
    "tfservo.parts.lanes",
    "tfservo.laws.se2",
    "tfservo.runner.registry",
    "tfservo.runner.adapters",
    "tfservo.runner.metrics",
    "tfservo.runner.theory",
    "tfservo.apps.analyze",
    "tfservo.laws.kernels",
    "tfservo.runner.batch",
    "tfservo.apps.bench",
    "tfservo.apps.sweep",
    "tfservo.apps.sweep.spec",
    "tfservo.apps.sweep.plan",
    "tfservo.apps.sweep.table",
    "tfservo.apps.sweep.report",
    "tfservo.apps.sweep.execution",
    "tfservo.runner.bounds",
    "tfservo.laws.expr",
    "tfservo.runner.yamlio",
    "tfservo.apps.record",
    "tfservo.apps.record.blueprint",
    "tfservo.apps.record.camera_view",
    "tfservo.apps.record.common",
    "tfservo.apps.record.documents",
    "tfservo.apps.record.recorder",
    "tfservo.apps.record.scene",
    "tfservo.apps.record.timeseries",
    "tfservo.apps.style",
    "tfservo.apps.figures",
    "tfservo.apps.report",
    "tfservo.runner.runinfo",
    "tfservo.runner.runfiles",
    "tfservo.apps.suite",
    "tfservo.runner.outputs",
    "tfservo.core.text",
    "tfservo.runner.golden",
    "tfservo.apps.cli",
    "tfservo.parts.worlds",
    "tfservo.parts.worlds.kinematic",
    "tfservo.parts.worlds.mujoco_world",
    "tfservo.parts.worlds.physics",
    "tfservo.parts.worlds.gl",
)


def _own_doc(obj: object) -> str | None:
    """The docstring ``obj`` itself has: not one a dataclass or NamedTuple made up from its fields."""
    doc = obj.__dict__.get("__doc__") if isinstance(obj, type) else getattr(obj, "__doc__", None)
    if isinstance(obj, type) and doc and re.fullmatch(rf"{re.escape(obj.__name__)}\(.*\)", doc.strip(), re.S):
        return None  # generated: "Name(field: type, ...)"
    return doc.strip() if isinstance(doc, str) and doc.strip() else None


def _function_of(attr: object) -> object | None:
    """The function behind a class attribute (method, static/class method, property getter), or None for data."""
    if isinstance(attr, staticmethod | classmethod):
        return attr.__func__
    if isinstance(attr, property):
        return attr.fget
    if isinstance(attr, functools.cached_property):
        return attr.func
    return attr if inspect.isfunction(attr) else None


def _attribute_documented(module: ModuleType, name: str) -> bool:
    """Whether module-level data ``name`` has a ``#:`` comment (before or on its line) or a string after it, in
    the module that assigns it (followed through ``from .x import name`` re-exports)."""
    source = inspect.getsource(module)
    tree = ast.parse(source)
    lines = source.splitlines()
    for i, node in enumerate(tree.body):
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if (alias.asname or alias.name) == name and (
                    node.level > 0 or (node.module or "").startswith("tfservo")
                ):
                    package = module.__name__ if hasattr(module, "__path__") else module.__package__
                    base = importlib.import_module(("." * node.level) + (node.module or ""), package)
                    return _attribute_documented(base, alias.name)
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            after = tree.body[i + 1] if i + 1 < len(tree.body) else None
            if (
                isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                return True
            before = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
            return before.startswith("#:") or "#:" in lines[node.lineno - 1]
    return False


def _members(cls: type) -> Iterator[tuple[str, object | None]]:
    """Public methods and properties defined in ``cls`` itself, each with its function (None: not callable)."""
    for name, attr in vars(cls).items():
        if not name.startswith("_"):
            yield name, _function_of(attr)


def _inherited_doc(cls: type, name: str) -> bool:
    """Whether a tfservo base class documents ``name`` (autodoc shows a base's docstring on an override)."""
    for base in cls.__mro__[1:]:
        if base.__module__.startswith("tfservo") and name in vars(base):
            fn = _function_of(vars(base)[name])
            if fn is not None and _own_doc(fn):
                return True
    return False


def undocumented() -> list[str]:
    """Every public name of :data:`MODULES` without a docstring, as ``module.qualname``."""
    missing: set[str] = set()
    seen: set[int] = set()
    for modname in MODULES:
        module = importlib.import_module(modname)
        if not _own_doc(module):
            missing.add(f"{modname} (module docstring)")
        exported = set(getattr(module, "__all__", ()))
        for name in sorted(exported | {n for n in vars(module) if not n.startswith("_")}):
            obj = getattr(module, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                if name in exported and not inspect.ismodule(obj) and not _attribute_documented(module, name):
                    missing.add(f"{modname}.{name} (data: no #: comment)")
                continue
            if not getattr(obj, "__module__", "").startswith("tfservo"):
                continue  # imported from a dependency
            if name not in exported and obj.__module__ != modname:
                continue  # imported for the module's own use: checked where it is defined
            if id(obj) in seen:
                continue
            seen.add(id(obj))
            qualname = f"{obj.__module__}.{obj.__qualname__}"
            if not _own_doc(obj):
                missing.add(qualname)
            if inspect.isclass(obj):
                for member, fn in _members(obj):
                    if fn is None:
                        continue  # data: a field, a descriptor pydantic or dataclasses made
                    if not _own_doc(fn) and not _inherited_doc(obj, member):
                        missing.add(f"{qualname}.{member}")
    return sorted(missing)


def test_every_public_name_has_a_docstring() -> None:
    missing = undocumented()
    assert not missing, f"{len(missing)} public names without a docstring:\n  " + "\n  ".join(missing)


def test_the_reference_documents_every_module() -> None:
    """Every module of the package is on a page of the reference, and in :data:`MODULES` (checked above)."""
    package = ROOT / "tfservo"
    on_disk = {
        ".".join(("tfservo", *p.relative_to(package).with_suffix("").parts)).removesuffix(".__init__")
        for p in package.rglob("*.py")
        if p.name != "__main__.py"
    }
    pages = {m for rst in DOCS.rglob("*.rst") for m in re.findall(r"^\.\. automodule:: (\S+)", rst.read_text(), re.M)}
    assert on_disk == set(MODULES), f"MODULES differs from tfservo/: {sorted(on_disk ^ set(MODULES))}"
    assert pages == set(MODULES), f"docs/**/*.rst differs from MODULES: {sorted(pages ^ set(MODULES))}"


def test_formats_describe_every_trajectory_column() -> None:
    """docs/formats.rst names every column of trajectory.csv (tfservo.runner.trajectory.COLUMNS), and no other."""
    from tfservo.runner.trajectory import COLUMNS

    text = (DOCS / "formats.rst").read_text(encoding="utf-8")
    table = text.split("trajectory.csv columns", 1)[1].split("\nOwned outputs", 1)[0]
    listed = [c for row in re.findall(r"^   \* - (.+)$", table, re.M) for c in re.findall(r"``(\w+)``", row)]
    assert listed == list(COLUMNS), f"docs/formats.rst lists {listed}, trajectory.csv has {list(COLUMNS)}"


def test_no_reference_to_a_design_file_outside_the_repository() -> None:
    """The design is docs/design.rst: nothing in the package, the tests or the README names a design file in
    the shared notes outside the repository."""
    files = [
        ROOT / "README.md",
        *(ROOT / "tfservo").rglob("*.py"),
        *(ROOT / "tests").glob("*.py"),
        *DOCS.rglob("*.rst"),
        *(ROOT / "models").glob("*.xml"),
        *(f for f in (ROOT / "scripts").iterdir() if f.is_file()),
    ]
    needles = ("DESIGN" + ".md", "../" + "shared", "shared" + "/DESIGN")
    hits = [
        f"{f.relative_to(ROOT)}:{i}"
        for f in files
        for i, line in enumerate(f.read_text().splitlines(), 1)
        if any(n in line for n in needles)
    ]
    assert not hits, "references to a design file outside the repository:\n  " + "\n  ".join(hits)


@pytest.mark.skipif(
    importlib.util.find_spec("sphinx") is None,
    reason="sphinx is not installed (pip install -e '.[test]'): the API reference cannot be built",
)
def test_sphinx_build_has_no_warnings(tmp_path: Path) -> None:
    """The build of docs/ as in scripts/test, warnings as errors, into a temporary directory."""
    cmd = [
        sys.executable,
        "-m",
        "sphinx",
        "-W",
        "--keep-going",
        "-q",
        "-E",
        "-b",
        "html",
        str(DOCS),
        str(tmp_path / "html"),
    ]
    proc = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ), capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, f"sphinx -W failed (exit {proc.returncode}):\n{proc.stderr[-8000:]}"


def test_the_wheel_lists_every_subpackage() -> None:
    """pyproject.toml names the packages one by one (models/ is mapped to tfservo.models): a subpackage missing
    there is missing from the wheel, and an installed tfservo fails to import it."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "tfservo").rglob("__init__.py")}
    assert on_disk | {"tfservo.models"} == listed
