"""Contributed input files are untrusted (issue 17, causes 1, 2, 6's CSV rows, 7's pool workers; docs/threat_model.rst).

A scenario reads only regular files in its own directory (or an ``--allow-path`` one), of bounded size and rows,
and never echoes a byte of them; a FIFO, a device, a huge sparse file is refused at once; a signal always stops
a run; a sweep's workers die with the sweep, even by ``kill -9``. Each case fails on the code before issue 17.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, SCENARIOS

from tfservo.apps import cli, sweep
from tfservo.parts import motion
from tfservo.runner import scenario

#: limits.max_csv_rows' default (tfservo.parts.motion.DEFAULT_MAX_CSV_ROWS)
MAX_CSV_ROWS = 20_000
FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"
FAST = ["--no-record", "--set", "recording.figure=false", "--set", "duration=0.5"]
SECRET = "TFSERVO_PLANTED_SECRET_4711"
GOOD_CSV = "t,vx,vy,omega\n0,0.1,0,0\n3,0,0,0\n"


def scenario_with_csv(path: Path, file: str, **limits: int) -> Path:
    """The Fig. 4 scenario at ``path`` with a ``kind: csv`` motion naming ``file``."""
    data = yaml.safe_load(FIG4.read_text())
    data.pop("ci", None)
    data.setdefault("target", {})["motion"] = {"kind": "csv", "file": file}
    if limits:
        data["limits"] = dict(data.get("limits", {}), **limits)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_cli(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def tfservo(*args, env_extra: dict[str, str] | None = None, timeout: float = 60.0, cwd: Path | None = None):
    """``python -m tfservo ARGS`` in a child process (its environment plus ``env_extra``)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env_extra or {}))
    env.pop("CI", None)
    return subprocess.run(
        [sys.executable, "-m", "tfservo", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
        cwd=cwd,
    )


@pytest.fixture
def planted(tmp_path) -> Path:
    """A credentials-like file outside the scenario directory, holding SECRET in a CSV-looking form."""
    f = tmp_path / "outside" / "credentials.csv"
    f.parent.mkdir()
    f.write_text(f"t,vx,vy,omega\n{SECRET},1,2,3\n")
    return f


# ------------------------------------------------------------------------------------ cause 1: confinement
@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink_out"])
def test_a_file_outside_the_scenario_directory_is_refused_and_never_echoed(capsys, tmp_path, planted, how):
    d = tmp_path / "sc"
    d.mkdir()
    if how == "symlink_out":
        (d / "cr.csv").symlink_to(planted)
        name = "cr.csv"
    else:
        name = "../outside/credentials.csv" if how == "dotdot" else str(planted)
    scenario_with_csv(d / "s.yaml", name)
    out = tmp_path / "out"
    rc, stdout, err = run_cli(capsys, "check", d, "--out", out)
    assert rc == 2, err
    check = (out / "check.json").read_text()
    assert "target.motion.file" in stdout and "--allow-path" in stdout, stdout
    assert "Traceback" not in stdout + err
    for text in (stdout, err, check):
        assert SECRET not in text
    assert json.loads(check)["rows"][0]["status"] == "error"
    with pytest.raises(scenario.ScenarioError, match=r"target\.motion\.file: .*not read"):
        scenario.load(d / "s.yaml")


def test_proc_self_environ_is_refused_and_the_environment_never_printed(tmp_path):
    """The probe's case: the whole environment (CI tokens) in stderr and check.json. A child process, so that
    SECRET is in its /proc/self/environ."""
    d = tmp_path / "sc"
    scenario_with_csv(d / "s.yaml", "/proc/self/environ")
    out = tmp_path / "out"
    p = tfservo("check", d, "--out", out, env_extra={"CI_TOKEN": SECRET})
    assert p.returncode == 2, p.stdout + p.stderr
    assert "/proc/self/environ: an absolute path outside" in p.stdout
    for text in (p.stdout, p.stderr, (out / "check.json").read_text()):
        assert SECRET not in text
    # allowed explicitly, it is still read as a CSV only: refused by what it holds, never printed
    p = tfservo("run", d / "s.yaml", "--allow-path", "/proc", *FAST, "--out", out / "r", env_extra={"CI_TOKEN": SECRET})
    assert p.returncode == 2 and SECRET not in p.stdout + p.stderr, p.stdout + p.stderr
    assert "NUL byte" in p.stderr


def test_a_file_name_with_a_nul_or_control_characters_is_one_escaped_line(tmp_path):
    for name, shown in (("a\x00b.csv", "a\\x00b.csv"), ("../\n::error file=x::forged", "../\\n::error")):
        with pytest.raises(scenario.ScenarioError) as e:
            scenario.from_dict({"name": "x", "target": {"motion": {"kind": "csv", "file": name}}}, base_dir=tmp_path)
        assert "\n" not in str(e.value) and "\x00" not in str(e.value) and shown in str(e.value), str(e.value)


def test_allow_path_accepts_a_file_outside(capsys, tmp_path):
    common = tmp_path / "common"
    common.mkdir()
    (common / "cr.csv").write_text(GOOD_CSV)
    s = scenario_with_csv(tmp_path / "sc" / "s.yaml", "../common/cr.csv")
    rc, _, err = run_cli(capsys, "run", s, *FAST, "--out", tmp_path / "out")
    assert rc == 2 and "--allow-path" in err
    rc, _, err = run_cli(capsys, "run", s, *FAST, "--out", tmp_path / "out", "--allow-path", common)
    assert rc == 0, err
    scn = scenario.load(s, allow_paths=[common])
    assert scn.target.motion.file == str((common / "cr.csv").resolve())
    s2 = scenario_with_csv(tmp_path / "sc" / "abs.yaml", str(common / "cr.csv"))
    rc, _, err = run_cli(capsys, "check", s2, "--set", "duration=0.5", "--allow-path", common)
    assert "error" not in err.lower() and rc in (0, 1), err  # ran (the short run may fail its checks)
    # a file inside the scenario's own directory needs nothing; a symlink that stays inside is followed
    (tmp_path / "sc" / "own.csv").write_text(GOOD_CSV)
    (tmp_path / "sc" / "link.csv").symlink_to("own.csv")
    assert scenario.load(scenario_with_csv(tmp_path / "sc" / "own.yaml", "link.csv")).target.motion.file.endswith(
        "own.csv"
    )


def test_a_sweep_axis_or_base_naming_a_file_outside_is_refused(capsys, tmp_path, planted):
    d = tmp_path / "sw"
    d.mkdir()
    (d / "cr.csv").write_text(GOOD_CSV)
    scenario_with_csv(d / "base.yaml", "cr.csv")
    spec = {
        "name": "leak",
        "scenario": "base.yaml",
        "set": {"duration": 0.5, "recording.enabled": False, "recording.figure": False},
        "axes": [
            {
                "key": "target.motion",
                "values": [{"kind": "csv", "file": "cr.csv"}, {"kind": "csv", "file": "../outside/credentials.csv"}],
            }
        ],
        "metrics": ["final_norm_g"],
    }
    (d / "s.yaml").write_text(yaml.safe_dump(spec))
    rc, stdout, err = run_cli(capsys, "sweep", d / "s.yaml", "--out", tmp_path / "out", "--workers", "1")
    assert rc == 2 and "target.motion.file" in err and "not read" in err, err
    assert SECRET not in stdout + err
    s = sweep.load_sweep(d / "s.yaml", allow_paths=[planted.parent])  # allowed: it expands (the CSV is still bad)
    with pytest.raises(sweep.SweepError, match="line 2: every value must be a number") as e:
        sweep.expand(s)
    assert SECRET not in str(e.value)
    # the sweep's scenario: outside its folder and the one above it
    (d / "deep").mkdir()
    (d / "deep" / "s.yaml").write_text(yaml.safe_dump(spec | {"scenario": str(planted), "axes": spec["axes"][:1]}))
    with pytest.raises(sweep.SweepError, match=r"scenario: .*an absolute path outside"):
        sweep.load_sweep(d / "deep" / "s.yaml")
    (d / "deep" / "s.yaml").write_text(yaml.safe_dump(spec | {"scenario": "../base.yaml", "axes": spec["axes"][:1]}))
    assert sweep.load_sweep(d / "deep" / "s.yaml").base_dir == d.resolve()  # the shipped sweeps/ layout


# ----------------------------------------------------------------------------- cause 2: special files
def test_dev_zero_and_a_sparse_10_gb_file_are_refused_at_once_in_little_memory(capsys, tmp_path):
    d = tmp_path / "sc"
    d.mkdir()
    with (d / "sparse.csv").open("wb") as fh:
        fh.truncate(10 << 30)
    cases = {"zero": ("/dev/zero", "a character device"), "sparse": ("sparse.csv", "larger than 5120256 bytes")}
    for name, (file, needle) in cases.items():
        s = scenario_with_csv(d / f"{name}.yaml", file)
        tracemalloc.start()
        t0 = time.perf_counter()
        rc, _, err = run_cli(capsys, "run", s, *FAST, "--out", tmp_path / name, "--allow-path", "/dev")
        wall, peak = time.perf_counter() - t0, tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
        assert wall < 2.0 and peak < 50e6, (name, wall, peak)
    assert "limits.max_csv_rows" in err  # how to raise it


def test_read_regular_refuses_what_is_not_a_regular_file(tmp_path):
    from tfservo.core import inputs

    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "f").write_text("x" * 10)
    (tmp_path / "link").symlink_to(tmp_path / "f")
    for path, needle in (
        (tmp_path / "fifo", "a FIFO"),
        (Path("/dev/null"), "a character device"),
        (tmp_path, "a directory"),
        (tmp_path / "link", "a symlink"),
        (tmp_path / "none", "cannot read"),
    ):
        with pytest.raises(inputs.InputFileError, match=needle):
            inputs.read_regular(path, max_bytes=100)
    with pytest.raises(inputs.InputFileError, match="larger than 9 bytes"):
        inputs.read_regular(tmp_path / "f", max_bytes=9)
    assert inputs.read_regular(tmp_path / "f", max_bytes=10) == b"x" * 10
    # a /proc file says 0 bytes and holds more: the cap holds while reading
    with pytest.raises(inputs.InputFileError, match="larger than 4 bytes"):
        inputs.read_regular("/proc/self/status", max_bytes=4)
    if os.access("/proc/kmsg", os.R_OK):  # as root: a read would wait for the kernel's next message
        with pytest.raises(inputs.InputFileError, match="would block|cannot read"):
            inputs.read_regular("/proc/kmsg", max_bytes=100)


