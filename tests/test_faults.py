"""The kinematic camera's field of view and marker size, the ``faults:`` section and the ``on_lost`` policies.

All kinematic (a Fig. 4 run takes ~0.15 s); the ||g|| each moderate fault reaches is stated beside its bound.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS, run

import tfservo
from tfservo.core.types import Measurement
from tfservo.laws import kernels, sensor
from tfservo.parts.camera import ProjectionCamera
from tfservo.parts.faults import Faults, FaultyCamera, FaultyWorld, Occluder, fault_rng
from tfservo.parts.motion import SegmentsMotion
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.runner.scenario import ScenarioError

FIG4 = SCENARIOS / "fig4_pan_fixed_target.yaml"
INTR = sensor.Intrinsics(640, 480, 90.0)  # fx = 320 px
GEOM = sensor.Geometry()
R = sensor.DEFAULT_MARKER_RADIUS_M


def fig4(*overrides: str) -> tfservo.Scenario:
    return tfservo.load_scenario(FIG4, overrides=list(overrides))


def detected(X: float, Y: float, radius: float = R, intr: sensor.Intrinsics = INTR) -> bool:
    lim = (intr.fx, intr.width, intr.height, radius, sensor.MIN_MARKER_AREA_PX, sensor.IMAGE_BORDER_PX)
    return bool(kernels.marker_detected(kernels.SCALAR, X, Y, *lim))


# ------------------------------------------------------------------------ the kinematic camera sees what the
# rendered one does
def test_limits_are_the_detector_and_the_model():
    """One source for the limits: the detector's defaults are sensor's, the default radius is the model's."""
    pytest.importorskip("cv2")
    from tfservo.parts.vision import DetectorParams

    p = DetectorParams()
    assert (p.min_area_px, p.border_px) == (sensor.MIN_MARKER_AREA_PX, sensor.IMAGE_BORDER_PX)
    scene = ET.parse(ROOT / "models" / "scene.xml").getroot()
    marker = scene.find(".//default[@class='marker']/geom")
    assert marker is not None and float(marker.get("size", "nan")) == R


def test_smallest_marker_image():
    """On the axis the image is a disk of radius f_x R / sqrt(X^2 - R^2): detected down to 3 px^2, i.e. out to
    X* = R sqrt(1 + pi f_x^2 / 3) = 9.82 m for 3 cm markers at f_x = 320 px; off the axis the ellipse is longer
    by sqrt(1 + x^2), so it is detected a little farther."""
    x_star = R * math.sqrt(1.0 + math.pi * INTR.fx**2 / 3.0)
    assert x_star == pytest.approx(9.824, abs=1e-3)
    assert detected(0.999 * x_star, 0.0) and not detected(1.001 * x_star, 0.0)
    # at x = Y/X = 0.5 the area is pi b^2 sqrt(1.25): the limit moves out by 1.25^(1/4)
    x_off = R * math.sqrt(1.0 + math.pi * INTR.fx**2 * math.sqrt(1.25) / 3.0)
    assert detected(0.999 * x_off, 0.5 * 0.999 * x_off) and not detected(1.001 * x_off, 0.5 * 1.001 * x_off)
    assert not detected(0.9 * R, 0.0) and not detected(-2.0, 0.0)  # behind / inside the sphere


def test_image_border():
    """The whole ellipse must stay 1 px inside: centre u = c_x - f_x x, half-width b sqrt(1 + x^2) along u."""
    X = 2.0
    b = INTR.fx * R / math.sqrt(X * X - R * R)  # 4.80 px
    for side in (1.0, -1.0):  # right edge (x < 0) and left edge (x > 0)

        def at(u: float) -> bool:
            x = (INTR.cx - u) / INTR.fx
            return detected(X, x * X)

        # the u where u + a = W - 1 (right) or u - a = 1 (left), a = b sqrt(1 + x^2), solved by bisection
        lo, hi = (INTR.cx, INTR.width) if side > 0 else (0.0, INTR.cx)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            x = (INTR.cx - mid) / INTR.fx
            inside = (mid + b * math.hypot(1, x) <= INTR.width - 1) if side > 0 else (mid - b * math.hypot(1, x) >= 1)
            lo, hi = (mid, hi) if inside == (side > 0) else (lo, mid)
        edge = 0.5 * (lo + hi)
        x_edge = (INTR.cx - edge) / INTR.fx
        assert abs(abs(edge - INTR.cx) - (INTR.cx - 1 - b * math.hypot(1, x_edge))) < 1e-6
        assert at(edge - side * 0.01) and not at(edge + side * 0.01)
        # the elongation matters: the centre-only field of view (and the unstretched disk) would accept this point
        assert abs(x_edge) * 1.0 < INTR.half_fov_tan and abs(edge - INTR.cx) + b < INTR.cx - 1
    tiny = sensor.Intrinsics(640, 8, 90.0)  # a 4.8 px disk does not fit 8 rows with a 1 px margin
    assert not detected(X, 0.0, intr=tiny) and detected(X, 0.0)


