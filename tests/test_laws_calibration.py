"""The calibration's parts on their own (section V, VI): the odometry manoeuvres' timing against their stated mean
rates, the design's frame cap, and the frames' pooled scatter (the input of ``eq18_noise``) against the camera's
known noise and numpy's sample variance."""

from __future__ import annotations

import dataclasses
import inspect
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, assert_close

from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts import calibration
from tfservo.parts.calibration import POS_TOL, RATE_DRIVE, RATE_TURN, SETTLE_S, T_MIN
from tfservo.parts.camera import ProjectionCamera
from tfservo.parts.motion import STILL
from tfservo.parts.worlds.kinematic import KinematicWorld

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)
DT = 0.01  # _go_to's control step [s]


class _Recorder:
    """A kinematic world that records every command held and every step taken, in order."""

    def __init__(self) -> None:
        self.world = KinematicWorld(GEOM, STILL)
        self.world.reset(np.zeros(3), np.zeros(3), 0.0)
        self.events: list[tuple[str, object]] = []

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        self.events.append(("apply", (v1, v2, v_xi)))
        self.world.apply(v1, v2, v_xi)

    def advance(self, dt: float) -> None:
        self.events.append(("advance", dt))
        self.world.advance(dt)

    def __getattr__(self, name: str):
        return getattr(self.world, name)

    def moves(self) -> list[tuple[float, np.ndarray]]:
        """The manoeuvre's moves: (duration [s], displacement (drive [m], turn [rad], pan [rad])) of each maximal
        run of command-then-step pairs (two commands in a row end a move: the stop between moves)."""
        moves: list[tuple[float, np.ndarray]] = []
        held, commands = np.zeros(3), 0  # the command held, commands since the last step
        for kind, value in self.events:
            if kind == "apply":
                held, commands = np.asarray(value, dtype=float), commands + 1
                continue
            dt = float(value)  # type: ignore[arg-type]
            if not moves or commands >= 2:
                moves.append((0.0, np.zeros(3)))
            t, d = moves[-1]
            moves[-1], commands = (t + dt, d + held * dt), 0
        return moves


def _expected_s(drive_m: float, turn_rad: float, pan_rad: float) -> float:
    """The stated timing: a move lasts T_MIN s at least, and long enough that its mean rates stay within
    RATE_DRIVE [m/s] and RATE_TURN [rad/s] (the pan's too)."""
    return max(T_MIN, abs(drive_m) / RATE_DRIVE, abs(turn_rad) / RATE_TURN, abs(pan_rad) / RATE_TURN)


@pytest.mark.parametrize(
    "goal, xi_goal",
    [
        ((0.0, 0.0, 1.2), 0.3),  # a turn on the spot (with a pan): only the last move turns, 2.4 s
        ((0.3, 0.2, -0.5), 0.1),  # turn to the bearing (0.59 rad), drive 0.36 m, turn -1.09 rad
        ((-0.2, 0.05, 0.2), -0.8),  # behind: face away and reverse; the pan of 0.8 rad sets the last move's time
    ],
)
def test_odometry_manoeuvre_timing_and_goal(goal, xi_goal):
    """``_go_to`` (section VI) from the reference to an odometry goal: turn, drive, turn + pan, settle. Each move's
    duration is what its own displacement (summed from the commands held over each step) and the stated mean rates
    give, to one control step; the settle is SETTLE_S at rest; the robot ends at the goal."""
    rec = _Recorder()
    calibration._go_to(rec, np.asarray(goal, dtype=float), xi_goal, dt=DT)  # type: ignore[arg-type]
    moves = rec.moves()
    assert len(moves) == 4, [m[0] for m in moves]
    (t1, d1), (t2, d2), (t3, d3), (t4, d4) = moves
    assert d1[0] == 0.0 and d1[2] == 0.0, "the first move turns only"
    assert d2[1] == 0.0 and d2[2] == 0.0, "the second move drives only"
    assert d3[0] == 0.0, "the last move turns and pans"
    for t, d in ((t1, d1), (t2, d2), (t3, d3)):
        want = _expected_s(*d)
        assert want - 1e-9 <= t < want + DT + 1e-9, (t, want, d)
    assert t4 == pytest.approx(SETTLE_S, abs=1e-9) and not d4.any()
    assert_close(rec.odometry(), goal, 1e-9, "at the goal")
    assert rec.xi() == pytest.approx(xi_goal, abs=1e-12)
    # the pieces add up to the goal: the first turn faces the goal (or away from it), the last one completes
    x, y, th = goal
    if math.hypot(x, y) >= POS_TOL:
        assert abs(d2[0]) == pytest.approx(math.hypot(x, y), abs=1e-12)
    assert se2.wrap_angle(d1[1] + d3[1] - th) == pytest.approx(0.0, abs=1e-12)


