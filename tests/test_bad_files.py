"""Golden files, run directories and sweep directories as untrusted input (issue 17, causes 3, 9 and the parts/ part
of 7).

A contributed golden file, a tampered run directory or a bad part file of a sweep must never end the suite, crash
``tfservo report`` or ``tfservo analyze --run``, or make a sweep fail on every resume. Each hostile case is here:
a golden file is one ``ERROR`` row naming the file and the field (the rest of the suite still runs) and
``check.json`` carries the process's exit code; a report row says which file and field is wrong; ``analyze --run``
refuses with one line (exit 2); a bad part file is named, set aside, and only its runs run again. No message
echoes the file's content (each case plants ``SECRET`` where it can and checks that it is not shown).
"""

from __future__ import annotations

import html
import json
import os
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import ROOT, SCENARIOS

from tfservo.apps import cli, sweep
from tfservo.apps.report import run_row
from tfservo.apps.suite import run_suite
from tfservo.runner import golden

NAME = "ideal_true_fixed_target"


def tiny(directory: Path, name: str = NAME, expect: dict | None = None) -> Path:
    """A 0.5 s kinematic scenario (true pose) at ``directory/<name>.yaml`` whose bound always holds."""
    data = yaml.safe_load((SCENARIOS / f"{NAME}.yaml").read_text())
    data |= {"name": name, "duration": 0.5, "recording": {"figure": False}}
    data["expect"] = expect or {"final_norm_g": {"le": 100.0}}
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A tiny scenario and its golden file (stored by --update-golden), and the file's valid content."""
    d = tmp_path_factory.mktemp("golden")
    path = tiny(d)
    assert run_suite([path], ci=True, log=lambda s: None, update_golden=True) == 0
    gfile = golden.golden_path(path, NAME)
    return path, gfile, json.loads(gfile.read_text())


@pytest.fixture(scope="module")
def result(stored):
    """A run of the tiny scenario (what the golden file is compared with)."""
    import tfservo

    return tfservo.build(tfservo.load_scenario(stored[0], ci=True), log=lambda s: None).run()


def _entry(d: dict) -> dict:
    return d["forms"]["ci"]


def _set(*keys, value):
    def f(d):
        c = d
        for k in keys[:-1]:
            c = c[k]
        c[keys[-1]] = value
        return d

    return f


def _del(*keys):
    def f(d):
        c = d
        for k in keys[:-1]:
            c = c[k]
        del c[keys[-1]]
        return d

    return f


def _text(d: dict) -> str:
    return json.dumps(d)


