"""Each law on its own against an independent oracle (issue 10 item 1).

The oracles are written here from the paper, not taken from the code under test: SE(2) elements as 3x3 homogeneous
matrices and scipy's ``expm``, the paper's formulas transcribed with explicit matrices (eqs. 5, 7, 9, 10, 12, 13, 15,
16, 23), finite differences, closed forms. Every test here runs in milliseconds, so that ``scripts/mutate`` can run
them for each planted bug; ``scripts/mutate-equivalent.md`` lists what they deliberately do not catch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_close
from scipy.linalg import expm, logm

from tfservo.core.types import CommandLimits, Intrinsics
from tfservo.laws import kernels, se2, sensor
from tfservo.laws.transverse import TransverseFunction
from tfservo.parts import control, estimators
from tfservo.parts.calibration import Calibration
from tfservo.parts.camera import LowPass
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.runner import adapters

S, V = kernels.SCALAR, kernels.VECTOR
RNG = np.random.default_rng(20261214)
#: SE(2) elements with angles on both sides of +-pi and near 0
ELEMENTS = [
    np.array(g) for g in [(0.3, -0.7, 0.4), (-1.2, 0.5, 2.9), (0.8, 1.1, -3.05), (0.0, 0.0, 1e-9), (2.0, -0.1, -1.3)]
]


# ------------------------------------------------------------------------------------------- the oracle's algebra
def H(g) -> np.ndarray:
    """The homogeneous matrix of (x, y, theta): [[R(theta), p], [0, 1]] (section III-A)."""
    x, y, t = g
    return np.array([[math.cos(t), -math.sin(t), x], [math.sin(t), math.cos(t), y], [0.0, 0.0, 1.0]])


def from_H(M: np.ndarray) -> np.ndarray:
    return np.array([M[0, 2], M[1, 2], math.atan2(M[1, 0], M[0, 0])])


def hat(c) -> np.ndarray:
    """The se(2) matrix of a body velocity (vx, vy, w)."""
    vx, vy, w = c
    return np.array([[0.0, -w, vx], [w, 0.0, vy], [0.0, 0.0, 0.0]])


def vee(M: np.ndarray) -> np.ndarray:
    return np.array([M[0, 2], M[1, 2], M[1, 0]])


def X_oracle(g) -> np.ndarray:
    """eq. (5): X(g) = blockdiag(R(theta), 1)."""
    c, s = math.cos(g[2]), math.sin(g[2])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def Ad_oracle(g) -> np.ndarray:
    """Ad(g) c = vee(H(g) hat(c) H(g)^-1), column by column (the definition, not eq. 7's closed form)."""
    Hg = H(g)
    return np.stack([vee(Hg @ hat(e) @ np.linalg.inv(Hg)) for e in np.eye(3)], -1)


def same_pose(a, b, tol=1e-12) -> None:
    assert_close(H(a), H(b), tol)  # compares angles modulo 2 pi


@pytest.mark.parametrize("i", range(len(ELEMENTS)))
def test_se2_group_maps_against_matrices(i):
    """eqs. (1), (2), (5), (7) against 3x3 matrices; numpy and both kernel forms."""
    a, b = ELEMENTS[i], ELEMENTS[(i + 2) % len(ELEMENTS)]
    ab = from_H(H(a) @ H(b))
    same_pose(se2.compose(a, b), ab)
    same_pose(kernels.compose(S, a, b), ab)
    same_pose(np.array(kernels.compose(V, a[:, None], b[:, None]))[:, 0], ab)
    assert_close(se2.compose(a, b)[2], a[2] + b[2], 1e-15)  # theta adds, unwrapped (eq. 1)
    inv = from_H(np.linalg.inv(H(a)))
    same_pose(se2.inverse(a), inv)
    same_pose(kernels.inverse(S, a), inv)
    assert_close(kernels.inverse(S, a)[2], -a[2], 0.0)
    same_pose(kernels.between(S, a, b), from_H(np.linalg.inv(H(a)) @ H(b)))
    same_pose(se2.between(a, b), from_H(np.linalg.inv(H(a)) @ H(b)))
    assert_close(se2.X(a), X_oracle(a), 1e-15)
    assert_close(se2.X_inv(a), np.linalg.inv(X_oracle(a)), 1e-12)
    assert_close(se2.Ad(a), Ad_oracle(a), 1e-12)
    assert_close(se2.rot(a[2]), H(a)[:2, :2], 1e-15)


@pytest.mark.parametrize("theta", [0.0, 0.5, math.pi - 1e-9, math.pi, -math.pi, 3.5, -3.5, 7.0, -10.0, 2 * math.pi])
def test_wrap_and_norm_closed_form(theta):
    """theta wrapped to (-pi, pi] (docs/design.rst): the unique w = theta - 2 pi k in that interval; ||g|| its norm."""
    k = math.ceil((theta - math.pi) / (2 * math.pi))
    w = theta - 2 * math.pi * k
    assert -math.pi < w <= math.pi + 1e-15
    for got in (se2.wrap_angle(theta), kernels.wrap(S, theta), kernels.wrap(V, np.array([theta]))[0]):
        assert_close(got, w, 1e-12)
    g = (0.3, -0.4, theta)
    want = math.sqrt(0.09 + 0.16 + w * w)
    assert_close(se2.norm(g), want, 1e-12)
    assert_close(kernels.norm(S, g), want, 1e-12)


@pytest.mark.parametrize("w", [0.0, 1e-12, 1e-8, 1e-6, 1e-5, 1e-3, 0.7, -2.0, 3.1])
def test_exp_log_against_expm_across_small_angles(w):
    """exp and log against scipy's expm / logm on both sides of every small-angle threshold (numpy and kernels)."""
    c = np.array([0.9, -0.35, w])
    want = from_H(expm(hat(c)))
    assert_close(se2.exp(c), want, 1e-14)
    assert_close(kernels.exp(S, *c), want, 1e-14)
    assert_close(np.array(kernels.exp(V, *(np.array([x]) for x in c)))[:, 0], want, 1e-14)
    same_pose(se2.exp(3.0 * c), from_H(expm(hat(3.0 * c))), 1e-13)  # scale enters exactly, not only to 1st order
    if abs(w) > 1e-7:  # logm is inaccurate for the nearly nilpotent matrix
        assert_close(vee(np.real(logm(H(want)))), c, 1e-9)
    assert_close(se2.log(want), c, 1e-13)


def test_unicycle_and_tracking_error_rates_against_matrix_derivatives():
    """eqs. (3)-(4): d/dt H(g_om) = H(g_om) hat(C v); eq. (6): g = g_or^-1 g_om with g_or moving by c_r."""
    g_om, v, c_r, g_or = ELEMENTS[1], np.array([0.7, -0.4]), np.array([0.3, 0.2, -0.5]), ELEMENTS[4]
    Cv = np.array([v[0], 0.0, v[1]])
    dH = H(g_om) @ hat(Cv)
    assert_close(se2.unicycle_rate(g_om, v), [dH[0, 2], dH[1, 2], v[1]], 1e-12)
    g = from_H(np.linalg.inv(H(g_or)) @ H(g_om))
    # d/dt (H_or^-1 H_om) = -hat(c_r) H_or^-1 H_om + H_or^-1 H_om hat(C v)
    dG = -hat(c_r) @ H(g) + H(g) @ hat(Cv)
    assert_close(se2.tracking_error_rate(g, v, c_r), [dG[0, 2], dG[1, 2], v[1] - c_r[2]], 1e-12)


# --------------------------------------------------------------------------------------- transverse function, eq. (10)
@pytest.mark.parametrize(("eps", "eta"), [(0.3, 1.0), (0.15, 2.5)])
def test_f_df_A_C_bar_transcribed(eps, eta):
    """eq. (10) transcribed; df by central differences; A = X(f)^-1 df (Remark III.1); C_bar = (C, -A), eq. (9)."""
    tf = TransverseFunction(eps, eta)
    for a in (-2.7, -0.4, 0.0, 0.9, 2.2):
        f = np.array([eps * math.sin(a), eps**2 * eta / 4 * math.sin(2 * a), math.atan(eps * eta * math.cos(a))])
        assert_close(tf.f(a), f, 1e-15)
        assert_close(kernels.tf_f(S, eps, eta, a), f, 1e-15)
        h = 1e-6

        def f_of(x):
            return np.array([eps * math.sin(x), eps**2 * eta / 4 * math.sin(2 * x), math.atan(eps * eta * math.cos(x))])

        fd = (f_of(a + h) - f_of(a - h)) / (2 * h)
        assert_close(tf.df(a), fd, 1e-9)
        A = np.linalg.inv(X_oracle(f)) @ fd
        assert_close(tf.A(a), A, 1e-9)
        assert_close(kernels.tf_A(S, eps, eta, a, f[2]), A, 1e-9)
        C_bar = np.array([[1.0, 0.0, -A[0]], [0.0, 0.0, -A[1]], [0.0, 1.0, -A[2]]])
        assert_close(tf.C_bar(a), C_bar, 1e-9)


# ||f||^2 is even in alpha and in alpha -> pi - alpha, so its maximum is often at 0 or +-pi/2 (points of any grid);
# (1.5, 2) and (2, 1) have it inside a grid cell (-128.71 and -117.70 deg), left of the nearest 0.5-deg grid point.
@pytest.mark.parametrize(("eps", "eta"), [(0.3, 1.0), (0.15, 2.5), (0.8, 1.7), (1.5, 2.0), (2.0, 1.0)])
def test_eps_f_and_sigma_min_closed_forms(eps, eta):
    """eps_f = max ||f(alpha)||: a dense search (1e6 points, error < 1e-10) of the transcribed formula; sigma_min of
    C_bar is the smallest singular value over alpha of the transcribed matrix."""
    a = np.linspace(-math.pi, math.pi, 1000001)
    f = np.stack([eps * np.sin(a), eps**2 * eta / 4 * np.sin(2 * a), np.arctan(eps * eta * np.cos(a))], -1)
    tf = TransverseFunction(eps, eta)
    assert_close(tf.eps_f, np.sqrt((f**2).sum(-1)).max(), 1e-10)
    smin = np.linalg.svd(tf.C_bar(np.linspace(-math.pi, math.pi, 20001)), compute_uv=False)[:, -1].min()
    assert_close(tf.sigma_min, smin, 1e-6)


# -------------------------------------------------------------------------------- the controller, eqs. (12), (13), (16)
K_FULL = np.array([[-0.9, 0.2, -0.1], [0.15, -0.6, 0.3], [-0.25, 0.05, -0.8]])  # Hurwitz, every entry distinct


def vbar_oracle(tf, K, alpha, g_hat, c_r):
    """eqs. (12)-(13) transcribed with matrices: v_bar = C_bar^-1 (Ad(f^-1) X(z)^-1 K z + Ad(g^-1) c_r); eq. (16)
    without the c_r term. z = g f(alpha)^-1 by matrices."""
    eps, eta = tf.epsilon, tf.eta
    f = np.array(
        [eps * math.sin(alpha), eps**2 * eta / 4 * math.sin(2 * alpha), math.atan(eps * eta * math.cos(alpha))]
    )
    df = np.array(
        [
            eps * math.cos(alpha),
            eps**2 * eta / 2 * math.cos(2 * alpha),
            -eps * eta * math.sin(alpha) / (1 + (eps * eta * math.cos(alpha)) ** 2),
        ]
    )
    A = np.linalg.inv(X_oracle(f)) @ df
    C_bar = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], -A])
    Hf_inv = np.linalg.inv(H(f))
    z = from_H(H(g_hat) @ Hf_inv)
    rhs = Ad_oracle(from_H(Hf_inv)) @ np.linalg.inv(X_oracle(z)) @ K @ z
    if c_r is not None:
        rhs = rhs + Ad_oracle(from_H(np.linalg.inv(H(g_hat)))) @ c_r
    return np.linalg.solve(C_bar, rhs), z


