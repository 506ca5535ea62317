"""Camera model phi / phi_s (section V): OpenCV oracle, analytic Jacobians against finite differences."""

import cv2
import numpy as np
import pytest
from conftest import assert_close
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tfservo.core.types import Intrinsics
from tfservo.laws import sensor

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)
pose = st.tuples(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), st.floats(-0.5, 0.5))


def test_reference_signal():
    """At g = 0, xi = 0 the camera is 2.5 - 0.51 = 1.99 m from L and R: s* = (a/1.99, 0, -a/1.99)."""
    assert_close(sensor.phi_s(np.zeros(3), 0.0, GEOM), [0.25 / 1.99, 0.0, -0.25 / 1.99], "exact")
    # L is left of the optical axis: positive metric signal, image column left of centre
    assert INTR.to_pixels(0.25 / 1.99) < INTR.cx


@settings(max_examples=100)
@given(pose, st.floats(-0.6, 0.6))
def test_agrees_with_opencv_projectPoints(g, xi):
    """Independent oracle: OpenCV's pinhole (x right, y down, z forward) with the 3-D points at camera height."""
    g_ts = GEOM.g_ts(np.array(g), xi)
    # camera pose in the target frame as a 3-D rigid transform: columns = camera axes (x_cv, y_cv, z_cv) in F_t
    th = g_ts[2]
    i_s = np.array([np.cos(th), np.sin(th), 0.0])
    j_s = np.array([-np.sin(th), np.cos(th), 0.0])
    R_t_cv = np.stack([-j_s, [0, 0, -1.0], i_s], 1)  # x_cv = -j_s, y_cv = -z, z_cv = i_s
    o = np.array([g_ts[0], g_ts[1], 0.0])
    R_cv_t = R_t_cv.T
    rvec, _ = cv2.Rodrigues(R_cv_t)
    tvec = -R_cv_t @ o
    pts3 = np.c_[GEOM.points_t, np.zeros(3)]
    uv, _ = cv2.projectPoints(pts3, rvec, tvec, INTR.camera_matrix(), None)
    s = sensor.phi(g_ts, GEOM.points_t)
    assert_close(INTR.to_pixels(s), uv[:, 0, 0], 1e-7, "u = c_x - f_x s")
    assert_close(uv[:, 0, 1], INTR.cy, 1e-7)


@settings(max_examples=100)
@given(pose, st.floats(-0.6, 0.6))
def test_jacobians_against_finite_differences(g, xi):
    g = np.array(g)
    assume(np.all(sensor.visible(GEOM.g_ts(g, xi), GEOM.points_t, INTR)))  # phi_s is only defined in view
    J_g, J_xi = sensor.jacobians(g, xi, GEOM)
    h = 1e-6
    num_g = np.stack(
        [(sensor.phi_s(g + h * e, xi, GEOM) - sensor.phi_s(g - h * e, xi, GEOM)) / (2 * h) for e in np.eye(3)], -1
    )
    num_xi = (sensor.phi_s(g, xi + h, GEOM) - sensor.phi_s(g, xi - h, GEOM)) / (2 * h)
    assert_close(J_g, num_g, 1e-7)
    assert_close(J_xi, num_xi, 1e-7)


def test_jacobians_with_lateral_mount_and_rotated_reference():
    geom = sensor.Geometry(0.3, 0.2, (-2.0, 0.4, 0.3), 0.45, 0.05)
    g, xi, h = np.array([0.1, -0.2, 0.1]), 0.2, 1e-6
    J_g, J_xi = sensor.jacobians(g, xi, geom)
    num_g = np.stack(
        [(sensor.phi_s(g + h * e, xi, geom) - sensor.phi_s(g - h * e, xi, geom)) / (2 * h) for e in np.eye(3)], -1
    )
    assert_close(J_g, num_g, 1e-7)
    assert_close(J_xi, (sensor.phi_s(g, xi + h, geom) - sensor.phi_s(g, xi - h, geom)) / (2 * h), 1e-7)


def test_batched_phi_s():
    g = np.random.default_rng(0).uniform(-0.3, 0.3, (4, 5, 3))
    s = sensor.phi_s(g, 0.1, GEOM)
    assert s.shape == (4, 5, 3)
    assert_close(s[2, 3], sensor.phi_s(g[2, 3], 0.1, GEOM), "exact")
    J_g, J_xi = sensor.jacobians(g, 0.1, GEOM)
    assert J_g.shape == (4, 5, 3, 3) and J_xi.shape == (4, 5, 3)


@pytest.mark.parametrize(
    "g, expect",
    [
        ((0, 0, 0), [True, True, True]),
        ((0, 0, np.pi), [False, False, False]),  # facing away
        ((0, 0, 0.9), [False, False, False]),
    ],
)  # turned past the 45 deg half-FOV
def test_visibility(g, expect):
    assert sensor.visible(GEOM.g_ts(np.array(g, float), 0.0), GEOM.points_t, INTR).tolist() == expect


def test_visibility_is_the_bearing_within_the_half_fov():
    """A point is visible when in front (X > 0 in F_s) and its bearing |Y / X| is at most tan(fovx / 2) = 1 for a
    90 deg image: the camera at F_t's origin (g_ts = identity, so F_s coordinates are the points'), points near
    and far on both sides of the 45 deg lines, and one behind."""
    g_ts = np.zeros(3)
    near_far = np.array([[0.5, 0.6], [2.0, 1.9], [1.0, -0.99]])  # bearings 1.2 (out), 0.95, 0.99 (in)
    assert sensor.visible(g_ts, near_far, INTR).tolist() == [False, True, True]
    sides = np.array([[3.0, -3.3], [0.2, 0.19], [-1.0, 0.0]])  # 1.1 (out), 0.95 (in, 0.2 m away), behind
    assert sensor.visible(g_ts, sides, INTR).tolist() == [False, True, False]
    narrow = Intrinsics(640, 480, 60.0)  # tan(30 deg) = 0.577
    assert sensor.visible(g_ts, np.array([[2.0, 1.1], [2.0, 1.2], [2.0, -1.1]]), narrow).tolist() == [
        True, False, True,
    ]  # fmt: skip


def test_pan_moves_signal_right():
    """Positive (CCW) pan turns the optical axis left, so the points move right: d m / d xi < 0 (metric)."""
    _, J_xi = sensor.jacobians(np.zeros(3), 0.0, GEOM)
    assert J_xi[1] < 0
    assert_close(J_xi[1], -1.0, "tight")  # M on the axis: d(Y/X)/dxi = -(1 + s^2) = -1
