"""Owned, atomic outputs (issue 10, item 5): a run owns its --out (lock, an earlier run's files removed), writes
every file through a temporary file and a rename, never through a symlink; metrics.json is strict JSON; a
failure after the loop keeps the other outputs; metrics stream so memory does not grow with the duration; the
suite reports bad files as rows; report shows incomplete runs."""

from __future__ import annotations

import base64
import contextlib
import errno
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS
from test_signals import one_error_line, strict_load, verify_rrd

import tfservo
from tfservo.apps import cli, rundir
from tfservo.apps.report import build_report
from tfservo.parts.motion import SegmentsMotion
from tfservo.runner import metrics, outputs
from tfservo.runner.outputs import OutputError, RunDir
from tfservo.runner.trajectory import COLUMNS, Trajectory

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"


def _scn(*sets: str, path: Path = FIG4) -> tfservo.Scenario:
    return tfservo.load_scenario(path, ["duration=8", *sets])


def _run(out: Path, *sets: str, record: bool = False) -> tfservo.Result:
    return tfservo.run_scenario(_scn(*sets), out, record=record, progress=False, log=lambda s: None)


def _tmp_leftovers(d: Path) -> list[str]:
    return [p.name for p in d.iterdir() if ".tmp" in p.name]


# ----------------------------------------------------------------------------------------------- ownership
def test_a_second_run_into_a_held_directory_is_refused_with_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    with RunDir(out):
        with pytest.raises(OutputError, match="another run is writing there"):
            RunDir(out).open()  # flock: per open file, so this conflicts in one process too
        rc = cli.main(["run", str(FIG4), "--out", str(out), "--set", "duration=2"])
        err = capsys.readouterr().err
    assert rc == 2 and one_error_line(err) and "another run is writing there" in err, err
    assert not (out / "metrics.json").exists()
    with RunDir(out):  # released: the next run may take it
        pass


@contextlib.contextmanager
def _held_by_another_process(out: Path) -> Iterator[subprocess.Popen]:
    """A second process holding ``out`` as its RunDir while the block runs (killed after)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from tfservo.runner.outputs import RunDir\n"
         f"d = RunDir({str(out)!r}).open(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        yield holder
    finally:
        holder.kill()
        holder.communicate()


def test_a_concurrent_cli_run_is_refused(tmp_path):
    """Two processes: the second `tfservo run` into a held --out exits 2 with one line, the first is untouched."""
    out = tmp_path / "out"
    with _held_by_another_process(out) as holder:
        p = subprocess.run(
            [sys.executable, "-m", "tfservo", "run", str(FIG4), "--out", str(out), "--set", "duration=2"],
            capture_output=True, text=True, cwd=ROOT, timeout=120,
        )  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert one_error_line(p.stderr) and f"pid {holder.pid}" in p.stderr and "Traceback" not in p.stderr


def test_a_rerun_removes_the_stale_files_of_an_earlier_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("figure.png", "recording.rrd", "recording.rrd.tmp", ".metrics.x1.tmp.json", "trajectory.csv"):
        (out / name).write_text("stale")
    (out / "notes.txt").write_text("mine")  # not a run's file: left alone
    _run(out, "recording.figure=false")  # this run writes no figure and no recording
    names = {p.name for p in out.iterdir() if not p.name.startswith(".tfservo")}
    assert names == {"metrics.json", "trajectory.csv", "scenario.resolved.yaml", "run.json", "notes.txt"}
    assert (out / "trajectory.csv").read_text().startswith("t,g_x")


def test_save_result_from_python_owns_its_directory(tmp_path):
    """``tfservo.save_result`` called by a user (not inside run_scenario): the directory is locked meanwhile (another
    holder makes it an OutputError, nothing written), a stale figure.png of an earlier run is removed when this
    save writes none, files it does not write (a recording, the user's own) are left, and the lock is released."""
    res = tfservo.run_scenario(_scn("duration=2"), None, progress=False, log=lambda s: None)
    out = tmp_path / "saved"
    with _held_by_another_process(out) as holder:
        with pytest.raises(OutputError, match=f"another run is writing there \\(pid {holder.pid}\\)"):
            tfservo.save_result(res, out)
    assert not (out / "metrics.json").exists()
    for name in ("figure.png", "recording.rrd", "notes.txt"):
        (out / name).write_text("earlier")
    tfservo.save_result(res, out, figure=False)
    names = {p.name for p in out.iterdir() if not p.name.startswith(".tfservo")}
    assert names == {"metrics.json", "trajectory.csv", "scenario.resolved.yaml", "recording.rrd", "notes.txt"}
    assert strict_load(out / "metrics.json")["interrupted"] is False
    with RunDir(out):  # released
        pass


def test_a_viewer_that_goes_away_leaves_a_whole_recording(tmp_path, capsys, monkeypatch):
    """``--connect`` to a viewer that answers the start's probe and is gone by the time the stream connects (as
    one closed mid-run): the run ends within the live flush limit, exit 0, ``recording.rrd`` whole (``rerun rrd
    verify``), ``metrics.json`` says why under ``viewer_error``, and a warning is printed."""
    import socket
    import threading

    from tfservo.apps.record import recorder

    monkeypatch.setattr(recorder, "LIVE_FLUSH_S", 2.0)  # the limit's value is not what is tested: its use is
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]

    def answer_the_probe_then_vanish():
        conn, _ = server.accept()
        conn.close()
        server.close()

    threading.Thread(target=answer_the_probe_then_vanish, daemon=True).start()
    out = tmp_path / "o"
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    t0 = time.monotonic()
    rc = cli.main(["run", str(FIG4), "--out", str(out), "--set", "duration=2", "--connect", url])
    captured = capsys.readouterr()
    assert time.monotonic() - t0 < 60
    assert rc == 0, captured.err
    verify_rrd(out / "recording.rrd")
    doc = strict_load(out / "metrics.json")
    assert "viewer did not take the end" in doc["viewer_error"] and doc["output_errors"] == []
    assert "warning: the viewer did not take the end" in captured.out


