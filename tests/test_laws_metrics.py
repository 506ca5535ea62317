"""The metrics (tfservo.runner.metrics) on synthetic trajectories whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tfservo.parts.motion import STILL, SegmentsMotion
from tfservo.runner import metrics, scenario
from tfservo.runner.trajectory import COLUMNS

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


def _blocks(tr, cuts):
    """The rows of ``tr`` in consecutive blocks split at the indices ``cuts``."""
    edges = [0, *cuts, len(tr["t"])]
    return [{c: v[a:b] for c, v in tr.items()} for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _same(a, b):
    """Equal to rounding, NaN equal to NaN, None to None."""
    if a is None or b is None:
        return a is b
    return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("nan_at", [None, 250])
def test_running_metrics_in_blocks_equal_the_whole_array_reductions(nan_at):
    """RunningMetrics fed in blocks (one of a single row, the last one too) gives numpy's reductions over the whole
    arrays, and compute on the whole trajectory: np.max for ||g|| after the settle time, per segment and for the
    estimation error (a NaN, here first seen in the fourth block, makes them NaN as it makes np.max), np.nanmax
    for gamma1 (a NaN ||g|| is below no floor: ignored), sqrt(mean(err^2)), the final row's ||g|| and ||z_hat||,
    the rest window (t >= 25 s: k >= 250) with its excursion (max distance to the final pose) and its peak speed.
    Thetas are 0, so ||g|| = hypot(x, y), g g_hat^-1 = (x - x_hat, y - y_hat, 0), between(a, b) = b - a."""
    rng = np.random.default_rng(7)
    t = np.arange(N) * DT
    k_idx = np.arange(N)
    gx, gy, hx, hy = rng.uniform(-1.0, 1.0, (4, N))
    if nan_at is not None:
        gx[nan_at] = np.nan
    om_x = np.where(k_idx >= 250, rng.uniform(-0.01, 0.01, N), 5.0)
    om_y = np.where(k_idx >= 250, rng.uniform(-0.01, 0.01, N), -5.0)
    zh = rng.uniform(0.5, 1.0, N)
    tr = traj(g_x=gx, g_y=gy, ghat_x=hx, ghat_y=hy, om_x=om_x, om_y=om_y, norm_zhat=zh)
    motion = SegmentsMotion.from_untils([(10, (0.2, 0.0, 0.0)), (20, (0.0, 0.3, 0.0))])
    eps_f, t_settle = 0.3, 10.0
    acc = metrics.RunningMetrics(eps_f=eps_f, motion=motion, duration=30.0, t_settle=t_settle)
    for b in _blocks(tr, [50, 130, 131, 260, 300]):
        acc.update(b)
    got = acc.summary(k=0.5)
    whole = compute(tr, motion=motion, t_settle=t_settle, eps_f=eps_f)

    norm = np.hypot(gx, gy)
    err = np.hypot(gx - hx, gy - hy)
    after = k_idx >= 100
    with np.errstate(invalid="ignore"):
        ratio = np.where(norm >= 0.1 * eps_f, err / norm, np.nan)
    win = k_idx >= 250
    ex, ey = om_x[win] - om_x[-1], om_y[win] - om_y[-1]
    speed = np.hypot(np.diff(om_x[win]), np.diff(om_y[win])) / np.diff(t[win])
    seg_of = k_idx // 100  # [0, 10), [10, 20), [20, 30] (the last keeps t = 30)
    seg_of[-1] = 2
    expected = {
        "max_norm_g_after": np.max(norm[after]),
        "est_error_max": np.max(err),
        "est_error_rms": math.sqrt(np.mean(err**2)),
        "gamma1_observed": np.nanmax(ratio[after]),
        "gamma1_whole_run": np.nanmax(ratio),
        "final_norm_g": norm[-1],
        "final_norm_zhat": zh[-1],
        "rest_excursion": np.max(np.hypot(ex, ey)),
        "rest_speed_max": np.max(speed),
    }
    for m in (got, whole):
        m = dict(m, max_norm_g_after=m["max_norm_g_after"]["value"])
        for key, want in expected.items():
            assert _same(m[key], float(want)), (key, m[key], want)
        for j, s in enumerate(m["segments"]):
            assert _same(s["max_norm_g"], float(np.max(norm[seg_of == j])))
            sel = (seg_of == j) & after
            assert _same(s["max_norm_g_after_settle"], float(np.max(norm[sel])) if sel.any() else None)
    assert (nan_at is not None) == math.isnan(got["max_norm_g_after"]["value"])
    assert got["rest_speed_max"] > 1.5 * float(np.min(speed))  # the peak, not any speed


def test_a_sample_at_the_settle_time_or_a_boundary_up_to_rounding_belongs_to_what_it_starts():
    """At 30 Hz, t = k / 30 in floating point puts k = 111 at 3.6999999999999997, i.e. 3.7 s: with t_settle = 3.7 it
    is "after" (k >= 111 exactly: 10 k >= 3 * 37) and it starts the segment [3.7, 10], not the end of [0, 3.7).
    It carries the unique largest ||g||, so every maximum says where it went. A sample 1e-6 s before the settle
    time is not after it."""
    dt, n = 1.0 / 30.0, 301
    t = np.arange(n) * dt
    assert t[111] < 3.7  # the rounding this test is about
    k_idx = np.arange(n)
    gx = np.where(k_idx < 111, 0.5, 0.2)
    gx[111] = 0.9
    tr = {c: np.zeros(n) for c in COLUMNS} | {"t": t, "g_x": gx}
    motion = SegmentsMotion.from_untils([(3.7, (0.1, 0.0, 0.0))])
    m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=motion, duration=10.0, t_settle=3.7)
    assert m["max_norm_g_after"]["value"] == 0.9
    segs = [(s["t0"], s["t1"], s["max_norm_g"], s["max_norm_g_after_settle"]) for s in m["segments"]]
    assert segs == [(0.0, 3.7, 0.5, None), (3.7, 10.0, 0.9, 0.9)]
    # 1e-6 s before the settle time: before it (and in the segment that ends there)
    t2 = np.array([0.0, 3.7 - 1e-6, 5.0])
    tr2 = {c: np.zeros(3) for c in COLUMNS} | {"t": t2, "g_x": np.array([0.1, 0.9, 0.2])}
    m2 = metrics.compute(tr2, eps_f=0.3, k=0.5, motion=motion, duration=5.0, t_settle=3.7)
    assert m2["max_norm_g_after"]["value"] == 0.2
    assert [s["max_norm_g"] for s in m2["segments"]] == [0.9, 0.2]


def test_the_rest_window_starts_at_t_end_minus_five_seconds_up_to_rounding():
    """60 rows at 10 Hz: t[-1] = 5.9 and t[-1] - 5 = 0.9000000000000004 > t[9] = 0.9: the row 5 s before the end is
    in the window (k >= 9), the one before (om_x = 1) is not. In the window om_x = 2e-4 (59 - k): the excursion is
    the first row's 0.01, the speed 2e-4 / 0.1 = 2e-3 m/s; fed in blocks as in one."""
    n = 60
    t = np.arange(n) * 0.1
    assert t[9] < t[-1] - 5.0  # the rounding this test is about
    k_idx = np.arange(n)
    om_x = np.where(k_idx >= 9, 2e-4 * (n - 1 - k_idx), 1.0)
    tr = {c: np.zeros(n) for c in COLUMNS} | {"t": t, "om_x": om_x}
    acc = metrics.RunningMetrics(eps_f=0.3, motion=STILL, duration=5.9, t_settle=3.0)
    for b in _blocks(tr, [7, 9, 10, 40]):
        acc.update(b)
    for m in (acc.summary(k=0.5), metrics.compute(tr, eps_f=0.3, k=0.5, motion=STILL, duration=5.9, t_settle=3.0)):
        assert m["rest_excursion"] == pytest.approx(0.01, abs=1e-12)
        assert m["rest_speed_max"] == pytest.approx(2e-3, rel=1e-9)
        assert m["at_rest"] is True


