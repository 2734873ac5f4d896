"""Where built artefacts live (see docs/CONVENTIONS.md)."""
from __future__ import annotations

import os
from pathlib import Path


def build_root() -> Path:
    """``$ARMCOSIM_BUILD`` or ``build`` (relative to the current directory)."""
    return Path(os.environ.get("ARMCOSIM_BUILD", "build"))


def fmu_dir() -> Path:
    return build_root() / "fmus"


def params_dir() -> Path:
    return build_root() / "params"
