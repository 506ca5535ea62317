"""``tfservo check``: the regression suite. Runs every scenario found, one table row each, exit 1 if any fails.

With ``ci=True`` each scenario runs in its CI form: its optional ``ci:`` block overrides keys (shorter duration,
lower resolution) and may carry its own ``expect:``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from . import scenario
from .api import run_scenario
from .metrics import FAIL, NOT_EVALUATED, check_status, checks_ok, count_statuses, unevaluable_checks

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
    if check_status(c) == NOT_EVALUATED:
        return f"{c['name']} N/E"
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
    strict: bool = False,
    log: Callable[[str], None] = print,
) -> int:
    """Run every scenario of ``paths`` (files or directories), print a row each; exit code 0, 1 (a failure), 2.

    A scenario passes when it ran and none of its checks failed; checks it could not evaluate (status
    ``not_evaluated``) are counted and listed, and fail the scenario only with ``strict``."""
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
    rows, n_fail, n_ne = [], 0, 0
    t_all = time.perf_counter()
    for scn in scns:
        for line in unevaluable_checks(scn.expect, scn.duration):
            log(f"{scn.name}: warning: check not evaluable, {line}")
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
        counts = count_statuses(checks)
        passed = not err and bool(checks) and checks_ok(checks, strict=strict)
        if not checks and not err:
            err = "no expect: block (nothing checked)"
        n_fail += not passed
        n_ne += bool(counts[NOT_EVALUATED])
        detail = "; ".join(_short(c) for c in checks) + (f"  [{err}]" if err else "")
        log(f"{scn.name:<{width}}  {scn.backend:<9} {'PASS' if passed else 'FAIL':<6} {wall:>7.1f}  {detail}")
        for c in checks:
            if check_status(c) == FAIL:
                log(f"{'':<{width}}  -> FAILED {c['name']}: {c['value']} vs bound {c['bound']} ({c['bound_expr']})")
            elif check_status(c) == NOT_EVALUATED:
                log(f"{'':<{width}}  -> NOT EVALUATED {c['name']}: {c.get('reason')}")
        rows.append(
            {
                "scenario": scn.name,
                "backend": scn.backend,
                "passed": passed,
                "checks_count": counts,
                "wall_s": wall,
                "error": err,
                "checks": checks,
            }
        )
    ne = f", {n_ne} with checks not evaluated{' (failed: --strict)' if strict else ''}" if n_ne else ""
    log(f"{len(scns) - n_fail} passed, {n_fail} failed{ne} in {time.perf_counter() - t_all:.1f} s")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "check.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    return EXIT_FAIL if n_fail else EXIT_OK
