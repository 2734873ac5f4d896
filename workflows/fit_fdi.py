"""``armcosim fit-fdi``: fit the fault detectors on fault-free closed-loop runs.

Records ``runs`` fault-free laps of a scenario with sensors (default the
``fdi_paper`` scenario, the nn closed loop; every fault slot switched off by
``sensors.fault[i].sensor = 0``), each with its own noise seed
(:data:`SEED_BASE` + 1, + 2, ...: kept apart from the seeds scenarios and
campaigns evaluate with), takes the six measured channels at the sensors'
sample instants, fits the PCA parity-space model (:func:`models.pca.fit`),
prints the eigenvalues, the share of variance kept, V and both limits, and
writes the ``fdi_pca`` parameter set (default ``build/params/fdi_pca.ssv``).
Samples before :data:`SKIP` (the start-up transient) are left out.

Hook for the model-based detector: if :mod:`models.fdi_model` provides
``calibrate_fdi_model(records) -> dict``, it is called with the same recorded
results (a list of result objects, one per run; see
:func:`calibrate_fdi_model_hook`) and its values are written to
``build/params/fdi_model.ssv``.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.outputs import SSV, OutputFile
from models import pca
from workflows.evaluate import sample_rows
from workflows.paths import params_dir

#: Fitting seeds are SEED_BASE + 1 .. SEED_BASE + runs.
SEED_BASE = 1000
#: Sample period of the sensors block (s).
SAMPLE_PERIOD = 0.01
#: One lap of the paper's path (s): 628 samples at 10 ms.
LAP = 6.28
#: Default start of the fitted window (s). The nn scenario starts at 95 % of the
#: desired state: the first samples (q1'' about -20 rad/s^2 against -0.6 desired)
#: would dominate the 4th eigenvalue (0.5 instead of 0.05); the tracking error is
#: below 0.05 deg after 0.5 s. Fitting from there reproduces the paper's
#: eigenvalues (FIELD-NOTES) and the near-zero row of q1 in V.
SKIP = 0.5
#: Fault slots of the sensors block.
N_SLOTS = 4
CHANNELS = 6


class FitError(ValueError):
    """A user mistake in the fitting options or data; the message says which and how to fix it."""


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_fdi` produced.

    Attributes
    ----------
    model : models.pca.PCAModel
    path : pathlib.Path
        The written ``fdi_pca`` parameter set.
    model_path : pathlib.Path or None
        The ``fdi_model`` parameter set, if its calibration hook exists.
    samples : numpy.ndarray
        The fitted samples (n x 6).
    """

    model: pca.PCAModel
    path: Path
    model_path: Path | None
    samples: np.ndarray

    def __fspath__(self) -> str:
        return str(self.path)


def measured_samples(result, component: str = "sensors", ts: float = SAMPLE_PERIOD,
                     skip: float = 0.0, stop: float = np.inf) -> np.ndarray:
    """The six measured channels of one result at its sample instants ``skip <= t < stop`` (n x 6).

    Raises
    ------
    FitError
        If the result does not hold ``<component>.z[1..6]``.
    """
    names = [f"{component}.z[{i}]" for i in range(1, CHANNELS + 1)]
    missing = [n for n in names if n not in list(result.columns)]
    if missing:
        raise FitError(f"the recorded results have no column {missing[0]}; record the outputs of "
                       f"component {component!r} (the sensors block)")
    rows = sample_rows(result.time, ts)
    t = np.asarray(result.time)[rows]
    rows = rows[(t >= skip - 1e-9) & (t < stop - 1e-9)]
    return np.column_stack([np.asarray(result[n], dtype=float)[rows] for n in names])


def record_runs(scenario: str = "fdi_paper", runs: int = 5, *, stop_time: float = LAP,
                seeds=None, load=None) -> list:
    """Simulate ``runs`` fault-free laps with distinct noise seeds.

    Parameters
    ----------
    scenario : str
        Shipped scenario name or system file with a ``sensors`` component.
    runs : int
    stop_time : float
    seeds : sequence of int, optional
        Default ``SEED_BASE + 1 .. SEED_BASE + runs``.
    load : callable, optional
        ``load(scenario) -> system`` (default :func:`cosim.load`); the system
        offers ``set(name, value)`` and ``simulate(stop_time=...)``.

    Returns
    -------
    list
        One result object per run.
    """
    if load is None:
        import cosim
        load = cosim.load
    seeds = list(seeds) if seeds is not None else [SEED_BASE + i for i in range(1, runs + 1)]
    records = []
    for seed in seeds:
        system = load(scenario)
        for i in range(1, N_SLOTS + 1):
            system.set(f"sensors.fault[{i}].sensor", 0)
        system.set("sensors.seed", int(seed))
        records.append(system.simulate(stop_time=stop_time))
    return records


