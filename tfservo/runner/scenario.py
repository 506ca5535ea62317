"""Scenario files (docs/design.rst): YAML parsed once, at the edge, into a frozen typed object.

Unknown keys and wrong types are errors; ``ScenarioError`` carries a one-line message naming the field.
``--set section.key=value`` overrides are applied to the raw mapping before validation, and a scenario's
optional ``ci:`` block is merged the same way when it runs in its CI form.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import typing
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from tfservo.core.inputs import InputFileError, confine
from tfservo.laws import expr
from tfservo.parts.faults import Faults
from tfservo.parts.motion import DEFAULT_MAX_CSV_ROWS
from tfservo.parts.worlds.physics import MJCF_TIMESTEP_S, PhysicsParams
from tfservo.runner import bounds, golden, yamlio
from tfservo.runner.registry import REGISTRY

#: Input limits (the values explain themselves in their error messages)
MAX_NAME_CHARS = 64  #: a run's name (it names a directory)
MAX_IMAGE_PX = 4096  #: camera.width and camera.height
MAX_EPSILON = 100.0  #: controller.epsilon (m)
MAX_ETA = 1e6  #: controller.eta
MAX_GAIN = 1e3  #: entries of controller.K (1/s)
CSV_BYTES_PER_STEP = 400  #: trajectory.csv per control step, upper estimate (measured ~310 B)
RRD_BYTES_PER_STEP = 2000  #: recording.rrd per control step besides images, upper estimate (measured ~900 B)

Vec3 = tuple[float, float, float]
PosFloat = Annotated[float, Field(gt=0)]


class ScenarioError(ValueError):
    """Bad scenario input (file, schema or value); the message is one line naming the field, control characters
    escaped (:func:`tfservo.core.text.one_line`: a key or value cannot forge a log line)."""

    def __init__(self, *args: object) -> None:
        from tfservo.core.text import one_line

        super().__init__(*(one_line(a) if isinstance(a, str) else a for a in args))


class _Strict(BaseModel):
    """Strict fields: no coercion (``true`` is not a number, ``"3"`` not a number nor ``"yes"`` a boolean, ``480.0``
    not an integer), no NaN or infinity; lists are read as the tuples the fields are."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _plain(cls, v: Any) -> Any:
        return plain_value(v)


def plain_value(v: Any) -> Any:
    """Lists as tuples (strict tuple fields take tuples) and numpy scalars as Python numbers, inside lists and
    tuples at any depth (not inside mappings: each section's model reads its own)."""
    if isinstance(v, list | tuple):
        return tuple(plain_value(x) for x in v)
    if type(v).__module__ == "numpy" and hasattr(v, "item") and getattr(v, "ndim", None) == 0:
        return v.item()
    return v


class Robot(_Strict):
    """Section ``robot:``: the initial state of the robot and of its pan joint."""

    initial_error: Vec3 = (-1.0, 0.6, 0.3)  #: g(0) = g_rm at t = 0, the robot F_m in the reference F_r (m, m, rad)
    initial_xi: float = 0.0  #: pan angle at t = 0 (rad)


class MotionSegment(_Strict):
    """One item of a ``segments`` motion: c_r held constant from the previous item's ``until`` to this one's."""

    until: PosFloat  #: end of the segment (s)
    c_r: Vec3  #: body velocity of F_r in F_r, (v_x, v_y, omega) (m/s, m/s, rad/s)


class SegmentsSpec(_Strict):
    """``kind: segments``: piecewise-constant c_r (a plain list under ``motion:`` means the same)."""

    kind: Literal["segments"] = "segments"  #: the motion kind
    segments: tuple[MotionSegment, ...] = ()  #: the segments, ``until`` increasing; c_r = 0 after the last one

    @field_validator("segments")
    @classmethod
    def _increasing(cls, v: tuple[MotionSegment, ...]) -> tuple[MotionSegment, ...]:
        t = 0.0
        for i, seg in enumerate(v):
            if seg.until <= t:
                raise ValueError(f"segment {i}: 'until' must increase (got {seg.until} after {t})")
            t = seg.until
        return v


class ExpressionSpec(_Strict):
    """``kind: expression``: c_r = (vx, vy, omega) as expressions of t [s] (tfservo.laws.expr), on [0, until)."""

    kind: Literal["expression"]  #: the motion kind
    #: c_r = (v_x [m/s], v_y [m/s], omega [rad/s]) in F_r: numbers, or expressions of ``t`` [s] (tfservo.laws.expr)
    c_r: tuple[float | str, float | str, float | str]
    until: PosFloat | None = None  #: end of the motion (s); c_r = 0 after (None: the whole run)
    max_step_s: PosFloat = 0.005  #: sub-step of the midpoint integration (s)

    @field_validator("c_r")
    @classmethod
    def _parse(cls, v: tuple[float | str, ...]) -> tuple[float | str, ...]:
        for i, c in enumerate(v):
            if isinstance(c, str):
                try:
                    expr.parse(c, ("t",))
                except ValueError as e:
                    raise ValueError(f"component {i}: {e}") from None
        return v


class CsvSpec(_Strict):
    """``kind: csv``: c_r sampled in a CSV file with header ``t,vx,vy,omega`` (path relative to the scenario file,
    inside its directory unless ``--allow-path`` allows another; read when the scenario is validated, within
    ``limits.max_csv_rows``)."""

    kind: Literal["csv"]  #: the motion kind
    file: str  #: the CSV file, columns t [s], vx [m/s], vy [m/s], omega [rad/s]
    interpolation: Literal["hold", "linear"] = "hold"  #: ``hold``: a row's c_r until the next; ``linear``: lerp
    max_step_s: PosFloat = 0.005  #: sub-step of the midpoint integration (s), ``linear`` only


