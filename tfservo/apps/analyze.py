"""``tfservo analyze``: a scenario's theory known before its run (:mod:`tfservo.runner.theory`), and a run beside it.

::

    a = tfservo.analyze(tfservo.load_scenario("scenarios/fig4_pan_fixed_target.yaml"), run_dir="runs/fig4")
    a["gain"]["bound_ideal"], a["estimator"]["delta1"], a["prop41"]["cond19_holds"], a["measured"]

:func:`analyze` builds the scenario (so the model-free estimator calibrates exactly as in a run), computes
:func:`tfservo.runner.theory.prior` with :data:`tfservo.runner.theory.DENSE_SAMPLING` and, given a run directory
(metrics.json,
trajectory.csv), the measured values next to the predicted ones. :func:`write` saves ``analysis.json`` and
``analysis.png``. Units: SE(2) norms in m and rad mixed (docs/design.rst), rates in rad per control step, times in s.
"""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tfservo.apps import style
from tfservo.laws import se2
from tfservo.runner import outputs, theory
from tfservo.runner.build import build
from tfservo.runner.metrics import GAMMA1_FLOOR_FRAC, checks_ok
from tfservo.runner.outputs import atomic_path, write_text_atomic
from tfservo.runner.runfiles import check_metrics, load_json
from tfservo.runner.scenario import Scenario
from tfservo.runner.trajectory import Trajectory

#: alpha values [rad] of the dense cross-check of eps_f and sigma_min(C_bar) reported beside the refined values.
ALPHA_CHECK_SAMPLES = 20001


class RunDirError(ValueError):
    """A ``--run`` directory without a readable metrics.json and trajectory.csv."""


def analyze(
    scenario: Scenario,
    *,
    run_dir: Path | str | None = None,
    sampling: theory.Sampling = theory.DENSE_SAMPLING,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, Any]:
    """The a-priori analysis of ``scenario`` (:func:`tfservo.runner.theory.prior`), with ``predicted`` (what an
    ``expect:`` check may use) and, given ``run_dir``, ``measured`` (the run's values beside the predicted ones).

    Raises :class:`tfservo.BuildError` when the scenario cannot be built, :class:`RunDirError` for a bad run dir.
    """
    if run_dir is not None:
        _read_run(Path(run_dir))  # a bad run directory fails before the (slow) analysis
    sim = build(scenario, log=log)
    try:
        a = theory.prior_of(sim, sampling)
    finally:
        sim.world.close()
    tf = getattr(sim.controller, "tf", None)
    if tf is not None:  # cross-check of the refined maxima on a dense alpha grid
        al = np.linspace(-math.pi, math.pi, ALPHA_CHECK_SAMPLES)
        a["transverse"]["eps_f_grid"] = float(se2.norm(tf.f(al)).max())
        a["transverse"]["sigma_min_grid"] = float(np.linalg.svd(tf.C_bar(al), compute_uv=False)[:, -1].min())
        a["transverse"]["grid_samples"] = ALPHA_CHECK_SAMPLES
    a["predicted"] = _predicted(a)
    if run_dir is not None:
        a["measured"] = measured(Path(run_dir), a)
    return a


def _predicted(a: dict[str, Any]) -> dict[str, Any]:
    """The bound on max ||g|| after the settle time the theory gives before the run, and its name."""
    g, p41 = a["gain"], a["prop41"]
    if p41.get("prop41_prior") is not None:
        name, value = "prop41_prior", p41["prop41_prior"]
    elif p41.get("cond19_holds") is False and a["estimator"].get("kind") not in (None, "true"):
        name, value = None, None
    else:
        name, value = "bound_ideal", g.get("bound_ideal")
    return {
        "t_settle": g.get("t_settle"),
        "max_norm_g_after": value,
        "bound_name": name,
        "transient_at_settle": g.get("transient_at_settle"),
        "why_none": None if value is not None else p41.get("why_not", "no ideal-case bound"),
    }


#: Largest metrics.json ``--run`` reads [bytes].
MAX_METRICS_BYTES = 16 << 20


