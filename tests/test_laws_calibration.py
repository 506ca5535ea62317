"""The calibration's parts on their own (section V, VI): the odometry manoeuvres' timing against their stated mean
rates, the design's frame cap, and the frames' pooled scatter (the input of ``eq18_noise``) against the camera's
known noise and numpy's sample variance."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import assert_close

from tfservo import calibration, se2, sensor
from tfservo.calibration import POS_TOL, RATE_DRIVE, RATE_TURN, SETTLE_S, T_MIN
from tfservo.camera import ProjectionCamera
from tfservo.motion import STILL
from tfservo.worlds.kinematic import KinematicWorld

GEOM = sensor.Geometry()
INTR = sensor.Intrinsics(640, 480, 90.0)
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
