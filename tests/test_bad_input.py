"""Bad input refused before the run, and exit codes that mean what docs/design.rst says (issue 10, items 3-4).

Each hostile case a tester found (issue 10, "Reliability") is here: exit 2, one line ``tfservo: error: FILE: field:
reason``, no traceback (unless ``--debug``); an error after the run started is exit 3 with ``error.log``.
The CLI runs in-process (``cli.main``), so each case costs milliseconds.
"""

from __future__ import annotations

import errno
import os
import time
import tracemalloc

import pytest
import yaml
from conftest import SCENARIOS

from tfservo.apps import cli, sweep
from tfservo.runner import scenario, yamlio

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"
FAST = ["--no-record", "--set", "recording.figure=false", "--set", "duration=0.5"]


def bomb(levels: int = 9) -> str:
    """The 1.2 kB "billion laughs" under ``ci:``: 9^levels strings once expanded."""
    lines = ["ci:", "  a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def fig4_with(**changes) -> str:
    """The Fig. 4 scenario's YAML with top-level or dotted keys changed."""
    data = yaml.safe_load(FIG4.read_text())
    data.pop("ci", None)
    for dotted, value in changes.items():
        scenario.set_path(data, dotted.replace("__", "."), value)
    return yaml.dump(data, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False)


def run_cli(capsys, *args) -> tuple[int, str]:
    capsys.readouterr()
    rc = cli.main([str(a) for a in args])
    return rc, capsys.readouterr().err


def errors(err: str) -> list[str]:
    """The error lines of stderr (a short run also warns of checks it cannot evaluate)."""
    return [ln for ln in err.splitlines() if ln.startswith("tfservo: error")]


def refused(capsys, tmp_path, text: str | bytes, needle: str, *extra: str) -> str:
    """Run the file; assert exit 2, one error line naming the file and containing ``needle``, no traceback."""
    f = tmp_path / "bad.yaml"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    rc, err = run_cli(capsys, "run", f, "--out", tmp_path / "out", "--no-record", *extra)
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"tfservo: error: {f}: ") and needle in lines[0], lines[0]
    assert not (tmp_path / "out").exists()  # refused before anything was written
    return lines[0]


# ----------------------------------------------------------------------------------------------- YAML limits
def test_alias_bomb_under_ci_refused_fast_and_small(capsys, tmp_path):
    text = "name: bomb\n" + bomb(9)
    assert len(text) < 1300
    with pytest.raises(yamlio.YamlInputError, match="through aliases"):  # fails fast if the check is gone
        yamlio.loads(text)
    tracemalloc.start()
    t0 = time.perf_counter()
    line = refused(capsys, tmp_path, text, "expands to more than 300000 nodes through aliases")
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert wall < 1.0 and peak < 20e6, (wall, peak)
    assert "line " in line


def test_yaml_limits_each_alone():
    lim = yamlio.YamlLimits(max_bytes=1000, max_depth=4, max_aliases=3, max_nodes=50)
    ok = "a: {b: {c: [1, 2]}}\nx: &x [1, 2]\ny: [*x, *x, *x]\n"
    assert yamlio.loads(ok, limits=lim)["y"] == [[1, 2]] * 3  # at every limit: depth 4, 3 aliases, < 50 nodes
    cases = {
        "a: {b: {c: {d: [1]}}}\n": "nested deeper than 4 levels",
        ok + "z: *x\n": "more than 3 aliases",
        "a: [" + ", ".join(["1"] * 60) + "]\n": "more than 50 nodes",
        "x: &x [" + ", ".join(["1"] * 15) + "]\ny: [*x, *x, *x]\n": "expands to more than 50 nodes through aliases",
        "a: &a [1, *a]\n": "recursive alias",
        "a: " + "x" * 1000 + "\n": "larger than 1000",
    }
    for text, needle in cases.items():
        with pytest.raises(yamlio.YamlInputError, match=needle):
            yamlio.loads(text, source="f.yaml", limits=lim)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (b"name: x\ndescription: caf\xe9\n", "not UTF-8 text (byte 0xe9 at offset 24)"),
        ("name: x\nrobot:\n" + "".join("  " * i + "a:\n" for i in range(1, 40)), "nested deeper than 32 levels"),
        ("name: x\nrobot: " + "[" * 5000 + "]" * 5000 + "\n", "line 2: not valid YAML (exceeded maximum nesting"),
        ("name: x\nseed: 1" + "0" * 5000 + "\n", "not valid YAML (ValueError: Exceeds the limit"),
        ("name: x\ncamera: {width: 320}\ncamera: {width: 640}\n", "line 3: not valid YAML (duplicate key 'camera')"),
        ("name: x\nseed: !!python/object/apply:os.getpid []\n", "not valid YAML (could not determine a constructor"),
        ("name: x\nrobot: *nowhere\n", "not valid YAML (found undefined alias"),
        ("name: x\ndescription: '" + "x" * (1 << 20) + "'\n", "larger than 1048576 bytes"),
    ],
    ids=[
        "not_utf8",
        "deep_nesting",
        "deep_flow_nesting",
        "huge_int",
        "duplicate_key",
        "python_tag",
        "undefined_alias",
        "huge_file",
    ],
)
def test_yaml_input_refused(capsys, tmp_path, text, needle):
    refused(capsys, tmp_path, text, needle)


