"""Command line: ``tfservo run | check | analyze | report | sweep | bench`` (exit codes in docs/design.rst: 0 ok, 1
check failed, 2 bad input, 3 the run failed).

Exit codes: 0 success; 1 only for a failed ``expect:`` bound (``--check``); 2 only for bad input found before the
run starts (the file, a value, ``--out``, ``--connect``), one line ``tfservo: error: FILE: field: reason``; 3 the run
failed or was interrupted (partial outputs written), or any unexpected error: one line, and the traceback in
``error.log`` in the output directory (``--debug`` also prints it).
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import traceback
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from tfservo.core.text import one_line

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario

#: Exit codes: 0 ok, 1 an ``expect:`` check failed, 2 bad input (before the run), 3 the run failed, was
#: interrupted, or an unexpected error
EXIT_OK, EXIT_CHECK, EXIT_INPUT, EXIT_RUN = 0, 1, 2, 3

#: seconds ``--connect`` waits for the viewer to accept a connection before the run is refused
CONNECT_TIMEOUT_S = 3.0


class _State:
    """What the error handler of :func:`main` needs: ``--debug``, and the directory for ``error.log``."""

    debug = False
    log_dir: Path | None = None


def _err(msg: str) -> None:
    print(f"tfservo: error: {one_line(msg)}", file=sys.stderr)  # one line: no forged log line from user text
    if _State.debug and sys.exc_info()[0] is not None:
        traceback.print_exc()


class InputError(ValueError):
    """A command-line argument refused before the run (exit 2)."""


def _created_dirs(path: Path) -> list[Path]:
    """The missing directories of ``path``, outermost first."""
    missing: list[Path] = []
    p = path
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing[::-1]


def check_out_dir(path: Path, option: str = "--out") -> None:
    """InputError unless ``path`` is (or can be created as) a directory this process can write files in.

    Tried, not guessed (permissions say little to root, or on /proc): the missing directories are created, a file
    is created and removed in it, and the directories created for the test are removed again."""
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: exists and is not a directory")
    made = _created_dirs(path)
    try:
        for d in made:
            d.mkdir()
        fd, probe = tempfile.mkstemp(dir=path, prefix=".tfservo-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"{option} {path}: cannot write there ({e.strerror or type(e).__name__})") from None
    finally:
        for d in reversed(made):
            try:
                d.rmdir()
            except OSError:
                pass


def check_out_file(path: Path, option: str = "--out") -> None:
    """InputError unless ``path`` names a file (not a directory) in a directory that exists."""
    if path.is_dir():
        raise InputError(f"{option} {path}: is a directory (give a file name, e.g. {path / 'report.html'})")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{option} {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: {parent} is not writable")


def check_viewer(url: str) -> None:
    """InputError unless a Rerun viewer accepts a TCP connection at ``url`` within CONNECT_TIMEOUT_S (Rerun itself
    would buffer the whole run and wait for the viewer for minutes at the end)."""
    parts = urllib.parse.urlsplit(url)
    host = parts.hostname
    try:
        port = parts.port or 9876
    except ValueError:
        raise InputError(f"--connect {url}: bad port") from None
    if not host or not parts.scheme.endswith(("http", "https")):
        raise InputError(f"--connect {url}: expected a URL like rerun+http://127.0.0.1:9876/proxy")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise InputError(f"--connect {url}: no viewer at {host}:{port} ({reason})") from None


def _unexpected(e: BaseException) -> int:
    """Exit 3 for an error no check foresaw: one line, the traceback in ``error.log`` (the output directory when
    known, else a temporary file), printed too with ``--debug``."""
    from tfservo.runner.outputs import OutputError, write_text_atomic

    text = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    where = None
    if _State.log_dir is not None:
        try:  # a temporary file and a rename: an error.log planted as a symlink is replaced, never followed
            _State.log_dir.mkdir(parents=True, exist_ok=True)
            where = write_text_atomic(_State.log_dir / "error.log", text)
        except (OSError, OutputError):
            pass
    if where is None:
        try:  # a fresh file (O_EXCL), not a name in /tmp that another user could have planted
            fd, name = tempfile.mkstemp(prefix="tfservo-error-", suffix=".log")
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            where = Path(name)
        except OSError:
            pass
    first = " ".join(str(e).split())[:300]
    saved = f"traceback in {where}" if where is not None else "the traceback could not be written"
    print(f"tfservo: error: {one_line(f'unexpected {type(e).__name__}: {first} ({saved})')}", file=sys.stderr)
    if _State.debug:
        print(text, file=sys.stderr, end="")
    return EXIT_RUN


def _print_checks(checks: list[dict]) -> None:
    """One line per check: ``[PASS]``, ``[FAIL]`` or ``[N/E]`` (not evaluated, with the reason)."""
    from tfservo.runner.metrics import FAIL, NOT_EVALUATED, check_status, count_statuses

    for c in checks:
        status = check_status(c)
        expr = f" ({c['bound_expr']})" if c.get("bound_expr") and not _is_number(c["bound_expr"]) else ""
        if status == NOT_EVALUATED:
            print(one_line(f"  [N/E]  {c['name']}: not evaluated, {c.get('reason') or 'no value'}{expr}"))
            continue
        v = c["value"]
        vs = f"{v:.4g}" if isinstance(v, float) else str(v)
        b = c["bound"]
        bs = f"{b:.4g}" if isinstance(b, float) else str(b)
        plain = (None, "value > bound", "differs")  # reasons the line itself shows
        why = f"  ({c['reason']})" if status == FAIL and c.get("reason") not in plain else ""
        print(one_line(f"  [{status.upper()}] {c['name']} = {vs} {c['op']} {bs}{expr}{why}"))
    n = count_statuses(checks)
    print(f"  {n['pass']} passed, {n['fail']} failed, {n['not_evaluated']} not evaluated")


def _warn_unevaluable(scn: Scenario) -> None:
    """Before a run: the checks its duration leaves unevaluable (e.g. ``--set duration=10``)."""
    from tfservo.runner.metrics import unevaluable_checks

    for line in unevaluable_checks(scn.expect, scn.duration):
        print(f"tfservo: warning: check not evaluable, {line} (reported not evaluated)", file=sys.stderr)


def _f(v: float | None, fmt: str = ".4f") -> str:
    """A metric for the terminal: 'n/a' where the run did not produce it."""
    return "n/a" if v is None else format(v, fmt)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def cmd_run(args: argparse.Namespace) -> int:
    """``tfservo run SCENARIO``: run one scenario, write its outputs to ``--out`` (default ``runs/<name>``), print
    the metrics and checks; the exit code (``--check``: 1 when a check failed)."""
    from tfservo.runner.outputs import StopSignals

    with StopSignals():  # SIGINT, SIGTERM, SIGHUP: a clean stop with every output written (tfservo.runner.outputs)
        return _cmd_run(args)


def _cmd_run(args: argparse.Namespace) -> int:
    from tfservo.apps.api import load_scenario, run_scenario
    from tfservo.parts.lanes import PartOutputError
    from tfservo.runner.build import BuildError
    from tfservo.runner.outputs import OutputError
    from tfservo.runner.scenario import ScenarioError

    try:
        scn = load_scenario(Path(args.scenario), args.set or [], ci=args.ci, allow_paths=args.allow_path or [])
        out = Path(args.out) if args.out else Path("runs") / scn.name
        check_out_dir(out)
        if args.connect:
            check_viewer(args.connect)
    except (ScenarioError, InputError) as e:
        _err(str(e))
        return EXIT_INPUT
    _State.log_dir = out
    _warn_unevaluable(scn)
    print(f"tfservo: running {scn.name} ({scn.backend}, {scn.duration:g} s) -> {out}/")
    try:
        res = run_scenario(
            scn,
            out,
            record=not args.no_record,
            spawn=args.spawn,
            connect=args.connect,
            log=lambda s: print(one_line(f"  {s}")),
        )
    except (BuildError, OutputError) as e:  # a bad value found while building; an unusable or busy --out
        _err(str(e))
        return EXIT_INPUT
    except PartOutputError as e:  # a part's first output refused (shape, type, not finite): no metrics.json
        _err(f"run failed: {e} (no metrics; partial outputs in {out}/)")
        return EXIT_RUN
    m = res.metrics
    if m.get("viewer_error"):
        print(f"  warning: {m['viewer_error']}; {out}/recording.rrd has the whole run")
    if res.output_errors:
        _err(f"could not write {'; '.join(res.output_errors)} (the other outputs are in {out}/)")
        return EXIT_RUN
    if res.error and not res.interrupted:
        _err(f"run failed: {res.error} (partial outputs in {out}/)")
        return EXIT_RUN
    if res.interrupted:
        _err(f"interrupted (partial outputs in {out}/)")
        return EXIT_RUN
    mg = m["max_norm_g_after"]
    print(
        f"  eps_f = {_f(m['eps_f'])}  max ||g|| after t={mg['t']:g}s = {_f(mg['value'])}  "
        f"final ||g|| = {_f(m['final_norm_g'])}  final ||zhat|| = {_f(m['final_norm_zhat'], '.2e')}  "
        f"at rest: {m['at_rest'] if m.get('rest_excursion') is not None else 'n/a'}"
    )
    print(
        f"  est. error max/rms = {_f(m['est_error_max'])}/{_f(m['est_error_rms'])}  "
        f"gamma1 = {_f(m['gamma1_observed'])}  wall {m['wall_s']:.2f} s  ({_f(m['real_time_factor'], '.1f')}x "
        "real time)"
    )
    if m.get("detection_error_px"):
        d = m["detection_error_px"]
        print(f"  detection error: median {d['median']:.3f} px, max {d['max']:.3f} px")
    if m.get("simulator_warnings"):
        print(f"  warning: the simulator raised warnings: {m['simulator_warnings']} (flagged in metrics.json)")
    if m["checks"]:
        print("  expectations:")
        _print_checks(m["checks"])
    print(f"  outputs: {', '.join(sorted(p.name for p in out.iterdir() if not p.name.startswith('.')))}")
    from tfservo.runner.metrics import checks_ok

    return EXIT_CHECK if (args.check or args.strict) and not checks_ok(m["checks"], strict=args.strict) else EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    """``tfservo check PATHS...``: run every scenario found (:func:`tfservo.apps.suite.run_suite`); the exit code."""
    from tfservo.apps.suite import run_suite

    if args.out:
        try:
            check_out_dir(Path(args.out))
        except InputError as e:
            _err(str(e))
            return EXIT_INPUT
        _State.log_dir = Path(args.out)
    return run_suite(
        [Path(p) for p in args.paths],
        ci=args.ci,
        out=Path(args.out) if args.out else None,
        record=args.record,
        overrides=args.set or [],
        strict=args.strict,
        update_golden=args.update_golden,
        allow_paths=args.allow_path or [],
    )


def _stoppable(cmd: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``cmd`` with SIGINT, SIGTERM and SIGHUP raising :class:`tfservo.runner.outputs.Interrupted` wherever it is (a
    command with no loop to poll a stop request): exit 3 and one line (:func:`main`); its outputs are written
    through temporaries and renames, so an earlier output stays whole and no partial one is left."""

    def run(args: argparse.Namespace) -> int:
        from tfservo.runner.outputs import StopSignals

        stop = StopSignals()
        with stop, stop.raising():
            return cmd(args)

    run.__doc__ = cmd.__doc__
    return run


