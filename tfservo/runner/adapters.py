"""The adapters: each turns a scenario's section into a part (the factories the registry names by ``kind:``).

The parts (:mod:`tfservo.parts`) know nothing of scenarios or of the builder: they take plain numbers and value
types. This module is the one place that reads a :class:`tfservo.runner.scenario.Scenario` to make them, one
``make_<kind>(ctx)`` per built-in kind of :mod:`tfservo.runner.registry` (``ctx``: the
:class:`tfservo.runner.build.BuildContext`, holding the scenario, the run's RNG and the parts built so far); a
user's factory has the same signature (``factory(ctx, **params)``). Beside them, two readings of the scenario
that more than one factory (and the batched runner) share: the marker radius and the estimator's model geometry.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tfservo.core.types import Intrinsics
from tfservo.laws import sensor
from tfservo.laws.transverse import TransverseFunction
from tfservo.parts.calibration import DETECTION_PX, calibrate, design, model_jacobian
from tfservo.parts.camera import ProjectionCamera, RenderedCamera
from tfservo.parts.control import Saturation, TFController, gain_matrix
from tfservo.parts.estimators import ModelBasedEstimator, ModelFreeEstimator, TrueEstimator
from tfservo.parts.motion import FunctionMotion, SegmentsMotion, csv_motion, expression_motion
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.runner.build import BuildContext
from tfservo.runner.scenario import CsvSpec, ExpressionSpec, Scenario, SegmentsSpec

if TYPE_CHECKING:
    from tfservo.parts.worlds.mujoco_world import MujocoWorld


# ------------------------------------------------------------------------------------------------------- motion
def make_segments(ctx: BuildContext) -> SegmentsMotion:
    """``target.motion`` of kind ``segments`` (or a plain list): piecewise-constant c_r."""
    spec = ctx.scenario.target.motion
    assert isinstance(spec, SegmentsSpec)
    return SegmentsMotion.from_untils([(seg.until, seg.c_r) for seg in spec.segments])


def make_expression(ctx: BuildContext) -> FunctionMotion:
    """``target.motion`` of kind ``expression``: c_r components as expressions of t."""
    spec = ctx.scenario.target.motion
    assert isinstance(spec, ExpressionSpec)
    until = spec.until if spec.until is not None else math.inf
    return expression_motion(spec.c_r, until=until, max_step_s=spec.max_step_s)


def make_csv(ctx: BuildContext) -> SegmentsMotion | FunctionMotion:
    """``target.motion`` of kind ``csv``: c_r sampled in a file, held or interpolated."""
    spec = ctx.scenario.target.motion
    assert isinstance(spec, CsvSpec)
    return csv_motion(
        Path(spec.file),
        interpolation=spec.interpolation,
        max_step_s=spec.max_step_s,
        max_rows=ctx.scenario.limits.max_csv_rows,
    )


# ------------------------------------------------------------------------------------------------------- worlds
def make_kinematic(ctx: BuildContext) -> KinematicWorld:
    """``backend: kinematic``: the ideal unicycle with the analytic sensor."""
    if ctx.scenario.camera.sensor not in (None, "projection"):
        raise ValueError("camera.sensor: the kinematic backend has only the projection sensor")
    if ctx.motion is None:
        raise ValueError("the world needs the target motion: build it first")
    return KinematicWorld(ctx.geometry, ctx.motion)


def make_mujoco(ctx: BuildContext) -> MujocoWorld:
    """``backend: mujoco``: the MJCF robot and scene, edited to the scenario (geometry, camera, ``physics:``).

    ``faults.wheel_scale`` != 1 (:mod:`tfservo.parts.faults`): the model's wheels get that times the radius the
    controller and the odometry use (``params.wheel_radius``), so the wheel speeds commanded for (v1, v2) drive the
    robot ``wheel_scale`` times as fast and the odometry is off by as much, from the calibration on.
    """
    from tfservo.parts.worlds import mujoco_world  # MuJoCo's module only when a MuJoCo world is built

    scn = ctx.scenario
    c = scn.camera
    if ctx.motion is None:
        raise ValueError("the world needs the target motion: build it first")
    g0 = np.asarray(scn.robot.initial_error, dtype=float)
    physics, scale = scn.physics, scn.faults.wheel_scale
    r_controller = None
    if scale != 1.0:
        r_controller = physics.wheel_radius
        if r_controller is None:
            r_controller = mujoco_world.model_wheel_radius()
        physics = dataclasses.replace(physics, wheel_radius=r_controller * scale)
    world = mujoco_world.MujocoWorld(
        ctx.geometry,
        ctx.intrinsics,
        ctx.motion,
        physics,
        render=(c.sensor or "rendered") == "rendered",
        msaa_samples=c.msaa_samples,
        shadows=c.shadows,
        scene=c.scene,
        marker_radius=scn.target.marker_radius,
        views={"the robot's initial pose": g0},
    )
    if r_controller is not None:
        world.params = dataclasses.replace(world.params, wheel_radius=r_controller)
        world.wheel_scale = scale
    return world


# ------------------------------------------------------------------------------------------------------ cameras
def marker_radius(scn: Scenario) -> float:
    """The target's marker radius [m]: ``target.marker_radius``, else ``physics.marker_radius`` (its old name),
    else the model's (:data:`tfservo.laws.sensor.DEFAULT_MARKER_RADIUS_M`)."""
    r = scn.target.marker_radius if scn.target.marker_radius is not None else scn.physics.marker_radius
    return float(r) if r is not None else sensor.DEFAULT_MARKER_RADIUS_M


