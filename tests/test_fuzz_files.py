"""Fuzzing golden files and run directories (issue 17, item 9): valid files mutated by the hundred.

Mutations of the JSON files (a golden file, metrics.json, run.json): a value replaced by another type or an extreme
(null, booleans, text, 2^63, 2^200, 1e308, NaN and Infinity literals, 1e999, lists, objects), a key deleted or an
unknown one added, a value wrapped in deep nesting (up to 100,000 levels), a list cut short or grown; then the text
truncated, a byte changed or a non-UTF-8 byte inserted. trajectory.csv: a header column renamed, a row cut short or
grown, a value made text, NaN or 1e999, a line deleted or duplicated, a byte changed. A file may also be replaced by
a directory, a FIFO or a symlink, or removed.

Required, in-process (cheap, ``TFSERVO_FUZZ_FILES`` examples each, default 300): the golden comparison gives an
outcome (``match``, ``moved`` or ``invalid`` with one line naming the file), never an exception; ``report`` rows
and pages are built for any run directory; ``analyze --run``'s reader returns or refuses with one line naming the
file. End to end (``TFSERVO_FUZZ_FILE_RUNS`` each, default 8): ``tfservo check`` with a mutated golden file exits
0, 1 or 2 with no traceback, ``check.json``'s ``exit_code`` equals the process's, and a golden file found invalid is
an ``ERROR`` row and a non-zero exit; ``tfservo report`` exits 0; ``tfservo analyze --run`` exits 0 or 2 (its slow
a-priori analysis computed once and reused). For a longer local run: ``TFSERVO_FUZZ_FILES=5000
TFSERVO_FUZZ_FILE_RUNS=100``.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
from pathlib import Path

import pytest
import yaml
from conftest import SCENARIOS

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tfservo.apps import analyze, cli  # noqa: E402
from tfservo.apps.report import build_report, run_row  # noqa: E402
from tfservo.apps.suite import run_suite  # noqa: E402
from tfservo.runner import golden  # noqa: E402

EXAMPLES = int(os.environ.get("TFSERVO_FUZZ_FILES", "300"))
RUNS = int(os.environ.get("TFSERVO_FUZZ_FILE_RUNS", "8"))
NAME = "ideal_true_fixed_target"
SETTINGS = {
    "deadline": None,
    "database": None,
    "derandomize": True,
    "suppress_health_check": list(HealthCheck),
}

EXTREMES = [
    None,
    True,
    False,
    0,
    -1,
    2**63,
    -(2**63) - 1,
    2**200,
    1e308,
    -1e308,
    1e-308,
    math.nan,
    math.inf,
    -math.inf,
    "",
    "x" * 3000,
    "SECRET",
    "nan",
    [],
    [None],
    [math.nan] * 3,
    [[1, 2], [3]],
    {},
    {"t": "SECRET", "value": 1},
    {"SECRET": [1, 2]},
]
VALUES = st.one_of(
    st.sampled_from(EXTREMES), st.integers(), st.floats(), st.text(max_size=8), st.lists(st.floats(), max_size=8)
)


def _slots(data):
    out, stack = [], [data]
    while stack:
        c = stack.pop()
        items = c.items() if isinstance(c, dict) else enumerate(c) if isinstance(c, list) else ()
        for k, v in items:
            out.append((c, k))
            if isinstance(v, dict | list):
                stack.append(v)
    return out


@st.composite
def json_mutants(draw, valid: dict) -> bytes:
    """``valid`` (a JSON mapping) mutated, as the bytes of a file."""
    data = copy.deepcopy(valid)
    for _ in range(draw(st.integers(0, 3))):
        slots = _slots(data)
        if not slots:
            break
        c, k = draw(st.sampled_from(slots))
        op = draw(st.sampled_from(["replace", "replace", "delete", "unknown", "deep", "shape"]))
        if op == "replace":
            c[k] = copy.deepcopy(draw(VALUES))
        elif op == "delete":
            del c[k]
        elif op == "unknown" and isinstance(c, dict):
            c[draw(st.sampled_from(["SECRET", "zz", "_error", "segment[0,1].max_norm_g"]))] = copy.deepcopy(
                draw(VALUES)
            )
        elif op == "deep":
            v = c[k]
            for _ in range(draw(st.sampled_from([3, 7, 40, 200]))):
                v = [v]
            c[k] = v
        elif op == "shape" and isinstance(c[k], list):
            c[k] = c[k][: draw(st.integers(0, max(0, len(c[k]) - 1)))] if draw(st.booleans()) else c[k] * 2
    text = json.dumps(data, indent=1)  # NaN and Infinity as literals (not strict JSON)
    op = draw(st.sampled_from(["none", "none", "none", "truncate", "byte", "utf8", "bomb", "inf", "digits"]))
    if op == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif op == "bomb":
        text = "[" * 100_000 + "]" * 100_000
    elif op in ("inf", "digits"):
        i = text.find(": ", draw(st.integers(0, len(text))))
        lit = "1e999" if op == "inf" else "9" * 5000
        text = text if i < 0 else text[: i + 2] + lit + ", " + json.dumps("k" + str(i)) + ": " + text[i + 2 :]
    raw = text.encode()
    if op == "byte" and raw:
        i = draw(st.integers(0, len(raw) - 1))
        raw = raw[:i] + bytes([draw(st.integers(0, 255))]) + raw[i + 1 :]
    elif op == "utf8":
        i = draw(st.integers(0, len(raw)))
        raw = raw[:i] + b"\xff\xc3" + raw[i:]
    return raw


@st.composite
def csv_mutants(draw, valid: bytes) -> bytes:
    """A trajectory.csv mutated."""
    lines = valid.split(b"\r\n")
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["column", "cut", "grow", "value", "delete", "dup", "byte"]))
        cells = lines[i].split(b",")
        if op == "column":
            cells = lines[0].split(b",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(st.sampled_from([b"SECRET", b"t", b"g_x", b""]))
            lines[0] = b",".join(cells)
        elif op == "cut":
            lines[i] = b",".join(cells[: draw(st.integers(0, len(cells)))])
        elif op == "grow":
            lines[i] += b",1"
        elif op == "value":
            cells[draw(st.integers(0, len(cells) - 1))] = draw(
                st.sampled_from([b"SECRET", b"nan", b"1e999", b"-", b""])
            )
            lines[i] = b",".join(cells)
        elif op == "delete" and len(lines) > 1:
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "byte" and lines[i]:
            j = draw(st.integers(0, len(lines[i]) - 1))
            lines[i] = lines[i][:j] + bytes([draw(st.integers(0, 255))]) + lines[i][j + 1 :]
    return b"\r\n".join(lines)


def _replace(path: Path, kind: str) -> None:
    """The file at ``path`` made a directory, a FIFO, a symlink, or removed."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    if kind == "dir":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "link":
        path.symlink_to(path.parent)


