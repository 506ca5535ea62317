"""The MuJoCo model and world: every model steps cleanly, names, geometry edits, the MJCF as the source of the
robot's parameters and the scenario's physics overrides, wheel kinematics, command limits, odometry, target
motion, pan servo, import without side effects, GL backend selection."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from dataclasses import asdict, fields

import numpy as np
import pytest
import yaml
from conftest import ROOT, assert_close

from tfservo.core.types import CommandLimits, Intrinsics
from tfservo.laws import se2
from tfservo.laws.sensor import Geometry
from tfservo.parts.motion import STILL, SegmentsMotion
from tfservo.parts.worlds import gl
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.parts.worlds.mujoco_world import (
    CAMERA,
    PAN_BODY,
    MujocoWorld,
    PhysicsParams,
    build_spec,
    fovy_deg,
    load_mujoco,
    model_dir,
    robot_params,
    warnings_of,
)
from tfservo.parts.worlds.physics import MJCF_TIMESTEP_S
from tfservo.runner import scenario

GEOM = Geometry()
INTR = Intrinsics(640, 480, 90.0)
# Tolerances, defined once: achieved vs commanded body velocity (relative + absolute floor), rest drift,
# odometry drift over a 3 s drive, pan servo lag (kv / kp x rate).
VEL_RTOL, VEL_ATOL = 0.02, 0.005
REST_TOL = 1e-5
TILT_TOL = 1e-3  # m: the resting robot pitches ~2e-4 rad on its soft contacts, moving the camera sub-mm
ODOM_POS_TOL, ODOM_YAW_TOL = 0.02, 0.01
PAN_LAG_TOL = 0.03


# The values the shipped scenarios were tuned and their metrics recorded with (before the MJCF became the source
# of truth, build_spec overwrote the model with these Python defaults; robot.xml then said 4 N m of wheel torque).
TUNED = {
    "timestep": 0.002,
    "wheel_radius": 0.10,
    "track_width": 0.40,
    "wheel_kv": 40.0,
    "wheel_max_speed": 20.0,
    "wheel_max_torque": 5.0,
    "wheel_friction": 1.0,
    "pan_kp": 10.0,
    "pan_kv": 0.25,
    "pan_max_speed": 3.0,
    "pan_range": 2.8,
    "pan_max_torque": 2.0,
    "camera_height": 0.45,
}
# The markers are the target's, not the robot's: the model's default is sized for 320x240 images at 4 m; the shipped
# scenarios keep the 0.025 m they were tuned with (target.marker_radius).
MODEL_MARKER_RADIUS = 0.03
# One override per physics field, each different from the model's value.
OVERRIDES = {
    "timestep": 0.001,
    "wheel_radius": 0.08,
    "track_width": 0.5,
    "wheel_kv": 30.0,
    "wheel_max_speed": 15.0,
    "wheel_max_torque": 3.5,
    "wheel_friction": 0.8,
    "pan_kp": 12.0,
    "pan_kv": 0.3,
    "pan_max_speed": 2.0,
    "pan_range": 2.0,
    "pan_max_torque": 1.5,
    "camera_height": 0.5,
    "marker_radius": 0.04,
}
WHEEL_MOTORS = ("wheel_left_motor", "wheel_right_motor")


@pytest.fixture(scope="module")
def mj():
    """The mujoco module, through the world's lazy accessor (which chooses the GL backend first)."""
    return load_mujoco()


@pytest.fixture(scope="module")
def world() -> MujocoWorld:
    return MujocoWorld(GEOM, INTR, STILL, render=False)


def _all_models():
    return sorted(p.name for p in model_dir().glob("*.xml"))


@pytest.mark.parametrize("name", _all_models())
def test_every_model_steps_one_second_without_warnings(mj, name):
    """Menagerie-style smoke test: compile, step 1 s under varied commands within ctrlrange, no warnings."""
    mujoco = mj
    model = mujoco.MjSpec.from_file(str(model_dir() / name)).compile()
    data = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    for _ in range(10):
        data.ctrl[:] = rng.uniform(lo, hi)
        for _ in range(round(0.1 / model.opt.timestep)):
            mujoco.mj_step(model, data)
    assert warnings_of(data) == {}
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))


