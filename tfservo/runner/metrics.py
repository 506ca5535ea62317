"""Run metrics (docs/formats.rst, metrics.json) computed from the per-step trajectory, and the ``expect:`` checks."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from tfservo.core.interfaces import Motion
from tfservo.laws import se2
from tfservo.runner import bounds
from tfservo.runner.bounds import PRIOR_NAMES

if TYPE_CHECKING:
    from tfservo.parts.calibration import Calibration
    from tfservo.runner.scenario import Expect, Scenario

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


class RunningMetrics:
    """The metrics of :func:`compute`, accumulated block by block while a run goes, in memory bounded by the
    rest window (REST_WINDOW_S of g_om), not by the run's length: maxima, sums and the per-segment maxima are
    updated from each block of rows, the last window of poses is kept for ``at_rest``.

    ``eps_f`` [m, rad]: the transverse function's size; ``motion``/``duration`` [s]: the segments;
    ``t_settle`` [s]: where ``max_norm_g_after`` starts. Feed :meth:`update` with column blocks (a mapping
    column -> array, as :class:`tfservo.runner.trajectory.Trajectory`), then read :meth:`summary`.
    """

    def __init__(self, *, eps_f: float, motion: Motion, duration: float, t_settle: float) -> None:
        self.eps_f, self.t_settle = float(eps_f), float(t_settle)
        self.motion, self.duration = motion, float(duration)
        self._segs = motion.segments(duration)
        self.n = 0
        self.t0 = self.t_last = float("nan")
        self.final_norm_g = self.final_norm_zhat = float("nan")
        self.max_after: float | None = None
        self.est_err_max: float | None = None
        self.est_err_sq = 0.0
        self.gamma1_after: float | None = None
        self.gamma1_whole: float | None = None
        self.seg_max: list[float | None] = [None] * len(self._segs)
        self.seg_max_after: list[float | None] = [None] * len(self._segs)
        self._win_t = np.empty(0)
        self._win_om = np.empty((0, 3))

    @staticmethod
    def _nanmax(old: float | None, x: np.ndarray) -> float | None:
        """Running np.nanmax (None while no finite value was seen)."""
        x = x[~np.isnan(x)]
        if not np.any(np.isfinite(x)):
            return old
        m = float(x.max())
        return m if old is None or m > old else old

    @staticmethod
    def _max(old: float | None, x: np.ndarray) -> float:
        """Running np.max: a NaN, once seen, stays (as it would in the whole-array maximum)."""
        m = float(x.max())
        if old is None:
            return m
        return math.nan if math.isnan(old) or math.isnan(m) else max(old, m)

    def update(self, traj: Mapping[str, np.ndarray]) -> None:
        """Add a block of consecutive rows (columns of one length, in time order)."""
        t = np.asarray(traj["t"], dtype=float)
        if not t.size:
            return
        g = np.stack([traj["g_x"], traj["g_y"], traj["g_theta"]], -1)
        g_hat = np.stack([traj["ghat_x"], traj["ghat_y"], traj["ghat_theta"]], -1)
        norm_g = se2.norm(g)
        est_err = se2.norm(se2.compose(g, se2.inverse(g_hat)))  # g_tilde = g g_hat^-1 (Assumption IV.1)
        after = t >= self.t_settle - 1e-9
        floor = GAMMA1_FLOOR_FRAC * self.eps_f
        ratio = np.where(norm_g >= floor, est_err / np.maximum(norm_g, 1e-300), np.nan)
        if self.n == 0:
            self.t0 = float(t[0])
        self.n += t.size
        self.t_last = float(t[-1])
        self.final_norm_g = float(norm_g[-1])
        self.final_norm_zhat = float(np.asarray(traj["norm_zhat"])[-1])
        if np.any(after):
            self.max_after = self._max(self.max_after, norm_g[after])
        self.est_err_max = self._max(self.est_err_max, est_err)
        self.est_err_sq += float(np.sum(est_err**2))
        self.gamma1_after = self._nanmax(self.gamma1_after, ratio[after])
        self.gamma1_whole = self._nanmax(self.gamma1_whole, ratio)
        last = len(self._segs) - 1
        for j, seg in enumerate(self._segs):
            # half-open [t0, t1): a boundary sample belongs to the segment it starts; the last one keeps its end
            sel = (t >= seg.t0 - 1e-9) & ((t < seg.t1 - 1e-9) | (j == last))
            if np.any(sel):
                self.seg_max[j] = self._max(self.seg_max[j], norm_g[sel])
                if np.any(sel & after):
                    self.seg_max_after[j] = self._max(self.seg_max_after[j], norm_g[sel & after])
        # the rest window: only the rows that can still be in the last REST_WINDOW_S of the run
        om = np.stack([traj["om_x"], traj["om_y"], traj["om_theta"]], -1)
        wt, wom = np.concatenate([self._win_t, t]), np.concatenate([self._win_om, om])
        keep = wt >= self.t_last - REST_WINDOW_S - 1e-9
        self._win_t, self._win_om = wt[keep], wom[keep]

    def summary(self, *, k: float, est_noise: float | None = 0.0, bound_ideal: float | None = None) -> dict[str, Any]:
        """The metrics (as :func:`compute`); ``k`` [1/s] the convergence rate, ``bound_ideal`` the a-priori
        ideal-case bound (None: eps_f + cr_max / k). Needs at least one row."""
        if self.n == 0:
            raise ValueError("no rows: a run's metrics need at least one step")
        eps_f = self.eps_f
        rest_excursion = rest_speed = None
        at_rest = False
        win_t, win_om = self._win_t, self._win_om
        if self.t_last - self.t0 >= REST_WINDOW_S - 1e-9 and len(win_t) >= 2:  # t = k dt: rounding-tolerant
            rest_excursion = float(se2.norm(se2.between(win_om[-1], win_om)).max())
            d = np.diff(win_om, axis=0)
            rest_speed = float((np.hypot(d[:, 0], d[:, 1]) / np.diff(win_t)).max())
            at_rest = rest_excursion <= REST_RADIUS
        segs = [
            {
                "t0": seg.t0,
                "t1": seg.t1,
                "c_r": list(seg.c_r) if seg.c_r is not None else None,
                "label": seg.describe(),
                "max_norm_g": self.seg_max[j],
                "max_norm_g_after_settle": self.seg_max_after[j],
            }
            for j, seg in enumerate(self._segs)
        ]
        cr_max = self.motion.cr_max(self.duration)
        eps_bar = eps_f + cr_max / k
        ideal = bound_ideal if bound_ideal is not None else eps_bar
        g1 = self.gamma1_after
        theory = {
            "eps_f": eps_f,
            "cr_max": cr_max,
            "k": k,
            "eps_bar": eps_bar,
            "gamma1_observed": g1,  # a consistency check: measured on this run, not known before it
            "est_noise": est_noise,
        }
        return {
            "eps_f": eps_f,
            "max_norm_g_after": {"t": self.t_settle, "value": self.max_after},
            "final_norm_g": self.final_norm_g,
            "final_norm_zhat": self.final_norm_zhat,
            "at_rest": at_rest,
            "rest_excursion": rest_excursion,
            "rest_speed_max": rest_speed,
            "est_error_max": self.est_err_max,
            "est_error_rms": math.sqrt(self.est_err_sq / self.n),
            "gamma1_observed": g1,
            "gamma1_whole_run": self.gamma1_whole,
            "segments": segs,
            "theory": theory,
            # Proposition IV.1's form with the gamma1 observed on this run (a consistency check, not a
            # prediction): bound_ideal / (1 - gamma1_observed), when gamma1_observed < 1.
            "predicted_bound": (ideal / (1 - g1)) if g1 is not None and g1 < 1 else None,
        }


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
    :class:`tfservo.runner.trajectory.Trajectory`), in their units (m, rad, s); ``t_settle`` [s], ``k`` [1/s];
    ``bound_ideal``: the a-priori ideal-case bound (:mod:`tfservo.runner.theory`; None: eps_f + cr_max / k).
    The whole trajectory as one block of :class:`RunningMetrics` (one implementation for both)."""
    acc = RunningMetrics(eps_f=eps_f, motion=motion, duration=duration, t_settle=t_settle)
    acc.update(traj)
    return acc.summary(k=k, est_noise=est_noise, bound_ideal=bound_ideal)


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
    if a is not None:
        # as run_checks: max_norm_g_after takes the samples at t >= a.t, so a run that lasts a.t still has its last
        # one; segments_max_norm_g needs a segment that goes on past a.t
        late = ["max_norm_g_after"] if a.t > duration else []
        if expect.segments_max_norm_g is not None and a.t >= duration:
            late.append("segments_max_norm_g")
        if late:
            out.append(f"{' and '.join(late)}: the run lasts {duration:g} s and the check starts at t = {a.t:g} s")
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
        failed = None  # why the bound's expression has no value (a division by zero, an overflow)
        try:
            b = bounds.evaluate(bound_spec, env)
        except (ZeroDivisionError, KeyError, TypeError):  # TypeError: a quantity unknown for this run (None)
            b = float("nan")
        except ValueError as e:  # tfservo.laws.expr.ExpressionError
            b, failed = float("nan"), str(e)
        expr_s = str(bound_spec)
        if _is_missing(value):
            out.append(_entry(name, value, b, expr_s, "<=", NOT_EVALUATED, why_missing))
        elif not np.isfinite(b) and missing and set(missing) <= set(RUN_MEASURED_NAMES):
            why = f"the bound needs {', '.join(missing)}, not measured on this run ({ran})"
            out.append(_entry(name, value, b, expr_s, "<=", NOT_EVALUATED, why))
        elif failed is not None:
            out.append(_entry(name, value, b, expr_s, "<=", FAIL, f"no bound: {failed}"))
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
    """||J_s_g^-1||_2 sqrt(3) e_s: the estimation error a per-point signal error e_s can cause
    (tfservo.runner.bounds)."""
    return float(np.linalg.norm(np.linalg.inv(J_s_g), 2) * np.sqrt(3.0) * e_s)


