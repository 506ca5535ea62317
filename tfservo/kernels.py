"""The loop's mathematics written component by component: one source for a single run and for a batch.

Every function takes an :class:`Ops` first (:data:`SCALAR` for Python floats, :data:`VECTOR` for numpy arrays of
shape (N,)) and SE(2) elements as tuples ``(x, y, theta)`` of floats or of (N,) arrays. The same lines of code
thus advance one run (no numpy call per 3-vector: a control step costs a few microseconds) and N runs at once
(:mod:`tfservo.batch`). The numpy-array functions of :mod:`tfservo.se2`, :mod:`tfservo.transverse` and
:mod:`tfservo.sensor` stay the reference implementations these are tested against.

Equation numbers are the paper's; frames as in DESIGN.md (``g`` = g_rm, ``g_ts`` camera in target frame).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

Num = Any  # a float, or a numpy array of shape (N,)
G = tuple[Num, Num, Num]  # an SE(2) element (x, y, theta), as returned
GLike = Sequence[Num]  # an SE(2) element as accepted (a tuple or a list of 3)

PI = math.pi
TWO_PI = 2.0 * math.pi


class Ops:
    """The elementwise functions a kernel uses; :data:`SCALAR` (math on floats) or :data:`VECTOR` (numpy)."""

    sin: Any
    cos: Any
    atan: Any
    sqrt: Any

    @staticmethod
    def sinc(w: Num) -> Num:
        """sin(w) / w, 1 at w = 0."""
        raise NotImplementedError

    @staticmethod
    def where(cond: Any, a: Num, b: Num) -> Num:
        """a where cond, else b."""
        raise NotImplementedError

    @staticmethod
    def minimum(a: Num, b: Num) -> Num:
        """Elementwise min."""
        raise NotImplementedError


class _Scalar(Ops):
    sin, cos, atan, sqrt = math.sin, math.cos, math.atan, math.sqrt

    @staticmethod
    def sinc(w: Num) -> Num:
        return math.sin(w) / w if w != 0.0 else 1.0

    @staticmethod
    def where(cond: Any, a: Num, b: Num) -> Num:
        return a if cond else b

    @staticmethod
    def minimum(a: Num, b: Num) -> Num:
        return a if a < b else b


class _Vector(Ops):
    sin, cos, atan, sqrt = np.sin, np.cos, np.arctan, np.sqrt

    @staticmethod
    def sinc(w: Num) -> Num:
        ws = np.where(w == 0.0, 1.0, w)
        return np.where(w == 0.0, 1.0, np.sin(ws) / ws)

    @staticmethod
    def where(cond: Any, a: Num, b: Num) -> Num:
        return np.where(cond, a, b)

    @staticmethod
    def minimum(a: Num, b: Num) -> Num:
        return np.minimum(a, b)


#: Python floats.
SCALAR: Ops = _Scalar()
#: numpy arrays of shape (N,) (a batch of runs).
VECTOR: Ops = _Vector()


# ------------------------------------------------------------------------------------------------- SE(2)
def wrap(o: Ops, t: Num) -> Num:
    """Angle wrapped to (-pi, pi]."""
    w = (t + PI) % TWO_PI - PI
    return o.where(w == -PI, PI, w)


def compose(o: Ops, a: GLike, b: GLike) -> G:
    """a b = (p_a + R(theta_a) p_b, theta_a + theta_b), eq. (1)."""
    c, s = o.cos(a[2]), o.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def inverse(o: Ops, g: GLike) -> G:
    """g^-1 = (-R(-theta) p, -theta), eq. (2)."""
    c, s = o.cos(g[2]), o.sin(g[2])
    return (-(c * g[0] + s * g[1]), -(-s * g[0] + c * g[1]), -g[2])


def between(o: Ops, a: GLike, b: GLike) -> G:
    """a^-1 b (g_ab from g_oa, g_ob)."""
    return compose(o, inverse(o, a), b)


def norm(o: Ops, g: GLike) -> Num:
    """||g|| = sqrt(x^2 + y^2 + theta^2), theta wrapped (DESIGN.md)."""
    t = wrap(o, g[2])
    return o.sqrt(g[0] * g[0] + g[1] * g[1] + t * t)


def exp(o: Ops, vx: Num, vy: Num, w: Num) -> G:
    """The displacement after unit time at constant body velocity (vx, vy, w) (an arc of circle).

    (sin w / w, (1 - cos w) / w) = (sinc w, sin(w/2) sinc(w/2)): no 0/0 and no cancellation near w = 0.
    """
    a = o.sinc(w)
    b = o.sin(0.5 * w) * o.sinc(0.5 * w)
    return (a * vx - b * vy, b * vx + a * vy, w)


# ------------------------------------------------------------------------------------ transverse function
def tf_f(o: Ops, eps: float, eta: float, alpha: Num) -> G:
    """f(alpha) = (eps sin a, eps^2 eta / 4 sin 2a, atan(eps eta cos a)), eq. (10)."""
    return (eps * o.sin(alpha), eps * eps * eta / 4.0 * o.sin(2.0 * alpha), o.atan(eps * eta * o.cos(alpha)))


def tf_A(o: Ops, eps: float, eta: float, alpha: Num, f_theta: Num) -> G:
    """A(alpha) = X(f(alpha))^-1 df/dalpha (Remark III.1); ``f_theta`` is f(alpha)'s angle."""
    c_a = eps * eta * o.cos(alpha)
    d0 = eps * o.cos(alpha)
    d1 = eps * eps * eta / 2.0 * o.cos(2.0 * alpha)
    d2 = -eps * eta * o.sin(alpha) / (1.0 + c_a * c_a)
    c, s = o.cos(f_theta), o.sin(f_theta)
    return (c * d0 + s * d1, -s * d0 + c * d1, d2)