@_stoppable
def cmd_analyze(args: argparse.Namespace) -> int:
    """``tfservo analyze SCENARIO --out DIR [--run RUN_DIR]``: the theory known before the run
    (:func:`tfservo.analyze`), written as ``analysis.json`` and ``analysis.png``; exit 0, 2 on bad input, 3 when
    interrupted (nothing written)."""
    from tfservo.apps.analyze import RunDirError, analyze, summary_lines, write
    from tfservo.apps.api import load_scenario
    from tfservo.runner.build import BuildError
    from tfservo.runner.scenario import ScenarioError

    try:
        scn = load_scenario(Path(args.scenario), args.set or [], ci=args.ci, allow_paths=args.allow_path or [])
    except ScenarioError as e:
        _err(str(e))
        return EXIT_INPUT
    if args.run is not None and not Path(args.run).is_dir():
        _err(f"--run {args.run}: not a directory")
        return EXIT_INPUT
    out = Path(args.out) if args.out else Path("runs") / scn.name / "analysis"
    try:
        check_out_dir(out)
    except InputError as e:
        _err(str(e))
        return EXIT_INPUT
    _State.log_dir = out
    print(f"tfservo: analyzing {scn.name} ({scn.estimator.kind} estimator) -> {out}/")
    try:
        a = analyze(scn, run_dir=args.run, log=lambda s: print(one_line(f"  {s}")))
    except (BuildError, RunDirError) as e:
        _err(str(e))
        return EXIT_INPUT
    jp, pp = write(a, out)
    for line in summary_lines(a):
        print(f"  {line}")
    print(f"  outputs: {jp.name}, {pp.name}")
    return EXIT_OK


