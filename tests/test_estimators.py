"""Pose estimators: model_based recovers g from exact s, model_free satisfies eq. (18) to first order."""

import numpy as np
import pytest
from conftest import assert_close

from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts import calibration, estimators
from tfservo.parts.camera import ProjectionCamera
from tfservo.parts.motion import STILL
from tfservo.parts.worlds.kinematic import KinematicWorld

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)


@pytest.mark.parametrize("units", ["metric", "pixels"])
def test_model_based_recovers_g(units, rng):
    est = estimators.ModelBasedEstimator(GEOM, INTR, units)
    for _ in range(50):
        g = rng.uniform([-1.0, -0.6, -0.4], [0.6, 0.6, 0.4])
        xi = rng.uniform(-0.3, 0.3)
        s = sensor.phi_s(g, xi, GEOM)
        s = INTR.to_pixels(s) if units == "pixels" else s
        assert_close(est.estimate(s, xi), g, 1e-6)


def test_model_based_reports_failure_and_holds():
    est = estimators.ModelBasedEstimator(GEOM, INTR, "metric", max_iter=3)
    est.g_prev = np.array([0.1, 0.0, 0.0])
    with pytest.raises(estimators.EstimationError):
        est.estimate(np.array([5.0, -5.0, 5.0]), 0.0)  # no pose gives this signal
    assert_close(est.g_prev, [0.1, 0.0, 0.0], "exact")  # the warm start is kept for the next frame


def _calibrated(source="teleport", dg=0.02, samples=30, noise_px=0.0, xi_star=0.0):
    world = KinematicWorld(GEOM, STILL)
    world.reset(np.zeros(3), np.zeros(3), xi_star)
    rng = np.random.default_rng(0)
    cam = ProjectionCamera(GEOM, INTR, "metric", noise_px, rng)
    cal = calibration.calibrate(world, cam, samples=samples, dg=dg, dxi=dg, source=source, xi_star=xi_star, rng=rng)
    return cal, world


@pytest.mark.parametrize("source", ["teleport", "odometry"])
def test_calibration_recovers_the_jacobians(source):
    cal, world = _calibrated(source)
    J_g, J_xi = sensor.jacobians(np.zeros(3), 0.0, GEOM)
    # finite displacements of size dg: the least-squares Jacobian is exact to O(dg) in relative terms
    rel = np.abs(cal.J_s_g - J_g).max() / np.abs(J_g).max()
    assert rel < 0.05, rel
    assert_close(cal.J_s_xi, J_xi, 0.05 * np.abs(J_xi).max())
    assert_close(cal.s_star, sensor.phi_s(np.zeros(3), 0.0, GEOM), "exact")
    if source == "odometry":  # the manoeuvres are undone: the robot is back at the reference
        assert se2.norm(world.g_om()) < 1e-9


def test_calibration_error_shrinks_with_dg():
    J_g, _ = sensor.jacobians(np.zeros(3), 0.0, GEOM)
    errs = [np.abs(_calibrated(dg=dg)[0].J_s_g - J_g).max() for dg in (0.08, 0.01)]
    assert errs[1] < errs[0] / 4  # O(dg): 8x smaller displacements, at least 4x smaller error


def test_model_free_satisfies_eq18_to_first_order():
    """g_tilde = g g_hat^-1 ~ (I - d psi/d g (0)) g near 0 (eq. 18), with psi the model-free estimate (15)."""
    cal, _ = _calibrated()
    est = estimators.ModelFreeEstimator(cal)
    J_g, _ = sensor.jacobians(np.zeros(3), 0.0, GEOM)
    dpsi = np.linalg.inv(cal.J_s_g) @ J_g  # d psi / d g at 0, eq. (15) with xi = xi*
    direction = np.array([0.6, -0.5, 0.62])
    resid = []
    for r in (1e-2, 1e-3):
        g = r * direction
        g_tilde = se2.compose(g, se2.inverse(est.estimate(sensor.phi_s(g, 0.0, GEOM), 0.0)))
        pred = (np.eye(3) - dpsi) @ g
        resid.append(np.linalg.norm(g_tilde - pred))
    assert resid[1] < resid[0] / 50  # the residual is second order: 10x smaller g -> ~100x smaller residual
    # the calibrated Jacobian is close to the true one, so gamma1 (Assumption IV.1) is small near 0
    assert np.linalg.norm(np.eye(3) - dpsi, 2) < 0.1


def test_calibration_rejects_degenerate_samples():
    with pytest.raises(estimators.EstimationError):
        calibration.fit_jacobian(np.zeros((3, 3)), np.zeros((3, 4)))


def test_estimator_model_apart_from_the_world():
    """estimator.model sets the estimator's geometry apart from the world's: an exact model gives zero estimation
    error in the loop, a 10 % error on the target base biases the estimate but the loop still settles (the
    robustness studied in section IV-B)."""
    from conftest import SCENARIOS, run

    from tfservo.runner import scenario

    base = ["estimator.kind=model_based", "duration=40", "recording.figure=false"]
    exact = run(scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=base)).metrics
    assert exact["est_error_max"] < 1e-6
    wrong = run(
        scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=base + ["estimator.model.a=0.275"])
    ).metrics
    assert wrong["est_error_max"] > 1e-3  # the model error shows
    assert wrong["gamma1_observed"] < 1 and wrong["final_norm_zhat"] < 1e-3 and wrong["at_rest"]
    assert wrong["max_norm_g_after"]["value"] <= wrong["eps_f"] / (1 - wrong["gamma1_observed"])  # Prop. IV.1
