"""Faults of a run and what the loop does while the target is lost: a scenario's ``faults:`` section.

Every fault sits in one place, between the world and camera on one side and the estimator, controller and pan
control on the other, so every backend gets the same ones (:func:`wrap`, called by :func:`tfservo.build` once the
parts are built and calibrated, so the calibration sees the fault-free system):

- camera faults (:class:`FaultyCamera`), applied to each frame in this order: ``occluders`` (a point whose image
  lies in an occluder's image region during its time window is not detected), ``dropout`` (each point of each
  frame but the first, which a run needs whole, is lost with this probability), ``noise_px`` (Gaussian noise on
  the detected columns, on top of ``camera.noise_px``), ``latency_frames`` (the estimator gets the frame taken
  that many frames earlier);
- platform faults (:class:`FaultyWorld`): ``wheel_scale`` (the wheels' true radius over the one the controller
  uses: the executed (v1, v2) are the commanded ones times this; a slip when < 1; the MuJoCo backend builds its
  model with the larger or smaller wheels instead, so there it acts from the calibration on and its odometry is
  off by as much), ``pan_backlash`` (a dead band [rad] between the pan motor, whose angle is what the robot
  measures as xi, and the camera, which follows the motor only once the play is taken up).

The random faults draw from their own generator, seeded from the scenario's ``seed`` (``[seed, 10]``), so adding a
fault leaves the calibration and ``camera.noise_px`` draws unchanged, and a run is reproducible.

``on_lost`` (:class:`LostPolicy`) is what happens while the target is lost (a frame with fewer than three valid
points): ``fail`` (the default, unchanged behaviour) holds the last full signal and the loop goes on; ``hold``
keeps the last pose estimate g_hat; ``stop`` stops the platform (v1 = v2 = 0) and turns the pan at
``search_rate`` toward the side of the image where the target was last seen (a fixed pan stays still). In all
three the run fails (exit 3) once the target has been lost longer than ``camera.max_lost_s``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from tfservo.core import interfaces
from tfservo.core.interfaces import World
from tfservo.core.types import Intrinsics, Measurement
from tfservo.laws import kernels
from tfservo.parts import lanes

#: Second element of the faults' seed sequence ``[seed, FAULT_STREAM]`` (a stream apart from the run's RNG).
FAULT_STREAM = 10

_NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class _Strict(BaseModel):
    #: strict like tfservo.runner.scenario's sections: no booleans or text as numbers, no NaN/inf; lists read as tuples
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _tuples(cls, v: Any) -> Any:
        return tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v


class Occluder(_Strict):
    """Something crossing the camera's view: from ``t0`` to ``t1`` [s] it hides the image columns between
    ``columns`` [px] (left, right) at ``t0``, moving linearly to ``to_columns`` at ``t1`` (None: it stays), over
    the rows ``rows`` [px] (None: the whole height). A point whose image centre lies inside is not detected."""

    t0: _NonNeg  #: start of the occlusion (s)
    t1: Annotated[float, Field(gt=0, allow_inf_nan=False)]  #: end of the occlusion (s)
    columns: tuple[float, float]  #: (left, right) image columns hidden at t0 (px)
    to_columns: tuple[float, float] | None = None  #: (left, right) at t1 (px); None: as ``columns``
    rows: tuple[float, float] | None = None  #: (top, bottom) image rows hidden (px); None: all

    @model_validator(mode="after")
    def _ordered(self) -> Occluder:
        if not self.t1 > self.t0:
            raise ValueError(f"faults.occluders: t1 ({self.t1:g}) must be after t0 ({self.t0:g})")
        for name in ("columns", "to_columns", "rows"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v[0]) and math.isfinite(v[1]) and v[0] <= v[1]):
                raise ValueError(f"faults.occluders.{name}: need finite (low, high) with low <= high, got {v}")
        return self

    def hides(self, t: float, u: Any, v: Any) -> Any:
        """Whether the point imaged at (u, v) [px] is hidden at time t [s] (on lanes: u, v floats or arrays)."""
        if not self.t0 <= t <= self.t1:
            return False
        (a0, b0), (a1, b1) = self.columns, self.to_columns or self.columns
        w = (t - self.t0) / (self.t1 - self.t0)
        left, right = a0 + w * (a1 - a0), b0 + w * (b1 - b0)
        inside = (left <= u) & (u <= right)
        return inside if self.rows is None else inside & (self.rows[0] <= v) & (v <= self.rows[1])


class Faults(_Strict):
    """The scenario's ``faults:`` section (module docstring); the defaults are a fault-free run."""

    noise_px: _NonNeg = 0.0  #: standard deviation of Gaussian noise added to each detected column (px)
    dropout: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0  #: probability a point is lost, per frame
    latency_frames: Annotated[int, Field(ge=0, le=1000)] = 0  #: the estimator sees the frame this many frames old
    #: true wheel radius / the controller's: executed (v1, v2) = wheel_scale x commanded (< 1: slip)
    wheel_scale: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 1.0
    pan_backlash: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.0  #: pan dead band width (rad)
    occluders: tuple[Occluder, ...] = ()  #: things crossing the view
    on_lost: Literal["fail", "hold", "stop"] = "fail"  #: what the loop does while the target is lost
    search_rate: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 0.5  #: pan rate of ``stop`` (rad/s)

    @property
    def camera_faults(self) -> bool:
        """Whether any fault acts on the camera's frames."""
        return bool(self.noise_px or self.dropout or self.latency_frames or self.occluders)

    @property
    def world_faults(self) -> bool:
        """Whether any fault acts on the platform or the pan joint."""
        return self.wheel_scale != 1.0 or self.pan_backlash > 0

    @property
    def active(self) -> bool:
        """Whether anything differs from a fault-free run with today's lost-target behaviour."""
        return self.camera_faults or self.world_faults or self.on_lost != "fail"