def make_projection(ctx: BuildContext) -> ProjectionCamera:
    """``camera.sensor: projection`` (the kinematic backend's only sensor): the analytic camera, with the
    rendered detector's field of view and smallest marker image."""
    c = ctx.scenario.camera
    return ProjectionCamera(ctx.geometry, ctx.intrinsics, c.units, c.noise_px, ctx.rng, marker_radius(ctx.scenario))


def make_rendered(ctx: BuildContext) -> RenderedCamera:
    """``camera.sensor: rendered`` (the MuJoCo backend's default): render, then detect (tfservo.parts.vision)."""
    c = ctx.scenario.camera
    return RenderedCamera(ctx.geometry, ctx.intrinsics, c.units, c.noise_px, ctx.rng)


# --------------------------------------------------------------------------------------------------- estimators
def model_geometry(ctx: BuildContext) -> tuple[sensor.Geometry, Intrinsics]:
    """The estimator's own copy of the geometry (``estimator.model``), defaulting to the world's values."""
    m = ctx.scenario.estimator.model
    world = ctx.geometry
    mount = m.mount if m.mount is not None else (world.d, world.lateral)
    geom = sensor.Geometry(m.a or world.a, m.b or world.b, m.g_tr if m.g_tr else world.g_tr, *mount)
    intr = Intrinsics(ctx.intrinsics.width, ctx.intrinsics.height, m.fovx_deg or ctx.intrinsics.fovx_deg)
    return geom, intr


