name: jacobian_scale
description: >-
  A mis-scaled Jacobian: the model-free estimator's calibrated J_s_g multiplied by 0.1 to 10 (g_hat scaled by the
  inverse, ||I - d psi/dg (0)|| = |1 - 1 / factor| near the reference), on the paper's Fig. 4 scenario (fixed
  target), from random initial errors: does the loop still converge where eq. (18) (< 1: local convergence,
  Proposition IV.2) holds (shaded), and where it does not?
scenario: ../fig4_pan_fixed_target.yaml
set: {recording.enabled: false, recording.figure: false}
axes:
  - key: estimator.jacobian_scale
    values: [0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.75, 0.9, 1.0, 1.25, 1.5, 2.0, 3.0, 5.0, 10.0]
  - key: robot.initial_error
    random: {uniform: {low: [-1.3, -0.7, -0.35], high: [-0.7, 0.7, 0.35]}}
    n: 8
metrics:
  - max_norm_g_after.value
  - final_norm_zhat
  - final_norm_g
  - gamma1_observed
  - est_error_max
  - at_rest
  - theory.prior.eq18_norm
  - theory.prior.calibration_I_minus_Jhat_inv_J
plot:
  logy: [final_norm_zhat, max_norm_g_after.value, theory.prior.eq18_norm, gamma1_observed]
  x: [estimator.jacobian_scale]
  logx: [estimator.jacobian_scale]
  y: [max_norm_g_after.value, final_norm_zhat, theory.prior.eq18_norm, gamma1_observed, at_rest, passed]
  holds: {key: theory.prior.eq18_norm, below: 1.0, label: "eq. (18) holds: ||I - dpsi/dg(0)|| < 1"}
ci:
  set: {duration: 30}
  axes:
    - {key: estimator.jacobian_scale, values: [0.5, 1.0, 2.0]}
    - key: robot.initial_error
      random: {uniform: {low: [-1.3, -0.7, -0.35], high: [-0.7, 0.7, 0.35]}}
      n: 1
