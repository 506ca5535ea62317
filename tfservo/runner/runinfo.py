"""``run.json``: what a run directory was made from, for the report and a reader of the directory.

Keys: ``scenario`` (its name), ``description``, ``source`` (the scenario file), ``overrides`` (the ``--set``
strings in order, e.g. ``["duration=10"]``), ``ci`` (the ``ci:`` block was applied), ``backend``, ``duration_s``
(the simulated time asked for), ``seed``, ``tfservo_version``, ``started_at`` (UTC, ISO 8601, to the second),
``python``. Written first by :class:`tfservo.apps.rundir.RunWriter`, so a run that fails still has it.
"""

from __future__ import annotations

import datetime as _dt
import platform
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tfservo.runner.scenario import Scenario

#: The file name in a run directory.
FILE = "run.json"


def run_info(scn: Scenario, *, started_at: _dt.datetime | None = None) -> dict[str, Any]:
    """The ``run.json`` mapping of a run of ``scn`` starting at ``started_at`` (default: now, UTC)."""
    from tfservo.core.version import __version__

    origin = scn.origin
    when = (started_at or _dt.datetime.now(_dt.UTC)).astimezone(_dt.UTC).replace(microsecond=0)
    return {
        "scenario": scn.name,
        "description": scn.description,
        "source": origin.get("source"),
        "overrides": list(origin.get("overrides", [])),
        "ci": bool(origin.get("ci", False)),
        "backend": scn.backend,
        "duration_s": scn.duration,
        "seed": scn.seed,
        "tfservo_version": __version__,
        "started_at": when.isoformat().replace("+00:00", "Z"),
        "python": platform.python_version(),
    }


def write(out_dir: Path | str, scn: Scenario, *, started_at: _dt.datetime | None = None) -> Path:
    """Write ``run.json`` for a run of ``scn`` into ``out_dir`` (atomically); return its path."""
    from tfservo.runner.outputs import (  # a temporary file and a rename, never through a symlink
        strict_json,
        write_text_atomic,
    )

    return write_text_atomic(Path(out_dir) / FILE, strict_json(run_info(scn, started_at=started_at)))


#: Largest run.json read [bytes] (a run writes ~1 kB; the description is part of it).
MAX_BYTES = 4 << 20


def read(run_dir: Path | str) -> dict[str, Any] | None:
    """``run.json`` of a run directory, or None where there is none (runs older than it). A run.json that is not
    one (not a regular file, too large, not strict JSON, a key of the wrong type) is a
    :class:`tfservo.runner.runfiles.FileError` naming the file and the field."""
    from tfservo.runner.runfiles import check_run_info, load_json

    path = Path(run_dir) / FILE
    try:
        data = load_json(path, max_bytes=MAX_BYTES)
    except FileNotFoundError:
        return None
    return check_run_info(data, path)
