name: epsilon_bound
description: >-
  The ultimate bound against the size epsilon of the transverse function, on the paper's Fig. 5 scenario (moving
  target, ||c_r||max = 0.2, k = 0.5): max ||g|| after the 20 s transient for the true, model-based and model-free
  estimators, beside eps_f (Proposition III.1) and eps_f + ||c_r||max / k (Proposition IV.1 with gamma1 = 0), and
  the a-priori Proposition IV.1 bound of each run (theory.prop41_prior = bound_ideal / (1 - gamma1(delta1)),
  dashed; absent where condition (19) fails).
scenario: ../fig5_pan_moving_target.yaml
set: {recording.enabled: false, recording.figure: false}
axes:
  - key: controller.epsilon
    values: [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]
  - key: estimator.kind
    values: [true, model_based, model_free]
  - key: robot.initial_error  # around the paper's (-1, 0.6, 0.3): the target in view at t = 0
    random: {uniform: {low: [-1.3, -0.7, -0.35], high: [-0.7, 0.7, 0.35]}}
    n: 7
metrics:
  - max_norm_g_after.value
  - eps_f
  - theory.eps_bar
  - theory.bound_ideal
  - theory.prop41_prior
  - theory.gamma1_prior
  - theory.prior.delta1
  - theory.prior.cond19_holds
  - theory.prior.max_alpha_step
  - gamma1_observed
  - predicted_bound
  - final_norm_zhat
  - est_error_max
  - saturated_steps
plot:
  curves: {max_norm_g_after.value: [eps_f, eps_bar]}
  bounds: {max_norm_g_after.value: [theory.prop41_prior]}
  logy: [max_norm_g_after.value, final_norm_zhat, est_error_max, theory.prior.max_alpha_step]
  x: [controller.epsilon]
  y: [max_norm_g_after.value, theory.prior.delta1, theory.prior.cond19_holds, theory.prior.max_alpha_step,
      gamma1_observed, final_norm_zhat, est_error_max, passed]
ci:
  set: {duration: 30}
  axes:
    - {key: controller.epsilon, values: [0.1, 0.3]}
    - {key: estimator.kind, values: [true, model_free]}
    - key: robot.initial_error
      random: {uniform: {low: [-1.3, -0.7, -0.35], high: [-0.7, 0.7, 0.35]}}
      n: 1
