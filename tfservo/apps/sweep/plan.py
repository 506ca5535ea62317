"""A sweep's plan: its axes x repetitions expanded into runs (:func:`expand`, each with the stable id
:func:`run_id`), and the runs grouped into tasks (:func:`plan_tasks`; what is left of them on a resume:
:func:`pending`).

A run's id is a hash of its resolved scenario (parameters, seed and the base; tfservo's defaults included), so a
sweep restarted with the same spec skips the finished runs, and a changed base reruns them. Every run's parameters
and seed come from the spec, and the tasks (the batches) too, never from the scheduling: the table does not depend
on the number of workers or the executor. Kinematic runs that differ only in ``robot.initial_error`` and ``seed``
form one batch group (:func:`batch_group`), run together by :func:`tfservo.runner.batch.run_batch`.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import time
from collections.abc import Callable, Container, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tfservo.apps.sweep.spec import Sweep, SweepError
from tfservo.runner import scenario as scenario_mod
from tfservo.runner.scenario import Scenario, ScenarioError
from tfservo.runner.trajectory import COLUMNS

#: A batch's trajectory array is (steps + 1) x len(COLUMNS) x N floats: N is capped so it stays under this [bytes].
BATCH_BYTES = 64e6


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its place in the expansion, parameters and seed, and the batch group it can join."""

    index: int  #: position in the expansion (points in product order, repetitions innermost)
    run_id: str  #: hash of the run's resolved scenario (16 hex digits)
    params: dict[str, Any]  #: axis key -> value (typed against the field)
    seed: int  #: the scenario seed
    repetition: int  #: 0 .. repetitions - 1
    group: str | None  #: runs with the same group differ only in robot.initial_error and seed; None: not batchable
    backend: str  #: the scenario's backend
    n_steps: int  #: control steps of the run


