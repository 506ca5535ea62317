"""The batched kinematic path against single runs: the same equations (tfservo.kernels), equal to 1e-12."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS, assert_close, run

from tfservo import batch, scenario

KINEMATIC = sorted(
    p.stem
    for p in SCENARIOS.glob("*.yaml")
    if (scn := scenario.load(p)).backend == "kinematic" and not scn.faults.active  # faults run one by one
)
SKIP_KEYS = {"wall_s", "real_time_factor", "events"}
# eps = 0.05 started 1.3 from the reference (member 2): the law turns alpha by up to ~2 rad a step in the transient,
# and numpy's and math's sin/cos differ in the last ulp: the two paths part by ~2e-12 over the 3000 steps.
TOL = {"prop41_model_free_near_reference": 1e-10}


def _numbers(m, prefix=""):
    if isinstance(m, dict):
        for k, v in m.items():
            if k not in SKIP_KEYS:
                yield from _numbers(v, f"{prefix}.{k}")
    elif isinstance(m, list):
        for i, v in enumerate(m):
            yield from _numbers(v, f"{prefix}[{i}]")
    else:
        yield prefix, m


@pytest.mark.parametrize("name", KINEMATIC)
def test_batch_equals_single_runs(name):
    """Each member of a batch equals the single run from its initial error: trajectory and metrics to 1e-12."""
    overrides = ["duration=30", "recording.figure=false"]
    scn = scenario.load(SCENARIOS / f"{name}.yaml", overrides=overrides)
    g0 = np.array([scn.robot.initial_error, [-0.8, -0.4, -0.2], [-1.2, 0.3, 0.5]])
    res = batch.run_batch(scn, g0)
    for k, g in enumerate(g0):
        single = run(
            scenario.load(SCENARIOS / f"{name}.yaml", overrides=[*overrides, f"robot.initial_error={g.tolist()}"])
        )
        assert res.errors[k] == single.error
        b, s = res.trajectory(k), single.trajectory
        assert len(b) == len(s)
        tol = TOL.get(name, 1e-12)
        assert_close(b.array(), s.array(), tol, f"{name} member {k}")
        mb, ms = dict(_numbers(res.metrics[k])), dict(_numbers(single.metrics))
        assert mb.keys() == ms.keys()
        for key, v in ms.items():
            if isinstance(v, float) and np.isnan(v):  # e.g. a bound the theory does not give this member
                assert isinstance(mb[key], float) and np.isnan(mb[key]), key
            elif isinstance(v, float):
                assert abs(mb[key] - v) <= tol * max(1.0, abs(v)), (key, mb[key], v)
            else:
                assert mb[key] == v, key


def test_batch_with_noise_lowpass_and_seeds():
    """Pixel noise (each seed's stream after its calibration), the low-pass filter, pixel units, auto k_s."""
    sets = ["duration=20", "recording.figure=false", "camera.noise_px=0.3", "camera.lowpass_hz=1.0"]
    base = scenario.load(
        SCENARIOS / "mujoco_sec6_experiment.yaml",
        overrides=[
            *sets,
            "backend=kinematic",
            "estimator.calibration.source=teleport",
            "controller.v1_max=null",
            "controller.v2_max=null",
        ],
    )
    g0 = np.array([[-1.0, 0.6, 0.3], [-0.5, 0.2, 0.1], [-1.0, 0.6, 0.3]])
    seeds = [0, 0, 7]
    res = batch.run_batch(base, g0, seeds=seeds)
    for k in range(3):
        one = base.model_copy(
            update={"seed": seeds[k], "robot": base.robot.model_copy(update={"initial_error": tuple(g0[k])})}
        )
        single = run(one)
        b, s = res.trajectory(k).array(), single.trajectory.array()
        # 1e-12 relative to the value (the signal is in pixels here, ~10^2): rounding carried through the loop
        assert np.all(np.abs(b - s) <= 1e-12 * np.maximum(1.0, np.abs(s))), f"member {k}: {np.abs(b - s).max()}"
    assert not np.allclose(res.trajectory(0)["s_m"], res.trajectory(2)["s_m"])  # another seed, other noise


def test_failed_members_stop_like_single_runs():
    """A member whose target leaves the field of view fails at the same step as its single run; others go on."""
    scn = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["duration=10", "recording.figure=false"])
    g0 = np.array([[-1.0, 0.6, 0.3], [-1.0, 0.6, 1.6]])  # the second starts facing away: not visible at t = 0
    res = batch.run_batch(scn, g0)
    assert res.errors[0] is None and "first camera frame" in res.errors[1]
    assert res.n_rows[1] == 0 and res.n_rows[0] == 301


def test_unsupported_parts_are_named():
    with pytest.raises(batch.BatchUnsupported, match="backend"):
        batch.run_batch(scenario.load(SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml"), [[0, 0, 0]])
    with pytest.raises(batch.BatchUnsupported, match="estimator"):
        batch.run_batch(
            scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["estimator.kind=model_based"]),
            [[0, 0, 0]],
        )
