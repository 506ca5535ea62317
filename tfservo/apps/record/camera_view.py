"""The camera view of a recording: the camera image and the target points seen in it.

Everything here is in the image space of the Pinhole at ``world/robot/camera/image`` (logged by the scene):
pixels (u, v), u right, v down, origin at the top-left corner of the image. A strip of
:data:`~tfservo.apps.record.common.CAMERA_MARGIN_PX` rows above the image (v < 0) holds the legend and the
per-frame readout. Colours, names: :mod:`tfservo.apps.style` (DETECTED, PREDICTED, TRUE_PROJECTION).

Entity layout:

- ``world/robot/camera/image``            the camera image (EncodedImage, JPEG; one in ``image_every`` frames);
  none for a kinematic run (no rendering): the drawn image plane below stands for it
- ``world/robot/camera/image/plane``      the image's border, the centre line u = c_x and the principal point
  (c_x, c_y) (static)
- ``world/robot/camera/image/note``       for a kinematic run, a line saying the points are the exact projection
- ``world/robot/camera/image/legend``     which mark is which (static): ring, dot, cross
- ``world/robot/camera/image/detected``   rings around the detected points L, M, R (the valid ones), labelled
  (labels hidden by default: they would cover the rendered markers)
- ``world/robot/camera/image/predicted``  dots where the estimate ĝ puts L, M, R: u = c_x - f_x phi_s(ĝ, xi)
  (section IV-A), v = c_y (the model is planar), per control step
- ``world/robot/camera/image/true``       crosses around the exact projection of the true markers (where known)
- ``world/robot/camera/image/readout``    per frame: "3/3 valid, detection error 0.08 px, estimate off by 2.1 px"
  (the valid detections against the true projection and against the estimate's points, mean distances)

Draw order, bottom to top: image, plane, crosses, rings, dots -- a predicted dot is never hidden under a ring.

Thread rule: every Rerun call is made on the caller's thread. The JPEG worker thread only encodes (a
module-level function holding no reference to a recorder or stream); the encoded images are sent from the
caller's thread, in time order. A RecordingStream dropped on the worker thread while another one was being
created on the main thread deadlocked inside Rerun.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import rerun as rr

from tfservo.apps import style
from tfservo.apps.record.common import CAMERA_IMAGE, CAMERA_MARGIN_PX, time_index
from tfservo.core.types import Intrinsics
from tfservo.laws.sensor import POINT_NAMES

# Camera images in flight on the encoder thread before a new one waits (bounds memory).
MAX_PENDING_IMAGES = 6
# Encoded images sent together in one send_columns call (a call costs ~0.25 ms whatever its length).
IMAGE_BATCH = 32


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an HxWx3 uint8 RGB image (OpenCV when installed, else Rerun's own encoder); ``quality`` 0-100.

    Makes no Rerun logging call: this is what runs on the encoder thread.
    """
    try:
        import cv2
    except ImportError:  # pragma: no cover - cv2 is a project dependency
        enc = rr.Image(image).compress(jpeg_quality=quality)
        return bytes(enc.blob.as_arrow_array()[0].values.to_numpy())  # type: ignore[union-attr]
    # cvtColor, not image[..., ::-1]: making the reversed view contiguous costs more than the encoding.
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding of a camera image failed")
    return buf.tobytes()


# Overlay marks, in pixels of a 640 px wide image (scaled with the image's width).
_RING_PX = 9.0  #: radius of a detected point's ring
_DOT_PX = 3.5  #: radius of a predicted point's dot
_CROSS_PX = (12.0, 19.0)  #: a true projection's cross: its four arms from / to this distance of the point
_RING_SEGMENTS = 12


def _circle(r: float) -> np.ndarray:
    """A closed polyline of radius ``r`` [px] around the origin, shape (_RING_SEGMENTS + 1, 2)."""
    a = np.linspace(0.0, 2.0 * np.pi, _RING_SEGMENTS + 1)
    return r * np.stack([np.cos(a), np.sin(a)], -1)