def digest(obj: Any) -> str:
    """16 hex digits of the SHA-256 of ``obj``'s canonical JSON (run ids, batch groups, part file names)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _identity(scn: Scenario) -> dict[str, Any]:
    """What makes a run: the resolved scenario, less the text that does not change it."""
    return scn.model_dump(mode="json", exclude={"ci", "description"})


def run_id(scn: Scenario) -> str:
    """The stable id of a run: a hash of its resolved scenario (parameters, seed, base, tfservo's defaults)."""
    return digest(_identity(scn))


def point_scenario(sweep: Sweep, params: dict[str, Any], seed: int | None = None) -> Scenario:
    """The scenario of one point: the base with ``params`` set (and ``seed``); :class:`ScenarioError` if invalid."""
    return resolve(sweep.base, sweep.base_dir, params, seed, sweep.allow_paths)


def resolve(
    base: dict[str, Any],
    base_dir: Path,
    params: dict[str, Any],
    seed: int | None,
    allow_paths: Sequence[str] = (),
) -> Scenario:
    """The scenario of the base mapping ``base`` (files relative to ``base_dir``, inside it or ``allow_paths``)
    with ``params`` set (and ``seed``): what a worker builds from plain data; :class:`ScenarioError` if invalid."""
    data = copy.deepcopy(base)
    for key, value in params.items():
        scenario_mod.set_path(data, key, copy.deepcopy(value))
    if seed is not None:
        data["seed"] = seed
    return scenario_mod.from_dict(data, source="scenario", base_dir=base_dir, allow_paths=allow_paths)


def batch_group(scn: Scenario) -> str | None:
    """The batch group of a run: equal for runs that differ only in ``robot.initial_error`` and ``seed`` and that
    :func:`tfservo.runner.batch.run_batch` can run; None for a run that runs singly."""
    from tfservo.runner.batch import BatchUnsupported, check_supported

    try:
        check_supported(scn)
    except BatchUnsupported:
        return None
    ident = _identity(scn)
    ident.pop("seed")
    ident["robot"].pop("initial_error")
    return digest(ident)


def _short(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in params.items())


#: An expansion of more runs than this logs a progress line every :data:`PROGRESS_S` seconds.
PROGRESS_RUNS = 10_000
PROGRESS_S = 5.0


def expand(sweep: Sweep, log: Callable[[str], None] | None = None) -> list[Run]:
    """Every run of the sweep, in expansion order, duplicates (same resolved scenario and seed) dropped.
    Each point's scenario is validated here: :class:`SweepError` names the point and the field. (The spec's
    validation has refused more than its ``limits.max_runs`` already, counted from the axes' sizes.) With ``log``,
    an expansion of more than :data:`PROGRESS_RUNS` runs says how far it is every :data:`PROGRESS_S` seconds."""
    spec = sweep.spec
    total = spec.n_points * spec.repetitions
    t_start = t_said = time.perf_counter()
    if log is not None and total > PROGRESS_RUNS:
        log(f"tfservo: sweep {spec.name}: expanding {total} runs (each point validated)")
    keys = [a.key for a in spec.axes]
    axis_values: list[list[Any]] = []
    for a in spec.axes:
        axis_values.append([scenario_mod.typed_value(a.key, v) for v in a.points(spec.seed)])
    runs: list[Run] = []
    seen: set[str] = set()
    index = 0
    for point in itertools.product(*axis_values):
        if log is not None and total > PROGRESS_RUNS and time.perf_counter() - t_said > PROGRESS_S:
            t_said = time.perf_counter()
            log(f"  expanded {index}/{total} runs ({t_said - t_start:.0f} s)")
        params = dict(zip(keys, point, strict=True))
        try:
            scn = point_scenario(sweep, params)
        except ScenarioError as e:
            raise SweepError(
                f"{sweep.source}: axes point ({_short(params)}): {str(e).removeprefix('scenario: ')}"
            ) from None
        n_steps = int(round(scn.duration * scn.controller.rate_hz))
        for r in range(spec.repetitions):
            one = scn.model_copy(update={"seed": spec.seed + r})
            rid = run_id(one)
            if rid not in seen:
                seen.add(rid)
                runs.append(Run(index, rid, params, spec.seed + r, r, batch_group(one), one.backend, n_steps))
            index += 1
    return runs


@dataclass(frozen=True)
class Task:
    """Runs executed together by one worker: one batch (``batched``) or single runs in turn."""

    runs: tuple[Run, ...]  #: the runs, in expansion order
    batched: bool  #: through :func:`tfservo.runner.batch.run_batch`


def plan_tasks(sweep: Sweep, runs: Sequence[Run], *, batched: bool = True) -> list[Task]:
    """Group ``runs`` into tasks: batch groups cut into ``execution.batch_size`` pieces (capped by :data:`BATCH_BYTES`),
    the rest in ``execution.chunk_size`` pieces. Depends on the spec only (never on workers)."""
    ex = sweep.spec.execution
    groups: dict[str, list[Run]] = {}
    singles: list[Run] = []
    for r in runs:
        if batched and r.group is not None:
            groups.setdefault(r.group, []).append(r)
        else:
            singles.append(r)
    tasks: list[Task] = []
    for members in groups.values():
        cap = max(1, int(BATCH_BYTES // ((members[0].n_steps + 1) * len(COLUMNS) * 8)))
        size = min(ex.batch_size, cap)
        for i in range(0, len(members), size):
            tasks.append(Task(tuple(members[i : i + size]), True))
    by_backend: dict[str, list[Run]] = {}
    for r in singles:
        by_backend.setdefault(r.backend, []).append(r)
    for backend, members in by_backend.items():
        size = ex.chunk_size or (4 if backend == "kinematic" else 1)
        for i in range(0, len(members), size):
            tasks.append(Task(tuple(members[i : i + size]), False))
    tasks.sort(key=lambda t: t.runs[0].index)
    return tasks


def pending(tasks: Sequence[Task], finished: Container[str], max_runs: int | None = None) -> list[Task]:
    """The tasks of the whole spec less their ``finished`` runs (run ids), so a resumed sweep runs the same
    batches; with ``max_runs`` (>= 1, else SweepError), only the first tasks that hold that many runs (whole
    tasks)."""
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1):
        raise SweepError(f"max_runs: must be a positive number of runs (got {max_runs!r})")
    left: list[Task] = []
    n = 0
    for t in tasks:
        if max_runs is not None and n >= max_runs:
            break
        runs = [r for r in t.runs if r.run_id not in finished]
        if runs:
            left.append(t if len(runs) == len(t.runs) else Task(tuple(runs), t.batched))
            n += len(runs)
    return left
