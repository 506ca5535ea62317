"""The metrics (tfservo.metrics) on synthetic trajectories whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tfservo import metrics, scenario
from tfservo.motion import STILL, SegmentsMotion
from tfservo.trajectory import COLUMNS

DT, N = 0.1, 301  # t = 0, 0.1, ..., 30 s


def H(g):
    x, y, t = g
    return np.array([[math.cos(t), -math.sin(t), x], [math.sin(t), math.cos(t), y], [0.0, 0.0, 1.0]])


def traj(**cols):
    t = np.arange(N) * DT
    tr = {c: np.zeros(N) for c in COLUMNS}
    tr["t"] = t
    for k, v in cols.items():
        tr[k] = np.broadcast_to(np.asarray(v, dtype=float), (N,)).copy()
    return tr


def compute(tr, motion=STILL, t_settle=10.0, eps_f=0.3, k=0.5):
    return metrics.compute(tr, eps_f=eps_f, k=k, motion=motion, duration=30.0, t_settle=t_settle)


def test_norms_and_estimation_error_with_rotations():
    """||g|| wraps theta; g_tilde = g g_hat^-1 (Assumption IV.1) by matrices; max after the settle time (inclusive);
    final values; rms of the estimation error."""
    t = np.arange(N) * DT
    gx = 0.3 + 0.0 * t
    gy = np.where(t < 10.0 - 1e-9, 2.0, 0.4)  # large before the settle time only
    gth = np.where(t >= 25.0 - 1e-9, 2 * math.pi + 0.1, 0.2)  # wraps to 0.1 from 25 s on
    hx, hy, hth = 0.25 + 0.0 * t, -0.1 + 0.0 * t, 0.2 + 0.01 * t
    tr = traj(g_x=gx, g_y=gy, g_theta=gth, ghat_x=hx, ghat_y=hy, ghat_theta=hth, norm_zhat=np.exp(-t))
    m = compute(tr)
    norm = np.sqrt(gx**2 + gy**2 + np.where(t >= 25.0 - 1e-9, 0.1, 0.2) ** 2)
    assert m["max_norm_g_after"]["t"] == 10.0
    assert m["max_norm_g_after"]["value"] == pytest.approx(math.sqrt(0.09 + 0.16 + 0.04), abs=1e-12)
    assert m["final_norm_g"] == pytest.approx(math.sqrt(0.09 + 0.16 + 0.01), abs=1e-12)
    assert m["final_norm_zhat"] == pytest.approx(math.exp(-30.0), rel=1e-12)
    err = []
    for i in range(N):
        Gt = H((gx[i], gy[i], gth[i])) @ np.linalg.inv(H((hx[i], hy[i], hth[i])))
        th = math.atan2(Gt[1, 0], Gt[0, 0])
        err.append(math.sqrt(Gt[0, 2] ** 2 + Gt[1, 2] ** 2 + th**2))
    err = np.array(err)
    assert m["est_error_max"] == pytest.approx(err.max(), abs=1e-12)
    assert m["est_error_rms"] == pytest.approx(math.sqrt(np.mean(err**2)), abs=1e-12)
    after = t >= 10.0 - 1e-9
    assert m["gamma1_observed"] == pytest.approx((err / norm)[after].max(), abs=1e-12)
    assert m["theory"]["gamma1_observed"] == m["gamma1_observed"]


def test_gamma1_ignores_a_vanishing_g():
    """The ratio is taken only where ||g|| >= 0.1 eps_f (0.03 here); an estimate error at tiny ||g|| is ignored."""
    t = np.arange(N) * DT
    gx = np.where(t < 20.0, 0.5, 0.02)  # below the floor after 20 s
    hx = np.where(t < 20.0, 0.4, 0.0)  # ratio 0.2, then 1.0 where ||g|| is below the floor
    m = compute(traj(g_x=gx, ghat_x=hx))
    assert m["gamma1_observed"] == pytest.approx(0.1 / 0.5, abs=1e-12)
    # with a lower eps_f the floor drops below 0.02 and the ratio 1.0 counts
    assert compute(traj(g_x=gx, ghat_x=hx), eps_f=0.1)["gamma1_observed"] == pytest.approx(1.0, abs=1e-12)
    # nothing above the floor after the settle time: undefined (None), not 0
    assert compute(traj(g_x=0.001 + 0.0 * t, ghat_x=0.0))["gamma1_observed"] is None


def test_at_rest_over_the_last_five_seconds():
    """Excursion = max SE(2) distance to the final pose over the last 5 s (theta counts); at rest iff <= 0.02."""
    t = np.arange(N) * DT
    last = t >= 25.0 - 1e-9
    for th_amp, at_rest in ((0.019, True), (0.021, False)):
        om_th = np.where(last, th_amp * (30.0 - t) / 5.0, 1.0)  # big motion before the window is ignored
        m = compute(traj(om_theta=om_th, om_x=np.where(last, 0.0, 3.0)))
        assert m["rest_excursion"] == pytest.approx(th_amp, abs=1e-12)
        assert m["at_rest"] is at_rest
        assert m["rest_speed_max"] == pytest.approx(0.0, abs=1e-12)  # the angle moves, not the position
    # a position drift of 3 mm/s: excursion 0.015 m at the window's start, speed 0.003 m/s
    m = compute(traj(om_y=np.where(last, 0.003 * t, 0.0)))
    assert m["rest_speed_max"] == pytest.approx(0.003, rel=1e-9)
    assert m["rest_excursion"] == pytest.approx(0.015, abs=1e-9)


def test_segments_half_open_and_the_theory_quantities():
    """Segments [t0, t1): a boundary sample belongs to the segment it starts; per-segment maxima (all and after the
    settle time); cr_max and eps_bar = eps_f + cr_max / k."""
    motion = SegmentsMotion.from_untils([(10, (0.2, 0.0, 0.0)), (20, (0.0, 0.3, 0.4))])
    t = np.arange(N) * DT
    gx = np.select(
        [t < 5, np.isclose(t, 10.0), t < 20, np.isclose(t, 20.0), np.isclose(t, 30.0)], [0.9, 0.7, 0.2, 0.6, 0.65], 0.1
    )
    m = compute(traj(g_x=gx), motion=motion, t_settle=12.0, k=0.25)
    segs = [(s["t0"], s["t1"], s["max_norm_g"], s["max_norm_g_after_settle"]) for s in m["segments"]]
    # the last segment keeps the run's last sample (t = 30)
    assert segs == [(0, 10, 0.9, None), (10, 20, 0.7, 0.2), (20, 30, 0.65, 0.65)]
    assert [s["c_r"] for s in m["segments"]] == [[0.2, 0.0, 0.0], [0.0, 0.3, 0.4], [0.0, 0.0, 0.0]]
    cr_max = math.hypot(0.3, 0.4)
    assert m["theory"]["cr_max"] == pytest.approx(cr_max, abs=1e-12)
    assert m["theory"]["eps_bar"] == pytest.approx(0.3 + cr_max / 0.25, abs=1e-12)
    assert metrics.settle_time(scenario.Scenario(name="x", duration=8.0)) == 4.0  # no expect: half the run


def test_checks_compare_with_the_bound():
    m = {
        "theory": {"eps_f": 0.3},
        "max_norm_g_after": {"t": 12.0, "value": 0.3},
        "final_norm_g": 0.31,
        "final_norm_zhat": None,
        "at_rest": False,
        "rest_excursion": 0.05,  # measured (a run longer than the rest window), above REST_RADIUS
        "detection_error_px": {"median": 0.3, "max": 1.1},
        "segments": [],
    }
    exp = scenario.Expect(
        max_norm_g_after={"t": 12, "le": "eps_f"},  # value == bound passes (<=)
        final_norm_g={"le": "eps_f"},  # 0.31 > 0.3 fails
        final_norm_zhat={"le": 1.0},  # a value the run did not measure is not evaluated (passed None)
        at_rest=True,
        detection_error_px={"median_le": 0.3, "max_le": 1.0},  # median == its limit passes
    )
    got = {c["name"]: c["passed"] for c in metrics.run_checks(exp, m)}
    assert got == {
        "max_norm_g_after(t>=12)": True,
        "final_norm_g": False,
        "final_norm_zhat": None,
        "at_rest": False,
        "detection_error_px.median": True,
        "detection_error_px.max": False,
    }
    # a bound that is not positive never passes (a wrong expression must not pass vacuously)
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f - 0.3"}), {**m, "final_norm_g": 0.0})
    assert not c["passed"]
    assert metrics.est_noise(np.diag([2.0, 4.0, 5.0]), 0.01) == pytest.approx(0.5 * math.sqrt(3) * 0.01)


def test_predicted_bound_and_defaults():
    """predicted_bound = bound_ideal / (1 - gamma1_observed) when gamma1_observed < 1 (Proposition IV.1's form with
    the observed ratio), None otherwise; eps_bar stands in for bound_ideal when none is given; est_noise defaults
    to 0 (an exact sensor)."""
    t = np.arange(N) * DT
    gx, hx = 0.5 + 0.0 * t, 0.4 + 0.0 * t  # ratio 0.2
    m = metrics.compute(
        traj(g_x=gx, ghat_x=hx), eps_f=0.3, k=0.5, motion=STILL, duration=30.0, t_settle=10.0, bound_ideal=0.45
    )
    assert m["predicted_bound"] == pytest.approx(0.45 / (1 - 0.2), abs=1e-12)
    assert compute(traj(g_x=gx, ghat_x=hx))["predicted_bound"] == pytest.approx(0.3 / 0.8, abs=1e-12)  # eps_bar
    assert compute(traj(g_x=gx, ghat_x=-0.2 + 0.0 * t))["predicted_bound"] is None  # ratio 1.4 >= 1
    assert compute(traj())["theory"]["est_noise"] == 0.0


def test_run_metrics_of_a_short_run():
    """metrics.json of a real (kinematic, 2 s) run: sim_s is the last row's time, the real-time factor sim_s / wall_s,
    the checks evaluated with the golden references of the scenario's form."""
    from conftest import SCENARIOS, run

    scn = scenario.load(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["duration=2", "recording.figure=false"])
    res = run(scn)
    m = res.metrics
    assert m["sim_s"] == pytest.approx(float(res.trajectory["t"][-1]), abs=1e-12)
    assert m["sim_s"] == pytest.approx(2.0, abs=1.0 / 30)
    assert m["real_time_factor"] == pytest.approx(m["sim_s"] / m["wall_s"], rel=1e-12)
    assert [c["name"] for c in m["checks"]] == ["max_norm_g_after(t>=30)", "final_norm_zhat", "at_rest"]
    assert m["calibration"]["xi_star"] == 0.0 and m["calibration"]["source"] == "teleport"  # model_free: its J


def test_rest_window_needs_five_seconds_of_run():
    """at_rest is decided only when the run spans at least REST_WINDOW_S = 5 s (t[-1] - t[0], whatever t[0] is)."""
    for t0, t1, decided in ((0.0, 5.0, True), (0.0, 4.9, False), (20.0, 24.9, False), (20.0, 25.0, True)):
        t = np.linspace(t0, t1, 51)
        tr = {c: np.zeros(len(t)) for c in COLUMNS} | {"t": t}
        m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=STILL, duration=t1, t_settle=t0)
        assert m["at_rest"] is decided and (m["rest_excursion"] is not None) is decided, (t0, t1)