def fault_rng(seed: int) -> np.random.Generator:
    """The faults' random generator for a scenario ``seed``."""
    return np.random.default_rng([int(seed), FAULT_STREAM])


class FaultyCamera:
    """A camera whose frames go through the camera faults of :class:`Faults` (module docstring).

    Frames are taken at ``k / rate_hz`` (the simulation's camera instants), which gives the occluders' time.
    Every frame draws 3 uniforms and 3 normals whatever is visible, so the random faults of a frame do not depend
    on what earlier frames saw. Other attributes are the inner camera's. :meth:`lane_frame` is the one
    definition (a single run's frame, or N lanes of a batch, :meth:`batched`); :meth:`measure` is its Measurement.
    """

    def __init__(
        self,
        inner: interfaces.Camera,
        faults: Faults,
        rng: np.random.Generator,
        rate_hz: float,
        intr: Intrinsics,
        units: str,
    ) -> None:
        self.inner, self.faults, self.fault_rng = inner, faults, rng
        self.period = 1.0 / rate_hz
        self.intr, self.units = intr, units
        self.frame_index = 0
        self._queue: deque[lanes.Frame] = deque()
        self._o = kernels.SCALAR
        self._draws = lanes.RngLanes([rng], None)
        self._inner_lanes: Any = lanes.scalar_lanes(inner, "lane_frame", "measure", lanes.ScalarCamera)

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, pickle)
            raise AttributeError(name)
        return getattr(self.inner, name)

    @classmethod
    def batched(cls, parts: Sequence[FaultyCamera], index: np.ndarray) -> FaultyCamera:
        """N lanes: the inner cameras batched, each lane's faults drawn from its member's generator."""
        inner = type(parts[0].inner)
        if not lanes.batchable(inner):
            raise lanes.NotBatchable(f"the camera {inner.__name__} runs one at a time (no batched form)")
        p = parts[0]
        batched_inner = inner.batched([q.inner for q in parts], index)  # type: ignore[attr-defined]
        out = cls(batched_inner, p.faults, p.fault_rng, 1.0 / p.period, p.intr, p.units)
        out._o = kernels.VECTOR
        out._draws = lanes.RngLanes([q.fault_rng for q in parts], index)
        return out

    def measure(self, world: World) -> Measurement:
        """The inner camera's frame with the faults applied, ``latency_frames`` old (the first frame until then)."""
        f = self.lane_frame(world)
        px = np.array([[f.u[0], f.v[0]], [f.u[1], f.v[1]], [f.u[2], f.v[2]]])
        m = f.base
        if m is None:
            return Measurement(np.array(f.s), np.array(f.valid), px)
        return replace(m, s=np.array(f.s), valid=np.array(f.valid), px=px)

    def lane_frame(self, world: World) -> lanes.Frame:
        """The inner camera's frame on lanes through the faults: occluders, drop-out (never in the first frame),
        noise on the detected columns, the signal in the camera's units, then the latency queue."""
        o, f = self._o, self.faults
        t = self.frame_index * self.period
        self.frame_index += 1
        fr = self._inner_lanes.lane_frame(world)
        uni, nrm = self._draws.uniform_normal()
        first = self.frame_index == 1  # a run starts with the target seen
        nan = math.nan
        u, v, valid = [], [], []
        for j in range(3):
            ok = fr.valid[j]
            for occ in f.occluders:
                ok = ok & lanes.lnot(o, occ.hides(t, fr.u[j], fr.v[j]))
            if not first:
                ok = ok & lanes.lnot(o, uni[j] < f.dropout)
            valid.append(ok)
            u.append(o.where(ok, fr.u[j] + nrm[j] * f.noise_px, nan))
            v.append(o.where(ok, fr.v[j], nan))
        s = lanes.to_units(o, u, self.units, float(self.intr.cx), float(self.intr.fx))
        self._queue.append(lanes.Frame(s, u, v, valid, fr.true_u, fr.base))
        if len(self._queue) > f.latency_frames + 1:
            self._queue.popleft()
        return self._queue[0]


