"""Target motions: the reference's body velocity c_r(t) = (v_x, v_y, omega) in F_r (docs/design.rst), and its integral.

The reference frame F_r moves as d/dt g_or = X(g_or) c_r(t), and the target rigidly with it (g_tr constant). Every
motion implements the :class:`tfservo.core.interfaces.Motion` protocol:

- :class:`SegmentsMotion` (``kind: segments``, or a plain list of ``{until, c_r}``): piecewise-constant c_r,
  integrated exactly (g_or(t + dt) = g_or(t) prod exp(dt_i c_r,i), split at the segment boundaries);
- :class:`FunctionMotion`: any c_r(t), integrated with the Lie-group midpoint rule
  g <- g exp(h c_r(t + h / 2)) on sub-steps h <= ``max_step_s`` (second order: the error over a run is
  O(h^2); 5 ms gives ~1e-5 relative on the shipped speeds);
- :func:`expression_motion` (``kind: expression``): a FunctionMotion whose c_r components are expressions of
  ``t`` (tfservo.laws.expr, no eval);
- :func:`csv_motion` (``kind: csv``): c_r sampled in a CSV file with columns ``t, vx, vy, omega``, held
  (piecewise-constant, exact) or linearly interpolated between rows.

After its script a motion is still (c_r = 0). ``cr_max`` is ||c_r||_max of Proposition IV.1 over [0, duration]:
exact for piecewise-constant motions, sampled (``CR_MAX_SAMPLES`` points, or the sub-step grid where finer) otherwise.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from tfservo.core.inputs import InputFileError, read_regular, shown
from tfservo.core.types import Segment, Vec3
from tfservo.laws import expr, kernels

#: Points on [0, duration] where a non-piecewise-constant c_r is sampled for ||c_r||_max.
CR_MAX_SAMPLES = 20001
#: Default sub-step of FunctionMotion's midpoint integration [s].
DEFAULT_MAX_STEP_S = 0.005


def _cover(segs: Sequence[Segment], duration: float) -> tuple[Segment, ...]:
    """The segments clipped to [0, duration], with a still segment appended up to ``duration``."""
    out = [Segment(s.t0, min(s.t1, duration), s.c_r, s.label) for s in segs if s.t0 < duration]
    t_end = out[-1].t1 if out else 0.0
    if t_end < duration:
        out.append(Segment(t_end, duration, (0.0, 0.0, 0.0)))
    return tuple(out)


@dataclass(frozen=True)
class SegmentsMotion:
    """Piecewise-constant c_r(t): the segments of ``script`` cover [0, t_end) in order; after the last one c_r = 0."""

    script: tuple[Segment, ...] = ()  #: the segments, contiguous from t = 0

    @classmethod
    def from_untils(cls, items: Sequence[tuple[float, Sequence[float]]]) -> SegmentsMotion:
        """From ``[(until, c_r), ...]`` with increasing ``until`` [s] (the scenario's list form)."""
        segs, t0 = [], 0.0
        for until, c_r in items:
            c = tuple(float(v) for v in c_r)
            if len(c) != 3:
                raise ValueError(f"c_r has 3 components (vx, vy, omega), got {len(c)}")
            if not float(until) > t0:
                raise ValueError(f"segment ends must increase, got {until} after {t0}")
            segs.append(Segment(t0, float(until), (c[0], c[1], c[2])))
            t0 = float(until)
        return cls(tuple(segs))

    def c_r(self, t: float) -> np.ndarray:
        """c_r(t) [m/s, m/s, rad/s] in F_r."""
        s = self._at(t)
        return np.zeros(3) if s is None else np.asarray(s.c_r, dtype=float)

    @cached_property
    def _starts(self) -> tuple[float, ...] | None:
        """The segments' starts when strictly increasing (a bisection finds t's segment), else None."""
        starts = tuple(s.t0 for s in self.script)
        return starts if all(a < b for a, b in zip(starts, starts[1:], strict=False)) else None

    def _at(self, t: float) -> Segment | None:
        """The first segment with t0 <= t < t1 (by bisection: a CSV motion has thousands), or None."""
        if self._starts is None:
            return next((s for s in self.script if s.t0 <= t < s.t1), None)
        i = bisect.bisect_right(self._starts, t) - 1
        return self.script[i] if i >= 0 and t < self.script[i].t1 else None

    def breakpoints(self) -> list[float]:
        """The segment boundaries [s], sorted."""
        return list(self._breaks)

    @cached_property
    def _breaks(self) -> tuple[float, ...]:
        return tuple(sorted({s.t0 for s in self.script} | {s.t1 for s in self.script}))

    def is_still(self) -> bool:
        """True when c_r = 0 at all times."""
        return all(not any(s.c_r or ()) for s in self.script)

    def cr_max(self, duration: float = math.inf) -> float:
        """||c_r||_max over [0, duration] (Proposition IV.1), the Euclidean norm of docs/design.rst: the largest of the
        segments starting before ``duration`` (one starting at it never acts on the run, as in :meth:`segments`)."""
        return max([float(np.linalg.norm(s.c_r or (0.0, 0.0, 0.0))) for s in self.script if s.t0 < duration] + [0.0])

    def segments(self, duration: float) -> tuple[Segment, ...]:
        """The script on [0, duration], ending with a still segment where it ends before ``duration``."""
        return _cover(self.script, duration)

    def integrate(self, g_or: np.ndarray, t: float, dt: float) -> np.ndarray:
        """Exact g_or(t + dt) = g_or(t) prod exp(dt_i c_r,i), splitting at segment boundaries (g_or itself from
        the script's end on)."""
        if not self.script or t >= self.script[-1].t1:
            return g_or  # still: nothing to integrate
        o = kernels.SCALAR
        g = (float(g_or[0]), float(g_or[1]), float(g_or[2]))
        br = self._breaks  # sorted: the breaks inside (t, t + dt) by bisection
        cuts = [t, *br[bisect.bisect_right(br, t) : bisect.bisect_left(br, t + dt)], t + dt]
        for ta, tb in zip(cuts[:-1], cuts[1:], strict=True):
            h, c = tb - ta, self._c_r_tuple(0.5 * (ta + tb))
            g = kernels.compose(o, g, kernels.exp(o, h * c[0], h * c[1], h * c[2]))
        return np.array(g)

    def _c_r_tuple(self, t: float) -> Vec3:
        s = self._at(t)
        return (0.0, 0.0, 0.0) if s is None else (s.c_r or (0.0, 0.0, 0.0))


#: The motion of a target that holds still (calibration, fixed-target scenarios).
STILL = SegmentsMotion()


@dataclass(frozen=True)
class FunctionMotion:
    """c_r(t) from a function of t [s] -> (vx, vy, omega) on [0, t_end) (c_r = 0 after), integrated by the
    Lie-group midpoint rule on sub-steps of at most ``max_step_s`` [s] (second-order accurate)."""

    function: Callable[[float], Sequence[float]]  #: t [s] -> c_r = (vx [m/s], vy [m/s], omega [rad/s]) in F_r
    t_end: float = math.inf  #: end of the motion [s]; c_r = 0 from here on
    max_step_s: float = DEFAULT_MAX_STEP_S  #: longest integration sub-step [s]
    label: str = "c_r(t)"  #: a description, for figures and recordings
    breaks: tuple[float, ...] = field(default=())  #: times [s] where c_r jumps: sub-steps are split there

    def c_r(self, t: float) -> np.ndarray:
        """c_r(t) [m/s, m/s, rad/s] in F_r."""
        if t < 0.0 or t >= self.t_end:
            return np.zeros(3)
        return np.asarray(self.function(t), dtype=float).reshape(3)

    def cr_max(self, duration: float = math.inf) -> float:
        """||c_r||_max over [0, t1 = min(duration, t_end)], sampled on max(CR_MAX_SAMPLES, t1 / max_step_s + 1)
        evenly spaced points of [0, t1] (the sub-step grid k max_step_s where that is finer) and at the breaks."""
        t1 = min(duration, self.t_end)
        if not math.isfinite(t1):
            raise ValueError("cr_max of an endless motion needs a finite duration")
        n = max(CR_MAX_SAMPLES, int(t1 / self.max_step_s) + 1)
        ts = np.concatenate([np.linspace(0.0, t1, n), [b for b in self.breaks if b < t1]])
        return float(max(np.linalg.norm(self.c_r(float(t))) for t in ts)) if len(ts) else 0.0

    @cached_property
    def _sorted_breaks(self) -> tuple[float, ...] | None:
        """``breaks`` when sorted (a bisection finds those of a step), else None."""
        b = self.breaks
        return b if all(x <= y for x, y in zip(b, b[1:], strict=False)) else None

    def segments(self, duration: float) -> tuple[Segment, ...]:
        """One varying segment [0, t_end), then still."""
        return _cover([Segment(0.0, self.t_end, None, self.label)], duration)

    def integrate(self, g_or: np.ndarray, t: float, dt: float) -> np.ndarray:
        """g_or(t + dt) by the midpoint rule g <- g exp(h c_r(t + h/2)) on the fewest equal sub-steps h <= max_step_s
        (to 1e-9 of it: the rounding of the ratio) of each part of [t, t + dt] split at the breaks and t_end (from
        t_end on: g_or itself, unchanged)."""
        if t >= self.t_end:
            return g_or
        g = (float(g_or[0]), float(g_or[1]), float(g_or[2]))
        br = self._sorted_breaks
        if br is None:
            inside = [b for b in self.breaks if t < b < t + dt]
        else:  # by bisection: a CSV motion has thousands
            inside = list(br[bisect.bisect_right(br, t) : bisect.bisect_left(br, t + dt)])
        cuts = [t, *inside, *([self.t_end] if t < self.t_end < t + dt else []), t + dt]
        for ta, tb in zip(cuts[:-1], cuts[1:], strict=True):
            n = max(1, math.ceil((tb - ta) / self.max_step_s - 1e-9))
            h = (tb - ta) / n
            for k in range(n):
                c = self.c_r(ta + (k + 0.5) * h)
                g = kernels.compose(kernels.SCALAR, g, kernels.exp(kernels.SCALAR, h * c[0], h * c[1], h * c[2]))
        return np.array(g)


def expression_motion(
    c_r: Sequence[str | float], *, until: float = math.inf, max_step_s: float = DEFAULT_MAX_STEP_S
) -> FunctionMotion:
    """c_r = (vx(t), vy(t), omega(t)) from three expressions of ``t`` [s] (numbers allowed), on [0, until)."""
    if len(c_r) != 3:
        raise ValueError(f"c_r has 3 components (vx, vy, omega), got {len(c_r)}")
    parts = [expr.parse(str(c), ("t",)) for c in c_r]

    def function(t: float) -> tuple[float, float, float]:
        env = {"t": t}
        try:
            return float(parts[0](env)), float(parts[1](env)), float(parts[2](env))
        except expr.ExpressionError as e:  # at a time the scenario's check did not see (a custom world's)
            raise expr.ExpressionError(f"target.motion.c_r at t = {t!r} s: {e}") from None

    label = "c_r = (" + ", ".join(str(c) for c in c_r) + ")"
    return FunctionMotion(function, until, max_step_s, label)


#: Rows a CSV motion file may have by default (the scenario's ``limits.max_csv_rows``): each control step of a held
#: motion costs time in the number of rows, so 200,000 rows made a 3 s run take 27 s
DEFAULT_MAX_CSV_ROWS = 20_000
#: Bytes a CSV row may take on average: a file is refused unread above ``max_rows`` x this (plus the header's)
CSV_BYTES_PER_ROW = 256


def _csv_line(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def read_csv(path: Path, *, max_rows: int = DEFAULT_MAX_CSV_ROWS) -> np.ndarray:
    """Rows (t, vx, vy, omega) of a c_r CSV file with that header; t [s] increasing from >= 0, values finite; at
    most ``max_rows`` rows. Read as a regular file (:func:`tfservo.core.inputs.read_regular`: no FIFO, device or
    symlink; at most ``max_rows`` x :data:`CSV_BYTES_PER_ROW` bytes). ValueError names the file and the line,
    never its content."""
    path = Path(path)
    hint = f"limits.max_csv_rows = {max_rows} allows {CSV_BYTES_PER_ROW} bytes a row; raise it for a larger file"
    try:
        raw = read_regular(path, max_bytes=(max_rows + 1) * CSV_BYTES_PER_ROW, limit_hint=hint)
    except InputFileError as e:
        raise ValueError(str(e)) from None
    src = shown(path)
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ValueError(f"{src}: line {_csv_line(raw, nul)}: a NUL byte (not a text file)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{src}: line {_csv_line(raw, e.start)}: not UTF-8 text") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = [h.strip() for h in next(reader, [])]
        if header != ["t", "vx", "vy", "omega"]:
            raise ValueError(f"{src}: line 1: the header must be 't,vx,vy,omega' ({len(header)} columns there)")
        rows: list[list[float]] = []
        for r in reader:
            if not r:
                continue
            if len(rows) >= max_rows:
                raise ValueError(
                    f"{src}: more than {max_rows} rows, over limits.max_csv_rows = {max_rows} (raise it for a longer "
                    "c_r(t); each row costs time at every step)"
                )
            if len(r) != 4:
                raise ValueError(f"{src}: line {reader.line_num}: {len(r)} values, need 4 (t, vx, vy, omega)")
            try:
                rows.append([float(v) for v in r])
            except ValueError:
                raise ValueError(f"{src}: line {reader.line_num}: every value must be a number") from None
    except csv.Error:
        raise ValueError(f"{src}: line {reader.line_num}: not valid CSV") from None
    data = np.array(rows, dtype=float).reshape(-1, 4)
    if data.shape[0] < 2:
        raise ValueError(f"{src}: need at least two rows of 4 values")
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{src}: non-finite value")
    if data[0, 0] < 0 or np.any(np.diff(data[:, 0]) <= 0):
        raise ValueError(f"{src}: t must start at >= 0 and increase strictly")
    return data


def csv_motion(
    path: Path,
    *,
    interpolation: str = "hold",
    max_step_s: float = DEFAULT_MAX_STEP_S,
    max_rows: int = DEFAULT_MAX_CSV_ROWS,
) -> SegmentsMotion | FunctionMotion:
    """c_r from a CSV file (:func:`read_csv`, at most ``max_rows`` rows). ``hold``: row i's c_r on [t_i, t_{i+1})
    (exact integration); ``linear``: interpolated between rows. c_r = 0 before the first row and from the last
    row's t on."""
    data = read_csv(path, max_rows=max_rows)
    t = np.ascontiguousarray(data[:, 0])  # np.interp copies a strided xp at every call (O(rows))
    if interpolation == "hold":
        items: list[tuple[float, Sequence[float]]] = []
        if t[0] > 0:
            items.append((float(t[0]), (0.0, 0.0, 0.0)))
        items += [(float(t[i + 1]), tuple(data[i, 1:].tolist())) for i in range(len(t) - 1)]
        return SegmentsMotion.from_untils(items)
    if interpolation != "linear":
        raise ValueError(f"interpolation must be 'hold' or 'linear', got {interpolation!r}")
    cols = data[:, 1:].T.copy()

    def function(tq: float) -> tuple[float, float, float]:
        if tq < t[0]:
            return 0.0, 0.0, 0.0
        return (float(np.interp(tq, t, cols[0])), float(np.interp(tq, t, cols[1])), float(np.interp(tq, t, cols[2])))

    return FunctionMotion(function, float(t[-1]), max_step_s, f"c_r from {Path(path).name}", tuple(float(v) for v in t))