def test_every_element_is_named(mj, world):
    mujoco = mj
    m = world.model
    groups = {
        mujoco.mjtObj.mjOBJ_BODY: range(1, m.nbody),  # body 0 is the world
        mujoco.mjtObj.mjOBJ_JOINT: range(m.njnt),
        mujoco.mjtObj.mjOBJ_GEOM: range(m.ngeom),
        mujoco.mjtObj.mjOBJ_SITE: range(m.nsite),
        mujoco.mjtObj.mjOBJ_CAMERA: range(m.ncam),
        mujoco.mjtObj.mjOBJ_LIGHT: range(m.nlight),
        mujoco.mjtObj.mjOBJ_ACTUATOR: range(m.nu),
        mujoco.mjtObj.mjOBJ_SENSOR: range(m.nsensor),
        mujoco.mjtObj.mjOBJ_MATERIAL: range(m.nmat),
        mujoco.mjtObj.mjOBJ_TEXTURE: range(m.ntex),
        mujoco.mjtObj.mjOBJ_KEY: range(m.nkey),
    }
    unnamed = [(t.name, i) for t, ids in groups.items() for i in ids if not mujoco.mj_id2name(m, t, i)]
    assert unnamed == []


def test_geometry_edits_reach_the_compiled_model(mj):
    mujoco = mj
    geom = Geometry(a=0.3, b=0.2, g_tr=(-2.0, 0.3, 0.1), d=0.45, lateral=0.05)
    intr = Intrinsics(320, 240, 70.0)
    phys = PhysicsParams(wheel_radius=0.08, track_width=0.5, camera_height=0.5)
    model = build_spec(geom, intr, phys).compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    assert_close(model.cam(CAMERA).fovy[0], fovy_deg(intr), "tight", "fovy")
    assert_close(model.cam_resolution[model.cam(CAMERA).id], [320, 240], "exact", "resolution")
    # camera on the pan axis at (d, lateral) in F_m, at the camera height above the floor
    base = data.body("base")
    cam_in_m = base.xmat.reshape(3, 3).T @ (data.cam(CAMERA).xpos - base.xpos)
    assert_close(cam_in_m, [0.45, 0.05, 0.5 - 0.08], 1e-9, "camera in F_m")
    assert_close(data.body("wheel_left").xpos[1] - data.body("wheel_right").xpos[1], 0.5, 1e-9, "track")
    assert_close(model.numeric("wheel_radius").data, [0.08], "exact", "numeric field")
    # markers L, M, R in F_t at the camera height; the keyframe target at g_rt = g_tr^-1
    g_rt = se2.inverse(np.array(geom.g_tr))
    for name, p_t in zip(("L", "M", "R"), geom.points_t, strict=True):
        p_o = se2.compose(g_rt, np.r_[p_t, 0.0])
        assert_close(data.site(f"site_{name}").xpos, [p_o[0], p_o[1], 0.5], 1e-9, f"marker {name}")


def test_optical_centre_on_pan_axis_and_axis_along_i_s(world):
    """The optical centre does not move when the camera pans; g_os = g_om g_ms(xi) (docs/design.rst)."""
    g_om = np.array([0.3, -0.2, 0.4])
    for xi in (-1.0, 0.0, 0.7):
        world.teleport(g_om, xi)
        expected = se2.compose(world.g_om(), GEOM.g_ms(world.xi()))
        assert_close(world.g_os(), expected, TILT_TOL, f"g_os at xi={xi}")
        R = world.data.cam(CAMERA).xmat.reshape(3, 3)
        assert abs(R[2, 2]) < 1e-3, "optical axis horizontal"
        assert R[2, 1] > 0.999, "image up is world up"
    pan = world.data.body(PAN_BODY)
    assert_close(world.data.cam(CAMERA).xpos, pan.xpos, 1e-12, "camera at the pan joint")


