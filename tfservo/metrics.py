"""Run metrics (DESIGN.md) computed from the per-step trajectory, and the ``expect:`` checks."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from . import bounds, se2
from .bounds import PRIOR_NAMES
from .interfaces import Motion

if TYPE_CHECKING:
    from .calibration import Calibration
    from .scenario import Expect, Scenario

# The platform is "at rest" (Proposition IV.2: g_om tends to a fixed situation) when, over the last REST_WINDOW_S
# of the run, its true pose stays within REST_RADIUS (SE(2) distance, m and rad) of its final pose. 0.02 is ~7 % of
# eps_f = 0.3: it separates a residual dither at the estimation-noise floor of a rendered camera (~1 cm here) from
# the transverse manoeuvres (amplitude ~eps_f) that go on while z_hat does not converge. The peak speed over the
# window is reported too (rest_speed_max).
REST_WINDOW_S = 5.0
REST_RADIUS = 0.02
# gamma1 = ||g_tilde|| / ||g|| is only computed where ||g|| >= GAMMA1_FLOOR_FRAC * eps_f: the ratio of two
# vanishing numbers says nothing about Assumption IV.1 and is dominated by noise.
GAMMA1_FLOOR_FRAC = 0.1


def settle_time(scn: Scenario) -> float:
    """The time [s] after which ||g|| is checked: the expect block's, else half the run."""
    e = scn.expect.max_norm_g_after
    return float(e.t) if e is not None else 0.5 * scn.duration


def compute(
    traj: Mapping[str, np.ndarray],
    *,
    eps_f: float,
    k: float,
    motion: Motion,
    duration: float,
    t_settle: float,
    est_noise: float | None = 0.0,
    bound_ideal: float | None = None,
) -> dict[str, Any]:
    """Metrics of one run; ``traj`` holds the trajectory.csv columns as arrays (a
    :class:`tfservo.trajectory.Trajectory`), in their units (m, rad, s); ``t_settle`` [s], ``k`` [1/s];
    ``bound_ideal``: the a-priori ideal-case bound (:mod:`tfservo.theory`; None: eps_f + cr_max / k)."""
    t = traj["t"]
    g = np.stack([traj["g_x"], traj["g_y"], traj["g_theta"]], -1)
    g_hat = np.stack([traj["ghat_x"], traj["ghat_y"], traj["ghat_theta"]], -1)
    norm_g = se2.norm(g)
    est_err = se2.norm(se2.compose(g, se2.inverse(g_hat)))  # g_tilde = g g_hat^-1 (Assumption IV.1)
    after = t >= t_settle - 1e-9
    floor = GAMMA1_FLOOR_FRAC * eps_f
    ratio = np.where(norm_g >= floor, est_err / np.maximum(norm_g, 1e-300), np.nan)

    def nanmax(x):
        return float(np.nanmax(x)) if np.any(np.isfinite(x)) else None

    gamma1_after = nanmax(ratio[after]) if np.any(after) else None
    # at rest: the true platform pose over the last window, against its final pose
    om = np.stack([traj["om_x"], traj["om_y"], traj["om_theta"]], -1)
    win = t >= t[-1] - REST_WINDOW_S - 1e-9
    rest_excursion = rest_speed = None
    at_rest = False
    if t[-1] - t[0] >= REST_WINDOW_S and np.count_nonzero(win) >= 2:
        rest_excursion = float(se2.norm(se2.between(om[-1], om[win])).max())
        d = np.diff(om[win], axis=0)
        rest_speed = float((np.hypot(d[:, 0], d[:, 1]) / np.diff(t[win])).max())
        at_rest = rest_excursion <= REST_RADIUS
    segs = []
    segs_t = motion.segments(duration)
    for j, seg in enumerate(segs_t):
        t0, t1 = seg.t0, seg.t1
        # half-open [t0, t1): a boundary sample belongs to the segment it starts; the last one keeps its end
        sel = (t >= t0 - 1e-9) & ((t < t1 - 1e-9) | (j == len(segs_t) - 1))
        sel_after = sel & after
        segs.append(
            {
                "t0": t0,
                "t1": t1,
                "c_r": list(seg.c_r) if seg.c_r is not None else None,
                "label": seg.describe(),
                "max_norm_g": float(norm_g[sel].max()) if np.any(sel) else None,
                "max_norm_g_after_settle": float(norm_g[sel_after].max()) if np.any(sel_after) else None,
            }
        )
    cr_max = motion.cr_max(duration)
    eps_bar = eps_f + cr_max / k
    ideal = bound_ideal if bound_ideal is not None else eps_bar
    theory = {
        "eps_f": eps_f,
        "cr_max": cr_max,
        "k": k,
        "eps_bar": eps_bar,
        "gamma1_observed": gamma1_after,  # a consistency check: measured on this run, not known before it
        "est_noise": est_noise,
    }
    return {
        "eps_f": eps_f,
        "max_norm_g_after": {"t": t_settle, "value": float(norm_g[after].max()) if np.any(after) else None},
        "final_norm_g": float(norm_g[-1]),
        "final_norm_zhat": float(traj["norm_zhat"][-1]),
        "at_rest": at_rest,
        "rest_excursion": rest_excursion,
        "rest_speed_max": rest_speed,
        "est_error_max": float(est_err.max()),
        "est_error_rms": float(np.sqrt(np.mean(est_err**2))),
        "gamma1_observed": gamma1_after,
        "gamma1_whole_run": nanmax(ratio),
        "segments": segs,
        "theory": theory,
        # Proposition IV.1's form with the gamma1 observed on this run (a consistency check, not a prediction):
        # bound_ideal / (1 - gamma1_observed), when gamma1_observed < 1.
        "predicted_bound": (ideal / (1 - gamma1_after)) if gamma1_after is not None and gamma1_after < 1 else None,
    }


