"""The Recorder: one run to a Rerun ``.rrd`` file and/or a live viewer, drawn by the parts of this package.

Everything is logged on the ``sim_time`` timeline (seconds, a duration timeline). Per-step data (poses, time
series, detections) is buffered here and sent in column batches with ``send_columns`` (one call per entity per
batch, instead of one ``log`` per entity per step); camera images are JPEG-encoded on a worker thread and sent
as they come. The file is written to ``<out>.tmp`` and renamed onto ``out`` by ``close()``, so an interrupted
run never leaves a file that looks complete.

The drawing is delegated (entity layout and frames in each module's docstring): ``scene`` (``world/...``,
``plane/...``), ``camera_view`` (``world/robot/camera/image/...``), ``timeseries`` (``timeseries/...``),
``documents`` (``docs/...``, ``events``); ``blueprint`` is the layout the recording opens with.

Thread rule: every Rerun call is made on the caller's thread; the JPEG worker only encodes (see camera_view).
"""

from __future__ import annotations

import functools
import math
import os
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import rerun as rr

from tfservo.apps import style
from tfservo.apps.record.blueprint import default_blueprint
from tfservo.apps.record.camera_view import CameraFrame, CameraView
from tfservo.apps.record.common import StepRows, application_id, row_values
from tfservo.apps.record.documents import Documents, check_status
from tfservo.apps.record.scene import Scene
from tfservo.apps.record.timeseries import BOUND_CHECK, BOUND_IDEAL, BoundLine, TimeSeries
from tfservo.core.types import Intrinsics
from tfservo.laws import se2
from tfservo.laws.sensor import Geometry, phi_s, points_in_camera

# Rows buffered before a column batch is sent (file only / live viewer attached). A file gets one chunk per
# entity for runs up to 4096 steps (a 90 s run at 30 Hz is 2700): `rerun rrd optimize` finds little to merge.
_BATCH_FILE = 4096
# The norm plot's y range: 0 to this many times the largest bound it draws.
_NORM_HEADROOM = 1.25
_BATCH_LIVE = 15
#: Seconds the end of a run waits for its sinks to take everything sent: a file sink (a stalled disk), a live
#: viewer's gRPC sink (a viewer that went away mid-run is given up after this, the file still written whole).
FILE_FLUSH_S, LIVE_FLUSH_S = 120.0, 10.0


def verdict(metrics: Mapping[str, Any]) -> tuple[str, str]:
    """The final line of the Events log, (level, text): the run's error, or the checks' counts and verdict."""
    if metrics.get("error"):
        return "error", f"run failed: {metrics['error']}"
    checks = list(metrics.get("checks") or [])
    if not checks:
        return "info", "run finished (no checks)"
    st = [check_status(c) for c in checks]
    n_fail, n_ne = st.count("fail"), st.count("not_evaluated")
    text = f"run finished: {st.count('pass')} pass, {n_fail} FAIL, {n_ne} not evaluated"
    return ("warn" if n_fail else "info"), text + (" -- checks FAIL" if n_fail else " -- checks pass")


@dataclass(frozen=True)
class _Parts:
    """The stream of an open recording and the parts drawing into it."""

    rec: rr.RecordingStream
    scene: Scene
    camera: CameraView
    series: TimeSeries
    docs: Documents


