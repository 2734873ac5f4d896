"""Where built artefacts live: the build root of :mod:`cosim.locations` (the one rule, in the README)."""
from __future__ import annotations

from pathlib import Path

from cosim.locations import build_root, results_dir  # noqa: F401  (re-exported)


def fmu_dir() -> Path:
    """``<build root>/fmus``: the FMUs the shipped scenarios run."""
    return build_root() / "fmus"


def params_dir() -> Path:
    """``<build root>/params``: the fitted parameter sets the shipped scenarios bind."""
    return build_root() / "params"
