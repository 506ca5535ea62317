"""The theory known before a run (tfservo.runner.theory, tfservo analyze): every number against an independent
computation or a run that shows it right, and each test fails for a plausible bug."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.integrate
from conftest import SCENARIOS, run

import tfservo
from tfservo.laws import kernels, se2, sensor
from tfservo.runner import bounds, scenario, theory

FIG5 = SCENARIOS / "fig5_pan_moving_target.yaml"
NON_NORMAL_K = "[[-0.5, 3.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, -0.5]]"
# a target that translates sideways (the unicycle's infeasible direction) and never turns: 30 s at 0.2 m/s
LATERAL = "[{until: 15, c_r: [0, 0, 0]}, {until: 45, c_r: [0, 0.2, 0]}]"
QUIET = ["recording.figure=false"]


def _build(path, over=(), ci=False):
    return tfservo.build(scenario.load(path, overrides=[*QUIET, *over], ci=ci), log=lambda s: None)


def _prior(sim, sampling=theory.BUILD_SAMPLING):
    return theory.prior_of(sim, sampling)


# ------------------------------------------------------------------------------------------- gain K
def test_gain_integral_against_closed_forms_and_quad():
    """int ||e^{Ks}|| ds: 1/k for -k I and for a normal K; for the non-normal K the norm of e^{Ks} =
    e^{-s/2} [[1, 3s], [0, 1]] (+ 1) is (3s + sqrt(9 s^2 + 4)) / 2 e^{-s/2}, integrated by scipy's quad."""
    for K, exact in ((-0.5 * np.eye(3), 2.0), (np.diag([-0.5, -1.0, -2.0]), 2.0), (-2.0 * np.eye(3), 0.5)):
        gi = theory.gain_integral(K)
        assert gi.rel_accuracy <= theory.INTEGRAL_RTOL
        assert exact <= gi.value <= exact * (1 + 2 * gi.rel_accuracy)
    K = np.array([[-0.5, 3.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, -0.5]])
    exact, _ = scipy.integrate.quad(lambda s: 0.5 * (3 * s + math.sqrt(9 * s * s + 4)) * math.exp(-0.5 * s), 0, np.inf)
    gi = theory.gain_integral(K)
    assert exact <= gi.value <= exact * (1 + 2 * gi.rel_accuracy) and gi.rel_accuracy <= 1e-6
    assert gi.value > 6 / theory.decay_rate(K)  # far from 1/k: min(-Re eig K) is no bound here
    assert theory.commutes_with_rotation(-0.5 * np.eye(3)) and not theory.commutes_with_rotation(K)
    assert theory.commutes_with_rotation(np.array([[-1.0, -0.3, 0.0], [0.3, -1.0, 0.0], [0.0, 0.0, -2.0]]))


def test_non_normal_K_bound_holds_on_a_run_and_the_old_one_does_not():
    """True pose, K non-normal, a target translating sideways: max ||g|| after the transient lies below
    bound_ideal = eps_f + ||c_r||max int ||e^Ks|| ds and far above eps_f + ||c_r||max / k."""
    sim = _build(
        FIG5, ["estimator.kind=true", f"controller.K={NON_NORMAL_K}", f"target.motion={LATERAL}", "duration=60"]
    )
    th = sim.theory
    assert th["prior"]["bound_method"] == "integral"
    assert th["bound_ideal"] == pytest.approx(th["eps_f"] + 0.2 * th["int_expK"], rel=1e-12)
    res = sim.run()
    assert res.error is None
    measured = res.metrics["max_norm_g_after"]["value"]  # t >= 20 s: the initial transient is 1e-3 of the bound
    assert th["prior"]["transient_at_settle"] < 1e-2 * th["bound_ideal"]
    assert th["eps_bar"] < 0.75 < 2.5 < measured <= th["bound_ideal"]
    assert res.metrics["theory"]["bound_ideal"] == th["bound_ideal"]  # metrics.json's theory block holds it


def test_turning_reference_needs_a_commuting_K():
    """The reference's rotation adds omega J p_z to w: harmless for K = -k I (the paper's Fig. 5: eps_f + cr/k),
    a feedback that the small-gain condition must cover for the non-normal K (here it cannot: no bound)."""
    paper = _build(FIG5).theory
    assert paper["bound_ideal"] == pytest.approx(paper["eps_f"] + 0.2 / 0.5, rel=1e-5)
    sim = _build(FIG5, ["estimator.kind=true", f"controller.K={NON_NORMAL_K}"])
    assert sim.theory["bound_ideal"] is None and sim.theory["prior"]["bound_method"] == "none"
    assert any("small" in w or "commute" in w for w in sim.theory["prior"]["warnings"])


