"""The Python API: build/run/step, parts replaced from outside, the registry, observers, Trajectory."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS, assert_close

import tfservo
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.runner import scenario
from tfservo.runner.build import geometry
from tfservo.runner.trajectory import COLUMNS


def _fig4(*overrides: str) -> tfservo.Scenario:
    return tfservo.load_scenario(SCENARIOS / "fig4_pan_fixed_target.yaml", ["recording.figure=false", *overrides])


def _quiet(scn: tfservo.Scenario, **parts) -> tfservo.Simulation:
    return tfservo.build(scn, log=lambda s: None, **parts)


def test_step_by_step_equals_run():
    scn = _fig4("duration=4")
    a = _quiet(scn).run()
    sim = _quiet(scn)
    steps = []
    while not sim.done:
        steps.append(sim.step())
    b = sim.finish()
    assert len(steps) == len(b.trajectory) == 4 * 30 + 1
    assert_close(b.trajectory.array(), a.trajectory.array(), "exact", "step() loop vs run()")
    assert b.metrics["max_norm_g_after"] == a.metrics["max_norm_g_after"]
    assert_close(steps[-1].g, b.trajectory.g[-1], "exact")
    with pytest.raises(RuntimeError, match="finished"):
        sim.step()


class SpyEstimator:
    """A user estimator: eq. (15) with the analytic Jacobian at the reference, and a log of what it was given."""

    def __init__(self, ctx: tfservo.BuildContext, gain: float = 1.0) -> None:
        from tfservo.laws import sensor

        self.geom, self.gain, self.calls = ctx.geometry, gain, []
        self.s_star = sensor.phi_s(np.zeros(3), 0.0, self.geom)
        J_g, self.J_xi = sensor.jacobians(np.zeros(3), 0.0, self.geom)
        self.J_inv = np.linalg.inv(J_g)

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        self.calls.append((np.array(s), xi))
        return self.gain * (self.J_inv @ (s - self.s_star - self.J_xi * xi))


def circle_motion(ctx: tfservo.BuildContext, speed: float, radius: float, start: float) -> tfservo.FunctionMotion:
    """A user motion: the reference drives a circle of ``radius`` at ``speed`` from t = ``start``."""
    omega = speed / radius
    return tfservo.FunctionMotion(lambda t: (speed, 0.0, omega) if t >= start else (0.0, 0.0, 0.0), label="circle")


@pytest.fixture
def user_components():
    tfservo.register("estimator", "test_spy", SpyEstimator)
    tfservo.register("motion", "test_circle", circle_motion)
    yield
    tfservo.REGISTRY.unregister("estimator", "test_spy")
    tfservo.REGISTRY.unregister("motion", "test_circle")


def test_user_estimator_and_motion_from_yaml(user_components):
    """Registered from outside tfservo, named by kind: in YAML; the estimator sees only (s, xi)."""
    scn = scenario.from_dict(
        {
            "name": "user_parts",
            "duration": 30.0,
            "camera": {"pan": {"mode": "track", "ks": 3.0}},
            "estimator": {"kind": "test_spy", "params": {"gain": 1.0}},
            "target": {"motion": {"kind": "test_circle", "params": {"speed": 0.1, "radius": 2.0, "start": 20.0}}},
            "recording": {"figure": False},
        }
    )
    sim = _quiet(scn)
    assert isinstance(sim.estimator, SpyEstimator) and sim.motion.label == "circle"
    res = sim.run()
    assert res.error is None
    calls = sim.estimator.calls
    assert len(calls) == len(res.trajectory)
    assert_close(np.array([c[0] for c in calls]), res.trajectory.s, "exact", "the estimator got the held signal")
    assert_close([c[1] for c in calls], res.trajectory["xi"], "exact", "and the measured pan angle")
    # the reference moved on the circle from t = 20 s: its heading grew by omega (t - 20)
    assert_close(res.trajectory.g_or[-1, 2], 0.05 * 10.0, 1e-6)
    assert res.metrics["segments"][0]["label"] == "circle"
    # the loop converged onto the reference first (c_r = 0 until 20 s): within eps_f / (1 - gamma) of it
    g_before = res.trajectory["norm_g"][res.trajectory.t < 20.0]
    assert g_before[-1] < 0.5


def test_bad_params_of_a_user_component_name_it(user_components):
    scn = scenario.from_dict({"name": "x", "estimator": {"kind": "test_spy", "params": {"bogus": 1}}})
    with pytest.raises(tfservo.BuildError, match="test_spy.*bogus"):
        _quiet(scn)


def test_parts_replaced_by_arguments():
    """build(scn, estimator=..., motion=...) replaces the scenario's parts; the model-free calibration is skipped."""

    class Ctx:  # what SpyEstimator reads from a BuildContext
        geometry = tfservo.Geometry()

    est = SpyEstimator(Ctx(), gain=0.5)  # type: ignore[arg-type]
    motion = tfservo.SegmentsMotion.from_untils([(2.0, (0.1, 0.0, 0.0))])
    sim = _quiet(_fig4("duration=3"), estimator=est, motion=motion)
    assert sim.calibration is None and sim.estimator is est and sim.world.motion is motion
    res = sim.run()
    assert len(est.calls) == len(res.trajectory)
    assert_close(res.trajectory.g_or[-1], [0.2, 0.0, 0.0], 1e-12)  # 0.1 m/s for 2 s, then still
    assert res.metrics["theory"]["cr_max"] == pytest.approx(0.1)