def test_out_that_is_a_file_is_bad_input(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert cli.main(["run", str(FIG4), "--out", str(f), "--set", "duration=2"]) == 2
    err = capsys.readouterr().err
    assert one_error_line(err) and "exists and is not a directory" in err and f.read_text() == "x"


# ------------------------------------------------------------------------------------------------- symlinks
def test_symlinks_planted_in_out_are_replaced_never_followed(tmp_path):
    out, victims = tmp_path / "out", tmp_path / "victims"
    out.mkdir()
    victims.mkdir()
    planted = ["scenario.resolved.yaml", "trajectory.csv", "recording.rrd", "recording.rrd.tmp", "figure.png"]
    planted += ["metrics.json", "run.json"]
    for name in planted:
        (victims / name).write_text("precious")
        (out / name).symlink_to(victims / name)
    res = _run(out, record=True)
    assert res.passed or res.checks  # it ran
    for name in planted:
        assert (victims / name).read_text() == "precious", name
    for name in ("scenario.resolved.yaml", "trajectory.csv", "recording.rrd", "figure.png", "metrics.json", "run.json"):
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    verify_rrd(out / "recording.rrd")
    assert not _tmp_leftovers(out) and not (out / "recording.rrd.tmp").exists()


class _PlantDuringRun(tfservo.BaseObserver):
    """Plants symlinks under the names of files written after the loop, while the run goes (after the clear)."""

    def __init__(self, out: Path, victims: Path, names: list[str]) -> None:
        self.out, self.victims, self.names = out, victims, names

    def on_step(self, step) -> None:
        if step.i == 10:
            for name in self.names:
                (self.victims / name).write_text("precious")
                (self.out / name).symlink_to(self.victims / name)


def test_symlinks_planted_while_the_run_goes_are_replaced(tmp_path):
    out, victims = tmp_path / "out", tmp_path / "victims"
    victims.mkdir()
    names = ["metrics.json", "figure.png", "recording.rrd", "trajectory.csv"]
    plant = _PlantDuringRun(out, victims, names)
    tfservo.run_scenario(_scn(), out, record=True, progress=False, log=lambda s: None, observers=[plant])
    for name in names:
        assert (victims / name).read_text() == "precious", name
        assert (out / name).is_file() and not (out / name).is_symlink(), name
    strict_load(out / "metrics.json")


def test_a_symlinked_lock_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "elsewhere").write_text("x")
    (out / outputs.LOCK_NAME).symlink_to(tmp_path / "elsewhere")
    with pytest.raises(OutputError, match="symlink"):
        RunDir(out).open()
    assert (tmp_path / "elsewhere").read_text() == "x"