class CustomMotionSpec(_Strict):
    """A registered motion kind of the user's (tfservo.register("motion", name)); ``params`` go to its factory."""

    kind: str  #: the registered motion kind
    params: dict[str, Any] = {}  #: keyword arguments of its factory

    @field_validator("kind")
    @classmethod
    def _registered(cls, v: str) -> str:
        return _registered("motion", v)


def _motion_tag(v: Any) -> str:
    kind = v.get("kind", "segments") if isinstance(v, dict) else getattr(v, "kind", "segments")
    return kind if kind in ("segments", "expression", "csv") else "custom"


MotionSpec = Annotated[
    Annotated[SegmentsSpec, Tag("segments")]
    | Annotated[ExpressionSpec, Tag("expression")]
    | Annotated[CsvSpec, Tag("csv")]
    | Annotated[CustomMotionSpec, Tag("custom")],
    Discriminator(_motion_tag),
]


def _registered(category: str, name: str) -> str:
    if not REGISTRY.has(category, name):
        raise ValueError(f"unknown {category} kind {name!r} (known: {', '.join(REGISTRY.names(category))})")
    return name


class Target(_Strict):
    """Section ``target:``: the three-point target L, M, R (frame F_t) and the motion of the reference F_r it is
    attached to (F_t moves rigidly with F_r)."""

    a: PosFloat = 0.25  #: half base of the triangle: L, R at y = +-a in F_t (m)
    b: PosFloat = 0.25  #: height of the apex M along i_t (m)
    g_tr: Vec3 = (-2.5, 0.0, 0.0)  #: the reference F_r in the target frame F_t (m, m, rad)
    motion: MotionSpec = SegmentsSpec()  #: c_r(t) of F_r: a motion spec, or a plain list of segments
    #: radius of the marker spheres (m): the rendered markers and the projection camera's smallest detectable image;
    #: None: the model's (models/scene.xml, 0.03 m: 1.2 px in a 320x240 image at 4 m, 2.4 px at 640x480);
    #: ``physics.marker_radius`` is its old name
    marker_radius: PosFloat | None = None

    @field_validator("motion", mode="before")
    @classmethod
    def _list_form(cls, v: Any) -> Any:
        return {"kind": "segments", "segments": v} if isinstance(v, list | tuple) else v


class Pan(_Strict):
    """Section ``camera.pan:``: the pan joint's control, eq. (23) (:class:`tfservo.parts.control.PanTracker`)."""

    mode: Literal["fixed", "track"] = "track"  #: ``track``: keep M centred (eq. 23); ``fixed``: hold xi = xi*
    #: k_s of eq. (23) (rad/s per signal unit); ``auto``: 1/k_s = -d phi_hat_s,2 / d xi from the calibration
    ks: float | Literal["auto"] = 3.0
    xi_star: float = 0.0  #: xi*, the pan angle at the reference (rad)

    @field_validator("ks", mode="before")
    @classmethod
    def _ks(cls, v):
        if v == "auto" or (isinstance(v, int | float) and not isinstance(v, bool)):
            return v
        raise ValueError(f"must be a number or 'auto', got {v!r}")


class Camera(_Strict):
    """Section ``camera:``: the pan camera F_s on the robot, its image, rate, signal units and pan control."""

    mount: tuple[float, float] = (0.51, 0.0)  #: (d, lateral) of g_ms = (d, lateral, xi), F_s in F_m (m)
    height: Annotated[int, Field(gt=0)] = 480  #: image height (px)
    width: Annotated[int, Field(gt=0)] = 640  #: image width (px)
    rate_hz: PosFloat = 30.0  #: camera frame rate (Hz); the signal is held between frames
    fovx_deg: Annotated[float, Field(gt=0, lt=180)] = 90.0  #: horizontal field of view (deg)
    units: Literal["metric", "pixels"] = "metric"  #: the signal s: ``metric`` Y/X in F_s, or ``pixels`` columns u
    pan: Pan = Pan()  #: the pan control
    noise_px: Annotated[float, Field(ge=0)] = 0.0  #: standard deviation of Gaussian noise on detections (px)
    lowpass_hz: PosFloat | None = None  #: cut-off of a first-order low-pass on s (Hz, section VI); None: none
    max_lost_s: Annotated[float, Field(ge=0)] = 1.0  #: the run fails when the target is lost longer than this (s)
    sensor: Literal["rendered", "projection"] | None = None  #: MuJoCo backend only; default ``rendered``
    msaa_samples: Annotated[int, Field(ge=0, le=16)] = 0  #: MuJoCo render multisampling (costly in software GL)
    shadows: bool = False  #: MuJoCo render shadows and reflections (~30 ms per frame in software GL)
    #: what the MuJoCo camera draws: ``minimal`` the target and the robot (all that can hide a marker) on a plain
    #: black background; ``full`` also the textured floor (for detector studies; ~8x the render time in software GL)
    scene: Literal["minimal", "full"] = "minimal"

    @field_validator("width", "height")
    @classmethod
    def _image_size(cls, v: int) -> int:
        if v > MAX_IMAGE_PX:
            raise ValueError(f"at most {MAX_IMAGE_PX} px (an off-screen frame buffer of {MAX_IMAGE_PX}^2 is 64 MB)")
        return v


class Model(_Strict):
    """The estimator's own copy of the geometry; unset fields take the world's values."""

    a: PosFloat | None = None  #: half base of the target triangle (m)
    b: PosFloat | None = None  #: height of the apex M (m)
    g_tr: Vec3 | None = None  #: the reference F_r in the target frame F_t (m, m, rad)
    mount: tuple[float, float] | None = None  #: (d, lateral) of the camera F_s in F_m (m)
    fovx_deg: Annotated[float, Field(gt=0, lt=180)] | None = None  #: horizontal field of view (deg), for pixels


