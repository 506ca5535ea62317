"""Marker detection: synthetic blobs first (sub-pixel accuracy, invalid cases), then the rendered MuJoCo
camera against the exact projection (camprojection sensor, and the analytic phi)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts.motion import STILL
from tfservo.parts.vision import DetectorParams, detect_markers
from tfservo.parts.worlds import gl
from tfservo.parts.worlds.mujoco_world import MujocoWorld

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)
# Tolerances, defined once (issue: median < 0.3 px, max < 1 px over the standard poses).
RENDER_MEDIAN_PX, RENDER_MAX_PX = 0.3, 1.0
SYNTH_MAX_PX = 0.05  # exact-coverage synthetic disks
PROJECTION_PX = 0.02  # camprojection (3-D, resting tilt) vs the planar analytic phi


def _disk_image(h, w, blobs, supersample=8):
    """RGB uint8 with anti-aliased disks: blobs = [(channel, u, v, radius, cut_u or None)], coverage exact to
    1/supersample^2. ``cut_u`` hides the part of the disk right of that column (partial occlusion)."""
    ys, xs = np.mgrid[0 : h * supersample, 0 : w * supersample]
    x, y = (xs + 0.5) / supersample, (ys + 0.5) / supersample
    img = np.full((h, w, 3), 90, np.uint8)  # neutral grey background
    for channel, u, v, radius, cut in blobs:
        inside = (x - u) ** 2 + (y - v) ** 2 <= radius**2
        if cut is not None:
            inside &= x < cut
        cov = inside.reshape(h, supersample, w, supersample).mean((1, 3))
        colour = np.zeros(3)
        colour[channel] = 255.0
        img[:] = np.round(cov[..., None] * colour + (1.0 - cov[..., None]) * img).astype(np.uint8)
    return img


def test_synthetic_subpixel_centroids_and_labels(rng):
    for _ in range(10):
        centres = np.array([[25.0, 40.0], [50.0, 30.0], [75.0, 45.0]]) + rng.uniform(-5.0, 5.0, (3, 2))
        radius = rng.uniform(1.8, 6.0)
        img = _disk_image(80, 100, [(c, *centres[c], radius, None) for c in range(3)])
        det = detect_markers(img)
        assert det.valid.all()
        assert_close(det.uv, centres, SYNTH_MAX_PX, "L red, M green, R blue")


@pytest.mark.parametrize(
    "blobs, why",
    [
        ([], "absent"),
        ([(0, 1.5, 40.0, 3.0, None)], "clipped at the left border"),
        ([(0, 50.0, 78.5, 3.0, None)], "clipped at the bottom border"),
        ([(0, 50.0, 40.0, 4.0, 50.0)], "half occluded"),
        ([(0, 50.0, 40.0, 0.8, None)], "too small"),
        ([(0, 30.0, 40.0, 3.0, None), (0, 70.0, 40.0, 3.0, None)], "two blobs"),
    ],
)
def test_synthetic_invalid_cases(blobs, why):
    det = detect_markers(_disk_image(80, 100, blobs))
    assert not det.valid[0], why
    assert np.isnan(det.u[0]) and np.isnan(det.v[0])


def test_small_blobs_skip_the_shape_tests_but_not_touching_another_marker():
    """Blobs of a few pixels have no reliable shape (the shape tests would reject most 1.2-2 px disks): they are
    accepted, unless they touch another marker's blob, where one may be partly behind the other."""
    apart = _disk_image(80, 100, [(1, 40.3, 40.6, 1.4, None), (2, 60.0, 40.0, 1.9, None)])
    det = detect_markers(apart)
    assert det.valid[1:].all()
    assert_close(det.uv[1:], [[40.3, 40.6], [60.0, 40.0]], 0.15, "small disks")
    behind = _disk_image(80, 100, [(1, 50.0, 40.0, 1.8, 50.9), (2, 52.6, 40.0, 1.8, None)])  # M's right part hidden
    det = detect_markers(behind)
    assert not det.valid[1] and not det.valid[2], "touching small blobs: either may be partly hidden"
    assert det.area_px[1] > 3.0  # found, and large enough to pass the area test: refused for touching only


