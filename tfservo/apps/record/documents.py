"""The texts of a recording: the scenario, the metrics and the events log.

Entity layout:

- ``docs/scenario``  Markdown: the scenario's name, signal units, eps_f and bound, its YAML (static, at the start)
- ``docs/metrics``   Markdown: the run's metrics and checks (static, at the end), or a line saying the run stopped
- ``checks``         TextLog at the end of the run: one line per check, coloured by its level (pass INFO green,
  FAIL ERROR red, not evaluated WARN yellow; :data:`STATUS_LEVELS`)
- ``events``         TextLog on ``sim_time`` [s]: what happened -- calibration result, c_r segment changes,
  saturation start / stop, target lost / found, simulator warnings, errors, and the final verdict
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from tfservo.apps.record.common import time_index
from tfservo.core.text import code_fence, escape_markdown
from tfservo.runner import metrics as metrics_mod

_LEVELS = {"trace": "TRACE", "debug": "DEBUG", "info": "INFO", "warn": "WARN", "warning": "WARN",
           "error": "ERROR", "critical": "CRITICAL"}  # fmt: skip


#: How each check status reads in the Metrics document. Rerun 0.41's Markdown has no colours (and its fonts no
#: colour emoji): the colours are in the ``checks`` log (:data:`STATUS_LEVELS`), the marks here.
STATUS_MARKS = {"pass": "✔ pass", "fail": "✖ **FAIL**", "not_evaluated": "○ not evaluated"}
#: The TextLog level of each check status in the ``checks`` log: the viewer colours INFO green, ERROR red and
#: WARN yellow.
STATUS_LEVELS = {"pass": "INFO", "fail": "ERROR", "not_evaluated": "WARN"}


def check_status(check: Mapping[str, Any]) -> str:
    """``pass``, ``fail`` or ``not_evaluated``: :func:`tfservo.runner.metrics.check_status` (the ``status`` field, else
    ``passed``)."""
    return metrics_mod.check_status(check)


def readable(v: object) -> str:
    """A metrics value as a person reads it: yes / no, — for None, 4 significant digits, lists as (a, b, c),
    mappings as ``key: value`` pairs; Markdown table cells escaped."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if v is None:
        return "—"
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return "—" if f != f else f"{f:.4g}"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, Mapping):
        return "; ".join(f"{k}: {readable(x)}" for k, x in v.items()) or "none"
    if isinstance(v, (list, tuple, np.ndarray)):
        items = list(v)
        return "(" + ", ".join(readable(x) for x in items) + ")" if items else "none"
    return escape_markdown(" ".join(str(v).split("\n")))  # one line, shown literally (tfservo.core.text)


