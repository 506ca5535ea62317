"""The detector (tfservo.parts.vision) on synthetic images with known sub-pixel centres: the region-of-interest tracker
against the known centres over a moving sequence (and a marker predicted past the image's edge), the regions it reads
against its stated window computed by hand (a FrameSource that logs its reads: clipping at the image's edges, the 3 px
minimum, the motion across a lost frame and a reset), the inside rule's near edge and what a ROI cannot see, the
sphere-centroid correction against its closed form, and the shape tests against pixel sums (the skewness along the
principal axes, the axis ratio, a single pixel's)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_close
from test_vision import SYNTH_MAX_PX, _disk_image

from tfservo.parts.vision import DetectorParams, MarkerTracker, detect_markers, dominance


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


def _weights_and_pixels(img):
    """The oracles' weights from pixel sums: the red dominance w = R - max(G, B), zero below the detector's floor,
    normalised to sum 1 over the pixels it keeps, and those pixels' (x, y) [px, integer corners]."""
    floor = DetectorParams().weight_floor
    rgb = img.astype(float)
    w = np.clip(rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2]), 0.0, None)
    w[w < floor] = 0.0
    ys, xs = np.nonzero(w)
    return w[ys, xs] / w[ys, xs].sum(), np.stack([xs, ys], 1).astype(float)


def _principal_skewness(img):
    """The oracle of the skewness test, from pixel sums: the red dominance weights w = R - max(G, B) (those >= the
    floor), the weighted covariance's eigenvectors (numpy.linalg.eigh) as principal axes, and along each axis e
    |E[(e.d)^3]| / E[(e.d)^2]^1.5 of the offsets d from the weighted centroid; the larger of the two."""
    wt, p = _weights_and_pixels(img)
    d = p - wt @ p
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


def _axis_ratio_and_centre(img):
    """The oracle of the elongation test, from pixel sums: sqrt of the ratio of the weighted covariance's
    eigenvalues (numpy.linalg.eigh), each less the 1/12 px^2 of pixelisation, and the weighted centroid (pixel
    centres at integer + 0.5) [px]."""
    wt, p = _weights_and_pixels(img)
    centre = wt @ p
    d = p - centre
    lam = np.linalg.eigvalsh((wt[:, None] * d).T @ d)
    return math.sqrt((lam[1] - 1.0 / 12.0) / (lam[0] - 1.0 / 12.0)), centre + 0.5


@pytest.mark.parametrize(
    "a, b, angle, fx",
    [
        (9.0, 5.0, 0.6, None),  # no fx: the limit is the margin itself
        (9.0, 5.0, 2.0, 25.0),  # off the principal point, fx 25 px: the sphere's radial elongation sqrt(1 + x^2 + y^2)
        (3.0, 1.1, -0.4, 25.0),  # a small blob (area < small_blob_px): the small-blob margin applies
    ],
)
def test_elongation_limit_is_the_covariance_axis_ratio(a, b, angle, fx):
    """A rotated ellipse (semi-axes a, b [px]) off the image centre: the detector refuses it when its margin is
    just below the oracle's axis ratio / the sphere's expected elongation (from the centroid and fx), and accepts
    it just above (the skewness test lifted). A wrong eigenvalue (determinant, discriminant, the 1/12 of
    pixelisation) or a wrong expected elongation moves the limit by far more than 1e-6."""
    h, w = 60, 80
    u, v = 52.3, 21.6
    c, s = math.cos(angle), math.sin(angle)

    def inside(x, y):
        p, q = c * (x - u) + s * (y - v), -s * (x - u) + c * (y - v)
        return (p / a) ** 2 + (q / b) ** 2 <= 1.0

    img = _shape_image(h, w, inside)
    ratio, (cu, cv) = _axis_ratio_and_centre(img)
    expected = 1.0 if fx is None else math.sqrt(1.0 + ((cu - w / 2) / fx) ** 2 + ((cv - h / 2) / fx) ** 2)
    small = a * b < 15.0 / math.pi
    assert ratio > 1.5 and (fx is None or expected > 1.05)
    for factor, valid in ((1.0 - 1e-6, False), (1.0 + 1e-6, True)):
        margin = ratio / expected * factor
        kw = {"small_elongation_margin": margin} if small else {"elongation_margin": margin}
        params = DetectorParams(max_skewness=math.inf, **kw)
        det = detect_markers(img, fx=fx, params=params)
        assert det.valid[0] == valid, (a, b, fx, ratio, expected, factor)
        assert (det.area_px[0] < params.small_blob_px) == small


