"""Build a :class:`tfservo.Simulation` from a scenario: every part from the registry unless given.

Order: motion -> world -> camera -> (world at the reference) -> estimator (the model-free one calibrates through
the world and camera here) -> controller -> pan control -> (world at the initial pose). Each factory receives the
:class:`BuildContext`, which holds what was built before it; the built-in factories are
:mod:`tfservo.runner.adapters`. The :class:`Simulation` gets the parts and the scenario's numbers (control period,
duration, camera period, ...), not the scenario; the :class:`tfservo.runner.observers.MetricsObserver` that checks
the run against the scenario's ``expect:`` is made here too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tfservo.core.interfaces import Camera, Controller, Estimator, Motion, OracleEstimator, PanControl, World
from tfservo.core.text import one_line
from tfservo.core.types import Intrinsics
from tfservo.laws import expr, se2, sensor
from tfservo.parts import faults
from tfservo.parts.calibration import Calibration
from tfservo.parts.camera import LowPass
from tfservo.parts.control import PanTracker
from tfservo.runner import bounds, theory
from tfservo.runner.observers import MetricsObserver
from tfservo.runner.registry import REGISTRY
from tfservo.runner.scenario import Scenario
from tfservo.runner.simulation import Simulation


class BuildError(ValueError):
    """A scenario's parts could not be built (a value the schema cannot check alone, a failed calibration); the
    message's control characters escaped (:func:`tfservo.core.text.one_line`)."""

    def __init__(self, *args: object) -> None:
        super().__init__(*(one_line(a) if isinstance(a, str) else a for a in args))


@dataclass
class BuildContext:
    """What a component factory gets: the scenario, the run's RNG, the world's geometry and image, a log, and
    the parts built so far (``motion``, ``world``, ``camera``, ``calibration``)."""

    scenario: Scenario  #: the validated scenario
    rng: np.random.Generator  #: the run's random generator (camera noise, then calibration)
    geometry: sensor.Geometry  #: the world's geometry: target triangle, g_tr, camera mount [m, rad]
    intrinsics: Intrinsics  #: the world's camera image [px, deg]
    log: Callable[[str], None] = print  #: where build messages go
    motion: Motion | None = None  #: built first
    world: World | None = None  #: built second
    camera: Camera | None = None  #: built third
    calibration: Calibration | None = None  #: set by an estimator factory that calibrates (model_free)


def geometry(scn: Scenario) -> sensor.Geometry:
    """The world's geometry: target triangle (a, b), g_tr and the camera mount (d, lateral)."""
    t, (d, lateral) = scn.target, scn.camera.mount
    return sensor.Geometry(t.a, t.b, (t.g_tr[0], t.g_tr[1], t.g_tr[2]), d, lateral)


def intrinsics(scn: Scenario) -> Intrinsics:
    """The camera image: width, height [px] and horizontal field of view [deg]."""
    return Intrinsics(scn.camera.width, scn.camera.height, scn.camera.fovx_deg)


def _signal_star(scn: Scenario, geom: sensor.Geometry, intr: Intrinsics) -> np.ndarray:
    """s* = phi_s(0, xi*) in scenario units (the signal at the reference), from the world's geometry."""
    s = sensor.phi_s(np.zeros(3), scn.camera.pan.xi_star, geom)
    return intr.to_pixels(s) if scn.camera.units == "pixels" else s


def _check_bounds(scn: Scenario, th: dict[str, Any]) -> None:
    """BuildError naming the ``expect:`` bound whose expression cannot be computed with the theory's values known
    before the run (``k/(k - k)``: a division by zero, an overflow); a bound that needs a quantity measured on the
    run is computed after it (:func:`tfservo.runner.metrics.run_checks`: the check fails, with the reason)."""
    for name in type(scn.expect).model_fields:
        text = getattr(getattr(scn.expect, name), "le", None)
        if not isinstance(text, str):
            continue
        e = bounds.parse(text)
        used = sorted(e.used)
        env = {n: th.get(n) for n in used}
        if any(not isinstance(v, int | float) for v in env.values()):
            continue  # measured on the run, or unknown for this scenario (the check reports it)
        try:
            e(env)
        except expr.ExpressionError as err:
            values = ", ".join(f"{n} = {env[n]:.6g}" for n in used)
            src = scn.origin.get("source")
            raise BuildError(f"{src + ': ' if src else ''}expect.{name}.le: {err} (with {values})") from None


