"""Parts on lanes: the protocol the one control loop (:mod:`tfservo.runner.loop`) calls, and the adapters of parts
that run one at a time.

A *lane* is one run. The loop holds its state as lanes: Python floats for a single run (:data:`kernels.SCALAR`), or
numpy arrays of shape (N,) for a batch of N runs (:data:`kernels.VECTOR`). Each part the loop calls has, beside its
ordinary methods (``World.apply``, ``Camera.measure``, ...), the same behaviour on lanes:

============  ==============================================================================================
world         ``lane_pose() -> (g_or, g_om, xi, g)`` (g = g_or^-1 g_om), ``lane_g_ts() -> g_ts``,
              ``lane_advance(v1, v2, v_xi, dt)``
camera        ``lane_frame(world) -> Frame`` (signal, pixel columns and rows, validity per point)
estimator     ``lane_estimate(s, xi, active) -> (g_hat, ok)`` (members where ``active`` is false are not solved)
              or, an oracle, ``oracle = True`` (the loop hands it the true g)
controller    ``lane_step(g_hat, c_r, dt, run) -> (v1, v2, z_hat, alpha, saturated)`` (state advanced where ``run``)
pan           ``lane_step(s, xi, v2) -> v_xi``
============  ==============================================================================================

A part that runs *batched* says so with a classmethod ``batched(parts, index)``: ``parts`` are the single-run parts
of the distinct members (one build per seed), ``index`` (N,) gives each lane's part; it returns the part on N lanes
(the kinematic world, the projection camera, the three built-in estimators, the TF controller, the pan control and
the faults have one). A part without it (a MuJoCo world, a rendered camera, a user's estimator) runs in single runs
only, through the adapters here (:func:`scalar_lanes`); :func:`tfservo.runner.batch.check_supported` names it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tfservo.laws import kernels

Num = kernels.Num
NAN = math.nan


class NotBatchable(TypeError):
    """A part (a wrapper's inner part) has no batched form."""


class PartOutputError(ValueError):
    """A part run one at a time (a user's, through the adapters below) returned, at its first call, what the loop
    cannot use: the wrong type or shape, or a value that is not finite. The message names the part (role, class,
    where it came from) and what was wrong. Raised before that step's row is recorded: no metrics are computed
    from it. Later calls are not checked (a non-finite value then fails the run: ``non-finite state``)."""


def part_name(role: str, part: Any, origin: str = "") -> str:
    """``"estimator Lagged (estimator.kind: lagged)"``: the role, the part's class and where it came from."""
    name = f"{role} {type(part).__name__}"
    return f"{name} ({origin})" if origin else name


def checked(name: str, value: Any, shape: tuple[int, ...], what: str = "", where: Any = True) -> np.ndarray:
    """``value`` as a float array of ``shape``, finite ``where`` (a mask), else :class:`PartOutputError` naming the
    part ``name`` and ``what`` it returned (a field of its output, e.g. ``"z_hat"``; empty: the value itself)."""
    try:
        a = np.asarray(value)
    except Exception:  # noqa: BLE001 - whatever a foreign object raises, it is not an array of numbers
        a = np.asarray(None)
    if a.dtype.kind not in "biuf":
        kind = type(value).__name__ if a.dtype.kind == "O" else f"{type(value).__name__} of {a.dtype}"
        expected = "a number" if shape == () else f"{shape[0]} numbers, shape {shape}"
        raise PartOutputError(f"{name} returned {what + ' as ' if what else ''}a {kind}, expected {expected}")
    if a.shape != shape:
        raise PartOutputError(f"{name} returned {what + ' of ' if what else ''}shape {a.shape}, expected {shape}")
    a = a.astype(float)
    if (~np.isfinite(a) & where).any():
        raise PartOutputError(f"{name} returned a non-finite {what or 'value'} at its first call: {a.tolist()}")
    return a


def lmin(o: kernels.Ops, a: Num, b: Num) -> Num:
    """Python's ``min(a, b)`` on lanes (a where b is not smaller)."""
    return o.where(b < a, b, a)


def lmax(o: kernels.Ops, a: Num, b: Num) -> Num:
    """Python's ``max(a, b)`` on lanes (a where b is not larger)."""
    return o.where(b > a, b, a)


def lnot(o: kernels.Ops, a: Any) -> Any:
    """Logical not on lanes (``not`` of a bool, ``~`` of a bool array)."""
    return (not a) if o is kernels.SCALAR else np.logical_not(a)


def select(o: kernels.Ops, cond: Any, a: Sequence[Num], b: Sequence[Num]) -> tuple[Num, ...]:
    """Component by component: ``a`` where ``cond``, else ``b`` (for SCALAR a plain choice)."""
    if o is kernels.SCALAR:
        return tuple(a) if cond else tuple(b)
    return tuple(np.where(cond, x, y) for x, y in zip(a, b, strict=True))


def lanes_of(o: kernels.Ops, values: Sequence[float], index: np.ndarray | None) -> Num:
    """A per-member value on the lanes: ``values[index]`` as an (N,) array (VECTOR), or ``values[0]`` (SCALAR)."""
    if index is None:
        return float(values[0])
    return np.asarray(values, dtype=float)[index]


def batchable(part: object) -> bool:
    """Whether ``part`` (or its class) runs batched: it has a ``batched(parts, index)`` classmethod."""
    return callable(getattr(part, "batched", None))


@dataclass(slots=True)
class Frame:
    """One camera frame on lanes: per point L, M, R the signal ``s`` (scenario units), the detected column ``u``
    and row ``v`` [px] (NaN where not detected), ``valid``; ``true_u`` the exact column before noise (None:
    unknown); ``base`` the Measurement a one-at-a-time camera returned (its image, detection), else None."""

    s: list[Num]
    u: list[Num]
    v: list[Num]
    valid: list[Any]
    true_u: list[Num] | None = None
    base: Any = None


def to_units(o: kernels.Ops, u: Sequence[Num], units: str, cx: float, fx: float) -> list[Num]:
    """Pixel columns to the signal: u itself, or s = (c_x - u) / f_x (the metric Y/X)."""
    if units == "pixels":
        return list(u)
    return [(cx - u_j) / fx for u_j in u]


class RngLanes:
    """Per-lane random draws: each lane reads the stream of its member's generator (members that share a seed
    share a stream, as their single runs do). ``normal(sigma)``: 3 draws a call (one frame)."""

    BLOCK = 256  #: frames of normals drawn at once per generator (the same numbers as 3 at a time)

    def __init__(self, rngs: Sequence[np.random.Generator], index: np.ndarray | None) -> None:
        self.rngs, self.index = list(rngs), index
        self._block: np.ndarray | None = None
        self._k = 0

    def normal(self, sigma: float) -> list[Num]:
        """3 normal draws of standard deviation ``sigma`` per lane (one frame's)."""
        if self.index is None:
            return self.rngs[0].normal(0.0, sigma, 3).tolist()
        if self._block is None or self._k == len(self._block):
            self._block = np.stack([r.normal(0.0, sigma, (self.BLOCK, 3)) for r in self.rngs], 1)[:, self.index]
            self._k = 0
        row = self._block[self._k]
        self._k += 1
        return [row[:, 0], row[:, 1], row[:, 2]]

    def uniform_normal(self) -> tuple[list[Num], list[Num]]:
        """3 uniforms then 3 standard normals per lane (the faults' draws of one frame)."""
        if self.index is None:
            r = self.rngs[0]
            return r.random(3).tolist(), r.normal(0.0, 1.0, 3).tolist()
        draws = [(r.random(3), r.normal(0.0, 1.0, 3)) for r in self.rngs]
        uni = np.stack([d[0] for d in draws], 1)[:, self.index]
        nrm = np.stack([d[1] for d in draws], 1)[:, self.index]
        return [uni[0], uni[1], uni[2]], [nrm[0], nrm[1], nrm[2]]


# ------------------------------------------------------------------------ adapters: parts one at a time
# A part given from Python enters the loop here: its first call's output is checked (shape, type, finiteness;
# :class:`PartOutputError`), later ones are not. The built-in parts have lane methods and never pass through.
class ScalarWorld:
    """Any :class:`tfservo.core.interfaces.World` on one lane (floats). ``origin`` says where the world came from
    (``"backend: mujoco"``, ``"given to build()"``), for the messages."""

    def __init__(self, world: Any, origin: str = "") -> None:
        self.world = world
        self.name = part_name("world", world, origin)
        self._first = True

    def lane_pose(self) -> tuple[Any, Any, float, Any]:
        """(g_or, g_om, xi, g = g_or^-1 g_om) from the world's arrays, as floats (checked at the first call)."""
        w = self.world
        if self._first:
            self._check()
        g_or, g_om = w.g_or().tolist(), w.g_om().tolist()
        return g_or, g_om, w.xi(), kernels.between(kernels.SCALAR, g_or, g_om)

    def _check(self) -> None:
        w, n = self.world, self.name
        for what, shape in (("g_or()", (3,)), ("g_om()", (3,)), ("xi()", ()), ("g_ts()", (3,))):
            checked(n, getattr(w, what[:-2])(), shape, what)
        self._first = False

    def lane_g_ts(self) -> Any:
        """The world's true camera pose in the target frame, as floats."""
        return self.world.g_ts().tolist()

    def lane_advance(self, v1: float, v2: float, v_xi: float, dt: float) -> None:
        """``apply`` the commands, then ``advance`` dt [s]."""
        self.world.apply(v1, v2, v_xi)
        self.world.advance(dt)


class ScalarCamera:
    """Any :class:`tfservo.core.interfaces.Camera` on one lane: its Measurement's signal, columns, rows, validity
    (the Measurement itself rides along, for the observers)."""

    def __init__(self, camera: Any, origin: str = "") -> None:
        self.camera = camera
        self.name = part_name("camera", camera, origin)
        self._first = True

    def lane_frame(self, world: Any) -> Frame:
        """The camera's ``measure(world)`` as a Frame (checked at the first call)."""
        m = self.camera.measure(world)
        if self._first:
            self._check(m)
        valid = [bool(x) for x in m.valid]
        true_u = None if m.true_px is None else m.true_px[:, 0].tolist()
        return Frame(m.s.tolist(), m.px[:, 0].tolist(), m.px[:, 1].tolist(), valid, true_u, m)

    def _check(self, m: Any) -> None:
        n = self.name
        if not all(hasattr(m, f) for f in ("s", "valid", "px", "true_px")):
            raise PartOutputError(f"{n} returned a {type(m).__name__}, expected a tfservo.Measurement")
        valid = checked(n, m.valid, (3,), "valid") != 0
        checked(n, m.s, (3,), "s", where=valid)  # s and the pixels of an undetected point may be NaN
        checked(n, m.px, (3, 2), "px", where=valid[:, None])
        if m.true_px is not None:
            checked(n, m.true_px, (3, 2), "true_px", where=valid[:, None])
        self._first = False


class ScalarEstimator:
    """Any :class:`tfservo.core.interfaces.Estimator` on one lane: its EstimationError is a failed lane."""

    def __init__(self, estimator: Any, error: type[Exception], origin: str = "") -> None:
        self.estimator, self.error = estimator, error
        self.failure = ""  #: the latest failure's message
        self.name = part_name("estimator", estimator, origin)
        self._first = True

    def lane_estimate(self, s: Sequence[float], xi: float, active: Any) -> tuple[Any, bool]:
        """The estimator's ``estimate(s, xi)``; (NaN, not ok) when it raises its EstimationError. The first
        estimate returned is checked (3 finite numbers)."""
        try:
            g = self.estimator.estimate(np.array(s), xi)
        except self.error as e:
            self.failure = str(e)
            return (NAN, NAN, NAN), False
        if self._first:
            checked(self.name, g, (3,))
            self._first = False
        return tuple(np.asarray(g, dtype=float).tolist()), True


class ScalarController:
    """Any :class:`tfservo.core.interfaces.Controller` on one lane."""

    def __init__(self, controller: Any, origin: str = "") -> None:
        self.controller = controller
        self.name = part_name("controller", controller, origin)
        self._first = True

    def lane_step(self, g_hat: Sequence[float], c_r: Sequence[float] | None, dt: float, run: Any) -> tuple:
        """The controller's ``step(g_hat, dt, c_r)`` as (v1, v2, z_hat, alpha, saturated); not called unless
        ``run`` (its state stays). The first output is checked (a ControlOutput of finite numbers)."""
        if not run:
            return 0.0, 0.0, (0.0, 0.0, 0.0), 0.0, False
        ff = None if c_r is None else np.array(c_r)
        out = self.controller.step(np.array(g_hat), dt, ff)
        if self._first:
            self._check(out)
        return out.v1, out.v2, tuple(np.asarray(out.z_hat, dtype=float).tolist()), out.alpha, bool(out.saturated)

    def _check(self, out: Any) -> None:
        n = self.name
        missing = [f for f in ("v1", "v2", "z_hat", "alpha", "saturated") if not hasattr(out, f)]
        if missing:
            raise PartOutputError(
                f"{n} returned a {type(out).__name__} (no {', '.join(missing)}), expected a tfservo.ControlOutput"
            )
        for what in ("v1", "v2", "alpha", "saturated"):
            checked(n, getattr(out, what), (), what)
        checked(n, out.z_hat, (3,), "z_hat")
        self._first = False


class ScalarPan:
    """Any :class:`tfservo.core.interfaces.PanControl` on one lane."""

    def __init__(self, pan: Any, origin: str = "") -> None:
        self.pan = pan
        self.name = part_name("pan control", pan, origin)
        self._first = True

    def lane_step(self, s: Sequence[float], xi: float, v2: float) -> float:
        """The pan control's ``step(s, xi, v2)`` (the first one checked: a finite number)."""
        v = self.pan.step(np.array(s), xi, v2)
        if self._first:
            checked(self.name, v, ())
            self._first = False
        return float(v)


def g_ts_of(world: Any) -> Any:
    """The true camera pose in the target frame on lanes: ``world.lane_g_ts()``, or ``world.g_ts()`` (one lane)."""
    f = getattr(world, "lane_g_ts", None)
    return f() if f is not None else world.g_ts().tolist()


def _owner(cls: type, name: str) -> type | None:
    return next((k for k in cls.__mro__ if name in vars(k)), None)


def scalar_lanes(part: Any, lane: str, scalar: str, adapter: Callable[..., Any], origin: str = "") -> Any:
    """``part`` itself when its class has the lane method ``lane`` (and does not override the one-lane method
    ``scalar`` below it, nor does the instance), else ``adapter(part, origin=origin)``: the part's ordinary
    methods, one lane, its first output checked (``origin`` names where the part came from, for the message)."""
    cls = type(part)
    own_lane, own_scalar = _owner(cls, lane), _owner(cls, scalar)
    if own_lane is None or scalar in getattr(part, "__dict__", {}):
        return adapter(part, origin=origin)
    return part if own_scalar is None or issubclass(own_lane, own_scalar) else adapter(part, origin=origin)


def world_lanes(world: Any, origin: str = "") -> Any:
    """A world's lane form: the world itself when it has one, else :class:`ScalarWorld`."""
    return scalar_lanes(world, "lane_advance", "advance", ScalarWorld, origin)
