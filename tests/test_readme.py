"""The README's Python examples run as written (the API a newcomer copies)."""

from __future__ import annotations

import re

import pytest
from conftest import ROOT

import tfservo


def _block(heading: str, lang: str) -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    m = re.search(rf"```{lang}\n(.*?)```", section, re.S)
    assert m, f"no {lang} block under '## {heading}'"
    return m.group(1)


def test_python_api_example_runs(tmp_path, monkeypatch, capsys):
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_block("Python API", "python"), "README.md", "exec"), ns)
    result, biased = ns["result"], ns["biased"]
    assert result.passed and result.error is None
    assert (tmp_path / "runs/fig4_api/metrics.json").is_file() and (tmp_path / "runs/fig4_api/figure.png").is_file()
    assert (tmp_path / "runs/fig4_biased/trajectory.csv").is_file()
    assert len(ns["peaks"]) == len(biased.trajectory)
    # a 2 cm bias on the estimate shifts where the loop settles: the final ||g|| differs from the unbiased run's
    assert abs(biased.metrics["final_norm_g"] - result.metrics["final_norm_g"]) > 1e-3
    assert "max_norm_g_after" not in capsys.readouterr().err


def test_extending_example_registers_and_runs(tmp_path, monkeypatch):
    ns: dict = {}
    exec(compile(_block("Extending", "python"), "README.md", "exec"), ns)
    try:
        import yaml

        yaml_block = yaml.safe_load(_block("Extending", "yaml"))
        scn = tfservo.load_scenario(ROOT / "scenarios/fig4_pan_fixed_target.yaml", ["duration=20"])
        data = scn.model_dump(mode="json") | {"estimator": yaml_block["estimator"]}
        scn = tfservo.runner.scenario.from_dict(data)
        sim = tfservo.build(scn, log=lambda s: None)
        assert type(sim.estimator).__name__ == "Lagged" and len(sim.estimator.queue) == 5
        res = sim.run()
        assert res.error is None and res.metrics["est_error_max"] > 0.01  # five frames late: an error shows
    finally:
        tfservo.REGISTRY.unregister("estimator", "lagged")


def test_extension_table_names_real_protocols():
    table = (ROOT / "README.md").read_text().split("## Extending", 1)[1]
    for name in ("Estimator", "Controller", "World", "Motion", "RenderingWorld", "FunctionMotion"):
        assert f"`{name}`" in table
        assert hasattr(tfservo, name) or hasattr(tfservo.parts.camera, name), name
    with pytest.raises(KeyError):
        tfservo.REGISTRY.get("estimator", "lagged")  # the example cleaned up after itself
