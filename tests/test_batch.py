"""The batched kinematic path against single runs: the same equations (tfservo.laws.kernels), equal to 1e-12."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENARIOS, assert_close, run

from tfservo.laws import kernels, sensor
from tfservo.runner import batch, scenario

KINEMATIC = sorted(p.stem for p in SCENARIOS.glob("*.yaml") if scenario.load(p).backend == "kinematic")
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


def _assert_members_equal_single_runs(res, load, g0, tol, what, seeds=None):
    """Each member k of ``res`` equals the single run of ``load(g0[k])`` (``load(g0[k], seeds[k])`` with seeds):
    errors, trajectory, every metric."""
    singles = []
    for k, g in enumerate(g0):
        single = run(load(g) if seeds is None else load(g, seeds[k]))
        singles.append(single)
        assert res.errors[k] == single.error, what
        b, s = res.trajectory(k), single.trajectory
        assert len(b) == len(s), what
        assert_close(b.array(), s.array(), tol, f"{what} member {k}")
        mb, ms = dict(_numbers(res.metrics[k])), dict(_numbers(single.metrics))
        assert mb.keys() == ms.keys()
        for key, v in ms.items():
            if isinstance(v, float) and np.isnan(v):  # e.g. a bound the theory does not give this member
                assert isinstance(mb[key], float) and np.isnan(mb[key]), key
            elif isinstance(v, float):
                assert abs(mb[key] - v) <= tol * max(1.0, abs(v)), (key, mb[key], v)
            else:
                assert mb[key] == v, key
    return singles


@pytest.mark.parametrize("name", KINEMATIC)
def test_batch_equals_single_runs(name):
    """Each member of a batch equals the single run from its initial error: trajectory and metrics to 1e-12."""
    overrides = ["duration=30", "recording.figure=false"]
    scn = scenario.load(SCENARIOS / f"{name}.yaml", overrides=overrides)
    g0 = np.array([scn.robot.initial_error, [-0.8, -0.4, -0.2], [-1.2, 0.3, 0.5]])
    res = batch.run_batch(scn, g0, max_rows=None)

    def load(g):
        return scenario.load(SCENARIOS / f"{name}.yaml", overrides=[*overrides, f"robot.initial_error={g.tolist()}"])

    _assert_members_equal_single_runs(res, load, g0, TOL.get(name, 1e-12), name)


#: model_based (eq. 14) batched: a moving target; pixels, noise and a model that is not the world's (the estimator's
#: own a and field of view; k_s = -3 / f_x in pixels); 3 Gauss-Newton iterations with noise, where some steps
#: fail and hold the last estimate (now and then for the first two starts, every step for the third).
#: Each case: (scenario, overrides, initial errors); the last start faces away and fails in the first frame.
FACING_AWAY = [-1.0, 0.6, 1.6]
MODEL_BASED = {
    "fig5": ("fig5_pan_moving_target", [], [[-1.0, 0.6, 0.3], [-0.8, -0.4, -0.2], FACING_AWAY]),
    "pixels_noise_wrong_model": (
        "fig4_pan_fixed_target",
        [
            "camera.units=pixels",
            "camera.pan.ks=-0.009375",
            "camera.noise_px=0.3",
            "estimator.model.a=0.27",
            "estimator.model.fovx_deg=88",
        ],
        [[-1.0, 0.6, 0.3], [-1.2, 0.3, 0.5], FACING_AWAY],
    ),  # fmt: skip
    "max_iter_3": (
        "fig4_pan_fixed_target",
        ["estimator.max_iter=3", "camera.noise_px=0.3"],
        [[-0.2, -0.1, -0.05], [-0.15, 0.1, 0.0], [-0.2, 0.0, 0.0], FACING_AWAY],
    ),
}


@pytest.mark.parametrize(("case", "tail"), [(case, 0) for case in MODEL_BASED] + [("max_iter_3", 2)])
def test_model_based_batch_equals_single_runs(case, tail, monkeypatch):
    """The batched Gauss-Newton (tfservo.laws.kernels.model_based on arrays) follows each member's single run to 1e-12:
    the same warm starts, iterations, stopping rule and failures (held estimates, estimator_failures). ``tail``:
    the members left when the iterations go on with floats (0: arrays throughout; 2: both within a solve)."""
    monkeypatch.setattr(kernels, "GN_SCALAR_TAIL", tail)
    name, extra, starts = MODEL_BASED[case]
    overrides = ["duration=20", "recording.figure=false", "estimator.kind=model_based", *extra]
    scn = scenario.load(SCENARIOS / f"{name}.yaml", overrides=overrides)
    g0 = np.array(starts)
    res = batch.run_batch(scn, g0, max_rows=None)
    assert res.errors[-1] is not None and all(e is None for e in res.errors[:-1])

    def load(g):
        return scenario.load(SCENARIOS / f"{name}.yaml", overrides=[*overrides, f"robot.initial_error={g.tolist()}"])

    singles = _assert_members_equal_single_runs(res, load, g0, 1e-12, case)
    failures = [s.metrics["estimator_failures"] for s in singles[:-1]]
    if case == "max_iter_3":  # the failure path, member by member: now and then, and always
        steps = len(singles[0].trajectory)
        assert 0 < failures[0] < steps and 0 < failures[1] < steps and failures[0] != failures[1], failures
        assert failures[2] == steps, failures
    else:
        assert not any(failures), failures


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
    res = batch.run_batch(base, g0, seeds=seeds, max_rows=None)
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
    res = batch.run_batch(scn, g0, max_rows=None)
    assert res.errors[0] is None and "first camera frame" in res.errors[1]
    assert res.n_rows[1] == 0 and res.n_rows[0] == 301


#: Every fault and every on_lost policy, batched against single runs: (scenario, overrides). The estimators
#: (model_free, model_based, true), the pan (track, fixed), the feed-forward (on, off) and the low-pass vary
#: across the cases; members 0 and 1 share seed 0 (one fault stream), member 2 has seed 5 (another).
FAULTS = {
    "noise_px": ("fig4_pan_fixed_target", ["faults.noise_px=0.5"]),
    "dropout+fail": ("fig4_pan_fixed_target", ["faults.dropout=0.2", "estimator.kind=model_based"]),
    "dropout+hold": ("fig5_pan_moving_target", ["faults.dropout=0.2", "faults.on_lost=hold"]),
    "dropout+stop": ("fig5_pan_moving_target", ["faults.dropout=0.3", "faults.on_lost=stop"]),
    "stop+fixed_pan+true": (
        "fig3_fixed_pan_fixed_target",
        ["faults.dropout=0.3", "faults.on_lost=stop", "estimator.kind=true"],
    ),
    "latency+ff+true": ("ideal_true_moving_target_ff", ["faults.latency_frames=3", "faults.dropout=0.1"]),
    "wheel_scale+model_based+ff": (
        "fig5_pan_moving_target",
        ["faults.wheel_scale=1.1", "estimator.kind=model_based", "controller.feedforward=true"],
    ),
    "pan_backlash": ("fig4_pan_fixed_target", ["faults.pan_backlash=0.05"]),
    "occluder+hold": (
        "fig4_pan_fixed_target",
        [
            "faults.occluders=[{t0: 2, t1: 4, columns: [-100, 0], to_columns: [640, 740], rows: [0, 480]}]",
            "faults.on_lost=hold",
        ],
    ),  # fmt: skip
    "lowpass+dropout+hold": (
        "fig4_pan_fixed_target",
        ["camera.lowpass_hz=1.0", "camera.noise_px=0.3", "faults.dropout=0.2", "faults.on_lost=hold"],
    ),
    "max_lost_s": ("fig4_pan_fixed_target", ["faults.dropout=0.7", "faults.on_lost=stop", "camera.max_lost_s=0.5"]),
    "moderate_faults": ("fig5_moderate_faults", []),
}


@pytest.mark.parametrize("case", FAULTS)
def test_faults_and_lost_policies_batch_equal_single_runs(case):
    """Each fault and each on_lost policy runs batched, member by member as its single run (1e-12): the same
    fault draws (the member's seed), the same lost frames, held estimates, stops and searches, failures."""
    name, extra = FAULTS[case]
    overrides = ["duration=10", "recording.figure=false", *extra]
    scn = scenario.load(SCENARIOS / f"{name}.yaml", overrides=overrides)
    g0 = np.array([scn.robot.initial_error, [-0.8, -0.4, -0.2], [-1.2, 0.3, 0.5]])
    seeds = [0, 0, 5]
    res = batch.run_batch(scn, g0, seeds=seeds, max_rows=None)

    def load(g, seed):
        return scenario.load(
            SCENARIOS / f"{name}.yaml", overrides=[*overrides, f"robot.initial_error={g.tolist()}", f"seed={seed}"]
        )

    singles = _assert_members_equal_single_runs(res, load, g0, 1e-12, case, seeds)
    lost = [s.metrics["detections_lost"] for s in singles]
    if "dropout" in case or "occluder" in case or case == "max_lost_s":
        assert all(n > 0 for n in lost), lost  # the fault acted
    if case == "max_lost_s":
        assert any(s.error is not None for s in singles)  # the target lost too long fails a member
    if "stop" in case:  # the platform stopped while lost
        v = res.trajectory(0)
        assert np.any((v["v1"] == 0.0) & (v["v2"] == 0.0))


def test_decimated_rows_are_the_single_runs_rows():
    """A batch keeps max_rows rows per member, evenly spaced (the metrics see every step): each is the single
    run's row at that step."""
    scn = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["duration=10", "recording.figure=false"])
    g0 = np.array([scn.robot.initial_error, [-1.0, 0.6, 1.6]])  # the second fails at once
    res = batch.run_batch(scn, g0, max_rows=40)
    single = run(scn).trajectory.array()
    assert 20 <= len(res.row_steps) <= 40 and res.row_steps[0] == 0
    assert np.all(np.diff(res.row_steps) == res.row_steps[1])  # evenly spaced
    assert_close(res.trajectory(0).array(), single[res.row_steps], 1e-12)
    assert len(res.trajectory(1)) == 0 and res.n_rows[0] == len(single)
    full = batch.run_batch(scn, g0[:1], max_rows=None)
    assert res.metrics[0]["max_norm_g_after"] == full.metrics[0]["max_norm_g_after"]