def test_a_11mb_yaml_is_refused_in_milliseconds(capsys, tmp_path):
    """The tester's 11.7 MB file took 81 s and 1.4 GB to parse: the size is checked before parsing."""
    text = "name: big\ntarget:\n  motion:\n" + "  - {until: 1.0, c_r: [0.0, 0.0, 0.0]}\n" * 300_000
    t0 = time.perf_counter()
    refused(capsys, tmp_path, text, "larger than 1048576 bytes")
    assert time.perf_counter() - t0 < 1.0


def test_yaml_1_2_booleans_and_floats():
    """``yes``/``no``/``on``/``off`` are text (a boolean field refuses them); ``1e9`` is a float as in YAML 1.2."""
    d = yamlio.loads("a: yes\nb: off\nc: true\nd: 1e9\ne: -2.5E-3\nf: 12\ng: False\n")
    assert d == {"a": "yes", "b": "off", "c": True, "d": 1e9, "e": -2.5e-3, "f": 12, "g": False}
    assert type(d["f"]) is int


# ------------------------------------------------------------------------------------------- values, strict types
@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"name": "a" * 5000}, "name: String should have at most 64 characters"),
        ({"duration": 1e9}, "duration: 1e+09 s at controller.rate_hz 30 is 3e+10 control steps, over limits.max_steps"),
        ({"duration": float("inf")}, "duration: Input should be a finite number (got .inf)"),
        ({"controller__epsilon": 1e308}, "controller.epsilon: at most 100"),
        ({"controller__eta": 1e300}, "controller.eta: at most 1e+06"),
        ({"robot__initial_error": [float("nan"), 0.0, 0.0]}, "robot.initial_error[0]: Input should be a finite number"),
        ({"target__g_tr": [-2.5, float("inf"), 0.0]}, "target.g_tr[1]: Input should be a finite number"),
        ({"camera__mount": [float("inf"), 0.0]}, "camera.mount[0]: Input should be a finite number"),
        ({"controller__K": [-0.5, float("nan"), -0.5]}, "controller.K: must be finite"),
        ({"controller__K": [1e308, -0.5, -0.5]}, "controller.K: entries at most 1000 1/s"),
        ({"controller__K": [-0.5, True, -0.5]}, "controller.K: must be numbers (got [-0.5, true, -0.5])"),
        ({"camera__pan__ks": float("nan")}, "camera.pan.ks: Input should be a finite number"),
        ({"camera__noise_px": float("nan")}, "camera.noise_px: Input should be a finite number"),
        ({"camera__height": True}, "camera.height: Input should be a valid integer (got true)"),
        ({"camera__width": 100_000}, "camera.width: at most 4096 px"),
        ({"camera__height": 480.0}, "camera.height: Input should be a valid integer (got 480.0)"),
        ({"duration": "5"}, "duration: Input should be a valid number (got '5')"),
        ({"seed": True}, "seed: Input should be a valid integer (got true)"),
        ({"seed": -1}, "seed: must be an integer in [0, 2^63)"),
        ({"recording__figure": "yes"}, "recording.figure: Input should be a valid boolean (got 'yes')"),
        ({"recording__enabled": 1}, "recording.enabled: Input should be a valid boolean (got 1)"),
        ({"physics__timestep": "0.01"}, "physics.timestep must be a positive number, got '0.01'"),
        ({"physics__timestep": True}, "physics.timestep must be a positive number, got True"),
        ({"limits__max_steps": 0}, "limits.max_steps: Input should be greater than or equal to 1"),
        (
            {"target__motion": [{"until": 0.01 * (i + 1), "c_r": [0.0, 0.0, 0.0]} for i in range(10_000)]},
            "target.motion: 10000 segments, over limits.max_segments = 1000",
        ),
        ({"target__motion": [{"until": 1, "c_r": [0, 0, True]}]}, "target.motion[0].c_r[2]: Input should be a valid"),
    ],
    ids=lambda v: "-".join(v) if isinstance(v, dict) else None,
)
def test_bad_values_refused_naming_the_field(capsys, tmp_path, changes, needle):
    refused(capsys, tmp_path, fig4_with(**changes), needle)


