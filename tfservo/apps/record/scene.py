"""The 3-D scene and the top-down plane view of a recording.

Frames as in docs/design.rst. The 3-D drawing (``world``) is right-handed, z up; poses are the planar poses lifted to
z = 0 and rotated about z. The plane view draws the floor plane (x, y) [m] seen from above, y up.

Entity layout:

- ``world``                    ViewCoordinates RIGHT_HAND_Z_UP (static)
- ``world/robot``              g_om (Transform3D per step); ``body`` box and ``heading`` arrow in F_m (static)
- ``world/robot/camera``       g_ms = (d, lateral, xi) at height ``camera_height`` (Transform3D per step)
- ``world/robot/camera/image`` the Pinhole (optical axis i_s, FLU; static); the camera view draws below it
- ``world/robot_est``          g_or ghat, the pose the controller believes; same glyphs, wireframe
- ``world/reference``          g_or (Transform3D per step); ``axes`` of F_r (static)
- ``world/target``             g_ot = g_or g_tr^-1 (Transform3D per step); ``points`` L, M, R at the camera height
  and the ``frame`` triangle with posts to the floor (static)
- ``world/trails/<path>``      the actual / estimated / reference paths at z = 1 cm: step i logs the segment from
  point i - 1 to point i, each point sent once; the default blueprint shows these entities over the visible time
  range (-inf, cursor], so the path up to the current time is drawn (``TRAIL_ENTITIES``)
- ``plane/xy``                 mirrored transform (2-D views are y down; the floor is shown y up, in metres)
- ``plane/xy/robot``, ``plane/xy/robot_est``, ``plane/xy/reference``  the current poses as arrows
- ``plane/xy/target``          the target points L, M, R in the world
- ``plane/xy/paths/<path>``    the same trails as ``world/trails``, in 2-D
- ``plane/xy/start``, ``plane/xy/end``  the robot's first and last position, labelled (static; the end at close)
- ``plane/xy/whole/<path>``    the whole paths, faint (static, at close), under the paths so far
- ``plane/xy/grid``            grid lines over the region the run covered, labelled in metres, and
  ``plane/xy/legend`` the paths' names beside a sample of each (static, at close)
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import rerun as rr

from tfservo.apps.record.common import (
    C_ACTUAL,
    C_ESTIMATED,
    C_FRAME,
    C_REFERENCE,
    CAMERA_IMAGE,
    POINT_COLORS,
    Color,
    StepRows,
    color_column,
    lift,
    quat_z,
    time_index,
)
from tfservo.core.types import Intrinsics
from tfservo.laws import se2
from tfservo.laws.sensor import POINT_NAMES, Geometry


class _Body(NamedTuple):
    """A drawn pose: entity name under ``world/`` and ``plane/xy/``, its trail's name, colour, legend name."""

    entity: str
    trail: str
    color: Color
    name: str


_ROBOT = _Body("robot", "actual", C_ACTUAL, "robot (actual)")
_ROBOT_EST = _Body("robot_est", "estimated", C_ESTIMATED, "robot (estimated, g_or ĝ)")
_REFERENCE = _Body("reference", "reference", C_REFERENCE, "reference F_r")
_BODIES = (_ROBOT, _ROBOT_EST, _REFERENCE)

#: The trails' entities, (3-D view's, plane view's) per path: they are drawn over the visible time range
#: (-inf, cursor] (the default blueprint says so), every other entity latest-at.
TRAIL_ENTITIES: tuple[tuple[str, str], ...] = tuple(
    (f"world/trails/{b.trail}", f"plane/xy/paths/{b.trail}") for b in _BODIES
)
# The robot glyphs (real and estimated): (body, box fill mode, label).
_GLYPHS: tuple[tuple[_Body, Literal["solid", "majorwireframe"], str], ...] = (
    (_ROBOT, "solid", "robot"),
    (_ROBOT_EST, "majorwireframe", "estimate g_or ĝ"),
)