@pytest.mark.parametrize("ff", [False, True], ids=["eq16", "eq12-feedforward"])
@pytest.mark.parametrize("alpha", [-2.5, 0.0, 0.7, 3.0])
def test_tf_command_against_transcribed_eq12(ff, alpha):
    tf = TransverseFunction(0.3, 1.3)
    g_hat, c_r = np.array([0.45, -0.3, 0.6]), np.array([0.25, -0.15, 0.35])
    want, z = vbar_oracle(tf, K_FULL, alpha, g_hat, c_r if ff else None)
    ctrl = control.TFController(tf, K_FULL, alpha=alpha)
    out = ctrl.command(g_hat, c_r if ff else None)
    assert_close([out.v1, out.v2, out.alpha_dot], want, 1e-12)
    assert_close(out.z_hat, z, 1e-12)
    assert out.alpha == alpha and not out.saturated
    K = tuple(K_FULL.ravel())
    v = kernels.tf_command(V, tf.epsilon, tf.eta, K, np.array([alpha]), g_hat[:, None], c_r[:, None] if ff else None)
    assert_close(np.array(v[:3])[:, 0], want, 1e-12)


def test_step_integrates_alpha_with_the_commanded_rate():
    """alpha(t + dt) = wrap(alpha + dt alpha_dot) (zero-order hold; the command uses the alpha before the step)."""
    tf = TransverseFunction(0.3, 1.0)
    ctrl = control.TFController(tf, np.diag([-0.5, -0.6, -0.7]), alpha=3.1)
    g = np.array([0.6, 0.4, -0.2])
    want, _ = vbar_oracle(tf, np.diag([-0.5, -0.6, -0.7]), 3.1, g, None)
    out = ctrl.step(g, 0.05)
    assert out.alpha == 3.1
    a = 3.1 + 0.05 * want[2]
    assert_close(ctrl.alpha, a - 2 * math.pi * math.ceil((a - math.pi) / (2 * math.pi)), 1e-12)
    assert abs(want[2] * 0.05) > 1e-3  # the step moved alpha


