"""Target motions against independent oracles: exact SE(2) flows, quadrature, the segments integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SCENARIOS, assert_close
from scipy.integrate import solve_ivp

from tfservo.laws import expr, se2
from tfservo.parts import motion
from tfservo.runner import scenario

G0 = np.array([0.3, -0.2, 0.4])


def _flow(m, t1: float, dt: float = 1 / 30) -> np.ndarray:
    """g_or(t1) from G0 with the motion's own integrator, stepped at the control rate."""
    g, t = G0.copy(), 0.0
    for _ in range(round(t1 / dt)):
        g = m.integrate(g, t, dt)
        t += dt
    return g


def _ode(c_r, t1: float) -> np.ndarray:
    """Oracle: d/dt g_or = X(g_or) c_r(t) by an adaptive RK45 to 1e-12."""
    sol = solve_ivp(lambda t, g: se2.X(g) @ np.asarray(c_r(t)), (0.0, t1), G0, rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


def test_segments_integrate_exactly_across_boundaries():
    m = motion.SegmentsMotion.from_untils([(1.05, (0.2, 0.0, 0.5)), (2.0, (0.0, 0.1, -0.3))])
    # boundaries inside control steps are split: same as the closed-form arcs
    exact = se2.compose(
        se2.compose(G0, se2.exp(1.05 * np.array([0.2, 0.0, 0.5]))), se2.exp(0.95 * np.array([0, 0.1, -0.3]))
    )
    assert_close(_flow(m, 3.0), exact, "tight")
    assert_close(m.c_r(1.05), [0.0, 0.1, -0.3], "exact")  # half-open [t0, t1)
    assert_close(m.c_r(2.5), [0.0, 0.0, 0.0], "exact")  # still after the script
    assert m.cr_max(1.0) == pytest.approx(math.hypot(0.2, 0.5))
    assert m.cr_max(10.0) == pytest.approx(math.hypot(0.2, 0.5))
    assert [(s.t0, s.t1) for s in m.segments(3.0)] == [(0.0, 1.05), (1.05, 2.0), (2.0, 3.0)]


def test_constant_expression_equals_segments():
    m = motion.expression_motion(["0.2", 0.05, "0.4"], until=2.0)
    s = motion.SegmentsMotion.from_untils([(2.0, (0.2, 0.05, 0.4))])
    assert_close(_flow(m, 3.0), _flow(s, 3.0), "tight")


def test_expression_motion_converges_at_second_order():
    """c_r = (0.3, 0.1 sin t, 0.8 cos(2 t)) against the ODE oracle: the error of the midpoint rule is O(h^2)."""
    texts = ["0.3", "0.1 * sin(t)", "0.8 * cos(2 * t)"]
    oracle = _ode(lambda t: (0.3, 0.1 * math.sin(t), 0.8 * math.cos(2 * t)), 6.0)
    errs = [np.abs(_flow(motion.expression_motion(texts, max_step_s=h), 6.0) - oracle).max() for h in (0.02, 0.01)]
    assert errs[0] < 1e-3 and errs[1] < errs[0] / 3.5  # halving h: ~4x smaller (first order would be 2x)
    fine = _flow(motion.expression_motion(texts), 6.0)  # the default 5 ms
    assert_close(fine, oracle, 5e-5)


def test_expression_cr_max_and_label():
    m = motion.expression_motion(["0.3 * sin(t)", "0", "0"])
    assert m.cr_max(10.0) == pytest.approx(0.3, abs=1e-6)
    assert m.cr_max(1.0) == pytest.approx(0.3 * math.sin(1.0), abs=1e-6)  # only over the run
    assert m.segments(5.0)[0].c_r is None and "sin" in m.segments(5.0)[0].describe()


def _write(path, rows):
    path.write_text("t,vx,vy,omega\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def test_csv_hold_equals_segments(tmp_path):
    f = _write(tmp_path / "c.csv", [(0.5, 0.1, 0, 0.2), (1.5, 0.0, 0.2, -0.1), (2.5, 0, 0, 0)])
    m = motion.csv_motion(f)
    s = motion.SegmentsMotion.from_untils([(0.5, (0, 0, 0)), (1.5, (0.1, 0, 0.2)), (2.5, (0, 0.2, -0.1))])
    assert_close(_flow(m, 3.0), _flow(s, 3.0), "exact")


def test_csv_linear_against_the_ode(tmp_path):
    f = _write(tmp_path / "c.csv", [(0.0, 0.0, 0, 0.0), (2.0, 0.4, 0, 0.6), (4.0, 0.0, 0.1, 0.0)])
    m = motion.csv_motion(f, interpolation="linear")
    t_k, v_k = [0.0, 2.0, 4.0], np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.6], [0.0, 0.1, 0.0]])
    oracle = _ode(
        lambda t: [np.interp(t, t_k, v_k[:, j]) if t < 4.0 else 0.0 for j in range(3)], 5.0
    )  # still after the last row
    assert_close(_flow(m, 5.0), oracle, 1e-5)
    assert m.cr_max(5.0) == pytest.approx(math.hypot(0.4, 0.6), abs=1e-9)  # at a knot: the breaks are sampled