def test_design_caps_the_frames_per_pose():
    """``frames: auto`` is ceil((noise_px / 0.1)^2), at most 64 per pose (a rendered frame costs ~13 ms): 25 for
    0.5 px, and 64, not 100, for 1 px (not 900 for 3 px)."""
    assert calibration.design(0.5).frames == 25
    assert calibration.design(1.0).frames == 64
    assert calibration.design(3.0).frames == 64
    assert calibration.design(3.0, frames=100).frames == 100  # a value given is kept


def test_frame_scatter_is_the_camera_noise_variance():
    """The pooled per-frame variance of a signal component (the ``eq18_noise`` input) from a camera with 0.3 px of
    Gaussian noise on each column, 2 poses x 200 frames (1194 degrees of freedom, relative sd 4 %): 0.09 px^2
    within 15 %."""
    world = KinematicWorld(GEOM, STILL)
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    cam = ProjectionCamera(GEOM, INTR, "pixels", 0.3, np.random.default_rng(5))
    frames = calibration._Frames()
    for g in (np.zeros(3), np.array([0.05, -0.04, 0.03])):
        world.teleport(g, 0.0)
        m = frames.measure(world, cam, 200)
        assert m is not None and m[1] == 200
    assert frames.var == pytest.approx(0.3**2, rel=0.15)


def test_frame_scatter_pools_the_valid_frames_of_every_pose():
    """Scripted frames: pose A 5 frames (one invalid, skipped), pose B 2, pose C 1 (no scatter): the pooled
    variance is the degrees-of-freedom-weighted mean of numpy's per-component sample variances (ddof = 1); each
    pose's signal is the mean of its valid frames."""
    rng = np.random.default_rng(2)
    poses = [rng.normal(0.0, 1.0, (5, 3)) * [1.0, 2.0, 0.5], rng.normal(0.0, 3.0, (2, 3)), rng.normal(0.0, 1.0, (1, 3))]
    invalid = np.full(3, np.nan)

    class Scripted:
        def __init__(self, rows):
            self.rows = list(rows)

        def measure(self, world):
            s = self.rows.pop(0)
            return SimpleNamespace(s=s, all_valid=bool(np.isfinite(s).all()))

    frames = calibration._Frames()
    with_invalid = [poses[0][0], poses[0][1], invalid, poses[0][2], poses[0][3], poses[0][4]]
    m = frames.measure(None, Scripted(with_invalid), 6)  # type: ignore[arg-type]
    assert m is not None and m[1] == 5
    assert_close(m[0], poses[0].mean(0), 1e-12)
    for rows in poses[1:]:
        frames.measure(None, Scripted(rows), len(rows))  # type: ignore[arg-type]
    dof = np.array([len(p) - 1 for p in poses], dtype=float)
    per_pose = [np.var(p, axis=0, ddof=1).mean() if len(p) > 1 else 0.0 for p in poses]
    assert frames.var == pytest.approx(float(np.dot(dof, per_pose) / dof.sum()), rel=1e-12)
    assert calibration._Frames().var is None  # single frames: no scatter


def test_fit_residual_is_the_least_squares_residual():
    """``fit_jacobian``: (J_s_g J_s_xi) and the residual rms against numpy.linalg.lstsq of Delta_s on Delta(g, xi)."""
    rng = np.random.default_rng(4)
    D = rng.uniform(-0.1, 0.1, (20, 4))
    S = D @ rng.normal(0.0, 5.0, (4, 3)) + rng.normal(0.0, 0.3, (20, 3))
    J_g, J_xi, rms = calibration.fit_jacobian(S, D)
    X, *_ = np.linalg.lstsq(D, S, rcond=None)  # S ~ D X, X = J'
    assert_close(np.c_[J_g, J_xi], X.T, 1e-9)
    assert rms == pytest.approx(float(np.sqrt(np.mean((S - D @ X) ** 2))), rel=1e-12)
    assert rms > 0.2  # the noise is there, not fitted away


