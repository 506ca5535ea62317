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
from dataclasses import dataclass, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from tfservo.core import interfaces
from tfservo.core.interfaces import World
from tfservo.core.types import Intrinsics, Measurement
from tfservo.parts.camera import to_units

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

    def hides(self, t: float, u: float, v: float) -> bool:
        """Whether the point imaged at (u, v) [px] is hidden at time t [s]."""
        if not self.t0 <= t <= self.t1:
            return False
        (a0, b0), (a1, b1) = self.columns, self.to_columns or self.columns
        w = (t - self.t0) / (self.t1 - self.t0)
        left, right = a0 + w * (a1 - a0), b0 + w * (b1 - b0)
        if not left <= u <= right:
            return False
        return self.rows is None or self.rows[0] <= v <= self.rows[1]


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
    on what earlier frames saw. Other attributes are the inner camera's.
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
        self._queue: deque[Measurement] = deque()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def measure(self, world: World) -> Measurement:
        """The inner camera's frame with the faults applied, ``latency_frames`` old (the first frame until then)."""
        f = self.faults
        t = self.frame_index * self.period
        self.frame_index += 1
        m = self.inner.measure(world)
        px, valid = m.px.copy(), m.valid.copy()
        for j in range(3):
            if valid[j] and any(o.hides(t, float(px[j, 0]), float(px[j, 1])) for o in f.occluders):
                valid[j] = False
        drop = (self.fault_rng.random(3) < f.dropout) & (self.frame_index > 1)  # a run starts with the target seen
        noise = self.fault_rng.normal(0.0, 1.0, 3) * f.noise_px
        valid &= ~drop
        px[:, 0] += noise
        px[~valid] = np.nan
        s = to_units(px[:, 0], self.intr, self.units)
        self._queue.append(replace(m, s=s, valid=valid, px=px))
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
        self._xi_motor = float(inner.xi())
        self._cmd = (0.0, 0.0, 0.0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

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
        """Executed (v1, v2) = wheel_scale x commanded; the motor turns by v_xi dt and drags the camera through
        the backlash; then the inner world advances dt [s]."""
        v1, v2, v_xi = self._cmd
        k, half = self.wheel_scale, 0.5 * self.faults.pan_backlash
        motor = self._xi_motor + v_xi * dt
        xi_cam = float(self.inner.xi())
        goal = min(max(xi_cam, motor - half), motor + half)
        self.inner.apply(k * v1, k * v2, (goal - xi_cam) / dt if dt > 0 else 0.0)
        self.inner.advance(dt)
        self._xi_motor = motor

    def xi(self) -> float:
        """The pan motor's angle [rad] (the measured pan angle)."""
        return self._xi_motor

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
    """What the loop does while the target is lost (``faults.on_lost``, module docstring).

    :meth:`observe` takes each frame and remembers on which side of the image the target was last seen: +1 left
    (the pan turns counter-clockwise, positive v_xi, toward it), -1 right.
    """

    policy: str  #: ``fail`` | ``hold`` | ``stop``
    search_rate: float  #: pan rate of ``stop`` [rad/s]
    cx: float  #: principal point column [px]: left of it is +1
    last_side: float = 1.0  #: +1 left, -1 right, of the latest frame with a valid point

    def observe(self, meas: Measurement) -> None:
        """Update the last side from a frame's valid points (their mean column)."""
        u = meas.px[meas.valid, 0]
        if u.size and np.all(np.isfinite(u)):
            self.last_side = 1.0 if float(u.mean()) <= self.cx else -1.0

    @property
    def search_v_xi(self) -> float:
        """The pan rate [rad/s] of the ``stop`` search: toward the last side seen."""
        return self.last_side * self.search_rate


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
