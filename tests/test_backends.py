"""The two worlds against each other, and a short closed loop through the rendered camera (MuJoCo)."""

import numpy as np
import pytest
from conftest import SCENARIOS, run

from tfservo.laws import se2
from tfservo.runner import scenario
from tfservo.runner.build import geometry


def _scn(backend: str, **camera):
    return scenario.from_dict(
        {
            "name": "cross_check",
            "backend": backend,
            "duration": 20.0,
            "robot": {"initial_error": [-0.3, 0.15, 0.1]},
            "camera": {"pan": {"mode": "track", "ks": 3.0}, **camera},
            "estimator": {"kind": "model_free"},
            "controller": {"v1_max": 0.5, "v2_max": 1.0},
            "recording": {"figure": False},
        }
    )


def test_kinematic_and_mujoco_stay_close():
    """Same scenario, exact projection sensor on both backends: the trajectories must stay close.

    Tolerance 0.15 on ||g_kin^-1 g_mujoco|| and 0.1 rad on xi. Why: the physical robot lags the kinematic one by
    (i) the pan servo, an integrated-velocity servo with time constant kv/kp = 0.025 s, so |xi_kin - xi_mj| <=
    0.025 s x |v_xi|max (~2 rad/s) = 0.05 rad; (ii) the wheel torque limit (5 N m, ~5 m/s^2 for the 20 kg base):
    each reversal of v1 (|v1| <= 0.5 m/s) lags by v1^2 / (2 a) ~ 0.025 m, and the transverse manoeuvres make a
    few reversals before settling. Measured: 0.07 and 0.05 rad. The start is gentle (||g(0)|| = 0.35) on
    purpose: from far away the TF manoeuvres branch, and a small lag sends the two runs down different (equally
    valid) branches, which a pointwise comparison cannot tell from a regression.
    """
    kin = run(_scn("kinematic"))
    mj = run(_scn("mujoco", sensor="projection"))
    gk = np.stack([kin.trajectory["g_x"], kin.trajectory["g_y"], kin.trajectory["g_theta"]], -1)
    gm = np.stack([mj.trajectory["g_x"], mj.trajectory["g_y"], mj.trajectory["g_theta"]], -1)
    assert gk.shape == gm.shape
    diff = se2.norm(se2.compose(se2.inverse(gk), gm))
    assert diff.max() < 0.15, diff.max()
    assert np.abs(kin.trajectory["xi"] - mj.trajectory["xi"]).max() < 0.1
    # both settle (Proposition IV.2) to nearby rest situations within the ultimate bound
    for r in (kin, mj):
        assert r.metrics["at_rest"] and r.metrics["final_norm_zhat"] < 1e-3
        assert r.metrics["final_norm_g"] <= r.metrics["eps_f"] / (1 - r.metrics["gamma1_observed"])
    assert abs(kin.metrics["final_norm_g"] - mj.metrics["final_norm_g"]) < 0.03


def test_mujoco_closed_loop_rendered_camera():
    """A short closed loop through rendering + detection (the CI form of the MuJoCo scenarios runs longer)."""
    scn = scenario.load(
        SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml", overrides=["duration=6", "recording.figure=false", "expect={}"]
    )
    res = run(scn)
    m = res.metrics
    assert m["error"] is None and m["detections_lost"] == 0
    de = m["detection_error_px"]
    assert de["samples"] == 3 * (6 * 30 + 1)
    assert de["median"] < 0.3 and de["max"] < 1.0  # issue 3's accuracy requirement
    nz = res.trajectory["norm_zhat"]
    assert nz[-1] < 0.5 * nz[0]  # z_hat is being driven down
    assert m["calibration"]["samples"] == 30 and m["calibration"]["cond_J_s_g"] < 200


@pytest.mark.parametrize("source", ["teleport", "odometry"])
def test_mujoco_calibration_sources_agree_with_the_model(source):
    """Calibration in the world (section V teleport, section VI odometry) recovers the analytic Jacobian up to the
    finite-displacement error (dg = 0.02) and the rendered detection error."""
    from tfservo.laws import sensor

    scn = scenario.load(
        SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml",
        overrides=[f"estimator.calibration.source={source}", "duration=0.1", "expect={}", "recording.figure=false"],
    )
    res = run(scn)
    J = np.array(res.metrics["calibration"]["J_s_g"])
    J_true, J_xi_true = sensor.jacobians(np.zeros(3), 0.0, geometry(scn))
    rel = np.abs(J - J_true).max() / np.abs(J_true).max()
    assert rel < 0.1, rel
    assert abs(res.metrics["calibration"]["J_s_xi"][1] - J_xi_true[1]) < 0.1


def test_mujoco_default_saturation_is_the_robots_wheel_limit():
    """Without v1_max/v2_max the TF controller saturates at the robot's own limit, read from the MJCF: the rim
    speed |v1| + |v2| track / 2 <= r omega_max (the diamond of CommandLimits). The rendered Fig. 4 scenario then
    runs; with no saturation at all the platform outruns its wheels and the camera loses the target (t ~ 5.7 s)."""
    import tfservo
    from tfservo.parts.control import TFController, gain_matrix

    scn = scenario.load(
        SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml",
        overrides=[
            "controller.v1_max=null",
            "controller.v2_max=null",
            "duration=8",
            "expect={}",
            "recording.figure=false",
        ],
    )
    sim = tfservo.build(scn, log=lambda s: None)
    limits = sim.world.command_limits()
    assert limits.wheel_radius == 0.1 and limits.wheel_max_speed == 20.0 and limits.track_width == 0.4  # robot.xml
    res = sim.run()
    assert res.error is None and res.metrics["saturated_steps"] > 0
    rim = np.abs(res.trajectory["v1"]) + np.abs(res.trajectory["v2"]) * 0.5 * limits.track_width
    assert rim.max() <= limits.wheel_radius * limits.wheel_max_speed + 1e-9
    unlimited = TFController(tfservo.TransverseFunction(0.3, 1.0), gain_matrix(scn.controller.K))
    lost = tfservo.build(scn, controller=unlimited, log=lambda s: None).run()
    assert lost.error is not None and "target lost" in lost.error
