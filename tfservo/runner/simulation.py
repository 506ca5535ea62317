"""The one control loop, the same for every backend: :class:`Simulation` knows the loop and nothing else.

At the control rate (docs/design.rst, "One run"): a camera frame when one is due (camera rate) -> estimate
(eq. 14/15) -> control (eqs. 12, 13, 16) -> pan (eq. 23) -> apply, advance. Metrics, progress, files and
recordings are :class:`Observer` objects that watch it; the run's :class:`Result` carries the
trajectory, the metrics and the ``expect:`` checks. Build one with :func:`tfservo.build`::

    sim = tfservo.build(tfservo.load_scenario("scenarios/fig4_pan_fixed_target.yaml"))
    result = sim.run()                       # or: sim.start(); while not sim.done: sim.step(); sim.finish()
    result.metrics["max_norm_g_after"], result.trajectory.g
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from tfservo.core.interfaces import Camera, Controller, Estimator, Motion, OracleEstimator, PanControl, World
from tfservo.core.types import ControlOutput, Measurement, Step
from tfservo.laws import kernels
from tfservo.laws.sensor import Geometry
from tfservo.parts.calibration import Calibration, EstimationError
from tfservo.parts.camera import LowPass
from tfservo.parts.faults import LostPolicy
from tfservo.runner.metrics import checks_ok
from tfservo.runner.trajectory import Trajectory

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario

#: Rows preallocated for the in-memory trajectory at most (it doubles beyond): a huge duration costs nothing upfront.
_PREALLOCATE_ROWS = 1 << 16

#: Saturation start / stop events logged per run; a controller that keeps switching gets one line saying so.
MAX_SATURATION_EVENTS = 20
#: Target lost / found events logged per run (frame drop-outs make many); then one line saying so.
MAX_LOSS_EVENTS = 20


class RunFailed(RuntimeError):
    """The run itself failed (target lost too long, non-finite state); the outputs so far are kept."""


@dataclass
class Result:
    """What a run produced, a plain value: the trajectory, the metrics (metrics.json) and the ``expect:`` checks.

    ``error`` is the reason a run failed (None when it completed); ``interrupted`` is True after Ctrl-C, SIGTERM
    or SIGHUP; ``output_errors`` lists the outputs that could not be written (``"figure.png: OSError: ..."``; the
    others were written). ``trajectory`` holds every step, or every ``stride``-th of a long run
    (``Trajectory.max_rows``). ``scenario`` is the scenario the builder made the run from (None for a simulation
    assembled by hand); the loop never reads it. Writing a run directory is the application's:
    :func:`tfservo.save_result` (:class:`tfservo.apps.rundir.RunWriter`).
    """

    trajectory: Trajectory
    metrics: dict[str, Any]
    error: str | None = None
    interrupted: bool = False
    output_errors: list[str] = field(default_factory=list)
    scenario: Scenario | None = None

    @property
    def checks(self) -> list[dict[str, Any]]:
        """Each expectation: name, value, bound, bound_expr, op, status (pass | fail | not_evaluated), reason,
        passed."""
        return list(self.metrics.get("checks", []))

    @property
    def passed(self) -> bool:
        """The run completed and no check failed (vacuously true without checks; a check the run could not
        evaluate, status ``not_evaluated``, is not a failure: :func:`tfservo.runner.metrics.checks_ok` with
        ``strict``)."""
        return self.error is None and not self.interrupted and checks_ok(self.checks)

    def mark_interrupted(self, reason: str, stage: str) -> None:
        """Record a stop that came after the loop (``stage``: ``"writing"``): metrics.json says so."""
        self.interrupted = True
        self.error = self.error or reason
        self.metrics["interrupted"] = True
        self.metrics["error"] = self.error
        self.metrics.setdefault("stopped_in", stage)


class Observer(Protocol):
    """Watches a run: metrics, progress, files, recordings. Subclass :class:`tfservo.BaseObserver` for no-ops."""

    def on_start(self, sim: Simulation) -> None:
        """Before the first step (the parts are built, the world is at the initial pose)."""
        ...

    def on_frame(self, t: float, frame: Measurement) -> None:
        """A camera frame taken at t [s] (before it is used)."""
        ...

    def on_step(self, step: Step) -> None:
        """One control step done (its row of the trajectory)."""
        ...

    def on_event(self, t: float, level: str, text: str) -> None:
        """Something happened at t [s]: level ``info``, ``warn`` or ``error``."""
        ...

    def on_finish(self, result: Result) -> None:
        """The run ended (completed, failed or interrupted); ``result`` holds metrics and checks."""
        ...


class RunMetrics(Observer, Protocol):
    """The observer that makes ``Result.metrics`` (:class:`tfservo.runner.observers.MetricsObserver`)."""

    def metrics(self, sim: Simulation, *, wall_s: float, error: str | None, interrupted: bool) -> dict[str, Any]:
        """metrics.json of the run so far, with the ``expect:`` checks."""
        ...


class StageClock:
    """Wall time per stage of the loop [s]: ``lap(stage)`` charges the time since the previous lap to ``stage``.

    Stages: ``physics`` (world.advance), ``sensor`` (camera.measure; a rendered camera's own split moves into
    ``rendering`` and ``detection``), ``estimation``, ``control`` (controller and pan), ``recording`` (observers
    whose ``stage`` is ``recording``), ``bookkeeping`` (the loop's own work and the other observers), ``rest``.
    """

    STAGES = (
        "physics", "rendering", "detection", "sensor", "estimation", "control", "recording", "bookkeeping", "rest",
    )  # fmt: skip

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.STAGES, 0.0)
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        """Charge the time since the last lap to ``stage``."""
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._t
        self._t = now

    def move(self, src: str, dst: str, seconds: float) -> None:
        """Re-attribute ``seconds`` from stage ``src`` to ``dst``."""
        self.seconds[src] -= seconds
        self.seconds[dst] = self.seconds.get(dst, 0.0) + seconds


@dataclass
class Simulation:
    """The control loop over its parts; each part is replaceable (see :func:`tfservo.build`).

    It takes its parts and plain numbers, never a scenario (:func:`tfservo.build` turns one into these): the
    control period ``dt`` [s], the simulated ``duration`` [s] (``n_steps`` = round(duration / dt) steps after the
    one at t = 0), the camera's frame period ``camera_period_s`` [s], ``max_lost_s`` [s] (the run fails when the
    target is lost longer), ``feedforward`` (the controller is told the reference's c_r, eq. 16).

    ``theory``: the values known before the run (eps_f, k, sigma_min_C_bar, k_s, cr_max, eps_bar, and the a-priori
    bounds of :func:`tfservo.runner.theory.bound_names` with a ``prior`` summary); ``build_s``:
    seconds spent building (calibration included), counted in the run's wall time. Observers attached with
    :meth:`start` (or :meth:`run`) see every frame, step and event; the first is always ``metrics_observer``
    (:class:`tfservo.runner.observers.MetricsObserver`, which the builder makes) when given: it makes
    ``Result.metrics``. ``scenario`` is a label handed to the Result (the loop never reads it).
    """

    world: World
    camera: Camera
    estimator: Estimator | OracleEstimator
    controller: Controller
    pan: PanControl
    motion: Motion
    geometry: Geometry
    dt: float  #: the control period [s]
    duration: float  #: simulated time [s]: the last step is at t = n_steps dt
    camera_period_s: float  #: time between camera frames [s]
    max_lost_s: float = 1.0  #: the run fails once the target has been lost longer than this [s]
    feedforward: bool = False  #: give the controller the reference's body velocity c_r(t) (eq. 16)
    calibration: Calibration | None = None
    lowpass: LowPass | None = None
    theory: dict[str, Any] = field(default_factory=dict)
    prior: dict[str, Any] = field(
        default_factory=dict
    )  #: the full a-priori analysis (:func:`tfservo.runner.theory.prior`)
    build_s: float = 0.0
    log: Callable[[str], None] = print
    clock: StageClock | None = None  #: per-stage time accounting (``tfservo bench``); None: off, no cost
    on_lost: LostPolicy | None = None  #: what the loop does while the target is lost (None: ``fail``)
    #: rows the in-memory :attr:`trajectory` holds at most (evenly decimated beyond, ``Trajectory.max_rows``);
    #: None: every step. The metrics see every step either way (:class:`tfservo.runner.metrics.RunningMetrics`).
    trajectory_max_rows: int | None = None
    metrics_observer: RunMetrics | None = None  #: makes ``Result.metrics`` (None: only the run's state)
    scenario: Scenario | None = None  #: what the run was built from: a label for the Result, never read here

    def __post_init__(self) -> None:
        self.n_steps = int(round(self.duration / self.dt))
        self.trajectory = Trajectory(min(self.n_steps + 1, _PREALLOCATE_ROWS))  # grows as needed
        self.observers: list[Observer] = [] if self.metrics_observer is None else [self.metrics_observer]
        self.i = 0
        self.saturated_steps = 0
        self.estimator_failures = 0
        self.lost_frames = 0
        self._cam_period = self.camera_period_s
        self._next_frame_t = 0.0
        self._last_frame_t: float | None = None
        self._last_valid_t = 0.0
        self._s_held: np.ndarray | None = None
        self._g_hat = np.zeros(3)
        self._n_valid = 3
        self._lost = False  # the latest frame had fewer than three valid points
        self._out: ControlOutput | None = None  # the latest command
        self._warnings: dict[str, int] = {}
        # events: the c_r segments still to start (t0 [s], description), saturation and target-loss states
        self._segments_ahead = [(seg.t0, seg.describe()) for seg in self.motion.segments(self.duration)]
        self._saturated = False
        self._saturation_changes = 0
        self._lost_since: float | None = None
        self._loss_changes = 0
        self._started = False
        self._oracle = False
        self._t_start = 0.0
        self._result: Result | None = None
        self.output_errors: list[str] = []  #: observers that failed to finish (their files), "Name: error"

    # ------------------------------------------------------------------------------------------------- state
    @property
    def t(self) -> float:
        """Time of the next step [s]."""
        return self.i * self.dt

    @property
    def done(self) -> bool:
        """True once the last step (t = duration) has been taken."""
        return self.i > self.n_steps

    # -------------------------------------------------------------------------------------------- observers
    def start(self, observers: Iterable[Observer] = ()) -> None:
        """Attach ``observers`` and tell them the run starts (``step`` calls this when not done yet)."""
        if self._started:
            raise RuntimeError("this simulation has started already (build a new one to run again)")
        self.observers.extend(observers)
        self._started = True
        if self.trajectory_max_rows is not None and not len(self.trajectory):
            n = min(self.n_steps + 1, self.trajectory_max_rows, _PREALLOCATE_ROWS)
            self.trajectory = Trajectory(n, max_rows=self.trajectory_max_rows)
        self._oracle = isinstance(self.estimator, OracleEstimator)  # a runtime protocol check: once, not per step
        self._t_start = time.perf_counter()
        for obs in self.observers:
            obs.on_start(self)
        for w in self.calibration.warnings if self.calibration is not None else ():
            self.event(0.0, "warn", f"calibration: {w}")

    def event(self, t: float, level: str, text: str) -> None:
        """Tell every observer that something happened at ``t`` [s] (``info``, ``warn``, ``error``)."""
        for obs in self.observers:
            obs.on_event(t, level, text)

    # ------------------------------------------------------------------------------------------------- loop
    def step(self) -> Step:
        """Take one control step at t = i dt; raise :class:`RunFailed` when the run cannot go on."""
        if not self._started:
            self.start()
        if self.done:
            raise RuntimeError("the simulation is finished")
        clk = self.clock
        if clk is not None:
            clk.lap("rest")
        i, t, world = self.i, self.t, self.world
        o = kernels.SCALAR
        g_or, g_om, xi = world.g_or(), world.g_om(), world.xi()
        or_l, om_l = g_or.tolist(), g_om.tolist()
        g_t = kernels.between(o, or_l, om_l)
        g = np.array(g_t)
        frame = None
        if t >= self._next_frame_t - 1e-9:  # a camera frame (the camera is sampled at camera.rate_hz)
            self._next_frame_t += self._cam_period
            frame = self._frame(t)
        s = self._s_held
        assert s is not None  # the first frame is taken at t = 0 and a run without one fails there
        est = self.estimator
        if clk is not None:
            clk.lap("bookkeeping")
        policy = self.on_lost.policy if self.on_lost is not None and self._lost else "fail"
        if policy != "fail":  # hold, stop: the last estimate (faults.on_lost)
            g_hat = self._g_hat
        elif self._oracle:
            g_hat = cast(OracleEstimator, est).estimate_true(g)
        else:
            try:
                g_hat = cast(Estimator, est).estimate(s, xi)
            except EstimationError as e:
                self.estimator_failures += 1
                self.event(t, "warn", f"{e}; holding the last estimate")
                g_hat = self._g_hat
        self._g_hat = g_hat
        if clk is not None:
            clk.lap("estimation")
        while self._segments_ahead and self._segments_ahead[0][0] <= t + 1e-9:
            t0, text = self._segments_ahead.pop(0)
            if t0 > 0.0:  # the first segment is the scenario's start, no change
                self.event(t, "info", f"c_r segment from t = {t0:g} s: {text}")
        c_r_ff = self.motion.c_r(t) if self.feedforward else None
        if policy == "stop" and self._out is not None:  # the platform stops, alpha and z_hat are held
            out = ControlOutput(0.0, 0.0, 0.0, self._out.z_hat, self._out.alpha, False)
        else:
            out = self.controller.step(g_hat, self.dt, c_r_ff)
        self._out = out
        if out.saturated:
            self.saturated_steps += 1
        if out.saturated != self._saturated:
            self._saturated = out.saturated
            self._saturation_changes += 1
            if self._saturation_changes <= MAX_SATURATION_EVENTS:
                self.event(t, "warn" if out.saturated else "info",
                           "velocity saturation starts" if out.saturated else "velocity saturation ends")  # fmt: skip
            elif self._saturation_changes == MAX_SATURATION_EVENTS + 1:
                self.event(t, "info", "velocity saturation keeps switching: further changes not logged")
        if policy == "stop":
            assert self.on_lost is not None
            v_xi = self.on_lost.search_v_xi  # toward the side the target was last seen
        else:
            v_xi = self.pan.step(s, xi, out.v2)
        if clk is not None:
            clk.lap("control")
        gh_l, z_l = g_hat.tolist(), out.z_hat.tolist()
        est_error = kernels.norm(o, kernels.compose(o, g_t, kernels.inverse(o, gh_l)))
        row = (
            t,
            *g_t,
            *gh_l,
            *z_l,
            kernels.norm(o, g_t),
            kernels.norm(o, z_l),
            out.alpha,
            xi,
            out.v1,
            out.v2,
            v_xi,
            *s.tolist(),
            *om_l,
            *or_l,
            est_error,
            float(self._n_valid),
        )  # fmt: skip  (COLUMNS order)
        step = Step(
            i, t, g, g_hat, out.z_hat, out.alpha, xi, out.v1, out.v2, v_xi, s, g_om, g_or, est_error,
            self._n_valid, out.saturated, frame, row,
        )  # fmt: skip
        self.trajectory.append(row)
        if clk is None:
            for obs in self.observers:
                obs.on_step(step)
        else:
            clk.lap("bookkeeping")
            for obs in self.observers:
                obs.on_step(step)
                clk.lap(getattr(obs, "stage", "bookkeeping"))
        if not math.isfinite(sum(row)):  # NaN or inf anywhere
            raise RunFailed(f"non-finite state at t = {t:.3f} s")
        if i < self.n_steps:
            world.apply(out.v1, out.v2, v_xi)
            if clk is not None:
                clk.lap("bookkeeping")
            world.advance(self.dt)
            if clk is not None:
                clk.lap("physics")
        self.i += 1
        return step

    def _frame(self, t: float) -> Measurement:
        clk = self.clock
        if clk is not None:
            clk.lap("bookkeeping")
        meas = self.camera.measure(self.world)
        if clk is not None:
            clk.lap("sensor")
            split = getattr(self.camera, "last_timings", None)  # a rendered camera: (render_s, detect_s)
            if split is not None:
                clk.move("sensor", "rendering", split[0])
                clk.move("sensor", "detection", split[1])
        self._n_valid = n_valid = int(meas.valid.sum())
        if clk is None:
            for obs in self.observers:
                obs.on_frame(t, meas)
        else:
            for obs in self.observers:
                obs.on_frame(t, meas)
                clk.lap(getattr(obs, "stage", "bookkeeping"))
        self._check_warnings(t)
        if self.on_lost is not None:
            self.on_lost.observe(meas)
        self._lost = n_valid != len(meas.valid)
        if n_valid == len(meas.valid):
            s_new = meas.s
            if self.lowpass is not None:
                s_new = self.lowpass(s_new, t - self._last_frame_t if self._last_frame_t is not None else 0.0)
            self._s_held, self._last_valid_t, self._last_frame_t = s_new, t, t
            if self._lost_since is not None:
                self._loss_event(t, f"target found again (3/3 points valid) after {t - self._lost_since:.2f} s")
                self._lost_since = None
            return meas
        self.lost_frames += 1
        if self._lost_since is None:
            self._lost_since = t
            self._loss_event(t, f"target lost ({self._n_valid}/3 points valid)", "warn")
        if self._s_held is None:
            raise RunFailed(f"target not fully visible in the first camera frame ({self._n_valid}/3 points)")
        max_lost_s = self.max_lost_s
        if t - self._last_valid_t > max_lost_s:
            raise RunFailed(f"target lost for more than camera.max_lost_s = {max_lost_s} s at t = {t:.2f} s")
        return meas

    def _loss_event(self, t: float, text: str, level: str = "info") -> None:
        """A target lost / found event, the first :data:`MAX_LOSS_EVENTS` of them, then one saying so."""
        self._loss_changes += 1
        if self._loss_changes <= MAX_LOSS_EVENTS:
            self.event(t, level, text)
        elif self._loss_changes == MAX_LOSS_EVENTS + 1:
            self.event(t, "info", "target keeps being lost and found: further changes not logged (detections_lost)")

    def _check_warnings(self, t: float) -> None:
        """Surface new simulator warnings as events (checked once per camera frame)."""
        now = self.world.warnings()
        if now != self._warnings:
            now = dict(now)
            for name, n in now.items():
                if n > self._warnings.get(name, 0):
                    self.event(t, "warn", f"simulator warning {name} (count {n})")
            self._warnings = now

    @property
    def warnings(self) -> dict[str, int]:
        """Simulator warnings seen so far, name -> count."""
        return dict(self._warnings)

    # ----------------------------------------------------------------------------------------------- finish
    def finish(self, error: str | None = None, interrupted: bool = False) -> Result:
        """End the run: free the world, compute metrics and checks, tell the observers; return the Result."""
        if self._result is not None:
            return self._result
        if not self._started:
            self.start()
        try:
            self.world.close()  # free the renderer's GL context (a suite runs many worlds in one process)
        finally:
            self._check_warnings(self.t)
        wall_s = self.build_s + time.perf_counter() - self._t_start
        if self.metrics_observer is not None:
            metrics = self.metrics_observer.metrics(self, wall_s=wall_s, error=error, interrupted=interrupted)
        else:
            metrics = {"error": error, "interrupted": interrupted, "wall_s": wall_s}
        if interrupted:
            metrics["stopped_in"] = "loop"
        self._result = Result(self.trajectory, metrics, error, interrupted, self.output_errors, self.scenario)
        for obs in self.observers:
            try:
                obs.on_finish(self._result)
            except Exception as e:  # one observer's file failing (disk full, viewer gone) must not lose the others
                self.output_errors.append(f"{type(obs).__name__}: {type(e).__name__}: {e}")
        return self._result

    def run(self, observers: Iterable[Observer] = (), *, should_stop: Callable[[], str | None] | None = None) -> Result:
        """Run to the end (or the first failure, or Ctrl-C) with ``observers``; always returns a Result.

        ``should_stop`` is polled before each step: a non-empty string (the reason, e.g. ``"SIGTERM"``) stops
        the run between two steps, as interrupted (:class:`tfservo.runner.outputs.StopSignals` turns signals into one).
        """
        self.start(observers)
        error, interrupted = None, False
        try:
            while not self.done:
                if should_stop is not None and (why := should_stop()):
                    interrupted, error = True, f"interrupted ({why})"
                    break
                self.step()
        except RunFailed as e:
            error = str(e)
            self.event(self.t, "error", error)
        except KeyboardInterrupt:
            interrupted, error = True, "interrupted"
        if interrupted:
            self.event(max(self.t - self.dt, 0.0), "warn", f"run {error}")
        return self.finish(error, interrupted)

    @property
    def result(self) -> Result | None:
        """The Result once :meth:`finish` (or :meth:`run`) returned."""
        return self._result

    def summary(self) -> Mapping[str, Any]:
        """The parts by type name (for logs and notebooks)."""
        return {
            name: type(getattr(self, name)).__name__
            for name in ("world", "camera", "estimator", "controller", "pan", "motion")
        }