@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_border_rule_is_exact_to_the_pixel(side):
    """A 6 x 6 px red square (no shape to refuse): valid when its outermost pixel is the second from that image
    edge (``border_px`` = 1 px of margin), clipped (invalid) when it is the edge pixel itself."""
    h, w, b = 40, 50, DetectorParams().border_px
    assert b == 1
    for gap, valid in ((b, True), (b - 1, False)):
        img = np.full((h, w, 3), 90, np.uint8)
        lo_x, lo_y = 20, 15
        if side == "left":
            lo_x = gap
        elif side == "right":
            lo_x = w - gap - 6
        elif side == "top":
            lo_y = gap
        else:
            lo_y = h - gap - 6
        img[lo_y : lo_y + 6, lo_x : lo_x + 6] = (255, 0, 0)
        det = detect_markers(img)
        assert det.valid[0] == valid, (side, gap)
        if valid:
            assert_close(det.uv[0], [lo_x + 3.0, lo_y + 3.0], 1e-9, "the square's centre")


def test_dominance_is_the_channel_less_the_larger_other():
    """``dominance``: I_c - max(other two channels), clipped at 0, per colour, on colours where the other two
    channels differ (a min in place of the max would count a greenish-yellow as red)."""
    colours = [[70, 140, 20], [200, 150, 30], [30, 90, 200], [120, 40, 160], [255, 0, 0], [90, 90, 90]]
    rgb = np.array([colours], np.uint8)
    x = rgb.astype(int)
    for c, weight in enumerate(dominance(rgb)):
        others = np.delete(x, c, axis=2)
        assert_close(weight, np.clip(x[..., c] - others.max(2), 0, None), 0.0, f"channel {c}")


def test_tracker_weights_on_a_coloured_background():
    """The tracker's ROI weights are the whole image's dominance: a red disk on a background whose red lies between
    its green and blue (red dominance 0) is found at its centre in the first frame and in its ROI after."""
    h, w = 60, 80
    tr = MarkerTracker()
    for k in range(3):
        img = _disk_image(h, w, [(0, 30.0 + 2.0 * k, 28.0, 4.0, None)])
        img[np.all(img == 90, axis=2)] = (70, 140, 20)
        det = tr.detect(img)
        assert list(det.valid) == [True, False, False], k
        assert_close(det.uv[0], [30.0 + 2.0 * k, 28.0], 0.1, f"frame {k}")  # edge pixels blend with the background
    assert tr.roi_detections == 2


def test_centroid_weights_the_blob_pixels_at_or_above_the_floor():
    """One red blob with a faint fringe (weight 14 >= the floor 12, part of the blob), faint specks (weight 10,
    below the floor) and two small red blobs (weight 6 % of the first each, one above it in the image, hence
    labelled first): the centroid is the weighted mean of the main blob's pixels >= the floor, from pixel sums."""
    h, w = 50, 60
    img = np.full((h, w, 3), 90, np.uint8)
    img[20:28, 30:38] = (255, 0, 0)  # the marker: 64 px of weight 255
    img[20:28, 38:40] = (104, 90, 90)  # fringe: weight 14, right of it
    img[30:34, 10:13] = (100, 90, 90)  # specks: weight 10, ignored
    img[5:7, 44:46] = (255, 0, 0)  # a second blob, 4 px (weight 6 % of the first): tolerated, not averaged in
    img[40:42, 5:7] = (255, 0, 0)  # and a third (blobs are chosen by weight, not by count)
    weight = np.zeros((h, w))
    weight[20:28, 30:38], weight[20:28, 38:40] = 255.0, 14.0
    ys, xs = np.nonzero(weight)
    want = [np.sum(weight[ys, xs] * (xs + 0.5)), np.sum(weight[ys, xs] * (ys + 0.5))] / np.sum(weight)
    det = detect_markers(img, params=DetectorParams(max_skewness=math.inf))
    assert det.valid[0]
    assert_close(det.uv[0], want, 1e-9, "the main blob's weighted centroid")
    assert det.area_px[0] == pytest.approx((64 * 255 + 16 * 14) / 255.0)


@pytest.mark.parametrize("pixels, valid", [(10, True), (11, False)])
def test_second_blob_limit_is_a_tenth_of_the_first(pixels, valid):
    """A 10 x 10 px marker and a second blob of its colour elsewhere, of ``pixels`` px of the same weight: a
    second blob heavier than a tenth of the first (11 px) makes the marker ambiguous; a tenth exactly (10 px) is
    tolerated."""
    img = np.full((50, 60, 3), 90, np.uint8)
    img[20:30, 30:40] = (255, 0, 0)
    img[5, 5 : 5 + pixels] = (255, 0, 0)
    assert detect_markers(img).valid[0] == valid