class CalibrationSpec(_Strict):
    """Section ``estimator.calibration:``: the model-free calibration of section V
    (:func:`tfservo.parts.calibration.calibrate`). ``auto`` values are chosen from the camera's noise by
    :func:`tfservo.parts.calibration.design`: with an exact camera 30 random displacements of +-0.02 seen in one frame
    each (section V); with pixel noise (``camera.noise_px`` > 0; with a rendered camera its detection error is
    then planned for too), antithetic pairs, a larger dg and several frames per pose (9 for 0.3 px)."""

    #: number P of small displacements (Delta g, Delta xi); ``auto``: 30, more where the noise requires
    samples: Annotated[int, Field(ge=4)] | Literal["auto"] = "auto"
    #: half range of each component of Delta g, uniform (m for x, y; rad for theta); ``auto``: 0.02, or ~0.1-0.12
    #: with pixel noise
    dg: PosFloat | Literal["auto"] = "auto"
    dxi: PosFloat | Literal["auto"] = "auto"  #: half range of Delta xi (rad); ``auto``: as dg
    #: frames averaged per displaced pose (s* averages 4x as many); ``auto``: 1, or ceil((noise_px / 0.1)^2) up to 64
    frames: Annotated[int, Field(ge=1)] | Literal["auto"] = "auto"
    #: antithetic pairs (Delta, -Delta), whose second-order terms cancel in the fit; ``auto``: on with pixel noise
    pairs: bool | Literal["auto"] = "auto"
    source: Literal["teleport", "odometry"] = "teleport"  #: displacements exact (teleport) or driven and odometered


BUILTIN_ESTIMATORS = ("model_free", "model_based", "true")


class Estimator(_Strict):
    """Section ``estimator:``: which estimator g_hat = psi(s, xi) the robot uses, and its settings."""

    kind: str = "model_free"  #: ``model_free`` | ``model_based`` | ``true`` | a registered kind
    calibration: CalibrationSpec = CalibrationSpec()  #: model_free: the calibration
    model: Model = Model()  #: model_based: the estimator's geometry
    max_iter: Annotated[int, Field(ge=1)] = 30  #: model_based: Gauss-Newton iterations at most
    tol: PosFloat = 1e-10  #: model_based: convergence when a Gauss-Newton step is shorter (m and rad)
    #: model_free: factor on the calibrated J_s_g, a mis-scaled Jacobian (g_hat scales by 1/factor); 1.0: exact
    jacobian_scale: PosFloat = 1.0
    params: dict[str, Any] = {}  #: a registered kind's settings, passed to its factory

    @field_validator("kind")
    @classmethod
    def _kind(cls, v: str) -> str:
        return _registered("estimator", v)

    @model_validator(mode="after")
    def _used(self) -> Estimator:
        if self.kind != "model_based" and self.model != Model():
            raise ValueError(f"model: only the model_based estimator uses a model (kind is {self.kind})")
        if self.kind != "model_free" and self.jacobian_scale != 1.0:
            raise ValueError(
                f"jacobian_scale: only the model_free estimator has a calibrated J_s_g (kind is {self.kind})"
            )
        if self.kind in BUILTIN_ESTIMATORS and self.params:
            raise ValueError(f"params: the built-in {self.kind} estimator takes no params (use its own keys)")
        return self


class Controller(_Strict):
    """Section ``controller:``: the platform's feedback (eqs. 12, 13, 16), its rate and saturation."""

    kind: str = "tf"  #: ``tf`` | a registered kind
    epsilon: PosFloat = 0.3  #: size eps of the transverse function, eq. (10)
    eta: PosFloat = 1.0  #: shape eta of the transverse function, eq. (10)
    #: the gain K of eq. (12) (1/s): its diagonal or the full 3x3 matrix; Hurwitz
    K: tuple[float, float, float] | tuple[Vec3, Vec3, Vec3] = (-0.5, -0.5, -0.5)
    feedforward: bool = False  #: add the reference's c_r to the command (eq. 16); the robot is told c_r(t)
    rate_hz: PosFloat = 30.0  #: control rate (Hz)
    v1_max: PosFloat | None = None  #: forward speed limit (m/s); None: none (saturation off by default)
    v2_max: PosFloat | None = None  #: yaw rate limit (rad/s); None: none
    params: dict[str, Any] = {}  #: a registered kind's settings, passed to its factory

    @field_validator("kind")
    @classmethod
    def _kind(cls, v: str) -> str:
        return _registered("controller", v)

    @field_validator("K", mode="before")
    @classmethod
    def _k_shape(cls, v: Any) -> Any:
        from tfservo.parts.control import gain_matrix  # the one Hurwitz check

        flat = (
            [x for row in v for x in (row if isinstance(row, list | tuple) else [row])]
            if isinstance(v, list | tuple)
            else []
        )
        if any(isinstance(x, bool) or not isinstance(x, int | float) for x in flat):
            raise ValueError(f"must be numbers (got {_shown(v)})")
        if any(math.isfinite(x) and abs(x) > MAX_GAIN for x in flat):
            raise ValueError(
                f"entries at most {MAX_GAIN:g} 1/s in size (eq. 12: 1 km/s commanded at ||z|| = 1; got {_shown(v)})"
            )
        try:
            gain_matrix(v)
        except (TypeError, ValueError) as e:
            raise ValueError(str(e).removeprefix("K ")) from None
        return v

    @field_validator("epsilon")
    @classmethod
    def _epsilon_size(cls, v: float) -> float:
        if v > MAX_EPSILON:
            raise ValueError(
                f"at most {MAX_EPSILON:g}: f(alpha) of eq. (10) swings the robot +-epsilon m along i_r and "
                "epsilon^2 eta / 4 m sideways, far beyond any view of the target"
            )
        return v

    @field_validator("eta")
    @classmethod
    def _eta_size(cls, v: float) -> float:
        if v > MAX_ETA:
            raise ValueError(f"at most {MAX_ETA:g} (sigma_min of C_bar(alpha) falls as 1/eta, eq. 10)")
        return v

    @model_validator(mode="after")
    def _used(self) -> Controller:
        if self.kind == "tf" and self.params:
            raise ValueError("params: the tf controller takes no params (use its own keys)")
        return self


