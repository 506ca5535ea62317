"""The transverse-function feedback (eqs. 12, 13, 16) and the pan-camera control (eq. 23)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import se2
from .transverse import TransverseFunction


def gain_matrix(K) -> np.ndarray:
    """K from a diagonal (3 numbers) or a full 3x3 list; must be Hurwitz (all eigenvalues in Re < 0)."""
    K = np.asarray(K, dtype=float)
    if K.shape == (3,):
        K = np.diag(K)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3 numbers (diagonal) or a 3x3 matrix, got shape {K.shape}")
    eig = np.linalg.eigvals(K)
    if not np.all(eig.real < 0):
        raise ValueError(f"K must be Hurwitz-stable, eigenvalues {np.round(eig, 6).tolist()}")
    return K


def decay_rate(K: np.ndarray) -> float:
    """k = min(-Re eig K): z = g f(alpha)^-1 decays at least as e^{-k t} in the ideal case (eq. 13)."""
    return float(np.min(-np.linalg.eigvals(K).real))


@dataclass
class ControlOutput:
    v1: float  # m/s
    v2: float  # rad/s
    alpha_dot: float  # rad/s
    z_hat: np.ndarray  # g_hat f(alpha)^-1
    saturated: bool


@dataclass
class TFController:
    """v_bar = C_bar(alpha)^-1 (Ad^X(f(alpha)^-1) X(z_hat)^-1 K z_hat + Ad^X(g_hat^-1) c_r), eqs. (12), (13), (16).

    ``c_r`` is the feed-forward term of eq. (12) (None: unknown, the term is dropped as in eq. (16)). The internal
    state alpha is integrated at the control rate with the commanded alpha_dot (zero-order hold).
    Optional saturation scales the whole v_bar = (v1, v2, alpha_dot) by one factor sigma in (0, 1] so that
    |v1| <= v1_max and |v2| <= v2_max: then C_bar v_bar keeps its direction and eq. (11) gives z_dot = sigma K z
    (without feed-forward), so ||z|| still decreases, only slower.
    """

    tf: TransverseFunction
    K: np.ndarray
    alpha: float = 0.0
    v1_max: float | None = None
    v2_max: float | None = None
    saturated_steps: int = field(default=0, init=False)

    def command(self, g_hat: np.ndarray, c_r: np.ndarray | None = None) -> ControlOutput:
        """The control for the current alpha; does not advance alpha."""
        f = self.tf.f(self.alpha)
        z_hat = se2.compose(g_hat, se2.inverse(f))  # z_hat = g_hat f(alpha)^-1
        v_z = se2.X_inv(z_hat) @ (self.K @ z_hat)  # eq. (13)
        rhs = se2.Ad(se2.inverse(f)) @ v_z
        if c_r is not None:
            rhs = rhs + se2.Ad(se2.inverse(g_hat)) @ np.asarray(c_r, dtype=float)  # feed-forward, eq. (12)
        v1, v2, alpha_dot = np.linalg.solve(self.tf.C_bar(self.alpha), rhs)  # C_bar is square: right-inverse
        scale = 1.0
        if self.v1_max is not None and abs(v1) > self.v1_max:
            scale = min(scale, self.v1_max / abs(v1))
        if self.v2_max is not None and abs(v2) > self.v2_max:
            scale = min(scale, self.v2_max / abs(v2))
        return ControlOutput(scale * v1, scale * v2, scale * alpha_dot, z_hat, scale < 1.0)

    def step(self, g_hat: np.ndarray, dt: float, c_r: np.ndarray | None = None) -> ControlOutput:
        """Compute the control, then integrate alpha over dt (held alpha_dot)."""
        out = self.command(g_hat, c_r)
        if out.saturated:
            self.saturated_steps += 1
        self.alpha = float(se2.wrap_angle(self.alpha + out.alpha_dot * dt))
        return out


@dataclass
class PanControl:
    """v_xi = k_s (s_2 - s_2*) - v_2, eq. (23), in ``track`` mode; ``fixed`` keeps xi = xi*.

    k_s > 0 stabilises m in metric units; in pixels (u = c_x - f_x m) the sign flips. In ``track`` mode the
    command is ``k_s * (s_m - s_m_star) - v2``; ``auto`` gain is k_s = -1 / (d phi_hat_s,2 / d xi) (section VI).
    """

    mode: str
    k_s: float
    s_m_star: float = 0.0
    xi_star: float = 0.0

    def step(self, s_m: float, v2: float) -> float:
        """v_xi [rad/s] from the signal's middle component s_m (scenario units) and the platform yaw rate v2."""
        if self.mode == "fixed":
            return 0.0
        return self.k_s * (s_m - self.s_m_star) - v2
