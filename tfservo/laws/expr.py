"""Safe arithmetic expressions, parsed once from text (no ``eval``): bounds in ``expect:`` and motions of ``t``.

An expression is Python syntax restricted to numbers, the names it is given, ``+ - * / **`` (``**`` only where
allowed), unary signs, parentheses and calls of a fixed set of functions (``sin cos tan exp sqrt abs min max
tanh atan2 ...``). Anything else (attributes, subscripts, strings, lambdas, comprehensions) is refused at parse
time with a ``ValueError`` naming it. :class:`Expression` evaluates on Python floats or on numpy arrays alike.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_BINOPS: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}

#: Functions an expression may call (numpy versions, so an expression evaluates on arrays too).
FUNCTIONS: dict[str, Callable[..., Any]] = {
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "asin": np.arcsin,
    "acos": np.arccos,
    "atan": np.arctan,
    "atan2": np.arctan2,
    "sinh": np.sinh,
    "cosh": np.cosh,
    "tanh": np.tanh,
    "exp": np.exp,
    "log": np.log,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "min": np.minimum,
    "max": np.maximum,
    "sign": np.sign,
    "floor": np.floor,
    "clip": np.clip,
}
#: Named constants an expression may use.
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}

_MAX_LENGTH = 2000  # characters: a scenario expression is a formula, not a program


@dataclass(frozen=True)
class Expression:
    """A parsed expression over ``names``; call it with a mapping of those names to floats or arrays."""

    text: str
    names: frozenset[str]
    tree: ast.Expression = field(repr=False, compare=False)

    def __call__(self, env: Mapping[str, Any]) -> Any:
        """Value of the expression with the names bound by ``env`` (KeyError for a missing name)."""
        return _eval(self.tree.body, env)


def parse(text: str, names: Iterable[str], *, allow_pow: bool = True, functions: bool = True) -> Expression:
    """Parse ``text`` into an :class:`Expression` over ``names``; ``ValueError`` names the offending part."""
    if not isinstance(text, str):
        raise ValueError(f"an expression is a string, got {type(text).__name__}")
    if len(text) > _MAX_LENGTH:
        raise ValueError(f"expression longer than {_MAX_LENGTH} characters")
    known = frozenset(names)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        raise ValueError(f"cannot parse expression {text!r}") from None
    callees = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    for node in ast.walk(tree):
        if id(node) in callees:
            continue  # checked with its call below
        if isinstance(node, ast.Call):
            fn = node.func
            if not functions or not isinstance(fn, ast.Name) or fn.id not in FUNCTIONS:
                what = fn.id if isinstance(fn, ast.Name) else type(fn).__name__
                allowed = f" (known: {', '.join(sorted(FUNCTIONS))})" if functions else ""
                raise ValueError(f"function {what!r} not allowed in {text!r}{allowed}")
            if node.keywords:
                raise ValueError(f"keyword arguments not allowed in {text!r}")
        elif isinstance(node, ast.Name):
            if node.id not in known and node.id not in CONSTANTS:
                raise ValueError(f"unknown name {node.id!r} in {text!r} (known: {', '.join(sorted(known))})")
        elif isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOPS or (isinstance(node.op, ast.Pow) and not allow_pow):
                raise ValueError(f"operator {type(node.op).__name__} not allowed in {text!r}")
        elif isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise ValueError(f"only numbers allowed in {text!r}")
        elif isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, ast.USub | ast.UAdd):
                raise ValueError(f"operator {type(node.op).__name__} not allowed in {text!r}")
        elif not isinstance(node, ast.Expression | ast.Load | ast.operator | ast.unaryop):
            raise ValueError(f"{type(node).__name__} not allowed in expression {text!r}")
    return Expression(text, known, tree)


def _eval(node: ast.AST, env: Mapping[str, Any]) -> Any:
    if isinstance(node, ast.Constant):
        return float(node.value)  # type: ignore[arg-type]  # parse() admits numbers only
    if isinstance(node, ast.Name):
        if node.id in env:
            return env[node.id]
        return CONSTANTS[node.id]
    if isinstance(node, ast.UnaryOp):
        v = _eval(node.operand, env)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp):
        return _BINOPS[type(node.op)](_eval(node.left, env), _eval(node.right, env))
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        return FUNCTIONS[node.func.id](*(_eval(a, env) for a in node.args))
    raise ValueError(f"bad expression node {type(node).__name__}")  # unreachable after parse()
