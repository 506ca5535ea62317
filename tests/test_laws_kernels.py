"""tfservo.laws.kernels.marker_detected (the kinematic camera's "would the detector see this marker") against the image
of a sphere computed from first principles: a pixel sees the sphere when its ray is within asin(R / D) of the
direction to the centre, rasterised on a 0.01 px grid. Its area, left and right edges and vertical half-height
decide detection against the area limit and the border on each side."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tfservo.laws import kernels

FX, R = 320.0, 0.03  # the paper geometry's focal length [px] (640 px, 90 deg) and the model's marker radius [m]


def _sphere_image(X, Y, step=0.01):
    """The exact image of a sphere of radius R centred at (X, Y, 0) [m] in F_s (X forward, Y left, Z up), optical
    centre at pixel (0, 0), u = -f_x Y / X: (area [px^2], leftmost u, rightmost u, largest |v|) of the pixels
    whose ray meets the sphere, on a grid of ``step`` px (each extent to step / 2)."""
    D = math.hypot(X, Y)
    b = FX * R / math.sqrt(X * X - R * R)
    uc, half_u = -FX * Y / X, 1.6 * b * math.hypot(1.0, Y / X) + 2.0
    us = np.arange(uc - half_u, uc + half_u, step)
    vs = np.arange(-1.6 * b - 2.0, 1.6 * b + 2.0, step)
    U, V = np.meshgrid(us, vs)
    rays = np.stack([np.ones_like(U), -U / FX, -V / FX], -1)
    cos_to_centre = rays @ np.array([X, Y, 0.0]) / (D * np.linalg.norm(rays, axis=-1))
    hit = cos_to_centre >= math.cos(math.asin(R / D))
    cols, rows = hit.any(0), hit.any(1)
    return hit.sum() * step * step, us[cols].min() - step / 2, us[cols].max() + step / 2, np.abs(vs[rows]).max()


def _detected(X, Y, width, height, min_area, border):
    return bool(kernels.marker_detected(kernels.SCALAR, X, Y, FX, width, height, R, min_area, border))


#: Marker images 1 to 5 px in radius, on the axis and 30 deg off it either side (the sphere's image is longer
#: along u off the axis). The kernel's first-order ellipse (centred on the centre's projection) has its edges
#: within |u_c| (R / D)^2 / cos^2(bearing) <= 0.05 px of the exact image here: the margins below are 0.1 px on
#: the edges and 2 % on the area (the grid's error on a 3 px^2 image is under 1 %).
CASES = [(9.8, 0.0), (2.0, 0.0), (2.0, 1.2), (4.0, -2.4), (6.0, 0.8)]
EDGE_PX, AREA_FRAC = 0.1, 0.02


@pytest.mark.parametrize("X, Y", CASES)
def test_marker_detected_is_the_sphere_image_against_each_limit(X, Y):
    """Detected exactly when the sphere's image covers at least the area limit and stays the border inside the
    image on the left, right, top and bottom: each limit moved across the exact image's value flips the answer
    (the others slack)."""
    area, left, right, v_half = _sphere_image(X, Y)
    W, H = 2.0 * (max(abs(left), abs(right)) + 20.0), 2.0 * (v_half + 20.0)  # centred, everything slack
    assert _detected(X, Y, W, H, area * (1 - AREA_FRAC), 1.0)
    assert not _detected(X, Y, W, H, area * (1 + AREA_FRAC), 1.0)
    left_gap, right_gap = W / 2 + left, W / 2 - right  # distances to the image's left and right borders [px]
    assert _detected(X, Y, W, H, 1.0, min(left_gap, right_gap) - EDGE_PX)
    assert not _detected(X, Y, W, H, 1.0, min(left_gap, right_gap) + EDGE_PX)
    # the left border alone: the image's centre column moved so the marker sits near the left edge
    for shift, want in ((EDGE_PX, True), (-EDGE_PX, False)):
        w_left = 2.0 * (1.0 - left + shift)  # a width whose centre column puts the left edge 1 px + shift in
        if w_left / 2 - right > 1.0:  # the right edge then within the image
            assert _detected(X, Y, w_left, H, 1.0, 1.0) is want, (shift, w_left)
    for shift, want in ((EDGE_PX, True), (-EDGE_PX, False)):  # the right border alone
        w_right = 2.0 * (right + 1.0 + shift)
        if w_right / 2 + left > 1.0:
            assert _detected(X, Y, w_right, H, 1.0, 1.0) is want, (shift, w_right)
    for shift, want in ((EDGE_PX, True), (-EDGE_PX, False)):  # top and bottom: the height about the centre row
        assert _detected(X, Y, W, 2.0 * (v_half + 1.0 + shift), 1.0, 1.0) is want, shift


def test_a_marker_behind_or_at_the_lens_is_not_detected():
    """Only a sphere wholly in front of the optical centre (X > R) has an image."""
    assert not _detected(-2.0, 0.0, 640, 480, 1.0, 1.0)
    assert not _detected(0.5 * R, 0.0, 640, 480, 1.0, 1.0)
    assert _detected(2.0, 0.0, 640, 480, 1.0, 1.0)


@pytest.mark.parametrize("X", [0.1, 0.2, 0.5])
def test_a_near_marker_on_the_axis_images_as_its_angular_radius(X):
    """On the optical axis the sphere's image is a disk of radius f_x tan(asin(R / X)) (the cone of rays tangent
    to it): detected exactly when its area pi r^2 reaches the limit (markers 0.1 to 0.5 m away, where R / X is
    not small: 18 to 200 px in radius)."""
    r = FX * math.tan(math.asin(R / X))
    area = math.pi * r * r
    W = H = 2.0 * (r + 20.0)
    assert _detected(X, 0.0, W, H, area * (1 - 1e-6), 1.0)
    assert not _detected(X, 0.0, W, H, area * (1 + 1e-6), 1.0)
    assert _detected(X, 0.0, W, 2.0 * (r + 1.0) + 1e-6, 1.0, 1.0)  # its vertical extent: r
    assert not _detected(X, 0.0, W, 2.0 * (r + 1.0) - 1e-6, 1.0, 1.0)


def test_a_solve_that_fails_on_arithmetic_keeps_its_start():
    """``model_based`` with SCALAR: a warm start where a target point lies exactly abeam of the camera (X = 0 in
    F_s: phi_s = Y / X divides by zero) fails, not converged, and returns the warm start unchanged (the docstring:
    an arithmetic error is a failure, as the non-finite value it makes with VECTOR is)."""
    g0 = (0.3, -0.2, 0.0)  # the camera at (0.3, -0.2) in F_t facing +x (g_tr = identity, no mount offset)
    model = kernels.SensorModel(points=((0.3, 0.05), (1.3, -0.2), (1.0, -0.5)), g_tr=(0.0, 0.0, 0.0), d=0.0,
                                lateral=0.0)  # fmt: skip  # L at X = 0.3 - 0.3 = 0 exactly
    g, ok = kernels.model_based(kernels.SCALAR, model, (0.1, 0.0, -0.1), 0.0, g0, 10, 1e-10)
    assert not ok
    assert tuple(g) == g0


@pytest.mark.parametrize("bad", [0, 1, 2])
def test_a_member_with_a_non_finite_signal_keeps_its_start(bad):
    """VECTOR, 20 members (arrays, not the scalar tail): a member whose signal has a NaN in component ``bad`` has a
    non-finite residual there and stops at once, not converged, keeping its warm start (the docstring: a member
    that stops keeps its g); the others converge to their poses."""
    from tfservo.laws import sensor

    geom = sensor.Geometry()
    model = kernels.SensorModel.of(geom)
    rng = np.random.default_rng(bad)
    g_true = rng.uniform([-0.5, -0.3, -0.2], [0.5, 0.3, 0.2], (20, 3))
    xi = rng.uniform(-0.2, 0.2, 20)
    s = sensor.phi_s(g_true, xi, geom)
    s[3, bad] = math.nan
    start = g_true + rng.normal(0.0, 0.01, (20, 3))
    g, ok = kernels.model_based(kernels.VECTOR, model, tuple(s.T), xi, tuple(start.T), 30, 1e-10)
    g = np.array(g).T
    assert not ok[3] and ok[np.arange(20) != 3].all()
    assert np.array_equal(g[3], start[3])
    np.testing.assert_allclose(g[np.arange(20) != 3], g_true[np.arange(20) != 3], atol=1e-9)