class Limits(_Strict):
    """Section ``limits:``: how long and how large a run may be, checked before it starts (a scenario raises them
    explicitly for a long run). ``duration: 1e9`` would otherwise start 3e10 steps."""

    #: control steps, ceil(duration x controller.rate_hz); 1e6 is 9.3 h at 30 Hz (~220 MB of trajectory in memory)
    max_steps: Annotated[int, Field(ge=1)] = 1_000_000
    #: estimated size of the outputs (MB, :func:`estimated_output_bytes`): trajectory.csv and recording.rrd; above
    #: the max_steps default's 2.4 GB estimate (1.2 GB measured), so it binds on long recorded image streams
    max_output_mb: PosFloat = 4000.0
    max_segments: Annotated[int, Field(ge=1)] = 1000  #: motion segments (a longer c_r(t): ``kind: csv``)
    #: the run's finest internal steps, ceil(duration / the shortest of: the control period, the MuJoCo physics
    #: timestep, the target motion's integration sub-step): what a very low control rate would otherwise hide
    #: (rate_hz 1e-6 for 1e6 s is one control step and 5e8 physics steps); 1e8 is 55 h of MuJoCo at 2 ms
    max_substeps: Annotated[int, Field(ge=1)] = 100_000_000
    #: camera frames the model-free calibration takes (:func:`calibration_frames`: samples x frames per pose, and the
    #: reference's frames), ``auto`` values as the run resolves them; 20000 is ~2 s with a projection camera and
    #: ~4 min of software rendering at 640x480 (the shipped scenarios take at most 306, the noise sweep 2176)
    max_calibration_frames: Annotated[int, Field(ge=1)] = 20_000
    #: the MuJoCo camera's rendering work (:func:`render_megapixels`): pixels x rendered frames (run and
    #: calibration) x MSAA samples, x3 with shadows, x8 for the full scene, in millions; 1e5 is ~100 times the
    #: largest shipped scenario (mujoco_fig5: 90 s at 640x480 and 30 Hz, ~840), ~1 h of software GL at 640x480,
    #: and 124 frames (~1 min) of a 4096x4096 camera with 16x MSAA and shadows
    max_render_megapixels: PosFloat = 100_000.0
    #: rows of a ``kind: csv`` motion file (each costs time at every step of a held motion); the file is refused
    #: unread above 256 bytes a row
    max_csv_rows: Annotated[int, Field(ge=2)] = DEFAULT_MAX_CSV_ROWS


class Recording(_Strict):
    """Section ``recording:``: what a run writes besides ``trajectory.csv`` and ``metrics.json``."""

    enabled: bool = True  #: write ``recording.rrd`` (Rerun)
    image_every: Annotated[int, Field(ge=1)] = 1  #: log every n-th camera image
    figure: bool = True  #: write ``figure.png``


Bound = float | str  # a number, or an expression of theory quantities (see tfservo.runner.bounds)


class BoundAfter(_Strict):
    """A bound on a metric over the part of the run after time ``t``."""

    t: Annotated[float, Field(ge=0)]  #: start of the checked part of the run (s)
    le: Bound  #: the upper bound: a number, or an expression of the theory quantities (:mod:`tfservo.runner.bounds`)


class BoundLe(_Strict):
    """An upper bound on a metric."""

    le: Bound  #: the upper bound: a number, or an expression of the theory quantities (:mod:`tfservo.runner.bounds`)


class DetectionBound(_Strict):
    """Bounds on the image processing's detection error against the exact projection (rendered camera)."""

    median_le: PosFloat  #: upper bound on the median error (px)
    max_le: PosFloat  #: upper bound on the largest error (px)


class Expect(_Strict):
    """Section ``expect:``: the checks of a run against its metrics (:func:`tfservo.runner.metrics.run_checks`); unset
    entries are not checked. SE(2) norms mix m and rad: ||g|| = sqrt(x^2 + y^2 + theta^2)."""

    max_norm_g_after: BoundAfter | None = None  #: max ||g|| (g = g_rm) from ``t`` on; ``t`` is also the settle time
    final_norm_g: BoundLe | None = None  #: ||g|| at the end of the run
    final_norm_zhat: BoundLe | None = None  #: ||z_hat|| at the end of the run
    est_error_max: BoundLe | None = None  #: max estimation error ||g g_hat^-1|| over the run
    at_rest: bool | None = None  #: whether the robot ends at rest (its pose within 0.02 of the final over 5 s)
    rest_excursion: BoundLe | None = None  #: max distance to the final pose over the last 5 s (runner/metrics.py)
    detection_error_px: DetectionBound | None = None  #: detection error of the rendered camera (px)
    segments_max_norm_g: BoundLe | None = None  #: every motion segment's max ||g|| (after the settle time)

    @model_validator(mode="after")
    def _check_expressions(self):
        for name in type(self).model_fields:  # every bound with an `le:` (BoundLe, BoundAfter)
            b = getattr(self, name)
            if isinstance(getattr(b, "le", None), str):
                try:
                    bounds.parse(b.le)
                except ValueError as e:
                    raise ValueError(f"{name}.le: {e}") from None
        return self


