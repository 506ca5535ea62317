"""The loop's mathematics written component by component: one source for a single run and for a batch.

Every function takes an :class:`Ops` first (:data:`SCALAR` for Python floats, :data:`VECTOR` for numpy arrays of
shape (N,)) and SE(2) elements as tuples ``(x, y, theta)`` of floats or of (N,) arrays. The same lines of code
thus advance one run (no numpy call per 3-vector: a control step costs a few microseconds) and N runs at once
(:mod:`tfservo.runner.batch`). The numpy-array functions of :mod:`tfservo.laws.se2`, :mod:`tfservo.laws.transverse` and
:mod:`tfservo.laws.sensor` stay the reference implementations these are tested against.

Equation numbers are the paper's; frames as in docs/design.rst (``g`` = g_rm, ``g_ts`` camera in target frame).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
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

    @staticmethod
    def isfinite(a: Num) -> Any:
        """Elementwise: neither NaN nor infinite."""
        raise NotImplementedError

    @staticmethod
    def any(a: Any) -> bool:
        """Whether any element is true (a bool for :data:`SCALAR`)."""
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

    @staticmethod
    def isfinite(a: Num) -> Any:
        return math.isfinite(a)

    @staticmethod
    def any(a: Any) -> bool:
        return bool(a)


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

    @staticmethod
    def isfinite(a: Num) -> Any:
        return np.isfinite(a)

    @staticmethod
    def any(a: Any) -> bool:
        return bool(np.any(a))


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
    """||g|| = sqrt(x^2 + y^2 + theta^2), theta wrapped (docs/design.rst)."""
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
    """Whether the detector (:mod:`tfservo.parts.vision`) finds a marker sphere of radius ``radius_m`` [m] centred at
    (X, Y) [m] in F_s, at the optical centre's height, in a ``width`` x ``height`` [px] image of focal ``fx`` [px].

    Its image is an ellipse (tfservo.parts.vision's docstring) with minor semi-axis b = f_x R / sqrt(X^2 - R^2) [px] and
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


@dataclass(frozen=True)
class SensorModel:
    """What phi_s depends on, as floats: the target points in F_t [m], g_tr (m, m, rad), the mount (d, lateral) [m]
    (a :class:`tfservo.laws.sensor.Geometry` flattened for the kernels; see :meth:`of`)."""

    points: tuple[tuple[float, float], ...]  #: L, M, R in F_t [m]
    g_tr: tuple[float, float, float]  #: the reference F_r in the target frame F_t (m, m, rad)
    d: float  #: the camera ahead of F_m's origin along i_m [m]
    lateral: float  #: the camera to the left of F_m's origin [m]

    @classmethod
    def of(cls, geom: Any) -> SensorModel:
        """From a :class:`tfservo.laws.sensor.Geometry`."""
        points = tuple((float(x), float(y)) for x, y in np.asarray(geom.points_t, dtype=float))
        g_tr = (float(geom.g_tr[0]), float(geom.g_tr[1]), float(geom.g_tr[2]))
        return cls(points, g_tr, float(geom.d), float(geom.lateral))


def phi_s_jacobian(o: Ops, model: SensorModel, g: GLike, xi: Num) -> tuple[list[Num], list[Num]]:
    """s = phi_s(g, xi) (metric, Y/X per point; section IV-A) and d phi_s / d g row-major 3x3, analytic.

    A point at p_s = R(-phi) (P - p_h - R(th_h) m) in F_s (h = g_tr g, phi = th_h + xi, m = (d, lateral)):
    dp_s/dp_g = -R(-(th_g + xi)), dp_s/dth_g = -J p_s - J R(-xi) m (J the rotation by +pi/2), and
    ds = (dY - s dX) / X. The numpy reference is :func:`tfservo.laws.sensor.jacobians`.
    """
    pts = points_in_camera(o, g_ts(o, model.g_tr, g, model.d, model.lateral, xi), model.points)
    c, sn = o.cos(g[2] + xi), o.sin(g[2] + xi)
    cx, sx = o.cos(xi), o.sin(xi)
    mx = cx * model.d + sx * model.lateral  # R(-xi) m
    my = -sx * model.d + cx * model.lateral
    s: list[Num] = []
    J: list[Num] = []
    for X, Y in pts:
        s_i = Y / X
        s.append(s_i)
        J.extend(((sn + s_i * c) / X, (s_i * sn - c) / X, (-X - mx - s_i * (Y + my)) / X))
    return s, J


def solve3(o: Ops, A: Sequence[Num], b: Sequence[Num]) -> tuple[G, Num]:
    """(A^-1 b, det A) for a row-major 3x3 ``A`` by the adjugate; where det A = 0 the solution is A^-1 b with
    det replaced by 1 (meaningless: the caller tests det)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    c0, c1, c2 = a4 * a8 - a5 * a7, a5 * a6 - a3 * a8, a3 * a7 - a4 * a6  # cofactors of the first row
    det = a0 * c0 + a1 * c1 + a2 * c2
    inv = 1.0 / o.where(det == 0.0, 1.0, det)
    x0 = (c0 * b[0] + (a2 * a7 - a1 * a8) * b[1] + (a1 * a5 - a2 * a4) * b[2]) * inv
    x1 = (c1 * b[0] + (a0 * a8 - a2 * a6) * b[1] + (a2 * a3 - a0 * a5) * b[2]) * inv
    x2 = (c2 * b[0] + (a1 * a6 - a0 * a7) * b[1] + (a0 * a4 - a1 * a3) * b[2]) * inv
    return (x0, x1, x2), det


#: The largest Gauss-Newton step of :func:`model_based` (m and rad): a far start cannot jump past the camera.
GN_MAX_STEP = 0.5
#: After the last iteration, a solve is accepted when every abs(phi_s(g, xi) - s) is below this.
GN_RESIDUAL_OK = 1e-9
#: With :data:`VECTOR`, once at most this many members are still iterating they finish with :data:`SCALAR`
#: (the same lines): an iteration on arrays costs ~180 us for any N <= 128, on floats ~12 us a member.
GN_SCALAR_TAIL = 12


def model_based(
    o: Ops, model: SensorModel, s: GLike, xi: Num, g0: GLike, max_iter: int, tol: float, active: Any = True
) -> tuple[G, Any]:
    """Eq. (14) by damped Gauss-Newton: solve phi_s(g, xi) = s (metric) for g = g_rm from the warm start ``g0``;
    returns (g, converged).

    Each iteration: r = phi_s(g) - s; a non-finite r fails; step = (d phi_s / d g)^-1 r (a singular Jacobian
    fails); a step longer than :data:`GN_MAX_STEP` is scaled to it; g -= step; converged when the unscaled step is
    shorter than ``tol``. After ``max_iter`` iterations, converged when every abs(r) < :data:`GN_RESIDUAL_OK`. With
    :data:`VECTOR` every member follows this rule on its own (a member that stops keeps its g); with
    :data:`SCALAR` an arithmetic error (a division by X = 0) is a failure, as the non-finite value it makes in
    :data:`VECTOR` is. Members where ``active`` is false are not solved (they keep ``g0``, not converged).
    """
    try:
        return _gauss_newton(o, model, s, xi, g0, max_iter, tol, active)
    except (ZeroDivisionError, OverflowError, ValueError):  # SCALAR only: numpy gives inf / nan instead
        return (g0[0], g0[1], g0[2]), False


def _gauss_newton(
    o: Ops, model: SensorModel, s: GLike, xi: Num, g0: GLike, max_iter: int, tol: float, active: Any
) -> tuple[G, Any]:
    g: G = (g0[0], g0[1], g0[2])
    active = o.isfinite(g[0]) & active  # shaped like the members
    ok: Any = active & False
    for it in range(max_iter):
        if o is VECTOR and np.count_nonzero(active) <= GN_SCALAR_TAIL:  # the few members left: one by one
            return _finish_scalar(model, s, xi, g, ok, np.flatnonzero(active), max_iter - it, tol)
        if not o.any(active):
            return g, ok
        phi, J = phi_s_jacobian(o, model, g, xi)
        r = (phi[0] - s[0], phi[1] - s[1], phi[2] - s[2])
        finite = o.isfinite(r[0]) & o.isfinite(r[1]) & o.isfinite(r[2])
        step, det = solve3(o, J, r)
        moving = active & finite & (det != 0.0)
        n = o.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
        k = o.where(n > GN_MAX_STEP, GN_MAX_STEP / o.where(moving & (n > GN_MAX_STEP), n, 1.0), 1.0)
        g = (
            o.where(moving, g[0] - k * step[0], g[0]),
            o.where(moving, g[1] - k * step[1], g[1]),
            o.where(moving, g[2] - k * step[2], g[2]),
        )
        conv = moving & (n < tol)
        ok = ok | conv
        active = moving & (n >= tol)  # a NaN step is neither: that member has failed
    if o.any(active):  # the iterations ran out: accept a root found to the residual test
        phi, _ = phi_s_jacobian(o, model, g, xi)
        res_ok = active
        for j in range(3):
            r_j = phi[j] - s[j]
            res_ok = res_ok & o.isfinite(r_j) & (abs(r_j) < GN_RESIDUAL_OK)
        ok = ok | res_ok
    return g, ok


def _finish_scalar(
    model: SensorModel, s: GLike, xi: Num, g: G, ok: Any, idx: np.ndarray, iters: int, tol: float
) -> tuple[G, Any]:
    """The Gauss-Newton of members ``idx`` continued with :data:`SCALAR` for the ``iters`` iterations they have left."""
    g_out = tuple(np.array(c, dtype=float) for c in g)
    ok = np.array(ok, dtype=bool)
    xi_a = np.broadcast_to(np.asarray(xi, dtype=float), ok.shape)
    for k in idx.tolist():
        gk, ok_k = model_based(
            SCALAR,
            model,
            (float(s[0][k]), float(s[1][k]), float(s[2][k])),
            float(xi_a[k]),
            (float(g_out[0][k]), float(g_out[1][k]), float(g_out[2][k])),
            iters,
            tol,
        )
        g_out[0][k], g_out[1][k], g_out[2][k] = gk
        ok[k] = ok_k
    return (g_out[0], g_out[1], g_out[2]), ok
