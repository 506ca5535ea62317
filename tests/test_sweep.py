"""Sweeps (tfservo.apps.sweep): the schema, the expansion, executors, resume, the batched path, the CLI."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import ROOT, SCENARIOS

from tfservo import build
from tfservo.apps import sweep
from tfservo.apps.sweep import SweepError, execution
from tfservo.runner import scenario

SWEEPS = SCENARIOS / "sweeps"
FIG4 = str(SCENARIOS / "fig4_pan_fixed_target.yaml")
G0 = {"uniform": {"low": [-1.2, -0.5, -0.3], "high": [-0.8, 0.5, 0.3]}}


def _spec(**over) -> dict:
    """A small kinematic sweep: 2 estimators x 3 random initial errors, 6 s runs."""
    data = {
        "name": "small",
        "scenario": FIG4,
        "set": {"duration": 6, "recording.figure": False},
        "axes": [
            {"key": "estimator.kind", "values": ["true", "model_free"]},
            {"key": "robot.initial_error", "random": G0, "n": 3},
        ],
        "metrics": ["max_norm_g_after.value", "final_norm_zhat", "est_error_max", "at_rest", "segments[0].t1"],
    }
    return data | over


def _load(data: dict, **kw) -> sweep.Sweep:
    return sweep.sweep_from_dict(data, base_dir=ROOT, **kw)


def _rows(table, drop=("wall_s",)) -> list[dict]:
    """Rows in run order, without the columns that depend on timing; NaN made comparable."""
    rows = sorted(table.drop_columns(list(drop)).to_pylist(), key=lambda r: r["run_index"])
    return json.loads(json.dumps(rows, default=str).replace("NaN", '"nan"'))


def _close(a: list[dict], b: list[dict], tol: float) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k, va in ra.items():
            vb = rb[k]
            if isinstance(va, float) and isinstance(vb, float):
                assert abs(va - vb) <= tol * max(1.0, abs(vb)), (k, va, vb)
            else:
                assert va == vb, (k, va, vb)


# ----------------------------------------------------------------------------------------------------- schema
BAD = {
    "unknown top-level key": ({"colour": 1}, "colour: unknown key"),
    "axis with values and random": (
        {"axes": [{"key": "camera.noise_px", "values": [0], "random": G0, "n": 2}]},
        "axes: [0]: an axis has either values",
    ),
    "axis key not in the scenario": ({"axes": [{"key": "camera.noise", "values": [0]}]}, "axes[0].key: camera.noise"),
    "axis on the seed": ({"axes": [{"key": "seed", "values": [1, 2]}]}, "axes[0].key: seed is not an axis"),
    "same key twice": (
        {"axes": [{"key": "camera.noise_px", "values": [0]}, {"key": "camera.noise_px", "values": [1]}]},
        "axes[1].key: camera.noise_px is on another axis",
    ),
    "empty grid": ({"axes": [{"key": "camera.noise_px", "values": []}]}, "axes[0].values"),
    "two distributions": (
        {
            "axes": [
                {
                    "key": "camera.noise_px",
                    "random": {"uniform": {"low": 0, "high": 1}, "normal": {"mean": 0, "std": 1}},
                    "n": 2,
                }
            ]
        },  # fmt: skip
        "axes[0].random: exactly one of uniform, loguniform, normal, choice (got uniform, normal)",
    ),
    "high below low": (
        {"axes": [{"key": "camera.noise_px", "random": {"uniform": {"low": 1, "high": 0}}, "n": 2}]},
        "axes[0].random.uniform: high must be >= low",
    ),
    "n missing": ({"axes": [{"key": "camera.noise_px", "random": G0}]}, "axes[0].n: Field required"),
    "bad metric key": ({"metrics": ["max norm"]}, "metrics: [0]: 'max norm' is not a metrics key"),
    "no metrics": ({"metrics": []}, "metrics"),
    "plot of a metric not tabulated": ({"plot": {"curves": {"final_norm_g": ["eps_f"]}}}, "plot: 'final_norm_g'"),
    "unknown curve": ({"plot": {"curves": {"final_norm_zhat": ["eps_x"]}}}, "plot.curves.final_norm_zhat[0]"),
    "set key not in the scenario": ({"set": {"camera.noise": 1}}, "set: camera.noise: not a scenario key"),
    "set value out of range": ({"set": {"controller.epsilon": -1}}, "controller.epsilon: Input should be greater"),
    "missing base scenario": ({"scenario": "nowhere.yaml"}, "sweep: scenario: "),
    "bad grid value": (
        {"axes": [{"key": "controller.epsilon", "values": [0.3, -0.1]}]},
        "axes point (controller.epsilon=-0.1): controller.epsilon: Input should be greater than 0",
    ),
    "negative seed": ({"seed": -1}, "seed: Input should be greater than or equal to 0"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_schema_errors_are_one_line_naming_the_field(case):
    over, expected = BAD[case]
    with pytest.raises(SweepError) as e:
        sweep.expand(_load(_spec(**over)))
    msg = str(e.value)
    assert expected in msg and "\n" not in msg, msg


def test_jacobian_scale_key():
    """estimator.jacobian_scale multiplies the calibrated J_s_g (the default 1.0 leaves it as calibrated) and is
    refused for the estimators that have none."""
    base = scenario.load(FIG4, overrides=["duration=2"])
    cal = build(base, log=lambda s: None).calibration
    scaled = build(
        base.model_copy(update={"estimator": base.estimator.model_copy(update={"jacobian_scale": 2.0})}),
        log=lambda s: None,
    )
    assert cal is not None and scaled.calibration is not None
    assert np.array_equal(scaled.calibration.J_s_g, 2.0 * cal.J_s_g)
    assert np.array_equal(scaled.calibration.J_s_xi, cal.J_s_xi)
    with pytest.raises(scenario.ScenarioError, match="jacobian_scale: only the model_free"):
        scenario.load(FIG4, overrides=["estimator.kind=model_based", "estimator.jacobian_scale=0.5"])


# -------------------------------------------------------------------------------------------------- expansion
def test_grid_times_random_expansion_count_and_determinism():
    data = _spec(
        axes=[
            {"key": "camera.noise_px", "values": [0, 0.1, 0.3]},
            {"key": "robot.initial_error", "random": G0, "n": 4},
            {"key": "estimator.kind", "values": [True, "model_free"]},  # YAML's true: typed as the string 'true'
        ],
        repetitions=2,
        seed=5,
    )
    runs = sweep.expand(_load(data))
    assert len(runs) == 3 * 4 * 2 * 2
    assert [r.index for r in runs] == list(range(len(runs)))
    assert {r.params["estimator.kind"] for r in runs} == {"true", "model_free"}
    assert {r.seed for r in runs} == {5, 6} and {r.repetition for r in runs} == {0, 1}
    assert len({r.run_id for r in runs}) == len(runs)
    again = sweep.expand(_load(data))
    assert [(r.run_id, r.params) for r in runs] == [(r.run_id, r.params) for r in again]
    draws = {tuple(r.params["robot.initial_error"]) for r in runs}
    assert len(draws) == 4
    for g in draws:
        assert all(lo <= v < hi for v, lo, hi in zip(g, G0["uniform"]["low"], G0["uniform"]["high"], strict=True))
    # the draws of an axis depend on the sweep seed and the key, not on the other axes
    fewer = sweep.expand(_load(data | {"axes": data["axes"][1:]}))
    assert {tuple(r.params["robot.initial_error"]) for r in fewer} == draws
    other = sweep.expand(_load(data | {"seed": 6}))
    assert {tuple(r.params["robot.initial_error"]) for r in other}.isdisjoint(draws)
    # batch groups: kinematic runs differing only in the initial error and the seed
    groups = {r.group for r in runs}
    assert None not in groups and len(groups) == 3 * 2
    # a changed base changes every run id (a rerun does not reuse stale results)
    longer = sweep.expand(_load(data | {"set": {"duration": 7, "recording.figure": False}}))
    assert {r.run_id for r in longer}.isdisjoint({r.run_id for r in runs})


def test_example_sweeps_load_in_both_forms():
    files = sorted(SWEEPS.glob("*.yaml"))
    assert {p.stem for p in files} >= {"epsilon_bound", "noise", "jacobian_scale", "convergence_region"}
    for p in files:
        full = sweep.expand(sweep.load_sweep(p))
        ci = sweep.expand(sweep.load_sweep(p, ci=True))
        assert 1 <= len(ci) <= 20 < len(full), p.name
    eps = sweep.expand(sweep.load_sweep(SWEEPS / "epsilon_bound.yaml"))
    assert len(eps) >= 200
    assert {r.params["estimator.kind"] for r in eps} == {"true", "model_based", "model_free"}
    epsilons = sorted({r.params["controller.epsilon"] for r in eps})
    assert epsilons[0] == 0.05 and epsilons[-1] == 0.5


def test_theory_curves_from_the_transverse_function():
    from tfservo import TransverseFunction

    sw = sweep.load_sweep(SWEEPS / "epsilon_bound.yaml")
    x = np.array([0.1, 0.3])
    eps_f = sweep.theory_curve(sw, "eps_f", "controller.epsilon", x)
    bar = sweep.theory_curve(sw, "eps_bar", "controller.epsilon", x)
    assert eps_f is not None and bar is not None
    assert eps_f.tolist() == [TransverseFunction(0.1, 1.0).eps_f, TransverseFunction(0.3, 1.0).eps_f]
    np.testing.assert_allclose(bar - eps_f, 0.2 / 0.5, rtol=0, atol=1e-15)  # ||c_r||max / k of Fig. 5
    assert sweep.theory_curve(sw, "eps_f", "camera.noise_px", x) is None


# -------------------------------------------------------------------------------------------------- execution
def test_local_one_and_two_workers_give_the_same_table(tmp_path):
    """Batched runs of the three estimators; 1 worker (in process) vs a pool of 2."""
    kinds = {"key": "estimator.kind", "values": ["true", "model_free", "model_based"]}
    sw = _load(_spec(axes=[kinds, _spec()["axes"][1]], set={"duration": 4, "recording.figure": False}))
    one = sweep.run_sweep(sw, tmp_path / "one", workers=1, plots=False, log=lambda s: None)
    two = sweep.run_sweep(sw, tmp_path / "two", workers=2, log=lambda s: None)
    assert one.complete and two.complete and one.table.num_rows == 9
    assert one.table.schema == two.table.schema
    assert _rows(one.table) == _rows(two.table)
    assert set(one.table.column("batched").to_pylist()) == {True}  # model_based too (tfservo.laws.kernels.model_based)
    back = pq.read_table(tmp_path / "two" / "results.parquet")
    assert _rows(back) == _rows(two.table)
    for name in ("summary.png", "report.html", "sweep.json"):
        assert (tmp_path / "two" / name).stat().st_size > 0
    assert "<img" in (tmp_path / "two" / "report.html").read_text()
    cols = one.table.column_names
    assert cols[:3] == ["run_id", "run_index", "estimator.kind"] and "robot.initial_error" in cols
    assert one.table.column("segments[0].t1").to_pylist() == [4.0] * 9


def test_resume_skips_finished_runs_without_duplicates(tmp_path):
    data = _spec(repetitions=2)  # 2 batch groups x 6 runs
    data["execution"] = {"batch_size": 2}  # 6 tasks of 2 runs
    sw = _load(data)
    full = sweep.run_sweep(sw, tmp_path / "full", workers=1, plots=False, log=lambda s: None)
    out = tmp_path / "resumed"
    first = sweep.run_sweep(sw, out, workers=1, max_runs=3, plots=False, log=lambda s: None)
    assert first.ran == 4 and not first.complete and first.table.num_rows == 4  # whole tasks: 2 + 2
    (out / "parts" / ".deadbeef.parquet.tmp").write_bytes(b"half a file")  # a sweep killed while writing
    second = sweep.run_sweep(sw, out, workers=2, plots=False, log=lambda s: None)
    assert second.skipped == 4 and second.ran == 8 and second.complete
    ids = second.table.column("run_id").to_pylist()
    assert len(ids) == len(set(ids)) == 12
    assert _rows(second.table) == _rows(full.table)
    assert not list((out / "parts").glob(".*.tmp"))
    third = sweep.run_sweep(sw, out, workers=2, plots=False, log=lambda s: None)
    assert third.ran == 0 and third.skipped == 12 and _rows(third.table) == _rows(full.table)
    # a grown spec runs only the new points; the table follows the spec
    grown = _load(data | {"repetitions": 3})
    fourth = sweep.run_sweep(grown, out, workers=1, plots=False, log=lambda s: None)
    assert fourth.skipped == 12 and fourth.ran == 6 and fourth.table.num_rows == 18


def test_interrupted_sweep_keeps_the_finished_runs(tmp_path, monkeypatch):
    sw = _load(_spec(execution={"batch_size": 1}))
    real, calls = execution.run_task, []

    def stop_at_third(payload):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(payload)

    monkeypatch.setattr(execution, "run_task", stop_at_third)
    res = sweep.run_sweep(sw, tmp_path, workers=1, plots=False, log=lambda s: None)
    assert res.interrupted and res.table.num_rows == 2
    assert pq.read_table(tmp_path / "results.parquet").num_rows == 2
    monkeypatch.setattr(execution, "run_task", real)
    assert sweep.run_sweep(sw, tmp_path, workers=1, plots=False, log=lambda s: None).ran == 4


@pytest.mark.parametrize("signame", ["SIGTERM"])  # SIGHUP and SIGINT: the same StopSignals path
def test_a_signal_stops_the_sweep_with_the_finished_runs_kept(tmp_path, signame):
    """What `timeout` or a CI cancellation sends: exit 3, results.parquet with the finished runs, no worker left,
    and the same command resumes."""
    import signal
    import time

    spec = tmp_path / "s.yaml"
    # 400 s runs (a few tenths of a second each): the signal lands well before the last of the six ends (with 40 s
    # runs all six could finish between the first part file and the signal, and nothing was left to interrupt)
    spec.write_text(
        yaml.safe_dump(_spec(execution={"batch_size": 1}, set={"duration": 400, "recording.figure": False}))
    )
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "tfservo", "sweep", str(spec), "--out", str(out), "--workers", "2", "--no-batch"]
    cmd += ["--allow-path", str(SCENARIOS)]  # the spec in tmp_path names a shipped scenario
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    t0 = time.monotonic()
    while not list((out / "parts").glob("*.parquet")) and time.monotonic() - t0 < 120 and p.poll() is None:
        time.sleep(0.05)
    p.send_signal(getattr(signal, signame))
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 3, (stdout, stderr)
    assert "interrupted after" in stderr and "Traceback" not in stderr
    n = pq.read_table(out / "results.parquet").num_rows
    assert 1 <= n < 6
    q = _cli(spec, "--out", out, "--workers", "1", "--no-batch")
    assert q.returncode == 0 and f"6/6 runs in the table ({6 - n} run now, {n} resumed)" in q.stdout, q.stdout


def test_batched_and_single_paths_give_the_same_table(tmp_path):
    kinds = {"key": "estimator.kind", "values": ["true", "model_free", "model_based"]}
    data = _spec(repetitions=2, set={"duration": 8, "recording.figure": False, "camera.noise_px": 0.2})
    data["axes"] = [kinds, data["axes"][1]]
    sw = _load(data)
    batched = sweep.run_sweep(sw, tmp_path / "b", workers=1, plots=False, log=lambda s: None)
    single = sweep.run_sweep(sw, tmp_path / "s", workers=1, batched=False, plots=False, log=lambda s: None)
    assert set(batched.table.column("batched").to_pylist()) == {True}
    assert set(single.table.column("batched").to_pylist()) == {False}
    _close(_rows(batched.table, ("wall_s", "batched")), _rows(single.table, ("wall_s", "batched")), 1e-12)
    # the runs differ: 3 initial errors x (model_free, model_based: 2 seeds of noise; true: z_hat does not see the
    # camera)
    assert len({r["final_norm_zhat"] for r in _rows(single.table)}) == 3 * (2 + 2 + 1)


def test_failed_runs_are_rows(tmp_path):
    """A run that cannot be built, or whose target is out of view, is a row with its error (not a sweep failure)."""
    data = _spec(
        axes=[
            {"key": "controller.eta", "values": [1.0, 1e-9]},  # 1e-9: C_bar singular, the build refuses it
            {"key": "robot.initial_error", "values": [[-1.0, 0.6, 0.3], [-1.0, 0.6, 1.6]]},  # facing away
        ]
    )
    res = sweep.run_sweep(_load(data), tmp_path, workers=1, plots=False, log=lambda s: None)
    rows = _rows(res.table)
    assert rows[0]["error"] is None and rows[0]["passed"] in (True, False)
    assert "not fully visible" in rows[1]["error"] and rows[1]["passed"] is False
    assert rows[2]["error"].startswith("build: ") and rows[2]["passed"] is None and rows[2]["final_norm_zhat"] is None


def test_outputs_replace_planted_symlinks_never_follow_them(tmp_path):
    out, victims = tmp_path / "out", tmp_path / "victims"
    out.mkdir()
    victims.mkdir()
    names = ("results.parquet", "sweep.json", "summary.png", "report.html")
    for name in names:
        (victims / name).write_text("precious")
        (out / name).symlink_to(victims / name)
    data = _spec(axes=[{"key": "estimator.kind", "values": ["true"]}], metrics=["final_norm_zhat"])
    sweep.run_sweep(_load(data), out, workers=1, log=lambda s: None)
    for name in names:
        assert (victims / name).read_text() == "precious", name
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]


def test_a_folder_another_sweep_holds_is_refused(tmp_path):
    """One sweep at a time per output folder, with the lock of a run directory (tfservo.runner.outputs.RunDir):
    a second is refused with a SweepError before it writes anything; once the folder is free it runs."""
    from tfservo.runner.outputs import RunDir

    sw = _load(_spec(axes=[{"key": "estimator.kind", "values": ["true"]}], metrics=["final_norm_zhat"]))
    with RunDir(tmp_path, files=()), pytest.raises(SweepError, match="another run is writing there"):
        sweep.run_sweep(sw, tmp_path, workers=1, plots=False, log=lambda s: None)
    assert not (tmp_path / "parts").exists() and not (tmp_path / "sweep.json").exists()
    assert sweep.run_sweep(sw, tmp_path, workers=1, plots=False, log=lambda s: None).complete


def test_passed_column_counts_not_evaluated_checks_as_not_failed():
    """A run whose only failing-looking check could not be evaluated is a passed row, as in `tfservo check`."""
    spec = _load(_spec(axes=[{"key": "estimator.kind", "values": ["true", "model_free", "model_based"]}]))
    runs = sweep.expand(spec)
    ok = {"name": "a", "status": "pass", "passed": True}
    ne = {"name": "b", "status": "not_evaluated", "passed": None, "reason": "the run ends before t"}
    bad = {"name": "c", "status": "fail", "passed": False}
    checks = [[ok, ne], [ok, bad], [ne]]
    rows = {
        r.run_id: execution._row(
            {"run_id": r.run_id, "index": r.index, "params": r.params, "seed": r.seed, "repetition": r.repetition},
            {"checks": c},
            None,
            0.0,
            False,
        )
        for r, c in zip(runs, checks, strict=True)
    }
    table, _ = sweep.build_table(spec, runs, rows)
    assert table.column("passed").to_pylist() == [True, False, True]


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install tfservo[ray])")
def test_ray_executor_gives_the_local_table(tmp_path):
    data = _spec(axes=[{"key": "estimator.kind", "values": ["true", "model_free"]}, _spec()["axes"][1]])
    sw = _load(data)
    local = sweep.run_sweep(sw, tmp_path / "local", workers=1, plots=False, log=lambda s: None)
    ray = sweep.run_sweep(sw, tmp_path / "ray", executor="ray", workers=2, plots=False, log=lambda s: None)
    assert ray.complete and _rows(ray.table) == _rows(local.table)
    import ray as ray_mod

    assert not ray_mod.is_initialized()  # the local Ray started for the sweep is shut down


# ------------------------------------------------------------------------------------------------ the figure
def test_condition_spans():
    """The x range where a metric's median (not its mean) is strictly below the threshold, merged, midpoints on
    the axis's scale."""
    from tfservo.apps.sweep.report import condition_spans

    x = np.array([0.5, 0.5, 1.0, 1.0, 1.0, 2.0, 4.0])
    v = np.array([1.2, 1.0, 0.1, 0.1, 5.0, 0.5, 1.0])  # medians 1.1, 0.1, 0.5, 1.0 (= the threshold: not below)
    assert condition_spans(x, v, 1.0) == [(0.75, 3.0)]
    lo, hi = condition_spans(x, v, 1.0, log=True)[0]
    assert lo == pytest.approx(math.sqrt(0.5)) and hi == pytest.approx(math.sqrt(8.0))
    assert condition_spans(x, v, 1.2) == [(0.25, 5.0)]
    assert condition_spans(x, v, 0.05) == []
    assert condition_spans(np.array([1.0, 1.0]), np.array([0.0, 0.0]), 1.0) is None  # one value: no grid