def test_gain_matrix_and_decay_rate_closed_forms():
    assert_close(control.gain_matrix(K_FULL), K_FULL, 0.0)
    assert_close(control.gain_matrix([-1.0, -2.0, -3.0]), np.diag([-1.0, -2.0, -3.0]), 0.0)
    # K = [[-1, 4], [0, -2]] (+ -3): eigenvalues -1, -2, -3 however large the off-diagonal term
    assert control.decay_rate(np.array([[-1.0, 4.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, -3.0]])) == pytest.approx(1.0)
    # a rotation block: eigenvalues -0.4 +- 2i, -0.9
    assert control.decay_rate(np.array([[-0.4, 2.0, 0.0], [-2.0, -0.4, 0.0], [0.0, 0.0, -0.9]])) == pytest.approx(0.4)
    with pytest.raises(ValueError, match="Hurwitz"):
        control.gain_matrix([-1.0, 0.0, -1.0])  # marginal: Re = 0 is not < 0
    with pytest.raises(ValueError, match="3 numbers"):
        control.gain_matrix([-1.0, -1.0])
    with pytest.raises(ValueError, match="finite"):
        control.gain_matrix([-1.0, float("nan"), -1.0])


# ------------------------------------------------------------------------------------------------- saturation
def scale_oracle(v1, v2, v1_max, v2_max, rim_max, half_track):
    """The largest sigma in (0, 1] with |sigma v1| <= v1_max, |sigma v2| <= v2_max, sigma (|v1| + h |v2|) <= rim."""
    cands = [1.0]
    if v1_max is not None and v1 != 0:
        cands.append(v1_max / abs(v1))
    if v2_max is not None and v2 != 0:
        cands.append(v2_max / abs(v2))
    if rim_max is not None and (abs(v1) + half_track * abs(v2)) > 0:
        cands.append(rim_max / (abs(v1) + half_track * abs(v2)))
    return min(cands)


