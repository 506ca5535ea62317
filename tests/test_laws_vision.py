"""The detector (tfservo.vision) on synthetic images with known sub-pixel centres: the region-of-interest tracker
against the known centres over a moving sequence, and the sphere-centroid correction against its closed form."""

from __future__ import annotations

import math

import numpy as np
from conftest import assert_close
from test_vision import SYNTH_MAX_PX, _disk_image

from tfservo.vision import MarkerTracker, detect_markers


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