def test_summary_figure_draws_the_theory(tmp_path):
    """plot.bounds (the a-priori bound per group and epsilon), plot.holds (where eq. 18 holds) and plot.region_mark
    (the starts where condition (19) holds, ringed, and its fraction against ||g(0)||) draw the table's values."""
    from tfservo.apps.sweep.report import condition_spans, summary_figure

    data = _spec(
        set={"duration": 4, "recording.figure": False},
        axes=[
            {"key": "controller.epsilon", "values": [0.2, 0.3]},
            {"key": "estimator.kind", "values": ["true", "model_free"]},
            {
                "key": "robot.initial_error",
                "random": {"uniform": {"low": [-1.3, -0.5, -0.3], "high": [0.3, 0.5, 0.3]}},
                "n": 3,
            },
        ],  # fmt: skip
        metrics=[
            "max_norm_g_after.value",
            "theory.prop41_prior",
            "theory.prior.eq18_norm",
            "theory.prior.cond19_holds",
        ],  # fmt: skip
        plot={
            "bounds": {"max_norm_g_after.value": ["theory.prop41_prior"]},
            "holds": {"key": "theory.prior.eq18_norm", "below": 1.0, "label": "eq. (18) holds"},
            "region_mark": "theory.prior.cond19_holds",
            "region_mark_label": "(19) holds",
            "y": ["max_norm_g_after.value", "passed"],
        },
    )
    res = sweep.run_sweep(_load(data), tmp_path, workers=1, plots=False, log=lambda s: None)
    rows = res.table.to_pylist()
    fig = summary_figure(res)
    axes = fig.axes
    # the bound: one dashed line per group whose (19) holds somewhere, at the median of its runs per epsilon
    true = [r for r in rows if r["estimator.kind"] == "true" and r["error"] is None]
    assert any(
        r["theory.prior.cond19_holds"] for r in true
    )  # the true pose: gamma1 = 0, (19) holds from ||g(0)|| < ~1.9
    line = next(ln for ln in axes[0].get_lines() if ln.get_label() == "theory.prop41_prior (kind=true)")
    for e, y in zip(line.get_xdata(), line.get_ydata(), strict=True):
        vals = [r["theory.prop41_prior"] for r in true if r["controller.epsilon"] == e and r["theory.prop41_prior"]]
        assert y == pytest.approx(np.median(vals), abs=1e-12)
    # eq. (18): true estimates have ||I - dpsi/dg|| = 0, model-free ones ~0.05: it holds on the whole grid
    spans = condition_spans(np.array([r["controller.epsilon"] for r in rows]),
                            np.array([r["theory.prior.eq18_norm"] for r in rows]), 1.0)  # fmt: skip
    assert np.allclose(spans, [(0.15, 0.35)], rtol=0, atol=1e-12)
    shaded = [p for p in axes[0].patches if p.get_label() == "eq. (18) holds"]
    assert len(shaded) == 1 and shaded[0].get_x() == pytest.approx(0.15)
    # the region panels: each group's starts where (19) holds are ringed, exactly those
    for kind in ("true", "model_free"):
        ax = next(a for a in axes if a.get_title() == f"kind={kind}")
        ring = next(c for c in ax.collections if c.get_label().startswith("(19) holds"))
        want = [
            r["robot.initial_error"][:2] for r in rows if r["estimator.kind"] == kind and r["theory.prior.cond19_holds"]
        ]
        got = ring.get_offsets()
        assert sorted(map(tuple, np.asarray(got).tolist())) == sorted(map(tuple, want)), kind
    assert any(a.get_title() == "passed vs (19) holds" for a in axes)