def test_oracle_is_handed_the_truth_and_nothing_else():
    sim = _quiet(_fig4("duration=2", "estimator.kind=true"))  # --set reads 'true' as the kind, not a boolean
    assert isinstance(sim.estimator, tfservo.OracleEstimator) and not hasattr(sim.estimator, "estimate")
    res = sim.run()
    assert_close(res.trajectory.g_hat, res.trajectory.g, "exact")
    assert res.metrics["est_error_max"] < 1e-12  # g g^-1 up to rounding


def test_ks_auto_needs_a_calibration():
    class Ctx:
        geometry = tfservo.Geometry()

    scn = tfservo.load_scenario(SCENARIOS / "mujoco_sec6_experiment.yaml", ["backend=kinematic"])
    with pytest.raises(tfservo.BuildError, match="auto"):
        _quiet(scn, estimator=SpyEstimator(Ctx()))  # type: ignore[arg-type]


class Counter(tfservo.BaseObserver):
    def __init__(self) -> None:
        self.n = {"start": 0, "frame": 0, "step": 0, "event": 0, "finish": 0}
        self.result = None

    def on_start(self, sim):
        self.n["start"] += 1

    def on_frame(self, t, frame):
        self.n["frame"] += 1

    def on_step(self, step):
        self.n["step"] += 1

    def on_event(self, t, level, text):
        self.n["event"] += 1

    def on_finish(self, result):
        self.n["finish"] += 1
        self.result = result


def test_observers_see_every_frame_and_step():
    c = Counter()
    res = _quiet(_fig4("duration=3", "camera.rate_hz=10")).run(observers=[c])
    assert c.n == {"start": 1, "frame": 31, "step": 91, "event": 0, "finish": 1}
    assert c.result is res


def test_trajectory_writer_streams_the_same_file(tmp_path):
    w = tfservo.TrajectoryWriter(tmp_path / "streamed.csv", flush_every=7)
    res = _quiet(_fig4("duration=3")).run(observers=[w])
    res.trajectory.write_csv(tmp_path / "whole.csv")
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert not (tmp_path / "streamed.csv.tmp").exists()
    back = tfservo.Trajectory.read_csv(tmp_path / "streamed.csv")
    assert_close(back.array(), res.trajectory.array(), 1e-8 * np.abs(res.trajectory.array()).max())


def test_save_result_writes_the_cli_files(tmp_path):
    res = _quiet(tfservo.load_scenario(SCENARIOS / "fig4_pan_fixed_target.yaml", ["duration=31"])).run()
    tfservo.save_result(res, tmp_path)
    assert {p.name for p in tmp_path.iterdir() if p.name != ".tfservo.lock"} == {
        "metrics.json",
        "trajectory.csv",
        "scenario.resolved.yaml",
        "figure.png",
    }
    again = tfservo.load_scenario(tmp_path / "scenario.resolved.yaml")
    assert again == res.scenario
    assert [c["name"] for c in res.checks] and res.passed


def test_simulation_runs_on_its_numbers_not_its_scenario():
    """The loop never reads the scenario: with the label gone the run is the same (the metrics observer holds
    its own), and the Result then has no scenario, so writing it needs one passed."""
    scn = _fig4("duration=3")
    a = _quiet(scn).run()
    sim = _quiet(scn)
    assert (sim.dt, sim.duration, sim.n_steps, sim.camera_period_s) == (1 / 30, 3.0, 90, 1 / 30)
    sim.scenario = None
    b = sim.run()
    assert_close(b.trajectory.array(), a.trajectory.array(), "exact", "without the scenario label")
    assert b.metrics["max_norm_g_after"] == a.metrics["max_norm_g_after"] and b.scenario is None
    with pytest.raises(ValueError, match="scenario"):
        tfservo.save_result(b, "unused")


