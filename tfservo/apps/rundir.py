"""The one writer of a run directory: which files a run writes, in which order, under one lock.

A run directory holds ``scenario.resolved.yaml`` and ``run.json`` (written first, so a run that fails still has
them), ``trajectory.csv`` (streamed while the run goes), ``recording.rrd`` (when the scenario records), ``figure.png``
and ``metrics.json`` (last: it lists the outputs that could not be written). :class:`RunWriter` owns the directory
for one run (:class:`tfservo.runner.outputs.RunDir`: locked, an earlier run's files removed; every file written
through a temporary file and a rename); :func:`tfservo.apps.api.run_scenario` (hence ``tfservo run`` and the suite)
writes through it::

    with RunWriter("runs/fig4", scn) as w:            # lock, clear, scenario.resolved.yaml, run.json
        result = sim.run(observers=w.observers())    # trajectory.csv streamed, recording.rrd
        w.finish(result)                             # figure.png, then metrics.json

:func:`save_result` writes a finished :class:`tfservo.Result` into a directory after the fact (what a notebook
calls: ``tfservo.save_result(result, "runs/fig4")``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

from tfservo.apps.observers import RerunRecorder, TrajectoryWriter
from tfservo.runner import runinfo
from tfservo.runner.outputs import AtomicFile, RunDir, atomic_path, strict_json, write_text_atomic
from tfservo.runner.scenario import Scenario
from tfservo.runner.simulation import Observer, Result
from tfservo.runner.trajectory import csv_header, format_rows


def _try(result: Result, path: Path, write: Callable[[Path], object]) -> bool:
    """Write one output; a failure is listed in ``result.output_errors`` and the others are still written."""
    try:
        write(path)
        return True
    except Exception as e:  # one output failing must not lose the others (issue 10, item 5)
        result.output_errors.append(f"{path.name}: {type(e).__name__}: {e}")
        return False


def write_trajectory(result: Result, path: Path) -> None:
    """``trajectory.csv`` of the rows ``result.trajectory`` holds (header and rows, through a temporary file)."""
    f = AtomicFile(path)
    try:
        f.fh.write(csv_header() + format_rows(result.trajectory.array()))
    except BaseException:
        f.discard()
        raise
    f.commit()


def write_figure(result: Result, scenario: Scenario, path: Path) -> None:
    """``figure.png`` of the run (:func:`tfservo.apps.figures.plot_result`, matplotlib imported on first use)."""
    from tfservo.apps.figures import plot_result

    with atomic_path(path) as tmp:
        plot_result(result, tmp, scenario=scenario)


def write_metrics(result: Result, out_dir: Path | str) -> Path | None:
    """``metrics.json`` (strict JSON: null for undefined values) with ``result.output_errors``; returns its path,
    or None when it could not be written (then listed in ``output_errors``)."""
    path = Path(out_dir) / "metrics.json"
    result.metrics["output_errors"] = list(result.output_errors)
    ok = _try(result, path, lambda p: write_text_atomic(p, strict_json(result.metrics)))
    return path if ok else None


def _scenario_of(result: Result, scenario: Scenario | None) -> Scenario:
    scn = scenario if scenario is not None else result.scenario
    if scn is None:
        raise ValueError("this result has no scenario (a simulation assembled by hand): pass scenario=")
    return scn


class RunWriter:
    """Owns ``path`` as the run directory of one run of ``scenario`` (a context manager; see the module docstring).

    Entering locks and clears the directory and writes ``scenario.resolved.yaml`` and ``run.json``
    (:mod:`tfservo.runner.runinfo`); :meth:`observers` are the file writers to attach to the run
    (``trajectory.csv``; ``recording.rrd`` when ``record`` and the scenario's ``recording.enabled``, also streamed
    to a viewer with ``spawn``/``connect``); :meth:`finish` writes ``figure.png`` (the scenario's
    ``recording.figure``) and ``metrics.json``. Raises :class:`tfservo.runner.outputs.OutputError` when another run
    holds the directory or it cannot be written.
    """

    def __init__(
        self,
        path: Path | str,
        scenario: Scenario,
        *,
        record: bool = True,
        spawn: bool = False,
        connect: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.scenario = scenario
        self.record, self.spawn, self.connect = record, spawn, connect
        self._dir = RunDir(self.path)

    @property
    def records(self) -> bool:
        """Whether the run writes ``recording.rrd``."""
        return self.record and self.scenario.recording.enabled

    def __enter__(self) -> RunWriter:
        self._dir.open()
        try:
            write_text_atomic(self.path / "scenario.resolved.yaml", self.scenario.to_yaml())
            runinfo.write(self.path, self.scenario)  # run.json: overrides, version, start time
        except BaseException:
            self._dir.close()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._dir.close()

    def observers(self) -> list[Observer]:
        """The observers that write this run's streamed files (and feed a viewer, with ``spawn``/``connect``)."""
        obs: list[Observer] = [TrajectoryWriter(self.path / "trajectory.csv")]
        if self.records or self.spawn or self.connect:
            rrd = self.path / "recording.rrd" if self.records else None
            obs.append(RerunRecorder(rrd, scenario=self.scenario, spawn=self.spawn, connect=self.connect))
        return obs

    def finish(self, result: Result, *, figure: bool | None = None, metrics: bool = True) -> Path:
        """After the run: ``figure.png`` (``figure``: default the scenario's ``recording.figure``), then
        ``metrics.json`` (``metrics=False`` leaves it to a later :meth:`write_metrics`)."""
        want = self.scenario.recording.figure if figure is None else figure
        if want and len(result.trajectory) > 1:
            _try(result, self.path / "figure.png", lambda p: write_figure(result, self.scenario, p))
        if metrics:
            self.write_metrics(result)
        return self.path

    def finish_without_run(self, result: Result) -> Path:
        """A run that never reached its loop (stopped in the build): ``trajectory.csv`` with its header only, then
        ``metrics.json``; no figure, no recording."""
        _try(result, self.path / "trajectory.csv", lambda p: write_trajectory(result, p))
        self.write_metrics(result)
        return self.path

    def write_metrics(self, result: Result) -> Path | None:
        """``metrics.json``, last (:func:`write_metrics`)."""
        return write_metrics(result, self.path)


