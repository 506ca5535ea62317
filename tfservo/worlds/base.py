"""The interface every backend implements. Nothing upstream of a World knows which backend runs.

A World owns the physics of the robot, the pan joint and the moving reference/target. The runner drives it:
``apply`` holds the commands (zero-order hold), ``advance`` integrates for ``dt`` seconds. True poses are exposed
for metrics and for the sensor model only, never to the controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .. import se2


@dataclass(frozen=True)
class Segment:
    """Constant reference body velocity c_r = (v_x, v_y, omega) on [t0, t1)."""

    t0: float
    t1: float
    c_r: tuple[float, float, float]


@dataclass(frozen=True)
class MotionProfile:
    """Piecewise-constant c_r(t); after the last segment c_r = 0."""

    segments: tuple[Segment, ...] = field(default_factory=tuple)

    @classmethod
    def from_untils(cls, items: list[tuple[float, tuple[float, float, float]]]) -> MotionProfile:
        segs, t0 = [], 0.0
        for until, c_r in items:
            segs.append(Segment(t0, float(until), tuple(float(c) for c in c_r)))
            t0 = float(until)
        return cls(tuple(segs))

    def c_r(self, t: float) -> np.ndarray:
        for s in self.segments:
            if s.t0 <= t < s.t1:
                return np.asarray(s.c_r, dtype=float)
        return np.zeros(3)

    def breakpoints(self) -> list[float]:
        return sorted({s.t0 for s in self.segments} | {s.t1 for s in self.segments})

    def cr_max(self) -> float:
        """||c_r||_max over the script (Proposition IV.1), with the norm of DESIGN.md."""
        return max([float(np.linalg.norm(s.c_r)) for s in self.segments] + [0.0])

    def integrate(self, g_or: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Exact g_or(t + dt) = g_or(t) prod exp(dt_i c_r,i), splitting at segment boundaries."""
        cuts = [t] + [b for b in self.breakpoints() if t < b < t + dt] + [t + dt]
        for ta, tb in zip(cuts[:-1], cuts[1:], strict=True):
            c_r = self.c_r(0.5 * (ta + tb))
            g_or = se2.compose(g_or, se2.exp((tb - ta) * c_r))
        return g_or


class World(Protocol):
    """One robot with a pan camera and one moving target. Angles rad, lengths m, times s."""

    t: float

    def reset(self, g_or: np.ndarray, g_om: np.ndarray, xi: float) -> None:
        """Place the reference (hence the target, rigidly: g_tr fixed), the robot, the pan angle; t = 0."""

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold commands: longitudinal speed v1 [m/s], yaw rate v2 [rad/s], pan rate v_xi [rad/s]."""

    def advance(self, dt: float) -> None:
        """Integrate dt seconds; the reference moves with the scenario's c_r(t)."""

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """Move the robot and the pan joint instantly (calibration with ground-truth displacements)."""

    def g_om(self) -> np.ndarray:
        """True robot pose F_m in F_o."""

    def g_or(self) -> np.ndarray:
        """True reference pose F_r in F_o."""

    def xi(self) -> float:
        """Measured pan angle."""

    def odometry(self) -> np.ndarray:
        """Robot pose in F_o as dead-reckoned from the wheels (the kinematic world returns the truth)."""