def test_tracker_with_fx_is_the_whole_image_detector_with_fx():
    """With ``fx`` the tracker's detections (elongation limit and sphere-centroid correction about the principal
    point (W / 2, H / 2)) are detect_markers' with the same fx, frame by frame, ROI or not; the counters say
    which: 3 whole-image searches in the first frame, then 3 ROI detections per frame."""
    tr = MarkerTracker()
    start = np.array([[30.0, 40.0], [70.0, 34.0], [95.0, 52.0]])
    vel = np.array([[1.3, 0.4], [0.8, -0.3], [-1.5, 0.6]])
    for k in range(4):
        img = _disk_image(80, 120, [(c, *(start[c] + k * vel[c]), 5.0, None) for c in range(3)])
        det, whole = tr.detect(img, fx=60.0), detect_markers(img, fx=60.0)
        assert det.valid.all() and whole.valid.all()
        assert_close(det.uv, whole.uv, 1e-9, f"frame {k}")
        assert (tr.full_detections, tr.roi_detections) == (3, 3 * k), k


def test_absent_marker_has_zero_area():
    """No pixel of a marker's colour: invalid, NaN position, area 0 (``Detection.area_px``)."""
    det = detect_markers(_disk_image(40, 50, [(1, 25.0, 20.0, 4.0, None)]))
    assert list(det.valid) == [False, True, False]
    assert det.area_px[0] == 0.0 and det.area_px[2] == 0.0 and np.isnan(det.u[0])


def test_default_elongation_margins():
    """The default elongation limits: a disk of radius 6 px with a chord hidden 2 px beyond its centre (axis
    ratio 1.47 by pixel sums, skewness 0.18 < 0.3) exceeds 1.35 (refused); a small sliver (ellipse 3.2 x 1.0 px,
    area 10 px^2 < 15, axis ratio 2.9) exceeds the small-blob 2.2 (refused); each is accepted with its limit lifted."""
    u, v = 40.3, 30.6
    cut = _shape_image(
        60,
        80,
        lambda x, y: ((x - u) ** 2 + (y - v) ** 2 <= 36.0) & (math.cos(0.7) * (x - u) + math.sin(0.7) * (y - v) <= 2.0),
    )
    ratio, _ = _axis_ratio_and_centre(cut)
    assert 1.4 < ratio < 1.6 and _principal_skewness(cut) < 0.25
    assert not detect_markers(cut).valid[0]
    assert detect_markers(cut, params=DetectorParams(elongation_margin=1.6)).valid[0]
    sliver = _shape_image(60, 80, lambda x, y: ((x - u) / 3.2) ** 2 + ((y - v) / 1.0) ** 2 <= 1.0)
    ratio, _ = _axis_ratio_and_centre(sliver)
    det = detect_markers(sliver)
    assert 2.6 < ratio < 4.0 and det.area_px[0] < DetectorParams().small_blob_px and not det.valid[0]
    assert detect_markers(sliver, params=DetectorParams(small_elongation_margin=4.2)).valid[0]


def test_small_blob_in_the_corner_beside_no_marker():
    """A small blob (area < small_blob_px) at the top-left corner of the border margin, the other markers absent:
    valid (an absent marker has no blob to hide it)."""
    img = np.full((40, 50, 3), 90, np.uint8)
    img[1:4, 1:4] = (255, 0, 0)
    det = detect_markers(img)
    assert det.area_px[0] == pytest.approx(9.0) and list(det.valid) == [True, False, False]
    assert_close(det.uv[0], [2.5, 2.5], 1e-9)


def _blob_box(img, channel=0):
    """The bounding box (x0, y0, x1, y1), exclusive ends, of the pixels of dominance >= the floor [px]."""
    x = img.astype(int)
    w = x[..., channel] - np.delete(x, channel, axis=2).max(2)
    ys, xs = np.nonzero(w >= DetectorParams().weight_floor)
    return xs.min(), ys.min(), xs.max() + 1, ys.max() + 1


@pytest.mark.parametrize("axis", [0, 1])
def test_tracker_roi_is_the_stated_window(axis):
    """The ROI of a marker seen in the last two frames (docs/guide.rst): centred on its last position moved
    on by its last image motion d, half side 3 r + 8 + |d| / 2 px (r = sqrt(area / pi) of its last blob), floor /
    ceil to pixels; the ROI's detection is kept when the blob ends more than a pixel inside it. The third frame's
    marker is placed, along ``axis`` (0: u, 1: v), where its blob's far edge is the last pixel kept inside the
    stated ROI (found in its ROI), then one pixel further (searched in the whole image): a window a pixel larger
    or smaller, or centred elsewhere, changes one of the two."""
    h, w, r = 90, 130, 4.0
    p0, p1 = np.array([40.2, 30.4]), np.array([45.1, 33.7])
    found = {}
    # the detected positions of frames 0 and 1 give the prediction
    tr0 = MarkerTracker()
    u0 = tr0.detect(_disk_image(h, w, [(0, *p0, r, None)])).uv[0]
    det1 = tr0.detect(_disk_image(h, w, [(0, *p1, r, None)]))
    u1, radius = det1.uv[0], math.sqrt(det1.area_px[0] / math.pi)
    d = u1 - u0
    half = 3.0 * radius + 8.0 + 0.5 * math.hypot(*d)
    centre = u1 + d
    hi = math.ceil(centre[axis] + half)  # the ROI's exclusive far edge
    for extra in np.arange(hi - centre[axis] - r - 3.0, hi - centre[axis] - r + 2.0, 0.125):
        p2 = u1 + d
        p2[axis] += extra
        img = _disk_image(h, w, [(0, *p2, r, None)])
        end = _blob_box(img)[2 + axis]
        if end in (hi - 1, hi) and end not in found:
            found[end] = img
    assert set(found) == {hi - 1, hi}
    for end, in_roi in ((hi - 1, True), (hi, False)):
        tr = MarkerTracker()
        for p in (p0, p1):
            tr.detect(_disk_image(h, w, [(0, *p, r, None)]))
        before = tr.roi_detections
        det = tr.detect(found[end])
        assert det.valid[0], end
        assert tr.roi_detections - before == int(in_roi), (axis, end, hi)