def test_limits_can_be_raised_explicitly():
    base = yaml.safe_load(fig4_with())
    long = dict(base, duration=1e5, recording={"enabled": False})  # 3e6 steps
    with pytest.raises(scenario.ScenarioError, match="over limits.max_steps = 1000000"):
        scenario.from_dict(long)
    assert scenario.from_dict(dict(long, limits={"max_steps": 3_000_000})).duration == 1e5
    with pytest.raises(scenario.ScenarioError, match="over limits.max_steps = 2999999"):
        scenario.from_dict(dict(long, limits={"max_steps": 2_999_999}))  # the limit is on ceil(duration x rate)
    # the step count follows the control rate, not a fixed 30 Hz
    with pytest.raises(scenario.ScenarioError, match="3e\\+06 control steps"):
        scenario.from_dict(dict(long, duration=1e4, controller=dict(base["controller"], rate_hz=300.0)))
    day = dict(base, duration=86400, limits={"max_steps": 3_000_000}, recording={"enabled": False})  # the guide's
    assert scenario.from_dict(day).limits.max_steps == 3_000_000
    with pytest.raises(scenario.ScenarioError, match="max_output_mb"):  # recorded: ~6.2 GB estimated
        scenario.from_dict(dict(day, recording={"enabled": True}))
    many = [{"until": float(i + 1), "c_r": [0.0, 0.0, 0.0]} for i in range(1001)]
    with_motion = dict(base, target={"motion": many})
    with pytest.raises(scenario.ScenarioError, match="1001 segments"):
        scenario.from_dict(with_motion)
    assert len(scenario.from_dict(dict(with_motion, limits={"max_segments": 1001})).target.motion.segments) == 1001


def test_substep_limit_counts_the_finest_internal_step():
    """``limits.max_substeps``: the run's finest steps, not only its control steps: at rate_hz 1e-6 a 1e6 s run
    is one control step, yet 5e8 MuJoCo physics steps of 2 ms (the MJCF's) or 2e8 target-motion sub-steps of
    5 ms on the kinematic backend: refused, naming the step; a scenario may raise the limit, and a shorter
    physics.timestep is counted."""
    base = dict(yaml.safe_load(fig4_with()), duration=1e6, recording={"enabled": False})
    slow = dict(base, controller=dict(base["controller"], rate_hz=1e-6))
    with pytest.raises(scenario.ScenarioError, match=r"5e\+08 steps, over limits.max_substeps = 100000000"):
        scenario.from_dict(dict(slow, backend="mujoco"))
    with pytest.raises(scenario.ScenarioError, match=r"in steps of 0.002 s \(the physics timestep\)"):
        scenario.from_dict(dict(slow, backend="mujoco"))
    raised = dict(slow, backend="mujoco", limits={"max_substeps": 500_000_000, "max_render_megapixels": 1e8})
    assert scenario.from_dict(raised).limits.max_substeps == 500_000_000
    finer = dict(raised, physics={"timestep": 0.001})
    with pytest.raises(scenario.ScenarioError, match=r"1e\+09 steps"):
        scenario.from_dict(finer)
    expression = {"kind": "expression", "c_r": ["0.1", "0", "0"], "until": 1e6}
    with pytest.raises(scenario.ScenarioError, match=r"\(target.motion.max_step_s\) is 2e\+08 steps"):
        scenario.from_dict(dict(slow, target={"motion": expression}))
    assert scenario.from_dict(slow).duration == 1e6  # kinematic, constant segments: integrated exactly, 1 step
    # the shipped scenarios are far inside it: a 90 s MuJoCo run is 45,000 physics steps
    assert scenario.from_dict(dict(base, backend="mujoco", duration=90.0)).duration == 90.0


