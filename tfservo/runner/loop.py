"""The control step, written once on lanes: a single run (:class:`tfservo.Simulation`) and a batch of N runs
(:func:`tfservo.runner.batch.run_batch`) are both this :class:`Loop`.

A lane is one run; the loop's state is Python floats (:data:`tfservo.laws.kernels.SCALAR`, one run) or (N,) arrays
(:data:`tfservo.laws.kernels.VECTOR`, a batch), and the parts are called through their lane methods
(:mod:`tfservo.parts.lanes`). At the control rate, at t = i dt:

1. a camera frame when one is due (every ``camera_period_s``): the camera's signal, through the faults it
   carries; a frame with three valid points is taken (low-passed, section VI) and held, else the last valid
   signal is held and the target is *lost* (a run without a first whole frame, or lost longer than
   ``camera.max_lost_s``, fails);
2. the estimate g_hat (eq. 15 model-free, eq. 14 model-based, or the truth for an oracle); a failed estimate, or
   a lost target under ``on_lost: hold`` / ``stop``, keeps the last one;
3. the command (v1, v2) of eqs. (12), (13), (16) (feed-forward c_r when ``controller.feedforward``), saturated by
   one factor; under ``on_lost: stop`` the platform stops (alpha and z_hat held);
4. the pan rate v_xi of eq. (23), or the ``stop`` search toward the side the target was last seen;
5. the row of the trajectory (:data:`tfservo.runner.trajectory.COLUMNS`); a non-finite row fails the run after
   it is recorded; then the world advances dt.

A failure raises :class:`RunFailed` on one lane; on N lanes the member stops (``errors[k]``, ``alive[k]``).
Events (saturation, target lost/found, failed estimates, c_r segments) go to ``event`` when one is given.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from tfservo.laws import kernels
from tfservo.parts import lanes
from tfservo.parts.faults import last_side

#: Saturation start / stop events logged per run; a controller that keeps switching gets one line saying so.
MAX_SATURATION_EVENTS = 20
#: Target lost / found events logged per run (frame drop-outs make many); then one line saying so.
MAX_LOSS_EVENTS = 20

Event = Callable[[float, str, str], None]


class RunFailed(RuntimeError):
    """The run itself failed (target lost too long, non-finite state); the outputs so far are kept."""


class Loop:
    """The control step of one run (``n`` None: floats) or of ``n`` runs at once ((n,) arrays), over lane parts.

    ``world`` is what the camera is handed (the world object), ``world_lanes`` its lane form for the poses and
    the integration (default: :func:`tfservo.parts.lanes.world_lanes`); ``camera``, ``estimator``,
    ``controller``, ``pan`` have lane methods (:mod:`tfservo.parts.lanes`; ``oracle``: the estimator is handed
    the true g). ``on_lost`` is ``fail`` | ``hold`` | ``stop`` with the
    ``search_rate`` [rad/s] of ``stop`` and the principal column ``cx`` [px]; ``lowpass`` a
    :class:`tfservo.parts.camera.LowPass` or None. ``on_frame(t, frame)`` is called with each frame (a single
    run's observers), ``event(t, level, text)`` with each event; ``segments`` are the (t0, text) of the c_r
    segments to announce.
    """

    def __init__(
        self,
        *,
        world: Any,
        world_lanes: Any = None,
        camera: Any,
        estimator: Any,
        controller: Any,
        pan: Any,
        motion: Any,
        dt: float,
        n_steps: int,
        camera_period_s: float,
        max_lost_s: float,
        feedforward: bool,
        oracle: bool = False,
        lowpass: Any = None,
        on_lost: str = "fail",
        search_rate: float = 0.0,
        cx: float = 0.0,
        n: int | None = None,
        event: Event | None = None,
        on_frame: Callable[[float, lanes.Frame], None] | None = None,
        segments: Sequence[tuple[float, str]] = (),
    ) -> None:
        self.o = kernels.SCALAR if n is None else kernels.VECTOR
        self.world, self.camera, self.estimator = world, camera, estimator
        self.wl = world_lanes if world_lanes is not None else lanes.world_lanes(world)
        self.controller, self.pan, self.motion = controller, pan, motion
        self.dt, self.n_steps, self.cam_period = dt, n_steps, camera_period_s
        self.max_lost_s, self.feedforward, self.oracle, self.lowpass = max_lost_s, feedforward, oracle, lowpass
        self.holds, self.stops = on_lost in ("hold", "stop"), on_lost == "stop"
        self.search_rate, self.cx = search_rate, cx
        self.event, self.on_frame = event, on_frame
        self._segments = list(segments)

        def full(v: Any, dtype: Any = float) -> Any:
            return v if n is None else np.full(n, v, dtype=dtype)

        self.n = n
        self.alive: Any = full(True, bool)
        self.errors: list[str | None] = [None] * (n or 1)
        self.g_hat: Any = (full(0.0), full(0.0), full(0.0))  # the last estimate (held)
        self.z_hat: Any = (full(0.0), full(0.0), full(0.0))  # the last command's z_hat and alpha (held by stop)
        self.alpha: Any = full(0.0)
        self.s_held: list[Any] = [full(math.nan)] * 3  # the last valid (filtered) signal
        self.has_s: Any = full(False, bool)
        self.last_valid_t: Any = full(0.0)
        self.n_valid: Any = full(3, np.int64)
        self.lost: Any = full(False, bool)  # the latest frame had fewer than three valid points
        self.side: Any = full(1.0)  # +1: the target was last seen left of the image centre, -1 right
        self.lost_frames: Any = full(0, np.int64)
        self.saturated_steps: Any = full(0, np.int64)
        self.estimator_failures: Any = full(0, np.int64)
        self.next_frame_t = 0.0
        self._saturated = False
        self._saturation_changes = 0
        self._lost_since: float | None = None
        self._loss_changes = 0

    # ------------------------------------------------------------------------------------------------ step
    def compute(self, i: int) -> tuple[tuple[Any, ...], lanes.Frame | None, Any]:
        """Step i (t = i dt) up to its row: frame, estimate, command, pan. Returns (row, frame or None,
        saturated); :meth:`advance` ends the step."""
        o, dt = self.o, self.dt
        t = i * dt
        g_or, g_om, xi, g = self.wl.lane_pose()  # g = g_or^-1 g_om, the tracking error g_rm
        frame = None
        if t >= self.next_frame_t - 1e-9:  # a camera frame (the camera is sampled at camera.rate_hz)
            self.next_frame_t += self.cam_period
            frame = self._frame(t)
        s = self.s_held
        alive = self.alive
        holds, stops = self.holds, self.stops
        hold = stop = run = False  # on_lost: hold, stop keep the last estimate where the target is lost
        if holds:
            hold = self.lost
            stop = hold if stops else False
            run = lanes.lnot(o, stop)

        # estimate: eq. (15) or (14), or the truth for an oracle
        g_hat = self.g_hat
        if self.oracle:
            g_hat = lanes.select(o, hold, g_hat, g)
        else:
            active = alive & lanes.lnot(o, hold) if holds else alive
            if active is True or o.any(active):
                g_new, ok = self.estimator.lane_estimate(s, xi, active)
                if ok is True and active is True:  # one run (or all) estimated: nothing to hold
                    g_hat = g_new
                else:
                    g_hat = lanes.select(o, active & ok, g_new, g_hat)
                failed = False if ok is True else active & lanes.lnot(o, ok)
                if failed is not False and o.any(failed):
                    self.estimator_failures = self.estimator_failures + failed
                    if self.event is not None:
                        self.event(t, "warn", f"{self.estimator.failure}; holding the last estimate")
        self.g_hat = g_hat
        segs = self._segments
        if segs and segs[0][0] <= t + 1e-9 and self.event is not None:  # a c_r segment starts
            self._segment_events(t)

        # command: eqs. (12), (13), (16), saturated; stop: the platform stops, alpha and z_hat held
        c_r = None
        if self.feedforward:
            c = self.motion.c_r(t)
            c_r = (float(c[0]), float(c[1]), float(c[2]))
        v1, v2, z, alpha, sat = self.controller.lane_step(g_hat, c_r, dt, run if holds else True)
        if stops and o.any(stop):
            v1, v2 = o.where(stop, 0.0, v1), o.where(stop, 0.0, v2)
            z, alpha = lanes.select(o, stop, self.z_hat, z), o.where(stop, self.alpha, alpha)
            sat = sat & lanes.lnot(o, stop)
        self.z_hat, self.alpha = z, alpha
        if sat is not False:  # adding False (nothing saturated) changes no count
            self.saturated_steps = self.saturated_steps + (alive & sat)
        if self.event is not None and sat != self._saturated:
            self._saturation_event(t, sat)

        # pan: eq. (23); stop: the search toward the side the target was last seen
        v_xi = self.pan.lane_step(s, xi, v2)
        if stops and o.any(stop):
            v_xi = o.where(stop, self.side * self.search_rate, v_xi)
        self._cmd = (v1, v2, v_xi)

        norm = kernels.norm
        est_error = norm(o, kernels.compose(o, g, kernels.inverse(o, g_hat)))
        row = (
            t,
            *g,
            *g_hat,
            *z,
            norm(o, g),
            norm(o, z),
            alpha,
            xi,
            v1,
            v2,
            v_xi,
            *s,
            *g_om,
            *g_or,
            est_error,
            self.n_valid * 1.0,
        )  # fmt: skip  (COLUMNS order)
        return row, frame, sat

    def advance(self, i: int, row: Sequence[Any]) -> None:
        """End step i: a non-finite row fails its run (after it was recorded); the world advances dt."""
        o = self.o
        finite = o.isfinite(sum(row))  # NaN or inf anywhere: not finite
        if finite is not True and o.any(bad := lanes.lnot(o, finite)):
            self._fail(bad, f"non-finite state at t = {row[0]:.3f} s")
        if i < self.n_steps:
            v1, v2, v_xi = self._cmd
            self.wl.lane_advance(v1, v2, v_xi, self.dt)

    def _frame(self, t: float) -> lanes.Frame:
        o = self.o
        fr = self.camera.lane_frame(self.world)
        valid = fr.valid
        ok0, ok1, ok2 = valid
        self.n_valid = n_valid = 0 + ok0 + ok1 + ok2  # a count (numpy adds bools as "or")
        if self.on_frame is not None:
            self.on_frame(t, fr)
        if self.stops:
            self.side = last_side(o, fr.u, valid, self.cx, self.side)
        all_ok = ok0 & ok1 & ok2
        s_new = fr.s
        if all_ok is True and self.lowpass is None:  # one run, a whole frame: taken, nothing lost
            self.lost = False
            self.s_held = s_new
            self.last_valid_t = t
            self.has_s = True
            if self._lost_since is not None and self.event is not None:  # found again
                self._loss_events(t, all_ok, n_valid)
            return fr
        self.lost = lost = lanes.lnot(o, all_ok)
        if self.lowpass is not None:  # section VI's low-pass, on the whole frames only
            dt = o.where(self.has_s, t - self.last_valid_t, 0.0)
            self.s_held = self.lowpass.lanes(o, s_new, dt, all_ok, lanes.lnot(o, self.has_s), self.s_held)
        elif o is kernels.SCALAR:
            if all_ok:
                self.s_held = s_new
        else:
            self.s_held = [np.where(all_ok, s_new[j], self.s_held[j]) for j in range(3)]
        self.last_valid_t = t if all_ok is True else o.where(all_ok, t, self.last_valid_t)
        self.has_s = self.has_s | all_ok
        if self.event is not None and (self._lost_since is None) != all_ok:  # lost, or found again
            self._loss_events(t, all_ok, n_valid)

        if lost is not False and o.any(lost):
            self.lost_frames = self.lost_frames + (self.alive & lost)
            never = self.alive & lanes.lnot(o, self.has_s)
            if o.any(never):

                def n_valid_k(k: int) -> int:
                    return int(n_valid if o is kernels.SCALAR else n_valid[k])

                self._fail(
                    never, lambda k: f"target not fully visible in the first camera frame ({n_valid_k(k)}/3 points)"
                )  # noqa: E501
            too_long = self.alive & lost & (t - self.last_valid_t > self.max_lost_s)
            if o.any(too_long):
                m = self.max_lost_s
                self._fail(too_long, f"target lost for more than camera.max_lost_s = {m} s at t = {t:.2f} s")
        return fr

    def _fail(self, mask: Any, why: str | Callable[[int], str]) -> None:
        """The runs of ``mask`` fail: one lane raises :class:`RunFailed`; of N, each stops with its reason."""
        if self.o is kernels.SCALAR:
            raise RunFailed(why if isinstance(why, str) else why(0))
        for k in np.flatnonzero(mask & self.alive).tolist():
            self.errors[k] = why if isinstance(why, str) else why(k)
        self.alive = self.alive & ~mask

    # ---------------------------------------------------------------------------------------------- events
    def _segment_events(self, t: float) -> None:
        assert self.event is not None
        while self._segments and self._segments[0][0] <= t + 1e-9:
            t0, text = self._segments.pop(0)
            if t0 > 0.0:  # the first segment is the scenario's start, no change
                self.event(t, "info", f"c_r segment from t = {t0:g} s: {text}")

    def _saturation_event(self, t: float, sat: bool) -> None:
        assert self.event is not None
        self._saturated = sat
        self._saturation_changes += 1
        if self._saturation_changes <= MAX_SATURATION_EVENTS:
            self.event(t, "warn" if sat else "info", f"velocity saturation {'starts' if sat else 'ends'}")
        elif self._saturation_changes == MAX_SATURATION_EVENTS + 1:
            self.event(t, "info", "velocity saturation keeps switching: further changes not logged")

    def _loss_events(self, t: float, all_ok: bool, n_valid: int) -> None:
        if all_ok and self._lost_since is not None:
            self._loss_event(t, f"target found again (3/3 points valid) after {t - self._lost_since:.2f} s")
            self._lost_since = None
        elif not all_ok and self._lost_since is None:
            self._lost_since = t
            self._loss_event(t, f"target lost ({n_valid}/3 points valid)", "warn")

    def _loss_event(self, t: float, text: str, level: str = "info") -> None:
        """A target lost / found event, the first :data:`MAX_LOSS_EVENTS` of them, then one saying so."""
        assert self.event is not None
        self._loss_changes += 1
        if self._loss_changes <= MAX_LOSS_EVENTS:
            self.event(t, level, text)
        elif self._loss_changes == MAX_LOSS_EVENTS + 1:
            self.event(t, "info", "target keeps being lost and found: further changes not logged (detections_lost)")