def _read_run(run_dir: Path) -> tuple[dict[str, Any], Trajectory]:
    """metrics.json and trajectory.csv of ``run_dir``, read as untrusted input (regular files, size-capped, strict
    JSON, the keys read of their types: :mod:`tfservo.runner.runfiles`); :class:`RunDirError` (one line naming the
    file and the field or line, never the content) for anything else."""
    mp, tp = run_dir / "metrics.json", run_dir / "trajectory.csv"
    for p in (mp, tp):
        if not (p.exists() or p.is_symlink()):
            raise RunDirError(f"{run_dir}: no {p.name} (not a run directory)")
    try:
        m = check_metrics(load_json(mp, max_bytes=MAX_METRICS_BYTES), mp)
    except (OSError, ValueError) as e:  # FileError names the file and the field
        raise RunDirError(str(e) if isinstance(e, ValueError) else f"{mp}: cannot be read ({e.strerror})") from None
    try:
        tr = Trajectory.read_csv(tp)
    except OSError as e:
        raise RunDirError(f"{tp}: cannot be read ({e.strerror or type(e).__name__})") from None
    except ValueError as e:  # read_csv's errors name the file and the line or column
        raise RunDirError(str(e)) from None
    if len(tr) < 2:
        raise RunDirError(f"{tp}: fewer than 2 rows (the run did not get going)")
    return m, tr


