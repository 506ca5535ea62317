"""The theory known before a run (sections III-IV): bounds, Assumption IV.1, condition (19), discretisation.

:func:`prior` computes, from a scenario's parts as :func:`tfservo.build` makes them (the model-free estimator
already calibrated), everything the paper's results say before the loop starts; :func:`bound_names` flattens it
into the numbers an ``expect:`` bound may name (:mod:`tfservo.runner.bounds`). :func:`tfservo.analyze` writes the same
with denser sampling, next to a run's measured values.

**Ultimate bound, any Hurwitz K.** With the true pose the control (12)-(13) gives, for z = g f(alpha)^-1
(eq. 11 with X(z) Ad(z^-1) c_r = (v_r + omega_r J p_z, omega_r), J the rotation by +pi/2)::

    dz/dt = K z + w,   w = -(v_r + omega_r J p_z, omega_r)

so ||w|| = ||c_r|| when omega_r = 0. Then ||z|| is ultimately at most ``rho = ||c_r||max int_0^inf ||e^{Ks}||_2 ds``
(:func:`gain_integral`, quadrature with a stated accuracy), and ||g|| = ||z f(alpha)|| <= ||z|| + eps_f (the SE(2)
norm is the Euclidean norm of (p_z + R(theta_z) p_f, theta_z + theta_f), and abs(R p_f) = abs(p_f)). That is
``bound_ideal = eps_f + rho``. For K = -k I the integral is 1/k: Proposition IV.1's eps_f + ||c_r||max / k. For a
non-normal K, min(-Re eig K) is no bound: the integral can be many times 1/k. When the reference also turns
(omega_r != 0) the term omega_r J p_z is harmless if K commutes with the rotation blockdiag(J, 0) (then
||e^{(K - omega J~) s}|| = ||e^{Ks}||, e.g. K = -k I or blockdiag(-k_p I2, -k_theta)); otherwise it is a feedback
of gain abs(omega_r) and the small-gain bound ``rho = ||c_r||max I / (1 - omega_max I)`` holds when omega_max I < 1
(none otherwise). A quadratic Lyapunov bound (P from K'P + PK = -I) is computed beside it for comparison; the
smaller of the two valid bounds is used and ``bound_method`` names it.

**Assumption IV.1.** gamma1(delta) = sup ||g_tilde|| / ||g|| over the ball B(delta), g_tilde = g g_hat^-1, with
g_hat = psi(g) the scenario's estimator evaluated on the exact signal s = phi_s(g, xi) (eq. 14/15) and xi given by
the scenario's pan law at rest (``fixed``: xi = xi*; ``track``: eq. (23) at rest, v2 = 0, keeps the middle point on
s_2 = s_2*); only poses where the whole target is visible count. The sup is taken over a Fibonacci set of
directions times a radius grid (:class:`Sampling`), a lower estimate of the true sup; ``gamma1_sampling_gap`` is the
difference to a quarter of the directions. The model-free estimator is eq. (15) written here from the calibration
(s*, J_hat, J_hat_xi), independently of the loop's kernel.

**Proposition IV.1.** Condition (19) with bound_ideal in place of eps_f + ||c_r||max / k: some delta1 with
gamma1(delta1) < 1, ||g(0)|| < delta1 - 2 eps_f and bound_ideal / (1 - gamma1(delta1)) < delta1. The smallest such
delta1 of the grid gives ``gamma1_prior`` = gamma1(delta1) and ``prop41_prior`` = bound_ideal / (1 - gamma1_prior);
both are None where (19) fails.

**Discretisation.** The largest rotation per control step the law (16) can command, abs(alpha_dot) dt and abs(v2) dt,
over the reachable set: g_hat = psi(g) for ||g|| <= bound_ideal and every alpha, saturation applied (the
transient from g(0) goes farther; ``tfservo analyze --run`` shows a run's measured rotations). Limits:
:data:`ALPHA_STEP_LIMIT`, :data:`YAW_STEP_LIMIT`.
"""

from __future__ import annotations

import copy as _copy
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tfservo.core.interfaces import Motion, OracleEstimator
from tfservo.core.types import Intrinsics
from tfservo.laws import kernels, se2, sensor
from tfservo.parts.control import PanTracker, Saturation, TFController, decay_rate
from tfservo.parts.estimators import ModelBasedEstimator, ModelFreeEstimator
from tfservo.runner.scenario import Scenario

#: Largest alpha step per control step [rad] before the analysis warns. f(alpha) of eq. (10) carries the harmonic
#: sin(2 alpha) in its lateral component f_y, the one that lets the unicycle move sideways; alpha advancing by
#: d_alpha per step moves that harmonic by 2 d_alpha, which aliases at 2 d_alpha = pi. pi/4 keeps at least four
#: samples per period of it (half its Nyquist limit). Measured on the Fig. 5 motion with the true pose
#: (tests/test_analyze.py): eps = 0.05 at 30 Hz (a priori 6.0 rad/step) and 100 Hz (1.8) leave the bound far behind,
#: 300 Hz (0.60) stays within it; eps = 0.1 at 30 Hz (1.7) exceeds it by ~8 %; the paper's eps = 0.3 at 30 Hz: 0.28.
ALPHA_STEP_LIMIT = math.pi / 4
#: Largest platform heading change per control step abs(v2) dt [rad] before the analysis warns: the command is held
#: while the heading turns, so the displacement is made along a chord off the commanded direction by abs(v2) dt / 2;
#: at 0.2 rad that is 0.1 rad (6 deg), a 10 % sideways error of each step's displacement.
YAW_STEP_LIMIT = 0.2
#: The feed-forward values of c_r the discretisation check tries at most (the largest of the motion's).
MAX_CR_VALUES = 16
#: Relative accuracy asked of the quadrature of int_0^inf ||e^{Ks}||_2 ds.
INTEGRAL_RTOL = 1e-6
#: A shell of radius below this multiple of the estimator's bias ||psi(0)|| is left out of gamma1: there the ratio
#: ||g_tilde|| / ||g|| measures the bias (it tends to infinity as g -> 0), not the Jacobian of Assumption IV.1.
BIAS_FLOOR_FACTOR = 10.0
#: An estimate at g = 0 farther than this from 0 [SE(2) norm] is biased: ||g_tilde|| / ||g|| -> infinity as g -> 0,
#: so (17) holds on no ball B(delta1) and condition (19) fails (the paper's eq. (18) assumes psi(0) = 0).
BIAS_TOL = 1e-8
#: The frame rotation blockdiag(J, 0) acting on z = (p, theta) when the reference turns (J: rotation by +pi/2).
J_ROT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Sampling:
    """How densely the ball B(delta) is sampled: ``n_dir`` Fibonacci directions of the unit sphere of
    (x [m], y [m], theta [rad]) times the radii ``SMALL_RADII``, ``n_radii_fine`` uniform on (0, FINE_RADIUS] and
    ``n_radii`` uniform on (FINE_RADIUS, delta_max]; ``n_alpha`` values of alpha [rad] on the circle and
    ``n_dir_disc`` x ``n_radii_disc`` poses for the discretisation. Nothing depends on g(0): the samples of a batch's
    members are the same as their single runs' (:func:`with_initial_error`)."""

    n_dir: int = 256  #: directions for gamma1
    n_radii_fine: int = 60  #: radii for gamma1, uniform on (0, FINE_RADIUS]
    n_radii: int = 40  #: radii for gamma1, uniform on (FINE_RADIUS, delta_max]
    n_alpha: int = 49  #: alpha values for the discretisation check
    n_dir_disc: int = 96  #: directions for the discretisation check
    n_radii_disc: int = 8  #: radii for the discretisation check
    n_dir_gamma2: int = 48  #: directions for gamma2 (finite-difference Jacobians)
    xi_star_curve: bool = False  #: also gamma1 with the pan held at xi* (track mode; for the figure)

    def describe(self) -> str:
        """One line for analysis.json."""
        return (
            f"gamma1: {self.n_dir} Fibonacci directions of the unit sphere of (x [m], y [m], theta [rad]) x "
            f"(radii {', '.join(f'{r:g}' for r in SMALL_RADII)}, {self.n_radii_fine} uniform on (0, {FINE_RADIUS:g}],"
            f" {self.n_radii} uniform on ({FINE_RADIUS:g}, delta_max]), delta_max = max({DELTA_MAX:g}, 2 bound_ideal),"
            f" target visibility required; discretisation: {self.n_dir_disc} directions x {self.n_radii_disc} radii "
            f"x {self.n_alpha} alpha"
        )


