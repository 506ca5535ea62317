"""``tfservo bench``: a fixed set of timed cases, each beside its own floor measured in the same process.

Every case runs in a fresh subprocess (its own peak memory, no warm caches from another case), repeats its
measurement (median of ``repeats`` >= 3) and reports: wall time, real-time factor (simulated s / wall s), peak
memory, the time per stage per simulated second (:class:`tfservo.runner.simulation.StageClock`: the bench wraps the
parts in timers, :func:`timed`; the loop carries no timing), and its floor:

- kinematic single run: the bare arithmetic of the same control steps (:mod:`tfservo.laws.kernels`, no objects);
  the run must reach half its floor's speed;
- kinematic batch (1,000 x 90 s): the bare vectorised kernels of the same steps (no objects); the batch must reach
  half its floor's speed, its wall time and peak memory with the metrics are reported beside;
- MuJoCo with the projection sensor: bare ``mj_step`` for the same simulated time;
- MuJoCo rendered: a bare render loop (``update_scene`` + ``render``) replaying the same frames (same states);
- 16 MuJoCo runs on 2 workers: the parallel efficiency = 16 x (one run's wall) / (2 x the pool's wall);
- import: ``import tfservo`` in a fresh interpreter; memory: bytes per stored step of a long kinematic run.

``--quick`` shortens every case (the CI guard: exit 1 when a ratio falls below half its target). Ratios, not
absolute times, are what the targets are about: the machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tfservo.runner.observers import BaseObserver
from tfservo.runner.outputs import write_text_atomic

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
#: The speed probe (bare kernels of 10 s of kinematic Fig. 5, RTF) on the machine the targets were set on
#: (2 cores, Intel Xeon, 2026-12-14, quiet). The CI guard divides each value by speed / REFERENCE_SPEED.
REFERENCE_SPEED = 3300.0


@dataclass
class CaseResult:
    """One case: its measurement (median over repeats), the floor beside it, and the target it is held to."""

    name: str
    what: str
    wall_s: float
    sim_s: float
    rtf: float | None
    floor_rtf: float | None = None
    floor_what: str = ""
    ratio_to_floor: float | None = None
    target: str = ""
    target_value: float | None = None  # the number ``metric`` must reach (>=) or not exceed (<=)
    metric: str = "rtf"
    higher_is_better: bool = True
    peak_rss_mb: float = 0.0
    stages_per_sim_s: dict[str, float] = field(default_factory=dict)  # seconds of wall per simulated second
    extra: dict[str, Any] = field(default_factory=dict)
    error: str | None = None  #: why the case could not be measured (then it misses its target)
    speed: float | None = None  #: the machine-speed probe in this case's process (RTF of the bare kernels)

    def value(self) -> float | None:
        """The value the target is about."""
        return (
            getattr(self, self.metric, None)
            if self.metric in ("rtf", "wall_s", "ratio_to_floor")
            else self.extra.get(self.metric)
        )

    def normalized(self) -> float | None:
        """The value as on the reference machine: scaled by REFERENCE_SPEED / speed (a time by the inverse), so a
        loaded or slower machine is not mistaken for a slower program (a ratio measured in one process)."""
        v = self.value()
        if v is None or not self.speed or self.metric in ("efficiency", "bytes_per_step", "ratio_to_floor"):
            return v  # already ratios within the run, or not about speed
        f = REFERENCE_SPEED / self.speed
        return v * f if self.higher_is_better else v / f

    def meets(self, fraction: float = 1.0, normalized: bool = False) -> bool | None:
        """Whether the target is met (``fraction`` < 1: within that share of it, the CI guard's half; with
        ``normalized`` the value is first brought to the reference machine's speed)."""
        if self.error is not None:
            return False
        v, t = (self.normalized() if normalized else self.value()), self.target_value
        if v is None or t is None:
            return None
        return v >= fraction * t if self.higher_is_better else v <= t / fraction


def _scenario(name: str, *overrides: str) -> Any:
    from tfservo.apps.api import load_scenario

    return load_scenario(SCENARIOS / f"{name}.yaml", ["recording.figure=false", *overrides])


def _median_runs(fn: Callable[[], tuple[float, Any]], repeats: int) -> tuple[float, list[Any]]:
    walls, outs = [], []
    for _ in range(repeats):
        w, out = fn()
        walls.append(w)
        outs.append(out)
    return statistics.median(walls), outs


class _Timed:
    """A lane part (:mod:`tfservo.parts.lanes`) whose calls are charged to a stage of a
    :class:`tfservo.runner.simulation.StageClock`; other attributes are the part's."""

    def __init__(self, part: Any, clock: Any, stage: str) -> None:
        self._part, self._clock, self._stage = part, clock, stage

    def __getattr__(self, name: str) -> Any:
        if name == "_part":
            raise AttributeError(name)
        return getattr(self._part, name)

    def _timed(self, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self._clock.add(self._stage, time.perf_counter() - t0)


class _TimedWorld(_Timed):
    def lane_pose(self) -> Any:
        return self._timed(self._part.lane_pose)

    def lane_advance(self, *args: Any) -> None:
        self._timed(self._part.lane_advance, *args)


class _TimedCamera(_Timed):
    def lane_frame(self, world: Any) -> Any:
        frame = self._timed(self._part.lane_frame, world)
        camera = getattr(self._part, "camera", self._part)  # a one-at-a-time camera's adapter holds it
        split = getattr(camera, "last_timings", None)  # a rendered camera: (render_s, detect_s)
        if split is not None:
            self._clock.move("sensor", "rendering", split[0])
            self._clock.move("sensor", "detection", split[1])
        return frame


class _TimedEstimator(_Timed):
    def lane_estimate(self, *args: Any) -> Any:
        return self._timed(self._part.lane_estimate, *args)


class _TimedStep(_Timed):  # the controller and the pan control
    def lane_step(self, *args: Any) -> Any:
        return self._timed(self._part.lane_step, *args)


_TIMERS: dict[str, tuple[type[_Timed], str]] = {
    "world": (_TimedWorld, "physics"),
    "camera": (_TimedCamera, "sensor"),
    "estimator": (_TimedEstimator, "estimation"),
    "controller": (_TimedStep, "control"),
    "pan": (_TimedStep, "control"),
}


class _TimedObserver(BaseObserver):
    """An observer whose frames and steps are charged to its ``stage`` (default ``bookkeeping``)."""

    def __init__(self, inner: Any, clock: Any) -> None:
        self.inner, self.clock = inner, clock
        self.stage = getattr(inner, "stage", "bookkeeping")

    def on_start(self, sim: Any) -> None:
        self.inner.on_start(sim)

    def on_frame(self, t: float, frame: Any) -> None:
        t0 = time.perf_counter()
        self.inner.on_frame(t, frame)
        self.clock.add(self.stage, time.perf_counter() - t0)

    def on_step(self, step: Any) -> None:
        t0 = time.perf_counter()
        self.inner.on_step(step)
        self.clock.add(self.stage, time.perf_counter() - t0)

    def on_event(self, t: float, level: str, text: str) -> None:
        self.inner.on_event(t, level, text)

    def on_finish(self, result: Any) -> None:
        self.inner.on_finish(result)


def timed(sim: Any, observers: list[Any]) -> tuple[Any, list[Any]]:
    """Install the stage timing around ``sim``'s parts (:attr:`tfservo.Simulation.part_hook`) and ``observers``;
    returns the clock and the wrapped observers. After the run, :func:`close_clock` books the rest."""
    from tfservo.runner.simulation import StageClock

    clock = StageClock()

    def hook(role: str, part: Any) -> Any:
        cls, stage = _TIMERS[role]
        return cls(part, clock, stage)

    sim.part_hook = hook
    sim.clock = clock
    return clock, [_TimedObserver(o, clock) for o in observers]


def close_clock(clock: Any, wall_s: float) -> None:
    """``bookkeeping``: the run's wall time less the stages timed (the loop's own work, the metrics, events)."""
    clock.add("bookkeeping", wall_s - sum(clock.seconds.values()))


def _timed_sim(scn: Any, observers: list[Any] | None = None) -> tuple[float, Any]:
    from tfservo.runner.build import build

    sim = build(scn, log=lambda s: None)
    clock, obs = timed(sim, observers or [])
    t0 = time.perf_counter()
    res = sim.run(observers=obs)
    wall = time.perf_counter() - t0
    close_clock(clock, wall)
    return wall, (res, sim)


def _untimed_sim(scn: Any) -> tuple[float, Any]:
    from tfservo.runner.build import build

    sim = build(scn, log=lambda s: None)
    t0 = time.perf_counter()
    res = sim.run()
    return time.perf_counter() - t0, (res, sim)


def _stages(sims: list[Any], sim_s: float) -> dict[str, float]:
    """Median over repeats of each stage's wall seconds per simulated second."""
    out: dict[str, float] = {}
    for k in sims[0].clock.seconds:
        out[k] = statistics.median(s.clock.seconds[k] for s in sims) / sim_s
    return out


# ------------------------------------------------------------------------------------------------- cases
def case_kinematic(quick: bool, repeats: int) -> CaseResult:
    """Kinematic Fig. 5, one run at 30 Hz, output files excluded; floor: the bare kernels of the same steps."""
    duration = 30.0 if quick else 90.0
    scn = _scenario("fig5_pan_moving_target", f"duration={duration}")
    walls, floors, outs = [], [], []
    for _ in range(repeats):  # the run and its floor in turn, so both see the same machine load
        w, out = _untimed_sim(scn)
        walls.append(w)
        outs.append(out)
        floors.append(_kinematic_floor(out[1]))
    wall, floor = statistics.median(walls), statistics.median(floors)
    sims = [_timed_sim(scn)[1][1] for _ in range(repeats)]  # the stage split, timed apart (wrappers cost)
    rtf = duration / wall
    return CaseResult(
        "kinematic_fig5", f"kinematic Fig. 5, {duration:g} s at 30 Hz", wall, duration, rtf,
        floor_rtf=duration / floor, floor_what="bare kernels of the same steps",
        ratio_to_floor=floor / wall, target=">= 0.5 x bare kernels", target_value=0.5, metric="ratio_to_floor",
        peak_rss_mb=_peak_mb(), stages_per_sim_s=_stages(sims, duration),
        extra={"us_per_step": 1e6 * wall / len(outs[0][0].trajectory), "rtf_target": ">= 1000x real time"},
    )  # fmt: skip


def _kinematic_floor(sim: Any) -> float:
    """Wall time of the same steps as bare scalar arithmetic (tfservo.laws.kernels), rows appended to a list."""
    return _kinematic_floor_run(sim)[0]


def _kinematic_floor_run(sim: Any) -> tuple[float, list[tuple[float, ...]]]:
    """The floor's wall time and its rows (t, g, g_hat, z, norms, alpha, xi, v1, v2, v_xi, s, g_om, g_or)."""
    from tfservo.laws import kernels as k

    o = k.SCALAR
    scn, geom, ctrl = sim.scenario, sim.geometry, sim.controller
    cal = sim.calibration
    J_inv = tuple(np.linalg.inv(cal.J_s_g).ravel().tolist())
    s_star, J_xi = tuple(cal.s_star.tolist()), tuple(cal.J_s_xi.tolist())
    K = tuple(np.asarray(ctrl.K).ravel().tolist())
    eps, eta, sat = ctrl.tf.epsilon, ctrl.tf.eta, ctrl.saturation
    pts = [(float(x), float(y)) for x, y in geom.points_t]
    g_tr = (float(geom.g_tr[0]), float(geom.g_tr[1]), float(geom.g_tr[2]))
    fx, cx = float(sim.camera.intr.fx), float(sim.camera.intr.cx)
    dt, n = sim.dt, sim.n_steps
    motion = sim.motion
    g_om, g_or, xi, alpha = tuple(scn.robot.initial_error), np.zeros(3), 0.0, 0.0
    k_s, s_m_star = sim.pan.k_s, sim.pan.s_m_star
    rows = []
    t0 = time.perf_counter()
    for i in range(n + 1):
        t = i * dt
        gor = g_or.tolist()
        g = k.between(o, gor, g_om)
        gts = k.g_ts(o, g_tr, g, geom.d, geom.lateral, xi)
        s0, s1, s2 = ((cx - (cx - fx * (Y / X))) / fx for X, Y in k.points_in_camera(o, gts, pts))
        s = (s0, s1, s2)
        g_hat = k.model_free(o, J_inv, s_star, J_xi, 0.0, s, xi)
        v1, v2, ad, z = k.tf_command(o, eps, eta, K, alpha, g_hat, None)
        sc = k.saturation_scale(o, v1, v2, sat.v1_max, sat.v2_max, sat.wheel_speed_max, sat.half_track)
        v1, v2, ad = sc * v1, sc * v2, sc * ad
        v_xi = k_s * (s[1] - s_m_star) - v2
        rows.append((t, *g, *g_hat, *z, k.norm(o, g), k.norm(o, z), alpha, xi, v1, v2, v_xi, *s, *g_om, *gor))
        if i == n:
            break
        alpha = k.wrap(o, alpha + ad * dt)
        g_om = k.compose(o, g_om, k.exp(o, dt * v1, 0.0, dt * v2))
        xi += v_xi * dt
        g_or = motion.integrate(g_or, t, dt)
    return time.perf_counter() - t0, rows


def case_batch(quick: bool, repeats: int) -> CaseResult:
    """N kinematic Fig. 5 runs from random initial errors through tfservo.runner.batch; floor: the bare vectorised
    kernels of the same steps (no objects). The ratio is the loop's (metrics off); the wall time and the peak
    memory of the batch with its metrics are reported beside it."""
    from tfservo.runner.batch import run_batch
    from tfservo.runner.build import build

    n, duration = (1000, 30.0) if quick else (1000, 90.0)
    scn = _scenario("fig5_pan_moving_target", f"duration={duration}")
    g0 = np.random.default_rng(1).uniform([-1.2, -0.6, -0.4], [-0.6, 0.6, 0.4], (n, 3))
    sim = build(scn, log=lambda s: None)
    loops, floors = [], []
    for _ in range(repeats):  # the batch and its floor in turn, so both see the same machine load
        t0 = time.perf_counter()
        run_batch(scn, g0, with_metrics=False)
        loops.append(time.perf_counter() - t0)
        floors.append(_batch_floor_run(sim, g0)[0])
    loop_wall, floor = statistics.median(loops), statistics.median(floors)

    def one() -> tuple[float, Any]:
        t0 = time.perf_counter()
        res = run_batch(scn, g0)
        return time.perf_counter() - t0, res

    wall, outs = _median_runs(one, repeats)
    failed = sum(e is not None for e in outs[0].errors)
    # the wall target is for 1000 x 90 s; a quick batch (30 s) is scaled to it by its duration
    scaled = wall * 90.0 / duration
    return CaseResult(
        "kinematic_batch", f"{n} x kinematic Fig. 5 ({duration:g} s)", loop_wall, n * duration,
        n * duration / loop_wall, floor_rtf=n * duration / floor, floor_what="bare vectorised kernels, same steps",
        ratio_to_floor=floor / loop_wall, target=">= 0.5 x bare vectorised kernels; <= 600 MB",
        target_value=0.5, metric="ratio_to_floor", peak_rss_mb=_peak_mb(),
        extra={"wall_with_metrics_s": wall, "wall_1000x90_s": scaled, "failed": failed,
               "us_per_run_step": 1e6 * loop_wall / (n * (duration * 30 + 1))},
    )  # fmt: skip


def _batch_floor_run(sim: Any, g0: np.ndarray, block: int = 256) -> tuple[float, np.ndarray]:
    """The batch's floor: the same steps for the members of ``g0`` (N, 3) as bare vectorised arithmetic
    (tfservo.laws.kernels on (N,) arrays, no objects), rows written into a block of ``block`` steps; returns the
    wall time and the last block (steps, 26 columns, N)."""
    from tfservo.laws import kernels as k

    v = k.VECTOR
    n_lanes = len(g0)
    geom, ctrl, cal = sim.geometry, sim.controller, sim.calibration
    J_inv = tuple(np.linalg.inv(cal.J_s_g).ravel().tolist())
    s_star, J_xi = tuple(cal.s_star.tolist()), tuple(cal.J_s_xi.tolist())
    K = tuple(np.asarray(ctrl.K).ravel().tolist())
    eps, eta, sat = ctrl.tf.epsilon, ctrl.tf.eta, ctrl.saturation
    pts = [(float(x), float(y)) for x, y in geom.points_t]
    g_tr = (float(geom.g_tr[0]), float(geom.g_tr[1]), float(geom.g_tr[2]))
    fx, cx = float(sim.camera.intr.fx), float(sim.camera.intr.cx)
    dt, steps, motion = sim.dt, sim.n_steps, sim.motion
    k_s, s_m_star = sim.pan.k_s, sim.pan.s_m_star
    rows = np.empty((block, 26, n_lanes))
    t0 = time.perf_counter()
    g_om = (g0[:, 0].copy(), g0[:, 1].copy(), g0[:, 2].copy())
    g_or, xi, alpha = np.zeros(3), np.zeros(n_lanes), np.zeros(n_lanes)
    for i in range(steps + 1):
        t = i * dt
        gor = g_or.tolist()
        g = k.between(v, gor, g_om)
        gts = k.g_ts(v, g_tr, g, geom.d, geom.lateral, xi)
        s = tuple((cx - (cx - fx * (Y / X))) / fx for X, Y in k.points_in_camera(v, gts, pts))
        g_hat = k.model_free(v, J_inv, s_star, J_xi, 0.0, s, xi)
        v1, v2, ad, z = k.tf_command(v, eps, eta, K, alpha, g_hat, None)
        sc = k.saturation_scale(v, v1, v2, sat.v1_max, sat.v2_max, sat.wheel_speed_max, sat.half_track)
        v1, v2, ad = sc * v1, sc * v2, sc * ad
        v_xi = k_s * (s[1] - s_m_star) - v2
        row = rows[i % block]
        for j, val in enumerate(
            (t, *g, *g_hat, *z, k.norm(v, g), k.norm(v, z), alpha, xi, v1, v2, v_xi, *s, *g_om, *gor)
        ):
            row[j] = val
        if i == steps:
            break
        alpha = k.wrap(v, alpha + ad * dt)
        g_om = k.compose(v, g_om, k.exp(v, dt * v1, 0.0, dt * v2))
        xi = xi + v_xi * dt
        g_or = motion.integrate(g_or, t, dt)
    return time.perf_counter() - t0, rows


def case_mujoco_projection(quick: bool, repeats: int) -> CaseResult:
    """MuJoCo Fig. 5 with the exact projection sensor; floor: bare mj_step for the same simulated time."""
    duration = 20.0 if quick else 90.0
    scn = _scenario("mujoco_fig5_pan_moving_target", "camera.sensor=projection", f"duration={duration}")
    wall, outs = _median_runs(lambda: _timed_sim(scn), repeats)
    sims = [o[1] for o in outs]
    floor = statistics.median(_mj_step_floor(sims[0].world, duration) for _ in range(repeats))
    return CaseResult(
        "mujoco_fig5_projection", f"MuJoCo Fig. 5, projection sensor, {duration:g} s", wall, duration,
        duration / wall, floor_rtf=duration / floor, floor_what="bare mj_step, same simulated time",
        ratio_to_floor=floor / wall, target=">= 100x real time", target_value=100.0, peak_rss_mb=_peak_mb(),
        stages_per_sim_s=_stages(sims, duration),
    )  # fmt: skip


def _mj_step_floor(world: Any, duration: float) -> float:
    from tfservo.parts.worlds.mujoco_world import load_mujoco

    mujoco = load_mujoco()
    m, d = world.model, world.data
    n = int(round(duration / m.opt.timestep))
    t0 = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(m, d)
    return time.perf_counter() - t0


class _FrameStates(BaseObserver):
    """An observer keeping the MuJoCo state of every camera frame, to replay the same frames render-only."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self.states: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def on_frame(self, t: float, frame: Any) -> None:
        d = self.world.data
        self.states.append((d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()))


def _render_floor(world: Any, states: list[Any]) -> float:
    """Wall time of rendering the same frames with the world's own renderer, nothing else."""
    from tfservo.parts.worlds.mujoco_world import load_mujoco

    mujoco = load_mujoco()
    m, d = world.model, world.data
    t_total = 0.0
    for q, mp, mq in states:
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = q, mp, mq
        mujoco.mj_forward(m, d)
        t0 = time.perf_counter()
        world.render()
        t_total += time.perf_counter() - t0
    world.close()
    return t_total


def case_mujoco_rendered(quick: bool, repeats: int, width: int, height: int, record: bool) -> CaseResult:
    """MuJoCo Fig. 5 rendered at width x height, recording off/on; floor: render-only of the same frames."""
    from tfservo.apps.observers import RerunRecorder

    duration = 10.0 if quick else 90.0
    scn = _scenario(
        "mujoco_fig5_pan_moving_target", f"duration={duration}", f"camera.width={width}", f"camera.height={height}"
    )
    tmp = Path(tempfile.mkdtemp(prefix="tfservo-bench-"))
    walls, sims, floors = [], [], []
    for r in range(repeats):
        from tfservo.runner.build import build

        sim = build(scn, log=lambda s: None)
        keep = _FrameStates(sim.world)
        obs: list[Any] = [keep]
        if record:
            obs.append(RerunRecorder(tmp / f"r{r}.rrd"))
        clock, obs = timed(sim, obs)
        t0 = time.perf_counter()
        res = sim.run(observers=obs)
        walls.append(time.perf_counter() - t0)
        close_clock(clock, walls[-1])
        sims.append(sim)
        floors.append(_render_floor(sim.world, keep.states))
        if res.error:
            raise RuntimeError(f"rendered {width}x{height}: {res.error}")
    wall, floor = statistics.median(walls), statistics.median(floors)
    tgt = (8.0 if not record else 4.0) if width >= 640 else None
    size = sum(p.stat().st_size for p in tmp.glob("*.rrd")) / max(1, repeats)
    return CaseResult(
        f"mujoco_fig5_rendered_{width}x{height}_{'rec' if record else 'norec'}",
        f"MuJoCo Fig. 5 rendered {width}x{height}, recording {'on' if record else 'off'}, {duration:g} s",
        wall, duration, duration / wall, floor_rtf=duration / floor, floor_what="render-only, same frames",
        ratio_to_floor=floor / wall, target=(f">= {tgt:g}x real time; >= 0.5 x render-only" if tgt else
                                             ">= 0.5 x render-only"),
        target_value=tgt if tgt else 0.5, metric="rtf" if tgt else "ratio_to_floor", peak_rss_mb=_peak_mb(),
        stages_per_sim_s=_stages(sims, duration),
        extra={"recording_mb": size / 1e6 if record else 0.0, "frames": len(keep.states)},
    )  # fmt: skip


def _one_mujoco_run(duration: float) -> float:
    from tfservo.runner.build import build

    scn = _scenario("mujoco_fig5_pan_moving_target", "camera.sensor=projection", f"duration={duration}")
    t0 = time.perf_counter()
    build(scn, log=lambda s: None).run()
    return time.perf_counter() - t0


def _pool_wall(workers: int, duration: float, runs: int = 16) -> float:
    """Wall time of ``runs`` MuJoCo runs on a pool of ``workers`` processes (warmed up first)."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_one_mujoco_run, [1.0] * workers))  # imports and first builds, not timed
        t0 = time.perf_counter()
        list(pool.map(_one_mujoco_run, [duration] * runs))
        return time.perf_counter() - t0


def case_parallel(quick: bool, repeats: int) -> CaseResult:
    """16 MuJoCo runs on 2 local worker processes; parallel efficiency = T(1 worker) / (2 T(2 workers)), both
    on the same 16 runs (projection sensor, so rendering's own threads do not blur the measure)."""
    duration = 5.0 if quick else 20.0
    one = statistics.median(_pool_wall(1, duration) for _ in range(repeats))
    two = statistics.median(_pool_wall(2, duration) for _ in range(repeats))
    eff = one / (2 * two)
    return CaseResult(
        "mujoco_parallel_16x2", f"16 MuJoCo runs ({duration:g} s, projection) on 2 workers", two, 16 * duration,
        16 * duration / two, target="parallel efficiency >= 0.8", target_value=0.8, metric="efficiency",
        peak_rss_mb=_peak_mb(), extra={"efficiency": eff, "one_worker_s": one},
    )  # fmt: skip


def case_import(quick: bool, repeats: int) -> CaseResult:
    """``import tfservo`` in a fresh interpreter (what a kinematic run needs); scipy.optimize, matplotlib,
    mujoco and rerun must not be among the modules a kinematic build loads."""
    code = (
        "import time, sys; t0 = time.perf_counter(); import tfservo; t1 = time.perf_counter();"
        f"scn = tfservo.load_scenario({str(SCENARIOS / 'fig5_pan_moving_target.yaml')!r}, ['duration=1']);"
        "tfservo.build(scn, log=lambda s: None).run();"
        "heavy = sorted(m for m in ('scipy.optimize', 'matplotlib', 'mujoco', 'rerun', 'cv2') if m in sys.modules);"
        "print(t1 - t0, ','.join(heavy))"
    )
    walls, heavy = [], ""
    for _ in range(max(repeats, 5)):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
        walls.append(float(out[0]))
        heavy = out[1] if len(out) > 1 else ""
    wall = statistics.median(walls)
    return CaseResult(
        "import", "import tfservo (fresh interpreter)", wall, 0.0, None, target="<= 0.25 s", target_value=0.25,
        metric="wall_s", higher_is_better=False, extra={"heavy_modules_loaded_by_a_kinematic_run": heavy},
    )  # fmt: skip


class _RssProbe(BaseObserver):
    """Samples the process's resident memory every ``every`` steps while the loop runs."""

    def __init__(self, every: int = 2000) -> None:
        self.every, self.n = every, 0
        self.samples: list[tuple[int, float]] = []

    def on_step(self, step: Any) -> None:
        self.n += 1
        if self.n % self.every == 0:
            self.samples.append((self.n, _rss_mb()))

    def bytes_per_step(self) -> float:
        """Slope of resident memory against steps from a fifth of the run to its end (start-up excluded)."""
        s = [x for x in self.samples if x[0] >= self.n // 5]
        if len(s) < 2:
            return math.nan
        return (s[-1][1] - s[0][1]) * 1e6 / (s[-1][0] - s[0][0])


def case_memory(quick: bool, repeats: int) -> CaseResult:
    """Bytes per stored step of a long kinematic run: the slope of resident memory against steps while the loop
    runs (the trajectory and whatever else the run keeps per step), and a 24 h run at 30 Hz extrapolated from it
    (plus the start-up); the peak with the end-of-run metrics' temporaries is reported apart."""
    hours = 0.25 if quick else 1.0
    scn = _scenario("fig4_pan_fixed_target", f"duration={3600 * hours}")
    before = _rss_mb()
    probe = _RssProbe()
    wall, outs = _timed_sim(scn, [probe])
    steps = len(outs[0].trajectory)
    per_step = probe.bytes_per_step()
    peak_per_step = max(_peak_mb() - before, 0.0) * 1e6 / steps
    return CaseResult(
        "memory", f"kinematic Fig. 4 for {hours:g} h at 30 Hz", wall, 3600 * hours, 3600 * hours / wall,
        target="<= 300 B per stored step; 24 h at 30 Hz within 1 GB", target_value=300.0, metric="bytes_per_step",
        higher_is_better=False, peak_rss_mb=_peak_mb(),
        extra={"bytes_per_step": per_step, "day_at_30hz_gb": (before * 1e6 + per_step * 24 * 3600 * 30) / 1e9,
               "steps": steps,
               "peak_bytes_per_step_with_metrics": peak_per_step},
    )  # fmt: skip


CASES: dict[str, Callable[[bool, int], CaseResult]] = {
    "kinematic_fig5": case_kinematic,
    "kinematic_batch": case_batch,
    "memory": case_memory,
    "import": case_import,
    "mujoco_fig5_projection": case_mujoco_projection,
    "mujoco_fig5_rendered_640x480_norec": lambda q, r: case_mujoco_rendered(q, r, 640, 480, False),
    "mujoco_fig5_rendered_640x480_rec": lambda q, r: case_mujoco_rendered(q, r, 640, 480, True),
    "mujoco_fig5_rendered_320x240_norec": lambda q, r: case_mujoco_rendered(q, r, 320, 240, False),
    "mujoco_fig5_rendered_320x240_rec": lambda q, r: case_mujoco_rendered(q, r, 320, 240, True),
    "mujoco_parallel_16x2": case_parallel,
}


# ---------------------------------------------------------------------------------------------- machine
def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return _peak_mb()


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3  # kB on Linux


def machine() -> dict[str, Any]:
    """Cores, CPU model, Python, numpy, MuJoCo, and the GL renderer string (via a 16x16 off-screen context)."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    code = (
        "from tfservo.parts.worlds.mujoco_world import load_mujoco; mj = load_mujoco();"
        "import os; c = mj.GLContext(16, 16); c.make_current();"
        "from OpenGL import GL; print(os.environ.get('MUJOCO_GL'), '|', GL.glGetString(GL.GL_RENDERER).decode(),"
        "'|', mj.__version__)"
    )
    try:
        gl = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        gl = ""
    backend, renderer, mj_version = ([p.strip() for p in gl.split("|")] + ["", "", ""])[:3]
    return {
        "cores": os.cpu_count(), "cpu": cpu, "python": platform.python_version(), "numpy": np.__version__,
        "mujoco": mj_version, "gl_backend": backend, "gl_renderer": renderer, "date": time.strftime("%Y-%m-%d"),
    }  # fmt: skip


# ---------------------------------------------------------------------------------------------- running
def speed_probe() -> float:
    """The machine's speed now: RTF of the bare kernels running 10 s of kinematic Fig. 5 (median of 3)."""
    from tfservo.runner.build import build

    sim = build(_scenario("fig5_pan_moving_target", "duration=10"), log=lambda s: None)
    return 10.0 / statistics.median(_kinematic_floor(sim) for _ in range(3))


def run_case(name: str, quick: bool, repeats: int) -> CaseResult:
    """Run one case in this process, with the speed probe before and after it (their mean)."""
    before = speed_probe()
    res = CASES[name](quick, repeats)
    res.speed = 0.5 * (before + speed_probe())
    return res


def run_case_subprocess(name: str, quick: bool, repeats: int, timeout_s: float = 900.0) -> CaseResult:
    """Run one case in a fresh interpreter (its own peak memory); the child prints the JSON of its result."""
    cmd = [sys.executable, "-m", "tfservo.apps.bench", "--case", name, "--repeats", str(repeats)] + (
        ["--quick"] if quick else []
    )
    env = dict(os.environ, TFSERVO_BENCH_CHILD="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"bench case {name} failed: {proc.stderr.strip().splitlines()[-1:] or proc.returncode}")
    return CaseResult(**json.loads(proc.stdout.strip().splitlines()[-1]))


def _fmt(v: float | None, spec: str) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def table(results: list[CaseResult], fraction: float = 1.0, normalized: bool = False) -> str:
    """The printed table: one row per case, then its stage split per simulated second."""
    head = (
        f"{'case':38s} {'wall s':>8s} {'RTF':>8s} {'floor RTF':>10s} {'/floor':>7s} {'peak MB':>8s} {'speed':>6s}"
        "  target"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        full, guard = r.meets(1.0, normalized), r.meets(fraction, normalized)
        mark = "" if full is None else "ok" if full else "short of target" if guard else "MISSED"
        val = r.value()
        norm = f", normalized {_fmt(r.normalized(), '.3g')}" if normalized and r.normalized() != val else ""
        speed = _fmt(r.speed / REFERENCE_SPEED if r.speed else None, "6.2f")
        lines.append(
            f"{r.name:38s} {r.wall_s:8.3f} {_fmt(r.rtf, '8.1f')} {_fmt(r.floor_rtf, '10.1f')} "
            f"{_fmt(r.ratio_to_floor, '7.2f')} {r.peak_rss_mb:8.0f} {speed}  {r.target} "
            f"[{r.metric} = {_fmt(val, '.3g')}{norm}] {mark}"
        )
        if r.error:
            lines.append(f"{'':38s} error: {r.error}")
        if r.stages_per_sim_s:
            parts = [f"{k} {1e3 * v:.2f}" for k, v in r.stages_per_sim_s.items() if v > 5e-6]
            lines.append(f"{'':38s} ms of wall per simulated s: " + ", ".join(parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``tfservo bench [--quick] [--json FILE] [--case NAME ...]``; exit 1 under ``--quick`` when a ratio falls below
    half its target (the CI guard)."""
    p = argparse.ArgumentParser(prog="tfservo bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="short cases; exit 1 if a ratio is below half its target")
    p.add_argument("--json", metavar="FILE", help="also write the results and the machine as JSON")
    p.add_argument("--case", action="append", choices=sorted(CASES), help="run only these cases (repeatable)")
    p.add_argument("--repeats", type=int, default=3, help="repetitions per case, median reported (>= 3)")
    args = p.parse_args(argv)
    if args.repeats < 3:
        p.error("--repeats must be >= 3 (the median of at least three)")
    if args.case and len(args.case) == 1 and os.environ.get("TFSERVO_BENCH_CHILD"):
        print(json.dumps(asdict(run_case(args.case[0], args.quick, args.repeats)), default=float))
        return 0
    names = args.case or list(CASES)
    info = machine()
    print(
        f"tfservo bench{' --quick' if args.quick else ''}: {info['cores']} cores, {info['cpu']}, "
        f"GL {info['gl_backend']} ({info['gl_renderer']}), MuJoCo {info['mujoco']}, {info['date']}",
        flush=True,
    )
    results = []
    for name in names:
        t0 = time.perf_counter()
        try:
            results.append(run_case_subprocess(name, args.quick, args.repeats))
        except (RuntimeError, subprocess.SubprocessError) as e:
            results.append(CaseResult(name, "", math.nan, 0.0, None, error=str(e)))
        print(f"  {name}: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    fraction = 0.5 if args.quick else 1.0
    print(table(results, fraction, normalized=args.quick))
    if args.quick:
        print(
            "  (--quick: each value is brought to the reference machine's speed, column 'speed' = this machine's"
            " probe / the reference's, and held to half its target)"
        )
    if args.json:
        write_text_atomic(
            args.json,
            json.dumps(
                {"machine": info, "quick": args.quick, "cases": [asdict(r) for r in results]}, indent=2, default=float
            )
            + "\n",
        )
    missed = [r.name for r in results if r.meets(fraction, normalized=args.quick) is False]
    if missed:
        what = "below half their targets" if args.quick else "short of their targets"
        print(f"tfservo bench: {len(missed)} case(s) {what}: {', '.join(missed)}")
    return 1 if (args.quick and missed) else 0


if __name__ == "__main__":
    sys.exit(main())
