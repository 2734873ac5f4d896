"""armcosim's co-simulation master: SSP systems of FMI 2 co-simulation FMUs.

Layers (one role per module, libcosim style): :mod:`cosim.ssv`, :mod:`cosim.ssp`
(files), :mod:`cosim.fmu_file` (model descriptions), :mod:`cosim.system`
(loaded, checked system), :mod:`cosim.slave` (an FMU instance over ctypes),
:mod:`cosim.algorithm` (time grid and schedules), :mod:`cosim.execution`
(the run; :mod:`cosim.native` is the C stepping core), :mod:`cosim.observers`
(results, progress, timing), :mod:`cosim.manipulators` (overrides),
:mod:`cosim.api` and :mod:`cosim.cli`. Never imports ``models`` or ``fmu``.
"""

from .errors import (AlgebraicLoopError, BadFileError, CosimError, MissingFileError, ModelError,
                     SystemStructureError)

__all__ = ["load", "scenarios", "read_results", "System", "Results", "write_ssv", "read_ssv", "Interrupted",
           "CosimError", "BadFileError", "MissingFileError", "SystemStructureError",
           "AlgebraicLoopError", "ModelError"]


def __getattr__(name):  # lazy: importing cosim.ssv stays cheap
    if name in ("load", "scenarios", "System", "describe"):
        from . import api

        return getattr(api, name)
    if name in ("read_results", "Results"):
        from . import observers

        return getattr(observers, name)
    if name == "Interrupted":
        from .execution import Interrupted

        return Interrupted
    if name in ("write_ssv", "read_ssv"):
        from . import ssv

        return getattr(ssv, name)
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")