def test_noise_error_against_monte_carlo():
    """``noise_error`` = sqrt(E ||J_s_g^-1 dJ_g||_F^2) for least squares with per-sample noise var_sample on each
    signal component and an error of s* (var_star) that enters every sample: 4000 simulated calibrations (no pairs,
    displacements of non-zero mean, so s*'s error matters: 60 % of the total here) agree within 4 %."""
    rng = np.random.default_rng(8)
    P, var_sample, var_star = 12, 0.04, 0.4
    D = rng.uniform(0.0, 0.2, (P, 4))
    J = rng.normal(0.0, 3.0, (3, 4)) + 8.0 * np.eye(3, 4)
    A = np.linalg.inv(J[:, :3])
    pinv = np.linalg.pinv(D.T)
    trials = 4000
    err = rng.normal(0.0, math.sqrt(var_sample), (trials, P, 3))
    err_star = rng.normal(0.0, math.sqrt(var_star), (trials, 1, 3))
    d_s = D @ J.T + err - err_star  # s_i - s*: s*'s error enters every sample
    dJ = np.einsum("tpi,pj->tij", d_s, pinv) - J  # J_hat = Delta_s' (D')^+
    mc = math.sqrt(np.mean(np.sum((A @ dJ[:, :, :3]) ** 2, axis=(1, 2))))
    without_star = calibration.noise_error(J[:, :3], D, var_sample, 0.0)
    assert calibration.noise_error(J[:, :3], D, var_sample, var_star) == pytest.approx(mc, rel=0.04)
    assert without_star < 0.8 * mc  # s*'s part is large enough to be seen


# ------------------------------------------------------------------------------------- the design's stated rule
#: The design's documented coefficients (calibration.design's docstring, docs/guide.rst "Backends"), written out here so
#: that a changed coefficient in the module is seen: the noise part 0.31 sigma_e / (dg sqrt(P)), the paired
#: finite-difference part 2.7 dg^2, the noise budget 0.1, averaged noise 0.1 px, at most 64 frames, dg in
#: [0.02, 0.15], at least 30 samples; the section V defaults (30 samples of +-0.02, one frame, no pairs).
NOISE_COEF, CURV_COEF, BUDGET, TARGET_PX, MAX_FRAMES, DG_LO, DG_HI, P_MIN = 0.31, 2.7, 0.1, 0.1, 64, 0.02, 0.15, 30


def _stated_design(noise_px, detection_px=0.0, *, dg=None, pairs=None, samples=None):
    """The rule as the docstring states it, step by step."""
    noisy = noise_px > 0 or detection_px > 0
    if not noisy:
        return dict(samples=samples or P_MIN, dg=dg or 0.02, dxi=dg or 0.02, frames=1, pairs=bool(pairs), sigma_px=0.0)
    frames = 1 if noise_px == 0 else min(MAX_FRAMES, max(1, math.ceil((noise_px / TARGET_PX) ** 2)))
    paired = True if pairs is None else pairs
    sigma = math.sqrt(noise_px**2 / frames + detection_px**2)

    def argmin_dg(p):  # d/d(dg) [CURV dg^2 + NOISE sigma / (dg sqrt p)] = 0, kept in [DG_LO, DG_HI]
        return float(np.clip((NOISE_COEF * sigma / (2 * CURV_COEF * math.sqrt(p))) ** (1 / 3), DG_LO, DG_HI))

    p = samples or P_MIN
    d = argmin_dg(p) if dg is None else dg
    if samples is None:
        while NOISE_COEF * sigma / (d * math.sqrt(p)) > BUDGET + 1e-15 or (paired and p % 2):
            p += 1  # the smallest (even, with pairs) P whose noise part is within the budget
        d = argmin_dg(p) if dg is None else dg
    return dict(samples=p, dg=d, dxi=d, frames=frames, pairs=paired, sigma_px=sigma)