class ScenePoses(NamedTuple):
    """The world poses of one batch of n steps, (x [m], y [m], theta [rad]) in F_o, each shape (n, 3)."""

    robot: np.ndarray  # g_om, the actual robot
    robot_est: np.ndarray  # g_or ghat, the estimated robot
    reference: np.ndarray  # g_or
    target: np.ndarray  # g_ot = g_or g_tr^-1

    @classmethod
    def from_rows(cls, rows: StepRows, geom: Geometry) -> ScenePoses:
        """The poses from the ``om_*``, ``or_*`` and ``ghat_*`` columns and the target offset ``geom.g_tr``."""
        g_or = rows.pose("or")
        return cls(
            robot=rows.pose("om"),
            robot_est=se2.compose(g_or, rows.pose("ghat")),
            reference=g_or,
            target=se2.compose(g_or, se2.inverse(np.asarray(geom.g_tr, dtype=float))),
        )

    def bodies(self) -> tuple[tuple[_Body, np.ndarray], ...]:
        """(body, its poses) for the robot, its estimate and the reference."""
        return tuple(zip(_BODIES, (self.robot, self.robot_est, self.reference), strict=True))


class Trail:
    """One path drawn in both views: ``world/trails/<name>`` (3-D, z = 1 cm) and ``plane/xy/paths/<name>`` (2-D).

    Step i logs one segment, from the previous step's point to its own (step 0: a point), at its time: every
    point is sent once, as the end of its segment (and again as the start of the next). Shown over the visible
    time range (-inf, cursor] (:data:`TRAIL_ENTITIES`, the default blueprint), the segments up to the current
    time make the path so far.
    """

    def __init__(self, rec: rr.RecordingStream, name: str, color: Color) -> None:
        self._rec, self.name, self._color = rec, name, color
        self._last: np.ndarray | None = None  # the previous batch's last point (x, y) [m]

    def extend(self, xy: np.ndarray, t: np.ndarray) -> None:
        """Append points ``xy`` (n, 2) [m] of consecutive steps at sim times ``t`` (n,) [s]."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        n = len(pts)
        if not n:
            return
        first = pts[:1] if self._last is None else self._last[None]
        segs2 = np.stack([np.concatenate([first, pts[:-1]]), pts], 1)  # (n, 2 ends, 2)
        self._last = pts[-1].copy()
        idx = time_index(t)
        rgb = color_column(self._color, n)
        self._rec.send_columns(
            f"world/trails/{self.name}",
            indexes=idx,
            columns=rr.LineStrips3D.columns(strips=lift(segs2, 0.01), colors=rgb, radii=np.full(n, 0.01)),
        )
        self._rec.send_columns(
            f"plane/xy/paths/{self.name}",
            indexes=idx,
            columns=rr.LineStrips2D.columns(strips=segs2, colors=rgb, radii=np.full(n, 0.012)),
        )


class Scene:
    """The 3-D ``world`` and the top-down ``plane`` view: the static glyphs, then per-step poses and trails.

    ``geom``: target triangle, g_tr and camera mount; ``intr``: the pinhole; ``camera_height`` [m]: height of the
    camera and the target points in the drawing (the model is planar).
    """

    def __init__(self, rec: rr.RecordingStream, geom: Geometry, intr: Intrinsics, camera_height: float) -> None:
        self._rec, self._geom, self._intr = rec, geom, intr
        self._camera_height = float(camera_height)
        self._trails = {b.entity: Trail(rec, b.trail, b.color) for b in _BODIES}
        self._lo = np.full(2, np.inf)  # the region the paths and the target covered so far, (x, y) [m]
        self._hi = np.full(2, -np.inf)
        self._first: np.ndarray | None = None  # the robot's first and latest (x, y) [m]
        self._paths: dict[str, list[np.ndarray]] = {b.trail: [] for b in _BODIES}  # every batch's (x, y) [m]
        self._last: np.ndarray | None = None

    def log_static(self) -> None:
        """The glyphs in their own frames, the camera pinhole and the plane view's transform (static)."""
        rec, geom, intr, h = self._rec, self._geom, self._intr, self._camera_height
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # Robot (real and estimated): body box and heading arrow in F_m (i_m forward, j_m left).
        for body, fill, label in _GLYPHS:
            path = f"world/{body.entity}"
            rec.log(
                f"{path}/body",
                rr.Boxes3D(
                    centers=[[0.0, 0.0, 0.1]],
                    half_sizes=[[0.25, 0.2, 0.1]],
                    colors=[body.color],
                    fill_mode=fill,
                    radii=0.008,
                    labels=[label],
                    show_labels=False,
                ),
                static=True,
            )
            rec.log(
                f"{path}/heading",
                rr.Arrows3D(origins=[[0.0, 0.0, 0.22]], vectors=[[0.45, 0.0, 0.0]], colors=[body.color], radii=0.012),
                static=True,
            )
        rec.log(
            "world/reference/axes",
            rr.Arrows3D(
                origins=np.zeros((3, 3)),
                vectors=[[0.4, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 0.4]],
                colors=[[230, 60, 60], [60, 200, 60], [60, 110, 240]],
                radii=0.01,
                labels=["F_r", "", ""],
            ),
            static=True,
        )
        # Target: the three points at the camera height, the triangle and posts to the floor.
        pts = lift(geom.points_t, h)
        rec.log(
            "world/target/points",
            rr.Points3D(pts, colors=POINT_COLORS, radii=0.04, labels=list(POINT_NAMES)),
            static=True,
        )
        floor = pts.copy()
        floor[:, 2] = 0.0
        rec.log(
            "world/target/frame",
            rr.LineStrips3D([pts[[0, 1, 2, 0]], *np.stack([floor, pts], 1)], colors=[C_FRAME], radii=0.008),
            static=True,
        )
        # Camera: F_s has i_s along the optical axis, j_s left, z up: that is FLU for the pinhole.
        rec.log(
            CAMERA_IMAGE,
            rr.Pinhole(
                image_from_camera=intr.camera_matrix(),
                resolution=[intr.width, intr.height],
                camera_xyz=rr.ViewCoordinates.FLU,
                image_plane_distance=0.5,
                color=[*C_FRAME, 255],
                line_width=0.004,
            ),
            static=True,
        )
        # Plane view: 2D views are y down; a mirrored transform shows the floor y up, in true coordinates.
        rec.log("plane/xy", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)

    def log_steps(self, rows: StepRows) -> None:
        """A batch of steps: poses in 3-D, arrows and target points in the plane view, both views' trails."""
        poses = ScenePoses.from_rows(rows, self._geom)
        idx, n = rows.index(), len(rows)
        for body, g in poses.bodies():
            self._send_pose(f"world/{body.entity}", idx, g)
        self._send_pose("world/target", idx, poses.target)
        cam = np.stack([np.full(n, self._geom.d), np.full(n, self._geom.lateral), np.full(n, self._camera_height)], -1)
        self._rec.send_columns(
            "world/robot/camera",
            indexes=idx,
            columns=rr.Transform3D.columns(translation=cam, quaternion=quat_z(rows["xi"])),
        )
        # Plane view: current poses as arrows, the target points, growing trails.
        for body, g in poses.bodies():
            self._send_arrows(f"plane/xy/{body.entity}", idx, g, body.color)
        # The target points as poses (x, y, theta = 0) in F_t, composed with g_ot.
        pts_o = se2.compose(poses.target[:, None, :], lift(self._geom.points_t)[None])
        self._rec.send_columns(
            "plane/xy/target",
            indexes=idx,
            columns=rr.Points2D.columns(
                positions=pts_o[..., :2].reshape(-1, 2),
                colors=np.tile(POINT_COLORS, (n, 1)),
                radii=np.full(3 * n, 0.05),
            ).partition(np.full(n, 3)),
        )
        for body, g in poses.bodies():
            self._trails[body.entity].extend(g[:, :2], rows.t)
            self._paths[body.trail].append(g[:, :2].copy())
        # the grid covers the robot, the reference and the target (not the estimate, which may stray far early on)
        seen = np.concatenate([poses.robot[:, :2], poses.reference[:, :2], pts_o[..., :2].reshape(-1, 2)])
        seen = seen[np.isfinite(seen).all(-1)]
        if len(seen):
            self._lo, self._hi = np.minimum(self._lo, seen.min(0)), np.maximum(self._hi, seen.max(0))
        if n and self._first is None:
            self._first = poses.robot[0, :2].copy()
            self._marker("start", self._first, "start", "circle")
        if n:
            self._last = poses.robot[-1, :2].copy()

    def log_final(self) -> None:
        """At the end of the run: the robot's end marker, the plane view's grid over the region the run covered
        (labelled in metres) and its legend (static)."""
        if self._last is not None:
            self._marker("end", self._last, "end", "square")
        for body in _BODIES:  # the whole paths, faint, under the paths so far
            if self._paths[body.trail]:
                self._rec.log(
                    f"plane/xy/whole/{body.trail}",
                    rr.LineStrips2D(
                        [np.concatenate(self._paths[body.trail])],
                        colors=[[*body.color, 70]],
                        radii=0.008,
                        draw_order=-5.0,
                    ),
                    static=True,
                )
        if not np.isfinite(self._lo).all():
            return
        span = float(np.max(self._hi - self._lo))
        step = next((s for s in (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0) if span / s <= 10.0), 100.0)
        lo = np.floor(self._lo / step) * step - step
        hi = np.ceil(self._hi / step) * step + step
        xs = np.arange(lo[0], hi[0] + 0.5 * step, step)
        ys = np.arange(lo[1], hi[1] + 0.5 * step, step)
        strips = [[[x, lo[1]], [x, hi[1]]] for x in xs] + [[[lo[0], y], [hi[0], y]] for y in ys]
        rec = self._rec
        rec.log(
            "plane/xy/grid/lines",
            rr.LineStrips2D(strips, colors=[[*C_FRAME, 110]], radii=0.004 * step / 0.5, draw_order=-10.0),
            static=True,
        )
        every = max(1, int(np.ceil(max(len(xs), len(ys)) / 7)))  # at most ~7 labels an axis: they must not touch
        lx, ly = xs[::every], ys[every::every]
        ticks = [[x, lo[1]] for x in lx] + [[lo[0], y] for y in ly]
        names = [f"x {x:g}" for x in lx] + [f"y {y:g}" for y in ly]
        rec.log(
            "plane/xy/grid/labels",
            rr.Points2D(ticks, colors=[C_FRAME], radii=0.01 * step, labels=names, show_labels=True, draw_order=-9.0),
            static=True,
        )
        # The legend above the grid's top-left corner: a short sample of each path with its name beside it.
        x0, y_top = lo[0], hi[1]
        rows = [y_top + (len(_BODIES) - i) * 0.7 * step for i in range(len(_BODIES))]
        rec.log(
            "plane/xy/legend/samples",
            rr.LineStrips2D(
                [[[x0, y], [x0 + 0.8 * step, y]] for y in rows],
                colors=[b.color for b in _BODIES],
                radii=0.02 * step / 0.5,
            ),
            static=True,
        )
        rec.log(
            "plane/xy/legend/names",
            rr.Points2D(
                [[x0 + 3.8 * step, y] for y in rows],
                colors=[b.color for b in _BODIES],
                radii=0.001,
                labels=[b.name for b in _BODIES],
                show_labels=True,
            ),
            static=True,
        )

    def _marker(self, name: str, xy: np.ndarray, label: str, shape: str) -> None:
        """A labelled marker of the robot's path in the plane view (static): a ring (``circle``) or a box."""
        r = 0.12
        if shape == "circle":
            a = np.linspace(0.0, 2.0 * np.pi, 25)
            strip = np.stack([xy[0] + r * np.cos(a), xy[1] + r * np.sin(a)], -1)
        else:
            strip = np.array(xy) + r * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])
        self._rec.log(
            f"plane/xy/{name}",
            rr.LineStrips2D([strip], colors=[C_ACTUAL], radii=0.02, labels=[label], show_labels=True, draw_order=50.0),
            static=True,
        )

    def _send_pose(self, path: str, idx: list[rr.TimeColumn], g: np.ndarray) -> None:
        """Poses g (n, 3) as the Transform3D of ``path`` (translation (x, y, 0), rotation theta about z)."""
        self._rec.send_columns(
            path, indexes=idx, columns=rr.Transform3D.columns(translation=lift(g), quaternion=quat_z(g[:, 2]))
        )

    def _send_arrows(
        self, path: str, idx: list[rr.TimeColumn], g: np.ndarray, color: Color, length: float = 0.3
    ) -> None:
        """Poses g (n, 3) as 2-D arrows of ``length`` [m] from (x, y) along theta."""
        n = len(g)
        vec = length * np.stack([np.cos(g[:, 2]), np.sin(g[:, 2])], -1)
        self._rec.send_columns(
            path,
            indexes=idx,
            columns=rr.Arrows2D.columns(
                origins=g[:, :2], vectors=vec, colors=color_column(color, n), radii=np.full(n, 0.02)
            ),
        )
