"""N kinematic runs advanced together: the loop of :class:`tfservo.Simulation` on arrays of shape (N,).

Every equation is the single run's, from :mod:`tfservo.laws.kernels` with :data:`~tfservo.laws.kernels.VECTOR` ops
instead
of :data:`~tfservo.laws.kernels.SCALAR`; the run logic (camera frames at the camera rate, hold of the last valid
signal, low-pass, lost target, non-finite state) is the simulation's, member by member. The members share the
scenario except their initial error g(0) (and, optionally, their seeds): the reference motion is the same for all,
so g_or(t) is integrated once. A member whose run fails stops there, as a single run would (its trajectory ends).

Supported: ``backend: kinematic`` (projection camera, pixel noise), estimators ``model_free`` (each distinct seed
calibrated once, by the single-run code), ``model_based`` (the single estimator's damped Gauss-Newton,
:func:`tfservo.laws.kernels.model_based`, member by member: warm start from the member's last estimate, the same
iterations and stopping rule, a failed solve holds the last estimate and counts in ``estimator_failures``) and
``true``, the ``tf`` controller with its saturation, ``fixed`` and
``track`` pan, feed-forward, any motion. ``tests/test_batch.py`` holds batch and single runs equal to 1e-12.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tfservo.laws import kernels, sensor
from tfservo.laws.sensor import IMAGE_BORDER_PX, MIN_MARKER_AREA_PX
from tfservo.parts.calibration import Calibration
from tfservo.parts.control import PanTracker, TFController
from tfservo.parts.estimators import ModelBasedEstimator, ModelFreeEstimator, TrueEstimator
from tfservo.runner import metrics, theory
from tfservo.runner.adapters import marker_radius
from tfservo.runner.build import build
from tfservo.runner.scenario import Scenario
from tfservo.runner.trajectory import COLUMNS, INDEX, Trajectory

V = kernels.VECTOR


class BatchUnsupported(ValueError):
    """The scenario uses a part the batched path does not have (run it with :func:`tfservo.build` instead)."""


@dataclass
class _Member:
    """What the single-run build gives a group of members sharing a seed: calibration, gains, noise stream."""

    calibration: Calibration | None
    k_s: float
    s_m_star: float
    rng: np.random.Generator
    theory: dict[str, Any]
    prior: dict[str, Any]


@dataclass
class BatchResult:
    """N runs: ``rows`` (n_steps + 1, len(COLUMNS), N) with ``n_rows[k]`` valid rows for member k; ``metrics[k]``
    as metrics.json; ``errors[k]`` None or why member k failed."""

    scenario: Scenario
    initial_errors: np.ndarray
    seeds: np.ndarray
    rows: np.ndarray
    n_rows: np.ndarray
    errors: list[str | None]
    metrics: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0

    def __len__(self) -> int:
        return len(self.n_rows)

    def trajectory(self, k: int) -> Trajectory:
        """Member k's trajectory (a copy of its rows)."""
        return Trajectory.from_array(self.rows[: self.n_rows[k], :, k])

    def columns(self, k: int) -> dict[str, np.ndarray]:
        """Member k's trajectory columns as views (no copy), for the metrics."""
        n = int(self.n_rows[k])
        return {c: self.rows[:n, j, k] for j, c in enumerate(COLUMNS)}


def check_supported(scn: Scenario) -> None:
    """Raise :class:`BatchUnsupported` naming the first part the batched path does not implement."""
    if scn.backend != "kinematic":
        raise BatchUnsupported(f"backend: the batched path is kinematic only (got {scn.backend})")
    if scn.estimator.kind not in ("model_free", "model_based", "true"):
        raise BatchUnsupported(
            f"estimator.kind: the batched path has model_free, model_based and true (got {scn.estimator.kind})"
        )
    if scn.controller.kind != "tf":
        raise BatchUnsupported(f"controller.kind: the batched path has tf (got {scn.controller.kind})")
    if scn.faults.active:
        raise BatchUnsupported("faults: the batched path has no faults (tfservo/faults.py runs them one by one)")


