"""Detection of the three target markers L (red), M (green), R (blue) in an RGB image.

Per marker colour c, each pixel gets the colour-dominance weight w = I_c - max(other two channels), clipped
at 0. For a saturated marker blended (anti-aliasing, multisampling) with any neutral background (grey floor,
black sky, grey post), w equals the pixel's coverage by the marker, so the weighted centroid is the sub-pixel
centroid of the marker's image. Pixel centres are at integer + 0.5, the convention of
``tfservo.core.types.Intrinsics`` and of MuJoCo's camprojection sensor (u = c_x - f_x s with c_x = W / 2).

A marker is reported INVALID (never guessed) when: no blob; the blob is too small (far, or mostly occluded);
it touches the image border (clipped); several significant blobs of its colour exist (split by an occluder or
a distractor); or the blob is much more elongated than a sphere's perspective image can be there, or skewed
(partly occluded). Small partial occlusions can pass these tests and bias the centroid. A blob of a few pixels
(under ``DetectorParams.small_blob_px``, a sphere's image under ~2.2 px in radius) has no reliable shape: only a
loose elongation limit applies to it, and it is invalid when it touches another marker's blob (one marker
partly behind another, the usual occlusion of a far target).

The centroid of a sphere's image is not the image of its centre: a sphere of radius R whose centre is at depth Z
(along the optical axis) images as an ellipse whose centre lies at x0 = x (1 + b^2) in normalised image
coordinates x = (u - c_x) / f_x (likewise y), where x is its centre's image and b = R / sqrt(Z^2 - R^2) the
ellipse's minor semi-axis (normalised). With ``fx`` given, :func:`detect_markers` measures b from the blob's
second moments (minor-axis variance b^2 / 4) and divides the offset from the principal point by 1 + b^2: exact for
a sphere, whatever its size and distance. Measured against MuJoCo's camprojection for 6 cm markers at 2.5 m in a
640 px / 90 deg image, the mean outward bias near the border (x from 0.8 to 1 in size) is 0.27 px raw and 0.01 px
corrected; for the 2.5-3 cm markers of the scenarios it is under 0.07 px raw.

:class:`MarkerTracker` gives the same detections for a sequence of frames at a fraction of the cost: it looks
for each marker in a region of interest around where the previous frames saw it, and searches the whole image
when the marker is not found whole inside that region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import cv2
import numpy as np

from tfservo.laws.sensor import IMAGE_BORDER_PX, MIN_MARKER_AREA_PX

POINT_NAMES = ("L", "M", "R")
#: Channel (in RGB order) that identifies each point: L red, M green, R blue.
POINT_CHANNELS = {"L": 0, "M": 1, "R": 2}


@dataclass(frozen=True)
class DetectorParams:
    """Thresholds of :func:`detect_markers`; weights are in 8-bit intensity units (0..255)."""

    weight_floor: int = 12
    """Dominance below this counts as background (rejects compression/lighting tint) [0..255]."""
    min_area_px: float = MIN_MARKER_AREA_PX
    """Smallest accepted weighted area, sum(w) / 255 [px^2]."""
    second_blob_ratio: float = 0.1
    """A second blob of the same colour heavier than this fraction of the first makes the marker invalid."""
    elongation_margin: float = 1.35
    """Accepted axis ratio = margin x the sphere's perspective elongation sqrt(1 + x^2 + y^2)."""
    max_skewness: float = 0.3
    """Largest accepted ``|third standardised moment|`` along the blob's principal axes (0 for an ellipse)."""
    border_px: int = IMAGE_BORDER_PX
    """A blob reaching within this many pixels of the image border is clipped, hence invalid."""
    small_blob_px: float = 15.0
    """Below this weighted area [px^2] (a sphere's image under ~2.2 px in radius) a blob is too few pixels for the
    shape tests: the elongation limit becomes ``small_elongation_margin`` and skewness is not tested (the pixel
    pattern of a 1.2-2.2 px disk reaches an axis ratio of 2.1 and a skewness of 1.2); a small blob touching another
    marker's blob is invalid (it may be partly hidden by it)."""
    small_elongation_margin: float = 2.2
    """Accepted axis ratio of a small blob = margin x the sphere's perspective elongation (thin slivers of a
    larger, mostly hidden marker are still refused)."""
    sphere_centroid: bool = True
    """With ``fx`` given, correct the centroid of a sphere's image to the image of its centre (module docstring)."""


