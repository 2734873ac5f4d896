"""The errors of the workflow commands: one taxonomy with cosim's.

Every workflow error is a :class:`cosim.errors.CosimError` (so the ``armcosim``
CLI prints it as one ``armcosim: error: ...`` line and exits with its
``exit_code``, 1, from one handler for every subcommand) and a ``ValueError``
(so library callers may catch the builtin). The message names the file,
component, variable or option and says what would fix it.

==========================  =====================================================
class                        raised by
==========================  =====================================================
:class:`BuildError`          ``armcosim build`` (unknown block, no compiler, a failed compile)
:class:`TrainError`          ``armcosim train`` (:mod:`workflows.train`)
:class:`FitError`            ``armcosim fit-fdi`` (:mod:`workflows.fit_fdi`)
:class:`EvaluateError`       ``armcosim evaluate`` (:mod:`workflows.evaluate`)
:class:`ReproduceError`      ``armcosim reproduce`` (:mod:`workflows.reproduce`)
:class:`CampaignError`       ``armcosim campaign`` (the campaign modules)
==========================  =====================================================

Errors of ``models/`` (which knows nothing of cosim) are plain ``ValueError``
subclasses; the workflow that calls the model wraps them in its own class.
"""
from __future__ import annotations

from cosim.errors import CosimError


class WorkflowError(CosimError, ValueError):
    """Base of the workflow errors: a user mistake; the message says how to fix it."""


class BuildError(WorkflowError):
    """An FMU cannot be built as asked (unknown block, no C compiler, a failed compile or cache)."""


class TrainError(WorkflowError):
    """A bad training option or unusable training data."""


class FitError(WorkflowError):
    """A user mistake in the fitting options or data."""


class EvaluateError(WorkflowError):
    """The results cannot be evaluated (missing file or columns)."""


class ReproduceError(WorkflowError):
    """A bad ``reproduce`` option or an unusable output directory."""


class CampaignError(WorkflowError):
    """A user mistake in a campaign's grid or options."""


__all__ = ["WorkflowError", "BuildError", "TrainError", "FitError", "EvaluateError", "ReproduceError",
           "CampaignError"]
