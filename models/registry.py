"""Every shipped block, by its FMU name (docs/blocks.md)."""
from __future__ import annotations

from importlib import import_module

#: FMU name -> "module:factory" (imported lazily so one broken block does not hide the rest).
BLOCKS = {
    "arm2dof": "models.plant:plant_block",
    "trajectory": "models.trajectory:trajectory_block",
    "pd": "models.controllers:pd_block",
    "computed_torque": "models.controllers:computed_torque_block",
    "adaptive": "models.controllers:adaptive_block",
    "sensors": "models.sensors:sensors_block",
    "fdi_pca": "models.fdi_pca:fdi_pca_block",
    "fdi_model": "models.fdi_model:fdi_model_block",
}


def block_names() -> list[str]:
    """Names of all shipped blocks, plant first, detectors last (the order of docs/blocks.md)."""
    return list(BLOCKS)


def make_block(name: str):
    """Build the block called ``name``.

    Raises
    ------
    KeyError
        With the list of known blocks, if ``name`` is not one of them.
    """
    if name not in BLOCKS:
        raise KeyError(f"unknown block {name!r}; known blocks: {', '.join(BLOCKS)}")
    module, factory = BLOCKS[name].split(":")
    return getattr(import_module(module), factory)()
