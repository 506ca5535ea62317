"""The detector (tfservo.vision) on synthetic images with known sub-pixel centres: the region-of-interest tracker
against the known centres over a moving sequence (and a marker predicted past the image's edge), the sphere-centroid
correction against its closed form, and the shape test's skewness along the principal axes against pixel sums."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_close
from test_vision import SYNTH_MAX_PX, _disk_image

from tfservo.vision import DetectorParams, MarkerTracker, detect_markers


def test_tracker_follows_moving_markers_in_their_rois():
    """Markers moving 1.3-2.1 px per frame, the middle one leaving through the right border: each frame's tracker
    detection is the known centre (to the coverage accuracy), found in its ROI after the first frame, and the
    marker that left is invalid."""
    tr = MarkerTracker()
    rng = np.random.default_rng(3)
    start = np.array([[30.0, 40.0], [90.0, 34.0], [60.0, 48.0]]) + rng.uniform(-0.5, 0.5, (3, 2))
    vel = np.array([[1.3, 0.4], [2.1, -0.3], [-1.5, 0.6]])
    for k in range(12):
        centres = start + k * vel
        img = _disk_image(80, 120, [(c, *centres[c], 4.0, None) for c in range(3)])
        det = tr.detect(img)
        whole = detect_markers(img)
        inside = centres[:, 0] + 4.0 < 119.0
        assert_close(det.valid, inside, 0.0, f"frame {k}")
        assert_close(det.uv[inside], centres[inside], SYNTH_MAX_PX, f"frame {k}")
        assert_close(det.uv[inside], whole.uv[inside], 1e-9, "the ROI's moments are the whole image's")
    assert tr.full_detections >= 3 and tr.roi_detections >= 2 * 11  # L and R always from their ROI after frame 0


def test_sphere_centroid_correction_closed_form():
    """With fx, a sphere's image centre u is moved toward the principal point: cx + (u - cx) / (1 + b^2), with
    b^2 = 4 (lam_min - 1/12) / fx^2 from the blob's minor-axis variance (a disk of radius r: lam_min = r^2 / 4 +
    1/12 of pixelisation, so b^2 ~ r^2 / fx^2)."""
    h, w, r, fx = 100, 200, 6.0, 60.0
    centres = np.array([[40.0, 50.0], [100.0, 50.0], [165.0, 58.0]])
    img = _disk_image(h, w, [(c, *centres[c], r, None) for c in range(3)])
    plain = detect_markers(img)  # no fx: the centroid
    assert_close(plain.uv, centres, SYNTH_MAX_PX)
    det = detect_markers(img, fx=fx)
    cx, cy = w / 2.0, h / 2.0
    b2 = (r / fx) ** 2
    want = np.stack([cx + (centres[:, 0] - cx) / (1 + b2), cy + (centres[:, 1] - cy) / (1 + b2)], -1)
    assert_close(det.uv, want, 0.02)
    assert math.hypot(*(det.uv[2] - plain.uv[2])) > 0.5  # the correction is well above the tolerance


def _shape_image(h, w, inside, supersample=8):
    """RGB uint8: a red blob of exact coverage (to 1/supersample^2) on the grey background, ``inside(x, y)`` the
    blob's indicator at image coordinates [px] (pixel centres at integer + 0.5)."""
    ys, xs = np.mgrid[0 : h * supersample, 0 : w * supersample]
    cov = inside((xs + 0.5) / supersample, (ys + 0.5) / supersample).reshape(h, supersample, w, supersample)
    cov = cov.mean((1, 3))[..., None]
    return np.round(cov * np.array([255.0, 0.0, 0.0]) + (1.0 - cov) * 90.0).astype(np.uint8)


def _principal_skewness(img):
    """The oracle of the skewness test, from pixel sums: the red dominance weights w = R - max(G, B) (those >= the
    floor), the weighted covariance's eigenvectors (numpy.linalg.eigh) as principal axes, and along each axis e
    |E[(e.d)^3]| / E[(e.d)^2]^1.5 of the offsets d from the weighted centroid; the larger of the two."""
    floor = DetectorParams().weight_floor
    rgb = img.astype(float)
    w = np.clip(rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2]), 0.0, None)
    w[w < floor] = 0.0
    ys, xs = np.nonzero(w)
    wt = w[ys, xs] / w[ys, xs].sum()
    d = np.stack([xs, ys], 1).astype(float)
    d -= wt @ d
    _, axes = np.linalg.eigh((wt[:, None] * d).T @ d)
    return max(abs(wt @ (d @ e) ** 3) / (wt @ (d @ e) ** 2) ** 1.5 for e in axes.T)


