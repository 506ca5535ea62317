"""The package's version, defined once: pyproject.toml reads it (``[tool.setuptools.dynamic]``), ``tfservo
--version`` prints it, and every output file records it."""

#: The release, PEP 440.
__version__ = "0.2.0"
