"""Outputs and messages of contributed files (issue 17, causes 4, 7, 8, 10, 11; docs/threat_model.rst).

- Outputs never follow a planted link: ``error.log`` (of ``run``, ``check --out``, ``report``, and its fallback in
  the temporary directory), the lock of a run or sweep directory (a symlink, a hard link), ``trajectory.csv``.
- Stale temporaries (a writer killed mid-write) are removed at the next start: a sweep's, the suite's, a report's.
- Free text is drawn as written: ``$\\foo$`` or ``$x$`` in a description, a sweep's values, never mathtext.
- Messages cannot forge log lines: keys, values and file names have their control characters escaped, one line,
  no line starting with ``::`` (a GitHub Actions workflow command).
- Reports link only ``./``-prefixed quoted relative paths and escape what they copy (HTML and Markdown).

Each test fails on the code before these fixes. The CLI runs in-process (``cli.main``).
"""

from __future__ import annotations

import io
import os
import re
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, SCENARIOS
from test_figures import synthetic_traj

import tfservo
from tfservo.apps import cli, suite, sweep
from tfservo.apps.figures import render_run
from tfservo.apps.report import build_report
from tfservo.apps.sweep import execution
from tfservo.core.text import escape_control, one_line
from tfservo.runner import outputs, scenario
from tfservo.runner.outputs import LOCK_NAME, OutputError, RunDir
from tfservo.runner.trajectory import Trajectory

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"
FAST = ["--no-record", "--set", "recording.figure=false", "--set", "duration=0.5"]
#: An unknown key that, printed raw, ends the line, forges a workflow command and colours the terminal.
EVIL = "x\n::error file=x::pwned\x1b[31m"


