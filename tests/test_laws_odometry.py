"""The MuJoCo world's wheel odometry against an independent oracle: each physics step's encoder increments
(dl, dr) [rad] give the arc ds = r (dl + dr) / 2, dth = r (dr - dl) / track, composed as the matrix exponential
H <- H expm(hat(ds, 0, dth)) (eqs. 3-4 for a constant body velocity over the step)."""

from __future__ import annotations

import math

import numpy as np
from conftest import assert_close
from scipy.linalg import expm

from tfservo.core.types import Intrinsics
from tfservo.laws.sensor import Geometry
from tfservo.parts.motion import STILL
from tfservo.parts.worlds.mujoco_world import MujocoWorld


def H(g):
    x, y, t = g
    return np.array([[math.cos(t), -math.sin(t), x], [math.sin(t), math.cos(t), y], [0.0, 0.0, 1.0]])


def test_wheel_odometry_is_the_exact_arc_of_each_steps_encoder_increments():
    w = MujocoWorld(Geometry(), Intrinsics(640, 480, 90.0), STILL, render=False)
    try:
        w.reset(np.zeros(3), np.array([0.3, -0.2, 0.5]), 0.0)
        h, r, track = w.model.opt.timestep, w.params.wheel_radius, w.params.track_width
        H_odom = H(w.odometry())
        prev = w._wheel_angles()
        for v1, v2, steps in ((0.4, 0.9, 150), (-0.2, -1.5, 150), (0.0, 0.0, 50)):
            w.apply(v1, v2, 0.0)
            for _ in range(steps):
                t0 = w.data.time
                w.advance(h)
                assert abs(w.data.time - t0 - h) < 1e-12  # one physics step per call
                cur = w._wheel_angles()
                dl, dr = cur[0] - prev[0], cur[1] - prev[1]
                prev = cur
                ds, dth = 0.5 * r * (dl + dr), r * (dr - dl) / track
                H_odom = H_odom @ expm(np.array([[0.0, -dth, ds], [dth, 0.0, 0.0], [0.0, 0.0, 0.0]]))
        odom = w.odometry()
        assert_close(H(odom), H_odom, 1e-12)
        # the robot moved and turned both ways, and the odometry follows the truth up to the wheels' slip
        g = w.g_om()
        assert np.linalg.norm(odom[:2] - [0.3, -0.2]) > 0.05
        assert np.linalg.norm(odom[:2] - g[:2]) < 0.05
    finally:
        w.close()
