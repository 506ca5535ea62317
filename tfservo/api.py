"""The few calls a notebook or the CLI makes: load, build, run a scenario with the standard outputs."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from . import runinfo
from .build import build
from .camera import RenderedCamera
from .interfaces import Observer
from .observers import ProgressBar, RerunRecorder, TrajectoryWriter
from .scenario import Scenario, load
from .simulation import Result, write_text_atomic


def load_scenario(path: Path | str, overrides: Iterable[str] = (), *, ci: bool = False) -> Scenario:
    """A scenario from a YAML file; ``overrides`` are ``"section.key=value"`` strings (as ``--set``), ``ci``
    applies the file's ``ci:`` block. Raises :class:`tfservo.ScenarioError` (one line naming the field)."""
    return load(Path(path), overrides=list(overrides), ci=ci)


def run_scenario(
    scenario: Scenario,
    out_dir: Path | str | None = None,
    *,
    record: bool = True,
    spawn: bool = False,
    connect: str | None = None,
    progress: bool = True,
    observers: Iterable[Observer] = (),
    log: Callable[[str], None] = print,
) -> Result:
    """Build and run ``scenario`` as ``tfservo run`` does, writing its files to ``out_dir`` (if given).

    Outputs: ``scenario.resolved.yaml`` and ``run.json`` (first), ``trajectory.csv`` (streamed), ``recording.rrd``
    (when ``record`` and the scenario's ``recording.enabled``; ``spawn``/``connect`` stream to a viewer),
    ``figure.png``, ``metrics.json``. A run that fails or is interrupted still writes them. Build errors raise
    :class:`tfservo.BuildError` before the loop starts. When nothing records the run and no ``observers`` are
    given, a rendered camera reads back only the pixels its detector needs (``RenderedCamera.keep_images``).
    """
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "scenario.resolved.yaml", scenario.to_yaml())
        runinfo.write(out, scenario)  # run.json: overrides, version, start time (tfservo.runinfo)
    sim = build(scenario, log=log)
    obs: list[Observer] = [ProgressBar()] if progress else []
    if out is not None:
        obs.append(TrajectoryWriter(out / "trajectory.csv"))
    want_file = record and scenario.recording.enabled and out is not None
    if want_file or spawn or connect:
        obs.append(
            RerunRecorder(
                out / "recording.rrd" if want_file and out is not None else None, spawn=spawn, connect=connect
            )
        )
    extra = list(observers)
    obs.extend(extra)
    if not (want_file or spawn or connect or extra) and isinstance(sim.camera, RenderedCamera):
        sim.camera.keep_images = False  # nothing looks at the images: read back only what detection needs
    result = sim.run(observers=obs)
    if out is not None:
        result.save(out, trajectory=False)
    return result