class Recorder:
    """Records one run to a ``.rrd`` file and/or a live viewer; a cheap no-op when neither is asked for.

    ``out_path``: the final file (written to ``<out_path>.tmp`` until ``close``); ``spawn``: start a viewer,
    stream to it; ``connect``: a gRPC URL of a running viewer (``rerun+http://127.0.0.1:9876/proxy``).
    ``image_every``: log one camera image in this many ``log_camera`` calls (points are logged every call).
    ``camera_height`` [m]: height of the camera and target points in the 3D drawing (the model is planar).
    ``look_at`` (x, y) [m]: the world point the 3D view opens on (default: half way from F_r(0) to target).
    ``batch_rows``: steps buffered per column batch (default 4096 to a file, 15 with a live viewer).

    The recording's application id is ``tfservo-<scenario_name>`` (:func:`~tfservo.apps.record.common.application_id`),
    its recording id ``recording_id`` (default: a new random one per run). ``eps_f``, ``bound`` (the a-priori
    bound_ideal, None: unknown) and ``bound_check`` ((value, from t [s]) of the scenario's ``max_norm_g_after``
    check, None: none) are drawn dashed in the norm plot (units of ||g||) up to ``duration`` [s];
    ``segment_starts`` [s]: where the motion's c_r segments start (markers on the norm plot's time axis).
    """

    def __init__(
        self,
        out_path: Path | None,
        *,
        scenario_name: str,
        scenario_text: str,
        geom: Geometry,
        intr: Intrinsics,
        units: str,
        eps_f: float,
        bound: float | None,
        spawn: bool = False,
        connect: str | None = None,
        image_every: int = 1,
        camera_height: float = 0.3,
        jpeg_quality: int = 80,
        batch_rows: int | None = None,
        look_at: tuple[float, float] | None = None,
        bound_check: tuple[float, float] | None = None,
        duration: float | None = None,
        segment_starts: Sequence[float] = (),
        recording_id: str | None = None,
    ) -> None:
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.out_path = None if out_path is None else Path(out_path)
        self.tmp_path = None if self.out_path is None else self.out_path.with_name(self.out_path.name + ".tmp")
        self.enabled = self.out_path is not None or spawn or connect is not None
        self.closed = False
        live = spawn or connect is not None
        self._live = live
        #: why the live viewer missed the end of the stream (it went away mid-run), or None; the file is whole
        self.live_error: str | None = None
        self._batch_rows = batch_rows or (_BATCH_LIVE if live else _BATCH_FILE)
        self._rows: list[list[float]] = []  # unsent step rows (ROW_KEYS order)
        self._frames: list[CameraFrame] = []  # unsent camera points
        self._parts: _Parts | None = None  # None: disabled, or closed
        self._geom, self._intr = geom, intr
        self.application_id = application_id(scenario_name)
        self.recording_id = recording_id or uuid.uuid4().hex
        self._t_last = 0.0  # the latest step's sim time [s]
        if not self.enabled:
            return

        eps_f_, bound_ = float(eps_f), None if bound is None else float(bound)
        bounds = (
            [] if bound_ is None or not np.isfinite(bound_) else [BoundLine(BOUND_IDEAL, style.BOUND_IDEAL, bound_)]
        )
        if bound_check is not None and np.isfinite(bound_check[0]):
            bounds.append(BoundLine(BOUND_CHECK, style.BOUND_CHECK, float(bound_check[0]), float(bound_check[1])))
        self._bounds, self._eps_f = bounds, eps_f_
        duration_ = float(duration) if duration is not None else 0.0
        rec = rr.RecordingStream(self.application_id, recording_id=self.recording_id, send_properties=True)
        rec.set_log_time_enabled(False)  # sim_time is the only timeline: deterministic, smaller files
        if look_at is None:  # between the reference (g_or(0) = identity assumed) and the target g_tr^-1
            g_to = se2.inverse(np.asarray(geom.g_tr, dtype=float))
            look_at = (0.5 * float(g_to[0]), 0.5 * float(g_to[1]))
        self._blueprint = functools.partial(
            default_blueprint, units=units, width=intr.width, height=intr.height, look_at=look_at
        )
        blueprint = self._blueprint(norm_range=self._norm_range(duration_))
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if self.tmp_path is not None:
            self.tmp_path.parent.mkdir(parents=True, exist_ok=True)
            self.tmp_path.unlink(missing_ok=True)
            sinks.append(rr.FileSink(str(self.tmp_path)))
        if spawn:
            rr.spawn(connect=False, recording=rec)
            sinks.append(rr.GrpcSink())
        if connect is not None:
            if not spawn or connect != "rerun+http://127.0.0.1:9876/proxy":
                sinks.append(rr.GrpcSink(connect))
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        rec.send_recording_name(scenario_name)
        parts = _Parts(
            rec=rec,
            scene=Scene(rec, geom, intr, camera_height),
            camera=CameraView(rec, intr, image_every, jpeg_quality),
            series=TimeSeries(
                rec,
                eps_f_,
                bounds,
                duration=duration_,
                segment_starts=segment_starts,
                intr=intr if units == "pixels" else None,
            ),
            docs=Documents(rec),
        )
        self._parts = parts
        parts.scene.log_static()
        parts.camera.log_static()
        parts.series.log_static()
        values = {style.EPS_F.label: eps_f_} | {b.style.label: b.value for b in bounds}
        parts.docs.log_scenario(scenario_name, scenario_text, units=units, values=values)

    # ------------------------------------------------------------------------------------------- per step
    def log_step(self, row: Mapping[str, float]) -> None:
        """Buffer one control step (a trajectory.csv row, see ROW_KEYS); sent in column batches."""
        if self._parts is None:
            return
        self._rows.append(row_values(row))
        if len(self._rows) >= self._batch_rows:
            self._flush_rows(self._parts)

    def log_camera(
        self,
        t: float,
        image: np.ndarray | None,
        detected_px: np.ndarray | None,
        true_px: np.ndarray | None,
        valid: np.ndarray,
    ) -> None:
        """One camera frame at ``t`` [s]: image HxWx3 uint8 RGB or None (kinematic: the drawn image plane stands
        for it), detected pixels and the exact projection of the true markers ``true_px`` (None: unknown), (u, v)
        of L, M, R, shape (3, 2), ``valid`` (3,) bool for the detections. The points the estimate predicts are
        drawn from the step rows (ĝ, xi)."""
        if self._parts is None:
            return
        self._frames.append(CameraFrame.of(t, detected_px, true_px, valid))
        self._parts.camera.log_image(t, image)
        if len(self._frames) >= 4 * self._batch_rows:  # frames without steps (normally sent with the steps)
            self._flush_camera(self._parts)

    def log_event(self, t: float, level: str, text: str) -> None:
        """A text-log event at ``t`` [s] (target lost, saturation, calibration); level info, warn, error."""
        if self._parts is None:
            return
        self._parts.docs.log_event(t, level, text)

    # ------------------------------------------------------------------------------------------- flushing
    def _flush_rows(self, parts: _Parts) -> None:
        if not self._rows:
            return
        rows = StepRows(np.array(self._rows))
        self._rows.clear()
        self._t_last = float(rows.t[-1])
        parts.scene.log_steps(rows)
        parts.series.log_steps(rows)
        predicted = self._predicted_px(rows)
        parts.camera.log_predicted(rows.t, predicted)
        # The frames so far (a frame is logged before its step): each with the prediction of its step, for the
        # readout; then sent with these steps.
        if self._frames:
            ft = np.array([f.t for f in self._frames])
            k = np.clip(np.searchsorted(rows.t, ft - 1e-9), 0, len(rows) - 1)
            same = np.abs(rows.t[k] - ft) <= 1e-9
            pairs = zip(self._frames, k, same, strict=True)
            self._frames = [f.with_predicted(predicted[j]) if ok else f for f, j, ok in pairs]
            self._flush_camera(parts)

    def _norm_range(self, t_end: float, extra: float | None = None) -> tuple[float, float]:
        """The norm plot's y range: 0 to :data:`_NORM_HEADROOM` x the largest bound drawn on a run ending at
        ``t_end`` [s] (a bound starting later is not drawn), ``extra`` (units of ||g||) included."""
        horizon = t_end if t_end > 0 else math.inf  # unknown length: every bound
        drawn = [self._eps_f, *(b.value for b in self._bounds if b.t0 < horizon), *([extra] if extra else [])]
        return 0.0, _NORM_HEADROOM * max(drawn)

    def _predicted_px(self, rows: StepRows) -> np.ndarray:
        """Where the estimate ĝ puts L, M, R in the image: u = c_x - f_x phi_s(ĝ, xi) (section IV-A), v = c_y
        (the model is planar), shape (n, 3, 2) [px]; NaN for a point behind the camera."""
        ghat, xi = rows.pose("ghat"), rows["xi"]
        g_ts = self._geom.g_ts(ghat, xi)
        front = points_in_camera(g_ts, self._geom.points_t)[..., 0] > 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.asarray(self._intr.to_pixels(phi_s(ghat, xi, self._geom)), dtype=float)
        px = np.stack([u, np.full_like(u, self._intr.cy)], -1)
        px[~front] = np.nan
        return px

    def _flush_camera(self, parts: _Parts) -> None:
        parts.camera.log_points(self._frames)
        self._frames.clear()

    def _drain(self, parts: _Parts) -> None:
        self._flush_rows(parts)
        self._flush_camera(parts)
        parts.camera.drain()

    # ---------------------------------------------------------------------------------------------- close
    def close(self, metrics: Mapping[str, Any]) -> Path | None:
        """Send everything buffered, log the metrics document, finish the file, rename it onto ``out_path``.

        Returns the path written (None when nothing is written). A second call does nothing."""
        parts = self._parts
        if parts is None or self.closed:
            return None
        self.closed = True
        try:
            self._drain(parts)
            t_end = metrics.get("sim_s")
            t_end = float(t_end) if isinstance(t_end, (int, float)) else self._t_last
            parts.series.finish(t_end)
            g1 = metrics.get("predicted_bound")
            parts.series.log_gamma1_bound(g1, t_end)
            # The layout again, its norm plot's range now knowing the run's length and the observed-gamma1 bound:
            # the viewer opens a file with the last default layout it holds.
            g1_ = float(g1) if isinstance(g1, (int, float)) and np.isfinite(g1) and t_end > 0 else None
            final = self._blueprint(norm_range=self._norm_range(t_end, g1_))
            parts.rec.send_blueprint(final, make_active=False, make_default=True)
            parts.scene.log_final()
            level, text = verdict(metrics)
            parts.docs.log_event(t_end, level, text)
            parts.docs.log_checks(t_end, list(metrics.get("checks") or []))
            ids = {"application id": self.application_id, "recording id": self.recording_id}
            parts.docs.log_metrics(metrics, ids=ids)
        finally:
            self._shutdown(parts)
        if self.tmp_path is not None and self.out_path is not None:
            os.replace(self.tmp_path, self.out_path)  # atomic on one file system
            return self.out_path
        return None

    def abort(self, reason: str = "interrupted") -> None:
        """Stop recording without producing ``out_path``: the partial data stays in ``tmp_path``."""
        parts = self._parts
        if parts is None or self.closed:
            return
        self.closed = True
        try:
            self._drain(parts)
            parts.series.finish(self._t_last)
            parts.docs.log_stopped(reason)
        finally:
            self._shutdown(parts)

    def _shutdown(self, parts: _Parts) -> None:
        parts.camera.shutdown()
        self._parts = None
        try:
            # raise rather than hang if a sink stalls; a viewer that went away mid-run stalls its gRPC sink, and
            # then only LIVE_FLUSH_S is waited for it: the file sink is written all the same
            parts.rec.flush(timeout_sec=LIVE_FLUSH_S if self._live else FILE_FLUSH_S)
        except RuntimeError as e:
            if not self._live:
                raise
            self.live_error = f"the viewer did not take the end of the recording ({e})"
        finally:
            parts.rec.disconnect()  # closes the file sink (footer written)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None:
            self.abort(f"interrupted ({exc_type.__name__})")
