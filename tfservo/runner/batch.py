"""N runs advanced together: the one control loop (:class:`tfservo.runner.loop.Loop`) on lanes of shape (N,).

Every rule and every equation is the single run's: the same :class:`~tfservo.runner.loop.Loop` with
:data:`~tfservo.laws.kernels.VECTOR` ops instead of :data:`~tfservo.laws.kernels.SCALAR`, over the parts' lane
methods (:mod:`tfservo.parts.lanes`). The members share the scenario except their initial error g(0) and,
optionally, their seeds: the scenario is built once per distinct seed (:func:`tfservo.build`: its calibration, its
noise stream) and each part is stacked across the members by its ``batched`` classmethod; the reference motion is
the same for all, so g_or(t) is integrated once. A member whose run fails stops there, as its single run would.

A part runs batched when it says so (``batched``, :func:`tfservo.parts.lanes.batchable`): the kinematic world,
the projection camera, the three built-in estimators, the ``tf`` controller, the pan control, the faults and the
low-pass. :func:`check_supported` names the first part of a scenario that does not (a MuJoCo world, a rendered
camera, a registered estimator without a batched form): such a scenario runs one run at a time.

Memory: the metrics are accumulated while the batch runs (:class:`tfservo.runner.metrics.RunningMetrics` per
member, fed the columns it reads in blocks of at most :data:`METRICS_BYTES`), and the trajectories keep
``max_rows`` rows per member, evenly spaced (None: every step). ``tests/test_batch.py`` holds batch and single
runs equal to 1e-12.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tfservo.core.interfaces import OracleEstimator
from tfservo.laws import se2
from tfservo.parts import lanes
from tfservo.runner import metrics, theory
from tfservo.runner.build import build
from tfservo.runner.loop import Loop
from tfservo.runner.observers import MetricsObserver
from tfservo.runner.registry import REGISTRY, UnknownKind
from tfservo.runner.scenario import Scenario
from tfservo.runner.simulation import Simulation
from tfservo.runner.trajectory import COLUMNS, INDEX, Trajectory

#: The columns :class:`tfservo.runner.metrics.RunningMetrics` reads: what a batch holds for the metrics.
METRIC_COLUMNS = (
    "t",
    "g_x",
    "g_y",
    "g_theta",
    "ghat_x",
    "ghat_y",
    "ghat_theta",
    "norm_zhat",
    "om_x",
    "om_y",
    "om_theta",
)
_METRIC_INDEX = tuple(INDEX[c] for c in METRIC_COLUMNS)
#: Bytes of metric columns a batch holds before adding them to each member's running metrics (fewer, longer
#: blocks: one update per member and block); at least :data:`BLOCK` steps a block.
METRICS_BYTES = 128e6
#: The fewest steps of a metrics block.
BLOCK = 256
#: Rows of each member's trajectory a batch keeps by default (evenly spaced; the metrics see every step).
MAX_ROWS = 256


class BatchUnsupported(ValueError):
    """The scenario uses a part that has no batched form (run it with :func:`tfservo.build` instead)."""


@dataclass
class BatchResult:
    """N runs: ``rows`` (kept rows, len(COLUMNS), N) at the steps ``row_steps``; member k ran ``n_rows[k]`` steps
    (its kept rows are those with ``row_steps < n_rows[k]``); ``metrics[k]`` as metrics.json; ``errors[k]`` None
    or why member k failed."""

    scenario: Scenario
    initial_errors: np.ndarray
    seeds: np.ndarray
    rows: np.ndarray
    n_rows: np.ndarray
    errors: list[str | None]
    metrics: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    row_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.n_rows)

    def _kept(self, k: int) -> int:
        return int(np.searchsorted(self.row_steps, self.n_rows[k]))

    def trajectory(self, k: int) -> Trajectory:
        """Member k's kept rows as a trajectory (a copy)."""
        return Trajectory.from_array(self.rows[: self._kept(k), :, k])

    def columns(self, k: int) -> dict[str, np.ndarray]:
        """Member k's kept rows by column, as views (no copy)."""
        n = self._kept(k)
        return {c: self.rows[:n, j, k] for j, c in enumerate(COLUMNS)}


def _part_type(category: str, kind: str) -> type | None:
    """The class a registered factory makes: the factory itself when it is a class, else its return annotation."""
    return _made_by(REGISTRY.get(category, kind))