#: The sampling :func:`tfservo.build` uses (cheap: a few tens of ms).
BUILD_SAMPLING = Sampling()
#: The sampling ``tfservo analyze`` uses.
DENSE_SAMPLING = Sampling(
    n_dir=2048,
    n_radii_fine=240,
    n_radii=80,
    n_alpha=121,
    n_dir_disc=400,
    n_radii_disc=16,
    n_dir_gamma2=128,
    xi_star_curve=True,
)
#: Radii [SE(2) norm] sampled below the uniform grid, for gamma1 near g = 0 (eq. 18).
SMALL_RADII = (1e-3, 3e-3)
#: The finely sampled part of the radii [SE(2) norm], where Assumption IV.1 usually holds.
FINE_RADIUS = 0.6
#: The smallest delta_max [SE(2) norm] sampled: beyond ||g(0)|| + 2 eps_f = 1.8 of the shipped scenarios.
DELTA_MAX = 2.5


def fibonacci_directions(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors of R^3 (the Fibonacci sphere), shape (n, 3)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / n)
    azim = math.pi * (1.0 + math.sqrt(5.0)) * i
    return np.stack([np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], -1)


# --------------------------------------------------------------------------------------------- gain K
@dataclass(frozen=True)
class GainIntegral:
    """int_0^inf ||e^{Ks}||_2 ds [s] by quadrature: ``value`` is an upper estimate, within ``rel_accuracy``."""

    value: float  #: the integral [s], upper estimate (quadrature + its error estimate + the tail bound)
    rel_accuracy: float  #: (abs(I_2n - I_n) + tail) / I_2n, trapezoid on n and 2n intervals of [0, horizon]
    horizon_s: float  #: T [s] with ||e^{KT}|| <= 1e-9; the tail beyond is at most ||e^{KT}|| I / (1 - ||e^{KT}||)
    intervals: int  #: 2n, the intervals of the finer quadrature
    peak: float  #: max_s ||e^{Ks}||_2 (>= 1; 1 for a normal K)
    times: tuple[float, ...]  #: the grid s_j [s] (every 8th point), for transients
    norms: tuple[float, ...]  #: ||e^{K s_j}||_2 on that grid


def _expm_norms(K: np.ndarray, T: float, n: int) -> np.ndarray:
    """||e^{K s}||_2 at s = j T / n, j = 0..n (products of e^{K T/n}, re-anchored by expm every 256 steps)."""
    import scipy.linalg  # here: importing tfservo stays free of scipy.linalg

    h = T / n
    step = scipy.linalg.expm(K * h)
    mats = np.empty((n + 1, 3, 3))
    E = np.eye(3)
    for j in range(n + 1):
        if j % 256 == 0:
            E = scipy.linalg.expm(K * (j * h))
        mats[j] = E
        E = E @ step
    return np.linalg.norm(mats, 2, axis=(1, 2))


@functools.lru_cache(maxsize=64)
def _gain_integral(K_flat: tuple[float, ...], rtol: float) -> GainIntegral:
    import scipy.linalg

    K = np.array(K_flat).reshape(3, 3)
    k = decay_rate(K)
    T = 10.0 / k
    while np.linalg.norm(scipy.linalg.expm(K * T), 2) > 1e-9:
        T *= 1.5
    tail_frac = float(np.linalg.norm(scipy.linalg.expm(K * T), 2))
    n = 2048
    while True:
        fine = _expm_norms(K, T, 2 * n)
        h = T / (2 * n)
        i_fine = h * (fine.sum() - 0.5 * (fine[0] + fine[-1]))
        coarse = fine[::2]
        i_coarse = 2 * h * (coarse.sum() - 0.5 * (coarse[0] + coarse[-1]))
        quad_err = abs(i_fine - i_coarse)
        tail = tail_frac * i_fine / (1.0 - tail_frac)
        rel = (quad_err + tail) / i_fine
        if rel <= rtol or n >= 2**17:
            break
        n *= 2
    ts = np.linspace(0.0, T, 2 * n + 1)
    return GainIntegral(
        value=float(i_fine + quad_err + tail),
        rel_accuracy=float(rel),
        horizon_s=float(T),
        intervals=2 * n,
        peak=float(fine.max()),
        times=tuple(ts[::8].tolist()),
        norms=tuple(fine[::8].tolist()),
    )


