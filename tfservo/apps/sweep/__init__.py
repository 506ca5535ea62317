"""Parameter sweeps: ``tfservo sweep SWEEP.yaml --out DIR`` runs a scenario over a grid and random draws of any of
its keys, and tabulates chosen metrics of every run in one Parquet table.

The modules, each importing only those before it:

- :mod:`tfservo.apps.sweep.spec`: the sweep file's schema and its loading (:func:`load_sweep`);
- :mod:`tfservo.apps.sweep.plan`: the axes x repetitions expanded into runs with stable ids, grouped into tasks;
- :mod:`tfservo.apps.sweep.table`: ``results.parquet`` and its columns, :class:`SweepResult`;
- :mod:`tfservo.apps.sweep.report`: ``summary.png`` and ``report.html``, the theory drawn on them;
- :mod:`tfservo.apps.sweep.execution`: :func:`run_sweep` (local process pool or Ray, batched or single runs,
  resumed from the part files) and a worker's :func:`run_task`.

The names the sweep module had before it became this package are re-exported here (``plan`` is now
:func:`~tfservo.apps.sweep.plan.plan_tasks`; ``tfservo.apps.sweep_report`` is :mod:`tfservo.apps.sweep.report`).
"""

from __future__ import annotations

from tfservo.apps.sweep.execution import RAY_HINT, Executor, ExecutorUnavailable, run_sweep, run_task
from tfservo.apps.sweep.plan import BATCH_BYTES, Run, Task, expand, plan_tasks, point_scenario, run_id
from tfservo.apps.sweep.report import cond19_radius, theory_curve
from tfservo.apps.sweep.spec import (
    CURVES,
    MAX_RUNS,
    RESERVED,
    Axis,
    Choice,
    Distribution,
    ExecutionSpec,
    GridAxis,
    Holds,
    LogUniform,
    Normal,
    Num,
    PlotSpec,
    RandomAxis,
    Sweep,
    SweepError,
    SweepSpec,
    Uniform,
    load_sweep,
    sweep_from_dict,
)
from tfservo.apps.sweep.table import SweepResult, build_table, metric_value

__all__ = [
    "BATCH_BYTES",
    "CURVES",
    "MAX_RUNS",
    "RAY_HINT",
    "RESERVED",
    "Axis",
    "Choice",
    "Distribution",
    "ExecutionSpec",
    "Executor",
    "ExecutorUnavailable",
    "GridAxis",
    "Holds",
    "LogUniform",
    "Normal",
    "Num",
    "PlotSpec",
    "RandomAxis",
    "Run",
    "Sweep",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "Task",
    "Uniform",
    "build_table",
    "cond19_radius",
    "expand",
    "load_sweep",
    "metric_value",
    "plan_tasks",
    "point_scenario",
    "run_id",
    "run_sweep",
    "run_task",
    "sweep_from_dict",
    "theory_curve",
]