def test_projection_camera_marks_far_points_invalid():
    """The ProjectionCamera drops a point exactly where the kernel says (M is the farthest point here)."""

    class At:
        def __init__(self, g_ts):
            self._g = np.asarray(g_ts, dtype=float)

        def g_ts(self):
            return self._g

    cam = ProjectionCamera(GEOM, INTR, "metric", 0.0, np.random.default_rng(0))
    # camera on the target's axis at distance D behind the base (facing +x of F_t): L, R at D, M at D + b
    for D, expect in ((9.0, [True, True, True]), (9.7, [True, False, True]), (9.9, [False, False, False])):
        meas = cam.measure(At([-D, 0.0, 0.0]))
        assert meas.valid.tolist() == expect, D
        assert np.isnan(meas.px[~meas.valid]).all() and np.isfinite(meas.px[meas.valid]).all()
    big = ProjectionCamera(GEOM, INTR, "metric", 0.0, np.random.default_rng(0), marker_radius=0.06)
    assert big.measure(At([-15.0, 0.0, 0.0])).all_valid  # twice the radius: twice as far


def test_fast_target_is_lost():
    """Issue 10: a target running away at 3 m/s used to end 133 m ahead at 1.2 px with exit 0; it is lost now,
    for the same reasons the rendered camera would lose it, and the run fails (exit 3)."""
    scn = fig4("target.motion=[{until: 60, c_r: [3.0, 0.0, 0.0]}]")
    res = run(scn)
    assert res.error is not None and "camera.max_lost_s" in res.error
    assert res.trajectory.t[-1] < 10.0
    g_end = res.trajectory.g[-1]
    assert np.linalg.norm(g_end[:2]) < 15.0  # not 133 m


def test_batch_loses_the_target_like_a_single_run():
    """The batched path uses the same detectability kernel: same failure, same time."""
    from tfservo.runner.batch import run_batch

    scn = fig4("target.motion=[{until: 60, c_r: [3.0, 0.0, 0.0]}]", "duration=10")
    single = run(scn)
    batch = run_batch(scn, np.array([scn.robot.initial_error]), log=lambda m: None)
    assert batch.errors[0] == single.error
    assert batch.n_rows[0] == len(single.trajectory)


# ------------------------------------------------------------------------------------------- camera faults
@dataclass
class Counter:
    """A camera whose k-th frame has u = (k, k, k) + c_x offsets, all valid: what the faults do is visible."""

    k: int = 0

    def measure(self, world):
        u = np.array([300.0, 320.0, 340.0]) + self.k
        self.k += 1
        px = np.stack([u, np.full(3, 240.0)], -1)
        return Measurement(INTR.to_metric(u), np.ones(3, bool), px)


def faulty(f: Faults, seed: int = 0, units: str = "pixels") -> FaultyCamera:
    return FaultyCamera(Counter(), f, fault_rng(seed), 30.0, INTR, units)


def test_latency_returns_the_frame_taken_l_frames_earlier():
    cam = faulty(Faults(latency_frames=3))
    got = [cam.measure(None).px[0, 0] - 300.0 for _ in range(8)]
    assert got == [0, 0, 0, 0, 1, 2, 3, 4]  # the first frame until the pipeline is full, then k - 3


