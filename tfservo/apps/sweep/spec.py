"""The sweep file: its schema (:class:`SweepSpec` and the axis, distribution and plot models) and its loading
(:func:`load_sweep`, :func:`sweep_from_dict`), with the base scenario it names.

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

Bad input raises :class:`SweepError` with one line naming the file and the field.
"""

from __future__ import annotations

import copy
import math
import re
import types
import typing
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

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

from tfservo.core.inputs import InputFileError, confine
from tfservo.runner import scenario as scenario_mod
from tfservo.runner import yamlio
from tfservo.runner.scenario import ScenarioError

#: Columns every results table has besides the axis keys and the metrics.
RESERVED = ("run_id", "run_index", "repetition", "seed", "passed", "error", "wall_s", "batched")
#: A theory curve a summary panel can show over a ``controller.epsilon`` (or ``controller.eta``) axis:
#: ``eps_f`` = max ||f|| of :class:`tfservo.TransverseFunction`, ``eps_bar`` = eps_f + ||c_r||max / k (m and rad).
Curve = Literal["eps_f", "eps_bar"]
#: The theory curves (:data:`Curve`), in order.
CURVES: tuple[str, ...] = typing.get_args(Curve)
#: Runs in one sweep at most (axes x repetitions; its table and plan are held in memory): a sweep expanding to
#: more is refused (an axis mistake, most likely).
MAX_RUNS = 1_000_000
#: Runs a sweep may expand to unless its ``limits.max_runs`` says more: each run is validated and hashed before the
#: first one starts, ~0.6 ms a run at every start and resume (20000: ~12 s; 20 times the largest shipped sweep)
DEFAULT_MAX_RUNS = 20_000
#: Scenario seeds are below this (numpy's and the scenario schema's range)
SEED_LIMIT = 2**63

_METRIC_KEY = re.compile(r"^[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*$")


class SweepError(ValueError):
    """Bad sweep input (file, schema, values, output folder); the message is one line naming the field, control
    characters escaped (:func:`tfservo.core.text.one_line`)."""

    def __init__(self, *args: object) -> None:
        from tfservo.core.text import one_line

        super().__init__(*(one_line(a) if isinstance(a, str) else a for a in args))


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
    curves: dict[str, tuple[Curve, ...]] = {}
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

    #: batched kinematic runs per task at most (also capped so a batch's trajectory stays under
    #: :data:`~tfservo.apps.sweep.plan.BATCH_BYTES`)
    batch_size: Annotated[int, Field(ge=1)] = 128
    #: single runs per task; default 1 for a non-kinematic backend (MuJoCo), 4 otherwise
    chunk_size: Annotated[int, Field(ge=1)] | None = None


class SweepLimits(_Strict):
    """``limits:`` of a sweep: its size, checked from the axes' sizes before anything is expanded or run."""

    #: runs at most (the product of the axes' sizes times ``repetitions``), up to :data:`MAX_RUNS`
    max_runs: Annotated[int, Field(ge=1, le=MAX_RUNS)] = DEFAULT_MAX_RUNS


