"""Model-free calibration with a noisy camera (issue 9): the design, frame averaging, antithetic pairs, the eq. (18)
report ||I - J_hat^-1 J|| and its warning, and the closed loop with 0.3 px of noise."""

import numpy as np
import pytest
from conftest import SCENARIOS, run

from tfservo.core.types import Intrinsics
from tfservo.laws import se2, sensor
from tfservo.parts import calibration
from tfservo.parts.camera import ProjectionCamera
from tfservo.parts.motion import STILL
from tfservo.parts.worlds.kinematic import KinematicWorld
from tfservo.runner import scenario

GEOM = sensor.Geometry()
INTR = Intrinsics(640, 480, 90.0)
J_PX = -INTR.fx * sensor.jacobians(np.zeros(3), 0.0, GEOM)[0]  # u = c_x - f_x s


def _calibrate(noise_px=0.0, units="pixels", *, seed=0, noise_seed=None, source="teleport", **kw):
    """A kinematic calibration; the displacements draw from ``seed``, the camera noise from ``noise_seed`` (default:
    the same generator, as in a run)."""
    world = KinematicWorld(GEOM, STILL)
    world.reset(np.zeros(3), np.zeros(3), 0.0)
    rng = np.random.default_rng(seed)
    cam_rng = rng if noise_seed is None else np.random.default_rng(noise_seed)
    cam = ProjectionCamera(GEOM, INTR, units, noise_px, cam_rng)
    J = calibration.model_jacobian(GEOM, INTR, units)
    return calibration.calibrate(world, cam, source=source, rng=rng, model_J_s_g=J, **kw), world


def _design_kw(d: calibration.Design) -> dict:
    return dict(samples=d.samples, dg=d.dg, dxi=d.dxi, frames=d.frames, pairs=d.pairs)


def test_design_keeps_section_v_for_an_exact_camera():
    d = calibration.design(0.0, 0.0)
    assert (d.samples, d.dg, d.dxi, d.frames, d.pairs) == (30, 0.02, 0.02, 1, False)
    assert calibration.design(0.0, 0.0, samples=12, dg=0.05).dg == 0.05  # given values are kept


def test_design_grows_with_the_noise():
    d = calibration.design(0.3)
    assert d.frames == 9 and d.pairs and d.samples == 30  # (0.3 / 0.1)^2 frames: averaged noise 0.1 px
    assert 0.08 < d.dg < 0.13 and d.dxi == d.dg and d.sigma_px == pytest.approx(0.1)
    rendered = calibration.design(0.3, calibration.DETECTION_PX)  # the detection error: frames cannot average it
    assert rendered.frames == 9 and rendered.pairs and rendered.sigma_px > 0.1 and rendered.dg > d.dg
    assert calibration.design(0.0, calibration.DETECTION_PX).frames == 1
    loud = calibration.design(3.0)
    assert loud.frames == calibration.MAX_FRAMES and loud.samples > 30 and loud.samples % 2 == 0
    assert d.dg < loud.dg <= calibration.DG_RANGE[1]


@pytest.mark.parametrize("units", ["metric", "pixels"])
def test_eq18_is_reported_and_small_noise_free(units):
    """The section V calibration (exact camera) satisfies eq. (18) with a wide margin, in either unit: the
    reported J is the model's in the signal's units (J_px = -f_x J_metric; with the wrong sign eq18 would be ~2)."""
    cal, _ = _calibrate(0.0, units)
    J = sensor.jacobians(np.zeros(3), 0.0, GEOM)[0]
    J = -INTR.fx * J if units == "pixels" else J
    expected = np.linalg.norm(np.eye(3) - np.linalg.inv(cal.J_s_g) @ J, 2)
    assert cal.eq18 == pytest.approx(expected, rel=1e-9)
    assert cal.eq18 < 0.1 and cal.warnings == []
    d = cal.to_dict()
    assert d["eq18"] == cal.eq18 and d["warnings"] == [] and d["frames"] == 1 and d["pairs"] is False
    assert d["eq18_noise"] is None  # one frame per pose: no scatter to estimate it from


def test_pairs_cancel_the_second_order_error():
    """Antithetic pairs remove the O(dg) finite-difference error: at dg = 0.1 the error falls ~10x and is O(dg^2)."""
    random = _calibrate(0.0, dg=0.1, dxi=0.1)[0].eq18
    paired = [_calibrate(0.0, dg=dg, dxi=dg, pairs=True)[0].eq18 for dg in (0.1, 0.05)]
    assert paired[0] < random / 5, (random, paired)
    assert paired[1] < paired[0] / 3  # second order in dg: half the size, ~1/4 the error


@pytest.mark.parametrize("seed", range(5))
def test_eq18_small_with_noise(seed):
    """0.3 px of noise: the noise-dependent design keeps ||I - J_hat^-1 J|| well below 1 (median ~0.06 over 30
    seeds, worst 0.14); the section V sizes gave a median of 1.1 and 6.1 at worst."""
    d = calibration.design(0.3)
    cal, _ = _calibrate(0.3, seed=seed, **_design_kw(d))
    assert cal.eq18 < 0.5 and cal.warnings == []
    assert cal.frames == 9 and cal.reference_frames == 36