def _cross(r_in: float, r_out: float) -> np.ndarray:
    """The four arms (right, left, down, up) of a cross with a hole of radius ``r_in``, shape (4, 2, 2) [px]."""
    d = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    return np.stack([r_in * d, r_out * d], 1)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """The points of one camera frame at sim time ``t`` [s]: ``detected`` and ``true`` (the exact projection of
    the true markers) pixels (u, v) of L, M, R, shape (3, 2) (NaN where absent), ``valid`` (3,) bool for the
    detections; ``predicted``, where the estimate of the frame's step puts them (None: not known yet)."""

    t: float
    detected: np.ndarray
    true: np.ndarray
    valid: np.ndarray
    predicted: np.ndarray | None = None  #: (3, 2) where the estimate of this frame's step puts L, M, R [px]

    @classmethod
    def of(cls, t: float, detected_px: np.ndarray | None, true_px: np.ndarray | None, valid: np.ndarray) -> CameraFrame:
        """A frame from ``Recorder.log_camera``'s arguments (copied; None pixels become NaN)."""
        nan = np.full((3, 2), np.nan)
        return cls(
            float(t),
            nan if detected_px is None else np.array(detected_px, dtype=float).reshape(3, 2),
            nan if true_px is None else np.array(true_px, dtype=float).reshape(3, 2),
            np.array(valid, dtype=bool).reshape(3),
        )

    def with_predicted(self, predicted: np.ndarray) -> CameraFrame:
        """This frame with the estimate's points ``predicted`` (3, 2) [px]."""
        return CameraFrame(self.t, self.detected, self.true, self.valid, np.asarray(predicted, dtype=float))

    def readout(self) -> str:
        """'3/3 valid, detection error 0.08 px, estimate off by 2.1 px': the valid points, and the mean distance
        of the valid detections to the true projection and to the estimate's points, where known."""
        ok = self.valid & np.isfinite(self.detected).all(-1)
        text = f"{int(ok.sum())}/3 valid"
        for other, what in ((self.true, "detection error"), (self.predicted, "estimate off by")):
            both = ok & np.isfinite(other).all(-1) if other is not None else np.zeros(3, bool)
            if both.any():
                assert other is not None
                err = float(np.linalg.norm(self.detected[both] - other[both], axis=-1).mean())
                text += f", {what} {err:.2f} px"
        return text