@_stoppable
def cmd_report(args: argparse.Namespace) -> int:
    """``tfservo report DIRS...``: combine run directories into one page (:func:`tfservo.apps.report.build_report`);
    exit 3 when interrupted (the page is not written)."""
    from tfservo.apps.report import build_report, is_run_dir

    dirs = [Path(d) for d in args.dirs]
    missing = [d for d in dirs if not is_run_dir(d)]  # an incomplete run (no metrics.json) is a row of the page
    if missing:
        _err(f"{missing[0]}: not a run directory (no metrics.json, scenario.resolved.yaml, trajectory.csv)")
        return EXIT_INPUT
    try:
        check_out_file(Path(args.out))
    except InputError as e:
        _err(str(e))
        return EXIT_INPUT
    _State.log_dir = Path(args.out).parent
    out = build_report(dirs, Path(args.out))
    print(f"tfservo: report written to {out}")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    """``tfservo sweep SWEEP.yaml``: run a parameter sweep (:func:`tfservo.apps.sweep.run_sweep`) into ``--out``
    (default ``runs/<name>``), resuming there; exit 2 on a bad spec or a missing executor, 3 when interrupted or a
    worker failed. Runs that fail or miss their checks are rows of the table, not a failed sweep."""
    from tfservo.apps.sweep import SweepError, load_sweep, run_sweep

    try:
        if args.max_runs is not None and args.max_runs < 1:
            raise InputError(f"--max-runs {args.max_runs}: must be a positive number of runs")
        sweep = load_sweep(Path(args.sweep), ci=args.ci, allow_paths=args.allow_path or [])
        out = Path(args.out) if args.out else Path("runs") / sweep.spec.name
        check_out_dir(out)
    except (SweepError, InputError) as e:
        _err(str(e))
        return EXIT_INPUT
    _State.log_dir = out
    try:
        res = run_sweep(
            sweep,
            out,
            executor=args.executor,
            workers=args.workers,
            address=args.address,
            batched=not args.no_batch,
            max_runs=args.max_runs,
            log=lambda s: print(one_line(s), flush=True),  # a part file's name: escaped
        )
    except SweepError as e:
        _err(str(e))
        return EXIT_INPUT
    except Exception as e:  # a worker process or the Ray cluster failed; finished runs are kept in --out
        _err(f"sweep failed: {type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}")
        return EXIT_RUN
    t = res.table
    passed = sum(bool(v) for v in t.column("passed").to_pylist())
    print(
        f"  {t.num_rows}/{res.total} runs in the table ({res.ran} run now, {res.skipped} resumed): "
        f"{res.errors} failed, {passed} passed their checks; wall {res.wall_s:.1f} s"
    )
    if res.missing_metrics:
        print(f"  warning: no completed run has the metrics {', '.join(res.missing_metrics)} (misspelt?)")
    print(f"  outputs: {', '.join(sorted(p.name for p in out.iterdir() if not p.name.startswith('.')))} in {out}/")
    if res.interrupted:
        _err(f"interrupted after {t.num_rows}/{res.total} runs: run the same command again to resume")
        return EXIT_RUN
    if not res.complete:
        print(f"  stopped at --max-runs: {res.total - t.num_rows} runs left (run the same command again to resume)")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """The ``tfservo`` command: parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    _State.debug, _State.log_dir = "--debug" in argv, None
    try:
        return _main(argv)
    except KeyboardInterrupt as e:  # outside a run's loop (which handles it itself and writes partial outputs)
        from tfservo.runner.outputs import Interrupted

        _err(f"interrupted by {e}" if isinstance(e, Interrupted) else "interrupted")
        return EXIT_RUN
    except Exception as e:  # noqa: BLE001 - any error no check foresaw: exit 3, one line, traceback in error.log
        return _unexpected(e)


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:  # its own parser (tfservo.apps.bench)
        from tfservo.apps.bench import main as bench_main

        return bench_main(argv[1:])
    args = build_parser().parse_args(argv)
    return args.func(args)


def build_parser() -> argparse.ArgumentParser:
    """The ``tfservo`` argument parser (every subcommand but ``bench``, which has its own:
    :mod:`tfservo.apps.bench`)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="print the traceback of an error too")
    allow = argparse.ArgumentParser(add_help=False)  # the input-file confinement (docs/threat_model.rst)
    allow.add_argument(
        "--allow-path",
        action="append",
        metavar="DIR",
        help="a directory whose files a scenario or sweep may name besides its own (repeatable)",
    )
    p = argparse.ArgumentParser(
        prog="tfservo", description=__doc__, parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", parents=[common, allow], help="run one scenario file")
    r.add_argument("scenario", help="the scenario file (YAML, schema in tfservo/runner/scenario.py, docs/guide.rst)")
    r.add_argument("--out", help="output directory (default runs/NAME)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scenario value")
    r.add_argument("--check", action="store_true", help="exit 1 when an expect: bound is violated")
    r.add_argument(
        "--strict", action="store_true", help="with --check (implied): a check not evaluated fails too (exit 1)"
    )
    r.add_argument("--ci", action="store_true", help="apply the scenario's ci: block")
    r.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    r.add_argument("--spawn", action="store_true", help="stream to a newly spawned Rerun viewer")
    r.add_argument("--connect", metavar="URL", help="stream to a running Rerun viewer (gRPC URL)")
    r.set_defaults(func=cmd_run)
    c = sub.add_parser("check", parents=[common, allow], help="run every scenario found and check its expect: bounds")
    c.add_argument("paths", nargs="+", help="scenario files or directories of them")
    c.add_argument("--ci", action="store_true", help="run each scenario in its CI form (ci: block)")
    c.add_argument("--out", help="write each run's outputs under this directory")
    c.add_argument("--record", action="store_true", help="also write recording.rrd for each run")
    c.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override in every scenario")
    c.add_argument("--strict", action="store_true", help="a check not evaluated fails its scenario too")
    c.add_argument(
        "--update-golden",
        action="store_true",
        help="store each completed run as its golden entry (golden/NAME.json beside the file) and print what changed",
    )
    c.set_defaults(func=cmd_check)
    a = sub.add_parser(
        "analyze", parents=[common, allow], help="the theory known before a run: analysis.json and analysis.png"
    )
    a.add_argument("scenario", help="the scenario file (YAML) to analyze")
    a.add_argument("--out", help="output directory (default runs/NAME/analysis)")
    a.add_argument("--run", metavar="RUN_DIR", help="a run's outputs (metrics.json, trajectory.csv) to compare")
    a.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scenario value")
    a.add_argument("--ci", action="store_true", help="apply the scenario's ci: block")
    a.set_defaults(func=cmd_analyze)
    rp = sub.add_parser("report", parents=[common], help="combine run directories into one HTML or Markdown page")
    rp.add_argument("dirs", nargs="+", metavar="RUN_DIR", help="run directories (each with metrics.json), one row each")
    rp.add_argument(
        "--out", default="report.html", help="the page to write: .html (self-contained) or .md (default report.html)"
    )
    rp.set_defaults(func=cmd_report)
    sw = sub.add_parser(
        "sweep", parents=[common, allow], help="run a scenario over a grid and random draws of its keys, into one table"
    )
    sw.add_argument("sweep", help="the sweep file (YAML)")
    sw.add_argument("--out", help="output directory (default runs/NAME); a rerun resumes there")
    sw.add_argument("--executor", choices=("local", "ray"), default="local", help="process pool (default) or Ray")
    sw.add_argument("--workers", type=int, help="worker processes / local Ray CPUs (default: all cores)")
    sw.add_argument("--address", help="Ray cluster address (default: a local Ray started for the sweep)")
    sw.add_argument("--ci", action="store_true", help="apply the sweep's ci: block (a few runs)")
    sw.add_argument("--no-batch", action="store_true", help="run kinematic runs singly, not batched")
    sw.add_argument("--max-runs", type=int, metavar="N", help="stop after the tasks holding N runs (resume later)")
    sw.set_defaults(func=cmd_sweep)
    sub.add_parser("bench", parents=[common], help="timed cases beside their floors (tfservo bench -h)")
    return p


if __name__ == "__main__":
    sys.exit(main())
