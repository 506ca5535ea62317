"""Kinematic backend: exact SE(2) integration of robot, pan joint and reference (zero-order hold on commands).

Between control instants the robot's body velocity C v is constant, so g_om(t + dt) = g_om(t) exp(dt C v)
exactly (eqs. 3-4); the reference follows its piecewise-constant c_r the same way, split at segment boundaries.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from tfservo.core.interfaces import Motion
from tfservo.core.types import CommandLimits
from tfservo.laws import kernels, se2, sensor


class KinematicWorld:
    """An ideal unicycle with a pan joint xi_dot = v_xi, and a target moving rigidly with the reference.

    The state is kept in Python floats and advanced by :mod:`tfservo.laws.kernels` (the batch of
    :mod:`tfservo.runner.batch` runs the same lines on arrays).
    """

    def __init__(self, geom: sensor.Geometry, motion: Motion) -> None:
        self.geom = geom
        self.motion: Motion = motion
        self.t = 0.0
        self._g_om: kernels.G = (0.0, 0.0, 0.0)
        self._g_or = np.zeros(3)
        self._xi = 0.0
        self._cmd = (0.0, 0.0, 0.0)
        self._g_tr = (float(geom.g_tr[0]), float(geom.g_tr[1]), float(geom.g_tr[2]))

    @staticmethod
    def _floats(g: np.ndarray) -> kernels.G:
        g = se2.as_g(g)
        return (float(g[0]), float(g[1]), float(g[2]))

    def reset(self, g_or: np.ndarray, g_om: np.ndarray, xi: float) -> None:
        """Place the reference F_r and the robot F_m (poses in F_o), the pan angle xi [rad]; t = 0."""
        self.t = 0.0
        self._g_or = se2.as_g(g_or).copy()
        self._g_om = self._floats(g_om)
        self._xi = float(xi)
        self._cmd = (0.0, 0.0, 0.0)

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold v1 [m/s] along i_m, v2 [rad/s] yaw rate, v_xi [rad/s] pan rate; never limited."""
        self._cmd = (float(v1), float(v2), float(v_xi))

    def advance(self, dt: float) -> None:
        """Integrate dt [s] exactly under the held commands, g_om <- g_om exp(dt C v) (eqs. 3-4); the reference
        follows c_r(t)."""
        o = kernels.SCALAR
        v1, v2, v_xi = self._cmd
        self._g_om = kernels.compose(o, self._g_om, kernels.exp(o, dt * v1, 0.0, dt * v2))
        self._g_or = self.motion.integrate(self._g_or, self.t, dt)
        self._xi += v_xi * dt
        self.t += dt

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """Move the robot to g_om (in F_o) and the pan to xi [rad] instantly."""
        self._g_om = self._floats(g_om)
        self._xi = float(xi)

    def g_om(self) -> np.ndarray:
        """Robot pose F_m in F_o (x [m], y [m], theta [rad])."""
        return np.array(self._g_om)

    def g_or(self) -> np.ndarray:
        """Reference pose F_r in F_o (x [m], y [m], theta [rad])."""
        return self._g_or.copy()

    def xi(self) -> float:
        """Pan angle [rad]."""
        return self._xi

    def odometry(self) -> np.ndarray:
        """Ideal wheels: odometry is exact (the true g_om)."""
        return np.array(self._g_om)

    def command_limits(self) -> CommandLimits | None:
        """None: the ideal unicycle and pan joint follow any command."""
        return None

    def g_ts(self) -> np.ndarray:
        """True camera pose in the target frame: g_ts = g_tr g_rm g_ms(xi)."""
        o = kernels.SCALAR
        g_or = self._g_or
        g = kernels.between(o, (float(g_or[0]), float(g_or[1]), float(g_or[2])), self._g_om)
        return np.array(kernels.g_ts(o, self._g_tr, g, self.geom.d, self.geom.lateral, self._xi))

    def warnings(self) -> Mapping[str, int]:
        """Exact integration raises no warnings."""
        return {}

    def close(self) -> None:
        """Nothing to free."""
