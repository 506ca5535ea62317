"""tfservo: sensor-based control of a nonholonomic robot with transverse functions.

Implements Maya-Mendez, Morin, Samson, "Control of a nonholonomic mobile robot via sensor-based
target tracking and pose estimation" (IROS 2006). Equation numbers in comments are the paper's.

The Python API (the CLI is a client of it)::

    import tfservo
    scn = tfservo.load_scenario("scenarios/fig4_pan_fixed_target.yaml", overrides=["duration=20"])
    sim = tfservo.build(scn)                  # parts from the registry; replace any: build(scn, estimator=...)
    result = sim.run()                        # or sim.step() repeatedly
    result.metrics["max_norm_g_after"], result.trajectory.g, result.checks
    tfservo.save_result(result, "runs/fig4")  # the files `tfservo run` writes (tfservo.apps.rundir)
    tfservo.analyze(scn, run_dir="runs/fig4") # the theory known before the run, beside the run (tfservo.runner.theory)
"""

from __future__ import annotations

from .apps.analyze import analyze
from .apps.api import load_scenario, run_scenario
from .apps.observers import ProgressBar, RerunRecorder, TrajectoryWriter
from .apps.rundir import RunWriter, save_result
from .core.interfaces import Camera, Controller, Estimator, Motion, OracleEstimator, PanControl, World
from .core.types import CommandLimits, ControlOutput, Intrinsics, Measurement, Segment, Step
from .core.version import __version__ as __version__
from .laws.sensor import Geometry
from .laws.transverse import TransverseFunction
from .parts.calibration import Calibration, EstimationError, calibrate
from .parts.camera import ProjectionCamera, RenderedCamera
from .parts.control import PanTracker, Saturation, TFController
from .parts.estimators import ModelBasedEstimator, ModelFreeEstimator, TrueEstimator
from .parts.lanes import PartOutputError
from .parts.motion import STILL, FunctionMotion, SegmentsMotion, csv_motion, expression_motion
from .runner.build import BuildContext, BuildError, build
from .runner.observers import BaseObserver, MetricsObserver
from .runner.registry import REGISTRY, register
from .runner.scenario import Scenario, ScenarioError
from .runner.simulation import Observer, Result, RunFailed, Simulation
from .runner.trajectory import COLUMNS, Trajectory

__all__ = [
    "COLUMNS",
    "REGISTRY",
    "STILL",
    "BaseObserver",
    "BuildContext",
    "BuildError",
    "Calibration",
    "Camera",
    "CommandLimits",
    "ControlOutput",
    "Controller",
    "EstimationError",
    "Estimator",
    "FunctionMotion",
    "Geometry",
    "Intrinsics",
    "Measurement",
    "MetricsObserver",
    "ModelBasedEstimator",
    "ModelFreeEstimator",
    "Motion",
    "Observer",
    "OracleEstimator",
    "PanControl",
    "PanTracker",
    "PartOutputError",
    "ProgressBar",
    "ProjectionCamera",
    "RenderedCamera",
    "RerunRecorder",
    "Result",
    "RunFailed",
    "RunWriter",
    "Saturation",
    "Scenario",
    "ScenarioError",
    "Segment",
    "SegmentsMotion",
    "Simulation",
    "Step",
    "TFController",
    "Trajectory",
    "TrajectoryWriter",
    "TransverseFunction",
    "TrueEstimator",
    "World",
    "analyze",
    "build",
    "calibrate",
    "csv_motion",
    "expression_motion",
    "load_scenario",
    "register",
    "run_scenario",
    "save_result",
]
