"""Command line: ``tfservo run | check | analyze | report | sweep | bench`` (exit codes in DESIGN.md: 0 ok, 1
check failed, 2 bad input, 3 the run failed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: Exit codes: 0 ok, 1 an ``expect:`` check failed, 2 bad input (scenario, build), 3 the run failed or was interrupted.
EXIT_OK, EXIT_CHECK, EXIT_INPUT, EXIT_RUN = 0, 1, 2, 3


def _err(msg: str) -> None:
    print(f"tfservo: error: {msg}", file=sys.stderr)


def _print_checks(checks: list[dict]) -> None:
    for c in checks:
        v = c["value"]
        vs = f"{v:.4g}" if isinstance(v, float) else str(v)
        b = c["bound"]
        bs = f"{b:.4g}" if isinstance(b, float) else str(b)
        expr = f" ({c['bound_expr']})" if c.get("bound_expr") and not _is_number(c["bound_expr"]) else ""
        print(f"  [{'PASS' if c['passed'] else 'FAIL'}] {c['name']} = {vs} {c['op']} {bs}{expr}")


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
    from .api import load_scenario, run_scenario
    from .build import BuildError
    from .scenario import ScenarioError

    try:
        scn = load_scenario(Path(args.scenario), args.set or [], ci=args.ci)
    except ScenarioError as e:
        _err(str(e))
        return EXIT_INPUT
    out = Path(args.out) if args.out else Path("runs") / scn.name
    print(f"tfservo: running {scn.name} ({scn.backend}, {scn.duration:g} s) -> {out}/")
    try:
        res = run_scenario(
            scn, out, record=not args.no_record, spawn=args.spawn, connect=args.connect, log=lambda s: print(f"  {s}")
        )
    except BuildError as e:  # a bad value found while building (e.g. not transverse)
        _err(str(e))
        return EXIT_INPUT
    m = res.metrics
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
        f"at rest: {m['at_rest']}"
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
    print(f"  outputs: {', '.join(sorted(p.name for p in out.iterdir()))}")
    failed = [c for c in m["checks"] if not c["passed"]]
    return EXIT_CHECK if args.check and failed else EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    """``tfservo check PATHS...``: run every scenario found (:func:`tfservo.suite.run_suite`); the exit code."""
    from .suite import run_suite

    return run_suite(
        [Path(p) for p in args.paths],
        ci=args.ci,
        out=Path(args.out) if args.out else None,
        record=args.record,
        overrides=args.set or [],
        update_golden=args.update_golden,
    )


def cmd_analyze(args: argparse.Namespace) -> int:
    """``tfservo analyze SCENARIO --out DIR [--run RUN_DIR]``: the theory known before the run
    (:func:`tfservo.analyze`), written as ``analysis.json`` and ``analysis.png``; exit 0, or 2 on bad input."""
    from .analyze import RunDirError, analyze, summary_lines, write
    from .api import load_scenario
    from .build import BuildError
    from .scenario import ScenarioError

    try:
        scn = load_scenario(Path(args.scenario), args.set or [], ci=args.ci)
    except ScenarioError as e:
        _err(str(e))
        return EXIT_INPUT
    if args.run is not None and not Path(args.run).is_dir():
        _err(f"--run {args.run}: not a directory")
        return EXIT_INPUT
    out = Path(args.out) if args.out else Path("runs") / scn.name / "analysis"
    print(f"tfservo: analyzing {scn.name} ({scn.estimator.kind} estimator) -> {out}/")
    try:
        a = analyze(scn, run_dir=args.run, log=lambda s: print(f"  {s}"))
    except (BuildError, RunDirError) as e:
        _err(str(e))
        return EXIT_INPUT
    jp, pp = write(a, out)
    for line in summary_lines(a):
        print(f"  {line}")
    print(f"  outputs: {jp.name}, {pp.name}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """``tfservo report DIRS...``: combine run directories into one page (:func:`tfservo.report.build_report`)."""
    from .report import build_report

    dirs = [Path(d) for d in args.dirs]
    missing = [d for d in dirs if not (d / "metrics.json").is_file()]
    if missing:
        _err(f"{missing[0]}: no metrics.json (not a run directory)")
        return EXIT_INPUT
    out = build_report(dirs, Path(args.out))
    print(f"tfservo: report written to {out}")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    """``tfservo sweep SWEEP.yaml``: run a parameter sweep (:func:`tfservo.sweep.run_sweep`) into ``--out``
    (default ``runs/<name>``), resuming there; exit 2 on a bad spec or a missing executor, 3 when interrupted or a
    worker failed. Runs that fail or miss their checks are rows of the table, not a failed sweep."""
    from .sweep import SweepError, load_sweep, run_sweep

    try:
        sweep = load_sweep(Path(args.sweep), ci=args.ci)
        out = Path(args.out) if args.out else Path("runs") / sweep.spec.name
        res = run_sweep(
            sweep,
            out,
            executor=args.executor,
            workers=args.workers,
            address=args.address,
            batched=not args.no_batch,
            max_runs=args.max_runs,
            log=lambda s: print(s, flush=True),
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
    try:
        return _main(argv)
    except KeyboardInterrupt:  # outside a run's loop (which handles it itself and writes partial outputs)
        _err("interrupted")
        return EXIT_RUN


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:  # its own parser (tfservo.bench)
        from .bench import main as bench_main

        return bench_main(argv[1:])
    p = argparse.ArgumentParser(prog="tfservo", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run one scenario file")
    r.add_argument("scenario")
    r.add_argument("--out", help="output directory (default runs/NAME)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scenario value")
    r.add_argument("--check", action="store_true", help="exit 1 when an expect: bound is violated")
    r.add_argument("--ci", action="store_true", help="apply the scenario's ci: block")
    r.add_argument("--no-record", action="store_true", help="do not write recording.rrd")
    r.add_argument("--spawn", action="store_true", help="stream to a newly spawned Rerun viewer")
    r.add_argument("--connect", metavar="URL", help="stream to a running Rerun viewer (gRPC URL)")
    r.set_defaults(func=cmd_run)
    c = sub.add_parser("check", help="run every scenario found and check its expect: bounds")
    c.add_argument("paths", nargs="+", help="scenario files or directories of them")
    c.add_argument("--ci", action="store_true", help="run each scenario in its CI form (ci: block)")
    c.add_argument("--out", help="write each run's outputs under this directory")
    c.add_argument("--record", action="store_true", help="also write recording.rrd for each run")
    c.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override in every scenario")
    c.add_argument(
        "--update-golden",
        action="store_true",
        help="store each completed run as its golden entry (golden/NAME.json beside the file) and print what changed",
    )
    c.set_defaults(func=cmd_check)
    a = sub.add_parser("analyze", help="the theory known before a run: analysis.json and analysis.png")
    a.add_argument("scenario")
    a.add_argument("--out", help="output directory (default runs/NAME/analysis)")
    a.add_argument("--run", metavar="RUN_DIR", help="a run's outputs (metrics.json, trajectory.csv) to compare")
    a.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="override a scenario value")
    a.add_argument("--ci", action="store_true", help="apply the scenario's ci: block")
    a.set_defaults(func=cmd_analyze)
    rp = sub.add_parser("report", help="combine run directories into one HTML or Markdown page")
    rp.add_argument("dirs", nargs="+")
    rp.add_argument("--out", default="report.html")
    rp.set_defaults(func=cmd_report)
    sw = sub.add_parser("sweep", help="run a scenario over a grid and random draws of its keys, into one table")
    sw.add_argument("sweep", help="the sweep file (YAML)")
    sw.add_argument("--out", help="output directory (default runs/NAME); a rerun resumes there")
    sw.add_argument("--executor", choices=("local", "ray"), default="local", help="process pool (default) or Ray")
    sw.add_argument("--workers", type=int, help="worker processes / local Ray CPUs (default: all cores)")
    sw.add_argument("--address", help="Ray cluster address (default: a local Ray started for the sweep)")
    sw.add_argument("--ci", action="store_true", help="apply the sweep's ci: block (a few runs)")
    sw.add_argument("--no-batch", action="store_true", help="run kinematic runs singly, not batched")
    sw.add_argument("--max-runs", type=int, metavar="N", help="stop after the tasks holding N runs (resume later)")
    sw.set_defaults(func=cmd_sweep)
    sub.add_parser("bench", help="timed cases beside their floors (tfservo bench -h)")
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
