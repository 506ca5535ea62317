name: convergence_region
description: >-
  Which initial errors converge: the paper's Fig. 4 scenario (fixed target, pan control) from 300 random g(0)
  over 4.5 m x 4 m x 3 rad, true and model-free estimators. A run passes when it completes (the target never lost
  longer than camera.max_lost_s) and meets Fig. 4's checks (ultimate bound, ||z_hat|| <= 1e-3, at rest). Ringed:
  the starts where the paper's condition (19) holds a priori (gamma1(delta) sampled over visible poses, delta1,
  ||g(0)|| < delta1 - 2 eps_f; tfservo.theory), the picture of its conservatism.
scenario: ../fig4_pan_fixed_target.yaml
set: {recording.enabled: false, recording.figure: false}
axes:
  - key: estimator.kind
    values: [true, model_free]
  - key: robot.initial_error
    random: {uniform: {low: [-3.0, -2.0, -1.5], high: [1.5, 2.0, 1.5]}}
    n: 300
metrics:
  - final_norm_g
  - final_norm_zhat
  - max_norm_g_after.value
  - at_rest
  - detections_lost
  - theory.prior.cond19_holds
  - theory.prior.delta1
  - theory.delta1_prior
plot:
  logy: [final_norm_zhat]
  y: [max_norm_g_after.value, final_norm_zhat, passed]
  region_mark: theory.prior.cond19_holds
  region_mark_label: (19) holds
  region_radius: cond19
ci:
  set: {duration: 30}
  axes:
    - {key: estimator.kind, values: [model_free]}
    - key: robot.initial_error
      random: {uniform: {low: [-3.0, -2.0, -1.5], high: [1.5, 2.0, 1.5]}}
      n: 6