def gain_integral(K: np.ndarray, rtol: float = INTEGRAL_RTOL) -> GainIntegral:
    """int_0^inf ||e^{Ks}||_2 ds [s] for a Hurwitz K [1/s] (:class:`GainIntegral`; cached per K).

    Trapezoid rule on [0, T] with n, then 2n intervals (doubling n until the relative accuracy is ``rtol``);
    ||e^{K(T+s)}|| <= ||e^{KT}|| ||e^{Ks}|| bounds the tail beyond T by ||e^{KT}|| I / (1 - ||e^{KT}||).
    """
    return _gain_integral(tuple(float(v) for v in np.asarray(K, dtype=float).ravel()), float(rtol))


def commutes_with_rotation(K: np.ndarray) -> bool:
    """Whether K commutes with blockdiag(J, 0): K = blockdiag(a I2 + b J, c), e.g. -k I3 (then a turning
    reference leaves ||e^{(K - omega J~) s}|| = ||e^{Ks}||)."""
    K = np.asarray(K, dtype=float)
    return bool(np.linalg.norm(K @ J_ROT - J_ROT @ K) <= 1e-12 * (1.0 + np.linalg.norm(K)))


def lyapunov_rho(K: np.ndarray, cr_max: float, omega_max: float) -> float | None:
    """Ultimate bound on ||z|| from V = z'Pz, K'P + PK = -I: sqrt(cond P) 2 ||P|| cr_max / a with
    a = 1 - 2 omega_max ||sym(P J~)|| (the turning reference's term); None when a <= 0."""
    import scipy.linalg

    K = np.asarray(K, dtype=float)
    P = scipy.linalg.solve_continuous_lyapunov(K.T, -np.eye(3))
    P = 0.5 * (P + P.T)
    lam = np.linalg.eigvalsh(P)
    PJ = P @ J_ROT
    a = 1.0 - 2.0 * omega_max * float(np.linalg.norm(0.5 * (PJ + PJ.T), 2))
    if a <= 0:
        return None
    return float(math.sqrt(lam[-1] / lam[0]) * 2.0 * lam[-1] * cr_max / a)


def motion_stats(motion: Motion, duration: float) -> tuple[float, float, np.ndarray]:
    """(||c_r||max [m/s, rad/s mixed as in docs/design.rst], max abs(omega_r) [rad/s], distinct c_r values (m, 3)) over
    [0, duration]: exact for constant segments, sampled (2001 points a segment) for varying ones; at most
    :data:`MAX_CR_VALUES` values are returned, the largest."""
    cr_max = float(motion.cr_max(duration))
    vals = []
    for seg in motion.segments(duration):
        if seg.c_r is not None:
            vals.append(np.asarray(seg.c_r, dtype=float))
        else:
            ts = np.linspace(seg.t0, seg.t1, 2001)[:-1]
            vals.extend(np.asarray(motion.c_r(float(t)), dtype=float) for t in ts)
    arr = np.unique(np.round(np.array(vals).reshape(-1, 3), 12), axis=0) if vals else np.zeros((1, 3))
    omega_max = float(np.abs(arr[:, 2]).max())
    if len(arr) > MAX_CR_VALUES:  # a varying c_r: keep the largest ones (the feed-forward's worst cases)
        arr = arr[np.argsort(-np.linalg.norm(arr, axis=1))[:MAX_CR_VALUES]]
    return cr_max, omega_max, arr


def ultimate_bound(
    K: np.ndarray, eps_f: float, cr_max: float, omega_max: float, *, cancelled: bool = False
) -> dict[str, Any]:
    """The ideal-case ultimate bound on ||g|| (module docstring): ``bound_ideal`` = eps_f + rho [SE(2) norm],
    rho by the integral or the Lyapunov bound, whichever is smaller (``bound_method``); None where neither holds.
    ``cancelled``: the feed-forward of eq. (12) with the true pose removes w (rho = 0)."""
    K = np.asarray(K, dtype=float)
    gi = gain_integral(K)
    commutes = commutes_with_rotation(K)
    cr_eff = 0.0 if cancelled else cr_max
    om_eff = 0.0 if (cancelled or commutes) else omega_max
    rho_int: float | None
    if om_eff * gi.value < 1.0:
        rho_int = cr_eff * gi.value / (1.0 - om_eff * gi.value)
    else:
        rho_int = None
    rho_lyap = lyapunov_rho(K, cr_eff, 0.0 if cancelled else omega_max)
    # the integral unless the Lyapunov bound is smaller by more than the quadrature's accuracy (x 10)
    rho: float | None
    if rho_int is not None and (rho_lyap is None or rho_int <= rho_lyap * (1.0 + 10.0 * INTEGRAL_RTOL)):
        rho, method = rho_int, "integral"
    elif rho_lyap is not None:
        rho, method = rho_lyap, "lyapunov"
    else:
        rho, method = None, "none"
    k = decay_rate(K)
    return {
        "K": K.tolist(),
        "eig_K": [[float(e.real), float(e.imag)] for e in np.linalg.eigvals(K)],
        "k": k,
        "normal": bool(np.linalg.norm(K @ K.T - K.T @ K) <= 1e-12 * (1.0 + np.linalg.norm(K) ** 2)),
        "commutes_with_rotation": commutes,
        "int_expK": gi.value,
        "int_expK_rel_accuracy": gi.rel_accuracy,
        "int_expK_horizon_s": gi.horizon_s,
        "int_expK_intervals": gi.intervals,
        "expK_peak": gi.peak,
        "one_over_k": 1.0 / k,
        "cr_max": cr_max,
        "omega_max": omega_max,
        "feedforward_cancels": cancelled,
        "small_gain": om_eff * gi.value,
        "rho_integral": rho_int,
        "rho_lyapunov": rho_lyap,
        "rho": rho,
        "bound_method": method,
        "bound_ideal": None if rho is None else eps_f + rho,
        "bound_integral": None if rho_int is None else eps_f + rho_int,
        "bound_lyapunov": None if rho_lyap is None else eps_f + rho_lyap,
        "eps_bar_paper": eps_f + cr_max / k,
    }


def transient(K: np.ndarray, z0_norm: float, t: float) -> float:
    """sup over s >= t of ||e^{Ks}||_2, times ||z(0)||: what is left of the initial condition at t [s] (ideal case).

    On the quadrature grid; beyond its horizon T, ||e^{Ks}|| <= peak ||e^{KT}|| <= peak 1e-9."""
    gi = gain_integral(K)
    ts, ns = np.asarray(gi.times), np.asarray(gi.norms)
    beyond = gi.peak * 1e-9
    sel = ts >= t - 1e-12
    return max(float(ns[sel].max()) if np.any(sel) else 0.0, beyond) * z0_norm