class Scenario(_Strict):
    """A scenario file, validated: frozen, with every default filled in. Build one with :func:`load` (or
    :func:`tfservo.load_scenario`); :meth:`to_yaml` writes it back. Units: m, rad, s unless a key says otherwise."""

    #: the run's name (``runs/<name>``): ``[a-z0-9_]+``, at most 64 characters
    name: Annotated[str, Field(pattern=r"^[a-z0-9_]+$", max_length=MAX_NAME_CHARS)]
    description: str = ""  #: free text
    backend: str = "kinematic"  #: ``kinematic`` | ``mujoco`` | a registered world kind
    duration: PosFloat = 90.0  #: simulated time (s)
    seed: int = 0  #: seed of the run's random generator (camera noise, calibration displacements)
    robot: Robot = Robot()  #: the initial state
    target: Target = Target()  #: the target and its motion
    camera: Camera = Camera()  #: the pan camera
    estimator: Estimator = Estimator()  #: the pose estimator
    controller: Controller = Controller()  #: the platform's feedback
    physics: PhysicsParams = PhysicsParams()  #: MuJoCo backend only (tfservo/parts/worlds/physics.py)
    faults: Faults = Faults()  #: injected faults and the lost-target policy (tfservo/parts/faults.py)
    recording: Recording = Recording()  #: the optional outputs
    limits: Limits = Limits()  #: run length and output size limits
    expect: Expect = Expect()  #: the checks
    ci: dict[str, Any] | None = None  #: overrides for ``tfservo check --ci`` (same keys as the top level)
    _origin: dict[str, Any] = PrivateAttr(default_factory=dict)  # set by from_dict; not part of the file

    @property
    def origin(self) -> dict[str, Any]:
        """Where this scenario came from (not a scenario key): ``source`` (the file or "scenario"), ``overrides``
        (the ``--set`` strings, in order) and ``ci`` (its ``ci:`` block applied); empty when built directly."""
        return dict(self._origin)

    def __eq__(self, other: object) -> bool:
        """Equal when every field is: where a scenario came from (:attr:`origin`) is not compared."""
        if not isinstance(other, BaseModel):
            return NotImplemented
        return type(self) is type(other) and self.__dict__ == other.__dict__

    __hash__ = BaseModel.__hash__

    @field_validator("backend")
    @classmethod
    def _backend(cls, v: str) -> str:
        return _registered("world", v)

    @field_validator("physics", mode="before")
    @classmethod
    def _physics(cls, v: Any) -> Any:
        """A mapping read by PhysicsParams.coerce (positive finite numbers, never text or booleans)."""
        if isinstance(v, dict):
            known = {f.name for f in dataclasses.fields(PhysicsParams)}
            for k in v:
                if k not in known:
                    raise ValueError(f"physics.{k}: unknown key")
        return PhysicsParams.coerce(v) if isinstance(v, dict) or v is None else v

    @field_validator("seed")
    @classmethod
    def _seed(cls, v: int) -> int:
        if not 0 <= v < 2**63:
            raise ValueError("must be an integer in [0, 2^63)")
        return v

    @model_validator(mode="after")
    def _run_length(self) -> Scenario:
        """The ``limits:`` section against the run's steps, segments and estimated output size."""
        lim = self.limits
        steps = math.ceil(self.duration * self.controller.rate_hz)  # finite: both are finite floats
        if steps > lim.max_steps:
            raise ValueError(
                f"duration: {self.duration:g} s at controller.rate_hz {self.controller.rate_hz:g} is {steps:.3g} "
                f"control steps, over limits.max_steps = {lim.max_steps} (raise it to run longer)"
            )
        finest = [(1.0 / self.controller.rate_hz, "the control period")]
        if self.backend == "mujoco":
            dt = self.physics.timestep if self.physics.timestep is not None else MJCF_TIMESTEP_S
            finest.append((dt, "the physics timestep"))
        sub = getattr(self.target.motion, "max_step_s", None)
        if sub is not None and (getattr(self.target.motion, "interpolation", "linear") == "linear"):
            finest.append((float(sub), "target.motion.max_step_s"))
        dt_min, what = min(finest)
        substeps = math.ceil(self.duration / dt_min)
        if substeps > lim.max_substeps:
            raise ValueError(
                f"duration: {self.duration:g} s in steps of {dt_min:g} s ({what}) is {substeps:.3g} steps, over "
                f"limits.max_substeps = {lim.max_substeps} (raise it to run longer)"
            )
        motion = self.target.motion
        if isinstance(motion, SegmentsSpec) and len(motion.segments) > lim.max_segments:
            raise ValueError(
                f"target.motion: {len(motion.segments)} segments, over limits.max_segments = {lim.max_segments} "
                "(a long c_r(t) is a kind: csv motion)"
            )
        mb = estimated_output_bytes(self) / 1e6
        if mb > lim.max_output_mb:
            raise ValueError(
                f"duration: the outputs would be about {mb:.0f} MB, over limits.max_output_mb = {lim.max_output_mb:g}"
                " (raise it, or set recording.enabled: false / recording.image_every)"
            )
        return self

    @model_validator(mode="after")
    def _costs(self) -> Scenario:
        """The ``limits:`` on the calibration's frames and the rendering work, and the motion's expressions on the
        run's time grid (:func:`check_expression_motion`), before the run."""
        lim = self.limits
        n = calibration_frames(self)
        if n > lim.max_calibration_frames:
            raise ValueError(
                f"estimator.calibration: the calibration takes {n} camera frames (samples x frames per pose, and"
                f" the reference's), over limits.max_calibration_frames = {lim.max_calibration_frames} (raise it to"
                " calibrate longer)"
            )
        mp = render_megapixels(self)
        if mp > lim.max_render_megapixels:
            raise ValueError(
                f"camera: rendering {self.camera.width}x{self.camera.height} px at {self.camera.rate_hz:g} Hz for"
                f" {self.duration:g} s (msaa_samples {self.camera.msaa_samples}, shadows {self.camera.shadows}, scene"
                f" {self.camera.scene}) is {mp:.3g} megapixels of work, over limits.max_render_megapixels ="
                f" {lim.max_render_megapixels:g} (raise it to render more)"
            )
        check_expression_motion(self)
        return self

    @model_validator(mode="after")
    def _csv_file(self) -> Scenario:
        """A ``kind: csv`` motion's file, read within ``limits.max_csv_rows`` (ValueError names the file)."""
        if isinstance(self.target.motion, CsvSpec):
            from tfservo.parts.motion import read_csv

            try:
                read_csv(Path(self.target.motion.file), max_rows=self.limits.max_csv_rows)
            except ValueError as e:
                raise ValueError(f"target.motion.file: {e}") from None
        return self

    @model_validator(mode="after")
    def _consistency(self) -> Scenario:
        if self.camera.pan.ks == "auto" and self.estimator.kind != "model_free":
            raise ValueError("camera.pan.ks: 'auto' needs estimator.kind model_free (it uses the calibrated Jacobian)")
        if self.camera.pan.mode == "fixed" and self.robot.initial_xi != self.camera.pan.xi_star:
            raise ValueError("robot.initial_xi: the fixed pan mode keeps xi = camera.pan.xi_star; they must agree")
        old = self.physics.marker_radius
        if old is not None and self.target.marker_radius is not None and old != self.target.marker_radius:
            raise ValueError(
                "target.marker_radius: physics.marker_radius (its old name) sets a different value; keep one"
            )
        if self.backend != "mujoco":
            for key, default in (("sensor", None), ("msaa_samples", 0), ("shadows", False), ("scene", "minimal")):
                if getattr(self.camera, key) != default:
                    raise ValueError(f"camera.{key}: only the mujoco backend renders its camera")
        return self

    def to_yaml(self) -> str:
        """The scenario after defaults and overrides, as YAML (itself a valid scenario file)."""
        data = self.model_dump(mode="json", exclude_none=False)
        return yaml.safe_dump(data, sort_keys=False)


