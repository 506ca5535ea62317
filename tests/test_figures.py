"""The run figure (paper layout) and the multi-run report."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from tfservo import se2
from tfservo.figures import plot_run
from tfservo.report import build_report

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


def write_run(root: Path, name: str, passed: bool, with_figure: bool = True) -> Path:
    d = root / name
    d.mkdir()
    metrics = {
        "scenario": name,
        "backend": "kinematic",
        "eps_f": 0.3,
        "max_norm_g_after": 0.41,
        "final_norm_g": 0.05,
        "final_norm_zhat": 0.01,
        "at_rest": True,
        "est_error_max": 0.9,
        "est_error_rms": 0.2,
        "gamma1_observed": 0.7,
        "wall_s": 1.5,
        "real_time_factor": 60.0,
        "checks": [{"name": "final_norm_zhat", "value": 0.01, "bound": 0.02, "passed": passed}],
    }
    (d / "metrics.json").write_text(json.dumps(metrics))
    if with_figure:
        plot_run(synthetic_traj(60), d / "figure.png", title=name, eps_f=0.3)
    return d


@pytest.fixture()
def runs(tmp_path) -> list[Path]:
    root = tmp_path / "runs"
    root.mkdir()
    dirs = [write_run(root, "fig3_fixed", True), write_run(root, "fig5_moving", False, with_figure=False)]
    broken = root / "broken_run"
    broken.mkdir()  # no metrics.json at all
    return [*dirs, broken]


def test_html_report_has_each_scenario_row_and_embedded_figures(runs, tmp_path):
    out = build_report(runs, tmp_path / "report.html")
    text = out.read_text()
    rows = re.findall(r"<tr><td>([^<]+)</td>", text.split("</thead>")[1].split("</table>")[0])
    assert rows == ["fig3_fixed", "fig5_moving", "broken_run"]
    assert text.count("data:image/png;base64,") == 1  # self-contained; the run without a figure says so
    assert "no figure.png" in text and "FAIL" in text and "no metrics" in text
    assert "0.41" in text and "60.00" in text


def test_markdown_report_links_figures_relative_to_the_report(runs, tmp_path):
    out = build_report(runs, tmp_path / "report.md")
    text = out.read_text()
    for name in ("fig3_fixed", "fig5_moving", "broken_run"):
        assert re.search(rf"^\| {name} \|", text, re.M)
    assert "](runs/fig3_fixed/figure.png)" in text
    assert (out.parent / "runs/fig3_fixed/figure.png").is_file()


def test_report_rejects_other_suffixes(runs, tmp_path):
    with pytest.raises(ValueError, match=r"\.html or \.md"):
        build_report(runs, tmp_path / "report.txt")