SAT_CASES = [
    # (v1, v2, v1_max, v2_max, rim_max, half_track)
    (1.5, 0.2, 0.5, None, None, 0.0),  # v1 alone binds
    (-1.5, 0.2, 0.5, None, None, 0.0),  # ... with v1 < 0
    (0.1, -2.0, None, 0.8, None, 0.0),  # v2 alone binds
    (0.6, 1.0, None, None, 0.5, 0.25),  # the rim limit alone: 0.6 + 0.25 = 0.85 > 0.5
    (0.6, -1.0, None, None, 0.5, 0.25),
    (2.0, 3.0, 1.0, 1.0, None, 0.0),  # both box limits: v2's is tighter
    (3.0, 2.0, 1.0, 1.0, None, 0.0),  # both box limits: v1's is tighter
    (0.9, 2.5, 1.0, 3.0, 1.2, 0.2),  # all three given, only the rim binds
    (0.2, 0.1, 1.0, 1.0, 1.0, 0.2),  # nothing binds: scale 1
    (0.5, 0.0, 0.5, 0.3, 0.5, 0.2),  # exactly on the limits: scale 1
    (0.0, 0.0, 0.1, 0.1, 0.1, 0.2),  # zero command
    (0.8, 0.1, 0.5, None, None, 0.2),  # |v1| < 1 over a limit < 1: the ratio 0.625, not 0.5 / max(|v1|, 1)
    (0.1, -0.8, None, 0.5, None, 0.2),  # |v2| < 1 over a limit < 1
    (0.4, 0.5, None, None, 0.3, 0.2),  # a rim speed < 1 over a limit < 1
]


@pytest.mark.parametrize("case", SAT_CASES)
def test_saturation_scale_closed_form(case):
    v1, v2, v1_max, v2_max, rim, h = case
    want = scale_oracle(v1, v2, v1_max, v2_max, rim, h)
    sat = control.Saturation(v1_max, v2_max, rim, h)
    assert_close(sat.scale(v1, v2), want, 1e-15)
    got_v = kernels.saturation_scale(V, np.array([v1, -v1]), np.array([v2, v2]), v1_max, v2_max, rim, h)
    assert_close(got_v, [want, want], 1e-15)


def test_saturated_command_is_the_free_one_scaled():
    tf = TransverseFunction(0.3, 1.0)
    g = np.array([-2.0, 1.0, 0.5])
    free = control.TFController(tf, K_FULL * 5).command(g)
    sat = control.Saturation(v1_max=0.4, v2_max=0.9, wheel_speed_max=0.7, half_track=0.3)
    out = control.TFController(tf, K_FULL * 5, saturation=sat).command(g)
    sigma = scale_oracle(free.v1, free.v2, 0.4, 0.9, 0.7, 0.3)
    assert sigma < 1 and out.saturated
    assert_close([out.v1, out.v2, out.alpha_dot], sigma * np.array([free.v1, free.v2, free.alpha_dot]), 1e-12)


def test_saturation_from_the_actuator_limits():
    """rim speed = wheel_radius x wheel_max_speed; half_track = track_width / 2."""
    lim = CommandLimits(wheel_radius=0.05, track_width=0.4, wheel_max_speed=12.0, pan_max_speed=3.0)
    sat = control.Saturation.from_limits(1.0, None, lim)
    assert (sat.v1_max, sat.v2_max) == (1.0, None)
    assert_close([sat.wheel_speed_max, sat.half_track], [0.6, 0.2], 1e-15)
    assert control.Saturation.from_limits(None, 2.0, None) == control.Saturation(None, 2.0)


# ----------------------------------------------------------------------------------------------- pan control, eq. (23)
@pytest.mark.parametrize("k_s", [3.0, -250.0])
def test_pan_tracker_eq23(k_s):
    """v_xi = k_s (s_2 - s_2*) - v_2 in track mode; 0 in fixed mode whatever the signal."""
    s = np.array([0.11, -0.07, -0.2])
    pan = control.PanTracker("track", k_s, s_m_star=0.03, xi_star=0.2)
    assert_close(pan.step(s, 0.5, 0.4), k_s * (-0.07 - 0.03) - 0.4, 1e-12)
    assert_close(pan.step(s, 0.5, -1.3), k_s * (-0.07 - 0.03) + 1.3, 1e-12)
    assert control.PanTracker("fixed", k_s, 0.03).step(s, 0.5, 0.4) == 0.0


# ---------------------------------------------------------------------------------------------- sensor model
GEOM = sensor.Geometry(a=0.3, b=0.2, g_tr=(-2.4, 0.3, 0.15), d=0.45, lateral=0.07)


def phi_s_oracle(g, xi, geom=GEOM):
    """Section IV-A transcribed with matrices: H_ts = H(g_tr) H(g) H(g_ms(xi)); (X, Y, 1) = H_ts^-1 (P, 1); s = Y/X."""
    H_ts = H(geom.g_tr) @ H(g) @ H((geom.d, geom.lateral, xi))
    inv = np.linalg.inv(H_ts)
    pts = [(0.0, geom.a), (geom.b, 0.0), (0.0, -geom.a)]  # L, M, R (docs/design.rst)
    q = [inv @ np.array([px, py, 1.0]) for px, py in pts]
    return np.array([p[1] / p[0] for p in q]), np.array([p[:2] for p in q])


