"""Transverse functions for the unicycle (Definition III.1, example eq. (10)).

f(alpha) = (eps sin(alpha), eps^2 eta / 4 sin(2 alpha), arctan(eps eta cos(alpha))), alpha in the circle T^1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from tfservo.laws import se2

# Dense grid used to bracket max ||f|| and min sigma(C_bar); each is then refined by a bounded 1-D search.
_GRID = np.linspace(-np.pi, np.pi, 721)

# C_bar(alpha) closer to singular than this is treated as not transverse: the control (16) would need
# velocities of the order of 1/sigma_min.
SIGMA_MIN_ALLOWED = 1e-6


class NotTransverseError(ValueError):
    """The parameters do not give a transverse function (C_bar(alpha) singular somewhere)."""


@dataclass(frozen=True)
class TransverseFunction:
    """The transverse function of eq. (10) with size eps > 0 and shape eta > 0."""

    #: size eps > 0: f(alpha) = (eps sin alpha, eps^2 eta sin(2 alpha) / 4, atan(eps eta cos alpha)) in (m, m, rad)
    epsilon: float = 0.3
    eta: float = 1.0  #: shape eta > 0 (see ``epsilon``)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.epsilon) and np.isfinite(self.eta)):
            raise NotTransverseError("epsilon and eta must be finite")
        if self.epsilon <= 0 or self.eta <= 0:
            raise NotTransverseError(
                f"eq. (10) is transverse only for epsilon > 0 and eta > 0 (got epsilon={self.epsilon}, eta={self.eta})"
            )
        smin = self.sigma_min
        if smin < SIGMA_MIN_ALLOWED:
            raise NotTransverseError(
                f"C_bar(alpha) is (nearly) singular: smallest singular value {smin:.3g} < {SIGMA_MIN_ALLOWED:g} "
                f"(epsilon={self.epsilon}, eta={self.eta})"
            )

    def f(self, alpha: ArrayLike) -> np.ndarray:
        """f(alpha), eq. (10); shape (..., 3)."""
        e, n = self.epsilon, self.eta
        alpha = np.asarray(alpha, dtype=float)
        return np.stack([e * np.sin(alpha), e**2 * n / 4 * np.sin(2 * alpha), np.arctan(e * n * np.cos(alpha))], -1)

    def df(self, alpha: ArrayLike) -> np.ndarray:
        """df/dalpha, shape (..., 3)."""
        e, n = self.epsilon, self.eta
        alpha = np.asarray(alpha, dtype=float)
        c = e * n * np.cos(alpha)
        return np.stack([e * np.cos(alpha), e**2 * n / 2 * np.cos(2 * alpha), -e * n * np.sin(alpha) / (1 + c**2)], -1)

    def A(self, alpha: ArrayLike) -> np.ndarray:
        """A(alpha) with df/dalpha = X(f(alpha)) A(alpha) (Remark III.1); shape (..., 3)."""
        return np.einsum("...ij,...j->...i", se2.X_inv(self.f(alpha)), self.df(alpha))

    def C_bar(self, alpha: ArrayLike) -> np.ndarray:
        """C_bar(alpha) = (C  -A(alpha)), eq. (9); shape (..., 3, 3)."""
        alpha = np.asarray(alpha, dtype=float)
        out = np.zeros(alpha.shape + (3, 3))
        out[..., :, :2] = se2.C
        out[..., :, 2] = -self.A(alpha)
        return out

    @staticmethod
    def _refined_max(fun: Callable[[np.ndarray], np.ndarray]) -> float:
        """max over the circle of a smooth 2 pi-periodic scalar function: the best point of the grid, bracketed by
        its two neighbours on the circle (across +-pi too: the bracket is not clipped to [-pi, pi]), then a
        golden-section refinement to |d alpha| <= 1e-12 (the function is flat at its maximum, so the value is exact
        to rounding)."""
        vals = fun(_GRID)
        i = int(np.argmax(vals))
        step = float(_GRID[1] - _GRID[0])
        lo, hi = float(_GRID[i]) - step, float(_GRID[i]) + step

        def val(a: float) -> float:
            return float(fun(np.asarray(a)))

        r = (math.sqrt(5.0) - 1.0) / 2.0
        a, b = hi - r * (hi - lo), lo + r * (hi - lo)
        fa, fb = val(a), val(b)
        while hi - lo > 1e-12:
            if fa >= fb:
                hi, b, fb = b, a, fa
                a = hi - r * (hi - lo)
                fa = val(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + r * (hi - lo)
                fb = val(b)
        return max(float(vals[i]), fa, fb)

    @cached_property
    def eps_f(self) -> float:
        """eps_f = max_alpha ||f(alpha)|| (Proposition III.1 iii.a): the ultimate bound on ||g|| for ideal tracking."""
        return self._refined_max(lambda a: se2.norm(self.f(a)))

    @cached_property
    def sigma_min(self) -> float:
        """min over alpha of the smallest singular value of C_bar(alpha): > 0 iff f is transverse."""
        return -self._refined_max(lambda a: -np.linalg.svd(self.C_bar(a), compute_uv=False)[..., -1])
