"""Running a sweep: :func:`run_sweep` expands the spec, resumes from the part files of an earlier call, runs the
tasks left on a local process pool or on Ray, and writes the outputs; :func:`run_task` is a worker's entry point.

Outputs in DIR: ``results.parquet`` (:mod:`tfservo.apps.sweep.table`), ``summary.png`` and ``report.html``
(:mod:`tfservo.apps.sweep.report`), ``sweep.json`` (the resolved spec) and ``parts/`` (each finished task's rows,
written atomically: a sweep restarted with the same spec and DIR skips the finished runs). DIR is held by one sweep
at a time (the lock of :class:`tfservo.runner.outputs.RunDir`).

A batched task runs through :func:`tfservo.runner.batch.run_batch` (``execution.batch_size`` runs at most); every
other run is a single ``tfservo.build(...).run()`` inside its worker (a MuJoCo renderer is made there, never
pickled). A batch that fails as a whole (a build error shared by its members) is rerun run by run, so each run's
row says its own error.
"""

from __future__ import annotations

import json
import os
import sys
import time
import typing
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Literal

from tfservo.apps.sweep.plan import Task, digest, expand, pending, plan_tasks, resolve, run_id
from tfservo.apps.sweep.report import write_report
from tfservo.apps.sweep.spec import Sweep, SweepError, load_sweep
from tfservo.apps.sweep.table import SweepResult, build_table, write_table
from tfservo.core.version import __version__
from tfservo.runner.outputs import OutputError, RunDir, StopSignals, json_default, write_text_atomic
from tfservo.runner.scenario import Scenario

#: Install hint for the optional Ray executor.
RAY_HINT = "pip install tfservo[ray]"
#: Where the runs execute: ``local`` (a process pool) or ``ray`` (Ray tasks)
Executor = Literal["local", "ray"]
#: The files a sweep writes in its folder besides ``parts/`` (their temporaries, left by a kill, go at the next start).
SWEEP_FILES = ("sweep.json", "results.parquet", "summary.png", "report.html")


class ExecutorUnavailable(SweepError):
    """The executor asked for cannot run here (Ray not installed, no cluster at the address)."""


def _row(
    run: dict[str, Any], metrics: dict[str, Any] | None, error: str | None, wall_s: float, batched: bool
) -> dict[str, Any]:
    """The part row of one run (``run``: its entry in the payload), as :func:`_write_part` stores it."""
    return {
        "run_id": run["run_id"],
        "run_index": run["index"],
        "seed": run["seed"],
        "repetition": run["repetition"],
        "params_json": json.dumps(run["params"], sort_keys=True),
        "metrics_json": None if metrics is None else json.dumps(metrics, default=json_default),
        "error": error,
        "wall_s": float(wall_s),
        "batched": batched,
    }


def _payload(sweep: Sweep, task: Task) -> dict[str, Any]:
    """What a worker gets: plain data (the base mapping and each run's parameters); the runs are built there."""
    return {
        "base": sweep.base,
        "base_dir": str(sweep.base_dir),
        "allow_paths": list(sweep.allow_paths),
        "batched": task.batched,
        "runs": [
            {"run_id": r.run_id, "index": r.index, "params": r.params, "seed": r.seed, "repetition": r.repetition}
            for r in task.runs
        ],
    }


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


#: What one run gives its row: its metrics (None when it could not be built), its error (None when it completed)
#: and its wall time [s]
Outcome = tuple[dict[str, Any] | None, str | None, float]


def _single(scn: Scenario) -> Outcome:
    """One run by itself (the only use of a single run's :class:`tfservo.runner.simulation.Result` here)."""
    from tfservo.runner.build import BuildError, build

    t0 = time.perf_counter()
    try:
        sim = build(scn, log=lambda s: None)
    except BuildError as e:
        return None, f"build: {e}", time.perf_counter() - t0
    res = sim.run()
    if res.interrupted:  # Ctrl-C in this process: the run is not finished, the task is not either
        raise KeyboardInterrupt
    return res.metrics, res.error, float(res.metrics.get("wall_s", time.perf_counter() - t0))


def _batched(scns: list[Scenario]) -> list[Outcome] | None:
    """The runs of one batch group together (the only use of :class:`tfservo.runner.batch.BatchResult` here), the
    wall time shared evenly; None when the batch fails as a whole (e.g. a BuildError shared by all)."""
    from tfservo.runner.batch import run_batch

    try:
        res = run_batch(
            scns[0], [s.robot.initial_error for s in scns], seeds=[s.seed for s in scns], log=lambda s: None
        )
    except Exception:
        return None
    wall = res.wall_s / len(scns)
    return [(res.metrics[k], res.errors[k], wall) for k in range(len(scns))]


