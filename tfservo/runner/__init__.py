"""Running a scenario: the schema, the registry and its adapters, the build, the loop, metrics and outputs."""