@pytest.mark.parametrize("angle", [0.4, 1.1, 2.3, -0.7])
def test_skewness_limit_is_the_principal_axes_third_moment(angle):
    """An elongated blob (ellipse 10 x 4 px at ``angle``) with a chord hidden at an angle to its axes: the
    detector's skewness is the oracle's (pixel sums along the covariance's eigenvectors), to 1e-6: with
    ``max_skewness`` just below it the blob is refused, just above it accepted (the elongation limit lifted). A
    wrong principal angle, a dropped or mis-weighted term of the second or third moment along an axis moves the
    detector's value by far more (0.6 % at least for these four blobs, mostly 10-300 %)."""
    c, s = math.cos(angle), math.sin(angle)
    u, v = 40.3, 30.6

    def inside(x, y):
        p, q = c * (x - u) + s * (y - v), -s * (x - u) + c * (y - v)
        cut = math.cos(angle + 0.9) * (x - u) + math.sin(angle + 0.9) * (y - v) <= 2.0
        return ((p / 10.0) ** 2 + (q / 4.0) ** 2 <= 1.0) & cut

    img = _shape_image(60, 80, inside)
    skew = _principal_skewness(img)
    assert 0.15 < skew < 0.3  # skewed, under the default limit
    for factor, valid in ((1.0 - 1e-6, False), (1.0 + 1e-6, True)):
        params = DetectorParams(max_skewness=skew * factor, elongation_margin=50.0)
        assert detect_markers(img, params=params).valid[0] == valid, (angle, skew, factor)


def _through_a_v(open_deg, apex_px, r=7.0, u=40.3, v=30.6, axis=0.4):
    """A disk marker (radius r [px]) seen through a V-shaped gap between two occluders: the part of the disk
    within ``open_deg`` of the V's axis as seen from its apex, ``apex_px`` from the centre (the apex is the
    occluders' corner)."""
    au, av = u - apex_px * math.cos(axis), v - apex_px * math.sin(axis)

    def inside(x, y):
        off = (np.arctan2(y - av, x - au) - axis + np.pi) % (2.0 * np.pi) - np.pi
        return ((x - u) ** 2 + (y - v) ** 2 <= r * r) & (np.abs(off) <= math.radians(open_deg) / 2.0)

    return _shape_image(60, 80, inside)


def test_marker_seen_through_a_v_gap_is_refused_for_its_skew_only():
    """The default limit (0.3): a disk seen through a 60 deg V whose corner is 5 px from its centre is nearly round
    (axis ratio 1.17, within the elongation limit) but skewed (0.46 by pixel sums): refused, and accepted when
    only the skewness test is lifted. Through a 70 deg V 9 px away (skewness 0.22) it is accepted."""
    hidden = _through_a_v(60.0, 5.0)
    assert 0.4 < _principal_skewness(hidden) < 0.55
    assert not detect_markers(hidden).valid[0]
    assert detect_markers(hidden, params=DetectorParams(max_skewness=math.inf)).valid[0]  # elongation passes
    mild = _through_a_v(70.0, 9.0)
    assert 0.15 < _principal_skewness(mild) < 0.28
    assert detect_markers(mild).valid[0]


def test_tracker_marker_predicted_past_the_right_edge():
    """M leaves through the right border at 59 px per frame: its predicted window lies wholly beyond the image
    (x0 > width) and is not searched; M is invalid without error and L, R are still found in their ROIs."""
    tr = MarkerTracker()
    h, w, r = 80, 120, 4.0
    lr = [(0, 30.0, 40.0, r, None), (2, 60.0, 50.0, r, None)]
    for m_u in (55.0, 114.0):
        det = tr.detect(_disk_image(h, w, [lr[0], (1, m_u, 30.0, r, None), lr[1]]))
        assert det.valid.all()
    roi_before = tr.roi_detections
    det = tr.detect(_disk_image(h, w, lr))  # M gone (its prediction: u = 173 px)
    assert list(det.valid) == [True, False, True]
    assert_close(det.uv[[0, 2]], [[30.0, 40.0], [60.0, 50.0]], SYNTH_MAX_PX)
    assert tr.roi_detections == roi_before + 2
