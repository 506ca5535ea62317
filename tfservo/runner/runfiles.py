"""The JSON files of a run directory and a golden file read as untrusted input (issue 17, causes 3 and 9).

A run directory or a golden file may come from someone else (a contributed pull request, a downloaded artifact).
Each file is read through :func:`tfservo.runner.outputs.read_regular` (a regular file, never through a symlink,
size-capped), decoded as UTF-8, parsed as strict JSON (no NaN or Infinity literals), its nesting bounded, and then
checked against the types of the keys a reader uses (:func:`check_metrics` for ``metrics.json``,
:func:`check_run_info` for ``run.json``; the golden schema is :func:`tfservo.runner.golden.validate`). A file that
fails is a :class:`FileError` whose one-line message names the file and the field and says what is wrong, never
the file's content (a key the schema does not know is named by its position, not its text).
"""

from __future__ import annotations

import errno
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from tfservo.runner.outputs import read_regular

#: Deepest nesting of lists and objects accepted in a run directory's JSON (metrics.json has 4 levels).
MAX_DEPTH = 32
#: Largest integer magnitude accepted where a number is expected (larger ones overflow float arithmetic).
MAX_INT = 2**63
#: Longest name-like string (scenario, backend, stage, version) and free-text string (an error message) accepted.
MAX_NAME = 256
MAX_TEXT = 1 << 16


class FileError(ValueError):
    """A file that cannot be used: unreadable, not strict JSON, too deep, or off its schema. The message is one
    line naming the file and the field (never the file's content)."""


def _reject_constant(name: str) -> float:
    raise ValueError(f"a {name} literal")