def test_noise_and_units():
    cam = faulty(Faults(noise_px=2.0), units="metric")
    du = np.array([cam.measure(None).px[:, 0] - (np.array([300.0, 320.0, 340.0]) + k) for k in range(3000)])
    assert np.std(du) == pytest.approx(2.0, rel=0.03) and abs(np.mean(du)) < 0.1  # 9000 draws: 3 % is 4 sigma
    meas = cam.measure(None)
    np.testing.assert_allclose(meas.s, (INTR.cx - meas.px[:, 0]) / INTR.fx)  # s follows the noisy pixels


def test_dropout_rate():
    """Each point is lost with probability p, independently: 3000 frames x 3 points at p = 0.2."""
    cam = faulty(Faults(dropout=0.9))
    assert cam.measure(None).all_valid  # never the first frame: a run needs it whole
    cam = faulty(Faults(dropout=0.2))
    cam.measure(None)
    valid = np.array([cam.measure(None).valid for _ in range(3000)])
    assert (1 - valid).mean() == pytest.approx(0.2, abs=4 * math.sqrt(0.2 * 0.8 / 9000))
    frames_lost = (~valid.all(1)).mean()  # 1 - 0.8^3 = 0.488
    assert frames_lost == pytest.approx(0.488, abs=4 * math.sqrt(0.488 * 0.512 / 3000))


def test_faults_are_seeded_apart():
    a = [faulty(Faults(dropout=0.5, noise_px=1.0), seed=3).measure(None).px[:, 0].tolist() for _ in range(1)]
    b = [faulty(Faults(dropout=0.5, noise_px=1.0), seed=3).measure(None).px[:, 0].tolist() for _ in range(1)]
    c = [faulty(Faults(dropout=0.5, noise_px=1.0), seed=4).measure(None).px[:, 0].tolist() for _ in range(1)]
    assert np.array_equal(a, b, equal_nan=True) and not np.array_equal(a, c, equal_nan=True)


def test_occluder_crosses_the_view():
    """A 40 px band moving from columns [0, 40] at t = 1 s to [600, 640] at t = 3 s hides a point at u = 320
    exactly while it covers it: from t = 1 + 2 (280 / 600) = 1.933 s to 1 + 2 (320 / 600) = 2.067 s."""
    occ = Occluder(t0=1.0, t1=3.0, columns=(0.0, 40.0), to_columns=(600.0, 640.0))
    ts = np.arange(0, 4, 0.001)
    hidden = ts[[occ.hides(float(t), 320.0, 240.0) for t in ts]]
    assert hidden.min() == pytest.approx(1.0 + 2 * 280 / 600, abs=2e-3)
    assert hidden.max() == pytest.approx(1.0 + 2 * 320 / 600, abs=2e-3)
    rows = Occluder(t0=0.0, t1=1.0, columns=(0.0, 640.0), rows=(0.0, 100.0))
    assert not rows.hides(0.5, 320.0, 240.0) and rows.hides(0.5, 320.0, 50.0)
    with pytest.raises(ValueError, match="t1"):
        Occluder(t0=2.0, t1=1.0, columns=(0.0, 1.0))


def test_occluder_in_a_run():
    """A whole-view occluder from 3 s to 3.5 s at 30 Hz: the frames at 3.000 ... 3.500 s, 16 of them, are lost."""
    res = run(fig4("faults.occluders=[{t0: 3, t1: 3.5, columns: [0, 640]}]"))
    lost_t = res.trajectory.t[np.asarray(res.trajectory["n_valid"]) < 3]
    assert res.error is None and len(lost_t) == 16
    assert lost_t.min() == pytest.approx(3.0) and lost_t.max() == pytest.approx(3.5)


# ----------------------------------------------------------------------------------------- platform faults
def kin_world() -> KinematicWorld:
    w = KinematicWorld(GEOM, SegmentsMotion(()))
    w.reset(np.zeros(3), np.zeros(3), 0.0)
    return w


