"""What every backend shares: the World protocol (defined in :mod:`tfservo.core.interfaces`) and the robot's limits.

Nothing upstream of a World knows which backend runs. True poses are exposed for metrics and for the sensor
model only, never to the controller.
"""

from __future__ import annotations

from dataclasses import dataclass

from tfservo.core.interfaces import World

__all__ = ["CommandLimits", "World"]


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
