"""Expressions and costs of contributed files (issue 17, causes 5, 6 and 13), in the style of test_bad_input.py.

- Expressions (``target.motion: {kind: expression}`` and ``expect:`` bounds): an expression that cannot be
  computed is bad input, exit 2, one line naming the field, within a second, before the run; no RecursionError.
- Costs bounded before the run: the calibration's frames, the rendering work, a sweep's size (counted from the
  axes' sizes, never expanded to find out); each limit refuses a file just over it, admits one at it, and says
  how to raise it.
- Sweep specs checked early: seeds at or past 2^63, ``--max-runs`` below 1.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import SCENARIOS
from test_bad_input import fig4_with, refused, run_cli

import tfservo
from tfservo.apps.sweep import plan as sweep_plan
from tfservo.apps.sweep import spec as sweep_spec
from tfservo.laws import expr
from tfservo.parts import motion
from tfservo.parts.worlds.physics import MJCF_TIMESTEP_S
from tfservo.runner import metrics, scenario


def motion_with(*c_r, **more) -> str:
    return fig4_with(target__motion={"kind": "expression", "c_r": list(c_r), **more})


# ------------------------------------------------------------------------------------------ motion expressions
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("9**9**9", "component 0: a power beyond 1e+15 in '9**9**9'"),
        ("10**400", "component 0: a power beyond 1e+15"),
        ("0/0", "component 0: division by zero in '0/0'"),
        ("1/(t-t)", "component 0: division by zero at t = 0.0 s in '1/(t-t)'"),
        ("sin()", "component 0: sin() takes 1 argument(s), got 0"),
        ("max(t)", "component 0: max() takes 2 to 16 argument(s), got 1"),
        ("atan2(t)", "atan2() takes 2 argument(s), got 1"),
        ("-" * 1999 + "t", "component 0: expression nested deeper than 100 levels"),
        ("+".join(["t"] * 999), "component 0: expression with more than 1000 numbers, names and operations"),
        ("1/(t-5)", "component 0: division by zero at t = 5.0 s in '1/(t-5)'"),
        ("(-1)**0.5", "a negative number to a fractional power"),
        ("0**-1", "division by zero (0 to a negative power)"),
        ("exp(1000)", "exp() is not a finite number within 1e+15"),
        ("exp(t)", "exp() is not a finite number within 1e+15 (out of its domain) at t = 34.5"),
        ("sqrt(t - 50)", "sqrt() is not a finite number within 1e+15 (out of its domain) at t = 0.0 s"),
        ("log(t)", "log() is not a finite number within 1e+15 (out of its domain) at t = 0.0 s"),
        ("1e16 * t", "number beyond 1e+15"),
        ("1e300 * 1e300 * t", "number beyond 1e+15"),
        ("1e10 * 1e10 * t", "a value beyond 1e+15 (overflow)"),
        ("t ** 1000", "a power beyond 1e+15"),
    ],
)
def test_motion_expressions_refused_before_the_run(capsys, tmp_path, text, needle):
    """Each is exit 2, one line naming target.motion.c_r, in well under a second (they were exit 3 "unexpected
    OverflowError / ZeroDivisionError / TypeError" or a RecursionError)."""
    t0 = time.perf_counter()
    line = refused(capsys, tmp_path, motion_with(text, 0, 0), needle)
    assert time.perf_counter() - t0 < 1.0
    assert "target.motion.c_r" in line


def test_a_pole_between_the_sampling_grids_is_found_at_an_integration_midpoint(capsys, tmp_path):
    """1/(t - t_m) with t_m a midpoint of the kinematic world's sub-steps (t += dt, then h = dt / 7) and on no
    sampling grid: the run would evaluate it there, so validation does."""
    dt = 1.0 / 30.0
    t = 0.0
    for _ in range(150):
        t += dt
    n = math.ceil(dt / 0.005 - 1e-9)
    t_mid = t + 3.5 * (dt / n)
    assert t_mid not in set(np.linspace(0.0, 90.0, 20001)) | set(np.arange(2701) * dt)
    refused(capsys, tmp_path, motion_with(f"1/(t - {t_mid!r})", 0, 0), f"division by zero at t = {t_mid!r} s")


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_grid_holds_every_time_a_run_evaluates_the_motion(backend):
    """The validation grid (scenario._motion_times) is a superset of the times a run with the feed-forward calls
    c_r(t) at: cr_max, the theory's samples, the control steps and the midpoint rule (of each control period, or of
    each MuJoCo physics step)."""
    if backend == "mujoco":
        pytest.importorskip("mujoco")
    seen: list[float] = []

    def f(t: float) -> tuple[float, float, float]:
        seen.append(t)
        return (0.1 * math.sin(t), 0.0, 0.05)

    data = yaml.safe_load(motion_with("0.1 * sin(t)", 0, 0.05, max_step_s=0.004))
    data |= {"duration": 1.5, "recording": {"enabled": False, "figure": False}, "backend": backend}
    data["controller"] = dict(data["controller"], feedforward=True)
    physics_h = None
    if backend == "mujoco":
        data["camera"] = dict(data["camera"], sensor="projection")  # the motion's times, not the renderer's
        physics_h = MJCF_TIMESTEP_S
    scn = scenario.from_dict(data)
    fm = motion.FunctionMotion(f, math.inf, 0.004)
    tfservo.build(scn, motion=fm, log=lambda s: None).run()
    grid = np.concatenate(list(scenario._motion_times(math.inf, 0.004, 1.5, 1.0 / 30.0, physics_h)))
    missing = set(seen) - set(grid.tolist())
    assert seen and not missing, sorted(missing)[:5]


def test_long_but_flat_expressions_are_evaluated_without_recursion():
    """A 200-term sum (800 operations) nests one level (a chain of +): parsed and evaluated with Python's
    recursion limit at 120, so nothing recurses per node; the 2000-deep unary chain is refused with a ValueError,
    not a RecursionError."""
    text = "+".join(["0.01*t"] * 200)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(120)
    try:
        e = expr.parse(text, ("t",))
        v = e({"t": 2.0})
        arr = e({"t": np.array([1.0, 2.0])})
    finally:
        sys.setrecursionlimit(limit)
    assert v == pytest.approx(4.0) and arr == pytest.approx([2.0, 4.0])
    with pytest.raises(ValueError, match="nested deeper than 100 levels"):
        expr.parse("-" * 1999 + "1", ())
    scenario.from_dict(yaml.safe_load(motion_with(text, 0, 0)))  # admitted, and on the run's grid


def test_expressions_keep_their_values():
    """Folding and the checked loop compute what the plain arithmetic computes (same floats)."""
    t = 1.2345
    cases = {
        "0.1*sin(0.5*t) + t/3": 0.1 * np.sin(0.5 * t) + t / 3,
        "2*pi*t - 0.5**3": 2 * math.pi * t - 0.5**3,
        "-(-t) * e + max(t, 1, 2) - min(t, 0.5)": t * math.e + 2 - 0.5,
        "clip(t, 0, 1) + atan2(t, 2) + abs(-t)": 1.0 + np.arctan2(t, 2) + t,
        "(-8) ** 2 + 2 ** -1": 64.5,
    }
    for text, want in cases.items():
        assert expr.parse(text, ("t",))({"t": t}) == want, text
    assert expr.parse("2 * pi * 3", ()).constant == 2 * math.pi * 3


# ------------------------------------------------------------------------------------------ bound expressions
@pytest.mark.parametrize(
    ("bound", "needle"),
    [
        ("0/0", "expect: final_norm_g.le: division by zero in '0/0'"),
        ("1e308*10", "expect: final_norm_g.le: number beyond 1e+15"),
        ("-" * 1999 + "1", "expect: final_norm_g.le: expression nested deeper than 100 levels"),
        ("+".join(["k"] * 999), "expect: final_norm_g.le: expression with more than 1000"),
        ("k/(k-k)", "expect.final_norm_g.le: division by zero in 'k/(k-k)' (with k = 0.5)"),
        ("eps_f*1e10*1e10", "expect.final_norm_g.le: a value beyond 1e+15 (overflow)"),
    ],
)
def test_bound_expressions_refused_before_the_run(capsys, tmp_path, bound, needle):
    """Constant parts at parse time; parts over the a-priori theory (k, eps_f, ...) with its values, after the
    build and before the loop (the output directory exists then, with no output in it): exit 2 naming the bound."""
    f = tmp_path / "bad.yaml"
    f.write_text(fig4_with(expect={"final_norm_g": {"le": bound}}))
    t0 = time.perf_counter()
    rc, err = run_cli(capsys, "run", f, "--out", tmp_path / "out", "--no-record")
    assert time.perf_counter() - t0 < 1.0
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"tfservo: error: {f}: ") and needle in lines[0], lines[0]
    assert not (tmp_path / "out" / "trajectory.csv").exists() and not (tmp_path / "out" / "metrics.json").exists()