# ----------------------------------------------------------------------------------- transverse function
@pytest.mark.parametrize(("eps", "eta"), [(0.3, 1.0), (0.1, 2.0), (0.5, 0.5)])
def test_eps_f_and_sigma_min_against_dense_sampling(eps, eta):
    """eps_f = max ||f|| and min sigma(C_bar) (eq. 9, 10) from 400001 alpha and finite differences of eq. (10)
    written out here; the analysis's values are the refined maxima: within 1e-9 above, 1e-6 below."""
    sim = _build(FIG5, [f"controller.epsilon={eps}", f"controller.eta={eta}", "estimator.kind=true"])
    tr = _prior(sim)["transverse"]
    a = np.linspace(-np.pi, np.pi, 400001)
    f = np.stack([eps * np.sin(a), eps**2 * eta / 4 * np.sin(2 * a), np.arctan(eps * eta * np.cos(a))], -1)
    eps_f = np.sqrt((f**2).sum(-1)).max()
    assert eps_f - 1e-9 <= tr["eps_f"] <= eps_f + 1e-6
    h = 1e-6
    fp = np.stack([eps * np.sin(a + h), eps**2 * eta / 4 * np.sin(2 * (a + h)), np.arctan(eps * eta * np.cos(a + h))])
    fm = np.stack([eps * np.sin(a - h), eps**2 * eta / 4 * np.sin(2 * (a - h)), np.arctan(eps * eta * np.cos(a - h))])
    df = (fp - fm).T / (2 * h)
    c, s = np.cos(f[:, 2]), np.sin(f[:, 2])
    A = np.stack([c * df[:, 0] + s * df[:, 1], -s * df[:, 0] + c * df[:, 1], df[:, 2]], -1)  # X(f)^-1 df/dalpha
    C_bar = np.zeros((len(a), 3, 3))
    C_bar[:, 0, 0] = C_bar[:, 2, 1] = 1.0
    C_bar[:, :, 2] = -A
    smin = np.linalg.svd(C_bar, compute_uv=False)[:, -1].min()
    assert smin - 1e-6 <= tr["sigma_min_C_bar"] <= smin + 1e-6


# ------------------------------------------------------------------------------------------- estimators
def test_gamma1_is_zero_for_the_true_estimator():
    p = _prior(_build(FIG5, ["estimator.kind=true"]))
    g1 = np.array(p["estimator"]["gamma1_curve"]["gamma1"], dtype=float)
    assert len(g1) > 50 and np.all(g1 <= 1e-12)
    assert p["prop41"]["cond19_holds"] and p["prop41"]["gamma1_prior"] <= 1e-12
    assert p["prop41"]["prop41_prior"] == pytest.approx(p["gain"]["bound_ideal"])


def test_gamma1_of_an_exact_model_based_estimator_is_zero_and_a_wrong_model_shows():
    base = ["estimator.kind=model_based", "camera.pan.mode=fixed", "target.motion=[]"]
    exact = _prior(_build(FIG5, base))
    g1 = np.array(exact["estimator"]["gamma1_curve"]["gamma1"], dtype=float)
    assert np.nanmax(g1) < 1e-7 and exact["estimator"]["eq18_norm"] < 1e-6 and exact["estimator"]["bias"] < 1e-9
    assert exact["prop41"]["cond19_holds"]
    # a 10 % error on the target's base: the estimate is biased at the reference, so (17) cannot hold near 0
    wrong = _prior(_build(FIG5, [*base, "estimator.model.a=0.275"]))
    assert wrong["estimator"]["bias"] > 1e-2 and any("biased" in w for w in wrong["warnings"])
    assert not wrong["prop41"]["cond19_holds"]