@pytest.mark.parametrize(
    "rows, why",
    [
        ([(0, 0, 0, 0)], "two rows"),
        ([(0, 0, 0, 0), (0, 1, 0, 0)], "increase"),
        ([(0, 0, 0, 0), (1, "nan", 0, 0)], "non-finite"),
        ([(0, 0, 0, 0), (1, "x", 0, 0)], "number"),
    ],
)
def test_csv_bad_files(tmp_path, rows, why):
    with pytest.raises(ValueError, match=why):
        motion.read_csv(_write(tmp_path / "c.csv", rows))
    (tmp_path / "h.csv").write_text("time,vx,vy,w\n0,0,0,0\n1,0,0,0\n")
    with pytest.raises(ValueError, match="header"):
        motion.read_csv(tmp_path / "h.csv")


def test_scenario_motion_forms(tmp_path):
    base = {"name": "m", "duration": 5.0}
    listed = scenario.from_dict(base | {"target": {"motion": [{"until": 2, "c_r": [0.1, 0, 0]}]}})
    kinded = scenario.from_dict(
        base | {"target": {"motion": {"kind": "segments", "segments": [{"until": 2, "c_r": [0.1, 0, 0]}]}}}
    )
    assert listed == kinded
    e = scenario.from_dict(base | {"target": {"motion": {"kind": "expression", "c_r": ["0.1*t", 0, "sin(t)"]}}})
    assert e.target.motion.kind == "expression"
    with pytest.raises(scenario.ScenarioError, match=r"target\.motion\.c_r.*unknown name 'x'"):
        scenario.from_dict(base | {"target": {"motion": {"kind": "expression", "c_r": ["x", 0, 0]}}})
    with pytest.raises(scenario.ScenarioError, match=r"not allowed"):
        scenario.from_dict(base | {"target": {"motion": {"kind": "expression", "c_r": ["__import__('os')", 0, 0]}}})
    with pytest.raises(scenario.ScenarioError, match=r"unknown motion kind 'spline'"):
        scenario.from_dict(base | {"target": {"motion": {"kind": "spline"}}})
    with pytest.raises(scenario.ScenarioError, match=r"target\.motion\.file.*cannot read"):
        scenario.from_dict(base | {"target": {"motion": {"kind": "csv", "file": str(tmp_path / "none.csv")}}})


def test_csv_path_is_relative_to_the_scenario_file(tmp_path):
    _write(tmp_path / "cr.csv", [(0, 0.1, 0, 0), (3, 0, 0, 0)])
    text = (SCENARIOS / "fig4_pan_fixed_target.yaml").read_text()
    (tmp_path / "s.yaml").write_text(text + "\n" if "target:" in text else text)
    data = scenario.load_raw(tmp_path / "s.yaml")
    data.setdefault("target", {})["motion"] = {"kind": "csv", "file": "cr.csv"}
    (tmp_path / "s.yaml").write_text(__import__("yaml").safe_dump(data))
    scn = scenario.load(tmp_path / "s.yaml")
    assert scn.target.motion.file == str(tmp_path / "cr.csv")
    # the resolved scenario names the file absolutely, so it loads from anywhere
    assert scenario.from_dict(__import__("yaml").safe_load(scn.to_yaml())) == scn


def test_expressions_are_not_eval():
    for bad in ("().__class__", "t.real", "[t]", "lambda: 1", "t if t else 1", "open('x')", "'a' * 3"):
        with pytest.raises(ValueError):
            expr.parse(bad, ["t"])
    f = expr.parse("atan2(sin(t), cos(t)) + max(t, 2) ** 2 - pi", ["t"])
    assert f({"t": 1.0}) == pytest.approx(1.0 + 4.0 - math.pi)
    assert_close(f({"t": np.array([1.0, 3.0])}), [1.0 + 4.0 - math.pi, 3.0 + 9.0 - math.pi], "tight")