def calibrate_fdi_model_hook(records, out) -> Path | None:
    """Calibrate the model-based detector, if :mod:`models.fdi_model` offers it.

    Calls ``models.fdi_model.calibrate_fdi_model(records) -> dict`` (bare
    parameter names -> values) with the fault-free result objects and writes
    the values to ``out``. Returns ``None`` (and says so on stderr) when the
    module or the function does not exist yet; errors inside it propagate.
    """
    try:
        module = importlib.import_module("models.fdi_model")
    except ModuleNotFoundError as err:
        if err.name != "models.fdi_model":
            raise
        print("models/fdi_model.py not found: fdi_model not calibrated", file=sys.stderr)
        return None
    calibrate = getattr(module, "calibrate_fdi_model", None)
    if calibrate is None:
        print("models.fdi_model has no calibrate_fdi_model(records): fdi_model not calibrated",
              file=sys.stderr)
        return None
    from cosim.ssv import write_ssv
    return write_ssv(out, dict(calibrate(records)), name="fdi_model")


def _check_options(runs, alpha, dp):
    if int(runs) != runs or runs < 1:
        raise FitError(f"fit-fdi: --runs {runs} must be a positive integer")
    if not 0.0 < alpha < 1.0:
        raise FitError(f"fit-fdi: --alpha {alpha} must lie strictly between 0 and 1 (paper: 0.1)")
    if int(dp) != dp or not 1 <= dp < CHANNELS:
        raise FitError(f"fit-fdi: --dp {dp} must be an integer 1..{CHANNELS - 1} (paper: 3)")


def report(model: pca.PCAModel, file=None) -> None:
    """Print the fitted model: eigenvalues, share kept, V, limits (also at alpha = 0.01)."""
    file = file or sys.stdout
    pr = lambda *a: print(*a, file=file)  # noqa: E731
    pr(f"fitted on {model.n_samples} samples, {model.m} channels, Dp = {model.dp}")
    pr("eigenvalues of the correlation matrix: " + " ".join(f"{v:.4g}" for v in model.eigenvalues))
    pr(f"share of variance kept by {model.dp} components: {100 * model.explained:.2f} %")
    pr(f"parity matrix V ({model.m} x {model.m - model.dp}), rows = channels z[1..{model.m}]:")
    for i, row in enumerate(model.V, start=1):
        pr(f"  z[{i}] " + " ".join(f"{v:+.4f}" for v in row))
    dof = model.m - model.dp
    pr(f"T limit (chi-square({dof}), alpha = {model.alpha:g}): {model.T_limit:.4f}")
    pr(f"Q limit (Jackson-Mudholkar, alpha = {model.alpha:g}): {model.Q_limit:.4g}")
    if model.alpha != 0.01:
        pr(f"  at alpha = 0.01: T {pca.chi2_limit(dof, 0.01):.4f}, "
           f"Q {pca.jackson_mudholkar_limit(model.eigenvalues[model.dp:], 0.01):.4g}")


