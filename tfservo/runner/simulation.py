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

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from tfservo.core.interfaces import Camera, Controller, Estimator, Motion, OracleEstimator, PanControl, World
from tfservo.core.types import Measurement, Step
from tfservo.laws.sensor import Geometry
from tfservo.parts import lanes
from tfservo.parts.calibration import Calibration, EstimationError
from tfservo.parts.camera import LowPass
from tfservo.parts.faults import LostPolicy
from tfservo.runner.loop import MAX_LOSS_EVENTS, MAX_SATURATION_EVENTS, Loop, RunFailed
from tfservo.runner.metrics import checks_ok
from tfservo.runner.trajectory import COLUMNS, Trajectory

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario

#: Rows preallocated for the in-memory trajectory at most (it doubles beyond): a huge duration costs nothing upfront.
_PREALLOCATE_ROWS = 1 << 16

__all__ = ["MAX_LOSS_EVENTS", "MAX_SATURATION_EVENTS", "Result", "RunFailed", "Simulation", "StageClock"]

#: Rows added to the running metrics at a time (one numpy pass per block): read from the trajectory when it holds
#: every row, else held as tuples (~1 kB each) meanwhile, fewer then.
_METRICS_BLOCK = 4096
_METRICS_BLOCK_HELD = 1024


def _scalar_estimator(est: Any, origin: str = "") -> lanes.ScalarEstimator:
    return lanes.ScalarEstimator(est, EstimationError, origin)


