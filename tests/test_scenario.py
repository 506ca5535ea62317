"""The scenario schema: --set values read against the field's type, settings a component would ignore refused."""

from __future__ import annotations

import pytest
from conftest import SCENARIOS

from tfservo.runner import scenario

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"


@pytest.mark.parametrize(
    "item, expected",
    [
        ("estimator.kind=true", "true"),  # a kind, not YAML's boolean
        ("name=123", "123"),  # a string field keeps the text
        ("camera.pan.ks=auto", "auto"),
        ("camera.pan.ks=3", 3),  # number | 'auto': the number
        ("camera.lowpass_hz=null", None),
        ("controller.K=[-1, -1, -1]", [-1, -1, -1]),
        ("recording.figure=false", False),
        ("duration=1e1", 10.0),
    ],
)
def test_set_values_follow_the_field_type(item, expected):
    key, value = scenario.parse_override(item)
    assert value == expected and type(value) is type(expected)


def test_set_kind_true_runs_the_oracle():
    assert scenario.load(FIG4, overrides=["estimator.kind=true"]).estimator.kind == "true"


def test_a_model_is_refused_where_no_estimator_uses_it():
    with pytest.raises(scenario.ScenarioError, match="only the model_based estimator uses a model"):
        scenario.load(FIG4, overrides=["estimator.model.a=0.3"])
    assert scenario.load(FIG4, overrides=["estimator.kind=model_based", "estimator.model.a=0.3"]).estimator.model.a


def test_params_only_for_registered_kinds():
    with pytest.raises(scenario.ScenarioError, match="takes no params"):
        scenario.load(FIG4, overrides=["estimator.params={gain: 2}"])
    with pytest.raises(scenario.ScenarioError, match="takes no params"):
        scenario.load(FIG4, overrides=["controller.params={gain: 2}"])


def test_hurwitz_checked_once_in_control():
    with pytest.raises(scenario.ScenarioError, match=r"controller\.K: must be Hurwitz"):
        scenario.load(FIG4, overrides=["controller.K=[[-0.5, 3, 0], [0, 0.1, 0], [0, 0, -0.5]]"])
    ok = scenario.load(FIG4, overrides=["controller.K=[[-0.5, 3, 0], [0, -0.5, 0], [0, 0, -0.5]]"])
    assert ok.controller.K[0][1] == 3
