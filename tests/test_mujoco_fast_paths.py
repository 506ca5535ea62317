"""The MuJoCo backend's fast paths give what the plain ones give: the physics step's Python (target motion, mocap,
odometry) against the per-step reference loop, bit for bit; the robot camera's minimal scene (no floor, the same
detections); the ROI detector against the whole-image one (and its fallback); the sphere-centroid correction; the
320x240 run; the refusal of markers too small to see."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import SCENARIOS

import tfservo
from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts.motion import STILL, FunctionMotion, SegmentsMotion
from tfservo.parts.vision import DetectorParams, MarkerTracker, detect_markers
from tfservo.parts.worlds import gl
from tfservo.parts.worlds.mujoco_world import (
    CAMERA,
    MIN_MARKER_RADIUS_PX,
    SCENES,
    WHEEL_JOINTS,
    MujocoWorld,
    load_mujoco,
    marker_pixel_radius,
)
from tfservo.runner import scenario
from tfservo.runner.build import BuildError

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)
DT = 1.0 / 30.0
# Fig. 5's script in short: still, each kind of motion, a breakpoint inside a physics step (0.4101 s), then still.
SCRIPT = [(0.3, (0, 0, 0)), (0.4101, (0.2, 0, 0)), (0.8, (0, 0.2, 0.3)), (1.1, (-0.2, 0, 0)), (1.4, (0, 0, 0.2))]


# ------------------------------------------------------------------------------------------------- physics
def _reference_advance(w: MujocoWorld, dt: float, state: dict) -> None:
    """``MujocoWorld.advance`` as it was: at every physics step motion.integrate, the mocap written, mj_step and
    the odometry in numpy, the wheel angles read by joint name."""
    mj, m, d = load_mujoco(), w.model, w.data
    h = m.opt.timestep
    goal = state["t"] + dt
    r, track = w.params.wheel_radius, w.params.track_width
    for _ in range(max(0, round((goal - d.time) / h))):
        state["g_or"] = w.motion.integrate(state["g_or"], d.time, h)
        x, y, th = (float(c) for c in state["g_or"])
        c, s = math.cos(th), math.sin(th)
        x_rt, y_rt, th_rt = w._g_rt
        d.mocap_pos[0] = [x + c * x_rt - s * y_rt, y + s * x_rt + c * y_rt, 0.0]
        d.mocap_quat[0] = [math.cos(0.5 * (th + th_rt)), 0.0, 0.0, math.sin(0.5 * (th + th_rt))]
        mj.mj_step(m, d)
        angles = np.array([d.joint(n).qpos[0] for n in WHEEL_JOINTS])
        d_left, d_right = angles - state["prev"]
        state["prev"] = angles
        ds = 0.5 * r * (d_left + d_right)
        dth = r * (d_right - d_left) / track
        ox, oy, oth = state["odom"]
        half = 0.5 * dth
        chord = ds * (1.0 - half * half / 6.0 if abs(half) < 1e-6 else math.sin(half) / half)
        state["odom"] = np.array([ox + chord * math.cos(oth + half), oy + chord * math.sin(oth + half), oth + dth])
    mj.mj_forward(m, d)
    state["t"] = goal


def _pair(motion):
    """Two identical worlds at the same start, the second one's state for the reference loop."""
    worlds = [MujocoWorld(GEOM, INTR, motion, {"settle_s": 0.1}, render=False) for _ in range(2)]
    g_or0, g_om0 = np.array([0.2, -0.1, 0.3]), np.array([-0.8, 0.5, 0.2])
    for w in worlds:
        w.reset(g_or0, g_om0, 0.1)
    ref = worlds[1]
    state = {"t": 0.0, "g_or": g_or0.copy(), "odom": g_om0.copy(), "prev": np.array(ref._wheel_angles())}
    return worlds[0], ref, state


