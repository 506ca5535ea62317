"""Target motions against closed forms and the documented rules (tests/test_motion.py has the ODE oracles).

The oracles are written out here, independent of tfservo.laws.kernels and tfservo.laws.se2: exp(T c) of a constant body
velocity c = (vx, vy, w) as its arc of circle (checked against scipy.linalg.expm of the twist matrix), the
composition (p_a + R(theta_a) p_b, theta_a + theta_b), the midpoint rule's n equal sub-steps, and the ends of a
script as the docstrings state them (c_r = 0 before t = 0 or the first CSV row, and from the script's end on).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from conftest import assert_close

from tfservo.core.types import Segment
from tfservo.parts import motion
from tfservo.runner import adapters, scenario
from tfservo.runner.build import BuildContext, geometry, intrinsics

G0 = np.array([0.3, -0.2, 0.4])
C1 = (0.2, -0.1, 0.7)  # a body velocity (m/s, m/s, rad/s)
ZERO = [0.0, 0.0, 0.0]
#: c_r(t) of the midpoint-rule tests, as expressions and as a function
WAVY = ["0.3 + 0.2 * sin(3 * t)", "0.1 * cos(t)", "0.8 * cos(2 * t)"]


def _wavy(t: float) -> tuple[float, float, float]:
    return 0.3 + 0.2 * math.sin(3 * t), 0.1 * math.cos(t), 0.8 * math.cos(2 * t)


def _arc(c: Sequence[float] | np.ndarray, T: float) -> np.ndarray:
    """exp(T c): T seconds at the constant body velocity c = (vx, vy, w), an arc of circle (a segment if w = 0)."""
    vx, vy, w = (float(v) for v in c)
    if w == 0.0:
        return np.array([vx * T, vy * T, 0.0])
    wT = w * T
    return np.array(
        [(vx * math.sin(wT) - vy * (1 - math.cos(wT))) / w, (vx * (1 - math.cos(wT)) + vy * math.sin(wT)) / w, wT]
    )


def _compose(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> np.ndarray:
    """a b = (p_a + R(theta_a) p_b, theta_a + theta_b)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _midpoint(fun: Callable[[float], Sequence[float]], g: np.ndarray, t: float, dt: float, n: int) -> np.ndarray:
    """The documented rule on n equal sub-steps h = dt / n: g <- g exp(h c_r(t + (k + 1/2) h)), k = 0..n-1."""
    h = dt / n
    for k in range(n):
        g = _compose(g, _arc(fun(t + (k + 0.5) * h), h))
    return g


def _write(path: Path, rows: list[tuple[float | str, ...]]) -> Path:
    path.write_text("t,vx,vy,omega\n" + "".join(",".join(map(str, r)) + "\n" for r in rows))
    return path


def _spans(segs: Sequence[Segment]) -> list[tuple[float, float, tuple[float, float, float] | None]]:
    return [(s.t0, s.t1, s.c_r) for s in segs]


def test_the_arc_oracle_is_the_matrix_exponential():
    """_arc(c, T) against scipy.linalg.expm of T [[0, -w, vx], [w, 0, vy], [0, 0, 0]] (turning and straight)."""
    for c in (C1, (0.3, 0.1, 0.0), (-0.1, 0.4, -2.0)):
        M = scipy.linalg.expm(1.3 * np.array([[0.0, -c[2], c[0]], [c[2], 0.0, c[1]], [0.0, 0.0, 0.0]]))
        assert_close(_arc(c, 1.3), [M[0, 2], M[1, 2], math.atan2(M[1, 0], M[0, 0])], "exact")


def test_labels_are_the_documented_strings():
    """Segment.describe(): 'c_r = (vx, vy, omega)' with each component formatted '{:g}', or a varying segment's
    label; expression_motion's label is 'c_r = (<the three texts>)' (figures and recordings show them)."""
    assert Segment(0.0, 1.0, (0.2, 0.0, 0.1)).describe() == "c_r = (0.2, 0, 0.1)"
    assert Segment(0.0, 1.0, (-0.05, 0.001, 2.5)).describe() == "c_r = (-0.05, 0.001, 2.5)"
    assert Segment(0.0, 1.0, None, "c_r from x.csv").describe() == "c_r from x.csv"
    m = motion.expression_motion(["0.2", 0, "0.1 * sin(0.5 * t)"])
    assert m.label == "c_r = (0.2, 0, 0.1 * sin(0.5 * t))"
    assert m.segments(10.0)[0].describe() == "c_r = (0.2, 0, 0.1 * sin(0.5 * t))"


