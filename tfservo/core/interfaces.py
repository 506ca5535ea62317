"""The typed parts a :class:`tfservo.Simulation` wires together (``typing.Protocol``; structural, no base class).

Data flow per control step (docs/design.rst, "One run")::

    frame  = camera.measure(world)                 # eq. phi_s, or render -> detect   (Camera, World)
    g_hat  = estimator.estimate(s, xi)             # eq. (15) / eq. (14)                (Estimator)
    out    = controller.step(g_hat, dt, c_r_ff)    # eqs. (12), (13), (16)             (Controller)
    v_xi   = pan.step(s, xi, out.v2)               # eq. (23)                          (PanControl)
    world.apply(out.v1, out.v2, v_xi); world.advance(dt)   # the target follows Motion (World, Motion)
    observer.on_step(step)                         # metrics, progress, files, Rerun    (Observer)

An :class:`Estimator` sees what a real robot has (the signal s, the measured pan angle xi, its own calibration or
model), never the true pose. The only estimator allowed the truth is an :class:`OracleEstimator`, which says so
in its type; the simulation hands it the true g and nothing else. The value types the parts exchange
(:class:`~tfservo.core.types.Measurement`, :class:`~tfservo.core.types.ControlOutput`, ...) sit beside these in
:mod:`tfservo.core.types`; the Observer protocol lives with the loop it watches
(:class:`tfservo.runner.simulation.Observer`). Units: m, rad, s; poses are SE(2) arrays (x, y, theta) named by
their frames (``g_om``: robot in world, ``g`` = g_rm: robot in reference).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from tfservo.core.types import CommandLimits, ControlOutput, Intrinsics, Measurement, Segment


class Motion(Protocol):
    """The reference's body velocity c_r(t) = (v_x, v_y, omega) in F_r [m/s, m/s, rad/s] and its integral."""

    def c_r(self, t: float) -> np.ndarray:
        """c_r at time t [s], shape (3,)."""
        ...

    def integrate(self, g_or: np.ndarray, t: float, dt: float) -> np.ndarray:
        """g_or(t + dt) from g_or(t) (F_r in F_o; m, m, rad), t and dt [s]: d/dt g_or = X(g_or) c_r(t)."""
        ...

    def cr_max(self, duration: float) -> float:
        """||c_r||_max over [0, duration] (Proposition IV.1)."""
        ...

    def segments(self, duration: float) -> tuple[Segment, ...]:
        """The script's intervals covering [0, duration] (metrics per segment, figure shading)."""
        ...


class World(Protocol):
    """One robot with a pan camera and one moving target (a backend). Angles rad, lengths m, times s.

    ``apply`` holds the commands (zero-order hold), ``advance`` integrates for ``dt`` seconds. The true poses
    (``g_om``, ``g_or``, ``g_ts``) are for metrics and sensors only, never for the controller or an estimator.
    """

    t: float  #: simulated time since the last reset [s]
    motion: Motion  #: the reference's motion c_r(t) (the target moves rigidly with F_r)

    def reset(self, g_or: np.ndarray, g_om: np.ndarray, xi: float) -> None:
        """Place the reference g_or and the robot g_om (poses in F_o; m, m, rad; the target follows: g_tr fixed) and
        the pan angle xi [rad]; t = 0."""
        ...

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold commands: forward speed v1 [m/s], yaw rate v2 [rad/s], pan rate v_xi [rad/s]."""
        ...

    def advance(self, dt: float) -> None:
        """Integrate dt [s] under the held commands; the reference moves with ``motion``."""
        ...

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """Move the robot to g_om (F_m in F_o; m, m, rad) and the pan joint to xi [rad] instantly (calibration with
        ground-truth displacements)."""
        ...

    def xi(self) -> float:
        """Measured pan angle [rad] (what the robot's encoder reads)."""
        ...

    def odometry(self) -> np.ndarray:
        """Robot pose F_m in F_o (m, m, rad) dead-reckoned from the wheels (the kinematic world returns the truth)."""
        ...

    def g_om(self) -> np.ndarray:
        """True robot pose F_m in F_o, (x [m], y [m], theta [rad]) (metrics only)."""
        ...

    def g_or(self) -> np.ndarray:
        """True reference pose F_r in F_o, (x [m], y [m], theta [rad]) (metrics only)."""
        ...

    def g_ts(self) -> np.ndarray:
        """True camera pose F_s in the target frame F_t (m, m, rad) (the analytic sensor, metrics)."""
        ...

    def warnings(self) -> Mapping[str, int]:
        """Simulator warnings since the last reset, name -> count (empty when clean)."""
        ...

    def command_limits(self) -> CommandLimits | None:
        """The robot's actuator limits (the controller's default saturation), or None when unlimited."""
        ...

    def close(self) -> None:
        """Free what the world holds (a renderer's GL context); the world stays usable."""
        ...


class Camera(Protocol):
    """A sensor delivering the signal s = (l, m, r) in ``units`` (``metric``: Y/X; ``pixels``: image columns)."""

    intr: Intrinsics  #: the image: width, height [px], horizontal field of view [deg]
    units: str  #: ``metric`` (s = Y/X in F_s) or ``pixels`` (s = image columns u [px])

    def measure(self, world: World) -> Measurement:
        """One frame of ``world``: signal, validity per point, pixels (and the image where rendered)."""
        ...


class Estimator(Protocol):
    """g_hat = psi(s, xi) (section IV-A) from what the robot measures; raises EstimationError when it cannot."""

    def estimate(self, s: np.ndarray, xi: float) -> np.ndarray:
        """Estimated tracking error g_hat of g = g_rm, (x [m], y [m], theta [rad]), from the signal ``s`` (scenario
        units) and the measured pan angle ``xi`` [rad]."""
        ...


@runtime_checkable
class OracleEstimator(Protocol):
    """An estimator that is handed the true tracking error: ideal runs only (Proposition III.1)."""

    oracle: Literal[True]  #: says, in the type, that the estimator is handed the truth

    def estimate_true(self, g: np.ndarray) -> np.ndarray:
        """g_hat from the true g = g_rm, the robot F_m in the reference F_r (m, m, rad)."""
        ...


class Controller(Protocol):
    """The feedback on the platform: (v1, v2) from g_hat, with its own internal state (e.g. alpha)."""

    def step(self, g_hat: np.ndarray, dt: float, c_r: np.ndarray | None = None) -> ControlOutput:
        """The command for this step from g_hat (F_m in F_r; m, m, rad); advances the internal state over dt [s].
        ``c_r``: the reference's body velocity in F_r (m/s, m/s, rad/s) as feed-forward, or None."""
        ...

    def theory(self) -> Mapping[str, float]:
        """What the theory says before the run: at least ``eps_f`` and ``k`` (NaN where unknown)."""
        ...


class PanControl(Protocol):
    """The pan camera's command v_xi [rad/s]."""

    def step(self, s: np.ndarray, xi: float, v2: float) -> float:
        """v_xi from the signal (scenario units), the pan angle [rad] and the platform's yaw rate v2 [rad/s]."""
        ...