def _reset(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def tiny(directory: Path) -> Path:
    data = yaml.safe_load((SCENARIOS / f"{NAME}.yaml").read_text())
    data |= {"duration": 0.5, "recording": {"figure": False}, "expect": {"final_norm_g": {"le": 100.0}}}
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{NAME}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A tiny scenario, its golden file, a run directory of it (from ``tfservo check --out``), the valid files."""
    root = tmp_path_factory.mktemp("fuzzfiles")
    path = tiny(root / "sc")
    assert run_suite([path], ci=True, out=root / "first", log=lambda s: None, update_golden=True) == 0
    rd = root / "first" / NAME
    gfile = golden.golden_path(path, NAME)
    valid = {
        "golden": json.loads(gfile.read_text()),
        "metrics.json": json.loads((rd / "metrics.json").read_text()),
        "run.json": json.loads((rd / "run.json").read_text()),
        "trajectory.csv": (rd / "trajectory.csv").read_bytes(),
    }
    import tfservo

    res = tfservo.build(tfservo.load_scenario(path, ci=True), log=lambda s: None).run()
    return {"root": root, "scenario": path, "golden": gfile, "run": rd, "valid": valid, "result": res}


def _plant_run(base, d: Path, which: str, raw: bytes | None, kind: str | None) -> None:
    """A copy of the run directory at ``d`` with ``which`` replaced by ``raw`` (or by a ``kind`` of file)."""
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(base["run"], d, ignore=shutil.ignore_patterns(".tfservo.lock"), symlinks=True)
    if kind is not None:
        _replace(d / which, kind)
    else:
        (d / which).write_bytes(raw or b"")


def _one_line_naming(msg: str, path: Path) -> None:
    assert "\n" not in msg and "Traceback" not in msg and "SECRET" not in msg, msg
    assert msg.startswith(str(path)), (msg, path)


FILE_KINDS = st.sampled_from([None] * 12 + ["dir", "fifo", "link", "missing"])


def test_fuzz_golden_files_in_process(base):
    """EXAMPLES mutated golden files through the suite's comparison (compare and update): an outcome, never an
    exception; an invalid file is one line naming it, never its content; a file is never rewritten over."""
    counts: dict[str, int] = {}
    gfile = base["golden"]

    @settings(max_examples=EXAMPLES, **SETTINGS)
    @given(json_mutants(base["valid"]["golden"]), FILE_KINDS, st.booleans())
    def check(raw: bytes, kind: str | None, update: bool) -> None:
        _reset(gfile)
        if kind is not None:
            _replace(gfile, kind)
        else:
            gfile.write_bytes(raw)
        out = golden.for_suite(base["scenario"], NAME, ci=True, overrides=(), result=base["result"], update=update)
        assert out.status in ("match", "moved", "invalid", "missing", "updated"), out
        if out.status == "invalid":
            _one_line_naming(out.error, gfile)
        counts[out.status] = counts.get(out.status, 0) + 1

    try:
        check()
    finally:
        _reset(gfile)
        gfile.write_text(json.dumps(base["valid"]["golden"]))
    assert counts.get("invalid", 0) > 0.3 * EXAMPLES and sum(counts.values()) >= min(EXAMPLES, 100), counts
    print(f"fuzz golden: {sum(counts.values())} files: {counts}")


RUN_FILES = st.sampled_from(["metrics.json", "metrics.json", "run.json", "trajectory.csv"])


@st.composite
def run_mutants(draw, valid: dict) -> tuple[str, bytes, str | None]:
    which = draw(RUN_FILES)
    kind = draw(FILE_KINDS)
    if which == "trajectory.csv":
        raw = draw(csv_mutants(valid[which]))
    else:
        raw = draw(json_mutants(valid[which]))
    return which, raw, kind


def test_fuzz_run_directories_in_process(base, tmp_path):
    """EXAMPLES mutated run directories: report rows and pages (Markdown, HTML) are always built, analyze --run's
    reader returns or refuses with one line naming the file."""
    d = tmp_path / "rd"
    counts = {"report_invalid": 0, "report_ok": 0, "analyze_refused": 0, "analyze_read": 0}

    @settings(max_examples=EXAMPLES, **SETTINGS)
    @given(run_mutants(base["valid"]))
    def check(m: tuple[str, bytes, str | None]) -> None:
        which, raw, kind = m
        _plant_run(base, d, which, raw, kind)
        row = run_row(d)
        bad = row.status == "invalid metrics" or row.info_error is not None
        counts["report_invalid" if bad else "report_ok"] += 1
        for msg in (row.metrics.get("_error"), row.info_error):
            if msg is not None:
                assert "\n" not in msg and "SECRET" not in msg, msg
        for page in ("r.md", "r.html"):
            build_report([d], tmp_path / page)
        try:
            analyze._read_run(d)
        except analyze.RunDirError as e:
            _one_line_naming(str(e), d)
            counts["analyze_refused"] += 1
        else:
            counts["analyze_read"] += 1

    check()
    assert counts["report_invalid"] > 0.1 * EXAMPLES and counts["analyze_refused"] > 0.3 * EXAMPLES, counts
    print(f"fuzz run directories: {counts}")


def _errors(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("tfservo: error")]


def test_fuzz_check_with_mutated_golden_files_end_to_end(base, tmp_path, capsys):
    """RUNS mutated golden files through ``tfservo check --ci --out``: exit 0, 1 or 2 with no traceback, check.json's
    exit_code the process's, an invalid golden file an ERROR row and a non-zero exit."""
    gfile, out = base["golden"], tmp_path / "out"
    codes: list[int] = []

    @settings(max_examples=RUNS, **SETTINGS)
    @given(json_mutants(base["valid"]["golden"]), FILE_KINDS)
    def check(raw: bytes, kind: str | None) -> None:
        _reset(gfile)
        if kind is not None:
            _replace(gfile, kind)
        else:
            gfile.write_bytes(raw)
        capsys.readouterr()
        rc = cli.main(["check", str(base["scenario"]), "--ci", "--out", str(out)])
        cap = capsys.readouterr()
        text = cap.out + cap.err
        assert rc in (0, 1, 2) and "Traceback" not in text and "SECRET" not in text, text
        doc = json.loads((out / "check.json").read_text())
        assert doc["exit_code"] == rc and doc["finished"] is True, doc
        (row,) = doc["rows"]
        if row["golden"] is not None and row["golden"]["status"] == "invalid":
            assert row["status"] == "error" and rc == 2 and row["error"].startswith(str(gfile)), row
        codes.append(rc)

    try:
        check()
    finally:
        _reset(gfile)
        gfile.write_text(json.dumps(base["valid"]["golden"]))
    assert len(codes) >= min(RUNS, 4)
    print(f"fuzz check: exit codes {sorted(codes)}")


def test_fuzz_report_and_analyze_end_to_end(base, tmp_path, capsys, monkeypatch):
    """RUNS mutated run directories through ``tfservo report`` (exit 0) and ``tfservo analyze --run`` (exit 0 or
    2, one error line naming the run directory's file), never a traceback. The a-priori analysis (seconds) does not
    depend on the run directory: it is computed once and reused."""
    real, cache = analyze.theory.prior_of, {}

    def cached(sim, sampling):
        if "a" not in cache:
            cache["a"] = real(sim, sampling)
        return copy.deepcopy(cache["a"])

    monkeypatch.setattr(analyze.theory, "prior_of", cached)
    d = tmp_path / "rd"
    codes: list[int] = []

    @settings(max_examples=RUNS, **SETTINGS)
    @given(run_mutants(base["valid"]))
    def check(m: tuple[str, bytes, str | None]) -> None:
        which, raw, kind = m
        _plant_run(base, d, which, raw, kind)
        capsys.readouterr()
        rc = cli.main(["report", str(d), "--out", str(tmp_path / "r.html")])
        cap = capsys.readouterr()
        assert rc == 0 and "Traceback" not in cap.out + cap.err, cap
        rc = cli.main(["analyze", str(base["scenario"]), "--ci", "--run", str(d), "--out", str(tmp_path / "an")])
        cap = capsys.readouterr()
        assert rc in (0, 2) and "Traceback" not in cap.out + cap.err and "SECRET" not in cap.err, cap
        if rc == 2:
            (line,) = _errors(cap.err)
            assert line.startswith(f"tfservo: error: {d}"), line
        codes.append(rc)

    check()
    assert len(codes) >= min(RUNS, 4)
    print(f"fuzz report + analyze: analyze exit codes {sorted(codes)}")