class FaultyWorld:
    """A world whose platform and pan joint have the platform faults of :class:`Faults` (module docstring).

    ``xi()`` is the pan motor's angle (what the robot measures); the inner world's pan joint is the camera, which
    moves only when the motor leaves the dead band of width ``pan_backlash`` around it: each step the camera
    angle is the nearest to its last one within ``pan_backlash / 2`` of the motor's new angle. Other attributes
    are the inner world's.
    """

    def __init__(self, inner: World, faults: Faults, wheel_scale: float | None = None) -> None:
        self.inner, self.faults = inner, faults
        #: the scale this wrapper puts on (v1, v2): ``faults.wheel_scale``, or 1 where the world models it itself
        self.wheel_scale = faults.wheel_scale if wheel_scale is None else float(wheel_scale)
        xi = inner.xi()
        self._xi_motor: Any = float(xi) if np.ndim(xi) == 0 else np.array(xi, dtype=float)
        self._cmd = (0.0, 0.0, 0.0)
        self._o = kernels.SCALAR
        self._inner_lanes: Any = lanes.scalar_lanes(inner, "lane_advance", "advance", lanes.ScalarWorld)

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, pickle)
            raise AttributeError(name)
        return getattr(self.inner, name)

    @classmethod
    def batched(cls, parts: Sequence[FaultyWorld], index: np.ndarray) -> FaultyWorld:
        """N lanes: the inner worlds batched, a pan motor per lane."""
        inner = type(parts[0].inner)
        if not lanes.batchable(inner):
            raise lanes.NotBatchable(f"the world {inner.__name__} runs one at a time (no batched form)")
        out = cls(inner.batched([q.inner for q in parts], index), parts[0].faults, parts[0].wheel_scale)  # type: ignore[attr-defined]
        out._o = kernels.VECTOR
        out._xi_motor = np.array([q._xi_motor for q in parts], dtype=float)[index]
        return out

    def reset_lanes(self, g_om: Any, xi: Any) -> None:
        """The inner world's lanes placed; the motors and the cameras at xi."""
        self.inner.reset_lanes(g_om, xi)  # type: ignore[attr-defined]
        self._xi_motor = xi

    def reset(self, g_or: np.ndarray, g_om: np.ndarray, xi: float) -> None:
        """The inner world's reset; the motor and the camera at xi, the play centred."""
        self.inner.reset(g_or, g_om, xi)
        self._xi_motor = float(xi)

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """The inner world's teleport; the motor and the camera at xi."""
        self.inner.teleport(g_om, xi)
        self._xi_motor = float(xi)

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold the commands; they reach the inner world, faulted, in :meth:`advance`."""
        self._cmd = (float(v1), float(v2), float(v_xi))

    def advance(self, dt: float) -> None:
        """:meth:`lane_advance` with the held commands."""
        self.lane_advance(*self._cmd, dt)

    def lane_pose(self) -> tuple[Any, Any, Any, Any]:
        """The inner world's poses; xi is the pan motor's angle (what the robot measures)."""
        g_or, g_om, _, g = self._inner_lanes.lane_pose()
        return g_or, g_om, self._xi_motor, g

    def lane_g_ts(self) -> Any:
        """The inner world's true camera pose (its pan joint: the camera)."""
        return lanes.g_ts_of(self.inner)

    def lane_advance(self, v1: Any, v2: Any, v_xi: Any, dt: float) -> None:
        """Executed (v1, v2) = wheel_scale x commanded; the motor turns by v_xi dt and drags the camera through
        the backlash; then the inner world advances dt [s]."""
        o = self._o
        k, half = self.wheel_scale, 0.5 * self.faults.pan_backlash
        motor = self._xi_motor + v_xi * dt
        xi_cam = self._inner_lanes.lane_pose()[2]
        goal = lanes.lmin(o, lanes.lmax(o, xi_cam, motor - half), motor + half)
        self._inner_lanes.lane_advance(k * v1, k * v2, (goal - xi_cam) / dt if dt > 0 else 0.0 * goal, dt)
        self._xi_motor = motor

    def xi(self) -> float:
        """The pan motor's angle [rad] (the measured pan angle)."""
        return float(self._xi_motor)

    def g_om(self) -> np.ndarray:
        """The inner world's robot pose."""
        return self.inner.g_om()

    def g_or(self) -> np.ndarray:
        """The inner world's reference pose."""
        return self.inner.g_or()

    def g_ts(self) -> np.ndarray:
        """The inner world's true camera pose in the target frame (its pan joint: the camera)."""
        return self.inner.g_ts()

    def odometry(self) -> np.ndarray:
        """The inner world's odometry."""
        return self.inner.odometry()

    def command_limits(self) -> Any:
        """The inner world's actuator limits."""
        return self.inner.command_limits()

    def warnings(self) -> Any:
        """The inner world's simulator warnings."""
        return self.inner.warnings()

    def close(self) -> None:
        """Free the inner world."""
        self.inner.close()


