"""Make what a scenario needs when it is missing: FMUs and fitted parameter sets.

cosim/ calls :func:`ensure` through the ``armcosim.artifacts`` entry point, so
``armcosim run nn`` on a fresh checkout builds the FMUs and trains the
controller instead of failing.
"""
from __future__ import annotations

import sys
from pathlib import Path

from workflows.paths import fmu_dir, params_dir

#: parameter-set name -> (module, function) making it; each takes ``out=`` and returns a path-like result.
PARAMETER_SETS = {
    "nn_theta": ("workflows.train", "train"),
    "fdi_pca": ("workflows.fit_fdi", "fit_fdi"),
    "fdi_model": ("workflows.fit_fdi", "fit_fdi"),
}


def fmu_dir_of(fmi_version: int = 2) -> Path:
    """Where the build root keeps the FMUs of one FMI version: ``fmus/`` (FMI 2), ``fmus3/`` (FMI 3)."""
    return fmu_dir() if fmi_version == 2 else fmu_dir().with_name(f"fmus{fmi_version}")


def ensure_fmus(names=None, out_dir: str | Path | None = None, *, quiet: bool = False,
                fmi_version: int = 2) -> dict[str, Path]:
    """Build (or take from the cache) the named FMUs; all shipped blocks by default.

    ``quiet`` silences cache hits only: a real build is always reported. ``fmi_version`` 3
    builds the FMI 3.0 FMUs (default directory :func:`fmu_dir_of`).
    """
    from fmu.build import build
    from models.registry import block_names, make_block
    out = Path(out_dir) if out_dir else fmu_dir_of(fmi_version)
    paths = {}
    for name in names or block_names():
        report = build(make_block(name), out, fmi_version=fmi_version)
        if not quiet or not report.cached:
            how = "cached" if report.cached else f"built in {report.seconds:.2f} s"
            print(f"{report.path} ({how})", file=sys.stderr)
        paths[name] = report.path
    return paths


def ensure(key: str) -> Path:
    """Path of the artefact ``key``, making it if missing.

    Parameters
    ----------
    key : str
        ``"fmu:<block>"`` (e.g. ``"fmu:arm2dof"``), ``"fmu3:<block>"`` (its FMI 3 build) or
        ``"params:<set>"`` (``nn_theta``, ``fdi_pca``, ``fdi_model``).

    Raises
    ------
    KeyError
        For an unknown key, listing the known ones.
    """
    kind, _, name = key.partition(":")
    if kind == "fmu":
        # Always through the build cache: cheap when nothing changed, and an
        # edited block never runs from a stale FMU.
        return ensure_fmus([name], quiet=True)[name]
    if kind == "fmu3":
        return ensure_fmus([name], quiet=True, fmi_version=3)[name]
    if kind == "params":
        if name not in PARAMETER_SETS:
            raise KeyError(f"unknown parameter set {name!r}; known: {', '.join(PARAMETER_SETS)}")
        target = params_dir() / f"{name}.ssv"
        if not target.exists():
            from importlib import import_module
            module, function = PARAMETER_SETS[name]
            print(f"{target} is missing: running {module}.{function} to make it", file=sys.stderr)
            getattr(import_module(module), function)()
        if not target.exists():
            raise FileNotFoundError(f"{target} was not produced by {PARAMETER_SETS[name][0]}")
        return target
    raise KeyError(f"unknown artefact {key!r}: expected 'fmu:<block>', 'fmu3:<block>' or 'params:<set>'")
