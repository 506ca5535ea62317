"""Transverse function (Def. III.1, eq. 10), eq. (11), the controller (12, 13, 16) and ideal closed loops."""

import numpy as np
import pytest
from conftest import SCENARIOS, assert_close, run
from hypothesis import given, settings
from hypothesis import strategies as st

from tfservo.laws import se2
from tfservo.laws.transverse import NotTransverseError, TransverseFunction
from tfservo.parts import control
from tfservo.runner import scenario

TF = TransverseFunction(0.3, 1.0)


def test_eps_f_is_the_max_of_f():
    a = np.linspace(-np.pi, np.pi, 200001)
    dense = se2.norm(TF.f(a)).max()
    assert dense <= TF.eps_f + 1e-12
    assert TF.eps_f - dense < 1e-9
    assert 0.3 <= TF.eps_f < 0.31  # |f_x| reaches eps = 0.3 at alpha = pi/2


@given(st.floats(-np.pi, np.pi))
def test_df_and_A(alpha):
    h = 1e-6
    assert_close(TF.df(alpha), (TF.f(alpha + h) - TF.f(alpha - h)) / (2 * h), 1e-8)
    assert_close(se2.X(TF.f(alpha)) @ TF.A(alpha), TF.df(alpha), "tight")  # Remark III.1


def test_transversality():
    assert TF.sigma_min > 0.01
    C_bar = TF.C_bar(np.linspace(-np.pi, np.pi, 100))
    assert np.all(np.abs(np.linalg.det(C_bar)) > 1e-4)  # rank three everywhere (eq. 9)
    for bad in [(0.0, 1.0), (0.3, -1.0), (-0.1, 1.0)]:
        with pytest.raises(NotTransverseError, match="epsilon"):
            TransverseFunction(*bad)
    with pytest.raises(NotTransverseError, match="singular"):
        TransverseFunction(1e-4, 1e-4)  # sigma_min ~ eps^2 eta: numerically singular


@given(st.floats(-np.pi, np.pi), st.floats(-2, 2), st.floats(-2, 2), st.floats(-1, 1))
@settings(max_examples=50)
def test_eq11_against_finite_differences(alpha, v1, v2, adot):
    """z = g f(alpha)^-1 along eq. (6) and alpha_dot: z_dot = X(z) Ad(f) (C_bar v_bar - Ad(g^-1) c_r), eq. (11)."""
    g = np.array([0.4, -0.3, 0.2])
    c_r = np.array([0.1, 0.2, -0.3])
    v, h = np.array([v1, v2]), 1e-6

    def z_at(t):
        # first-order motion of g along eq. (6), and of alpha
        gt = g + t * se2.tracking_error_rate(g, v, c_r)
        return se2.compose(gt, se2.inverse(TF.f(alpha + t * adot)))

    num = (z_at(h) - z_at(-h)) / (2 * h)
    z = z_at(0.0)
    vbar = np.array([v1, v2, adot])
    pred = se2.X(z) @ se2.Ad(TF.f(alpha)) @ (TF.C_bar(alpha) @ vbar - se2.Ad(se2.inverse(g)) @ c_r)
    assert_close(num, pred, 1e-6)


def test_gain_matrix():
    assert_close(control.gain_matrix([-1, -2, -3]), np.diag([-1, -2, -3]), "exact")
    with pytest.raises(ValueError, match="Hurwitz"):
        control.gain_matrix([-1, 0.5, -1])
    assert control.decay_rate(np.diag([-0.5, -2, -1])) == 0.5


def test_control_makes_z_dot_equal_Kz():
    """With the true g and feed-forward, eq. (12)-(13) give z_dot = K z exactly (through eq. 11)."""
    K = np.diag([-0.5, -0.7, -0.9])
    ctrl = control.TFController(TF, K, alpha=0.7)
    g, c_r = np.array([0.5, 0.2, -0.4]), np.array([0.2, 0.1, 0.05])
    out = ctrl.command(g, c_r)
    z = out.z_hat
    zdot = (
        se2.X(z) @ se2.Ad(TF.f(0.7)) @ (TF.C_bar(0.7) @ [out.v1, out.v2, out.alpha_dot] - se2.Ad(se2.inverse(g)) @ c_r)
    )
    assert_close(zdot, K @ z, "tight")


