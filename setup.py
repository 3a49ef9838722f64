"""Package discovery that pyproject.toml alone cannot express: the library
`gsmap` (all subpackages), the CLI from the top-level folder `cli/` installed as
`gsmap_cli`, and the JSON Schemas from `schemas/` installed as `gsmap_schemas`."""
from setuptools import find_packages, setup

setup(packages=find_packages(include=["gsmap", "gsmap.*"]) + ["gsmap_cli", "gsmap_schemas"])