def run_metrics(
    scn: Scenario,
    traj: Mapping[str, np.ndarray] | RunningMetrics,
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
    """metrics.json of a run (docs/formats.rst): the trajectory's metrics (:class:`RunningMetrics` accumulated during
    the run, or :func:`compute` on a whole trajectory), the run's counters, the checks. A run without a single
    step has every trajectory metric null (:data:`TRAJECTORY_KEYS`)."""
    if isinstance(traj, RunningMetrics):
        acc = traj
    else:
        acc = RunningMetrics(eps_f=theory["eps_f"], motion=motion, duration=scn.duration, t_settle=settle_time(scn))
        acc.update(traj)
    m: dict[str, Any] = {"scenario": scn.name, "backend": scn.backend}
    if acc.n:
        m |= acc.summary(k=theory["k"], est_noise=est_noise, bound_ideal=theory.get("bound_ideal"))
        # the a-priori quantities (tfservo.runner.theory), known before the loop, for the expect: bounds
        m["theory"] |= {name: theory.get(name) for name in PRIOR_NAMES}
        m["theory"]["prior"] = theory.get("prior")
    else:
        m |= dict.fromkeys(TRAJECTORY_KEYS) | {"eps_f": theory.get("eps_f"), "segments": []}
    sim_s = acc.t_last if acc.n else 0.0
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
    m["checks"] = run_checks(scn.expect, m) if acc.n else []
    return m


#: The metrics that come from the trajectory (null in the metrics.json of a run stopped before its first step).
TRAJECTORY_KEYS: tuple[str, ...] = (
    "eps_f", "max_norm_g_after", "final_norm_g", "final_norm_zhat", "at_rest", "rest_excursion", "rest_speed_max",
    "est_error_max", "est_error_rms", "gamma1_observed", "gamma1_whole_run", "segments", "theory",
    "predicted_bound",
)  # fmt: skip


def stopped_metrics(scn: Scenario, *, error: str, interrupted: bool, stage: str, wall_s: float) -> dict[str, Any]:
    """metrics.json of a run that stopped before its loop (``stage``: ``"build"``, e.g. interrupted during the
    calibration): the docs/formats.rst keys, null where the run produced nothing, no checks."""
    return (
        {"scenario": scn.name, "backend": scn.backend}
        | dict.fromkeys(TRAJECTORY_KEYS)
        | {
            "segments": [],
            "wall_s": wall_s,
            "sim_s": 0.0,
            "real_time_factor": None,
            "detection_error_px": None,
            "detections_lost": 0,
            "saturated_steps": 0,
            "interrupted": interrupted,
            "error": error,
            "stopped_in": stage,
            "checks": [],
        }
    )