def test_reset_is_at_rest(world):
    world.reset(np.zeros(3), np.array([-1.0, 0.6, 0.3]), -0.2)
    g0, xi0 = world.g_om(), world.xi()
    world.apply(0.0, 0.0, 0.0)
    world.advance(0.5)
    assert_close(world.g_om(), g0, REST_TOL, "robot at rest after reset")
    assert abs(world.xi() - xi0) < REST_TOL
    assert world.warnings() == {}


def _body_velocity(world: MujocoWorld, dt: float) -> np.ndarray:
    """Mean body velocity (v_x, v_y, omega) of F_m over dt from the true poses: log(g(t)^-1 g(t+dt)) / dt."""
    g0 = world.g_om()
    world.advance(dt)
    return se2.log(se2.between(g0, world.g_om())) / dt


@pytest.mark.parametrize("v1, v2", [(0.5, 0.0), (-0.3, 0.0), (0.0, 1.0), (0.0, -2.0), (0.3, 0.5), (1.0, 1.0)])
def test_wheel_kinematics(world, v1, v2):
    """After the actuators settle (1 s), the achieved (v1, v2) is within 2 % of the command; no side slip."""
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    world.apply(v1, v2, 0.0)
    world.advance(1.0)
    v = _body_velocity(world, 0.5)
    assert abs(v[0] - v1) <= VEL_RTOL * abs(v1) + VEL_ATOL, f"v1 {v[0]:.4f} for {v1}"
    assert abs(v[2] - v2) <= VEL_RTOL * abs(v2) + VEL_ATOL, f"v2 {v[2]:.4f} for {v2}"
    assert abs(v[1]) <= VEL_RTOL * abs(v1) + VEL_ATOL, f"lateral {v[1]:.4f}"
    assert world.warnings() == {}


def test_wheel_speed_saturation_keeps_curvature(world):
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    world.apply(5.0, 2.5, 0.0)  # far beyond 20 rad/s x 0.1 m
    assert world.saturated
    ctrl = [world.data.actuator(n).ctrl[0] for n in ("wheel_left_motor", "wheel_right_motor")]
    assert max(abs(c) for c in ctrl) == pytest.approx(world.params.wheel_max_speed)
    r, T = world.params.wheel_radius, world.params.track_width
    assert (r * (ctrl[1] - ctrl[0]) / T) / (r * (ctrl[0] + ctrl[1]) / 2) == pytest.approx(2.5 / 5.0)


def test_odometry_follows_truth_and_teleport(world):
    world.reset(np.zeros(3), np.array([0.5, -0.5, 0.2]), 0.0)
    assert_close(world.odometry(), world.g_om(), "exact", "odometry starts at the truth")
    for v1, v2 in ((0.4, 0.0), (0.3, 0.8), (0.0, -1.0)):
        world.apply(v1, v2, 0.0)
        for _ in range(30):
            world.advance(1.0 / 30.0)
    drift = se2.between(world.g_om(), world.odometry())
    assert np.hypot(drift[0], drift[1]) < ODOM_POS_TOL and abs(drift[2]) < ODOM_YAW_TOL, drift
    g_before, odom_before = world.g_om(), world.odometry()
    world.teleport(np.array([1.0, 2.0, -0.5]), 0.3)
    assert_close(world.g_om(), [1.0, 2.0, -0.5], 1e-9, "teleported pose")
    # odometry measures the teleport's displacement exactly (calibration uses these displacements)
    assert_close(se2.between(odom_before, world.odometry()), se2.between(g_before, world.g_om()), 1e-9, "displacement")


def test_target_moves_with_reference_and_time_does_not_drift():
    motion = SegmentsMotion.from_untils([(0.5, (0.0, 0.0, 0.0)), (2.0, (0.2, 0.05, 0.3))])
    w = MujocoWorld(GEOM, INTR, motion, PhysicsParams(settle_s=0.1), render=False)
    g_or0 = np.array([0.2, -0.1, 0.3])
    w.reset(g_or0, np.zeros(3), 0.0)
    for _ in range(75):
        w.advance(1.0 / 30.0)  # not a multiple of the 2 ms step
    assert abs(w.data.time - w.t) <= 0.5 * w.model.opt.timestep + 1e-12
    assert_close(w.g_or(), motion.integrate(g_or0, 0.0, w.data.time), 1e-9, "reference")
    g_rt = se2.inverse(np.array(GEOM.g_tr))
    assert_close(w.g_ot(), se2.compose(w.g_or(), g_rt), 1e-9, "g_ot = g_or g_rt")