def test_saturation_scales_v_bar_and_counts():
    """Saturation scales (v1, v2, alpha_dot) by one factor: z_dot stays parallel to K z (eq. 11)."""
    K = np.diag([-5.0] * 3)
    free = control.TFController(TF, K).command(np.array([-2.0, 1.0, 0.5]))
    ctrl = control.TFController(TF, K, saturation=control.Saturation(v1_max=0.1, v2_max=0.2))
    out = ctrl.step(np.array([-2.0, 1.0, 0.5]), 0.01)
    assert out.saturated and abs(out.v1) <= 0.1 + 1e-12 and abs(out.v2) <= 0.2 + 1e-12
    sigma = out.v1 / free.v1
    assert 0 < sigma < 1
    assert_close([out.v2, out.alpha_dot], [sigma * free.v2, sigma * free.alpha_dot], "tight")
    assert (
        not control.TFController(TF, K, saturation=control.Saturation(v1_max=100.0, v2_max=100.0))
        .command(np.array([-2.0, 1, 0.5]))
        .saturated
    )


def _ideal(rate_hz=30.0, **over):
    sets = [f"controller.rate_hz={rate_hz}", f"camera.rate_hz={rate_hz}", "recording.figure=false"]
    sets += [f"{k}={v}" for k, v in over.items()]
    return sets


def test_ideal_run_z_decays_exponentially():
    """Prop. III.1: z_dot = K z, so z(t) = e^{-k t} z(0) componentwise; at 1 kHz the zero-order hold error is
    O(k dt) relative."""
    scn = scenario.load(SCENARIOS / "ideal_true_fixed_target.yaml", overrides=_ideal(1000.0, duration=10))
    res = run(scn)
    tr = res.trajectory
    z = np.stack([tr["zhat_x"], tr["zhat_y"], tr["zhat_theta"]], -1)
    pred = np.exp(-0.5 * tr["t"])[:, None] * z[0]
    err = np.abs(z - pred).max(axis=1)
    assert np.all(err <= 2e-3 * np.abs(z[0]).max()), err.max()
    assert_close(tr["norm_zhat"][-1], np.exp(-5.0) * tr["norm_zhat"][0], 1e-3 * tr["norm_zhat"][0])


def test_ideal_fixed_target_comes_to_rest_within_eps_f():
    res = run(scenario.load(SCENARIOS / "ideal_true_fixed_target.yaml", overrides=_ideal()))
    m = res.metrics
    assert m["at_rest"]
    assert m["max_norm_g_after"]["value"] <= TF.eps_f + 1e-6
    assert m["final_norm_zhat"] < 1e-9


def test_ideal_moving_target_with_feedforward_excess_is_O_dt():
    """||g|| <= eps_f after the transient, up to the zero-order-hold lag of the feed-forward, which is O(dt):
    the excess over eps_f must shrink at least ~linearly when the control rate grows."""
    excess = []
    for rate in (30.0, 120.0):
        res = run(scenario.load(SCENARIOS / "ideal_true_moving_target_ff.yaml", overrides=_ideal(rate)))
        excess.append(max(res.metrics["max_norm_g_after"]["value"] - TF.eps_f, 0.0))
    assert excess[0] < 0.03  # the scenario's stated tolerance
    assert excess[1] < excess[0] / 3  # 4x the rate: at least 3x smaller (linear would be 4x)
    assert excess[1] < 0.005


@pytest.mark.parametrize(
    "sat, v1, v2",
    [
        (control.Saturation(v1_max=0.5), 0.5, None),  # the v1 box limit binds
        (control.Saturation(v2_max=0.3), None, 0.3),  # the v2 box limit binds
        (control.Saturation(wheel_speed_max=1.0, half_track=0.2), None, None),  # the rim-speed diamond binds
    ],
)
def test_each_saturation_limit_alone(sat, v1, v2):
    free = control.TFController(TF, np.diag([-5.0] * 3)).command(np.array([-2.0, 1.0, 0.5]))
    out = control.TFController(TF, np.diag([-5.0] * 3), saturation=sat).command(np.array([-2.0, 1.0, 0.5]))
    sigma = out.v1 / free.v1
    assert out.saturated and 0 < sigma < 1
    assert_close([out.v2, out.alpha_dot], [sigma * free.v2, sigma * free.alpha_dot], "tight")  # one factor
    if v1 is not None:
        assert_close(abs(out.v1), v1, "tight")
    if v2 is not None:
        assert_close(abs(out.v2), v2, "tight")
    if sat.wheel_speed_max is not None:
        assert_close(abs(out.v1) + 0.2 * abs(out.v2), 1.0, "tight")  # on the diamond's edge
    assert not control.Saturation(wheel_speed_max=1e3, half_track=0.2).scale(free.v1, free.v2) < 1.0