def estimated_output_bytes(scn: Scenario) -> float:
    """A run's outputs, estimated before it starts (bytes): trajectory.csv, and recording.rrd when enabled (its
    per-step logs, and a JPEG of about a byte for every 4 pixels for every ``image_every``-th rendered frame).
    Per-step sizes measured on the kinematic Fig. 5 run: CSV 323 B, recording 897 B (the constants are above)."""
    steps = scn.duration * scn.controller.rate_hz
    size = steps * CSV_BYTES_PER_STEP
    if scn.recording.enabled:
        size += steps * RRD_BYTES_PER_STEP
        if scn.backend == "mujoco" and scn.camera.sensor != "projection":
            frames = scn.duration * scn.camera.rate_hz / scn.recording.image_every
            size += frames * scn.camera.width * scn.camera.height / 4
    return size


RENDER_SHADOW_WEIGHT = 3.0  #: render cost of shadows and reflections, against none (~30 ms vs ~13 ms a frame)
RENDER_FULL_SCENE_WEIGHT = 8.0  #: render cost of ``camera.scene: full`` against ``minimal`` (~8x in software GL)


def rendered(scn: Scenario) -> bool:
    """Whether the scenario's camera renders images (the MuJoCo backend's ``rendered`` sensor)."""
    return scn.backend == "mujoco" and (scn.camera.sensor or "rendered") == "rendered"


def calibration_frames(scn: Scenario) -> int:
    """The camera frames the model-free calibration takes (0 for another estimator): samples x frames per pose,
    and the reference's frames (``frames``, or 4 x ``frames`` when averaged), with ``auto`` values resolved as the
    run resolves them (:func:`tfservo.parts.calibration.design`)."""
    if scn.estimator.kind != "model_free":
        return 0
    from tfservo.parts.calibration import DETECTION_PX, design

    c = scn.estimator.calibration
    noise = scn.camera.noise_px
    d = design(
        noise,
        DETECTION_PX if rendered(scn) and noise > 0 else 0.0,
        samples=c.samples,
        dg=c.dg,
        dxi=c.dxi,
        frames=c.frames,
        pairs=c.pairs,
    )
    return d.samples * d.frames + (d.frames if d.frames == 1 else 4 * d.frames)


def render_megapixels(scn: Scenario) -> float:
    """The rendering work of a run (millions; 0 without a rendered camera): width x height x the frames rendered
    (one per camera period over the run, and the calibration's) x max(1, msaa_samples), weighted by
    :data:`RENDER_SHADOW_WEIGHT` with shadows and :data:`RENDER_FULL_SCENE_WEIGHT` for the full scene."""
    if not rendered(scn):
        return 0.0
    cam = scn.camera
    frames = math.floor(scn.duration * cam.rate_hz) + 1 + calibration_frames(scn)
    weight = max(1, cam.msaa_samples) * (RENDER_SHADOW_WEIGHT if cam.shadows else 1.0)
    weight *= RENDER_FULL_SCENE_WEIGHT if cam.scene == "full" else 1.0
    return cam.width * cam.height * frames * weight / 1e6


#: time points per block when a motion's expressions are evaluated on the run's grid (bounded memory)
_GRID_BLOCK = 1 << 19


def check_expression_motion(scn: Scenario) -> None:
    """ValueError naming the component and the time when an ``expression`` motion's c_r cannot be computed at a
    time the run evaluates it (division by zero, overflow, a function out of its domain): the grids of ||c_r||_max
    (:meth:`tfservo.parts.motion.FunctionMotion.cr_max`) and of the theory's sampling, the control steps, and the
    midpoints of the integration sub-steps (kinematic and batched runs: of each control period; MuJoCo: of each
    physics step). Evaluated on numpy arrays, block by block; cached for a sweep's many points."""
    m = scn.target.motion
    if not isinstance(m, ExpressionSpec) or not any(isinstance(c, str) for c in m.c_r):
        return
    step = None
    if scn.backend == "mujoco":
        step = scn.physics.timestep if scn.physics.timestep is not None else MJCF_TIMESTEP_S
    err = _grid_failure(
        tuple(c if isinstance(c, str) else "" for c in m.c_r),
        math.inf if m.until is None else float(m.until),
        float(m.max_step_s),
        float(scn.duration),
        1.0 / scn.controller.rate_hz,
        step,
    )
    if err is not None:
        raise ValueError(err)


