"""Fuzzing the input path (issue 10, item 3): the shipped scenario files mutated by the thousand.

Mutations: a value replaced by another type or an extreme (NaN, inf, 1e308, 2^200, true, text, lists, mappings), a
key deleted, duplicated in the text or added unknown, the text truncated, a byte changed, a line duplicated, YAML
anchors/aliases and alias bombs injected. Every mutant must either load as a Scenario (whose ``to_yaml`` loads back
to the same Scenario) or be refused with a one-line ScenarioError naming the file; never another exception, never
slow. A smaller number of mutants run end to end through ``tfservo run`` (in-process ``cli.main``, a short
duration): exit code 0-3, no traceback on stderr, bounded wall time.

CI runs ``TFSERVO_FUZZ_EXAMPLES`` (default 700) load examples and ``TFSERVO_FUZZ_RUNS`` (default 12) runs; set them
higher for a longer local run, e.g. ``TFSERVO_FUZZ_EXAMPLES=20000 TFSERVO_FUZZ_RUNS=200``.
"""

from __future__ import annotations

import copy
import math
import os
import resource
import time
from pathlib import Path

import pytest
import yaml
from conftest import SCENARIOS

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tfservo.apps import cli  # noqa: E402
from tfservo.runner import scenario, yamlio  # noqa: E402

EXAMPLES = int(os.environ.get("TFSERVO_FUZZ_EXAMPLES", "700"))
RUNS = int(os.environ.get("TFSERVO_FUZZ_RUNS", "12"))
TEXTS = {p.name: p.read_text() for p in sorted(SCENARIOS.glob("*.yaml"))}
KINEMATIC = sorted(n for n, t in TEXTS.items() if "backend: mujoco" not in t)

EXTREMES = [
    None,
    True,
    False,
    0,
    -1,
    1,
    2**63,
    2**200,
    0.0,
    -0.0,
    1e-308,
    1e308,
    -1e308,
    math.nan,
    math.inf,
    -math.inf,
    "",
    "auto",
    "x" * 5000,
    "1e9",
    "true",
    "yes",
    "nan",
    [],
    [1],
    [math.nan, 0.0, 0.0],
    [1e308, 1e308, 1e308],
    [[1, 2], [3]],
    [True, 0, 0],
    {},
    {"a": 1},
    {"until": 1e9, "c_r": [0, 0, 0]},
]
VALUES = st.one_of(
    st.sampled_from(EXTREMES),
    st.integers(),
    st.floats(),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=True), max_size=4),
)


def _slots(data):
    """(container, key) of every value in the mapping, at any depth."""
    out = []
    stack, seen = [data], {id(data)}
    while stack:
        c = stack.pop()
        items = c.items() if isinstance(c, dict) else enumerate(c) if isinstance(c, list) else ()
        for k, v in items:
            out.append((c, k))
            if isinstance(v, dict | list) and id(v) not in seen:  # a moved section may now contain itself
                seen.add(id(v))
                stack.append(v)
    return out