def test_output_size_limit():
    """A rendered 4096x4096 camera recorded at 30 Hz for 60 s: ~2.0 GB of JPEGs (a byte per 4 pixels) estimated,
    over the 4000 MB default; without the recording, or with image_every, it fits."""
    base = dict(yaml.safe_load(fig4_with()), backend="mujoco", duration=60.0)
    big = dict(base, camera=dict(base["camera"], width=4096, height=4096))
    est = scenario.estimated_output_bytes(scenario.from_dict(dict(big, limits={"max_output_mb": 1e9})))
    steps = 60 * 30
    expected = steps * (scenario.CSV_BYTES_PER_STEP + scenario.RRD_BYTES_PER_STEP) + steps * 4096 * 4096 / 4
    assert est == pytest.approx(expected)
    with pytest.raises(scenario.ScenarioError, match="outputs would be about 7554 MB, over limits.max_output_mb"):
        scenario.from_dict(big)
    scenario.from_dict(dict(big, recording={"enabled": False}))
    scenario.from_dict(dict(big, recording={"image_every": 4}))  # 1.9 GB
    with pytest.raises(scenario.ScenarioError, match="max_output_mb = 1000"):
        scenario.from_dict(dict(big, recording={"image_every": 4}, limits={"max_output_mb": 1000}))


def test_set_values_are_strict_too(capsys, tmp_path):
    for item, needle in [
        ("camera.height=true", "camera.height: Input should be a valid integer (got true)"),
        ("recording.figure=yes", "recording.figure: Input should be a valid boolean (got 'yes')"),
        ("duration=.inf", "duration: Input should be a finite number"),
        ("controller.epsilon=1e308", "controller.epsilon: at most 100"),
    ]:
        rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", "--no-record", "--set", item)
        assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert scenario.load(FIG4, overrides=["duration=1e1"]).duration == 10.0  # YAML 1.2 float


def test_debug_prints_the_traceback(capsys, tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text(fig4_with(camera__height=True))
    rc, err = run_cli(capsys, "run", f, "--debug", "--no-record")
    assert rc == 2 and "camera.height" in err.splitlines()[0] and "Traceback" in err


# ------------------------------------------------------------------------------------------- output arguments
def test_out_an_existing_file(capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "file", *FAST)
    assert rc == 2 and err.strip() == f"tfservo: error: --out {tmp_path / 'file'}: exists and is not a directory"
    assert (tmp_path / "file").read_text() == "x"


def test_out_an_unwritable_directory(capsys, tmp_path):
    rc, err = run_cli(capsys, "run", FIG4, "--out", "/proc/tfservo/out", *FAST)  # not writable even for root
    assert rc == 2 and "--out /proc/tfservo/out: cannot write there" in err and len(err.splitlines()) == 1
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "new" / "deeper", *FAST)
    assert rc == 0, err  # a missing directory is created
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        rc, err = run_cli(capsys, "run", FIG4, "--out", ro / "x", *FAST)
        assert rc == 2 and "Permission denied" in err


def test_the_probe_leaves_nothing_behind(tmp_path):
    cli.check_out_dir(tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []


def test_report_out_a_directory(capsys, tmp_path):
    run_dir = tmp_path / "run"
    assert run_cli(capsys, "run", FIG4, "--out", run_dir, *FAST)[0] == 0
    rc, err = run_cli(capsys, "report", run_dir, "--out", tmp_path)
    assert rc == 2 and f"--out {tmp_path}: is a directory" in err and len(err.splitlines()) == 1
    rc, err = run_cli(capsys, "report", run_dir, "--out", tmp_path / "nowhere" / "r.html")
    assert rc == 2 and "is not a directory" in err


def test_connect_to_an_absent_viewer_fails_fast(capsys, tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST, "--connect", url)
    assert time.perf_counter() - t0 < 5
    assert rc == 2 and f"--connect {url}: no viewer at 127.0.0.1:{port}" in err
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------------------------ exit codes
def test_unexpected_error_exit_3_with_error_log(capsys, tmp_path, monkeypatch):
    from tfservo.apps import api

    def broken(*a, **k):
        raise ZeroDivisionError("planted")

    monkeypatch.setattr(api, "run_scenario", broken)
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST)
    log = tmp_path / "o" / "error.log"
    assert rc == 3
    assert errors(err) == [f"tfservo: error: unexpected ZeroDivisionError: planted (traceback in {log})"]
    assert "Traceback" in log.read_text() and "in broken" in log.read_text()
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST, "--debug")
    assert rc == 3 and "Traceback" in err