def test_wheel_scale_scales_the_executed_velocity():
    """g_om(dt) = exp(dt * s * (v1, 0, v2)) from the origin, s = wheel_scale (eqs. 3-4)."""
    for s in (0.8, 1.25):
        w = FaultyWorld(kin_world(), Faults(wheel_scale=s))
        w.apply(0.5, 0.3, 0.0)
        w.advance(0.5)
        expect = kernels.exp(kernels.SCALAR, 0.5 * s * 0.5, 0.0, 0.5 * s * 0.3)
        np.testing.assert_allclose(w.g_om(), expect, atol=1e-12)


def test_pan_backlash_dead_band():
    """The measured angle is the motor's; the camera follows once the play (0.1 rad) is taken up, and stays put
    on a reversal until the motor has crossed the whole band."""
    inner = kin_world()
    w = FaultyWorld(inner, Faults(pan_backlash=0.1))
    dt, path = 0.01, []
    for v in [1.0] * 20 + [-1.0] * 15 + [-1.0] * 10:  # +0.2 rad, then back 0.25 rad
        w.apply(0.0, 0.0, v)
        w.advance(dt)
        path.append((w.xi(), inner.xi()))
    motor, cam = np.array(path).T
    assert np.all(np.abs(motor - cam) <= 0.05 + 1e-12)
    assert cam[4] == pytest.approx(0.0, abs=1e-12) and cam[19] == pytest.approx(0.15)  # play first, then follows
    assert np.allclose(cam[19:29], 0.15)  # reversal: the motor crosses the 0.1 band (10 steps) before moving it
    assert cam[-1] == pytest.approx(motor[-1] + 0.05)


# ----------------------------------------------------------------------------- ||g|| under moderate faults
def noise_margin(sim: tfservo.Simulation, noise_px: float) -> float:
    """A-priori effect of pixel noise sigma on ||g|| at rest: the estimate (15) errs by at most
    ||J_s_g^-1|| 3 sigma sqrt(3) / f_x (3 sigma on each of the 3 components, metric units); the loop z+ = z +
    dt K (z + n) averages it to a stationary std sqrt(k dt / (2 - k dt)) times that (k = 0.5, dt = 1/30: 0.091)."""
    cal = sim.calibration
    assert cal is not None
    k_dt = 0.5 / 30.0
    per_frame = np.linalg.norm(np.linalg.inv(cal.J_s_g), 2) * 3.0 * noise_px * math.sqrt(3.0) / INTR.fx
    return float(per_frame * math.sqrt(k_dt / (2.0 - k_dt)))


def backlash_margin(sim: tfservo.Simulation, backlash: float) -> float:
    """The camera is within backlash / 2 of the measured pan angle: eq. (15)'s pan term errs by at most
    ||J_s_g^-1 J_s_xi|| backlash / 2."""
    cal = sim.calibration
    assert cal is not None
    return float(np.linalg.norm(np.linalg.inv(cal.J_s_g) @ cal.J_s_xi) * backlash / 2.0)


#: Fig. 4 (fixed target, 60 s), max ||g|| after 30 s, fault-free 0.2769 under the scenario's bound 0.32 (a reviewed
#: reference: calibration seeds 0-15 give 0.266-0.309; see the scenario file). Each fault: overrides, measured
#: value (2026-12-14), and why the bound holds. Where the fault leaves the set of rest poses unchanged (the loop
#: comes to rest with the target fully seen, so a held, delayed or occluded-then-seen signal equals the current
#: one there) the bound is the scenario's own; noise and backlash add their a-priori margins.
MODERATE = {
    "noise_px=0.5": (["faults.noise_px=0.5"], 0.3109, "noise"),  # 0.32 + 0.025
    "dropout=0.1": (["faults.dropout=0.1"], 0.2982, None),  # 27 % of the frames lost, held signal
    "latency_frames=3": (["faults.latency_frames=3"], 0.3035, None),  # 0.1 s delay << 1/k = 2 s
    "wheel_scale=1.1": (["faults.wheel_scale=1.1"], 0.2868, None),  # K -> 1.1 K in the loop: still Hurwitz
    "wheel_scale=0.9": (["faults.wheel_scale=0.9"], 0.2926, None),  # a 10 % slip
    "pan_backlash=0.02": (["faults.pan_backlash=0.02"], 0.2780, "backlash"),  # 0.32 + 0.011
    "occluder": (["faults.occluders=[{t0: 2, t1: 4, columns: [-100, 0], to_columns: [640, 740]}]"], 0.2998, None),
    "dropout+hold": (["faults.dropout=0.1", "faults.on_lost=hold"], 0.2994, None),
    "dropout+stop": (["faults.dropout=0.1", "faults.on_lost=stop"], 0.2666, None),
}