@functools.lru_cache(maxsize=64)
def _grid_failure(
    texts: tuple[str, ...], t_end: float, max_step: float, duration: float, dt: float, physics_h: float | None
) -> str | None:
    parsed = [(i, expr.parse(c, ("t",))) for i, c in enumerate(texts) if c]
    for ts in _motion_times(t_end, max_step, duration, dt, physics_h):
        ts = ts[(ts >= 0.0) & (ts < t_end)]  # c_r = 0 from t_end on: the expressions are not evaluated there
        for i, e in parsed:
            bad = expr.first_failure(e, {"t": ts})
            if bad is not None:
                k, why = bad
                return f"target.motion.c_r: component {i}: {why} at t = {float(ts[k])!r} s in {texts[i]!r}"
    return None


def _motion_times(
    t_end: float, max_step: float, duration: float, dt: float, physics_h: float | None
) -> Iterator[np.ndarray]:
    """Blocks of the times [s] where a run evaluates a function motion (see :func:`check_expression_motion`)."""
    from tfservo.parts.motion import CR_MAX_SAMPLES

    t1 = min(duration, t_end)
    n = max(CR_MAX_SAMPLES, int(t1 / max_step) + 1)  # FunctionMotion.cr_max's linspace(0, t1, n)
    step = t1 / (n - 1)
    for a in range(0, n, _GRID_BLOCK):
        ts = np.arange(a, min(n, a + _GRID_BLOCK)) * step
        if a + _GRID_BLOCK >= n:
            ts[-1] = t1
        yield ts
    yield np.linspace(0.0, t1, 2001)[:-1]  # tfservo.runner.theory.motion_stats
    n_steps = int(round(duration / dt))
    periods = [(dt, n_steps)]
    if physics_h is not None:
        periods.append((physics_h, max(0, round(duration / physics_h))))
    for h_step, count in periods:
        carry = 0.0  # t accumulated step by step (t += h), as the worlds do
        for a in range(0, count + 1, _GRID_BLOCK):
            idx = np.arange(a, min(count + 1, a + _GRID_BLOCK))
            summed = np.cumsum(np.concatenate([[carry], np.full(len(idx) - 1, h_step)]))  # sequential sums
            carry = float(summed[-1]) + h_step
            for starts in (idx * h_step, summed):  # t = i h (the loop, batched runs) and t += h (the worlds)
                yield starts  # the control steps (c_r for the feed-forward)
                ends = np.minimum(starts + h_step, t_end)  # FunctionMotion.integrate cuts a step at t_end
                n_sub = np.maximum(1, np.ceil((ends - starts) / max_step - 1e-9))
                h = (ends - starts) / n_sub
                for k in range(int(n_sub.max(initial=1))):
                    yield (starts + (k + 0.5) * h)[k < n_sub]