def test_sphere_centroid_correction_from_pixel_sums():
    """The correction's exact form, from pixel sums (not the disk's closed form): each marker's centroid (u, v)
    and its covariance's smaller eigenvalue lam_min give cx + (u - cx) / (1 + b^2), b^2 = 4 (lam_min - 1/12) / fx^2
    (the 1/12 px^2 of pixelisation removed), to 1e-9 px."""
    h, w, fx = 100, 200, 30.0
    centres, radii = [[30.0, 20.0], [100.0, 50.0], [175.0, 82.0]], [5.0, 5.0, 1.7]  # R: lam_min - 1/12 < 1 px^2
    img = _disk_image(h, w, [(c, *centres[c], radii[c], None) for c in range(3)])
    det = detect_markers(img, fx=fx)
    floor = DetectorParams().weight_floor
    x = img.astype(float)
    for c in range(3):
        wc = np.clip(x[..., c] - np.delete(x, c, axis=2).max(2), 0.0, None)
        wc[wc < floor] = 0.0
        ys, xs = np.nonzero(wc)
        wt = wc[ys, xs] / wc[ys, xs].sum()
        p = np.stack([xs, ys], 1).astype(float)
        centre = wt @ p
        lam_min = np.linalg.eigvalsh((wt[:, None] * (p - centre)).T @ (p - centre))[0]
        b2 = 4.0 * (lam_min - 1.0 / 12.0) / fx**2
        want = [w / 2 + (centre[0] + 0.5 - w / 2) / (1 + b2), h / 2 + (centre[1] + 0.5 - h / 2) / (1 + b2)]
        assert_close(det.uv[c], want, 1e-9, f"marker {c}")


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("after", [True, False])
@pytest.mark.parametrize("gap, hidden", [(1, True), (2, False)])
def test_small_blob_hidden_within_a_pixel_of_another(axis, after, gap, hidden):
    """A small blob (3 x 3 px, area 9 < small_blob_px) beside another marker's blob (6 x 6 px), ``gap`` empty
    pixels between them along ``axis`` (0: u, 1: v), after or before it, overlapping along the other: within a
    pixel (1) it may be partly behind the other, invalid; 2 px apart it is valid. The larger marker is valid."""
    img = np.full((50, 60, 3), 90, np.uint8)
    img[20:23, 20:23] = (0, 255, 0)  # M, small
    lo = 23 + gap if after else 20 - gap - 6
    if axis == 0:
        img[18:24, lo : lo + 6] = (0, 0, 255)  # R right (left) of M
    else:
        img[lo : lo + 6, 18:24] = (0, 0, 255)  # R below (above) M
    det = detect_markers(img)
    assert det.area_px[1] == pytest.approx(9.0)
    assert det.valid[1] != hidden and det.valid[2], (axis, gap)


@pytest.mark.parametrize("rows, cols", [(6, 1), (1, 6)])
def test_one_pixel_wide_blob_is_measured_then_refused(rows, cols):
    """A straight line of 6 px, one pixel wide (a column or a row): a blob (its area is reported, 6 px^2), refused
    by the elongation limit, not taken for an absent marker."""
    img = np.full((40, 50, 3), 90, np.uint8)
    img[15 : 15 + rows, 20 : 20 + cols] = (255, 0, 0)
    det = detect_markers(img)
    assert not det.valid[0] and det.area_px[0] == pytest.approx(6.0)


