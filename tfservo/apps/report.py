"""Summary page over several run directories (each with metrics.json, figure.png and run.json).

One row per run directory (:func:`run_row`): the directory and its scenario, the status (pass, fail, not
evaluated: no check failed but some could not be evaluated; run failed, interrupted, no checks, no metrics), the
checks counted by status, the ``--set`` overrides, backend, simulated duration, start time (UTC) and tfservo
version from ``run.json`` (:mod:`tfservo.runner.runinfo`), the main metrics and links to the run's files (recording,
metrics, scenario, trajectory). Two runs of one scenario differ by their directory and their overrides. Above the
table, the runs and the checks counted by status; below it, each run's figure, all at one size, with its checks.

HTML output is self-contained (figures embedded as base64 PNG; the links are relative to the report's folder);
Markdown output links the figures the same way. Missing files or keys are shown as "–", never an error: a report
is most useful exactly when some run went wrong. A run directory without metrics.json (a run killed before it
finished) is a row marked ``no metrics``; an interrupted run shows where it stopped (``interrupted (loop)``). A
metrics.json or run.json that is not one (not strict JSON, too deep or large, a key of the wrong type:
:mod:`tfservo.runner.runfiles`) is not shown: the row says which file and which field is wrong
(``invalid metrics``).
Files are read and linked only as regular files (a symlink planted as metrics.json or figure.png is neither
followed nor embedded) and the page is written through a temporary file and a rename.
"""

from __future__ import annotations

import base64
import html
import os
import urllib.parse
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tfservo.core.text import escape_control, escape_markdown
from tfservo.runner import outputs, runinfo
from tfservo.runner.metrics import FAIL, NOT_EVALUATED, PASS, STATUSES, check_status, count_statuses
from tfservo.runner.outputs import LOCK_NAME, RUN_FILES, read_regular, write_text_atomic
from tfservo.runner.runfiles import check_metrics, load_json

# Summary columns: (metrics key, header, format)
COLUMNS = (
    ("max_norm_g_after", "max ‖g‖ after t", "{:.3g}"),
    ("final_norm_zhat", "final ‖ẑ‖", "{:.3g}"),
    ("at_rest", "at rest", "{}"),
    ("gamma1_observed", "γ1 observed", "{:.3g}"),
    ("wall_s", "wall [s]", "{:.2f}"),
)
#: The files a row links to, by label, when the run directory has them.
LINKS = (
    ("recording", "recording.rrd"),
    ("metrics", "metrics.json"),
    ("scenario", "scenario.resolved.yaml"),
    ("trajectory", "trajectory.csv"),
    ("figure", "figure.png"),
)
MISSING = "–"
#: A run's status when every check passed / one failed / none failed but some could not be evaluated.
RUN_PASS, RUN_FAIL, RUN_NOT_EVALUATED = "pass", "fail", "not evaluated"


