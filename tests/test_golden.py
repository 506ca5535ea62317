"""Golden runs (tfservo.runner.golden): stored, compared with per-backend tolerances, updated by one command."""

from __future__ import annotations

import json

import pytest
import yaml
from conftest import SCENARIOS

import tfservo
from tfservo.apps.suite import run_suite
from tfservo.runner import bounds, golden


@pytest.fixture
def short_scenario(tmp_path):
    """Fig. 5's kinematic scenario shortened to 12 s (the model-free estimate, pan tracking, a moving target)."""
    data = yaml.safe_load((SCENARIOS / "fig5_pan_moving_target.yaml").read_text())
    data["duration"] = 12.0
    data["target"]["motion"] = [{"until": 4, "c_r": [0.0, 0.0, 0.0]}, {"until": 8, "c_r": [0.2, 0.0, 0.1]}]
    data["expect"] = {"max_norm_g_after": {"t": 6.0, "le": 2.0}}
    data["recording"] = {"figure": False}
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _suite(path, lines, **kw):
    return run_suite([path], ci=True, log=lines.append, **kw)


def test_update_then_compare_then_a_moved_value_fails(short_scenario):
    gfile = short_scenario.parent / "golden" / "fig5_pan_moving_target.json"
    lines: list[str] = []
    assert _suite(short_scenario, lines, update_golden=True) == 0
    assert "golden stored (new entry)" in "\n".join(lines)
    stored = json.loads(gfile.read_text())["forms"]["ci"]
    assert stored["backend"] == "kinematic" and len(stored["trajectory"]["t"]) == len(golden.TIME_FRACTIONS)
    assert stored["trajectory"]["t"][-1] == pytest.approx(12.0, abs=0.05)

    lines.clear()
    assert _suite(short_scenario, lines) == 0  # deterministic: the rerun matches
    assert "golden ok" in "\n".join(lines)

    # a planted change of 1e-11 relative (inside the kinematic tolerance): still a match ...
    data = json.loads(gfile.read_text())
    x = data["forms"]["ci"]["trajectory"]["g_x"][2]
    data["forms"]["ci"]["trajectory"]["g_x"][2] = x * (1 + 1e-11)
    gfile.write_text(json.dumps(data))
    lines.clear()
    assert _suite(short_scenario, lines) == 0

    # ... 1e-7 relative (outside): the row fails, names the value and the update command
    data["forms"]["ci"]["trajectory"]["g_x"][2] = x * (1 + 1e-7)
    data["forms"]["ci"]["metrics"]["final_norm_zhat"] *= 1.01
    gfile.write_text(json.dumps(data))
    lines.clear()
    assert _suite(short_scenario, lines) == 1
    out = "\n".join(lines)
    assert "FAIL" in out and "golden: 2 of" in out
    assert "g_x(t=" in out and "final_norm_zhat" in out and "--update-golden" in out

    # the update is the one command; it lists what changed and then the run matches again
    lines.clear()
    assert _suite(short_scenario, lines, update_golden=True) == 0
    out = "\n".join(lines)
    assert "golden updated (2 changed)" in out and "-> golden g_x(t=" in out
    lines.clear()
    assert _suite(short_scenario, lines) == 0


def test_overrides_skip_the_comparison(short_scenario):
    lines: list[str] = []
    assert run_suite([short_scenario], ci=True, log=lines.append, overrides=["controller.eta=1.2"]) == 0
    assert "golden skipped" in "\n".join(lines)
    assert not (short_scenario.parent / "golden").exists()  # nothing stored without a reviewed update


def _snap(**metrics):
    traj = {"t": [0.0, 1.0], **{c: [0.1, 0.2] for c in golden.COLUMNS}}
    return {"backend": "x", "steps": 31, "trajectory": traj, "metrics": metrics}