@pytest.mark.parametrize(
    "noise_px, detection_px, kw, stated",
    [
        (0.0, 0.0, {}, "section V: 30 x +-0.02, 1 frame, no pairs"),
        (0.3, 0.0, {}, "9 frames, sigma_e 0.1 px, dg ~0.10, 30 samples"),
        (0.0, 0.08, {}, "a rendered camera: 1 frame (nothing to average), dg ~0.09"),
        (0.3, 0.08, {}, "both: 9 frames, sigma_e 0.13 px"),
        (3.0, 0.0, {}, "3 px: 64 frames (capped), 62 samples, dg 0.15 clamped for the count"),
        (0.05, 0.0, {}, "0.05 px: 1 frame"),
        (0.0, 1e-4, {}, "a nearly exact camera: dg clamped at 0.02"),
        (0.3, 0.0, {"pairs": False}, "no pairs: P need not be even"),
        (2.0, 0.0, {"pairs": False}, "no pairs, many samples"),
        (0.3, 0.0, {"dg": 0.05}, "a given dg is kept and sets P"),
    ],
)
def test_design_is_its_stated_rule(noise_px, detection_px, kw, stated):
    """``design``: frames = ceil((noise / 0.1)^2) <= 64; sigma_e^2 = noise^2 / frames + detection^2; dg minimises
    2.7 dg^2 + 0.31 sigma_e / (dg sqrt P) within [0.02, 0.15]; P the smallest >= 30 (even with pairs) with
    0.31 sigma_e / (dg sqrt P) <= 0.1, then dg re-optimised for that P; dxi = dg; pairs on for a noisy camera."""
    d = calibration.design(noise_px, detection_px, **kw)
    want = _stated_design(noise_px, detection_px, **kw)
    got = dict(samples=d.samples, dg=d.dg, dxi=d.dxi, frames=d.frames, pairs=d.pairs, sigma_px=d.sigma_px)
    assert got == pytest.approx(want, rel=1e-12), stated


def test_design_quotes_of_the_docstring():
    """The figures the docstring quotes: dg 0.10 for 0.3 px (9 frames), 0.09-0.11 for a rendered camera (its
    detection error DETECTION_PX alone, and with 0.3 px averaged over 9 frames), 30 samples in all, 62 for 3 px."""
    det = calibration.DETECTION_PX
    assert calibration.design(0.3).dg == pytest.approx(0.10, abs=0.005)
    assert 0.09 <= calibration.design(0.0, det).dg <= calibration.design(0.3, det).dg <= 0.115
    assert calibration.design(0.3).samples == calibration.design(0.3, det).samples == 30
    assert calibration.design(3.0).samples == 62


def test_calibration_defaults_are_calibrates():
    """A ``Calibration`` built by hand (a published J, a test) describes what ``calibrate`` does by default, and
    that is section V's design: 30 samples of +-0.02 in g and xi, one frame for each pose and for s*, no pairs,
    displacements drawn from seed 0."""
    fields = {f.name: f.default for f in dataclasses.fields(calibration.Calibration)}
    params = inspect.signature(calibration.calibrate).parameters
    assert (params["samples"].default, params["dg"].default, params["dxi"].default) == (30, 0.02, 0.02)
    assert (params["frames"].default, params["pairs"].default) == (1, False)
    for name in ("dg", "dxi", "frames", "pairs"):
        assert fields[name] == params[name].default, name
    assert fields["reference_frames"] == params["frames"].default  # s* from as many frames as a pose: one

    def run(**kw):
        world = KinematicWorld(GEOM, STILL)
        world.reset(np.zeros(3), np.zeros(3), 0.0)
        return calibration.calibrate(world, ProjectionCamera(GEOM, INTR, "pixels", 0.0, None), **kw)

    default, seeded = run(), run(rng=np.random.default_rng(0))
    assert_close(default.J_s_g, seeded.J_s_g, 0.0, "rng=None is seed 0")
    assert (default.samples, default.frames, default.reference_frames, default.dg) == (30, 1, 1, 0.02)
    assert not run(rng=np.random.default_rng(1)).J_s_g.tolist() == default.J_s_g.tolist()