def _fmt(value: object, spec: str = "{}") -> str:
    """A metrics value for a table cell (MISSING for None)."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, dict) and set(value) == {"t", "value"}:  # max_norm_g_after
        return f"{_fmt(value['value'], spec)} (t ≥ {value['t']:g} s)"
    if isinstance(value, dict):  # e.g. detection_error_px = {median, max}
        return ", ".join(f"{k}={_fmt(v, spec)}" for k, v in value.items())
    try:
        return spec.format(value)
    except (ValueError, TypeError):
        return str(value)


#: Largest metrics.json and figure.png a report reads [bytes] (a planted huge file is a row's error, not a hang).
MAX_METRICS_BYTES = 16 << 20
MAX_FIGURE_BYTES = 32 << 20


def is_run_dir(d: Path) -> bool:
    """``d`` is a directory a run wrote into (metrics.json, or the files a run writes first: an incomplete run)."""
    return d.is_dir() and any((d / n).exists() or (d / n).is_symlink() for n in RUN_FILES + (LOCK_NAME,))


def _load(run_dir: Path) -> dict:
    """metrics.json of a run as a dict (an ``_error`` key says why it could not be read, or that there is none;
    ``_invalid`` that the file is there but is not a metrics.json). Read only as a regular file (never through a
    symlink), at most MAX_METRICS_BYTES, strict JSON, every key the report reads of its type
    (:func:`tfservo.runner.runfiles.check_metrics`)."""
    path = Path(run_dir) / "metrics.json"
    if not (path.exists() or path.is_symlink()):
        return {"scenario": Path(run_dir).name, "_error": "no metrics.json (the run did not finish)"}
    try:
        data = check_metrics(load_json(path, max_bytes=MAX_METRICS_BYTES), path)
    except (OSError, ValueError) as e:  # FileError names the file and the field
        why = str(e).removeprefix(f"{path}: ")
        return {"scenario": Path(run_dir).name, "_error": f"{path.name}: {why}", "_invalid": True}
    data.setdefault("scenario", Path(run_dir).name)
    return data


def _info(run_dir: Path) -> tuple[dict[str, Any] | None, str | None]:
    """run.json (None where there is none or it is invalid) and why it is invalid (None when it is not)."""
    try:
        return runinfo.read(run_dir), None
    except (OSError, ValueError) as e:
        return None, f"{runinfo.FILE}: {str(e).removeprefix(f'{Path(run_dir) / runinfo.FILE}: ')}"


def _figure_png(path: Path) -> bytes | None:
    """figure.png's bytes if it is a regular file (never through a symlink) of at most MAX_FIGURE_BYTES."""
    try:
        return read_regular(path, max_bytes=MAX_FIGURE_BYTES)
    except OSError:
        return None


@dataclass
class RunRow:
    """One run directory as the report shows it."""

    run_dir: Path  #: the directory as given
    metrics: dict[str, Any]  #: metrics.json (``_error`` when unreadable)
    info: dict[str, Any] | None  #: run.json (None for runs without one)
    status: str  #: pass | fail | not evaluated | run failed | interrupted [(stage)] | no checks | no metrics
    counts: dict[str, int]  #: the checks by status (:data:`tfservo.runner.metrics.STATUSES`)
    files: dict[str, Path] = field(default_factory=dict)  #: LINKS label -> existing file
    info_error: str | None = None  #: why run.json is invalid (then ``info`` is None)

    @property
    def scenario(self) -> str:
        """The scenario's name."""
        return str(self.metrics.get("scenario") or (self.info or {}).get("scenario") or self.run_dir.name)

    @property
    def overrides(self) -> list[str]:
        """The ``--set`` overrides of the run (with ``ci`` when its ``ci:`` block was applied)."""
        info = self.info or {}
        return (["(ci form)"] if info.get("ci") else []) + [str(o) for o in info.get("overrides") or []]

    @property
    def duration(self) -> str:
        """Simulated time run, and asked for where they differ (an early end)."""
        sim_s, want = self.metrics.get("sim_s"), (self.info or {}).get("duration_s")
        if sim_s is None and want is None:
            return MISSING
        if sim_s is None:
            return f"{want:g} s"
        if want is not None and sim_s < want - 0.5:
            return f"{sim_s:.3g} of {want:g} s"
        return f"{want if want is not None else sim_s:g} s"

    @property
    def backend(self) -> str:
        """The backend."""
        return str(self.metrics.get("backend") or (self.info or {}).get("backend") or MISSING)


def _run_status(m: dict, counts: dict[str, int]) -> str:
    if "_error" in m:
        return "invalid metrics" if m.get("_invalid") else "no metrics"
    if m.get("interrupted"):
        return f"interrupted ({m['stopped_in']})" if m.get("stopped_in") else "interrupted"
    if m.get("error"):
        return "run failed"
    if not m.get("checks"):
        return "no checks"
    if counts[FAIL]:
        return RUN_FAIL
    return RUN_NOT_EVALUATED if counts[NOT_EVALUATED] else RUN_PASS


def run_row(run_dir: Path | str) -> RunRow:
    """The report's row of one run directory (missing files are tolerated)."""
    d = Path(run_dir)
    m = _load(d)
    counts = count_statuses(m.get("checks") or [])
    files = {label: d / name for label, name in LINKS if (d / name).is_file() and not (d / name).is_symlink()}
    info, info_error = _info(d)
    return RunRow(d, m, info, _run_status(m, counts), counts, files, info_error)