def run_task(payload: dict[str, Any]) -> list[dict[str, Any]]:
    """Execute one task (a worker's entry point, for a process pool or a Ray task): build every run's scenario
    from the payload, run it (batched or single), return one row per run (its metrics as JSON)."""
    runs = payload["runs"]
    scns = []
    for r in runs:
        scn = resolve(payload["base"], Path(payload["base_dir"]), r["params"], r["seed"], payload["allow_paths"])
        if run_id(scn) != r["run_id"]:
            raise RuntimeError(f"run {r['run_id']}: the worker resolves another scenario (tfservo versions differ?)")
        scns.append(scn)
    together = _batched(scns) if payload["batched"] else None
    if together is not None:
        return [_row(r, *outcome, True) for r, outcome in zip(runs, together, strict=True)]
    rows: list[dict[str, Any]] = []
    for r, scn in zip(runs, scns, strict=True):  # a failed batch too: the single runs say its error run by run
        t0 = time.perf_counter()
        try:
            outcome = _single(scn)
        except Exception as e:  # a crash in a part is this run's result, not the sweep's end
            outcome = None, _first_line(e), time.perf_counter() - t0
        rows.append(_row(r, *outcome, False))
    return rows


#: seconds between a pool worker's checks that its driver is alive (where PR_SET_PDEATHSIG is not there)
PARENT_POLL_S = 0.5


def _die_with_parent(parent: int) -> None:
    """Make this process end when ``parent`` (the sweep's driver) dies, even by ``kill -9``: Linux's
    ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, and everywhere a daemon thread that polls ``os.getppid()``."""
    import ctypes
    import ctypes.util
    import signal
    import threading

    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the driver died before the line above: nothing would send the signal
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="tfservo-parent-watch", daemon=True).start()


def _init_worker(parent: int | None = None) -> None:
    """Pool workers leave Ctrl-C to the driver (which cancels the pool); a run must not end as 'interrupted'.
    They end with their driver (``parent``, its pid): a ``kill -9`` of the sweep leaves no worker running."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent is not None:
        _die_with_parent(parent)


def _local(payloads: list[dict[str, Any]], workers: int, done: Callable[[list[dict[str, Any]]], None]) -> None:
    """Run the payloads in this process (``workers`` = 1) or on a spawned process pool; ``done`` gets each task's
    rows as it finishes."""
    if workers <= 1 or len(payloads) <= 1:
        for p in payloads:
            done(run_task(p))
        return
    import multiprocessing

    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(payloads)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(),),
    )
    pending: set[Future[list[dict[str, Any]]]] = {pool.submit(run_task, p) for p in payloads}
    try:
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(f.result())
    except BaseException:
        for f in pending:
            f.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):  # running tasks: stop them now, not at the end
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _import_ray() -> Any:
    """The ``ray`` module; :class:`ExecutorUnavailable` (with :data:`RAY_HINT`) when it cannot be imported."""
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailable(f"--executor ray needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


def _ray(
    payloads: list[dict[str, Any]], workers: int, address: str | None, done: Callable[[list[dict[str, Any]]], None]
) -> None:
    """Run the payloads as Ray tasks on the cluster at ``address``, or on a local Ray of ``workers`` CPUs started
    (and shut down) here; ``done`` gets each task's rows as it finishes."""
    import logging

    ray = _import_ray()

    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ExecutorUnavailable(f"--executor ray: cannot start or reach Ray ({_first_line(e)})") from None
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
    refs = [remote.remote(p) for p in payloads]
    try:
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            for ref in ready:
                done(ray.get(ref))
    except BaseException:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


#: Largest part file read on a resume [bytes] (a task's rows: a few kB a run).
MAX_PART_BYTES = 256 << 20
#: The suffix a part file that is not one is renamed to (set aside: kept for a look, no longer read).
BAD_PART_SUFFIX = ".bad"