def measured(run_dir: Path, a: dict[str, Any]) -> dict[str, Any]:
    """A run's measured values beside the predicted ones of analysis ``a``: max ||g|| after the settle time vs the
    bounds, the observed gamma1 vs gamma1(delta) at the run's ||g|| range, the estimation error, the rotations
    per step. Keys starting with ``_`` carry plot data (left out of analysis.json)."""
    m, tr = _read_run(run_dir)
    t = tr.t
    g, g_hat = tr.g, tr.g_hat
    ng = se2.norm(g)
    est = se2.norm(se2.compose(g, se2.inverse(g_hat)))
    eps_f = a["transverse"]["eps_f"]
    t_settle = a["gain"].get("t_settle", 0.5 * float(t[-1]))
    after = t >= t_settle - 1e-9
    floor = GAMMA1_FLOOR_FRAC * eps_f
    ratio = np.where(ng >= floor, est / np.maximum(ng, 1e-300), np.nan)
    curve = a["estimator"].get("gamma1_curve")

    def g1_obs(sel: np.ndarray) -> tuple[float | None, float | None, float | None]:
        ok = sel & np.isfinite(ratio)
        if not np.any(ok):
            return None, None, None
        return float(np.max(ratio[ok])), float(np.min(ng[ok])), float(np.max(ng[ok]))

    # pointwise: each sample's ratio against gamma1 at its own ||g|| (the sup over B(||g||))
    pointwise = None
    if curve:
        d = np.asarray(curve["delta"])
        g1c = np.array([np.nan if v is None else v for v in curve["gamma1"]])
        ok = np.isfinite(ratio) & (ng <= d[-1])
        idx = np.minimum(np.searchsorted(d, ng[ok] - 1e-12), len(d) - 1)
        pred_pt = g1c[idx]
        excess = ratio[ok] - pred_pt
        fin = np.isfinite(excess)
        if np.any(fin):
            tol = a["estimator"].get("gamma1_sampling_gap") or 0.0
            pointwise = {
                "samples": int(fin.sum()),
                "fraction_above_curve": float(np.mean(excess[fin] > tol + 1e-9)),
                "max_excess": float(np.max(excess[fin])),
                "max_excess_at_norm_g": float(ng[ok][fin][int(np.argmax(excess[fin]))]),
            }
    obs_after, lo_after, hi_after = g1_obs(after)
    obs_all, lo_all, hi_all = g1_obs(np.ones_like(after))
    pred_after = theory.gamma1_at(curve, hi_after) if curve and hi_after is not None else None
    pred_all = theory.gamma1_at(curve, hi_all) if curve and hi_all is not None else None
    max_after = float(ng[after].max()) if np.any(after) else None
    pred = a["predicted"]["max_norm_g_after"]
    gap = a["estimator"].get("gamma1_sampling_gap") or 0.0
    dt = float(np.median(np.diff(t)))
    dalpha = np.abs(se2.wrap_angle(np.diff(tr["alpha"])))
    yaw = np.abs(tr["v2"]) * dt
    disc = a.get("discretisation") or {}
    out: dict[str, Any] = {
        "run_dir": str(run_dir),
        "scenario": m.get("scenario"),
        "t_settle": t_settle,
        "max_norm_g_after": max_after,
        "predicted_max_norm_g_after": pred,
        "predicted_bound_name": a["predicted"]["bound_name"],
        "within_predicted": None if pred is None or max_after is None else bool(max_after <= pred),
        "bound_ideal": a["gain"].get("bound_ideal"),
        "eps_bar_paper": a["gain"].get("eps_bar_paper"),
        "within_bound_ideal": None
        if a["gain"].get("bound_ideal") is None or max_after is None
        else bool(max_after <= a["gain"]["bound_ideal"]),
        "within_eps_bar_paper": None if max_after is None else bool(max_after <= a["gain"]["eps_bar_paper"]),
        "gamma1_observed_after": obs_after,
        "norm_g_range_after": [lo_after, hi_after],
        "gamma1_predicted_at_run_range_after": pred_after,
        "gamma1_observed_whole_run": obs_all,
        "norm_g_range_whole_run": [lo_all, hi_all],
        "gamma1_predicted_at_run_range_whole_run": pred_all,
        "gamma1_consistent": None if obs_all is None or pred_all is None else bool(obs_all <= pred_all + gap + 1e-9),
        # each sample against gamma1(||g||): the pan's lag (track mode) or a moving target can put a sample above
        # the curve, which assumes xi on its law at rest
        "gamma1_pointwise": pointwise,
        "est_error_max": float(est.max()),
        "est_error_predicted_max": None if pred_all is None or hi_all is None else pred_all * hi_all,
        "max_alpha_step": float(dalpha.max()) if len(dalpha) else None,
        "max_alpha_step_after": float(dalpha[after[1:]].max()) if np.any(after[1:]) else None,
        "max_yaw_step": float(yaw.max()),
        "max_yaw_step_after": float(yaw[after].max()) if np.any(after) else None,
        "predicted_max_alpha_step": disc.get("max_alpha_step"),
        "predicted_max_yaw_step": disc.get("max_yaw_step"),
        "checks_passed": checks_ok(m["checks"]) if m.get("checks") else None,  # not evaluated: not failed
    }
    if m.get("scenario") not in (None, a["scenario"]):
        a["warnings"].append(f"--run {run_dir} is a run of {m.get('scenario')!r}, not of {a['scenario']!r}")
    keep = np.isfinite(ratio)
    idx = np.nonzero(keep)[0]
    if len(idx) > 4000:
        idx = idx[:: int(math.ceil(len(idx) / 4000))]
    out["_scatter"] = (ng[idx], ratio[idx], after[idx])
    return out


# ------------------------------------------------------------------------------------------------ files
def to_json(a: dict[str, Any]) -> str:
    """analysis.json's text: plot-only keys (``_...``) left out, non-finite numbers as null."""
    return json.dumps(theory._clean(a), indent=2, allow_nan=False) + "\n"


