"""Safe arithmetic expressions, parsed once from text (no ``eval``): bounds in ``expect:`` and motions of ``t``.

An expression is Python syntax restricted to numbers, the names it is given, ``+ - * / **`` (``**`` only where
allowed), unary signs, parentheses and calls of a fixed set of functions (``sin cos tan exp sqrt abs min max
tanh atan2 ...``, each with its number of arguments). Anything else (attributes, subscripts, strings, lambdas,
comprehensions) is refused at parse time with a ``ValueError`` naming it. :class:`Expression` evaluates on Python
floats or on numpy arrays alike.

Untrusted text (a contributed scenario) cannot make it hang, recurse or overflow (issue 17, item 5):

- size: at most :data:`MAX_LENGTH` characters, :data:`MAX_NODES` operations and numbers, nested at most
  :data:`MAX_DEPTH` levels (a chain of ``+``/``-`` or of ``*``/``/`` counts as one level, so a long sum is fine);
  checked without recursion before anything else walks the tree, and evaluation is a loop over a flat program
  (no recursion at all);
- values: every number and every intermediate and final value is finite and at most :data:`MAX_VALUE` in size;
  a division by zero, ``0 ** -1``, a negative number to a fractional power, a power whose result would pass
  :data:`MAX_VALUE` (checked from the logarithms before it is computed: ``9**9**9`` costs nothing), a function out
  of its domain (``sqrt(-1)``, ``log(0)``) or an overflow (``exp(1000)``) raise :class:`ExpressionError`, a
  ``ValueError``: bad input, never an unexpected crash;
- constant parts are folded at parse time with the same checks, so ``10**400`` or ``1/0`` is refused when the
  file is read; parts that depend on names are checked where they are evaluated (a motion of ``t`` on the run's
  time grid before the run: :func:`first_failure`).
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import reduce
from typing import Any

import numpy as np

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
#: Arguments each function takes: (fewest, most); ``min`` and ``max`` take two or more.
ARITY: dict[str, tuple[int, int]] = {name: (1, 1) for name in FUNCTIONS} | {
    "atan2": (2, 2),
    "min": (2, 16),
    "max": (2, 16),
    "clip": (3, 3),
}
#: Named constants an expression may use.
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}

MAX_LENGTH = 2000  #: characters: a scenario expression is a formula, not a program
MAX_NODES = 1000  #: numbers, names, operations and calls in one expression
MAX_DEPTH = 100  #: nesting levels (parentheses, unary signs, calls, powers; a chain of + - or * / is one level)
#: largest size of any value an expression computes (numbers, intermediate and final values): a speed, a bound or
#: any step towards them beyond 1e15 is a typo or an attack (float64 integers are exact to 9e15)
MAX_VALUE = 1e15
_LOG_MAX = math.log10(MAX_VALUE)

# kept for code that named the old private limit
_MAX_LENGTH = MAX_LENGTH


class ExpressionError(ValueError):
    """An expression's value is not a finite number within :data:`MAX_VALUE` (division by zero, overflow, a
    function out of its domain). ``index``: for an evaluation on arrays, the first flat index where it fails."""

    def __init__(self, reason: str, index: int | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.index = index


# The flat program: ("c", value) a number, ("n", name) a name, ("u", "-") negation, ("b", op) a binary operation
# on the two values on top of the stack, ("f", name, nargs) a call.
_Op = tuple[Any, ...]
_BINOP_NAMES: dict[type[ast.operator], str] = {
    ast.Add: "+",
    ast.Sub: "-",
    ast.Mult: "*",
    ast.Div: "/",
    ast.Pow: "**",
}
_FAMILY = {"+": 1, "-": 1, "*": 2, "/": 2}  # left-associative chains of one family nest as one level


@dataclass(frozen=True)
class Expression:
    """A parsed expression over ``names``; call it with a mapping of those names to floats or arrays."""

    text: str
    names: frozenset[str]
    program: tuple[_Op, ...] = field(repr=False, compare=False)
    calls: bool = field(default=False, repr=False, compare=False)  #: whether the program calls a function

    def __call__(self, env: Mapping[str, Any]) -> Any:
        """Value of the expression with the names bound by ``env`` (KeyError for a missing name); raises
        :class:`ExpressionError` (a ValueError) where a value is not finite or beyond :data:`MAX_VALUE`."""
        try:
            return _evaluate(self.program, env, self.calls)
        except ExpressionError as e:
            raise ExpressionError(f"{e.reason} in {self.text!r}", e.index) from None

    @property
    def used(self) -> frozenset[str]:
        """The names the expression uses (after folding)."""
        return frozenset(op[1] for op in self.program if op[0] == "n")

    @property
    def constant(self) -> float | None:
        """The value when the expression uses no name (folded at parse time), else None."""
        return float(self.program[0][1]) if len(self.program) == 1 and self.program[0][0] == "c" else None


def parse(text: str, names: Iterable[str], *, allow_pow: bool = True, functions: bool = True) -> Expression:
    """Parse ``text`` into an :class:`Expression` over ``names``; ``ValueError`` names the offending part (a
    constant part that cannot be computed, such as ``1/0`` or ``10**400``, included)."""
    if not isinstance(text, str):
        raise ValueError(f"an expression is a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ValueError(f"expression longer than {MAX_LENGTH} characters")
    known = frozenset(names)
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        raise ValueError(f"cannot parse expression {text!r}") from None
    except (RecursionError, MemoryError):
        raise ValueError(f"expression nested too deeply for the parser: {_short(text)}") from None
    _check_size(tree.body, text)
    callees = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    for node in ast.walk(tree):  # breadth first, no recursion
        if id(node) in callees:
            continue  # checked with its call below
        if isinstance(node, ast.Call):
            fn = node.func
            if not functions or not isinstance(fn, ast.Name) or fn.id not in FUNCTIONS:
                what = fn.id if isinstance(fn, ast.Name) else type(fn).__name__
                allowed = f" (known: {', '.join(sorted(FUNCTIONS))})" if functions else ""
                raise ValueError(f"function {what!r} not allowed in {_short(text)}{allowed}")
            if node.keywords:
                raise ValueError(f"keyword arguments not allowed in {_short(text)}")
            lo, hi = ARITY[fn.id]
            if not lo <= len(node.args) <= hi:
                want = f"{lo}" if lo == hi else f"{lo} to {hi}"
                raise ValueError(f"{fn.id}() takes {want} argument(s), got {len(node.args)} in {_short(text)}")
        elif isinstance(node, ast.Name):
            if node.id not in known and node.id not in CONSTANTS:
                raise ValueError(f"unknown name {node.id!r} in {_short(text)} (known: {', '.join(sorted(known))})")
        elif isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOP_NAMES or (isinstance(node.op, ast.Pow) and not allow_pow):
                raise ValueError(f"operator {type(node.op).__name__} not allowed in {_short(text)}")
        elif isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise ValueError(f"only numbers allowed in {_short(text)}")
            if not abs(node.value) <= MAX_VALUE:
                raise ValueError(f"number beyond {MAX_VALUE:g} in {_short(text)}")
        elif isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, ast.USub | ast.UAdd):
                raise ValueError(f"operator {type(node.op).__name__} not allowed in {_short(text)}")
        elif not isinstance(node, ast.Expression | ast.Load | ast.operator | ast.unaryop):
            raise ValueError(f"{type(node).__name__} not allowed in expression {_short(text)}")
    try:
        program = _compile(tree.body, known)
    except ExpressionError as e:
        raise ExpressionError(f"{e.reason} in {_short(text)}") from None
    return Expression(text, known, program, any(op[0] == "f" for op in program))


def _short(text: str) -> str:
    """The expression for a message: quoted, at most 60 characters."""
    return repr(text) if len(text) <= 60 else repr(text[:57] + "...")


def _check_size(body: ast.AST, text: str) -> None:
    """ValueError when the tree has more than MAX_NODES value nodes or nests deeper than MAX_DEPTH (iterative)."""
    n = 0
    stack: list[tuple[ast.AST, int]] = [(body, 1)]
    while stack:
        node, depth = stack.pop()
        n += 1
        if n > MAX_NODES:
            raise ValueError(f"expression with more than {MAX_NODES} numbers, names and operations: {_short(text)}")
        if depth > MAX_DEPTH:
            raise ValueError(f"expression nested deeper than {MAX_DEPTH} levels: {_short(text)}")
        if isinstance(node, ast.BinOp):
            fam = _FAMILY.get(_BINOP_NAMES.get(type(node.op), ""))
            left = node.left
            same = isinstance(left, ast.BinOp) and fam is not None and _FAMILY.get(_BINOP_NAMES.get(type(left.op), ""))
            stack.append((left, depth if same == fam else depth + 1))
            stack.append((node.right, depth + 1))
        elif isinstance(node, ast.UnaryOp):
            stack.append((node.operand, depth + 1))
        elif isinstance(node, ast.Call):
            stack.extend((a, depth + 1) for a in node.args)
        elif not isinstance(node, ast.Constant | ast.Name):
            stack.extend((c, depth + 1) for c in ast.iter_child_nodes(node) if not isinstance(c, ast.expr_context))


def _compile(body: ast.AST, known: frozenset[str]) -> tuple[_Op, ...]:
    """The checked tree as a flat postfix program, constant parts folded (with the evaluation's checks)."""
    # post-order without recursion: (node, visited)
    out: list[list[_Op]] = []  # a stack of fragments, each a program for one subtree
    todo: list[tuple[ast.AST, bool]] = [(body, False)]
    while todo:
        node, seen = todo.pop()
        if isinstance(node, ast.Constant):
            out.append([("c", float(node.value))])  # type: ignore[arg-type]  # checked: a number
        elif isinstance(node, ast.Name):
            out.append([("n", node.id)] if node.id in known else [("c", CONSTANTS[node.id])])
        elif not seen:
            todo.append((node, True))
            children = (
                [node.operand]
                if isinstance(node, ast.UnaryOp)
                else [node.left, node.right]
                if isinstance(node, ast.BinOp)
                else list(node.args)  # type: ignore[attr-defined]  # a Call, checked by parse
            )
            todo.extend((c, False) for c in reversed(children))
        else:
            op: _Op
            if isinstance(node, ast.UnaryOp):
                frags, op = [out.pop()], ("u", "-" if isinstance(node.op, ast.USub) else "+")
            elif isinstance(node, ast.BinOp):
                right = out.pop()
                frags, op = [out.pop(), right], ("b", _BINOP_NAMES[type(node.op)])
            else:
                nargs = len(node.args)  # type: ignore[attr-defined]
                frags = out[len(out) - nargs :]
                del out[len(out) - nargs :]
                op = ("f", node.func.id, nargs)  # type: ignore[attr-defined]
            if op == ("u", "+"):
                out.append(frags[0])
            elif all(len(f) == 1 and f[0][0] == "c" for f in frags):
                out.append([("c", float(_evaluate((*(f[0] for f in frags), op), {}, True)))])
            else:
                first = frags[0]
                for f in frags[1:]:
                    first.extend(f)
                first.append(op)
                out.append(first)
    return tuple(out[0])


def _bad(v: Any) -> int | None:
    """None when ``v`` (a number or an array) is finite and within MAX_VALUE, else the first bad flat index."""
    if isinstance(v, np.ndarray):
        ok = np.abs(v) <= MAX_VALUE  # NaN compares False
        return None if ok.all() else int(np.argmin(ok.ravel()))
    return None if -MAX_VALUE <= v <= MAX_VALUE else 0


def _first(mask: Any) -> int | None:
    """None when no element of ``mask`` (a bool or a bool array) is set, else the first set flat index."""
    if isinstance(mask, np.ndarray):
        return int(np.argmax(mask.ravel())) if mask.any() else None
    return 0 if mask else None


def _pow(a: Any, b: Any) -> Any:
    arrays = isinstance(a, np.ndarray) or isinstance(b, np.ndarray)
    if arrays:
        a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        with np.errstate(all="ignore"):
            zero_neg = (a == 0) & (b < 0)
            frac_neg = (a < 0) & (b != np.floor(b))
            big = (a != 0) & (b * np.log10(np.where(a == 0, 1.0, np.abs(a))) > _LOG_MAX)
    else:
        zero_neg = a == 0 and b < 0
        frac_neg = a < 0 and b != math.floor(b)
        big = a != 0 and b * math.log10(abs(a)) > _LOG_MAX
    i = _first(zero_neg)
    if i is not None:
        raise ExpressionError("division by zero (0 to a negative power)", i)
    i = _first(frac_neg)
    if i is not None:
        raise ExpressionError("a negative number to a fractional power", i)
    i = _first(big)
    if i is not None:
        raise ExpressionError(f"a power beyond {MAX_VALUE:g}", i)
    if arrays:
        with np.errstate(all="ignore"):
            return np.power(a, b)
    return a**b  # within MAX_VALUE, a real number: no overflow, no complex result


def _run(program: Iterable[_Op], env: Mapping[str, Any]) -> Any:
    """Evaluate a flat program (a loop, no recursion), checking every value computed."""
    stack: list[Any] = []
    push, pop = stack.append, stack.pop
    for op in program:
        kind = op[0]
        if kind == "c":
            push(op[1])
            continue
        if kind == "n":
            push(env[op[1]])
            continue
        if kind == "u":
            v = -pop()
        elif kind == "b":
            b, a = pop(), pop()
            sym = op[1]
            if sym == "+":
                v = a + b
            elif sym == "-":
                v = a - b
            elif sym == "*":
                v = a * b
            elif sym == "/":
                i = _first(b == 0)
                if i is not None:
                    raise ExpressionError("division by zero", i)
                v = a / b
            else:
                v = _pow(a, b)
        else:
            name, nargs = op[1], op[2]
            args = stack[len(stack) - nargs :]
            del stack[len(stack) - nargs :]
            fn = FUNCTIONS[name]
            v = reduce(fn, args) if name in ("min", "max") else fn(*args)  # under np.errstate: see _evaluate
            i = _bad(v)
            if i is not None:
                raise ExpressionError(f"{name}() is not a finite number within {MAX_VALUE:g} (out of its domain)", i)
            push(v)
            continue
        i = _bad(v)
        if i is not None:
            raise ExpressionError(f"a value beyond {MAX_VALUE:g} (overflow)", i)
        push(v)
    return stack[0]


def _evaluate(program: tuple[_Op, ...], env: Mapping[str, Any], calls: bool) -> Any:
    """_run, with numpy's warnings off where the program ``calls`` a function (a domain error is a NaN that _run
    refuses, not a RuntimeWarning on stderr)."""
    if not calls:
        return _run(program, env)
    with np.errstate(all="ignore"):
        return _run(program, env)


def first_failure(e: Expression, env: Mapping[str, Any]) -> tuple[int, str] | None:
    """Evaluate ``e`` on arrays (``env``'s values broadcast): None when every value is fine, else (the first flat
    index where a value fails, why). For checking a motion of ``t`` on the run's time grid before the run."""
    try:
        with np.errstate(all="ignore"):  # arrays: an overflow of + - * is an inf that _run refuses
            _run(e.program, env)
    except ExpressionError as err:
        return (err.index or 0, err.reason)
    return None
