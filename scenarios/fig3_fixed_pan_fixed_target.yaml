name: fig3_fixed_pan_fixed_target
description: Paper Fig. 3 - model-free estimate (eq. 15), no pan control (xi = 0), fixed target.
backend: kinematic
duration: 60.0
seed: 0
robot:
  initial_error: [-1.0, 0.6, 0.3]
camera:
  pan: {mode: fixed}
estimator:
  kind: model_free
controller:
  epsilon: 0.3
  eta: 1.0
  K: [-0.5, -0.5, -0.5]
expect:
  # Proposition IV.1 with c_r = 0: ||g|| is ultimately bounded by eps_f / (1 - gamma1), gamma1 of Assumption IV.1
  # measured on the run after the settle time (where the bound is checked).
  max_norm_g_after: {t: 30.0, le: "eps_f / (1 - gamma1)"}
  # Proposition IV.2: z_hat -> 0 exponentially and the platform comes to rest. The theory gives no rate with a
  # model-free estimate; 1e-3 is ~1/300 of eps_f, far above the ideal e^{-k 60 s} ~ 1e-13.
  final_norm_zhat: {le: 1.0e-3}
  at_rest: true