#: The status of a check: it held, it did not, or the run could not evaluate it (too short, quantity not measured).
PASS, FAIL, NOT_EVALUATED = "pass", "fail", "not_evaluated"
STATUSES = (PASS, FAIL, NOT_EVALUATED)
#: Names a bound may use whose value is measured on the run (None when the run was too short to measure them).
RUN_MEASURED_NAMES = ("gamma1_observed", "est_noise")


def check_status(c: Mapping[str, Any]) -> str:
    """A check's status, ``pass`` | ``fail`` | ``not_evaluated`` (from ``passed`` for metrics.json files that
    predate ``status``)."""
    status = c.get("status")
    if status in STATUSES:
        return str(status)
    return PASS if c.get("passed") else FAIL


def count_statuses(checks: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """How many checks passed, failed and were not evaluated: ``{"pass": n, "fail": n, "not_evaluated": n}``."""
    counts = dict.fromkeys(STATUSES, 0)
    for c in checks:
        counts[check_status(c)] += 1
    return counts


def checks_ok(checks: Sequence[Mapping[str, Any]], *, strict: bool = False) -> bool:
    """No check failed (and, with ``strict``, none was left unevaluated)."""
    bad = (FAIL, NOT_EVALUATED) if strict else (FAIL,)
    return not any(check_status(c) in bad for c in checks)


def unevaluable_checks(expect: Expect, duration: float) -> list[str]:
    """Why checks of ``expect`` cannot be evaluated on a run of ``duration`` [s] (one line each), known before the
    run: e.g. ``--set duration=10`` below the settle time ``max_norm_g_after.t``. Empty when every check can be."""
    out = []
    a = expect.max_norm_g_after
    if a is not None and a.t >= duration:
        names = "max_norm_g_after" + (" and segments_max_norm_g" if expect.segments_max_norm_g is not None else "")
        out.append(f"{names}: the run lasts {duration:g} s and the check starts at t = {a.t:g} s")
    for name in ("at_rest", "rest_excursion"):
        if getattr(expect, name) is not None and duration < REST_WINDOW_S:
            out.append(f"{name}: needs the last {REST_WINDOW_S:g} s of a run, the run lasts {duration:g} s")
    return out


def _missing_names(bound_spec: float | str, env: Mapping[str, Any]) -> list[str]:
    """The names a bound expression uses that are None (or absent) in ``env``."""
    if not isinstance(bound_spec, str):
        return []
    return [n for n in bounds.NAMES if re.search(rf"\b{n}\b", bound_spec) and env.get(n) is None]


def _entry(name: str, value: Any, bound: Any, bound_expr: str, op: str, status: str, reason: str | None) -> dict:
    """One check of metrics.json: ``passed`` stays for older readers (None when not evaluated)."""
    passed = None if status == NOT_EVALUATED else status == PASS
    e = {"name": name, "value": value, "bound": bound, "bound_expr": bound_expr, "op": op, "passed": passed}
    e["status"] = status
    if reason:
        e["reason"] = reason
    return e


def _is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and not np.isfinite(v))