@pytest.mark.parametrize("g, xi", [((0.1, -0.2, 0.15), 0.3), ((-0.5, 0.4, -0.3), -0.2), ((0.0, 0.0, 0.0), 0.0)])
def test_phi_s_points_and_kernels_against_matrices(g, xi):
    s, pts = phi_s_oracle(np.array(g), xi)
    assert_close(sensor.phi_s(g, xi, GEOM), s, 1e-12)
    assert_close(sensor.points_in_camera(GEOM.g_ts(g, xi), GEOM.points_t), pts, 1e-12)
    gts = kernels.g_ts(S, GEOM.g_tr, g, GEOM.d, GEOM.lateral, xi)
    same_pose(gts, from_H(H(GEOM.g_tr) @ H(g) @ H((GEOM.d, GEOM.lateral, xi))))
    assert_close(kernels.points_in_camera(S, gts, [tuple(p) for p in GEOM.points_t]), pts, 1e-12)


def test_jacobians_against_central_differences_of_the_oracle():
    g, xi, h = np.array([0.2, -0.15, 0.25]), 0.35, 1e-6
    J_g, J_xi = sensor.jacobians(g, xi, GEOM)
    for j in range(3):
        e = np.eye(3)[j] * h
        assert_close(J_g[:, j], (phi_s_oracle(g + e, xi)[0] - phi_s_oracle(g - e, xi)[0]) / (2 * h), 1e-8)
    assert_close(J_xi, (phi_s_oracle(g, xi + h)[0] - phi_s_oracle(g, xi - h)[0]) / (2 * h), 1e-8)


def test_intrinsics_closed_form():
    intr = Intrinsics(640, 480, 90.0)
    assert_close(intr.fx, 320.0, 1e-12)  # tan(45 deg) = 1
    assert_close([intr.cx, intr.cy], [320.0, 240.0], 0.0)
    intr60 = Intrinsics(320, 240, 60.0)
    assert_close(intr60.fx, 160.0 / math.tan(math.radians(30.0)), 1e-12)
    assert_close(intr60.half_fov_tan, math.tan(math.radians(30.0)), 1e-15)
    assert_close(intr60.to_pixels([0.1, -0.2]), [160.0 - intr60.fx * 0.1, 160.0 + intr60.fx * 0.2], 1e-12)
    assert_close(intr60.to_metric(intr60.to_pixels([0.1, -0.2])), [0.1, -0.2], 1e-15)
    f = intr60.fx
    assert_close(intr60.camera_matrix(), [[f, 0.0, 160.0], [0.0, f, 120.0], [0.0, 0.0, 1.0]], 1e-12)  # square pixels


# ------------------------------------------------------------------------------------------------ estimators
def test_model_free_eq15_with_xi_away_from_xi_star():
    """g_hat = J_s_g^-1 (s - s* - J_s_xi (xi - xi*)), eq. (15), transcribed; xi != xi* so the pan term counts."""
    J = np.array([[0.8, -0.3, 1.1], [0.2, 0.9, -0.4], [-0.5, 0.35, 0.7]])
    J_xi = np.array([1.2, -0.6, 0.9])
    s_star, xi_star = np.array([0.1, -0.02, -0.13]), 0.25
    cal = Calibration(
        s_star=s_star, xi_star=xi_star, J_s_g=J, J_s_xi=J_xi, residual_rms=0.0, samples=10, source="teleport"
    )
    est = estimators.ModelFreeEstimator(cal)
    s, xi = np.array([0.17, 0.05, -0.2]), -0.4
    want = np.linalg.solve(J, s - s_star - J_xi * (xi - xi_star))
    assert_close(est.estimate(s, xi), want, 1e-12)
    got_v = kernels.model_free(V, tuple(np.linalg.inv(J).ravel()), s_star, J_xi, xi_star, s[:, None], np.array([xi]))
    assert_close(np.array(got_v)[:, 0], want, 1e-12)


@pytest.mark.parametrize("units", ["metric", "pixels"])
def test_model_based_eq14_inverts_the_oracle(units):
    """eq. (14): the estimate is the g whose signal (by the matrix oracle) is the measured one."""
    intr = Intrinsics(640, 480, 90.0)
    g_true, xi = np.array([0.3, -0.25, 0.2]), 0.15
    s, _ = phi_s_oracle(g_true, xi)
    meas = intr.cx - intr.fx * s if units == "pixels" else s
    est = estimators.ModelBasedEstimator(GEOM, intr, units)
    assert_close(est.estimate(meas, xi), g_true, 1e-9)
    assert_close(est.g_prev, g_true, 1e-9)  # the next warm start


# --------------------------------------------------------------------------------------------- low-pass filter
def test_lowpass_exact_discretisation():
    """y' = (x - y) / tau, tau = 1 / (2 pi f_c), with x held: y(t + dt) = x + (y - x) e^{-dt / tau}; the first
    sample initialises the state."""
    lp = LowPass(2.0)
    x0, x1 = np.array([1.0, -2.0, 0.5]), np.array([3.0, 0.0, -1.0])
    assert_close(lp(x0, 0.1), x0, 0.0)
    y = x0.copy()
    for dt in (0.01, 0.05, 0.2):
        y = x1 + (y - x1) * math.exp(-dt * 2 * math.pi * 2.0)
        assert_close(lp(x1, dt), y, 1e-14)
    # step response at t = tau: 1 - 1/e of the way
    lp2 = LowPass(0.5)
    lp2(np.zeros(3), 0.0)
    assert_close(lp2(np.ones(3), 1 / (2 * math.pi * 0.5)), np.full(3, 1 - math.exp(-1.0)), 1e-14)


