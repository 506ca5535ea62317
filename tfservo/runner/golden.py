"""Golden runs: each shipped scenario's trajectory at a few fixed times and its key metrics, stored from a reviewed
run and compared on every ``tfservo check``, so a change that moves the results is seen even when the bounds hold.

The file of scenario ``scenarios/NAME.yaml`` is ``scenarios/golden/NAME.json``; it holds one entry per form that
was recorded (``ci``: the file's ``ci:`` form, what ``tfservo check --ci`` runs; ``full``: the file as written).
``tfservo check scenarios/ --ci --update-golden`` (or without ``--ci`` for the full form) rewrites the entries of
the runs that completed and prints every value that moved: that diff is what a reviewer reads before committing.

The same stored values are the "reviewed reference" of an ``expect:`` bound: a bound expression may name
``golden_<metric>`` (:data:`REFERENCE_NAMES`), the value this file holds for the scenario's form, e.g.
``max_norm_g_after: {t: 20, le: "golden_max_norm_g_after + 0.1"}``; :func:`tfservo.runner.scenario.load` puts the number
in (:func:`resolve_references`), so ``scenario.resolved.yaml`` records the bound as checked.

Tolerances (:data:`TOLERANCES`) are per backend:

- ``kinematic``: exact SE(2) integration and the analytic sensor, one seeded generator: a rerun is bit-identical
  on one machine. Another CPU, libm or LAPACK changes results by a few ulps (1e-16 relative), which the
  exponentially stable loop (and the calibration's least squares, condition ~1e3) does not amplify past ~1e-12;
  so ``rtol = 1e-9`` (1000x that margin) and ``atol = 1e-9`` (m, rad: quantities that converge to 0).
- ``mujoco``: MuJoCo is deterministic for one build, and so is one GL implementation: on the CI machine EGL and
  OSMesa both rasterise with Mesa's llvmpipe and give bit-identical runs (measured: 0 of the 53-58 stored values of
  mujoco_fig4/fig5 changed between ``MUJOCO_GL=egl`` and ``osmesa``). Another rasteriser (a GPU driver, another
  Mesa) anti-aliases the marker edges differently, which moves a detected centre by up to the detection error's
  own scale (0.1-0.3 px against the exact projection). A signal error e_s moves the eq. (15) estimate by up to
  est_noise = ||J^-1|| sqrt(3) e_s, a few cm at 0.1 px (tfservo/runner/bounds.py), and the platform's poses and the
  norms follow it. So poses and norms compare with ``atol = 0.05`` (m, rad; a sixth of eps_f = 0.3, the drift the
  scenarios' reviewed references allow for the rendering pipeline) and detection errors with ``atol = 0.1`` px;
  the TF state alpha, the velocity commands and the counts, which amplify that noise, are stored, not compared.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: Fractions of the run's duration at which the trajectory is stored (the nearest control step).
TIME_FRACTIONS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)
#: The trajectory columns stored (trajectory.csv names).
COLUMNS = ("g_x", "g_y", "g_theta", "ghat_x", "ghat_y", "ghat_theta", "xi", "alpha", "v1", "v2", "v_xi")
#: Metrics stored (metrics.json keys; ``a.b`` is key b of object a), each also a bound name ``golden_<a_b>``.
METRICS = (
    "max_norm_g_after.value",
    "final_norm_g",
    "final_norm_zhat",
    "est_error_max",
    "est_error_rms",
    "gamma1_observed",
    "rest_excursion",
    "detection_error_px.median",
    "detection_error_px.max",
    "saturated_steps",
    "detections_lost",
)
#: The bound names of :mod:`tfservo.runner.bounds` a scenario's ``expect:`` may use for the golden values.
REFERENCE_NAMES = tuple("golden_" + m.replace(".value", "").replace(".", "_") for m in METRICS)


@dataclass(frozen=True)
class Tolerance:
    """``abs(current - stored) <= atol + rtol abs(stored)`` for the keys compared; ``skip``: stored, not compared."""

    rtol: float  #: relative tolerance
    atol: float  #: absolute tolerance (m, rad, or the metric's unit)
    atol_px: float | None = None  #: absolute tolerance of pixel metrics (None: ``atol``)
    skip: tuple[str, ...] = ()  #: keys (columns or metrics) not compared
    counts_exact: bool = True  #: integer counts (saturated steps, lost detections) must be equal


#: Per backend; any other backend uses the mujoco (loose) one. The reasoning is in this module's docstring.
TOLERANCES: dict[str, Tolerance] = {
    "kinematic": Tolerance(rtol=1e-9, atol=1e-9),
    "mujoco": Tolerance(
        rtol=0.0,
        atol=0.05,
        atol_px=0.1,
        skip=("alpha", "v1", "v2", "v_xi", "saturated_steps", "detections_lost"),
        counts_exact=False,
    ),
}


@dataclass
class Outcome:
    """The golden comparison of one run: ``status`` is ``match``, ``moved``, ``missing`` (no stored entry),
    ``updated`` (rewritten), ``skipped`` (overrides given, or the run did not complete), ``invalid`` (the golden
    file is not one: ``error`` says which field; it is neither compared nor rewritten)."""

    status: str  #: match | moved | missing | updated | skipped | invalid
    path: Path  #: the golden file
    diffs: list[str] = field(default_factory=list)  #: one line per value that moved (or changed on update)
    compared: int = 0  #: how many values were compared
    error: str | None = None  #: why the golden file is invalid (``invalid``), naming the file and the field

    @property
    def failed(self) -> bool:
        """A stored result moved beyond its tolerance."""
        return self.status == "moved"

    def summary(self) -> str:
        """One short phrase for the suite's table."""
        if self.status == "match":
            return f"golden ok ({self.compared} values)"
        if self.status == "moved":
            return f"golden: {len(self.diffs)} of {self.compared} values moved"
        if self.status == "updated":
            return "golden stored (new entry)" if self.compared == 0 else f"golden updated ({len(self.diffs)} changed)"
        if self.status == "invalid":
            return "golden file invalid"
        return f"golden {self.status}"