@dataclass(frozen=True)
class Detection:
    """Detected marker image positions [px] in the order L, M, R. Invalid entries hold NaN."""

    u: np.ndarray
    """Image columns (growing to the right), shape (3,)."""
    v: np.ndarray
    """Image rows (growing downwards), shape (3,)."""
    valid: np.ndarray
    """Per-point validity, shape (3,) bool."""
    area_px: np.ndarray
    """Weighted blob areas sum(w) / 255 [px^2], shape (3,); 0 when no blob."""

    @property
    def uv(self) -> np.ndarray:
        """(u, v) per point, shape (3, 2)."""
        return np.stack([self.u, self.v], -1)


def dominance(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour-dominance weights (red, green, blue): I_c - max(other channels), clipped at 0; uint8 (H, W)."""
    r, g, b = cv2.split(np.ascontiguousarray(rgb, dtype=np.uint8))
    # cv2.subtract saturates: negative dominance -> 0
    return cv2.subtract(r, cv2.max(g, b)), cv2.subtract(g, cv2.max(r, b)), cv2.subtract(b, cv2.max(r, g))


def _planes(rgb: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(cv2.split(np.ascontiguousarray(rgb, dtype=np.uint8)))


def _dominance_of(planes: tuple[np.ndarray, ...], channel: int) -> np.ndarray:
    """The weight image of one colour (0 red, 1 green, 2 blue) from the image's planes, as :func:`dominance`."""
    others = [planes[c] for c in range(3) if c != channel]
    return cv2.subtract(planes[channel], cv2.max(others[0], others[1]))


class _Blob(NamedTuple):
    """One marker's detection: (u, v) [px], validity, weighted area [px^2], the blob's bounding box (x0, y0,
    width, height) [px] in the whole image (zeros when no blob) and ``extent``, the bounding box of every pixel of
    the marker's colour that was searched (the blob and any other component: what a ROI must hold whole)."""

    u: float
    v: float
    valid: bool
    area: float
    box: tuple[int, int, int, int] = (0, 0, 0, 0)
    extent: tuple[int, int, int, int] = (0, 0, 0, 0)


def _detect_one(
    w: np.ndarray,
    params: DetectorParams,
    fx: float | None,
    cx: float,
    cy: float,
    offset: tuple[int, int] = (0, 0),
    shape: tuple[int, int] | None = None,
) -> _Blob:
    """One marker from its weight image w (h, w) uint8: a crop of the whole image's at column, row ``offset``
    [px], the whole image being ``shape`` = (height, width) [px] (default: w itself)."""
    nan = float("nan")
    height, width = w.shape if shape is None else shape
    x_off, y_off = offset
    mask = cv2.compare(w, params.weight_floor, cv2.CMP_GE)  # type: ignore[call-overload]  # scalar src2: 255 where the colour dominates
    x_roi, y_roi, w_roi, h_roi = cv2.boundingRect(mask)  # all candidate pixels; usually one small blob
    if w_roi == 0 or h_roi == 0:
        return _Blob(nan, nan, False, 0.0)
    w = w[y_roi : y_roi + h_roi, x_roi : x_roi + w_roi]
    mask = mask[y_roi : y_roi + h_roi, x_roi : x_roi + w_roi]
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    sums = np.bincount(labels.ravel(), weights=w.ravel(), minlength=n)[1:]  # weight of each component
    best = int(np.argmax(sums)) + 1
    area = float(sums[best - 1]) / 255.0
    x_roi, y_roi = x_roi + x_off, y_roi + y_off  # from here on, coordinates in the whole image
    x0, y0, bw, bh = (int(stats[best, k]) for k in range(4))
    x0, y0 = x0 + x_roi, y0 + y_roi
    box, extent = (x0, y0, bw, bh), (x_roi, y_roi, w_roi, h_roi)
    if area < params.min_area_px:
        return _Blob(nan, nan, False, area, box, extent)
    if n > 2 and float(np.partition(sums, -2)[-2]) > params.second_blob_ratio * sums[best - 1]:
        return _Blob(nan, nan, False, area, box, extent)
    b = params.border_px
    if x0 < b or y0 < b or x0 + bw > width - b or y0 + bh > height - b:
        return _Blob(nan, nan, False, area, box, extent)

    # sub-pixel weighted centroid and central moments of the blob (OpenCV's, weighted by w; pixel centres at
    # integer + 0.5)
    blob = cv2.bitwise_and(w, mask) if n == 2 else np.where(labels == best, w, 0).astype(np.uint8)
    m = cv2.moments(blob, binaryImage=False)
    total = m["m00"]
    u, v = m["m10"] / total + 0.5 + x_roi, m["m01"] / total + 0.5 + y_roi
    cuu, cvv, cuv = m["mu20"] / total, m["mu02"] / total, m["mu11"] / total
    tr, det = cuu + cvv, cuu * cvv - cuv * cuv
    disc = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
    lam_max, lam_min = tr / 2.0 + disc, tr / 2.0 - disc
    # a sphere's image is an ellipse elongated radially by sqrt(1 + x^2 + y^2) (normalised coordinates x, y);
    # pixelisation adds about 1/12 px^2 to each variance, removed before comparing (floored alike: 1 px has ratio 1)
    ratio = math.sqrt(max(lam_max - 1.0 / 12.0, 1e-12) / max(lam_min - 1.0 / 12.0, 1e-12))
    expected = 1.0 if fx is None else math.sqrt(1.0 + ((u - cx) / fx) ** 2 + ((v - cy) / fx) ** 2)
    small = area < params.small_blob_px
    if ratio > (params.small_elongation_margin if small else params.elongation_margin) * expected:
        return _Blob(nan, nan, False, area, box, extent)
    # an ellipse is centrally symmetric: its third moments vanish; a partly hidden blob is skewed. Along the
    # direction (c, s): E[d^3] = c^3 mu30 + 3 c^2 s mu21 + 3 c s^2 mu12 + s^3 mu03, var = c^2 mu20 + ...
    half_angle = 0.5 * math.atan2(2.0 * cuv, cuu - cvv)
    skew = 0.0
    for axis in (half_angle, half_angle + 0.5 * math.pi):
        c, s = math.cos(axis), math.sin(axis)
        var = (c * c * m["mu20"] + 2.0 * c * s * m["mu11"] + s * s * m["mu02"]) / total
        third = (
            c**3 * m["mu30"] + 3.0 * c * c * s * m["mu21"] + 3.0 * c * s * s * m["mu12"] + s**3 * m["mu03"]
        ) / total
        skew = max(skew, abs(third) / max(var, 1e-12) ** 1.5)
    if not small and skew > params.max_skewness:
        return _Blob(nan, nan, False, area, box, extent)
    if fx is not None and params.sphere_centroid:
        # a sphere's image is centred at x (1 + b^2): b^2 from the minor-axis variance b^2 / 4 (normalised)
        b2 = 4.0 * max(lam_min - 1.0 / 12.0, 0.0) / (fx * fx)
        u, v = cx + (u - cx) / (1.0 + b2), cy + (v - cy) / (1.0 + b2)
    return _Blob(u, v, True, area, box, extent)


def _gap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> int:
    """Empty pixels between two boxes (x0, y0, width, height), the larger of the two axes' gaps (< 0: overlap)."""
    gx = max(b[0] - (a[0] + a[2]), a[0] - (b[0] + b[2]))
    gy = max(b[1] - (a[1] + a[3]), a[1] - (b[1] + b[3]))
    return max(gx, gy)


def _hidden_small(blobs: list[_Blob], params: DetectorParams) -> list[_Blob]:
    """The blobs with a small one touching another marker's blob (within a pixel) made invalid: it may be the
    visible part of a marker behind the other, which its shape cannot tell at that size."""
    out = []
    for k, b in enumerate(blobs):
        if b.valid and b.area < params.small_blob_px:
            if any(o.box[2] > 0 and _gap(b.box, o.box) <= 1 for j, o in enumerate(blobs) if j != k):
                b = _Blob(float("nan"), float("nan"), False, b.area, b.box)
        out.append(b)
    return out


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an RGB image of shape (H, W, 3), got {rgb.shape}")
    return rgb


def _detection(blobs: list[_Blob]) -> Detection:
    return Detection(
        u=np.array([b.u for b in blobs], dtype=float),
        v=np.array([b.v for b in blobs], dtype=float),
        valid=np.array([b.valid for b in blobs], dtype=bool),
        area_px=np.array([b.area for b in blobs], dtype=float),
    )


def detect_markers(rgb: np.ndarray, fx: float | None = None, params: DetectorParams | None = None) -> Detection:
    """Detect L, M, R in an RGB uint8 image (H, W, 3); ``fx`` [px] sharpens the occlusion (shape) test and
    corrects each centroid to the image of the sphere's centre (``params.sphere_centroid``).

    Returns image coordinates (u, v) [px] and validity per point; see the module docstring for the rules.
    """
    rgb = _check_rgb(rgb)
    params = params or DetectorParams()
    height, width = rgb.shape[:2]
    weights = dominance(rgb)
    cx, cy = width / 2.0, height / 2.0
    blobs = [_detect_one(weights[POINT_CHANNELS[name]], params, fx, cx, cy) for name in POINT_NAMES]
    return _detection(_hidden_small(blobs, params))


class FrameSource(Protocol):
    """A camera frame that hands out its pixels on demand (a renderer that reads back only what is asked for).

    ``shape`` is (height, width) [px]; ``region(x0, y0, x1, y1)`` the RGB uint8 pixels of columns x0..x1-1 and
    rows y0..y1-1 (image coordinates: origin top left, v down), shape (y1 - y0, x1 - x0, 3); ``whole()`` the
    whole RGB image (H, W, 3). Both are valid only until the source's next frame.
    """

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the frame [px]."""
        ...

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The RGB pixels of the rectangle [x0, x1) x [y0, y1) [px], (y1 - y0, x1 - x0, 3) uint8."""
        ...

    def whole(self) -> np.ndarray:
        """The whole RGB image, (H, W, 3) uint8."""
        ...


class _ArrayFrame:
    """A FrameSource over an RGB image already in memory."""

    def __init__(self, rgb: np.ndarray) -> None:
        self.rgb = _check_rgb(rgb)
        self.shape = (int(self.rgb.shape[0]), int(self.rgb.shape[1]))

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        return self.rgb[y0:y1, x0:x1]

    def whole(self) -> np.ndarray:
        return self.rgb


class MarkerTracker:
    """:func:`detect_markers` over a sequence of frames, each marker looked for in a region of interest (ROI).

    A marker's ROI is a square around where it is expected: its last valid position moved on by its image motion d
    [px], of half side ``roi_radii`` radii r = sqrt(area / pi) of its last blob plus ``roi_margin_px`` plus half the
    length of d [px], its edges floored / ceiled to whole pixels and clipped to the image. d is the marker's image
    velocity when the previous frame saw it, else 0; the velocity is its motion between the last two consecutive
    frames that both saw it (0 until two have, after the start or :meth:`reset`; a jump across a frame that missed
    it is not one). A window narrower than 3 px along either axis (a prediction mostly off the image) is no ROI. The
    result is the whole-image detector's when the marker is found valid and whole inside the ROI (its blob more than
    a pixel from every ROI edge that is not the image border: then its connected component, weights and moments are
    those of the whole image). Otherwise (no ROI, nothing, a clipped, split or partly hidden blob, a blob reaching
    the ROI's edge) the whole image is searched for it, as ``detect_markers`` does. "Whole inside" holds for every
    pixel of the marker's colour the ROI holds, not only its blob: a second blob of that colour reaching the ROI's
    edge (a distractor straddling it, of which the ROI sees only a part) sends the search to the whole image too,
    where all of it is weighed against the marker. What a ROI cannot see is a second blob of the marker's colour
    wholly outside it (a distractor elsewhere in the image), which the whole-image detector would report as
    ambiguous.

    ``roi_detections`` and ``full_detections`` count the markers found each way (for tests and profiling).
    """

    def __init__(
        self, params: DetectorParams | None = None, *, roi_radii: float = 3.0, roi_margin_px: float = 8.0
    ) -> None:
        self.params = params or DetectorParams()
        self.roi_radii = float(roi_radii)  #: ROI half side, in blob radii sqrt(area / pi)
        self.roi_margin_px = float(roi_margin_px)  #: added to the ROI half side [px]
        self.roi_detections = 0  #: markers whose detection came from their ROI
        self.full_detections = 0  #: markers searched in the whole image
        self.reset()

    def reset(self) -> None:
        """Forget where the markers were (the next frame is searched whole)."""
        self._last: list[tuple[float, float, float] | None] = [None, None, None]  # (u, v, radius) [px]
        self._velocity: list[tuple[float, float]] = [(0.0, 0.0)] * 3  # [px per frame]
        self._seen_last_frame = [False, False, False]

    def _roi(self, k: int, width: int, height: int) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) [px] of marker k's ROI in the image, None when there is nothing to predict from."""
        last = self._last[k]
        if last is None:
            return None
        u, v, radius = last
        du, dv = self._velocity[k] if self._seen_last_frame[k] else (0.0, 0.0)
        half = self.roi_radii * radius + self.roi_margin_px + 0.5 * math.hypot(du, dv)
        uc, vc = u + du, v + dv
        x0, x1 = max(int(math.floor(uc - half)), 0), min(int(math.ceil(uc + half)), width)
        y0, y1 = max(int(math.floor(vc - half)), 0), min(int(math.ceil(vc + half)), height)
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        return x0, y0, x1, y1

    def detect(self, frame: np.ndarray | FrameSource, fx: float | None = None) -> Detection:
        """Detect L, M, R in the next frame: an RGB uint8 image (H, W, 3), or a :class:`FrameSource` (then only
        the ROIs are read, and the whole image only where a marker is searched in it); ``fx`` [px] as in
        detect_markers."""
        source = _ArrayFrame(frame) if isinstance(frame, np.ndarray) else frame
        params = self.params
        height, width = source.shape
        cx, cy = width / 2.0, height / 2.0
        blobs: list[_Blob | None] = [None, None, None]
        rois = [self._roi(k, width, height) for k in range(3)]
        boxes = [r for r in rois if r is not None]
        if boxes:  # one read of the ROIs' bounding box (the markers are usually close together)
            bx0, by0 = min(r[0] for r in boxes), min(r[1] for r in boxes)
            bx1, by1 = max(r[2] for r in boxes), max(r[3] for r in boxes)
            block = source.region(bx0, by0, bx1, by1)
        for k, name in enumerate(POINT_NAMES):
            roi = rois[k]
            if roi is None:
                continue
            x0, y0, x1, y1 = roi
            crop = block[y0 - by0 : y1 - by0, x0 - bx0 : x1 - bx0]
            w = _dominance_of(_planes(crop), POINT_CHANNELS[name])
            blob = _detect_one(w, params, fx, cx, cy, (x0, y0), (height, width))
            bx, by, bw, bh = blob.extent  # the blob and any other pixel of its colour in the ROI
            inside = (
                (bx > x0 or x0 == 0)
                and (by > y0 or y0 == 0)
                and (bx + bw < x1 or x1 == width)
                and (by + bh < y1 or y1 == height)
            )
            if blob.valid and inside:
                blobs[k] = blob
                self.roi_detections += 1
        planes = None
        for k, name in enumerate(POINT_NAMES):
            if blobs[k] is None:  # the whole image, as detect_markers
                planes = _planes(_check_rgb(source.whole())) if planes is None else planes
                blobs[k] = _detect_one(_dominance_of(planes, POINT_CHANNELS[name]), params, fx, cx, cy)
                self.full_detections += 1
        found = _hidden_small([b for b in blobs if b is not None], params)
        for k, b in enumerate(found):
            if b.valid:
                last = self._last[k]
                if last is not None and self._seen_last_frame[k]:
                    self._velocity[k] = (b.u - last[0], b.v - last[1])
                self._last[k] = (b.u, b.v, math.sqrt(b.area / math.pi))
            self._seen_last_frame[k] = b.valid
        return _detection(found)
