"""Bounds for `expect:` blocks written as expressions of the theory's quantities.

A bound may be a number or an arithmetic expression (+ - * / and parentheses) over these names:

- ``eps_f``: max_alpha ||f(alpha)|| (Proposition III.1 iii.a), the ultimate bound with ideal tracking;
- ``cr_max``: ||c_r||_max over the scenario's motion script;
- ``k``: the decay rate of z, min(-Re eig K) (k of K = -k I3 in Proposition IV.1);
- ``eps_bar``: (eps_f + cr_max / k), the bound of Proposition IV.1 with gamma1 = 0;
- ``gamma1``: the observed max ||g_tilde|| / ||g|| (Assumption IV.1), from the run;
- ``est_noise``: the estimation error a signal error can cause at the reference, ||J_s_g^-1||_2 sqrt(3) e_s,
  with J_s_g the estimator's Jacobian (calibrated, or the model's) and e_s the per-point signal error: the run's
  max detection error (rendered camera) plus 3 sigma of the injected pixel noise, in the signal's units.
  A camera whose detections carry such errors cannot bring z_hat below about this (0 for an exact sensor).

For example ``le: "eps_f + 0.01"`` or ``le: "(eps_f + cr_max / k) / (1 - gamma1)"``.
"""

from __future__ import annotations

import ast
import operator

NAMES = ("eps_f", "cr_max", "k", "eps_bar", "gamma1", "est_noise")
_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}
_ALLOWED = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Name, ast.Constant, ast.Load, ast.USub, ast.UAdd, *_OPS)


def parse(expr: str) -> ast.Expression:
    """Parse and check an expression; ValueError names the offending part."""
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError:
        raise ValueError(f"cannot parse bound expression {expr!r}") from None
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id not in NAMES:
            raise ValueError(f"unknown name {node.id!r} in {expr!r} (known: {', '.join(NAMES)})")
        if not isinstance(node, _ALLOWED):
            raise ValueError(f"{type(node).__name__} not allowed in bound expression {expr!r}")
        if isinstance(node, ast.Constant) and not isinstance(node.value, int | float):
            raise ValueError(f"only numbers allowed in {expr!r}")
    return tree


def evaluate(bound: float | str, env: dict[str, float]) -> float:
    """Value of a bound (number or expression) with the theory quantities in ``env``."""
    if not isinstance(bound, str):
        return float(bound)

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return float(env[node.id])
        if isinstance(node, ast.UnaryOp):
            return -ev(node.operand) if isinstance(node.op, ast.USub) else ev(node.operand)
        if isinstance(node, ast.BinOp):
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        raise ValueError(f"bad node {node!r}")

    return ev(parse(bound))