def write(a: dict[str, Any], out_dir: Path | str) -> tuple[Path, Path]:
    """Write ``analysis.json`` and ``analysis.png`` into ``out_dir`` (created); their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jp, pp = out / "analysis.json", out / "analysis.png"
    outputs.remove_temporaries(out, (jp.name, pp.name), older_than_s=outputs.STALE_S)  # a killed analyze's
    write_text_atomic(jp, to_json(a))  # a temporary file and a rename: never half-written, never via a symlink
    plot(a, pp)
    return jp, pp


def _num(v: Any, fmt: str = ".3g") -> str:
    return "n/a" if v is None else (str(v) if isinstance(v, bool) else format(v, fmt))


def plot(a: dict[str, Any], png: Path | str, dpi: int = 110) -> Path:
    """analysis.png: gamma1(delta) with the line 1 and delta1 (and a run's observed ratios), the bounds on
    max ||g|| against the measured value, and a table of the other predicted / measured numbers."""
    from matplotlib.figure import Figure  # here: importing tfservo stays free of matplotlib

    png = Path(png)
    fig = Figure(figsize=(16, 6.2))
    gs = fig.add_gridspec(1, 3, width_ratios=[1.25, 1.0, 1.05], wspace=0.32, left=0.05, right=0.99, top=0.86)
    ax1, ax2, ax3 = fig.add_subplot(gs[0]), fig.add_subplot(gs[1]), fig.add_subplot(gs[2])
    est, p41, gain, meas = a["estimator"], a["prop41"], a["gain"], a.get("measured")
    fig.suptitle(
        f"tfservo analyze: {a['scenario']}  (estimator {est.get('kind')}, pan {est.get('pan_law')})", fontsize=12
    )
    # --- gamma1(delta)
    curve = est.get("gamma1_curve")
    xmax = 1.0
    if curve:
        d = np.asarray(curve["delta"])
        g1 = np.array([np.nan if v is None else v for v in curve["gamma1"]])
        d1 = est.get("delta1")
        run_hi = ((meas or {}).get("norm_g_range_whole_run") or [0.0, 0.0])[1] or 0.0
        xmax = float(min(d[-1], max(1.6 * (d1 or 0.0), 0.6, 1.2 * run_hi)))
        ax1.plot(d, g1, color="#1f77b4", lw=2, label="γ1(δ), pan law at rest")
        fixed = est.get("gamma1_curve_xi_star")
        if fixed:
            ax1.plot(
                fixed["delta"],
                [np.nan if v is None else v for v in fixed["gamma1"]],
                color="#1f77b4",
                lw=1.2,
                ls="--",
                label="γ1(δ), pan held at ξ* (Sec. IV-B)",
            )
        if meas and "_scatter" in meas:
            ngs, rs, aft = meas["_scatter"]
            ax1.scatter(ngs[~aft], rs[~aft], s=3, color="#bbbbbb", label="run: ‖g̃‖/‖g‖ before t_settle", zorder=1)
            ax1.scatter(ngs[aft], rs[aft], s=3, color="#ff7f0e", label="run: ‖g̃‖/‖g‖ after t_settle", zorder=2)
        if d1 is not None:
            ax1.axvline(d1, color="#d62728", ls=":", lw=1.5, label=f"δ1 = {d1:.3g} (largest δ with γ1 < 1)")
        if p41.get("gamma1_prior") is not None:
            ax1.plot(
                [p41["delta1"]], [p41["gamma1_prior"]], "o", color="#2ca02c",
                label=f"γ1_prior = {p41['gamma1_prior']:.3g} on B({p41['delta1']:.3g}), cond. (19)",
            )  # fmt: skip
        need = p41.get("g0_norm", 0.0) + 2 * a["transverse"]["eps_f"]
        if need < xmax:
            ax1.axvline(need, color="#7f7f7f", ls="-.", lw=1, label=f"‖g(0)‖ + 2ε_f = {need:.3g} (cond. 19)")
        ax1.set_xlim(0, xmax)
        top = np.nanmax(np.where(d <= xmax, g1, np.nan)) if np.any(np.isfinite(g1)) else 1.0
        ax1.set_ylim(0, min(3.0, max(1.3, 1.1 * float(top))))
    else:
        ax1.text(0.5, 0.5, "no γ1: estimator of unknown structure", ha="center", transform=ax1.transAxes)
    ax1.axhline(1.0, color="k", lw=1, label="γ1 = 1 (Assumption IV.1 needs < 1)")
    ax1.set_xlabel("δ, radius of the ball B(δ) [SE(2) norm: m and rad]")
    ax1.set_ylabel("γ1(δ) = sup over B(δ) of ‖g̃‖ / ‖g‖  [-]")
    ax1.set_title("Assumption IV.1 (eq. 17): estimation error ratio", fontsize=10)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7, loc="upper left")
    # --- bounds on max ||g|| after the settle time
    t_s = gain.get("t_settle")
    rows = [
        ("ε_f (Prop. III.1)", a["transverse"]["eps_f"], "#9467bd"),
        ("paper ε_f + ‖c_r‖max/k", gain.get("eps_bar_paper"), "#8c564b"),
        ("bound_ideal  ε_f + ‖c_r‖max ∫‖e^{Ks}‖ds", gain.get("bound_integral"), "#1f77b4"),
        ("Lyapunov bound (K'P + PK = -I)", gain.get("bound_lyapunov"), "#17becf"),
        ("prop41_prior  bound_ideal / (1 - γ1_prior)", p41.get("prop41_prior"), "#2ca02c"),
    ]
    if meas:
        rows.append((f"measured max ‖g‖, t ≥ {_num(t_s, 'g')} s", meas.get("max_norm_g_after"), "#ff7f0e"))
    vals = sorted(v for _, v, _ in rows if v is not None)
    vmax = max(vals) if vals else 1.0
    if len(vals) > 1 and vals[-1] > 4 * vals[-2]:  # one bound far above the rest (a Lyapunov bound): off scale
        vmax = 1.5 * vals[-2]
    for i, (_, v, color) in enumerate(rows):
        y = len(rows) - 1 - i
        if v is None:
            ax2.text(0.01 * vmax, y, "n/a (hypotheses fail)", va="center", fontsize=8, color="#555555")
        elif v > 1.2 * vmax:
            ax2.barh(y, 1.2 * vmax, color=color, alpha=0.85, hatch="//")
            ax2.text(1.21 * vmax, y, f"{v:.3g} →", va="center", fontsize=8)
        else:
            ax2.barh(y, v, color=color, alpha=0.85)
            ax2.text(v + 0.01 * vmax, y, f"{v:.3g}", va="center", fontsize=8)
    ax2.set_yticks(range(len(rows)), [r[0] for r in reversed(rows)], fontsize=8)
    ax2.set_xlim(0, 1.32 * vmax)
    ax2.set_xlabel("max ‖g‖ after the settle time [SE(2) norm: m and rad]")
    ax2.set_title(f"Ultimate bound: predicted vs measured (bound_method: {gain.get('bound_method')})", fontsize=10)
    ax2.grid(axis="x", alpha=0.3)
    # --- table
    ax3.axis("off")
    disc = a.get("discretisation") or {}
    lines = [
        ("K: k = min(-Re eig) [1/s]", _num(gain.get("k")), ""),
        ("∫‖e^{Ks}‖ds [s] (1/k)", f"{_num(gain.get('int_expK'), '.4g')} ({_num(gain.get('one_over_k'), '.4g')})", ""),
        ("σ_min(C̄) [-]", _num(a["transverse"].get("sigma_min_C_bar")), ""),
        ("‖c_r‖max, max|ω_r| ", f"{_num(gain.get('cr_max'))}, {_num(gain.get('omega_max'))}", ""),
        ("bias ‖ψ(0)‖", _num(est.get("bias")), ""),
        ("eq. 18: ‖I - ∂ψ/∂g(0)‖", _num(est.get("eq18_norm")), ""),
        ("calibration ‖I - Ĵ⁻¹J‖", _num(est.get("calibration_I_minus_Jhat_inv_J")), ""),
        ("δ1 (γ1 < 1 on B(δ1))", _num(est.get("delta1")), ""),
        ("condition (19) with g(0)", _num(p41.get("cond19_holds")), ""),
        ("γ2 (eq. 20)", _num((est.get("gamma2") or {}).get("gamma2")), ""),
        (
            "γ1 observed / γ1(max ‖g‖)",
            _num((meas or {}).get("gamma1_observed_whole_run")),
            _num((meas or {}).get("gamma1_predicted_at_run_range_whole_run")),
        ),
        (
            "samples above γ1(‖g‖) [%]",
            _num(100 * (meas or {})["gamma1_pointwise"]["fraction_above_curve"], ".2g")
            if (meas or {}).get("gamma1_pointwise")
            else "n/a",
            "0",
        ),
        ("est. error max", _num((meas or {}).get("est_error_max")), _num((meas or {}).get("est_error_predicted_max"))),
        (
            f"|Δα|/step, t≥t_s [rad] (≤{theory.ALPHA_STEP_LIMIT:.3g})",
            _num((meas or {}).get("max_alpha_step_after")),
            _num(disc.get("max_alpha_step")),
        ),
        (
            f"|v2| dt, t≥t_s [rad] (≤{theory.YAW_STEP_LIMIT:g})",
            _num((meas or {}).get("max_yaw_step_after")),
            _num(disc.get("max_yaw_step")),
        ),
    ]
    ax3.set_title(f"Numbers (control rate {_num(disc.get('rate_hz'), 'g')} Hz)", fontsize=10)
    ax3.text(0.0, 0.97, f"{'quantity':<34}{'measured':>11}{'predicted':>11}", family="monospace", fontsize=7.5,
             transform=ax3.transAxes, weight="bold")  # fmt: skip
    for i, (name, v1, v2) in enumerate(lines):
        if v2 == "":
            v1, v2 = "", v1
        ax3.text(0.0, 0.92 - 0.043 * i, f"{name:<34}{v1:>11}{v2:>11}", family="monospace", fontsize=7.5,
                 transform=ax3.transAxes)  # fmt: skip
    ty = 0.92 - 0.043 * len(lines) - 0.02
    for w in a.get("warnings", [])[:5]:
        for j, part in enumerate(textwrap.wrap(w, 78)):
            ax3.text(0.0, ty, ("! " if j == 0 else "  ") + part, fontsize=6.8, color="#b22222", transform=ax3.transAxes)
            ty -= 0.032
    style.plain_text(fig)  # the scenario's name, its warnings: drawn as written, never as TeX
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return png


def summary_lines(a: dict[str, Any]) -> list[str]:
    """The terminal summary of ``tfservo analyze``."""
    g, e, p41, d = a["gain"], a["estimator"], a["prop41"], a.get("discretisation") or {}
    lines = [
        f"eps_f = {_num(a['transverse']['eps_f'], '.4g')}  "
        f"sigma_min(C_bar) = {_num(a['transverse']['sigma_min_C_bar'])}  k = {_num(g.get('k'))} 1/s  "
        f"int ||e^Ks|| ds = {_num(g.get('int_expK'), '.4g')} s",
        f"bound_ideal = {_num(g.get('bound_ideal'), '.4g')} ({g.get('bound_method')}; Lyapunov "
        f"{_num(g.get('bound_lyapunov'), '.4g')}; paper eps_f + cr_max/k = {_num(g.get('eps_bar_paper'), '.4g')})",
        f"estimator {e.get('kind')}: bias {_num(e.get('bias'))}  ||I - dpsi/dg(0)|| = {_num(e.get('eq18_norm'))}  "
        f"delta1 = {_num(e.get('delta1'))}  (19): {p41.get('cond19_holds')}  gamma1_prior = "
        f"{_num(p41.get('gamma1_prior'))}  prop41_prior = {_num(p41.get('prop41_prior'), '.4g')}",
        f"discretisation at {_num(d.get('rate_hz'), 'g')} Hz: |alpha_dot| dt <= {_num(d.get('max_alpha_step'))} rad, "
        f"|v2| dt <= {_num(d.get('max_yaw_step'))} rad per step",
    ]
    m = a.get("measured")
    if m:
        lines.append(
            f"run {m['run_dir']}: max ||g|| after t={_num(m['t_settle'], 'g')}s = {_num(m['max_norm_g_after'], '.4g')}"
            f" vs predicted {_num(m['predicted_max_norm_g_after'], '.4g')} ({m['predicted_bound_name']}); gamma1 "
            f"observed {_num(m['gamma1_observed_whole_run'])} vs predicted "
            f"{_num(m['gamma1_predicted_at_run_range_whole_run'])}"
        )
    lines += [f"warning: {w}" for w in a.get("warnings", [])]
    return lines