def test_rest_speed_is_the_peak_speed_over_the_window():
    """In the last 5 s (k >= 250) om_y moves at 1 mm/s, then at 4 mm/s: rest_speed_max = 0.004 (numpy's max over the
    window's finite differences gives the same); the 5 m/s jump before the window does not count."""
    k_idx = np.arange(N)
    step = np.where(k_idx <= 275, 1e-4, 4e-4) * (k_idx > 250)
    om_y = np.where(k_idx >= 250, np.cumsum(step), -0.5)
    m = compute(traj(om_y=om_y))
    t = np.arange(N) * DT
    speed = np.abs(np.diff(om_y[250:])) / np.diff(t[250:])
    assert m["rest_speed_max"] == pytest.approx(0.004, rel=1e-9)
    assert m["rest_speed_max"] == pytest.approx(np.max(speed), rel=1e-12)


def test_two_rows_five_seconds_apart_decide_the_rest():
    """A window of two rows (t = 0 and 5 s) is enough: excursion 0.01 (om_x 0.01 -> 0), speed 0.01 / 5 m/s."""
    tr = {c: np.zeros(2) for c in COLUMNS} | {"t": np.array([0.0, 5.0]), "om_x": np.array([0.01, 0.0])}
    m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=STILL, duration=5.0, t_settle=2.5)
    assert m["rest_excursion"] == pytest.approx(0.01, abs=1e-15)
    assert m["rest_speed_max"] == pytest.approx(0.002, rel=1e-12)
    assert m["at_rest"] is True


