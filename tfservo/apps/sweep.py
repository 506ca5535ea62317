"""Parameter sweeps: ``tfservo sweep SWEEP.yaml --out DIR`` runs a scenario over a grid and random draws of any of
its keys, and tabulates chosen metrics of every run in one Parquet table.

A sweep file (paths relative to it)::

    name: noise                       # [a-z0-9_]+
    scenario: ../fig4_pan_fixed_target.yaml   # the base scenario
    set: {duration: 60}               # fixed overrides of the base, dotted keys as --set
    axes:                             # every axis is one dimension of a Cartesian product
      - {key: camera.noise_px, values: [0, 0.1, 0.3]}                           # a grid
      - {key: robot.initial_error, random: {uniform: {low: [-1.2, -0.8, -0.4], high: [-0.8, 0.8, 0.4]}}, n: 20}
    repetitions: 3                    # each point runs with scenario seeds seed, seed + 1, ...
    seed: 0                           # also seeds the random draws (one stream per axis key)
    metrics: [max_norm_g_after.value, final_norm_zhat, theory.eps_bar, segments[1].max_norm_g]
    plot: {curves: {max_norm_g_after.value: [eps_f, eps_bar]}}   # theory curves over a controller.epsilon axis
    # also: bounds: {metric: [a-priori metrics]}, holds: {key, below, label}, region_mark: a boolean metric
    ci: {axes: [{key: camera.noise_px, values: [0, 0.3]}], repetitions: 1}  # merged in by --ci

Axis values are typed against the scenario field as ``--set`` values are (``estimator.kind: [true]`` is the string
'true'); random draws are ``uniform``/``loguniform`` (``low``, ``high``), ``normal`` (``mean``, ``std``), scalars
or vectors (broadcast), or ``choice`` (``values``), ``n`` of them, drawn once and crossed with the other axes.

Outputs in DIR: ``results.parquet`` (one row per run: ``run_id``, ``run_index``, one column per axis key (vectors
as list columns), ``repetition``, ``seed``, one column per metric, ``passed`` (no error, every ``expect:`` check
passed), ``error`` (null when the run completed), ``wall_s`` [s], ``batched``), ``summary.png``, ``report.html``
(:mod:`tfservo.apps.sweep_report`), ``sweep.json`` (the resolved spec) and ``parts/`` (each finished task's rows,
written atomically). A run's id is a hash of its resolved scenario (parameters, seed and the base; tfservo's
defaults included), so a sweep restarted with the same spec and DIR skips the finished runs, and a changed base
reruns them. Every run's parameters and seed come from the spec, and the tasks (the batches) too, never from the
scheduling: the table does not depend on the number of workers or the executor.

Kinematic runs that differ only in ``robot.initial_error`` and ``seed`` run together through
:func:`tfservo.runner.batch.run_batch` (``execution.batch_size`` per task); every other run is a single
``tfservo.build(...).run()`` inside its worker (a MuJoCo renderer is made there, never pickled).
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import types
import typing
import zlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from tfservo.runner import scenario as scenario_mod
from tfservo.runner import yamlio
from tfservo.runner.metrics import checks_ok
from tfservo.runner.outputs import StopSignals, atomic_path, write_text_atomic
from tfservo.runner.scenario import Scenario, ScenarioError
from tfservo.runner.simulation import json_default

if TYPE_CHECKING:
    import pyarrow as pa

#: Columns every results table has besides the axis keys and the metrics.
RESERVED = ("run_id", "run_index", "repetition", "seed", "passed", "error", "wall_s", "batched")
#: The theory curves a summary panel can show over a ``controller.epsilon`` (or ``controller.eta``) axis:
#: ``eps_f`` = max ||f|| of :class:`tfservo.TransverseFunction`, ``eps_bar`` = eps_f + ||c_r||max / k (m and rad).
CURVES = ("eps_f", "eps_bar")
#: A batch's trajectory array is (steps + 1) x 28 columns x N floats: N is capped so it stays under this [bytes].
BATCH_BYTES = 64e6
#: Install hint for the optional Ray executor.
RAY_HINT = "pip install tfservo[ray]"

_METRIC_KEY = re.compile(r"^[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*$")
_PART_COLUMNS = ("run_id", "run_index", "seed", "repetition", "params_json", "metrics_json", "error", "wall_s")


class SweepError(ValueError):
    """Bad sweep input (file, schema, values, output folder); the message is one line naming the field."""


class ExecutorUnavailable(SweepError):
    """The executor asked for cannot run here (Ray not installed, no cluster at the address)."""


class _Strict(BaseModel):
    """No NaN/inf, and no coercion of booleans or text into numbers (``n: true``, ``low: "0.1"`` are errors)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _not_coerced(cls, v: Any, info: ValidationInfo) -> Any:
        ann = cls.model_fields[info.field_name].annotation if info.field_name else None
        _check_not_coerced(v, ann)
        return v