@pytest.mark.parametrize(
    "motion",
    [
        SegmentsMotion.from_untils(SCRIPT),
        STILL,
        FunctionMotion(lambda t: (0.1 * math.cos(t), 0.05, 0.2 * math.sin(3 * t)), t_end=0.9),
    ],
    ids=["segments", "still", "function"],
)
@pytest.mark.parametrize("collides", [False, True], ids=["mocap-once", "mocap-every-step"])
def test_advance_is_the_per_step_loop_bit_for_bit(motion, collides):
    """Reference pose, target mocap, sensors (camprojection) and odometry after every advance are the reference
    loop's, bit for bit (the scalar code repeats the numpy operations; numpy's and math's sin/cos are the C
    library's), whether the target is moved once per advance or at every physics step."""
    fast, ref, state = _pair(motion)
    fast._target_collides = collides
    commands = [(0.4, 0.0, 0.2), (0.3, 0.8, -0.5), (-0.2, -1.0, 0.0), (0.0, 0.0, 0.0)]
    for i in range(48):  # 1.6 s: every segment, breakpoints inside steps, then still
        cmd = commands[(i // 12) % len(commands)]
        fast.apply(*cmd)
        ref.apply(*cmd)
        fast.advance(DT)
        _reference_advance(ref, DT, state)
        assert fast.data.time == ref.data.time
        assert np.array_equal(fast.g_or(), state["g_or"]), i
        assert np.array_equal(fast.odometry(), state["odom"]), i
        assert np.array_equal(fast.data.mocap_pos, ref.data.mocap_pos), i
        assert np.array_equal(fast.data.mocap_quat, ref.data.mocap_quat), i
        assert np.array_equal(fast.data.sensordata, ref.data.sensordata), i
        assert np.array_equal(fast.data.qpos, ref.data.qpos), i


def test_world_queries_are_the_numpy_ones():
    """g_ts and true_visible, written out in scalars, against se2.between and sensor.visible."""
    w = MujocoWorld(GEOM, INTR, STILL, {"settle_s": 0.1}, render=False)
    rng = np.random.default_rng(3)
    for _ in range(100):
        w.reset(rng.normal(size=3), rng.normal(size=3) * 2.0, rng.uniform(-2.5, 2.5))
        assert np.array_equal(w.g_ts(), se2.between(w.g_ot(), w.g_os()))
        assert np.array_equal(w.true_visible(), sensor.visible(w.g_ts(), GEOM.points_t, INTR))


# ------------------------------------------------------------------------------------------- camera scene
@pytest.fixture(scope="module")
def rendering():
    try:
        gl.configure(strict=True)
    except gl.GLBackendError as err:
        pytest.skip(str(err))


def _pan_towards_m(g: np.ndarray, offset: float = 0.0) -> float:
    """Pan angle putting M ``offset`` rad left of the optical axis for the tracking error g."""
    mount = se2.compose(se2.compose(np.asarray(GEOM.g_tr), g), np.array([GEOM.d, GEOM.lateral, 0.0]))
    return float(np.arctan2(-mount[1], GEOM.b - mount[0]) - mount[2] + offset)


def _poses(n=12, seed=11):
    """Tracking errors g and pan angles with the markers in view, near and away from the reference."""
    rng = np.random.default_rng(seed)
    gs = np.r_[rng.normal(0.0, 0.05, (n // 3, 3)), rng.uniform([-1.2, -0.8, -0.6], [0.8, 0.8, 0.6], (n, 3))]
    return [(g, _pan_towards_m(g, rng.uniform(-0.5, 0.5))) for g in gs]


def _g_seen_from(cam_t: np.ndarray, th: float) -> np.ndarray:
    """The tracking error g that puts the camera at ``cam_t`` (x, y) [m] in F_t with the robot heading th."""
    p_m = cam_t - GEOM.d * np.array([np.cos(th), np.sin(th)])
    return se2.compose(se2.inverse(np.asarray(GEOM.g_tr)), np.array([p_m[0], p_m[1], th]))


def _segmentation(world: MujocoWorld, groups) -> np.ndarray:
    """Geom id per pixel (-1: background) of the camera image drawing ``groups``."""
    mj = load_mujoco()
    r = mj.Renderer(world.model, height=INTR.height, width=INTR.width)
    try:
        r.enable_segmentation_rendering()
        opt = mj.MjvOption()
        opt.geomgroup[:] = [int(g in groups) for g in range(len(opt.geomgroup))]
        r.update_scene(world.data, camera=CAMERA, scene_option=opt)
        seg = r.render()
    finally:
        r.close()
    ids = seg[..., 0].copy()
    ids[seg[..., 1] != int(mj.mjtObj.mjOBJ_GEOM)] = -1
    return ids


def test_the_minimal_scene_draws_no_floor_and_detects_the_same(rendering):
    """camera.scene: minimal draws the target and the robot on black: every pixel outside the geoms of groups 1
    and 2 is the background, where the full scene shows the floor; and the detections are the same."""
    worlds = {s: MujocoWorld(GEOM, INTR, STILL, {"settle_s": 0.1}, scene=s, marker_radius=0.025) for s in SCENES}
    floor = worlds["full"].model.geom("floor").id
    for g, xi in _poses(6):
        images = {}
        for s, w in worlds.items():
            w.reset(np.zeros(3), g, xi)
            images[s] = w.render()
        w = worlds["minimal"]
        seg = _segmentation(w, SCENES["minimal"])
        drawn = seg >= 0
        assert set(np.unique(w.model.geom_group[seg[drawn]])) <= set(SCENES["minimal"])
        assert (images["minimal"][~drawn] == 0).all(), "background pixels are not the plain background"
        floor_px = _segmentation(worlds["full"], SCENES["full"]) == floor
        assert floor_px.sum() > 0.2 * floor_px.size, "the floor fills the lower image in the full scene"
        assert (images["full"][floor_px] > 0).all() and (images["minimal"][floor_px] == 0).all()
        dets = [detect_markers(images[s], fx=INTR.fx) for s in ("minimal", "full")]
        assert np.array_equal(dets[0].valid, dets[1].valid)
        assert np.array_equal(dets[0].uv, dets[1].uv, equal_nan=True)
    for w in worlds.values():
        w.close()


# ------------------------------------------------------------------------------------------- ROI detection
def _same(a, b) -> None:
    assert np.array_equal(a.valid, b.valid)
    assert np.array_equal(a.uv, b.uv, equal_nan=True)
    assert np.array_equal(a.area_px, b.area_px)


def test_roi_detection_is_the_whole_image_detection(rendering):
    """Over a drive with pan motion, pan jumps and markers leaving the image, the tracker's detections (from its
    ROIs, or the whole image where they miss) equal detect_markers' on every frame; both paths are taken. The
    renderer's read-back of the ROIs only (render_frame) gives the same as the whole image."""
    w = MujocoWorld(GEOM, INTR, STILL, {"settle_s": 0.1}, marker_radius=0.025)
    g0 = np.array([-0.8, 0.5, 0.3])
    w.reset(np.zeros(3), g0, _pan_towards_m(g0))
    on_image, on_frames = MarkerTracker(), MarkerTracker()
    roi_hits = 0
    for i in range(60):
        if i in (20, 40):  # jumps: every ROI misses, the markers are found in the whole image
            w.teleport(w.g_om(), w.xi() + (0.35 if i == 20 else -0.9))
        w.apply(0.3, 0.4 * math.sin(0.2 * i), 0.6 * math.cos(0.15 * i))
        w.advance(DT)
        image = w.render()
        before = on_image.roi_detections
        got = on_image.detect(image, fx=INTR.fx)
        roi_hits += on_image.roi_detections > before
        _same(got, detect_markers(image, fx=INTR.fx))
        _same(on_frames.detect(w.render_frame(), fx=INTR.fx), got)
    assert on_image.roi_detections > 100 and on_image.full_detections >= 6
    assert roi_hits > 40
    w.close()


def test_roi_misses_fall_back_to_the_whole_image():
    """A marker that left its ROI, one whose blob reaches the ROI's edge, and one that vanished: the tracker
    searches the whole image for each, and its answer is detect_markers'."""

    def frame(centres):
        img = np.zeros((120, 160, 3), np.uint8)
        ys, xs = np.mgrid[0:120, 0:160]
        for channel, (u, v) in enumerate(centres):
            if u is not None:
                img[(xs + 0.5 - u) ** 2 + (ys + 0.5 - v) ** 2 <= 9.0, channel] = 255
        return img

    tracker = MarkerTracker()
    first = frame([(40.0, 60.0), (80.0, 60.0), (120.0, 60.0)])
    _same(tracker.detect(first), detect_markers(first))
    assert tracker.full_detections == 3 and tracker.roi_detections == 0  # nothing to predict from yet
    x1 = tracker._roi(1, 160, 120)[2]  # M's ROI ends before column x1
    # L near where it was; M across its ROI's edge (the ROI sees a valid-looking blob one column short); R gone
    moved = frame([(41.0, 60.3), (x1 - 2.2, 60.0), (None, None)])
    got = tracker.detect(moved)
    _same(got, detect_markers(moved))
    assert got.valid.tolist() == [True, True, False]
    assert tracker.roi_detections == 1 and tracker.full_detections == 5


# ------------------------------------------------------------------------------------------ marker size
def test_sphere_centroid_correction(rendering):
    """Large markers seen off-axis: the raw centroid of a sphere's image is biased outwards (x b^2); the
    correction removes the bias to below 0.05 px, measured against MuJoCo's camprojection."""
    w = MujocoWorld(GEOM, INTR, STILL, {"settle_s": 0.1}, marker_radius=0.08)
    rng = np.random.default_rng(5)
    raw, corrected = [], []
    for _ in range(40):
        g = _g_seen_from(np.array([-2.0, rng.uniform(-0.3, 0.3)]), rng.uniform(-0.4, 0.4))
        w.reset(np.zeros(3), g, _pan_towards_m(g, rng.choice([-0.55, 0.55])))
        truth, image = w.true_pixels(), w.render()
        dets = [detect_markers(image, fx=INTR.fx, params=DetectorParams(sphere_centroid=c)) for c in (False, True)]
        for k in range(3):
            x = (truth[k, 0] - INTR.cx) / INTR.fx
            if abs(x) > 0.5 and dets[0].valid[k]:  # far off-axis, where the bias is largest
                raw.append((dets[0].u[k] - truth[k, 0]) * np.sign(x))
                corrected.append((dets[1].u[k] - truth[k, 0]) * np.sign(x))
    w.close()
    assert len(raw) >= 30
    assert np.mean(raw) > 0.25, np.mean(raw)  # outwards, ~0.3-0.6 px for 8 cm at 2 m
    assert abs(np.mean(corrected)) < 0.05, np.mean(corrected)


def _fig4_ci(*sets: str) -> scenario.Scenario:
    return scenario.load(
        SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml", overrides=["recording.figure=false", *sets], ci=True
    )


def test_fig4_ci_at_320x240_runs_and_passes():
    scn = _fig4_ci("camera.width=320", "camera.height=240")
    res = tfservo.build(scn, log=lambda s: None).run()
    assert res.error is None and res.passed, [c for c in res.checks if not c["passed"]]
    assert res.metrics["detection_error_px"]["samples"] > 2000


def test_the_default_markers_are_seen_at_320x240_and_4m(rendering):
    """The model's markers (0.03 m, 1.2 px in radius at 4 m in a 320x240 image) are found from 2.5 to 4 m."""
    intr = Intrinsics(320, 240, 90.0)
    w = MujocoWorld(GEOM, intr, STILL, {"settle_s": 0.1})
    assert marker_pixel_radius(intr, w.params.marker_radius, 4.0) == pytest.approx(1.2, abs=0.01)
    rng = np.random.default_rng(2)
    found = seen = 0
    for distance in (2.5, 3.25, 4.0):
        for _ in range(8):
            g = _g_seen_from(np.array([-distance, rng.uniform(-0.5, 0.5)]), rng.uniform(-0.6, 0.6))
            w.reset(np.zeros(3), g, _pan_towards_m(g, rng.uniform(-0.5, 0.5)))
            truth = w.true_pixels()
            inside = w.true_visible() & (truth[:, 0] > 4) & (truth[:, 0] < intr.width - 4)
            det = detect_markers(w.render(), fx=intr.fx)
            seen += int(inside.sum())
            found += int((det.valid & inside).sum())
            err = np.hypot(*(det.uv[det.valid & inside] - truth[det.valid & inside]).T)
            assert (err < 1.0).all(), err
    w.close()
    assert seen >= 60 and found == seen, (found, seen)


def test_a_marker_too_small_is_refused_before_the_run(tmp_path):
    """0.002 m at 320x240: a ValueError while the world is built (BuildError; the CLI's exit 2) naming the image
    size, the distance and the marker size."""
    scn = _fig4_ci("camera.width=320", "camera.height=240", "target.marker_radius=0.002")
    with pytest.raises(BuildError) as err:
        tfservo.build(scn, log=lambda s: None)
    msg = str(err.value)
    for part in (
        "target.marker_radius",
        "0.002 m",
        "320x240",
        "the farthest marker",
        " m (",
        str(MIN_MARKER_RADIUS_PX),
    ):
        assert part in msg, msg
    distance = float(msg.split(" px in radius at ")[1].split(" m")[0])
    assert 3.0 < distance < 3.6  # the initial pose (-1, 0.6, 0.3): M is 3.3 m away
    p = subprocess.run(
        [sys.executable, "-m", "tfservo", "run", SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml", "--ci", "--out",
         tmp_path, "--no-record", "--set", "camera.width=320", "--set", "camera.height=240", "--set",
         "target.marker_radius=0.002"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 2 and "320x240" in p.stderr and "Traceback" not in p.stderr, p.stderr
    # the projection sensor renders nothing, so no refusal; but it sees what the detector would (the smallest
    # marker image, tfservo.laws.kernels.marker_detected): 2 mm markers are lost, and its calibration finds no target
    with pytest.raises(BuildError, match="not fully visible"):
        tfservo.build(_fig4_ci("camera.sensor=projection", "target.marker_radius=0.002"), log=lambda s: None)


def test_marker_radius_fields():
    """target.marker_radius sets the spheres; physics.marker_radius, its old name, still does; both, differing,
    are an error."""
    base = {"name": "t", "backend": "mujoco"}
    assert scenario.from_dict(base | {"target": {"marker_radius": 0.04}}).target.marker_radius == 0.04
    with pytest.raises(scenario.ScenarioError, match="target.marker_radius"):
        scenario.from_dict(base | {"target": {"marker_radius": 0.04}, "physics": {"marker_radius": 0.05}})
    for kw in ({"marker_radius": 0.04}, {"physics": {"marker_radius": 0.04}}):
        phys = kw.get("physics", {"settle_s": 0.05})
        w = MujocoWorld(GEOM, INTR, STILL, phys, render=False, marker_radius=kw.get("marker_radius"))
        assert w.params.marker_radius == 0.04
        assert w.model.geom("marker_L").size[0] == 0.04
    with pytest.raises(scenario.ScenarioError, match="camera.scene: only the mujoco backend"):
        scenario.from_dict({"name": "t", "camera": {"scene": "full"}})


def test_images_or_regions_the_run_is_the_same():
    """A run reading back the whole images (a recording) and one reading back only the ROIs are the same run."""
    trajectories = []
    for keep in (True, False):
        sim = tfservo.build(_fig4_ci("duration=3"), log=lambda s: None)
        sim.camera.keep_images = keep
        res = sim.run()
        assert res.error is None
        trajectories.append(res.trajectory.array())
    assert np.array_equal(trajectories[0], trajectories[1])
