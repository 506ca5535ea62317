"""The transverse function's numerics (tfservo.laws.transverse): the maximum over the circle that eps_f and sigma_min
come from, on functions whose maximum is known in closed form, wherever it lies on the grid (between two grid
points, next to +-pi, across the seam), and the parameters' checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tfservo.laws.transverse import _GRID, NotTransverseError, TransverseFunction

STEP = float(_GRID[1] - _GRID[0])  # the grid's spacing [rad]


@pytest.mark.parametrize(
    "a0",
    [
        1.2345,  # inside a cell
        float(_GRID[400]) + STEP / 3,  # just right of a grid point (the nearest point is left of it)
        float(_GRID[400]) - STEP / 3,  # just left of one
        -math.pi + STEP / 3,  # next to -pi, inside the first cell
        math.pi - STEP / 3,  # next to +pi: on the circle, the grid's best point is -pi (index 0), across the seam
        -math.pi - STEP / 3,  # the same peak written on the other side of the seam (below -pi)
    ],
)
def test_refined_max_finds_a_maximum_anywhere_on_the_circle(a0):
    """max over the circle of 2 + cos(alpha - a0) + 0.3 cos(2 (alpha - a0)): 3.3 at alpha = a0, found to 1e-12
    (the grid alone is ~1e-5 off: (STEP / 3)^2 (1 + 4 0.3) / 2), the bracket being the grid's best point and its
    two neighbours on the circle."""

    def fun(a):
        d = np.asarray(a, dtype=float) - a0
        return 2.0 + np.cos(d) + 0.3 * np.cos(2.0 * d)

    grid_best = float(fun(_GRID).max())
    assert 3.3 - grid_best > 1e-6  # the refinement is what is tested
    assert TransverseFunction._refined_max(fun) == pytest.approx(3.3, abs=1e-12)


@pytest.mark.parametrize("eps, eta", [(math.inf, 1.0), (0.3, math.inf), (math.nan, 1.0), (0.3, math.nan)])
def test_parameters_must_be_finite(eps, eta):
    """epsilon and eta each finite (an infinite one with a finite other is refused, not left to NaN arithmetic)."""
    with pytest.raises(NotTransverseError, match="must be finite"):
        TransverseFunction(eps, eta)