def _leaf_types(ann: Any) -> set[Any]:
    """The plain types an annotation admits (through Union, Optional, Annotated, Literal); Any admits anything."""
    origin = typing.get_origin(ann)
    if ann is Any or ann is None:
        return {Any}
    if origin is Annotated:
        return _leaf_types(typing.get_args(ann)[0])
    if origin is Literal:
        return {type(a) for a in typing.get_args(ann)}
    if origin in (typing.Union, types.UnionType):
        return set().union(*(_leaf_types(a) for a in typing.get_args(ann)))
    return {origin or ann}


def _check_not_coerced(v: Any, ann: Any) -> None:
    """ValueError when ``v`` is a boolean or text where ``ann`` wants a number (pydantic's lax mode would coerce)."""
    leaves = _leaf_types(ann)
    if Any in leaves:
        return
    if isinstance(v, bool) and bool not in leaves and leaves & {int, float}:
        raise ValueError(f"must be a number, not {str(v).lower()}")
    if isinstance(v, str) and str not in leaves and leaves & {int, float}:
        raise ValueError(f"must be a number, not the text {v[:40]!r}")
    if isinstance(v, list) and list in leaves:
        items = [typing.get_args(a)[0] for a in _union_args(ann) if typing.get_origin(a) is list]
        for x in v:
            for item in items:
                _check_not_coerced(x, item)


def _union_args(ann: Any) -> list[Any]:
    if typing.get_origin(ann) is Annotated:
        return _union_args(typing.get_args(ann)[0])
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        return [x for a in typing.get_args(ann) for x in _union_args(a)]
    return [ann]


#: A scalar or a vector (one value per component of the field)
Num = float | list[float]


def _arr(v: Num) -> np.ndarray:
    return np.asarray(v, dtype=float)


class Uniform(_Strict):
    """``uniform: {low, high}``: each component uniform on [low, high) (scalars or vectors, broadcast)."""

    low: Num  #: lower end (the field's units)
    high: Num  #: upper end (the field's units)

    @model_validator(mode="after")
    def _order(self) -> Uniform:
        try:
            ok = np.all(np.broadcast_arrays(_arr(self.low), _arr(self.high))[1] >= _arr(self.low))
        except ValueError:
            raise ValueError("low and high must have the same length (or one be a scalar)") from None
        if not ok:
            raise ValueError("high must be >= low")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws, shape (n, ...)."""
        lo, hi = np.broadcast_arrays(_arr(self.low), _arr(self.high))
        return rng.uniform(lo, hi, (n, *lo.shape))


class LogUniform(Uniform):
    """``loguniform: {low, high}``: log of each component uniform on [log low, log high); low > 0."""

    @model_validator(mode="after")
    def _positive(self) -> LogUniform:
        if np.any(_arr(self.low) <= 0):
            raise ValueError("low must be > 0")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws, shape (n, ...)."""
        lo, hi = np.broadcast_arrays(np.log(_arr(self.low)), np.log(_arr(self.high)))
        return np.exp(rng.uniform(lo, hi, (n, *lo.shape)))


class Normal(_Strict):
    """``normal: {mean, std}``: each component Gaussian (scalars or vectors, broadcast)."""

    mean: Num  #: mean (the field's units)
    std: Num  #: standard deviation, >= 0 (the field's units)

    @model_validator(mode="after")
    def _std(self) -> Normal:
        try:
            np.broadcast_shapes(_arr(self.mean).shape, _arr(self.std).shape)
        except ValueError:
            raise ValueError("mean and std must have the same length (or one be a scalar)") from None
        if np.any(_arr(self.std) < 0):
            raise ValueError("std must be >= 0")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws, shape (n, ...)."""
        m, s = np.broadcast_arrays(_arr(self.mean), _arr(self.std))
        return rng.normal(m, s, (n, *m.shape))


class Choice(_Strict):
    """``choice: {values}``: one of the values, uniformly."""

    values: Annotated[list[Any], Field(min_length=1)]  #: the values to draw from (typed as the field)

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` draws."""
        return [copy.deepcopy(self.values[int(i)]) for i in rng.integers(0, len(self.values), n)]