# ------------------------------------------------------------------------------------------ estimator
@dataclass
class EstimatorMap:
    """g -> g_hat = psi(g) for arrays of g (N, 3) [m, m, rad]: the scenario's sensor (phi_s, exact projection), its
    pan law at rest and its estimator. ``kind``: ``true``, ``model_free``, ``model_based``."""

    kind: str  #: which estimator
    geometry: sensor.Geometry  #: the world's geometry (the sensor)
    intrinsics: Intrinsics  #: the world's camera
    units: str  #: the signal's units, ``metric`` or ``pixels``
    xi_star: float  #: xi* [rad]
    track: bool  #: the pan law: True keeps the middle point on s_m* (eq. 23 at rest), False holds xi = xi*
    s_m_star_metric: float  #: s_2* in metric units (Y/X)
    estimate_fn: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]  #: (s, xi) -> (g_hat, ok)

    def pan_at_rest(self, g: np.ndarray) -> np.ndarray:
        """xi [rad] of the pan law at rest for each g: xi* (fixed), or the angle that puts M on s_m* (track)."""
        g = np.atleast_2d(g)
        xi0 = np.full(len(g), self.xi_star)
        if not self.track:
            return xi0
        # the pan turns F_s about its own origin: M's bearing in F_s changes by -d xi, so one step is exact
        p = sensor.points_in_camera(self.geometry.g_ts(g, xi0), self.geometry.points_t)[:, 1, :]
        bearing = np.arctan2(p[:, 1], p[:, 0])
        return xi0 + bearing - math.atan(self.s_m_star_metric)

    def signal(self, g: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, visible): s = phi_s(g, xi) in the scenario's units, and whether all three points are in front of the
        camera and within its field of view (as :func:`tfservo.laws.sensor.phi_s` and
        :func:`tfservo.laws.sensor.visible`)."""
        p = sensor.points_in_camera(self.geometry.g_ts(g, xi), self.geometry.points_t)
        X, Y = p[..., 0], p[..., 1]
        front = X > 1e-6
        s = Y / X
        vis = np.all(front & (np.abs(Y / np.where(front, X, 1.0)) <= self.intrinsics.half_fov_tan), -1)
        return (self.intrinsics.to_pixels(s) if self.units == "pixels" else s), vis

    def __call__(self, g: np.ndarray, *, xi_fixed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(g_hat (N, 3), usable (N,)): usable = target visible and the estimate found (finite)."""
        g = np.atleast_2d(np.asarray(g, dtype=float))
        if self.kind == "true":
            return g.copy(), np.ones(len(g), dtype=bool)
        xi = np.full(len(g), self.xi_star) if xi_fixed else self.pan_at_rest(g)
        with np.errstate(all="ignore"):
            s, vis = self.signal(g, xi)
            g_hat, ok = self.estimate_fn(s, xi)
        usable = ok & vis & np.all(np.isfinite(g_hat), -1)
        return g_hat, usable