def depth(obj: Any) -> int:
    """How deeply ``obj`` nests lists and mappings (a scalar: 0), without recursion."""
    best = 0
    stack: list[tuple[Any, int]] = [(obj, 0)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            o = list(o.values())
        if isinstance(o, list):
            best = max(best, d + 1)
            stack.extend((v, d + 1) for v in o if isinstance(v, dict | list))
    return best


def load_json(path: Path, *, max_bytes: int, max_depth: int = MAX_DEPTH) -> Any:
    """The strict JSON in ``path``: read with :func:`read_regular`, UTF-8, no NaN/Infinity literals, at most
    ``max_depth`` levels deep. FileNotFoundError when it is absent; :class:`FileError` for anything else."""
    path = Path(path)
    try:
        raw = read_regular(path, max_bytes=max_bytes)
    except OSError as e:
        if e.errno == errno.ENOENT:  # by errno: a reader may raise its own OSError subclass for a missing file
            raise FileNotFoundError(errno.ENOENT, "no such file", str(path)) from None
        raise FileError(f"{path}: cannot be read ({e.strerror or type(e).__name__})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FileError(f"{path}: not UTF-8 text (byte offset {e.start})") from None
    if not text.strip():
        raise FileError(f"{path}: empty (a JSON object expected)")
    try:
        return loads(text, max_depth=max_depth)
    except ValueError as e:
        raise FileError(f"{path}: {e}") from None


def loads(text: str, *, max_depth: int = MAX_DEPTH, strict: bool = True) -> Any:
    """``json.loads`` of untrusted text: ValueError with a short reason (never the text) for text that is not
    JSON, nests deeper than ``max_depth``, or (``strict``) holds a NaN or Infinity literal."""
    try:
        data = json.loads(text, parse_constant=_reject_constant) if strict else json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON (line {e.lineno} column {e.colno}: {e.msg})") from None
    except RecursionError:
        raise ValueError(f"nested deeper than {max_depth} levels") from None
    except ValueError as e:  # the literal rejected above, an integer of more than 4300 digits
        why = str(e).split(":")[0].split(";")[0]
        raise ValueError(f"not strict JSON ({why})") from None
    if depth(data) > max_depth:
        raise ValueError(f"nested deeper than {max_depth} levels")
    return data


# ------------------------------------------------------------------------------------------------ types
def is_number(v: Any) -> bool:
    """A finite JSON number (not a boolean), an integer within :data:`MAX_INT`."""
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return -MAX_INT <= v <= MAX_INT
    return isinstance(v, float) and math.isfinite(v)


def _opt(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: v is None or check(v)


def _str(limit: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, str) and len(v) <= limit


_NUMBER = _opt(is_number)
_NAME = _opt(_str(MAX_NAME))
_TEXT = _opt(_str(MAX_TEXT))
_BOOL = _opt(lambda v: isinstance(v, bool))
_SCALAR = _opt(lambda v: isinstance(v, bool) or is_number(v))
_INTEGER = _opt(lambda v: isinstance(v, int) and not isinstance(v, bool) and is_number(v))
_STATUS = _opt(lambda v: v in ("pass", "fail", "not_evaluated"))
_WHAT = {
    _NUMBER: "a finite number or null",
    _NAME: f"a string of at most {MAX_NAME} characters or null",
    _TEXT: f"a string of at most {MAX_TEXT} characters or null",
    _BOOL: "true, false or null",
    _SCALAR: "a finite number, true, false or null",
    _INTEGER: "an integer or null",
    _STATUS: "pass, fail, not_evaluated or null",
}


def _check_keys(path: Path, where: str, data: Mapping[str, Any], schema: Mapping[str, Callable[[Any], bool]]) -> None:
    for key, ok in schema.items():
        if key in data and not ok(data[key]):
            raise FileError(f"{path}: {where}{key}: not {_WHAT.get(ok, 'of the expected type')}")


def _max_norm_g_after(v: Any) -> bool:
    if isinstance(v, dict):
        return set(v) == {"t", "value"} and is_number(v["t"]) and _NUMBER(v["value"])
    return _NUMBER(v)


#: metrics.json: the keys a reader of a run directory uses, and their types (other keys are not read).
METRICS_SCHEMA: dict[str, Callable[[Any], bool]] = {
    "scenario": _NAME,
    "backend": _NAME,
    "sim_s": _NUMBER,
    "wall_s": _NUMBER,
    "final_norm_zhat": _NUMBER,
    "final_norm_g": _NUMBER,
    "gamma1_observed": _NUMBER,
    "eps_f": _NUMBER,
    "at_rest": _BOOL,
    "interrupted": _BOOL,
    "stopped_in": _NAME,
    "error": _TEXT,
}
#: One entry of metrics.json's ``checks``.
CHECK_SCHEMA: dict[str, Callable[[Any], bool]] = {
    "name": _NAME,
    "value": _SCALAR,
    "bound": _SCALAR,
    "bound_expr": _TEXT,
    "op": _NAME,
    "status": _STATUS,
    "passed": _BOOL,
    "reason": _TEXT,
}
#: Most checks a metrics.json may list.
MAX_CHECKS = 10_000


def check_metrics(data: Any, path: Path) -> dict[str, Any]:
    """``data`` (metrics.json of ``path``) if every key a reader uses has its type; else :class:`FileError`."""
    if not isinstance(data, dict):
        raise FileError(f"{path}: not a JSON object")
    _check_keys(path, "", data, METRICS_SCHEMA)
    if "max_norm_g_after" in data and not _max_norm_g_after(data["max_norm_g_after"]):
        raise FileError(f"{path}: max_norm_g_after: not a finite number, null or {{t, value}}")
    if any(str(k).startswith("_") for k in data):
        raise FileError(f"{path}: a key starting with '_' (reserved for the reader)")
    checks = data.get("checks")
    if checks is not None:
        if not isinstance(checks, list) or len(checks) > MAX_CHECKS:
            raise FileError(f"{path}: checks: not a list (of at most {MAX_CHECKS} checks) or null")
        for i, c in enumerate(checks):
            if not isinstance(c, dict):
                raise FileError(f"{path}: checks[{i}]: not an object")
            _check_keys(path, f"checks[{i}].", c, CHECK_SCHEMA)
    return data


#: run.json (:mod:`tfservo.runner.runinfo`): each key and its type (other keys are not read).
RUN_INFO_SCHEMA: dict[str, Callable[[Any], bool]] = {
    "scenario": _NAME,
    "description": _TEXT,
    "source": _TEXT,
    "ci": _BOOL,
    "backend": _NAME,
    "duration_s": _NUMBER,
    "seed": _INTEGER,
    "tfservo_version": _NAME,
    "started_at": _NAME,
    "python": _NAME,
}
#: Most ``--set`` overrides a run.json may list.
MAX_OVERRIDES = 1000


def check_run_info(data: Any, path: Path) -> dict[str, Any]:
    """``data`` (run.json of ``path``) if each of its keys has its type; else :class:`FileError`."""
    if not isinstance(data, dict):
        raise FileError(f"{path}: not a JSON object")
    _check_keys(path, "", data, RUN_INFO_SCHEMA)
    ov = data.get("overrides")
    if ov is not None and not (
        isinstance(ov, list) and len(ov) <= MAX_OVERRIDES and all(isinstance(o, str) and len(o) <= MAX_TEXT for o in ov)
    ):
        raise FileError(f"{path}: overrides: not a list of strings or null")
    return data