def test_rejects_bad_images():
    with pytest.raises(ValueError, match="RGB"):
        detect_markers(np.zeros((10, 10), np.uint8))


# ---------------------------------------------------------------------------------------------- rendered
@pytest.fixture(scope="module")
def world() -> MujocoWorld:
    try:
        gl.configure(strict=True)
    except gl.GLBackendError as err:  # no GL on this machine: say why instead of failing obscurely
        pytest.skip(str(err))
    w = MujocoWorld(GEOM, INTR, STILL, {"settle_s": 0.2}, render=True)
    yield w
    w.close()


def _pan_towards_m(g: np.ndarray, offset: float) -> float:
    """Pan angle putting M at ``offset`` rad left of the optical axis for tracking error g."""
    mount = se2.compose(se2.compose(np.asarray(GEOM.g_tr), g), np.array([GEOM.d, GEOM.lateral, 0.0]))
    return float(np.arctan2(-mount[1], GEOM.b - mount[0]) - mount[2] + offset)


def _standard_poses(n_near=8, n_far=16, seed=7):
    """Poses near the reference and away from it (scenario-like initial errors), with pan offsets that spread
    the markers over the image."""
    rng = np.random.default_rng(seed)
    near = rng.normal(0.0, 0.05, (n_near, 3))
    far = rng.uniform([-1.5, -1.0, -0.8], [1.0, 1.0, 0.8], (n_far, 3))
    return [(g, _pan_towards_m(g, rng.uniform(-0.6, 0.6))) for g in np.r_[near, far]]


def test_rendered_detection_accuracy(world):
    errors = []
    for g, xi in _standard_poses():
        world.reset(np.zeros(3), g, xi)  # g_or = identity, so g_om = g
        truth = world.true_pixels()
        inside = world.true_visible() & (truth[:, 0] > 5) & (truth[:, 0] < INTR.width - 5)
        # MuJoCo's 3-D projection agrees with the planar model of sensor.py (u = c_x - f_x Y / X, v = c_y)
        analytic = INTR.to_pixels(sensor.phi(world.g_ts(), GEOM.points_t))
        assert_close(truth[inside, 0], analytic[inside], PROJECTION_PX, "camprojection vs phi")
        assert_close(truth[inside, 1], INTR.cy, 0.5, "markers at the camera height")
        det = detect_markers(world.render(), fx=INTR.fx)
        assert det.valid[inside].all(), f"lost a marker well inside the image at g={g}, xi={xi}"
        errors += list(np.hypot(*(det.uv[det.valid] - truth[det.valid]).T))
    errors = np.array(errors)
    assert len(errors) >= 60
    assert np.median(errors) < RENDER_MEDIAN_PX, np.median(errors)
    assert errors.max() < RENDER_MAX_PX, errors.max()


def test_rendered_marker_out_of_view_is_invalid(world):
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    assert detect_markers(world.render(), fx=INTR.fx).valid.all()
    world.teleport(np.zeros(3), 1.6)  # camera looks to the left: nothing in view
    det = detect_markers(world.render(), fx=INTR.fx)
    assert not det.valid.any() and not world.true_visible().any()


def test_rendered_marker_clipped_at_border_is_invalid(world):
    """Pan until L's centre projects 1 px inside the left border: its blob is clipped, so L is invalid."""
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    for _ in range(4):  # Newton on u_L(xi): du/dxi = f_x (1 + s^2) (panning left moves points right)
        u_l = world.true_pixels()[0, 0]
        s_l = INTR.to_metric(u_l)
        world.teleport(np.zeros(3), world.xi() - (u_l - 1.0) / (INTR.fx * (1.0 + s_l**2)))
    assert world.true_pixels()[0, 0] == pytest.approx(1.0, abs=0.1)
    assert world.true_visible()[0], "the centre itself is inside the field of view"
    det = detect_markers(world.render(), fx=INTR.fx, params=DetectorParams())
    assert not det.valid[0]
    assert det.valid[1:].all()