def make_model_free(ctx: BuildContext) -> ModelFreeEstimator:
    """``estimator.kind: model_free``: calibrate through the context's world and camera (section V), then eq. (15).

    The ``auto`` sizes come from the camera's noise (:func:`tfservo.parts.calibration.design`): ``camera.noise_px``,
    plus
    :data:`tfservo.parts.calibration.DETECTION_PX` for a rendered camera when noise is injected. A rendered camera
    without injected noise keeps the section V sizes: planning for its detection error alone (pairs of +-0.12)
    brings ||I - J_hat^-1 J|| from 0.39 to 0.06 in the MuJoCo Fig. 3-5 runs, but their observed gamma1 moved both
    ways (0.36 -> 0.81, 0.48 -> 0.11, 0.81 -> 1.16, failing Fig. 5's check), so it is left to an explicit
    ``estimator.calibration: {pairs: true, dg: 0.12, dxi: 0.12}``. eq. (18)'s ||I - J_hat^-1 J|| is reported
    against the world's geometry (``ctx.geometry``, in the signal's units) and its warnings go to ``ctx.log``.

    ``estimator.jacobian_scale`` != 1 multiplies the calibrated J_s_g (so g_hat is scaled by its inverse), in the
    :class:`Calibration` the run reports (eq. 18 recomputed for it) and the batched path uses too; 1.0 leaves the
    calibration untouched.
    """
    if ctx.world is None or ctx.camera is None:
        raise ValueError("the model_free estimator calibrates through the world and camera: build them first")
    scn = ctx.scenario
    c = scn.estimator.calibration
    rendered = (scn.camera.sensor or ("rendered" if scn.backend == "mujoco" else "projection")) == "rendered"
    d = design(
        scn.camera.noise_px,
        DETECTION_PX if rendered and scn.camera.noise_px > 0 else 0.0,
        samples=c.samples,
        dg=c.dg,
        dxi=c.dxi,
        frames=c.frames,
        pairs=c.pairs,
    )
    xi_star = scn.camera.pan.xi_star
    J_model = model_jacobian(ctx.geometry, ctx.intrinsics, scn.camera.units, xi_star)
    cal = calibrate(
        ctx.world,
        ctx.camera,
        samples=d.samples,
        dg=d.dg,
        dxi=d.dxi,
        frames=d.frames,
        pairs=d.pairs,
        source=c.source,
        xi_star=xi_star,
        rng=ctx.rng,
        model_J_s_g=J_model,
    )
    ctx.log(
        f"calibration design: {d.samples} samples of +-{d.dg:.3g} (xi +-{d.dxi:.3g}), {d.frames} frames each, "
        f"pairs {'on' if d.pairs else 'off'} (expected signal error {d.sigma_px:.3g} px); "
        f"||I - J_hat^-1 J|| = {cal.eq18:.3g} (eq. 18)"
        + (f", of which the frame noise ~{cal.eq18_noise:.2g}" if cal.eq18_noise is not None else "")
    )
    for w in cal.warnings:
        ctx.log(f"warning: {w}")
    scale = scn.estimator.jacobian_scale
    if scale != 1.0:  # a mis-scaled Jacobian (a sweep's robustness axis); the calibration reported is the one used
        J = cal.J_s_g * scale
        cal = dataclasses.replace(cal, J_s_g=J, eq18=float(np.linalg.norm(np.eye(3) - np.linalg.solve(J, J_model), 2)))
    ctx.calibration = cal
    return ModelFreeEstimator(cal)


def make_model_based(ctx: BuildContext) -> ModelBasedEstimator:
    """``estimator.kind: model_based``: eq. (14) with ``estimator.model`` (defaults: the world's geometry)."""
    geom, intr = model_geometry(ctx)
    e = ctx.scenario.estimator
    return ModelBasedEstimator(geom, intr, ctx.scenario.camera.units, e.max_iter, e.tol)


def make_true(ctx: BuildContext) -> TrueEstimator:
    """``estimator.kind: true``: the oracle."""
    return TrueEstimator()


# --------------------------------------------------------------------------------------------------- controller
def make_tf(ctx: BuildContext) -> TFController:
    """``controller.kind: tf``: the TF controller of the scenario's ``controller:`` section; saturation from
    ``v1_max``/``v2_max`` and the world's actuator limits (:meth:`tfservo.core.interfaces.World.command_limits`)."""
    c = ctx.scenario.controller
    tf = TransverseFunction(c.epsilon, c.eta)
    limits = ctx.world.command_limits() if ctx.world is not None else None
    return TFController(tf, gain_matrix(c.K), alpha=0.0, saturation=Saturation.from_limits(c.v1_max, c.v2_max, limits))
