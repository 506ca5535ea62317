"""Cameras: what a World's sensor delivers each frame, in the scenario's units.

``ProjectionCamera`` is the exact projection phi of section V from the world's true camera pose (the kinematic
backend's analytic sensor, and the MuJoCo backend's ``sensor: projection``). Detection noise is Gaussian on the
pixel column. ``LowPass`` is the first-order filter of section VI.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, cast, runtime_checkable

import numpy as np

from tfservo.core.interfaces import World
from tfservo.core.types import Intrinsics, Measurement
from tfservo.laws import kernels, sensor
from tfservo.parts import lanes

if TYPE_CHECKING:
    from tfservo.parts.vision import MarkerTracker


def _marker_tracker() -> MarkerTracker:
    from tfservo.parts.vision import (
        MarkerTracker,  # cv2 is imported with the first rendered camera, not with this module
    )

    return MarkerTracker()


def exact_pixels(g_ts: np.ndarray, geom: sensor.Geometry, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Exact (u, v) [px] of L, M, R from g_ts (F_s in F_t; m, m, rad) and their visibility; the points are at the
    camera's height, so v = c_y."""
    s = sensor.phi(g_ts, geom.points_t)
    u = intr.to_pixels(s)
    px = np.stack([u, np.full(3, intr.cy)], -1)
    return px, sensor.visible(g_ts, geom.points_t, intr)


def to_units(u_px: np.ndarray, intr: Intrinsics, units: str) -> np.ndarray:
    """Pixel columns u [px] to the signal in scenario units: u itself, or s = Y/X (docs/design.rst: u = c_x - f_x s)."""
    return np.asarray(u_px, dtype=float) if units == "pixels" else intr.to_metric(u_px)


@dataclass
class _Camera:
    """What every camera needs: the world's geometry, intrinsics, signal units, pixel noise and the run's RNG."""

    geom: sensor.Geometry
    intr: Intrinsics
    units: str
    noise_px: float  #: sigma of the Gaussian noise added to each detected column [px]
    rng: np.random.Generator