class SweepSpec(_Strict):
    """A sweep file, validated (see the module docstring). Units are those of the scenario keys it names."""

    name: Annotated[str, Field(pattern=r"^[a-z0-9_]+$")]  #: the sweep's name: ``[a-z0-9_]+``
    description: str = ""  #: free text
    scenario: str  #: the base scenario file, relative to the sweep file
    set: dict[str, Any] = {}  #: fixed overrides of the base scenario: dotted key -> value (as ``--set``)
    axes: tuple[Axis, ...] = ()  #: the axes; the runs are their Cartesian product (times ``repetitions``)
    repetitions: Annotated[int, Field(ge=1)] = 1  #: runs per point, with scenario seeds seed, seed + 1, ...
    seed: Annotated[int, Field(ge=0, lt=SEED_LIMIT)] = 0  #: the first scenario seed, and the seed of the random draws
    metrics: Annotated[tuple[str, ...], Field(min_length=1)]  #: metrics.json keys to tabulate, dotted (``a.b[1].c``)
    plot: PlotSpec = PlotSpec()  #: summary plot extras
    execution: ExecutionSpec = ExecutionSpec()  #: task grouping
    limits: SweepLimits = SweepLimits()  #: the sweep's size limit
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

    @property
    def n_points(self) -> int:
        """The points of the axes' Cartesian product (each runs ``repetitions`` times; duplicates not dropped)."""
        return math.prod(len(a.values) if isinstance(a, GridAxis) else a.n for a in self.axes)

    @model_validator(mode="after")
    def _run_count(self) -> SweepSpec:
        n = self.n_points * self.repetitions  # from the sizes: nothing is expanded yet
        if n > self.limits.max_runs:
            raise ValueError(
                f"axes: {n:.3g} runs (the product of the axes times repetitions), over limits.max_runs ="
                f" {self.limits.max_runs} (raise it, up to {MAX_RUNS}, for a larger sweep)"
            )
        last = self.seed + self.repetitions - 1
        if last >= SEED_LIMIT:
            raise ValueError(
                f"seed: the repetitions run with scenario seeds {self.seed} to {last}, past 2^63 - 1 (lower seed)"
            )
        return self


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


@dataclass(frozen=True)
class Sweep:
    """A loaded sweep: the validated spec and the base scenario mapping (``set:`` applied, not yet validated per
    point); ``base_dir`` resolves the files the base names (a csv motion)."""

    spec: SweepSpec  #: the validated spec (its ``ci:`` merged when loaded with ``ci=True``)
    base: dict[str, Any]  #: the base scenario's YAML mapping with ``set:`` applied
    base_dir: Path  #: the folder of the base scenario file
    source: str = "sweep"  #: where the spec came from (its path), for messages
    ci: bool = False  #: whether the ``ci:`` block was merged
    #: directories besides the base scenario's own whose files it may name (``--allow-path``)
    allow_paths: tuple[str, ...] = ()


def sweep_from_dict(
    data: dict[str, Any],
    *,
    base_dir: Path | str = ".",
    ci: bool = False,
    source: str = "sweep",
    allow_paths: Sequence[Path | str] = (),
) -> Sweep:
    """Validate a sweep mapping (``base_dir``: the folder its ``scenario:`` is relative to); merge its ``ci:`` block
    if ``ci``. Raises :class:`SweepError` (one line naming the field). The ``scenario:`` must lie in ``base_dir``
    or the folder above it (a ``sweeps/`` folder beside its scenarios), or in one of ``allow_paths``; the files the
    base scenario names (an axis's too) in the base scenario's folder or in one of ``allow_paths``."""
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
        confine(spec.scenario, base_dir, allow_paths, field="scenario", root=Path(base_dir).resolve().parent)
    except InputFileError as e:
        raise SweepError(f"{source}: {e}") from None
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
        scenario_mod.from_dict(base, source=str(path), base_dir=path.parent, allow_paths=allow_paths)
    except ScenarioError as e:
        raise SweepError(f"{source}: scenario (with set:): {e}") from None
    return Sweep(spec, base, path.parent.resolve(), source, ci, tuple(str(a) for a in allow_paths))


def load_sweep(path: Path | str, *, ci: bool = False, allow_paths: Sequence[Path | str] = ()) -> Sweep:
    """Read and validate a sweep file (``ci``: merge its ``ci:`` block); :class:`SweepError` on bad input.
    ``allow_paths``: directories whose files the sweep may name besides its own (``--allow-path``)."""
    path = Path(path)
    try:
        data = yamlio.load_file(path)  # size, depth, alias and duplicate-key limits (tfservo.runner.yamlio)
    except yamlio.YamlInputError as e:
        raise SweepError(str(e)) from None
    return sweep_from_dict(data, base_dir=path.parent, ci=ci, source=str(path), allow_paths=allow_paths)
