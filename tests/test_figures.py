"""The run figure (paper layout): what it draws, what its legend says, no warnings."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS

import tfservo
from tfservo.apps import figures, style
from tfservo.apps.figures import BoundLine, plot_run, render_run
from tfservo.laws import se2

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic_traj(n: int = 600, dt: float = 1.0 / 30.0) -> dict[str, np.ndarray]:
    """Columns of trajectory.csv for a robot converging on a reference that moves on [5, 10) s."""
    t = np.arange(n) * dt
    c_r = np.where((t >= 5.0) & (t < 10.0), 1.0, 0.0)[:, None] * np.array([0.2, 0.0, 0.1])
    g_or = np.zeros((n, 3))
    for i in range(1, n):
        g_or[i] = se2.compose(g_or[i - 1], se2.exp(dt * c_r[i - 1]))
    k = np.exp(-t / 3.0)[:, None]
    g = k * np.array([-1.0, 0.6, 0.3]) + 0.02 * np.sin(t)[:, None]
    ghat = 1.2 * g
    g_om = se2.compose(g_or, g)
    traj = {"t": t, "norm_g": se2.norm(g), "norm_zhat": se2.norm(0.9 * ghat)}
    for name, arr in (("g", g), ("ghat", ghat), ("om", g_om), ("or", g_or)):
        for j, ax in enumerate(("x", "y", "theta")):
            traj[f"{name}_{ax}"] = arr[:, j]
    return traj


SEGMENTS = [{"t0": 0.0, "t1": 5.0, "c_r": [0.0, 0.0, 0.0]}, {"t0": 5.0, "t1": 10.0, "c_r": [0.2, 0.0, 0.1]}]


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plot_run_writes_a_sane_png(tmp_path):
    out = plot_run(
        synthetic_traj(),
        tmp_path / "sub" / "figure.png",
        title="synthetic",
        eps_f=0.3,
        bound=0.45,
        segments=SEGMENTS,
    )
    assert out == tmp_path / "sub" / "figure.png"
    w, h = png_size(out)
    assert 600 <= w <= 2000 and 800 <= h <= 2500 and h > w  # two stacked panels, portrait
    assert 20_000 < out.stat().st_size < 2_000_000


def test_plot_run_tolerates_nan_estimates_and_no_bound(tmp_path):
    traj = synthetic_traj(90)
    traj["ghat_x"] = np.full(90, np.nan)  # e.g. while the Jacobians are being calibrated
    del traj["norm_zhat"]
    png_size(plot_run(traj, tmp_path / "figure.png", title="nan", eps_f=0.3))


def legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def test_short_title_and_tick_step():
    d = "Paper Fig. 5 - model-free estimate, pan control (k_s = 3), target moving with the c_r of section V-B."
    assert figures.short_title(d).replace("\n", " ") == d.rstrip(".")  # "Fig." ends no sentence
    assert figures.short_title("One. Two") == "One"
    long = "word " * 60
    t = figures.short_title(long)
    assert t.endswith("…") and len(t) <= figures.TITLE_MAX_CHARS + 2 and max(map(len, t.split("\n"))) <= 72
    assert figures._tick_step(90) == 10 and figures._tick_step(10) == 2 and figures._tick_step(600) == 120


def test_bounds_named_as_in_the_recording_and_a_not_evaluated_check_keeps_its_line():
    note = "not evaluated (the run ends at 3 s, before t = 30 s)"
    fig = render_run(
        synthetic_traj(90),
        title="t",
        eps_f=0.3,
        bound=0.8,
        lines=[BoundLine(style.BOUND_CHECK, 0.45, 30.0, note), BoundLine(style.BOUND_IDEAL, None, 0.0, "none")],
    )
    ax_n = fig.axes[0]
    texts = legend_texts(ax_n)
    assert texts[:2] == [style.NORM_G.label, style.NORM_ZHAT.label]
    assert f"{style.EPS_F.label} = 0.3" in texts
    assert f"{style.BOUND_CHECK.label} = 0.45 (t ≥ 30 s): {note}" in texts
    assert f"{style.BOUND_IDEAL.label}: none" in texts  # no value: named, not dropped
    assert f"{style.BOUND_OBSERVED_G1.label} = 0.8" in texts
    # each bound is a dashed line in its style's colour; the check starting after the 3 s run is drawn over it all
    drawn = {c.get_label(): c for c in ax_n.collections if c.get_label() in texts}
    check = drawn[f"{style.BOUND_CHECK.label} = 0.45 (t ≥ 30 s): {note}"]
    (seg,) = check.get_segments()
    assert seg[0][0] == 0.0 and seg[1][0] == pytest.approx(89 / 30) and seg[0][1] == 0.45
    assert check.get_linestyle()[0][1] is not None  # dashed
    assert tuple(round(255 * c) for c in check.get_color()[0][:3]) == style.BOUND_CHECK.rgb


def test_fixed_target_legend_has_no_reference_line_and_both_paths_have_start_markers():
    traj = synthetic_traj(300)
    for k in ("or_x", "or_y", "or_theta"):
        traj[k] = np.zeros(300)  # a fixed target: the reference never moves
    fig = render_run(traj, title="t", eps_f=0.3, caption="fig3 · kinematic · 10 s")
    ax_p = fig.axes[-1]
    texts = legend_texts(ax_p)
    assert style.REFERENCE.label not in texts and "reference F_r (fixed target)" in texts
    assert {"start", "end", "robot heading θ (arrows)", "time ticks every 2 s"} <= set(texts)
    starts = [ln for ln in ax_p.lines if ln.get_marker() == "o" and ln.get_mfc() == "white"]
    assert {ln.get_color() for ln in starts} >= {style.NORM_G.hex, style.NORM_ZHAT.hex}  # actual and estimated
    est_start = next(ln for ln in starts if ln.get_color() == style.NORM_ZHAT.hex)
    g_est = tfservo.laws.se2.compose(
        np.zeros(3), np.array([traj["ghat_x"][0], traj["ghat_y"][0], traj["ghat_theta"][0]])
    )
    assert np.allclose(np.ravel(est_start.get_data()), g_est[:2])
    ticks = [a.get_text() for a in ax_p.texts]
    assert ticks[:4] == ["2 s", "4 s", "6 s", "8 s"]
    assert fig.get_supxlabel() == "fig3 · kinematic · 10 s"
    moving = render_run(synthetic_traj(300), title="t", eps_f=0.3)
    assert style.REFERENCE.label in legend_texts(moving.axes[-1])


def test_pan_panel_and_no_warnings(tmp_path):
    traj = synthetic_traj(300)
    traj["xi"], traj["s_m"] = 0.3 * np.sin(traj["t"]), 0.01 * np.cos(traj["t"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. the tight_layout warning some runs used to print
        fig = render_run(traj, title="a long title " * 8, eps_f=0.3, pan=True, caption="x " * 100)
        fig.savefig(tmp_path / "f.png", dpi=60)
    assert len(fig.axes) == 4  # norms, xi (and its s_2 twin), plane
    ax_x = fig.axes[1]
    assert np.allclose(ax_x.lines[0].get_ydata(), traj["xi"]) and ax_x.get_ylabel() == "ξ [rad]"
    assert np.allclose(fig.axes[3].lines[0].get_ydata(), traj["s_m"])
    assert len(render_run(traj, title="t", eps_f=0.3).axes) == 2


def test_figure_of_a_short_real_run(tmp_path):
    """A real run's figure.png: the description as title, parameters in the caption, the check not evaluated."""
    scn = tfservo.load_scenario(SCENARIOS / "fig4_pan_fixed_target.yaml", overrides=["duration=4"])
    res = tfservo.build(scn, log=lambda s: None).run()
    kw = figures.figure_kwargs(scn, res.metrics)
    assert kw["title"].startswith("Paper Fig. 4") and kw["pan"]
    cap = kw["caption"]
    for part in ("fig4_pan_fixed_target", "kinematic", "4 s", "estimator model_free", "ε = 0.3", "K = -0.5 I"):
        assert part in cap, part
    (check,) = kw["lines"]
    assert check.style is style.BOUND_CHECK and check.note.startswith("not evaluated (the run ends at 4 s")
    out = figures.plot_result(res, tmp_path / "figure.png")
    assert png_size(out)[1] > png_size(out)[0]