def test_segments_cover_the_run_up_to_its_end():
    """segments(d): the script's half-open segments that start before d, clipped to d, then a still one (c_r = 0,
    'c_r = (0, 0, 0)') up to d where the script ends before d; never one of zero length."""
    a, b = (0.1, 0.0, 0.0), (0.0, 0.2, -0.1)
    m = motion.SegmentsMotion.from_untils([(2.0, a), (3.0, b)])
    assert _spans(m.segments(5.0)) == [(0.0, 2.0, a), (2.0, 3.0, b), (3.0, 5.0, (0.0, 0.0, 0.0))]
    assert m.segments(5.0)[-1].describe() == "c_r = (0, 0, 0)"
    assert _spans(m.segments(2.0)) == [(0.0, 2.0, a)]  # the segment that starts at the run's end is not in it
    assert _spans(m.segments(2.5)) == [(0.0, 2.0, a), (2.0, 2.5, b)]
    assert _spans(m.segments(3.0)) == [(0.0, 2.0, a), (2.0, 3.0, b)]  # the script ends with the run: no still one
    assert _spans(motion.STILL.segments(4.0)) == [(0.0, 4.0, (0.0, 0.0, 0.0))]
    f = motion.expression_motion(["0.1", "0", "sin(t)"], until=2.0)
    assert _spans(f.segments(5.0)) == [(0.0, 2.0, None), (2.0, 5.0, (0.0, 0.0, 0.0))]
    assert _spans(f.segments(2.0)) == [(0.0, 2.0, None)]
    assert _spans(motion.expression_motion(["0.1", "0", "sin(t)"]).segments(5.0)) == [(0.0, 5.0, None)]


def test_segment_ends_must_increase_strictly():
    """from_untils: each ``until`` > the previous one (> 0 for the first): an equal or earlier one is refused."""
    ok = motion.SegmentsMotion.from_untils([(1.0, (0, 0, 0)), (1.5, (0.1, 0, 0))])
    assert [(s.t0, s.t1) for s in ok.script] == [(0.0, 1.0), (1.0, 1.5)]
    for items in ([(1.0, C1), (1.0, C1)], [(0.0, C1)], [(1.0, C1), (0.5, C1)]):
        with pytest.raises(ValueError, match="increase"):
            motion.SegmentsMotion.from_untils(items)


def test_is_still_only_when_every_segment_is_zero():
    assert motion.STILL.is_still()
    assert motion.SegmentsMotion.from_untils([(1.0, (0, 0, 0)), (2.0, (0, 0, 0))]).is_still()
    assert not motion.SegmentsMotion.from_untils([(1.0, (0, 0, 0)), (2.0, (0, 0, 0.1))]).is_still()


def test_segments_cr_max_over_the_segments_that_act():
    """Exact: the largest Euclidean norm of (vx, vy, omega) over the segments that start before the duration;
    0 for the still motion."""
    m = motion.SegmentsMotion.from_untils([(1.0, (0.1, 0.0, 0.0)), (2.0, (0.3, 0.0, 0.4))])
    assert motion.STILL.cr_max(5.0) == 0.0
    assert m.cr_max(0.5) == pytest.approx(0.1, rel=1e-15)
    assert m.cr_max(1.0) == pytest.approx(0.1, rel=1e-15)  # (0.3, 0, 0.4) starts at the run's end: it never acts
    assert m.cr_max(1.5) == pytest.approx(0.5, rel=1e-15)
    assert m.cr_max() == pytest.approx(0.5, rel=1e-15)


def test_segments_integrate_at_and_after_the_end():
    """c_r = 0 before t = 0 and after the last segment: a step across either moves along the exact arc of the part
    inside the script only; from the script's end on integrate returns g_or itself (as worlds/mujoco_world's
    _TargetSteps states), and so does the still motion."""
    m = motion.SegmentsMotion.from_untils([(2.0, C1)])
    assert_close(m.integrate(G0, 1.9, 0.25), _compose(G0, _arc(C1, 0.1)), "exact")
    assert_close(m.integrate(G0, -0.1, 0.3), _compose(G0, _arc(C1, 0.2)), "exact")
    assert_close(m.c_r(2.0), ZERO, "exact")
    assert_close(m.c_r(-0.1), ZERO, "exact")
    g = G0.copy()
    assert m.integrate(g, 2.0, 0.1) is g and m.integrate(g, 3.0, 0.1) is g
    assert motion.STILL.integrate(g, 0.0, 0.1) is g