def test_averaging_reduces_the_jacobian_error_as_one_over_sqrt_frames():
    """With antithetic pairs the noise enters J_hat linearly through the averaged signals only (s*'s error cancels
    exactly), so for the same displacements the error J_hat - J_hat(no noise) scales as 1/sqrt(frames): 16 frames
    give 4x less, within [3.3, 4.8] over 40 seeds (the rms of 40 x 12 entries is known to ~5 %)."""
    kw = dict(samples=30, dg=0.1, dxi=0.1, pairs=True)
    errs = {}
    for frames in (1, 16):
        e = []
        for seed in range(40):
            clean = _calibrate(0.0, seed=seed, **kw)[0]
            noisy = _calibrate(0.3, seed=seed, noise_seed=1000 + seed, frames=frames, **kw)[0]
            e.append(np.sum((noisy.J_s_g - clean.J_s_g) ** 2) + np.sum((noisy.J_s_xi - clean.J_s_xi) ** 2))
        errs[frames] = np.sqrt(np.mean(e))
    ratio = errs[1] / errs[16]
    assert 3.3 < ratio < 4.8, (errs, ratio)


def test_noise_part_estimated_from_the_frames():
    """eq18_noise, from the frames' own scatter (no model), matches the eq. (18) error the noise causes: the median
    of its ratio to ||I - J_hat^-1 J||_F over 20 seeds is within [0.7, 1.5] (dg = 0.1, pairs: noise dominates)."""
    kw = dict(samples=30, dg=0.1, dxi=0.1, pairs=True, frames=9)
    ratios = []
    for seed in range(20):
        cal = _calibrate(0.3, seed=seed, **kw)[0]
        fro = np.linalg.norm(np.eye(3) - np.linalg.inv(cal.J_s_g) @ J_PX, "fro")
        assert cal.eq18_noise is not None
        ratios.append(cal.eq18_noise / fro)
    assert 0.7 < np.median(ratios) < 1.5, ratios


def test_bad_calibration_warns():
    """Tiny displacements under a large noise: eq. (18) fails and the calibration says so (a warning it carries
    for the log and the run's events, in metrics.json)."""
    cal, _ = _calibrate(1.0, samples=8, dg=0.002, dxi=0.002, frames=1)
    assert cal.eq18 >= 1.0
    assert len(cal.warnings) == 1 and "eq. (18)" in cal.warnings[0]
    assert cal.to_dict()["warnings"] == cal.warnings


def test_bad_calibration_warns_through_the_build():
    import tfservo

    scn = scenario.load(
        SCENARIOS / "fig5_pan_moving_target.yaml",
        overrides=[
            "camera.noise_px=1.0",
            "estimator.calibration={samples: 8, dg: 0.002, dxi: 0.002, frames: 1}",
            "duration=0.1",
            "expect={}",
            "recording.figure=false",
        ],
    )
    lines: list[str] = []
    sim = tfservo.build(scn, log=lines.append)
    assert sim.calibration is not None and sim.calibration.eq18 >= 1.0
    assert any(line.startswith("warning: calibration: ||I - J_hat^-1 J||") for line in lines), lines
    assert sim.run().metrics["calibration"]["warnings"] == sim.calibration.warnings


def test_odometry_with_pairs_returns_to_the_reference():
    """The odometry manoeuvres are planned from the odometry, out and back: the robot ends at the reference."""
    cal, world = _calibrate(0.0, source="odometry", samples=10, dg=0.1, dxi=0.1, pairs=True)
    assert se2.norm(world.g_om()) < 1e-9 and abs(world.xi()) < 1e-12
    assert cal.eq18 < 0.05


def _fig5(*extra: str):
    return scenario.load(
        SCENARIOS / "fig5_pan_moving_target.yaml",
        overrides=["camera.units=pixels", "camera.pan.ks=auto", "recording.figure=false", *extra],
    )


@pytest.mark.parametrize("lowpass", [None, 1.0])
def test_fig5_with_pixel_noise_stays_bounded(lowpass):
    """Fig. 5 (moving target, pan control, pixels) with 0.3 px of noise, with or without the 1 Hz low-pass:
    ||g|| after the transient stays within the noise-free run's plus est_noise (the estimation error that
    3 sigma of noise can cause at the reference): ~1.04 m against 1.02 + 0.16. With the section V calibration
    (one frame, +-0.02) the estimate diverged (||g|| ~ 21 m when the target was lost; 67 m without the loss limit)."""
    clean = run(_fig5()).metrics
    lp = [f"camera.lowpass_hz={lowpass}"] if lowpass else []
    m = run(_fig5("camera.noise_px=0.3", *lp)).metrics
    assert m["error"] is None and m["detections_lost"] == 0
    assert m["calibration"]["eq18"] < 0.5 and m["calibration"]["frames"] == 9
    bound = clean["max_norm_g_after"]["value"] + m["theory"]["est_noise"]
    assert m["max_norm_g_after"]["value"] <= bound, (m["max_norm_g_after"], bound)
    assert m["gamma1_observed"] < 1  # Assumption IV.1 held along the run
    assert m["final_norm_zhat"] <= m["theory"]["est_noise"]  # z_hat at the noise floor


def test_sec6_odometry_calibration_meets_eq18():
    """Section VI in MuJoCo: odometry displacements, rendered camera, 0.3 px. The shipped 30 samples give
    ||I - J_hat^-1 J|| ~ 0.05 (2.5 with the section V sizes: the noise against +-0.02 displacements limited it,
    not odometry); 16 samples, half the time, still give 0.02 (the section V sizes: 13.7)."""
    import tfservo

    scn = scenario.load(
        SCENARIOS / "mujoco_sec6_experiment.yaml",
        overrides=["duration=0.1", "expect={}", "recording.figure=false", "estimator.calibration.samples=16"],
    )
    cal = tfservo.build(scn, log=lambda s: None).calibration
    assert cal is not None and cal.source == "odometry" and cal.pairs and cal.frames == 9
    assert cal.eq18 is not None and cal.eq18 < 0.5 and cal.warnings == []
