"""The applications on top: the CLI, the Python API's run, analysis, reports, the suite, sweeps, the bench."""