class Distribution(_Strict):
    """``random:`` of an axis: exactly one of ``uniform``, ``loguniform``, ``normal``, ``choice``."""

    uniform: Uniform | None = None  #: uniform on [low, high)
    loguniform: LogUniform | None = None  #: log-uniform on [low, high)
    normal: Normal | None = None  #: Gaussian
    choice: Choice | None = None  #: one of a list

    @model_validator(mode="after")
    def _one(self) -> Distribution:
        given = [k for k in type(self).model_fields if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"exactly one of uniform, loguniform, normal, choice (got {', '.join(given) or 'none'})")
        return self

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` draws as plain Python values (floats, lists of floats, or the choice's values)."""
        d = self.uniform or self.loguniform or self.normal or self.choice
        assert d is not None
        out = d.sample(rng, n)
        return out.tolist() if isinstance(out, np.ndarray) else out


class GridAxis(_Strict):
    """``{key, values}``: the runs take each value in turn."""

    key: str  #: a dotted scenario key, as ``--set`` (e.g. ``camera.noise_px``)
    values: Annotated[list[Any], Field(min_length=1)]  #: the values, typed against the field

    def points(self, seed: int) -> list[Any]:
        """The axis's values."""
        return copy.deepcopy(self.values)


class RandomAxis(_Strict):
    """``{key, random, n}``: ``n`` seeded draws of a distribution (one stream per key, from the sweep's seed)."""

    key: str  #: a dotted scenario key, as ``--set``
    random: Distribution  #: the distribution
    n: Annotated[int, Field(ge=1)]  #: the number of draws

    def points(self, seed: int) -> list[Any]:
        """The ``n`` draws: the same for the same sweep seed and key, whatever the other axes."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(self.key.encode())]))
        return self.random.sample(rng, self.n)


def _axis_tag(v: Any) -> str:
    return "random" if (isinstance(v, dict) and "random" in v) or isinstance(v, RandomAxis) else "grid"


#: An axis of the sweep: a grid (``values:``) or random draws (``random:`` and ``n:``)
Axis = Annotated[Annotated[GridAxis, Tag("grid")] | Annotated[RandomAxis, Tag("random")], Discriminator(_axis_tag)]


class Holds(_Strict):
    """``plot.holds``: the x range of a grid axis where a theory's condition holds, shaded on every panel over that
    axis: where the median of metric ``key`` over the runs at each x value is below ``below`` (e.g. eq. (18)'s
    ||I - d psi/dg (0)|| < 1)."""

    key: str  #: a tabulated metric (known before the run, e.g. ``theory.prior.eq18_norm``)
    below: float  #: the condition: median of ``key`` < ``below``
    label: str  #: the legend text, e.g. ``eq. (18) holds``


class PlotSpec(_Strict):
    """``plot:``: extras of ``summary.png``."""

    #: metric key -> theory curves (:data:`CURVES`) drawn on its panels over a ``controller.epsilon`` axis
    curves: dict[str, tuple[Literal["eps_f", "eps_bar"], ...]] = {}
    #: metric key -> other tabulated metrics (a-priori bounds, e.g. ``theory.prop41_prior``) drawn on its panels:
    #: their median per group and x, dashed, in the group's colour (missing where the theory gives none)
    bounds: dict[str, tuple[str, ...]] = {}
    holds: Holds | None = None  #: shade where a theory's condition holds over a grid axis
    #: a boolean metric (e.g. ``theory.prior.cond19_holds``: condition (19) from the run's g(0)) ringed on the
    #: convergence-region panels, and its fraction against ||g(0)|| beside the fraction that passed
    region_mark: str | None = None
    region_mark_label: str = "condition holds"  #: the legend text of ``region_mark``
    #: a theory radius on the convergence-region panels (a circle) and beside ``region_mark`` (a line): ``cond19``
    #: = the largest ||g(0)|| for which condition (19) holds (:func:`cond19_radius`, one build per group)
    region_radius: Literal["cond19"] | None = None
    logy: tuple[str, ...] = ()  #: metric keys plotted on a log scale
    logx: tuple[str, ...] = ()  #: axis keys plotted on a log scale (positive values)
    x: tuple[str, ...] | None = None  #: the axis keys along x (default: every numeric axis)
    y: tuple[str, ...] | None = None  #: the metric keys plotted, ``passed`` included (default: all, then ``passed``)


class ExecutionSpec(_Strict):
    """``execution:``: how runs are grouped into tasks (part of the spec, so results never depend on workers)."""

    #: batched kinematic runs per task at most (also capped so a batch's trajectory stays under BATCH_BYTES)
    batch_size: Annotated[int, Field(ge=1)] = 128
    #: single runs per task; default 1 for a non-kinematic backend (MuJoCo), 4 otherwise
    chunk_size: Annotated[int, Field(ge=1)] | None = None


class SweepSpec(_Strict):
    """A sweep file, validated (see the module docstring). Units are those of the scenario keys it names."""

    name: Annotated[str, Field(pattern=r"^[a-z0-9_]+$")]  #: the sweep's name: ``[a-z0-9_]+``
    description: str = ""  #: free text
    scenario: str  #: the base scenario file, relative to the sweep file
    set: dict[str, Any] = {}  #: fixed overrides of the base scenario: dotted key -> value (as ``--set``)
    axes: tuple[Axis, ...] = ()  #: the axes; the runs are their Cartesian product (times ``repetitions``)
    repetitions: Annotated[int, Field(ge=1)] = 1  #: runs per point, with scenario seeds seed, seed + 1, ...
    seed: Annotated[int, Field(ge=0)] = 0  #: the first scenario seed, and the seed of the random draws
    metrics: Annotated[tuple[str, ...], Field(min_length=1)]  #: metrics.json keys to tabulate, dotted (``a.b[1].c``)
    plot: PlotSpec = PlotSpec()  #: summary plot extras
    execution: ExecutionSpec = ExecutionSpec()  #: task grouping
    ci: dict[str, Any] | None = None  #: overrides merged into this spec by ``--ci`` (same keys as the top level)

    @field_validator("axes", mode="before")
    @classmethod
    def _axis_kind(cls, v: Any) -> Any:
        for i, a in enumerate(v if isinstance(v, list | tuple) else ()):
            if isinstance(a, dict) and ("values" in a) == ("random" in a):
                raise ValueError(f"[{i}]: an axis has either values: (a grid) or random: and n: (random draws)")
        return v

    @field_validator("set")
    @classmethod
    def _set_keys(cls, v: dict[str, Any]) -> dict[str, Any]:
        for key in v:
            _check_key(key, f"{key}")
        return v

    @field_validator("metrics")
    @classmethod
    def _metric_keys(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for i, key in enumerate(v):
            if not _METRIC_KEY.match(key):
                raise ValueError(f"[{i}]: {key!r} is not a metrics key (dotted names, [i] into lists)")
            if key in RESERVED:
                raise ValueError(f"[{i}]: {key!r} is a column of every table already")
        if len(set(v)) != len(v):
            raise ValueError("a metric is listed twice")
        return v

    @model_validator(mode="after")
    def _consistency(self) -> SweepSpec:
        keys = [a.key for a in self.axes]
        for i, key in enumerate(keys):
            _check_key(key, f"axes[{i}].key: {key}")
            if key in ("seed", "ci", "name"):
                raise ValueError(f"axes[{i}].key: {key} is not an axis (seeds come from seed and repetitions)")
            if keys.index(key) != i:
                raise ValueError(f"axes[{i}].key: {key} is on another axis already")
            if key in self.metrics:
                raise ValueError(f"axes[{i}].key: {key} is also a metric (one column each)")
        plot = self.plot
        named = [*plot.curves, *plot.logy, *(plot.y or ()), *plot.bounds, *(b for v in plot.bounds.values() for b in v)]
        named += [plot.holds.key] if plot.holds else []
        named += [plot.region_mark] if plot.region_mark else []
        for key in named:
            if key not in self.metrics and key != "passed":
                raise ValueError(f"plot: {key!r} is not one of the metrics")
        for key in (*(self.plot.x or ()), *self.plot.logx):
            if key not in keys:
                raise ValueError(f"plot.x: {key!r} is not an axis key")
        return self

    @model_validator(mode="after")
    def _run_count(self) -> SweepSpec:
        n = self.repetitions
        for a in self.axes:
            n *= len(a.values) if isinstance(a, GridAxis) else a.n
        if n > MAX_RUNS:
            raise ValueError(f"axes: {n:.3g} runs (the product of the axes times repetitions), over {MAX_RUNS}")
        return self


#: runs in one sweep at most (its table and plan are held in memory)
MAX_RUNS = 1_000_000


def _check_key(key: str, where: str) -> None:
    """A dotted scenario key: a typed field, or a name inside a ``params:`` mapping."""
    parts = key.split(".")
    if not all(parts):
        raise ValueError(f"{where}: bad key")
    if scenario_mod.field_annotation(key) is not None:
        return
    for i in range(1, len(parts)):
        if parts[i - 1] == "params" and scenario_mod.field_annotation(".".join(parts[:i])) is not None:
            return
    raise ValueError(f"{where}: not a scenario key")


def _one_line(e: ValidationError, source: str) -> str:
    err = e.errors()[0]
    loc = ""
    prev: Any = None
    for p in err["loc"]:
        tag = p in ("grid", "random") and isinstance(prev, int)  # the axis kind pydantic adds after its index
        prev = p
        if isinstance(p, int):
            loc += f"[{p}]"
        elif tag or p in ("float", "list[float]", "str", "int", "tuple[str, ...]"):
            continue
        else:
            loc += ("." if loc else "") + str(p)
    msg = err["msg"].replace("\n", " ").removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    more = f" (and {len(e.errors()) - 1} more)" if len(e.errors()) > 1 else ""
    return f"{source}: {loc}: {msg}{more}" if loc else f"{source}: {msg}{more}"  # a model check names its field


# ------------------------------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class Sweep:
    """A loaded sweep: the validated spec and the base scenario mapping (``set:`` applied, not yet validated per
    point); ``base_dir`` resolves the files the base names (a csv motion)."""

    spec: SweepSpec  #: the validated spec (its ``ci:`` merged when loaded with ``ci=True``)
    base: dict[str, Any]  #: the base scenario's YAML mapping with ``set:`` applied
    base_dir: Path  #: the folder of the base scenario file
    source: str = "sweep"  #: where the spec came from (its path), for messages
    ci: bool = False  #: whether the ``ci:`` block was merged


def sweep_from_dict(
    data: dict[str, Any], *, base_dir: Path | str = ".", ci: bool = False, source: str = "sweep"
) -> Sweep:
    """Validate a sweep mapping (``base_dir``: the folder its ``scenario:`` is relative to); merge its ``ci:`` block
    if ``ci``. Raises :class:`SweepError` (one line naming the field)."""
    if not isinstance(data, dict):
        raise SweepError(f"{source}: a sweep is a YAML mapping")
    data = copy.deepcopy(data)
    if ci and isinstance(data.get("ci"), dict):
        data = scenario_mod.deep_merge({k: v for k, v in data.items() if k != "ci"}, data["ci"]) | {"ci": data["ci"]}
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as e:
        raise SweepError(_one_line(e, source)) from None
    path = Path(base_dir) / spec.scenario
    try:
        base = scenario_mod.load_raw(path)
    except ScenarioError as e:
        raise SweepError(f"{source}: scenario: {e}") from None
    for key, value in spec.set.items():
        try:
            scenario_mod.set_path(base, key, scenario_mod.typed_value(key, value))
        except ScenarioError as e:
            raise SweepError(f"{source}: set.{key}: {e}") from None
    base.pop("ci", None)  # the base's own CI form is not the sweep's
    try:
        scenario_mod.from_dict(base, source=str(path), base_dir=path.parent)
    except ScenarioError as e:
        raise SweepError(f"{source}: scenario (with set:): {e}") from None
    return Sweep(spec, base, path.parent.resolve(), source, ci)


def load_sweep(path: Path | str, *, ci: bool = False) -> Sweep:
    """Read and validate a sweep file (``ci``: merge its ``ci:`` block); :class:`SweepError` on bad input."""
    path = Path(path)
    try:
        data = yamlio.load_file(path)  # size, depth, alias and duplicate-key limits (tfservo.runner.yamlio)
    except yamlio.YamlInputError as e:
        raise SweepError(str(e)) from None
    return sweep_from_dict(data, base_dir=path.parent, ci=ci, source=str(path))


# ----------------------------------------------------------------------------------------------- expansion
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


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def _identity(scn: Scenario) -> dict[str, Any]:
    """What makes a run: the resolved scenario, less the text that does not change it."""
    return scn.model_dump(mode="json", exclude={"ci", "description"})


def run_id(scn: Scenario) -> str:
    """The stable id of a run: a hash of its resolved scenario (parameters, seed, base, tfservo's defaults)."""
    return _digest(_identity(scn))


def point_scenario(sweep: Sweep, params: dict[str, Any], seed: int | None = None) -> Scenario:
    """The scenario of one point: the base with ``params`` set (and ``seed``); :class:`ScenarioError` if invalid."""
    return _scenario(sweep.base, sweep.base_dir, params, seed)


def _scenario(base: dict[str, Any], base_dir: Path, params: dict[str, Any], seed: int | None) -> Scenario:
    data = copy.deepcopy(base)
    for key, value in params.items():
        scenario_mod.set_path(data, key, copy.deepcopy(value))
    if seed is not None:
        data["seed"] = seed
    return scenario_mod.from_dict(data, source="scenario", base_dir=base_dir)


def _batch_group(scn: Scenario) -> str | None:
    from tfservo.runner.batch import BatchUnsupported, check_supported

    try:
        check_supported(scn)
    except BatchUnsupported:
        return None
    ident = _identity(scn)
    ident.pop("seed")
    ident["robot"].pop("initial_error")
    return _digest(ident)


def _short(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={json.dumps(v)}" for k, v in params.items())


MAX_RUNS = 1_000_000  #: a sweep expanding to more runs is refused (an axis mistake, most likely)


def expand(sweep: Sweep) -> list[Run]:
    """Every run of the sweep, in expansion order, duplicates (same resolved scenario and seed) dropped.
    Each point's scenario is validated here: :class:`SweepError` names the point and the field."""
    spec = sweep.spec
    keys = [a.key for a in spec.axes]
    axis_values: list[list[Any]] = []
    for a in spec.axes:
        axis_values.append([scenario_mod.typed_value(a.key, v) for v in a.points(spec.seed)])
    total = math.prod(len(v) for v in axis_values) * spec.repetitions
    if total > MAX_RUNS:
        raise SweepError(f"{sweep.source}: axes: {total} runs (more than {MAX_RUNS})")
    runs: list[Run] = []
    seen: set[str] = set()
    index = 0
    for point in itertools.product(*axis_values):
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
                runs.append(Run(index, rid, params, spec.seed + r, r, _batch_group(one), one.backend, n_steps))
            index += 1
    return runs


@dataclass(frozen=True)
class Task:
    """Runs executed together by one worker: one batch (``batched``) or single runs in turn."""

    task_id: str  #: hash of the run ids and the path (names the part file)
    runs: tuple[Run, ...]  #: the runs, in expansion order
    batched: bool  #: through :func:`tfservo.runner.batch.run_batch`


def plan(sweep: Sweep, runs: Sequence[Run], *, batched: bool = True) -> list[Task]:
    """Group ``runs`` into tasks: batch groups cut into ``execution.batch_size`` pieces (capped by BATCH_BYTES),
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
        cap = max(1, int(BATCH_BYTES // ((members[0].n_steps + 1) * 28 * 8)))
        size = min(ex.batch_size, cap)
        for i in range(0, len(members), size):
            tasks.append(_task(members[i : i + size], True))
    by_backend: dict[str, list[Run]] = {}
    for r in singles:
        by_backend.setdefault(r.backend, []).append(r)
    for backend, members in by_backend.items():
        size = ex.chunk_size or (4 if backend == "kinematic" else 1)
        for i in range(0, len(members), size):
            tasks.append(_task(members[i : i + size], False))
    tasks.sort(key=lambda t: t.runs[0].index)
    return tasks


def _task(runs: Sequence[Run], batched: bool) -> Task:
    tid = _digest([("batch" if batched else "single"), [r.run_id for r in runs]])
    return Task(tid, tuple(runs), batched)


# ------------------------------------------------------------------------------------------------- workers
def _row(
    run: dict[str, Any], metrics: dict[str, Any] | None, error: str | None, wall_s: float, batched: bool
) -> dict[str, Any]:
    return {
        "run_id": run["run_id"],
        "run_index": run["index"],
        "seed": run["seed"],
        "repetition": run["repetition"],
        "params_json": json.dumps(run["params"], sort_keys=True),
        "metrics_json": None if metrics is None else json.dumps(metrics, default=json_default),
        "error": error,
        "wall_s": float(wall_s),
        "batched": batched,
    }


def _payload(sweep: Sweep, task: Task) -> dict[str, Any]:
    """What a worker gets: plain data (the base mapping and each run's parameters); the runs are built there."""
    return {
        "task_id": task.task_id,
        "base": sweep.base,
        "base_dir": str(sweep.base_dir),
        "batched": task.batched,
        "runs": [
            {"run_id": r.run_id, "index": r.index, "params": r.params, "seed": r.seed, "repetition": r.repetition}
            for r in task.runs
        ],
    }


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _single(scn: Scenario) -> tuple[dict[str, Any] | None, str | None, float]:
    from tfservo.runner.build import BuildError, build

    t0 = time.perf_counter()
    try:
        sim = build(scn, log=lambda s: None)
    except BuildError as e:
        return None, f"build: {e}", time.perf_counter() - t0
    res = sim.run()
    if res.interrupted:  # Ctrl-C in this process: the run is not finished, the task is not either
        raise KeyboardInterrupt
    return res.metrics, res.error, float(res.metrics.get("wall_s", time.perf_counter() - t0))


def run_task(payload: dict[str, Any]) -> list[dict[str, Any]]:
    """Execute one task (a worker's entry point, for a process pool or a Ray task): build every run's scenario
    from the payload, run it (batched or single), return one row per run (its metrics as JSON)."""
    from tfservo.runner.batch import run_batch

    runs = payload["runs"]
    scns = []
    for r in runs:
        scn = _scenario(payload["base"], Path(payload["base_dir"]), r["params"], r["seed"])
        if run_id(scn) != r["run_id"]:
            raise RuntimeError(f"run {r['run_id']}: the worker resolves another scenario (tfservo versions differ?)")
        scns.append(scn)
    rows: list[dict[str, Any]] = []
    if payload["batched"]:
        try:
            res = run_batch(
                scns[0], [s.robot.initial_error for s in scns], seeds=[s.seed for s in scns], log=lambda s: None
            )
        except Exception:  # e.g. a BuildError shared by all: the single runs say it run by run
            pass
        else:
            wall = res.wall_s / len(runs)
            return [_row(r, res.metrics[k], res.errors[k], wall, True) for k, r in enumerate(runs)]
    for r, scn in zip(runs, scns, strict=True):
        t0 = time.perf_counter()
        try:
            metrics, error, wall = _single(scn)
        except Exception as e:  # a crash in a part is this run's result, not the sweep's end
            metrics, error, wall = None, _first_line(e), time.perf_counter() - t0
        rows.append(_row(r, metrics, error, wall, False))
    return rows


def _init_worker() -> None:
    """Pool workers leave Ctrl-C to the driver (which cancels the pool); a run must not end as 'interrupted'."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ----------------------------------------------------------------------------------------------- executors
#: Where the runs execute: ``local`` (a process pool) or ``ray`` (Ray tasks)
Executor = Literal["local", "ray"]


def _local(payloads: list[dict[str, Any]], workers: int, done: Callable[[list[dict[str, Any]]], None]) -> None:
    """Run the payloads in this process (``workers`` = 1) or on a spawned process pool; ``done`` gets each task's
    rows as it finishes."""
    if workers <= 1 or len(payloads) <= 1:
        for p in payloads:
            done(run_task(p))
        return
    import multiprocessing

    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(payloads)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
    )
    pending: set[Future[list[dict[str, Any]]]] = {pool.submit(run_task, p) for p in payloads}
    try:
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                done(f.result())
    except BaseException:
        for f in pending:
            f.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):  # running tasks: stop them now, not at the end
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _ray(
    payloads: list[dict[str, Any]], workers: int, address: str | None, done: Callable[[list[dict[str, Any]]], None]
) -> None:
    """Run the payloads as Ray tasks on the cluster at ``address``, or on a local Ray of ``workers`` CPUs started
    (and shut down) here; ``done`` gets each task's rows as it finishes."""
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailable(f"--executor ray needs Ray, which is not installed: {RAY_HINT}") from None
    import logging

    started = False
    if not ray.is_initialized():
        try:
            if address:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ExecutorUnavailable(f"--executor ray: cannot start or reach Ray ({_first_line(e)})") from None
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
    refs = [remote.remote(p) for p in payloads]
    try:
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            for ref in ready:
                done(ray.get(ref))
    except BaseException:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- the driver
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the table (``pyarrow.Table``, rows in expansion order), the counts and paths."""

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


def _lock(out: Path) -> contextlib.AbstractContextManager[Any]:
    """An exclusive lock on out/.lock (two sweeps writing the same folder would race on its parts)."""

    @contextlib.contextmanager
    def held() -> Iterator[None]:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            yield
            return
        with open(out / ".lock", "w") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                raise SweepError(f"{out}: another sweep is writing to this folder") from None
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    return held()


def _read_parts(parts: Path, log: Callable[[str], None]) -> dict[str, dict[str, Any]]:
    """run_id -> part row of every finished run in ``parts`` (first file in name order wins)."""
    import pyarrow.parquet as pq

    rows: dict[str, dict[str, Any]] = {}
    for p in sorted(parts.glob("*.parquet")):
        try:
            table = pq.read_table(p)
        except Exception as e:  # a part is renamed into place whole; anything else is not ours
            log(f"warning: {p.name} unreadable ({_first_line(e)}), ignored")
            continue
        for row in table.to_pylist():
            rows.setdefault(row["run_id"], row)
    return rows


def _write_part(parts: Path, task_id: str, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema(
        [
            ("run_id", pa.string()),
            ("run_index", pa.int64()),
            ("seed", pa.int64()),
            ("repetition", pa.int64()),
            ("params_json", pa.string()),
            ("metrics_json", pa.string()),
            ("error", pa.string()),
            ("wall_s", pa.float64()),
            ("batched", pa.bool_()),
        ]
    )
    tmp = parts / f".{task_id}.parquet.tmp"  # not *.parquet: the part reader never takes it for a finished part
    tmp.unlink(missing_ok=True)  # a leftover (or planted) file or link is removed, not written through
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), tmp, compression="zstd")
    os.replace(tmp, parts / f"{task_id}.parquet")


_MISSING = object()


def metric_value(metrics: Any, key: str) -> Any:
    """``metrics[a][b][i][c]`` for key ``a.b[i].c``; None where a part is missing."""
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


def _write_table(table: pa.Table, path: Path) -> None:
    import pyarrow.parquet as pq

    with atomic_path(path) as tmp:  # a fresh temporary file (O_EXCL: never a planted symlink) and a rename
        pq.write_table(table, str(tmp), compression="zstd")


def run_sweep(
    spec: Sweep | Path | str,
    out_dir: Path | str,
    *,
    executor: Executor = "local",
    workers: int | None = None,
    address: str | None = None,
    ci: bool = False,
    batched: bool = True,
    max_runs: int | None = None,
    progress: bool | None = None,
    plots: bool = True,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Run a sweep (a :class:`Sweep` or a sweep file, ``ci``: in its CI form) into ``out_dir``, resuming there.

    ``executor``: ``local`` (a process pool of ``workers``, default ``os.cpu_count()``; 1 runs in this process) or
    ``ray`` (the cluster at ``address``, else a local Ray of ``workers`` CPUs for the sweep). ``batched=False``
    runs every run singly (the same table to 1e-12, except where the loop amplifies rounding: at eps = 0.05 and
    30 Hz the two paths part after ~30 s). ``max_runs``: stop after the tasks that hold that many runs
    (then resume). ``progress``: a tqdm bar (default: when stderr is a terminal). ``plots``: write summary.png and
    report.html. Ctrl-C stops the sweep with the finished runs in results.parquet (``interrupted``).
    Raises :class:`SweepError` (bad spec, folder in use) and :class:`ExecutorUnavailable`.
    """
    t0 = time.perf_counter()
    sweep = spec if isinstance(spec, Sweep) else load_sweep(spec, ci=ci)
    if executor not in ("local", "ray"):
        raise SweepError(f"executor: {executor!r} is not local or ray")
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise SweepError(f"workers: must be >= 1 (got {workers})")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ExecutorUnavailable(f"--executor ray needs Ray, which is not installed: {RAY_HINT}") from None
    n_points = math.prod(len(a.values) if isinstance(a, GridAxis) else a.n for a in sweep.spec.axes)
    runs = expand(sweep)
    duplicates = n_points * sweep.spec.repetitions - len(runs)
    out = Path(out_dir)
    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    with _lock(out):
        for tmp in parts.glob(".*.tmp"):  # a part being written when a sweep was killed
            tmp.unlink(missing_ok=True)
        rows = _read_parts(parts, log)
        ids = {r.run_id for r in runs}
        skipped = sum(rid in ids for rid in rows)
        # the tasks of the whole spec, less their finished runs: a resumed sweep runs the same batches
        tasks = []
        for t in plan(sweep, runs, batched=batched):
            left = [r for r in t.runs if r.run_id not in rows]
            if left:
                tasks.append(t if len(left) == len(t.runs) else _task(left, t.batched))
        if max_runs is not None:
            keep, n = [], 0
            for t in tasks:
                if n >= max_runs:
                    break
                keep.append(t)
                n += len(t.runs)
            tasks = keep
        manifest = {
            "spec": sweep.spec.model_dump(mode="json"),
            "source": sweep.source,
            "ci": sweep.ci,
            "runs": len(runs),
            "tfservo": _version(),
        }
        write_text_atomic(out / "sweep.json", json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        n_todo = sum(len(t.runs) for t in tasks)
        log(
            f"tfservo: sweep {sweep.spec.name}: {len(runs)} runs"
            + (f" ({skipped} finished before)" if skipped else "")
            + f", {n_todo} to run in {len(tasks)} tasks on {executor} ({workers} worker{'s' * (workers > 1)})"
        )
        from tqdm import tqdm

        bar = tqdm(
            total=n_todo,
            unit="run",
            disable=not (sys.stderr.isatty() if progress is None else progress),
            dynamic_ncols=True,
            smoothing=0.05,
            file=sys.stderr,
        )
        ran = 0

        def done(task_rows: list[dict[str, Any]]) -> None:
            nonlocal ran
            tid = _digest(["rows", [r["run_id"] for r in task_rows]])
            _write_part(parts, tid, task_rows)
            for r in task_rows:
                rows.setdefault(r["run_id"], r)
            ran += len(task_rows)
            bar.update(len(task_rows))

        payloads = [_payload(sweep, t) for t in tasks]
        interrupted = False
        try:
            # SIGINT, SIGTERM and SIGHUP (what `timeout` and CI cancellation send) stop the sweep as Ctrl-C does:
            # the running tasks are stopped, the finished runs tabulated; a rerun resumes (tfservo.runner.outputs)
            with StopSignals() as own, (StopSignals.current() or own).raising():
                if executor == "ray":
                    _ray(payloads, workers, address, done)
                else:
                    _local(payloads, workers, done)
        except KeyboardInterrupt:  # also tfservo.runner.outputs.Interrupted, a signal
            interrupted = True
        except BaseException:  # a worker died: the finished runs are still tabulated, then the error goes on
            _write_table(build_table(sweep, runs, rows)[0], out / "results.parquet")
            raise
        finally:
            bar.close()
        table, missing = build_table(sweep, runs, rows)
        _write_table(table, out / "results.parquet")
        result = SweepResult(
            sweep, out, table, len(runs), ran, skipped, duplicates, time.perf_counter() - t0, interrupted, missing
        )
        if plots and table.num_rows:
            from tfservo.apps.sweep_report import write_report

            write_report(result)
        result.wall_s = time.perf_counter() - t0
    return result


def _version() -> str:
    from tfservo import __version__

    return __version__


# ------------------------------------------------------------------------------------------- theory curves
def cond19_radius(sweep: Sweep, params: dict[str, Any]) -> float | None:
    """:func:`tfservo.runner.theory.cond19_radius` of one point of the sweep (``params``: axis key -> value, the
    ``robot.initial_error`` irrelevant): the largest ||g(0)|| for which condition (19) holds, from the a-priori
    analysis of the point's built scenario (the model-free estimator calibrated with the sweep's first seed)."""
    from tfservo.runner.build import build
    from tfservo.runner.theory import cond19_radius as radius

    sim = build(point_scenario(sweep, params, sweep.spec.seed), log=lambda s: None)
    return radius(sim.prior)


def theory_curve(sweep: Sweep, name: str, x_key: str, x: np.ndarray) -> np.ndarray | None:
    """A theory curve (:data:`CURVES`) over ``x``, the values of ``x_key`` (``controller.epsilon`` or
    ``controller.eta``), the other quantities from the base scenario (eta or epsilon, K, the motion's ||c_r||max
    over its duration): ``eps_f`` = max ||f|| of :class:`tfservo.TransverseFunction`, ``eps_bar`` = eps_f +
    ||c_r||max / k (m and rad). None for another axis."""
    if name not in CURVES or x_key not in ("controller.epsilon", "controller.eta"):
        return None
    from tfservo.laws.transverse import NotTransverseError, TransverseFunction
    from tfservo.parts.control import decay_rate, gain_matrix
    from tfservo.runner.build import BuildContext, geometry, intrinsics
    from tfservo.runner.registry import REGISTRY

    scn = scenario_mod.from_dict(sweep.base, base_dir=sweep.base_dir)
    eps_f = np.full(len(x), np.nan)
    for i, v in enumerate(np.asarray(x, dtype=float)):
        eps, eta = (v, scn.controller.eta) if x_key == "controller.epsilon" else (scn.controller.epsilon, v)
        with contextlib.suppress(NotTransverseError):
            eps_f[i] = TransverseFunction(float(eps), float(eta)).eps_f
    if name == "eps_f":
        return eps_f
    ctx = BuildContext(scn, np.random.default_rng(0), geometry(scn), intrinsics(scn), log=lambda s: None)
    spec = scn.target.motion
    motion = REGISTRY.create("motion", spec.kind, ctx, **getattr(spec, "params", {}))
    return eps_f + motion.cr_max(scn.duration) / decay_rate(gain_matrix(scn.controller.K))