@functools.cache
def _made_by(factory: Any) -> type | None:
    if isinstance(factory, type):
        return factory
    ret = getattr(factory, "__annotations__", {}).get("return")
    if isinstance(ret, str):
        try:
            ret = eval(ret, getattr(factory, "__globals__", {}))  # noqa: S307 (the factory's own annotation)
        except Exception:  # an annotation that does not resolve: nothing known about the part
            return None
    return ret if isinstance(ret, type) else None


def check_supported(scn: Scenario) -> None:
    """Raise :class:`BatchUnsupported` naming the first part of ``scn`` without a batched form (the part says so
    itself: :func:`tfservo.parts.lanes.batchable`)."""
    sensor = scn.camera.sensor or ("rendered" if scn.backend == "mujoco" else "projection")
    for key, category, kind in (
        ("backend", "world", scn.backend),
        ("camera.sensor", "camera", sensor),
        ("estimator.kind", "estimator", scn.estimator.kind),
        ("controller.kind", "controller", scn.controller.kind),
    ):
        try:
            part = _part_type(category, kind)
        except UnknownKind as e:
            raise BatchUnsupported(f"{key}: {e}") from None
        if part is None or not lanes.batchable(part):
            what = part.__name__ if part is not None else "a part of unknown type"
            raise BatchUnsupported(f"{key}: the {category} {kind!r} ({what}) runs one at a time (no batched form)")


def run_batch(
    scenario: Scenario,
    initial_errors: np.ndarray | Sequence[Sequence[float]],
    *,
    seeds: Sequence[int] | np.ndarray | None = None,
    with_metrics: bool = True,
    max_rows: int | None = MAX_ROWS,
    log: Callable[[str], None] = lambda s: None,
) -> BatchResult:
    """Run ``scenario`` from each g(0) in ``initial_errors`` (N, 3) at once; ``seeds`` (N,) default the
    scenario's. Returns every member's metrics and checks (``with_metrics``) and ``max_rows`` rows of its
    trajectory, evenly spaced (None: every step)."""
    t0 = time.perf_counter()
    scn = scenario
    check_supported(scn)
    g0 = np.atleast_2d(np.asarray(initial_errors, dtype=float))
    if g0.ndim != 2 or g0.shape[1] != 3:
        raise ValueError(f"initial_errors must have shape (N, 3), got {g0.shape}")
    if max_rows is not None and max_rows < 2:
        raise ValueError(f"max_rows must be >= 2, got {max_rows}")
    n = len(g0)
    seeds_a = np.full(n, scn.seed, dtype=np.int64) if seeds is None else np.asarray(seeds, dtype=np.int64)
    if seeds_a.shape != (n,):
        raise ValueError(f"seeds must have shape ({n},), got {seeds_a.shape}")

    # What a single run builds before its loop, once per distinct seed (calibration draws from the seed's RNG).
    distinct = np.unique(seeds_a)
    scns = [scn.model_copy(update={"seed": int(seed)}) for seed in distinct.tolist()]
    sims = [build(s, log=log) for s in scns]
    index = np.searchsorted(distinct, seeds_a)
    loop = _batched_loop(scn, sims, index, g0)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # failed members may go non-finite
        store = _Rows(scn, sims[0], n, max_rows, with_metrics)
        for i in range(sims[0].n_steps + 1):
            row, _, _ = loop.compute(i)
            store.add(i, row, loop.alive)
            loop.advance(i, row)
            if not loop.alive.any():
                break
        store.flush()
    wall = time.perf_counter() - t0
    res = BatchResult(scn, g0, seeds_a, store.kept(), store.n_rows, loop.errors, wall_s=wall, row_steps=store.steps())
    if with_metrics:
        # as a single run's: the estimator's own Jacobian, the signal error in its units (no detection here)
        noise = [MetricsObserver(s).est_noise(sim) for s, sim in zip(scns, sims, strict=True)]
        for k in range(n):
            sim = sims[int(index[k])]
            # the a-priori parts that depend on g(0) (condition (19), the transient) are the member's own
            member = theory.with_initial_error(sim.prior, g0[k])
            res.metrics.append(
                metrics.run_metrics(
                    scns[int(index[k])],
                    store.running[k],
                    sim.theory | theory.theory_numbers(member),
                    sim.motion,
                    est_noise=noise[int(index[k])],
                    wall_s=wall / n,
                    error=loop.errors[k],
                    interrupted=False,
                    detection_errors_px=[],
                    detections_lost=int(loop.lost_frames[k]),
                    saturated_steps=int(loop.saturated_steps[k]),
                    estimator_failures=int(loop.estimator_failures[k]),
                    simulator_warnings={},
                    calibration=sim.calibration,
                    events=[],
                )
            )
        res.wall_s = time.perf_counter() - t0
    return res


