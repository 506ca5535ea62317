"""Sphinx configuration of the tfservo documentation: the guide, the design, the formats, the findings, the tests
and the API reference built from the docstrings (docs/api/). Sphinx and its builtin theme only.

Build (warnings are errors; ``scripts/test`` and ``tests/test_docs.py`` run the same)::

    python -m sphinx -W --keep-going -q -E -b html docs build/docs
"""

from __future__ import annotations

import ast
import importlib
import inspect
import os
import sys
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from pydantic import BaseModel
from sphinx.pycode import ModuleAnalyzer
from sphinx.util.docutils import SphinxDirective

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's package, installed or not

# The reference imports every module, and none of them needs GL for that (tfservo.parts.worlds.mujoco_world imports
# mujoco on first use only). Should an import reach mujoco anyway, it binds no GL backend: no probe subprocess, no
# context, no display. A MUJOCO_GL set by the user is kept.
os.environ.setdefault("MUJOCO_GL", "disable")

import tfservo  # noqa: E402

project = "tfservo"
author = "tfservo authors"
copyright = "tfservo authors"
release = version = tfservo.__version__

extensions = ["sphinx.ext.autodoc"]

root_doc = "index"
exclude_patterns = ["_build", "sweeps", "images"]
templates_path: list[str] = []
html_static_path: list[str] = []
html_theme = "alabaster"
html_title = f"tfservo {release}"

default_role = "py:obj"  # a `name` in single backticks is a cross-reference (code where unresolved), not emphasis
# Each object is documented once, on the page of the module that defines it: a module's ``__all__`` may re-export
# names from elsewhere (tfservo re-exports everything), so it does not choose the members.
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True  # defaults as written (``log=print``, ``candidates=DEFAULT_BACKENDS``)
autoclass_content = "class"
add_module_names = False
python_maximum_signature_line_length = 100  # longer signatures: one parameter per line


def _skip_member(app: Any, what: str, name: str, obj: Any, skip: bool, options: Any) -> bool | None:
    """Skip what is no tfservo API: pydantic's ``model_config``, and builtins that are the default values of
    dataclass fields (``log: Callable = print`` would document ``print``)."""
    if name == "model_config" or inspect.isbuiltin(obj):
        return True
    return None


def _public_bases(app: Any, name: str, obj: Any, options: Any, bases: list[Any]) -> None:
    """Show a private base class (``_Strict``, ``_Camera``) as the public classes it derives from."""
    i = 0
    while i < len(bases):
        base = bases[i]
        if isinstance(base, type) and base.__name__.startswith("_") and base.__module__.startswith("tfservo"):
            bases[i : i + 1] = [b for b in base.__bases__ if b not in bases]
        else:
            i += 1


def _class_signature(
    app: Any, what: str, name: str, obj: Any, options: Any, signature: str | None, return_annotation: str
) -> tuple[str, str] | None:
    """No signature for a Protocol (``(*args, **kwargs)`` says nothing: it is never instantiated); a pydantic
    model's without the annotations (``Annotated[float, FieldInfo(...)]`` is noise): the fields' defaults. Their
    types and units are on the fields, documented as attributes."""
    if what == "class" and getattr(obj, "_is_protocol", False):
        return "", return_annotation
    if what == "class" and isinstance(obj, type) and issubclass(obj, BaseModel):
        sig = inspect.signature(obj)
        params = [p.replace(annotation=inspect.Parameter.empty) for p in sig.parameters.values()]
        return str(sig.replace(parameters=params, return_annotation=inspect.Signature.empty)), return_annotation
    return None


def _reexports() -> dict[str, tuple[str, str]]:
    """``tfservo.__all__`` name -> (defining module, name there), read from the ``from .x import y`` lines of
    ``tfservo/__init__.py``."""
    tree = ast.parse((ROOT / "tfservo" / "__init__.py").read_text(encoding="utf-8"))
    found: dict[str, tuple[str, str]] = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            for alias in node.names:
                found[alias.asname or alias.name] = (f"tfservo.{node.module}", alias.name)
    return found