@pytest.mark.parametrize("name", list(MODERATE))
def test_moderate_fault_norm_g(name):
    overrides, measured, margin = MODERATE[name]
    base = run(fig4()).metrics["max_norm_g_after"]["value"]
    scn = fig4(*overrides)
    sim = tfservo.build(scn, log=lambda m: None)
    res = sim.run()
    value = res.metrics["max_norm_g_after"]["value"]
    bound = 0.32
    if margin == "noise":
        bound += noise_margin(sim, 0.5)
    elif margin == "backlash":
        bound += backlash_margin(sim, 0.02)
    assert res.error is None, res.error
    assert value <= bound, f"{name}: max ||g|| after 30 s = {value:.4f} > {bound:.4f}"
    assert abs(value - base) > 5e-4, f"{name}: the fault changed nothing ({value:.4f})"
    assert value == pytest.approx(measured, abs=0.02)  # the number this file states (2 % of ||g||: drift is seen)


def test_margins_are_what_the_docstrings_say():
    sim = tfservo.build(fig4(), log=lambda m: None)
    assert noise_margin(sim, 0.5) == pytest.approx(0.025, abs=0.003)
    assert backlash_margin(sim, 0.02) == pytest.approx(0.011, abs=0.002)


# ------------------------------------------------------------------------- no NaN, even under severe faults
SEVERE = {
    "noise_px=30": ["faults.noise_px=30"],
    "dropout=0.9": ["faults.dropout=0.9"],  # 97 % of the frames lost: fails after 1 s
    "dropout=0.5+stop": ["faults.dropout=0.5", "faults.on_lost=stop", "camera.max_lost_s=2"],
    "latency_frames=60": ["faults.latency_frames=60"],
    "wheel_scale=5": ["faults.wheel_scale=5"],
    "wheel_scale=0.05": ["faults.wheel_scale=0.05"],
    "pan_backlash=0.8": ["faults.pan_backlash=0.8"],
    "occluder_10s+hold": ["faults.occluders=[{t0: 5, t1: 15, columns: [0, 640]}]", "faults.on_lost=hold"],
    "all+stop": [
        "faults={noise_px: 5, dropout: 0.3, latency_frames: 10, wheel_scale: 2, pan_backlash: 0.3, on_lost: stop}",
        "camera.max_lost_s=3",
        "seed=1",
    ],
}


def _strict_json(text: str):
    def no(c):
        raise ValueError(f"non-JSON constant {c}")

    return json.loads(text, parse_constant=no)


@pytest.mark.parametrize("name", list(SEVERE))
def test_no_nan_in_outputs(name, tmp_path):
    res = run(fig4(*SEVERE[name], "duration=30"))
    out = tfservo.save_result(res, tmp_path, figure=False)
    csv = (out / "trajectory.csv").read_text()
    assert len(csv.splitlines()) == 1 + len(res.trajectory)  # header + one row per step taken
    assert "nan" not in csv.lower() and "inf" not in csv.lower()
    metrics = _strict_json((out / "metrics.json").read_text())
    assert metrics["scenario"] == "fig4_pan_fixed_target"


