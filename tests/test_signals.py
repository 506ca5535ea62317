"""SIGINT, SIGTERM and SIGHUP at each stage of a ``python -m tfservo run`` (the build/calibration, the loop, the
writing of the outputs) and during ``tfservo check``: exit 3, one line, and every output valid (issue 10, item 5).

The child process is the real CLI; a few lines run before it (``_CHILD``) mark the moment the stage is reached
(a file appears) so the test sends its signal there and not by luck of timing: ``build`` holds the calibration
for up to 30 s, ``loop`` marks step 300 of a 5000 s run, ``writing`` holds the figure for 1.5 s, ``analyze``
holds ``tfservo analyze``'s theory for up to 30 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, SCENARIOS

from tfservo.runner.trajectory import COLUMNS, Trajectory

# Runs before tfservo.apps.cli.main in the child: STOP_AT names the stage to hold, MARK the file that says "there".
_CHILD = r"""
import os, sys, time
from pathlib import Path
stage, mark = os.environ["STOP_AT"], Path(os.environ["MARK"])
import tfservo.runner.adapters, tfservo.apps.figures, tfservo.runner.simulation
if stage == "build":
    orig_cal = tfservo.runner.adapters.calibrate
    def calibrate(*a, **k):
        mark.touch()
        time.sleep(30)  # the signal interrupts this (the build raises on a signal)
        return orig_cal(*a, **k)
    tfservo.runner.adapters.calibrate = calibrate
elif stage == "loop":
    orig_step = tfservo.runner.simulation.Simulation._step  # what run() calls each step (step() wraps it)
    def step(self, want_step):
        if self.i == 300:
            mark.touch()
        return orig_step(self, want_step)
    tfservo.runner.simulation.Simulation._step = step
elif stage == "writing":
    orig_plot = tfservo.apps.figures.plot_run
    def plot_run(*a, **k):
        mark.touch()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:  # a signal here must not cut the figure or the files after it
            time.sleep(0.05)
        return orig_plot(*a, **k)
    tfservo.apps.figures.plot_run = plot_run
elif stage == "analyze":
    import tfservo.runner.theory
    orig_prior = tfservo.runner.theory.prior_of
    def prior_of(*a, **k):
        mark.touch()
        time.sleep(30)  # the signal interrupts this (analyze raises on a signal)
        return orig_prior(*a, **k)
    tfservo.runner.theory.prior_of = prior_of
from tfservo.apps.cli import main
sys.exit(main(sys.argv[1:]))
"""

STAGES = ("build", "loop", "writing")
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _start(tmp: Path, stage: str, argv: list[str]) -> tuple[subprocess.Popen, Path]:
    mark = tmp / f"mark_{stage}"
    env = dict(os.environ, STOP_AT=stage, MARK=str(mark), PYTHONPATH=str(ROOT))
    env.pop("CI", None)
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp,
    )
    return proc, mark


def _wait_for(mark: Path, proc: subprocess.Popen, timeout_s: float = 90.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not mark.exists():
        if proc.poll() is not None:
            raise AssertionError(f"child ended before its stage: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("the child never reached its stage")
        time.sleep(0.02)


def one_error_line(stderr: str) -> bool:
    """stderr holds exactly one error line (``tfservo: error: ...``) besides ``tfservo: warning:`` lines."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("tfservo: error: ")]
    return len(errors) == 1 and all(ln.startswith(("tfservo: error: ", "tfservo: warning: ")) for ln in lines)


def strict_load(path: Path) -> dict:
    """JSON as a strict parser reads it: NaN, Infinity are errors."""

    def bad(name: str) -> float:
        raise ValueError(f"{path.name}: bare {name} (not JSON)")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=bad)


