"""A sweep's table, ``results.parquet``: one row per run of the spec that finished, in expansion order
(:func:`build_table`), and :class:`SweepResult`, the table with what the sweep did.

Columns: ``run_id``, ``run_index``, one column per axis key (vectors as list columns), ``repetition``, ``seed``, one
column per metric (:func:`metric_value` of the run's metrics.json; numbers, booleans, strings, numeric lists, JSON
text for anything else), ``passed`` (no error, every ``expect:`` check passed; null when the run was not
evaluated), ``error`` (null when the run completed), ``wall_s`` [s], ``batched``. The names besides the axes and
metrics are :data:`~tfservo.apps.sweep.spec.RESERVED`.

The rows come from the part rows the workers wrote (:mod:`tfservo.apps.sweep.execution`): ``run_id``,
``metrics_json`` (the run's metrics as JSON, null when the run could not be built), ``error``, ``wall_s``,
``batched``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tfservo.apps.sweep.plan import Run
from tfservo.apps.sweep.spec import Sweep
from tfservo.runner.metrics import checks_ok
from tfservo.runner.outputs import atomic_path

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass
class SweepResult:
    """What :func:`~tfservo.apps.sweep.execution.run_sweep` did: the table (``pyarrow.Table``, rows in expansion
    order), the counts and paths."""

    sweep: Sweep  #: the sweep
    out_dir: Path  #: the output folder
    table: pa.Table  #: results.parquet's contents
    total: int  #: runs in the spec (duplicates dropped)
    ran: int  #: runs executed by this call
    skipped: int  #: runs found finished in out_dir (resumed)
    duplicates: int  #: expansion points dropped as the same run as another
    wall_s: float  #: this call's wall time [s]
    interrupted: bool = False  #: stopped by Ctrl-C before the end (results.parquet holds the finished runs)
    missing_metrics: list[str] = field(default_factory=list)  #: metric keys no completed run had

    @property
    def complete(self) -> bool:
        """Every run of the spec is in the table."""
        return self.table.num_rows == self.total

    @property
    def errors(self) -> int:
        """Rows whose run failed (error not null)."""
        return sum(e is not None for e in self.table.column("error").to_pylist())


_MISSING = object()


def metric_value(metrics: Any, key: str) -> Any:
    """``metrics[a][b][i][c]`` for key ``a.b[i].c``; where a part is missing, a sentinel that is not None (a
    metric can be null), tabulated as null."""
    cur = metrics
    for name, idx in re.findall(r"([A-Za-z_]\w*)((?:\[\d+\])*)", key):
        if not isinstance(cur, dict) or name not in cur:
            return _MISSING
        cur = cur[name]
        for i in re.findall(r"\[(\d+)\]", idx):
            if not isinstance(cur, list) or int(i) >= len(cur):
                return _MISSING
            cur = cur[int(i)]
    return cur


def _column(values: list[Any]) -> pa.Array:
    """An Arrow column from Python values: numbers, bools, strings, numeric lists; JSON text for anything else."""
    import pyarrow as pa

    def as_json() -> pa.Array:
        return pa.array([None if v is None else json.dumps(v, sort_keys=True) for v in values], pa.string())

    try:
        arr = pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError):
        return as_json()
    t = arr.type
    if pa.types.is_null(t):
        return arr.cast(pa.float64())
    if pa.types.is_integer(t) and any(isinstance(v, bool) for v in values):
        return as_json()
    if pa.types.is_list(t) and not (
        pa.types.is_floating(t.value_type) or pa.types.is_integer(t.value_type) or pa.types.is_null(t.value_type)
    ):
        return as_json()
    if pa.types.is_struct(t) or pa.types.is_map(t):
        return as_json()
    if pa.types.is_list(t) and pa.types.is_integer(t.value_type):
        return arr.cast(pa.list_(pa.float64()))
    return arr


def build_table(sweep: Sweep, runs: Sequence[Run], rows: dict[str, dict[str, Any]]) -> tuple[pa.Table, list[str]]:
    """results.parquet from the finished part rows of ``runs`` (expansion order); also the metric keys that no
    completed run had (a misspelt key, most likely)."""
    import pyarrow as pa

    spec = sweep.spec
    keys = [a.key for a in spec.axes]
    done = [i for i, r in enumerate(runs) if r.run_id in rows]
    take = pa.array(done, pa.int64())
    cols: dict[str, pa.Array] = {
        "run_id": pa.array([runs[i].run_id for i in done], pa.string()),
        "run_index": pa.array([runs[i].index for i in done], pa.int64()),
    }
    for key in keys:  # typed from every run of the spec: the same schema, finished or not
        cols[key] = _column([r.params[key] for r in runs]).take(take)
    cols["repetition"] = pa.array([runs[i].repetition for i in done], pa.int64())
    cols["seed"] = pa.array([runs[i].seed for i in done], pa.int64())
    metrics = [json.loads(rows[runs[i].run_id]["metrics_json"] or "null") for i in done]
    errors = [rows[runs[i].run_id]["error"] for i in done]
    missing = []
    for key in spec.metrics:
        vals = [metric_value(m, key) if m is not None else _MISSING for m in metrics]
        if not any(v is not _MISSING for v, e in zip(vals, errors, strict=True) if e is None) and any(
            e is None for e in errors
        ):
            missing.append(key)
        cols[key] = _column([None if v is _MISSING else v for v in vals])
    cols["passed"] = pa.array(
        [
            None if m is None else (e is None and checks_ok(m.get("checks", [])))  # not evaluated is not failed
            for m, e in zip(metrics, errors, strict=True)
        ],
        pa.bool_(),
    )
    cols["error"] = pa.array(errors, pa.string())
    cols["wall_s"] = pa.array([rows[runs[i].run_id]["wall_s"] for i in done], pa.float64())
    cols["batched"] = pa.array([rows[runs[i].run_id]["batched"] for i in done], pa.bool_())
    return pa.table(cols), missing


def write_table(table: pa.Table, path: Path) -> None:
    """Write ``table`` to ``path`` (results.parquet, zstd) through a fresh temporary file and a rename."""
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:  # a fresh temporary file (O_EXCL: never a planted symlink) and a rename
        pq.write_table(table, str(tmp), compression="zstd")