def test_an_excursion_equal_to_the_rest_radius_is_at_rest():
    """at_rest iff the excursion <= REST_RADIUS (inclusive): om_x = 0.02 at one row of the window, final pose 0,
    theta 0: the SE(2) distance is sqrt(0.02^2) = 0.02 exactly (a correctly rounded square root)."""
    k_idx = np.arange(N)
    m = compute(traj(om_x=np.where(k_idx == 260, metrics.REST_RADIUS, 0.0)))
    assert m["rest_excursion"] == metrics.REST_RADIUS
    assert m["at_rest"] is True


def test_gamma1_floor_is_inclusive():
    """The ratio is taken where ||g|| >= 0.1 eps_f: ||g|| exactly at the floor (g_x = 0.1 eps_f, sqrt(x^2) = x)
    counts; g_hat_x = g_x / 2 gives ||g_tilde|| / ||g|| = 0.5."""
    floor = metrics.GAMMA1_FLOOR_FRAC * 0.3
    m = compute(traj(g_x=floor, ghat_x=0.5 * floor), eps_f=0.3)
    assert m["gamma1_observed"] == pytest.approx(0.5, abs=1e-15)
    assert m["gamma1_whole_run"] == pytest.approx(0.5, abs=1e-15)


def test_summary_defaults_one_row_and_no_row():
    """summary without est_noise: 0 (an exact sensor, as compute); one row is a run (its values are the final ones,
    its error the rms); no row is refused."""
    acc = metrics.RunningMetrics(eps_f=0.3, motion=STILL, duration=1.0, t_settle=0.0)
    with pytest.raises(ValueError):
        acc.summary(k=0.5)
    row = {c: np.zeros(1) for c in COLUMNS} | {"g_x": np.array([0.4]), "ghat_x": np.array([0.1])}
    acc.update(row)
    m = acc.summary(k=0.5)
    assert m["theory"]["est_noise"] == 0.0
    assert m["final_norm_g"] == pytest.approx(0.4, abs=1e-15)
    assert m["est_error_rms"] == pytest.approx(0.3, abs=1e-15) and m["est_error_max"] == pytest.approx(0.3, abs=1e-15)
    assert m["rest_excursion"] is None and m["at_rest"] is False


def test_count_statuses():
    """counts of pass / fail / not_evaluated over checks whose statuses are known (an old file's ``passed``)."""
    P, F, NE = metrics.PASS, metrics.FAIL, metrics.NOT_EVALUATED
    checks = [{"status": P}, {"status": F}, {"status": P}, {"passed": True}, {"passed": False}, {"status": NE}]
    assert metrics.count_statuses(checks) == {P: 3, F: 2, NE: 1}
    assert metrics.count_statuses([{"status": P}]) == {P: 1, F: 0, NE: 0}
    assert metrics.count_statuses([]) == {P: 0, F: 0, NE: 0}


def _synthetic_metrics(duration, t_settle, rate=10.0):
    """Metrics of a synthetic run at ``rate`` [Hz] that ends at its duration (t = k / rate, as the loop's), g = 0.1,
    still target."""
    n = int(round(duration * rate)) + 1
    tr = {c: np.zeros(n) for c in COLUMNS} | {"t": np.arange(n) * (1.0 / rate), "g_x": np.full(n, 0.1)}
    m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=STILL, duration=duration, t_settle=t_settle)
    return m | {"sim_s": float(tr["t"][-1])}


