"""Symbolic models: the arm, control laws, sensors and detectors as CasADi blocks.

Nothing in this package knows of FMI; :mod:`models.block` is the contract
with ``fmu/``. :func:`models.registry.all_blocks` lists every block by FMU name.
"""
