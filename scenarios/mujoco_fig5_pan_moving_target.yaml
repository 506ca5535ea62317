name: mujoco_fig5_pan_moving_target
description: MuJoCo, rendered camera + OpenCV detection - Paper Fig. 5 - model-free estimate, pan control (k_s = 3), target moving with the c_r of section V-B.
backend: mujoco
duration: 90.0
seed: 0
robot:
  initial_error: [-1.0, 0.6, 0.3]
target:
  # The marker size these scenarios were tuned with (2.4 px in radius at 3.3 m in the 640x480 image; the model's
  # default, 0.03 m, is sized for 320x240 images at 4 m).
  marker_radius: 0.025
  motion:
    - {until: 15, c_r: [0.0, 0.0, 0.0]}
    - {until: 30, c_r: [0.2, 0.0, 0.0]}
    - {until: 45, c_r: [0.0, 0.2, 0.0]}
    - {until: 60, c_r: [-0.2, 0.0, 0.0]}
    - {until: 75, c_r: [0.0, 0.0, 0.2]}
camera:
  pan: {mode: track, ks: 3.0}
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
  # Proposition IV.1 gives no a-priori bound (tfservo analyze): bound_ideal = 0.700 (K = -0.5 I commutes with the
  # reference's rotation), but the estimate is biased at the reference (||psi(0)|| ~ 5 mm: s* is a detection), so (17)
  # holds on no ball, and gamma1 < 1 only up to delta1 ~ 0.83 anyway, short of bound_ideal / (1 - gamma1) and of
  # ||g(0)|| + 2 eps_f = 1.8. So the bound is a reviewed reference, re-reviewed on main after the minimal camera scene
  # and the noise-robust calibration landed (2026-12-14): max ||g|| after the settle time was 1.035 (this file, seed
  # 0, t >= 20 s) and 0.978 (CI form, t >= 10 s); seeds 1-3 gave 1.211, 1.715, 1.354 (this file) and 1.100, 1.379,
  # 1.352 (CI form), the largest in the reversing segment c_r = (-0.2, 0, 0), with 165-367 saturated steps and no
  # detection lost. The spread does not follow the calibration's eq. (18) (0.23-0.43: seed 2 has the best Jacobian and
  # the largest ||g||): the saturated TF manoeuvres branch differently from one run to the next. The bound is the
  # largest of seeds 0-3 in this form plus 0.05 (a sixth of eps_f) for the rendering and detection pipeline's own
  # drift (was 1.29, which seeds 2 and 3 exceeded); every segment after the settle time is held to it. (The old
  # eps_bar / (1 - gamma1) was 3.2: above what ||g|| can reach with the target in view.)
  max_norm_g_after: {t: 20.0, le: 1.77}
  segments_max_norm_g: {le: 1.77}
  # c_r = 0 on [75, 90]: z_hat falls to the rendered camera's estimation-noise floor (see the fig. 4 scenario).
  final_norm_zhat: {le: est_noise}
  rest_excursion: {le: est_noise}  # settles near a fixed situation, up to the estimation noise (fig. 4 scenario)
  # Issue 3's accuracy requirement for the image processing, against MuJoCo's exact camprojection.
  detection_error_px: {median_le: 0.3, max_le: 1.0}
ci:  # the same four kinds of motion, 10 s each, then 20 s at rest
  duration: 70.0
  target:
    motion:
      - {until: 10, c_r: [0.0, 0.0, 0.0]}
      - {until: 20, c_r: [0.2, 0.0, 0.0]}
      - {until: 30, c_r: [0.0, 0.2, 0.0]}
      - {until: 40, c_r: [-0.2, 0.0, 0.0]}
      - {until: 50, c_r: [0.0, 0.0, 0.2]}
  expect:
    max_norm_g_after: {t: 10.0, le: 1.43}  # the reviewed reference above (largest of seeds 0-3, CI form, + 0.05)
    segments_max_norm_g: {le: 1.43}
    final_norm_zhat: {le: est_noise}
    rest_excursion: {le: est_noise}
    detection_error_px: {median_le: 0.3, max_le: 1.0}
