"""The MuJoCo backend: a simulated differential-drive robot with a pan camera and a moving three-point target.

The model comes from ``models/scene.xml`` (which includes ``models/robot.xml``); those files are the single
source of truth for the physical robot (masses, wheels, actuators, friction, camera height, physics step).
:func:`build_spec` loads them as a ``mujoco.MjSpec`` and edits it with MuJoCo's model-editing API to

* the scenario's geometry: target (a, b, g_tr), camera mount (d, lateral), image (width, height, fovx);
* the scenario's :class:`PhysicsParams` overrides, only the fields that are set;

and :func:`robot_params` reads the compiled model back into the :class:`RobotParams` the world uses (wheel
kinematics, odometry, limits): nothing physical comes from Python defaults.

Frames and signs follow docs/design.rst. ``g_om()`` is the simulator's true base pose projected to SE(2) (x, y and
yaw of body ``base``, whose origin is the axle midpoint): actuator lag, tyre creep and slip are not hidden.
The target is the mocap body ``target`` (frame F_t), moved every physics step to g_ot = g_or g_rt.

Importing this module has no side effects: mujoco is imported on first use by :func:`load_mujoco`, after
:mod:`tfservo.parts.worlds.gl` chose the off-screen GL backend (which must precede ``import mujoco``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from tfservo.core.interfaces import Motion
from tfservo.core.types import CommandLimits, Intrinsics
from tfservo.laws import kernels, se2
from tfservo.laws.sensor import Geometry
from tfservo.parts.motion import SegmentsMotion
from tfservo.parts.worlds import gl
from tfservo.parts.worlds.physics import PhysicsParams, RobotParams

if TYPE_CHECKING:
    import mujoco

    from tfservo.parts import vision

__all__ = [
    "CommandLimits",
    "MujocoWorld",
    "PhysicsParams",
    "RobotParams",
    "build_spec",
    "fovy_deg",
    "load_mujoco",
    "check_marker_size",
    "marker_pixel_radius",
    "MIN_MARKER_RADIUS_PX",
    "MINIMAL_GROUPS",
    "FULL_GROUPS",
    "SCENES",
    "model_dir",
    "robot_params",
    "warnings_of",
]

# ----------------------------------------------------------------------------------------------------------
# Names of model elements (models/robot.xml, models/scene.xml). State is read by name, never by index.
SCENE_FILE = "scene.xml"
ROOT_JOINT = "root"
BASE_BODY = "base"
CHASSIS_GEOM = "chassis"
WHEEL_BODIES = ("wheel_left", "wheel_right")
WHEEL_JOINTS = ("wheel_left", "wheel_right")
WHEEL_ACTUATORS = ("wheel_left_motor", "wheel_right_motor")
WHEEL_GEOMS = ("wheel_left_collision", "wheel_right_collision")
WHEEL_VISUALS = ("wheel_left_visual", "wheel_right_visual")
CASTER_GEOMS = ("caster", "caster_visual")
MAST_GEOM = "mast"
PAN_BODY = "pan_link"
PAN_JOINT = "pan"
PAN_ACTUATOR = "pan_servo"
PAN_HOUSING_GEOM = "camera_housing"
CAMERA = "pan_camera"
TARGET_BODY = "target"
POINT_NAMES = ("L", "M", "R")
MARKER_GEOMS = tuple(f"marker_{p}" for p in POINT_NAMES)
MARKER_POSTS = tuple(f"post_{p}" for p in POINT_NAMES)
MARKER_SITES = tuple(f"site_{p}" for p in POINT_NAMES)
PROJECTION_SENSORS = tuple(f"proj_{p}" for p in POINT_NAMES)
HOME_KEY = "home"
# Named parameters (custom numeric fields of robot.xml) that shape several elements each.
NUMERIC_WHEEL_RADIUS = "wheel_radius"
NUMERIC_TRACK_WIDTH = "track_width"
NUMERIC_CAMERA_HEIGHT = "camera_height"

SETTLE_S = 0.5
"""Default of ``physics.settle_s`` [s]: simulated time to find the robot's rest state (not a model value)."""

MIN_MARKER_RADIUS_PX = 1.1
"""Smallest image radius [px] of a marker the rendered camera accepts to start a run with: below about 2 px the
blob's pixel pattern fails the detector's shape tests (skewness, elongation) in a good part of the frames (at
1.6 px most markers are lost; from 2.4 px, 6 cm markers at 4 m in a 320x240 image, none are)."""

_MIN_MAST = 0.02  # m of mast at least between the chassis top and the pan unit
_POST_GAP = 0.005  # m between a post's top and its marker sphere (cosmetic)
_XML_TOL = 1e-9  # m: elements of the XML must agree with its named parameters to this
_RENDER_OFF = ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE")

#: Geom groups the robot camera draws in ``camera.scene: minimal``: the target (markers 1, posts 1) and the robot
#: (visuals 2), everything that can hide a marker; not the decoration of group 0 (the floor: a floor below the
#: camera hides nothing above it, and drawing its texture is most of a software-rendered frame).
MINIMAL_GROUPS = (1, 2)
#: Geom groups ``camera.scene: full`` draws: MuJoCo's default visual groups 0-2 (floor, target, robot).
FULL_GROUPS = (0, 1, 2)
#: The scenes the robot camera can draw (``camera.scene``), name -> geom groups.
SCENES = {"minimal": MINIMAL_GROUPS, "full": FULL_GROUPS}


def load_mujoco() -> ModuleType:
    """The ``mujoco`` module, imported on first use, after :func:`tfservo.parts.worlds.gl.configure` has chosen an
    off-screen
    GL backend (``MUJOCO_GL`` must be set before the first ``import mujoco``). Not strict: physics needs no GL,
    and :meth:`MujocoWorld.render` re-checks strictly."""
    gl.configure(strict=False)
    import mujoco

    module: ModuleType = mujoco
    return module


def model_dir() -> Path:
    """Folder holding robot.xml and scene.xml: a source checkout's ``models/`` (next to its ``tfservo/`` and
    ``pyproject.toml``) when there is one, else the installed ``tfservo.models`` package resource."""
    checkout = Path(__file__).resolve().parents[3]
    if (checkout / "models" / SCENE_FILE).is_file() and (checkout / "pyproject.toml").is_file():
        return checkout / "models"
    from importlib.resources import files

    return Path(str(files("tfservo.models")))