# ---------------------------------------------------------------------------------------- kinematic world, odometry
class _StillMotion:
    """A reference that does not move (the world's Motion protocol, only what advance needs)."""

    def integrate(self, g_or, t, dt):
        return np.array(g_or, dtype=float)


def test_kinematic_world_integrates_the_unicycle_exactly():
    """Held (v1, v2) for dt: g_om(t + dt) = g_om H-exp(dt hat(C v)) (eqs. 3-4); xi += v_xi dt; odometry exact;
    g_ts = g_tr g g_ms(xi) with g = g_or^-1 g_om."""
    w = KinematicWorld(GEOM, _StillMotion())  # type: ignore[arg-type]
    g_or, g_om0 = np.array([0.5, -0.2, 0.3]), np.array([-1.0, 0.4, -0.6])
    w.reset(g_or, g_om0, 0.1)
    v1, v2, vxi = 0.8, -1.1, 0.3
    w.apply(v1, v2, vxi)
    w.advance(0.2)
    w.advance(0.3)
    want = from_H(H(g_om0) @ expm(0.5 * hat([v1, 0.0, v2])))
    same_pose(w.g_om(), want, 1e-12)
    same_pose(w.odometry(), want, 1e-12)
    assert_close(w.xi(), 0.1 + 0.5 * vxi, 1e-15)
    assert_close(w.t, 0.5, 1e-15)
    g = from_H(np.linalg.inv(H(g_or)) @ H(want))
    same_pose(w.g_ts(), from_H(H(GEOM.g_tr) @ H(g) @ H((GEOM.d, GEOM.lateral, w.xi()))), 1e-12)
    w.teleport(g_om0, -0.2)
    same_pose(w.g_om(), g_om0, 0.0)
    assert w.xi() == -0.2


def test_defaults_of_the_laws():
    """The documented defaults: no saturation, alpha(0) = 0, m* = 0; the rim limit alone with half_track = 0 bounds
    |v1|."""
    tf = TransverseFunction(0.3, 1.0)
    g = np.array([0.4, 0.3, -0.2])
    want, _ = vbar_oracle(tf, K_FULL, 0.0, g, None)
    out = control.TFController(tf, K_FULL).command(g)
    assert_close([out.v1, out.v2, out.alpha_dot], want, 1e-12)
    assert control.Saturation().scale(50.0, -80.0) == 1.0
    assert_close(control.Saturation(wheel_speed_max=0.5).scale(2.0, 3.0), 0.25, 1e-15)  # |v2| costs nothing
    assert_close(control.PanTracker("track", 2.0).step(np.array([0.0, 0.1, 0.0]), 0.0, 0.3), 2.0 * 0.1 - 0.3, 1e-15)


def test_make_tf_takes_the_worlds_actuator_limits():
    """controller.kind tf: the box limits of the scenario and the rim-speed limit of the world's actuators."""
    from types import SimpleNamespace

    scn = scenario_with(controller={"epsilon": 0.2, "eta": 1.5, "K": [-1.0, -0.7, -0.4], "v1_max": 0.8})
    lim = CommandLimits(wheel_radius=0.05, track_width=0.4, wheel_max_speed=12.0, pan_max_speed=3.0)
    world = SimpleNamespace(command_limits=lambda: lim)
    c = adapters.make_tf(SimpleNamespace(scenario=scn, world=world))  # type: ignore[arg-type]
    assert (c.tf.epsilon, c.tf.eta, c.alpha) == (0.2, 1.5, 0.0)
    assert_close(c.K, np.diag([-1.0, -0.7, -0.4]), 0.0)
    sat = c.saturation
    assert (sat.v1_max, sat.v2_max) == (0.8, None)
    assert_close([sat.wheel_speed_max, sat.half_track], [0.05 * 12.0, 0.4 / 2], 1e-15)
    assert adapters.make_tf(SimpleNamespace(scenario=scn, world=None)).saturation == control.Saturation(0.8, None)  # type: ignore[arg-type]


def scenario_with(**sections):
    from tfservo.runner import scenario

    return scenario.from_dict({"name": "laws", **sections})


# ------------------------------------------------------------------------ estimators as the scenario builds them
def _built(*sets):
    from conftest import SCENARIOS

    import tfservo
    from tfservo.runner import scenario

    scn = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["recording.figure=false", *sets])
    return tfservo.build(scn, log=lambda s: None)


def test_model_free_jacobian_scale_multiplies_the_calibrated_jacobian():
    """estimator.jacobian_scale = 2: the same calibration (same seed) with J_s_g doubled, and eq. (18) recomputed
    for it against the model's Jacobian: ||I - (2 J)^-1 J_model||."""
    from tfservo.parts.calibration import model_jacobian

    one, two = _built(), _built("estimator.jacobian_scale=2.0")
    J1, J2 = one.estimator.calibration.J_s_g, two.estimator.calibration.J_s_g
    assert_close(J2, 2.0 * J1, 1e-12)
    J_model = model_jacobian(sensor.Geometry(), Intrinsics(640, 480, 90.0), "metric", 0.0)
    assert_close(two.estimator.calibration.eq18, np.linalg.norm(np.eye(3) - np.linalg.solve(J2, J_model), 2), 1e-12)
    assert abs(two.estimator.calibration.eq18 - 0.5) < 0.05  # J1 ~ J_model, so I - J_model / 2 J1 ~ I / 2