def test_a_run_measured_bound_that_cannot_be_computed_fails_its_check():
    """A bound over a quantity measured on the run is computed after it: it fails, saying why, not exit 3."""
    data = fig4_with(expect={"final_norm_g": {"le": "1/(gamma1_observed - gamma1_observed)"}})
    scn = scenario.from_dict(yaml.safe_load(data))
    m = {"theory": {"gamma1_observed": 0.2}, "final_norm_g": 0.1, "sim_s": 90.0, "max_norm_g_after": {"t": 0}}
    (c,) = metrics.run_checks(scn.expect, m)
    assert c["status"] == "fail" and c["reason"].startswith("no bound: division by zero in '1/(gamma1_observed")


def test_a_sum_within_the_limits_is_a_bound():
    data = yaml.safe_load(fig4_with(expect={"final_norm_g": {"le": "+".join(["k"] * 300)}}))
    assert scenario.from_dict(data).expect.final_norm_g.le.count("k") == 300


# -------------------------------------------------------------------------------------------------- costs
def test_calibration_frames_limit(capsys, tmp_path):
    """The issue's ``calibration.samples: 10000000`` (~14 min) is refused at once; the limit counts samples x
    frames and the reference's frames, and a scenario at it is admitted."""
    with pytest.raises(scenario.ScenarioError, match="takes 10000001 camera frames"):  # first: fails fast unfixed
        scenario.from_dict(yaml.safe_load(fig4_with(estimator__calibration__samples=10_000_000)))
    line = refused(
        capsys,
        tmp_path,
        fig4_with(estimator__calibration__samples=10_000_000),
        "estimator.calibration: the calibration takes 10000001 camera frames",
    )
    assert "over limits.max_calibration_frames = 20000 (raise it to calibrate longer)" in line
    base = yaml.safe_load(fig4_with())
    at = dict(base, estimator=dict(base["estimator"], calibration={"samples": 19_999}))  # 19999 + 1 reference
    assert scenario.calibration_frames(scenario.from_dict(at)) == 20_000
    over = dict(base, estimator=dict(base["estimator"], calibration={"samples": 20_000}))
    with pytest.raises(scenario.ScenarioError, match="20001 camera frames"):
        scenario.from_dict(over)
    averaged = dict(base, estimator=dict(base["estimator"], calibration={"samples": 1000, "frames": 20}))
    with pytest.raises(scenario.ScenarioError, match="20080 camera frames"):  # 1000 x 20 + 4 x 20
        scenario.from_dict(averaged)
    raised = dict(over, limits={"max_calibration_frames": 20_001})
    assert scenario.from_dict(raised).limits.max_calibration_frames == 20_001