# --------------------------------------------------------------------------------------- on_lost policies
class Frames(tfservo.BaseObserver):
    """Every frame as the loop saw it: (t, mean column of the valid points or NaN, all valid)."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, float, bool]] = []

    def on_frame(self, t, meas):
        u = meas.px[meas.valid, 0]
        self.frames.append((t, float(u.mean()) if u.size else math.nan, bool(meas.all_valid)))


def side_run(policy: str, vy: float, *more: str):
    scn = fig4(
        f"target.motion=[{{until: 20, c_r: [0, 0, 0]}}, {{until: 21, c_r: [0, {vy}, 0]}}]",
        "duration=30",
        f"faults.on_lost={policy}",
        "camera.max_lost_s=5",
        *more,
    )
    frames = Frames()
    res = tfservo.build(scn, log=lambda m: None).run(observers=[frames])
    return res, frames.frames


@pytest.mark.parametrize("vy", [3.0, -3.0])
def test_stop_stops_and_searches_toward_the_last_side(vy):
    """The target jumps sideways at 3 m/s and is lost: under ``stop`` v1 = v2 = 0 on every lost step and the pan
    turns at 0.5 rad/s toward the side of the image (left of c_x: +, counter-clockwise) where the latest frame with
    a valid point saw it."""
    res, frames = side_run("stop", vy)
    tr = res.trajectory
    lost = np.asarray(tr["n_valid"]) < 3
    assert lost.sum() > 30
    assert np.all(np.asarray(tr["v1"])[lost] == 0.0) and np.all(np.asarray(tr["v2"])[lost] == 0.0)
    seen_side, expect = 1.0, []
    by_t = {round(t, 6): (u, ok) for t, u, ok in frames}
    for t in tr.t:
        f = by_t.get(round(float(t), 6))
        if f is not None and math.isfinite(f[0]):
            seen_side = 1.0 if f[0] <= INTR.cx else -1.0
        expect.append(0.5 * seen_side)
    np.testing.assert_array_equal(np.asarray(tr["v_xi"])[lost], np.asarray(expect)[lost])
    first = int(np.argmax(lost))
    assert np.sign(tr["v_xi"][first]) == np.sign(vy)  # left (vy > 0) -> counter-clockwise
    fail, _ = side_run("fail", vy)
    assert np.any(np.abs(np.asarray(fail.trajectory["v1"])[np.asarray(fail.trajectory["n_valid"]) < 3]) > 1.0)


def test_stop_with_a_fixed_pan_does_not_pan():
    res, _ = side_run("stop", 3.0, "camera.pan={mode: fixed}")
    lost = np.asarray(res.trajectory["n_valid"]) < 3
    assert lost.any() and np.all(np.asarray(res.trajectory["v_xi"])[lost] == 0.0)


def test_hold_keeps_the_estimate_at_most_max_lost_s():
    """A whole-view occluder from 10 s to 12 s, max_lost_s = 1: under ``hold`` g_hat stays the last frame's from
        10 s until the run fails, at the first frame more than 1 s after the last valid one (9.967 s): 11.0 s (the
    last step taken is 10.967 s).
        Under the default the estimate moves while lost (eq. 15 with the held signal and the moving pan)."""
    occ = "faults.occluders=[{t0: 10, t1: 12, columns: [0, 640]}]"
    res = run(fig4(occ, "faults.on_lost=hold", "camera.max_lost_s=1"))
    tr = res.trajectory
    assert res.error is not None and "max_lost_s = 1.0" in res.error
    assert "at t = 11.00 s" in res.error and tr.t[-1] == pytest.approx(11.0 - 1 / 30)  # the frame at 11 s fails
    lost = np.asarray(tr["n_valid"]) < 3
    assert tr.t[lost].min() == pytest.approx(10.0) and lost[-1]
    held = tr.g_hat[lost]
    np.testing.assert_array_equal(held, np.broadcast_to(tr.g_hat[np.argmax(lost) - 1], held.shape))
    ok = run(fig4(occ, "faults.on_lost=hold", "camera.max_lost_s=2.5"))
    assert ok.error is None  # within max_lost_s the run goes on, and converges
    assert ok.metrics["max_norm_g_after"]["value"] <= 0.32
    default = run(fig4(occ, "camera.max_lost_s=1"))
    dl = np.asarray(default.trajectory["n_valid"]) < 3
    assert np.ptp(default.trajectory.g_hat[dl], axis=0).max() > 1e-6


# ------------------------------------------------------------------------------------------------ schema
def test_schema():
    with pytest.raises(ScenarioError, match="faults"):
        fig4("faults.bogus=1")
    with pytest.raises(ScenarioError, match="faults.dropout"):
        fig4("faults.dropout=1.5")
    with pytest.raises(ScenarioError, match="faults.on_lost"):
        fig4("faults.on_lost=panic")
    scn = fig4("faults={noise_px: 0.3, on_lost: hold}")
    again = tfservo.runner.scenario.from_dict(__import__("yaml").safe_load(scn.to_yaml()), source="resolved")
    assert again.faults == scn.faults and again.faults.active
    assert not fig4().faults.active


def test_readme_faults_block_runs():
    """The user guide's ``faults:`` example (docs/guide.rst) is a valid section and runs (Fig. 4, 20 s)."""
    import yaml
    from docblocks import code_blocks, section

    block = code_blocks(section(ROOT / "docs/guide.rst", "Faults and a lost target"), "yaml")[0]
    faults = yaml.safe_load(block)["faults"]
    scn = fig4("duration=20")
    data = scn.model_dump(mode="json") | {"faults": faults}
    res = run(tfservo.runner.scenario.from_dict(data, source="docs/guide.rst"))
    assert res.scenario.faults.on_lost == "stop" and len(res.scenario.faults.occluders) == 1
    assert res.error is None and res.metrics["detections_lost"] > 0