E = ("forms", "ci")
#: id -> (a mutation of the valid golden mapping, or bytes, or a callable giving bytes from the valid text; needle)
GOLDEN_CASES = {
    "top_level_list": (b'["SECRET"]', "a JSON object expected"),
    "empty": (b"", "empty"),
    "blank": (b"  \n\t", "empty"),
    "invalid_json": (b'{"forms": {"ci": SECRET', "not JSON (line 1"),
    "truncated": (lambda t: t[: len(t) // 2].encode(), "not JSON"),
    "trailing_garbage": (lambda t: (t + " SECRET").encode(), "not JSON"),
    "nan_literal": (lambda t: t.replace('"final_norm_g": ', '"final_norm_g": NaN, "x": ', 1).encode(), "NaN literal"),
    "infinity_literal": (lambda t: t.replace('"steps": ', '"steps": -Infinity, "y": ', 1).encode(), "Infinity"),
    "huge_float_is_inf": (lambda t: t.replace('"g_x": [', '"g_x": [1e999, ', 1).encode(), "trajectory.g_x: not a"),
    "5000_digit_int": (lambda t: t.replace('"steps": ', '"steps": 1' + "0" * 5000 + ', "z": ', 1).encode(), "strict"),
    "int_past_2_63": (_set(*E, "metrics", "final_norm_g", value=2**70), "metrics.final_norm_g: not a finite"),
    "deep_nesting": (b"[" * 100_000 + b"]" * 100_000, "nested deeper than 6 levels"),
    "nested_7_levels": (_set(*E, "metrics", "final_norm_g", value=[[["SECRET"]]]), "nested deeper than 6"),
    "not_utf8": (lambda t: t.replace('"ci"', '"c\udcff"', 1).encode("utf-8", "surrogateescape"), "not UTF-8"),
    "larger_than_1_MiB": (lambda t: (t + " " * (1 << 20)).encode(), "larger than 1048576 bytes"),
    "scenario_missing": (_del("scenario"), "scenario: missing"),
    "scenario_of_another": (_set("scenario", value="SECRET"), "scenario: not"),
    "scenario_not_text": (_set("scenario", value=["SECRET"]), "scenario: not"),
    "unknown_top_key": (_set("SECRET", value=1), "key 3: not one of scenario, forms"),
    "forms_list": (_set("forms", value=["SECRET"]), "forms: not an object"),
    "unknown_form": (_set("forms", "SECRET", value={}), "forms, key 2: not one of ci, full"),
    "entry_not_object": (_set(*E, value="SECRET"), "forms.ci: not an object"),
    "entry_unknown_key": (_set(*E, "SECRET", value=1), "forms.ci, key 5: not one of"),
    "steps_missing": (_del(*E, "steps"), "forms.ci.steps: missing"),
    "steps_text": (_set(*E, "steps", value="SECRET"), "forms.ci.steps: not an integer"),
    "steps_bool": (_set(*E, "steps", value=True), "forms.ci.steps: not an integer"),
    "steps_negative": (_set(*E, "steps", value=-1), "forms.ci.steps: not an integer >= 0"),
    "steps_float": (_set(*E, "steps", value=16.5), "forms.ci.steps: not an integer"),
    "backend_object": (_set(*E, "backend", value={"SECRET": 1}), "forms.ci.backend: not a short string"),
    "trajectory_list": (_set(*E, "trajectory", value=["SECRET"]), "forms.ci.trajectory: not an object"),
    "times_text": (_set(*E, "trajectory", "t", value="SECRET"), "trajectory.t: not a list of at most 6"),
    "times_too_many": (_set(*E, "trajectory", "t", value=[0.0] * 7), "trajectory.t: not a list of at most 6"),
    "time_null": (_set(*E, "trajectory", "t", value=[None] * 6), "trajectory.t: not a list"),
    "short_column": (lambda d: _set(*E, "trajectory", "g_x", value=_entry(d)["trajectory"]["g_x"][:3])(d), "g_x"),
    "column_missing": (_del(*E, "trajectory", "xi"), "forms.ci.trajectory.xi: missing"),
    "column_text": (_set(*E, "trajectory", "alpha", value=["SECRET"] * 6), "trajectory.alpha: not a list of 6"),
    "column_bools": (_set(*E, "trajectory", "v1", value=[True] * 6), "trajectory.v1: not a list of 6"),
    "column_object": (_set(*E, "trajectory", "v2", value={"SECRET": 1}), "trajectory.v2: not a list"),
    "unknown_column": (_set(*E, "trajectory", "SECRET", value=[0.0] * 6), "forms.ci.trajectory, key 13: not one"),
    "metrics_list": (_set(*E, "metrics", value=["SECRET"]), "forms.ci.metrics: not an object"),
    "metric_text": (_set(*E, "metrics", "final_norm_g", value="SECRET"), "metrics.final_norm_g: not a finite"),
    "metric_bool": (_set(*E, "metrics", "saturated_steps", value=False), "metrics.saturated_steps: not a finite"),
    "metric_object": (_set(*E, "metrics", "est_error_max", value={"SECRET": 1}), "metrics.est_error_max: not"),
    "metric_unknown": (_set(*E, "metrics", "SECRET", value=1.0), "forms.ci.metrics, key 13: not a stored metric"),
    "metric_bad_segment": (_set(*E, "metrics", "segment[SECRET].max_norm_g", value=1.0), "not a stored metric"),
}


def _plant(gfile: Path, valid: dict, case) -> None:
    mutation = case
    if isinstance(mutation, bytes):
        raw = mutation
    else:
        try:
            raw = mutation(json.dumps(valid, indent=1))  # a text mutation
        except (AttributeError, TypeError):
            raw = _text(mutation(json.loads(json.dumps(valid)))).encode()
    gfile.write_bytes(raw)


@pytest.mark.parametrize("case", GOLDEN_CASES, ids=list(GOLDEN_CASES))
def test_a_bad_golden_file_is_invalid_naming_the_file_and_field(stored, result, case):
    path, gfile, valid = stored
    mutation, needle = GOLDEN_CASES[case]
    _plant(gfile, valid, mutation)
    try:
        for update in (False, True):  # never compared, never overwritten
            before = gfile.read_bytes()
            out = golden.for_suite(path, NAME, ci=True, overrides=(), result=result, update=update)
            assert out.status == "invalid" and not out.failed, (case, out)
            msg = out.error or ""
            assert msg.startswith(f"{gfile}: ") and needle in msg, msg
            assert "SECRET" not in msg and "\n" not in msg and len(msg) < 300, msg
            assert gfile.read_bytes() == before
    finally:
        gfile.write_text(json.dumps(valid))
    assert golden.for_suite(path, NAME, ci=True, overrides=(), result=result).status == "match"


@pytest.mark.parametrize("kind", ["symlink", "directory", "fifo"])
def test_a_golden_path_that_is_not_a_regular_file(stored, result, tmp_path, kind):
    path = tiny(tmp_path / kind)
    gfile = golden.golden_path(path, NAME)
    gfile.parent.mkdir()
    if kind == "symlink":
        gfile.symlink_to(stored[1])
    elif kind == "directory":
        gfile.mkdir()
    else:
        os.mkfifo(gfile)  # opened non-blocking: no hang
    out = golden.for_suite(path, NAME, ci=True, overrides=(), result=result)
    assert out.status == "invalid" and out.error.startswith(f"{gfile}: not a golden file: cannot be read"), out


def test_a_missing_golden_file_is_missing_whatever_error_class_the_reader_raises(stored, result, tmp_path, monkeypatch):
    """No golden file is ``missing`` (a new scenario), not ``invalid``, also when the reader reports the absent file
    as its own OSError subclass (errno ENOENT), as a hardened reader may."""
    from tfservo.runner import runfiles

    class ReaderError(OSError):
        pass

    def reader(path, *, max_bytes):
        raise ReaderError(2, "cannot read (No such file or directory)", str(path))

    path = tiny(tmp_path)
    monkeypatch.setattr(runfiles, "read_regular", reader)
    assert golden.for_suite(path, NAME, ci=True, overrides=(), result=result).status == "missing"


def _two_scenarios(root: Path) -> tuple[Path, Path]:
    """``root/sc`` with two tiny scenarios and their golden files; the second's golden file is then corrupted."""
    sc = root / "sc"
    tiny(sc, "good")
    bad = tiny(sc, "bad")
    assert run_suite([sc], ci=True, log=lambda s: None, update_golden=True) == 0
    gbad = golden.golden_path(bad, "bad")
    gbad.write_text('{"scenario": "bad", "forms": {"ci": {"trajectory": {"t": "SECRET"}}}}')
    return sc, gbad


def test_the_suite_goes_on_past_a_bad_golden_file_and_check_json_tells_the_truth(tmp_path, capsys):
    """The issue's case: a golden file of the wrong types aborted the suite (exit 3, a traceback) and left
    check.json as {"exit_code": 0, "rows": []}."""
    sc, gbad = _two_scenarios(tmp_path)
    out = tmp_path / "out"
    capsys.readouterr()
    rc = cli.main(["check", str(sc), "--ci", "--out", str(out)])
    cap = capsys.readouterr()
    text = cap.out + cap.err
    assert rc == 2, text
    assert "Traceback" not in text and "SECRET" not in text, text
    doc = json.loads((out / "check.json").read_text())
    assert doc["exit_code"] == rc and doc["finished"] is True
    rows = {r["scenario"]: r for r in doc["rows"]}
    assert rows["good"]["status"] == "pass" and rows["good"]["golden"]["status"] == "match"
    assert rows["bad"]["status"] == "error" and rows["bad"]["golden"]["status"] == "invalid"
    assert rows["bad"]["error"].startswith(f"{gbad}: forms.ci.backend: missing"), rows["bad"]["error"]
    (line,) = [ln for ln in cap.out.splitlines() if ln.startswith("bad ")]
    assert "ERROR" in line and str(gbad) in line and "golden file invalid" in line


def test_check_json_never_claims_success_before_the_suite_is_done(tmp_path):
    """Written while the suite runs, check.json says exit_code 3 (finished: false): a suite killed mid-way (or
    ended by an unexpected error) leaves a file a CI job reads as a failure, not the early {"exit_code": 0}."""
    sc = tmp_path / "sc"
    tiny(sc, "a")
    tiny(sc, "b")
    out = tmp_path / "out"
    seen: list[tuple[int, bool, int]] = []

    def log(line: str) -> None:
        if (out / "check.json").exists() and line.split(" ")[0] in ("a", "b"):
            doc = json.loads((out / "check.json").read_text())
            seen.append((doc["exit_code"], doc["finished"], len(doc["rows"])))

    rc = run_suite([sc], ci=True, out=out, log=log, update_golden=True)
    assert rc == 0 and seen == [(3, False, 0), (3, False, 1)], seen
    doc = json.loads((out / "check.json").read_text())
    assert (doc["exit_code"], doc["finished"], len(doc["rows"])) == (0, True, 2)


def test_a_bad_golden_file_named_by_a_bound_is_a_row_not_a_crash(tmp_path, capsys):
    """A bound naming golden_<metric> reads the golden file while the scenario loads: a deep or wrong file there
    is the file's ERROR row (RecursionError crashed the suite)."""
    sc = tmp_path / "sc"
    ref = tiny(sc, "ref", expect={"final_norm_g": {"le": "golden_final_norm_g + 100"}})
    other = tiny(sc, "other")
    gref = golden.golden_path(ref, "ref")
    gref.parent.mkdir()
    for raw in (b"[" * 100_000 + b"]" * 100_000, b'{"scenario": "ref", "forms": {"ci": {"metrics": "SECRET"}}}'):
        gref.write_bytes(raw)
        lines: list[str] = []
        rc = run_suite([sc], ci=True, out=tmp_path / "out", log=lines.append, update_golden=True)
        doc = json.loads((tmp_path / "out" / "check.json").read_text())
        status = {r["scenario"]: r["status"] for r in doc["rows"]}
        assert rc == 2 == doc["exit_code"] and status == {"ref.yaml": "error", "other": "pass"}, lines
        err = next(r["error"] for r in doc["rows"] if r["scenario"] == "ref.yaml")
        assert err.startswith(f"{ref}: {gref}: ") and "SECRET" not in err, err
    assert golden.golden_path(other, "other").exists()


# --------------------------------------------------------------------------------------------- run directories
METRICS = {
    "scenario": "fig5_pan_moving_target",
    "backend": "kinematic",
    "max_norm_g_after": {"t": 20.0, "value": 0.41},
    "final_norm_zhat": 0.01,
    "at_rest": True,
    "sim_s": 90.0,
    "wall_s": 1.5,
    "checks": [{"name": "final_norm_zhat", "value": 0.01, "bound": 0.02, "status": "pass", "passed": True}],
}
INFO = {"scenario": "fig5_pan_moving_target", "overrides": ["duration=9"], "backend": "kinematic", "duration_s": 90.0}
INFO |= {"tfservo_version": "9.9.9", "started_at": "2026-01-02T03:04:05Z", "ci": False, "seed": 3}
DEEP = b"[" * 100_000 + b"]" * 100_000

#: metrics.json cases: id -> (the file's bytes, the field the row names)
METRICS_CASES = {
    "checks_number": ({"checks": 5}, "checks: not a list"),
    "check_not_object": ({"checks": ["SECRET"]}, "checks[0]: not an object"),
    "check_value_text": ({"checks": [{"name": "a", "value": "SECRET"}]}, "checks[0].value: not a finite number"),
    "check_bound_object": ({"checks": [{"bound": {"SECRET": 1}}]}, "checks[0].bound: not"),
    "check_status_unknown": ({"checks": [{"status": "SECRET"}]}, "checks[0].status: not pass, fail"),
    "check_name_object": ({"checks": [{"name": {"SECRET": 1}}]}, "checks[0].name: not a string"),
    "check_passed_text": ({"checks": [{"passed": "SECRET"}]}, "checks[0].passed: not true, false"),
    "max_norm_g_after_text": ({"max_norm_g_after": "SECRET"}, "max_norm_g_after: not a finite number"),
    "max_norm_g_after_bad_t": ({"max_norm_g_after": {"t": "SECRET", "value": 1}}, "max_norm_g_after: not"),
    "sim_s_text": ({"sim_s": "SECRET"}, "sim_s: not a finite number"),
    "sim_s_inf": (b'{"sim_s": 1e999}', "sim_s: not a finite number"),
    "wall_s_list": ({"wall_s": ["SECRET"]}, "wall_s: not a finite number"),
    "at_rest_text": ({"at_rest": "SECRET"}, "at_rest: not true, false"),
    "interrupted_number": ({"interrupted": 5}, "interrupted: not true, false"),
    "stopped_in_object": ({"interrupted": True, "stopped_in": {"SECRET": 1}}, "stopped_in: not a string"),
    "error_list": ({"error": ["SECRET"]}, "error: not a string"),
    "scenario_object": ({"scenario": {"SECRET": 1}}, "scenario: not a string"),
    "scenario_huge": ({"scenario": "SECRET" * 1000}, "scenario: not a string of at most 256"),
    "reserved_key": ({"_error": {"SECRET": 1}}, "a key starting with '_'"),
    "top_level_list": (b'["SECRET"]', "not a JSON object"),
    "deep": (DEEP, "nested deeper than 32 levels"),
    "nan_literal": (b'{"sim_s": NaN, "x": "SECRET"}', "NaN literal"),
    "not_json": (b'{"SECRET": ', "not JSON"),
    "not_utf8": (b'{"scenario": "\xff SECRET"}', "not UTF-8"),
    "empty": (b"", "empty"),
    "huge": (b" " * (17 << 20), "larger than"),
}
#: run.json cases
INFO_CASES = {
    "overrides_number": ({"overrides": 5}, "overrides: not a list of strings"),
    "overrides_objects": ({"overrides": [{"SECRET": 1}]}, "overrides: not a list of strings"),
    "duration_text": ({"duration_s": "SECRET"}, "duration_s: not a finite number"),
    "started_at_object": ({"started_at": {"SECRET": 1}}, "started_at: not a string"),
    "version_list": ({"tfservo_version": ["SECRET"]}, "tfservo_version: not a string"),
    "ci_text": ({"ci": "SECRET"}, "ci: not true, false"),
    "seed_float": ({"seed": 1.5}, "seed: not an integer"),
    "scenario_list": ({"scenario": ["SECRET"]}, "scenario: not a string"),
    "deep": (DEEP, "nested deeper than 32 levels"),
    "top_level_list": (b"[1]", "not a JSON object"),
    "not_utf8": (b'{"scenario": "\xfe"}', "not UTF-8"),
}


def _run_dir(root: Path, metrics: dict | bytes = METRICS, info: dict | bytes = INFO) -> Path:
    d = root / "run"
    d.mkdir(parents=True)
    for name, content, base in (("metrics.json", metrics, METRICS), ("run.json", info, INFO)):
        raw = content if isinstance(content, bytes) else json.dumps(base | content).encode()
        (d / name).write_bytes(raw)
    return d


@pytest.mark.parametrize("case", METRICS_CASES, ids=list(METRICS_CASES))
def test_report_row_of_a_tampered_metrics_json(tmp_path, capsys, case):
    content, needle = METRICS_CASES[case]
    d = _run_dir(tmp_path, metrics=content)
    row = run_row(d)
    assert row.status == "invalid metrics", row
    msg = row.metrics["_error"]
    assert msg.startswith("metrics.json: ") and needle in msg and "SECRET" not in msg, msg
    for page in ("report.md", "report.html"):
        capsys.readouterr()
        rc = cli.main(["report", str(d), "--out", str(tmp_path / page)])
        err = capsys.readouterr().err
        assert rc == 0 and "Traceback" not in err and not err, err
        text = html.unescape((tmp_path / page).read_text()).replace("\\", "")  # HTML or Markdown escapes
        assert "invalid metrics" in text and needle.split(":")[0] in text and "SECRET" not in text


@pytest.mark.parametrize("case", INFO_CASES, ids=list(INFO_CASES))
def test_report_row_of_a_tampered_run_json(tmp_path, capsys, case):
    content, needle = INFO_CASES[case]
    d = _run_dir(tmp_path, info=content)
    row = run_row(d)
    assert row.status == "pass" and row.info is None, row  # metrics.json is fine: the run's status stands
    assert row.info_error.startswith("run.json: ") and needle in row.info_error, row.info_error
    assert "SECRET" not in row.info_error
    for page in ("report.md", "report.html"):
        capsys.readouterr()
        rc = cli.main(["report", str(d), "--out", str(tmp_path / page)])
        err = capsys.readouterr().err
        assert rc == 0 and not err, err
        text = (tmp_path / page).read_text()
        assert "run.json: " in text and "SECRET" not in text


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """A run directory written by ``tfservo run`` of the tiny scenario (0.5 s)."""
    root = tmp_path_factory.mktemp("run")
    path = tiny(root / "sc")
    assert cli.main(["run", str(path), "--out", str(root / "rd"), "--no-record"]) == 0
    return path, root / "rd"


def _csv_edit(fn):
    def f(d: Path) -> None:
        p = d / "trajectory.csv"
        p.write_bytes(fn(p.read_bytes()))

    return f


def _line(i: int, fn):
    def edit(raw: bytes) -> bytes:
        lines = raw.split(b"\r\n")
        lines[i] = fn(lines[i])
        return b"\r\n".join(lines)

    return _csv_edit(edit)


def _metrics_file(content: bytes):
    def f(d: Path) -> None:
        (d / "metrics.json").write_bytes(content)

    return f


def _replace_with(kind: str, name: str):
    def f(d: Path) -> None:
        p = d / name
        p.unlink()
        if kind == "dir":
            p.mkdir()
        elif kind == "fifo":
            os.mkfifo(p)
        else:
            p.symlink_to(d / "scenario.resolved.yaml")

    return f


#: analyze --run cases: id -> (the tampering, what the one line says)
ANALYZE_CASES = {
    "unknown_column": (_line(0, lambda h: h.replace(b"g_x", b"SECRET")), "trajectory.csv: line 1, column 2: not a"),
    "column_twice": (_line(0, lambda h: h.replace(b"g_y", b"g_x")), "line 1, column 3: a column named twice"),
    "no_t_column": (_line(0, lambda h: h.replace(b"t,", b"xi,", 1)), "line 1, column 14: a column named twice"),
    "header_only_t_missing": (_csv_edit(lambda r: b"g_x,g_y\r\n1,2\r\n"), "line 1: no t column"),
    "short_row": (_line(2, lambda r: r.rsplit(b",", 1)[0]), "trajectory.csv: line 3: 27 values, the header has 28"),
    "long_row": (_line(3, lambda r: r + b",1"), "trajectory.csv: line 4: 29 values"),
    "text_value": (_line(4, lambda r: b"SECRET" + r[1:]), "trajectory.csv: line 5, column 1: not a number"),
    "not_utf8": (_csv_edit(lambda r: r + b"\xff\xfe"), "trajectory.csv: not UTF-8 text"),
    "empty": (_csv_edit(lambda r: b""), "trajectory.csv: line 1: no t column"),
    "header_alone": (_csv_edit(lambda r: r.split(b"\r\n")[0] + b"\r\n"), "trajectory.csv: fewer than 2 rows"),
    "csv_directory": (_replace_with("dir", "trajectory.csv"), "trajectory.csv: cannot be read"),
    "csv_fifo": (_replace_with("fifo", "trajectory.csv"), "trajectory.csv: cannot be read"),
    "csv_symlink": (_replace_with("link", "trajectory.csv"), "trajectory.csv: cannot be read"),
    "metrics_checks_number": (_metrics_file(b'{"checks": 5}'), "metrics.json: checks: not a list"),
    "metrics_check_text": (_metrics_file(b'{"checks": ["SECRET"]}'), "metrics.json: checks[0]: not an object"),
    "metrics_scenario_object": (_metrics_file(b'{"scenario": {"SECRET": 1}}'), "metrics.json: scenario: not"),
    "metrics_deep": (_metrics_file(DEEP), "metrics.json: nested deeper than 32 levels"),
    "metrics_nan": (_metrics_file(b'{"sim_s": NaN}'), "metrics.json: not strict JSON (a NaN literal)"),
    "metrics_list": (_metrics_file(b"[]"), "metrics.json: not a JSON object"),
    "metrics_not_json": (_metrics_file(b"SECRET"), "metrics.json: not JSON"),
    "metrics_directory": (_replace_with("dir", "metrics.json"), "metrics.json: cannot be read"),
}


@pytest.mark.parametrize("case", ANALYZE_CASES, ids=list(ANALYZE_CASES))
def test_analyze_run_refuses_a_tampered_run_directory_in_one_line(real_run, tmp_path, capsys, case):
    scn, rd = real_run
    d = tmp_path / "rd"
    shutil.copytree(rd, d, ignore=shutil.ignore_patterns(".tfservo.lock"))
    tamper, needle = ANALYZE_CASES[case]
    tamper(d)
    capsys.readouterr()
    rc = cli.main(["analyze", str(scn), "--ci", "--run", str(d), "--out", str(tmp_path / "an")])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err and "SECRET" not in err, err
    assert lines[0].startswith(f"tfservo: error: {d}/") and needle in lines[0], lines[0]


# ------------------------------------------------------------------------------------------------ sweep parts
def _small_sweep() -> sweep.Sweep:
    """2 x 2 kinematic runs of 1 s, one run a task (4 part files)."""
    data = {
        "name": "parts",
        "scenario": str(SCENARIOS / f"{NAME}.yaml"),
        "set": {"duration": 1, "recording.figure": False},
        "axes": [
            {"key": "controller.eta", "values": [0.8, 1.0]},
            {"key": "robot.initial_error", "values": [[-1.0, 0.6, 0.3], [-0.8, 0.4, 0.2]]},
        ],
        "metrics": ["final_norm_g"],
        "execution": {"batch_size": 1, "chunk_size": 1},
    }
    return sweep.sweep_from_dict(data, base_dir=ROOT)


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "full"
    res = sweep.run_sweep(_small_sweep(), out, workers=1, plots=False, log=lambda s: None)
    assert res.complete and res.ran == 4 and len(list((out / "parts").glob("*.parquet"))) == 4
    return out, res


def _part_rows(p: Path) -> list[dict]:
    return pq.read_table(p).to_pylist()


def _write_rows(p: Path, rows: list[dict], schema=None) -> None:
    p.unlink()
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), p)