def mujoco_camera(**camera) -> dict:
    base = yaml.safe_load(fig4_with())
    return dict(base, backend="mujoco", camera=dict(base["camera"], **camera), recording={"enabled": False})


def test_render_work_limit(capsys, tmp_path):
    """A 4096^2 camera with 16x MSAA and shadows (0.5 s a frame) for 30 s: 7e5 megapixels of work, refused at once
    (it was admitted for 900,000 frames); at the limit it is admitted, a hair over it refused."""
    big = mujoco_camera(width=4096, height=4096, msaa_samples=16, shadows=True)
    with pytest.raises(scenario.ScenarioError, match="over limits.max_render_megapixels"):  # first: fails fast
        scenario.from_dict(dict(big, duration=30.0))
    text = yaml.safe_dump(dict(big, duration=30.0))
    line = refused(capsys, tmp_path, text, "camera: rendering 4096x4096 px at 30 Hz for 30 s")
    assert "(msaa_samples 16, shadows True, scene minimal) is 7.51e+05 megapixels of work" in line
    assert "over limits.max_render_megapixels = 100000 (raise it to render more)" in line
    short = scenario.from_dict(dict(big, duration=3.0, limits={"max_render_megapixels": 1e9}))
    mp = scenario.render_megapixels(short)
    assert mp == 4096 * 4096 * (3 * 30 + 1 + 31) * 16 * 3 / 1e6  # frames of the run and the calibration
    assert mp < 1e5  # within the default
    scenario.from_dict(dict(big, duration=3.0))
    scenario.from_dict(dict(big, duration=3.0, limits={"max_render_megapixels": mp}))
    with pytest.raises(scenario.ScenarioError, match="over limits.max_render_megapixels = 98200"):
        scenario.from_dict(dict(big, duration=3.0, limits={"max_render_megapixels": 98_200}))
    # each weight: the full scene x8, shadows x3, MSAA x samples; a projection camera renders nothing
    plain = scenario.render_megapixels(scenario.from_dict(mujoco_camera(scene="full")))
    assert plain == pytest.approx(640 * 480 * (60 * 30 + 1 + 31) * 8 / 1e6)  # fig. 4: 60 s
    assert scenario.render_megapixels(scenario.from_dict(mujoco_camera(sensor="projection", width=4096))) == 0.0