def _format_loc(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p in (
            "float",
            "str",
            "int",
            "bool",
            "constrained-str",
            "tuple[float, float, float]",
            "segments",
            "expression",
            "csv",
            "custom",
        ):
            continue  # union branch names pydantic adds
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "(top level)"


def _one_line(e: ValidationError) -> str:
    err = e.errors()[0]
    msg = err["msg"].replace("\n", " ").removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    if err["type"] == "unexpected_keyword_argument":
        msg = "unknown key"
    if err["type"] in _TYPE_ERRORS:
        msg += f" (got {_shown(err.get('input'))})"
    more = f" (and {len(e.errors()) - 1} more)" if len(e.errors()) > 1 else ""
    loc = _format_loc(err["loc"])
    if not err["loc"] or msg.startswith(f"{loc}."):  # the message names its field already
        return f"{msg}{more}"
    return f"{loc}: {msg}{more}"


#: pydantic error types whose message gains the value that was given
_TYPE_ERRORS = {
    "int_type",
    "int_from_float",
    "float_type",
    "bool_type",
    "string_type",
    "finite_number",
    "tuple_type",
    "dict_type",
    "model_type",
    "literal_error",
    "greater_than",
    "greater_than_equal",
    "less_than",
    "less_than_equal",
}


def _shown(v: Any) -> str:
    """A value as YAML spells it, one line, at most 40 characters."""
    if isinstance(v, bool) or v is None:
        return {True: "true", False: "false", None: "null"}[v]
    if isinstance(v, float) and not math.isfinite(v):
        return ".nan" if v != v else (".inf" if v > 0 else "-.inf")
    text = repr(v) if isinstance(v, str) else json.dumps(v, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """data[a][b][c] = value for dotted = 'a.b.c', creating mappings as needed."""
    keys = dotted.split(".")
    cur = data
    for k in keys[:-1]:
        nxt = cur.get(k)
        if nxt is None:
            nxt = cur[k] = {}
        if not isinstance(nxt, dict):
            raise ScenarioError(f"{dotted}: '{k}' is not a section")
        cur = nxt
    cur[keys[-1]] = value


def _fields(model: Any) -> dict[str, Any] | None:
    """Field name -> annotation of a pydantic model or dataclass (None for anything else)."""
    if isinstance(model, type) and issubclass(model, BaseModel):
        return {n: f.annotation for n, f in model.model_fields.items()}
    if isinstance(model, type) and dataclasses.is_dataclass(model):
        return typing.get_type_hints(model)
    return None


def _section_type(ann: Any) -> Any:
    """The one model/dataclass an annotation holds (unwrapping Optional and Annotated), else None."""
    if _fields(ann) is not None:
        return ann
    args = [a for a in typing.get_args(ann) if a is not type(None)]
    if typing.get_origin(ann) is Annotated:
        return _section_type(args[0])
    models = [m for m in (_section_type(a) for a in args) if m is not None]
    return models[0] if len(models) == 1 else None


def field_annotation(dotted: str) -> Any:
    """The annotation of the scenario field at ``dotted`` (e.g. 'camera.pan.ks'), None if not a typed field."""
    section: Any = Scenario
    ann = None
    for key in dotted.split("."):
        fields = _fields(section)
        if fields is None or key not in fields:
            return None
        ann = fields[key]
        section = _section_type(ann)
    return ann


def _typed(dotted: str, value: Any, raw: str) -> Any:
    """A --set value read against the field's type: YAML's reading unless the field takes the text as it is
    and not YAML's reading (``estimator.kind=true`` is the string 'true', ``name=123`` the string '123')."""
    ann = field_annotation(dotted)
    if ann is None or isinstance(value, dict | list):
        return value
    adapter: TypeAdapter[Any] = TypeAdapter(ann)
    try:
        adapter.validate_python(value, strict=True)
        return value
    except ValidationError:
        pass
    candidates: list[Any] = [raw.strip()]
    try:
        candidates.append(float(raw))  # YAML 1.1 reads '1e1' as text
    except ValueError:
        pass
    for c in candidates:
        try:
            adapter.validate_python(c, strict=True)
            return c
        except ValidationError:
            pass
    return value  # the schema reports the error with the field's name


def typed_value(dotted: str, value: Any) -> Any:
    """A value already read from YAML (a sweep's axis value), for the field at ``dotted`` as ``--set`` reads it:
    ``true`` for ``estimator.kind`` becomes the string 'true', ``1`` for ``name`` the string '1'."""
    raw = value if isinstance(value, str) else json.dumps(value)
    return _typed(dotted, value, raw)


def parse_override(item: str) -> tuple[str, Any]:
    """'section.key=value' with the value read as YAML ('3', '[1, 2]', 'auto', 'null') against the field's type."""
    if "=" not in item:
        raise ScenarioError(f"--set {item}: expected section.key=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise ScenarioError(f"--set {item}: bad key")
    try:
        value = yamlio.loads(raw, source=f"--set {key}")
    except yamlio.YamlInputError as e:
        raise ScenarioError(f"{e} (the value)") from None
    return key, _typed(key, value, raw)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``, section by section (``expect:`` is replaced whole)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "expect":
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)  # an `expect:` in a ci block replaces the whole block
    return out


def load_raw(path: Path) -> dict[str, Any]:
    """The YAML mapping of a scenario file, read within :data:`tfservo.runner.yamlio.DEFAULT_LIMITS` (size, depth,
    aliases, duplicate keys); ScenarioError if unreadable, over a limit, not YAML or not a mapping."""
    path = Path(path)
    try:
        data = yamlio.load_file(path)
    except yamlio.YamlInputError as e:
        raise ScenarioError(str(e)) from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: a scenario is a YAML mapping")
    return data


def from_dict(
    data: dict[str, Any],
    *,
    overrides: Sequence[str] = (),
    ci: bool = False,
    source: str = "scenario",
    base_dir: Path | None = None,
    allow_paths: Sequence[Path | str] = (),
) -> Scenario:
    """Validate a scenario mapping: merge its ``ci:`` block (if ``ci``), apply ``--set`` overrides; files it names
    (a csv motion) are relative to ``base_dir`` and must lie inside it or inside one of ``allow_paths`` (the
    command line's ``--allow-path``); without ``base_dir`` (a mapping made in Python) they are relative to the
    working directory, anywhere. ScenarioError on bad input."""
    data = copy.deepcopy(data)
    if ci and isinstance(data.get("ci"), dict):
        data = deep_merge({k: v for k, v in data.items() if k != "ci"}, data["ci"]) | {"ci": data["ci"]}
    for item in overrides:
        key, value = parse_override(item)
        set_path(data, key, value)
    motion = data.get("target", {}).get("motion") if isinstance(data.get("target"), dict) else None
    if base_dir is not None and isinstance(motion, dict) and isinstance(motion.get("file"), str):
        try:
            motion["file"] = str(confine(motion["file"], base_dir, allow_paths, field="target.motion.file"))
        except InputFileError as e:
            raise ScenarioError(f"{source}: {e}") from None
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(f"{source}: {_one_line(e)}") from None
    scn._origin = {
        "source": source,
        "overrides": list(overrides),
        "ci": bool(ci),
    }  # for run.json (tfservo.runner.runinfo)
    return scn


def load(
    path: Path | str, *, overrides: Sequence[str] = (), ci: bool = False, allow_paths: Sequence[Path | str] = ()
) -> Scenario:
    """Read a scenario file, merge its ci block (if ``ci``), apply ``--set`` style overrides, validate. ``golden_*``
    names in its ``expect:`` bounds become the values stored for this form
    (:func:`tfservo.runner.golden.resolve_references`).

    ``overrides`` are 'section.key=value' strings; ScenarioError (one line naming the field) on bad input. The
    file is read only as a regular file (not a symlink, FIFO or device); the files it names must lie in its
    directory or in one of ``allow_paths``.
    """
    path = Path(path)
    raw = load_raw(path)
    try:
        data = golden.resolve_references(raw, path, "ci" if ci else "full")
    except ValueError as e:  # a golden file the expect: block names is unreadable: bad input, before the run
        raise ScenarioError(f"{path}: {e}") from None
    return from_dict(data, overrides=overrides, ci=ci, source=str(path), base_dir=path.parent, allow_paths=allow_paths)
