"""The transverse-function feedback (eqs. 12, 13, 16) and the pan-camera control (eq. 23).

Both are plain objects implementing :class:`tfservo.core.interfaces.Controller` and
:class:`tfservo.core.interfaces.PanControl`; :func:`tfservo.runner.adapters.make_tf` makes the registry's
``controller.kind: tf`` from a scenario.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from tfservo.core.types import CommandLimits, ControlOutput
from tfservo.laws import kernels
from tfservo.laws.transverse import TransverseFunction


def gain_matrix(K: ArrayLike) -> np.ndarray:
    """K [1/s] from a diagonal (3 numbers) or a full 3x3 list; must be Hurwitz (all eigenvalues in Re < 0)."""
    K = np.asarray(K, dtype=float)
    if K.shape == (3,):
        K = np.diag(K)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3 numbers (diagonal) or a 3x3 matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K must be finite")
    eig = np.linalg.eigvals(K)
    if not np.all(eig.real < 0):
        raise ValueError(f"K must be Hurwitz-stable, eigenvalues {np.round(eig, 6).tolist()}")
    return K


def decay_rate(K: np.ndarray) -> float:
    """k = min(-Re eig K) [1/s]: z = g f(alpha)^-1 decays at least as e^{-k t} in the ideal case (eq. 13)."""
    return float(np.min(-np.linalg.eigvals(K).real))


@dataclass(frozen=True)
class Saturation:
    """Limits on the platform command, enforced by scaling the whole v_bar = (v1, v2, alpha_dot) by one factor.

    ``v1_max`` [m/s], ``v2_max`` [rad/s]: box limits (None: none); ``wheel_speed_max`` [m/s]: the rim-speed limit
    of a differential drive, ``|v1| + |v2| half_track <= wheel_speed_max``, with ``half_track`` [m] (the robot's
    wheel_radius x wheel_max_speed and track / 2, from its model: the MuJoCo backend's default).
    """

    v1_max: float | None = None  #: forward speed limit [m/s] (None: none)
    v2_max: float | None = None  #: yaw rate limit [rad/s] (None: none)
    wheel_speed_max: float | None = None  #: wheel rim speed limit [m/s] (None: none)
    half_track: float = 0.0  #: half the track width [m]

    @classmethod
    def from_limits(cls, v1_max: float | None, v2_max: float | None, limits: CommandLimits | None) -> Saturation:
        """Box limits plus the wheel-speed limit of ``limits`` (None: no wheel limit)."""
        if limits is None:
            return cls(v1_max, v2_max)
        return cls(v1_max, v2_max, limits.wheel_radius * limits.wheel_max_speed, 0.5 * limits.track_width)

    def scale(self, v1: float, v2: float) -> float:
        """The largest factor in (0, 1] that brings (v1, v2) within every limit."""
        return float(
            kernels.saturation_scale(
                kernels.SCALAR, v1, v2, self.v1_max, self.v2_max, self.wheel_speed_max, self.half_track
            )
        )


@dataclass
class TFController:
    """v_bar = C_bar(alpha)^-1 (Ad^X(f(alpha)^-1) X(z_hat)^-1 K z_hat + Ad^X(g_hat^-1) c_r), eqs. (12), (13), (16).

    ``c_r`` is the feed-forward term of eq. (12) (None: unknown, the term is dropped as in eq. (16)). The internal
    state alpha [rad] is integrated at the control rate with the commanded alpha_dot (zero-order hold).
    ``saturation`` scales the whole v_bar = (v1, v2, alpha_dot) by one factor sigma in (0, 1]: then C_bar v_bar
    keeps its direction and eq. (11) gives z_dot = sigma K z (without feed-forward), so ||z|| still decreases,
    only slower.
    """

    tf: TransverseFunction  #: the transverse function f(alpha)
    K: np.ndarray  #: the Hurwitz gain matrix (3, 3) of eq. (12) [1/s]
    alpha: float = 0.0  #: the internal state alpha [rad]
    saturation: Saturation = field(default_factory=Saturation)  #: the command limits (none by default)

    def __post_init__(self) -> None:
        self._K = tuple(float(k) for k in np.asarray(self.K, dtype=float).ravel())
        self._o = kernels.SCALAR

    def _command(self, g: kernels.GLike, ff: kernels.GLike | None) -> tuple[kernels.Num, ...]:
        """(v1, v2, alpha_dot) of eqs. (12), (13), (16) for the current alpha, saturated (one factor), z_hat, and
        the factor (< 1: saturated), on lanes."""
        o, sat = self._o, self.saturation
        v1, v2, alpha_dot, z = kernels.tf_command(o, self.tf.epsilon, self.tf.eta, self._K, self.alpha, g, ff)
        scale = kernels.saturation_scale(o, v1, v2, sat.v1_max, sat.v2_max, sat.wheel_speed_max, sat.half_track)
        return scale * v1, scale * v2, scale * alpha_dot, z, scale

    def command(self, g_hat: np.ndarray, c_r: np.ndarray | None = None) -> ControlOutput:
        """The control for the current alpha; does not advance alpha (:func:`tfservo.laws.kernels.tf_command`)."""
        g = (float(g_hat[0]), float(g_hat[1]), float(g_hat[2]))
        ff = None if c_r is None else (float(c_r[0]), float(c_r[1]), float(c_r[2]))
        v1, v2, alpha_dot, z, scale = self._command(g, ff)
        return ControlOutput(v1, v2, alpha_dot, np.array(z), self.alpha, scale < 1.0)

    def step(self, g_hat: np.ndarray, dt: float, c_r: np.ndarray | None = None) -> ControlOutput:
        """Compute the control, then integrate alpha over dt [s] (held alpha_dot)."""
        out = self.command(g_hat, c_r)
        self.alpha = kernels.wrap(kernels.SCALAR, self.alpha + out.alpha_dot * dt)
        return out

    # ------------------------------------------------------------------------------ lanes (tfservo.parts.lanes)
    @classmethod
    def batched(cls, parts: Sequence[TFController], index: np.ndarray) -> TFController:
        """N lanes of one law (the same gains and limits), alpha per lane."""
        p = parts[0]
        out = cls(p.tf, p.K, 0.0, p.saturation)
        out._o = kernels.VECTOR
        out.alpha = np.array([q.alpha for q in parts], dtype=float)[index]
        return out

    def lane_step(self, g_hat: kernels.GLike, c_r: kernels.GLike | None, dt: float, run: Any) -> tuple[Any, ...]:
        """(v1, v2, z_hat, alpha, saturated) on lanes; alpha integrated over dt [s] where ``run``."""
        o, alpha = self._o, self.alpha
        v1, v2, alpha_dot, z, scale = self._command(g_hat, c_r)
        new = kernels.wrap(o, alpha + alpha_dot * dt)
        self.alpha = new if run is True else o.where(run, new, alpha)
        return v1, v2, z, alpha, scale < 1.0

    def theory(self) -> Mapping[str, float]:
        """eps_f (Proposition III.1), sigma_min of C_bar (transversality margin) and k = min(-Re eig K)."""
        return {"eps_f": self.tf.eps_f, "sigma_min_C_bar": self.tf.sigma_min, "k": decay_rate(self.K)}


@dataclass
class PanTracker:
    """v_xi = k_s (s_2 - s_2*) - v_2, eq. (23), in ``track`` mode; ``fixed`` keeps xi = xi*.

    k_s > 0 stabilises m in metric units; in pixels (u = c_x - f_x m) the sign flips. In ``track`` mode the
    command is ``k_s * (s_m - s_m_star) - v2``; ``auto`` gain is k_s = -1 / (d phi_hat_s,2 / d xi) (section VI).
    """

    mode: str  #: ``track`` (eq. 23) or ``fixed`` (v_xi = 0)
    k_s: float  #: the gain k_s [rad/s per signal unit]
    s_m_star: float = 0.0  #: m* = s_2*, the middle point's signal at the reference (scenario units)
    xi_star: float = 0.0  #: the pan angle at the reference [rad]

    def step(self, s: np.ndarray, xi: float, v2: float) -> float:
        """v_xi [rad/s] from the signal s (its middle component m, scenario units) and the platform yaw rate v2."""
        return float(self.lane_step((float(s[0]), float(s[1]), float(s[2])), xi, v2))

    @classmethod
    def batched(cls, parts: Sequence[PanTracker], index: np.ndarray) -> PanTracker:
        """N lanes, k_s and s_m* per lane (an ``auto`` gain comes from each member's calibration)."""
        p = parts[0]
        k_s = np.array([q.k_s for q in parts], dtype=float)[index]
        s_m = np.array([q.s_m_star for q in parts], dtype=float)[index]
        return cls(p.mode, k_s, s_m, p.xi_star)

    def lane_step(self, s: kernels.GLike, xi: kernels.Num, v2: kernels.Num) -> kernels.Num:
        """Eq. (23) on lanes: v_xi = k_s (m - m*) - v2 (``track``), 0 (``fixed``)."""
        if self.mode == "fixed":
            return 0.0
        return self.k_s * (s[1] - self.s_m_star) - v2