def _part_row_problem(row: dict[str, Any]) -> str | None:
    """Why a part row cannot be a finished run's row (None: it can): the values
    :func:`~tfservo.apps.sweep.table.build_table` reads."""
    from tfservo.runner.runfiles import loads

    rid = row["run_id"]
    if not (isinstance(rid, str) and len(rid) == 16 and all(c in "0123456789abcdef" for c in rid)):
        return "run_id: not a run id"
    if any(row[k] is None for k in ("run_index", "seed", "repetition", "params_json", "wall_s", "batched")):
        return "a null where a value is required"
    if row["metrics_json"] is not None:
        try:
            m = loads(row["metrics_json"], strict=False)  # NaN literals: a part keeps non-finite metrics
        except ValueError as e:
            return f"metrics_json: {e}"
        if not isinstance(m, dict):
            return "metrics_json: not a JSON object"
        checks = m.get("checks")
        if checks is not None and not (isinstance(checks, list) and all(isinstance(c, dict) for c in checks)):
            return "metrics_json: checks: not a list of objects"
    return None


def _read_part(p: Path) -> list[dict[str, Any]]:
    """The rows of part file ``p``; ValueError (a short reason, never the content) when it is not one."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tfservo.runner.outputs import read_regular

    try:
        raw = read_regular(p, max_bytes=MAX_PART_BYTES)
    except OSError as e:
        raise ValueError(f"cannot be read ({e.strerror or type(e).__name__})") from None
    try:
        table = pq.read_table(pa.BufferReader(raw))
    except Exception as e:  # a part is renamed into place whole; anything else is not ours
        raise ValueError(f"not a parquet file ({type(e).__name__})") from None
    if not table.schema.equals(_part_schema()):
        raise ValueError("not the columns and types of a part file")
    rows = table.to_pylist()
    for i, row in enumerate(rows):
        why = _part_row_problem(row)
        if why is not None:
            raise ValueError(f"row {i + 1}: {why}")
    return rows


def _read_parts(parts: Path, log: Callable[[str], None]) -> dict[str, dict[str, Any]]:
    """run_id -> part row of every finished run in ``parts`` (first file in name order wins). A file that is not a
    part (unreadable, not parquet, other columns, a row off the schema) is named in a warning and set aside as
    ``NAME.parquet.bad``: its runs count as not done, so they (and only they) run again."""
    rows: dict[str, dict[str, Any]] = {}
    for p in sorted(parts.glob("*.parquet")):
        try:
            part = _read_part(p)
        except ValueError as e:
            aside = p.with_name(p.name + BAD_PART_SUFFIX)
            try:
                os.replace(p, aside)  # a planted symlink is moved, not followed
                moved = f"set aside as {aside.name}"
            except OSError as err:
                moved = f"left in place ({err.strerror or type(err).__name__})"
            log(f"warning: parts/{p.name}: not a part file ({e}); {moved}; its runs will run again")
            continue
        for row in part:
            rows.setdefault(row["run_id"], row)
    return rows


def _part_schema() -> Any:
    """The Arrow schema of a part file (:func:`_row`'s keys)."""
    import pyarrow as pa

    return pa.schema(
        [
            ("run_id", pa.string()),
            ("run_index", pa.int64()),
            ("seed", pa.int64()),
            ("repetition", pa.int64()),
            ("params_json", pa.string()),
            ("metrics_json", pa.string()),
            ("error", pa.string()),
            ("wall_s", pa.float64()),
            ("batched", pa.bool_()),
        ]
    )


def _write_part(parts: Path, task_id: str, rows: list[dict[str, Any]]) -> None:
    """``parts/<task_id>.parquet``: a finished task's rows (:func:`_row`), written whole and renamed into place."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _part_schema()
    tmp = parts / f".{task_id}.parquet.tmp"  # not *.parquet: the part reader never takes it for a finished part
    tmp.unlink(missing_ok=True)  # a leftover (or planted) file or link is removed, not written through
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666))  # not a link
    try:  # by name, as results.parquet: pyarrow's own file, no Python callback a stop signal could land in
        pq.write_table(pa.Table.from_pylist(rows, schema=schema), str(tmp), compression="zstd")
        os.replace(tmp, parts / f"{task_id}.parquet")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def run_sweep(
    spec: Sweep | Path | str,
    out_dir: Path | str,
    *,
    executor: Executor = "local",
    workers: int | None = None,
    address: str | None = None,
    ci: bool = False,
    batched: bool = True,
    max_runs: int | None = None,
    progress: bool | None = None,
    plots: bool = True,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Run a sweep (a :class:`Sweep` or a sweep file, ``ci``: in its CI form) into ``out_dir``, resuming there.

    ``executor``: ``local`` (a process pool of ``workers``, default ``os.cpu_count()``; 1 runs in this process) or
    ``ray`` (the cluster at ``address``, else a local Ray of ``workers`` CPUs for the sweep). ``batched=False``
    runs every run singly (the same table to 1e-12, except where the loop amplifies rounding: at eps = 0.05 and
    30 Hz the two paths part after ~30 s). ``max_runs``: stop after the tasks that hold that many runs
    (then resume). ``progress``: a tqdm bar (default: when stderr is a terminal). ``plots``: write summary.png and
    report.html. Ctrl-C stops the sweep with the finished runs in results.parquet (``interrupted``).
    Raises :class:`SweepError` (bad spec, folder in use) and :class:`ExecutorUnavailable`.
    """
    t0 = time.perf_counter()
    sweep = spec if isinstance(spec, Sweep) else load_sweep(spec, ci=ci)
    if executor not in typing.get_args(Executor):
        raise SweepError(f"executor: {executor!r} is not local or ray")
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise SweepError(f"workers: must be >= 1 (got {workers})")
    if max_runs is not None and max_runs < 1:
        raise SweepError(f"max_runs: must be >= 1 (got {max_runs})")
    if executor == "ray":
        _import_ray()  # before anything is written: a missing Ray is bad input
    runs = expand(sweep, log)
    duplicates = sweep.spec.n_points * sweep.spec.repetitions - len(runs)
    out = Path(out_dir)
    try:  # one sweep at a time in out (two would race on its parts): the lock of a run directory
        held = RunDir(out, files=()).open()  # files=(): a resumed sweep keeps what is there
    except OutputError as e:
        raise SweepError(str(e)) from None
    with held:
        held.remove_temporaries(SWEEP_FILES)  # what a sweep killed while writing them left (it holds the lock)
        parts = out / "parts"
        if parts.is_symlink():  # its files would be written, and its temporaries removed, wherever it points
            raise SweepError(f"{parts}: a symlink is planted there (not followed); remove it")
        parts.mkdir(exist_ok=True)
        for tmp in parts.glob(".*.tmp"):  # a part being written when a sweep was killed
            tmp.unlink(missing_ok=True)
        rows = _read_parts(parts, log)
        ids = {r.run_id for r in runs}
        skipped = sum(rid in ids for rid in rows)
        tasks = pending(plan_tasks(sweep, runs, batched=batched), rows, max_runs)
        manifest = {
            "spec": sweep.spec.model_dump(mode="json"),
            "source": sweep.source,
            "ci": sweep.ci,
            "runs": len(runs),
            "tfservo": __version__,
        }
        write_text_atomic(out / "sweep.json", json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        n_todo = sum(len(t.runs) for t in tasks)
        log(
            f"tfservo: sweep {sweep.spec.name}: {len(runs)} runs"
            + (f" ({skipped} finished before)" if skipped else "")
            + f", {n_todo} to run in {len(tasks)} tasks on {executor} ({workers} worker{'s' * (workers > 1)})"
        )
        from tqdm import tqdm

        bar = tqdm(
            total=n_todo,
            unit="run",
            disable=not (sys.stderr.isatty() if progress is None else progress),
            dynamic_ncols=True,
            smoothing=0.05,
            file=sys.stderr,
        )
        ran = 0

        def done(task_rows: list[dict[str, Any]]) -> None:
            nonlocal ran
            tid = digest(["rows", [r["run_id"] for r in task_rows]])
            _write_part(parts, tid, task_rows)
            for r in task_rows:
                rows.setdefault(r["run_id"], r)
            ran += len(task_rows)
            bar.update(len(task_rows))

        payloads = [_payload(sweep, t) for t in tasks]
        interrupted = False
        try:
            # SIGINT, SIGTERM and SIGHUP (what `timeout` and CI cancellation send) stop the sweep as Ctrl-C does:
            # the running tasks are stopped, the finished runs tabulated; a rerun resumes (tfservo.runner.outputs)
            with StopSignals() as own, (StopSignals.current() or own).raising():
                if executor == "ray":
                    _ray(payloads, workers, address, done)
                else:
                    _local(payloads, workers, done)
        except KeyboardInterrupt:  # also tfservo.runner.outputs.Interrupted, a signal
            interrupted = True
        except BaseException:  # a worker died: the finished runs are still tabulated, then the error goes on
            write_table(build_table(sweep, runs, rows)[0], out / "results.parquet")
            raise
        finally:
            bar.close()
        table, missing = build_table(sweep, runs, rows)
        write_table(table, out / "results.parquet")
        result = SweepResult(
            sweep, out, table, len(runs), ran, skipped, duplicates, time.perf_counter() - t0, interrupted, missing
        )
        if plots and table.num_rows:
            write_report(result)
        result.wall_s = time.perf_counter() - t0
    return result