def fovy_deg(intr: Intrinsics) -> float:
    """MuJoCo's vertical field of view [deg] for square pixels: fovy = 2 atan(tan(fovx / 2) H / W)."""
    return math.degrees(2.0 * math.atan(intr.half_fov_tan * intr.height / intr.width))


def marker_pixel_radius(intr: Intrinsics, marker_radius: float, distance: float) -> float:
    """Image radius [px] of a marker sphere of ``marker_radius`` [m] at ``distance`` [m] from the optical centre,
    seen on the optical axis (where its image is smallest): f_x R / sqrt(D^2 - R^2)."""
    return intr.fx * marker_radius / math.sqrt(max(distance * distance - marker_radius * marker_radius, 1e-12))


def check_marker_size(
    geom: Geometry,
    intr: Intrinsics,
    marker_radius: float,
    poses: Mapping[str, np.ndarray],
    field: str = "target.marker_radius",
) -> None:
    """Raise ValueError unless every marker images with a radius >= :data:`MIN_MARKER_RADIUS_PX` from each of
    ``poses`` (name -> tracking error g = g_rm, m, m, rad): the message names the image size, the distance [m]
    of the farthest marker, the marker radius [m] and the radius that would do. The optical centre is on the pan
    axis, so the pan angle does not matter."""
    worst = None
    for where, g in poses.items():
        cam = geom.g_ts(np.asarray(g, dtype=float), 0.0)[:2]  # the camera in F_t
        distance = float(np.max(np.linalg.norm(geom.points_t - cam, axis=1)))
        if worst is None or distance > worst[0]:
            worst = (distance, where)
    if worst is None:
        return
    distance, where = worst
    r_px = marker_pixel_radius(intr, marker_radius, distance)
    if r_px >= MIN_MARKER_RADIUS_PX:
        return
    need = MIN_MARKER_RADIUS_PX * distance / math.hypot(intr.fx, MIN_MARKER_RADIUS_PX)
    raise ValueError(
        f"{field}: markers of {marker_radius:g} m are too small for the {intr.width}x{intr.height} camera "
        f"(fovx {intr.fovx_deg:g} deg): {r_px:.2f} px in radius at {distance:.2f} m (the farthest marker, from "
        f"{where}), the detector needs {MIN_MARKER_RADIUS_PX:g} px; use a marker radius of at least {need:.3f} m"
        " or a larger image"
    )