def test_a_failure_after_the_loop_is_exit_3_not_2(capsys, tmp_path, monkeypatch):
    """A full disk while writing metrics.json (after the loop): the run failed, it was not bad input."""
    from tfservo.apps import rundir

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(rundir.RunWriter, "finish", full)
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST)
    assert rc == 3 and "unexpected OSError" in err and "No space left on device" in err
    assert len(errors(err)) == 1 and "Traceback" not in err


def test_a_build_error_is_still_bad_input(capsys, tmp_path):
    """Refused while building, before the loop (C_bar singular): exit 2."""
    sets = ["--set", "controller.epsilon=100", "--set", "controller.eta=1e6"]
    rc, err = run_cli(capsys, "run", FIG4, "--out", tmp_path / "o", *FAST, *sets)
    assert rc == 2 and "singular" in err and len(errors(err)) == 1


# ----------------------------------------------------------------------------------------------------- sweeps
SWEEP = SCENARIOS / "sweeps" / "noise.yaml"


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"repetitions": True}, "repetitions: must be a number, not true"),
        ({"seed": "3"}, "seed: must be a number, not the text '3'"),
        (
            {"axes": [{"key": "camera.noise_px", "random": {"uniform": {"low": 0.0, "high": float("nan")}}, "n": 3}]},
            "Input should be a finite number",
        ),
        (
            {"axes": [{"key": "camera.noise_px", "random": {"uniform": {"low": 0.0, "high": True}}, "n": 3}]},
            "must be a number, not true",
        ),
        (
            {"axes": [{"key": "camera.noise_px", "random": {"uniform": {"low": 0.0, "high": 1.0}}, "n": 10**9}]},
            "axes: 5e+09 runs",
        ),
    ],
    ids=["bool_repetitions", "text_seed", "nan_high", "bool_high", "too_many_runs"],
)
def test_bad_sweeps_refused(capsys, tmp_path, change, needle):
    data = yaml.safe_load(SWEEP.read_text()) | change
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data).replace("scenario: ../", f"scenario: {SCENARIOS}/"))
    rc, err = run_cli(capsys, "sweep", f, "--out", tmp_path / "o")
    assert rc == 2 and needle in err and err.startswith(f"tfservo: error: {f}: "), err
    assert len(err.strip().splitlines()) == 1


def test_a_sweep_alias_bomb_is_refused(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(SWEEP.read_text().replace("\nci:", "\nci_old:") + bomb(9))
    t0 = time.perf_counter()
    with pytest.raises(sweep.SweepError, match="expands to more than 300000 nodes through aliases"):
        sweep.load_sweep(f)
    assert time.perf_counter() - t0 < 1.0


def test_console_alias_bomb_and_a_short_run_in_a_memory_limit(tmp_path):
    """``python -m tfservo run`` as a user runs it, under a 3 GB address-space limit (the tester's bomb grew to
    3.6 GB): the bomb is exit 2 with one line, a short valid run exit 0."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    bad = tmp_path / "bomb.yaml"
    bad.write_text(FIG4.read_text().replace("\nci:", "\nci_old:") + bomb(9))
    for f, code in ((bad, 2), (FIG4, 0)):
        p = subprocess.run(
            [sys.executable, "-m", "tfservo", "run", str(f), "--out", str(tmp_path / f.stem), *FAST],
            capture_output=True,
            text=True,
            timeout=120,
            preexec_fn=limit,
        )
        assert p.returncode == code, p.stderr
        assert "Traceback" not in p.stderr
        assert len(errors(p.stderr)) == (1 if code else 0), p.stderr