@dataclass
class LostPolicy:
    """What the loop does while the target is lost (``faults.on_lost``, module docstring); the loop
    (:class:`tfservo.runner.loop.Loop`) keeps, per run, the side of the image where the target was last seen
    (:func:`last_side`) and under ``stop`` pans toward it at ``search_rate``."""

    policy: str  #: ``fail`` | ``hold`` | ``stop``
    search_rate: float  #: pan rate of ``stop`` [rad/s] (0 with a fixed pan)
    cx: float  #: principal point column [px]: left of it is +1


def last_side(o: kernels.Ops, u: Sequence[Any], valid: Sequence[Any], cx: float, prev: Any) -> Any:
    """The side of the image where a frame saw the target, on lanes: +1 where the mean column of its valid points
    [px] is left of ``cx`` (or on it), -1 right; ``prev`` where no point is valid (or a column is not finite)."""
    n = 0 + valid[0] + valid[1] + valid[2]  # a count (numpy adds bools as "or")
    total = o.where(valid[0], u[0], 0.0) + o.where(valid[1], u[1], 0.0) + o.where(valid[2], u[2], 0.0)
    mean = total / o.where(n > 0, n, 1)
    return o.where((n > 0) & o.isfinite(mean), o.where(mean <= cx, 1.0, -1.0), prev)


def lost_policy(f: Faults, intr: Intrinsics, *, pan_tracks: bool = True) -> LostPolicy:
    """The ``faults.on_lost`` policy of ``f``; a fixed pan (``pan_tracks`` False) does not search."""
    rate = f.search_rate if pan_tracks else 0.0
    return LostPolicy(f.on_lost, rate, float(intr.cx))


def wrap(
    f: Faults,
    world: World,
    camera: interfaces.Camera,
    intr: Intrinsics,
    *,
    seed: int,
    camera_rate_hz: float,
    units: str,
) -> tuple[World, interfaces.Camera]:
    """``world`` and ``camera`` with the faults ``f`` (unchanged where it has none of their kind); ``seed`` is the
    run's (the faults draw from :func:`fault_rng`), ``camera_rate_hz`` and ``units`` the camera's."""
    in_model = getattr(world, "wheel_scale", 1.0) == f.wheel_scale != 1.0  # the MuJoCo world's own wheels
    if f.pan_backlash > 0 or (f.wheel_scale != 1.0 and not in_model):
        world = FaultyWorld(world, f, wheel_scale=1.0 if in_model else None)
    if f.camera_faults:
        camera = FaultyCamera(camera, f, fault_rng(seed), camera_rate_hz, intr, units)
    return world, camera