def summary(rows: list[RunRow]) -> dict[str, dict[str, int]]:
    """Runs by status and checks by status over ``rows``: ``{"runs": {...}, "checks": {...}}``."""
    checks = dict.fromkeys(STATUSES, 0)
    for r in rows:
        for k, v in r.counts.items():
            checks[k] += v
    return {"runs": dict(Counter(r.status for r in rows)), "checks": checks}


def _labels(rows: list[RunRow]) -> list[str]:
    """The directory of each run, as short as keeps them apart (its name; its path where names repeat)."""
    names = [r.run_dir.name for r in rows]
    repeated = {n for n, c in Counter(names).items() if c > 1}
    return [str(r.run_dir) if r.run_dir.name in repeated else r.run_dir.name for r in rows]


def build_report(run_dirs: list[Path], out: Path) -> Path:
    """Write a report over ``run_dirs`` to ``out`` (``.html`` or ``.md``) and return ``out``."""
    out = Path(out)
    rows = [run_row(d) for d in run_dirs]
    if out.suffix.lower() == ".md":
        text = _markdown(rows, out)
    elif out.suffix.lower() in (".html", ".htm"):
        text = _html(rows, out)
    else:
        raise ValueError(f"report output must end in .html or .md, got {out.name!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    outputs.remove_temporaries(out.parent, (out.name,), older_than_s=outputs.STALE_S)  # a killed report's
    return write_text_atomic(out, text)


def _rel(path: Path, out: Path) -> str:
    """A link to ``path`` from the report: its path relative to the report's folder, forward slashes, quoted
    (``urllib.parse.quote``) and starting with ``./``, so that no part of a directory's name (``javascript:``, ``#``,
    ``?``, a space, a parenthesis) can be read as a scheme, a fragment or the end of a Markdown link."""
    rel = Path(os.path.relpath(path.resolve(), out.resolve().parent)).as_posix()
    return "./" + urllib.parse.quote(rel, safe="/")


def _h(text: str) -> str:
    """Text copied into the HTML page: control characters escaped (:func:`tfservo.core.text.escape_control`), then
    ``html.escape``."""
    return html.escape(escape_control(text))


def _md(text: object) -> str:
    """Text from a run directory or its files as Markdown shows it literally, on one line
    (:func:`tfservo.core.text.escape_markdown`)."""
    return escape_markdown(text)


def _summary_text(rows: list[RunRow]) -> tuple[str, str]:
    s = summary(rows)
    runs = ", ".join(f"{n} {k}" for k, n in sorted(s["runs"].items(), key=lambda kv: _ORDER.get(kv[0], 9)))
    c = s["checks"]
    checks = f"{c[PASS]} passed, {c[FAIL]} failed, {c[NOT_EVALUATED]} not evaluated"
    return f"{len(rows)} runs: {runs}", f"checks: {checks}"


_ORDER = {RUN_PASS: 0, RUN_FAIL: 1, RUN_NOT_EVALUATED: 2}


def _check_cells(c: dict) -> tuple[str, str, str, str]:
    """(name, value, bound, status text) of one check."""
    st = check_status(c)
    status = {PASS: "pass", FAIL: "FAIL", NOT_EVALUATED: "not evaluated"}[st]
    if c.get("reason") and st != PASS:
        status += f": {c['reason']}"
    return str(c.get("name")), _fmt(c.get("value"), "{:.4g}"), _fmt(c.get("bound"), "{:.4g}"), status


# ------------------------------------------------------------------------------------------------ Markdown
def _markdown(rows: list[RunRow], out: Path) -> str:
    head = ["run", "scenario", "status", "checks (pass/fail/N/E)", "overrides", "backend", "duration", "started (UTC)"]
    head += ["version"] + [h for _, h, _ in COLUMNS]
    runs, checks = (_md(t) for t in _summary_text(rows))  # a status names a tampered metrics.json's stage
    lines = ["# tfservo runs", "", f"{runs}; {checks}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    labels = _labels(rows)
    for label, r in zip(labels, rows, strict=True):
        info = r.info or {}
        cells = [label, r.scenario, r.status, "/".join(str(r.counts[k]) for k in STATUSES)]
        cells += [" ".join(r.overrides) or MISSING, r.backend, r.duration, str(info.get("started_at") or MISSING)]
        cells += [str(info.get("tfservo_version") or MISSING)] + [_fmt(r.metrics.get(k), s) for k, _, s in COLUMNS]
        lines.append("| " + " | ".join(_md(c) for c in cells) + " |")
    for label, r in zip(labels, rows, strict=True):
        lines += ["", f"## {_md(label)} ({_md(r.scenario)})", ""]
        if r.overrides:
            lines.append("overrides: " + ", ".join(_md(o) for o in r.overrides))
        links = [f"[{k}]({_rel(p, out)})" for k, p in r.files.items()]
        lines += ["files: " + (", ".join(links) or MISSING), ""]
        if "_error" in r.metrics:
            lines.append(f"*{_md(r.metrics['_error'])}*")
        if r.info_error:
            lines.append(f"*{_md(r.info_error)}*")
        checks_ = r.metrics.get("checks") or []
        if checks_:
            lines += ["| check | value | bound | status |", "|---|---|---|---|"]
            lines += ["| " + " | ".join(_md(x) for x in _check_cells(c)) + " |" for c in checks_]
            lines.append("")
        if "figure" in r.files:
            lines.append(f"![{_md(label)}]({_rel(r.files['figure'], out)})")
        else:
            lines.append("*no figure.png*")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------- HTML
#: Every figure is shown at this width [CSS px], aspect kept: one scale, so the same text size in every figure.
FIGURE_WIDTH_PX = 600
_CSS = """
body { font-family: "DejaVu Sans", system-ui, sans-serif; margin: 1.2em 1.5em; color: #222; font-size: 14px; }
h1 { font-size: 1.5em; margin: 0 0 0.3em; }
.summary { margin: 0.2em 0 0.8em; font-size: 1.05em; }
.summary span { display: inline-block; padding: 0.1em 0.5em; margin-right: 0.4em; border-radius: 3px; }
table { border-collapse: collapse; margin: 0.4em 0 1.2em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; vertical-align: top; white-space: nowrap; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.st-pass { background: #dff3e3; color: #1a5e2a; font-weight: 600; }
.st-fail { background: #f9dcd8; color: #8e2418; font-weight: 600; }
.st-ne { background: #fdf1cf; color: #7a5800; font-weight: 600; }
.st-other { background: #e8e8e8; color: #444; font-weight: 600; }
code { font-size: 0.95em; background: #f4f4f4; padding: 0 0.2em; }
.dir { font-weight: 600; } .scn { color: #555; font-size: 0.9em; }
.figs { display: flex; flex-wrap: wrap; gap: 1.2em; align-items: flex-start; }
figure { margin: 0; width: WIDTHpx; }
figure img { width: WIDTHpx; height: auto; border: 1px solid #ddd; }
figcaption { margin-bottom: 0.3em; }
figure table { font-size: 0.8em; width: 100%; } figure td.l { white-space: normal; }
""".replace("WIDTH", str(FIGURE_WIDTH_PX))


_LEFT = ("run", "status", "overrides", "files")


def _cls(status: str) -> str:
    return {RUN_PASS: "st-pass", RUN_FAIL: "st-fail", RUN_NOT_EVALUATED: "st-ne", NOT_EVALUATED: "st-ne"}.get(
        status, "st-other"
    )


def _html(rows: list[RunRow], out: Path) -> str:
    e = _h
    labels = _labels(rows)
    head = ["run", "status", "checks", "overrides", "backend", "duration", "started (UTC)", "version", "files"]
    head += [h for _, h, _ in COLUMNS]
    body: list[str] = []
    for label, r in zip(labels, rows, strict=True):
        info = r.info or {}
        n = r.counts
        checks = f"{n[PASS]} pass · {n[FAIL]} fail · {n[NOT_EVALUATED]} N/E" if r.metrics.get("checks") else MISSING
        overrides = " ".join(f"<code>{e(o)}</code>" for o in r.overrides) or MISSING
        links = " ".join(f'<a href="{e(_rel(p, out))}">{e(k)}</a>' for k, p in r.files.items()) or MISSING
        cells = [
            f'<td class="l"><a class="dir" href="#run-{len(body)}">{e(label)}</a><br>'
            f'<span class="scn">{e(r.scenario)}</span></td>',
            f'<td class="l {_cls(r.status)}">{e(r.status)}</td>',
            f"<td>{checks}</td>",
            f'<td class="l">{overrides}</td>',
            f"<td>{e(r.backend)}</td>",
            f"<td>{e(r.duration)}</td>",
            f"<td>{e(str(info.get('started_at') or MISSING).replace('T', ' ').rstrip('Z'))}</td>",
            f"<td>{e(str(info.get('tfservo_version') or MISSING))}</td>",
            f'<td class="l">{links}</td>',
        ]
        cells += [f"<td>{e(_fmt(r.metrics.get(k), spec))}</td>" for k, _, spec in COLUMNS]
        body.append("<tr>" + "".join(cells) + "</tr>")
    table = (
        '<table class="runs"><thead><tr>'
        + "".join(f'<th class="{"l" if h in _LEFT else ""}">{e(h)}</th>' for h in head)
        + "</tr></thead><tbody>"
        + "".join(body)
        + "</tbody></table>"
    )
    s = summary(rows)
    badges = "".join(
        f'<span class="{_cls(k)}">{n} {e(k)}</span>'
        for k, n in sorted(s["runs"].items(), key=lambda kv: _ORDER.get(kv[0], 9))
    )
    c = s["checks"]
    summary_html = (
        f'<p class="summary">{len(rows)} runs: {badges} checks: {c[PASS]} passed, {c[FAIL]} failed, '
        f"{c[NOT_EVALUATED]} not evaluated</p>"
    )
    figs = []
    for i, (label, r) in enumerate(zip(labels, rows, strict=True)):
        png = _figure_png(r.files["figure"]) if "figure" in r.files else None
        if png is not None:
            b64 = base64.b64encode(png).decode("ascii")
            img = (
                f'<a href="{e(_rel(r.files["figure"], out))}"><img alt="figure of {e(label)}" '
                f'src="data:image/png;base64,{b64}"></a>'
            )
        else:
            img = f"<p><em>no figure.png in {e(str(r.run_dir))}</em></p>"
        err = f"<p><em>{e(r.metrics['_error'])}</em></p>" if "_error" in r.metrics else ""
        err += f"<p><em>{e(r.info_error)}</em></p>" if r.info_error else ""
        if r.metrics.get("error"):
            err += f"<p><em>run failed: {e(str(r.metrics['error']))}</em></p>"
        checks_ = r.metrics.get("checks") or []
        ctab = ""
        if checks_:
            ctab = '<table><tr><th class="l">check</th><th>value</th><th>bound</th><th class="l">status</th></tr>'
            for ch in checks_:
                name, v, b, st = _check_cells(ch)
                ctab += (
                    f'<tr><td class="l">{e(name)}</td><td>{e(v)}</td><td>{e(b)}</td>'
                    f'<td class="l {_cls(check_status(ch))}">{e(st)}</td></tr>'
                )
            ctab += "</table>"
        over = " ".join(f"<code>{e(o)}</code>" for o in r.overrides)
        cap = (
            f'<span class="dir">{e(label)}</span> <span class="scn">{e(r.scenario)}</span> '
            f'<span class="{_cls(r.status)}">{e(r.status)}</span>' + (f"<br>{over}" if over else "")
        )
        figs.append(f'<figure id="run-{i}"><figcaption>{cap}</figcaption>{err}{img}{ctab}</figure>')
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>tfservo runs</title>'
        f"<style>{_CSS}</style></head><body><h1>tfservo runs</h1>{summary_html}{table}"
        f'<div class="figs">{"".join(figs)}</div></body></html>\n'
    )