def test_area_limits_are_inclusive_of_their_value():
    """A blob of exactly ``min_area_px`` (2 x 2 px of weights 191, 191, 191, 192: 3 px^2) is large enough; one of
    exactly ``small_blob_px`` (15 px^2) is not small: a 5 x 3 px rectangle of that area (axis ratio 1.81) is held
    to the 1.35 limit (refused), and a 4 x 4 px square of that area beside another marker's blob stays valid."""
    params = DetectorParams()
    assert (params.min_area_px, params.small_blob_px) == (3.0, 15.0)
    img = np.full((40, 50, 3), 90, np.uint8)
    img[15:17, 20:22] = (191, 0, 0)
    img[16, 21] = (192, 0, 0)
    det = detect_markers(img)
    assert det.area_px[0] == 3.0 and det.valid[0]
    img = np.full((40, 50, 3), 90, np.uint8)
    img[15:18, 20:25] = (255, 0, 0)
    det = detect_markers(img)
    assert det.area_px[0] == 15.0 and not det.valid[0]
    img = np.full((40, 50, 3), 90, np.uint8)
    img[15:19, 20:24] = (239, 0, 0)
    img[18, 23] = (240, 0, 0)
    img[14:20, 25:31] = (0, 255, 0)  # M, touching
    det = detect_markers(img)
    assert det.area_px[0] == 15.0 and det.valid[0] and det.valid[1]


def test_small_blob_beside_a_one_pixel_wide_blob_is_hidden():
    """Another marker's blob one pixel wide (a refused sliver still has a box) within a pixel of a small blob: the
    small blob may be partly behind it, invalid."""
    img = np.full((40, 50, 3), 90, np.uint8)
    img[20:23, 20:23] = (0, 255, 0)  # M, small
    img[18:25, 24] = (0, 0, 255)  # R: a column of 7 px, one empty column away
    det = detect_markers(img)
    assert det.area_px[2] == pytest.approx(7.0) and not det.valid[2]
    assert not det.valid[1]
    img[18:25, 24] = 90  # R gone: M is valid
    assert detect_markers(img).valid[1]


def _squares_image(h, w, squares):
    """RGB uint8 on the grey background with hard-edged squares of pure colour, squares = [(channel, left column,
    top row, side)] [px]: each a blob of weight 255 per pixel, its centroid exactly (left + side / 2, top + side / 2)
    and its area side^2 px^2."""
    img = np.full((h, w, 3), 90, np.uint8)
    for channel, left, top, side in squares:
        colour = [0, 0, 0]
        colour[channel] = 255
        img[top : top + side, left : left + side] = colour
    return img


class _ReadLog:
    """A FrameSource (``tfservo.parts.vision.FrameSource``) over an RGB image in memory that records each ``region``
    call's (x0, y0, x1, y1)."""

    def __init__(self, rgb):
        self.rgb = rgb
        self.shape = (int(rgb.shape[0]), int(rgb.shape[1]))
        self.regions = []

    def region(self, x0, y0, x1, y1):
        self.regions.append((x0, y0, x1, y1))
        return self.rgb[y0:y1, x0:x1]

    def whole(self):
        return self.rgb


def _stated_window(position, area, motion, h, w):
    """The window of a marker's ROI as MarkerTracker's docstring states it (default roi_radii 3, roi_margin_px 8),
    by hand: the square centred on its last ``position`` (u, v) moved on by ``motion`` d [px] (its image velocity,
    or zero when the previous frame missed it), half side 3 r + 8 + |d| / 2 with r = sqrt(area / pi) of its last
    blob, x0 = max(floor(uc - half), 0), x1 = min(ceil(uc + half), w), likewise y: (x0, y0, x1, y1) [px]."""
    half = 3.0 * math.sqrt(area / math.pi) + 8.0 + 0.5 * math.hypot(motion[0], motion[1])
    uc, vc = position[0] + motion[0], position[1] + motion[1]
    x0, x1 = max(math.floor(uc - half), 0), min(math.ceil(uc + half), w)
    y0, y1 = max(math.floor(vc - half), 0), min(math.ceil(vc + half), h)
    return x0, y0, x1, y1


def _stated_roi(position, area, motion, h, w):
    """The stated window (``_stated_window``), or None (no ROI) when it is narrower than 3 px along either axis."""
    x0, y0, x1, y1 = window = _stated_window(position, area, motion, h, w)
    return None if x1 - x0 < 3 or y1 - y0 < 3 else window


def _read(tr, img):
    """One tracker frame over a _ReadLog: (detection, the regions read, how many markers were found in their ROI)."""
    src, before = _ReadLog(img), tr.roi_detections
    det = tr.detect(src)
    return det, src.regions, tr.roi_detections - before


