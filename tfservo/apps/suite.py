"""``tfservo check``: the regression suite. Validates every scenario file first, then runs the valid ones, one
table row each (a bad file is a row, not the end of the suite).

With ``ci=True`` each scenario runs in its CI form: its optional ``ci:`` block overrides keys (shorter duration,
lower resolution) and may carry its own ``expect:``.

Row statuses: ``pass`` (no check failed; checks the run could not evaluate, status ``not_evaluated``, are counted
and listed, and fail the scenario only with ``strict``); ``fail`` (an ``expect:`` bound failed, or nothing was
checked); ``error`` (the file is
invalid, or the scenario cannot be built: bad input); ``run_failed`` (the run failed, crashed or an output could
not be written); ``interrupted``; ``not_run`` (the suite was stopped before it). The exit code: 3 if a run failed
or the suite was interrupted, else 1 if a bound failed, else 2 if a file was invalid, else 0. ``check.json`` (under
``out``) is rewritten after every row, so a stopped suite leaves the rows so far; its ``exit_code`` is 3 until the
last write (``finished``), which carries the code the suite returns. One SIGINT (Ctrl-C), SIGTERM or
SIGHUP stops the whole suite: the current run stops cleanly with its outputs, the rest are ``not_run``.

Each completed run is also compared with its golden entry (:func:`tfservo.runner.golden.for_suite`: the trajectory at a
few fixed times and the key metrics, ``golden/NAME.json`` beside the file); a value that moved beyond its
tolerance fails the row (status ``fail``) even when every bound holds. ``update_golden`` stores the runs as the new
golden entries instead and prints what changed (``tfservo check scenarios/ --ci --update-golden``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tfservo.apps.api import run_scenario
from tfservo.core.text import one_line
from tfservo.runner import golden, scenario
from tfservo.runner.build import BuildError
from tfservo.runner.metrics import FAIL, NOT_EVALUATED, check_status, checks_ok, count_statuses, unevaluable_checks
from tfservo.runner.outputs import STALE_S, OutputError, StopSignals, remove_temporaries, strict_json, write_text_atomic

EXIT_OK, EXIT_FAIL, EXIT_INPUT, EXIT_RUN = 0, 1, 2, 3
#: Row statuses, most severe first, and the exit code each gives (the worst row decides).
STATUS_EXIT: dict[str, int] = {
    "run_failed": EXIT_RUN,
    "interrupted": EXIT_RUN,
    "not_run": EXIT_RUN,
    "fail": EXIT_FAIL,
    "error": EXIT_INPUT,
    "pass": EXIT_OK,
}


def _escaped(log: Callable[[str], None]) -> Callable[[str], None]:
    """``log`` of :func:`tfservo.core.text.one_line` of each line (no forged CI log line from a file's text)."""
    return lambda s: log(one_line(s))


def find_scenarios(paths: list[Path]) -> tuple[list[Path], list[str]]:
    """Scenario files: given files, and every ``*.yaml`` directly inside given directories, sorted; and one
    message for each path that does not exist."""
    found: list[Path] = []
    missing: list[str] = []
    for p in paths:
        if p.is_dir():
            found.extend(sorted(p.glob("*.yaml")))
        elif p.is_file():
            found.append(p)
        else:
            missing.append(f"{p}: no such file or directory")
    return found, missing


def _short(c: dict) -> str:
    if check_status(c) == NOT_EVALUATED:
        return f"{c['name']} N/E"
    v, b = c["value"], c["bound"]
    vs = f"{v:.3g}" if isinstance(v, float) else str(v)
    bs = f"{b:.3g}" if isinstance(b, float) else str(b)
    return f"{c['name']} {vs}{'<=' if c['op'] == '<=' else '=='}{bs}"


@dataclass
class Row:
    """One line of the suite: a scenario (or a file that is not one) and what became of it."""

    name: str  #: the scenario's name, or the file's path when it is invalid
    file: str  #: the scenario file
    status: str  #: see :data:`STATUS_EXIT`
    backend: str = ""
    wall_s: float = 0.0
    error: str | None = None
    checks: list[dict[str, Any]] = field(default_factory=list)
    golden: golden.Outcome | None = None  #: the golden comparison (None: the run did not get that far)

    @property
    def passed(self) -> bool:
        """The scenario ran and every check passed."""
        return self.status == "pass"

    def to_dict(self) -> dict[str, Any]:
        """The row as check.json has it."""
        return {
            "scenario": self.name,
            "file": self.file,
            "status": self.status,
            "backend": self.backend,
            "passed": self.passed,
            "wall_s": self.wall_s,
            "error": self.error,
            "checks_count": count_statuses(self.checks),
            "checks": self.checks,
            "golden": None
            if self.golden is None
            else {
                "status": self.golden.status,
                "file": str(self.golden.path),
                "compared": self.golden.compared,
                "diffs": self.golden.diffs,
            },
        }


def exit_code(rows: Sequence[Row], interrupted: bool = False) -> int:
    """The suite's exit code from its rows (the worst status decides, :data:`STATUS_EXIT`)."""
    codes = {STATUS_EXIT[r.status] for r in rows}
    if interrupted or EXIT_RUN in codes:
        return EXIT_RUN
    for code in (EXIT_FAIL, EXIT_INPUT):
        if code in codes:
            return code
    return EXIT_OK


def run_suite(
    paths: list[Path],
    *,
    ci: bool = False,
    out: Path | None = None,
    record: bool = False,
    overrides: Sequence[str] = (),
    strict: bool = False,
    log: Callable[[str], None] = print,
    update_golden: bool = False,
    allow_paths: Sequence[Path | str] = (),
) -> int:
    """Validate then run every scenario of ``paths`` (files or directories), print a row each; the exit code
    (module docstring). ``out``: each run's outputs under ``out/<name>/`` and ``out/check.json``; ``strict``: a
    check not evaluated fails its scenario; ``update_golden``: store each completed run as its golden entry;
    ``allow_paths``: directories whose files a scenario may name besides its own (``--allow-path``)."""
    with StopSignals() as own:
        stop = StopSignals.current() or own
        return _run_suite(paths, ci, out, record, overrides, strict, log, stop, update_golden, allow_paths)


def _run_suite(
    paths: list[Path],
    ci: bool,
    out: Path | None,
    record: bool,
    overrides: Sequence[str],
    strict: bool,
    log: Callable[[str], None],
    stop: StopSignals,
    update_golden: bool = False,
    allow_paths: Sequence[Path | str] = (),
) -> int:
    files, missing = find_scenarios(paths)
    log = _escaped(log)  # a row names a file and quotes keys, values, errors: each line escaped, one line
    rows: list[Row] = [
        Row(name=Path(m.split(":")[0]).name, file=m.split(":")[0], status="error", error=m) for m in missing
    ]
    valid: list[tuple[Path, scenario.Scenario]] = []
    seen: dict[str, Path] = {}
    for f in files:  # validate everything before running anything
        try:
            scn = scenario.load(f, overrides=list(overrides), ci=ci, allow_paths=allow_paths)
        except scenario.ScenarioError as e:
            rows.append(Row(name=f.name, file=str(f), status="error", error=str(e)))
            continue
        if scn.name in seen:
            err = f"{f}: duplicate scenario name {scn.name!r} (also in {seen[scn.name]})"
            rows.append(Row(name=f.name, file=str(f), status="error", error=err))
            continue
        seen[scn.name] = f
        valid.append((f, scn))
    for r in rows:
        print(f"tfservo: error: {one_line(r.error)}")  # a file's name, a key: escaped, one line
    if not valid and not rows:
        print("tfservo: error: no scenario files found")
        return EXIT_INPUT
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        remove_temporaries(out, ("check.json",), older_than_s=STALE_S)  # left by a suite killed mid-write
    bad = f", {len(rows)} invalid" if rows else ""
    log(f"tfservo check: {len(valid)} scenario(s){' in CI form' if ci else ''}{bad}")
    width = max([len(s.name) for _, s in valid] + [len(r.name) for r in rows] + [8])
    log(f"{'scenario':<{width}}  {'backend':<9} {'result':<11} {'wall_s':>7}  checks (value <= bound)")
    for r in rows:
        log(f"{r.name:<{width}}  {'':<9} {'ERROR':<11} {0.0:>7.1f}  [{r.error}]")
    t_all = time.perf_counter()
    _write_check(out, rows, interrupted=False, finished=False)
    for f, scn in valid:
        if stop.requested:
            rows.append(Row(scn.name, str(f), "not_run", scn.backend, error=f"suite interrupted ({stop.name})"))
            continue
        for line in unevaluable_checks(scn.expect, scn.duration):
            log(f"{scn.name}: warning: check not evaluable, {line}")
        row = _run_one(f, scn, out, record, strict, ci=ci, overrides=overrides, update_golden=update_golden)
        rows.append(row)
        gold = f"; {row.golden.summary()}" if row.golden is not None else ""
        detail = "; ".join(_short(c) for c in row.checks) + gold + (f"  [{row.error}]" if row.error else "")
        log(f"{scn.name:<{width}}  {scn.backend:<9} {row.status.upper():<11} {row.wall_s:>7.1f}  {detail}")
        for c in row.checks:
            if check_status(c) == FAIL:
                log(f"{'':<{width}}  -> FAILED {c['name']}: {c['value']} vs bound {c['bound']} ({c['bound_expr']})")
            elif check_status(c) == NOT_EVALUATED:
                log(f"{'':<{width}}  -> NOT EVALUATED {c['name']}: {c.get('reason')}")
        for d in row.golden.diffs if row.golden is not None else []:
            log(f"{'':<{width}}  -> golden {d}")
        if row.golden is not None and row.golden.failed:
            log(f"{'':<{width}}  -> review, then accept with: tfservo check {f}{' --ci' if ci else ''} --update-golden")
        _write_check(out, rows, interrupted=stop.requested, finished=False)
    counts = {s: sum(r.status == s for r in rows) for s in STATUS_EXIT}
    summary = ", ".join(f"{n} {s.replace('_', ' ')}" for s, n in counts.items() if n and s not in ("pass", "fail"))
    n_ne = sum(bool(count_statuses(r.checks)[NOT_EVALUATED]) for r in rows)
    ne = f", {n_ne} with checks not evaluated{' (failed: --strict)' if strict else ''}" if n_ne else ""
    log(
        f"{counts['pass']} passed, {counts['fail']} failed{ne}{', ' + summary if summary else ''} in "
        f"{time.perf_counter() - t_all:.1f} s"
    )
    _write_check(out, rows, interrupted=stop.requested, finished=True)
    if stop.requested:
        print(f"tfservo: error: suite interrupted ({stop.name}); {counts['not_run']} scenario(s) not run")
    return exit_code(rows, stop.requested)


def _run_one(
    f: Path,
    scn: scenario.Scenario,
    out: Path | None,
    record: bool,
    strict: bool,
    *,
    ci: bool = False,
    overrides: Sequence[str] = (),
    update_golden: bool = False,
) -> Row:
    out_dir = out / scn.name if out is not None else None
    t0 = time.perf_counter()
    row = Row(scn.name, str(f), "pass", scn.backend)
    if out_dir is not None and out_dir.is_symlink():  # a run would clear and write the files where it points
        row.status, row.error = "error", f"{out_dir}: a symlink is planted there (not followed); remove it"
        return row
    try:
        res = run_scenario(scn, out_dir, record=record, progress=False, log=lambda s: None)
    except (BuildError, OutputError) as e:  # bad input found while building, an unusable output directory
        row.status, row.error = "error", str(e)
    except Exception as e:  # a crash in one scenario must not hide the others' results
        row.status, row.error = "run_failed", f"{type(e).__name__}: {e}"
    else:
        row.checks = res.checks
        if res.interrupted:
            row.status, row.error = "interrupted", res.error
        elif res.error or res.output_errors:
            row.status, row.error = "run_failed", res.error or "; ".join(res.output_errors)
        elif not row.checks:
            row.status, row.error = "fail", "no expect: block (nothing checked)"
        elif not checks_ok(row.checks, strict=strict):
            row.status = "fail"
        if row.status in ("pass", "fail"):  # a completed run: its golden entry (compared, or stored on update)
            try:
                row.golden = golden.for_suite(f, scn.name, ci=ci, overrides=overrides, result=res, update=update_golden)
            except Exception as e:  # a bug in the comparison must not end the suite (a bad file is `invalid`)
                row.status, row.error = "run_failed", f"golden comparison: {type(e).__name__}"
            else:
                if row.golden.failed:  # the row says which values moved (row.golden); no error: the run completed
                    row.status = "fail"
                elif row.golden.status == "invalid":  # a bad golden file: bad input, this row only (a failed
                    row.error = row.golden.error  # bound still fails the row: exit 1 outranks 2)
                    row.status = "error" if row.status == "pass" else row.status
    row.wall_s = time.perf_counter() - t0
    return row


def _write_check(out: Path | None, rows: list[Row], *, interrupted: bool, finished: bool) -> None:
    """check.json: the rows so far, ``interrupted``, ``finished`` and the exit code (strict JSON, written
    atomically). Until the suite has finished, ``exit_code`` is 3 (:data:`EXIT_RUN`, "not done"), never a code that
    claims success: a suite killed mid-way, or ended by an unexpected error, leaves a check.json that fails a CI
    job reading it. The last write, at the end, carries the code the process exits with."""
    if out is None:
        return
    code = exit_code(rows, interrupted) if finished else EXIT_RUN
    doc = {"interrupted": interrupted, "finished": finished, "exit_code": code, "rows": [r.to_dict() for r in rows]}
    write_text_atomic(out / "check.json", strict_json(doc))