def test_atomic_writes_keep_the_old_file_until_the_rename(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text("old")
    f = outputs.AtomicFile(p)
    f.fh.write("new")
    assert p.read_text() == "old"  # a reader sees the old file while the new one is written
    f.commit()
    assert p.read_text() == "new" and not _tmp_leftovers(tmp_path)
    assert (p.stat().st_mode & 0o777) == 0o666 & ~outputs._umask()  # as open() would make it, not mkstemp's 0600
    with pytest.raises(RuntimeError, match="boom"), outputs.atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert p.read_text() == "new" and not _tmp_leftovers(tmp_path)


# ---------------------------------------------------------------------------------------------- strict JSON
def test_metrics_json_is_strict_json_with_null_for_undefined(tmp_path):
    assert json.loads(outputs.strict_json({"a": math.nan, "b": [np.float64(np.inf), -math.inf, 1.5], "c": None}))
    doc = json.loads(outputs.strict_json({"a": math.nan, "b": [np.float64(np.inf), -math.inf, 1.5], "n": np.int64(2)}))
    assert doc == {"a": None, "b": [None, None, 1.5], "n": 2}
    res = _run(tmp_path / "out")
    res.metrics["checks"][0]["bound"] = math.nan  # a bound unknown for the run (e.g. gamma1_prior undefined)
    res.metrics["theory"]["est_noise"] = np.float64(math.inf)
    rundir.write_metrics(res, tmp_path / "out")
    m = strict_load(tmp_path / "out" / "metrics.json")
    assert m["checks"][0]["bound"] is None and m["theory"]["est_noise"] is None
    assert "NaN" not in (tmp_path / "out" / "metrics.json").read_text()


# --------------------------------------------------------------------------------- failures after the loop
def _enospc(*a, **k):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_figure_that_cannot_be_written_keeps_the_other_outputs(tmp_path, monkeypatch, capsys):
    import tfservo.apps.figures

    monkeypatch.setattr(tfservo.apps.figures, "plot_run", _enospc)
    out = tmp_path / "out"
    rc = cli.main(["run", str(FIG4), "--out", str(out), "--set", "duration=8"])
    err = capsys.readouterr().err
    assert rc == 3 and one_error_line(err) and "figure.png" in err and "No space left" in err, err
    m = strict_load(out / "metrics.json")
    assert m["output_errors"] == ["figure.png: OSError: [Errno 28] No space left on device"]
    assert m["error"] is None and m["sim_s"] == 8.0 and len(m["checks"]) == 3  # the run itself is whole
    assert len(Trajectory.read_csv(out / "trajectory.csv")) == 8 * 30 + 1
    verify_rrd(out / "recording.rrd")
    assert not (out / "figure.png").exists() and not _tmp_leftovers(out)


def test_a_recording_that_cannot_be_finished_keeps_the_other_outputs(tmp_path, monkeypatch):
    from tfservo.apps.record import Recorder

    monkeypatch.setattr(Recorder, "close", lambda self, metrics: _enospc())
    res = _run(tmp_path / "out", record=True)
    assert res.output_errors == ["RerunRecorder: OSError: [Errno 28] No space left on device"]
    out = tmp_path / "out"
    assert strict_load(out / "metrics.json")["output_errors"] == res.output_errors
    assert (out / "figure.png").is_file() and len(Trajectory.read_csv(out / "trajectory.csv")) == 8 * 30 + 1
    assert not (out / "recording.rrd").exists()


def test_a_full_disk_during_the_loop_leaves_no_partial_trajectory(tmp_path, monkeypatch):
    """The CSV stream fails at its second block: the run goes on, no trajectory.csv that looks complete is left,
    the metrics (accumulated separately) and the figure are written and name the failure."""
    import tfservo.apps.observers

    real, calls = tfservo.apps.observers.format_rows, []

    def format_rows(rows):
        calls.append(len(rows))
        if len(calls) == 2:
            _enospc()
        return real(rows)

    monkeypatch.setattr(tfservo.apps.observers, "format_rows", format_rows)
    res = _run(tmp_path / "out", "duration=30")
    out = tmp_path / "out"
    assert res.output_errors == [
        "TrajectoryWriter: OSError: [Errno 28] trajectory.csv not written: No space left on device"
    ]
    assert not (out / "trajectory.csv").exists() and not _tmp_leftovers(out)
    m = strict_load(out / "metrics.json")
    assert m["sim_s"] == 30.0 and m["checks"] and (out / "figure.png").is_file()


# ---------------------------------------------------------------------------------------- streaming metrics
def _synthetic(n: int = 2001, dt: float = 0.05) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    t = np.arange(n) * dt
    tr = {c: rng.normal(0, 0.05, n) for c in COLUMNS}
    tr["t"] = t
    tr["g_x"] = np.exp(-t / 20) + 0.02 * np.sin(t)
    tr["g_theta"] = 0.3 * np.exp(-t / 10)
    tr["ghat_x"] = 0.9 * tr["g_x"]
    tr["norm_zhat"] = np.exp(-t / 5)
    tr["om_x"] = np.where(t > t[-1] - 7, 1.0 + 0.004 * (t - t[-1]), 0.5 * t)  # at rest within the last 5 s
    return tr


@pytest.mark.parametrize("blocks", [[1], [3, 1, 997], [101], [2001]])
def test_running_metrics_fed_in_blocks_equal_the_whole_array(blocks):
    tr = _synthetic()
    motion = SegmentsMotion.from_untils([(25, (0.2, 0, 0)), (60, (0, 0.1, 0.05))])
    kw = {"eps_f": 0.3, "motion": motion, "duration": 100.0, "t_settle": 30.0}
    acc = metrics.RunningMetrics(**kw)
    i, j = 0, 0
    while i < len(tr["t"]):
        k = blocks[j % len(blocks)]
        acc.update({c: v[i : i + k] for c, v in tr.items()})
        i, j = i + k, j + 1
    got = acc.summary(k=0.5, est_noise=0.01)
    # the reference: the same formulas on the whole arrays, written out here (not through RunningMetrics)
    g = np.stack([tr["g_x"], tr["g_y"], tr["g_theta"]], -1)
    gh = np.stack([tr["ghat_x"], tr["ghat_y"], tr["ghat_theta"]], -1)
    norm_g = tfservo.laws.se2.norm(g)
    est = tfservo.laws.se2.norm(tfservo.laws.se2.compose(g, tfservo.laws.se2.inverse(gh)))
    t = tr["t"]
    after = t >= 30 - 1e-9
    ratio = np.where(norm_g >= 0.03, est / norm_g, np.nan)
    om = np.stack([tr["om_x"], tr["om_y"], tr["om_theta"]], -1)
    win = t >= t[-1] - metrics.REST_WINDOW_S - 1e-9
    assert got["max_norm_g_after"]["value"] == pytest.approx(norm_g[after].max(), abs=1e-15)
    assert got["est_error_max"] == pytest.approx(est.max(), abs=1e-15)
    assert got["est_error_rms"] == pytest.approx(np.sqrt(np.mean(est**2)), rel=1e-12)
    assert got["gamma1_observed"] == pytest.approx(np.nanmax(ratio[after]), abs=1e-15)
    assert got["gamma1_whole_run"] == pytest.approx(np.nanmax(ratio), abs=1e-15)
    assert got["final_norm_g"] == norm_g[-1] and got["final_norm_zhat"] == tr["norm_zhat"][-1]
    exc = tfservo.laws.se2.norm(tfservo.laws.se2.between(om[-1], om[win])).max()
    assert got["rest_excursion"] == pytest.approx(exc, abs=1e-15) and got["at_rest"] == (exc <= metrics.REST_RADIUS)
    assert got["rest_excursion"] > 0.01  # the window's drift (0.004 m/s for 5 s) is seen, not the earlier motion
    for s, (t0, t1) in zip(got["segments"], [(0, 25), (25, 60), (60, 100)], strict=True):
        sel = (t >= t0 - 1e-9) & ((t < t1 - 1e-9) | (t1 == 100))
        assert s["max_norm_g"] == pytest.approx(norm_g[sel].max(), abs=1e-15)
        sa = sel & after
        assert s["max_norm_g_after_settle"] == (pytest.approx(norm_g[sa].max(), abs=1e-15) if sa.any() else None)


def test_decimated_trajectory_is_bounded_and_evenly_spaced():
    tr = Trajectory(16, max_rows=1000)
    for i in range(12345):
        tr.append(np.full(len(COLUMNS), float(i)))
    t = tr.t
    assert len(t) <= 1000 and tr.appended == 12345 and tr.stride == 16
    assert t[0] == 0 and np.all(np.diff(t) == tr.stride) and t[-1] > 12345 - 1 - tr.stride


def _rss_at_finish_mb(out: Path, duration: int) -> float:
    """Resident memory [MB] of a `tfservo run` child at the end of its loop (everything the run holds is still
    held then): the peak RSS is the imports', so it cannot show the run's own growth."""
    code = (
        "import os, sys\nimport tfservo.runner.simulation as S\nfrom tfservo.apps.cli import main\n"
        "orig, seen = S.Simulation.finish, []\n"
        "def finish(self, *a, **k):\n"
        "    seen.append(int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE'))\n"
        "    return orig(self, *a, **k)\n"
        "S.Simulation.finish = finish\n"
        f"rc = main(['run', {str(FIG4)!r}, '--out', {str(out)!r}, '--no-record', '--set', 'duration={duration}',"
        " '--set', 'recording.figure=false'])\n"
        "print('RSS', seen[0], rc)"
    )
    p = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=200,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RSS")]
    assert line, p.stdout + p.stderr
    _, rss, rc = line[0].split()
    assert rc == "0", p.stdout + p.stderr
    return int(rss) / 2**20


def test_a_long_run_does_not_hold_its_rows(tmp_path):
    """1500 s at 30 Hz (45,001 steps) against 150 s: the resident memory at the end of the loop grows by less
    than 5 MB. Holding every row (224 bytes each) would add 9 MB; the CSV streams them, the metrics accumulate
    (RunningMetrics) and the in-memory trajectory keeps at most TRAJECTORY_MAX_ROWS (2.2 MB)."""
    short = _rss_at_finish_mb(tmp_path / "short", 150)
    long = _rss_at_finish_mb(tmp_path / "long", 1500)
    assert len(Trajectory.read_csv(tmp_path / "long" / "trajectory.csv")) == 45_001
    print(f"RSS at the end of the loop: 150 s {short:.1f} MB, 1500 s {long:.1f} MB")
    assert long - short < 5.0, (short, long)


# ------------------------------------------------------------------------------------------- suite, report
def test_suite_reports_bad_files_as_rows_and_runs_the_rest(tmp_path, capsys):
    from tfservo.apps.suite import run_suite

    sc = tmp_path / "sc"
    sc.mkdir()
    (sc / "good.yaml").write_text((SCENARIOS / "ideal_true_fixed_target.yaml").read_text())
    (sc / "bad.yaml").write_text("name: bad\ncamera: {rate_hz: -3}\n")
    (sc / "dup.yaml").write_text((SCENARIOS / "ideal_true_fixed_target.yaml").read_text())
    rc = run_suite([sc, tmp_path / "nowhere"], ci=True, out=tmp_path / "out", log=print)
    text = capsys.readouterr().out
    assert rc == 2, text  # a file was invalid and nothing failed worse
    doc = strict_load(tmp_path / "out" / "check.json")
    status = {r["scenario"]: r["status"] for r in doc["rows"]}
    assert status == {"nowhere": "error", "bad.yaml": "error", "good.yaml": "error", "ideal_true_fixed_target": "pass"}
    assert "ERROR" in text and "rate_hz" in text and "duplicate scenario name" in text
    assert doc["exit_code"] == 2 and doc["interrupted"] is False
    # a failed bound outranks a bad file; a failed run outranks both
    (sc / "dup.yaml").unlink()
    (sc / "tight.yaml").write_text(
        (SCENARIOS / "ideal_true_fixed_target.yaml").read_text().replace("name: ideal_true_fixed_target", "name: tight")
        + "\n"
    )
    assert run_suite([sc], ci=True, overrides=["expect.final_norm_zhat.le=1e-30"], log=lambda s: None) == 1
    lost = ["target.motion=[{until: 100, c_r: [3.0, 0.0, 0.0]}]", "camera.max_lost_s=0.5"]
    assert run_suite([sc], ci=True, overrides=lost, log=lambda s: None) in (1, 3)


def test_report_marks_incomplete_runs_and_embeds_no_symlinked_file(tmp_path):
    ok = tmp_path / "ok"
    _run(ok)
    killed = tmp_path / "killed"  # what a SIGKILL mid-run leaves: the resolved scenario, no metrics.json
    killed.mkdir()
    (killed / "scenario.resolved.yaml").write_text("name: killed\n")
    stopped = tmp_path / "stopped"
    _run(stopped)
    m = json.loads((stopped / "metrics.json").read_text())
    m |= {"interrupted": True, "stopped_in": "loop"}
    (stopped / "metrics.json").write_text(json.dumps(m))
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"\x89PNG\r\n\x1a\nTOP-SECRET-BYTES")
    (stopped / "figure.png").unlink()
    (stopped / "figure.png").symlink_to(secret)
    page = build_report([ok, killed, stopped], tmp_path / "report.html").read_text()
    assert "no metrics.json (the run did not finish)" in page and "interrupted (loop)" in page and "pass" in page
    assert base64.b64encode(secret.read_bytes()).decode() not in page
    md = build_report([ok, killed, stopped], tmp_path / "report.md").read_text()
    assert "secret.png" not in md and "stopped/figure.png" not in md and "ok/figure.png" in md
    assert cli.main(["report", str(killed), str(ok), "--out", str(tmp_path / "r.html")]) == 0
    assert cli.main(["report", str(tmp_path / "victims_none"), "--out", str(tmp_path / "r2.html")]) == 2