def _model_free_fn(est: ModelFreeEstimator) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Eq. (15) from the calibration, written here (not the loop's kernel)."""
    cal = est.calibration
    J_inv = np.linalg.inv(cal.J_s_g)

    def fn(s: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = s - cal.s_star - np.outer(xi - cal.xi_star, cal.J_s_xi)
        return e @ J_inv.T, np.ones(len(s), dtype=bool)

    return fn


def _model_based_fn(
    est: ModelBasedEstimator, units: str
) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Eq. (14) by the estimator's damped Gauss-Newton (steps <= 0.5), vectorised, from a cold start g = 0."""

    def fn(s: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s_m = est.intr.to_metric(s) if units == "pixels" else s
        g = np.zeros((len(s), 3))
        done = np.zeros(len(s), dtype=bool)
        for _ in range(est.max_iter):
            act = ~done
            if not act.any():
                break
            r = sensor.phi_s(g[act], xi[act], est.model) - s_m[act]
            J, _ = sensor.jacobians(g[act], xi[act], est.model)
            bad = ~np.all(np.isfinite(r), -1) | ~np.all(np.isfinite(J), (-2, -1))
            J[bad] = np.eye(3)
            r[bad] = 0.0
            try:
                step = np.linalg.solve(J, r[..., None])[..., 0]
            except np.linalg.LinAlgError:  # a singular Jacobian somewhere: those poses fail, the others go on
                sing = np.abs(np.linalg.det(J)) < 1e-14
                J[sing] = np.eye(3)
                step = np.linalg.solve(J, r[..., None])[..., 0]
                bad |= sing
            n = np.linalg.norm(step, axis=-1)
            step *= np.minimum(1.0, 0.5 / np.maximum(n, 1e-300))[:, None]
            g[act] -= step
            idx = np.nonzero(act)[0]
            done[idx[n < est.tol]] = True
            g[idx[bad]] = np.nan
            done[idx[bad]] = True
        r = sensor.phi_s(g, xi, est.model) - s_m
        ok = np.all(np.isfinite(r), -1) & (np.max(np.abs(r), -1) < 1e-9)
        return g, ok

    return fn


def estimator_map(
    scn: Scenario,
    estimator: object,
    pan: object,
    geometry: sensor.Geometry,
    intrinsics: Intrinsics,
) -> EstimatorMap | None:
    """The :class:`EstimatorMap` of a built scenario's parts; None for an estimator of unknown structure."""
    units = scn.camera.units
    track = isinstance(pan, PanTracker) and pan.mode == "track"
    m_star = float(pan.s_m_star) if isinstance(pan, PanTracker) else 0.0
    if units == "pixels":
        m_star = float(intrinsics.to_metric(m_star))
    xi_star = float(scn.camera.pan.xi_star)
    fn: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    if isinstance(estimator, OracleEstimator):
        kind = "true"

        def fn(s: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            raise AssertionError("the oracle needs no signal")

    elif isinstance(estimator, ModelFreeEstimator):
        kind, fn = "model_free", _model_free_fn(estimator)
    elif isinstance(estimator, ModelBasedEstimator):
        kind, fn = "model_based", _model_based_fn(estimator, units)
    else:
        return None
    return EstimatorMap(kind, geometry, intrinsics, units, xi_star, track, m_star, fn)


def _ratio(g: np.ndarray, g_hat: np.ndarray) -> np.ndarray:
    """||g g_hat^-1|| / ||g|| (Assumption IV.1)."""
    return se2.norm(se2.compose(g, se2.inverse(g_hat))) / np.maximum(se2.norm(g), 1e-300)


def jacobian(psi: EstimatorMap, g: np.ndarray, h: float = 1e-5, *, xi_fixed: bool = False) -> np.ndarray:
    """d psi / d g at each g (N, 3) by central differences of step ``h`` [m, rad]; shape (N, 3, 3)."""
    g = np.atleast_2d(g)
    out = np.empty((len(g), 3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        gp, _ = psi(g + d, xi_fixed=xi_fixed)
        gm, _ = psi(g - d, xi_fixed=xi_fixed)
        out[:, :, j] = (gp - gm) / (2 * h)
    return out


def gamma1_curve(
    psi: EstimatorMap, delta_max: float, sampling: Sampling, *, floor: float = 0.0, xi_fixed: bool = False
) -> dict[str, Any]:
    """gamma1(delta) = sup over the sampled B(delta) (||g|| >= ``floor``) of ||g_tilde|| / ||g||, visible poses
    only: ``delta`` [SE(2) norm], ``gamma1``, ``shell`` (the max on each shell), ``gap`` (full minus a quarter of
    the directions, the sampling's resolution), ``visible_fraction`` per shell. Nondecreasing in delta."""
    fine = np.linspace(0.0, min(FINE_RADIUS, delta_max), sampling.n_radii_fine + 1)[1:]
    coarse = np.linspace(fine[-1], delta_max, sampling.n_radii + 1)[1:] if delta_max > fine[-1] else np.zeros(0)
    radii = np.concatenate([[r for r in SMALL_RADII if r < fine[0]], fine, coarse])
    dirs = fibonacci_directions(sampling.n_dir)
    g = (radii[:, None, None] * dirs[None]).reshape(-1, 3)
    g_hat, usable = psi(g, xi_fixed=xi_fixed)
    ratio = np.where(usable, _ratio(g, g_hat), np.nan).reshape(len(radii), len(dirs))
    ratio[radii < floor] = np.nan
    with np.errstate(all="ignore"):
        shell = np.array([np.nanmax(r) if np.any(np.isfinite(r)) else np.nan for r in ratio])
        quarter = np.array([np.nanmax(r[::4]) if np.any(np.isfinite(r[::4])) else np.nan for r in ratio])
    vis = usable.reshape(len(radii), len(dirs)).mean(-1)
    gamma1 = np.fmax.accumulate(np.where(np.isfinite(shell), shell, -np.inf))
    gamma1 = np.where(np.isfinite(gamma1), gamma1, np.nan)
    q = np.fmax.accumulate(np.where(np.isfinite(quarter), quarter, -np.inf))
    # the sampling's resolution where Assumption IV.1 can hold (gamma1 < 1): full minus a quarter of the directions
    rel = np.isfinite(gamma1) & np.isfinite(q) & (gamma1 < 1)
    gap = float(np.max(gamma1[rel] - q[rel])) if np.any(rel) else None
    return {
        "delta": radii.tolist(),
        "gamma1": [None if not np.isfinite(v) else float(v) for v in gamma1],
        "shell": [None if not np.isfinite(v) else float(v) for v in shell],
        "visible_fraction": vis.tolist(),
        "gap": gap,
    }


def gamma1_at(curve: dict[str, Any], delta: float, *, key: str = "gamma1") -> float | None:
    """gamma1 (or ``key``) at the smallest sampled radius >= ``delta`` (a sup over a ball at least as large); None
    past the sampled range or where nothing was visible."""
    d = np.asarray(curve["delta"])
    idx = np.nonzero(d >= delta - 1e-12)[0]
    if not len(idx):
        return None
    v = curve[key][int(idx[0])]
    return None if v is None else float(v)


def crossing(curve: dict[str, Any], level: float = 1.0) -> float | None:
    """The largest delta with gamma1(delta) < ``level`` (linear interpolation between the sampled radii); None if
    gamma1 >= level already on the first shell; the last radius if it never reaches it."""
    d = np.asarray(curve["delta"])
    g1 = np.array([np.nan if v is None else v for v in curve["gamma1"]])
    ok = np.isfinite(g1)
    d, g1 = d[ok], g1[ok]
    if not len(d) or g1[0] >= level:
        return None
    above = np.nonzero(g1 >= level)[0]
    if not len(above):
        return float(d[-1])
    j = int(above[0])
    return float(d[j - 1] + (level - g1[j - 1]) * (d[j] - d[j - 1]) / (g1[j] - g1[j - 1]))


# -------------------------------------------------------------------------------------- discretisation
def discretisation(
    controller: TFController,
    g_hat: np.ndarray,
    rate_hz: float,
    sampling: Sampling,
    c_r: np.ndarray | None,
) -> dict[str, Any]:
    """max abs(alpha_dot) dt and abs(v2) dt [rad/step] (and abs(v1) [m/s]) that eq. (16) commands at the given g_hat
    (N, 3) for every sampled alpha, saturation applied; ``c_r`` (m, 3): the feed-forward values, or None."""
    o = kernels.VECTOR
    tf, sat = controller.tf, controller.saturation
    K = tuple(float(v) for v in np.asarray(controller.K, dtype=float).ravel())
    alphas = np.linspace(-math.pi, math.pi, sampling.n_alpha, endpoint=False)
    gh = np.repeat(g_hat, len(alphas), axis=0)
    al = np.tile(alphas, len(g_hat))
    worst = {"alpha_step": 0.0, "yaw_step": 0.0, "v1_max": 0.0}
    for c in [None] if c_r is None else list(c_r):
        ff = None if c is None else (float(c[0]), float(c[1]), float(c[2]))
        v1, v2, ad, _ = kernels.tf_command(o, tf.epsilon, tf.eta, K, al, (gh[:, 0], gh[:, 1], gh[:, 2]), ff)
        s = _scale(sat, v1, v2)
        dt = 1.0 / rate_hz
        worst["alpha_step"] = max(worst["alpha_step"], float(np.max(np.abs(s * ad))) * dt)
        worst["yaw_step"] = max(worst["yaw_step"], float(np.max(np.abs(s * v2))) * dt)
        worst["v1_max"] = max(worst["v1_max"], float(np.max(np.abs(s * v1))))
    return worst


def _scale(sat: Saturation, v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    return np.asarray(
        kernels.saturation_scale(kernels.VECTOR, v1, v2, sat.v1_max, sat.v2_max, sat.wheel_speed_max, sat.half_track)
    )


# ------------------------------------------------------------------------------------------------ prior
def _clean(v: Any) -> Any:
    """JSON-ready: numpy scalars to floats, non-finite floats to None."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items() if not str(k).startswith("_")}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def prior(
    scn: Scenario,
    *,
    controller: object,
    estimator: object,
    pan: object,
    motion: Motion,
    geometry: sensor.Geometry,
    intrinsics: Intrinsics,
    sampling: Sampling = BUILD_SAMPLING,
) -> dict[str, Any]:
    """Everything known before the run (module docstring), JSON-ready: sections ``transverse``, ``gain``,
    ``estimator``, ``prop41``, ``prop42``, ``discretisation``, ``warnings`` (list of one-line texts)."""
    warnings: list[str] = []
    out: dict[str, Any] = {"scenario": scn.name, "sampling": sampling.describe(), "warnings": warnings}
    th = dict(controller.theory()) if hasattr(controller, "theory") else {}
    eps_f = float(th.get("eps_f", math.nan))
    out["transverse"] = {"eps_f": eps_f, "sigma_min_C_bar": th.get("sigma_min_C_bar")}
    if isinstance(controller, TFController):
        out["transverse"] |= {"epsilon": controller.tf.epsilon, "eta": controller.tf.eta}
    cr_max, omega_max, c_r_values = motion_stats(motion, scn.duration)
    oracle = isinstance(estimator, OracleEstimator)
    ff = scn.controller.feedforward
    if isinstance(controller, TFController):
        gain = ultimate_bound(controller.K, eps_f, cr_max, omega_max, cancelled=ff and oracle)
        if ff and not oracle:
            warnings.append(
                "feed-forward with an estimated pose: Ad(g_hat^-1) c_r differs from Ad(g^-1) c_r; the bound is "
                "computed as without feed-forward (not a theorem)"
            )
        if gain["bound_ideal"] is None:
            warnings.append(
                f"no ideal-case bound: K does not commute with the frame rotation and omega_max * int ||e^Ks|| = "
                f"{gain['small_gain']:.3g} >= 1 (Lyapunov: no bound either)"
            )
        if not gain["normal"] and gain["int_expK"] > 1.05 / gain["k"]:
            warnings.append(
                f"K is not normal: int ||e^Ks|| ds = {gain['int_expK']:.3g} s > 1/k = {1 / gain['k']:.3g} s; "
                "eps_f + cr_max / k (eps_bar) is not a bound"
            )
    else:
        gain = {"k": th.get("k"), "bound_ideal": None, "bound_method": "none", "cr_max": cr_max}
        warnings.append(f"controller {type(controller).__name__}: no gain matrix, no ideal-case bound")
    if isinstance(controller, TFController):
        out["transverse"]["f_alpha0"] = controller.tf.f(controller.alpha).tolist()  # f(alpha(0)), for z(0)
    gain["t_settle"] = _settle_time(scn)
    out["gain"] = gain
    bound = gain.get("bound_ideal")

    # ---- estimator: Assumption IV.1, eq. (18), gamma2 (eq. 20)
    psi = estimator_map(scn, estimator, pan, geometry, intrinsics)
    est: dict[str, Any] = {"kind": None if psi is None else psi.kind, "pan_law": None}
    out["estimator"] = est
    curve = None
    if psi is None:
        warnings.append(f"estimator {type(estimator).__name__}: unknown structure, no gamma1")
    else:
        est["pan_law"] = "track: eq. (23) at rest, s_2 = s_2*" if psi.track else "fixed: xi = xi*"
        zero = np.zeros((1, 3))
        g_hat0, ok0 = psi(zero)
        bias = float(se2.norm(g_hat0[0])) if ok0[0] else math.nan
        est["bias"] = bias
        D0 = jacobian(psi, zero)[0]
        est["dpsi_dg_0"] = D0.tolist()
        est["eq18_norm"] = float(np.linalg.norm(np.eye(3) - D0, 2))
        if isinstance(estimator, ModelFreeEstimator):
            est |= _calibration_quality(estimator, scn, geometry, intrinsics)
        biased = not bias <= BIAS_TOL
        floor = BIAS_FLOOR_FACTOR * bias if biased and math.isfinite(bias) else 0.0
        if biased:
            warnings.append(
                f"biased estimate at the reference (||psi(0)|| = {bias:.3g}): (17) cannot hold near g = 0; the "
                f"gamma1 curve is taken over ||g|| >= {floor:.3g}"
            )
        est["gamma1_floor"] = floor
        delta_max = max(DELTA_MAX, 2.0 * (bound or 0.0))
        curve = gamma1_curve(psi, delta_max, sampling, floor=floor)
        est["gamma1_curve"] = {k: v for k, v in curve.items() if not k.startswith("_")}
        if psi.track and sampling.xi_star_curve:
            fixed = gamma1_curve(psi, delta_max, sampling, floor=floor, xi_fixed=True)
            est["gamma1_curve_xi_star"] = {"delta": fixed["delta"], "gamma1": fixed["gamma1"]}
        est["delta1"] = crossing(curve)  # the largest ball with gamma1 < 1 (Assumption IV.1)
        # gamma1 < 1 on every sampled ball: delta1 is at least the sampled range (infinite for the true pose)
        est["delta1_is_sampling_limit"] = est["delta1"] is not None and est["delta1"] >= curve["delta"][-1]
        est["gamma1_sampling_gap"] = curve["gap"]
        est["biased"] = biased
        est["gamma2_curve"] = _gamma2_curve(psi, sampling)
    out["c_r_zero"] = motion.cr_max(scn.duration) == 0.0

    # ---- discretisation at the control rate, over ||g|| <= bound_ideal (independent of g(0))
    if isinstance(controller, TFController):
        out["discretisation"] = _discretisation_section(
            controller, psi, bound, scn, sampling, c_r_values if ff else None, warnings
        )
    else:
        out["discretisation"] = None
    out["static_warnings"] = len(warnings)  # the warnings before those of g(0) (with_initial_error redoes these)
    return with_initial_error(_clean(out), scn.robot.initial_error, copy=False)


def theory_numbers(p: dict[str, Any]) -> dict[str, Any]:
    """What :func:`tfservo.build` adds to a simulation's ``theory`` from :func:`prior`: :func:`bound_names` and
    :func:`summary` under ``prior``."""
    return bound_names(p) | {"prior": summary(p)}


def with_initial_error(p: dict[str, Any], g0: Any, *, copy: bool = True) -> dict[str, Any]:
    """:func:`prior`'s parts that depend on g(0) = ``g0`` (m, m, rad), redone from its g(0)-free parts (cheap: a
    batch's members get the analysis of their own start): condition (19) and ``prop41``, gamma2 (eq. 20) on the ball
    B(eps_f / (1 - gamma1_prior)), the ideal transient left at the settle time, ``prop42``."""
    q = _copy.deepcopy(p) if copy else p
    g0 = np.asarray(g0, dtype=float)
    g0_norm = float(se2.norm(g0))
    eps_f = q["transverse"]["eps_f"]
    warnings = q["warnings"] = q["warnings"][: q["static_warnings"]]
    gain, est = q["gain"], q["estimator"]
    f0 = q["transverse"].get("f_alpha0")
    if f0 is not None and "K" in gain:
        z0_norm = float(se2.norm(se2.compose(g0, se2.inverse(np.asarray(f0)))))
        gain["z0_norm"] = z0_norm
        gain["transient_at_settle"] = transient(np.asarray(gain["K"]), z0_norm, gain["t_settle"])
    prop41: dict[str, Any] = {"g0_norm": g0_norm, "cond19_holds": False, "gamma1_prior": None, "prop41_prior": None}
    q["prop41"] = prop41
    curve = est.get("gamma1_curve")
    if curve is not None:
        bound = gain.get("bound_ideal")
        biased = bool(est.get("biased"))
        _prop41(curve, None if biased else bound, eps_f, g0_norm, prop41, warnings, biased=biased)
        g1p = prop41.get("gamma1_prior")
        est["gamma2"] = None
        if g1p is not None and g1p < 1 and est.get("gamma2_curve"):
            r2 = eps_f / (1.0 - g1p)
            est["gamma2"] = {"radius": r2, "gamma2": gamma1_at(est["gamma2_curve"], r2, key="gamma2")}
    q["prop42"] = {
        "c_r_zero": q.get("c_r_zero"),
        "cond19_holds": prop41["cond19_holds"],
        "gamma2": (est.get("gamma2") or {}).get("gamma2"),
        "note": "condition (21) needs c1, c2 that the paper does not give; not evaluated",
    }
    return _clean(q)


def _settle_time(scn: Scenario) -> float:
    e = scn.expect.max_norm_g_after
    return float(e.t) if e is not None else 0.5 * scn.duration


def _calibration_quality(
    est: ModelFreeEstimator, scn: Scenario, geometry: sensor.Geometry, intr: Intrinsics
) -> dict[str, Any]:
    """||I - J_hat^-1 J|| with J = sensor.jacobians at (0, xi*) (scenario units), and the pan Jacobian's error."""
    cal = est.calibration
    J, J_xi = sensor.jacobians(np.zeros(3), cal.xi_star, geometry)
    if scn.camera.units == "pixels":
        J, J_xi = -intr.fx * J, -intr.fx * J_xi
    return {
        "calibration_I_minus_Jhat_inv_J": float(np.linalg.norm(np.eye(3) - np.linalg.solve(cal.J_s_g, J), 2)),
        "calibration_J_xi_rel_error": float(np.linalg.norm(cal.J_s_xi - J_xi) / np.linalg.norm(J_xi)),
        "calibration_residual_rms": cal.residual_rms,
    }


def _prop41(
    curve: dict[str, Any],
    bound: float | None,
    eps_f: float,
    g0_norm: float,
    prop41: dict[str, Any],
    warnings: list[str],
    *,
    biased: bool = False,
) -> None:
    """Condition (19) on the sampled gamma1(delta): the smallest delta1 that satisfies it gives gamma1_prior."""
    d = np.asarray(curve["delta"])
    g1 = np.array([np.nan if v is None else v for v in curve["gamma1"]])
    prop41["bound_used"] = bound
    if biased:
        prop41["why_not"] = "biased estimate: ||g_tilde|| / ||g|| is unbounded near g = 0, (17) holds on no ball"
        warnings.append(f"condition (19) fails: {prop41['why_not']}; Proposition IV.1 gives no a-priori bound")
        return
    if bound is None:
        warnings.append("condition (19) not checked: no ideal-case bound")
        return
    # the self-consistent ball, whatever g(0): bound / (1 - gamma1(delta)) <= delta
    with np.errstate(all="ignore"):
        eps_bar = np.where(g1 < 1, bound / (1 - g1), np.inf)
    self_ok = np.nonzero(np.isfinite(g1) & (eps_bar <= d))[0]
    if len(self_ok):
        j = int(self_ok[0])
        prop41["self_consistent"] = {"delta": float(d[j]), "gamma1": float(g1[j]), "bound": float(eps_bar[j])}
    else:
        prop41["self_consistent"] = None
    ok = np.nonzero(np.isfinite(g1) & (g1 < 1) & (g0_norm < d - 2 * eps_f) & (eps_bar < d))[0]
    if len(ok):
        j = int(ok[0])
        prop41 |= {
            "cond19_holds": True,
            "delta1": float(d[j]),
            "gamma1_prior": float(g1[j]),
            "prop41_prior": float(eps_bar[j]),
        }
        return
    why = []
    need = g0_norm + 2 * eps_f
    g_need = gamma1_at(curve, need)
    if g_need is None or g_need >= 1:
        why.append(
            f"||g(0)|| + 2 eps_f = {need:.3g} needs gamma1 < 1 on that ball, gamma1({need:.3g}) = "
            + ("n/a" if g_need is None else f"{g_need:.3g}")
        )
    if prop41["self_consistent"] is None:
        why.append("no ball B(delta) holds bound / (1 - gamma1(delta)) <= delta")
    prop41["why_not"] = "; ".join(why) or "no sampled delta1 satisfies both parts of (19)"
    warnings.append(f"condition (19) fails: {prop41['why_not']}; Proposition IV.1 gives no a-priori bound")


def cond19_radius(p: dict[str, Any]) -> float | None:
    """The largest ||g(0)|| for which condition (19) holds on :func:`prior`'s sampled gamma1(delta): the sup over
    the sampled delta with gamma1(delta) < 1 and bound_ideal / (1 - gamma1(delta)) < delta of delta - 2 eps_f
    (the same tests as ``prop41``; (19) holds from g(0) iff ||g(0)|| is below it). None where no delta qualifies
    (a biased estimate, no ideal-case bound, no gamma1 curve); a sampling limit when ``delta1_is_sampling_limit``."""
    est, gain = p.get("estimator") or {}, p.get("gain") or {}
    curve, bound = est.get("gamma1_curve"), gain.get("bound_ideal")
    if curve is None or bound is None or est.get("biased"):
        return None
    d = np.asarray(curve["delta"])
    g1 = np.array([np.nan if v is None else v for v in curve["gamma1"]])
    with np.errstate(all="ignore"):
        eps_bar = np.where(g1 < 1, bound / (1 - g1), np.inf)
    ok = np.isfinite(g1) & (g1 < 1) & (eps_bar < d)
    r = d[ok] - 2 * p["transverse"]["eps_f"]
    return float(r.max()) if r.size and r.max() > 0 else None


def _gamma2_curve(psi: EstimatorMap, sampling: Sampling) -> dict[str, Any]:
    """Eq. (20) for growing balls: gamma2(delta) = max ||d psi/dg (g) - d psi/dg (0)|| / ||g|| over the sampled
    B(delta) (central differences, visible poses), delta on 16 radii up to FINE_RADIUS."""
    dirs = fibonacci_directions(sampling.n_dir_gamma2)
    radii = np.linspace(0, FINE_RADIUS, 17)[1:]
    g = (radii[:, None, None] * dirs[None]).reshape(-1, 3)
    _, usable = psi(g)
    D = jacobian(psi, g)
    D0 = jacobian(psi, np.zeros((1, 3)))[0]
    r = np.where(usable, np.linalg.norm(D - D0, 2, axis=(1, 2)) / se2.norm(g), np.nan).reshape(len(radii), -1)
    with np.errstate(all="ignore"):
        shell = np.array([np.nanmax(x) if np.any(np.isfinite(x)) else -np.inf for x in r])
    g2 = np.fmax.accumulate(shell)
    return {"delta": radii.tolist(), "gamma2": [float(v) if np.isfinite(v) else None for v in g2]}


def _discretisation_section(
    controller: TFController,
    psi: EstimatorMap | None,
    reach: float | None,
    scn: Scenario,
    sampling: Sampling,
    c_r: np.ndarray | None,
    warnings: list[str],
) -> dict[str, Any]:
    rate = scn.controller.rate_hz
    res: dict[str, Any] = {
        "rate_hz": rate,
        "dt": 1.0 / rate,
        "alpha_step_limit": ALPHA_STEP_LIMIT,
        "yaw_step_limit": YAW_STEP_LIMIT,
        "reachable_radius": reach,
    }
    if reach is None or psi is None:
        res["note"] = "no reachable set (no bound, or no estimator model)"
        return res
    dirs = fibonacci_directions(sampling.n_dir_disc)

    def g_hats(radius: float) -> np.ndarray:
        radii = np.linspace(0.0, radius, sampling.n_radii_disc + 1)[1:]
        g = np.concatenate([np.zeros((1, 3)), (radii[:, None, None] * dirs[None]).reshape(-1, 3)])
        gh, usable = psi(g)
        return gh[usable] if usable.any() else gh[:1]

    w = discretisation(controller, g_hats(reach), rate, sampling, c_r)
    res |= {"max_alpha_step": w["alpha_step"], "max_yaw_step": w["yaw_step"], "max_v1": w["v1_max"]}
    res["ok"] = w["alpha_step"] <= ALPHA_STEP_LIMIT and w["yaw_step"] <= YAW_STEP_LIMIT
    if w["alpha_step"] > ALPHA_STEP_LIMIT:
        warnings.append(
            f"discretisation: alpha may turn {w['alpha_step']:.3g} rad per control step (limit {ALPHA_STEP_LIMIT:.3g}) "
            f"at {rate:g} Hz over ||g|| <= {reach:.3g}: raise controller.rate_hz or epsilon"
        )
    if w["yaw_step"] > YAW_STEP_LIMIT:
        warnings.append(
            f"discretisation: the platform may turn {w['yaw_step']:.3g} rad per control step (limit "
            f"{YAW_STEP_LIMIT:g}) at {rate:g} Hz over ||g|| <= {reach:.3g}"
        )
    return res


def bound_names(p: dict[str, Any]) -> dict[str, float | None]:
    """The a-priori numbers of :func:`prior` under their ``expect:`` names, :data:`tfservo.runner.bounds.PRIOR_NAMES`
    (None: not defined for this scenario)."""
    g, p41 = p.get("gain") or {}, p.get("prop41") or {}
    return {
        "bound_ideal": g.get("bound_ideal"),
        "bound_lyapunov": g.get("bound_lyapunov"),
        "int_expK": g.get("int_expK"),
        "gamma1_prior": p41.get("gamma1_prior"),
        "delta1_prior": p41.get("delta1"),
        "prop41_prior": p41.get("prop41_prior"),
    }


def summary(p: dict[str, Any]) -> dict[str, Any]:
    """The part of :func:`prior` that metrics.json keeps under ``theory.prior``: the hypotheses and the warnings,
    without the sampled curves."""
    g, e, p41, d = p.get("gain") or {}, p.get("estimator") or {}, p.get("prop41") or {}, p.get("discretisation") or {}
    return {
        "bound_method": g.get("bound_method"),
        "eps_bar_paper": g.get("eps_bar_paper"),
        "commutes_with_rotation": g.get("commutes_with_rotation"),
        "int_expK_rel_accuracy": g.get("int_expK_rel_accuracy"),
        "transient_at_settle": g.get("transient_at_settle"),
        "estimator": e.get("kind"),
        "pan_law": e.get("pan_law"),
        "bias": e.get("bias"),
        "eq18_norm": e.get("eq18_norm"),
        "calibration_I_minus_Jhat_inv_J": e.get("calibration_I_minus_Jhat_inv_J"),
        "delta1": e.get("delta1"),
        "gamma1_sampling_gap": e.get("gamma1_sampling_gap"),
        "cond19_holds": p41.get("cond19_holds"),
        "why_not": p41.get("why_not"),
        "self_consistent": p41.get("self_consistent"),
        "max_alpha_step": d.get("max_alpha_step"),
        "max_yaw_step": d.get("max_yaw_step"),
        "discretisation_ok": d.get("ok"),
        "sampling": p.get("sampling"),
        "warnings": list(p.get("warnings", [])),
    }


def prior_of(sim: Any, sampling: Sampling = BUILD_SAMPLING) -> dict[str, Any]:
    """:func:`prior` for a built :class:`tfservo.Simulation` (its scenario, parts, geometry and image)."""
    return prior(
        sim.scenario,
        controller=sim.controller,
        estimator=sim.estimator,
        pan=sim.pan,
        motion=sim.motion,
        geometry=sim.geometry,
        intrinsics=sim.camera.intr,
        sampling=sampling,
    )
