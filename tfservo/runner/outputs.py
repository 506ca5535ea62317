"""Owned, atomic run outputs and clean stops (issue 10, item 5).

- :class:`RunDir`: one run at a time per output directory. Opening it takes an exclusive ``fcntl`` lock on
  ``<dir>/.tfservo.lock`` (a second run into the same ``--out`` is refused with :class:`OutputError`, exit 2) and
  removes the files an earlier run left (:data:`RUN_FILES` and their temporaries), so no stale ``figure.png`` or
  ``recording.rrd`` survives a rerun.
- :func:`write_text_atomic`, :func:`write_bytes_atomic`, :func:`atomic_path`, :class:`AtomicFile`: every file is
  written to a fresh temporary file beside its final name (created exclusively, so never through a symlink) and
  renamed onto it (``os.replace`` replaces a symlink planted there instead of following it). A reader sees the
  old file or the new one, never half of one.
- :func:`strict_json`: JSON that strict parsers accept (``allow_nan=False``): NaN and infinities become ``null``.
- :class:`StopSignals`: SIGINT, SIGTERM and SIGHUP turned into a stop request that the control loop polls
  between steps (so a row, a batch or a file is never cut in half); during the build (calibration) the first
  signal raises :class:`Interrupted` instead, because no loop is there to poll it. A stop never waits forever: a
  second signal raises :class:`Interrupted` wherever the program is, and so does the first one
  :attr:`StopSignals.GRACE_S` seconds later if the program has not ended its block by then (a write that blocks).
"""

from __future__ import annotations

import errno
import fcntl
import glob
import json
import math
import os
import signal
import stat
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any, ClassVar

import numpy as np

from tfservo.core.inputs import read_regular  # noqa: F401 - the one reader of input files, re-exported

#: The files a run writes into its directory (docs/formats.rst); a new run into the directory removes them first.
RUN_FILES: tuple[str, ...] = (
    "scenario.resolved.yaml",
    "run.json",
    "trajectory.csv",
    "recording.rrd",
    "figure.png",
    "metrics.json",
    "error.log",  # the traceback of an unexpected error (tfservo.apps.cli)
)
#: The lock file of a run directory (kept: removing it would let two runs lock two different files).
LOCK_NAME = ".tfservo.lock"
#: A temporary file untouched this long [s] in a directory no lock owns is a killed writer's (removed at the next
#: start: :func:`remove_temporaries`); a live writer's is seconds old at most.
STALE_S = 600.0


class OutputError(Exception):
    """An output directory or file cannot be used (not a directory, not writable, another run holds it)."""


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM, SIGHUP) arrived where no loop polls for it (the build, calibration)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


_FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file (mkstemp gives 0600)


def _tmp_prefix_suffix(path: Path) -> tuple[str, str]:
    """``.<stem>.`` and ``.tmp<suffix>`` (the suffix kept last: matplotlib picks the format from it)."""
    return f".{path.stem}.", f".tmp{path.suffix}"


def _new_tmp(path: Path) -> tuple[int, Path]:
    prefix, suffix = _tmp_prefix_suffix(path)
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=suffix)  # O_EXCL: never a symlink
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({e.strerror or e})") from e
    os.fchmod(fd, _FILE_MODE)
    return fd, Path(name)