def test_pan_rate_and_limits(world):
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    world.apply(0.0, 0.0, 0.8)
    world.advance(1.0)
    assert abs(world.xi() - 0.8) < PAN_LAG_TOL
    world.apply(0.0, 0.0, 10.0)  # beyond the rate limit: clipped, and the angle stops at the range
    assert world.saturated
    world.advance(2.0)
    assert world.xi() == pytest.approx(world.params.pan_range, abs=PAN_LAG_TOL)
    assert world.warnings() == {}
    with pytest.raises(ValueError, match="pan_range"):
        world.teleport(np.zeros(3), world.params.pan_range + 0.1)


def test_physics_params_validation():
    assert PhysicsParams.coerce({"timestep": 0.001}).timestep == 0.001
    assert PhysicsParams.coerce(None) == PhysicsParams()
    with pytest.raises(ValueError, match="unknown physics setting"):
        PhysicsParams.coerce({"wheel_radios": 0.1})
    with pytest.raises(ValueError, match="physics.track_width"):
        PhysicsParams(track_width=-0.4)
    assert math.isclose(fovy_deg(Intrinsics(640, 480, 90.0)), math.degrees(2 * math.atan(0.75)))


# ------------------------------------------------------------------------------- the MJCF is the source of truth
def test_the_world_uses_the_compiled_models_values(mj, world):
    """params are read from the compiled model by name; the MJCF as written (no tfservo editing) is the same
    robot; and it is the robot the shipped scenarios were tuned with."""
    m, p = world.model, world.params
    left, right, pan = m.actuator("wheel_left_motor"), m.actuator("wheel_right_motor"), m.actuator("pan_servo")
    assert p.wheel_max_torque == left.forcerange[1] == right.forcerange[1] == -left.forcerange[0]
    assert p.wheel_max_speed == left.ctrlrange[1] == right.ctrlrange[1]
    assert p.wheel_kv == left.gainprm[0] == -left.biasprm[2]
    assert p.wheel_radius == m.geom("wheel_left_collision").size[0] == m.geom("wheel_right_collision").size[0]
    assert p.wheel_radius == m.numeric("wheel_radius").data[0]
    assert p.track_width == m.body("wheel_left").pos[1] - m.body("wheel_right").pos[1]
    assert p.track_width == m.numeric("track_width").data[0]
    assert p.wheel_friction == m.geom("wheel_left_collision").friction[0]
    assert (p.pan_kp, p.pan_kv) == (pan.gainprm[0], -pan.biasprm[2])
    assert (p.pan_max_speed, p.pan_range, p.pan_max_torque) == (pan.ctrlrange[1], pan.actrange[1], pan.forcerange[1])
    assert p.timestep == m.opt.timestep
    assert p.camera_height == m.numeric("camera_height").data[0]
    assert p.marker_radius == m.geom("marker_L").size[0] == m.geom("marker_R").size[0]
    assert p.mass == pytest.approx(20.4)  # chassis 18 kg + wheels 2 x 1 kg + pan unit 0.4 kg
    assert robot_params(mj.MjModel.from_xml_path(str(model_dir() / "scene.xml"))) == p
    assert {k: getattr(p, k) for k in TUNED} == TUNED
    assert p.marker_radius == MODEL_MARKER_RADIUS
    # the wheel commands use them: omega = v1 / r on both wheels
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    world.apply(0.4, 0.0, 0.0)
    assert [world.data.actuator(n).ctrl[0] for n in WHEEL_MOTORS] == pytest.approx([0.4 / p.wheel_radius] * 2)
    world.apply(0.0, 0.0, 0.0)


