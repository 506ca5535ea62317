name: fig5_pan_moving_target
description: Paper Fig. 5 - model-free estimate, pan control (k_s = 3), target moving with the c_r of section V-B.
backend: kinematic
duration: 90.0
seed: 0
robot:
  initial_error: [-1.0, 0.6, 0.3]
target:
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
expect:
  # Proposition IV.1: ||g|| ultimately bounded by (eps_f + ||c_r||max / k) / (1 - gamma1) = eps_bar / (1 - gamma1);
  # t = 20 s leaves the initial transient (||z(0)|| e^{-k t} = 1.3 e^{-10} ~ 6e-5).
  max_norm_g_after: {t: 20.0, le: "eps_bar / (1 - gamma1)"}
  segments_max_norm_g: {le: "eps_bar / (1 - gamma1)"}
  # c_r = 0 on [75, 90]: Proposition IV.2, z_hat -> 0. The ideal rate e^{-k 15 s} = 5.5e-4 times ||z_hat(75)||
  # (<= ~1.3) gives ~7e-4; 0.02 leaves a x30 margin since no rate is proved for the model-free estimate.
  final_norm_zhat: {le: 0.02}
  at_rest: true