@pytest.mark.parametrize(
    "duration, rate",
    [(9.9, 10.0), (10.0, 10.0), (10.1, 10.0), (4.9, 10.0), (5.0, 10.0), (5.0, 249.0)],
)
def test_unevaluable_checks_are_those_the_run_does_not_evaluate(duration, rate):
    """What unevaluable_checks says before a run is what run_checks reports on it: max_norm_g_after from t = 10
    has the last sample of a run of 10 s (t >= t_settle), segments_max_norm_g needs a segment that goes on past
    10 s, at_rest and rest_excursion a run of 5 s (at 249 Hz the 5 s run ends at 1245 / 249 = 5 - 9e-16 s)."""
    exp = scenario.Expect(
        max_norm_g_after={"t": 10, "le": 1.0},
        segments_max_norm_g={"le": 1.0},
        at_rest=True,
        rest_excursion={"le": 0.02},
        final_norm_g={"le": 1.0},
    )
    checks = metrics.run_checks(exp, _synthetic_metrics(duration, t_settle=10.0, rate=rate))
    not_evaluated = {c["name"].split("(")[0] for c in checks if c["status"] == metrics.NOT_EVALUATED}
    assert all(c["status"] == metrics.PASS for c in checks if c["name"].split("(")[0] not in not_evaluated)
    lines = metrics.unevaluable_checks(exp, duration)
    predicted = {name for line in lines for name in line.split(":")[0].split(" and ")}
    assert predicted == not_evaluated, lines
    want = {9.9: {"max_norm_g_after", "segments_max_norm_g"}, 10.0: {"segments_max_norm_g"}, 10.1: set()}
    want |= {4.9: {"max_norm_g_after", "segments_max_norm_g", "at_rest", "rest_excursion"}}
    want |= {5.0: {"max_norm_g_after", "segments_max_norm_g"}}
    assert not_evaluated == want[duration]


def test_unevaluable_checks_lines():
    """One line per reason, naming the checks: late checks first (segments with max_norm_g_after when both are
    set), then the rest checks; checks that are not set are not named."""
    late = metrics.unevaluable_checks(scenario.Expect(max_norm_g_after={"t": 20, "le": 1.0}), 10.0)
    assert late == ["max_norm_g_after: the run lasts 10 s and the check starts at t = 20 s"]
    both = scenario.Expect(max_norm_g_after={"t": 20, "le": 1.0}, segments_max_norm_g={"le": 1.0})
    assert metrics.unevaluable_checks(both, 10.0) == [
        "max_norm_g_after and segments_max_norm_g: the run lasts 10 s and the check starts at t = 20 s"
    ]
    assert metrics.unevaluable_checks(both, 30.0) == []
    # a short run: only the checks that are set are named
    assert metrics.unevaluable_checks(scenario.Expect(final_norm_g={"le": 1.0}), 3.0) == []
    (line,) = metrics.unevaluable_checks(scenario.Expect(rest_excursion={"le": 0.02}), 3.0)
    assert line.startswith("rest_excursion: needs the last 5 s")
    assert metrics.unevaluable_checks(scenario.Expect(at_rest=True), 30.0) == []


def test_a_bound_needing_unmeasured_quantities_is_not_evaluated():
    """not_evaluated when the only unknown names of a bound are run-measured ones (gamma1_observed, est_noise), alone
    or both; the reason names exactly those the bound uses and the run did not measure (eps_f is known; the
    a-priori names it does not use do not count)."""
    m = {"theory": {"eps_f": 0.3, "gamma1_observed": None, "est_noise": None}, "final_norm_g": 0.1, "sim_s": 3.0}
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f / (1 - gamma1_observed)"}), m)
    assert c["status"] == metrics.NOT_EVALUATED
    assert c["reason"] == "the bound needs gamma1_observed, not measured on this run (the run ends at 3 s)"
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f + est_noise + gamma1_observed"}), m)
    assert c["status"] == metrics.NOT_EVALUATED
    assert c["reason"].startswith("the bound needs est_noise, gamma1_observed, not measured")
    # with the quantities measured the same bounds are evaluated
    m["theory"] |= {"gamma1_observed": 0.5, "est_noise": 0.01}
    (c,) = metrics.run_checks(scenario.Expect(final_norm_g={"le": "eps_f / (1 - gamma1_observed)"}), m)
    assert c["status"] == metrics.PASS and c["bound"] == pytest.approx(0.6)