def run_cli(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def fig4_text(**top) -> str:
    """The Fig. 4 scenario's YAML (no ci: block, 0.5 s) with top-level keys added or changed."""
    data = yaml.safe_load(FIG4.read_text())
    data.pop("ci", None)
    data["duration"] = 0.5
    data.update(top)
    return yaml.safe_dump(data, sort_keys=False)


def plant(link: Path, victims: Path) -> Path:
    """A symlink at ``link`` to a precious file in ``victims``; returns the victim."""
    victims.mkdir(exist_ok=True)
    victim = victims / f"victim-{link.name}"
    victim.write_text("precious")
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(victim)
    return victim


def assert_clean(text: str) -> None:
    """No raw control character, no line a CI runner reads as a workflow command."""
    assert "\x1b" not in text and "\r" not in text, text
    assert not [ln for ln in text.splitlines() if ln.lstrip().startswith("::")], text


# ------------------------------------------------------------------------------------- links (cause 4)
def _broken(*a, **k):
    raise ZeroDivisionError("planted")


def test_error_log_of_check_out_replaces_a_planted_symlink(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    victim = plant(out / "error.log", tmp_path / "victims")
    monkeypatch.setattr(suite, "run_suite", _broken)
    rc, _, err = run_cli(capsys, "check", FIG4, "--ci", "--out", out)
    assert rc == 3 and f"traceback in {out / 'error.log'}" in err, err
    assert victim.read_text() == "precious"
    log = out / "error.log"
    assert not log.is_symlink() and "ZeroDivisionError: planted" in log.read_text()


def test_error_log_of_report_replaces_a_planted_symlink(capsys, tmp_path, monkeypatch):
    from tfservo.apps import report

    run_dir = tmp_path / "run"
    assert run_cli(capsys, "run", FIG4, "--out", run_dir, *FAST)[0] == 0
    pages = tmp_path / "pages"
    victim = plant(pages / "error.log", tmp_path / "victims")
    monkeypatch.setattr(report, "build_report", _broken)
    rc, _, err = run_cli(capsys, "report", run_dir, "--out", pages / "r.html")
    assert rc == 3 and "traceback in" in err
    assert victim.read_text() == "precious" and not (pages / "error.log").is_symlink()
    assert "planted" in (pages / "error.log").read_text()


def test_error_log_in_the_temporary_directory_is_a_fresh_file(capsys, tmp_path, monkeypatch):
    """No --out known (the scenario could not even be read): the traceback goes to a new file in $TMPDIR, never
    to a name another user could plant a link at beforehand (``tfservo-error-<pid>.log``)."""
    from tfservo.apps import api

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    victim = plant(tmp_path / f"tfservo-error-{os.getpid()}.log", tmp_path / "victims")
    monkeypatch.setattr(api, "load_scenario", _broken)
    rc, _, err = run_cli(capsys, "run", FIG4, *FAST)
    assert rc == 3 and victim.read_text() == "precious"
    where = Path(re.search(r"traceback in (\S+)\)", err).group(1))
    assert where.parent == tmp_path and where.is_file() and not where.is_symlink() and "planted" in where.read_text()


def test_a_hard_linked_lock_is_refused_and_its_target_kept(tmp_path):
    out, victim = tmp_path / "out", tmp_path / "victim"
    out.mkdir()
    victim.write_text("precious")
    os.link(victim, out / LOCK_NAME)  # the lock is truncated on open: never another file's content
    with pytest.raises(OutputError, match="hard link"):
        RunDir(out).open()
    assert victim.read_text() == "precious"
    with pytest.raises(sweep.SweepError, match="hard link"):  # a sweep's folder is locked the same way
        sweep.run_sweep(_small_sweep(), out, workers=1, log=lambda s: None)
    assert victim.read_text() == "precious"


def test_a_fifo_as_the_lock_is_refused_without_blocking(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / LOCK_NAME)
    t0 = time.perf_counter()
    with pytest.raises(OutputError, match="not a regular file"):
        RunDir(out).open()
    assert time.perf_counter() - t0 < 2


def test_a_symlinked_run_directory_of_the_suite_or_parts_of_a_sweep_is_not_followed(tmp_path, capsys):
    victims = tmp_path / "victims"
    victims.mkdir()
    (victims / "metrics.json").write_text("precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / "ideal_true_fixed_target").symlink_to(victims)  # where the suite would clear and write that run
    rc = suite.run_suite([SCENARIOS / "ideal_true_fixed_target.yaml"], ci=True, out=out, log=print)
    assert rc == 2 and "a symlink is planted there" in capsys.readouterr().out
    assert sorted(p.name for p in victims.iterdir()) == ["metrics.json"]
    assert (victims / "metrics.json").read_text() == "precious"
    sw = tmp_path / "sw"
    sw.mkdir()
    (victims / ".precious.tmp").write_text("precious")
    (sw / "parts").symlink_to(victims)
    with pytest.raises(sweep.SweepError, match="symlink"):
        sweep.run_sweep(_small_sweep(), sw, workers=1, log=lambda s: None)
    assert (victims / ".precious.tmp").read_text() == "precious" and len(list(victims.iterdir())) == 2


def test_trajectory_write_csv_replaces_a_planted_symlink(tmp_path):
    res = tfservo.run_scenario(tfservo.load_scenario(FIG4, ["duration=0.5"]), None, progress=False)
    victim = plant(tmp_path / "trajectory.csv", tmp_path / "victims")
    res.trajectory.write_csv(tmp_path / "trajectory.csv")
    assert victim.read_text() == "precious"
    assert len(Trajectory.read_csv(tmp_path / "trajectory.csv")) == len(res.trajectory)


# ------------------------------------------------------------------------------- stale temporaries (cause 7)
def _small_sweep(**over) -> sweep.Sweep:
    data = {
        "name": "tiny",
        "scenario": str(FIG4),
        "set": {"duration": 0.5, "recording.figure": False},
        "axes": [{"key": "controller.epsilon", "values": [0.3, 0.35]}],
        "metrics": ["final_norm_zhat"],
    } | over
    return sweep.sweep_from_dict(data, base_dir=ROOT)


def _stale(d: Path, *names: str, age_s: float = 0.0) -> list[Path]:
    """Temporaries of ``names`` as a writer killed with SIGKILL leaves them (``age_s`` old)."""
    made = []
    for n in names:
        stem, suffix = os.path.splitext(n)
        p = d / f".{stem}.k1ll3d.tmp{suffix}"
        p.write_bytes(b"half")
        if age_s:
            os.utime(p, (time.time() - age_s, time.time() - age_s))
        made.append(p)
    return made


def test_a_sweep_removes_the_temporaries_a_killed_sweep_left(tmp_path):
    out = tmp_path / "sw"
    out.mkdir()
    stale = _stale(out, "summary.png", "summary.png", "report.html", "results.parquet", "sweep.json")
    stale[1].rename(out / ".summary.s3c0nd.tmp.png")
    victims = [plant(out / n, tmp_path / "victims") for n in execution.SWEEP_FILES]  # and links at the outputs
    res = sweep.run_sweep(_small_sweep(), out, workers=1, log=lambda s: None)
    assert res.table.num_rows == 2
    assert not [p.name for p in out.iterdir() if ".tmp" in p.name]
    assert all(v.read_text() == "precious" for v in victims)
    assert all((out / n).is_file() and not (out / n).is_symlink() for n in execution.SWEEP_FILES)


def test_the_suite_and_report_remove_stale_temporaries_but_not_a_live_writers(tmp_path, capsys):
    sc = tmp_path / "sc"
    sc.mkdir()
    (sc / "bad.yaml").write_text("name: bad\ncamera: {rate_hz: -3}\n")  # cheap: nothing runs
    out = tmp_path / "out"
    out.mkdir()
    old = _stale(out, "check.json", age_s=2 * outputs.STALE_S)
    live = _stale(out, "check.json")[0].rename(out / ".check.l1ve.tmp.json")
    assert suite.run_suite([sc], out=out, log=lambda s: None) == 2
    assert not old[0].exists() and live.exists() and (out / "check.json").is_file()
    run_dir = tmp_path / "run"
    assert run_cli(capsys, "run", FIG4, "--out", run_dir, *FAST)[0] == 0
    old = _stale(tmp_path, "r.html", age_s=2 * outputs.STALE_S)
    build_report([run_dir], tmp_path / "r.html")
    assert not old[0].exists() and (tmp_path / "r.html").is_file()


# ------------------------------------------------------------------------------------ free text (cause 8)
def _drawn(fig) -> list[str]:
    """The strings a figure draws, as matplotlib renders them (after its mathtext preprocessing)."""
    from matplotlib.text import Text

    fig.savefig(io.BytesIO(), format="png")  # drawn: a mathtext error raises here
    out = []
    for t in fig.findobj(Text):
        s, math_ = t._preprocess_math(t.get_text())
        if t.get_text() and not re.fullmatch(r"\$\\mathdefault\{.*\}\$", t.get_text()):  # log-axis tick numbers
            assert math_ is False, t.get_text()
            out.append(s)
    return out


@pytest.mark.parametrize("description", [r"$\foo$ breaks TeX", "$x$ and $y$ stay dollars", r"price \$5"])
def test_a_description_with_dollars_is_drawn_as_written(capsys, tmp_path, description):
    f = tmp_path / "s.yaml"
    f.write_text(fig4_text(description=description))
    rc, _, err = run_cli(capsys, "run", f, "--out", tmp_path / "o", "--no-record")
    assert rc == 0, err
    assert (tmp_path / "o" / "figure.png").stat().st_size > 10_000
    fig = render_run(synthetic_traj(60), title=description, eps_f=0.3, caption=f"{description} · kinematic")
    drawn = _drawn(fig)
    assert description in drawn and f"{description} · kinematic" in drawn


def test_control_characters_in_a_title_are_drawn_escaped(recwarn):
    title = "evil \x1b[31m red \u202e txt"
    drawn = _drawn(render_run(synthetic_traj(60), title=title, eps_f=0.3))
    assert r"evil \x1b[31m red \u202e txt" in drawn
    assert not [w for w in recwarn if "\x1b" in str(w.message)]  # a missing glyph's warning would print it raw


def test_a_sweep_label_with_dollars_is_drawn_as_written(tmp_path):
    from tfservo.apps.sweep.report import summary_figure

    label = r"$\bar{z}$ small, $x$"
    spec = _small_sweep(plot={"holds": {"key": "final_norm_zhat", "below": 10.0, "label": label}})
    res = sweep.run_sweep(spec, tmp_path / "sw", workers=1, log=lambda s: None)
    assert res.table.num_rows == 2 and (tmp_path / "sw" / "summary.png").is_file()
    assert label in _drawn(summary_figure(res))


def test_plain_text_covers_titles_legends_annotations_and_text_tick_labels():
    from matplotlib.figure import Figure

    from tfservo.apps.style import plain_text

    fig = Figure()
    ax = fig.subplots()
    ax.plot([1, 2], label=r"$\foo$ line")
    ax.legend()
    ax.set_title("$t$")
    ax.annotate("$a$", (0, 0))
    ax.set_xticks([0, 1], [r"$\foo$", "$x$"])  # a sweep's non-numeric values as the x axis
    ax.set_yscale("log")  # its 10^k tick labels stay mathtext
    fig.suptitle(r"$\foo$ title")
    drawn = _drawn(plain_text(fig))
    for s in (r"$\foo$ line", "$t$", "$a$", r"$\foo$", "$x$", r"$\foo$ title"):
        assert s in drawn, (s, drawn)


# --------------------------------------------------------------------------------------- messages (cause 10)
def test_escape_control():
    assert escape_control("a\nb\r\tc\x1b[31m\x7f\x85\u2028\u202e") == r"a\nb\r\tc\x1b[31m\x7f\x85\u2028\u202e"
    assert escape_control("plain ‖g‖ ε_f, C:\\dir") == "plain ‖g‖ ε_f, C:\\dir"
    assert one_line("::error::x") == " ::error::x" and "\n" not in one_line(EVIL)


def test_an_unknown_key_with_control_characters_is_one_escaped_line(capsys, tmp_path):
    f = tmp_path / "evil.yaml"
    f.write_text(fig4_text(**{EVIL: 1}))
    rc, out, err = run_cli(capsys, "run", f, "--out", tmp_path / "o", "--no-record")
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.strip() == rf"tfservo: error: {f}: x\n::error file=x::pwned\x1b[31m: unknown key"
    assert_clean(err + out)
    with pytest.raises(scenario.ScenarioError) as e:  # the API's message too
        tfservo.load_scenario(f)
    assert_clean(str(e.value)) and "\n" not in str(e.value)


def test_the_suite_escapes_keys_values_and_file_names(capsys, tmp_path):
    sc = tmp_path / "sc"
    sc.mkdir()
    (sc / "key.yaml").write_text(fig4_text(**{EVIL: 1}))
    (sc / "value.yaml").write_text(fig4_text(camera={"rate_hz": EVIL}))
    (sc / "name\n::warning::x\x1b[2J.yaml").write_text("name: [1\n")
    rc, out, err = run_cli(capsys, "check", sc, "--ci", "--out", tmp_path / "out")
    assert rc == 2
    assert_clean(out + err)
    assert r"x\n::error file=x::pwned\x1b[31m: unknown key" in out and r"name\n::warning::x\x1b[2J.yaml" in out


def test_a_sweep_with_an_evil_key_is_one_escaped_line(capsys, tmp_path):
    f = tmp_path / "sw.yaml"
    axes = [{"key": "camera.noise_px", "values": [0]}]
    for bad in ({EVIL: 1}, {"set": {EVIL: 1}}):
        f.write_text(yaml.safe_dump({"name": "s", "scenario": str(FIG4), "axes": axes, "metrics": []} | bad))
        rc, out, err = run_cli(capsys, "sweep", f, "--out", tmp_path / "o")
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert_clean(out + err) and r"pwned\x1b[31m" in err


def test_an_unexpected_error_with_control_characters_is_one_line(capsys, tmp_path, monkeypatch):
    from tfservo.apps import api

    def broken(*a, **k):
        raise RuntimeError(EVIL)

    monkeypatch.setattr(api, "run_scenario", broken)
    rc, out, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST)
    lines = [ln for ln in err.splitlines() if ln.startswith("tfservo: error")]
    assert rc == 3 and len(lines) == 1 and r"pwned\x1b[31m" in lines[0], err
    assert_clean(out + err)


# ------------------------------------------------------------------------------------------ reports (cause 11)
def test_report_links_are_quoted_relative_paths_and_copied_text_is_escaped(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run_dir = Path("javascript:alert(1)")
    script = "<script>alert(2)</script>"
    rc, _, err = run_cli(capsys, "run", FIG4, "--out", run_dir, "--no-record", "--set", "duration=0.5")
    assert rc == 0 and (run_dir / "figure.png").is_file(), err
    evil = f"[x](javascript:y) {script} \\n::error::z\\u001b[31m"  # JSON escapes: a newline and an ESC
    info = (run_dir / "run.json").read_text().replace('"overrides": [', f'"overrides": ["{evil}", ')
    (run_dir / "run.json").write_text(info)
    for page in ("r.html", "r.md"):
        assert run_cli(capsys, "report", run_dir, "--out", page)[0] == 0
        text = Path(page).read_text()
        if page.endswith(".html"):
            hrefs = re.findall(r'(?:href|src)="([^"#][^"]*)"', text)
            hrefs = [h for h in hrefs if not h.startswith("data:image/png;base64,")]
        else:
            hrefs = re.findall(r"(?<!\\)\]\(([^)]*)\)", text)  # a link's or image's target (not after \])
        assert hrefs and all(h.startswith("./javascript%3Aalert%281%29/") for h in hrefs), hrefs
        assert "javascript:" not in "".join(hrefs)
        assert "<script" not in text and "&lt;script&gt;alert(2)&lt;/script&gt;" in text
        assert_clean(text)
    md = Path("r.md").read_text()
    assert r"\[x\](javascript:y)" in md and "[x](javascript:y)" not in md  # no link of its own


def test_the_recordings_markdown_documents_escape_what_they_copy():
    from tfservo.apps.record.documents import metrics_markdown, scenario_markdown

    text = "description: |\n  ```\n  </pre><script>alert(1)</script> [x](javascript:y)\n  ```\n"
    doc = scenario_markdown("s", text, units="metric", values={})
    fence = next(ln for ln in doc.splitlines() if ln.endswith("`yaml"))[: -len("yaml")]
    assert len(fence) > 3 and set(fence) == {"`"} and doc.rstrip().endswith(fence)  # the YAML cannot close it
    md = metrics_markdown({"error": "<script>alert(2)</script> [x](javascript:y)\n::error::z", "checks": []})
    assert "<script" not in md and r"\[x\](javascript:y)" in md and "\n::" not in md