def verify_rrd(path: Path) -> None:
    """Rerun's own check (``rerun rrd verify``) and its reader: the recording loads and holds the run."""
    from rerun.chunk import RrdReader

    exe = Path(sys.executable).with_name("rerun")
    if exe.exists():
        p = subprocess.run([str(exe), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stdout + p.stderr
    paths = {c.entity_path for c in RrdReader(path).stream().to_chunks()}
    assert "/timeseries/norm/g" in paths


def check_outputs(out: Path, stage: str, rate_hz: float, recorded: bool = True) -> dict:
    """Every output of a stopped run: strict metrics.json saying where it stopped, a trajectory.csv of the steps
    run so far (matching sim_s), a recording that verifies (none when stopped before the loop), no temporaries."""
    m = strict_load(out / "metrics.json")
    assert m["interrupted"] is True and m["stopped_in"] == stage, m.get("stopped_in")
    traj = Trajectory.read_csv(out / "trajectory.csv")
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header.split(",") == list(COLUMNS)
    leftovers = [p.name for p in out.iterdir() if ".tmp" in p.name]
    assert not leftovers, leftovers
    if stage == "build":
        assert len(traj) == 0 and m["sim_s"] == 0.0 and m["checks"] == []
        assert not (out / "recording.rrd").exists()
    else:
        assert len(traj) == round(m["sim_s"] * rate_hz) + 1
        assert len(traj) >= (300 if stage == "loop" else 2)
        assert traj.t[-1] == pytest.approx(m["sim_s"])
        if recorded:
            verify_rrd(out / "recording.rrd")
        if stage == "writing":
            assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return m


def test_each_signal_at_each_stage_leaves_valid_outputs(tmp_path):
    """3 signals x 3 stages = 9 interruption points, run side by side: exit 3, no traceback, valid files."""
    scn = SCENARIOS / "fig4_pan_fixed_target.yaml"
    procs = {}
    for stage in STAGES:
        for sig in SIGNALS:
            out = tmp_path / f"{stage}_{sig.name}"
            duration = "5000" if stage == "loop" else "6"
            argv = ["run", str(scn), "--out", str(out), "--set", f"duration={duration}"]
            d = tmp_path / f"w_{stage}_{sig.name}"
            d.mkdir()
            procs[stage, sig] = (*_start(d, stage, argv), out)
    try:
        pending = dict(procs)
        deadline = time.monotonic() + 120
        while pending:  # each child is signalled as soon as it is there (a loop child must not burn the CPU meanwhile)
            for key, (proc, mark, _) in list(pending.items()):
                if mark.exists():
                    proc.send_signal(key[1])
                    del pending[key]
                elif proc.poll() is not None or time.monotonic() > deadline:
                    for p, _, _ in procs.values():
                        p.kill()
                    raise AssertionError(
                        f"{key[0]}/{key[1].name}: the child never reached its stage: {proc.communicate()}"
                    )
            time.sleep(0.02)
        for (stage, sig), (proc, _, out) in procs.items():
            _, err = proc.communicate(timeout=120)
            assert proc.returncode == 3, (stage, sig.name, err)
            assert "Traceback" not in err and "interrupted" in err, err
            assert one_error_line(err), err
            m = check_outputs(out, stage, rate_hz=30.0)
            assert sig.name in m["error"]
            if stage == "loop":
                assert 10 <= m["sim_s"] < 5000  # marked at step 300 (t = 10 s): stopped there, not at the end
            elif stage == "writing":
                assert m["sim_s"] == 6.0  # the loop had finished: every row is there
    finally:  # a failed assertion must not leave children behind (nor their pipes open)
        for proc, _, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


def test_one_signal_stops_the_whole_suite(tmp_path):
    """SIGTERM during the first scenario: it stops cleanly with its outputs, the others are not run, check.json
    says so and the exit code is 3."""
    sc = tmp_path / "sc"
    sc.mkdir()
    for name in ("fig4_pan_fixed_target", "ideal_true_fixed_target"):
        (sc / f"{name}.yaml").write_text((SCENARIOS / f"{name}.yaml").read_text())
    (sc / "zz_broken.yaml").write_text("name: zz_broken\nbackend: nope\n")
    out = tmp_path / "out"
    proc, mark = _start(tmp_path, "loop", ["check", str(sc), "--set", "duration=5000", "--out", str(out)])
    _wait_for(mark, proc)
    t_sig = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=60)
    assert time.monotonic() - t_sig < 30  # not the 5000 s of the second scenario
    assert proc.returncode == 3, stdout + err
    assert "Traceback" not in stdout + err
    doc = strict_load(out / "check.json")
    assert doc["interrupted"] is True and doc["exit_code"] == 3
    status = {r["scenario"]: r["status"] for r in doc["rows"]}
    assert status == {
        "zz_broken.yaml": "error",  # validated first, before anything ran
        "fig4_pan_fixed_target": "interrupted",
        "ideal_true_fixed_target": "not_run",
    }
    check_outputs(out / "fig4_pan_fixed_target", "loop", rate_hz=30.0, recorded=False)  # check: no --record
    assert not (out / "ideal_true_fixed_target").exists()


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_a_signal_stops_analyze_and_keeps_the_earlier_analysis(tmp_path, sig):
    """``tfservo analyze`` interrupted while it computes: exit 3 at once, one line naming the signal, no
    traceback; the analysis.json of an earlier analysis in --out is left byte for byte, no temporary is left."""
    out = tmp_path / "analysis"
    out.mkdir()
    earlier = b'{"earlier": true}\n'
    (out / "analysis.json").write_bytes(earlier)
    argv = ["analyze", str(SCENARIOS / "ideal_true_fixed_target.yaml"), "--out", str(out)]
    proc, mark = _start(tmp_path, "analyze", argv)
    _wait_for(mark, proc)
    t_sig = time.monotonic()
    proc.send_signal(sig)
    stdout, err = proc.communicate(timeout=60)
    assert time.monotonic() - t_sig < 10, "not the 30 s the theory was held"
    assert proc.returncode == 3, stdout + err
    assert one_error_line(err) and f"interrupted by {sig.name}" in err and "Traceback" not in stdout + err, err
    assert (out / "analysis.json").read_bytes() == earlier
    assert sorted(p.name for p in out.iterdir()) == ["analysis.json"]
