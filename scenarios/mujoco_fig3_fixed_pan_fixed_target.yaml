name: mujoco_fig3_fixed_pan_fixed_target
description: MuJoCo, rendered camera + OpenCV detection - Paper Fig. 3 - model-free estimate (eq. 15), no pan control (xi = 0), fixed target.
backend: mujoco
duration: 60.0
seed: 0
robot:
  initial_error: [-1.0, 0.6, 0.3]
target:
  # The marker size these scenarios were tuned with (2.4 px in radius at 3.3 m in the 640x480 image; the model's
  # default, 0.03 m, is sized for 320x240 images at 4 m).
  marker_radius: 0.025
camera:
  pan: {mode: fixed}
estimator:
  kind: model_free
controller:
  epsilon: 0.3
  eta: 1.0
  K: [-0.5, -0.5, -0.5]
  # The physical robot cannot follow the unsaturated TF manoeuvres from ||g(0)|| = 1.2 (up to 2.6 m/s reversals
  # at ~1 Hz); saturation scales the whole v_bar so ||z|| still decreases (tfservo/control.py).
  v1_max: 1.0
  v2_max: 2.0
expect:
  # Proposition IV.1 gives no a-priori bound (tfservo analyze): the estimate is biased at the reference (||psi(0)|| ~ 5
  # mm: s* is a detection), so (17) holds on no ball, and even away from 0 gamma1 < 1 only up to delta1 ~ 0.20 (pan
  # fixed), short of ||g(0)|| + 2 eps_f = 1.8. So the bound is a reviewed reference, re-reviewed on main after the
  # minimal camera scene and the noise-robust calibration landed (2026-12-14): max ||g|| after the settle time was
  # 0.396 (this file, seed 0) and 0.387 (CI form); calibration seeds 1-3 gave 0.258, 0.331, 0.448 (this file) and
  # 0.262, 0.327, 0.451 (CI form): the rendered camera's ~0.1 px detection error enters the calibrated Jacobian
  # (||I - J_hat^-1 J|| = 0.39 at seed 0) and the ultimate ||g|| follows it. The bound is the largest of seeds 0-3 in
  # either form plus 0.05 (a sixth of eps_f) for the rendering and detection pipeline's own drift (was 0.48).
  max_norm_g_after: {t: 30.0, le: 0.51}
  # z_hat cannot converge below the estimation noise of the rendered camera: detection errors of ~0.1-0.3 px
  # change the eq. (15) estimate by up to est_noise = ||J_s_g^-1|| sqrt(3) e_s (tfservo/bounds.py); the estimate is
  # then no longer a smooth function of g, which Proposition IV.2 needs for z_hat -> 0.
  final_norm_zhat: {le: est_noise}
  # ... and the platform settles near a fixed situation, wandering by no more than that estimation noise:
  # its distance to the final pose over the last 5 s stays below est_noise (a few cm; the TF manoeuvres that go on
  # while z_hat does not converge are ~eps_f = 0.3 in size).
  rest_excursion: {le: est_noise}
  # Issue 3's accuracy requirement for the image processing, against MuJoCo's exact camprojection.
  detection_error_px: {median_le: 0.3, max_le: 1.0}
ci:  # shorter run in CI; the settle time moves with it, the bounds are the same theory
  duration: 30.0
  expect:
    max_norm_g_after: {t: 20.0, le: 0.51}  # the reviewed reference above
    final_norm_zhat: {le: est_noise}
    rest_excursion: {le: est_noise}
    detection_error_px: {median_le: 0.3, max_le: 1.0}