@pytest.mark.parametrize("where", ["inside", "top_left", "bottom_right"])
def test_tracker_reads_the_stated_roi(where):
    """One marker (disk, radius 3 px) over three frames, read through a FrameSource that logs its reads: frame 0
    (nothing seen yet) reads no region; frame 1 reads exactly the stated ROI around frame 0's detection
    with no motion (a velocity needs two frames); frame 2 the stated ROI around frame 1's detection moved on by the
    motion between the two, half side 3 r + 8 + |d| / 2 (``_stated_roi``, from the detections' positions and
    areas): well inside the image, clipped at the top-left corner (x0 = y0 = 0) or at the bottom-right (x1 = w,
    y1 = h). Each is found in its ROI after frame 0."""
    h, w = 60, 80
    path = {
        "inside": [(40.3, 30.6), (43.1, 32.2), (45.9, 33.8)],
        "top_left": [(12.2, 11.4), (9.9, 8.8), (7.6, 6.2)],
        "bottom_right": [(w - 12.2, h - 11.4), (w - 9.9, h - 8.8), (w - 7.6, h - 6.2)],
    }[where]
    tr = MarkerTracker()
    dets = []
    for k, p in enumerate(path):
        det, regions, in_roi = _read(tr, _disk_image(h, w, [(0, *p, 3.0, None)]))
        assert det.valid[0], (where, k)
        assert_close(det.uv[0], p, SYNTH_MAX_PX, f"{where} frame {k}")
        if k == 0:
            assert (regions, in_roi) == ([], 0)
        else:
            motion = (0.0, 0.0) if k == 1 else dets[1].uv[0] - dets[0].uv[0]
            roi = _stated_roi(dets[-1].uv[0], dets[-1].area_px[0], motion, h, w)
            assert (regions, in_roi) == ([roi], 1), (where, k, roi)
            x0, y0, x1, y1 = roi
            if where == "inside":
                assert 0 < x0 and 0 < y0 and x1 < w and y1 < h
            elif where == "top_left":
                assert (x0, y0) == (0, 0)
            else:
                assert (x1, y1) == (w, h)
        dets.append(det)


def test_tracker_roi_after_a_lost_frame_and_after_reset():
    """The stated window (``_stated_roi``, from the detections) frame by frame through a loss and a reset: the
    motion d of the ROI is the marker's image velocity, its motion between the last two consecutive frames that
    both saw it, and zero when the previous frame missed it. Seen at P0, P1: frame 2 (marker hidden) reads the ROI
    around P1 moved on by P1 - P0; frame 3 (seen again at P3, 7.7 px from P1) the ROI around P1 with no motion;
    frame 4 the ROI around P3 moved on by P1 - P0 again (the jump P3 - P1 across the loss is not a velocity). After
    ``reset()`` the next frame reads no region, and the one after it the ROI around that frame's position with no
    motion (the velocity is forgotten too)."""
    h, w, r = 60, 80, 3.0
    d = np.array([2.8, 1.6])
    p0, p3, p5 = np.array([30.3, 30.6]), np.array([40.4, 29.9]), np.array([50.2, 35.7])
    frames = [p0, p0 + d, None, p3, p3 + d, "reset", p5, p5 + d]
    # per frame: no ROI (None), or (the frame whose detection it is around, its motion: "v01" = P1 - P0 as detected)
    plan = [None, (0, "none"), (1, "v01"), (1, "none"), (3, "v01"), None, None, (6, "none")]
    tr = MarkerTracker()
    dets = {}
    for k, (p, want) in enumerate(zip(frames, plan, strict=True)):
        if isinstance(p, str):
            tr.reset()
            continue
        det, regions, in_roi = _read(tr, _disk_image(h, w, [] if p is None else [(0, *p, r, None)]))
        assert det.valid[0] == (p is not None), k
        if p is not None:
            assert_close(det.uv[0], p, SYNTH_MAX_PX, f"frame {k}")
        dets[k] = det
        if want is None:
            assert regions == [], k
            continue
        around, motion = want
        d_seen = (0.0, 0.0) if motion == "none" else dets[1].uv[0] - dets[0].uv[0]
        roi = _stated_roi(dets[around].uv[0], dets[around].area_px[0], d_seen, h, w)
        assert regions == [roi], (k, roi)
        assert in_roi == (p is not None), k


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("width", [2, 3])
def test_tracker_window_narrower_than_3px_is_not_read(axis, width):
    """A 4 x 4 px square marker (exact centre and area) moving fast toward the right (``axis`` 0) or bottom (1)
    edge, then gone: its motion between frames 0 and 1 is chosen (from the known centres) so that frame 2's stated
    window, predicted mostly past the edge, is exactly ``width`` px wide along that axis, ending at the edge. 3 px:
    that window is read (nothing is found in it); 2 px: no ROI, no region read."""
    h = w = 60
    side, end = 4, 56  # frame 1's square: its centre 56 px along the axis, its last pixel 57 (2 px from the edge)
    other = 26  # its first pixel along the other axis, in both frames

    def centre(t):
        c = [other + side / 2.0, other + side / 2.0]
        c[axis] = t
        return c

    def square(t):
        corner = [other, other]
        corner[axis] = int(t - side / 2)
        return _squares_image(h, w, [(0, *corner, side)])

    def along(window):
        return window[2 + axis] - window[axis]

    def motion(step):
        m = [0.0, 0.0]
        m[axis] = float(step)
        return m

    step = next(s for s in range(1, 50) if along(_stated_window(centre(end), side * side, motion(s), h, w)) == width)
    tr = MarkerTracker()
    dets = [tr.detect(square(t)) for t in (end - step, end)]
    for det, t in zip(dets, (end - step, end), strict=True):
        assert det.valid[0] and det.area_px[0] == side * side
        assert_close(det.uv[0], centre(t), 1e-9, "the square's centre")
    d = dets[1].uv[0] - dets[0].uv[0]
    window = _stated_window(dets[1].uv[0], dets[1].area_px[0], d, h, w)
    assert along(window) == width and window[2 + axis] == (w, h)[axis]
    det, regions, _ = _read(tr, _squares_image(h, w, []))
    assert not det.valid[0]
    assert regions == ([window] if width == 3 else [])


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("where", ["inside", "at_1", "clipped"])
def test_tracker_roi_near_edge_is_the_stated_rule(axis, where):
    """The near edge of the ROI's inside rule (MarkerTracker: the blob more than a pixel from every ROI edge that is
    not the image border), along ``axis`` (0: u, 1: v): a 4 x 4 px square seen in frame 0, then in frame 1 placed
    with its first pixel at a given column (row) of frame 1's stated ROI (around frame 0's centre, no motion).
    ``inside``: a ROI well inside the image (x0 > 1): the blob starting at x0 is searched in the whole image, at
    x0 + 1 found in the ROI. ``at_1``: frame 0's square placed (searched from the known centres) where the ROI's
    x0 is exactly 1: a blob at column 1 (the first one the border rule allows) is at the ROI's edge, which is not
    the image border: searched in the whole image; at 2, found in the ROI. ``clipped``: the ROI clipped at the
    image border (x0 = 0): a blob at column 1 is found in the ROI. Every detection is the square's centre."""
    h, w, side, other = 60, 80, 4, 26

    def centre(first):
        c = [other + side / 2.0, other + side / 2.0]
        c[axis] = first + side / 2.0
        return c

    def square(first):
        corner = [other, other]
        corner[axis] = first
        return _squares_image(h, w, [(0, *corner, side)])

    def near_edge(first):  # the stated ROI's x0 (y0) in frame 1 after the square at ``first`` in frame 0
        return _stated_roi(centre(first), side * side, (0.0, 0.0), h, w)[axis]

    start = {"inside": 30, "at_1": next(f for f in range(1, 40) if near_edge(f) == 1), "clipped": 3}[where]
    lo = near_edge(start)
    assert {"inside": lo > 1, "at_1": lo == 1, "clipped": lo == 0}[where], lo
    cases = {"inside": [(lo, False), (lo + 1, True)], "at_1": [(1, False), (2, True)], "clipped": [(1, True)]}
    for first, in_roi in cases[where]:
        tr = MarkerTracker()
        det0 = tr.detect(square(start))
        assert_close(det0.uv[0], centre(start), 1e-9, "frame 0")
        roi = _stated_roi(det0.uv[0], det0.area_px[0], (0.0, 0.0), h, w)  # from the detection
        assert roi[axis] == lo
        det, regions, found = _read(tr, square(first))
        assert regions == [roi]
        assert det.valid[0]
        assert_close(det.uv[0], centre(first), 1e-9, f"{where} {first}")
        assert found == int(in_roi), (axis, where, lo, first)


