"""CLI contract (docs/design.rst): outputs, --set, --check, exit codes, one-line errors without tracebacks."""

import csv
import json
import subprocess
import sys

import pytest
import yaml
from conftest import SCENARIOS, run

from tfservo import COLUMNS
from tfservo.runner import scenario

FAST = ["--set", "duration=8", "--set", "recording.figure=false", "--no-record"]


def tfservo(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "tfservo", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def test_run_writes_the_outputs(tmp_path):
    out = tmp_path / "run"
    p = tfservo("run", SCENARIOS / "fig4_pan_fixed_target.yaml", "--out", out, *FAST, "--set", "camera.pan.ks=2.5")
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    required = [
        "scenario",
        "backend",
        "eps_f",
        "max_norm_g_after",
        "final_norm_g",
        "final_norm_zhat",
        "at_rest",
        "est_error_max",
        "est_error_rms",
        "gamma1_observed",
        "segments",
        "wall_s",
        "sim_s",
        "real_time_factor",
        "checks",
        "detections_lost",
        "saturated_steps",
        "interrupted",
    ]
    assert not [k for k in required if k not in m]
    assert m["scenario"] == "fig4_pan_fixed_target" and m["sim_s"] == pytest.approx(8.0)
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 * 30 + 1
    assert set(COLUMNS) <= set(rows[0])
    resolved = yaml.safe_load((out / "scenario.resolved.yaml").read_text())
    assert resolved["camera"]["pan"]["ks"] == 2.5 and resolved["duration"] == 8
    # the resolved file is itself a valid scenario that reproduces the run
    assert scenario.from_dict(resolved).camera.pan.ks == 2.5


def test_check_exit_codes(tmp_path):
    ok = tfservo(
        "run",
        SCENARIOS / "ideal_true_fixed_target.yaml",
        "--out",
        tmp_path / "a",
        "--check",
        "--no-record",
        "--set",
        "recording.figure=false",
    )
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "[PASS]" in ok.stdout and "[FAIL]" not in ok.stdout
    # an impossible bound: the check must fail with exit 1 and say which
    bad = tfservo(
        "run",
        SCENARIOS / "ideal_true_fixed_target.yaml",
        "--out",
        tmp_path / "b",
        "--check",
        "--no-record",
        "--set",
        "recording.figure=false",
        "--set",
        "expect.final_norm_g={le: 0.01}",
    )
    assert bad.returncode == 1
    assert "[FAIL] final_norm_g" in bad.stdout
    # without --check the same run succeeds
    assert (
        tfservo(
            "run",
            SCENARIOS / "ideal_true_fixed_target.yaml",
            "--out",
            tmp_path / "c",
            "--no-record",
            "--set",
            "recording.figure=false",
            "--set",
            "expect.final_norm_g={le: 0.01}",
        ).returncode
        == 0
    )


BAD = {
    "unknown_key.yaml": ("name: x\ncamera: {fovx: 90}\n", "camera.fovx: unknown key"),
    "bad_type.yaml": ("name: x\nduration: soon\n", "duration"),
    "negative.yaml": ("name: x\ncontroller: {epsilon: -0.3}\n", "controller.epsilon"),
    "bad_name.yaml": ("name: Fig 5\n", "name"),
    "not_hurwitz.yaml": ("name: x\ncontroller: {K: [-0.5, 0.5, -0.5]}\n", "controller.K: must be Hurwitz"),
    "bad_units.yaml": ("name: x\ncamera: {units: inches}\n", "camera.units"),
    "bad_motion.yaml": (
        "name: x\ntarget: {motion: [{until: 5, c_r: [0, 0, 0]}, {until: 3, c_r: [0, 0, 0]}]}\n",
        "target.motion",
    ),
    "bad_expr.yaml": ("name: x\nexpect: {final_norm_g: {le: 'eps_f + bogus'}}\n", "bogus"),
    "not_yaml.yaml": ("name: [x\n", "not valid YAML"),
    "list.yaml": ("- 1\n- 2\n", "mapping"),
}


@pytest.mark.parametrize("fname", sorted(BAD))
def test_bad_scenario_one_line_exit_2(tmp_path, fname):
    text, needle = BAD[fname]
    f = tmp_path / fname
    f.write_text(text)
    p = tfservo("run", f, "--out", tmp_path / "o", "--no-record")
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert needle in lines[0]


def test_missing_file_and_bad_override(tmp_path):
    p = tfservo("run", tmp_path / "nope.yaml")
    assert p.returncode == 2 and "cannot read" in p.stderr and "Traceback" not in p.stderr
    p = tfservo("run", SCENARIOS / "fig3_fixed_pan_fixed_target.yaml", "--set", "camera.rate_hz", "--no-record")
    assert p.returncode == 2 and "section.key=value" in p.stderr
    p = tfservo("run", SCENARIOS / "fig3_fixed_pan_fixed_target.yaml", "--set", "camera.rate_hz=-3", "--no-record")
    assert p.returncode == 2 and "camera.rate_hz" in p.stderr


def test_target_lost_exits_3_with_partial_outputs(tmp_path):
    """A 20 deg camera on a fixed pan: the transverse manoeuvres (heading swings up to atan(eps eta) = 17 deg) turn
    the target out of view; after camera.max_lost_s the run fails, with partial outputs written."""
    out = tmp_path / "lost"
    p = tfservo(
        "run",
        SCENARIOS / "fig3_fixed_pan_fixed_target.yaml",
        "--out",
        out,
        *FAST,
        "--set",
        "camera.fovx_deg=20",
        "--set",
        "robot.initial_error=[-0.2, 0.0, 0.0]",
    )
    assert p.returncode == 3, p.stdout + p.stderr
    assert "target lost for more than camera.max_lost_s" in p.stderr and "Traceback" not in p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["error"] and 30 <= m["detections_lost"] <= 32  # ~1 s of frames at 30 Hz from the loss to the failure
    assert 0 < m["sim_s"] < 8 and (out / "trajectory.csv").is_file()
    # the target out of view from the start: the run cannot begin
    p = tfservo(
        "run",
        SCENARIOS / "fig3_fixed_pan_fixed_target.yaml",
        "--out",
        tmp_path / "l2",
        *FAST,
        "--set",
        "robot.initial_error=[-1.0, 0.0, 1.2]",
    )
    assert p.returncode == 3 and "not fully visible in the first camera frame" in p.stderr


def test_deterministic_given_the_seed(tmp_path):
    scn = scenario.load(
        SCENARIOS / "fig5_pan_moving_target.yaml",
        overrides=["duration=5", "camera.noise_px=0.5", "recording.figure=false"],
    )
    a, b = run(scn), run(scn)
    assert (a.trajectory["g_x"] == b.trajectory["g_x"]).all()
    c = run(
        scenario.load(
            SCENARIOS / "fig5_pan_moving_target.yaml", overrides=["duration=5", "camera.noise_px=0.5", "seed=1"]
        )
    )
    assert (a.trajectory["g_x"] != c.trajectory["g_x"]).any()


def test_check_suite_table_and_exit_code(tmp_path):
    d = tmp_path / "suite"
    d.mkdir()
    good = yaml.safe_load((SCENARIOS / "ideal_true_fixed_target.yaml").read_text())
    good["ci"] = {"duration": 40}
    (d / "good.yaml").write_text(yaml.safe_dump(good))
    bad = dict(good, name="too_tight", ci={"duration": 40, "expect": {"final_norm_g": {"le": 0.05}}})
    (d / "bad.yaml").write_text(yaml.safe_dump(bad))
    p = tfservo("check", d, "--ci", "--out", tmp_path / "out")
    assert p.returncode == 1, p.stdout + p.stderr
    rows = {ln.split()[0]: ln for ln in p.stdout.splitlines() if ln.startswith(("ideal_", "too_tight"))}
    assert "PASS" in rows["ideal_true_fixed_target"] and "kinematic" in rows["ideal_true_fixed_target"]
    assert "FAIL" in rows["too_tight"] and "final_norm_g" in rows["too_tight"]
    assert "1 passed, 1 failed" in p.stdout
    # the ci: block's duration and its own expect: were used
    m = json.loads((tmp_path / "out" / "too_tight" / "metrics.json").read_text())
    assert m["sim_s"] == pytest.approx(40.0) and [c["name"] for c in m["checks"]] == ["final_norm_g"]
    assert (tmp_path / "out" / "ideal_true_fixed_target" / "figure.png").is_file()
    # report over the two runs
    rep = tfservo(
        "report",
        tmp_path / "out" / "ideal_true_fixed_target",
        tmp_path / "out" / "too_tight",
        "--out",
        tmp_path / "report.html",
    )
    assert rep.returncode == 0, rep.stderr
    html = (tmp_path / "report.html").read_text()
    assert "ideal_true_fixed_target" in html and "too_tight" in html
    assert tfservo("report", tmp_path, "--out", tmp_path / "r.html").returncode == 2  # not a run directory


def test_check_rejects_missing_path(tmp_path):
    p = tfservo("check", tmp_path / "nowhere")
    assert p.returncode == 2 and "no such file" in p.stdout


def test_interrupted_run_leaves_a_readable_recording(tmp_path):
    """Ctrl-C during the loop: exit 3, metrics say interrupted, and recording.rrd is complete (renamed only after
    a clean close), readable by Rerun's own reader."""
    import signal
    import time

    from rerun.chunk import RrdReader

    out = tmp_path / "int"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tfservo",
            "run",
            str(SCENARIOS / "fig5_pan_moving_target.yaml"),
            "--out",
            str(out),
            "--set",
            "duration=5000",
            "--set",
            "recording.figure=false",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out / "recording.rrd.tmp").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)  # well inside the control loop
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    assert "Traceback" not in err and "interrupted" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and 0 < m["sim_s"] < 5000
    assert not (out / "recording.rrd.tmp").exists()
    reader = RrdReader(out / "recording.rrd")
    assert [r.application_id for r in reader.recordings()] == ["tfservo-fig5_pan_moving_target"]
    paths = {c.entity_path for c in reader.stream().to_chunks()}
    assert {"/timeseries/norm/g", "/docs/metrics"} <= paths
