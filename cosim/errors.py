"""Error taxonomy of the co-simulation master.

Every user-facing error subclasses a builtin exception (so callers may catch
``ValueError`` / ``FileNotFoundError`` / ``RuntimeError``) *and*
:class:`CosimError`, which carries the CLI exit code.

==========================  ===================  =========
class                        builtin base         exit code
==========================  ===================  =========
:class:`BadFileError`        ``ValueError``       1
:class:`MissingFileError`    ``FileNotFoundError`` 1
:class:`SystemStructureError` ``ValueError``      1
:class:`AlgebraicLoopError`  ``ValueError``       1
:class:`ModelError`          ``RuntimeError``     1
==========================  ===================  =========
"""

from __future__ import annotations


class CosimError(Exception):
    """Base of every error raised on purpose by :mod:`cosim`.

    Attributes
    ----------
    exit_code : int
        Exit status the CLI uses for this error.
    """

    exit_code = 1


class BadFileError(CosimError, ValueError):
    """A file (.ssd, .ssp, .ssv, .fmu, results) is malformed or unreadable."""


class MissingFileError(CosimError, FileNotFoundError):
    """A referenced file does not exist and no provider could make it."""


class SystemStructureError(CosimError, ValueError):
    """The system is inconsistent: unknown names, bad causality, type mismatch.

    Raised once per load with *all* problems listed, one per line.
    """


class AlgebraicLoopError(SystemStructureError):
    """Direct-feedthrough cycle that no connection annotation breaks."""


class ModelError(CosimError, RuntimeError):
    """An FMU returned an error status or a non-finite value during a run.

    Attributes
    ----------
    component, variable : str or None
        Where it happened (``variable`` may be None for a failing call).
    time : float or None
        Communication point at which it happened.
    partial : object or None
        The :class:`cosim.results.Results` recorded up to the failure.
    """

    def __init__(self, message, *, component=None, variable=None, time=None, partial=None):
        super().__init__(message)
        self.component = component
        self.variable = variable
        self.time = time
        self.partial = partial
