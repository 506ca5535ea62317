"""Model-free calibration (section V, VI): s* at the reference and the Jacobians (J_s_g, J_s_xi) of phi_s.

:func:`calibrate` drives the robot only through the :class:`tfservo.core.interfaces.World` interface (``teleport`` for
ground-truth displacements, or ``apply``/``advance`` with wheel ``odometry``) and measures through any
:class:`tfservo.core.interfaces.Camera`, so it works on every backend and on its own::

    cal = tfservo.calibrate(world, camera, samples=30, dg=0.02, dxi=0.02, source="teleport", rng=rng)

The target is held still (``world.motion = STILL``) while the robot calibrates, then restored.
:func:`design` picks the calibration's size (samples, displacement size, frames per pose, antithetic pairs) from
the camera's noise; :func:`model_jacobian` gives the world model's J_s_g against which the result's
``eq18`` = ||I - J_hat^-1 J|| (the condition (18) of section IV-B, < 1 required) is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tfservo.core.interfaces import Camera, World
from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts.motion import STILL


class EstimationError(RuntimeError):
    """The estimator could not produce an estimate (singular calibration, inversion did not converge)."""


@dataclass
class Calibration:
    """Result of the calibration of section V: s*, xi*, and (J_s_g, J_s_xi) = Delta_s Delta(g, xi)^+."""

    s_star: np.ndarray  #: ``s*``, the signal (l, m, r) at the reference g = 0, xi = xi*; (3,) in scenario units
    xi_star: float  #: ``xi*``, the pan angle of the reference [rad]
    J_s_g: np.ndarray  #: d s / d g at the reference, (3, 3): scenario units per (m, m, rad) of g = g_rm
    J_s_xi: np.ndarray  #: d s / d xi at the reference, (3,): scenario units per rad
    residual_rms: float  #: rms of Delta_s - J Delta(g, xi), scenario units
    samples: int  #: number of displacements P
    source: str  #: how the displacements were made: ``teleport`` (exact) or ``odometry`` (driven)
    frames: int = 1  #: frames averaged per displaced pose (the reference s* averages ``reference_frames``)
    reference_frames: int = 1  #: frames averaged for s*
    dg: float = 0.02  #: half range of each component of Delta g (m, m, rad)
    dxi: float = 0.02  #: half range of Delta xi (rad)
    pairs: bool = False  #: displacements drawn in antithetic pairs (Delta, -Delta)
    #: ||I - J_hat^-1 J||_2 of eq. (18), J = the world model's J_s_g in the signal's units (None: not given)
    eq18: float | None = None
    #: the part of eq18 the frame noise is expected to cause, from the scatter of the frames at each pose: what a
    #: robot can know without a model (:func:`noise_error`); None with one frame per pose
    eq18_noise: float | None = None
    warnings: list[str] = field(default_factory=list)  #: problems found (eq. 18 not met), for the log and events

    def to_dict(self) -> dict:
        """The calibration as JSON-ready values (lists for the arrays, plus cond(J_s_g)), for metrics.json."""
        return {
            "s_star": self.s_star.tolist(),
            "xi_star": self.xi_star,
            "J_s_g": self.J_s_g.tolist(),
            "J_s_xi": self.J_s_xi.tolist(),
            "cond_J_s_g": float(np.linalg.cond(self.J_s_g)),
            "residual_rms": self.residual_rms,
            "samples": self.samples,
            "source": self.source,
            "frames": self.frames,
            "reference_frames": self.reference_frames,
            "dg": self.dg,
            "dxi": self.dxi,
            "pairs": self.pairs,
            "eq18": self.eq18,
            "eq18_noise": self.eq18_noise,
            "warnings": list(self.warnings),
        }


# ------------------------------------------------------------------------------------------------ the design
#: The rendered camera's detection error [px rms] expected per pose: tfservo.parts.vision on the MuJoCo scene (paper
#: geometry, 640 px, 90 deg) against the exact projection, over calibration poses (``|g|, |xi| <= 0.12`` about the
#: reference): 0.065 px rms in u (tests/test_laws_calibration.py measures it), rounded up. It is fixed by the image
#: of a pose, so averaging frames of one pose does not reduce it: it acts as per-sample noise in the fit. (Runs
#: report a larger detection error, the median of ``|(u, v)|`` over targets further away: 0.09-0.15 px.)
DETECTION_PX = 0.08
#: Injected per-frame noise is averaged down to this [px] (the ``frames`` rule of :func:`design`).
NOISE_TARGET_PX = 0.1
MAX_FRAMES = 64  #: frames per pose at most (a rendered frame costs ~13 ms in software GL)
#: eq. (18)'s noise part ~ EQ18_NOISE_COEF sigma_e / (dg sqrt(P)), sigma_e [px] the per-sample signal error, dg [m]
#: (median over 30 seeds, paper geometry: target 2.5 m ahead, 640 px, 90 deg; its p90 is ~1.6x this).
EQ18_NOISE_COEF = 0.31
#: eq. (18)'s finite-difference part with antithetic pairs ~ EQ18_CURVATURE_COEF dg^2 (worst of 5 seeds; the
#: median is ~1.1 dg^2): the third-order terms of phi_s, the second-order ones cancel in a pair.
EQ18_CURVATURE_COEF = 2.7
EQ18_NOISE_BUDGET = 0.1  #: samples are added until the noise part of eq. (18) is predicted below this
DG_RANGE = (0.02, 0.15)  #: the noise-dependent dg is kept in this range (m, rad)


@dataclass(frozen=True)
class Design:
    """The size of a calibration: what :func:`calibrate` is given (see :func:`design`)."""

    samples: int  #: displacements P
    dg: float  #: half range of Delta g (m, m, rad)
    dxi: float  #: half range of Delta xi (rad)
    frames: int  #: frames averaged per displaced pose
    pairs: bool  #: antithetic pairs (Delta, -Delta)
    sigma_px: float  #: the per-sample signal error the design expects [px]: sqrt(noise^2 / frames + detection^2)


def design(
    noise_px: float = 0.0,
    detection_px: float = 0.0,
    *,
    samples: int | Literal["auto"] = "auto",
    dg: float | Literal["auto"] = "auto",
    dxi: float | Literal["auto"] = "auto",
    frames: int | Literal["auto"] = "auto",
    pairs: bool | Literal["auto"] = "auto",
) -> Design:
    """The calibration's size for a camera with per-frame noise ``noise_px`` and per-pose detection error
    ``detection_px`` [px rms]; a value given (not ``"auto"``) is kept.

    **Exact camera** (both 0): the section V defaults, 30 random displacements of +-0.02, one frame, no pairs. Their
    finite-difference error is ||I - J_hat^-1 J|| ~ 0.02-0.05 (eq. 18), small enough, and keeping them keeps the
    noise-free runs as they were.

    **Noisy camera**: a 0.3 px noise against the weakest signal change of a +-0.02 displacement (depth: l and r
    move by ~f_x a / X^2 dx = 0.4 px) makes the fit of the section V defaults useless: ||I - J_hat^-1 J|| median 1.1,
    worst 6.1 over 30 seeds (Fig. 5 then diverges). The error has two parts, with sigma_e the per-sample error:

    - noise: ~0.31 sigma_e / (dg sqrt(P)) (px, m; EQ18_NOISE_COEF, paper geometry), falling with larger
      displacements, more samples and averaged frames;
    - finite differences: ~1.2 dg, worst ~2.5 dg (random design, noise-free, 10 seeds: median 0.025, worst 0.05 at
      dg = 0.02; 0.12 and 0.26 at 0.1) or, with
      **antithetic pairs** (Delta, -Delta), whose second-order terms cancel exactly in the least squares, only
      ~1.1 dg^2 (worst ~2.7 dg^2): 0.001 at 0.02, 0.011 (0.026) at 0.1, 0.044 (0.11) at 0.2. Pairs also sum to
      zero, so the error of s* does not leak into the Jacobians.

    Hence, with a noisy camera:

    - ``pairs``: on;
    - ``frames``: ceil((noise_px / NOISE_TARGET_PX)^2) = 9 for 0.3 px (at most MAX_FRAMES): the averaged noise,
      0.1 px, is 1/20 of the weakest signal change of a 0.1 displacement (2 px) and the noise part of eq. (18) is
      then ~0.06 at P = 30; the detection error of a rendered camera is not averaged
      (sigma_e^2 = noise^2 / frames + detection^2);
    - ``dg`` = ``dxi``: the minimum of 2.7 dg^2 + 0.31 sigma_e / (dg sqrt(P)),
      dg = (0.31 sigma_e / (5.4 sqrt(P)))^(1/3), in DG_RANGE: 0.10 for sigma_e = 0.1 px (0.3 px, 9 frames),
      0.09-0.11 for a rendered camera (0.08-0.13 px: DETECTION_PX, with or without 0.3 px averaged), at P = 30;
    - ``samples``: at least 30, more (even) until 0.31 sigma_e / (dg sqrt(P)) <= EQ18_NOISE_BUDGET: 30 for all
      the cases above, 62 for a 3 px noise.

    Measured (kinematic, pixels, 0.3 px, 30 seeds, P = 30, dg = 0.1, pairs): ||I - J_hat^-1 J|| median 0.09 (worst
    0.23) with 4 frames, 0.06 (0.14) with 9, 0.05 (0.12) with 16; without pairs 0.17-0.20 whatever the frames (the
    finite-difference part); the section V defaults with 16 frames: 0.21 (0.48). The coefficients were measured
    with the paper's geometry; on another, the calibration's ``eq18_noise`` (the frame noise's part, from the
    frames' own scatter) tells whether the noise part is still small.
    """
    noisy = noise_px > 0.0 or detection_px > 0.0
    f = 1 if noise_px <= 0.0 else min(MAX_FRAMES, max(1, math.ceil((noise_px / NOISE_TARGET_PX) ** 2)))
    f = f if frames == "auto" else frames
    paired = noisy if pairs == "auto" else pairs
    sigma = math.sqrt(noise_px**2 / f + detection_px**2)

    def best_dg(p: int) -> float:
        d = (EQ18_NOISE_COEF * sigma / (2.0 * EQ18_CURVATURE_COEF * math.sqrt(p))) ** (1.0 / 3.0)
        return min(max(d, DG_RANGE[0]), DG_RANGE[1])

    p = 30 if samples == "auto" else samples
    d = (best_dg(p) if noisy else 0.02) if dg == "auto" else dg
    if samples == "auto" and noisy:
        p = max(p, math.ceil((EQ18_NOISE_COEF * sigma / (d * EQ18_NOISE_BUDGET)) ** 2))
        p += p % 2 if paired else 0
        d = best_dg(p) if dg == "auto" else d
    dx = (d if noisy else 0.02) if dxi == "auto" else dxi
    return Design(int(p), float(d), float(dx), int(f), bool(paired), sigma)


def model_jacobian(geom: sensor.Geometry, intr: Intrinsics, units: str, xi_star: float = 0.0) -> np.ndarray:
    """The world model's J_s_g = d phi_s / d g (0, xi*) in the signal's units: metric, or J_px = -f_x J_metric
    (u = c_x - f_x s). Only for reporting eq. (18): the model-free estimate never uses it."""
    J = sensor.jacobians(np.zeros(3), xi_star, geom)[0]
    return -intr.fx * J if units == "pixels" else J


def eq18_norm(J_hat: np.ndarray, J: np.ndarray) -> float:
    """||I - J_hat^-1 J||_2: eq. (18) for the estimate (15) with xi = xi*; < 1 makes Assumption IV.1 hold near 0."""
    return float(np.linalg.norm(np.eye(3) - np.linalg.solve(J_hat, J), 2))


def fit_jacobian(d_s: np.ndarray, d_gxi: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares (J_s_g J_s_xi) = Delta_s Delta(g, xi)^+ (section V); d_s (P, 3), d_gxi (P, 4)."""
    if np.linalg.matrix_rank(d_gxi) < 4:  # (fewer than 4 samples have rank < 4 too)
        raise EstimationError("calibration displacements do not span (g, xi): need >= 4 independent samples")
    J = d_s.T @ np.linalg.pinv(d_gxi.T)  # (3, 4)
    resid = d_s - d_gxi @ J.T
    return J[:, :3], J[:, 3], float(np.sqrt(np.mean(resid**2)))


def noise_error(J_s_g: np.ndarray, d_gxi: np.ndarray, var_sample: float, var_star: float) -> float:
    """The expected eq. (18) error that the averaged frame noise causes, E ||J_hat^-1 dJ||_F, needing no model.

    Each sample's averaged signal has variance ``var_sample`` per component, s* has ``var_star`` (both from the
    frames' own scatter); the least squares J = Delta_s D^+ then has rows dJ with covariance
    var_sample C + var_star v v' (C = (D' D)^-1, v = C D' 1: s*'s error enters every sample; v = 0 for exact
    pairs), and E ||A dJ||_F^2 = ||A||_F^2 trace(Sigma_gg). Errors fixed per pose (a rendered camera's detection
    error, odometry) and the finite-difference error are not in it.
    """
    C = np.linalg.inv(d_gxi.T @ d_gxi)
    v = C @ d_gxi.sum(0)
    sigma = var_sample * C + var_star * np.outer(v, v)
    return float(np.linalg.norm(np.linalg.inv(J_s_g), "fro") * math.sqrt(max(float(np.trace(sigma[:3, :3])), 0.0)))


def calibrate(
    world: World,
    camera: Camera,
    *,
    samples: int = 30,
    dg: float = 0.02,
    dxi: float = 0.02,
    source: str = "teleport",
    xi_star: float = 0.0,
    rng: np.random.Generator | None = None,
    frames: int = 1,
    pairs: bool = False,
    reference_frames: int | None = None,
    model_J_s_g: np.ndarray | None = None,
) -> Calibration:
    """Measure s* at the reference and the Jacobians from P small displacements (section V).

    ``teleport``: ground-truth displacements Delta g ~ U(-dg, dg)^3, Delta xi ~ U(-dxi, dxi) (section V).
    ``odometry``: displacements driven by the wheels and measured by wheel odometry (section VI): each sample is a
    turn / drive / turn manoeuvre from the reference and back, both planned from the odometry (so what one
    manoeuvre leaves does not add up), and lateral displacements are excited too.
    ``dg`` [m, rad] and ``dxi`` [rad] are the half ranges of the displacements; ``rng`` draws them (default: seed 0).
    ``pairs``: every second sample is the first one negated (antithetic pairs: the second-order terms of phi_s
    cancel in the fit). ``frames``: the signal of each displaced pose is the mean of that many frames (valid ones);
    s* is the mean of ``reference_frames`` (default: ``frames``, or 4 ``frames`` when ``frames`` > 1: an error of s*
    biases every estimate by J^-1 ds*, while the fit averages the samples' errors). The frames of a pose are taken
    with the world at rest and not advanced (a real camera would take them 1 / rate apart).
    ``model_J_s_g``: the world model's J_s_g in the signal's units (:func:`model_jacobian`), only to report
    ``eq18``; a warning is added when eq18 (or, without a model, ``eq18_noise``) is >= 1.
    The world must be at the reference (g = 0, xi = xi*) and at rest when this is called; the target is held still
    meanwhile and the world's motion restored afterwards.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    ref = reference_frames if reference_frames is not None else (frames if frames == 1 else 4 * frames)
    motion = world.motion
    world.motion = STILL  # the target holds still while the robot calibrates
    try:
        cal = _calibrate(world, camera, samples, dg, dxi, source, xi_star, rng, frames, ref, pairs)
    finally:
        world.motion = motion
    if model_J_s_g is not None:
        cal.eq18 = eq18_norm(cal.J_s_g, np.asarray(model_J_s_g, dtype=float))
    cal.warnings.extend(eq18_warnings(cal.eq18, cal.eq18_noise))
    return cal


def eq18_warnings(eq18: float | None, eq18_noise: float | None) -> list[str]:
    """The calibration's warnings: eq. (18) measured against the model (``eq18`` >= 1) or, with no model given,
    the frame noise's part alone (``eq18_noise`` >= 1); the model's measure decides when both are known."""
    if eq18 is not None:
        if eq18 < 1.0:
            return []
        return [
            f"calibration: ||I - J_hat^-1 J|| = {eq18:.3g} >= 1, eq. (18) fails: the model-free estimate may not"
            " satisfy Assumption IV.1 (more frames or samples, larger dg)"
        ]
    if eq18_noise is not None and eq18_noise >= 1.0:
        return [
            f"calibration: the frame noise alone puts ||I - J_hat^-1 J|| near {eq18_noise:.3g} >= 1: eq. (18)"
            " may fail (more frames or samples, larger dg)"
        ]
    return []


class _Frames:
    """The scatter of the frames of every pose: pooled per-frame variance of a signal component."""

    def __init__(self) -> None:
        self.sq, self.dof = 0.0, 0

    def measure(self, world: World, camera: Camera, frames: int) -> tuple[np.ndarray, int] | None:
        """The mean signal of ``frames`` frames at the present pose (those with L, M, R all valid) and how many
        were valid; None if none was."""
        s = [m.s for m in (camera.measure(world) for _ in range(frames)) if m.all_valid]
        if not s:
            return None
        a = np.array(s)
        mean = a.mean(0)
        if len(a) > 1:
            self.sq += float(np.sum((a - mean) ** 2))
            self.dof += 3 * (len(a) - 1)
        return mean, len(a)

    @property
    def var(self) -> float | None:
        """Per-frame variance of a component, or None with single frames."""
        return self.sq / self.dof if self.dof else None


def _calibrate(
    world: World,
    camera: Camera,
    samples: int,
    dg: float,
    dxi: float,
    source: str,
    xi_star: float,
    rng: np.random.Generator,
    frames: int,
    reference_frames: int,
    pairs: bool,
) -> Calibration:
    g_or = world.g_or()
    world.teleport(g_or, xi_star)
    scatter = _Frames()
    m0 = scatter.measure(world, camera, reference_frames)
    if m0 is None:
        raise EstimationError("calibration: the target is not fully visible from the reference pose")
    s_star, n_star = m0
    if source not in ("teleport", "odometry"):
        raise ValueError(f"unknown calibration source {source!r}")
    d_s, d_gxi, n_valid = [], [], []
    odo0 = world.odometry()
    first = np.zeros(4)
    for i in range(samples):
        if not pairs or i % 2 == 0:
            first = np.r_[rng.uniform(-1.0, 1.0, 3) * dg, rng.uniform(-1.0, 1.0) * dxi]
            target = first
        else:
            target = -first
        if source == "teleport":
            world.teleport(se2.compose(g_or, target[:3]), xi_star + target[3])
            d = target
        else:
            _go_to(world, se2.compose(odo0, target[:3]), xi_star + target[3])
            dgx = se2.between(odo0, world.odometry())
            d = np.r_[dgx[:2], se2.wrap_angle(dgx[2]), world.xi() - xi_star]
        m = scatter.measure(world, camera, frames)
        if m is not None:
            d_s.append(m[0] - s_star)
            d_gxi.append(d)
            n_valid.append(m[1])
        if source == "odometry":
            _go_to(world, odo0, xi_star)  # back to the reference, planned from the odometry: no drift builds up
    if source == "teleport":
        world.teleport(g_or, xi_star)
    S, D = np.array(d_s), np.array(d_gxi)
    J_s_g, J_s_xi, resid = fit_jacobian(S, D)
    var = scatter.var
    err = None if var is None else noise_error(J_s_g, D, var / float(np.mean(n_valid)), var / n_star)
    return Calibration(
        s_star, xi_star, J_s_g, J_s_xi, resid, len(d_s), source, frames, reference_frames, dg, dxi, pairs, None, err
    )


def _move(world: World, d1: float, d2: float, d_xi: float, duration: float, dt: float) -> None:
    """Make the displacements (d1 m, d2 rad, d_xi rad) over ~duration s with a smooth sin^2 velocity profile.

    Starting and stopping smoothly keeps the wheel torques, hence the tyre creep that wheel odometry cannot see,
    small on a physical robot; the discrete profile is normalised so the commanded displacements are exact.
    """
    n = max(2, int(np.ceil(duration / dt)))
    w = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
    w /= w.sum() * dt
    for wi in w:
        world.apply(d1 * wi, d2 * wi, d_xi * wi)
        world.advance(dt)
    world.apply(0.0, 0.0, 0.0)


#: Odometry manoeuvres: mean turn and drive rates (rad/s, m/s), slow so the wheels neither lag nor creep; even a
#: small move is spread over T_MIN s (a short one would jerk the base into slipping); a translation shorter than
#: POS_TOL m is made straight ahead (its lateral part, which would need a turn to the side, is left: the
#: displacement is whatever odometry measures); SETTLE_S s at rest after each manoeuvre.
RATE_TURN, RATE_DRIVE, T_MIN, POS_TOL, SETTLE_S = 0.5, 0.05, 1.0, 2e-3, 0.2


def _go_to(world: World, goal: np.ndarray, xi_goal: float, dt: float = 0.01) -> None:
    """Drive to the odometry pose ``goal`` and pan to ``xi_goal`` by turn / drive / turn (+ pan), then settle.

    Planned from the present odometry: turning first to the bearing of the goal (driving backwards when it lies
    behind) reaches lateral displacements the unicycle cannot make directly, and returning this way to the
    reference corrects what the previous manoeuvres left (section VI; the robot drifted ~2 cm over 30 samples when
    each manoeuvre was merely undone).
    """
    x, y, th = se2.between(world.odometry(), goal).tolist()
    th = float(se2.wrap_angle(th))
    if math.hypot(x, y) < POS_TOL:
        th1, dl = 0.0, x
    else:
        th1, dl = math.atan2(y, x), math.hypot(x, y)
        if abs(th1) > math.pi / 2:  # goal behind: face away from it and reverse
            th1, dl = th1 - math.copysign(math.pi, th1), -dl
    th2 = float(se2.wrap_angle(th - th1))
    d_xi = xi_goal - world.xi()
    moves = [
        (0.0, th1, 0.0, max(T_MIN, abs(th1) / RATE_TURN)),
        (dl, 0.0, 0.0, max(T_MIN, abs(dl) / RATE_DRIVE)),
        (0.0, th2, d_xi, max(T_MIN, abs(th2) / RATE_TURN, abs(d_xi) / RATE_TURN)),
    ]
    for d1, d2, dx, dur in moves:
        _move(world, d1, d2, dx, dur, dt)
    _move(world, 0.0, 0.0, 0.0, SETTLE_S, dt)  # settle