def test_run_writer_owns_the_directory_for_one_run(tmp_path):
    """RunWriter: the resolved scenario and run.json first, the streamed files from its observers, the figure
    and metrics.json after the run; the directory is locked meanwhile and released after."""
    scn = _fig4("duration=2", "recording.enabled=false")
    out = tmp_path / "run"
    (out).mkdir()
    (out / "figure.png").write_text("an earlier run's")
    with tfservo.RunWriter(out, scn) as w:
        assert sorted(p.name for p in out.iterdir()) == [".tfservo.lock", "run.json", "scenario.resolved.yaml"]
        with pytest.raises(tfservo.runner.outputs.OutputError, match="another run"):
            tfservo.RunWriter(out, scn).__enter__()
        res = _quiet(scn).run(observers=w.observers())
        w.finish(res, figure=True)
    names = {p.name for p in out.iterdir()}
    assert names == {
        ".tfservo.lock",
        "run.json",
        "scenario.resolved.yaml",
        "trajectory.csv",
        "figure.png",
        "metrics.json",
    }
    assert (out / "figure.png").read_bytes()[:4] == b"\x89PNG"
    back = tfservo.Trajectory.read_csv(out / "trajectory.csv")
    assert len(back) == len(res.trajectory)
    with tfservo.RunWriter(out, scn):  # released: a second run may own it now
        pass


def test_trajectory_type():
    tr = tfservo.Trajectory(capacity=2)
    for i in range(5):  # grows past its capacity
        tr.append(np.arange(len(COLUMNS)) + i)
    assert len(tr) == 5 and tuple(tr) == COLUMNS
    assert_close(tr["t"], np.arange(5), "exact")
    assert tr.g.shape == (5, 3) and tr.g[0].tolist() == [1, 2, 3]
    with pytest.raises(ValueError):
        tr["t"][0] = 1.0  # read-only views


class WarningWorld(KinematicWorld):
    """A world whose simulator warns after t = 1 s (as MuJoCo does when it becomes unstable)."""

    def warnings(self):
        return {"mjWARN_BADQACC": int(self.t > 1.0) * 2}


def test_simulator_warnings_are_events_and_flags():
    scn = _fig4("duration=2")
    world = WarningWorld(geometry(scn), tfservo.STILL)
    c = Counter()
    res = _quiet(scn, world=world).run(observers=[c])
    assert res.metrics["simulator_warnings"] == {"mjWARN_BADQACC": 2}
    assert res.metrics["flags"] == ["simulator_warnings"]
    assert [e["text"] for e in res.metrics["events"]] == ["simulator warning mjWARN_BADQACC (count 2)"]
    assert c.n["event"] == 1


def test_registry_lists_and_refuses():
    assert set(tfservo.REGISTRY.names("estimator")) >= {"model_free", "model_based", "true"}
    assert set(tfservo.REGISTRY.names("motion")) >= {"segments", "expression", "csv"}
    with pytest.raises(ValueError, match="already registered"):
        tfservo.register("estimator", "true", SpyEstimator)
    with pytest.raises(ValueError, match="lower-case"):
        tfservo.register("estimator", "Bad-Name", SpyEstimator)
    with pytest.raises(scenario.ScenarioError, match="unknown estimator kind 'nope'.*model_free"):
        _fig4("estimator.kind=nope")
    with pytest.raises(scenario.ScenarioError, match="unknown world kind"):
        _fig4("backend=gazebo")


def test_registry_lookup_does_not_import_mujoco():
    code = (
        "import sys, tfservo; tfservo.load_scenario('scenarios/mujoco_fig4_pan_fixed_target.yaml');"
        "assert 'mujoco' not in sys.modules and 'matplotlib.pyplot' not in sys.modules, sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True)


def test_figure_does_not_touch_pyplot(tmp_path):
    """The figure is drawn on a bare Figure (Agg via savefig): no GUI backend is chosen for a notebook."""
    code = (
        "import sys, numpy as np; from tfservo.apps.figures import plot_run;"
        "t = np.linspace(0, 1, 20); tr = {k: np.zeros(20) for k in ('norm_g', 'norm_zhat', 'om_x', 'om_y',"
        " 'om_theta', 'or_x', 'or_y', 'or_theta', 'ghat_x', 'ghat_y', 'ghat_theta')}; tr['t'] = t;"
        f"plot_run(tr, {str(tmp_path / 'f.png')!r}, title='x', eps_f=0.3);"
        "assert 'matplotlib.pyplot' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "f.png").stat().st_size > 1000
