name: fig5_moderate_faults
description: Fig. 5 with moderate faults at once (tfservo/faults.py) - pixel noise, drop-outs, latency, a 10 % larger wheel, pan backlash, an occluder crossing the view - holding the last estimate while the target is lost.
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
faults:
  noise_px: 0.3
  dropout: 0.05            # 14 % of the frames lose a point
  latency_frames: 2        # 67 ms
  wheel_scale: 1.1
  pan_backlash: 0.01       # rad
  occluders:               # a 100 px band crossing the image in 2 s during the lateral segment
    - {t0: 33, t1: 35, columns: [-100, 0], to_columns: [640, 740]}
  on_lost: hold
expect:
  # Fig. 5's bound, 1.12 (a reviewed reference, see fig5_pan_moving_target.yaml), plus each fault's a-priori share
  # (tests/test_faults.py has the derivations): noise 0.3 px, ||J_s_g^-1|| 3 sigma sqrt(3) / f_x x sqrt(k dt /
  # (2 - k dt)) = 0.015; backlash, ||J_s_g^-1 J_s_xi|| 0.005 = 0.006; latency, ||c_r||max x 67 ms = 0.013;
  # drop-outs, ||c_r||max x a 3-frame loss (0.1 s) = 0.02; the occluder, ||c_r||max x 0.4 s (the band hides
  # each point for 0.27 s, the three in turn) = 0.08; the larger wheel raises the loop gain (K -> 1.1 K) and adds
  # nothing. Sum 1.254 -> 1.25. Measured 0.965 (seed 0; seeds 1-3 0.982-0.999).
  max_norm_g_after: {t: 20.0, le: 1.25}
  # The noise is in z_hat = g_hat f(alpha)^-1 unfiltered: 3 sigma of eq. (15)'s estimate, ||J_s_g^-1|| 3 sqrt(3)
  # 0.3 px / f_x = 0.163 -> 0.17. Measured 0.030.
  final_norm_zhat: {le: 0.17}