def test_model_free_design_follows_the_camera_noise():
    """A projection camera with noise_px > 0: the calibration is sized for that noise alone (no detection error:
    it is not a rendered camera), as tfservo.parts.calibration.design gives."""
    from tfservo.parts.calibration import design

    sim = _built("camera.noise_px=0.5")
    d = design(0.5, 0.0)
    cal = sim.estimator.calibration
    assert (cal.samples, cal.frames) == (d.samples, d.frames)
    assert_close([cal.dg, cal.dxi], [d.dg, d.dxi], 0.0)
    assert design(0.5, 0.12).dg != d.dg  # the detection error would change the design


def test_model_based_estimator_geometry_from_the_scenario():
    """estimator.model overrides the world's geometry and intrinsics field by field; unset fields are the world's."""
    sim = _built("estimator.kind=model_based", "estimator.model.a=0.3", "estimator.model.fovx_deg=80")
    est = sim.estimator
    assert (est.model.a, est.model.b, est.model.d) == (0.3, 0.25, 0.51)
    assert (est.intr.width, est.intr.fovx_deg) == (640, 80.0)
    assert _built("estimator.kind=model_based").estimator.intr.fovx_deg == 90.0


def test_model_free_needs_the_world_and_camera():
    from types import SimpleNamespace

    for world, camera in ((None, object()), (object(), None)):
        with pytest.raises(ValueError, match="world and camera"):
            adapters.make_model_free(SimpleNamespace(world=world, camera=camera))  # type: ignore[arg-type]


def test_model_based_convergence_is_judged_by_the_residual():
    """After max_iter steps without a step below tol, the estimate is accepted iff |phi_s(g) - s| < 1e-9: two Newton
    steps from 1e-3 away reach ~1e-12 (accepted); one step does not (EstimationError)."""
    intr = Intrinsics(640, 480, 90.0)
    g_true, xi = np.array([0.3, -0.25, 0.2]), 0.15
    s, _ = phi_s_oracle(g_true, xi)
    est = estimators.ModelBasedEstimator(GEOM, intr, "metric", max_iter=2, g_prev=g_true + 1e-3)
    assert_close(est.estimate(s, xi), g_true, 1e-9)
    one = estimators.ModelBasedEstimator(GEOM, intr, "metric", max_iter=1, g_prev=g_true + 1e-3)
    with pytest.raises(estimators.EstimationError, match="converge"):
        one.estimate(s, xi)


def test_model_free_refuses_a_jacobian_beyond_cond_1e12():
    """eq. (15) needs J_s_g^-1: a condition number above 1e12 is refused, just below it is accepted."""
    for cond, ok in ((1.5e12, False), (0.7e12, True)):
        J = np.diag([1.0, 0.5, 1.0 / cond])
        cal = Calibration(np.zeros(3), 0.0, J, np.zeros(3), 0.0, 10, "teleport")
        if ok:
            estimators.ModelFreeEstimator(cal)
        else:
            with pytest.raises(estimators.EstimationError, match="singular"):
                estimators.ModelFreeEstimator(cal)


def test_model_based_documented_defaults():
    """At most 30 Gauss-Newton iterations, converged when a step is shorter than 1e-10 (m and rad), starting at
    g = 0 (the scenario's estimator section passes its own; these are the API's)."""
    est = estimators.ModelBasedEstimator(GEOM, Intrinsics(640, 480, 90.0), "metric")
    assert (est.max_iter, est.tol) == (30, 1e-10)
    assert_close(est.g_prev, np.zeros(3), 0.0)


def test_model_based_step_is_damped_to_half_a_unit():
    """A Gauss-Newton step longer than 0.5 (m, rad) is shortened to 0.5 in the same direction (a far start cannot
    jump past the camera)."""
    intr = Intrinsics(640, 480, 90.0)
    g_true, xi = np.array([0.3, -0.25, 0.2]), 0.15
    s, _ = phi_s_oracle(g_true, xi)
    est = estimators.ModelBasedEstimator(GEOM, intr, "metric", max_iter=1)
    lengths = []
    for g0 in (np.array([-0.8, 0.6, -0.3]), g_true + [0.45, 0.3, 0.2], g_true + [0.2, -0.1, 0.1]):
        J, _ = sensor.jacobians(g0, xi, GEOM)
        full = -np.linalg.solve(J, sensor.phi_s(g0, xi, GEOM) - s)  # the undamped Newton step
        n = np.linalg.norm(full)
        lengths.append(n)
        g1, ok = est.invert(s, xi, g0)
        assert not ok
        assert_close(g1 - g0, full * min(1.0, 0.5 / n), 1e-12)
    assert lengths[0] > 1.0 and 0.5 < lengths[1] < 1.0 and lengths[2] < 0.5  # damped, damped, not damped


def test_model_based_acceptance_needs_every_residual_below_1e9():
    """Without iterations left, a pose is accepted iff max_i |phi_s,i(g) - s_i| < 1e-9."""
    intr = Intrinsics(640, 480, 90.0)
    g, xi = np.array([0.3, -0.25, 0.2]), 0.15
    s, _ = phi_s_oracle(g, xi)
    est = estimators.ModelBasedEstimator(GEOM, intr, "metric", max_iter=0)
    assert est.invert(s, xi, g)[1]
    assert est.invert(s + [0.0, 0.5e-9, 0.0], xi, g)[1]
    assert not est.invert(s + [0.0, 1.5e-9, 0.0], xi, g)[1]  # one component off by 1.5e-9
    assert not est.invert(s + [1e-3, 0.0, 1e-3], xi, g)[1]  # two components off, one exact