def test_function_motion_at_its_ends():
    """FunctionMotion.c_r: the function on [0, t_end) (t = 0 included); zeros(3) before 0 and from t_end on, where
    integrate returns g_or itself (the MuJoCo world counts such a step as still)."""
    m = motion.expression_motion(["1 + t", "0.5", "-t"], until=2.0)
    assert_close(m.c_r(0.0), [1.0, 0.5, 0.0], "exact")
    assert_close(m.c_r(1.5), [2.5, 0.5, -1.5], "exact")
    for t in (-0.1, 2.0, 7.0):
        c = m.c_r(t)
        assert c.shape == (3,)
        assert_close(c, ZERO, "exact")
    g = G0.copy()
    assert m.integrate(g, 2.0, 0.1) is g and m.integrate(g, 2.5, 0.1) is g


def test_function_integrate_splits_at_the_end_and_at_breaks():
    """No sub-step straddles t_end or a break: with max_step_s longer than the step, a step across them is the exact
    arcs of its parts (c_r constant on each part, where the midpoint rule is exact); across t_end, the part before
    it only. Without the split the one midpoint would fall on the far side (first-order off)."""
    m = motion.FunctionMotion(lambda t: C1, t_end=2.0, max_step_s=0.5)
    assert_close(m.integrate(G0, 1.9, 0.2), _compose(G0, _arc(C1, 0.1)), "exact")
    c2 = (-0.3, 0.2, -0.5)
    j = motion.FunctionMotion(lambda t: C1 if t < 1.0 else c2, max_step_s=0.5, breaks=(1.0,))
    assert_close(j.integrate(G0, 0.9, 0.25), _compose(_compose(G0, _arc(C1, 0.1)), _arc(c2, 0.15)), "exact")


@pytest.mark.parametrize(
    "t, dt, max_step_s, n",
    [
        (1.0, 0.1, 0.1, 1),  # exactly one sub-step
        (1.0, 0.1, 0.25, 1),  # a step shorter than max_step_s
        (0.5, 0.25, 0.1, 3),  # 2.5 sub-steps long: 3
        (2.0, 0.035, 0.005, 7),  # 0.035 / 0.005 is 7.000000000000001 in floats: still 7 sub-steps of 5 ms
        (0.4, 0.3, 0.1, 3),  # 0.3 / 0.1 is 2.9999999999999996: 3
        (1.0, 0.1 * (1 + 1.5e-9), 0.1, 2),  # 1.5e-9 over one sub-step, beyond the 1e-9 rounding slack: 2
    ],
)
def test_midpoint_rule_on_the_fewest_equal_substeps(t, dt, max_step_s, n):
    """integrate(g, t, dt) is the midpoint rule on n = ceil(dt / max_step_s) equal sub-steps (a ratio up to 1e-9 over
    an integer is its rounding: that integer), written out with the closed-form arcs; c_r varies, so n +- 1 sub-steps
    give another result (by > 1e-8 here)."""
    m = motion.expression_motion(WAVY, max_step_s=max_step_s)
    assert_close(m.integrate(G0, t, dt), _midpoint(_wavy, G0, t, dt, n), 1e-13)


def test_default_substep_is_5_ms():
    """docs/guide.rst: sub-steps <= 5 ms by default: a 1/30 s control step is 7 midpoint sub-steps of 1/210 s."""
    assert motion.expression_motion(WAVY).max_step_s == 0.005
    m = motion.expression_motion(WAVY)
    assert_close(m.integrate(G0, 0.3, 1 / 30), _midpoint(_wavy, G0, 0.3, 1 / 30, 7), 1e-13)


def test_function_cr_max_from_t_zero():
    """||c_r|| = exp(-t) is largest at t = 0, which the samples include: cr_max = 1."""
    assert motion.expression_motion(["exp(-t)", "0", "0"]).cr_max(5.0) == pytest.approx(1.0, abs=1e-12)