def test_the_shipped_scenarios_are_far_inside_the_cost_limits():
    """The defaults admit every shipped scenario (full and CI forms) with a margin of 50 or more."""
    lim = scenario.Limits()
    for f in sorted(SCENARIOS.glob("*.yaml")):
        for ci in (False, True):
            scn = scenario.load(f, ci=ci)
            assert scenario.calibration_frames(scn) * 50 <= lim.max_calibration_frames, f
            assert scenario.render_megapixels(scn) * 50 <= lim.max_render_megapixels, f


# ------------------------------------------------------------------------------------------------- sweeps
SWEEP = SCENARIOS / "sweeps" / "noise.yaml"


def sweep_file(tmp_path, **change) -> str:
    data = yaml.safe_load(SWEEP.read_text()) | change
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data).replace("scenario: ../", f"scenario: {SCENARIOS}/"))
    return str(f)


def sweep_refused(capsys, tmp_path, f: str, needle: str, *extra: str) -> str:
    rc, err = run_cli(capsys, "sweep", f, "--out", tmp_path / "o", "--allow-path", SCENARIOS, *extra)  # names them
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()  # refused before anything was written
    return lines[0]


def random_axis(n: int) -> list[dict]:
    return [{"key": "camera.noise_px", "random": {"uniform": {"low": 0.0, "high": 1.0}}, "n": n}]


def test_sweep_size_counted_before_expansion(capsys, tmp_path):
    """10^12 runs refused in milliseconds (never expanded); the default limit refuses 20001 runs and admits 20000;
    limits.max_runs raises it up to MAX_RUNS."""
    t0 = time.perf_counter()
    line = sweep_refused(capsys, tmp_path, sweep_file(tmp_path, axes=random_axis(10**12), repetitions=1), "1e+12 runs")
    assert time.perf_counter() - t0 < 1.0
    assert "over limits.max_runs = 20000 (raise it, up to 1000000, for a larger sweep)" in line
    over = sweep_file(tmp_path, axes=random_axis(20_001), repetitions=1)
    sweep_refused(capsys, tmp_path, over, "axes: 2e+04 runs")
    at = yaml.safe_load(Path(sweep_file(tmp_path, axes=random_axis(20_000), repetitions=1)).read_text())
    assert sweep_spec.sweep_from_dict(at, base_dir=SCENARIOS / "sweeps").spec.n_points == 20_000
    more = sweep_file(tmp_path, axes=random_axis(20_001), repetitions=1, limits={"max_runs": 20_001})
    raised = yaml.safe_load(Path(more).read_text())
    assert sweep_spec.sweep_from_dict(raised, base_dir=SCENARIOS / "sweeps").spec.limits.max_runs == 20_001
    sweep_refused(capsys, tmp_path, sweep_file(tmp_path, limits={"max_runs": 10**6 + 1}), "limits.max_runs")


