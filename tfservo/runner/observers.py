"""Observers of a :class:`tfservo.Simulation` that belong to running it: the no-op base and the metrics.

Each implements :class:`tfservo.runner.simulation.Observer`; subclass :class:`BaseObserver` to get no-op methods and
override only what you need::

    class PeakG(tfservo.BaseObserver):
        def __init__(self): self.peak = 0.0
        def on_step(self, step): self.peak = max(self.peak, float(np.linalg.norm(step.g)))

    sim.run(observers=[PeakG()])

The observers that write files, draw or show progress (``trajectory.csv``, the Rerun recording, the progress bar)
are the applications': :mod:`tfservo.apps.observers`.
"""

from __future__ import annotations

from array import array
from typing import TYPE_CHECKING, Any

import numpy as np

from tfservo.core.interfaces import OracleEstimator
from tfservo.core.types import Measurement, Step
from tfservo.laws import sensor
from tfservo.parts.estimators import ModelBasedEstimator, ModelFreeEstimator
from tfservo.runner import metrics as metrics_mod
from tfservo.runner.simulation import Result, Simulation
from tfservo.runner.trajectory import COLUMNS

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario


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
    ``metrics.json`` (:func:`tfservo.runner.metrics.compute` plus the run's counters and the checks) against
    ``scenario``'s ``expect:`` (the builder makes one per run: :func:`tfservo.build`)."""

    #: Steps buffered before they are added to the running metrics (one numpy pass per block).
    BLOCK = 1024

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.detection_errors_px = array("d")  # 8 bytes a value: a day-long rendered run stays small
        self.events: list[dict[str, Any]] = []
        self.running: metrics_mod.RunningMetrics | None = None
        self._rows: list[tuple[float, ...]] = []

    def on_start(self, sim: Simulation) -> None:
        """Start the running metrics (memory bounded whatever the run's length)."""
        scn = self.scenario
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
        scn = self.scenario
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
            self.scenario,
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
