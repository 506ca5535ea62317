"""The per-step record of a run: one typed column per quantity, stored in one preallocated float array.

Columns (docs/formats.rst; frames as in docs/design.rst): ``t`` [s]; ``g_*`` the true tracking error g = g_rm;
``ghat_*`` its estimate; ``zhat_*`` = g_hat f(alpha)^-1; ``norm_g``, ``norm_zhat``; ``alpha`` [rad] (the transverse
function's state used at t); ``xi`` pan angle [rad]; ``v1`` [m/s], ``v2`` [rad/s], ``v_xi`` [rad/s] the commands;
``s_l, s_m, s_r`` the signal held at t (scenario units); ``om_*`` = g_om, ``or_*`` = g_or (world frame);
``est_error`` = ||g g_hat^-1||; ``n_valid`` the points valid in the latest camera frame.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

#: Column names, in order (the CSV header). Defined here once.
COLUMNS: tuple[str, ...] = (
    "t", "g_x", "g_y", "g_theta", "ghat_x", "ghat_y", "ghat_theta", "zhat_x", "zhat_y", "zhat_theta",
    "norm_g", "norm_zhat", "alpha", "xi", "v1", "v2", "v_xi", "s_l", "s_m", "s_r",
    "om_x", "om_y", "om_theta", "or_x", "or_y", "or_theta", "est_error", "n_valid",
)  # fmt: skip
INDEX: dict[str, int] = {c: i for i, c in enumerate(COLUMNS)}
_BLOCK = 256  # rows buffered per numpy copy
#: One row as native float64 bytes (the exact bits): a buffered row costs one pack, a block one numpy copy.
_ROW = struct.Struct(f"{len(COLUMNS)}d")
CSV_FORMAT = "{:.9g}"  # 9 significant digits: float32-exact, within 1e-9 relative of the float64 values
#: Largest trajectory.csv :meth:`Trajectory.read_csv` reads [bytes] (~320 bytes a step: a 2-hour run at 100 Hz).
MAX_CSV_BYTES = 256 << 20


def _bad_line(rows: Sequence[str], width: int) -> str:
    """Where the first row that is not ``width`` numbers is (line and column, 1-based; the header is line 1)."""
    for i, row in enumerate(rows):
        if not row.strip():
            continue
        cells = row.split(",")
        if len(cells) != width:
            return f"line {i + 2}: {len(cells)} values, the header has {width}"
        for j, c in enumerate(cells):
            try:
                float(c)
            except ValueError:
                return f"line {i + 2}, column {j + 1}: not a number"
    return "not a table of numbers"


def format_rows(rows: np.ndarray) -> str:
    """CSV text of rows (n, len(COLUMNS)), one line each, values to 9 significant digits."""
    return "".join(",".join(CSV_FORMAT.format(v) for v in r) + "\r\n" for r in rows.tolist())


def csv_header() -> str:
    """The CSV header line."""
    return ",".join(COLUMNS) + "\r\n"


class Trajectory(Mapping[str, np.ndarray]):
    """Columns of a run as numpy arrays: ``traj["norm_g"]``, ``traj.g`` (n, 3), ``len(traj)`` steps.

    Rows are appended into a float64 array that doubles its capacity when full (8 bytes per value, 224 bytes per
    step). Column views are read-only and cover the rows appended so far.

    ``max_rows`` bounds the memory of a long run: when that many rows are held, every second one is dropped and
    from then on only every :attr:`stride`-th appended row is kept (the stride doubles each time), so a run of
    any length holds at most ``max_rows`` rows, evenly spaced (for a figure; the metrics are accumulated on
    every step by :class:`tfservo.runner.metrics.RunningMetrics`, and ``trajectory.csv`` streams every row).
    """

    def __init__(self, capacity: int = 1024, max_rows: int | None = None) -> None:
        if max_rows is not None and max_rows < 2:
            raise ValueError(f"max_rows must be >= 2, got {max_rows}")
        cap = max(int(capacity), 1) if max_rows is None else min(max(int(capacity), 1), max_rows)
        self._data = np.empty((cap, len(COLUMNS)))
        self._n = 0
        self._pending: list[bytes] = []  # rows appended since the last flush, packed (:data:`_ROW`)
        self.max_rows = max_rows
        self.stride = 1  #: one row kept in this many appended (1 until max_rows is reached)
        self.appended = 0  #: rows appended in all (kept or not)

    @classmethod
    def from_array(cls, rows: np.ndarray) -> Trajectory:
        """A trajectory holding ``rows`` (n, len(COLUMNS))."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(COLUMNS):
            raise ValueError(f"rows must have shape (n, {len(COLUMNS)}), got {rows.shape}")
        out = cls(len(rows))
        out._data[: len(rows)] = rows
        out._n = len(rows)
        return out

    @classmethod
    def from_columns(cls, columns: Mapping[str, Sequence[float] | np.ndarray]) -> Trajectory:
        """From a mapping column -> values (missing columns are NaN); all columns of one length."""
        n = len(np.asarray(columns["t"]))
        rows = np.full((n, len(COLUMNS)), np.nan)
        for name, values in columns.items():
            rows[:, INDEX[name]] = np.asarray(values, dtype=float)
        return cls.from_array(rows)

    @classmethod
    def read_csv(cls, path: Path, *, max_bytes: int = MAX_CSV_BYTES) -> Trajectory:
        """Read a ``trajectory.csv`` written by :meth:`write_csv` (columns matched by name; missing ones are NaN).

        The file is untrusted input (a run directory someone else made): read as a regular file of at most
        ``max_bytes`` (:func:`tfservo.runner.outputs.read_regular`; OSError), and ValueError naming the file and
        the line or column, never its content, for text that is not UTF-8, a header column that is not one of
        :data:`COLUMNS` (or is named twice, or no ``t``), a row of another length or a value that is not a number.
        """
        from tfservo.runner.outputs import read_regular

        raw = read_regular(Path(path), max_bytes=max_bytes)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ValueError(f"{path}: not UTF-8 text (byte offset {e.start})") from None
        lines = text.splitlines()
        header = lines[0].strip().split(",") if lines else []
        for j, h in enumerate(header):
            if h not in INDEX:
                raise ValueError(f"{path}: line 1, column {j + 1}: not a trajectory column")
            if h in header[:j]:
                raise ValueError(f"{path}: line 1, column {j + 1}: a column named twice")
        if "t" not in header:
            raise ValueError(f"{path}: line 1: no t column (not a trajectory.csv)")
        rest = lines[1:]
        body = np.empty((0, len(header)))
        if any(r.strip() for r in rest):  # a run stopped before its first step writes the header alone
            try:
                body = np.loadtxt(rest, delimiter=",", ndmin=2, comments=None, dtype=float)
            except ValueError:
                raise ValueError(f"{path}: {_bad_line(rest, len(header))}") from None
            if body.shape[1] != len(header):
                raise ValueError(f"{path}: rows of {body.shape[1]} values, the header has {len(header)}")
        return cls.from_columns({h: body[:, j] for j, h in enumerate(header)})

    def append(self, row: Sequence[float]) -> None:
        """Append one step (values in COLUMNS order). Rows are buffered and copied into the array in blocks of
        ``_BLOCK`` (one numpy conversion per block instead of one per row); every read flushes first."""
        i = self.appended
        self.appended = i + 1
        if i % self.stride:
            return
        try:
            packed = _ROW.pack(*row)
        except struct.error:  # not len(COLUMNS) numbers: numpy's conversion says why
            a = np.asarray(row, dtype=float)
            if a.shape != (len(COLUMNS),):
                raise ValueError(f"a row has {len(COLUMNS)} values, got shape {a.shape}") from None
            packed = a.tobytes()
        pending = self._pending
        pending.append(packed)
        if len(pending) >= _BLOCK:
            self._flush()

    def _flush(self) -> None:
        k = len(self._pending)
        if not k:
            return
        block = np.frombuffer(b"".join(self._pending), dtype=float).reshape(k, len(COLUMNS))
        limit = self.max_rows
        if limit is not None and self._n + k > limit:  # decimate: keep rows 0, 2, 4, ... of those held
            rows = np.concatenate([self._data[: self._n], block])
            self._pending.clear()
            while len(rows) > limit:
                # the rows held are the appended ones i = 0, s, 2s, ...; keep i = 0, 2s, 4s, ... (stride 2s)
                rows = rows[::2]
                self.stride *= 2
            if len(self._data) < len(rows):
                self._data = np.empty((limit, len(COLUMNS)))
            self._data[: len(rows)] = rows
            self._n = len(rows)
            return
        if self._n + k > len(self._data):
            cap = max(2 * len(self._data), self._n + k)
            grown = np.empty((cap if limit is None else min(cap, limit), len(COLUMNS)))
            grown[: self._n] = self._data[: self._n]
            self._data = grown
        self._data[self._n : self._n + k] = block
        self._n += k
        self._pending.clear()

    def array(self) -> np.ndarray:
        """All rows, shape (n, len(COLUMNS)), read-only view."""
        self._flush()
        v = self._data[: self._n]
        v.flags.writeable = False
        return v

    def last(self) -> np.ndarray:
        """The latest row (a copy)."""
        self._flush()
        if not self._n:
            raise IndexError("empty trajectory")
        return self._data[self._n - 1].copy()

    def write_csv(self, path: Path) -> None:
        """Write ``trajectory.csv`` (header, then one row per step) to ``path`` (a temporary file and a rename: never
        through a symlink planted there)."""
        from tfservo.runner.outputs import write_text_atomic

        write_text_atomic(path, csv_header() + format_rows(self.array()))

    # Mapping[str, ndarray]
    def __getitem__(self, name: str) -> np.ndarray:
        return self.array()[:, INDEX[name]]

    def __iter__(self) -> Iterator[str]:
        return iter(COLUMNS)

    def __len__(self) -> int:
        """Number of steps (rows); ``len(list(traj))`` is the number of columns."""
        return self._n + len(self._pending)

    def _block(self, *names: str) -> np.ndarray:
        return self.array()[:, [INDEX[n] for n in names]]

    @property
    def t(self) -> np.ndarray:
        """Time of each step [s], shape (n,)."""
        return self["t"]

    @property
    def g(self) -> np.ndarray:
        """True tracking error g = g_rm, robot F_m in reference F_r (x [m], y [m], theta [rad]), shape (n, 3)."""
        return self._block("g_x", "g_y", "g_theta")

    @property
    def g_hat(self) -> np.ndarray:
        """Estimated tracking error g_hat (frames and units of :attr:`g`), shape (n, 3)."""
        return self._block("ghat_x", "ghat_y", "ghat_theta")

    @property
    def z_hat(self) -> np.ndarray:
        """z_hat = g_hat f(alpha)^-1 (m, m, rad), shape (n, 3)."""
        return self._block("zhat_x", "zhat_y", "zhat_theta")

    @property
    def g_om(self) -> np.ndarray:
        """True robot pose g_om, F_m in the world frame F_o (m, m, rad), shape (n, 3)."""
        return self._block("om_x", "om_y", "om_theta")

    @property
    def g_or(self) -> np.ndarray:
        """Reference pose g_or, F_r in the world frame F_o (m, m, rad), shape (n, 3)."""
        return self._block("or_x", "or_y", "or_theta")

    @property
    def s(self) -> np.ndarray:
        """Signal (l, m, r) held at each step, scenario units, shape (n, 3)."""
        return self._block("s_l", "s_m", "s_r")

    @property
    def v(self) -> np.ndarray:
        """Commands (v1 [m/s], v2 [rad/s], v_xi [rad/s]), shape (n, 3)."""
        return self._block("v1", "v2", "v_xi")