def test_rendered_detection_error_is_the_designs():
    """DETECTION_PX, the per-pose detection error the design assumes for a rendered camera, is what tfservo.parts.vision
    measures on the MuJoCo scene against the exact projection (u of L, M, R) over displaced calibration poses
    (|g| <= 0.12, |xi| <= 0.12 about the reference, the paper geometry): the constant is that rms rounded up, by
    at most half again (below it the design trusts the rendered signal more than it deserves; far above, it wastes
    displacement range and samples)."""
    from tfservo.parts.camera import exact_pixels
    from tfservo.parts.motion import SegmentsMotion
    from tfservo.parts.vision import detect_markers
    from tfservo.parts.worlds.mujoco_world import MujocoWorld

    rng = np.random.default_rng(11)
    world = MujocoWorld(GEOM, INTR, SegmentsMotion(()), {"settle_s": 0.1})
    err = []
    try:
        for _ in range(24):
            g, xi = rng.uniform(-0.12, 0.12, 3), float(rng.uniform(-0.12, 0.12))
            world.reset(np.zeros(3), g, xi)
            det = detect_markers(world.render(), fx=INTR.fx)
            px, visible = exact_pixels(GEOM.g_ts(g, xi), GEOM, INTR)
            assert det.valid.all() and visible.all()
            err.extend(det.uv[:, 0] - px[:, 0])
    finally:
        world.close()
    rms = float(np.sqrt(np.mean(np.square(err))))
    assert 0.05 < rms <= calibration.DETECTION_PX <= 1.5 * rms, rms


def test_design_without_arguments_is_section_v():
    """``design()``: an exact camera, the section V sizes (no noise assumed by default)."""
    assert calibration.design() == calibration.Design(30, 0.02, 0.02, 1, False, 0.0)


# ------------------------------------------------------------------------------------------ fit and warnings
def test_fit_needs_four_independent_displacements():
    """(J_s_g J_s_xi) has 12 unknowns, 4 per signal component: 4 independent displacements determine it exactly
    (noise-free: the true J back to rounding); any number of displacements that do not span (g, xi) (here 10 with
    Delta xi = 0), or fewer than 4, are refused."""
    rng = np.random.default_rng(6)
    J = rng.normal(0.0, 3.0, (3, 4))
    D = rng.uniform(-0.1, 0.1, (4, 4))
    J_g, J_xi, rms = calibration.fit_jacobian(D @ J.T, D)
    assert_close(np.c_[J_g, J_xi], J, 1e-10, "four samples")
    assert rms < 1e-12
    flat = rng.uniform(-0.1, 0.1, (10, 4)) * [1.0, 1.0, 1.0, 0.0]
    for bad in (flat, D[:3]):
        with pytest.raises(calibration.EstimationError, match="span"):
            calibration.fit_jacobian(bad @ J.T, bad)


@pytest.mark.parametrize(
    "eq18, eq18_noise, want",
    [
        (None, None, None),
        (0.4, None, None),
        (0.999, 5.0, None),  # the model's measure decides: the noise estimate is not looked at
        (1.0, None, "eq. (18) fails"),  # ">= 1": the bound itself fails
        (1.5, 0.1, "eq. (18) fails"),
        (None, 0.999, None),
        (None, 1.0, "frame noise alone"),
        (None, 1.5, "frame noise alone"),
    ],
)
def test_eq18_warnings(eq18, eq18_noise, want):
    """eq. (18) needs ||I - J_hat^-1 J|| < 1: a warning at >= 1 measured against the model, else (no model) when
    the frame noise alone is expected to reach 1; one warning at most."""
    got = calibration.eq18_warnings(eq18, eq18_noise)
    if want is None:
        assert got == []
    else:
        assert len(got) == 1 and want in got[0], got


def test_noise_error_is_given_the_averaged_variances(monkeypatch):
    """``eq18_noise`` from the frames' pooled variance var: each displaced pose's signal averages ``frames``
    frames (var / frames), s* averages ``reference_frames`` (var / reference_frames)."""
    seen = {}
    real = calibration.noise_error

    def spy(J_s_g, d_gxi, var_sample, var_star):
        seen.update(var_sample=var_sample, var_star=var_star)
        return real(J_s_g, d_gxi, var_sample, var_star)

    monkeypatch.setattr(calibration, "noise_error", spy)
    world = KinematicWorld(GEOM, STILL)
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    cam = ProjectionCamera(GEOM, INTR, "pixels", 0.3, np.random.default_rng(3))
    calibration.calibrate(world, cam, samples=8, dg=0.1, dxi=0.1, frames=3, reference_frames=12, pairs=True)
    assert seen["var_sample"] * 3 == pytest.approx(seen["var_star"] * 12, rel=1e-12)
    assert seen["var_sample"] * 3 == pytest.approx(0.3**2, rel=0.35)  # the pooled variance is the noise's


# ----------------------------------------------------------------------------------- the calibration's poses
class _PoseLog(_Recorder):
    """A recorder that also logs the poses the calibration teleports to and the frames taken."""

    def teleport(self, g_or, xi):
        self.events.append(("teleport", (np.array(g_or, dtype=float), float(xi))))
        self.world.teleport(g_or, xi)