def run_batch(
    scenario: Scenario,
    initial_errors: np.ndarray | Sequence[Sequence[float]],
    *,
    seeds: Sequence[int] | np.ndarray | None = None,
    with_metrics: bool = True,
    log: Callable[[str], None] = lambda s: None,
) -> BatchResult:
    """Run ``scenario`` from each g(0) in ``initial_errors`` (N, 3) at once; ``seeds`` (N,) default the
    scenario's. Returns every member's trajectory and (``with_metrics``) its metrics and checks."""
    t0 = time.perf_counter()
    scn = scenario
    check_supported(scn)
    g0 = np.atleast_2d(np.asarray(initial_errors, dtype=float))
    if g0.ndim != 2 or g0.shape[1] != 3:
        raise ValueError(f"initial_errors must have shape (N, 3), got {g0.shape}")
    n = len(g0)
    seeds_a = np.full(n, scn.seed, dtype=np.int64) if seeds is None else np.asarray(seeds, dtype=np.int64)
    if seeds_a.shape != (n,):
        raise ValueError(f"seeds must have shape ({n},), got {seeds_a.shape}")

    # What a single run builds before its loop, once per distinct seed (calibration draws from the seed's RNG).
    groups: dict[int, _Member] = {}
    for seed in np.unique(seeds_a).tolist():
        sim = build(scn.model_copy(update={"seed": int(seed)}), log=log)
        pan = sim.pan
        assert isinstance(pan, PanTracker) and isinstance(sim.controller, TFController)
        assert isinstance(sim.estimator, ModelFreeEstimator | ModelBasedEstimator | TrueEstimator)
        rng = sim.camera.rng if hasattr(sim.camera, "rng") else np.random.default_rng(int(seed))
        groups[int(seed)] = _Member(sim.calibration, pan.k_s, pan.s_m_star, rng, dict(sim.theory), sim.prior)
        ctrl, geom, motion, est = sim.controller, sim.geometry, sim.motion, sim.estimator
        intr = sim.camera.intr
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # failed members may go non-finite
        rows, n_rows, errors, lost, saturated, est_failures = _loop(
            scn, g0, seeds_a, groups, ctrl, geom, intr, motion, est
        )
    wall = time.perf_counter() - t0
    res = BatchResult(scn, g0, seeds_a, rows, n_rows, errors, wall_s=wall)
    if with_metrics:
        for k in range(n):
            grp = groups[int(seeds_a[k])]
            e_px = 3.0 * scn.camera.noise_px
            # as tfservo.runner.observers.MetricsObserver: the estimator's own Jacobian, the signal error in its units
            if e_px == 0.0 or scn.estimator.kind == "true":
                noise = 0.0
            elif isinstance(est, ModelBasedEstimator):  # the model's Jacobian at the reference, metric units
                J_model = sensor.jacobians(np.zeros(3), scn.camera.pan.xi_star, est.model)[0]
                noise = metrics.est_noise(J_model, e_px / est.intr.fx)
            else:
                assert grp.calibration is not None
                e_s = e_px if scn.camera.units == "pixels" else e_px / intr.fx
                noise = metrics.est_noise(grp.calibration.J_s_g, e_s)
            # the a-priori parts that depend on g(0) (condition (19), the transient) are the member's own
            member = theory.with_initial_error(grp.prior, g0[k])
            res.metrics.append(
                metrics.run_metrics(
                    scn.model_copy(update={"seed": int(seeds_a[k])}),
                    res.columns(k),
                    grp.theory | theory.theory_numbers(member),
                    motion,
                    est_noise=noise,
                    wall_s=wall / n,
                    error=errors[k],
                    interrupted=False,
                    detection_errors_px=[],
                    detections_lost=int(lost[k]),
                    saturated_steps=int(saturated[k]),
                    estimator_failures=int(est_failures[k]),
                    simulator_warnings={},
                    calibration=grp.calibration,
                    events=[],
                )
            )
        res.wall_s = time.perf_counter() - t0
    return res


def _per_member(values: Sequence[float], seeds: np.ndarray, groups: dict[int, Any]) -> np.ndarray:
    """An (N,) array of a per-seed value."""
    table = dict(zip(groups, values, strict=True))
    return np.array([table[int(s)] for s in seeds], dtype=float)