def _drop_column(p: Path) -> None:
    _write_rows(p, [{k: v for k, v in r.items() if k != "metrics_json"} for r in _part_rows(p)])


def _row_change(**change):
    def f(p: Path) -> None:
        rows = _part_rows(p)
        rows[0] |= change
        _write_rows(p, rows, pq.read_table(p).schema)  # the columns a sweep writes

    return f


def _raw(content: bytes):
    def f(p: Path) -> None:
        p.write_bytes(content)

    return f


#: a part file made bad: id -> (the change, what the warning says)
PART_CASES = {
    "metrics_json_column_missing": (_drop_column, "not the columns and types of a part file"),
    "metrics_json_deep": (_row_change(metrics_json="[" * 100_000 + "]" * 100_000), "row 1: metrics_json: nested"),
    "metrics_json_not_json": (_row_change(metrics_json="SECRET"), "row 1: metrics_json: not JSON"),
    "metrics_json_a_list": (_row_change(metrics_json="[1]"), "row 1: metrics_json: not a JSON object"),
    "metrics_checks_number": (_row_change(metrics_json='{"checks": 5}'), "metrics_json: checks: not a list"),
    "run_id_null": (_row_change(run_id=None), "row 1: run_id: not a run id"),
    "wall_s_null": (_row_change(wall_s=None), "row 1: a null where a value is required"),
    "not_parquet": (_raw(b"SECRET, not a parquet file"), "not a parquet file"),
    "empty": (_raw(b""), "not a parquet file"),
}