def save_result(
    result: Result,
    out_dir: Path | str,
    *,
    scenario: Scenario | None = None,
    trajectory: bool = True,
    figure: bool | None = None,
    metrics: bool = True,
) -> Path:
    """Write a finished run's ``scenario.resolved.yaml``, ``trajectory.csv``, ``figure.png`` and ``metrics.json``
    to ``out_dir``; returns it. ``scenario`` defaults to ``result.scenario``.

    ``trajectory=False`` skips the CSV; ``figure`` defaults to the scenario's ``recording.figure``;
    ``metrics=False`` leaves metrics.json to a later :func:`write_metrics`. A file that cannot be written is listed
    in ``result.output_errors`` and the others are still written; metrics.json comes last and lists them. The
    directory is locked meanwhile (:class:`tfservo.runner.outputs.RunDir`: another process writing there is an
    :class:`tfservo.runner.outputs.OutputError`) and the files this call writes, and a figure.png it does not, are
    cleared first (no stale figure beside the new metrics).
    """
    scn = _scenario_of(result, scenario)
    out = Path(out_dir)
    names = ["scenario.resolved.yaml", "figure.png"]
    names += ["trajectory.csv"] if trajectory else []
    names += ["metrics.json"] if metrics else []
    with contextlib.nullcontext() if RunDir.is_held(out) else RunDir(out, files=tuple(names)):  # a RunWriter's
        _try(result, out / "scenario.resolved.yaml", lambda p: write_text_atomic(p, scn.to_yaml()))
        if trajectory:
            _try(result, out / "trajectory.csv", lambda p: write_trajectory(result, p))
        want = scn.recording.figure if figure is None else figure
        if want and len(result.trajectory) > 1:
            _try(result, out / "figure.png", lambda p: write_figure(result, scn, p))
        if metrics:
            write_metrics(result, out)
    return out
