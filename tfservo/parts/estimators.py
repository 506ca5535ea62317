"""Pose estimators g_hat = psi(s, xi) (section IV-A), selectable by ``estimator.kind`` in a scenario.

- ``model_free``: eq. (15) with Jacobians calibrated through the run's own world and camera (section V, VI);
- ``model_based``: eq. (14), Gauss-Newton inversion of phi_s with the estimator's own copy of the geometry;
- ``true``: the ground truth (ideal runs, Proposition III.1), the one :class:`tfservo.core.interfaces.OracleEstimator`.

The first two see only the signal s and the pan angle xi (:class:`tfservo.core.interfaces.Estimator`); a failure raises
:class:`EstimationError` and the simulation holds the previous estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tfservo.core.types import Intrinsics
from tfservo.laws import kernels, sensor
from tfservo.parts.calibration import Calibration, EstimationError

__all__ = [
    "EstimationError",
    "ModelBasedEstimator",
    "ModelFreeEstimator",
    "TrueEstimator",
]


@dataclass
class TrueEstimator:
    """g_hat = g, the true tracking error: the estimation error is zero (Proposition III.1 applies). An oracle."""

    oracle: Literal[True] = True  #: marks an :class:`tfservo.core.interfaces.OracleEstimator`

    def estimate_true(self, g: np.ndarray) -> np.ndarray:
        """g_hat = g (a copy)."""
        return np.array(g, dtype=float)


@dataclass
class ModelFreeEstimator:
    """g_hat = J_s_g^-1 (s - s* - J_s_xi (xi - xi*)), eq. (15), with the Jacobians of a :class:`Calibration`."""

    calibration: Calibration  #: s*, xi* and the Jacobians J_s_g, J_s_xi

    def __post_init__(self) -> None:
        if np.linalg.cond(self.calibration.J_s_g) > 1e12:
            raise EstimationError("calibrated d phi_s / d g is singular: eq. (15) cannot be inverted")
        self._J_inv = np.linalg.inv(self.calibration.J_s_g)
        cal = self.calibration
        s0, s1, s2 = cal.s_star.tolist()
        j0, j1, j2 = cal.J_s_xi.tolist()
        self._k = (tuple(self._J_inv.ravel().tolist()), (s0, s1, s2), (j0, j1, j2), float(cal.xi_star))

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        """Eq. (15): g_hat of g = g_rm (m, m, rad) from s in the calibration's units and xi [rad]."""
        J_inv, s_star, J_xi, xi_star = self._k
        return np.array(kernels.model_free(kernels.SCALAR, J_inv, s_star, J_xi, xi_star, (s[0], s[1], s[2]), xi))


@dataclass
class ModelBasedEstimator:
    """g_hat = g_rt phi^-1(s) g_sm, eq. (14): damped Gauss-Newton on phi_s(g, xi) = s with the model geometry,
    warm-started from the previous estimate. Signals in pixels are first converted with the model intrinsics."""

    model: sensor.Geometry  #: the estimator's geometry (may differ from the world's)
    intr: Intrinsics  #: the estimator's intrinsics (for signals in pixels)
    units: str  #: ``metric`` or ``pixels``: the units of the signals it is given
    max_iter: int = 30  #: Gauss-Newton iterations at most
    tol: float = 1e-10  #: convergence when a step is shorter than this (m and rad)
    g_prev: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: the last estimate, the next warm start

    def __post_init__(self) -> None:
        self._model = kernels.SensorModel.of(self.model)

    def invert(self, s_metric: np.ndarray, xi: float, g0: np.ndarray) -> tuple[np.ndarray, bool]:
        """Solve phi_s(g, xi) = s_metric (Y/X) for g = g_rm (m, m, rad) from g0, xi [rad]; (g, converged).

        :func:`tfservo.laws.kernels.model_based` (the batched path runs the same lines on arrays): steps limited to
        0.5 (m, rad) so a far start cannot jump past the camera, converged when a step is shorter than ``tol``.
        """
        s0, s1, s2 = np.asarray(s_metric, dtype=float).tolist()
        x, y, t = np.asarray(g0, dtype=float).tolist()
        g, ok = kernels.model_based(
            kernels.SCALAR, self._model, (s0, s1, s2), float(xi), (x, y, t), self.max_iter, self.tol
        )
        return np.array(g), bool(ok)

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        """Eq. (14) by inversion: g_hat (m, m, rad) from s in ``units`` and xi [rad]; :class:`EstimationError` when it
        does not converge."""
        s_metric = self.intr.to_metric(s) if self.units == "pixels" else np.asarray(s, dtype=float)
        g, ok = self.invert(s_metric, xi, self.g_prev)
        if not ok:
            raise EstimationError("pose estimation failed (eq. 14 inversion did not converge)")
        self.g_prev = g
        return g