@pytest.mark.parametrize("case", PART_CASES, ids=list(PART_CASES))
def test_a_bad_part_file_is_named_set_aside_and_only_its_runs_rerun(finished_sweep, tmp_path, case):
    """The issue's case: one bad parts/ file made every resume rerun everything and then fail with
    KeyError: 'metrics_json', naming no file."""
    full, res = finished_sweep
    out = tmp_path / "out"
    shutil.copytree(full, out, ignore=shutil.ignore_patterns(".tfservo.lock"))
    victim = sorted((out / "parts").glob("*.parquet"))[1]
    change, needle = PART_CASES[case]
    change(victim)
    lines: list[str] = []
    again = sweep.run_sweep(_small_sweep(), out, workers=1, plots=False, log=lines.append)
    warn = [ln for ln in lines if ln.startswith("warning:")]
    assert len(warn) == 1 and f"parts/{victim.name}" in warn[0] and needle in warn[0], lines
    assert "SECRET" not in warn[0] and f"set aside as {victim.name}.bad" in warn[0]
    assert again.ran == 1 and again.skipped == 3 and again.complete, (again.ran, again.skipped)
    assert (out / "parts" / f"{victim.name}.bad").exists() and victim.exists()  # the rerun wrote it again
    drop = ["wall_s"]
    assert again.table.drop_columns(drop).to_pylist() == res.table.drop_columns(drop).to_pylist()
    lines.clear()
    third = sweep.run_sweep(_small_sweep(), out, workers=1, plots=False, log=lines.append)
    assert third.ran == 0 and not [ln for ln in lines if ln.startswith("warning:")], lines


def test_a_planted_part_link_or_directory_is_set_aside(finished_sweep, tmp_path):
    full, _ = finished_sweep
    out = tmp_path / "out"
    shutil.copytree(full, out, ignore=shutil.ignore_patterns(".tfservo.lock"))
    parts = sorted((out / "parts").glob("*.parquet"))
    secret = tmp_path / "secret.parquet"
    shutil.copy(parts[0], secret)
    parts[0].unlink()
    parts[0].symlink_to(secret)  # a link to a valid part: never followed
    parts[1].unlink()
    parts[1].mkdir()
    lines: list[str] = []
    again = sweep.run_sweep(_small_sweep(), out, workers=1, plots=False, log=lines.append)
    assert again.ran == 2 and again.complete, lines
    warn = " ".join(ln for ln in lines if ln.startswith("warning:"))
    assert f"parts/{parts[0].name}: not a part file (cannot be read" in warn and f"parts/{parts[1].name}" in warn
    assert (out / "parts" / f"{parts[0].name}.bad").is_symlink() and secret.exists()