def _batched(role: str, parts: Sequence[Any], index: np.ndarray) -> Any:
    """The parts of the distinct members stacked on N lanes by their class's ``batched``."""
    cls = type(parts[0])
    if not lanes.batchable(cls):
        raise BatchUnsupported(f"{role}: {cls.__name__} runs one at a time (no batched form)")
    try:
        return cls.batched(parts, index)
    except lanes.NotBatchable as e:  # a wrapper (faults) whose inner part has no batched form
        raise BatchUnsupported(f"{role}: {e}") from None


def _batched_loop(scn: Scenario, sims: Sequence[Simulation], index: np.ndarray, g0: np.ndarray) -> Loop:
    """The single runs' loop on N lanes: each member's parts, its initial pose g_om(0) = g(0) (g_or(0) = 0)."""
    s0, n = sims[0], len(index)
    world = _batched("world", [s.world for s in sims], index)
    g_om0 = np.array([se2.compose(np.zeros(3), g) for g in g0])
    world.reset_lanes(tuple(g_om0[:, j].copy() for j in range(3)), np.full(n, float(scn.robot.initial_xi)))
    oracle = isinstance(s0.estimator, OracleEstimator)
    return Loop(
        world=world,
        camera=_batched("camera", [s.camera for s in sims], index),
        estimator=_batched("estimator", [s.estimator for s in sims], index),
        controller=_batched("controller", [s.controller for s in sims], index),
        pan=_batched("pan", [s.pan for s in sims], index),
        oracle=oracle,
        **s0.loop_settings(),
        n=n,
    )


class _Rows:
    """Where a batch's rows go: the columns the metrics read (:data:`METRIC_COLUMNS`), in blocks of up to
    :data:`METRICS_BYTES`, to each member's running metrics; and the kept rows (every ``stride``-th step, the stride
    doubling whenever ``max_rows`` are held; every step when None)."""

    def __init__(self, scn: Scenario, sim: Simulation, n: int, max_rows: int | None, with_metrics: bool) -> None:
        steps = sim.n_steps + 1
        self.n_rows = np.zeros(n, dtype=np.int64)
        cap = steps if max_rows is None else min(max_rows, steps)
        self._kept = np.full((cap, len(COLUMNS), n), np.nan)
        self._steps: list[int] = []
        self.stride = 1
        per_step = 8 * len(METRIC_COLUMNS) * n
        size = min(steps, max(BLOCK, int(METRICS_BYTES // per_step))) if with_metrics else 0
        self._block = np.empty((size, len(METRIC_COLUMNS), n))
        self._block_start, self._b = 0, 0
        self.running = (
            [
                metrics.RunningMetrics(
                    eps_f=sim.theory["eps_f"],
                    motion=sim.motion,
                    duration=scn.duration,
                    t_settle=metrics.settle_time(scn),
                )  # fmt: skip
                for _ in range(n)
            ]
            if with_metrics
            else []
        )

    def add(self, i: int, row: Sequence[Any], alive: np.ndarray) -> None:
        """Step i's row (a value or an (N,) array per column); members ``alive`` ran it."""
        self.n_rows += alive
        if self.running:
            block = self._block[self._b]
            for j, col in enumerate(_METRIC_INDEX):
                block[j] = row[col]
            self._b += 1
            if self._b == len(self._block):
                self.flush()
        if i % self.stride == 0:
            if len(self._steps) == len(self._kept):  # full: keep every second row, from now on every 2 stride
                half = self._kept[::2].copy()
                self._kept[: len(half)] = half
                self._kept[len(half) :] = np.nan
                self._steps = self._steps[::2]
                self.stride *= 2
            if i % self.stride == 0:
                kept = self._kept[len(self._steps)]
                for j, v in enumerate(row):
                    kept[j] = v
                self._steps.append(i)

    def flush(self) -> None:
        """The held block to each member's running metrics (its steps up to its last)."""
        b, start = self._b, self._block_start
        if b and self.running:
            for k, m in enumerate(self.running):
                rows = min(b, int(self.n_rows[k]) - start)
                if rows > 0:
                    blk = self._block[:rows, :, k]
                    m.update({c: blk[:, j] for j, c in enumerate(METRIC_COLUMNS)})
        self._block_start += b
        self._b = 0

    def kept(self) -> np.ndarray:
        """The kept rows (kept, len(COLUMNS), N)."""
        return self._kept[: len(self._steps)]

    def steps(self) -> np.ndarray:
        """The steps of the kept rows."""
        return np.array(self._steps, dtype=np.int64)
