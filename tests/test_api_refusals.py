"""The Python API refuses wrong parts and wrong arguments (issue 17, cause 12): a part's first output is checked
(shape, type, finiteness) where it enters the loop, a finished simulation takes no step, ``build`` and
``load_scenario`` name what they were given."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS

import tfservo
from tfservo.apps import cli
from tfservo.parts import lanes

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"


def _fig4(*overrides: str) -> tfservo.Scenario:
    return tfservo.load_scenario(FIG4, ["recording.figure=false", "duration=2", *overrides])


def _quiet(scn: tfservo.Scenario, **parts) -> tfservo.Simulation:
    return tfservo.build(scn, log=lambda s: None, **parts)


class Lagged:
    """A user estimator returning ``n`` values (``value`` each) from call ``bad_from`` on, 3 zeros before."""

    def __init__(self, ctx: object = None, n: int = 7, value: float = 0.0, bad_from: int = 0) -> None:
        self.n, self.value, self.bad_from, self.calls = n, value, bad_from, 0

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        self.calls += 1
        return np.full(self.n, self.value) if self.calls > self.bad_from else np.zeros(3)


@pytest.fixture
def lagged_kind():
    tfservo.register("estimator", "test_lagged", Lagged)
    yield
    tfservo.REGISTRY.unregister("estimator", "test_lagged")


def test_a_7_value_estimator_is_refused_naming_it_and_its_kind(lagged_kind):
    """It used to 'succeed' with the trajectory's columns shifted (wrong metrics, a check passing falsely)."""
    sim = _quiet(_fig4("estimator.kind=test_lagged"))
    with pytest.raises(tfservo.PartOutputError) as e:
        sim.run()
    assert str(e.value) == "estimator Lagged (estimator.kind: test_lagged) returned shape (7,), expected (3,)"
    assert isinstance(e.value, ValueError)
    assert sim.result is None and len(sim.trajectory) == 0  # refused before the first row: no metrics from it


def test_a_2_value_estimator_given_to_build_is_refused():
    with pytest.raises(tfservo.PartOutputError, match=r"^estimator Lagged \(given to build\(\)\) returned shape"):
        _quiet(_fig4(), estimator=Lagged(n=2)).run()


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_a_non_finite_first_estimate_is_refused(value):
    with pytest.raises(tfservo.PartOutputError, match=r"returned a non-finite value at its first call: \[(nan|inf)"):
        _quiet(_fig4(), estimator=Lagged(n=3, value=value)).run()


def test_a_non_finite_estimate_later_fails_the_run_as_before():
    """After the first call nothing is checked per step: the non-finite row fails the run (a Result with metrics)."""
    res = _quiet(_fig4(), estimator=Lagged(n=3, value=np.nan, bad_from=5)).run()
    assert res.error is not None and res.error.startswith("non-finite state at t = 0.167 s")
    assert not res.passed and "final_norm_g" in res.metrics


def test_an_estimate_of_strings_is_refused():
    class Words(Lagged):
        def estimate(self, s, xi):
            return ["a", "b", "c"]

    with pytest.raises(tfservo.PartOutputError, match=r"returned a list of <U1, expected 3 numbers, shape \(3,\)"):
        _quiet(_fig4(), estimator=Words()).run()


def _controller(mangle):
    """The scenario's TF controller whose step's output goes through ``mangle`` (a user controller)."""
    inner = _quiet(_fig4()).controller

    class Mangled(type(inner)):
        def step(self, g_hat, dt, c_r=None):
            return mangle(super().step(g_hat, dt, c_r))

    ctl = copy.copy(inner)
    ctl.__class__ = Mangled
    return ctl


@pytest.mark.parametrize(
    ("mangle", "message"),
    [
        (lambda out: (out.v1, out.v2), r"returned a tuple \(no v1, v2, z_hat, alpha, saturated\), expected a "),
        (lambda out: dataclasses.replace(out, z_hat=out.z_hat[:2]), r"returned z_hat of shape \(2,\), expected \(3,\)"),
        (lambda out: dataclasses.replace(out, v1="fast"), r"returned v1 as a str of <U4, expected a number"),
        (lambda out: dataclasses.replace(out, v2=np.array([0.1, 0.2])), r"returned v2 of shape \(2,\), expected \(\)"),
        (lambda out: dataclasses.replace(out, alpha=np.nan), r"returned a non-finite alpha at its first call"),
    ],
)
def test_a_controller_with_a_wrong_output_is_refused(mangle, message):
    with pytest.raises(tfservo.PartOutputError, match=r"^controller Mangled \(given to build\(\)\) " + message):
        _quiet(_fig4(), controller=_controller(mangle)).run()


def test_a_pan_control_returning_an_array_is_refused():
    class Pan:
        def step(self, s, xi, v2):
            return np.zeros(3)

    with pytest.raises(tfservo.PartOutputError, match=r"^pan control Pan \(given to build\(\)\) returned shape \(3,\)"):
        _quiet(_fig4(), pan=Pan()).run()


