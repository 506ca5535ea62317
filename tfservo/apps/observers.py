"""The observers of a run that write files, draw or show progress: the applications' side of a run.

:class:`TrajectoryWriter` streams ``trajectory.csv``, :class:`RerunRecorder` records the run with Rerun,
:class:`ProgressBar` shows a tqdm bar on a terminal. Each implements :class:`tfservo.runner.simulation.Observer`
(:class:`tfservo.runner.observers.BaseObserver` gives the no-op hooks); :class:`tfservo.apps.rundir.RunWriter` is what
attaches the file writers to a run directory's run.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tfservo.core.types import Measurement, Step
from tfservo.parts.calibration import Calibration
from tfservo.runner import bounds
from tfservo.runner.observers import BaseObserver
from tfservo.runner.outputs import AtomicFile
from tfservo.runner.scenario import Scenario
from tfservo.runner.simulation import Result, Simulation
from tfservo.runner.trajectory import COLUMNS, csv_header, format_rows

if TYPE_CHECKING:
    from tfservo.apps.record import Recorder


def _scenario(sim: Simulation, given: Scenario | None, who: str) -> Scenario:
    """The scenario an observer was given, else the one the simulation was built from."""
    scn = given if given is not None else sim.scenario
    if scn is None:
        raise ValueError(f"{who}: pass the scenario (this simulation was not built from one)")
    return scn


class ProgressBar(BaseObserver):
    """A tqdm bar of the steps, on an interactive terminal only (never in CI logs or pipes); ``desc`` labels it
    (default: the scenario's name)."""

    def __init__(self, force: bool = False, desc: str | None = None) -> None:
        self.force = force
        self.desc = desc
        self._bar: Any = None

    def on_start(self, sim: Simulation) -> None:
        """Open the bar (steps of the run)."""
        if not self.force and (os.environ.get("CI") or not sys.stderr.isatty()):
            return
        from tqdm import tqdm

        desc = self.desc if self.desc is not None else (sim.scenario.name if sim.scenario is not None else "run")
        self._bar = tqdm(total=sim.n_steps + 1, desc=desc, unit="step", leave=False, dynamic_ncols=True)

    def on_step(self, step: Step) -> None:
        """Advance the bar."""
        if self._bar is not None:
            self._bar.update(1)

    def on_finish(self, result: Result) -> None:
        """Close the bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class TrajectoryWriter(BaseObserver):
    """Streams ``trajectory.csv`` while the run goes: rows are written every ``flush_every`` steps to a fresh
    temporary file beside ``path`` (:class:`tfservo.runner.outputs.AtomicFile`: never through a symlink), renamed onto
    ``path`` when the run ends (also after a failure or a stop). Memory stays at ``flush_every`` rows.

    A write that fails (disk full) stops the writing: the temporary file is removed, no ``trajectory.csv`` is
    left that looks complete, and ``on_finish`` raises the error (the run's other outputs are still written).
    """

    def __init__(self, path: Path | str, flush_every: int = 256) -> None:
        self.path = Path(path)
        self.flush_every = int(flush_every)
        self._rows: list[tuple[float, ...]] = []
        self._file: AtomicFile | None = None
        self.error: OSError | None = None  #: the write error that stopped the file, if any

    @property
    def tmp_path(self) -> Path | None:
        """The temporary file being written (None before the start and after the end)."""
        return None if self._file is None else self._file.tmp_path

    def on_start(self, sim: Simulation) -> None:
        """Open the temporary file and write the header."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = AtomicFile(self.path)
        self._write(csv_header)

    def on_step(self, step: Step) -> None:
        """Buffer the step's row; write the buffer when full."""
        if self._file is None:
            return
        self._rows.append(step.row())
        if len(self._rows) >= self.flush_every:
            self._flush()

    def _write(self, text: Callable[[], str]) -> None:
        f = self._file
        if f is None:
            return
        try:
            f.fh.write(text())
            f.fh.flush()
        except OSError as e:
            self.error = e
            f.discard()
            self._file = None

    def _flush(self) -> None:
        if self._rows:
            rows = np.array(self._rows, dtype=float).reshape(-1, len(COLUMNS))
            self._write(lambda: format_rows(rows))
        self._rows.clear()

    def abort(self) -> None:
        """Drop the temporary file: the run raised instead of ending (a part's first output refused), no
        ``trajectory.csv`` is left."""
        f, self._file = self._file, None
        self._rows.clear()
        if f is not None:
            f.discard()

    def on_finish(self, result: Result) -> None:
        """Write the rest, close, rename onto ``path``; raise the write error if the file could not be written."""
        self._flush()
        f, self._file = self._file, None
        if f is not None:
            try:
                f.commit()
            except OSError as e:
                self.error = e
        if self.error is not None:
            raise OSError(self.error.errno, f"{self.path.name} not written: {self.error.strerror or self.error}")


class RerunRecorder(BaseObserver):
    """Records the run with Rerun (:class:`tfservo.apps.record.Recorder`): to ``path`` (an ``.rrd`` file), and/or to a
    spawned (``spawn``) or running (``connect``, a gRPC URL) viewer. ``scenario`` is what the recording shows (its
    text, bounds, duration); default: the one the simulation was built from."""

    stage = "recording"  #: the StageClock stage this observer's time is charged to

    def __init__(
        self,
        path: Path | str | None,
        *,
        scenario: Scenario | None = None,
        spawn: bool = False,
        connect: str | None = None,
    ) -> None:
        self.path = None if path is None else Path(path)
        self.scenario = scenario
        self.spawn, self.connect = spawn, connect
        self.recorder: Recorder | None = None

    def on_start(self, sim: Simulation) -> None:
        """Open the recording: static scene, blueprint, the scenario text, the bounds known before the run, the
        motion's segment starts; the calibration's result as the first event."""
        from tfservo.apps.record import Recorder

        scn = _scenario(sim, self.scenario, "RerunRecorder")
        th = sim.theory
        self.recorder = Recorder(
            self.path,
            scenario_name=scn.name,
            scenario_text=scn.to_yaml(),
            geom=sim.geometry,
            intr=sim.camera.intr,
            units=sim.camera.units,
            eps_f=th["eps_f"],
            bound=th.get("bound_ideal"),
            bound_check=_bound_check(scn, sim.theory),
            duration=scn.duration,
            segment_starts=[seg.t0 for seg in sim.motion.segments(scn.duration)],
            spawn=self.spawn,
            connect=self.connect,
            image_every=scn.recording.image_every,
        )
        if sim.calibration is not None:
            self.recorder.log_event(0.0, "info", calibration_event(sim.calibration))

    def on_frame(self, t: float, frame: Measurement) -> None:
        """The image, detected and predicted points."""
        if self.recorder is not None:
            self.recorder.log_camera(t, frame.image, frame.px, frame.true_px, frame.valid)  # true_px: None if unknown

    def on_step(self, step: Step) -> None:
        """Poses, paths and time series (batched by the recorder)."""
        if self.recorder is not None:
            self.recorder.log_step(dict(zip(COLUMNS, step.row(), strict=True)))

    def on_event(self, t: float, level: str, text: str) -> None:
        """A line in the Events log."""
        if self.recorder is not None:
            self.recorder.log_event(t, level, text)

    def on_finish(self, result: Result) -> None:
        """The metrics document; finish the file (rename from ``.rrd.tmp``)."""
        if self.recorder is not None:
            self.recorder.close(result.metrics)
            if self.recorder.live_error is not None:  # the file is whole: a warning in metrics.json, not a failure
                result.metrics["viewer_error"] = self.recorder.live_error


def _bound_check(scn: Scenario, theory: dict[str, Any]) -> tuple[float, float] | None:
    """(bound [units of ||g||], from t [s]) of the scenario's ``max_norm_g_after`` check, where the bound is known
    before the run (a number, or an expression of the a-priori theory); None otherwise."""
    spec = scn.expect.max_norm_g_after
    if spec is None:
        return None
    try:
        value = bounds.evaluate(spec.le, theory)
    except (ZeroDivisionError, KeyError, TypeError, ValueError):  # needs what only the run knows (gamma1)
        return None
    return (value, float(spec.t)) if np.isfinite(value) and value > 0 else None


def calibration_event(cal: Calibration) -> str:
    """The calibration's result in one line: how it was made, its residual, eq. (18)'s ||I - J_hat^-1 J||."""
    text = (
        f"calibration ({cal.source}, {cal.samples} displacements x {cal.frames} frames): "
        f"residual rms {cal.residual_rms:.3g}"
    )
    if cal.eq18 is not None:
        text += f", eq. (18) ‖I − Ĵ⁻¹J‖ = {cal.eq18:.3g}" + (" (< 1: met)" if cal.eq18 < 1 else " (>= 1: NOT met)")
    return text
