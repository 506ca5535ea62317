"""The quick form of the mutation test (scripts/mutate --quick) in CI: a fixed sample of planted bugs in the core
laws (se2, transverse, control, kernels, estimators, sensor) must be caught by the law tests (tests/test_laws.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import ROOT


@pytest.mark.timeout(600)
def test_quick_mutation_score():
    """scripts/mutate --quick exits 0 when at least QUICK_MIN_SCORE of the sample (argued-equivalent mutants left out,
    scripts/mutate-equivalent.md) fails a test; ~40 s CPU."""
    before = {p: p.read_bytes() for p in (ROOT / "tfservo").rglob("*.py")}
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "mutate"), "--quick"],
        capture_output=True,
        text=True,
        timeout=590,
        cwd=ROOT,
    )
    tail = (r.stdout + r.stderr)[-4000:]
    assert r.returncode == 0, tail
    assert "mutation score" in r.stdout and "baseline" in r.stdout, tail
    assert {p: p.read_bytes() for p in (ROOT / "tfservo").rglob("*.py")} == before  # mutants only in a copy
