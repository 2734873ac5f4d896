"""Where armcosim puts what it makes: one rule for build products, fitted parameters and results.

The rule (also at the top of the README)
----------------------------------------
1. ``$ARMCOSIM_BUILD``, if set, is the **build root**: FMUs in ``fmus/``,
   fitted parameter sets in ``params/``.
2. Otherwise, inside an armcosim checkout (the current directory or one of
   its parents holds the ``pyproject.toml`` of armcosim) the build root is
   ``<checkout>/build`` and results go to ``<checkout>/results/`` (both
   ignored by git), wherever in the checkout you are.
3. Anywhere else they go to the per-user data directory,
   ``$XDG_DATA_HOME/armcosim`` (default ``~/.local/share/armcosim``):
   ``build/`` and ``results/`` there.

So a command never scatters ``build/`` or results into whatever directory it
happens to be run from. An explicit ``--out`` is taken as given (relative to
the current directory). The content-addressed build cache is separate:
``$ARMCOSIM_CACHE`` (default ``~/.cache/armcosim``, :mod:`cosim.cache`).
"""
from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

#: ``name = "armcosim"`` in a pyproject.toml's ``[project]`` table marks a checkout.
_PROJECT_NAME = re.compile(r'^\s*name\s*=\s*["\']armcosim["\']\s*$', re.M)


def project_root(start=None) -> Path | None:
    """The armcosim checkout containing ``start`` (default: the current directory), or None."""
    here = Path(start if start is not None else os.getcwd()).absolute()
    for d in (here, *here.parents):
        marker = d / "pyproject.toml"
        try:
            if marker.is_file() and _PROJECT_NAME.search(marker.read_text(errors="replace")):
                return d
        except OSError:             # unreadable: not ours to use
            continue
    return None


def user_data_dir() -> Path:
    """``$XDG_DATA_HOME/armcosim``, default ``~/.local/share/armcosim``."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "armcosim"


def home() -> Path:
    """The directory holding ``build/`` and ``results/``: the checkout, else the per-user data directory."""
    return project_root() or user_data_dir()


def build_root() -> Path:
    """Root of built artefacts (``fmus/``, ``params/``): ``$ARMCOSIM_BUILD``, else ``home() / "build"``."""
    env = os.environ.get("ARMCOSIM_BUILD")
    return Path(env) if env else home() / "build"


@contextlib.contextmanager
def using_build_root(root):
    """Inside the block, ``root`` is the build root (``$ARMCOSIM_BUILD``); ``None`` leaves it alone."""
    if root is None:
        yield
        return
    before = os.environ.get("ARMCOSIM_BUILD")
    os.environ["ARMCOSIM_BUILD"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("ARMCOSIM_BUILD", None)
        else:
            os.environ["ARMCOSIM_BUILD"] = before


def results_dir(name: str) -> Path:
    """Default output directory of a command's results: ``home() / "results" / name``."""
    return home() / "results" / name


def describe() -> str:
    """Where things go from here, and why (for ``armcosim where``)."""
    project = project_root()
    if os.environ.get("ARMCOSIM_BUILD"):
        why = "$ARMCOSIM_BUILD"
    elif project is not None:
        why = f"inside the armcosim checkout {project}"
    else:
        why = "outside any armcosim checkout: the per-user data directory"
    from .cache import cache_root

    return "\n".join([f"build root  {build_root()}   ({why}; FMUs in fmus/, fitted parameter sets in params/)",
                      f"results     {home() / 'results'}   (default --out of reproduce, campaign)",
                      f"cache       {cache_root()}   ($ARMCOSIM_CACHE; content-addressed, shared)"])


__all__ = ["project_root", "user_data_dir", "home", "build_root", "using_build_root", "results_dir", "describe"]
