"""Metrics and expect: checks on synthetic trajectories; every scenario file (and its CI form) validates."""

import numpy as np
import pytest
from conftest import SCENARIOS

from tfservo.parts.motion import STILL, SegmentsMotion
from tfservo.runner import bounds, metrics, scenario
from tfservo.runner.trajectory import COLUMNS


def _traj(n=301, dt=0.1, om=None, g=None):
    t = np.arange(n) * dt
    tr = {c: np.zeros(n) for c in COLUMNS}
    tr["t"] = t
    if g is not None:
        tr["g_x"], tr["ghat_x"] = g, 0.5 * g
    if om is not None:
        tr["om_x"] = om
    tr["norm_g"] = np.abs(tr["g_x"])
    return tr


def test_rest_and_excursion():
    still = metrics.compute(_traj(), eps_f=0.3, k=0.5, motion=STILL, duration=30, t_settle=10)
    assert still["at_rest"] and still["rest_excursion"] == 0.0
    t = np.arange(301) * 0.1
    moving = metrics.compute(_traj(om=0.01 * t), eps_f=0.3, k=0.5, motion=STILL, duration=30, t_settle=10)
    assert not moving["at_rest"]
    assert moving["rest_excursion"] == pytest.approx(0.05, abs=1e-9)  # 1 cm/s over the 5 s window
    assert moving["rest_speed_max"] == pytest.approx(0.01)


def test_gamma1_and_estimation_error():
    g = np.linspace(1.0, 0.0, 301)
    m = metrics.compute(_traj(g=g), eps_f=0.3, k=0.5, motion=STILL, duration=30, t_settle=0)
    # g_hat = g / 2 along x: g_tilde = g g_hat^-1 = (g / 2, 0, 0), so ||g_tilde|| / ||g|| = 0.5 where ||g|| >= floor
    assert m["gamma1_observed"] == pytest.approx(0.5)
    assert m["est_error_max"] == pytest.approx(0.5)


def test_segments_and_checks():
    motion = SegmentsMotion.from_untils([(10, (0.2, 0, 0)), (20, (0, 0.2, 0))])
    g = np.where(np.arange(301) * 0.1 < 15, 0.2, 0.4)
    m = metrics.compute(_traj(g=g), eps_f=0.3, k=0.5, motion=motion, duration=30, t_settle=12)
    assert [(s["t0"], s["t1"]) for s in m["segments"]] == [(0, 10), (10, 20), (20, 30)]
    assert m["theory"]["eps_bar"] == pytest.approx(0.3 + 0.2 / 0.5)
    exp = scenario.Expect(segments_max_norm_g={"le": "eps_f"}, max_norm_g_after={"t": 12, "le": "eps_bar"})
    checks = {c["name"]: c for c in metrics.run_checks(exp, m)}
    assert "segment[0,10].max_norm_g" not in checks  # ends before the settle time
    assert checks["segment[20,30].max_norm_g"]["passed"] is False  # 0.4 > eps_f
    assert checks["max_norm_g_after(t>=12)"]["passed"] and checks["max_norm_g_after(t>=12)"]["bound"] == 0.7


def test_bound_expressions():
    env = {"eps_f": 0.3, "cr_max": 0.2, "k": 0.5, "eps_bar": 0.7, "gamma1_observed": 0.5, "est_noise": 0.01}
    assert bounds.evaluate("eps_bar / (1 - gamma1_observed)", env) == pytest.approx(1.4)
    assert bounds.evaluate(0.25, env) == 0.25
    for bad in ("__import__('os')", "eps_f ** 2", "bogus + 1", "'a'"):
        with pytest.raises(ValueError):
            bounds.parse(bad)
    # a bound the theory cannot give (gamma1 >= 1) fails the check instead of passing vacuously
    m = {"theory": dict(env, gamma1_observed=1.2), "final_norm_g": 0.1}
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f / (1 - gamma1_observed)"}), m)
    assert not c["passed"]


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_scenario_validates(path):
    for ci in (False, True):
        scn = scenario.load(path, ci=ci)
        assert scn.name == path.stem
        assert scn.expect.model_dump(exclude_none=True), "every shipped scenario carries an expect: block"