def test_kinematic_reset_stops_the_held_command():
    """reset() places the robot at rest: a command held before it does not move the robot after it."""
    w = KinematicWorld(GEOM, _StillMotion())  # type: ignore[arg-type]
    w.reset(np.zeros(3), np.zeros(3), 0.0)
    w.apply(0.5, 0.4, 0.3)
    w.advance(0.1)
    g_om0 = np.array([1.0, -0.5, 0.2])
    w.reset(np.zeros(3), g_om0, 0.25)
    w.advance(0.2)
    assert_close(w.g_om(), g_om0, 0.0)
    assert (w.xi(), w.t) == (0.25, 0.2)


@pytest.mark.parametrize(
    ("backend_file", "sets", "detection"),
    [
        ("mujoco_fig4_pan_fixed_target.yaml", ["camera.noise_px=0.5"], True),  # rendered + noise: + DETECTION_PX
        ("mujoco_fig4_pan_fixed_target.yaml", [], False),  # rendered, no noise: the section V sizes
        ("mujoco_fig4_pan_fixed_target.yaml", ["camera.noise_px=0.5", "camera.sensor=projection"], False),
        ("fig4_pan_fixed_target.yaml", ["camera.noise_px=0.5"], False),  # projection: the noise alone
    ],
)
def test_model_free_design_for_a_rendered_camera(backend_file, sets, detection):
    """The calibration is sized for the camera's noise, plus DETECTION_PX for a rendered camera (camera.sensor, by
    default ``rendered`` on the mujoco backend) when noise is injected; checked on the scenario's choice alone (the
    calibration itself runs through a kinematic world and camera, so nothing renders)."""
    from types import SimpleNamespace

    from conftest import SCENARIOS

    from tfservo.parts.calibration import DETECTION_PX, design
    from tfservo.runner import scenario
    from tfservo.runner.build import geometry, intrinsics

    scn = scenario.load(SCENARIOS / backend_file, overrides=sets)
    kin = _built(*[s for s in sets if "sensor" not in s])
    ctx = SimpleNamespace(
        scenario=scn,
        world=kin.world,
        camera=kin.camera,
        geometry=geometry(scn),
        intrinsics=intrinsics(scn),
        rng=np.random.default_rng(0),
        log=lambda s: None,
        calibration=None,
    )
    kin.world.reset(np.zeros(3), np.zeros(3), 0.0)
    adapters.make_model_free(ctx)  # type: ignore[arg-type]
    c = scn.estimator.calibration
    d = design(scn.camera.noise_px, DETECTION_PX if detection else 0.0, samples=c.samples, dg=c.dg, dxi=c.dxi)
    assert (ctx.calibration.samples, ctx.calibration.frames) == (d.samples, d.frames)
    assert_close([ctx.calibration.dg, ctx.calibration.dxi], [d.dg, d.dxi], 0.0)


def test_transversality_limits():
    """eq. (10) is refused for epsilon <= 0 or eta <= 0 (naming the condition), and when C_bar(alpha) comes closer
    to singular than sigma_min = 1e-6 (here sigma_min ~ eps^2 eta / 2: 1.5e-6 is accepted, 0.8e-6 refused)."""
    from tfservo.laws.transverse import NotTransverseError

    assert (TransverseFunction().epsilon, TransverseFunction().eta) == (0.3, 1.0)
    for eps, eta in ((0.0, 1.0), (0.3, 0.0), (-0.1, 1.0)):
        with pytest.raises(NotTransverseError, match="only for epsilon > 0 and eta > 0"):
            TransverseFunction(eps, eta)
    ok = TransverseFunction(1e-3, 3.0)
    dense = np.linalg.svd(ok.C_bar(np.linspace(-math.pi, math.pi, 2001)), compute_uv=False)[:, -1].min()
    assert 1.2e-6 < dense < 1.8e-6
    with pytest.raises(NotTransverseError, match="singular"):
        TransverseFunction(1e-3, 1.6)


def test_marker_image_area_is_the_ellipse_of_the_sphere():
    """kernels.marker_detected's area test: a sphere of radius R at (X, 0) images to a disc of semi-axis
    b = f_x R / sqrt(X^2 - R^2) [px]; it is detected exactly when pi b^2 reaches the detector's smallest area."""
    fx, R, X = 320.0, 0.03, 2.0
    area = math.pi * (fx * R) ** 2 / (X * X - R * R)  # 72.4 px^2, far inside the 640 x 480 image
    for min_area, seen in ((area * (1 - 1e-9), True), (area * (1 + 1e-9), False)):
        assert bool(kernels.marker_detected(S, X, 0.0, fx, 640.0, 480.0, R, min_area, 1.0)) is seen


@pytest.mark.parametrize("bad", [0, 1, 2])
def test_model_based_stops_on_a_non_finite_signal_component(bad):
    """kernels.model_based (floats): a NaN in any component of s makes that residual non-finite; the solve does
    not move, is not converged and returns its warm start."""
    geom = sensor.Geometry()
    g_true = np.array([-0.4, 0.2, 0.1])
    s = list(sensor.phi_s(g_true, 0.05, geom))
    s[bad] = math.nan
    g0 = (-0.39, 0.21, 0.09)
    g, ok = kernels.model_based(S, kernels.SensorModel.of(geom), tuple(s), 0.05, g0, 20, 1e-10)
    assert not ok and tuple(g) == g0
