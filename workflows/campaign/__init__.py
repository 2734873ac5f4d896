"""``armcosim campaign``: Monte Carlo FDI evaluation on Dask.

For every point of ``detectors x algorithms x onsets x faults x seeds``
(:class:`~workflows.campaign.grid.Grid`: every channel x kind x size, and
pairs of channels) one run of the detector's scenario (``fdi_pca``:
``fdi_paper``; ``fdi_model``: ``fdi_model``) with the fault in slot 1 (and 2)
of the sensors block, under the Gauss-Seidel or the Jacobi master, evaluated
by :func:`workflows.evaluate.evaluate` (start-up window ``t < skip`` apart).

Modules, each importing only those listed before it (and nothing of this
package imports ``cli``):

=========  ==================================================================
grid       what runs: the grid, fault sizes, the sets and key of each run
store      where runs are kept: JSON records, campaign.parquet, samples.parquet
sweep      the offline threshold sweep over the stored per-sample statistics
worker     one run: load the shipped system, simulate, evaluate, make its record
dispatch   running the runs: serially, or on a Dask cluster
figures    the figures (sweep)
report     the summary tables, and the figures through ``figures`` (sweep)
run        :func:`run_campaign`: systems, reference laps, specs, runs, files
cli        the ``armcosim campaign`` command (``register``, the entry point)
=========  ==================================================================

``armcosim`` imports this package on every start to register the command,
so importing it loads the grid only; numpy, pyarrow and Dask come with a
campaign.
"""
from workflows.campaign.cli import register
from workflows.campaign.grid import CampaignError, Grid
from workflows.campaign.run import CampaignResult, run_campaign

__all__ = ["Grid", "CampaignError", "CampaignResult", "run_campaign", "register"]
