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
class ScalarWorld:
    """Any :class:`tfservo.core.interfaces.World` on one lane (floats)."""

    def __init__(self, world: Any) -> None:
        self.world = world

    def lane_pose(self) -> tuple[Any, Any, float, Any]:
        """(g_or, g_om, xi, g = g_or^-1 g_om) from the world's arrays, as floats."""
        w = self.world
        g_or, g_om = w.g_or().tolist(), w.g_om().tolist()
        return g_or, g_om, w.xi(), kernels.between(kernels.SCALAR, g_or, g_om)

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

    def __init__(self, camera: Any) -> None:
        self.camera = camera

    def lane_frame(self, world: Any) -> Frame:
        """The camera's ``measure(world)`` as a Frame."""
        m = self.camera.measure(world)
        valid = [bool(x) for x in m.valid]
        true_u = None if m.true_px is None else m.true_px[:, 0].tolist()
        return Frame(m.s.tolist(), m.px[:, 0].tolist(), m.px[:, 1].tolist(), valid, true_u, m)


class ScalarEstimator:
    """Any :class:`tfservo.core.interfaces.Estimator` on one lane: its EstimationError is a failed lane."""

    def __init__(self, estimator: Any, error: type[Exception]) -> None:
        self.estimator, self.error = estimator, error
        self.failure = ""  #: the latest failure's message

    def lane_estimate(self, s: Sequence[float], xi: float, active: Any) -> tuple[Any, bool]:
        """The estimator's ``estimate(s, xi)``; (NaN, not ok) when it raises its EstimationError."""
        try:
            g = self.estimator.estimate(np.array(s), xi)
        except self.error as e:
            self.failure = str(e)
            return (NAN, NAN, NAN), False
        return tuple(np.asarray(g, dtype=float).tolist()), True


class ScalarController:
    """Any :class:`tfservo.core.interfaces.Controller` on one lane."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller

    def lane_step(self, g_hat: Sequence[float], c_r: Sequence[float] | None, dt: float, run: Any) -> tuple:
        """The controller's ``step(g_hat, dt, c_r)`` as (v1, v2, z_hat, alpha, saturated); not called unless
        ``run`` (its state stays)."""
        if not run:
            return 0.0, 0.0, (0.0, 0.0, 0.0), 0.0, False
        ff = None if c_r is None else np.array(c_r)
        out = self.controller.step(np.array(g_hat), dt, ff)
        return out.v1, out.v2, tuple(np.asarray(out.z_hat, dtype=float).tolist()), out.alpha, bool(out.saturated)


class ScalarPan:
    """Any :class:`tfservo.core.interfaces.PanControl` on one lane."""

    def __init__(self, pan: Any) -> None:
        self.pan = pan

    def lane_step(self, s: Sequence[float], xi: float, v2: float) -> float:
        """The pan control's ``step(s, xi, v2)``."""
        return float(self.pan.step(np.array(s), xi, v2))


def g_ts_of(world: Any) -> Any:
    """The true camera pose in the target frame on lanes: ``world.lane_g_ts()``, or ``world.g_ts()`` (one lane)."""
    f = getattr(world, "lane_g_ts", None)
    return f() if f is not None else world.g_ts().tolist()


def _owner(cls: type, name: str) -> type | None:
    return next((k for k in cls.__mro__ if name in vars(k)), None)


def scalar_lanes(part: Any, lane: str, scalar: str, adapter: Callable[[Any], Any]) -> Any:
    """``part`` itself when its class has the lane method ``lane`` (and does not override the one-lane method
    ``scalar`` below it, nor does the instance), else ``adapter(part)``: the part's ordinary methods, one lane."""
    cls = type(part)
    own_lane, own_scalar = _owner(cls, lane), _owner(cls, scalar)
    if own_lane is None or scalar in getattr(part, "__dict__", {}):
        return adapter(part)
    return part if own_scalar is None or issubclass(own_lane, own_scalar) else adapter(part)


def world_lanes(world: Any) -> Any:
    """A world's lane form: the world itself when it has one, else :class:`ScalarWorld`."""
    return scalar_lanes(world, "lane_advance", "advance", ScalarWorld)