@pytest.mark.parametrize("pairs", [False, True])
def test_teleport_displacements_are_uniform_in_the_stated_ranges(pairs):
    """``teleport`` (section V): the robot is put at g_or + Delta g, xi* + Delta xi with Delta g ~ U(-dg, dg)^3,
    Delta xi ~ U(-dxi, dxi), every second one the first negated with pairs; nothing is driven (no command, no
    step: the world's clock does not move); the robot ends at the reference."""
    rec = _PoseLog()
    g_or = np.array([0.4, -0.2, 0.3])
    rec.world.reset(g_or, g_or, 0.0)
    t0, xi_star, dg, dxi = rec.world.t, 0.25, 0.05, 0.1
    cam = ProjectionCamera(GEOM, INTR, "pixels", 0.0, None)
    calibration.calibrate(rec, cam, samples=40, dg=dg, dxi=dxi, xi_star=xi_star, pairs=pairs)  # type: ignore[arg-type]
    kinds = {k for k, _ in rec.events}
    assert kinds == {"teleport"}, kinds
    assert rec.world.t == t0
    poses = [v for _, v in rec.events]
    assert_close(poses[0][0], g_or, 0.0) and poses[0][1] == xi_star  # the reference first (s*)
    assert_close(poses[-1][0], g_or, 0.0) and poses[-1][1] == xi_star  # and last
    d = np.array([np.r_[se2.between(g_or, g), xi - xi_star] for g, xi in poses[1:-1]])
    assert d.shape == (40, 4)
    half = np.array([dg, dg, dg, dxi])
    assert (np.abs(d) <= half + 1e-12).all()
    assert (d.max(0) > 0.7 * half).all() and (d.min(0) < -0.7 * half).all()  # both signs, the whole range
    if pairs:
        assert_close(d[1::2], -d[0::2], 1e-12, "antithetic pairs")
    else:
        assert np.abs(d[1::2] + d[0::2]).min() > 1e-6


@pytest.mark.parametrize("source", ["teleport", "odometry"])
def test_calibration_about_a_panned_reference(source):
    """xi* != 0: the reference is the pan angle xi* = 0.4 rad, s* is measured there, and the displacements are
    about it: the fitted J_s_g, J_s_xi are the model's d phi_s / d(g, xi) at (0, xi*) (sensor.jacobians, finite
    differences of +-0.02: within 5 %), and s* is phi_s(0, xi*)."""
    world = KinematicWorld(GEOM, STILL)
    world.reset(np.zeros(3), np.zeros(3), 0.4)
    cam = ProjectionCamera(GEOM, INTR, "metric", 0.0, None)
    cal = calibration.calibrate(world, cam, xi_star=0.4, source=source, samples=12)
    J_g, J_xi = sensor.jacobians(np.zeros(3), 0.4, GEOM)[:2]
    assert_close(cal.s_star, sensor.phi(GEOM.g_ts(np.zeros(3), 0.4), GEOM.points_t), 1e-12, "s*")
    scale = float(np.abs(np.c_[J_g, J_xi]).max())
    assert_close(np.c_[cal.J_s_g, cal.J_s_xi], np.c_[J_g, J_xi], 0.05 * scale, source)
    assert world.xi() == pytest.approx(0.4, abs=1e-9)


# ------------------------------------------------------------------------------------- the odometry manoeuvres
@pytest.mark.parametrize("duration, n", [(1.0, 100), (0.237, 24), (0.005, 2)])
def test_move_is_a_normalised_sin2_profile(duration, n):
    """``_move``: n = max(2, ceil(duration / dt)) steps of dt, command k = d sin^2(pi (k + 1/2) / n) / (dt sum_j
    sin^2(pi (j + 1/2) / n)) (a smooth start and stop; the displacement is d exactly), then a zero command."""
    rec = _Recorder()
    d = np.array([0.12, -0.4, 0.25])
    calibration._move(rec, *d, duration, DT)  # type: ignore[arg-type]
    applies = [np.asarray(v) for k, v in rec.events if k == "apply"]
    steps = [v for k, v in rec.events if k == "advance"]
    assert steps == [DT] * n
    assert len(applies) == n + 1 and not applies[-1].any(), "the last command stops"
    assert [k for k, _ in rec.events[: 2 * n]] == ["apply", "advance"] * n
    k = np.arange(n)
    shape = np.sin(np.pi * (k + 0.5) / n) ** 2
    want = np.outer(shape / (shape.sum() * DT), d)
    assert_close(np.array(applies[:-1]), want, 1e-12)
    assert_close(np.sum(applies[:-1], axis=0) * DT, d, 1e-12, "the displacement")