def test_the_mjcf_as_written_is_the_default_scenario(mj):
    """Loaded directly (a viewer, another tool), the MJCF is the robot tfservo builds for the default geometry:
    its elements agree with its named parameters (wheel radius, track, camera height)."""
    raw = mj.MjModel.from_xml_path(str(model_dir() / "scene.xml"))
    built = build_spec(GEOM, INTR).compile()
    for name in (
        "body_pos",
        "body_quat",
        "body_mass",
        "body_inertia",
        "geom_pos",
        "geom_size",
        "geom_friction",
        "jnt_range",
        "actuator_gainprm",
        "actuator_biasprm",
        "actuator_ctrlrange",
        "actuator_forcerange",
        "actuator_actrange",
        "key_qpos",
        "key_mpos",
        "key_mquat",
        "cam_fovy",
        "numeric_data",
    ):
        assert_close(getattr(built, name), getattr(raw, name), 1e-9, name)
    assert built.opt.timestep == raw.opt.timestep == MJCF_TIMESTEP_S  # the limits' value before loading


def test_an_inconsistent_mjcf_is_an_error(mj, tmp_path, monkeypatch):
    """build_spec derives the wheel geoms from the numeric wheel_radius: an XML whose geoms disagree with it is
    reported, not silently overwritten."""
    for name in ("robot.xml", "scene.xml"):
        text = (model_dir() / name).read_text()
        if name == "robot.xml":
            text = text.replace(
                '<numeric name="wheel_radius" data="0.1"/>', '<numeric name="wheel_radius" data="0.12"/>'
            )
        (tmp_path / name).write_text(text)
    monkeypatch.setattr("tfservo.parts.worlds.mujoco_world.model_dir", lambda: tmp_path)
    with pytest.raises(ValueError, match="wheel_left_collision radius"):
        build_spec(GEOM, INTR)


@pytest.mark.parametrize("field", sorted(OVERRIDES))
def test_a_physics_override_reaches_the_compiled_model(field):
    """The set field, and only it, changes the compiled model's parameters."""
    default = asdict(robot_params(build_spec(GEOM, INTR).compile()))
    assert default[field] != OVERRIDES[field]
    got = asdict(robot_params(build_spec(GEOM, INTR, PhysicsParams(**{field: OVERRIDES[field]})).compile()))
    assert got == default | {field: pytest.approx(OVERRIDES[field], rel=1e-12)}


def test_physics_overrides_edit_the_model_elements(mj):
    phys = PhysicsParams(wheel_radius=0.08, wheel_max_torque=3.5, wheel_kv=30.0, timestep=0.001, pan_range=2.0)
    m = build_spec(GEOM, INTR, phys).compile()
    for name in WHEEL_MOTORS:
        a = m.actuator(name)
        assert_close(a.forcerange, [-3.5, 3.5], "exact", f"{name} forcerange")
        assert_close([a.gainprm[0], a.biasprm[2]], [30.0, -30.0], "exact", f"{name} kv")
        assert_close(a.ctrlrange, [-20.0, 20.0], "exact", f"{name} ctrlrange (not overridden)")
    assert m.opt.timestep == 0.001
    assert_close(m.actuator("pan_servo").actrange, [-2.0, 2.0], "exact", "pan setpoint clamp")
    assert_close(m.joint("pan").range, [-2.05, 2.05], 1e-12, "pan joint stop, 0.05 rad beyond")
    assert_close(m.actuator("pan_servo").forcerange, [-2.0, 2.0], "exact", "pan torque (not overridden)")
    # wheel radius: contact spheres, tyres, base height (body and keyframe), numeric; the camera height is kept
    for name in ("wheel_left_collision", "wheel_right_collision", "wheel_left_visual", "wheel_right_visual"):
        assert m.geom(name).size[0] == 0.08, name
    assert m.body("base").pos[2] == 0.08 and m.key("home").qpos[2] == 0.08
    assert m.numeric("wheel_radius").data[0] == 0.08
    data = mj.MjData(m)
    mj.mj_resetDataKeyframe(m, data, 0)
    mj.mj_forward(m, data)
    assert_close(data.cam(CAMERA).xpos[2], 0.45, 1e-12, "camera height")
    assert_close(data.geom("caster").xpos[2], m.geom("caster").size[0], 1e-12, "caster on the floor")


