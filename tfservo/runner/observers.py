"""Observers of a :class:`tfservo.Simulation`: metrics, progress bar, trajectory file, Rerun recording.

Each implements :class:`tfservo.core.interfaces.Observer`; subclass :class:`BaseObserver` to get no-op methods and
override only what you need::

    class PeakG(tfservo.BaseObserver):
        def __init__(self): self.peak = 0.0
        def on_step(self, step): self.peak = max(self.peak, float(np.linalg.norm(step.g)))

    sim.run(observers=[PeakG()])
"""

from __future__ import annotations

import os
import sys
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tfservo.core.interfaces import OracleEstimator
from tfservo.laws import sensor
from tfservo.parts.camera import Measurement
from tfservo.parts.estimators import ModelBasedEstimator, ModelFreeEstimator
from tfservo.runner import metrics as metrics_mod
from tfservo.runner.outputs import AtomicFile
from tfservo.runner.trajectory import COLUMNS, csv_header, format_rows

if TYPE_CHECKING:
    from tfservo.apps.record import Recorder
    from tfservo.parts.calibration import Calibration
    from tfservo.runner.simulation import Result, Simulation, Step


class BaseObserver:
    """An observer that does nothing: subclass it and override the hooks you need."""

    def on_start(self, sim: Simulation) -> None:
        """Before the first step."""

    def on_frame(self, t: float, frame: Measurement) -> None:
        """A camera frame at t [s]."""

    def on_step(self, step: Step) -> None:
        """One control step."""

    def on_event(self, t: float, level: str, text: str) -> None:
        """An event at t [s]."""

    def on_finish(self, result: Result) -> None:
        """The run ended."""


class MetricsObserver(BaseObserver):
    """Accumulates what the metrics need beyond the trajectory (detection errors, events) and computes
    ``metrics.json`` (:func:`tfservo.runner.metrics.compute` plus the run's counters and the checks)."""

    #: Steps buffered before they are added to the running metrics (one numpy pass per block).
    BLOCK = 1024

    def __init__(self) -> None:
        self.detection_errors_px = array("d")  # 8 bytes a value: a day-long rendered run stays small
        self.events: list[dict[str, Any]] = []
        self.running: metrics_mod.RunningMetrics | None = None
        self._rows: list[tuple[float, ...]] = []

    def on_start(self, sim: Simulation) -> None:
        """Start the running metrics (memory bounded whatever the run's length)."""
        scn = sim.scenario
        self.running = metrics_mod.RunningMetrics(
            eps_f=sim.theory["eps_f"], motion=sim.motion, duration=scn.duration, t_settle=metrics_mod.settle_time(scn)
        )
        self._rows.clear()

    def on_step(self, step: Step) -> None:
        """Buffer the step's row; add the buffer to the running metrics when full."""
        self._rows.append(step.values)
        if len(self._rows) >= self.BLOCK:
            self._flush()

    def _flush(self) -> None:
        if self._rows and self.running is not None:
            block = np.array(self._rows, dtype=float).reshape(-1, len(COLUMNS))
            self.running.update({c: block[:, j] for j, c in enumerate(COLUMNS)})
        self._rows.clear()

    def on_frame(self, t: float, frame: Measurement) -> None:
        """Detection error of the image processing against the exact projection (u and v) [px]."""
        if frame.detected_px is not None and frame.true_px is not None:
            ok = frame.valid & np.all(np.isfinite(frame.true_px), -1)
            self.detection_errors_px.extend(np.linalg.norm(frame.detected_px[ok] - frame.true_px[ok], axis=-1))

    def on_event(self, t: float, level: str, text: str) -> None:
        """Keep the event for metrics.json."""
        self.events.append({"t": float(t), "level": level, "text": text})

    def est_noise(self, sim: Simulation) -> float | None:
        """||J_s_g^-1||_2 sqrt(3) e_s (see tfservo.runner.bounds): the estimation error the signal errors can cause.

        J_s_g is the built-in estimators' own Jacobian (calibrated, or the model's at the reference); None for
        an estimator of unknown structure.
        """
        det = self.detection_errors_px
        scn = sim.scenario
        e_px = (max(det) if det else 0.0) + 3.0 * scn.camera.noise_px
        est = sim.estimator
        if isinstance(est, OracleEstimator) or e_px == 0.0:
            return 0.0
        if isinstance(est, ModelFreeEstimator):
            J = est.calibration.J_s_g
            e_s = e_px if scn.camera.units == "pixels" else e_px / sim.camera.intr.fx
        elif isinstance(est, ModelBasedEstimator):  # the model's Jacobian at the reference, metric units
            J = sensor.jacobians(np.zeros(3), scn.camera.pan.xi_star, est.model)[0]
            e_s = e_px / est.intr.fx
        else:
            return None
        return metrics_mod.est_noise(J, e_s)

    def metrics(self, sim: Simulation, *, wall_s: float, error: str | None, interrupted: bool) -> dict[str, Any]:
        """metrics.json of the run so far (docs/formats.rst), with the ``expect:`` checks."""
        if self.running is None:
            self.on_start(sim)
        self._flush()
        assert self.running is not None
        return metrics_mod.run_metrics(
            sim.scenario,
            self.running,
            sim.theory,
            sim.motion,
            est_noise=self.est_noise(sim),
            wall_s=wall_s,
            error=error,
            interrupted=interrupted,
            detection_errors_px=self.detection_errors_px,
            detections_lost=sim.lost_frames,
            saturated_steps=sim.saturated_steps,
            estimator_failures=sim.estimator_failures,
            simulator_warnings=sim.warnings,
            calibration=sim.calibration,
            events=self.events,
        )


class ProgressBar(BaseObserver):
    """A tqdm bar of the steps, on an interactive terminal only (never in CI logs or pipes)."""

    def __init__(self, force: bool = False) -> None:
        self.force = force
        self._bar: Any = None

    def on_start(self, sim: Simulation) -> None:
        """Open the bar (steps of the run)."""
        if not self.force and (os.environ.get("CI") or not sys.stderr.isatty()):
            return
        from tqdm import tqdm

        self._bar = tqdm(total=sim.n_steps + 1, desc=sim.scenario.name, unit="step", leave=False, dynamic_ncols=True)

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
    spawned (``spawn``) or running (``connect``, a gRPC URL) viewer."""

    stage = "recording"  #: the StageClock stage this observer's time is charged to

    def __init__(self, path: Path | str | None, *, spawn: bool = False, connect: str | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.spawn, self.connect = spawn, connect
        self.recorder: Recorder | None = None

    def on_start(self, sim: Simulation) -> None:
        """Open the recording: static scene, blueprint, the scenario text, the bounds known before the run, the
        motion's segment starts; the calibration's result as the first event."""
        from tfservo.apps.record import Recorder

        scn = sim.scenario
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
            bound_check=_bound_check(sim),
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


def _bound_check(sim: Simulation) -> tuple[float, float] | None:
    """(bound [units of ||g||], from t [s]) of the scenario's ``max_norm_g_after`` check, where the bound is known
    before the run (a number, or an expression of the a-priori theory); None otherwise."""
    from tfservo.runner import bounds

    spec = sim.scenario.expect.max_norm_g_after
    if spec is None:
        return None
    try:
        value = bounds.evaluate(spec.le, sim.theory)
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