@pytest.mark.parametrize("side", ["below", "right"])
def test_tracker_roi_does_not_see_a_distractor_outside_it(side):
    """A ROI is read as one block with the other markers' (the bounding box of the three stated ROIs), and each
    marker is looked for in its own ROI only: frame 0 shows L, M, R (4 x 4 px squares, L far from the image's
    top-left corner, M and R right of and below it so that the block extends past L's ROI); frame 1 adds a 2 x 2 px
    red distractor (a quarter of L's weight) just ``below`` or ``right`` of L's stated ROI, inside the block. The
    tracker reports L valid at its known centre (found in its ROI, which does not contain the distractor) while
    detect_markers reports it ambiguous (the documented difference, MarkerTracker); a crop of the block larger than
    L's ROI would see the distractor."""
    h, w, s = 80, 120, 4
    squares = [(0, 38, 28, s), (1, 78, 53, s), (2, 93, 23, s)]  # centres (40, 30), (80, 55), (95, 25)
    tr = MarkerTracker()
    det0 = tr.detect(_squares_image(h, w, squares))
    assert det0.valid.all()
    rois = [_stated_roi(det0.uv[k], det0.area_px[k], (0.0, 0.0), h, w) for k in range(3)]
    x0, y0, x1, y1 = rois[0]
    bx0, by0 = min(r[0] for r in rois), min(r[1] for r in rois)
    bx1, by1 = max(r[2] for r in rois), max(r[3] for r in rois)
    assert bx0 > 0 and by0 > 0 and bx1 > x1 + 2 and by1 > y1 + 2
    dx, dy = (38, y1 + 1) if side == "below" else (x1 + 1, 28)  # the distractor's top-left pixel
    if side == "below":  # within L's columns, past its rows, within the block
        assert x0 <= dx and dx + 2 <= x1 and y1 < dy and dy + 2 <= by1
    else:
        assert y0 <= dy and dy + 2 <= y1 and x1 < dx and dx + 2 <= bx1
    img = _squares_image(h, w, [*squares, (0, dx, dy, 2)])
    before = tr.roi_detections
    det = tr.detect(img)
    assert det.valid.all() and tr.roi_detections - before == 3
    assert_close(det.uv, [[40.0, 30.0], [80.0, 55.0], [95.0, 25.0]], 1e-9, "the squares' centres")
    assert list(detect_markers(img).valid) == [False, True, True]


