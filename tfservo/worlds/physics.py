"""Settings of the MuJoCo backend (scenario section ``physics:``), kept free of the mujoco import so the
scenario schema can validate them without starting a renderer."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from pydantic import ConfigDict


@dataclass(frozen=True)
class PhysicsParams:
    """Settings of the MuJoCo backend (scenario section ``physics:``). SI units: m, kg, s, rad, N m."""

    __pydantic_config__ = ConfigDict(extra="forbid")  # unknown keys in a scenario's physics: are errors

    timestep: float = 0.002
    """Physics step [s], independent of the control and camera rates."""
    wheel_radius: float = 0.10
    """Wheel radius r [m]; also the height of F_m (the axle) above the floor."""
    track_width: float = 0.40
    """Distance between the two wheel contact points [m]."""
    wheel_kv: float = 40.0
    """Gain of each wheel's velocity loop, torque = kv (omega_cmd - omega) [N m s/rad]."""
    wheel_max_speed: float = 20.0
    """Wheel speed command limit [rad/s]; both wheels are scaled together to keep the path curvature."""
    wheel_max_torque: float = 5.0
    """Wheel motor torque limit [N m]."""
    wheel_friction: float = 1.0
    """Sliding friction coefficient tyre/floor [-]."""
    pan_kp: float = 10.0
    """Pan servo stiffness on the integrated setpoint xi_ref = int v_xi dt [N m/rad]."""
    pan_kv: float = 0.25
    """Pan servo damping [N m s/rad] (about critical for the pan inertia)."""
    pan_max_speed: float = 3.0
    """Pan rate command limit |v_xi| [rad/s]."""
    pan_range: float = 2.8
    """Pan angle limit |xi| [rad] (setpoint clamp; the joint stop is 0.05 rad further)."""
    pan_max_torque: float = 2.0
    """Pan motor torque limit [N m]."""
    camera_height: float = 0.45
    """Height of the optical centre above the floor [m]; the markers are placed at this height."""
    marker_radius: float = 0.025
    """Radius of the marker spheres [m]; small, since a sphere's image centroid is not its centre's image."""
    settle_s: float = 0.5
    """Simulated time [s] used once, at construction, to find the robot's resting height and tilt on the
    floor; every reset/teleport then places the robot in that rest state (no settling transient at t = 0)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, int | float) and math.isfinite(value)
            if not ok or value < 0 or (value == 0 and f.name != "settle_s"):
                raise ValueError(f"physics.{f.name} must be a positive number, got {value!r}")
        if self.marker_radius >= self.camera_height:
            raise ValueError("physics.marker_radius must be smaller than physics.camera_height")

    @classmethod
    def coerce(cls, value: PhysicsParams | Mapping[str, Any] | None) -> PhysicsParams:
        """Accept an instance, a mapping of field -> value (unknown keys are errors), or None (defaults)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(f"unknown physics setting(s): {', '.join(unknown)}")
        return cls(**{k: float(v) for k, v in value.items()})
