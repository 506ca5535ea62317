"""Kinematic backend: exact SE(2) integration of robot, pan joint and reference (zero-order hold on commands).

Between control instants the robot's body velocity C v is constant, so g_om(t + dt) = g_om(t) exp(dt C v)
exactly (eqs. 3-4); the reference follows its piecewise-constant c_r the same way, split at segment boundaries.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from tfservo.core.interfaces import Motion
from tfservo.core.types import CommandLimits
from tfservo.laws import kernels, se2, sensor


class KinematicWorld:
    """An ideal unicycle with a pan joint xi_dot = v_xi, and a target moving rigidly with the reference.

    The state is kept in Python floats and advanced by :mod:`tfservo.laws.kernels`; :meth:`batched` makes one
    world of N lanes (robot poses and pan angles as (N,) arrays, one reference for all) that the same lines advance
    (:mod:`tfservo.parts.lanes`).
    """

    def __init__(self, geom: sensor.Geometry, motion: Motion) -> None:
        self.geom = geom
        self.motion: Motion = motion
        self._o = kernels.SCALAR
        self.t = 0.0
        self._g_om: kernels.G = (0.0, 0.0, 0.0)
        self._g_or = np.zeros(3)
        self._g_or_t: kernels.G = (0.0, 0.0, 0.0)  # the same as floats
        self._g_cache: kernels.G | None = None  # g = g_or^-1 g_om of this state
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
        self._g_or_t = self._floats(self._g_or)
        self._g_om = self._floats(g_om)
        self._g_cache = None
        self._xi = float(xi)
        self._cmd = (0.0, 0.0, 0.0)

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold v1 [m/s] along i_m, v2 [rad/s] yaw rate, v_xi [rad/s] pan rate; never limited."""
        self._cmd = (float(v1), float(v2), float(v_xi))

    def advance(self, dt: float) -> None:
        """Integrate dt [s] exactly under the held commands (:meth:`lane_advance`)."""
        self.lane_advance(*self._cmd, dt)

    # ------------------------------------------------------------------------------ lanes (tfservo.parts.lanes)
    @classmethod
    def batched(cls, parts: Sequence[KinematicWorld], index: np.ndarray) -> KinematicWorld:
        """The worlds ``parts[index[k]]`` as one world of N lanes (they share the geometry and the reference)."""
        w0 = parts[0]
        out = cls(w0.geom, w0.motion)
        out._o = kernels.VECTOR
        out.t, out._g_or, out._g_or_t = w0.t, w0._g_or.copy(), w0._g_or_t
        out._g_om = tuple(np.array([p._g_om[j] for p in parts], dtype=float)[index] for j in range(3))
        out._xi = np.array([p._xi for p in parts], dtype=float)[index]
        return out

    def reset_lanes(self, g_om: kernels.GLike, xi: kernels.Num) -> None:
        """Place the robot of each lane (F_m in F_o) and its pan angle; the reference stays."""
        self._g_om = (g_om[0], g_om[1], g_om[2])
        self._g_cache = None
        self._xi = xi

    def lane_pose(self) -> tuple[kernels.G, kernels.G, kernels.Num, kernels.G]:
        """(g_or, g_om, xi, g = g_or^-1 g_om) on lanes (g_or, shared, as floats)."""
        return self._g_or_t, self._g_om, self._xi, self._g()

    def _g(self) -> kernels.G:
        """g = g_rm = g_or^-1 g_om, computed once per state."""
        g = self._g_cache
        if g is None:
            g = self._g_cache = kernels.between(self._o, self._g_or_t, self._g_om)
        return g

    def lane_g_ts(self) -> kernels.G:
        """The true camera pose in the target frame on lanes: g_ts = g_tr g_rm g_ms(xi)."""
        return kernels.g_ts(self._o, self._g_tr, self._g(), self.geom.d, self.geom.lateral, self._xi)

    def lane_advance(self, v1: kernels.Num, v2: kernels.Num, v_xi: kernels.Num, dt: float) -> None:
        """Integrate dt [s] exactly under (v1, v2, v_xi), g_om <- g_om exp(dt C v) (eqs. 3-4); the reference
        follows c_r(t)."""
        o = self._o
        self._g_om = kernels.compose(o, self._g_om, kernels.exp(o, dt * v1, 0.0, dt * v2))
        self._g_cache = None
        self._g_or = self.motion.integrate(self._g_or, self.t, dt)
        x, y, th = self._g_or.tolist()
        self._g_or_t = (x, y, th)
        self._xi = self._xi + v_xi * dt
        self.t += dt

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """Move the robot to g_om (in F_o) and the pan to xi [rad] instantly."""
        self._g_om = self._floats(g_om)
        self._g_cache = None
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
        return np.array(self.lane_g_ts())

    def warnings(self) -> Mapping[str, int]:
        """Exact integration raises no warnings."""
        return {}

    def close(self) -> None:
        """Nothing to free."""
