"""The multi-run report (report.html / .md), run.json and the CLI's help text."""

import argparse
import json
import re
from pathlib import Path

import pytest
from conftest import SCENARIOS
from test_figures import synthetic_traj

import tfservo
from tfservo.apps import cli
from tfservo.apps.figures import plot_run
from tfservo.apps.report import FIGURE_WIDTH_PX, build_report, run_row
from tfservo.runner import runinfo

PASS_CHECK = {"name": "final_norm_zhat", "value": 0.01, "bound": 0.02, "status": "pass", "passed": True}
FAIL_CHECK = {"name": "final_norm_g", "value": 0.3, "bound": 0.2, "status": "fail", "passed": False}
NE_CHECK = {
    "name": "max_norm_g_after(t>=20)",
    "value": None,
    "bound": 0.45,
    "status": "not_evaluated",
    "passed": None,
    "reason": "the run ends at 10 s, before t = 20 s",
}


def write_run(root: Path, dirname: str, checks: list[dict], overrides=(), with_figure: bool = True) -> Path:
    """A run directory as tfservo run writes it (metrics.json, run.json, figure.png, recording.rrd)."""
    d = root / dirname
    d.mkdir(parents=True)
    metrics = {
        "scenario": "fig5_pan_moving_target",
        "backend": "kinematic",
        "eps_f": 0.3,
        "max_norm_g_after": {"t": 20.0, "value": 0.41},
        "final_norm_zhat": 0.01,
        "at_rest": True,
        "sim_s": 10.0 if overrides else 90.0,
        "wall_s": 1.5,
        "checks": checks,
    }
    (d / "metrics.json").write_text(json.dumps(metrics))
    info = {"scenario": "fig5_pan_moving_target", "overrides": list(overrides), "backend": "kinematic"}
    info |= {
        "duration_s": 10.0 if overrides else 90.0,
        "tfservo_version": "9.9.9",
        "started_at": "2026-01-02T03:04:05Z",
    }
    (d / "run.json").write_text(json.dumps(info))
    (d / "recording.rrd").write_bytes(b"")
    if with_figure:
        plot_run(synthetic_traj(60), d / "figure.png", title=dirname, eps_f=0.3)
    return d


@pytest.fixture()
def runs(tmp_path) -> list[Path]:
    root = tmp_path / "runs"
    full = write_run(root, "fig5", [PASS_CHECK])
    short = write_run(root, "fig5_short", [PASS_CHECK, NE_CHECK], overrides=["duration=10"])
    bad = write_run(root, "fig5_bad", [FAIL_CHECK, NE_CHECK], with_figure=False)
    broken = root / "broken_run"
    broken.mkdir()  # no metrics.json at all
    return [full, short, bad, broken]


def _tbody_rows(text: str) -> list[str]:
    return re.findall(r"<tr>(.*?)</tr>", text.split("<tbody>")[1].split("</tbody>")[0])


def test_html_report_one_row_per_directory_with_status_overrides_version_and_links(runs, tmp_path):
    out = build_report(runs, tmp_path / "report.html")
    text = out.read_text()
    rows = _tbody_rows(text)
    assert [re.search(r'class="dir"[^>]*>([^<]+)<', r).group(1) for r in rows] == [
        "fig5",
        "fig5_short",
        "fig5_bad",
        "broken_run",
    ]
    status = [re.findall(r"<td[^>]*>([^<]*)</td>", r)[0] for r in rows]
    assert status == ["pass", "not evaluated", "fail", "no metrics"]
    assert "<code>duration=10</code>" in rows[1] and "<code>" not in rows[0]  # one scenario, two runs: told apart
    assert "10 of 90 s" not in rows[1] and ">10 s<" in rows[1] and ">90 s<" in rows[0]
    assert "9.9.9" in rows[0] and "2026-01-02 03:04:05" in rows[0]
    assert "1 pass · 0 fail · 1 N/E" in rows[1] and "0 pass · 1 fail · 1 N/E" in rows[2]
    for name in ("recording.rrd", "metrics.json", "figure.png"):
        assert f'href="./runs/fig5/{name}"' in rows[0]  # relative to the report's folder (./: no scheme)
    assert "runs/fig5_bad/figure.png" not in text and "no figure.png in" in text
    summary = re.search(r'<p class="summary">(.*?)</p>', text).group(1)
    assert re.sub("<[^>]+>", "", summary) == (
        "4 runs: 1 pass1 fail1 not evaluated1 no metrics checks: 2 passed, 1 failed, 2 not evaluated"
    )
    assert text.count("data:image/png;base64,") == 2  # self-contained
    assert f"figure img {{ width: {FIGURE_WIDTH_PX}px; height: auto;" in text  # every figure at one scale
    assert "not evaluated: the run ends at 10 s, before t = 20 s" in text  # the check table says why


