"""The camera signal model of section V: phi(g_ts), phi_s(g, xi), its Jacobians, intrinsics.

Conventions (docs/design.rst): the target points in F_t are L = (0, a), M = (b, 0), R = (0, -a); the planar camera
frame F_s has i_s along the optical axis and j_s to the left; a point at (X, Y) in F_s gives the metric signal
s = Y / X (positive to the left) and the pixel column u = c_x - f_x * s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from tfservo.core.types import Intrinsics
from tfservo.laws import se2

POINT_NAMES = ("L", "M", "R")

#: Radius of the target's marker spheres [m] when a scenario sets none (``target.marker_radius``): the model's
#: (models/scene.xml, default class ``marker``; tests/test_faults.py checks they agree).
DEFAULT_MARKER_RADIUS_M = 0.03
#: The detector's smallest accepted marker image, weighted area sum(w) / 255 [px^2] (``DetectorParams.min_area_px``
#: of :mod:`tfservo.parts.vision`; a sphere's image of radius ~1 px). The projection camera drops smaller markers too.
MIN_MARKER_AREA_PX = 3.0
#: A marker image reaching within this many pixels of the image border is clipped, hence invalid
#: (``DetectorParams.border_px``); the projection camera applies the same margin.
IMAGE_BORDER_PX = 1


@dataclass(frozen=True)
class Geometry:
    """What the signal depends on: target triangle (a, b) [m], the reference g_tr, the camera mount
    g_ms = (d, lateral, xi) [m, m, rad]."""

    a: float = 0.25  #: half base of the triangle: L, R at (0, +-a) in F_t [m]
    b: float = 0.25  #: the apex M at (b, 0) in F_t [m]
    g_tr: tuple[float, float, float] = (-2.5, 0.0, 0.0)  #: the reference F_r in the target frame F_t (m, m, rad)
    d: float = 0.51  #: the camera F_s ahead of F_m's origin along i_m [m]
    lateral: float = 0.0  #: the camera F_s to the left of F_m's origin [m]

    @property
    def points_t(self) -> np.ndarray:
        """L, M, R in F_t, shape (3, 2)."""
        return np.array([[0.0, self.a], [self.b, 0.0], [0.0, -self.a]])

    def g_ms(self, xi: ArrayLike) -> np.ndarray:
        """The camera F_s in the robot frame F_m, (d, lateral, xi) (m, m, rad), for the pan angle ``xi`` [rad]."""
        xi = np.asarray(xi, dtype=float)
        return np.stack(np.broadcast_arrays(self.d, self.lateral, xi), -1)

    def g_ts(self, g: ArrayLike, xi: ArrayLike) -> np.ndarray:
        """g_ts = g_tr g g_ms(xi) (section IV-A)."""
        return se2.compose(se2.compose(np.asarray(self.g_tr), g), self.g_ms(xi))


def points_in_camera(g_ts: ArrayLike, points_t: np.ndarray) -> np.ndarray:
    """Coordinates (X, Y) [m] in F_s of target points given in F_t [m], g_ts = F_s in F_t; shape (..., 3, 2)."""
    g_st = se2.inverse(g_ts)
    return se2.compose(g_st[..., None, :], np.concatenate([points_t, np.zeros((3, 1))], -1))[..., :2]


def phi(g_ts: ArrayLike, points_t: np.ndarray) -> np.ndarray:
    """Metric signal s = (l, m, r) = Y_i / X_i (dimensionless; X forward, Y left in F_s) for points in front of the
    camera, from g_ts (F_s in F_t; m, m, rad) and the points in F_t [m], shape (..., 3)."""
    p = points_in_camera(g_ts, points_t)
    return p[..., 1] / p[..., 0]


def visible(g_ts: ArrayLike, points_t: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Per-point validity: in front of the camera and inside the horizontal field of view."""
    p = points_in_camera(g_ts, points_t)
    front = p[..., 0] > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = np.abs(p[..., 1] / np.where(front, p[..., 0], 1.0)) <= intr.half_fov_tan
    return front & inside


def phi_s(g: ArrayLike, xi: ArrayLike, geom: Geometry) -> np.ndarray:
    """s = phi_s(g, xi) := phi(g_tr g g_ms(xi)) (section IV-A) from g = g_rm (m, m, rad) and the pan angle xi [rad];
    metric units (Y/X), shape (..., 3)."""
    return phi(geom.g_ts(g, xi), geom.points_t)


def jacobians(g: ArrayLike, xi: ArrayLike, geom: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Analytic (J_s_g, J_s_xi) = (d phi_s / d g, d phi_s / d xi) in metric units, shapes (..., 3, 3), (..., 3).

    With h = g_tr g = (p_h, th_h), phi = th_h + xi and q = P - p_h - R(th_h) m, a point is p_s = R(-phi) q.
    Then dp_s/dp_g = -R(-phi) R(th_tr), dp_s/dth_g = -J p_s - R(-phi) R(th_h) J m, dp_s/dxi = -J p_s with
    J the rotation by +pi/2, and ds = (dY - s dX) / X.
    """
    g = se2.as_g(g)
    xi = np.asarray(xi, dtype=float)
    g_tr = np.asarray(geom.g_tr, dtype=float)
    h = se2.compose(g_tr, g)
    g_ts = se2.compose(h, geom.g_ms(xi))
    p_s = points_in_camera(g_ts, geom.points_t)  # (..., 3, 2)
    R_minus_phi = se2.rot(-g_ts[..., 2])  # (..., 2, 2)
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    m = np.array([geom.d, geom.lateral])
    dps_dpg = -R_minus_phi @ se2.rot(g_tr[2])  # (..., 2, 2), same for all points
    Jps = p_s @ J.T  # J p_s per point, (..., 3, 2)
    Rm = np.einsum("...ij,...jk,k->...i", R_minus_phi, se2.rot(h[..., 2]), J @ m)  # (..., 2)
    dps_dth = -Jps - Rm[..., None, :]
    dps_dxi = -Jps
    X, Y = p_s[..., 0], p_s[..., 1]
    s = Y / X

    def ds(dp: np.ndarray) -> np.ndarray:  # dp: (..., 3, 2) -> (..., 3)
        return (dp[..., 1] - s * dp[..., 0]) / X

    dpg = np.broadcast_to(dps_dpg[..., None, :, :], p_s.shape[:-1] + (2, 2))  # (..., 3, 2(out), 2(in))
    J_s_g = np.stack([ds(dpg[..., :, 0]), ds(dpg[..., :, 1]), ds(dps_dth)], -1)
    J_s_xi = ds(dps_dxi)
    return J_s_g, J_s_xi