def build(
    scenario: Scenario,
    *,
    world: World | None = None,
    camera: Camera | None = None,
    estimator: Estimator | OracleEstimator | None = None,
    controller: Controller | None = None,
    pan: PanControl | None = None,
    motion: Motion | None = None,
    rng: np.random.Generator | None = None,
    log: Callable[[str], None] = print,
) -> Simulation:
    """A :class:`Simulation` of ``scenario``; any part given replaces the one the scenario names.

    ``rng`` defaults to ``np.random.default_rng(scenario.seed)`` (shared by the camera noise and the calibration,
    in that order of use). A given ``world`` is reset to the scenario's initial state. Raises :class:`BuildError`
    when a part cannot be built.
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"build() takes a tfservo.Scenario, got {_a(scenario)}: make one with tfservo.load_scenario(path) "
            "(a YAML file) or tfservo.runner.scenario.from_dict(mapping)"
        )
    _check_given(world=world, camera=camera, estimator=estimator, controller=controller, pan=pan, motion=motion)
    t0 = time.perf_counter()
    scn = scenario
    ctx = BuildContext(scn, rng if rng is not None else np.random.default_rng(scn.seed), geometry(scn), intrinsics(scn))
    ctx.log = log
    try:
        return _build(ctx, t0, world, camera, estimator, controller, pan, motion)
    except BuildError:
        raise
    except (ValueError, RuntimeError) as e:  # e.g. not transverse, calibration failed, no GL
        raise BuildError(str(e).splitlines()[0] if str(e) else type(e).__name__) from e


#: The methods each part must have (any one of a tuple's names: its ordinary method or its lane method), checked
#: when it is built or given: a part without them is refused before the run, naming what it lacks.
REQUIRED: dict[str, tuple[str | tuple[str, ...], ...]] = {
    "motion": ("c_r", "integrate", "cr_max", "segments"),
    "world": ("reset", ("apply", "lane_advance"), ("advance", "lane_advance"), "xi", "g_om", "g_or", "g_ts"),
    "camera": (("measure", "lane_frame"),),
    "estimator": (("estimate", "lane_estimate", "estimate_true"),),
    "controller": (("step", "lane_step"), "theory"),
    "pan": (("step", "lane_step"),),
}


def _missing(role: str, part: object) -> str:
    """The first required method ``part`` lacks, as ``"estimate()"`` (or ``"a or b()"``); empty when none."""
    for names in REQUIRED[role]:
        names = (names,) if isinstance(names, str) else names
        if not any(callable(getattr(part, n, None)) for n in names):
            return " or ".join(f"{n}()" for n in names)
    return ""


def _check_given(**parts: object) -> None:
    """TypeError for a part given to :func:`build` without the methods its role needs."""
    for role, part in parts.items():
        if part is not None and (lacks := _missing(role, part)):
            raise TypeError(f"build(): the {role} given ({_a(part)}) has no {lacks}")


def _made(role: str, key: str, part: Any) -> Any:
    """``part`` as the registry made it for ``key`` (``estimator.kind: lagged``), or a BuildError saying what it
    lacks (exit 2: the scenario named it)."""
    if lacks := _missing(role, part):
        raise BuildError(f"{key}: the factory returned {_a(part)}, which has no {lacks}")
    return part


def _a(value: object) -> str:
    """What was given, for a TypeError: ``a str ('x.yaml')``, ``None``, ``a dict``."""
    if value is None:
        return "None"
    shown = f" ({value!r})" if isinstance(value, (str, bytes)) and len(value) <= 80 else ""
    name = type(value).__name__
    return f"{'an' if name[:1].lower() in 'aeiou' else 'a'} {name}{shown}"


def _build(
    ctx: BuildContext,
    t0: float,
    world: World | None,
    camera: Camera | None,
    estimator: Estimator | OracleEstimator | None,
    controller: Controller | None,
    pan: PanControl | None,
    motion: Motion | None,
) -> Simulation:
    scn = ctx.scenario
    spec = scn.target.motion
    params = getattr(spec, "params", {})
    sensor_kind = scn.camera.sensor or ("rendered" if scn.backend == "mujoco" else "projection")
    given = "given to build()"
    origins = {  # where each part came from: named when its first output is refused (parts.lanes.PartOutputError)
        "world": given if world is not None else f"backend: {scn.backend}",
        "camera": given if camera is not None else f"camera.sensor: {sensor_kind}",
        "estimator": given if estimator is not None else f"estimator.kind: {scn.estimator.kind}",
        "controller": given if controller is not None else f"controller.kind: {scn.controller.kind}",
        "pan": given if pan is not None else "camera.pan",
        "motion": given if motion is not None else f"target.motion.kind: {spec.kind}",
    }
    if motion is None:
        motion = _made("motion", origins["motion"], REGISTRY.create("motion", spec.kind, ctx, **params))
    ctx.motion = motion
    if world is None:
        world = _made("world", origins["world"], REGISTRY.create("world", scn.backend, ctx))
    ctx.world = world
    ctx.world.motion = ctx.motion
    if camera is None:
        camera = _made("camera", origins["camera"], REGISTRY.create("camera", sensor_kind, ctx))
    ctx.camera = camera
    xi_star = scn.camera.pan.xi_star
    ctx.world.reset(np.zeros(3), np.zeros(3), xi_star)  # at the reference, for a calibration
    if estimator is None:
        t_est = time.perf_counter()
        e = scn.estimator
        estimator = _made("estimator", origins["estimator"], REGISTRY.create("estimator", e.kind, ctx, **e.params))
        cal = ctx.calibration
        if cal is not None:
            ctx.log(
                f"calibration ({cal.source}, {cal.samples} samples): cond(J_s_g) = {np.linalg.cond(cal.J_s_g):.3g}, "
                f"residual rms {cal.residual_rms:.3g} in {time.perf_counter() - t_est:.1f} s"
            )
    cal = ctx.calibration if ctx.calibration is not None else getattr(estimator, "calibration", None)
    if controller is None:
        c = scn.controller
        controller = _made("controller", origins["controller"], REGISTRY.create("controller", c.kind, ctx, **c.params))
    th = dict(controller.theory())
    k_s = 0.0
    if pan is None:
        pan, k_s = _pan(ctx, cal)
    elif isinstance(pan, PanTracker):
        k_s = pan.k_s
    cr_max = ctx.motion.cr_max(scn.duration)
    th |= {"k_s": k_s, "cr_max": cr_max, "eps_bar": th["eps_f"] + cr_max / th["k"]}
    prior = _prior(ctx, controller, estimator, pan)
    th |= theory.theory_numbers(prior)
    _check_bounds(scn, th)
    g_om0 = se2.compose(np.zeros(3), np.asarray(scn.robot.initial_error, dtype=float))
    ctx.world.reset(np.zeros(3), g_om0, scn.robot.initial_xi)
    lowpass = LowPass(scn.camera.lowpass_hz) if scn.camera.lowpass_hz else None
    f, cam = scn.faults, scn.camera
    run_world, run_camera = faults.wrap(  # after the calibration
        f, ctx.world, ctx.camera, ctx.intrinsics, seed=scn.seed, camera_rate_hz=cam.rate_hz, units=cam.units
    )
    return Simulation(
        run_world,
        run_camera,
        estimator,
        controller,
        pan,
        ctx.motion,
        ctx.geometry,
        dt=1.0 / scn.controller.rate_hz,
        duration=scn.duration,
        camera_period_s=1.0 / cam.rate_hz,
        max_lost_s=cam.max_lost_s,
        feedforward=scn.controller.feedforward,
        calibration=cal,
        lowpass=lowpass,
        theory=th,
        prior=prior,
        build_s=time.perf_counter() - t0,
        log=ctx.log,
        on_lost=faults.lost_policy(f, ctx.intrinsics, pan_tracks=cam.pan.mode == "track"),
        metrics_observer=MetricsObserver(scn),
        scenario=scn,
        part_origins=origins,
    )


def _prior(ctx: BuildContext, controller: Controller, estimator: object, pan: PanControl) -> dict[str, Any]:
    """The a-priori theory (:func:`tfservo.runner.theory.prior`, before the loop). Its discretisation warnings also go
    to
    the log: a run past those limits misses its bound, and would otherwise do so silently."""
    assert ctx.motion is not None
    p = theory.prior(
        ctx.scenario,
        controller=controller,
        estimator=estimator,
        pan=pan,
        motion=ctx.motion,
        geometry=ctx.geometry,
        intrinsics=ctx.intrinsics,
    )
    for w in p["warnings"]:
        if w.startswith("discretisation") or w.startswith("no ideal-case bound"):
            ctx.log(f"warning: {w}")
    return p


def _pan(ctx: BuildContext, cal: Calibration | None) -> tuple[PanTracker, float]:
    """Eq. (23)'s pan control with k_s from the scenario; ``auto``: 1/k_s = -d phi_hat_s,2 / d xi (section VI)."""
    scn = ctx.scenario
    p = scn.camera.pan
    if p.ks == "auto":
        if cal is None:
            raise BuildError("camera.pan.ks: 'auto' needs a calibrated estimator (its d phi_s / d xi)")
        k_s = -1.0 / float(cal.J_s_xi[1])
    else:
        k_s = float(p.ks)
        if scn.camera.units == "pixels" and p.mode == "track" and k_s > 0:
            ctx.log(
                "warning: camera.pan.ks > 0 with pixel units destabilises eq. (23) (u = c_x - f_x m flips the "
                "sign); use a negative gain or 'auto'"
            )
    s_star_m = float(cal.s_star[1]) if cal is not None else float(_signal_star(scn, ctx.geometry, ctx.intrinsics)[1])
    return PanTracker(p.mode, k_s, s_m_star=s_star_m, xi_star=p.xi_star), k_s