def test_gamma1_of_the_model_free_estimator_small_near_0_and_growing():
    """Fig. 3 (pan fixed: Section IV-B's psi = psi(g)): gamma1 -> ||I - J_hat^-1 J|| (eq. 18) as delta -> 0, grows
    ~3.5 delta and reaches 1 near delta = 0.27; with the pan tracking (Fig. 4's law at rest) it grows far slower."""
    sim = _build(SCENARIOS / "fig3_fixed_pan_fixed_target.yaml")
    p = _prior(sim, theory.DENSE_SAMPLING)
    e = p["estimator"]
    d, g1 = np.asarray(e["gamma1_curve"]["delta"]), np.asarray(e["gamma1_curve"]["gamma1"], dtype=float)
    cal = sim.calibration
    J, _ = sensor.jacobians(np.zeros(3), 0.0, sim.geometry)
    eq18 = np.linalg.norm(np.eye(3) - np.linalg.inv(cal.J_s_g) @ J, 2)  # pan fixed: d psi / d g (0) = J_hat^-1 J
    assert e["eq18_norm"] == pytest.approx(eq18, rel=1e-5)
    assert e["calibration_I_minus_Jhat_inv_J"] == pytest.approx(eq18)
    assert 0.9 * eq18 <= g1[0] <= eq18 + 0.01 < 0.1  # delta = 1e-3: the first-order term of eq. (18)
    assert np.all(np.diff(g1[np.isfinite(g1)]) >= 0)  # a sup over growing balls
    assert g1[np.searchsorted(d, 0.2)] > 0.5 and 0.22 < e["delta1"] < 0.32
    # the loop's own estimator (kernels.model_free) on random poses: the ratio stays under the sampled sup
    rng = np.random.default_rng(3)
    for _ in range(200):
        u = rng.normal(size=3)
        g = rng.uniform(0.01, 0.25) * u / np.linalg.norm(u)
        g_hat = sim.estimator.estimate(sensor.phi_s(g, 0.0, sim.geometry), 0.0)
        r = se2.norm(se2.compose(g, se2.inverse(g_hat))) / se2.norm(g)
        assert r <= theory.gamma1_at(e["gamma1_curve"], float(se2.norm(g))) + e["gamma1_sampling_gap"] + 1e-3
    track = _prior(_build(SCENARIOS / "fig4_pan_fixed_target.yaml"))["estimator"]
    assert track["delta1"] > 0.8 and track["eq18_norm"] < eq18


# --------------------------------------------------------------------------------------- discretisation
def test_discretisation_flags_eps_005_at_30_hz_not_at_300_hz():
    """eps = 0.05 with the true pose on the Fig. 5 motion: at 30 Hz the law may turn alpha by ~6 rad per step
    (the run ends far outside its bound 0.45), at 300 Hz by 0.6 (it stays within); the paper's setting is fine."""
    base = ["estimator.kind=true", "controller.epsilon=0.05"]
    slow = _build(FIG5, base)
    pr = slow.theory["prior"]
    assert pr["discretisation_ok"] is False and pr["max_alpha_step"] > 4 * theory.ALPHA_STEP_LIMIT
    assert any(w.startswith("discretisation") for w in pr["warnings"])
    assert slow.run().metrics["max_norm_g_after"]["value"] > 2 * slow.theory["bound_ideal"]  # the warning is real
    fast = _build(FIG5, [*base, "controller.rate_hz=300", "camera.rate_hz=300"]).theory["prior"]
    assert fast["discretisation_ok"] is True and not any(w.startswith("discretisation") for w in fast["warnings"])
    assert fast["max_alpha_step"] == pytest.approx(pr["max_alpha_step"] / 10, rel=1e-9)
    assert _build(FIG5).theory["prior"]["discretisation_ok"] is True  # eps = 0.3 at 30 Hz (the paper's)


# ------------------------------------------------------------------------------------ Proposition IV.1
def test_condition_19_and_prop41_prior():
    """The shipped model-free scenarios start too far (||g(0)|| + 2 eps_f = 1.8 where gamma1 > 1): (19) fails and
    no a-priori bound exists; the near-reference scenario satisfies it and its run stays within prop41_prior."""
    fig4 = _build(SCENARIOS / "fig4_pan_fixed_target.yaml").theory
    assert fig4["prop41_prior"] is None and fig4["prior"]["cond19_holds"] is False
    near = _build(SCENARIOS / "prop41_model_free_near_reference.yaml")
    th = near.theory
    g0 = float(se2.norm(near.scenario.robot.initial_error))
    assert th["prior"]["cond19_holds"] and g0 < th["delta1_prior"] - 2 * th["eps_f"]
    assert th["prop41_prior"] == pytest.approx(th["bound_ideal"] / (1 - th["gamma1_prior"]))
    assert th["prop41_prior"] < th["delta1_prior"]
    res = near.run()
    assert res.passed and res.metrics["max_norm_g_after"]["value"] <= th["prop41_prior"]
    assert {c["bound_expr"] for c in res.checks} >= {"prop41_prior"}


def test_dropping_the_pan_term_of_eq15_fails_fig4(monkeypatch):
    """The planted bug of issue 9: eq. (15) without - J_xi (xi - xi*) in the loop's kernel. Fig. 4 (pan tracking)
    must fail its check (its reviewed reference bound), as it did not with the observed-gamma1 bound."""

    original = kernels.model_free

    def no_pan_term(o, J_inv, s_star, J_xi, xi_star, s, xi):
        return original(o, J_inv, s_star, (0.0, 0.0, 0.0), xi_star, s, xi)

    monkeypatch.setattr(kernels, "model_free", no_pan_term)
    res = run(scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=QUIET))
    failed = {c["name"] for c in res.checks if not c["passed"]}
    assert "max_norm_g_after(t>=30)" in failed