@pytest.mark.parametrize("side", ["below", "right"])
def test_tracker_searches_the_whole_image_for_a_distractor_straddling_the_roi(side):
    """A red 2 x 4 px distractor (8 px^2: 22 % of L's 6 x 6 px, over the tenth that makes L ambiguous) across the
    ``below`` (``right``) edge of L's stated ROI, 2 px of it inside (6 %, under the tenth): the ROI holds a pixel
    of L's colour on its edge, so L is searched in the whole image, where the whole distractor is weighed: L is
    ambiguous (invalid), exactly as detect_markers reports it, and the tracker's detection is the whole image's."""
    h, w, s = 80, 120, 6
    squares = [(0, 37, 27, s), (1, 77, 52, s), (2, 92, 22, s)]  # centres (40, 30), (80, 55), (95, 25)
    tr = MarkerTracker()
    det0 = tr.detect(_squares_image(h, w, squares))
    assert det0.valid.all()
    x0, y0, x1, y1 = _stated_roi(det0.uv[0], det0.area_px[0], (0.0, 0.0), h, w)
    # (row, column) slices of the distractor: one row (column) inside the ROI, three beyond its edge
    rows, cols = (slice(y1 - 1, y1 + 3), slice(39, 41)) if side == "below" else (slice(29, 31), slice(x1 - 1, x1 + 3))
    img = _squares_image(h, w, squares)
    img[rows, cols] = (255, 0, 0)
    inside = img[y0:y1, x0:x1]
    red = (inside[..., 0] == 255) & (inside[..., 1] == 0)
    assert red.sum() == 36 + 2, "the ROI holds L and 2 px of the distractor"
    before = tr.roi_detections
    det = tr.detect(img)
    whole = detect_markers(img)
    assert list(whole.valid) == [False, True, True]
    assert list(det.valid) == [False, True, True]
    assert tr.roi_detections - before == 2, "L was searched in the whole image"


@pytest.mark.parametrize("side", ["left", "top"])
def test_border_rule_applies_to_the_marker_blob_not_a_speck(side):
    """A 6 x 6 px marker well inside the image and one pixel of its colour on the image's ``left`` (top) edge (a
    speck: 1/36 of its weight, under the tenth that would make it ambiguous): the border rule applies to the marker's
    blob, the heaviest component, whose box is its own (not the box of every pixel of its colour): valid, at the
    square's centre. The speck alone (the area limit lowered to admit it) is refused by the border rule."""
    h, w = 40, 50
    img = _squares_image(h, w, [(0, 20, 15, 6)])  # centre (23, 18)
    speck, inner = ((17, 0), (17, 1)) if side == "left" else ((0, 22), (1, 22))  # (row, column)
    img[speck] = (255, 0, 0)
    det = detect_markers(img)
    assert det.valid[0] and det.area_px[0] == 36.0
    assert_close(det.uv[0], [23.0, 18.0], 1e-9, "the marker's centre")
    img[15:21, 20:26] = 90
    assert not detect_markers(img, params=DetectorParams(min_area_px=1.0)).valid[0]
    img[speck], img[inner] = 90, (255, 0, 0)  # one pixel further in: valid
    assert detect_markers(img, params=DetectorParams(min_area_px=1.0)).valid[0]


def test_single_pixel_blob_has_axis_ratio_one():
    """A blob of one pixel (the area limit lowered to admit it) has the same second moment along every axis (zero:
    no extent beyond the pixelisation's, on both axes alike), so its axis ratio is 1: with the small-blob
    elongation limit (fx None: expected elongation 1) just above 1 it is accepted, just below 1 refused; the
    centroid is the pixel's centre."""
    img = np.full((40, 50, 3), 90, np.uint8)
    img[17, 23] = (255, 0, 0)
    for factor, valid in ((1.0 + 1e-6, True), (1.0 - 1e-6, False)):
        params = DetectorParams(min_area_px=1.0, small_elongation_margin=factor)
        det = detect_markers(img, params=params)
        assert det.area_px[0] == 1.0 and det.valid[0] == valid, factor
        if valid:
            assert_close(det.uv[0], [23.5, 17.5], 1e-9, "the pixel's centre")
