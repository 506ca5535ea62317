"""One registry of the components a scenario names by ``kind:`` (Gymnasium's register/make, for our parts).

Categories and the scenario keys that name them:

============  ===================================  ==========================================
category      scenario key                          built-in kinds
============  ===================================  ==========================================
world         ``backend``                           kinematic, mujoco
camera        ``camera.sensor``                     projection, rendered
estimator     ``estimator.kind``                    model_free, model_based, true
controller    ``controller.kind``                   tf
motion        ``target.motion.kind``                segments, expression, csv
============  ===================================  ==========================================

A factory is any callable ``factory(ctx: tfservo.BuildContext, **params) -> component``; ``params`` are the
section's ``params:`` mapping in the scenario (empty for the built-ins, which read their typed sections from
``ctx.scenario``). A class whose ``__init__(self, ctx, **params)`` fits is a factory too. Register one with a
decorator::

    @tfservo.register("estimator", "my_estimator")
    class MyEstimator: ...

or, from an installed package, with an entry point in the group ``tfservo.<category>`` (e.g.
``[project.entry-points."tfservo.estimator"] my_estimator = "mypkg.module:MyEstimator"``), loaded on first use.
Built-ins are registered by import path (their factories are :mod:`tfservo.runner.adapters`'), so looking a name
up never imports MuJoCo.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, TypeVar, overload

CATEGORIES = ("world", "camera", "estimator", "controller", "motion")

Factory = Callable[..., Any]
F = TypeVar("F", bound=Factory)

_BUILTINS: dict[str, dict[str, str]] = {
    "world": {
        "kinematic": "tfservo.runner.adapters:make_kinematic",
        "mujoco": "tfservo.runner.adapters:make_mujoco",
    },
    "camera": {
        "projection": "tfservo.runner.adapters:make_projection",
        "rendered": "tfservo.runner.adapters:make_rendered",
    },
    "estimator": {
        "model_free": "tfservo.runner.adapters:make_model_free",
        "model_based": "tfservo.runner.adapters:make_model_based",
        "true": "tfservo.runner.adapters:make_true",
    },
    "controller": {"tf": "tfservo.runner.adapters:make_tf"},
    "motion": {
        "segments": "tfservo.runner.adapters:make_segments",
        "expression": "tfservo.runner.adapters:make_expression",
        "csv": "tfservo.runner.adapters:make_csv",
    },
}


class UnknownKind(KeyError):
    """A ``kind:`` that no registered component has; the message lists the known ones."""

    def __str__(self) -> str:
        return str(self.args[0])


class Registry:
    """Name -> factory, per category. Entries are callables or ``"module:attribute"`` paths (imported on use)."""

    def __init__(self, builtins: dict[str, dict[str, str]] | None = None) -> None:
        self._entries: dict[str, dict[str, Factory | str]] = {c: {} for c in CATEGORIES}
        for category, names in (builtins or {}).items():
            self._entries[category].update(names)
        self._entry_points_loaded: set[str] = set()

    def _category(self, category: str) -> dict[str, Factory | str]:
        if category not in self._entries:
            raise ValueError(f"unknown component category {category!r} (known: {', '.join(CATEGORIES)})")
        if category not in self._entry_points_loaded:
            self._entry_points_loaded.add(category)
            from importlib.metadata import entry_points  # only when a category is first used (import time)

            for ep in entry_points(group=f"tfservo.{category}"):
                self._entries[category].setdefault(ep.name, ep.value)
        return self._entries[category]

    @overload
    def register(
        self, category: str, name: str, factory: None = None, *, replace: bool = False
    ) -> Callable[[F], F]: ...
    @overload
    def register(self, category: str, name: str, factory: F, *, replace: bool = False) -> F: ...

    def register(
        self, category: str, name: str, factory: F | None = None, *, replace: bool = False
    ) -> F | Callable[[F], F]:
        """Register ``factory`` as ``name`` in ``category``; without ``factory``, a decorator.

        A name already taken is an error unless ``replace`` (a user may shadow a built-in on purpose).
        """
        entries = self._category(category)
        if not name or not name.replace("_", "").isalnum() or not name.islower():
            raise ValueError(f"component name {name!r}: use lower-case letters, digits and '_'")

        def add(f: F) -> F:
            if name in entries and not replace and entries[name] is not f:
                raise ValueError(f"{category} {name!r} is already registered (pass replace=True to override)")
            entries[name] = f
            return f

        return add if factory is None else add(factory)

    def unregister(self, category: str, name: str) -> None:
        """Remove ``name`` from ``category`` (tests, notebooks re-running a cell)."""
        self._category(category).pop(name, None)

    def names(self, category: str) -> tuple[str, ...]:
        """The registered names of ``category``, sorted."""
        return tuple(sorted(self._category(category)))

    def has(self, category: str, name: str) -> bool:
        """Whether ``name`` is registered in ``category``."""
        return name in self._category(category)

    def get(self, category: str, name: str) -> Factory:
        """The factory of ``name`` (imported if registered by path); :class:`UnknownKind` if none."""
        entries = self._category(category)
        if name not in entries:
            raise UnknownKind(f"unknown {category} kind {name!r} (known: {', '.join(sorted(entries))})")
        entry = entries[name]
        if isinstance(entry, str):
            module, _, attr = entry.partition(":")
            entry = getattr(importlib.import_module(module), attr)
            entries[name] = entry
        return entry

    def create(self, category: str, name: str, ctx: Any, **params: Any) -> Any:
        """``get(category, name)(ctx, **params)``; a TypeError from wrong params names the component."""
        factory = self.get(category, name)
        try:
            return factory(ctx, **params)
        except TypeError as e:
            if params and "argument" in str(e):
                raise ValueError(f"{category} {name!r}: bad params {sorted(params)} ({e})") from None
            raise


#: The process-wide registry the scenario schema and :func:`tfservo.build` use.
REGISTRY = Registry(_BUILTINS)


@overload
def register(category: str, name: str, factory: None = None, *, replace: bool = False) -> Callable[[F], F]: ...
@overload
def register(category: str, name: str, factory: F, *, replace: bool = False) -> F: ...


def register(category: str, name: str, factory: F | None = None, *, replace: bool = False) -> F | Callable[[F], F]:
    """Register a component in the process-wide registry (see the module docstring); usable as a decorator."""
    return REGISTRY.register(category, name, factory, replace=replace)