def _documented_name(target: str, module: str | None) -> str | None:
    """Where the tfservo class or function that ``target`` names (as written in a docstring of ``module``) is
    documented: its defining module and qualified name, then the rest of ``target`` (a method, an attribute).
    ``tfservo.Simulation`` (a re-export) gives ``tfservo.runner.simulation.Simulation``; ``Calibration`` written in
    tfservo.parts.estimators (which imports it) gives ``tfservo.parts.calibration.Calibration``. None when it names no such
    object."""
    for path in (target, f"{module}.{target}") if module else (target,):
        parts = path.split(".")
        for i in range(len(parts) - 1, 0, -1):  # the longest prefix that is a module
            try:
                owner = importlib.import_module(".".join(parts[:i]))
            except ImportError:
                continue
            obj = getattr(owner, parts[i], None)
            if (inspect.isclass(obj) or inspect.isfunction(obj)) and obj.__module__.startswith("tfservo"):
                return ".".join((obj.__module__, obj.__qualname__, *parts[i + 1 :]))
            break
    return None


def _resolve_elsewhere(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    """A Python cross-reference the domain did not resolve: retry with the name the object is documented under
    (:func:`_documented_name`). Still unresolved, it stays plain code (no warning: the build is not nitpicky)."""
    if node.get("refdomain") != "py":
        return None
    target = _documented_name(node["reftarget"], node.get("py:module"))
    if target is None or target == node["reftarget"]:
        return None
    domain = env.get_domain("py")
    return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], target, node, contnode)


def _first_paragraph(obj: object) -> str:
    """The first paragraph of ``obj``'s docstring on one line (reST inline markup stays balanced)."""
    doc = inspect.getdoc(obj) or ""
    return " ".join(doc.split("\n\n", 1)[0].split())


def _attribute_doc(module: str, name: str) -> str:
    """The ``#:`` comment (or the string after it) documenting module-level ``name``, on one line."""
    docs = ModuleAnalyzer.for_module(module).find_attr_docs()
    return " ".join(" ".join(docs.get(("", name), [])).split())


class ReexportsDirective(SphinxDirective):
    """``.. tfservo-reexports::``: a list of every name in ``tfservo.__all__``, each a cross-reference to where
    its module's page documents it, with the first paragraph of its docstring (each object is documented once, there).
    A name that is not imported by a ``from .module import name`` line is reported (an error with ``-W``)."""

    def run(self) -> list[nodes.Node]:
        where = _reexports()
        bullets = nodes.bullet_list()
        context = self.env.ref_context
        saved = dict(context)
        for name in tfservo.__all__:
            if name not in where:
                self.state.document.reporter.warning(
                    f"tfservo.__all__: {name!r} is not imported from a module in tfservo/__init__.py", line=self.lineno
                )
                continue
            module, attr = where[name]
            obj = getattr(importlib.import_module(module), attr)
            role = "class" if inspect.isclass(obj) else "func" if inspect.isfunction(obj) else "data"
            summary = _first_paragraph(obj) if role != "data" else _attribute_doc(module, attr)
            text = f":py:{role}:`tfservo.{name} <{module}.{attr}>`" + (f" -- {summary}" if summary else "")
            # The summary's references are relative to where it was written: its module (and class).
            context["py:module"] = module
            context.pop("py:class", None)
            if role == "class":
                context["py:class"] = attr
            item = nodes.list_item()
            try:
                self.state.nested_parse(StringList([text], source="tfservo.__all__"), self.content_offset, item)
            finally:
                context.clear()
                context.update(saved)
            bullets += item
        return [bullets]


def _read_every_page(app: Any, env: Any, added: set[str], changed: set[str], removed: set[str]) -> list[str]:
    """Re-read every page on every build: a page is otherwise re-read only when it, or a module it documents,
    changed, so a second build into the same directory would not repeat the first one's warnings and ``-W`` would
    pass. The whole reference takes a few seconds."""
    return sorted(env.found_docs)


def setup(app: Any) -> dict[str, Any]:
    app.add_directive("tfservo-reexports", ReexportsDirective)
    app.connect("autodoc-skip-member", _skip_member)
    app.connect("autodoc-process-bases", _public_bases)
    app.connect("autodoc-process-signature", _class_signature)
    app.connect("missing-reference", _resolve_elsewhere)
    app.connect("env-get-outdated", _read_every_page)
    return {"parallel_read_safe": True}