def _table(header: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def check_line(check: Mapping[str, Any]) -> str:
    """One check as a line: 'pass  final_norm_zhat = 0.0004 <= 0.02' (FAIL, not evaluated likewise)."""
    st = {"pass": "pass", "fail": "FAIL", "not_evaluated": "not evaluated"}.get(check_status(check), "?")
    value = readable(check.get("value"))
    text = f"{st:<13}  {check.get('name')} = {value} {check.get('op', '<=')} {readable(check.get('bound'))}"
    return text + (f" ({check['reason']})" if check.get("reason") else "")


# metrics.json keys shown in their own sections, not in the key/value table
_OWN_SECTION = ("checks", "segments", "events", "theory", "calibration", "prior")


def metrics_markdown(metrics: Mapping[str, Any], *, ids: Mapping[str, str] | None = None) -> str:
    """Metrics (metrics.json's keys and values, in its units) as Markdown, for the Metrics panel.

    It leads with the checks -- a verdict line (pass / FAIL / not evaluated counts) and a table with a coloured
    mark per check (:data:`STATUS_MARKS`, :func:`check_status`) -- then the run's values (:func:`readable`:
    yes / no, —, 4 digits, no dicts), the motion's segments, the theory known before the run and the
    calibration. ``ids``: name -> value lines put first (the recording's application and recording ids)."""
    lines: list[str] = []
    checks = list(metrics.get("checks") or [])
    if checks:
        counts = metrics_mod.count_statuses(checks)
        verdict = "FAIL" if counts["fail"] else "pass"
        lines += [f"# Checks: {verdict}", ""]
        lines.append(
            f"{counts['pass']} pass, {counts['fail']} FAIL, {counts['not_evaluated']} not evaluated"
            + ("" if metrics.get("error") is None else f"; the run failed: {readable(metrics['error'])}")
        )
        lines.append("")
        rows = []
        for c in checks:
            st = check_status(c)
            mark, name = STATUS_MARKS.get(st, st), f"`{c.get('name')}`"
            bound = readable(c.get("bound")) + (f" ({readable(c['reason'])})" if c.get("reason") else "")
            rows.append((mark, name, readable(c.get("value")), str(c.get("op", "<=")), bound))
        lines += _table(("", "check", "value", "", "bound"), rows)
        lines.append("")
    else:
        lines += ["# Checks: none", "", "The scenario has no `expect:` block.", ""]
    if ids:
        lines += [f"{k}: `{v}`  " for k, v in ids.items()]
        lines.append("")
    lines += ["## Run", ""]
    lines += _table(("key", "value"), [(k, readable(v)) for k, v in metrics.items() if k not in _OWN_SECTION])
    segs = metrics.get("segments") or []
    if segs:
        lines += ["", "## Segments of c_r", ""]
        lines += _table(
            ("t0 [s]", "t1 [s]", "c_r", "max ‖g‖", "max ‖g‖ after settle"),
            [
                (
                    readable(s.get("t0")),
                    readable(s.get("t1")),
                    readable(s.get("label") or s.get("c_r")),
                    readable(s.get("max_norm_g")),
                    readable(s.get("max_norm_g_after_settle")),
                )
                for s in segs
            ],
        )
    for key, title in (("theory", "Theory (before the run)"), ("calibration", "Calibration")):
        sub = metrics.get(key)
        if isinstance(sub, Mapping) and sub:
            lines += ["", f"## {title}", ""]
            lines += _table(("key", "value"), [(k, readable(v)) for k, v in sub.items() if not isinstance(v, Mapping)])
    return "\n".join(lines) + "\n"


def scenario_markdown(name: str, text: str, *, units: str, values: Mapping[str, float]) -> str:
    """The scenario document: ``name``, the signal ``units``, the values known before the run (``values``: the
    bounds' names as in the norm plot -> value, units of ||g||), the scenario's YAML ``text``."""
    known = "".join(f"- {k} = {readable(v)}\n" for k, v in values.items())
    fence = code_fence(text)  # a description with ``` in it cannot close the block
    return f"# Scenario `{name}`\n\nsignal units: {units}\n\n{known}\n{fence}yaml\n{text.rstrip()}\n{fence}\n"


class Documents:
    """Logs the text documents and the events log of one recording."""

    def __init__(self, rec: rr.RecordingStream) -> None:
        self._rec = rec

    def log_scenario(self, name: str, text: str, *, units: str, values: Mapping[str, float]) -> None:
        """The scenario document (static), see ``scenario_markdown``."""
        self._markdown("docs/scenario", scenario_markdown(name, text, units=units, values=values))

    def log_metrics(self, metrics: Mapping[str, Any], ids: Mapping[str, str] | None = None) -> None:
        """The metrics document (static), as made by ``metrics_markdown``."""
        self._markdown("docs/metrics", metrics_markdown(metrics, ids=ids))

    def log_checks(self, t: float, checks: list[Mapping[str, Any]]) -> None:
        """The ``checks`` log at ``t`` [s]: one coloured line per check (:func:`check_line`)."""
        if not checks:
            return
        st = [check_status(c) for c in checks]
        self._rec.send_columns(
            "checks",
            indexes=time_index([float(t)] * len(checks)),
            columns=rr.TextLog.columns(
                text=[check_line(c) for c in checks], level=[STATUS_LEVELS.get(x, "WARN") for x in st]
            ),
        )

    def log_stopped(self, reason: str) -> None:
        """In place of the metrics: a document saying the run stopped (``reason``, e.g. "interrupted")."""
        self._markdown("docs/metrics", f"# Run {reason}\n")

    def log_event(self, t: float, level: str, text: str) -> None:
        """One ``events`` entry at ``t`` [s]; ``level`` as in logging (info, warn, error, ...; any case)."""
        lvl = _LEVELS.get(level.lower(), level.upper())
        self._rec.send_columns(
            "events",
            indexes=time_index([float(t)]),
            columns=rr.TextLog.columns(text=[text], level=[lvl]),
        )

    def _markdown(self, path: str, text: str) -> None:
        self._rec.log(path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