@pytest.mark.parametrize("where", ["csv", "scenario", "sweep", "scanned"])
def test_a_fifo_nobody_writes_is_refused_at_once(tmp_path, where):
    """As the CSV, the scenario file itself, the sweep file, or a ``*.yaml`` that ``check DIR`` finds (beside a
    symlink to a file outside): exit 2 in seconds (it blocked run and check for good)."""
    d = tmp_path / "sc"
    d.mkdir()
    os.mkfifo(d / "fifo.yaml")
    if where == "csv":
        os.mkfifo(d / "fifo.csv")
        argv = ["check", scenario_with_csv(d / "s.yaml", "fifo.csv")]
    elif where == "scenario":
        argv = ["run", d / "fifo.yaml", "--out", tmp_path / "out"]
    elif where == "sweep":
        argv = ["sweep", d / "fifo.yaml", "--out", tmp_path / "out"]
    else:
        (tmp_path / "secret.yaml").write_text(f"name: {SECRET}\n")
        (d / "link.yaml").symlink_to(tmp_path / "secret.yaml")
        argv = ["check", d, "--out", tmp_path / "out"]
    t0 = time.monotonic()
    try:
        p = tfservo(*argv, timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail(f"tfservo {argv[0]} blocked on a FIFO")
    assert time.monotonic() - t0 < 25
    assert p.returncode == 2 and "a FIFO, not a regular file" in p.stdout + p.stderr, p.stdout + p.stderr
    if where == "scanned":
        assert "link.yaml: is a symlink" in p.stdout and SECRET not in p.stdout + p.stderr, p.stdout


# --------------------------------------------------------------------------------- cause 6: CSV rows
def test_a_csv_over_the_row_limit_is_refused_naming_the_limit(capsys, tmp_path):
    d = tmp_path / "sc"
    d.mkdir()
    rows = MAX_CSV_ROWS + 1
    with (d / "big.csv").open("w") as fh:
        fh.write("t,vx,vy,omega\n")
        fh.writelines(f"{i * 0.001:.3f},0.1,0,0\n" for i in range(rows))
    s = scenario_with_csv(d / "s.yaml", "big.csv")
    t0 = time.perf_counter()
    rc, _, err = run_cli(capsys, "run", s, *FAST, "--out", tmp_path / "out")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"more than {MAX_CSV_ROWS} rows, over limits.max_csv_rows = " in err, err
    assert time.perf_counter() - t0 < 3.0
    # raised explicitly, the same file loads
    scn = scenario.load(scenario_with_csv(d / "raised.yaml", "big.csv", max_csv_rows=rows))
    assert scn.limits.max_csv_rows == rows
    with pytest.raises(ValueError, match="limits.max_csv_rows = 5 "):
        motion.read_csv(d / "big.csv", max_rows=5)
    assert motion.DEFAULT_MAX_CSV_ROWS == MAX_CSV_ROWS


@pytest.mark.parametrize("interpolation", ["hold", "linear"])
def test_a_csv_at_the_row_limit_costs_little_and_integrates_as_before(tmp_path, interpolation):
    """20,000 rows over 3 s: each step found its segment and its breaks by a linear scan (hold: 28.7 s for a 3 s run;
    linear: np.interp copied the strided times at every call, 50 s); by bisection, the same numbers in well under
    a second."""
    import numpy as np

    f = tmp_path / "c.csv"
    n = MAX_CSV_ROWS
    f.write_text(
        "t,vx,vy,omega\n" + "".join(f"{3.0 * i / n:.7f},{0.05 + 0.01 * (i % 7)},0,{0.001 * i}\n" for i in range(n))
    )
    m = motion.csv_motion(f, interpolation=interpolation)
    g = np.zeros(3)
    t0 = time.perf_counter()
    for k in range(90):
        g = m.integrate(g, k / 30.0, 1 / 30.0)
    assert time.perf_counter() - t0 < 2.0
    if interpolation == "linear":  # ||c_r||max samples 40,000 points (the theory asks for it 4 times): 2.8 s before
        t0 = time.perf_counter()
        m.cr_max(3.0)
        assert time.perf_counter() - t0 < 1.5
    if interpolation == "hold":  # the linear scan, forced, gives the same bits
        slow = motion.SegmentsMotion(m.script)
        slow.__dict__["_starts"] = None
        g1, g2 = np.zeros(3), np.zeros(3)
        for k in range(40, 43):  # three steps of the scan (each crosses 222 rows, 20,000 compared at each)
            g1, g2 = m.integrate(g1, k / 30.0, 1 / 30.0), slow.integrate(g2, k / 30.0, 1 / 30.0)
        assert g1.tolist() == g2.tolist()
        assert m.c_r(1.2345).tolist() == slow.c_r(1.2345).tolist()


def test_csv_messages_name_the_line_never_the_content(tmp_path):
    f = tmp_path / "c.csv"
    for text, needle in (
        (f"{SECRET},vx,vy,omega\n0,0,0,0\n1,0,0,0\n", "line 1: the header must be"),
        (f"t,vx,vy,omega\n0,0,0,0\n1,{SECRET},0,0\n", "line 3: every value must be a number"),
        (f"t,vx,vy,omega\n0,0,0\n1,0,0,{SECRET}\n", "line 2: 3 values, need 4"),
        (f"t,vx,vy,omega\n0,0,0,0\x00{SECRET}\n", "line 2: a NUL byte"),
    ):
        f.write_text(text)
        with pytest.raises(ValueError, match=needle) as e:
            motion.read_csv(f)
        assert SECRET not in str(e.value)
    f.write_bytes(b"t,vx,vy,omega\n0,0,0,0\n\xff\xfe\n")
    with pytest.raises(ValueError, match="line 3: not UTF-8 text"):
        motion.read_csv(f)


# ------------------------------------------------------------------------------------------ signals
_BLOCKED = r"""
import os, sys
from tfservo.runner.outputs import Interrupted, StopSignals
StopSignals.GRACE_S = float(sys.argv[1])
r, w = os.pipe()  # nobody writes: os.read blocks, and PEP 475 retries it after a handler that returns
open(sys.argv[2], "w").close()
try:
    with StopSignals():
        os.read(r, 1)
except Interrupted as e:
    print(f"interrupted by {e}")
    sys.exit(3)
"""


@pytest.mark.parametrize("second", [True, False], ids=["second_signal", "deadline"])
def test_a_read_that_blocks_still_stops_on_a_signal(tmp_path, second):
    """The deferring handler and the retried read kept a run alive 10 minutes after ``timeout 20``: a second signal
    stops it at once, and the first one does by itself GRACE_S later."""
    mark = tmp_path / "mark"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", _BLOCKED, "30" if second else "1", str(mark)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        deadline = time.monotonic() + 60
        while not mark.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        if second:
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 3 and "interrupted by SIGTERM" in out, out
    assert time.monotonic() - t0 < (2.0 if second else 3.0)


def test_run_on_a_fifo_csv_stops_on_sigterm(tmp_path):
    """The probe's hang: ``tfservo run`` on a scenario whose CSV is a FIFO nobody writes, SIGTERM after 1 s."""
    d = tmp_path / "sc"
    d.mkdir()
    os.mkfifo(d / "fifo.csv")
    s = scenario_with_csv(d / "s.yaml", "fifo.csv")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tfservo", "run", str(s), "--out", str(tmp_path / "out"), *FAST],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    w = None
    try:
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:  # until it exits, or has the FIFO open
            try:
                w = os.open(d / "fifo.csv", os.O_WRONLY | os.O_NONBLOCK)  # succeeds once a reader has it open
            except OSError:
                time.sleep(0.05)
                continue
            time.sleep(1.0)  # the reader is in its read now, which nobody answers
            proc.send_signal(signal.SIGTERM)
            break
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        pytest.fail("tfservo run did not stop within 10 s of SIGTERM")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        if w is not None:
            os.close(w)
    assert proc.returncode in (2, 3) and "Traceback" not in err, err
    if proc.returncode == 2:
        assert "a FIFO, not a regular file" in err


# ------------------------------------------------------------------------------ cause 7: pool workers
def _children(pid: int) -> set[int]:
    kids = set()
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                kids.add(int(p.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sweep_workers_die_with_a_killed_sweep(tmp_path):
    """kill -9 of the sweep: its pool workers and the resource tracker are gone seconds later (8 of 12 kills left
    them running)."""
    d = tmp_path / "sw"
    d.mkdir()
    (d / "base.yaml").write_text(FIG4.read_text())
    spec = {
        "name": "long",
        "scenario": "base.yaml",
        "set": {"duration": 3000, "recording.enabled": False, "recording.figure": False},
        "axes": [{"key": "controller.epsilon", "values": [0.2, 0.25]}],
        "metrics": ["final_norm_g"],
        "execution": {"chunk_size": 1},  # two tasks: a pool of two workers
    }
    (d / "s.yaml").write_text(yaml.safe_dump(spec))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    argv = [sys.executable, "-m", "tfservo", "sweep", str(d / "s.yaml"), "--out", str(tmp_path / "out")]
    proc = subprocess.Popen([*argv, "--workers", "2", "--no-batch"], env=env, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        kids: set[int] = set()
        while len(kids) < 3 and time.monotonic() < deadline:  # two workers and the resource tracker
            time.sleep(0.2)
            kids = _children(proc.pid)
        assert len(kids) >= 2, kids
        time.sleep(2.0)  # the workers are in their runs (their initializer ran)
        kids = _children(proc.pid)
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 10
        while any(_alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [k for k in kids if _alive(k)]
    finally:
        for k in _children(proc.pid) | kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
    assert not left, f"processes left after kill -9 of the sweep: {left}"
