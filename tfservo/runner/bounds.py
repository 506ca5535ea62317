"""Bounds for ``expect:`` blocks written as expressions of the theory's quantities.

A bound may be a number or an arithmetic expression (+ - * / and parentheses) over these names. Known before the
run (:mod:`tfservo.runner.theory`, computed by :func:`tfservo.build` before the loop; None where the theory gives none,
and a check against such a None fails, status ``fail``):

- ``eps_f``: max_alpha ||f(alpha)|| (Proposition III.1 iii.a), the ultimate bound with ideal tracking;
- ``cr_max``: ||c_r||_max over the scenario's motion script;
- ``k``: min(-Re eig K) [1/s], the asymptotic decay rate of z (k of K = -k I3 in Proposition IV.1);
- ``eps_bar``: eps_f + cr_max / k, the paper's bound of Proposition IV.1 with gamma1 = 0. A bound only for a
  normal K (such as -k I3) and a reference that does not turn; ``bound_ideal`` is the bound for any Hurwitz K;
- ``int_expK``: int_0^inf ||e^{Ks}||_2 ds [s] (1/k for K = -k I3), by quadrature
  (:func:`tfservo.runner.theory.gain_integral`);
- ``bound_ideal``: eps_f + cr_max int_expK, the ideal-case (true pose) ultimate bound on ||g|| for any Hurwitz K,
  with the turning reference's term (small gain, or the Lyapunov bound where smaller;
  :func:`tfservo.runner.theory.ultimate_bound`); eps_f where the feed-forward of the known c_r with the true pose
  cancels w;
- ``bound_lyapunov``: the same from V = z'Pz, K'P + PK = -I, for comparison;
- ``gamma1_prior``: gamma1 of Assumption IV.1 on the ball B(delta1_prior), sampled on the scenario's sensor and
  estimator (the model-free one with its calibrated Jacobians), where condition (19) holds with the scenario's g(0);
- ``delta1_prior``: that ball's radius, the smallest sampled delta1 that satisfies (19);
- ``prop41_prior``: bound_ideal / (1 - gamma1_prior), Proposition IV.1's ultimate bound (None where (19) fails);
- ``est_noise``: the estimation error a signal error can cause at the reference, ||J_s_g^-1||_2 sqrt(3) e_s,
  with J_s_g the estimator's Jacobian (calibrated, or the model's) and e_s the per-point signal error: the run's
  max detection error (rendered camera) plus 3 sigma of the injected pixel noise, in the signal's units.
  A camera whose detections carry such errors cannot bring z_hat below about this (0 for an exact sensor).

Measured on the run, a consistency check only (no shipped scenario bounds a quantity with it alone). A check whose
bound needs it on a run too short to measure it is ``not_evaluated`` (:func:`tfservo.runner.metrics.run_checks`), not
failed:

- ``gamma1_observed``: the run's max ||g_tilde|| / ||g|| after the settle time (Assumption IV.1's ratio where
  ||g|| >= 0.1 eps_f). It was called ``gamma1`` before; that name is refused with a pointer here.

Reviewed references, stored from a reviewed run (:mod:`tfservo.runner.golden`, ``scenarios/golden/NAME.json``, updated
by ``tfservo check FILE --ci --update-golden``, which prints the diff): ``golden_max_norm_g_after``,
``golden_final_norm_g``, ``golden_final_norm_zhat``, ... (:data:`tfservo.runner.golden.REFERENCE_NAMES`), the value
stored
for the scenario's form (None without a stored entry, and the check fails).

For example ``le: "bound_ideal + 1.0e-4"`` or ``le: prop41_prior``. Parsing is :func:`tfservo.laws.expr.parse` without
powers or function calls.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping

from tfservo.laws import expr
from tfservo.runner.golden import REFERENCE_NAMES

#: The a-priori names (:func:`tfservo.runner.theory.bound_names`), known before the run.
PRIOR_NAMES = ("int_expK", "bound_ideal", "bound_lyapunov", "gamma1_prior", "delta1_prior", "prop41_prior")
#: Every name a bound expression may use.
NAMES = ("eps_f", "cr_max", "k", "eps_bar", *PRIOR_NAMES, "est_noise", "gamma1_observed", *REFERENCE_NAMES)


@functools.lru_cache(maxsize=256)
def parse(text: str) -> expr.Expression:
    """Parse and check a bound expression (cached: an Expression is immutable); ValueError names the offending
    part."""
    try:
        return expr.parse(text, NAMES, allow_pow=False, functions=False)
    except ValueError as e:
        if re.search(r"\bgamma1\b", text):
            raise ValueError(
                f"{e}: 'gamma1' is now 'gamma1_observed' (measured on the run, a consistency check); the a-priori "
                "value is 'gamma1_prior' (tfservo.runner.bounds)"
            ) from None
        raise


def evaluate(bound: float | str, env: Mapping[str, float]) -> float:
    """Value of a bound (number or expression) with the theory quantities in ``env``."""
    if not isinstance(bound, str):
        return float(bound)
    return float(parse(bound)(env))
