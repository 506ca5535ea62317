"""The Python examples of the README and of the user guide (docs/guide.rst) run as written (the API a newcomer
copies): each block from an empty temporary directory with ``scenarios/`` linked in, then what its section claims."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT
from docblocks import blocks_by_section, code_blocks, section

import tfservo
from tfservo.runner.registry import CATEGORIES

GUIDE = ROOT / "docs" / "guide.rst"
#: The pages whose every Python block runs.
PAGES = (ROOT / "README.md", GUIDE)
BLOCKS = [(page, title, n, block) for page in PAGES for title, n, block in blocks_by_section(page, "python")]


def _python_api(ns: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result, biased = ns["result"], ns["biased"]
    assert result.passed and result.error is None
    assert (tmp_path / "runs/fig4_api/metrics.json").is_file() and (tmp_path / "runs/fig4_api/figure.png").is_file()
    assert (tmp_path / "runs/fig4_biased/trajectory.csv").is_file()
    assert len(ns["peaks"]) == len(biased.trajectory)
    # a 2 cm bias on the estimate shifts where the loop settles: the final ||g|| differs from the unbiased run's
    assert abs(biased.metrics["final_norm_g"] - result.metrics["final_norm_g"]) > 1e-3
    assert "max_norm_g_after" not in capsys.readouterr().err


def _extending(ns: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    yaml_block = yaml.safe_load(code_blocks(section(GUIDE, "Extending"), "yaml")[0])
    scn = tfservo.load_scenario(ROOT / "scenarios/fig4_pan_fixed_target.yaml", ["duration=20"])
    data = scn.model_dump(mode="json") | {"estimator": yaml_block["estimator"]}
    scn = tfservo.runner.scenario.from_dict(data)
    sim = tfservo.build(scn, log=lambda s: None)
    assert type(sim.estimator).__name__ == "Lagged" and len(sim.estimator.queue) == 5
    res = sim.run()
    assert res.error is None and res.metrics["est_error_max"] > 0.01  # five frames late: an error shows


def _first_look(ns: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert ns["result"].error is None and ns["result"].metrics["final_norm_g"] < 0.5


#: What the block of a section claims, beyond running: (page name, section) -> check(ns, tmp_path, capsys).
CHECKS: dict[tuple[str, str], Callable[[dict[str, Any], Path, pytest.CaptureFixture[str]], None]] = {
    ("guide.rst", "Python API"): _python_api,
    ("guide.rst", "Extending"): _extending,
    ("README.md", "A first look"): _first_look,
}


def test_the_pages_have_their_examples():
    """The blocks the checks are written for exist (a renamed section would otherwise skip its check)."""
    found = {(page.name, title) for page, title, _, _ in BLOCKS}
    assert set(CHECKS) <= found, f"no Python block under {sorted(set(CHECKS) - found)}"


@pytest.mark.parametrize(
    "page, title, n, block", BLOCKS, ids=[f"{p.name}:{t}:{n}".replace(" ", "_") for p, t, n, _ in BLOCKS]
)
def test_python_block_runs(page, title, n, block, tmp_path, monkeypatch, capsys):
    (tmp_path / "scenarios").symlink_to(ROOT / "scenarios")
    monkeypatch.chdir(tmp_path)
    registered = {c: set(tfservo.REGISTRY.names(c)) for c in CATEGORIES}
    ns: dict[str, Any] = {}
    try:
        exec(compile(block, f"{page.name} ({title}, block {n})", "exec"), ns)
        check = CHECKS.get((page.name, title or ""))
        if check is not None:
            check(ns, tmp_path, capsys)
    finally:  # a block that registers a component (Extending) leaves the registry as it found it
        for c, names in registered.items():
            for name in set(tfservo.REGISTRY.names(c)) - names:
                tfservo.REGISTRY.unregister(c, name)


def test_extension_table_names_real_protocols():
    table = section(GUIDE, "Extending")
    for name in ("Estimator", "Controller", "World", "Motion", "RenderingWorld", "FunctionMotion"):
        assert f"``{name}``" in table
        assert hasattr(tfservo, name) or hasattr(tfservo.parts.camera, name), name
    with pytest.raises(KeyError):
        tfservo.REGISTRY.get("estimator", "lagged")  # the example cleaned up after itself