def _yaw_quat(theta: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by theta [rad] about z."""
    return np.array([math.cos(0.5 * theta), 0.0, 0.0, math.sin(0.5 * theta)])


def _planar(xpos: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """SE(2) projection (x, y, yaw) of a frame whose heading is the world vector ``axis``."""
    return np.array([xpos[0], xpos[1], math.atan2(axis[1], axis[0])])


def model_wheel_radius() -> float:
    """The wheel radius [m] of the MJCF model as shipped (its ``wheel_radius`` numeric)."""
    spec = load_mujoco().MjSpec.from_file(str(model_dir() / SCENE_FILE))
    return _numeric(spec, NUMERIC_WHEEL_RADIUS)


def _numeric(spec: mujoco.MjSpec, name: str) -> float:
    """The single value of the custom numeric field ``name`` of the spec."""
    return float(list(spec.numeric(name).data)[0])


def _check_xml(spec: mujoco.MjSpec) -> None:
    """The MJCF as loaded: the elements agree with the named parameters (numeric fields) that shape them.

    build_spec re-derives these elements from the parameters, so a disagreement would otherwise be silently
    overwritten; raise ValueError naming the element instead.
    """
    r = _numeric(spec, NUMERIC_WHEEL_RADIUS)
    half_track = 0.5 * _numeric(spec, NUMERIC_TRACK_WIDTH)
    h = _numeric(spec, NUMERIC_CAMERA_HEIGHT)
    checks: list[tuple[str, float, float]] = [
        (f"body {BASE_BODY} z", spec.body(BASE_BODY).pos[2], r),
        (f"keyframe {HOME_KEY} base z", list(spec.key(HOME_KEY).qpos)[2], r),
        (f"body {PAN_BODY} z + wheel_radius", spec.body(PAN_BODY).pos[2] + r, h),
    ]
    checks += [(f"geom {n} radius", spec.geom(n).size[0], r) for n in WHEEL_GEOMS + WHEEL_VISUALS]
    checks += [(f"geom {n} z", spec.geom(n).pos[2], spec.geom(n).size[0] - r) for n in CASTER_GEOMS]
    checks += [
        (f"body {n} y", spec.body(n).pos[1], side * half_track)
        for n, side in zip(WHEEL_BODIES, (1.0, -1.0), strict=True)
    ]
    checks += [(f"geom {n} z", spec.geom(n).pos[2], h) for n in MARKER_GEOMS]
    checks += [(f"geom {n} radius", spec.geom(n).size[0], spec.geom(MARKER_GEOMS[1]).size[0]) for n in MARKER_GEOMS]
    bad = [f"{what} = {got:g}, expected {want:g}" for what, got, want in checks if abs(got - want) > _XML_TOL]
    if bad:
        raise ValueError(f"{model_dir()}: the MJCF's elements disagree with its named parameters: " + "; ".join(bad))


def _apply_physics(spec: mujoco.MjSpec, over: PhysicsParams) -> None:
    """Edit the spec to the set fields of ``over`` (actuators, option, friction, named parameters, markers);
    the geometry the named parameters shape is derived afterwards, in :func:`build_spec`."""
    if over.timestep is not None:
        spec.option.timestep = over.timestep
    for name, value in (
        (NUMERIC_WHEEL_RADIUS, over.wheel_radius),
        (NUMERIC_TRACK_WIDTH, over.track_width),
        (NUMERIC_CAMERA_HEIGHT, over.camera_height),
    ):
        if value is not None:
            spec.numeric(name).data = [value]
    for name in WHEEL_ACTUATORS:
        a = spec.actuator(name)
        if over.wheel_kv is not None:
            a.set_to_velocity(kv=over.wheel_kv)
        if over.wheel_max_speed is not None:
            a.ctrlrange = [-over.wheel_max_speed, over.wheel_max_speed]
        if over.wheel_max_torque is not None:
            a.forcerange = [-over.wheel_max_torque, over.wheel_max_torque]
    if over.wheel_friction is not None:
        for name in WHEEL_GEOMS:
            g = spec.geom(name)
            g.friction = [over.wheel_friction, g.friction[1], g.friction[2]]
    pan = spec.actuator(PAN_ACTUATOR)
    if over.pan_kp is not None or over.pan_kv is not None:  # intvelocity: gain kp, bias (0, -kp, -kv)
        kp = over.pan_kp if over.pan_kp is not None else float(pan.gainprm[0])
        kv = over.pan_kv if over.pan_kv is not None else -float(pan.biasprm[2])
        pan.set_to_intvelocity(kp=kp, kv=kv)
    if over.pan_max_speed is not None:
        pan.ctrlrange = [-over.pan_max_speed, over.pan_max_speed]
    if over.pan_range is not None:
        joint = spec.joint(PAN_JOINT)
        margin = float(joint.range[1] - pan.actrange[1])  # the joint stop beyond the setpoint clamp (the XML's)
        pan.actrange = [-over.pan_range, over.pan_range]
        joint.range = [-over.pan_range - margin, over.pan_range + margin]
    if over.pan_max_torque is not None:
        pan.forcerange = [-over.pan_max_torque, over.pan_max_torque]


def build_spec(
    geom: Geometry,
    intr: Intrinsics,
    physics: PhysicsParams | Mapping[str, Any] | None = None,
    msaa_samples: int = 0,
    marker_radius: float | None = None,
) -> mujoco.MjSpec:
    """Load models/scene.xml as an MjSpec and edit it to the scenario: its geometry (target, camera mount, image,
    ``marker_radius`` [m] of the marker spheres, None: the model's) and its ``physics`` overrides (only the set
    fields; the rest stays the model's). ``physics.marker_radius`` is the old name of the marker radius, used
    when ``marker_radius`` is None. Lengths m, angles rad (fovy deg, MuJoCo's unit).

    Raises ValueError, naming the scenario field (``physics.<field>``, ``target.marker_radius``), when a value
    does not fit the model (a camera too low for the robot, markers larger than the camera height), or when the
    MJCF's elements disagree with its named parameters.
    """
    mj = load_mujoco()
    over = PhysicsParams.coerce(physics)
    spec = mj.MjSpec.from_file(str(model_dir() / SCENE_FILE))
    _check_xml(spec)
    _apply_physics(spec, over)
    radius_field = "camera_height"
    if marker_radius is None and over.marker_radius is not None:
        marker_radius, radius_field = over.marker_radius, "physics.marker_radius"
    elif marker_radius is not None:
        radius_field = "target.marker_radius"
    if marker_radius is not None:
        if not (math.isfinite(marker_radius) and marker_radius > 0):
            raise ValueError(f"{radius_field} must be a positive number, got {marker_radius!r}")
        for name in MARKER_GEOMS:
            spec.geom(name).size = [float(marker_radius), 0.0, 0.0]

    # Geometry shaped by the named parameters (the model's values, or the overrides just applied).
    r = _numeric(spec, NUMERIC_WHEEL_RADIUS)
    half_track = 0.5 * _numeric(spec, NUMERIC_TRACK_WIDTH)
    h = _numeric(spec, NUMERIC_CAMERA_HEIGHT)
    marker_radius = float(spec.geom(MARKER_GEOMS[1]).size[0])  # the model's, or the value just set
    chassis = spec.geom(CHASSIS_GEOM)
    chassis_top = float(chassis.pos[2] + chassis.size[2])  # above the axle
    housing = spec.geom(PAN_HOUSING_GEOM)
    pan_unit = float(housing.size[2] - housing.pos[2])  # from the housing's bottom up to the optical centre

    # Checks that need the model's values: name the override that does not fit.
    z_pan = h - r  # optical centre above the axle
    if z_pan < chassis_top + pan_unit + _MIN_MAST:
        need = (
            f"(wheel radius {r:g} m + chassis top {chassis_top:g} m + pan unit {pan_unit:g} m + mast {_MIN_MAST:g} m)"
        )
        if over.camera_height is not None or over.wheel_radius is None:
            raise ValueError(f"physics.camera_height {h:g} m is too low for this robot {need}")
        raise ValueError(f"physics.wheel_radius {r:g} m is too large for the camera height {h:g} m {need}")
    if marker_radius + _POST_GAP >= h:  # the markers' posts need a positive length
        field = "physics.camera_height" if radius_field == "camera_height" else radius_field
        raise ValueError(
            f"{field}: the marker radius {marker_radius:g} m must be smaller than the camera height {h:g} m"
            f" (by more than the post gap {_POST_GAP:g} m)"
        )

    # Base: F_m at the axle midpoint, r above the floor; the wheels at y = +-track / 2.
    spec.body(BASE_BODY).pos = [0.0, 0.0, r]
    for body, side in zip(WHEEL_BODIES, (1.0, -1.0), strict=True):
        spec.body(body).pos = [0.0, side * half_track, 0.0]
    for name in WHEEL_GEOMS:
        g = spec.geom(name)
        g.size = [r, 0.0, 0.0]
    for name in WHEEL_VISUALS:
        g = spec.geom(name)
        g.size = [r, g.size[1], 0.0]
    for name in CASTER_GEOMS:  # the ball caster touches the floor
        g = spec.geom(name)
        g.pos = [g.pos[0], g.pos[1], g.size[0] - r]

    # Pan unit at g_ms = (d, lateral) in F_m, optical centre at height h (on the pan axis).
    spec.body(PAN_BODY).pos = [geom.d, geom.lateral, z_pan]
    mast = spec.geom(MAST_GEOM)
    mast_half = 0.5 * (z_pan - pan_unit - chassis_top)
    mast.pos = [geom.d, geom.lateral, chassis_top + mast_half]
    mast.size = [mast.size[0], mast_half, 0.0]

    # Camera: square pixels, MuJoCo specifies the vertical field of view.
    cam = spec.camera(CAMERA)
    cam.fovy = fovy_deg(intr)
    cam.resolution = [intr.width, intr.height]
    spec.visual.global_.offwidth = max(intr.width, 1)
    spec.visual.global_.offheight = max(intr.height, 1)
    spec.visual.quality.offsamples = int(msaa_samples)

    # Target: L = (0, a), M = (b, 0), R = (0, -a) in F_t, at the camera's height.
    post_half = 0.5 * (h - marker_radius - _POST_GAP)
    for (x, y), g_name, post, site in zip(geom.points_t, MARKER_GEOMS, MARKER_POSTS, MARKER_SITES, strict=True):
        spec.geom(g_name).pos = [x, y, h]
        spec.site(site).pos = [x, y, h]
        pg = spec.geom(post)
        pg.pos = [x, y, post_half]
        pg.size = [pg.size[0], post_half, 0.0]

    # Keyframe: robot at the reference (g = 0) and the target at g_rt = g_tr^-1.
    key = spec.key(HOME_KEY)
    qpos = list(key.qpos)
    qpos[2] = r
    key.qpos = qpos
    g_rt = se2.inverse(np.asarray(geom.g_tr, dtype=float))
    key.mpos = [g_rt[0], g_rt[1], 0.0]
    key.mquat = list(_yaw_quat(float(g_rt[2])))
    return spec


def _symmetric_limit(model: mujoco.MjModel, names: tuple[str, ...], attr: str) -> float:
    """The upper limit ``hi`` of actuator range ``attr`` ('ctrlrange', 'forcerange', 'actrange'), checked to be
    set (the actuator is limited), symmetric [-hi, hi] and the same for every actuator in ``names``."""
    limited = {
        "ctrlrange": model.actuator_ctrllimited,
        "forcerange": model.actuator_forcelimited,
        "actrange": model.actuator_actlimited,
    }[attr]
    values = set()
    for name in names:
        a = model.actuator(name)
        lo, hi = (float(v) for v in getattr(a, attr))
        if not limited[a.id] or lo != -hi:
            raise ValueError(f"robot model: actuator {name} needs a symmetric {attr}, got [{lo:g}, {hi:g}]")
        values.add(hi)
    if len(values) != 1:
        raise ValueError(f"robot model: actuators {', '.join(names)} differ in {attr}")
    return values.pop()


def robot_params(model: mujoco.MjModel) -> RobotParams:
    """The physical parameters of a compiled model (see :class:`RobotParams` for where each is read).

    Both wheels must be alike (motors, contact spheres), the actuator ranges set and symmetric: the wheel
    kinematics of :class:`MujocoWorld` assume it. Raises ValueError otherwise.
    """
    wheel_geoms = [model.geom(n) for n in WHEEL_GEOMS]
    radius, friction = (
        {float(g.size[0]) for g in wheel_geoms},
        {float(g.friction[0]) for g in wheel_geoms},
    )
    kv = {float(model.actuator(n).gainprm[0]) for n in WHEEL_ACTUATORS}
    if len(radius) != 1 or len(friction) != 1 or len(kv) != 1:
        raise ValueError("robot model: the two wheels differ (radius, friction or motor gain)")
    pan = model.actuator(PAN_ACTUATOR)
    return RobotParams(
        timestep=float(model.opt.timestep),
        wheel_radius=radius.pop(),
        track_width=float(model.body(WHEEL_BODIES[0]).pos[1] - model.body(WHEEL_BODIES[1]).pos[1]),
        wheel_kv=kv.pop(),
        wheel_max_speed=_symmetric_limit(model, WHEEL_ACTUATORS, "ctrlrange"),
        wheel_max_torque=_symmetric_limit(model, WHEEL_ACTUATORS, "forcerange"),
        wheel_friction=friction.pop(),
        pan_kp=float(pan.gainprm[0]),
        pan_kv=-float(pan.biasprm[2]),
        pan_max_speed=_symmetric_limit(model, (PAN_ACTUATOR,), "ctrlrange"),
        pan_range=_symmetric_limit(model, (PAN_ACTUATOR,), "actrange"),
        pan_max_torque=_symmetric_limit(model, (PAN_ACTUATOR,), "forcerange"),
        camera_height=float(model.numeric(NUMERIC_CAMERA_HEIGHT).data[0]),
        marker_radius=float(model.geom(MARKER_GEOMS[1]).size[0]),
        mass=float(model.body_subtreemass[model.body(BASE_BODY).id]),
    )


def warnings_of(data: mujoco.MjData) -> dict[str, int]:
    """MuJoCo warnings raised so far, name (``mjtWarning``) -> count (empty when clean)."""
    mj = load_mujoco()
    return {mj.mjtWarning(i).name: int(n) for i, n in enumerate(data.warning.number.tolist()) if n}


class _CameraRenderer:
    """The pan camera's off-screen renderer, as ``mujoco.Renderer`` but with one copy per frame: an OpenGL
    context of the image's size, MuJoCo's render context, a scene and the fixed camera ``camera_id``, drawing the
    geom groups ``groups`` with the render flags ``off`` cleared."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        camera_id: int,
        groups: tuple[int, ...],
        off: tuple[str, ...],
    ) -> None:
        mj = load_mujoco()
        self._mj, self._model = mj, model
        self._con: mujoco.MjrContext | None = None
        self._gl: Any = mj.GLContext(width, height)
        self._gl.make_current()
        try:
            self._con = mj.MjrContext(model, mj.mjtFontScale.mjFONTSCALE_100)
            mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        except Exception:
            self.close()
            raise
        self.scene = mj.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        for flag in off:
            self.scene.flags[getattr(mj.mjtRndFlag, flag)] = 0
        self.option = mj.MjvOption()  # no sites, frames or labels; the geom groups below
        self.option.geomgroup[:] = [int(g in groups) for g in range(len(self.option.geomgroup))]
        self.camera = mj.MjvCamera()
        self.camera.type = mj.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = camera_id
        self.width, self.height = width, height
        self._rect = mj.MjrRect(0, 0, width, height)
        self._raw = np.empty((height, width, 3), np.uint8)  # OpenGL's rows: bottom to top
        self.frames = 0  #: frames drawn so far (a frame's pixels can be read until the next one is drawn)

    def draw(self, data: mujoco.MjData) -> int:
        """Draw the camera in ``data``'s state (poses as of its last forward) into the off-screen buffer; return
        the frame's number."""
        mj = self._mj
        if self._con is None:
            raise RuntimeError("the camera renderer is closed")
        self._gl.make_current()
        mj.mjv_updateScene(self._model, data, self.option, None, self.camera, mj.mjtCatBit.mjCAT_ALL, self.scene)
        mj.mjr_render(self._rect, self.scene, self._con)
        self.frames += 1
        return self.frames

    def read(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """A new RGB array of the pixels [x0, x1) x [y0, y1) (image coordinates, v down) of the last frame."""
        mj = self._mj
        if self._con is None:
            raise RuntimeError("the camera renderer is closed")
        self._gl.make_current()
        if (x0, y0, x1, y1) == (0, 0, self.width, self.height):
            mj.mjr_readPixels(self._raw, None, self._rect, self._con)
            return self._raw[::-1].copy()  # top row first: the one copy
        raw = np.empty((y1 - y0, x1 - x0, 3), np.uint8)
        mj.mjr_readPixels(raw, None, mj.MjrRect(x0, self.height - y1, x1 - x0, y1 - y0), self._con)
        return raw[::-1].copy()

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """A new RGB image (H, W, 3) uint8 of the camera in ``data``'s state (poses as of its last forward)."""
        self.draw(data)
        return self.read(0, 0, self.width, self.height)

    def close(self) -> None:
        """Free the GL resources (idempotent)."""
        if self._con is not None:
            with self._gl.as_current():
                self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        self.close()


class _RenderedFrame:
    """One frame of a :class:`_CameraRenderer` as a :class:`tfservo.parts.vision.FrameSource`: its pixels are read back
    from the off-screen buffer when asked for (the whole image once), until the renderer draws the next frame."""

    def __init__(self, renderer: _CameraRenderer, frame: int) -> None:
        self._renderer, self._frame = renderer, frame
        self.shape = (renderer.height, renderer.width)
        self._whole: np.ndarray | None = None

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The RGB pixels [x0, x1) x [y0, y1) [px] (image coordinates, v down)."""
        if self._whole is not None:
            return self._whole[y0:y1, x0:x1]
        self._check()
        return self._renderer.read(x0, y0, x1, y1)

    def whole(self) -> np.ndarray:
        """The whole RGB image (H, W, 3)."""
        if self._whole is None:
            self._check()
            self._whole = self._renderer.read(0, 0, self._renderer.width, self._renderer.height)
        return self._whole

    def _check(self) -> None:
        if self._renderer.frames != self._frame:
            raise RuntimeError("this camera frame was overwritten by a later one")


class _TargetSteps:
    """The reference pose g_or over physics steps, as ``motion.integrate(g_or, t, h)`` step by step would give it,
    without its cost where that is known in advance (this runs at every physics step).

    For a :class:`tfservo.parts.motion.SegmentsMotion` the c_r of the step is looked up by its breakpoints: a still
    step (c_r = 0, or after the script) leaves g_or as it is (``integrate`` returns it unchanged, or composes
    it with exp(0) = identity: the same numbers, but for the sign of a -0.0 coordinate); a moving step is
    g_or exp(dt c_r) by the same :mod:`tfservo.laws.kernels` calls as ``integrate``, hence the same floats; a step
    with a breakpoint inside goes to ``motion.integrate`` itself. Any other motion calls ``integrate`` at every
    step; a step where it returns its argument unchanged (the motion is over) counts as still.
    """

    def __init__(self, motion: Motion) -> None:
        self.motion = motion
        self.segments = isinstance(motion, SegmentsMotion)
        if isinstance(motion, SegmentsMotion):
            self.bps = motion.breakpoints()
            self.t_still = motion.script[-1].t1 if motion.script else -math.inf  # integrate returns g_or from here
            # c_r is constant between consecutive breakpoints: the value at each interval's midpoint
            self.c_r = [
                tuple(float(c) for c in motion.c_r(0.5 * (a + b)))
                for a, b in zip(self.bps[:-1], self.bps[1:], strict=True)
            ]
        self._exp_key: tuple[int, float] | None = None
        self._exp = (0.0, 0.0, 0.0)

    def still_over(self, t0: float, t1: float) -> bool:
        """Whether no step starting in [t0, t1) [s] moves the target (a SegmentsMotion still there)."""
        if not self.segments:
            return False
        if t0 >= self.t_still:
            return True
        i = bisect.bisect_right(self.bps, t0)
        if i == 0 or i == len(self.bps):
            return i == len(self.bps)
        return self.bps[i] >= t1 and not any(self.c_r[i - 1])

    def step(self, g: tuple[float, float, float], t: float, h: float) -> tuple[float, float, float] | None:
        """g_or(t + h) from g = g_or(t) [m, m, rad], t and h [s]; None when the target does not move."""
        if not self.segments:
            g_arr = np.array(g)
            out = self.motion.integrate(g_arr, t, h)
            if out is g_arr:
                return None
            return (float(out[0]), float(out[1]), float(out[2]))
        if t >= self.t_still:
            return None
        t1 = t + h  # as integrate's cuts: [t, t + dt]
        i = bisect.bisect_right(self.bps, t)
        if i == 0 or (i < len(self.bps) and self.bps[i] < t1):  # a breakpoint inside the step: the exact split
            out = self.motion.integrate(np.array(g), t, h)
            return (float(out[0]), float(out[1]), float(out[2]))
        if i == len(self.bps):
            return None  # after the last breakpoint: c_r = 0
        c_r = self.c_r[i - 1]
        if not any(c_r):
            return None  # g exp(0) = g, bit for bit
        dt = t1 - t
        key = (i, dt)
        if key != self._exp_key:  # exp(dt c_r), cached while c_r and dt repeat
            self._exp = kernels.exp(kernels.SCALAR, dt * c_r[0], dt * c_r[1], dt * c_r[2])
            self._exp_key = key
        return kernels.compose(kernels.SCALAR, g, self._exp)  # what SegmentsMotion.integrate computes


class MujocoWorld:
    """World protocol (tfservo.core.interfaces.World) on a MuJoCo simulation. Angles rad, lengths m, times s.

    ``apply`` holds commands (zero-order hold); ``advance(dt)`` runs round(dt / timestep) physics steps, with
    the step count taken from the accumulated requested time so simulated time never drifts from ``t`` by more
    than half a step. The reference moves as ``motion.integrate`` at every step would move it (the same floats;
    still steps cost nothing) and the wheel odometry is updated at every step. The target's mocap pose is
    written once per ``advance``, at its end: its geoms collide with nothing, so it affects nothing but the
    camera, which sees the state ``advance`` ends in (checked when the world is built; a target that could
    collide is moved at every step).

    Args: ``geom`` target triangle, g_tr and camera mount; ``intr`` the rendered image (width, height, fovx);
    ``motion`` the reference's c_r(t) (may be replaced between runs: ``world.motion = ...``); ``physics`` the
    scenario's overrides of the model, :class:`PhysicsParams` or a mapping of its fields (None: the model as
    the MJCF files define it); ``render`` whether ``render()`` is available (the GL context is created at the
    first call); ``msaa_samples`` off-screen multisampling of the camera render; ``shadows`` keeps shadows and
    reflections in the camera's render (off by default: ~30 ms a frame in software); ``scene`` what the camera
    draws, ``minimal`` (default: the target and the robot, :data:`MINIMAL_GROUPS`) or ``full`` (also the floor);
    ``marker_radius`` [m] the marker spheres' (``target.marker_radius``; None: ``physics.marker_radius``, else
    the model's); ``views`` robot poses (name -> g = g_rm, m, m, rad) besides the reference from which a
    rendering world must see markers of at least :data:`MIN_MARKER_RADIUS_PX` (:func:`check_marker_size`).

    Attributes: ``physics`` the overrides as given (None fields: the model's value); ``params`` the resolved
    :class:`RobotParams`, read once from the compiled ``model`` (``spec`` its MjSpec, ``data`` its state);
    ``settle_s`` [s] the rest-finding time used; ``saturated`` whether the last ``apply`` was limited.
    Raises ValueError (naming ``physics.<field>`` or ``target.marker_radius``) when an override does not fit the
    model, or when the rendered markers would be too small to detect.
    """

    t: float
    params: RobotParams
    physics: PhysicsParams

    def __init__(
        self,
        geom: Geometry,
        intr: Intrinsics,
        motion: Motion,
        physics: PhysicsParams | Mapping[str, Any] | None = None,
        render: bool = True,
        *,
        msaa_samples: int = 0,
        shadows: bool = False,
        scene: str = "minimal",
        marker_radius: float | None = None,
        views: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        if scene not in SCENES:
            raise ValueError(f"camera.scene must be one of {', '.join(SCENES)}, got {scene!r}")
        self.scene = scene
        self.geom = geom
        self.intr = intr
        self._target_steps = _TargetSteps(motion)
        self.physics = PhysicsParams.coerce(physics)
        self.settle_s = SETTLE_S if self.physics.settle_s is None else self.physics.settle_s
        self.render_enabled = bool(render)
        #: the model's wheel radius over the one ``params`` (the controller, the odometry) holds: faults.wheel_scale
        self.wheel_scale = 1.0
        self.shadows = bool(shadows)
        mj = load_mujoco()
        self.spec = build_spec(geom, intr, self.physics, msaa_samples, marker_radius)
        self.model = self.spec.compile()
        self.params = robot_params(self.model)
        if self.render_enabled:  # refuse markers the detector cannot see, before any run
            if marker_radius is not None:
                field = "target.marker_radius"
            else:
                field = "physics.marker_radius" if self.physics.marker_radius is not None else "target.marker_radius"
            check_marker_size(
                geom, intr, self.params.marker_radius, {"the reference": np.zeros(3), **(views or {})}, field
            )
        self.data = mj.MjData(self.model)
        self._key = self.model.key(HOME_KEY).id
        m, d = self.model, self.data
        target = m.body(TARGET_BODY)
        self._mocap = int(target.mocapid[0])
        self._pan_act = int(m.actuator(PAN_ACTUATOR).actadr[0])
        self._g_rt = tuple(float(c) for c in se2.inverse(np.asarray(geom.g_tr, dtype=float)))
        # Per-step state read through views of MjData's buffers (fixed for its life) at precomputed addresses.
        self._mj_step = mj.mj_step
        self._mj_forward = mj.mj_forward
        self._qpos = d.qpos
        self._wheel_adr = tuple(int(m.joint(n).qposadr[0]) for n in WHEEL_JOINTS)
        self._pan_adr = int(m.joint(PAN_JOINT).qposadr[0])
        self._base_id = int(m.body(BASE_BODY).id)
        self._target_id = int(target.id)
        self._cam_id = int(m.cam(CAMERA).id)
        self._ctrl_adr = tuple(int(m.actuator(n).id) for n in (*WHEEL_ACTUATORS, PAN_ACTUATOR))
        geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == self._target_id]
        self._target_collides = any(int(m.geom_contype[g]) or int(m.geom_conaffinity[g]) for g in geoms)
        self._points_t = [(float(p[0]), float(p[1])) for p in geom.points_t]
        self._proj_adr = np.array(
            [[int(m.sensor(n).adr[0]), int(m.sensor(n).adr[0]) + 1] for n in PROJECTION_SENSORS], dtype=np.intp
        )
        self._warning_number = d.warning.number
        self._warning_names = [mj.mjtWarning(i).name for i in range(len(self._warning_number))]
        self._camera_renderer: _CameraRenderer | None = None
        self._rest_z, self._rest_tilt = self._settle()
        self.saturated = False
        self.reset(np.zeros(3), np.zeros(3), 0.0)

    # ---------------------------------------------------------------------------------------- setup
    def _settle(self) -> tuple[float, np.ndarray]:
        """Rest the robot from the keyframe; return its resting height [m] and tilt (yaw-free quaternion)."""
        mj, m, d = load_mujoco(), self.model, self.data
        mj.mj_resetDataKeyframe(m, d, self._key)
        for _ in range(round(self.settle_s / m.opt.timestep)):
            mj.mj_step(m, d)
        root = d.joint(ROOT_JOINT).qpos
        quat = np.array(root[3:7])
        yaw = math.atan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2))
        tilt = np.zeros(4)
        mj.mju_mulQuat(tilt, _yaw_quat(-yaw), quat)
        return float(root[2]), tilt

    # ---------------------------------------------------------------------------------------- World protocol
    def reset(self, g_or: np.ndarray, g_om: np.ndarray, xi: float) -> None:
        """Place the reference (hence the target), the robot at rest on the floor and the pan angle; t = 0."""
        m, d = self.model, self.data
        load_mujoco().mj_resetDataKeyframe(m, d, self._key)
        d.ctrl[:] = 0.0
        d.time = 0.0
        self.t = 0.0
        self.saturated = False
        g_or = se2.as_g(g_or)
        self._g_or = (float(g_or[0]), float(g_or[1]), float(g_or[2]))
        self._set_target()
        g_om = se2.as_g(g_om)
        self._place_robot(g_om, xi)
        self._odom = (float(g_om[0]), float(g_om[1]), float(g_om[2]))
        self._wheel_prev = self._wheel_angles()

    def apply(self, v1: float, v2: float, v_xi: float) -> None:
        """Hold v1 [m/s], v2 [rad/s] via the wheels, omega_R,L = (v1 +- v2 track / 2) / r, and v_xi [rad/s].

        r and track are the model's (``params``). Wheel speeds beyond ``params.wheel_max_speed`` are scaled down
        together (the path curvature is kept) and v_xi is clipped to ``params.pan_max_speed``; ``saturated``
        tells whether either cut the command (see :meth:`command_limits`).
        """
        p = self.params
        w_left = (v1 - 0.5 * v2 * p.track_width) / p.wheel_radius
        w_right = (v1 + 0.5 * v2 * p.track_width) / p.wheel_radius
        peak = max(abs(w_left), abs(w_right))
        scale = p.wheel_max_speed / peak if peak > p.wheel_max_speed else 1.0
        ctrl, (i_left, i_right, i_pan) = self.data.ctrl, self._ctrl_adr
        ctrl[i_left] = scale * w_left
        ctrl[i_right] = scale * w_right
        ctrl[i_pan] = min(max(float(v_xi), -p.pan_max_speed), p.pan_max_speed)
        self.saturated = scale < 1.0 or abs(v_xi) > p.pan_max_speed

    @property
    def motion(self) -> Motion:
        """The reference's c_r(t); may be replaced (``world.motion = STILL`` while calibrating)."""
        return self._target_steps.motion

    @motion.setter
    def motion(self, motion: Motion) -> None:
        self._target_steps = _TargetSteps(motion)

    def advance(self, dt: float) -> None:
        """Integrate dt [s]: physics steps, the reference moved and the wheel odometry updated at each step."""
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        m, d = self.model, self.data
        h = m.opt.timestep
        goal = self.t + dt
        n = max(0, round((goal - d.time) / h))
        step, target_step, qpos = self._mj_step, self._target_steps.step, self._qpos
        i_left, i_right = self._wheel_adr
        r, track = self.params.wheel_radius, self.params.track_width
        half_r = 0.5 * r
        g_or, moved = self._g_or, False
        moving = not self._target_steps.still_over(d.time, d.time + (n + 1) * h)
        prev_left, prev_right = self._wheel_prev
        x, y, th = self._odom
        sin, cos = math.sin, math.cos
        for _ in range(n):
            if moving:
                g_new = target_step(g_or, d.time, h)
                if g_new is not None:
                    g_or, moved = g_new, True
                    if self._target_collides:
                        self._g_or = g_or
                        self._set_target()
            step(m, d)
            # Wheel odometry: encoder increments over the step (= measured joint velocity x timestep under
            # MuJoCo's integrator), an arc of constant curvature, g <- g exp(ds, 0, dth) as in se2.exp; r and
            # track are the model's. The chord of the arc: length ds sinc(dth / 2), heading th + dth / 2
            # (series below 1e-6 rad).
            left, right = qpos.item(i_left), qpos.item(i_right)
            d_left, d_right = left - prev_left, right - prev_right
            prev_left, prev_right = left, right
            ds = half_r * (d_left + d_right)
            dth = r * (d_right - d_left) / track
            half = 0.5 * dth
            chord = ds * (1.0 - half * half / 6.0 if abs(half) < 1e-6 else sin(half) / half)
            x, y, th = x + chord * cos(th + half), y + chord * sin(th + half), th + dth
        self._wheel_prev = (prev_left, prev_right)
        self._odom = (x, y, th)
        if moved:
            self._g_or = g_or
            self._set_target()
        self._mj_forward(m, d)  # poses, camera and sensors of the current state, not of the step's start
        self.t = goal

    def teleport(self, g_om: np.ndarray, xi: float) -> None:
        """Move the robot (at rest) and the pan instantly; odometry moves by the same displacement."""
        g_old = self.g_om()
        g_om = se2.as_g(g_om)
        self._place_robot(g_om, xi)
        odom = se2.compose(np.array(self._odom), se2.between(g_old, self.g_om()))
        self._odom = (float(odom[0]), float(odom[1]), float(odom[2]))
        self._wheel_prev = self._wheel_angles()

    def g_om(self) -> np.ndarray:
        """True pose of F_m (body ``base``, axle midpoint) in F_o, projected to SE(2)."""
        d, i = self.data, self._base_id
        return _planar(d.xpos[i], d.xmat[i].reshape(3, 3)[:, 0])

    def g_or(self) -> np.ndarray:
        """True reference pose F_r in F_o."""
        return np.array(self._g_or)

    def xi(self) -> float:
        """Measured pan angle [rad] (joint ``pan``)."""
        return self._qpos.item(self._pan_adr)

    def odometry(self) -> np.ndarray:
        """Pose of F_m in F_o dead-reckoned from the wheel encoders (exact arc per physics step)."""
        return np.array(self._odom)

    # ------------------------------------------------------------------------------------ truth for metrics
    def g_ot(self) -> np.ndarray:
        """True target pose F_t in F_o (mocap body ``target``)."""
        d, i = self.data, self._target_id
        return _planar(d.xpos[i], d.xmat[i].reshape(3, 3)[:, 0])

    def g_os(self) -> np.ndarray:
        """True camera pose F_s in F_o: optical centre and the heading of the optical axis (camera -z)."""
        d, i = self.data, self._cam_id
        return _planar(d.cam_xpos[i], -d.cam_xmat[i].reshape(3, 3)[:, 2])

    def g_ts(self) -> np.ndarray:
        """True camera pose in the target frame, g_ts = g_ot^-1 g_os (for phi and the accuracy metrics).

        Written out in scalars with the operations of ``se2.between(g_ot(), g_os())`` (the same floats): the
        projection sensor asks for it every frame."""
        d = self.data
        pt, Rt = d.xpos[self._target_id], d.xmat[self._target_id]
        ps, Rs = d.cam_xpos[self._cam_id], d.cam_xmat[self._cam_id]
        tx, ty, tth = pt.item(0), pt.item(1), math.atan2(Rt.item(3), Rt.item(0))
        sx, sy, sth = ps.item(0), ps.item(1), math.atan2(-Rs.item(5), -Rs.item(2))
        c, s = math.cos(tth), math.sin(tth)  # g_ot^-1
        ix, iy, ith = -(c * tx + s * ty), -(-s * tx + c * ty), -tth
        c, s = math.cos(ith), math.sin(ith)  # g_ot^-1 g_os
        return np.array([ix + c * sx - s * sy, iy + s * sx + c * sy, ith + sth])

    def true_pixels(self) -> np.ndarray:
        """Exact image coordinates (u, v) [px] of the marker centres L, M, R, shape (3, 2).

        From MuJoCo's camprojection sensors (full 3-D pinhole model, u = c_x - f_x Y / X with c_x = W / 2,
        pixel centres at integer + 0.5). Meaningful only where ``true_visible`` is True.
        """
        return self.data.sensordata[self._proj_adr]

    def true_visible(self) -> np.ndarray:
        """Per point: the marker centre is in front of the camera and inside the horizontal field of view
        (:func:`tfservo.laws.sensor.visible` of ``g_ts()``, written out in scalars: it runs every frame)."""
        x, y, th = self.g_ts().tolist()
        c, s = math.cos(th), math.sin(th)
        lim = self.intr.half_fov_tan
        out = []
        for px, py in self._points_t:  # the point in F_s: R(-th) (p - (x, y))
            dx, dy = px - x, py - y
            fwd, left = c * dx + s * dy, -s * dx + c * dy
            out.append(fwd > 1e-6 and abs(left / fwd) <= lim)
        return np.array(out)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings since the last reset, name -> count (empty when clean)."""
        counts = self._warning_number  # a view of MjData's warning counters
        if not counts.any():
            return {}
        return {name: int(n) for name, n in zip(self._warning_names, counts.tolist(), strict=True) if n}

    def command_limits(self) -> CommandLimits:
        """The robot's actuator limits for the controller, from the compiled model: wheel radius [m], track
        [m], wheel speed limit [rad/s] (wheel motors' ctrlrange), pan rate limit [rad/s] (pan servo's
        ctrlrange). ``apply`` saturates beyond them."""
        p = self.params
        return CommandLimits(p.wheel_radius, p.track_width, p.wheel_max_speed, p.pan_max_speed)

    # ---------------------------------------------------------------------------------------- camera image
    def render(self) -> np.ndarray:
        """A new RGB image from ``pan_camera``, shape (H, W, 3) uint8; no shadows, reflections, skybox or haze.

        ``scene`` (``camera.scene``) chooses what it draws: ``minimal`` the geom groups :data:`MINIMAL_GROUPS`
        (markers, posts, robot) on the plain black background, ``full`` also the textured floor.
        """
        return self._renderer().render(self.data)

    def render_frame(self) -> vision.FrameSource:
        """Draw the camera's image as :meth:`render` does, but read back only the pixels asked for: a
        :class:`tfservo.parts.vision.FrameSource`, valid until the next frame is drawn (the detector's regions of
        interest cost a fraction of the whole image's read-back)."""
        renderer = self._renderer()
        return _RenderedFrame(renderer, renderer.draw(self.data))

    def _renderer(self) -> _CameraRenderer:
        if not self.render_enabled:
            raise RuntimeError("this MujocoWorld was built with render=False")
        if self._camera_renderer is None:
            gl.configure(strict=True)
            off = _RENDER_OFF[2:] if self.shadows else _RENDER_OFF
            self._camera_renderer = _CameraRenderer(
                self.model, self.intr.width, self.intr.height, self._cam_id, SCENES[self.scene], off
            )
        return self._camera_renderer

    def close(self) -> None:
        """Free the renderer's GL resources (the world stays usable; ``render`` makes a new one)."""
        if self._camera_renderer is not None:
            self._camera_renderer.close()
            self._camera_renderer = None

    # ---------------------------------------------------------------------------------------- internals
    def _set_target(self) -> None:
        """Mocap target at g_ot = g_or g_rt (eq. 1, written out in scalars: this runs every physics step)."""
        x, y, th = self._g_or
        c, s = math.cos(th), math.sin(th)
        x_rt, y_rt, th_rt = self._g_rt
        self.data.mocap_pos[self._mocap] = [x + c * x_rt - s * y_rt, y + s * x_rt + c * y_rt, 0.0]
        self.data.mocap_quat[self._mocap] = _yaw_quat(th + th_rt)

    def _place_robot(self, g_om: np.ndarray, xi: float) -> None:
        """Robot at rest at g_om (resting height and tilt), pan at xi with its servo setpoint; recompute."""
        mj, d = load_mujoco(), self.data
        quat = np.zeros(4)
        mj.mju_mulQuat(quat, _yaw_quat(float(g_om[2])), self._rest_tilt)
        root = d.joint(ROOT_JOINT)
        root.qpos[:] = [g_om[0], g_om[1], self._rest_z, *quat]
        root.qvel[:] = 0.0
        for name in WHEEL_JOINTS:
            d.joint(name).qvel[:] = 0.0
        xi = float(xi)
        if abs(xi) > self.params.pan_range:
            raise ValueError(f"pan angle {xi:.3f} rad is beyond the pan range (pan_range) {self.params.pan_range} rad")
        d.joint(PAN_JOINT).qpos[:] = xi
        d.joint(PAN_JOINT).qvel[:] = 0.0
        d.act[self._pan_act] = xi
        d.qacc_warmstart[:] = 0.0
        mj.mj_forward(self.model, d)

    def _wheel_angles(self) -> tuple[float, float]:
        """Wheel joint angles (left, right) [rad], positive rolling forward."""
        return self._qpos.item(self._wheel_adr[0]), self._qpos.item(self._wheel_adr[1])