# ----------------------------------------------------------------------------------------- expressions
def test_bound_names_and_the_renamed_gamma1():
    for name in ("bound_ideal", "prop41_prior", "gamma1_prior", "int_expK", "gamma1_observed"):
        bounds.parse(f"{name} + 0")
    with pytest.raises(ValueError, match="gamma1_observed"):
        bounds.parse("eps_f / (1 - gamma1)")
    # a quantity the theory does not give (None) fails a check instead of passing
    from tfservo.runner import metrics

    m = {"theory": {"prop41_prior": None}, "final_norm_g": 0.1}
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "prop41_prior"}), m)
    assert not c["passed"]


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.stem)
def test_no_shipped_scenario_relies_on_the_observed_gamma1_alone(path):
    for ci in (False, True):
        exp = scenario.load(path, ci=ci).expect
        les = [str(getattr(exp, n).le) for n in type(exp).model_fields if hasattr(getattr(exp, n), "le")]
        assert les and not any("gamma1_observed" in b for b in les)


# ------------------------------------------------------------------------------------------ analyze, CLI
def test_analyze_puts_measured_beside_predicted(tmp_path):
    scn = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["duration=40"])
    res = run(scn)
    tfservo.save_result(res, tmp_path / "run", figure=False)
    a = tfservo.analyze(scn, run_dir=tmp_path / "run", sampling=theory.BUILD_SAMPLING)
    m = a["measured"]
    assert m["max_norm_g_after"] == pytest.approx(res.metrics["max_norm_g_after"]["value"])
    assert m["est_error_max"] == pytest.approx(res.metrics["est_error_max"], rel=1e-6)
    assert m["gamma1_observed_after"] == pytest.approx(res.metrics["gamma1_observed"], rel=1e-6)
    # observed gamma1 over the run's ||g|| range stays below the predicted gamma1(delta) at its top
    assert m["gamma1_consistent"] and m["gamma1_observed_whole_run"] <= m["gamma1_predicted_at_run_range_whole_run"]
    assert m["gamma1_pointwise"]["fraction_above_curve"] == 0.0  # each sample under gamma1 at its own ||g||
    assert m["predicted_max_norm_g_after"] is None and a["predicted"]["why_none"]  # (19) fails for Fig. 4
    assert m["within_bound_ideal"] is True and m["max_alpha_step_after"] <= a["discretisation"]["max_alpha_step"]


def tfservo_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "tfservo", *map(str, args)], capture_output=True, text=True, timeout=300
    )


def test_cli_analyze_writes_json_and_png_and_bad_input_exits_2(tmp_path):
    path = SCENARIOS / "ideal_true_fixed_target.yaml"
    run_dir = tmp_path / "run"
    tfservo.save_result(run(scenario.load(path, overrides=["duration=40"])), run_dir, figure=False)
    (tmp_path / "a").mkdir()
    for name in ("analysis.json", "analysis.png"):  # planted links are replaced, never written through
        (tmp_path / f"victim_{name}").write_text("precious")
        (tmp_path / "a" / name).symlink_to(tmp_path / f"victim_{name}")
    p = tfservo_cli("analyze", path, "--out", tmp_path / "a", "--run", run_dir, "--set", "duration=40")
    assert p.returncode == 0, p.stderr
    for name in ("analysis.json", "analysis.png"):
        assert (tmp_path / f"victim_{name}").read_text() == "precious" and not (tmp_path / "a" / name).is_symlink()
    a = json.loads((tmp_path / "a" / "analysis.json").read_text())
    assert a["gain"]["bound_method"] == "integral" and a["prop41"]["cond19_holds"] is True
    assert a["measured"]["max_norm_g_after"] <= a["measured"]["predicted_max_norm_g_after"] + 1e-4
    assert a["predicted"]["bound_name"] == "prop41_prior"
    assert (tmp_path / "a" / "analysis.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "bound_ideal" in p.stdout
    bad = [
        ("analyze", tmp_path / "missing.yaml", "--out", tmp_path / "b"),
        ("analyze", path, "--out", tmp_path / "b", "--set", "controller.epsilon=-1"),
        ("analyze", path, "--out", tmp_path / "b", "--run", tmp_path / "nowhere"),
        ("analyze", path, "--out", tmp_path / "b", "--run", tmp_path),  # a directory without a run's files
    ]
    for args in bad:
        q = tfservo_cli(*args)
        assert q.returncode == 2, (args, q.stdout, q.stderr)
        assert "Traceback" not in q.stderr and q.stderr.startswith("tfservo: error:")
    assert not (tmp_path / "b").exists()