def test_run_row_labels_and_old_directories(runs, tmp_path):
    r = run_row(runs[1])
    assert r.status == "not evaluated" and r.overrides == ["duration=10"] and r.duration == "10 s"
    assert set(r.files) == {"recording", "metrics", "figure"}
    (runs[0] / "run.json").unlink()  # a run from before run.json: still a row, with what metrics.json says
    old = run_row(runs[0])
    assert old.info is None and old.overrides == [] and old.duration == "90 s" and old.backend == "kinematic"
    # two directories of the same name elsewhere: labelled by their path
    twin = write_run(tmp_path / "other", "fig5", [PASS_CHECK])
    text = build_report([runs[0], twin], tmp_path / "r.html").read_text()
    labels = [re.search(r'class="dir"[^>]*>([^<]+)<', r).group(1) for r in _tbody_rows(text)]
    assert labels == [str(runs[0]), str(twin)]


def test_markdown_report_links_figures_relative_to_the_report(runs, tmp_path):
    out = build_report(runs, tmp_path / "report.md")
    text = out.read_text()
    for name in ("fig5", "fig5_short", "fig5_bad", "broken_run"):
        assert re.search(rf"^\| {name} \|", text, re.M)
    assert "](./runs/fig5/figure.png)" in text and "[recording](./runs/fig5/recording.rrd)" in text
    assert "| fig5_short | fig5_pan_moving_target | not evaluated | 1/0/1 | duration=10 |" in text
    assert "4 runs: 1 pass, 1 fail, 1 not evaluated, 1 no metrics; checks: 2 passed, 1 failed, 2 not evaluated" in text
    assert (out.parent / "runs/fig5/figure.png").is_file()


def test_report_rejects_other_suffixes(runs, tmp_path):
    with pytest.raises(ValueError, match=r"\.html or \.md"):
        build_report(runs, tmp_path / "report.txt")


def test_run_json_keeps_the_overrides(tmp_path):
    scn = tfservo.load_scenario(SCENARIOS / "fig3_fixed_pan_fixed_target.yaml", ["duration=2", "seed=3"], ci=True)
    info = json.loads(runinfo.write(tmp_path, scn).read_text())
    assert info["overrides"] == ["duration=2", "seed=3"] and info["ci"] is True and info["duration_s"] == 2.0
    assert info["tfservo_version"] == tfservo.__version__ and re.fullmatch(
        r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", info["started_at"]
    )
    assert info["source"].endswith("fig3_fixed_pan_fixed_target.yaml") and runinfo.read(tmp_path) == info
    assert runinfo.read(tmp_path / "nowhere") is None


def test_every_cli_argument_has_help():
    parser = cli.build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert {"run", "check", "analyze", "report", "sweep"} <= set(subs.choices)
    missing = [
        f"{name} {a.dest}"
        for name, sp in subs.choices.items()
        for a in sp._actions
        if not isinstance(a, argparse._HelpAction) and not (a.help and a.help.strip())
    ]
    assert missing == []
    assert "--strict" in subs.choices["run"].format_help() and "--strict" in subs.choices["check"].format_help()