@pytest.mark.parametrize("kind", ["true", "model_free"])
def test_cond19_radius_is_where_condition_19_holds(kind):
    """theory.cond19_radius: (19) holds from g(0) (theory.with_initial_error, as every run reports it) exactly when
    ||g(0)|| is below it, on both sides of it; for the model-free Fig. 4 it is far inside the converging starts."""
    from tfservo.runner import theory

    sw = sweep.load_sweep(SWEEPS / "convergence_region.yaml")
    r = sweep.cond19_radius(sw, {"estimator.kind": kind})
    assert r is not None
    sim = build(sweep.point_scenario(sw, {"estimator.kind": kind}, 0), log=lambda s: None)
    u = np.array([-0.6, 0.64, 0.48])  # a unit direction
    for f in (0.5, 0.98, 1.02, 1.5):
        holds = theory.with_initial_error(sim.prior, f * r * u)["prop41"]["cond19_holds"]
        assert holds == (f < 1), (f, r)
    if kind == "model_free":  # gamma1(delta) < 1 - bound_ideal / delta only on small balls: r ~ 0.09
        assert 0.02 < r < 0.2, r
    else:  # gamma1 = 0: every sampled ball qualifies; r = delta_max - 2 eps_f, a sampling limit
        eps_f = sim.theory["eps_f"]
        assert r == pytest.approx(sim.prior["estimator"]["gamma1_curve"]["delta"][-1] - 2 * eps_f, abs=1e-12)