def _bomb(levels: int) -> str:
    lines = ["ci:", "  a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


@st.composite
def mutants(draw, names=tuple(TEXTS)) -> bytes:
    """A shipped scenario file, mutated (bytes: text mutations may leave it not UTF-8)."""
    name = draw(st.sampled_from(names))
    data = yaml.safe_load(TEXTS[name])
    for _ in range(draw(st.integers(0, 3))):
        slots = _slots(data)
        if not slots:
            break
        c, k = draw(st.sampled_from(slots))
        op = draw(st.sampled_from(["replace", "replace", "delete", "unknown", "move"]))
        if op == "replace":
            c[k] = copy.deepcopy(draw(VALUES))  # EXTREMES holds lists and mappings: never mutate them
        elif op == "delete":
            del c[k]
        elif op == "unknown" and isinstance(c, dict):
            c[draw(st.sampled_from(["fovx", "zz", "K2", "Until", "1"]))] = copy.deepcopy(draw(VALUES))
        elif op == "move" and isinstance(c, dict):  # a key into another section (a known name, a wrong place)
            other, _ = draw(st.sampled_from(slots))
            if isinstance(other, dict) and other is not c:
                other[k] = c[k]
    text = yaml.safe_dump(data, sort_keys=False) if isinstance(data, dict) else TEXTS[name]
    lines = text.splitlines(keepends=True)
    op = draw(st.sampled_from(["none", "none", "truncate", "dupline", "byte", "anchor", "bomb", "merge"]))
    if op == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif op == "dupline" and lines:  # a duplicated key (or a list item)
        i = draw(st.integers(0, len(lines) - 1))
        lines.insert(i, lines[i])
        text = "".join(lines)
    elif op == "anchor" and lines:  # a value anchored, and aliased under another key
        i = draw(st.integers(0, len(lines) - 1))
        head, sep, tail = lines[i].partition(": ")
        if sep and tail.strip():
            lines[i] = f"{head}: &v {tail}"
            j = draw(st.integers(0, len(lines)))
            lines.insert(j, f"{head}: *v\n")
        text = "".join(lines)
    elif op == "bomb":
        text = text.replace("\nci:", "\nci_old:") + _bomb(draw(st.integers(1, 9)))
    elif op == "merge":
        text += "base: &b {epsilon: 0.3}\ncontroller: {<<: *b, eta: 1.0}\n"
    raw = text.encode()
    if op == "byte" and raw:
        i = draw(st.integers(0, len(raw) - 1))
        raw = raw[:i] + bytes([draw(st.integers(0, 255))]) + raw[i + 1 :]
    return raw


def _load_clean(path: Path, ci: bool):
    """The scenario at ``path`` (its ``ci:`` form if ``ci``), or None when refused with a one-line ScenarioError
    naming the file."""
    t0 = time.perf_counter()
    try:
        scn = scenario.load(path, ci=ci)
    except scenario.ScenarioError as e:
        msg = str(e)
        assert "\n" not in msg and msg.startswith(str(path)), msg
        return None
    finally:
        assert time.perf_counter() - t0 < 2.0, "loading a mutant took over 2 s"
    text = scn.to_yaml()
    again = scenario.from_dict(yamlio.loads(text), source="resolved")  # the resolved file is a valid scenario
    assert again.to_yaml() == text  # (text: a NaN in an unvalidated ci: block is not == itself)
    return scn


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def test_fuzz_loading_refuses_cleanly(fuzz_dir):
    """EXAMPLES mutants through the loader, plain and in their ci: form: a Scenario or a one-line ScenarioError,
    each in < 2 s, memory bounded
    (max RSS grows < 300 MB over the whole test: an alias bomb expanded would take GBs)."""
    path = fuzz_dir / "mutant.yaml"
    counts = {"loaded": 0, "refused": 0}
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(mutants())
    def check(raw: bytes) -> None:
        path.write_bytes(raw)
        for ci in (False, True):
            counts["loaded" if _load_clean(path, ci) is not None else "refused"] += 1

    check()
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert grown_mb < 300, f"max RSS grew {grown_mb:.0f} MB"
    total = counts["loaded"] + counts["refused"]
    assert total >= 2 * min(EXAMPLES, 200)
    assert counts["loaded"] > 0.05 * total and counts["refused"] > 0.3 * total, counts  # both paths exercised
    print(f"fuzz: {total} inputs, {counts['loaded']} loaded, {counts['refused']} refused cleanly")


def test_fuzz_runs_end_to_end(fuzz_dir, capsys):
    """RUNS mutants of the kinematic scenarios through ``tfservo run`` (0.3 s simulated, with or without
    ``--check``): exit 0-3, no traceback on stderr, at most one error line and never an unexpected error, each
    within 30 s."""
    path = fuzz_dir / "run.yaml"
    codes: list[int] = []

    @settings(
        max_examples=RUNS, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck)
    )
    @given(mutants(KINEMATIC), st.booleans())
    def check(raw: bytes, check_bounds: bool) -> None:
        path.write_bytes(raw)
        t0 = time.perf_counter()
        capsys.readouterr()
        rc = cli.main(
            ["run", str(path), "--out", str(fuzz_dir / f"out{len(codes)}"), "--no-record", "--set", "duration=0.3"]
            + ["--set", "recording.figure=false"]
            + (["--check"] if check_bounds else [])
        )
        err = capsys.readouterr().err
        assert rc in (0, 1, 2, 3), rc
        assert "Traceback" not in err, err
        assert len([ln for ln in err.splitlines() if ln.startswith("tfservo: error")]) <= 1, err
        assert "error: unexpected " not in err, err  # every mutant is either run or refused by a check
        assert time.perf_counter() - t0 < 30
        codes.append(rc)

    check()
    assert len(codes) >= min(RUNS, 4)
    print(f"fuzz runs: exit codes {sorted(codes)}")