@dataclass
class ProjectionCamera(_Camera):
    """The analytic sensor: s = phi(g_ts) from the world's true g_ts, plus optional pixel noise.

    It sees what the rendered camera's detector would (:func:`tfservo.laws.kernels.marker_detected`): a marker sphere
    of ``marker_radius`` [m] is detected only when its whole image lies inside the image (``border_px`` from the
    border) and covers at least ``min_area_px`` [px^2]; a far or out-of-view target is lost, as with the renderer.
    """

    marker_radius: float = sensor.DEFAULT_MARKER_RADIUS_M  #: radius of the marker spheres [m]
    min_area_px: float = sensor.MIN_MARKER_AREA_PX  #: the detector's smallest marker image [px^2]
    border_px: float = sensor.IMAGE_BORDER_PX  #: a marker image closer than this to the border is clipped [px]

    def __post_init__(self) -> None:
        self._points = tuple((float(x), float(y)) for x, y in self.geom.points_t)
        i = self.intr
        self._fx, self._cx, self._cy = float(i.fx), float(i.cx), float(i.cy)
        self._limits = (
            float(i.fx), float(i.width), float(i.height), float(self.marker_radius), float(self.min_area_px),
            float(self.border_px),
        )  # fmt: skip
        self._o: kernels.Ops = kernels.SCALAR
        self._noise = lanes.RngLanes([self.rng], None)

    def measure(self, world: World) -> Measurement:
        """The exact projection s = Y/X from the world's true g_ts (phi, section V), u = c_x - f_x s, Gaussian
        pixel noise on u; NaN pixels where a point is not detectable (behind the camera, its image not wholly
        inside the image, or smaller than the detector accepts)."""
        f = self.lane_frame(world)
        cy, u, ok = self._cy, f.u, f.valid
        px_true = np.array([[u_t, cy] for u_t in f.true_u or ()])
        px = np.array([[u[0], f.v[0]], [u[1], f.v[1]], [u[2], f.v[2]]])
        return Measurement(np.array(f.s), np.array(ok), px, None, px_true)

    # ------------------------------------------------------------------------------ lanes (tfservo.parts.lanes)
    @classmethod
    def batched(cls, parts: Sequence[ProjectionCamera], index: np.ndarray) -> ProjectionCamera:
        """The cameras ``parts[index[k]]`` on N lanes: one geometry and image, each lane's noise from its
        member's generator (the stream its calibration left)."""
        c0 = parts[0]
        out = dataclasses.replace(c0)
        out._o = kernels.VECTOR
        out._noise = lanes.RngLanes([p.rng for p in parts], index)
        return out

    def lane_frame(self, world: World) -> lanes.Frame:
        """One frame on lanes: the exact column u = c_x - f_x Y/X of each point from the true g_ts, the
        detector's test (:func:`tfservo.laws.kernels.marker_detected`), Gaussian noise on u; NaN where not
        detected."""
        o = self._o
        fx, cx, cy = self._fx, self._cx, self._cy
        lim, nan = self._limits, math.nan
        (X0, Y0), (X1, Y1), (X2, Y2) = kernels.points_in_camera(o, lanes.g_ts_of(world), self._points)
        if o is kernels.SCALAR:  # floats divide by zero with an error (arrays give inf)
            inf, sign = math.inf, math.copysign
            u_true = [
                cx - fx * (Y0 / X0 if X0 != 0.0 else sign(inf, Y0)),
                cx - fx * (Y1 / X1 if X1 != 0.0 else sign(inf, Y1)),
                cx - fx * (Y2 / X2 if X2 != 0.0 else sign(inf, Y2)),
            ]
        else:
            u_true = [cx - fx * (Y0 / X0), cx - fx * (Y1 / X1), cx - fx * (Y2 / X2)]
        detected, (f_, w_, h_, r_, a_, b_) = kernels.marker_detected, lim  # positional: no argument tuple per call
        ok = [
            detected(o, X0, Y0, f_, w_, h_, r_, a_, b_),
            detected(o, X1, Y1, f_, w_, h_, r_, a_, b_),
            detected(o, X2, Y2, f_, w_, h_, r_, a_, b_),
        ]
        u = u_true
        if self.noise_px > 0:
            n = self._noise.normal(self.noise_px)
            u = [u_true[0] + n[0], u_true[1] + n[1], u_true[2] + n[2]]
        where, ok0, ok1, ok2 = o.where, ok[0], ok[1], ok[2]
        if ok0 is True and ok1 is True and ok2 is True:  # one run, all three detected: nothing to blank
            v = [cy, cy, cy]
        else:  # NaN where not detected
            u = [where(ok0, u[0], nan), where(ok1, u[1], nan), where(ok2, u[2], nan)]
            v = [where(ok0, cy, nan), where(ok1, cy, nan), where(ok2, cy, nan)]
        s = u if self.units == "pixels" else [(cx - u[0]) / fx, (cx - u[1]) / fx, (cx - u[2]) / fx]
        return lanes.Frame(s, u, v, ok, u_true)


@dataclass
class LowPass:
    """First-order low-pass y' = (x - y) / tau, tau = 1 / (2 pi f_c), discretised exactly for a held input
    (section VI). :meth:`__call__` filters one signal (3,); :meth:`lanes` the signal of every lane, the loop's."""

    cutoff_hz: float  #: cut-off frequency f_c [Hz]
    state: np.ndarray | None = None  #: the filtered signal y (None before the first sample)

    def gain(self, dt: kernels.Num) -> kernels.Num:
        """a = 1 - exp(-2 pi f_c dt): y <- y + a (x - y) after dt [s] of held input."""
        return 1.0 - np.exp(-2.0 * np.pi * self.cutoff_hz * dt)

    def __call__(self, x: np.ndarray, dt: float) -> np.ndarray:
        if self.state is None:
            self.state = np.array(x, dtype=float)
        else:
            self.state = self.state + self.gain(dt) * (np.asarray(x, dtype=float) - self.state)
        return self.state.copy()

    def lanes(
        self, o: kernels.Ops, x: Sequence[kernels.Num], dt: kernels.Num, take: Any, first: Any, y: Sequence[kernels.Num]
    ) -> list[kernels.Num]:
        """The filtered signal (3 lanes) where ``take`` (a new sample x after dt), starting at x where ``first``;
        elsewhere the previous output ``y``."""
        a = self.gain(dt)
        return [o.where(take, o.where(first, x[j], y[j] + a * (x[j] - y[j])), y[j]) for j in range(3)]