def fit_fdi(out=None, runs: int = 5, alpha: float = pca.ALPHA_DEFAULT, dp: int = pca.DP_DEFAULT, *,
            scenario: str = "fdi_paper", stop_time: float = LAP, skip: float = None, seeds=None,
            model_out=None, load=None, verbose: bool = True) -> FitResult:
    """Record fault-free runs, fit fdi_pca, write its parameter set; calibrate fdi_model.

    Parameters
    ----------
    out : path, optional
        Destination of the ``fdi_pca`` set (default ``build/params/fdi_pca.ssv``,
        ``$ARMCOSIM_BUILD`` honoured).
    runs, alpha, dp :
        Number of laps, significance level, kept components.
    scenario, stop_time, seeds, load :
        See :func:`record_runs`.
    skip : float, optional
        Leave out samples before this time (s); default :data:`SKIP` (the
        start-up transient). Samples at ``t >= stop_time`` are left out too,
        so a lap gives exactly 628 samples per run with ``skip = 0``.
    model_out : path, optional
        Destination of the ``fdi_model`` set (default ``build/params/fdi_model.ssv``).
    verbose : bool
        Print the report of :func:`report`.

    Raises
    ------
    FitError
        Bad options, or results without the sensors' channels.
    """
    from cosim.ssv import write_ssv
    _check_options(runs, alpha, dp)
    skip = SKIP if skip is None else float(skip)
    out = Path(out) if out is not None else params_dir() / "fdi_pca.ssv"
    model_out = Path(model_out) if model_out is not None else params_dir() / "fdi_model.ssv"
    bootstrap = _bootstrap_placeholder()
    written = False
    try:
        records = record_runs(scenario, runs, stop_time=stop_time, seeds=seeds, load=load)
        samples = np.vstack([measured_samples(r, skip=skip, stop=stop_time) for r in records])
        if samples.shape[0] <= CHANNELS:
            raise FitError(f"fit-fdi: {samples.shape[0]} samples between skip={skip:g} s and "
                           f"stop_time={stop_time:g} s; lower --skip or record longer runs")
        try:
            model = pca.fit(samples, dp=dp, alpha=alpha)
        except ValueError as err:
            raise FitError(f"fit-fdi on {scenario}: {err}") from None
        path = write_ssv(out, model.to_parameters(), name="fdi_pca")
        written = True
    finally:
        if bootstrap is not None and not (written and bootstrap == out.resolve()):
            bootstrap.unlink(missing_ok=True)
    if verbose:
        report(model)
        print(f"wrote {path}")
    model_path = calibrate_fdi_model_hook(records, model_out)
    if verbose and model_path is not None:
        print(f"wrote {model_path}")
    return FitResult(model=model, path=path, model_path=model_path, samples=samples)


def _bootstrap_placeholder() -> Path | None:
    """Write the placeholder fdi_pca set if the canonical one is missing.

    A scenario that binds ``build/params/fdi_pca.ssv`` asks the artefact hook
    for it when it is missing, and the hook runs this fitting: without a file
    in place, fitting on such a scenario would recurse. Returns the path
    written (to be replaced or removed by the caller), or ``None``.
    """
    from cosim.ssv import write_ssv
    target = params_dir() / "fdi_pca.ssv"
    if target.exists():
        return None
    write_ssv(target, pca.placeholder_model().to_parameters(), name="fdi_pca placeholder")
    return target.resolve()


def register(subparsers) -> None:
    """Add ``fit-fdi [--out FILE.ssv] [--runs N] [--alpha A] [--dp N]``."""
    p = subparsers.add_parser("fit-fdi", help="fit the PCA detector (and calibrate fdi_model) on "
                                              "fault-free runs; writes SSP parameter sets")
    p.add_argument("--out", default=None, type=OutputFile(*SSV, what="parameter set"),
                   help="fdi_pca parameter set (default build/params/fdi_pca.ssv)")
    p.add_argument("--runs", type=int, default=5, help="fault-free laps, one noise seed each (default 5)")
    p.add_argument("--alpha", type=float, default=pca.ALPHA_DEFAULT, help="significance level (default 0.1)")
    p.add_argument("--dp", type=int, default=pca.DP_DEFAULT, help="kept principal components (default 3)")
    p.add_argument("--scenario", default="fdi_paper", help="scenario with a sensors component (default fdi_paper)")
    p.add_argument("--skip", type=float, default=SKIP,
                   help=f"leave out the start-up transient before this time, s (default {SKIP})")
    p.add_argument("--model-out", default=None, type=OutputFile(*SSV, what="parameter set"),
                   help="fdi_model parameter set (default build/params/fdi_model.ssv)")
    p.set_defaults(func=_main)


def _main(args) -> int:
    try:
        fit_fdi(out=args.out, runs=args.runs, alpha=args.alpha, dp=args.dp, scenario=args.scenario,
                skip=args.skip, model_out=args.model_out)
    except FitError as err:                     # one line, no traceback (CONVENTIONS.md)
        print(f"armcosim: error: {err}", file=sys.stderr)
        return 1
    return 0