class AtomicFile:
    """A file being written: ``fh`` writes to a fresh temporary beside ``path``; :meth:`commit` flushes, syncs and
    renames it onto ``path``; :meth:`discard` removes it. ``mode`` ``"w"`` (text) or ``"wb"``."""

    def __init__(self, path: Path | str, mode: str = "w") -> None:
        if mode not in ("w", "wb"):
            raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
        self.path = Path(path)
        fd, self.tmp_path = _new_tmp(self.path)
        if mode == "w":
            self.fh: IO[Any] = os.fdopen(fd, "w", encoding="utf-8", newline="")
        else:
            self.fh = os.fdopen(fd, "wb")
        self.done = False

    def commit(self) -> Path:
        """Flush, fsync, close and rename onto ``path``; returns ``path``."""
        if self.done:
            raise RuntimeError(f"{self.path}: already committed or discarded")
        self.done = True
        try:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()
            os.replace(self.tmp_path, self.path)
        except BaseException:
            self.fh.close()
            self.tmp_path.unlink(missing_ok=True)
            raise
        return self.path

    def discard(self) -> None:
        """Close and remove the temporary file (``path`` is left as it was)."""
        if self.done:
            return
        self.done = True
        try:
            self.fh.close()
        finally:
            self.tmp_path.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` (same suffix) for a writer that wants a file name (``savefig``);
    renamed onto ``path`` when the block ends, removed when it raises."""
    path = Path(path)
    fd, tmp = _new_tmp(path)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename; returns ``path``."""
    f = AtomicFile(path, "wb")
    try:
        f.fh.write(data)
    except BaseException:
        f.discard()
        raise
    return f.commit()


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename; returns ``path``."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def remove_temporaries(directory: Path | str, names: Iterable[str], *, older_than_s: float = 0.0) -> list[Path]:
    """Remove the temporary files a writer of ``names`` in ``directory`` left when it was killed mid-write
    (``SIGKILL``: no ``except`` ran): ``.<stem>.*.tmp<suffix>`` (:class:`AtomicFile`, :func:`atomic_path`) and
    ``<name>.tmp`` (the recording). ``older_than_s``: only those last modified that long ago (a directory no lock
    owns: another process's temporary being written is left alone). A symlink is removed, never followed; a
    directory is left. Returns the paths removed."""
    d = Path(directory)
    now = time.time()
    removed: list[Path] = []
    for name in names:
        prefix, suffix = _tmp_prefix_suffix(d / name)
        for f in [*d.glob(glob.escape(prefix) + "*" + glob.escape(suffix)), d / (name + ".tmp")]:
            try:
                st = f.lstat()
                if stat.S_ISDIR(st.st_mode) or now - st.st_mtime < older_than_s:
                    continue
                f.unlink()
                removed.append(f)
            except FileNotFoundError:
                continue
    return removed


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float (NaN, inf) replaced by None, numpy scalars and arrays made Python."""
    if isinstance(obj, bool | str | int) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, np.generic):
        return finite_or_none(obj.item())
    return finite_or_none(float(obj))


def json_default(v: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars and arrays (metrics.json, sweep tables)."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return float(v)


def strict_json(obj: Any) -> str:
    """Indented JSON of ``obj`` that strict parsers accept: undefined values (NaN, inf) are ``null``."""
    return json.dumps(finite_or_none(obj), indent=2, allow_nan=False) + "\n"


class RunDir:
    """A run's output directory, owned while open: created if needed, locked (``fcntl.flock``) and cleared of
    the files an earlier run left (:data:`RUN_FILES`, their temporaries). Use as a context manager::

        with RunDir("runs/fig4") as d:
            write_text_atomic(d.path / "metrics.json", text)

    Raises :class:`OutputError` (one line) when the path is not a directory, cannot be written, or another
    run holds it.
    """

    _held: ClassVar[set[Path]] = set()  # the directories this process holds open (absolute paths)

    def __init__(self, path: Path | str, files: tuple[str, ...] = RUN_FILES) -> None:
        self.path = Path(path)
        self.files = files
        self._fd: int | None = None

    @classmethod
    def is_held(cls, path: Path | str) -> bool:
        """Whether this process holds ``path`` open as a RunDir (its writer owns it: no second lock needed)."""
        return Path(path).absolute() in cls._held

    def open(self) -> RunDir:
        """Create, lock and clear the directory (idempotent)."""
        if self._fd is not None:
            return self
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputError(f"{p}: exists and is not a directory")
        try:
            p.mkdir(parents=True, exist_ok=True)
            flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | getattr(os, "O_NONBLOCK", 0)  # a FIFO
            fd = os.open(p / LOCK_NAME, flags, _FILE_MODE)
        except OSError as e:
            why = "a symlink is planted there" if e.errno == errno.ELOOP else (e.strerror or str(e))
            raise OutputError(f"{p}: cannot be used as an output directory ({why})") from e
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:  # the lock is truncated: never another file's link
            os.close(fd)
            what = "is not a regular file" if not stat.S_ISREG(st.st_mode) else "is a hard link to another file"
            raise OutputError(f"{p}: cannot be used as an output directory ({LOCK_NAME} {what}; remove it)")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            held_by = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            who = f" (pid {held_by})" if held_by.isdigit() else ""
            raise OutputError(f"{p}: another run is writing there{who}; choose another --out or wait") from e
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        RunDir._held.add(p.absolute())
        try:
            self.clear()
        except BaseException:
            self.close()
            raise
        return self

    def clear(self) -> None:
        """Remove this directory's run files and their temporaries (a symlink is removed, never followed)."""
        for name in self.files:
            target = self.path / name
            prefix, suffix = _tmp_prefix_suffix(target)
            stale = [target, target.with_name(name + ".tmp"), *self.path.glob(f"{prefix}*{suffix}")]
            for f in stale:
                if f.is_symlink() or f.is_file():
                    f.unlink()
                elif f.exists():
                    raise OutputError(f"{f}: is a directory where a run writes a file; remove it")

    def remove_temporaries(self, names: Iterable[str]) -> list[Path]:
        """Remove the temporaries of ``names`` that a killed writer left here (:func:`remove_temporaries`; the lock
        is held: none of them is being written). Returns the paths removed."""
        return remove_temporaries(self.path, names)

    def close(self) -> None:
        """Release the lock (the lock file stays)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None
            RunDir._held.discard(self.path.absolute())

    def __enter__(self) -> RunDir:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP as a stop request while active (a context manager; main thread only, else a
    no-op that leaves Python's default handling).

    :attr:`requested` turns true at the first signal (the loop stops at its next step and the outputs are
    written). Inside :meth:`raising` the first signal raises :class:`Interrupted` (code with no loop to poll it:
    the build). A second signal raises :class:`Interrupted` wherever it lands, and if the block has not ended
    :attr:`GRACE_S` seconds after the first signal, that signal is delivered again (a syscall blocked in a read or
    a write is interrupted by it, then raises): a stop never hangs. Nested uses share the outermost instance
    (:meth:`current`).
    """

    SIGNALS: ClassVar[tuple[signal.Signals, ...]] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    #: seconds from the first signal to a forced stop (writing the outputs of a stopped run takes 1-3 s, 10+ s on a
    #: loaded machine)
    GRACE_S: ClassVar[float] = 30.0
    _active: ClassVar[StopSignals | None] = None

    def __init__(self) -> None:
        self.signum: int | None = None
        self._raise = False
        self._old: dict[int, Any] = {}
        self._installed = False
        self._ended = threading.Event()

    @classmethod
    def current(cls) -> StopSignals | None:
        """The active instance, if any."""
        return cls._active

    @property
    def requested(self) -> bool:
        """A stop signal has arrived."""
        return self.signum is not None

    @property
    def name(self) -> str | None:
        """The first signal's name (``"SIGTERM"``), or None."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:  # a second signal, or the first one again after GRACE_S: stop here
            raise Interrupted(self.signum)
        self.signum = signum
        if self._raise:
            raise Interrupted(signum)
        main = threading.main_thread().ident
        if main is not None:
            threading.Thread(target=self._force, args=(signum, main), name="tfservo-stop", daemon=True).start()

    def _force(self, signum: int, main: int) -> None:
        """After GRACE_S, deliver ``signum`` to the main thread again unless the block has ended."""
        if not self._ended.wait(self.GRACE_S) and self._installed:
            signal.pthread_kill(main, signum)

    @contextmanager
    def raising(self) -> Iterator[None]:
        """Within the block, the first signal raises :class:`Interrupted` (at once if one came already)."""
        if self.signum is not None:
            raise Interrupted(self.signum)
        old, self._raise = self._raise, True
        try:
            yield
        finally:
            self._raise = old

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread() and StopSignals._active is None:
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
            self._installed = True
            StopSignals._active = self
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._ended.set()
        if self._installed:
            for s, h in self._old.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)
            self._installed = False
            StopSignals._active = None
