"""Stand-in parameter sets for tests that run the shipped scenarios but not what was fitted.

``theta0`` of the nn controller = the true parameters, the detectors' defaults (empty
``fdi_pca.ssv`` and ``fdi_model.ssv``): the scenarios load without training or fitting,
and their arithmetic and cost do not depend on the fitted numbers.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest


@contextmanager
def private_build_root(tmp_path_factory):
    """A fresh, empty ``$ARMCOSIM_BUILD`` while the block runs: FMUs come through the shared build cache."""
    root = tmp_path_factory.mktemp("build")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ARMCOSIM_BUILD", str(root))
        yield root


def write_standins(root: Path) -> Path:
    """Write the stand-in sets into the build root ``root``'s ``params/``; returns ``root``."""
    from cosim.ssv import write_ssv
    from models import arm
    theta = np.ravel(np.array(arm.theta(*(arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2"))), dtype=float))
    write_ssv(root / "params" / "nn_theta.ssv", {f"theta0[{i}]": float(v) for i, v in enumerate(theta, 1)},
              name="nn_theta")
    write_ssv(root / "params" / "fdi_pca.ssv", {}, name="fdi_pca")
    write_ssv(root / "params" / "fdi_model.ssv", {}, name="fdi_model")
    return root


@pytest.fixture(scope="module")
def standin_build_root(tmp_path_factory):
    """A private build root for a test module: FMUs through the build cache, the stand-in sets.

    Import it into a test module as ``build_root``.
    """
    with private_build_root(tmp_path_factory) as root:
        yield write_standins(root)
