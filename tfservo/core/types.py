"""The value types the parts exchange, at the bottom of the house with the protocols (:mod:`tfservo.core.interfaces`).

Plain data, no behaviour beyond unit conversions: the image's intrinsics, a camera frame (:class:`Measurement`), a
controller's command (:class:`ControlOutput`), an interval of a motion script (:class:`Segment`), a robot's actuator
limits (:class:`CommandLimits`) and one step of a run (:class:`Step`, a row of the trajectory). This module imports
nothing of tfservo. Units: m, rad, s, px; poses are SE(2) arrays (x, y, theta) named by their frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: A constant body velocity (v_x [m/s], v_y [m/s], omega [rad/s]).
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the horizontal image axis (the only one the planar signal uses)."""

    width: int  #: image width [px]
    height: int  #: image height [px]
    fovx_deg: float  #: horizontal field of view [deg]

    @property
    def fx(self) -> float:
        """Focal length in pixels: (width / 2) / tan(fovx / 2)."""
        return 0.5 * self.width / np.tan(np.deg2rad(self.fovx_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Square pixels: fy = fx."""
        return self.fx

    @property
    def cx(self) -> float:
        """Principal point column, pixel centres at integer + 0.5 (image centre)."""
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        """Principal point row [px] (image centre)."""
        return 0.5 * self.height

    @property
    def half_fov_tan(self) -> float:
        """tan(fovx / 2): the largest ``|Y/X|`` a point inside the horizontal field of view has."""
        return np.tan(np.deg2rad(self.fovx_deg) / 2.0)

    def to_pixels(self, s_metric: ArrayLike) -> np.ndarray:
        """u = c_x - f_x * s (image column)."""
        return self.cx - self.fx * np.asarray(s_metric, dtype=float)

    def to_metric(self, u_px: ArrayLike) -> np.ndarray:
        """s = (c_x - u) / f_x: image columns [px] to the metric signal Y/X (the inverse of :meth:`to_pixels`)."""
        return (self.cx - np.asarray(u_px, dtype=float)) / self.fx

    def camera_matrix(self) -> np.ndarray:
        """OpenCV camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Measurement:
    """One frame: signal s = (l, m, r) in scenario units, per-point validity, pixels (u, v) of each point."""

    s: np.ndarray  #: (3,) metric (Y/X in F_s, dimensionless) or pixel columns u [px], per ``units``
    valid: np.ndarray  #: (3,) bool
    px: np.ndarray  #: (3, 2) detected (u, v) [px], NaN where invalid
    image: np.ndarray | None = None  #: H x W x 3 uint8 where rendered
    true_px: np.ndarray | None = None  #: (3, 2) exact projection from the true pose [px], for the detection error
    detected_px: np.ndarray | None = None  #: (3, 2) what the image processing found [px], before injected noise

    @property
    def all_valid(self) -> bool:
        """Whether all three points L, M, R are valid in this frame (only then is ``s`` used)."""
        return bool(np.all(self.valid))


@dataclass(slots=True)
class ControlOutput:
    """One step's command: v1 [m/s], v2 [rad/s], alpha_dot [rad/s]; z_hat and alpha as used; saturated or not."""

    v1: float  #: forward speed along i_m [m/s]
    v2: float  #: yaw rate [rad/s]
    alpha_dot: float  #: rate of the transverse-function state alpha [rad/s]
    z_hat: np.ndarray  #: z_hat = g_hat f(alpha)^-1 (x [m], y [m], theta [rad])
    alpha: float  #: the transverse-function state this command was computed with [rad]
    saturated: bool  #: whether the command was scaled down to the limits


@dataclass(frozen=True)
class Segment:
    """A time interval [t0, t1) [s] of a motion script; ``c_r`` its constant body velocity, or None if it varies."""

    t0: float  #: start [s]
    t1: float  #: end [s] (excluded)
    c_r: Vec3 | None  #: the constant body velocity of F_r in F_r (m/s, m/s, rad/s), None if it varies
    label: str = ""  #: a description, for a varying c_r

    def describe(self) -> str:
        """'c_r = (vx, vy, omega)' or the label, for figures and recordings."""
        if self.c_r is not None:
            return "c_r = (" + ", ".join(f"{c:g}" for c in self.c_r) + ")"
        return self.label


@dataclass(frozen=True)
class CommandLimits:
    """Actuator limits of a differential-drive robot, for the controller's saturation of (v1, v2, v_xi).

    The wheel speeds are omega_R,L = (v1 +- v2 track / 2) / r, each limited to ``wheel_max_speed``; so the
    admissible (v1, v2) form the diamond ``|v1| / v1_max + |v2| / v2_max <= 1``. v1 is along i_m of F_m, v2 the yaw
    rate about the vertical, v_xi the pan rate (counter-clockwise positive).
    """

    wheel_radius: float
    """Wheel radius r [m]."""
    track_width: float
    """Distance between the two wheel contact points [m]."""
    wheel_max_speed: float
    """Largest wheel speed command ``|omega|`` [rad/s], either wheel."""
    pan_max_speed: float
    """Largest pan rate command ``|v_xi|`` [rad/s]."""

    @property
    def v1_max(self) -> float:
        """Largest longitudinal speed ``|v1|`` = r omega_max [m/s] (reached with v2 = 0)."""
        return self.wheel_radius * self.wheel_max_speed

    @property
    def v2_max(self) -> float:
        """Largest yaw rate ``|v2|`` = 2 r omega_max / track [rad/s] (reached with v1 = 0, a spot turn)."""
        return 2.0 * self.wheel_radius * self.wheel_max_speed / self.track_width


@dataclass(slots=True)
class Step:
    """One control step at time ``t`` [s] (a row of the trajectory; frames as in docs/design.rst)."""

    i: int  #: step index, t = i dt
    t: float  #: time [s]
    g: np.ndarray  #: true tracking error g = g_rm, the robot F_m in the reference F_r (x [m], y [m], theta [rad])
    g_hat: np.ndarray  #: the estimator's g_hat, same frames and units
    z_hat: np.ndarray  #: z_hat = g_hat f(alpha)^-1 (m, m, rad)
    alpha: float  #: the transverse-function state the command was computed with [rad]
    xi: float  #: measured pan angle [rad]
    v1: float  #: forward speed command [m/s]
    v2: float  #: yaw rate command [rad/s]
    v_xi: float  #: pan rate command [rad/s]
    s: np.ndarray  #: signal (l, m, r) held at t, scenario units
    g_om: np.ndarray  #: true robot pose F_m in the world F_o (m, m, rad)
    g_or: np.ndarray  #: reference pose F_r in the world F_o (m, m, rad)
    est_error: float  #: estimation error ||g g_hat^-1|| (SE(2) norm, m and rad)
    n_valid: int  #: points valid in the latest frame
    saturated: bool  #: whether the command was scaled down to the limits
    frame: Measurement | None  #: the camera frame taken at this step, if any
    values: tuple[float, ...]  #: the trajectory row (COLUMNS order)

    def row(self) -> tuple[float, ...]:
        """Values in :data:`tfservo.runner.trajectory.COLUMNS` order."""
        return self.values