def test_unsupported_parts_are_named():
    """A part that cannot run batched says so itself (no ``batched`` classmethod): check_supported names it,
    without building anything; one that declares it is batched."""
    with pytest.raises(batch.BatchUnsupported, match="backend: the world 'mujoco' .*one at a time"):
        batch.run_batch(scenario.load(SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml"), [[0, 0, 0]])
    fig4 = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml")

    class Scalar:  # a user's estimator: estimate() only
        def __init__(self, ctx):
            pass

        def estimate(self, s, xi):
            return np.zeros(3)

    class Lanes(Scalar):  # the same, declaring a batched form
        @classmethod
        def batched(cls, parts, index):
            return parts[0]

    tfservo_registry = batch.REGISTRY
    tfservo_registry.register("estimator", "scalar_only", Scalar)
    tfservo_registry.register("estimator", "with_lanes", Lanes)
    try:
        for kind, ok in (("scalar_only", False), ("with_lanes", True), ("nowhere", False)):
            scn = fig4.model_copy(update={"estimator": fig4.estimator.model_copy(update={"kind": kind})})
            if ok:
                batch.check_supported(scn)
            else:
                with pytest.raises(batch.BatchUnsupported, match="estimator.kind"):
                    batch.check_supported(scn)
    finally:
        tfservo_registry.unregister("estimator", "scalar_only")
        tfservo_registry.unregister("estimator", "with_lanes")


GEOMS = [sensor.Geometry(), sensor.Geometry(0.3, 0.2, (-2.0, 0.4, 0.3), 0.45, 0.07)]  # lateral mount, turned g_tr


@pytest.mark.parametrize("geom", GEOMS)
def test_kernel_signal_and_jacobian_match_the_sensor_reference(geom, rng):
    """kernels.phi_s_jacobian (eq. 14's phi_s and d phi_s / d g, SCALAR and VECTOR) equals sensor.phi_s and the
    analytic sensor.jacobians (themselves checked against finite differences in test_sensor.py)."""
    model = kernels.SensorModel.of(geom)
    g = rng.uniform([-1.0, -0.6, -0.4], [0.6, 0.6, 0.4], (20, 3))
    xi = rng.uniform(-0.3, 0.3, 20)
    s_v, J_v = kernels.phi_s_jacobian(kernels.VECTOR, model, tuple(g.T), xi)
    J_ref, _ = sensor.jacobians(g, xi, geom)
    assert_close(np.array(s_v).T, sensor.phi_s(g, xi, geom), 1e-12)
    assert_close(np.array(J_v).T.reshape(-1, 3, 3), J_ref, 1e-12)
    s_s, J_s = kernels.phi_s_jacobian(kernels.SCALAR, model, tuple(g[0].tolist()), float(xi[0]))
    assert_close(s_s, np.array(s_v)[:, 0], 1e-15)
    assert_close(J_s, np.array(J_v)[:, 0], 1e-15)


def test_solve3_and_its_singular_flag(rng):
    A = rng.normal(size=(50, 3, 3))
    b = rng.normal(size=(50, 3))
    x, det = kernels.solve3(kernels.VECTOR, tuple(A.reshape(50, 9).T), tuple(b.T))
    assert_close(np.array(x).T, np.linalg.solve(A, b[..., None])[..., 0], 1e-9)
    assert_close(det, np.linalg.det(A), 1e-12)
    _, det0 = kernels.solve3(kernels.SCALAR, (1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 1.0, 1.0), (1.0, 1.0, 1.0))
    assert det0 == 0.0


def test_gauss_newton_step_limit_and_failures():
    """The step limit (0.5 m/rad), the convergence to the pose, and failures on a signal no pose gives, the same
    for SCALAR and for each member of VECTOR."""
    model = kernels.SensorModel.of(GEOMS[0])
    g_true = np.array([[-1.0, 0.6, 0.3], [0.1, -0.1, 0.05], [0.0, 0.0, 0.0]])
    xi = np.array([0.1, -0.1, 0.0])
    s = sensor.phi_s(g_true, xi, GEOMS[0])
    s[2] = 0.0  # no pose puts L, M and R (not collinear) on the optical axis
    g1, ok1 = kernels.model_based(kernels.VECTOR, model, tuple(s.T), xi, (np.zeros(3),) * 3, 1, 1e-10)
    assert kernels.norm(kernels.SCALAR, [g1[0][0], g1[1][0], g1[2][0]]) == pytest.approx(0.5, abs=1e-12)
    assert not ok1.any()
    g, ok = kernels.model_based(kernels.VECTOR, model, tuple(s.T), xi, (np.zeros(3),) * 3, 30, 1e-10)
    assert ok.tolist() == [True, True, False]
    assert_close(np.array(g).T[:2], g_true[:2], 1e-12)
    for k in range(3):
        gk, okk = kernels.model_based(kernels.SCALAR, model, tuple(s[k].tolist()), float(xi[k]), (0.0,) * 3, 30, 1e-10)
        assert okk == ok[k]
        if okk:
            assert_close(gk, np.array(g)[:, k], 1e-15)


@pytest.mark.parametrize("max_iter", [2, 3, 4, 6])
def test_gauss_newton_on_arrays_follows_each_member(max_iter, monkeypatch, rng):
    """VECTOR (arrays throughout, or the last few iterating members on floats) and SCALAR member by member: the same
    verdict and the same pose, for solves cut short at max_iter and for failed ones."""
    model = kernels.SensorModel.of(GEOMS[1])
    g_true = rng.uniform([-1.2, -0.6, -0.5], [0.6, 0.6, 0.5], (12, 3))
    xi = rng.uniform(-0.3, 0.3, 12)
    s = sensor.phi_s(g_true, xi, GEOMS[1])
    s[0] = 0.0  # no pose gives it
    start = g_true + rng.normal(size=(12, 3)) * np.logspace(-6, -0.5, 12)[:, None]  # warm starts, near to far
    g0 = tuple(start.T)
    scalar = [kernels.model_based(kernels.SCALAR, model, tuple(s[k].tolist()), float(xi[k]), tuple(start[k].tolist()),
                                  max_iter, 1e-10) for k in range(12)]  # fmt: skip
    ok_s = np.array([ok for _, ok in scalar])
    assert not ok_s[0]
    assert 1 < ok_s.sum() < 11 or max_iter == 6, ok_s  # cut short: some converge, some not
    for tail in (0, 2, 6, 11):  # the hand-over to floats after 0 to a few iterations
        monkeypatch.setattr(kernels, "GN_SCALAR_TAIL", tail)
        g, ok = kernels.model_based(kernels.VECTOR, model, tuple(s.T), xi, g0, max_iter, 1e-10)
        assert ok.tolist() == ok_s.tolist(), (tail, ok, ok_s)
        for k in np.nonzero(ok)[0]:
            assert_close(np.array(g)[:, k], scalar[k][0], 1e-12)


def test_metrics_in_blocks_are_the_metrics_of_the_whole_run(monkeypatch):
    """The batch feeds each member's running metrics in blocks (of 256 steps here): members that fail part-way
    through a block stop there; the metrics are the single runs' (to the rounding of sums over blocks)."""
    name, extra = "fig4_pan_fixed_target", ["faults.dropout=0.3", "faults.on_lost=stop", "camera.max_lost_s=0.3"]
    overrides = ["duration=30", "recording.figure=false", *extra]
    scn = scenario.load(SCENARIOS / f"{name}.yaml", overrides=overrides)
    g0 = np.array([scn.robot.initial_error, [-0.8, -0.4, -0.2], [-1.2, 0.3, 0.5]])
    monkeypatch.setattr(batch, "METRICS_BYTES", 1.0)
    res = batch.run_batch(scn, g0, seeds=[0, 1, 2], max_rows=None)
    assert all(e is not None for e in res.errors) and max(res.n_rows) > 2 * batch.BLOCK  # 10, 227, 568 steps

    def load(g, seed):
        return scenario.load(
            SCENARIOS / f"{name}.yaml", overrides=[*overrides, f"robot.initial_error={g.tolist()}", f"seed={seed}"]
        )

    _assert_members_equal_single_runs(res, load, g0, 1e-12, "blocks", [0, 1, 2])