class CameraView:
    """Draws the camera view: images through a one-thread JPEG encoder, points in column batches.

    ``intr``: the image size [px]; ``image_every``: one image is logged in this many ``log_image`` calls;
    ``jpeg_quality``: 0-100. Call ``drain`` then ``shutdown`` at the end (before the stream is flushed).
    """

    def __init__(self, rec: rr.RecordingStream, intr: Intrinsics, image_every: int, jpeg_quality: int) -> None:
        self._rec, self._intr = rec, intr
        self._image_every, self._jpeg_quality = int(image_every), int(jpeg_quality)
        self._n_calls = 0
        self._note_logged = False
        self._pool: ThreadPoolExecutor | None = None
        self._pending: deque[tuple[float, Future[bytes]]] = deque()  # (sim time [s], JPEG bytes being encoded)
        self._encoded: list[tuple[float, bytes]] = []  # encoded, in time order, not sent yet
        k = intr.width / 640.0
        self._ring, self._dot = _circle(_RING_PX * k), _DOT_PX * k
        self._cross = _cross(_CROSS_PX[0] * k, _CROSS_PX[1] * k)

    def log_static(self) -> None:
        """The drawn image plane (border, centre line u = c_x, principal point), the legend, the marks' styles."""
        intr, rec = self._intr, self._rec
        w, h, cx, cy = float(intr.width), float(intr.height), float(intr.cx), float(intr.cy)
        pp = 0.5 * self._cross[0, 1, 0]  # the principal point's cross: half a true-projection cross
        rec.log(
            f"{CAMERA_IMAGE}/plane",
            rr.LineStrips2D(
                [
                    [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]],
                    [[cx, 0.0], [cx, h]],
                    [[cx - pp, cy], [cx + pp, cy]],
                ],
                colors=[[128, 128, 128]],
                radii=0.75,
                labels=["image border", "u = c_x", "principal point (c_x, c_y)"],
                show_labels=False,
                draw_order=5.0,
            ),
            static=True,
        )
        # The legend, in the strip above the image: one mark of each kind, its name beside it.
        y = -0.75 * CAMERA_MARGIN_PX
        xs = np.array([0.04, 0.36, 0.7]) * w
        det_c, pred_c, true_c = style.DETECTED.rgb, style.PREDICTED.rgb, style.TRUE_PROJECTION.rgb
        rec.log(
            f"{CAMERA_IMAGE}/legend/marks",
            rr.LineStrips2D(
                [self._ring + [xs[0], y], *(self._cross + [xs[2], y])],
                colors=[det_c] + [true_c] * 4,
                radii=1.0,
                draw_order=30.0,
            ),
            static=True,
        )
        rec.log(
            f"{CAMERA_IMAGE}/legend/names",
            rr.Points2D(
                [[xs[0], y], [xs[1], y], [xs[2], y]],
                colors=[det_c, pred_c, true_c],
                radii=[0.01, self._dot, 0.01],
                labels=[style.DETECTED.label, style.PREDICTED.label, style.TRUE_PROJECTION.label],
                show_labels=True,
                draw_order=31.0,
            ),
            static=True,
        )
        # The marks' fixed styles (the per-frame columns carry positions, and labels for the rings).
        rec.log(
            f"{CAMERA_IMAGE}/detected",
            rr.LineStrips2D.from_fields(colors=[det_c], radii=1.2, show_labels=False, draw_order=20.0),
            static=True,
        )
        rec.log(
            f"{CAMERA_IMAGE}/true",
            rr.LineStrips2D.from_fields(colors=[true_c], radii=1.0, draw_order=15.0),
            static=True,
        )
        rec.log(
            f"{CAMERA_IMAGE}/predicted",
            rr.Points2D.from_fields(colors=[pred_c], radii=self._dot, draw_order=40.0),
            static=True,
        )
        rec.log(
            f"{CAMERA_IMAGE}/readout",
            rr.Points2D.from_fields(colors=[[128, 128, 128]], radii=0.01, show_labels=True, draw_order=31.0),
            static=True,
        )

    def log_image(self, t: float, image: np.ndarray | None) -> None:
        """The image of one frame at ``t`` [s], HxWx3 uint8 RGB, decimated by ``image_every``; for None (a
        kinematic run) a note, once, that the drawn image plane stands for the image. Each new image first sends
        the encodings finished by then."""
        call = self._n_calls
        self._n_calls += 1
        if image is not None:
            if call % self._image_every == 0:
                # the encoder needs an image nobody changes meanwhile: a read-only array owning its pixels (the
                # rendered camera's) is taken as it is, anything else copied
                own = isinstance(image, np.ndarray) and image.flags.owndata and not image.flags.writeable
                self._submit(float(t), image if own and image.dtype == np.uint8 else np.array(image, np.uint8))
        elif not self._note_logged:
            self._note_logged = True
            intr = self._intr
            self._rec.log(
                f"{CAMERA_IMAGE}/note",
                rr.Points2D(
                    [[0.5 * intr.width, 0.92 * intr.height]],
                    colors=[[128, 128, 128]],
                    radii=0.01,
                    labels=["no rendering (kinematic run): the marks are the exact projection φ (section V)"],
                    show_labels=True,
                ),
                static=True,
            )

    def log_points(self, frames: Sequence[CameraFrame]) -> None:
        """Rings at the detected (valid and finite) points, crosses at the true projections (finite), and the
        readout, of a batch of frames, one row per frame."""
        if not frames:
            return
        idx = time_index([f.t for f in frames])
        valid = np.stack([f.valid for f in frames])
        det = np.stack([f.detected for f in frames])
        true = np.stack([f.true for f in frames])
        ok = valid & np.isfinite(det).all(-1)
        labels = np.broadcast_to(np.array(POINT_NAMES), ok.shape)
        self._rec.send_columns(
            f"{CAMERA_IMAGE}/detected",
            indexes=idx,
            columns=rr.LineStrips2D.columns(strips=det[ok][:, None, :] + self._ring[None], labels=labels[ok]).partition(
                ok.sum(1)
            ),
        )
        fin = np.isfinite(true).all(-1)
        arms = (true[fin][:, None, None, :] + self._cross[None]).reshape(-1, 2, 2)
        self._rec.send_columns(
            f"{CAMERA_IMAGE}/true",
            indexes=idx,
            columns=rr.LineStrips2D.columns(strips=arms).partition(4 * fin.sum(1)),
        )
        y = -0.3 * CAMERA_MARGIN_PX
        n = len(frames)
        self._rec.send_columns(
            f"{CAMERA_IMAGE}/readout",
            indexes=idx,
            columns=rr.Points2D.columns(
                positions=np.tile([[0.5 * self._intr.width, y]], (n, 1)), labels=[f.readout() for f in frames]
            ),
        )

    def log_predicted(self, t: np.ndarray, px: np.ndarray) -> None:
        """Dots where the estimate puts L, M, R at sim times ``t`` (n,) [s]: pixels ``px`` (n, 3, 2), NaN where a
        point is behind the camera."""
        px = np.asarray(px, dtype=float).reshape(-1, 3, 2)
        fin = np.isfinite(px).all(-1)
        self._rec.send_columns(
            f"{CAMERA_IMAGE}/predicted",
            indexes=time_index(t),
            columns=rr.Points2D.columns(positions=px[fin]).partition(fin.sum(1)),
        )

    def drain(self) -> None:
        """Wait for every image still being encoded and send it."""
        self._send_done(wait_for=len(self._pending))
        self._send_encoded()

    def shutdown(self) -> None:
        """Stop the encoder thread; call ``drain`` first, or the images still pending are not sent."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _submit(self, t: float, image: np.ndarray) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tfservo-jpeg")
        # The worker gets the image and quality only (see the module docstring's thread rule).
        self._send_done(wait_for=len(self._pending) - MAX_PENDING_IMAGES + 1)
        self._pending.append((t, self._pool.submit(encode_jpeg, image, self._jpeg_quality)))

    def _send_done(self, wait_for: int = 0) -> None:
        """Collect encoded images in time order: all finished ones, waiting for at least the ``wait_for`` oldest;
        send them once :data:`IMAGE_BATCH` are there."""
        while self._pending and (wait_for > 0 or self._pending[0][1].done()):
            t, fut = self._pending.popleft()
            self._encoded.append((t, fut.result()))
            wait_for -= 1
        if len(self._encoded) >= IMAGE_BATCH:
            self._send_encoded()

    def _send_encoded(self) -> None:
        """Send the collected images in one call."""
        if not self._encoded:
            return
        times, blobs = zip(*self._encoded, strict=True)
        self._encoded = []
        self._rec.send_columns(
            CAMERA_IMAGE,
            indexes=time_index(list(times)),
            columns=rr.EncodedImage.columns(blob=list(blobs), media_type=["image/jpeg"] * len(blobs)),
        )
