name: fig4_pan_fixed_target
description: Paper Fig. 4 - model-free estimate (eq. 15), pan control (eq. 23, k_s = 3, metric units), fixed target.
backend: kinematic
duration: 60.0
seed: 0
robot:
  initial_error: [-1.0, 0.6, 0.3]
camera:
  units: metric
  pan: {mode: track, ks: 3.0}
estimator:
  kind: model_free
controller:
  epsilon: 0.3
  eta: 1.0
  K: [-0.5, -0.5, -0.5]
expect:
  # Proposition IV.1 (c_r = 0): ultimate bound eps_f / (1 - gamma1), gamma1 measured after the settle time.
  max_norm_g_after: {t: 30.0, le: "eps_f / (1 - gamma1)"}
  # Proposition IV.2: z_hat -> 0, rest. 1e-3 ~ eps_f / 300 (no rate is given for the model-free estimate).
  final_norm_zhat: {le: 1.0e-3}
  at_rest: true
