"""SE(2) group algebra on ``(..., 3)`` arrays ``(x, y, theta)`` (paper section III-A).

All functions are pure and vectorised over leading batch axes. Angles are radians; the
distance ``norm`` wraps theta to (-pi, pi] (docs/design.rst).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


#: The identity (0, 0, 0) (read-only).
IDENTITY = _frozen(np.zeros(3))


def as_g(g: ArrayLike) -> np.ndarray:
    """Return ``g`` as a float array of shape (..., 3); raise on any other shape."""
    g = np.asarray(g, dtype=float)
    if g.shape[-1:] != (3,):
        raise ValueError(f"an SE(2) element has shape (..., 3), got {g.shape}")
    return g


def wrap_angle(theta: ArrayLike) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    theta = np.asarray(theta, dtype=float)
    w = np.mod(theta + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    return np.where(w == -np.pi, np.pi, w)


def rot(theta: ArrayLike) -> np.ndarray:
    """Rotation matrices R(theta), shape (..., 2, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def compose(g1: ArrayLike, g2: ArrayLike) -> np.ndarray:
    """g1 g2 = (p1 + R(theta1) p2, theta1 + theta2), eq. (1). Theta is not wrapped."""
    g1, g2 = as_g(g1), as_g(g2)
    c, s = np.cos(g1[..., 2]), np.sin(g1[..., 2])
    x = g1[..., 0] + c * g2[..., 0] - s * g2[..., 1]
    y = g1[..., 1] + s * g2[..., 0] + c * g2[..., 1]
    return np.stack(np.broadcast_arrays(x, y, g1[..., 2] + g2[..., 2]), -1)


def inverse(g: ArrayLike) -> np.ndarray:
    """g^-1 = (-R(-theta) p, -theta), eq. (2)."""
    g = as_g(g)
    c, s = np.cos(g[..., 2]), np.sin(g[..., 2])
    x = -(c * g[..., 0] + s * g[..., 1])
    y = -(-s * g[..., 0] + c * g[..., 1])
    return np.stack([x, y, -g[..., 2]], -1)


def between(g_oa: ArrayLike, g_ob: ArrayLike) -> np.ndarray:
    """g_ab = g_oa^-1 g_ob (section III-A)."""
    return compose(inverse(g_oa), g_ob)


def norm(g: ArrayLike) -> np.ndarray:
    """Distance to the identity ||g|| = sqrt(x^2 + y^2 + theta^2), theta wrapped to (-pi, pi]."""
    g = as_g(g)
    return np.sqrt(g[..., 0] ** 2 + g[..., 1] ** 2 + wrap_angle(g[..., 2]) ** 2)


def X(g: ArrayLike) -> np.ndarray:
    """X(g) = blockdiag(R(theta), 1), eq. (5); shape (..., 3, 3)."""
    g = as_g(g)
    out = np.zeros(g.shape[:-1] + (3, 3))
    out[..., :2, :2] = rot(g[..., 2])
    out[..., 2, 2] = 1.0
    return out


def X_inv(g: ArrayLike) -> np.ndarray:
    """X(g)^-1 = X(g)^T."""
    return np.swapaxes(X(g), -1, -2)


def Ad(g: ArrayLike) -> np.ndarray:
    """Ad^X(g) = [[R(theta), (y, -x)'], [0, 1]], eq. (7); maps body velocities of the second frame
    into the first: the body velocity c in F_b seen in F_a is Ad(g_ab) c."""
    g = as_g(g)
    out = X(g)
    out[..., 0, 2] = g[..., 1]
    out[..., 1, 2] = -g[..., 0]
    return out


#: Unicycle input matrix C, eq. (5): body velocity = C v with v = (v1, v2) (read-only).
C = _frozen(np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]))


def _v_coeffs(w: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(sin w / w, (1 - cos w) / w), with no 0/0 and no series branch.

    a = sinc(w / pi) (numpy's sinc handles w = 0 exactly); b is written 2 sin^2(w / 2) / w = sin(w / 2) a(w / 2),
    which keeps full relative precision as w -> 0, where (1 - cos w) / w cancels catastrophically.
    """
    w = np.asarray(w, dtype=float)
    a = np.sinc(w / np.pi)
    b = np.sin(0.5 * w) * np.sinc(w / (2.0 * np.pi))
    return a, b


def exp(xi: ArrayLike) -> np.ndarray:
    """Exponential map: the displacement after unit time at constant body velocity xi = (vx, vy, w).

    For constant body velocity c over a time dt, g(t + dt) = g(t) exp(dt c) exactly (arc of circle).
    """
    xi = as_g(xi)
    a, b = _v_coeffs(xi[..., 2])
    x = a * xi[..., 0] - b * xi[..., 1]
    y = b * xi[..., 0] + a * xi[..., 1]
    return np.stack([x, y, xi[..., 2]], -1)


def log(g: ArrayLike) -> np.ndarray:
    """Inverse of ``exp`` for theta in (-pi, pi] (theta is wrapped first)."""
    g = as_g(g)
    w = wrap_angle(g[..., 2])
    a, b = _v_coeffs(w)
    det = a * a + b * b
    vx = (a * g[..., 0] + b * g[..., 1]) / det
    vy = (-b * g[..., 0] + a * g[..., 1]) / det
    return np.stack([vx, vy, w], -1)


def unicycle_rate(g_om: ArrayLike, v: ArrayLike) -> np.ndarray:
    """d/dt g_om = X(g_om) C v, eqs. (3)-(4); v = (v1 [m/s], v2 [rad/s]) of shape (..., 2)."""
    body = np.asarray(v, dtype=float) @ C.T
    return np.einsum("...ij,...j->...i", X(g_om), body)


def tracking_error_rate(g: ArrayLike, v: ArrayLike, c_r: ArrayLike) -> np.ndarray:
    """d/dt g for g = g_rm and a reference with body velocity c_r, eq. (6):
    g_dot = X(g) (C v - Ad^X(g^-1) c_r)."""
    body = np.asarray(v, dtype=float) @ C.T - np.einsum(
        "...ij,...j->...i", Ad(inverse(g)), np.asarray(c_r, dtype=float)
    )
    return np.einsum("...ij,...j->...i", X(g), body)
