"""The few calls a notebook or the CLI makes: load, build, run a scenario with the standard outputs."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from pathlib import Path

from tfservo.apps.observers import ProgressBar, RerunRecorder, TrajectoryWriter
from tfservo.apps.rundir import RunWriter
from tfservo.parts.camera import RenderedCamera
from tfservo.parts.lanes import PartOutputError
from tfservo.runner.build import build
from tfservo.runner.metrics import stopped_metrics
from tfservo.runner.outputs import Interrupted, StopSignals
from tfservo.runner.scenario import Scenario, load
from tfservo.runner.simulation import Observer, Result
from tfservo.runner.trajectory import Trajectory


def load_scenario(
    path: Path | str, overrides: Iterable[str] = (), *, ci: bool = False, allow_paths: Iterable[Path | str] = ()
) -> Scenario:
    """A scenario from a YAML file; ``overrides`` are ``"section.key=value"`` strings (as ``--set``), ``ci``
    applies the file's ``ci:`` block; the files it names lie in its folder or in ``allow_paths`` (as
    ``--allow-path``). Raises :class:`tfservo.ScenarioError` (one line naming the field), TypeError
    when ``path`` is not a path or ``overrides`` not a list of strings (a single string is refused, not split into
    its characters)."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"load_scenario(): path must be a str or os.PathLike (a YAML file), got {_a(path)}")
    if isinstance(overrides, (str, bytes)):
        raise TypeError(
            f"overrides must be a list of 'section.key=value' strings, got {_a(overrides)} (write [{overrides!r}])"
        )
    items = list(overrides)
    bad = next((o for o in items if not isinstance(o, str)), items)
    if bad is not items:
        raise TypeError(f"overrides must be a list of 'section.key=value' strings, one of them is {_a(bad)}")
    return load(Path(path), overrides=items, ci=ci, allow_paths=list(allow_paths))


def _a(value: object) -> str:
    """What was given, for a TypeError: ``a str``, ``None``, ``a Scenario``."""
    if value is None:
        return "None"
    name = type(value).__name__
    return f"{'an' if name[:1].lower() in 'aeiou' else 'a'} {name}"


#: Rows of the in-memory trajectory a :func:`run_scenario` keeps at most (every step up to this, evenly spaced
#: steps beyond): ~2.2 MB, 5.5 min at 30 Hz. The metrics see every step and trajectory.csv streams every row.
TRAJECTORY_MAX_ROWS = 10_000


def run_scenario(
    scenario: Scenario,
    out_dir: Path | str | None = None,
    *,
    record: bool = True,
    spawn: bool = False,
    connect: str | None = None,
    progress: bool = True,
    observers: Iterable[Observer] = (),
    log: Callable[[str], None] = print,
    trajectory_max_rows: int | None = TRAJECTORY_MAX_ROWS,
) -> Result:
    """Build and run ``scenario`` as ``tfservo run`` does, writing its files to ``out_dir`` (if given).

    Outputs: ``scenario.resolved.yaml`` and ``run.json`` (first), ``trajectory.csv`` (streamed), ``recording.rrd``
    (when ``record`` and the scenario's ``recording.enabled``; ``spawn``/``connect`` stream to a viewer),
    ``figure.png``, ``metrics.json`` (last), all by :class:`tfservo.apps.rundir.RunWriter`: ``out_dir`` is owned for
    the run (locked, an earlier run's files removed; another run holding it raises
    :class:`tfservo.runner.outputs.OutputError`) and every file is written through a temporary file and a rename.

    A run that fails, or is stopped by SIGINT, SIGTERM or SIGHUP (:class:`tfservo.runner.outputs.StopSignals`, in the
    main thread) during the build, the loop or the writing, still writes them: ``metrics.json`` says
    ``interrupted`` and ``stopped_in`` (``build``, ``loop``, ``writing``; stopped in the build, no step ran and
    no recording exists). A file that cannot be written after the loop is listed in ``Result.output_errors``
    (and metrics.json's ``output_errors``) and the others are still written. Build errors raise
    :class:`tfservo.BuildError` before the loop starts. ``trajectory_max_rows`` bounds ``Result.trajectory``
    (None: every step). When nothing records the run and no ``observers`` are given, a rendered camera reads
    back only the pixels its detector needs (``RenderedCamera.keep_images``). A part whose first output the loop
    refuses raises :class:`tfservo.PartOutputError` (no metrics.json, no trajectory.csv).
    """
    with ExitStack() as stack:
        stop = StopSignals.current() or stack.enter_context(StopSignals())
        writer = None
        if out_dir is not None:
            writer = stack.enter_context(RunWriter(out_dir, scenario, record=record, spawn=spawn, connect=connect))
        t0 = time.perf_counter()
        try:
            with stop.raising():
                sim = build(scenario, log=log)
        except KeyboardInterrupt as e:
            return _stopped_in_build(scenario, writer, e, time.perf_counter() - t0)
        sim.trajectory_max_rows = trajectory_max_rows
        obs: list[Observer] = [ProgressBar(desc=scenario.name)] if progress else []
        if writer is not None:
            obs.extend(writer.observers())
        elif spawn or connect:  # a viewer, no file
            obs.append(RerunRecorder(None, scenario=scenario, spawn=spawn, connect=connect))
        extra = list(observers)
        obs.extend(extra)
        recording = (writer is not None and writer.records) or spawn or connect
        if not (recording or extra) and isinstance(sim.camera, RenderedCamera):
            sim.camera.keep_images = False  # nothing looks at the images: read back only what detection needs
        try:
            result = sim.run(observers=obs, should_stop=lambda: stop.name)
        except PartOutputError:  # refused at its first output: no metrics, no trajectory.csv
            for o in obs:
                if isinstance(o, TrajectoryWriter):
                    o.abort()
            raise
        if writer is not None:
            writer.finish(result, metrics=False)
        if stop.requested and not result.interrupted:  # the signal came after the loop: the outputs are whole
            result.mark_interrupted(f"interrupted ({stop.name}) while writing the outputs", "writing")
        if writer is not None:
            writer.write_metrics(result)
        return result


def _stopped_in_build(scenario: Scenario, writer: RunWriter | None, e: KeyboardInterrupt, wall_s: float) -> Result:
    """The Result (and files) of a run stopped before its loop: metrics.json with ``interrupted`` and
    ``stopped_in: build``, a trajectory.csv with its header only."""
    why = f"interrupted ({e.args[0]})" if isinstance(e, Interrupted) else "interrupted"
    m = stopped_metrics(scenario, error=f"{why} during the build", interrupted=True, stage="build", wall_s=wall_s)
    res = Result(Trajectory(1), m, m["error"], interrupted=True, scenario=scenario)
    if writer is not None:
        writer.finish_without_run(res)
    return res