def _loop(
    scn: Scenario,
    g0: np.ndarray,
    seeds: np.ndarray,
    groups: dict[int, _Member],
    ctrl: TFController,
    geom: Any,
    intr: Any,
    motion: Any,
    est: Any,
) -> tuple[np.ndarray, np.ndarray, list[str | None], np.ndarray, np.ndarray, np.ndarray]:
    n = len(g0)
    rate = scn.controller.rate_hz
    dt = 1.0 / rate
    n_steps = int(round(scn.duration * rate))
    cam_period = 1.0 / scn.camera.rate_hz
    cam = scn.camera
    fx, cx = float(intr.fx), float(intr.cx)
    lim = (intr.width, intr.height, marker_radius(scn), MIN_MARKER_AREA_PX, IMAGE_BORDER_PX)
    limits = (fx, *(float(v) for v in lim))
    points = [(float(x), float(y)) for x, y in geom.points_t]
    g_tr = (float(geom.g_tr[0]), float(geom.g_tr[1]), float(geom.g_tr[2]))
    eps, eta, K = ctrl.tf.epsilon, ctrl.tf.eta, tuple(float(k) for k in np.asarray(ctrl.K).ravel())
    sat = ctrl.saturation
    oracle = scn.estimator.kind == "true"
    model_based = isinstance(est, ModelBasedEstimator)
    est_failures = np.zeros(n, dtype=np.int64)
    seed_list = list(groups)
    if model_based:  # eq. (14): the estimator's own geometry and intrinsics (shared by every seed)
        mb_model = kernels.SensorModel.of(est.model)
        mb_pixels = est.units == "pixels"
        mb_fx, mb_cx = float(est.intr.fx), float(est.intr.cx)
        g_prev = (np.zeros(n), np.zeros(n), np.zeros(n))  # each member's warm start: its last estimate
    elif not oracle:
        cals = [groups[s].calibration for s in seed_list]
        assert all(c is not None for c in cals)
        J_inv_rows = [np.linalg.inv(c.J_s_g).ravel() for c in cals if c is not None]
        J_inv = tuple(_per_member([J[j] for J in J_inv_rows], seeds, groups) for j in range(9))
        s_star = tuple(_per_member([c.s_star[j] for c in cals if c is not None], seeds, groups) for j in range(3))
        J_xi = tuple(_per_member([c.J_s_xi[j] for c in cals if c is not None], seeds, groups) for j in range(3))
        xi_star_est = _per_member([c.xi_star for c in cals if c is not None], seeds, groups)
    k_s = _per_member([groups[s].k_s for s in seed_list], seeds, groups)
    s_m_star = _per_member([groups[s].s_m_star for s in seed_list], seeds, groups)
    track = cam.pan.mode == "track"
    n_frames = int(math.floor(n_steps * dt / cam_period + 1e-9)) + 2
    noise = None
    if cam.noise_px > 0:  # each seed's stream continues from where its calibration left it, 3 draws a frame
        per_seed = {s: groups[s].rng.normal(0.0, cam.noise_px, (n_frames, 3)) for s in seed_list}
        noise = np.stack([per_seed[int(s)] for s in seeds], 1)  # (frames, N, 3)
    lowpass_a = None

    # state
    g_or = np.zeros(3)
    g_om = (g0[:, 0].copy(), g0[:, 1].copy(), g0[:, 2].copy())  # g_or(0) = identity: g_om = g(0)
    xi = np.full(n, float(scn.robot.initial_xi))
    alpha = np.zeros(n)
    s_held = [np.full(n, np.nan) for _ in range(3)]
    has_s = np.zeros(n, dtype=bool)
    last_valid_t = np.zeros(n)
    last_frame_t = np.full(n, np.nan)
    n_valid = np.full(n, 3.0)
    lost = np.zeros(n, dtype=np.int64)
    saturated = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    n_rows = np.zeros(n, dtype=np.int64)
    errors: list[str | None] = [None] * n
    rows = np.full((n_steps + 1, len(COLUMNS), n), np.nan)
    next_frame_t, frame_i = 0.0, 0
    ix = INDEX
    for i in range(n_steps + 1):
        t = i * dt
        g_or_t = (float(g_or[0]), float(g_or[1]), float(g_or[2]))
        g_or_v = (np.full(n, g_or_t[0]), np.full(n, g_or_t[1]), np.full(n, g_or_t[2]))
        g = kernels.between(V, g_or_v, g_om)
        if t >= next_frame_t - 1e-9:  # a camera frame
            next_frame_t += cam_period
            gts = kernels.g_ts(V, g_tr, g, geom.d, geom.lateral, xi)
            u, ok = [], []
            for j, (X, Y) in enumerate(kernels.points_in_camera(V, gts, points)):
                u_j = cx - fx * (Y / X)
                if noise is not None:
                    u_j = u_j + noise[frame_i, :, j]
                u.append(u_j)
                ok.append(kernels.marker_detected(V, X, Y, *limits))  # the projection camera's test
            frame_i += 1
            all_ok = ok[0] & ok[1] & ok[2]
            n_valid = ok[0].astype(float) + ok[1] + ok[2]
            s_new = u if cam.units == "pixels" else [(cx - u_j) / fx for u_j in u]
            if cam.lowpass_hz:
                if lowpass_a is None:
                    lowpass_a = [s.copy() for s in s_new]
                first = np.isnan(last_frame_t)
                a = 1.0 - np.exp(-2.0 * np.pi * cam.lowpass_hz * np.where(first, 0.0, t - last_frame_t))
                for j in range(3):
                    filt = np.where(first, s_new[j], lowpass_a[j] + a * (s_new[j] - lowpass_a[j]))
                    lowpass_a[j] = np.where(all_ok, filt, lowpass_a[j])
                s_new = lowpass_a
            for j in range(3):
                s_held[j] = np.where(all_ok, s_new[j], s_held[j])
            last_valid_t = np.where(all_ok, t, last_valid_t)
            last_frame_t = np.where(all_ok, t, last_frame_t)
            has_s |= all_ok
            lost += alive & ~all_ok
            never = alive & ~has_s
            too_long = alive & ~all_ok & (t - last_valid_t > cam.max_lost_s)
            for k in np.nonzero(never | too_long)[0].tolist():
                errors[k] = (
                    f"target not fully visible in the first camera frame ({int(n_valid[k])}/3 points)"
                    if never[k]
                    else f"target lost for more than camera.max_lost_s = {cam.max_lost_s} s at t = {t:.2f} s"
                )
            alive &= ~(never | too_long)
        if not alive.any():
            break
        s = (s_held[0], s_held[1], s_held[2])
        if oracle:
            g_hat = g
        elif model_based:
            s_metric = tuple((mb_cx - s_j) / mb_fx for s_j in s) if mb_pixels else s
            g_new, ok = kernels.model_based(V, mb_model, s_metric, xi, g_prev, est.max_iter, est.tol)
            est_failures += alive & ~ok  # the single run holds its last estimate then
            g_hat = (
                np.where(ok, g_new[0], g_prev[0]),
                np.where(ok, g_new[1], g_prev[1]),
                np.where(ok, g_new[2], g_prev[2]),
            )
            g_prev = g_hat
        else:
            g_hat = kernels.model_free(V, J_inv, s_star, J_xi, xi_star_est, s, xi)
        c_r = None
        if scn.controller.feedforward:
            c = motion.c_r(t)
            c_r = (float(c[0]), float(c[1]), float(c[2]))
        v1, v2, alpha_dot, z = kernels.tf_command(V, eps, eta, K, alpha, g_hat, c_r)
        scale = kernels.saturation_scale(V, v1, v2, sat.v1_max, sat.v2_max, sat.wheel_speed_max, sat.half_track)
        v1, v2, alpha_dot = scale * v1, scale * v2, scale * alpha_dot
        saturated += alive & (scale < 1.0)
        v_xi = k_s * (s[1] - s_m_star) - v2 if track else np.zeros(n)
        est_err = kernels.norm(V, kernels.compose(V, g, kernels.inverse(V, g_hat)))
        row = rows[i]
        for name, val in (
            ("t", t), ("g_x", g[0]), ("g_y", g[1]), ("g_theta", g[2]), ("ghat_x", g_hat[0]), ("ghat_y", g_hat[1]),
            ("ghat_theta", g_hat[2]), ("zhat_x", z[0]), ("zhat_y", z[1]), ("zhat_theta", z[2]),
            ("norm_g", kernels.norm(V, g)), ("norm_zhat", kernels.norm(V, z)), ("alpha", alpha), ("xi", xi),
            ("v1", v1), ("v2", v2), ("v_xi", v_xi), ("s_l", s[0]), ("s_m", s[1]), ("s_r", s[2]),
            ("om_x", g_om[0]), ("om_y", g_om[1]), ("om_theta", g_om[2]), ("or_x", g_or_t[0]), ("or_y", g_or_t[1]),
            ("or_theta", g_or_t[2]), ("est_error", est_err), ("n_valid", n_valid),
        ):  # fmt: skip
            row[ix[name]] = val
        n_rows += alive
        bad = alive & ~np.isfinite(row.sum(axis=0))
        for k in np.nonzero(bad)[0].tolist():
            errors[k] = f"non-finite state at t = {t:.3f} s"
        alive &= ~bad
        if i < n_steps:
            alpha = kernels.wrap(V, alpha + alpha_dot * dt)
            g_om = kernels.compose(V, g_om, kernels.exp(V, dt * v1, 0.0 * v1, dt * v2))
            xi = xi + v_xi * dt
            g_or = motion.integrate(g_or, t, dt)
    return rows, n_rows, errors, lost, saturated, est_failures