@runtime_checkable
class RenderingWorld(World, Protocol):
    """A world that renders its pan camera and knows the exact pixels of the markers (the MuJoCo backend)."""

    def render(self) -> np.ndarray:
        """RGB image of the pan camera, (H, W, 3) uint8."""
        ...

    def true_pixels(self) -> np.ndarray:
        """Exact (u, v) [px] of L, M, R, shape (3, 2)."""
        ...

    def true_visible(self) -> np.ndarray:
        """Per point: in front of the camera and inside the field of view, shape (3,) bool."""
        ...


@dataclass
class RenderedCamera(_Camera):
    """The MuJoCo backend's camera: render the pan camera's image, detect L, M, R (tfservo.parts.vision), add optional
    pixel noise. ``true_px`` is MuJoCo's exact projection (camprojection sensors), for the detection error.

    Detection runs in regions of interest around where the previous frames saw the markers, with a whole-image
    search where that fails (:class:`tfservo.parts.vision.MarkerTracker`, ``tracker``): the same detections as
    :func:`tfservo.parts.vision.detect_markers` on each frame, at a fraction of the cost. With ``keep_images`` False
    (what :func:`tfservo.apps.api.run_scenario` sets when nothing records the run) a world that can (``render_frame``)
    reads back only those regions, and ``Measurement.image`` is None.
    """

    tracker: MarkerTracker = field(default_factory=lambda: _marker_tracker())  #: the frame-to-frame detector
    keep_images: bool = True  #: attach each frame's whole image to its Measurement (a recording needs them)
    _world_type: type | None = field(default=None, init=False, repr=False, compare=False)
    last_timings: tuple[float, float] | None = field(default=None, init=False, repr=False, compare=False)
    """(render, detection) wall seconds of the latest frame (the bench's stage split)."""

    def measure(self, world: World) -> Measurement:
        """Render, detect, add noise; ``world`` must be a :class:`RenderingWorld` (the MuJoCo backend)."""
        if type(world) is not self._world_type:  # a protocol isinstance costs ~50 us: once per world type
            if not isinstance(world, RenderingWorld):
                raise TypeError(f"a RenderedCamera needs a world that renders (got {type(world).__name__})")
            self._world_type = type(world)
        world = cast(RenderingWorld, world)
        render_frame = None if self.keep_images else getattr(world, "render_frame", None)
        t0 = time.perf_counter()
        if render_frame is not None:
            image = None
            frame = render_frame()
            t1 = time.perf_counter()
            det = self.tracker.detect(frame, fx=self.intr.fx)
        else:
            image = world.render()
            image.flags.writeable = False  # observers share it (a recorder encodes it on its own thread)
            t1 = time.perf_counter()
            det = self.tracker.detect(image, fx=self.intr.fx)
        self.last_timings = (t1 - t0, time.perf_counter() - t1)
        px = det.uv.copy()
        valid = np.asarray(det.valid, dtype=bool)
        if self.noise_px > 0:
            px[valid, 0] += self.rng.normal(0.0, self.noise_px, int(valid.sum()))
        true_px = world.true_pixels().astype(float)
        true_px[~world.true_visible()] = np.nan
        return Measurement(to_units(px[:, 0], self.intr, self.units), valid, px, image, true_px, det.uv)
