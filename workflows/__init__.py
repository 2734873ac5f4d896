"""Workflows that need both models/ and FMUs: building, training, fitting,
evaluation, reproduction of the paper and Monte Carlo campaigns. They plug into
the ``armcosim`` CLI through the ``armcosim.commands`` entry points."""