def test_segment_checks_take_the_segments_measured_past_the_settle_time():
    """segments_max_norm_g: one check per segment that has samples after the settle time and goes on past it; a
    segment ending at the settle time (the last one keeps t = 10, a run of 10 s) or without samples after it (an
    interrupted run that ended at 15 s) has none."""
    motion = SegmentsMotion.from_untils([(10, (0.2, 0.0, 0.0)), (20, (0.0, 0.2, 0.0))])
    exp = scenario.Expect(segments_max_norm_g={"le": 1.0}, max_norm_g_after={"t": 12, "le": 1.0})
    n = 151  # t = 0 .. 15 s of a 30 s run
    tr = {c: np.zeros(n) for c in COLUMNS} | {"t": np.arange(n) * 0.1, "g_x": np.full(n, 0.4)}
    m = metrics.compute(tr, eps_f=0.3, k=0.5, motion=motion, duration=30.0, t_settle=12.0) | {"sim_s": 15.0}
    assert [s["max_norm_g_after_settle"] for s in m["segments"]] == [None, 0.4, None]
    checks = metrics.run_checks(exp, m)
    assert [(c["name"], c["status"]) for c in checks] == [
        ("max_norm_g_after(t>=12)", metrics.PASS),
        ("segment[10,20].max_norm_g", metrics.PASS),
    ]
    # a run of 10 s with t_settle = 10: the one segment [0, 10] has its last sample after, but nothing past 10 s
    m = _synthetic_metrics(10.0, t_settle=10.0)
    assert m["segments"][0]["max_norm_g_after_settle"] == 0.1
    (c,) = metrics.run_checks(scenario.Expect(segments_max_norm_g={"le": 1.0}), m)
    assert (c["name"], c["status"]) == ("segments_max_norm_g", metrics.NOT_EVALUATED)


def test_at_rest_and_detection_checks_give_a_reason_when_they_fail_only():
    """at_rest (== its expected value) and the detection error (median, max <= their limits): a passed check has no
    reason, a failed one says why ("differs", "value > bound")."""
    m = {
        "theory": {},
        "at_rest": True,
        "rest_excursion": 0.01,
        "detection_error_px": {"median": 0.2, "max": 3.0},
        "segments": [],
    }
    exp = scenario.Expect(at_rest=True, detection_error_px={"median_le": 0.5, "max_le": 1.0})
    got = {c["name"]: (c["status"], c.get("reason")) for c in metrics.run_checks(exp, m)}
    assert got == {
        "at_rest": (metrics.PASS, None),
        "detection_error_px.median": (metrics.PASS, None),
        "detection_error_px.max": (metrics.FAIL, "value > bound"),
    }
    (c,) = metrics.run_checks(scenario.Expect(at_rest=False), m)
    assert (c["status"], c["reason"]) == (metrics.FAIL, "differs")


def _run_metrics(traj_or_acc, **kw):
    scn = scenario.Scenario(name="x", duration=30.0)
    args = {
        "est_noise": 0.0,
        "wall_s": 4.0,
        "error": None,
        "interrupted": False,
        "detection_errors_px": [],
        "detections_lost": 0,
        "saturated_steps": 0,
        "estimator_failures": 0,
        "simulator_warnings": {},
        "calibration": None,
        "events": [],
    }
    return metrics.run_metrics(scn, traj_or_acc, {"eps_f": 0.3, "k": 0.5}, STILL, **(args | kw))


def test_run_metrics_counters_detection_and_a_run_without_steps():
    """sim_s is the last row's time (0 without a row), real_time_factor = sim_s / wall_s (None for wall_s = 0), the
    detection error's median and max are those of the samples; a run without a step has its trajectory metrics
    null and no checks; a run stopped before its loop (stopped_metrics) has sim_s 0, zero counters."""
    m = _run_metrics(traj(), detection_errors_px=[0.5, 2.0, 1.0])
    assert m["sim_s"] == 30.0 and m["real_time_factor"] == pytest.approx(7.5)
    assert m["detection_error_px"] == {"median": 1.0, "max": 2.0, "samples": 3}
    assert _run_metrics(traj(), wall_s=0.0)["real_time_factor"] is None
    empty = metrics.RunningMetrics(eps_f=0.3, motion=STILL, duration=30.0, t_settle=15.0)
    m = _run_metrics(empty, wall_s=0.0)
    assert m["sim_s"] == 0.0 and m["real_time_factor"] is None and m["checks"] == []
    assert all(m[k] is None for k in metrics.TRAJECTORY_KEYS if k not in ("eps_f", "segments"))
    s = metrics.stopped_metrics(scenario.Scenario(name="x"), error="boom", interrupted=True, stage="build", wall_s=1.5)
    assert (s["sim_s"], s["detections_lost"], s["saturated_steps"], s["checks"]) == (0.0, 0, 0, [])
    assert s["real_time_factor"] is None and s["stopped_in"] == "build" and s["wall_s"] == 1.5