def test_a_torque_override_limits_the_applied_torque():
    """Through the simulation: a full-speed command from rest saturates the wheel torque at the limit."""
    forces = []
    for phys in (PhysicsParams(settle_s=0.05), PhysicsParams(settle_s=0.05, wheel_max_torque=1.5)):
        w = MujocoWorld(GEOM, INTR, STILL, phys, render=False)
        w.apply(1.0, 0.0, 0.0)
        w.advance(w.params.timestep)
        forces.append([w.data.actuator(n).force[0] for n in WHEEL_MOTORS])
    assert_close(forces, [[5.0, 5.0], [1.5, 1.5]], "exact", "saturated wheel torques [N m]")


@pytest.mark.parametrize("bad", [0, 0.0, -0.4, math.nan, math.inf, True, "0.4"])
def test_non_positive_physics_values_are_errors(bad):
    with pytest.raises(ValueError, match=r"physics\.track_width must be a positive number"):
        PhysicsParams.coerce({"track_width": bad})
    with pytest.raises(ValueError, match=r"physics\.track_width"):
        PhysicsParams(track_width=bad)


def test_physics_errors_in_a_scenario():
    base = {"name": "t", "backend": "mujoco"}
    assert scenario.from_dict(base).physics == PhysicsParams()
    assert scenario.from_dict(base | {"physics": {"wheel_max_torque": 4}}).physics.wheel_max_torque == 4.0
    for physics, message in (
        ({"wheel_radios": 0.1}, "physics.wheel_radios: unknown key"),
        ({"wheel_max_torque": 0}, "physics.wheel_max_torque must be a positive number"),
        ({"pan_kv": -0.25}, "physics.pan_kv must be a positive number"),
        ({"marker_radius": 0.5, "camera_height": 0.45}, "marker_radius must be smaller"),
    ):
        with pytest.raises(scenario.ScenarioError, match=message):
            scenario.from_dict(base | {"physics": physics})
    assert PhysicsParams(settle_s=0).settle_s == 0  # no settling is allowed


def test_the_resolved_scenario_shows_only_the_set_overrides():
    scn = scenario.from_dict({"name": "t", "backend": "mujoco", "physics": {"wheel_max_torque": 4}})
    dumped = yaml.safe_load(scn.to_yaml())
    assert dumped["physics"] == {f.name: None for f in fields(PhysicsParams)} | {"wheel_max_torque": 4.0}
    assert scenario.from_dict(dumped).physics == scn.physics == PhysicsParams(wheel_max_torque=4.0)
    assert scn.physics.overrides() == {"wheel_max_torque": 4.0}


@pytest.mark.parametrize(
    "physics, field",
    [
        ({"camera_height": 0.2}, "camera_height"),  # 0.1 m above the axle: no room for chassis, mast, pan unit
        ({"wheel_radius": 0.35}, "wheel_radius"),  # against the model's camera height 0.45 m
        ({"marker_radius": 0.5}, "marker_radius"),  # against the model's camera height 0.45 m
    ],
)
def test_overrides_that_do_not_fit_the_model_are_errors(physics, field):
    with pytest.raises(ValueError, match=rf"physics\.{field}\b"):
        build_spec(GEOM, INTR, physics)
    with pytest.raises(ValueError, match=rf"physics\.{field}\b"):
        MujocoWorld(GEOM, INTR, STILL, physics, render=False)


