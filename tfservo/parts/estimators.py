"""Pose estimators g_hat = psi(s, xi) (section IV-A), selectable by ``estimator.kind`` in a scenario.

- ``model_free``: eq. (15) with Jacobians calibrated through the run's own world and camera (section V, VI);
- ``model_based``: eq. (14), Gauss-Newton inversion of phi_s with the estimator's own copy of the geometry;
- ``true``: the ground truth (ideal runs, Proposition III.1), the one :class:`tfservo.core.interfaces.OracleEstimator`.

The first two see only the signal s and the pan angle xi (:class:`tfservo.core.interfaces.Estimator`); a failure raises
:class:`EstimationError` and the simulation holds the previous estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from tfservo.core.types import Intrinsics
from tfservo.laws import kernels, sensor
from tfservo.parts import lanes
from tfservo.parts.calibration import Calibration, EstimationError

VEC = kernels.VECTOR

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

    @classmethod
    def batched(cls, parts: Sequence[TrueEstimator], index: np.ndarray) -> TrueEstimator:
        """The oracle on N lanes (the loop hands each lane its true g)."""
        return cls()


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
        self._k: tuple[Any, Any, Any, Any] = (
            tuple(self._J_inv.ravel().tolist()), (s0, s1, s2), (j0, j1, j2), float(cal.xi_star)
        )  # fmt: skip
        self._o = kernels.SCALAR

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        """Eq. (15): g_hat of g = g_rm (m, m, rad) from s in the calibration's units and xi [rad]."""
        J_inv, s_star, J_xi, xi_star = self._k
        return np.array(kernels.model_free(kernels.SCALAR, J_inv, s_star, J_xi, xi_star, (s[0], s[1], s[2]), xi))

    @classmethod
    def batched(cls, parts: Sequence[ModelFreeEstimator], index: np.ndarray) -> ModelFreeEstimator:
        """Each lane with its member's calibration (the members of one seed share theirs)."""
        out = cls.__new__(cls)
        out.calibration, out._J_inv = parts[0].calibration, parts[0]._J_inv
        out._o = kernels.VECTOR

        def per_lane(part: int, n: int) -> tuple[Any, ...]:
            return tuple(lanes.lanes_of(VEC, [p._k[part][j] for p in parts], index) for j in range(n))

        xi_star = lanes.lanes_of(VEC, [p._k[3] for p in parts], index)
        out._k = (per_lane(0, 9), per_lane(1, 3), per_lane(2, 3), xi_star)
        return out

    def lane_estimate(self, s: kernels.GLike, xi: kernels.Num, active: Any) -> tuple[kernels.G, Any]:
        """Eq. (15) on lanes; it cannot fail (ok everywhere)."""
        J_inv, s_star, J_xi, xi_star = self._k
        return kernels.model_free(self._o, J_inv, s_star, J_xi, xi_star, s, xi), True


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
        self._o = kernels.SCALAR
        self.failure = "pose estimation failed (eq. 14 inversion did not converge)"  #: a failed solve's message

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
            raise EstimationError(self.failure)
        self.g_prev = g
        return g

    @classmethod
    def batched(cls, parts: Sequence[ModelBasedEstimator], index: np.ndarray) -> ModelBasedEstimator:
        """N lanes of the same model, each warm-started from its own last estimate."""
        p = parts[0]
        out = cls(p.model, p.intr, p.units, p.max_iter, p.tol)
        out._o = kernels.VECTOR
        out.g_prev = np.array([q.g_prev for q in parts], dtype=float)[index].T.copy()  # (3, N)
        return out

    def lane_estimate(self, s: kernels.GLike, xi: kernels.Num, active: Any) -> tuple[kernels.G, Any]:
        """Eq. (14) on lanes from each lane's last estimate; where a solve fails (or ``active`` is false) the lane
        keeps its last estimate and is not ok."""
        o = self._o
        if self.units == "pixels":
            cx, fx = float(self.intr.cx), float(self.intr.fx)
            s = [(cx - s_j) / fx for s_j in s]
        g0 = self.g_prev
        g_prev = (g0[0], g0[1], g0[2]) if o is kernels.VECTOR else tuple(np.asarray(g0, dtype=float).tolist())
        g_new, ok = kernels.model_based(o, self._model, s, xi, g_prev, self.max_iter, self.tol, active)
        g = lanes.select(o, ok, g_new, g_prev)  # a failed solve keeps the last estimate (the next warm start)
        self.g_prev = np.array(g)
        return (g[0], g[1], g[2]), ok
