"""Reading an input file, one way for every file tfservo reads (docs/threat_model.rst, "Input files").

Scenario files, sweep files, CSV motion files, golden files and the files of a run directory are read with
:func:`read_regular`: opened with ``O_NONBLOCK`` (a FIFO or a device never blocks the open or the read),
``O_NOFOLLOW`` (a symlink in the last component is refused), ``O_NOCTTY`` and ``O_CLOEXEC``; checked with ``fstat``
to be a regular file of at most ``max_bytes``; then read in chunks, never more than ``max_bytes`` + 1 bytes (a
``/proc`` file says it has 0 bytes and has more). What it refuses raises :class:`InputFileError`, one line naming the
file and why, never a byte of its content.

:func:`confine` resolves a path named *inside* an input file (a CSV motion's ``file:``, a sweep's ``scenario:``):
relative to that file's directory, and only if its real path (every symlink followed) lies under that directory
or under one the command line allows (``--allow-path DIR``).
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Sequence
from pathlib import Path

#: read size of :func:`read_regular`
_CHUNK = 1 << 16

_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISDIR, "a directory"),
)


class InputFileError(OSError):
    """An input file refused (missing, unreadable, not a regular file, a symlink, too large, outside the allowed
    directories); ``str()`` is one line naming the file, never its content."""

    def __init__(self, path: Path | str, why: str, err: int = errno.EINVAL) -> None:
        super().__init__(err, why, str(path))
        self.path = shown(path)
        self.why = why

    def __str__(self) -> str:
        return f"{self.path}: {self.why}"


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def read_regular(path: Path | str, *, max_bytes: int, limit_hint: str = "") -> bytes:
    """The bytes of ``path`` if it is a regular file (not a symlink, a FIFO, a device, a directory) of at most
    ``max_bytes``; :class:`InputFileError` otherwise. ``limit_hint`` ends the "larger than" message (how to raise
    the limit). Never blocks on a FIFO or a device: they are refused before the first read."""
    flags = os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except ValueError:  # a NUL in the name
        raise InputFileError(path, "not a valid file name (a NUL character)") from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise InputFileError(path, "is a symlink (not read: name the file itself)", errno.ELOOP) from None
        raise InputFileError(path, f"cannot read ({e.strerror or type(e).__name__})", e.errno or errno.EIO) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(path, f"{_kind(st.st_mode)}, not a regular file (not read)")
        big = f"larger than {max_bytes} bytes" + (f" ({limit_hint})" if limit_hint else "")
        if st.st_size > max_bytes:
            raise InputFileError(path, big, errno.EFBIG)
        chunks: list[bytes] = []
        n = 0
        while n <= max_bytes:
            try:
                b = os.read(fd, min(_CHUNK, max_bytes + 1 - n))
            except BlockingIOError:  # a regular-looking file that would block (/proc/kmsg): refused, never waited on
                raise InputFileError(path, "would block (a special file, not read)", errno.EAGAIN) from None
            except OSError as e:
                why = f"cannot read ({e.strerror or type(e).__name__})"
                raise InputFileError(path, why, e.errno or errno.EIO) from None
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > max_bytes:
            raise InputFileError(path, big, errno.EFBIG)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _under(p: Path, root: Path) -> bool:
    return p == root or root in p.parents


def confine(
    name: str | Path,
    base_dir: Path | str,
    allow: Sequence[Path | str] = (),
    *,
    field: str,
    root: Path | str | None = None,
) -> Path:
    """The real path of ``name`` (relative to ``base_dir`` unless absolute) if it lies under ``root`` (default
    ``base_dir``) or under one of ``allow`` (each resolved too); :class:`InputFileError` naming ``field``
    otherwise. Only the path is looked at: the file is not opened here (:func:`read_regular` does that)."""
    base = Path(os.path.realpath(base_dir))
    raw = Path(name)
    try:
        real = Path(os.path.realpath(base / raw))
    except ValueError:  # a NUL in the name
        raise InputFileError(f"{field}: {name}", "not a valid file name (a NUL character)") from None
    top = Path(os.path.realpath(root)) if root is not None else base
    roots = [top, *(Path(os.path.realpath(a)) for a in allow)]
    if any(_under(real, r) for r in roots):
        return real
    how = "an absolute path" if raw.is_absolute() else "a path leading out of"
    where = f"{how} {'outside ' if raw.is_absolute() else ''}{shown(root if root is not None else base_dir)}"
    also = " and the --allow-path directories" if allow else ""
    raise InputFileError(
        f"{field}: {name}",
        f"{where}{also}: not read (an input names files in its own directory; --allow-path DIR allows another)",
        errno.EACCES,
    )


def shown(path: Path | str) -> str:
    """A path for a message: control characters and backslashes escaped (a name cannot forge a log line), at most
    about 200 characters."""
    text = "".join(c if c.isprintable() and c != "\\" else ascii(c)[1:-1] for c in str(path))
    return text if len(text) <= 200 else f"{text[:100]}...{text[-97:]}"
