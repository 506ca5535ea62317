"""Run metrics (DESIGN.md) computed from the per-step trajectory, and the ``expect:`` checks."""

from __future__ import annotations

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


def run_checks(expect: Expect, m: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Evaluate an Expect block against metrics ``m``; one entry per expectation."""
    env = m["theory"]
    out = []

    def le(name: str, value: Any, bound_spec: float | str) -> None:
        try:
            b = bounds.evaluate(bound_spec, env)
        except (ZeroDivisionError, KeyError, TypeError):  # TypeError: a quantity unknown for this run (None)
            b = float("nan")
        ok = value is not None and np.isfinite(b) and b > 0 and value <= b
        out.append(
            {"name": name, "value": value, "bound": b, "bound_expr": str(bound_spec), "op": "<=", "passed": bool(ok)}
        )

    if expect.max_norm_g_after is not None:
        le(
            f"max_norm_g_after(t>={expect.max_norm_g_after.t:g})",
            m["max_norm_g_after"]["value"],
            expect.max_norm_g_after.le,
        )
    if expect.final_norm_g is not None:
        le("final_norm_g", m["final_norm_g"], expect.final_norm_g.le)
    if expect.final_norm_zhat is not None:
        le("final_norm_zhat", m["final_norm_zhat"], expect.final_norm_zhat.le)
    if expect.est_error_max is not None:
        le("est_error_max", m["est_error_max"], expect.est_error_max.le)
    if expect.rest_excursion is not None:
        le("rest_excursion", m["rest_excursion"], expect.rest_excursion.le)
    if expect.segments_max_norm_g is not None:
        for s in m["segments"]:
            if s["max_norm_g_after_settle"] is not None and s["t1"] > m["max_norm_g_after"]["t"]:
                le(
                    f"segment[{s['t0']:g},{s['t1']:g}].max_norm_g",
                    s["max_norm_g_after_settle"],
                    expect.segments_max_norm_g.le,
                )
    if expect.at_rest is not None:
        out.append(
            {
                "name": "at_rest",
                "value": m["at_rest"],
                "bound": expect.at_rest,
                "bound_expr": "",
                "op": "==",
                "passed": m["at_rest"] == expect.at_rest,
            }
        )
    if expect.detection_error_px is not None:
        de = m.get("detection_error_px")
        for key, lim in (("median", expect.detection_error_px.median_le), ("max", expect.detection_error_px.max_le)):
            v = de.get(key) if de else None
            out.append(
                {
                    "name": f"detection_error_px.{key}",
                    "value": v,
                    "bound": lim,
                    "bound_expr": "",
                    "op": "<=",
                    "passed": v is not None and v <= lim,
                }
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
