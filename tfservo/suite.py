"""``tfservo check``: the regression suite. Runs every scenario found, one table row each, exit 1 if any fails.

With ``ci=True`` each scenario runs in its CI form: its optional ``ci:`` block overrides keys (shorter duration,
lower resolution) and may carry its own ``expect:``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from . import golden, scenario
from .api import run_scenario

EXIT_OK, EXIT_FAIL, EXIT_INPUT = 0, 1, 2


def find_scenarios(paths: list[Path]) -> list[Path]:
    """Scenario files: given files, and every ``*.yaml`` directly inside given directories, sorted."""
    found: list[Path] = []
    for p in paths:
        if p.is_dir():
            found.extend(sorted(p.glob("*.yaml")))
        elif p.is_file():
            found.append(p)
        else:
            raise scenario.ScenarioError(f"{p}: no such file or directory")
    return found


def _short(c: dict) -> str:
    v, b = c["value"], c["bound"]
    vs = f"{v:.3g}" if isinstance(v, float) else str(v)
    bs = f"{b:.3g}" if isinstance(b, float) else str(b)
    return f"{c['name']} {vs}{'<=' if c['op'] == '<=' else '=='}{bs}"


def run_suite(
    paths: list[Path],
    *,
    ci: bool = False,
    out: Path | None = None,
    record: bool = False,
    overrides: Sequence[str] = (),
    log: Callable[[str], None] = print,
    update_golden: bool = False,
) -> int:
    """Run every scenario of ``paths`` (files or directories), print a row each; exit code 0, 1 (a failure), 2.

    Each completed run is compared with its golden entry (:func:`tfservo.golden.for_suite`; a moved value fails the
    row); ``update_golden`` stores the runs as the new golden entries instead and prints what changed."""
    try:
        files = find_scenarios(paths)
        scns = [scenario.load(f, overrides=list(overrides), ci=ci) for f in files]
    except scenario.ScenarioError as e:
        print(f"tfservo: error: {e}")
        return EXIT_INPUT
    if not scns:
        print("tfservo: error: no scenario files found")
        return EXIT_INPUT
    names = [s.name for s in scns]
    if len(set(names)) != len(names):
        print(f"tfservo: error: duplicate scenario names in {', '.join(map(str, paths))}")
        return EXIT_INPUT
    log(f"tfservo check: {len(scns)} scenario(s){' in CI form' if ci else ''}")
    width = max(len(n) for n in names)
    log(f"{'scenario':<{width}}  {'backend':<9} {'result':<6} {'wall_s':>7}  checks (value <= bound)")
    rows, n_fail = [], 0
    t_all = time.perf_counter()
    for file, scn in zip(files, scns, strict=True):
        res = None
        out_dir = out / scn.name if out is not None else None
        t0 = time.perf_counter()
        try:
            res = run_scenario(scn, out_dir, record=record, progress=False, log=lambda s: None)
            m = res.metrics
            err = res.error
        except Exception as e:  # a crash in one scenario must not hide the others' results
            m, err = {"checks": []}, f"{type(e).__name__}: {e}"
        wall = time.perf_counter() - t0
        checks = m.get("checks", [])
        passed = not err and bool(checks) and all(c["passed"] for c in checks)
        if not checks and not err:
            err = "no expect: block (nothing checked)"
        gold = golden.for_suite(file, scn.name, ci=ci, overrides=overrides, result=res, update=update_golden)
        passed = passed and not gold.failed
        n_fail += not passed
        detail = "; ".join(_short(c) for c in checks) + f"; {gold.summary()}" + (f"  [{err}]" if err else "")
        log(f"{scn.name:<{width}}  {scn.backend:<9} {'PASS' if passed else 'FAIL':<6} {wall:>7.1f}  {detail}")
        for c in checks:
            if not c["passed"]:
                log(f"{'':<{width}}  -> FAILED {c['name']}: {c['value']} vs bound {c['bound']} ({c['bound_expr']})")
        for d in gold.diffs:
            log(f"{'':<{width}}  -> golden {d}")
        if gold.failed:
            accept = f"tfservo check {file}{' --ci' if ci else ''} --update-golden"
            log(f"{'':<{width}}  -> review, then accept with: {accept}")
        rows.append(
            {
                "scenario": scn.name,
                "backend": scn.backend,
                "passed": passed,
                "wall_s": wall,
                "error": err,
                "checks": checks,
                "golden": {
                    "status": gold.status,
                    "file": str(gold.path),
                    "compared": gold.compared,
                    "diffs": gold.diffs,
                },
            }
        )
    log(f"{len(scns) - n_fail} passed, {n_fail} failed in {time.perf_counter() - t_all:.1f} s")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "check.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    return EXIT_FAIL if n_fail else EXIT_OK
