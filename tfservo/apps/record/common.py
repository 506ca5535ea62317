"""What the drawing parts share: the timeline, the trajectory row layout, the colours and the column helpers.

Frames (docs/design.rst): planar poses g = (x [m], y [m], theta [rad]) in the world frame F_o; the 3-D drawing is
z up, the planar poses lifted to z = 0. Times are simulation seconds on the ``sim_time`` timeline.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt
import rerun as rr

from tfservo.apps import style
from tfservo.runner.trajectory import COLUMNS

#: The timeline everything is logged on: simulation time [s], a duration timeline.
TIMELINE = "sim_time"

#: The image space of the camera (the Pinhole is logged by the scene, the image and points by the camera view).
CAMERA_IMAGE = "world/robot/camera/image"
#: Rows of pixels above the camera image (v < 0) holding the overlay's legend and readout; the default blueprint
#: shows them with the image.
CAMERA_MARGIN_PX = 80.0

#: The trajectory.csv columns (docs/formats.rst, defined once in tfservo.runner.trajectory) a row carries; missing ones
#: are NaN.
ROW_KEYS = COLUMNS
_K = {k: i for i, k in enumerate(ROW_KEYS)}

Color = tuple[int, int, int]

#: The application id of every recording of the scenario ``name`` is ``tfservo-<name>``: one per scenario, so the
#: viewer keeps one layout per scenario and two scenarios' recordings never share one (each run has its own
#: recording id). Not ``tfservo/<name>``: Rerun 0.41 rewrites an id with "/" or "." to ``tfservo-<name><hash>``.
APP_PREFIX = "tfservo-"


def application_id(scenario_name: str) -> str:
    """``tfservo-<scenario name>``, the Rerun application id of a scenario's recordings."""
    return APP_PREFIX + scenario_name


# Colours (RGB, 0..255). Whatever figure.png also draws comes from tfservo.apps.style (one label, colour and dash per
# series); the C_* names are those styles' colours, for the drawing modules and for users' own overlays.
#: The target points L (red), M (green), R (blue), as RGB tuples.
C_POINTS: tuple[Color, Color, Color] = ((230, 50, 50), (40, 190, 70), (60, 110, 240))
POINT_COLORS = np.array(C_POINTS, dtype=np.uint8)  #: :data:`C_POINTS` as a (3, 3) uint8 array
C_ACTUAL: Color = style.NORM_G.rgb  #: the true robot (pose g_om, path) and ||g||
C_ESTIMATED: Color = style.NORM_ZHAT.rgb  #: the estimated robot (pose, path) and ||z_hat||
C_REFERENCE: Color = style.REFERENCE.rgb  #: the reference frame F_r (pose g_or, path)
C_DETECTED: Color = style.DETECTED.rgb  #: the detected image points (rings in the camera view)
C_PREDICTED: Color = style.PREDICTED.rgb  #: the image points predicted from the estimate g_hat (dots)
C_TRUE: Color = style.TRUE_PROJECTION.rgb  #: the exact projection of the true markers (crosses)
C_EPS: Color = style.EPS_F.rgb  #: the ideal-tracking bound eps_f on ||g||
C_BOUND: Color = style.BOUND_IDEAL.rgb  #: the a-priori ideal-case bound on ||g||, bound_ideal (tfservo.runner.theory)
C_BOUND_CHECK: Color = style.BOUND_CHECK.rgb  #: the bound the scenario's ultimate-bound check uses
C_BOUND_G1: Color = style.BOUND_OBSERVED_G1.rgb  #: the bound of Proposition IV.1 with the observed gamma1
#: Wireframes that must read on the dark and the light theme alike (camera frustum, target frame): mid grey,
#: never white.
C_FRAME: Color = (128, 128, 128)


def time_index(t: np.ndarray | Sequence[float]) -> list[rr.TimeColumn]:
    """The ``indexes`` argument of ``send_columns`` for sim times ``t`` [s], shape (n,)."""
    return [rr.TimeColumn(TIMELINE, duration=t)]


def row_values(row: Mapping[str, float]) -> list[float]:
    """One trajectory row as floats in ROW_KEYS order, NaN for the missing keys."""
    return [float(row.get(k, math.nan)) for k in ROW_KEYS]


class StepRows:
    """A batch of n control steps: ``values`` (n, len(ROW_KEYS)), columns in ROW_KEYS order, in the units of
    trajectory.csv (m, rad, s)."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = np.asarray(values, dtype=float).reshape(-1, len(ROW_KEYS))

    def __len__(self) -> int:
        return len(self.values)

    def __getitem__(self, key: str) -> np.ndarray:
        """Column ``key`` of the batch, shape (n,)."""
        return self.values[:, _K[key]]

    @property
    def t(self) -> np.ndarray:
        """Sim times [s], shape (n,)."""
        return self["t"]

    def index(self) -> list[rr.TimeColumn]:
        """The batch's ``sim_time`` index for ``send_columns``."""
        return time_index(self.t)

    def pose(self, prefix: str) -> np.ndarray:
        """Planar poses (x [m], y [m], theta [rad]) from the columns ``<prefix>_x, _y, _theta``, shape (n, 3)."""
        return self.values[:, [_K[f"{prefix}_x"], _K[f"{prefix}_y"], _K[f"{prefix}_theta"]]]


def quat_z(theta: npt.ArrayLike) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations by ``theta`` [rad] about z, shape (..., 4)."""
    half = 0.5 * np.asarray(theta, dtype=float)
    z = np.zeros_like(half)
    return np.stack([z, z, np.sin(half), np.cos(half)], -1)


def lift(xy: npt.ArrayLike, z: float = 0.0) -> np.ndarray:
    """(x, y) [m] of points or poses (..., >= 2) as 3-D points at height ``z`` [m], shape (..., 3)."""
    a = np.asarray(xy, dtype=float)
    return np.concatenate([a[..., :2], np.full(a.shape[:-1] + (1,), z)], -1)


def color_column(color: Color, n: int) -> np.ndarray:
    """``color`` repeated for n instances, shape (n, 3) uint8."""
    return np.tile(np.array(color, np.uint8), (n, 1))


def dashed(t0: float, t1: float, value: float, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A constant ``value`` over [t0, t1] [s] drawn dashed: (times, values) with a NaN in each gap.

    Rerun breaks a time-series line at a NaN, and SeriesLines has no dash style. n = round((t1 - t0) /
    ``period_s``) dashes (at least one) and the n - 1 gaps between them are equally long, so the line starts at
    t0 and ends at t1; each dash is its two end samples, each gap one NaN at its middle."""
    if not (t1 > t0) or period_s <= 0:
        return np.zeros(0), np.zeros(0)
    n = max(1, int(round((t1 - t0) / period_s)))
    length = (t1 - t0) / (2 * n - 1)
    starts = t0 + 2.0 * length * np.arange(n)
    times = np.stack([starts, starts + length, starts + 1.5 * length], -1).reshape(-1)[:-1]
    values = np.tile([value, value, np.nan], n)[:-1].astype(float)
    times[-1] = t1  # exactly, whatever the rounding
    return times, values