def tf_command(
    o: Ops,
    eps: float,
    eta: float,
    K: tuple[float, ...],
    alpha: Num,
    g_hat: GLike,
    c_r: GLike | None,
) -> tuple[Num, Num, Num, G]:
    """(v1, v2, alpha_dot, z_hat) of eqs. (12), (13), (16), before saturation.

    z_hat = g_hat f(alpha)^-1; v_bar = C_bar(alpha)^-1 (Ad(f^-1) X(z_hat)^-1 K z_hat + Ad(g_hat^-1) c_r), with
    C_bar = (C -A) solved in closed form: its second row is (0, 0, -A_y), so alpha_dot = -rhs_y / A_y, and
    det C_bar = A_y != 0 is transversality. ``K`` is row-major 3x3; ``c_r`` None drops the feed-forward.
    """
    f = tf_f(o, eps, eta, alpha)
    f_inv = inverse(o, f)
    z = compose(o, g_hat, f_inv)
    kx = K[0] * z[0] + K[1] * z[1] + K[2] * z[2]
    ky = K[3] * z[0] + K[4] * z[1] + K[5] * z[2]
    kt = K[6] * z[0] + K[7] * z[1] + K[8] * z[2]
    cz, sz = o.cos(z[2]), o.sin(z[2])
    vzx, vzy, vzt = cz * kx + sz * ky, -sz * kx + cz * ky, kt  # X(z)^-1 K z, eq. (13)
    # Ad(h) (u, w) = (R(h_t) u + w (h_y, -h_x), w), eq. (7), with h = f^-1
    ch, sh = o.cos(f_inv[2]), o.sin(f_inv[2])
    rx = ch * vzx - sh * vzy + vzt * f_inv[1]
    ry = sh * vzx + ch * vzy - vzt * f_inv[0]
    rt = vzt
    if c_r is not None:  # feed-forward Ad(g_hat^-1) c_r, eq. (12)
        gi = inverse(o, g_hat)
        cg, sg = o.cos(gi[2]), o.sin(gi[2])
        rx = rx + cg * c_r[0] - sg * c_r[1] + c_r[2] * gi[1]
        ry = ry + sg * c_r[0] + cg * c_r[1] - c_r[2] * gi[0]
        rt = rt + c_r[2]
    A = tf_A(o, eps, eta, alpha, f[2])
    alpha_dot = -ry / A[1]
    return rx + A[0] * alpha_dot, rt + A[2] * alpha_dot, alpha_dot, z