def test_function_cr_max_samples_the_substep_grid():
    """Where one sample per max_step_s (t1 / h + 1 of them) outnumbers CR_MAX_SAMPLES, the samples are the sub-step
    grid k h, k = 0..t1 / h: a spike of ||c_r|| on one of its points (t = 8572 h), narrower than a sub-step, is found
    at its peak 1 (off that grid, e.g. on 20001 or 30000 points, it reads 0: no such grid comes within 2.8e-5 s)."""
    h, t1, peak = 1e-4, 3.0, 8572 * 1e-4
    assert t1 / h + 1 > motion.CR_MAX_SAMPLES  # the case under test: the sub-step grid is the finer one
    spike = motion.FunctionMotion(lambda t: (max(0.0, 1.0 - abs(t - peak) / 1e-5), 0.0, 0.0), 10.0, max_step_s=h)
    assert spike.cr_max(t1) == pytest.approx(1.0, abs=1e-9)


def test_csv_hold_from_t_zero(tmp_path):
    """hold: row i's c_r on [t_i, t_{i+1}) (exact arcs); a file starting at t = 0 has no still lead; c_r = 0 from the
    last row's t on."""
    f = _write(tmp_path / "c.csv", [(0.0, 0.2, 0.0, 0.5), (1.0, -0.1, 0.1, 0.0), (2.0, 0, 0, 0)])
    m = motion.csv_motion(f)
    assert _spans(m.segments(3.0)) == [(0.0, 1.0, (0.2, 0.0, 0.5)), (1.0, 2.0, (-0.1, 0.1, 0.0)), (2.0, 3.0, (0, 0, 0))]
    exact = _compose(_compose(G0, _arc((0.2, 0.0, 0.5), 1.0)), _arc((-0.1, 0.1, 0.0), 1.0))
    assert_close(m.integrate(m.integrate(G0, 0.0, 1.5), 1.5, 1.5), exact, "exact")


def test_csv_times_start_at_zero_or_later(tmp_path):
    """read_csv: t must start at >= 0; the velocities may be negative (in the first row too)."""
    with pytest.raises(ValueError, match="start at >= 0"):
        motion.read_csv(_write(tmp_path / "n.csv", [(-0.5, 0, 0, 0), (1.0, 0, 0, 0)]))
    data = motion.read_csv(_write(tmp_path / "v.csv", [(0.0, -0.2, -0.1, -0.3), (1.0, 0, 0, 0)]))
    assert_close(data, [[0.0, -0.2, -0.1, -0.3], [1.0, 0.0, 0.0, 0.0]], "exact")


def test_csv_linear_before_the_first_row(tmp_path):
    """linear: c_r = 0 before the first row's t, that row's values at it, interpolated between rows; from t = 0 the
    motion is still until the first row, then constant between two equal rows (sub-steps split at the rows: the
    midpoint rule is exact there, the closed-form arc)."""
    f = _write(tmp_path / "c.csv", [(1.0, 0.2, 0.0, 0.4), (2.0, 0.2, 0.0, 0.4), (3.0, 0.0, 0.1, 0.0)])
    m = motion.csv_motion(f, interpolation="linear", max_step_s=0.5)
    assert_close(m.c_r(0.5), ZERO, "exact")
    assert_close(m.c_r(1.0), [0.2, 0.0, 0.4], "exact")
    assert_close(m.c_r(2.5), [0.1, 0.05, 0.2], "exact")
    assert_close(m.integrate(G0, 0.0, 2.0), _compose(G0, _arc((0.2, 0.0, 0.4), 1.0)), "exact")


def test_scenario_expression_until():
    """``kind: expression``: c_r = 0 from ``until`` on; without it the motion lasts (c_r as written at any t)."""

    def built(spec: dict) -> motion.FunctionMotion:
        scn = scenario.from_dict({"name": "m", "duration": 5.0, "target": {"motion": spec}})
        ctx = BuildContext(scn, np.random.default_rng(0), geometry(scn), intrinsics(scn))
        return adapters.make_expression(ctx)

    m = built({"kind": "expression", "c_r": ["0.1", 0, "0.2"], "until": 2})
    assert_close(m.c_r(1.0), [0.1, 0.0, 0.2], "exact")
    assert_close(m.c_r(2.5), ZERO, "exact")
    assert_close(built({"kind": "expression", "c_r": ["0.1", 0, "0.2"]}).c_r(100.0), [0.1, 0.0, 0.2], "exact")
