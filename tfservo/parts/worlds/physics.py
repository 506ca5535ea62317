"""The robot's physical parameters: the scenario's overrides (section ``physics:``) and the resolved values.

The MJCF files ``models/robot.xml`` and ``models/scene.xml`` are the single source of truth for the physical
robot (Menagerie style). A scenario may override some of their values: :class:`PhysicsParams` holds those
overrides, every field None ("the model's value") unless the scenario sets it; ``tfservo.parts.worlds.mujoco_world``
applies the set ones with ``mujoco.MjSpec`` and reads the compiled model back into a :class:`RobotParams`.

This module does not import mujoco, so the scenario schema can validate ``physics:`` without starting a
renderer. SI units throughout: m, kg, s, rad, N m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from pydantic import ConfigDict

#: ``models/scene.xml``'s ``option/timestep`` [s] (tests/test_mujoco_model.py checks it against the compiled
#: model), for limits known before a model is loaded (``limits.max_substeps``)
MJCF_TIMESTEP_S = 0.002


def _check_positive(name: str, value: object, allow_zero: bool = False) -> None:
    """Raise ValueError naming ``physics.<name>`` unless ``value`` is a finite number > 0 (>= 0 if allowed)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value < 0
        or (value == 0 and not allow_zero)
    ):
        kind = "a non-negative" if allow_zero else "a positive"
        raise ValueError(f"physics.{name} must be {kind} number, got {value!r}")


@dataclass(frozen=True)
class PhysicsParams:
    """A scenario's overrides of the robot model (section ``physics:``). SI units: m, kg, s, rad, N m.

    Every field defaults to None, meaning the value in ``models/robot.xml`` / ``models/scene.xml``; a set field
    replaces it through ``mujoco.MjSpec`` when the world is built. Set values must be positive finite numbers
    (``settle_s`` may be 0) and ``marker_radius < camera_height`` when both are set; checks that need the
    model's values (e.g. a camera too low for the robot) run when the world is built, with a ValueError naming
    the ``physics.<field>``.
    """

    __pydantic_config__ = ConfigDict(extra="forbid")  # unknown keys in a scenario's physics: are errors

    timestep: float | None = None
    """Physics step [s] (``option/timestep``), independent of the control and camera rates (default: the MJCF's,
    :data:`MJCF_TIMESTEP_S`)."""
    wheel_radius: float | None = None
    """Wheel radius r [m] (the wheels' contact spheres); also the height of F_m (the axle) above the floor.
    The camera height is kept: the mast follows."""
    track_width: float | None = None
    """Distance between the two wheel contact points [m], along j_m of F_m."""
    wheel_kv: float | None = None
    """Gain of each wheel's velocity loop, torque = kv (omega_cmd - omega) [N m s/rad]."""
    wheel_max_speed: float | None = None
    """Wheel speed command limit [rad/s] (the wheel motors' ctrlrange); both wheels are scaled together to keep
    the path curvature."""
    wheel_max_torque: float | None = None
    """Wheel motor torque limit [N m] (the wheel motors' forcerange)."""
    wheel_friction: float | None = None
    """Sliding friction coefficient tyre/floor [-] (the wheels' contact priority makes it the contact's)."""
    pan_kp: float | None = None
    """Pan servo stiffness on the integrated setpoint xi_ref = int v_xi dt [N m/rad]."""
    pan_kv: float | None = None
    """Pan servo damping [N m s/rad]."""
    pan_max_speed: float | None = None
    """Pan rate command limit ``|v_xi|`` [rad/s] (the pan servo's ctrlrange)."""
    pan_range: float | None = None
    """Pan angle limit ``|xi|`` [rad] (the servo's setpoint clamp, actrange); the joint stop keeps the model's margin
    beyond it."""
    pan_max_torque: float | None = None
    """Pan motor torque limit [N m] (the pan servo's forcerange)."""
    camera_height: float | None = None
    """Height of the optical centre above the floor [m]; the markers are placed at this height."""
    marker_radius: float | None = None
    """Radius of the marker spheres [m]: the old name of ``target.marker_radius`` (used when that is not set)."""
    settle_s: float | None = None
    """Simulated time [s] used once, at construction, to find the robot's resting height and tilt on the
    floor; every reset/teleport then places the robot in that rest state (no settling transient at t = 0).
    Not a model parameter: None means the world's default (``mujoco_world.SETTLE_S``)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                _check_positive(f.name, value, allow_zero=f.name == "settle_s")
        if self.marker_radius is not None and self.camera_height is not None:
            if self.marker_radius >= self.camera_height:
                raise ValueError("physics.marker_radius must be smaller than physics.camera_height")

    def overrides(self) -> dict[str, float]:
        """The fields the scenario set, name -> value (units as the fields)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def coerce(cls, value: PhysicsParams | Mapping[str, Any] | None) -> PhysicsParams:
        """Accept an instance, a mapping of field -> value (None: the model's value; unknown keys are errors),
        or None (no overrides)."""
        if value is None:
            return cls()
        if isinstance(value, PhysicsParams):
            return value
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(f"unknown physics setting(s): {', '.join(unknown)}")
        out: dict[str, float | None] = {}
        for k, v in value.items():
            if v is not None:
                _check_positive(k, v, allow_zero=k == "settle_s")  # before float(): "abc", True are errors
            out[k] = None if v is None else float(v)
        return cls(**out)


@dataclass(frozen=True)
class RobotParams:
    """The robot's physical parameters as the simulation uses them: read from the compiled MuJoCo model (the
    MJCF files with the scenario's :class:`PhysicsParams` applied). SI units; frames as in docs/design.rst."""

    timestep: float
    """Physics step [s] (``model.opt.timestep``)."""
    wheel_radius: float
    """Wheel radius r [m] (size of geom ``wheel_left_collision``)."""
    track_width: float
    """Distance between the wheel contact points [m] (y of body ``wheel_left`` minus y of ``wheel_right`` in
    F_m)."""
    wheel_kv: float
    """Wheel velocity-loop gain [N m s/rad] (gain of actuator ``wheel_left_motor``)."""
    wheel_max_speed: float
    """Wheel speed command limit [rad/s] (ctrlrange of the wheel motors)."""
    wheel_max_torque: float
    """Wheel motor torque limit [N m] (forcerange of the wheel motors)."""
    wheel_friction: float
    """Sliding friction coefficient tyre/floor [-] (geom ``wheel_left_collision``)."""
    pan_kp: float
    """Pan servo stiffness [N m/rad] (actuator ``pan_servo``)."""
    pan_kv: float
    """Pan servo damping [N m s/rad] (actuator ``pan_servo``)."""
    pan_max_speed: float
    """Pan rate command limit [rad/s] (ctrlrange of ``pan_servo``)."""
    pan_range: float
    """Pan angle limit ``|xi|`` [rad] (actrange of ``pan_servo``, the setpoint clamp)."""
    pan_max_torque: float
    """Pan motor torque limit [N m] (forcerange of ``pan_servo``)."""
    camera_height: float
    """Height of the optical centre above the floor [m] (custom numeric ``camera_height``)."""
    marker_radius: float
    """Radius of the target's marker spheres [m] (geom ``marker_M``)."""
    mass: float
    """Total mass of the robot [kg] (subtree of body ``base``)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"robot model: {f.name} must be a positive number, got {value!r}")