def test_a_long_expansion_says_how_far_it_is(monkeypatch, tmp_path):
    monkeypatch.setattr(sweep_plan, "PROGRESS_RUNS", 10)
    monkeypatch.setattr(sweep_plan, "PROGRESS_S", -1.0)
    lines: list[str] = []
    runs = sweep_plan.expand(sweep_spec.load_sweep(sweep_file(tmp_path), allow_paths=[SCENARIOS]), lines.append)
    assert len(runs) == 70
    assert lines[0] == "tfservo: sweep noise: expanding 70 runs (each point validated)"
    assert lines[1].startswith("  expanded 0/70 runs") and len(lines) == 15  # one line a point


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"seed": 2**63}, "seed: Input should be less than 9223372036854775808"),
        ({"seed": 2**63 - 2, "repetitions": 5}, "seed: the repetitions run with scenario seeds"),
    ],
    ids=["seed_2_63", "seed_pushed_past"],
)
def test_sweep_seeds_checked_with_the_spec(capsys, tmp_path, change, needle):
    """Was exit 3 after the sweep had started."""
    sweep_refused(capsys, tmp_path, sweep_file(tmp_path, **change), needle)


def test_the_largest_seeds_are_admitted(tmp_path):
    data = yaml.safe_load(Path(sweep_file(tmp_path, seed=2**63 - 5, repetitions=5)).read_text())
    sw = sweep_spec.sweep_from_dict(data, base_dir=SCENARIOS / "sweeps")
    assert max(r.seed for r in sweep_plan.expand(sw)) == 2**63 - 1


@pytest.mark.parametrize("n", ["-5", "0"])
def test_max_runs_below_one_refused(capsys, tmp_path, n):
    """Was accepted: ran nothing, exit 0."""
    sweep_refused(capsys, tmp_path, sweep_file(tmp_path), f"--max-runs {n}: must be a positive number", "--max-runs", n)
    with pytest.raises(sweep_spec.SweepError, match="max_runs: must be >= 1"):
        from tfservo.apps.sweep import run_sweep

        sw = sweep_spec.load_sweep(sweep_file(tmp_path), allow_paths=[SCENARIOS])  # it names the shipped scenario
        run_sweep(sw, tmp_path / "api", max_runs=int(n))
    assert not (tmp_path / "api").exists()


def test_an_expression_failing_at_one_sweep_point_is_refused_before_the_sweep(capsys, tmp_path):
    """1/(t - 8) runs for 5 s, not for 10: the point is named, exit 2, nothing written."""
    base = tmp_path / "pole.yaml"
    base.write_text(yaml.safe_dump(dict(yaml.safe_load(motion_with("0.01/(t-8)", 0, 0)), duration=5.0)))
    data = yaml.safe_load(SWEEP.read_text())
    data.pop("ci")
    data |= {"scenario": str(base), "axes": [{"key": "duration", "values": [5.0, 10.0]}], "repetitions": 1}
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    line = sweep_refused(capsys, tmp_path, str(f), "axes point (duration=10.0): target.motion.c_r: component 0")
    assert "division by zero at t = 8.0 s" in line


def test_check_reports_a_bad_expression_as_one_error_row(capsys, tmp_path):
    """``tfservo check DIR``: the file is an ERROR row naming the field, check.json carries exit code 2."""
    d = tmp_path / "in"
    d.mkdir()
    (d / "bad.yaml").write_text(motion_with("1/(t-t)", 0, 0))
    rc, err = run_cli(capsys, "check", d, "--out", tmp_path / "o")
    assert rc == 2 and "Traceback" not in err, err
    report = yaml.safe_load((tmp_path / "o" / "check.json").read_text())
    assert report["exit_code"] == 2 and [r["status"] for r in report["rows"]] == ["error"]
    assert "target.motion.c_r: component 0: division by zero at t = 0.0 s" in report["rows"][0]["error"]


def test_a_value_the_check_did_not_see_is_still_a_clear_error():
    """A custom world evaluating c_r at another time: the run fails with the time and the expression (a
    ValueError), never a ZeroDivisionError or a complex number."""
    m = motion.expression_motion(["1/(t - 5.001)", "0", "(-1)**t"])
    with pytest.raises(expr.ExpressionError, match=r"target.motion.c_r at t = 5.001 s: division by zero in"):
        m.c_r(5.001)
    with pytest.raises(expr.ExpressionError, match="a negative number to a fractional power in '\\(-1\\)\\*\\*t'"):
        m.c_r(0.5)