def test_compare_tolerances():
    kin, mj = golden.TOLERANCES["kinematic"], golden.TOLERANCES["mujoco"]
    a = _snap(final_norm_g=0.5, saturated_steps=3, **{"detection_error_px.max": 0.4})
    assert golden.compare(a, a, kin)[0] == []
    # relative: 0.5 (1 + 2e-9) is outside rtol 1e-9 + atol 1e-9 / 0.5 ... 1e-9 abs is inside
    assert (
        golden.compare(a, _snap(final_norm_g=0.5 + 1.2e-9, saturated_steps=3, **{"detection_error_px.max": 0.4}), kin)[
            0
        ]
        == []
    )
    moved = golden.compare(
        a, _snap(final_norm_g=0.5 + 3e-9, saturated_steps=3, **{"detection_error_px.max": 0.4}), kin
    )[0]
    assert [d.split(":")[0] for d in moved] == ["final_norm_g"]
    # counts are exact for the kinematic backend, ignored for the rendered one
    b = _snap(final_norm_g=0.5, saturated_steps=4, **{"detection_error_px.max": 0.4})
    assert [d.split(":")[0] for d in golden.compare(a, b, kin)[0]] == ["saturated_steps"]
    assert golden.compare(a, b, mj)[0] == []
    # the rendered backend: 0.04 m inside, 0.06 outside; pixels 0.09 inside, 0.11 outside
    c = _snap(final_norm_g=0.54, saturated_steps=3, **{"detection_error_px.max": 0.49})
    assert golden.compare(a, c, mj)[0] == []
    d = _snap(final_norm_g=0.56, saturated_steps=3, **{"detection_error_px.max": 0.51})
    assert sorted(x.split(":")[0] for x in golden.compare(a, d, mj)[0]) == ["detection_error_px.max", "final_norm_g"]
    # alpha and the commands are not compared for the rendered backend; g is
    e = json.loads(json.dumps(a))
    e["trajectory"]["alpha"][1] += 1.0
    assert golden.compare(a, e, mj)[0] == [] and golden.compare(a, e, kin)[0]
    e["trajectory"]["g_y"][1] += 0.06
    assert [x.split(":")[0] for x in golden.compare(a, e, mj)[0]] == ["g_y(t=1)"]
    # a metric that became undefined, a changed time grid, a changed step count
    assert golden.compare(a, _snap(final_norm_g=None, saturated_steps=3, **{"detection_error_px.max": 0.4}), mj)[0]
    f = json.loads(json.dumps(a))
    f["trajectory"]["t"][1] = 1.01
    assert "trajectory times" in golden.compare(a, f, kin)[0][0]
    f = json.loads(json.dumps(a))
    f["steps"] = 32
    assert golden.compare(a, f, mj)[0][0].startswith("steps")


def test_every_shipped_scenario_has_its_ci_golden_entry():
    """`tfservo check scenarios/ --ci` compares each shipped scenario: each must have a stored CI-form entry."""
    for path in sorted(SCENARIOS.glob("*.yaml")):
        name = yaml.safe_load(path.read_text())["name"]
        gfile = golden.golden_path(path, name)
        assert gfile.exists(), f"{gfile} missing: run tfservo check {path} --ci --update-golden"
        entry = json.loads(gfile.read_text())["forms"]["ci"]
        assert entry["metrics"]["max_norm_g_after.value"] is not None, path


def test_golden_values_as_bound_names(short_scenario):
    """A bound may name the stored reference: golden_<metric> (one mechanism with the reviewed references)."""
    assert set(golden.REFERENCE_NAMES) <= set(bounds.NAMES)
    lines: list[str] = []
    assert _suite(short_scenario, lines, update_golden=True) == 0
    env = golden.reference_env(short_scenario, "fig5_pan_moving_target", "ci")
    stored = json.loads(golden.golden_path(short_scenario, "fig5_pan_moving_target").read_text())["forms"]["ci"]
    assert env["golden_max_norm_g_after"] == stored["metrics"]["max_norm_g_after.value"]
    assert golden.reference_env(short_scenario, "fig5_pan_moving_target", "full")["golden_final_norm_g"] is None
    # a bound just below the stored value fails, just above passes
    data = yaml.safe_load(short_scenario.read_text())
    for margin, rc in (("- 1.0e-6", 1), ("+ 1.0e-6", 0)):
        data["expect"] = {"max_norm_g_after": {"t": 6.0, "le": f"golden_max_norm_g_after {margin}"}}
        short_scenario.write_text(yaml.safe_dump(data))
        lines.clear()
        assert _suite(short_scenario, lines) == rc, "\n".join(lines)
    # the loaded scenario carries the number (scenario.resolved.yaml records the bound as checked)
    scn = tfservo.load_scenario(short_scenario, ci=True)
    assert scn.expect.max_norm_g_after.le == f"{env['golden_max_norm_g_after']!r} + 1.0e-6"
    # without a stored entry for the form the name stays, and the check fails instead of passing
    full = tfservo.build(tfservo.load_scenario(short_scenario), log=lambda s: None).run()
    (c,) = full.checks
    assert c["bound_expr"] == "golden_max_norm_g_after + 1.0e-6" and not c["passed"]
