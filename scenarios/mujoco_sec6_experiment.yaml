name: mujoco_sec6_experiment
description: >-
  Paper section VI experiment in MuJoCo - signal in pixels, Gaussian detection noise, first-order low-pass on s,
  model-free Jacobians calibrated from wheel-odometry displacements, pan gain 1/k_s = -d phi_hat_s,2 / d xi.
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
  units: pixels
  pan: {mode: track, ks: auto}
  noise_px: 0.3          # Gaussian, on each detected column
  lowpass_hz: 1.0        # first-order low-pass on s (section VI)
estimator:
  kind: model_free
  # Section VI: displacements driven and measured by wheel odometry. The sizes are 'auto' (calibration.design):
  # with 0.3 px noise and the rendered camera's ~0.15 px detection error, 30 displacements in antithetic pairs of
  # +-0.12 (m, rad), 9 frames averaged per pose, give ||I - J_hat^-1 J|| ~ 0.05 (eq. 18); the section V sizes
  # (+-0.02, one frame) gave 2.5.
  calibration: {source: odometry}
controller:
  epsilon: 0.3
  eta: 1.0
  K: [-0.5, -0.5, -0.5]
  # The physical robot cannot follow the unsaturated TF manoeuvres from ||g(0)|| = 1.2 (up to 2.6 m/s reversals
  # at ~1 Hz); saturation scales the whole v_bar so ||z|| still decreases (tfservo/control.py).
  v1_max: 1.0
  v2_max: 2.0
expect:
  # Proposition IV.1 gives no a-priori bound (tfservo analyze): the noise-robust odometry calibration brings
  # ||I - J_hat^-1 J|| to 0.049 and eq. (18)'s ||I - d psi/d g (0)|| to 0.11 (delta1 = 0.96), but the estimate is
  # biased at the reference (||psi(0)|| = 2.3 mm: s* is a noisy detection), so (17) holds on no ball and (19) fails.
  # So the bound is a reviewed reference, re-reviewed on main after the minimal camera scene and the noise-robust
  # calibration landed (2026-12-14): max ||g|| after the settle time was 0.328 (this file, seed 0) and 0.331 (CI form);
  # seeds 1-3 gave 0.310, 0.310, 0.296 (this file) and 0.311, 0.312, 0.288 (CI form). The bound is the largest of
  # seeds 0-3 in either form plus 0.05 (a sixth of eps_f) (was 0.63, from the calibration with eq. (18) = 4.5).
  max_norm_g_after: {t: 30.0, le: 0.39}
  # With detection noise the estimate is not a function of g (Proposition IV.2 does not apply): z_hat stays at a
  # noise floor. est_noise (3 sigma of the injected noise plus the largest detection error through ||J_s_g^-1||,
  # 0.51 here, without the low-pass) exceeds eps_f = 0.3, so it could not tell a converged z_hat, or a platform at
  # rest, from the transverse manoeuvres (size ~eps_f) that go on when z_hat does not converge: it was no check.
  # eps_f / 3 = 0.1 does tell them apart; reviewed (2026-12-14): final ||z_hat|| 0.011 (seed 0) / 0.010 (CI form),
  # seeds 1-3 0.005-0.018 / 0.003-0.017; rest excursion 0.026 / 0.026, seeds 1-3 0.030-0.040 / 0.030-0.045.
  final_norm_zhat: {le: 0.1}
  rest_excursion: {le: 0.1}
  # Issue 3's accuracy requirement for the image processing, against MuJoCo's exact camprojection.
  detection_error_px: {median_le: 0.3, max_le: 1.0}
ci:
  duration: 30.0
  expect:
    max_norm_g_after: {t: 20.0, le: 0.39}  # the reviewed references above
    final_norm_zhat: {le: 0.1}
    rest_excursion: {le: 0.1}
    detection_error_px: {median_le: 0.3, max_le: 1.0}