# ------------------------------------------------------------------------------------------------------- CLI
def _cli(*args, env=None, cwd=None):  # the specs in tmp_path name the shipped scenarios: --allow-path them
    return subprocess.run(
        [sys.executable, "-m", "tfservo", "sweep", *map(str, args), "--allow-path", str(SCENARIOS)],
        capture_output=True, text=True, timeout=300, env=env, cwd=cwd,
    )  # fmt: skip


def test_cli_runs_an_example_in_its_ci_form(tmp_path):
    out = tmp_path / "eps"
    p = _cli(SWEEPS / "jacobian_scale.yaml", "--ci", "--out", out, "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert "3/3 runs in the table" in p.stdout
    t = pq.read_table(out / "results.parquet")
    assert t.column("estimator.jacobian_scale").to_pylist() == [0.5, 1.0, 2.0]
    assert (out / "summary.png").is_file() and (out / "report.html").is_file()
    again = _cli(SWEEPS / "jacobian_scale.yaml", "--ci", "--out", out, "--workers", "1")
    assert again.returncode == 0 and "0 run now, 3 resumed" in again.stdout


def test_cli_exit_codes(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(_spec(axes=[{"key": "camera.noise", "values": [0]}])))
    p = _cli(bad, "--out", tmp_path / "o")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "axes[0].key: camera.noise" in p.stderr
    assert "Traceback" not in p.stderr
    p = _cli(tmp_path / "missing.yaml")
    assert p.returncode == 2 and "cannot read" in p.stderr
    not_yaml = tmp_path / "list.yaml"
    not_yaml.write_text("- 1\n")
    assert _cli(not_yaml).returncode == 2
    # --executor ray without ray: a package 'ray' that cannot be imported stands in for a missing one
    fake = tmp_path / "noray" / "ray"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no ray here')\n")
    env = {"PYTHONPATH": f"{fake.parent}:{ROOT}", "PATH": "/usr/bin:/bin"}
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(_spec()))
    p = _cli(good, "--out", tmp_path / "r", "--executor", "ray", env=env)
    assert p.returncode == 2 and "pip install tfservo[ray]" in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_max_runs_then_resume_from_the_cli(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump(_spec(execution={"batch_size": 1})))
    p = _cli(spec, "--out", tmp_path / "o", "--workers", "1", "--max-runs", "2")
    assert p.returncode == 0 and "2/6 runs in the table" in p.stdout and "4 runs left" in p.stdout, p.stdout
    p = _cli(spec, "--out", tmp_path / "o", "--workers", "1", "--no-batch")
    assert p.returncode == 0 and "6/6 runs in the table (4 run now, 2 resumed)" in p.stdout
    assert math.isclose(len(pq.read_table(tmp_path / "o" / "results.parquet")), 6)
