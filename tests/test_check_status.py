"""Check status: pass | fail | not_evaluated (a check the run cannot evaluate is not a failure unless --strict)."""

import json

import numpy as np
import pytest
from conftest import SCENARIOS

import tfservo
from tfservo.apps import cli
from tfservo.apps.suite import run_suite
from tfservo.parts.motion import SegmentsMotion
from tfservo.runner import metrics, scenario
from tfservo.runner.metrics import FAIL, NOT_EVALUATED, PASS
from tfservo.runner.trajectory import COLUMNS

FIG3 = SCENARIOS / "fig3_fixed_pan_fixed_target.yaml"
# fig3 checks max ||g|| from t = 30 s and at_rest: a 3 s run can evaluate neither; its final_norm_zhat bound (1e-3)
# is dropped so that nothing else decides the exit code.
SHORT = ["duration=3", "expect.final_norm_zhat=null"]


def _metrics(duration: float, t_settle: float, g: float = 0.2) -> dict:
    """Metrics of a synthetic run of ``duration`` [s] at constant ||g|| = ``g`` (dt = 0.1 s)."""
    n = int(round(duration / 0.1)) + 1
    tr = {c: np.zeros(n) for c in COLUMNS}
    tr["t"] = np.arange(n) * 0.1
    tr["g_x"] = tr["ghat_x"] = tr["norm_g"] = np.full(n, g)
    motion = SegmentsMotion.from_untils([(5, (0.2, 0, 0))])
    m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=motion, duration=duration, t_settle=t_settle)
    m["sim_s"] = float(tr["t"][-1])
    return m


def _by_name(checks):
    return {c["name"]: c for c in checks}


def test_a_run_shorter_than_the_checks_start_is_not_evaluated_not_failed():
    exp = scenario.Expect(
        max_norm_g_after={"t": 20, "le": 0.45},
        segments_max_norm_g={"le": 0.45},
        at_rest=True,
        rest_excursion={"le": 0.02},
        final_norm_g={"le": 0.25},
    )
    c = _by_name(metrics.run_checks(exp, _metrics(duration=3, t_settle=20)))
    for name in ("max_norm_g_after(t>=20)", "segments_max_norm_g", "at_rest", "rest_excursion"):
        assert c[name]["status"] == NOT_EVALUATED, name
        assert c[name]["passed"] is None, name  # kept for older readers: null, neither pass nor fail
    assert "ends at 3 s, before t = 20 s" in c["max_norm_g_after(t>=20)"]["reason"]
    assert "last 5 s" in c["at_rest"]["reason"]
    assert c["final_norm_g"]["status"] == PASS and c["final_norm_g"]["passed"] is True  # 0.2 <= 0.25
    # the same checks on a run long enough are evaluated, and a violated one fails
    c = _by_name(metrics.run_checks(exp, _metrics(duration=30, t_settle=20, g=0.5)))
    assert c["max_norm_g_after(t>=20)"]["status"] == FAIL and c["max_norm_g_after(t>=20)"]["passed"] is False
    assert c["segment[5,30].max_norm_g"]["status"] == FAIL
    assert c["at_rest"]["status"] == PASS and c["rest_excursion"]["status"] == PASS
    assert "segments_max_norm_g" not in c


def test_a_bound_needing_a_quantity_the_run_did_not_measure_is_not_evaluated_an_unknown_prior_fails():
    m = _metrics(duration=30, t_settle=0)
    m["theory"] |= {"gamma1_observed": None, "prop41_prior": None}
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f / (1 - gamma1_observed)"}), m)
    assert c["status"] == NOT_EVALUATED and "gamma1_observed" in c["reason"]
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "prop41_prior"}), m)
    assert c["status"] == FAIL and "prop41_prior" in c["reason"]  # the theory gives no bound: the scenario is wrong
    m["theory"]["gamma1_observed"] = 1.2  # a negative bound fails, it does not pass vacuously
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f / (1 - gamma1_observed)"}), m)
    assert c["status"] == FAIL


def test_checks_ok_counts_and_old_files():
    checks = [{"status": PASS}, {"status": NOT_EVALUATED, "passed": None}, {"passed": True}]
    assert metrics.checks_ok(checks) and not metrics.checks_ok(checks, strict=True)
    assert metrics.count_statuses(checks) == {PASS: 2, FAIL: 0, NOT_EVALUATED: 1}
    assert metrics.check_status({"passed": False}) == FAIL  # a metrics.json from before `status`
    assert not metrics.checks_ok([{"status": PASS}, {"passed": False}])


def test_unevaluable_checks_are_known_before_the_run():
    scn = scenario.load(FIG3)
    assert metrics.unevaluable_checks(scn.expect, scn.duration) == []
    lines = metrics.unevaluable_checks(scn.expect, 3.0)
    assert len(lines) == 2 and "t = 30 s" in lines[0] and lines[1].startswith("at_rest")
    assert len(metrics.unevaluable_checks(scn.expect, 10.0)) == 1  # at_rest needs 5 s only


@pytest.fixture(scope="module")
def short_result():
    scn = tfservo.load_scenario(FIG3, overrides=SHORT)
    return tfservo.build(scn, log=lambda s: None).run()


def test_result_passed_with_unevaluated_checks(short_result):
    statuses = [c["status"] for c in short_result.checks]
    assert statuses == [NOT_EVALUATED, NOT_EVALUATED]
    assert short_result.passed  # not evaluated is not a failure


def test_cli_run_prints_ne_warns_and_strict_fails(tmp_path, capsys):
    args = ["run", str(FIG3), "--no-record", "--out", str(tmp_path / "r")] + [a for s in SHORT for a in ("--set", s)]
    assert cli.main([*args, "--check"]) == cli.EXIT_OK
    out, err = capsys.readouterr()
    assert "[N/E]  max_norm_g_after(t>=30): not evaluated, the run ends at 3 s, before t = 30 s" in out
    assert "None" not in out.split("expectations:")[1] and "nan" not in out
    assert "0 passed, 0 failed, 2 not evaluated" in out
    assert "warning: check not evaluable, max_norm_g_after: the run lasts 3 s" in err
    saved = json.loads((tmp_path / "r" / "metrics.json").read_text())["checks"]
    assert [(c["status"], c["passed"]) for c in saved] == [(NOT_EVALUATED, None)] * 2
    assert cli.main([*args, "--strict"]) == cli.EXIT_CHECK


def test_suite_counts_not_evaluated_and_strict_fails():
    lines: list[str] = []
    assert run_suite([FIG3], overrides=SHORT, log=lines.append) == 0
    assert any("NOT EVALUATED max_norm_g_after(t>=30)" in s for s in lines)
    assert lines[-1].startswith("1 passed, 0 failed, 1 with checks not evaluated")
    lines.clear()
    assert run_suite([FIG3], overrides=SHORT, strict=True, log=lines.append) == 1
    assert lines[-1].startswith("0 passed, 1 failed, 1 with checks not evaluated (failed: --strict)")