def saturation_scale(
    o: Ops, v1: Num, v2: Num, v1_max: float | None, v2_max: float | None, rim_max: float | None, half_track: float
) -> Num:
    """The largest factor in (0, 1] bringing ``|v1| <= v1_max``, ``|v2| <= v2_max`` and the rim speed
    ``|v1| + |v2| half_track <= rim_max`` (None: no such limit)."""
    scale: Num = 1.0 + 0.0 * v1  # shaped like v1
    a1, a2 = abs(v1), abs(v2)
    if v1_max is not None:
        scale = o.where(a1 > v1_max, o.minimum(scale, v1_max / o.where(a1 > 0, a1, 1.0)), scale)
    if v2_max is not None:
        scale = o.where(a2 > v2_max, o.minimum(scale, v2_max / o.where(a2 > 0, a2, 1.0)), scale)
    if rim_max is not None:
        rim = a1 + a2 * half_track
        scale = o.where(rim > rim_max, o.minimum(scale, rim_max / o.where(rim > 0, rim, 1.0)), scale)
    return scale


# ----------------------------------------------------------------------------------------------- sensor
def g_ts(o: Ops, g_tr: GLike, g: GLike, d: float, lateral: float, xi: Num) -> G:
    """g_ts = g_tr g g_ms(xi), g_ms = (d, lateral, xi) (section IV-A)."""
    return compose(o, compose(o, g_tr, g), (d, lateral, xi))


def points_in_camera(o: Ops, g_ts_: GLike, points: Sequence[tuple[float, float]]) -> list[tuple[Num, Num]]:
    """(X, Y) in F_s of each target point (px, py) of F_t: g_st (px, py) with g_st = g_ts^-1 (eqs. 1, 2)."""
    g_st = inverse(o, g_ts_)
    c, s = o.cos(g_st[2]), o.sin(g_st[2])
    return [(g_st[0] + c * px - s * py, g_st[1] + s * px + c * py) for px, py in points]


def marker_detected(
    o: Ops, X: Num, Y: Num, fx: float, width: float, height: float, radius_m: float, min_area_px: float,
    border_px: float,
) -> Num:  # fmt: skip
    """Whether the detector (:mod:`tfservo.vision`) finds a marker sphere of radius ``radius_m`` [m] centred at
    (X, Y) [m] in F_s, at the optical centre's height, in a ``width`` x ``height`` [px] image of focal ``fx`` [px].

    Its image is an ellipse (tfservo.vision's docstring) with minor semi-axis b = f_x R / sqrt(X^2 - R^2) [px] and
    major semi-axis b sqrt(1 + x^2) along u, x = Y / X, centred near u = c_x - f_x x. Detected when the sphere is in
    front (X > R), the ellipse's area pi b^2 sqrt(1 + x^2) is at least ``min_area_px`` and the whole ellipse stays
    ``border_px`` inside the image (the detector refuses blobs touching the border). True/False, or a bool array.
    """
    front = X > radius_m
    Xs = o.where(front, X, 1.0)
    x = Y / Xs
    b2 = (fx * radius_m) ** 2 / o.where(front, X * X - radius_m * radius_m, 1.0)
    e = o.sqrt(1.0 + x * x)
    b = o.sqrt(b2)
    a = b * e
    u = 0.5 * width - fx * x
    return (
        front
        & (PI * b2 * e >= min_area_px)
        & (u - a >= border_px)
        & (u + a <= width - border_px)
        & (b <= 0.5 * height - border_px)
    )


# -------------------------------------------------------------------------------------------- estimator
def model_free(
    o: Ops, J_inv: Sequence[Num], s_star: Sequence[Num], J_xi: Sequence[Num], xi_star: Num, s: GLike, xi: Num
) -> G:
    """g_hat = J_s_g^-1 (s - s* - J_s_xi (xi - xi*)), eq. (15); ``J_inv`` row-major 3x3."""
    dxi = xi - xi_star
    e0 = s[0] - s_star[0] - J_xi[0] * dxi
    e1 = s[1] - s_star[1] - J_xi[1] * dxi
    e2 = s[2] - s_star[2] - J_xi[2] * dxi
    return (
        J_inv[0] * e0 + J_inv[1] * e1 + J_inv[2] * e2,
        J_inv[3] * e0 + J_inv[4] * e1 + J_inv[5] * e2,
        J_inv[6] * e0 + J_inv[7] * e1 + J_inv[8] * e2,
    )