def test_mujoco_wheel_scale_is_a_larger_wheel_in_the_model():
    """MuJoCo: faults.wheel_scale = 1.2 builds 0.12 m wheels while the controller and odometry keep 0.1 m; driving
    v1 = 0.3 m/s for 2 s goes 1.2 x as far as with the nominal wheels (both start from rest through the same
    motor transient, whose lost distance scales with r as well: 2 % allowed for the heavier wheels' dynamics) and
    the odometry reads the commanded 1 x. The pan backlash is the generic wrapper's, around the MuJoCo world."""
    pytest.importorskip("mujoco")
    far = {}
    for k in (1.0, 1.2):
        scn = tfservo.load_scenario(
            SCENARIOS / "mujoco_fig4_pan_fixed_target.yaml",
            overrides=["camera.sensor=projection", f"faults.wheel_scale={k}", "faults.pan_backlash=0.02"],
            ci=True,
        )
        w = tfservo.build(scn, log=lambda m: None).world
        assert isinstance(w, FaultyWorld) and w.wheel_scale == 1.0  # the model has the scale, not the wrapper
        inner = w.inner
        assert inner.params.wheel_radius == pytest.approx(0.1)
        assert inner.model.geom("wheel_left_collision").size[0] == pytest.approx(0.1 * k)
        w.reset(np.zeros(3), np.zeros(3), 0.0)
        odo0 = w.odometry()
        w.apply(0.3, 0.0, 0.0)
        w.advance(2.0)
        far[k] = (w.g_om()[0], w.odometry()[0] - odo0[0])
        w.close()
    assert far[1.2][0] / far[1.0][0] == pytest.approx(1.2, abs=0.02)
    assert far[1.2][1] / far[1.0][1] == pytest.approx(1.0, abs=0.02)


def test_last_side_on_lanes():
    """The side the target was last seen (the stop search's direction), one rule for a run and a batch: +1 where the
    valid points' mean column is left of c_x (or on it), -1 right, the previous side where no point is valid."""
    from tfservo.parts.faults import last_side

    nan = math.nan
    cases = [  # (columns, valid, previous side) -> side
        ([100.0, 500.0, 600.0], [True, True, True], -1.0, -1.0),  # mean 400 > 320
        ([100.0, 500.0, 600.0], [True, True, False], -1.0, 1.0),  # mean 300 <= 320: the third is not counted
        ([320.0, nan, nan], [True, False, False], -1.0, 1.0),  # on c_x: left
        ([nan, nan, nan], [False, False, False], -1.0, -1.0),  # none valid: unchanged
        ([nan, 500.0, nan], [False, True, False], 1.0, -1.0),
    ]
    for u, valid, prev, want in cases:
        assert last_side(kernels.SCALAR, u, valid, 320.0, prev) == want, (u, valid)
    u = [np.array([c[0][j] for c in cases]) for j in range(3)]
    v = [np.array([c[1][j] for c in cases]) for j in range(3)]
    prev = np.array([c[2] for c in cases])
    got = last_side(kernels.VECTOR, u, v, 320.0, prev)
    assert got.tolist() == [c[3] for c in cases]