def test_manoeuvre_parameters_are_the_documented_ones():
    """The manoeuvres' parameters are those the user guide states (Backends, odometry): mean rates of 0.5 rad/s
    (turn, pan) and 0.05 m/s (drive), at least 1 s a move, 2 mm below which a translation is made straight ahead,
    0.2 s at rest after each; the control step 0.01 s."""
    readme = " ".join((ROOT / "docs/guide.rst").read_text().split())
    assert "at most 0.5 rad/s in turn and pan and 0.05 m/s in drive" in readme
    assert "each move at least 1 s, a translation under 2 mm made straight ahead, and 0.2 s at rest" in readme
    assert (RATE_TURN, RATE_DRIVE, T_MIN, POS_TOL, SETTLE_S) == (0.5, 0.05, 1.0, 2e-3, 0.2)
    assert inspect.signature(calibration._go_to).parameters["dt"].default == DT


@pytest.mark.parametrize(
    "goal, th1, dl",
    [
        ((0.0015, 0.001, 0.3), 0.0, 0.0015),  # |(x, y)| = 1.8 mm < 2 mm: straight ahead, x only
        ((0.0021, 0.0021, 0.0), math.pi / 4, 0.0021 * math.sqrt(2)),  # 3.0 mm: turn to the bearing
        ((0.0, 0.2, 0.0), math.pi / 2, 0.2),  # exactly abeam: forward (behind means |bearing| > pi / 2)
        ((0.1, 0.25, 0.0), math.atan2(0.25, 0.1), math.hypot(0.1, 0.25)),  # 1.19 rad: ahead, forward
        ((-0.3, 0.1, 0.0), math.atan2(0.1, -0.3) - math.pi, -math.hypot(0.3, 0.1)),  # behind: face away, reverse
        ((-0.3, -0.1, 0.0), math.atan2(-0.1, -0.3) + math.pi, -math.hypot(0.3, 0.1)),
    ],
)
def test_manoeuvre_turns_to_the_bearing_or_away_from_it(goal, th1, dl):
    """``_go_to``'s first turn and drive: to the goal's bearing atan2(y, x) and forward by |(x, y)| when it lies
    ahead or abeam (|bearing| <= pi / 2), else facing away (bearing -+ pi) and reversing; a translation under
    POS_TOL is driven straight ahead (no first turn, x only)."""
    rec = _Recorder()
    calibration._go_to(rec, np.asarray(goal, dtype=float), 0.0, dt=DT)  # type: ignore[arg-type]
    (_, d1), (_, d2), (_, d3), _ = rec.moves()
    assert d1[1] == pytest.approx(th1, abs=1e-12)
    assert d2[0] == pytest.approx(dl, abs=1e-12)
    assert se2.wrap_angle(d1[1] + d3[1] - goal[2]) == pytest.approx(0.0, abs=1e-12)


def test_odometry_samples_are_the_drawn_displacements():
    """``odometry`` (section VI) draws the same displacements as ``teleport`` from the same generator and drives
    to each (g_or + Delta g, xi* + Delta xi) from the reference and back: on the kinematic world (exact odometry)
    the poses where the frames are taken are the teleported ones, to the manoeuvres' rounding."""

    class PoseCamera(ProjectionCamera):
        def measure(self, world):
            self.poses.append(np.r_[se2.between(world.g_or(), world.g_om()), world.xi()])
            return super().measure(world)

    seen = {}
    for source in ("teleport", "odometry"):
        world = KinematicWorld(GEOM, STILL)
        world.reset(np.zeros(3), np.zeros(3), 0.3)
        cam = PoseCamera(GEOM, INTR, "metric", 0.0, None)
        cam.poses = []
        calibration.calibrate(world, cam, samples=6, dg=0.03, dxi=0.05, xi_star=0.3, source=source)
        seen[source] = np.array(cam.poses)
    assert seen["teleport"].shape == (7, 4)  # s* at the reference, then 6 displaced poses
    assert_close(seen["odometry"], seen["teleport"], 1e-9)