# -------------------------------------------------------------------------------------------- command limits
def test_command_limits(world):
    lim = world.command_limits()
    assert lim == CommandLimits(wheel_radius=0.1, track_width=0.4, wheel_max_speed=20.0, pan_max_speed=3.0)
    assert lim.v1_max == pytest.approx(2.0) and lim.v2_max == pytest.approx(10.0)
    # apply() saturates just beyond them (admissible (v1, v2): the diamond |v1| / v1_max + |v2| / v2_max <= 1)
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    for cmd in (
        (lim.v1_max, 0.0, 0.0),
        (0.0, -lim.v2_max, 0.0),
        (0.5 * lim.v1_max, 0.5 * lim.v2_max, 0.0),
        (0.0, 0.0, -lim.pan_max_speed),
    ):
        world.apply(*(0.999 * c for c in cmd))
        assert not world.saturated, cmd
        world.apply(*(1.01 * c for c in cmd))
        assert world.saturated, cmd
    world.apply(0.0, 0.0, 0.0)
    assert KinematicWorld(GEOM, STILL).command_limits() is None


def test_command_limits_follow_the_overrides():
    phys = PhysicsParams(wheel_radius=0.08, track_width=0.5, wheel_max_speed=15.0, pan_max_speed=2.0, settle_s=0.05)
    w = MujocoWorld(GEOM, INTR, STILL, phys, render=False)
    lim = w.command_limits()
    assert lim == CommandLimits(wheel_radius=0.08, track_width=0.5, wheel_max_speed=15.0, pan_max_speed=2.0)
    assert lim.v1_max == pytest.approx(1.2) and lim.v2_max == pytest.approx(4.8)
    w.apply(0.4, 1.0, 0.0)  # omega_L,R = (0.4 -+ 1.0 x 0.25) / 0.08
    ctrl = [w.data.actuator(n).ctrl[0] for n in WHEEL_MOTORS]
    assert ctrl == pytest.approx([0.15 / 0.08, 0.65 / 0.08], rel=1e-12)


# ------------------------------------------------------------------------------------------ import, warnings
def test_importing_the_world_module_has_no_side_effects():
    """No GL probing (subprocesses, os.environ) and no `import mujoco` until a world is built."""
    code = textwrap.dedent(
        """
        import os, subprocess, sys
        import tfservo.parts.worlds.gl as gl

        def refuse(*args, **kwargs):
            raise AssertionError("GL probing at import")

        subprocess.run = gl.select_backend = gl.probe_backend = refuse
        import tfservo.parts.worlds.mujoco_world
        assert "mujoco" not in sys.modules, "mujoco imported"
        assert "MUJOCO_GL" not in os.environ and "PYOPENGL_PLATFORM" not in os.environ, "environment changed"
        print("clean")
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "clean"


def test_warnings_are_reported(mj, tmp_path, monkeypatch):
    """warnings_of names MuJoCo's warnings; a clean model reports none."""
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    model = mj.MjModel.from_xml_path(str(model_dir() / "scene.xml"))
    data = mj.MjData(model)
    assert warnings_of(data) == {}
    data.qpos[0] = math.nan  # a diverged state: MuJoCo resets it and warns mjWARN_BADQPOS
    mj.mj_step(model, data)
    assert warnings_of(data) == {"mjWARN_BADQPOS": 1}


# ---------------------------------------------------------------------------------------------- GL selection
def test_gl_respects_user_choice():
    def probe(_backend):
        raise AssertionError("must not probe when MUJOCO_GL is set")

    assert gl.select_backend(probe=probe, environ={"MUJOCO_GL": "osmesa"}) == "osmesa"


def test_gl_falls_back_in_order_and_exports():
    tried, env = [], {}

    def probe(backend):
        tried.append(backend)
        return None if backend == "osmesa" else "eglInitialize failed"

    assert gl.select_backend(probe=probe, environ=env) == "osmesa"
    assert tried == ["egl", "osmesa"]
    assert env["MUJOCO_GL"] == "osmesa" and env["PYOPENGL_PLATFORM"] == "osmesa"


def test_gl_error_names_missing_libraries():
    env: dict[str, str] = {}
    with pytest.raises(gl.GLBackendError) as err:
        gl.select_backend(probe=lambda b: f"{b} context failed", environ=env)
    msg = str(err.value)
    for needed in ("libegl1", "libgl1-mesa-dri", "libosmesa6", "egl context failed", "MUJOCO_GL"):
        assert needed in msg
    assert "MUJOCO_GL" not in env
