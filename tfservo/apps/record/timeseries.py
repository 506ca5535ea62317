"""The time series of a recording: scalar lines over ``sim_time`` [s], one entity per line.

Entity layout (the values are trajectory.csv columns, docs/formats.rst; poses in the paper's frames). Names, colours
and dashes of whatever figure.png also draws come from :mod:`tfservo.apps.style`:

- ``timeseries/norm/g``, ``.../zhat``      ||g||, ||zhat|| = sqrt(x^2 + y^2 + theta^2) (se2.norm)
- ``timeseries/norm/eps_f``                eps_f, the transverse function's size (Prop. III.1), dashed
- ``timeseries/norm/bound_ideal``          the a-priori ideal-case bound eps_f + ||c_r||max ∫||e^{Ks}||ds, dashed
  (when known)
- ``timeseries/norm/bound_check``          the bound the scenario's ``max_norm_g_after`` check uses, dashed, from
  the check's start time (when the scenario has one)
- ``timeseries/norm/bound_gamma1``         Prop. IV.1's bound with the observed gamma1, dashed, logged at the end
- ``timeseries/norm/segments``             a marker at ||g|| = 0 where each c_r segment of the motion starts
- ``timeseries/inputs/v1``, ``v2``, ``v_xi``  v1 [m/s], v2 [rad/s], v_xi [rad/s] (eqs. 12, 13, 23)
- ``timeseries/pan/xi``, ``.../s2``        the pan angle xi [rad] and s_2 = m of the middle point, metric (Y/X),
  which the pan law (eq. 23) drives to 0
- ``timeseries/alpha/sin``, ``.../cos``    sin alpha, cos alpha: the transverse function's angle, without the
  wrap-around saw teeth of alpha itself
- ``timeseries/est_error``                 ||g ghat^-1||, the estimation error
- ``timeseries/signal/l``, ``m``, ``r``     the signal s, in the scenario's units (metric or pixels)

Each line's style (SeriesLines / SeriesPoints: name, colour, width) is static; its values are sent in column
batches. Dashed lines are NaN-broken (:func:`tfservo.apps.record.common.dashed`). The bounds and segment markers known
before the run are sent as the run reaches their times, so a run stopped early ends its time axis where it stopped.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from tfservo.apps import style
from tfservo.apps.record.common import C_POINTS, Color, StepRows, dashed, time_index
from tfservo.core.types import Intrinsics

#: The norm plot's origin (the default blueprint shows it twice: near the bounds, and over its whole range).
NORM = "timeseries/norm"
EPS_F = f"{NORM}/eps_f"
BOUND_IDEAL = f"{NORM}/bound_ideal"
BOUND_CHECK = f"{NORM}/bound_check"
BOUND_G1 = f"{NORM}/bound_gamma1"
SEGMENTS = f"{NORM}/segments"


#: A line's values from a batch of rows (and the pinhole, for the signal in pixels), shape (n,).
_Values = Callable[[StepRows, Intrinsics | None], np.ndarray]


def _rows_key(key: str) -> _Values:
    return lambda rows, _intr: rows[key]


def _s2_metric(rows: StepRows, intr: Intrinsics | None) -> np.ndarray:
    """s_2 = m in metric units: as recorded for a metric signal, (c_x - u) / f_x for pixels (docs/design.rst)."""
    m = rows["s_m"]
    return m if intr is None else np.asarray(intr.to_metric(m), dtype=float)


# entity -> (value of a batch of rows, series name, colour, width)
_SERIES: dict[str, tuple[_Values, str, Color, float]] = {
    f"{NORM}/g": (_rows_key("norm_g"), style.NORM_G.label, style.NORM_G.rgb, 2.0),
    f"{NORM}/zhat": (_rows_key("norm_zhat"), style.NORM_ZHAT.label, style.NORM_ZHAT.rgb, 2.0),
    "timeseries/inputs/v1": (_rows_key("v1"), "v1 [m/s]", (0, 150, 230), 1.5),
    "timeseries/inputs/v2": (_rows_key("v2"), "v2 [rad/s]", (230, 120, 0), 1.5),
    "timeseries/inputs/v_xi": (_rows_key("v_xi"), "v_ξ [rad/s]", (170, 60, 230), 1.5),
    "timeseries/pan/xi": (_rows_key("xi"), style.XI.label + " [rad]", style.XI.rgb, 1.5),
    "timeseries/pan/s2": (_s2_metric, style.S_M.label + ", Y/X", style.S_M.rgb, 1.5),
    "timeseries/alpha/sin": (lambda rows, _i: np.sin(rows["alpha"]), "sin α", (40, 160, 90), 1.5),
    "timeseries/alpha/cos": (lambda rows, _i: np.cos(rows["alpha"]), "cos α", (200, 90, 40), 1.5),
    "timeseries/est_error": (_rows_key("est_error"), "‖g ĝ⁻¹‖", (210, 60, 60), 1.5),
    "timeseries/signal/l": (_rows_key("s_l"), "l", C_POINTS[0], 1.5),
    "timeseries/signal/m": (_rows_key("s_m"), "m", C_POINTS[1], 1.5),
    "timeseries/signal/r": (_rows_key("s_r"), "r", C_POINTS[2], 1.5),
}


@dataclass(frozen=True)
class BoundLine:
    """A constant bound on ||g|| drawn dashed in the norm plot: ``entity``, its :class:`tfservo.apps.style.Style`,
    ``value`` (units of ||g||), from ``t0`` [s] to the end of the run."""

    entity: str
    style: style.Style
    value: float
    t0: float = 0.0


class TimeSeries:
    """The scalar lines: per-step values from the rows; the bounds and segment markers known before the run.

    ``eps_f``: the transverse function's size; ``bounds``: further dashed lines on ||g||; ``duration`` [s]: how
    far the constant lines go; ``segment_starts`` [s]: where the motion's c_r segments start (markers);
    ``intr``: the pinhole, for s_2 in metric units when the signal is in pixels (None: the signal is metric).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        eps_f: float,
        bounds: Sequence[BoundLine] = (),
        *,
        duration: float,
        segment_starts: Sequence[float] = (),
        intr: Intrinsics | None = None,
    ) -> None:
        self._rec, self._intr = rec, intr
        self._duration = float(duration)
        self._dash_s = max(self._duration / 90.0, 1e-3)  # ~45 dashes over the run, whatever its length
        self._lines = (BoundLine(EPS_F, style.EPS_F, float(eps_f)), *bounds)
        # What is known before the run, sent as the run reaches it (an interrupted run's time axis ends where it
        # stopped): entity -> (times [s], values) not sent yet.
        self._ahead: dict[str, tuple[np.ndarray, np.ndarray]] = {
            line.entity: self._samples(line.style, line.value, line.t0, self._duration) for line in self._lines
        }
        self._last_sent: dict[str, float] = {}  # entity -> the latest value sent of what was known ahead
        if len(segment_starts):
            self._ahead[SEGMENTS] = (np.asarray(segment_starts, dtype=float), np.zeros(len(segment_starts)))

    def log_static(self) -> None:
        """The lines' names, colours and widths, the bounds' and the segment markers' (static)."""
        for path, (_, name, color, width) in _SERIES.items():
            self._style(path, name, color, width)
        for line in self._lines:
            self._style(line.entity, line.style.label, line.style.rgb, 1.5)
        if SEGMENTS in self._ahead:
            self._rec.log(
                SEGMENTS,
                rr.SeriesPoints(names="c_r segment starts", colors=[style.REFERENCE.rgb], markers="up", marker_sizes=5),
                static=True,
            )

    def log_steps(self, rows: StepRows) -> None:
        """A batch of steps: each line's values; the bounds and segment markers up to the batch's last step."""
        idx = rows.index()
        for path, (value, _, _, _) in _SERIES.items():
            self._send(path, idx, value(rows, self._intr))
        if len(rows):
            self._release(float(rows.t[-1]))

    def finish(self, t_end: float) -> None:
        """The end of the run at ``t_end`` [s]: the bounds up to there (a dash cut there ends there), the rest
        of what was known ahead dropped."""
        self._release(float(t_end), cut=True)
        self._ahead.clear()

    def log_gamma1_bound(self, bound: float | None, t_end: float | None) -> None:
        """Proposition IV.1's bound with the run's observed gamma1, known only at the end: a dashed line at
        ``bound`` (units of ||g||) from 0 to ``t_end`` [s]. Nothing when either is missing or ``t_end`` is 0."""
        if bound is None or not t_end or not np.isfinite(bound):
            return
        self._style(BOUND_G1, style.BOUND_OBSERVED_G1.label, style.BOUND_OBSERVED_G1.rgb, 1.5)
        t, v = self._samples(style.BOUND_OBSERVED_G1, float(bound), 0.0, float(t_end))
        if len(t):
            self._send(BOUND_G1, time_index(t), v)

    def _samples(self, st: style.Style, value: float, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """A constant line's samples over [t0, t1] [s]: dashed (NaN-broken) when its style is."""
        if st.dashed:
            return dashed(t0, t1, value, self._dash_s)
        return (np.array([t0, t1]), np.array([value, value])) if t1 > t0 else (np.zeros(0), np.zeros(0))

    def _release(self, t_hi: float, cut: bool = False) -> None:
        """Send what is known ahead up to ``t_hi`` [s]; with ``cut``, a dash running past ``t_hi`` ends there."""
        for path, (t, v) in list(self._ahead.items()):
            n = int(np.searchsorted(t, t_hi + 1e-9, side="right"))
            t_out, v_out = t[:n], v[:n]
            last = float(v_out[-1]) if n else self._last_sent.get(path, np.nan)  # the latest value sent
            inside_dash = n < len(t) and np.isfinite(last) and np.isfinite(v[n]) and (not n or t[n - 1] < t_hi)
            if cut and path != SEGMENTS and inside_dash:
                t_out, v_out = np.append(t_out, t_hi), np.append(v_out, last)  # inside a dash: it ends at t_hi
            if len(t_out):
                self._send(path, time_index(t_out), v_out)
                self._last_sent[path] = float(v_out[-1])
            self._ahead[path] = (t[n:], v[n:])

    def _style(self, path: str, name: str, color: Color, width: float) -> None:
        self._rec.log(path, rr.SeriesLines(names=name, colors=[color], widths=width), static=True)

    def _send(self, path: str, idx: list[rr.TimeColumn], values: np.ndarray | list[float]) -> None:
        self._rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))