def _overrides(obs: object, hook: str) -> bool:
    """Whether ``obs`` does something on ``hook``: the class that defines it is not
    :class:`tfservo.runner.observers.BaseObserver` (whose hooks do nothing; named, not imported: observers imports
    this module)."""
    for k in type(obs).__mro__:
        if hook in vars(k):
            return (k.__module__, k.__qualname__) != ("tfservo.runner.observers", "BaseObserver")
    return True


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
    """Wall time per stage of the loop [s], as ``tfservo bench`` measures it: the bench times the parts (wrappers
    installed with :attr:`Simulation.part_hook`), the loop itself carries no timing.

    Stages: ``physics`` (the world), ``sensor`` (the camera; a rendered camera's own split moves into
    ``rendering`` and ``detection``), ``estimation``, ``control`` (controller and pan), ``recording`` (observers
    whose ``stage`` is ``recording``), ``bookkeeping`` (the loop's own work and the other observers).
    """

    STAGES = ("physics", "rendering", "detection", "sensor", "estimation", "control", "recording", "bookkeeping")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.STAGES, 0.0)

    def add(self, stage: str, seconds: float) -> None:
        """Charge ``seconds`` to ``stage``."""
        self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds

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
    #: called as ``part_hook(role, part)`` for each lane part when the run starts (role: world, camera,
    #: estimator, controller, pan); what it returns is used instead (``tfservo bench`` times the parts so)
    part_hook: Callable[[str, Any], Any] | None = None
    on_lost: LostPolicy | None = None  #: what the loop does while the target is lost (None: ``fail``)
    #: rows the in-memory :attr:`trajectory` holds at most (evenly decimated beyond, ``Trajectory.max_rows``);
    #: None: every step. The metrics see every step either way (:class:`tfservo.runner.metrics.RunningMetrics`).
    trajectory_max_rows: int | None = None
    metrics_observer: RunMetrics | None = None  #: makes ``Result.metrics`` (None: only the run's state)
    scenario: Scenario | None = None  #: what the run was built from: a label for the Result, never read here
    #: where each part came from, role -> ``"estimator.kind: lagged"`` or ``"given to build()"`` (the builder's):
    #: named when a part's first output is refused (:class:`tfservo.parts.lanes.PartOutputError`)
    part_origins: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.n_steps = int(round(self.duration / self.dt))
        self.trajectory = Trajectory(min(self.n_steps + 1, _PREALLOCATE_ROWS))  # grows as needed
        self.observers: list[Observer] = [] if self.metrics_observer is None else [self.metrics_observer]
        self.i = 0
        self.loop: Loop | None = None  #: the control step (:class:`tfservo.runner.loop.Loop`), from :meth:`start`
        self._warnings: dict[str, int] = {}
        self._rows: list[tuple[float, ...]] = []  # rows not yet added to the running metrics
        self._metrics_from_trajectory = False  # the trajectory holds every row: the metrics read them there
        self._unfed = 0  # the trajectory's last rows not yet added to the running metrics
        self._step_watchers: list[Observer] = []
        self._frame_watchers: list[Observer] = []
        self._started = False
        self._t_start = 0.0
        self._result: Result | None = None
        self._failed: str | None = None  # why step() raised RunFailed: no further step (finish() ends the run)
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
    @property
    def lost_frames(self) -> int:
        """Camera frames with fewer than three valid points so far."""
        return int(self.loop.lost_frames) if self.loop is not None else 0

    @property
    def saturated_steps(self) -> int:
        """Steps whose command was scaled down to the limits so far."""
        return int(self.loop.saturated_steps) if self.loop is not None else 0

    @property
    def estimator_failures(self) -> int:
        """Steps whose estimate failed (the last one held) so far."""
        return int(self.loop.estimator_failures) if self.loop is not None else 0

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
        self.loop = self._make_loop()
        self._metrics_from_trajectory = self.trajectory.max_rows is None and not len(self.trajectory)
        mo = self.metrics_observer
        self._step_watchers = [o for o in self.observers if o is not mo and _overrides(o, "on_step")]
        self._frame_watchers = [o for o in self.observers if o is not mo and _overrides(o, "on_frame")]
        self._t_start = time.perf_counter()
        for obs in self.observers:
            obs.on_start(self)
        for w in self.calibration.warnings if self.calibration is not None else ():
            self.event(0.0, "warn", f"calibration: {w}")

    def loop_settings(self) -> dict[str, Any]:
        """The run's numbers and rules the :class:`~tfservo.runner.loop.Loop` takes besides its parts (the same for a
        single run and for each member of a batch): motion, dt, steps, camera period, max_lost_s, feed-forward,
        low-pass and the ``on_lost`` policy."""
        lost = self.on_lost
        return {
            "motion": self.motion,
            "dt": self.dt,
            "n_steps": self.n_steps,
            "camera_period_s": self.camera_period_s,
            "max_lost_s": self.max_lost_s,
            "feedforward": self.feedforward,
            "lowpass": self.lowpass,
            "on_lost": lost.policy if lost is not None else "fail",
            "search_rate": lost.search_rate if lost is not None else 0.0,
            "cx": lost.cx if lost is not None else 0.0,
        }

    def _make_loop(self) -> Loop:
        """The loop over this run's parts, on one lane (:mod:`tfservo.parts.lanes`)."""
        hook = self.part_hook or (lambda role, part: part)
        at = self.part_origins.get
        est: Any = self.estimator
        oracle = isinstance(est, OracleEstimator)  # a runtime protocol check: once, not per step
        if not oracle:
            est = lanes.scalar_lanes(est, "lane_estimate", "estimate", _scalar_estimator, at("estimator", ""))
        ctl = lanes.scalar_lanes(self.controller, "lane_step", "step", lanes.ScalarController, at("controller", ""))
        return Loop(
            world=self.world,
            world_lanes=hook("world", lanes.world_lanes(self.world, at("world", ""))),
            camera=hook(
                "camera", lanes.scalar_lanes(self.camera, "lane_frame", "measure", lanes.ScalarCamera, at("camera", ""))
            ),
            estimator=hook("estimator", est),
            controller=hook("controller", ctl),
            pan=hook("pan", lanes.scalar_lanes(self.pan, "lane_step", "step", lanes.ScalarPan, at("pan", ""))),
            oracle=oracle,
            **self.loop_settings(),
            event=self.event,
            on_frame=self._on_frame,
            segments=[(seg.t0, seg.describe()) for seg in self.motion.segments(self.duration)],
        )

    def event(self, t: float, level: str, text: str) -> None:
        """Tell every observer that something happened at ``t`` [s] (``info``, ``warn``, ``error``)."""
        for obs in self.observers:
            obs.on_event(t, level, text)

    # ------------------------------------------------------------------------------------------------- loop
    def step(self) -> Step:
        """Take one control step at t = i dt; raise :class:`RunFailed` when the run cannot go on (then
        RuntimeError: call :meth:`finish`), RuntimeError once :meth:`finish` returned (its Result is final: no step
        changes it)."""
        if self._result is not None:
            raise RuntimeError("the simulation is finished (finish() returned its Result)")
        if self._failed is not None:
            raise RuntimeError(f"the run failed ({self._failed}): call finish() for its Result")
        try:
            step = self._step(True)
        except RunFailed as e:
            self._failed = str(e)
            raise
        assert step is not None
        return step

    def _step(self, want_step: bool) -> Step | None:
        """One step of :attr:`loop`: its row to the trajectory and the metrics, a :class:`Step` to the observers
        that watch steps (built only for them, or when ``want_step``)."""
        if not self._started:
            self.start()
        if self.i > self.n_steps:  # done
            raise RuntimeError("the simulation is finished")
        loop = self.loop
        assert loop is not None
        i = self.i
        row, frame, sat = loop.compute(i)
        self.trajectory.append(row)
        if self._metrics_from_trajectory:  # it holds every row: the metrics read them there, in blocks
            self._unfed += 1
            if self._unfed >= _METRICS_BLOCK:
                self._flush_metrics()
        else:
            self._rows.append(row)
            if len(self._rows) >= _METRICS_BLOCK_HELD:
                self._flush_metrics()
        step = None
        if want_step or self._step_watchers:
            step = self._make_step(i, row, frame, sat)
            for obs in self._step_watchers:
                obs.on_step(step)
        loop.advance(i, row)
        self.i = i + 1
        return step

    def _make_step(self, i: int, row: tuple[float, ...], frame: lanes.Frame | None, sat: Any) -> Step:
        a = np.array(row)
        meas = self._measurement(frame) if frame is not None else None
        loop = self.loop
        assert loop is not None
        return Step(
            i, row[0], a[1:4], a[4:7], a[7:10], row[12], row[13], row[14], row[15], row[16], a[17:20], a[20:23],
            a[23:26], row[26], int(row[27]), bool(sat), meas, row,
        )  # fmt: skip

    def _measurement(self, fr: lanes.Frame) -> Measurement:
        """The frame as the observers see it (the camera's own Measurement, faults applied)."""
        px = np.array([[fr.u[0], fr.v[0]], [fr.u[1], fr.v[1]], [fr.u[2], fr.v[2]]])
        if fr.base is not None:
            return replace(fr.base, s=np.array(fr.s), valid=np.array(fr.valid), px=px)
        cy = float(self.camera.intr.cy)
        true_px = None if fr.true_u is None else np.array([[u, cy] for u in fr.true_u])
        return Measurement(np.array(fr.s), np.array(fr.valid), px, None, true_px)

    def _on_frame(self, t: float, fr: lanes.Frame) -> None:
        # the metrics take a frame's detection error, which only a camera that detects has (fr.base)
        mo = self.metrics_observer
        watchers = self._frame_watchers if fr.base is None or mo is None else [mo, *self._frame_watchers]
        if watchers:
            meas = self._measurement(fr)
            for obs in watchers:
                obs.on_frame(t, meas)
        self._check_warnings(t)

    def _flush_metrics(self) -> None:
        """Add the rows since the last flush to the running metrics (one numpy pass per block)."""
        running = getattr(self.metrics_observer, "running", None)
        if self._metrics_from_trajectory:
            if self._unfed and running is not None:
                block = self.trajectory.array()[-self._unfed :]
                running.update({c: block[:, j] for j, c in enumerate(COLUMNS)})
            self._unfed = 0
        elif self._rows:
            if running is not None:
                block = np.array(self._rows, dtype=float)
                running.update({c: block[:, j] for j, c in enumerate(COLUMNS)})
            self._rows.clear()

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
        self._flush_metrics()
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
            last = self.n_steps
            while self.i <= last:  # not done
                if should_stop is not None and (why := should_stop()):
                    interrupted, error = True, f"interrupted ({why})"
                    break
                self._step(False)
        except RunFailed as e:
            error = str(e)
            self.event(self.t, "error", error)
        except KeyboardInterrupt:
            interrupted, error = True, "interrupted"
        except lanes.PartOutputError:  # a part's first output refused: no Result, no metrics from it
            self.world.close()
            raise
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