def test_a_camera_with_a_short_signal_is_refused():
    scn = _fig4("estimator.kind=model_based")  # no calibration through the camera at build time
    inner = _quiet(scn).camera

    class Short:
        intr, units = inner.intr, inner.units

        def measure(self, world):
            m = inner.measure(world)
            return dataclasses.replace(m, s=m.s[:2])

    with pytest.raises(
        tfservo.PartOutputError, match=r"^camera Short \(given to build\(\)\) returned s of shape \(2,\)"
    ):
        _quiet(scn, camera=Short()).run()


def test_the_built_in_parts_skip_the_adapters():
    """The checks sit in the one-lane adapters: the built-in parts have lane methods and never pay for them."""
    sim = _quiet(_fig4())
    sim.start()
    assert sim.loop is not None
    for part in (sim.loop.wl, sim.loop.camera, sim.loop.estimator, sim.loop.controller, sim.loop.pan):
        assert type(part).__module__ != lanes.__name__, type(part)


def test_step_after_finish_is_refused_and_the_result_stays():
    sim = _quiet(_fig4())
    for _ in range(5):
        sim.step()
    res = sim.finish()
    rows, g = len(res.trajectory), res.trajectory.array().copy()
    with pytest.raises(RuntimeError, match=r"^the simulation is finished \(finish\(\) returned its Result\)$"):
        sim.step()
    assert sim.finish() is res and len(res.trajectory) == rows == 5
    np.testing.assert_array_equal(res.trajectory.array(), g)
    with pytest.raises(RuntimeError):
        sim.run()


@pytest.mark.parametrize(("given", "shown"), [("x.yaml", r"a str \('x.yaml'\)"), (None, "None"), ({}, "a dict")])
def test_build_refuses_what_is_not_a_scenario(given, shown):
    with pytest.raises(TypeError, match=rf"^build\(\) takes a tfservo.Scenario, got {shown}: .*tfservo.load_scenario"):
        tfservo.build(given)


def test_load_scenario_refuses_a_string_of_overrides():
    """It used to iterate the string's characters ('--set d: expected section.key=value')."""
    with pytest.raises(TypeError, match=r"^overrides must be a list of 'section.key=value' strings, got a str"):
        tfservo.load_scenario(FIG4, "duration=3")
    with pytest.raises(TypeError, match="got a bytes"):
        tfservo.load_scenario(FIG4, b"duration=3")
    with pytest.raises(TypeError, match="one of them is an int"):
        tfservo.load_scenario(FIG4, ["duration=3", 3])
    assert tfservo.load_scenario(FIG4, ("duration=3",)).duration == 3.0  # any iterable of strings


@pytest.mark.parametrize(("given", "shown"), [(3, "an int"), (None, "None"), (b"x.yaml", "a bytes")])
def test_load_scenario_refuses_what_is_not_a_path(given, shown):
    with pytest.raises(TypeError, match=rf"^load_scenario\(\): path must be a str or os.PathLike .*, got {shown}$"):
        tfservo.load_scenario(given)


def test_tfservo_run_exits_3_with_the_message(lagged_kind, tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["run", str(FIG4), "--set", "estimator.kind=test_lagged", "--set", "duration=1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 3
    assert "run failed: estimator Lagged (estimator.kind: test_lagged) returned shape (7,), expected (3,)" in err
    assert "unexpected" not in err and not (out / "metrics.json").exists()  # nothing a CI job could read as success
    assert not (out / "trajectory.csv").exists() and not list(out.glob(".*tmp*"))


def test_build_refuses_a_part_without_its_methods():
    with pytest.raises(
        TypeError, match=r"^build\(\): the estimator given \(a str \('mine'\)\) has no estimate\(\) or "
    ):
        _quiet(_fig4(), estimator="mine")
    with pytest.raises(TypeError, match=r"^build\(\): the controller given \(an object\) has no step\(\) or lane_step"):
        _quiet(_fig4(), controller=object())


def test_a_registered_factory_returning_no_part_is_a_build_error(tmp_path, capsys):
    """Found at build time: exit 2 (the scenario named the kind), naming the kind and the missing method."""
    tfservo.register("controller", "test_nothing", lambda ctx: None)
    try:
        with pytest.raises(
            tfservo.BuildError, match=r"^controller.kind: test_nothing: the factory returned None, which"
        ):
            _quiet(_fig4("controller.kind=test_nothing"))
        args = ["run", str(FIG4), "--set", "controller.kind=test_nothing", "--out", str(tmp_path / "run")]
        assert cli.main(args) == 2
        assert "controller.kind: test_nothing: the factory returned None" in capsys.readouterr().err
    finally:
        tfservo.REGISTRY.unregister("controller", "test_nothing")


def test_step_after_a_failed_step_is_refused():
    """A step that raised RunFailed is not taken again (its row was recorded once): finish() ends the run."""
    sim = _quiet(_fig4(), estimator=Lagged(n=3, value=np.nan, bad_from=2))
    sim.step(), sim.step()
    with pytest.raises(tfservo.RunFailed, match="non-finite state"):
        sim.step()
    with pytest.raises(RuntimeError, match=r"^the run failed \(non-finite state at t = 0.067 s\): call finish\(\)"):
        sim.step()
    res = sim.finish("non-finite state")
    assert len(res.trajectory) == 3 and res.error == "non-finite state"
