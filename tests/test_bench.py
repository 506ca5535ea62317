"""tfservo bench: targets and the CI guard's half-target rule; the kinematic floor does the loop's arithmetic."""

from __future__ import annotations

import numpy as np
from conftest import SCENARIOS

import tfservo
from tfservo.apps import bench


def _case(**kw):
    base = dict(name="x", what="", wall_s=1.0, sim_s=1.0, rtf=600.0, target_value=1000.0)
    return bench.CaseResult(**(base | kw))


def test_meets_and_the_half_target_guard():
    c = _case()
    assert c.meets() is False and c.meets(0.5) is True  # 600x: short of 1000x, above the guard's 500x
    assert _case(rtf=400.0).meets(0.5) is False
    low = _case(metric="wall_s", higher_is_better=False, wall_s=7.0, target_value=5.0)
    assert low.meets() is False and low.meets(0.5) is True  # <= 10 s passes the guard
    assert _case(metric="wall_s", higher_is_better=False, wall_s=11.0, target_value=5.0).meets(0.5) is False
    assert _case(target_value=None).meets() is None
    eff = _case(metric="efficiency", extra={"efficiency": 0.85}, target_value=0.8)
    assert eff.value() == 0.85 and eff.meets()


def test_the_kinematic_floor_runs_the_same_steps():
    """The floor integrates the same closed loop (bare kernels): it ends where the simulation ends."""
    scn = tfservo.load_scenario(SCENARIOS / "fig5_pan_moving_target.yaml", ["duration=3", "recording.figure=false"])
    sim = tfservo.build(scn, log=lambda s: None)
    res = sim.run()
    wall, rows = bench._kinematic_floor_run(sim)
    assert wall > 0 and len(rows) == len(res.trajectory)
    n = 26  # the floor's row is the trajectory's first 26 columns (no est_error, n_valid)
    assert np.abs(np.array(rows) - res.trajectory.array()[:, :n]).max() < 1e-12


def test_table_marks_each_case():
    text = bench.table([_case(), _case(name="y", rtf=1500.0), _case(name="z", rtf=100.0)], fraction=0.5)
    rows = {ln.split()[0]: ln for ln in text.splitlines()[2:]}
    assert rows["x"].endswith("short of target") and rows["y"].endswith("ok") and rows["z"].endswith("MISSED")


def test_the_guard_normalizes_by_the_machine_speed():
    """On a machine (or a moment) at half the reference speed a 400x run is an 800x program: the quick guard
    passes it; an unnormalized check would not. Ratios within the run (efficiency, memory) are not scaled."""
    slow = _case(rtf=400.0, speed=0.5 * bench.REFERENCE_SPEED)
    assert slow.normalized() == 800.0 and slow.meets(0.5, normalized=True) and not slow.meets(0.5)
    wall = _case(
        metric="wall_s", higher_is_better=False, wall_s=8.0, target_value=5.0, speed=0.5 * bench.REFERENCE_SPEED
    )
    assert wall.normalized() == 4.0 and wall.meets(1.0, normalized=True)
    eff = _case(metric="efficiency", extra={"efficiency": 0.7}, target_value=0.8, speed=0.5 * bench.REFERENCE_SPEED)
    assert eff.normalized() == 0.7


def test_the_batch_floor_runs_the_same_steps():
    """The batch's floor (bare vectorised kernels) integrates the same closed loops as the batch: its last rows
    are the batch members' last rows (the floor's 26 columns)."""
    from tfservo.runner.batch import run_batch

    scn = tfservo.load_scenario(SCENARIOS / "fig5_pan_moving_target.yaml", ["duration=3", "recording.figure=false"])
    g0 = np.array([[-1.0, 0.6, 0.3], [-0.8, -0.4, -0.2]])
    sim = tfservo.build(scn, log=lambda s: None)
    wall, block = bench._batch_floor_run(sim, g0, block=16)
    res = run_batch(scn, g0, max_rows=None)
    steps = sim.n_steps + 1
    last = block[[(steps - 1 - j) % 16 for j in range(3)][::-1]]  # the floor's last 3 steps, in order
    assert wall > 0 and np.abs(last - res.rows[steps - 3 : steps, :26]).max() < 1e-12


def test_stage_timing_wraps_the_parts():
    """The bench times the parts from outside (the loop has no timing): each stage of a kinematic run is charged,
    the stages add up to the run's wall time, and the run is the same as an untimed one."""
    scn = tfservo.load_scenario(SCENARIOS / "fig5_pan_moving_target.yaml", ["duration=3", "recording.figure=false"])
    wall, (res, sim) = bench._timed_sim(scn)
    sec = sim.clock.seconds
    for stage in ("physics", "sensor", "estimation", "control", "bookkeeping"):
        assert sec[stage] > 0, stage
    assert sec["rendering"] == sec["detection"] == 0.0
    assert abs(sum(sec.values()) - wall) < 1e-9
    plain = tfservo.build(scn, log=lambda s: None).run()
    assert np.array_equal(res.trajectory.array(), plain.trajectory.array())