def golden_path(scenario_file: Path, name: str) -> Path:
    """``<the scenario file's directory>/golden/<name>.json``."""
    return Path(scenario_file).parent / "golden" / f"{name}.json"


def _get(m: Mapping[str, Any], key: str) -> Any:
    v: Any = m
    for part in key.split("."):
        if not isinstance(v, Mapping):
            return None
        v = v.get(part)
    return v


def _num(v: Any) -> float | int | None:
    if v is None or isinstance(v, bool):
        return None if v is None else int(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    return f if math.isfinite(f) else None


def snapshot(trajectory: Mapping[str, Any], metrics: Mapping[str, Any]) -> dict[str, Any]:
    """What is stored of a run: the trajectory rows nearest :data:`TIME_FRACTIONS` of its last time, and
    :data:`METRICS` (None where undefined) plus each segment's max ||g|| after the settle time."""
    t = np.asarray(trajectory["t"], dtype=float)
    rows = sorted({int(np.argmin(np.abs(t - fr * t[-1]))) for fr in TIME_FRACTIONS}) if len(t) else []
    traj: dict[str, list[Any]] = {"t": [float(t[i]) for i in rows]}
    for c in COLUMNS:
        col = np.asarray(trajectory[c], dtype=float)
        traj[c] = [_num(col[i]) for i in rows]
    mets: dict[str, Any] = {m: _num(_get(metrics, m)) for m in METRICS}
    for s in metrics.get("segments", []) or []:
        mets[f"segment[{s['t0']:g},{s['t1']:g}].max_norm_g"] = _num(s.get("max_norm_g_after_settle"))
    return {"backend": metrics.get("backend"), "steps": len(t), "trajectory": traj, "metrics": mets}


def _fmt(v: Any) -> str:
    return "None" if v is None else (str(v) if isinstance(v, int) else f"{v:.10g}")


def compare(stored: Mapping[str, Any], current: Mapping[str, Any], tol: Tolerance) -> tuple[list[str], int]:
    """Lines naming each value of ``current`` that differs from ``stored`` beyond ``tol``; and the count compared.
    Times and step counts must be equal (a changed rate or duration moves every row)."""
    diffs: list[str] = []
    n = 0

    def check(key: str, a: Any, b: Any, atol: float, exact: bool = False) -> None:
        nonlocal n
        n += 1
        if a is None or b is None:
            if a is not b:
                diffs.append(f"{key}: {_fmt(a)} -> {_fmt(b)}")
            return
        lim = 0.0 if exact else atol + tol.rtol * abs(a)
        if not abs(b - a) <= lim:
            diffs.append(f"{key}: {_fmt(a)} -> {_fmt(b)} (|diff| {abs(b - a):.3g} > {lim:.3g})")

    check("steps", stored.get("steps"), current.get("steps"), 0.0, exact=True)
    st, ct = stored.get("trajectory", {}), current.get("trajectory", {})
    if st.get("t") != ct.get("t"):
        diffs.append(f"trajectory times: {st.get('t')} -> {ct.get('t')}")
        return diffs, n + 1
    for c in COLUMNS:
        if c in tol.skip or c not in st:
            continue
        for t, a, b in zip(st["t"], st[c], ct.get(c, [None] * len(st["t"])), strict=True):
            check(f"{c}(t={t:g})", a, b, tol.atol)
    sm, cm = stored.get("metrics", {}), current.get("metrics", {})
    for key in sorted(set(sm) | set(cm)):
        if key in tol.skip or key.split(".")[0] in tol.skip:
            continue
        a, b = sm.get(key), cm.get(key)
        is_count = isinstance(a, int) or isinstance(b, int)
        if is_count and not tol.counts_exact:
            continue
        px = key.startswith("detection_error_px")
        check(key, a, b, tol.atol_px if px and tol.atol_px is not None else tol.atol, exact=is_count)
    return diffs, n


#: Largest golden file read [bytes] (a shipped one is ~6 kB) and its deepest nesting (a golden file has 4 levels).
MAX_GOLDEN_BYTES = 1 << 20
MAX_GOLDEN_DEPTH = 6
#: The entry keys of a form, the forms a file may hold, the most metrics an entry may store.
ENTRY_KEYS = ("backend", "steps", "trajectory", "metrics")
FORMS = ("ci", "full")
MAX_METRICS = 1000
_SEGMENT_KEY = re.compile(r"segment\[[0-9.e+-]{1,24},[0-9.e+-]{1,24}\]\.max_norm_g")


class GoldenError(ValueError):
    """A golden file that is not one (unreadable, not strict JSON, too deep or large, off the schema of
    :func:`validate`): one line naming the file and the field, never the file's content."""


def _nth(i: int) -> str:
    return f"key {i + 1}"


def _keys(path: Path, where: str, m: dict[str, Any], known: Sequence[str], required: Sequence[str]) -> None:
    for i, k in enumerate(m):
        if k not in known:
            at = f"{where.rstrip('.')}, {_nth(i)}" if where else _nth(i)
            raise GoldenError(f"{path}: {at}: not one of {', '.join(known)}")
    for k in required:
        if k not in m:
            raise GoldenError(f"{path}: {where}{k}: missing")


def _value(v: Any) -> bool:
    """A stored value: null, an integer within 2^63 or a finite float (never a boolean)."""
    from tfservo.runner.runfiles import is_number

    return v is None or is_number(v)


def validate(data: Any, path: Path) -> dict[str, Any]:
    """``data`` if it is a golden file of the scenario ``path.stem``: ``{"scenario": NAME, "forms": {FORM: entry}}``
    with FORM in :data:`FORMS`; each entry exactly :data:`ENTRY_KEYS`: ``backend`` a short string or null,
    ``steps`` an integer >= 0, ``trajectory`` ``t`` (at most len(TIME_FRACTIONS) finite times) and each of
    :data:`COLUMNS` (that many finite numbers or nulls), ``metrics`` at most :data:`MAX_METRICS` keys of
    :data:`METRICS` or ``segment[t0,t1].max_norm_g``, each a finite number or null. Else :class:`GoldenError`."""
    if not isinstance(data, dict):
        raise GoldenError(f"{path}: not a golden file (a JSON object expected)")
    _keys(path, "", data, ("scenario", "forms"), ("scenario", "forms"))
    if data["scenario"] != path.stem:
        raise GoldenError(f"{path}: scenario: not {path.stem!r} (the file's name)")
    forms = data["forms"]
    if not isinstance(forms, dict):
        raise GoldenError(f"{path}: forms: not an object")
    _keys(path, "forms.", forms, FORMS, ())
    for form, entry in forms.items():
        w = f"forms.{form}."
        if not isinstance(entry, dict):
            raise GoldenError(f"{path}: forms.{form}: not an object")
        _keys(path, w, entry, ENTRY_KEYS, ENTRY_KEYS)
        b = entry["backend"]
        if not (b is None or (isinstance(b, str) and len(b) <= 64)):
            raise GoldenError(f"{path}: {w}backend: not a short string or null")
        s = entry["steps"]
        if not (isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 2**63):
            raise GoldenError(f"{path}: {w}steps: not an integer >= 0")
        tr = entry["trajectory"]
        if not isinstance(tr, dict):
            raise GoldenError(f"{path}: {w}trajectory: not an object")
        cols = ("t", *COLUMNS)
        _keys(path, f"{w}trajectory.", tr, cols, cols)
        t = tr["t"]
        if not (isinstance(t, list) and len(t) <= len(TIME_FRACTIONS) and all(_value(x) and x is not None for x in t)):
            raise GoldenError(f"{path}: {w}trajectory.t: not a list of at most {len(TIME_FRACTIONS)} finite times")
        for c in COLUMNS:
            col = tr[c]
            if not (isinstance(col, list) and len(col) == len(t) and all(_value(x) for x in col)):
                raise GoldenError(f"{path}: {w}trajectory.{c}: not a list of {len(t)} finite numbers or nulls")
        mets = entry["metrics"]
        if not isinstance(mets, dict) or len(mets) > MAX_METRICS:
            raise GoldenError(f"{path}: {w}metrics: not an object of at most {MAX_METRICS} metrics")
        for i, (k, v) in enumerate(mets.items()):
            if k not in METRICS and not _SEGMENT_KEY.fullmatch(k):
                raise GoldenError(f"{path}: {w}metrics, {_nth(i)}: not a stored metric")
            if not _value(v):
                raise GoldenError(f"{path}: {w}metrics.{k}: not a finite number or null")
    return data


def _read(path: Path) -> dict[str, Any]:
    """The golden file at ``path`` (validated), or ``{}`` where there is none; :class:`GoldenError` if it is bad."""
    from tfservo.runner.runfiles import FileError, load_json

    try:
        data = load_json(path, max_bytes=MAX_GOLDEN_BYTES, max_depth=MAX_GOLDEN_DEPTH)
    except FileNotFoundError:
        return {}
    except FileError as e:
        raise GoldenError(f"{path}: not a golden file: {str(e).removeprefix(f'{path}: ')}") from None
    return validate(data, path)


def _write(path: Path, data: Mapping[str, Any]) -> None:
    from tfservo.runner.outputs import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n")


def check_run(
    scenario_file: Path,
    name: str,
    form: str,
    trajectory: Mapping[str, Any],
    metrics: Mapping[str, Any],
    *,
    update: bool = False,
    completed: bool = True,
) -> Outcome:
    """Compare a finished run with its stored golden entry (``form``: ``ci`` or ``full``), or with ``update``
    store it and list what changed. A run that did not complete is never stored (``skipped``)."""
    path = golden_path(scenario_file, name)
    if not completed:
        return Outcome("skipped", path, ["the run did not complete"])
    try:
        data = _read(path)
    except GoldenError as e:  # neither compared nor overwritten: a reviewer fixes or removes it
        return Outcome("invalid", path, error=f"{e} (fix or remove it; --update-golden then stores a new one)")
    current = snapshot(trajectory, metrics)
    stored = data.get("forms", {}).get(form)
    tol = TOLERANCES.get(str(current["backend"]), TOLERANCES["mujoco"])
    if update:
        if stored is None:
            diffs, n = [f"new entry: {len(current['trajectory']['t'])} times, {len(current['metrics'])} metrics"], 0
        else:
            diffs, n = compare(stored, current, Tolerance(0.0, 0.0))
        data = {"scenario": name, "forms": {**data.get("forms", {}), form: current}}
        _write(path, data)
        return Outcome("updated", path, diffs, n)
    if stored is None:
        return Outcome("missing", path)
    diffs, n = compare(stored, current, tol)
    return Outcome("moved" if diffs else "match", path, diffs, n)


def resolve_references(data: dict[str, Any], scenario_file: Path, form: str) -> dict[str, Any]:
    """A scenario mapping with each ``golden_<metric>`` name in its ``expect:`` bounds (and, for the ``ci`` form, its
    ``ci: expect:`` bounds) replaced by the value stored for ``form``, so the resolved scenario records the number it
    was checked against. A name without a stored value stays: its check fails (:func:`tfservo.runner.metrics.run_checks`
    evaluates an unknown name as no bound)."""
    name = data.get("name")
    blocks = [data.get("expect")]
    if form == "ci" and isinstance(data.get("ci"), dict):
        blocks.append(data["ci"].get("expect"))
    if not isinstance(name, str) or not any(isinstance(b, dict) for b in blocks):
        return data
    if "golden_" not in json.dumps(blocks, default=str):  # no reference named: the golden file is not read
        return data
    env = {k: v for k, v in reference_env(scenario_file, name, form).items() if v is not None}

    def sub(v: Any) -> Any:
        if isinstance(v, str):
            return re.sub(r"\bgolden_[a-z0-9_]+\b", lambda m: repr(env[m[0]]) if m[0] in env else m[0], v)
        if isinstance(v, dict):
            return {k: sub(x) for k, x in v.items()}
        return v

    out = dict(data)
    if isinstance(out.get("expect"), dict):
        out["expect"] = sub(out["expect"])
    if form == "ci" and isinstance(out.get("ci"), dict) and isinstance(out["ci"].get("expect"), dict):
        out["ci"] = {**out["ci"], "expect": sub(out["ci"]["expect"])}
    return out


def reference_env(scenario_file: Path | None, name: str, form: str) -> dict[str, float | None]:
    """The ``golden_<metric>`` bound names with the values stored for this scenario's form (None where the file
    or the entry is absent: a check against None fails)."""
    env: dict[str, float | None] = dict.fromkeys(REFERENCE_NAMES)
    if scenario_file is None:
        return env
    stored = _read(golden_path(scenario_file, name)).get("forms", {}).get(form)
    if stored:
        for ref, key in zip(REFERENCE_NAMES, METRICS, strict=True):
            v = stored.get("metrics", {}).get(key)
            env[ref] = None if v is None else float(v)
    return env


class FinishedRun(Protocol):
    """What :func:`for_suite` reads of a run's :class:`tfservo.Result`."""

    @property
    def trajectory(self) -> Any:
        """The trajectory (a mapping of columns)."""
        ...

    @property
    def metrics(self) -> Mapping[str, Any]:
        """metrics.json."""
        ...

    @property
    def error(self) -> str | None:
        """Why the run failed, or None."""
        ...

    @property
    def interrupted(self) -> bool:
        """Whether it was stopped."""
        ...


def for_suite(
    scenario_file: Path,
    name: str,
    *,
    ci: bool,
    overrides: Sequence[str],
    result: FinishedRun | None,
    update: bool = False,
) -> Outcome:
    """The suite's hook (:func:`tfservo.apps.suite.run_suite`): compare (or ``update``) one scenario's run in its form
    (``ci`` or ``full``); skipped with ``--set`` overrides (another scenario) or for a run that did not finish."""
    path = golden_path(scenario_file, name)
    if overrides:
        return Outcome("skipped", path, [])
    if result is None:
        return Outcome("skipped", path, [])
    return check_run(
        scenario_file,
        name,
        "ci" if ci else "full",
        result.trajectory,
        result.metrics,
        update=update,
        completed=result.error is None and not result.interrupted,
    )