def run_checks(expect: Expect, m: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Evaluate an Expect block against metrics ``m``; one entry per expectation, each with ``status``
    (``pass`` | ``fail`` | ``not_evaluated``, with a ``reason`` unless it passed) and ``passed`` (None when not
    evaluated). A check is not evaluated when the run did not measure its value (it ended before the check's start,
    or before the rest window) or its bound needs a run-measured quantity the run did not measure; a bound the
    theory cannot give (an a-priori quantity that is None, a bound <= 0) fails."""
    env = m["theory"]
    sim_s = m.get("sim_s")
    ran = f"the run ends at {sim_s:g} s" if isinstance(sim_s, (int, float)) else "the run is too short"
    out = []

    def le(name: str, value: Any, bound_spec: float | str, why_missing: str) -> None:
        missing = _missing_names(bound_spec, env)
        try:
            b = bounds.evaluate(bound_spec, env)
        except (ZeroDivisionError, KeyError, TypeError):  # TypeError: a quantity unknown for this run (None)
            b = float("nan")
        expr_s = str(bound_spec)
        if _is_missing(value):
            out.append(_entry(name, value, b, expr_s, "<=", NOT_EVALUATED, why_missing))
        elif not np.isfinite(b) and missing and set(missing) <= set(RUN_MEASURED_NAMES):
            why = f"the bound needs {', '.join(missing)}, not measured on this run ({ran})"
            out.append(_entry(name, value, b, expr_s, "<=", NOT_EVALUATED, why))
        elif not np.isfinite(b) or b <= 0:
            why = f"no bound: {', '.join(missing)} unknown for this scenario" if missing else f"bound {b:g} is not > 0"
            out.append(_entry(name, value, b, expr_s, "<=", FAIL, why))
        else:
            ok = value <= b
            out.append(_entry(name, value, b, expr_s, "<=", PASS if ok else FAIL, None if ok else "value > bound"))

    a = expect.max_norm_g_after
    if a is not None:
        le(f"max_norm_g_after(t>={a.t:g})", m["max_norm_g_after"]["value"], a.le, f"{ran}, before t = {a.t:g} s")
    if expect.final_norm_g is not None:
        le("final_norm_g", m["final_norm_g"], expect.final_norm_g.le, "not measured")
    if expect.final_norm_zhat is not None:
        le("final_norm_zhat", m["final_norm_zhat"], expect.final_norm_zhat.le, "not measured")
    if expect.est_error_max is not None:
        le("est_error_max", m["est_error_max"], expect.est_error_max.le, "not measured")
    rest_why = f"needs the last {REST_WINDOW_S:g} s of a run, {ran}"
    if expect.rest_excursion is not None:
        le("rest_excursion", m["rest_excursion"], expect.rest_excursion.le, rest_why)
    if expect.segments_max_norm_g is not None:
        t_settle = m["max_norm_g_after"]["t"]
        segs = [s for s in m["segments"] if s["max_norm_g_after_settle"] is not None and s["t1"] > t_settle]
        for s in segs:
            le(
                f"segment[{s['t0']:g},{s['t1']:g}].max_norm_g",
                s["max_norm_g_after_settle"],
                expect.segments_max_norm_g.le,
                "not measured",
            )
        if not segs:  # no segment reaches past the settle time: say so rather than check nothing
            why = f"no motion segment after t = {t_settle:g} s: {ran}"
            out.append(
                _entry("segments_max_norm_g", None, None, str(expect.segments_max_norm_g.le), "<=", NOT_EVALUATED, why)
            )
    if expect.at_rest is not None:
        if m.get("rest_excursion") is None:  # the run is shorter than the rest window: at_rest was not measured
            out.append(_entry("at_rest", None, expect.at_rest, "", "==", NOT_EVALUATED, rest_why))
        else:
            st = PASS if m["at_rest"] == expect.at_rest else FAIL
            out.append(_entry("at_rest", m["at_rest"], expect.at_rest, "", "==", st, None if st == PASS else "differs"))
    if expect.detection_error_px is not None:
        de = m.get("detection_error_px")
        for key, lim in (("median", expect.detection_error_px.median_le), ("max", expect.detection_error_px.max_le)):
            v = de.get(key) if de else None
            if v is None:
                why = "no rendered detection was compared with the exact projection"
                out.append(_entry(f"detection_error_px.{key}", v, lim, "", "<=", NOT_EVALUATED, why))
            else:
                st = PASS if v <= lim else FAIL
                out.append(
                    _entry(f"detection_error_px.{key}", v, lim, "", "<=", st, None if st == PASS else "value > bound")
                )
    return out


def est_noise(J_s_g: np.ndarray, e_s: float) -> float:
    """||J_s_g^-1||_2 sqrt(3) e_s: the estimation error a per-point signal error e_s can cause (tfservo.bounds)."""
    return float(np.linalg.norm(np.linalg.inv(J_s_g), 2) * np.sqrt(3.0) * e_s)


def run_metrics(
    scn: Scenario,
    traj: Mapping[str, np.ndarray],
    theory: Mapping[str, Any],
    motion: Motion,
    *,
    est_noise: float | None,
    wall_s: float,
    error: str | None,
    interrupted: bool,
    detection_errors_px: Sequence[float],
    detections_lost: int,
    saturated_steps: int,
    estimator_failures: int,
    simulator_warnings: Mapping[str, int],
    calibration: Calibration | None,
    events: list[dict[str, Any]],
) -> dict[str, Any]:
    """metrics.json of a run (DESIGN.md): :func:`compute` on the trajectory, the run's counters, the checks."""
    t = traj["t"]
    m: dict[str, Any] = {"scenario": scn.name, "backend": scn.backend}
    if len(t):
        m |= compute(
            traj,
            eps_f=theory["eps_f"],
            k=theory["k"],
            motion=motion,
            duration=scn.duration,
            t_settle=settle_time(scn),
            est_noise=est_noise,
            bound_ideal=theory.get("bound_ideal"),
        )
        # the a-priori quantities (tfservo.theory), known before the loop, for the expect: bounds
        m["theory"] |= {name: theory.get(name) for name in PRIOR_NAMES}
        m["theory"]["prior"] = theory.get("prior")
    sim_s = float(t[-1]) if len(t) else 0.0
    det = np.asarray(detection_errors_px, dtype=float)
    warnings = dict(simulator_warnings)
    m |= {
        "wall_s": wall_s,
        "sim_s": sim_s,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "detection_error_px": (
            {"median": float(np.median(det)), "max": float(np.max(det)), "samples": len(det)} if len(det) else None
        ),
        "detections_lost": detections_lost,
        "saturated_steps": saturated_steps,
        "estimator_failures": estimator_failures,
        "simulator_warnings": warnings,
        "flags": ["simulator_warnings"] if warnings else [],
        "interrupted": interrupted,
        "error": error,
        "k_s": theory.get("k_s"),
        "sigma_min_C_bar": theory.get("sigma_min_C_bar"),
        "calibration": calibration.to_dict() if calibration is not None else None,
        "events": events,
    }
    m["checks"] = run_checks(scn.expect, m) if len(t) else []
    return m
