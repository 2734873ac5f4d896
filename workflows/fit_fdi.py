"""``armcosim fit-fdi``: fit the fault detectors on fault-free closed-loop runs.

Records ``runs`` fault-free laps of a scenario with sensors (default the
``fdi_paper`` scenario, the nn closed loop; every fault slot switched off by
``sensors.fault[i].sensor = 0``), each with its own noise seed
(:data:`SEED_BASE` + 1, + 2, ...: kept apart from the seeds scenarios and
campaigns evaluate with), takes the six measured channels at the sensors'
sample instants, fits the PCA parity-space model (:func:`models.pca.fit`;
``lags`` > 0: dynamic PCA), prints the eigenvalues, the share of variance
kept, V and the limits, and writes the ``fdi_pca`` parameter set. Samples
before :data:`SKIP` (the start-up transient) are left out.

Thresholds: ``threshold="chi2"`` (the paper) sets the limits at level
``alpha`` from the chi-square / Jackson-Mudholkar approximations;
``threshold="empirical"`` records ``holdout`` more fault-free laps (seeds
:data:`HOLDOUT_SEED_BASE` + 1, ...) and sets every limit to the ``1 - alpha``
quantile of its statistic there (:func:`models.pca.calibrate`), so the
false-alarm rate after start-up is ``alpha`` by construction rather than by
assumption. ``holdoff`` (s) is written into the set as the detector's
start-up hold-off.

Hook for the model-based detector: if :mod:`models.fdi_model` provides
``calibrate_fdi_model(records) -> dict``, it is called with the same recorded
results (a list of result objects, one per run; see
:func:`calibrate_fdi_model_hook`) and its values are written to the
``fdi_model`` parameter set.

Where it writes (the rule)
--------------------------
* neither ``out`` nor ``model_out`` given: the canonical sets
  ``build/params/fdi_pca.ssv`` and ``build/params/fdi_model.ssv`` (the ones
  the shipped scenarios bind; ``$ARMCOSIM_BUILD`` honoured);
* otherwise exactly the files named and nothing else: ``out`` gets the
  ``fdi_pca`` set, ``model_out`` the ``fdi_model`` set; a detector whose
  file is not named is not written (fit-fdi says so).

While recording, the scenario needs *some* ``fdi_pca`` set at the canonical
place; if none is there (or one in an older format), a placeholder stands in
for the duration and the previous state is restored afterwards.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.outputs import SSV, OutputFile
from models import pca
from models.channels import LAP, N_CHANNELS, SAMPLE_PERIOD
from models.sensors import N_SLOTS
from workflows.errors import FitError
from workflows.evaluate import STARTUP, sample_rows
from workflows.paths import params_dir

#: Fitting seeds are SEED_BASE + 1 .. SEED_BASE + runs.
SEED_BASE = 1000
#: Held-out seeds (empirical thresholds) are HOLDOUT_SEED_BASE + 1 .. + holdout.
HOLDOUT_SEED_BASE = 2000
#: Threshold kinds (see the module docstring).
THRESHOLDS = ("chi2", "empirical")
#: Default start of the fitted window (s): the end of evaluate's start-up window. The
#: nn scenario starts at 95 % of the desired state: the first samples (q1'' about
#: -20 rad/s^2 against -0.6 desired) would dominate the 4th eigenvalue (0.5 instead of
#: 0.05); the tracking error is below 0.05 deg after 0.5 s. Fitting from there
#: reproduces the paper's eigenvalues (docs/NOTES.md, "The paper's data") and the near-zero
#: row of q1 in V.
SKIP = STARTUP




@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_fdi` produced.

    Attributes
    ----------
    model : models.pca.PCAModel
    path : pathlib.Path or None
        The written ``fdi_pca`` parameter set (None when not asked for).
    model_path : pathlib.Path or None
        The ``fdi_model`` parameter set, if written.
    samples : numpy.ndarray
        The fitted samples (n x 6, every run's window stacked).
    fit_rate : float
        Share of the fitted samples with ``T > T_limit`` (the in-sample false-alarm rate).
    """

    model: pca.PCAModel
    path: Path | None
    model_path: Path | None
    samples: np.ndarray
    fit_rate: float = float("nan")

    def __fspath__(self) -> str:
        return str(self.path if self.path is not None else self.model_path)


def measured_samples(result, component: str = "sensors", ts: float = SAMPLE_PERIOD,
                     skip: float = 0.0, stop: float = np.inf) -> np.ndarray:
    """The six measured channels of one result at its sample instants ``skip <= t < stop`` (n x 6).

    Raises
    ------
    FitError
        If the result does not hold ``<component>.z[1..6]``.
    """
    names = [f"{component}.z[{i}]" for i in range(1, N_CHANNELS + 1)]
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
    try:
        values = dict(calibrate(records))
    except ValueError as err:       # models.fdi_model.CalibrationError: models/ knows nothing of cosim
        raise FitError(f"fit-fdi: calibrating fdi_model: {str(err).splitlines()[0]}") from None
    return write_ssv(out, values, name="fdi_model")


def _check_options(runs, alpha, dp, lags, threshold, holdout, holdoff, skip):
    if int(runs) != runs or runs < 1:
        raise FitError(f"fit-fdi: --runs {runs} must be a positive integer")
    if not 0.0 < alpha < 1.0:
        raise FitError(f"fit-fdi: --alpha {alpha} must lie strictly between 0 and 1 (paper: 0.1)")
    if int(lags) != lags or not 0 <= lags <= pca.LAGS_MAX:
        raise FitError(f"fit-fdi: --lags {lags} must be an integer 0..{pca.LAGS_MAX} (0: the paper's static PCA)")
    n = N_CHANNELS * (int(lags) + 1)
    if int(dp) != dp or not 1 <= dp < n:
        raise FitError(f"fit-fdi: --dp {dp} must be an integer 1..{n - 1} (paper: 3)")
    if threshold not in THRESHOLDS:
        raise FitError(f"fit-fdi: --threshold {threshold!r}: choose {' or '.join(THRESHOLDS)}")
    if int(holdout) != holdout or holdout < (1 if threshold == "empirical" else 0):
        raise FitError(f"fit-fdi: --holdout {holdout} must be a positive integer (held-out laps for the "
                       "empirical threshold)")
    if not (np.isfinite(holdoff) and holdoff >= 0):
        raise FitError(f"fit-fdi: --holdoff {holdoff} must be a time >= 0 s")
    if not (np.isfinite(skip) and skip >= 0):
        raise FitError(f"fit-fdi: --skip {skip:g} must be a time >= 0 s")


def report(model: pca.PCAModel, file=None, fit_rate: float = float("nan")) -> None:
    """Print the fitted model: eigenvalues, share kept, V, limits (also at alpha = 0.01)."""
    file = file or sys.stdout
    pr = lambda *a: print(*a, file=file)  # noqa: E731
    lag = "" if model.lags == 0 else f", dynamic PCA with {model.lags} lag{'s' if model.lags > 1 else ''}"
    pr(f"fitted on {model.n_samples} samples, {model.m} channels, Dp = {model.dp}{lag}")
    pr(f"eigenvalues of the {'correlation' if model.lags == 0 else 'covariance'} matrix: "
       + " ".join(f"{v:.4g}" for v in model.eigenvalues))
    pr(f"share of variance kept by {model.dp} components: {100 * model.explained:.2f} %")
    if model.lags == 0:
        pr(f"parity matrix V ({model.m} x {model.r}), rows = channels z[1..{model.m}]:")
        for i, row in enumerate(model.V, start=1):
            pr(f"  z[{i}] " + " ".join(f"{v:+.4f}" for v in row))
    den = np.einsum("kj,jl,kl->k", model.U, model.Sinv, model.U)
    pr("visibility u_k^T S^-1 u_k of each channel: " + " ".join(f"{v:.3g}" for v in den))
    if model.threshold == "empirical":
        pr(f"limits: fitted {1 - model.far:g} quantiles on held-out fault-free laps (false-alarm rate "
           f"{model.far:g}): T {model.T_limit:.4f}, Q {model.Q_limit:.4g}, T1 {model.T1_limit:.4g}, "
           f"T2 {model.T2_limit:.4g}")
        pr(f"  (chi-square({model.r}) at {model.far:g} would be {pca.chi2_limit(model.r, model.far):.4f})")
    else:
        pr(f"T limit (chi-square({model.r}), alpha = {model.alpha:g}): {model.T_limit:.4f}")
        pr(f"Q limit (Jackson-Mudholkar, alpha = {model.alpha:g}): {model.Q_limit:.4g}")
        if model.alpha != 0.01:
            pr(f"  at alpha = 0.01: T {pca.chi2_limit(model.r, 0.01):.4f}, "
               f"Q {pca.jackson_mudholkar_limit(model.eigenvalues[model.dp:], 0.01):.4g}")
    if np.isfinite(fit_rate):
        pr(f"T exceeds its limit on {100 * fit_rate:.2f} % of the fitted samples (stated: "
           f"{100 * (model.far if model.threshold == 'empirical' else model.alpha):g} %)")


def targets(out, model_out) -> tuple[Path | None, Path | None]:
    """Where :func:`fit_fdi` writes: ``(fdi_pca set, fdi_model set)`` (the rule of the module docstring)."""
    if out is None and model_out is None:
        return params_dir() / "fdi_pca.ssv", params_dir() / "fdi_model.ssv"
    return (Path(out) if out is not None else None), (Path(model_out) if model_out is not None else None)


def fit_fdi(out=None, runs: int = 5, alpha: float = pca.ALPHA_DEFAULT, dp: int = pca.DP_DEFAULT, *,
            scenario: str = "fdi_paper", stop_time: float = LAP, skip: float = None, seeds=None,
            model_out=None, load=None, verbose: bool = True, lags: int = 0, threshold: str = "chi2",
            holdout: int = 5, holdoff: float = 0.0) -> FitResult:
    """Record fault-free runs, fit fdi_pca, write its parameter set; calibrate fdi_model.

    Parameters
    ----------
    out : path, optional
        Destination of the ``fdi_pca`` set (see the module docstring for the rule).
    runs, alpha, dp :
        Number of laps, significance level (the target false-alarm rate of an
        empirical threshold), kept components.
    scenario, stop_time, seeds, load :
        See :func:`record_runs`.
    skip : float, optional
        Leave out samples before this time (s); default :data:`SKIP` (the
        start-up transient). Samples at ``t >= stop_time`` are left out too,
        so a lap gives exactly 628 samples per run with ``skip = 0``.
    model_out : path, optional
        Destination of the ``fdi_model`` set (see the module docstring).
    verbose : bool
        Print the report of :func:`report`.
    lags : int
        Dynamic PCA lags (0: the paper).
    threshold : {"chi2", "empirical"}
        How the limits are set (module docstring).
    holdout : int
        Held-out laps for the empirical threshold.
    holdoff : float
        Start-up hold-off (s) written into the set.

    Raises
    ------
    FitError
        Bad options, or results without the sensors' channels.
    """
    from cosim.ssv import write_ssv
    skip = SKIP if skip is None else float(skip)
    _check_options(runs, alpha, dp, lags, threshold, holdout, holdoff, skip)
    out, model_out = targets(out, model_out)
    restore = _stand_in_placeholder()
    written = False
    try:
        records = record_runs(scenario, runs, stop_time=stop_time, seeds=seeds, load=load)
        windows = [measured_samples(r, skip=skip, stop=stop_time) for r in records]
        samples = np.vstack(windows)
        if samples.shape[0] - runs * lags <= N_CHANNELS * (lags + 1):
            raise FitError(f"fit-fdi: {samples.shape[0]} samples between skip={skip:g} s and "
                           f"stop_time={stop_time:g} s; lower --skip or record longer runs")
        try:
            model = pca.fit(windows, dp=dp, alpha=alpha, lags=lags)
            if threshold == "empirical":
                held = record_runs(scenario, holdout, stop_time=stop_time, load=load,
                                   seeds=[HOLDOUT_SEED_BASE + i for i in range(1, holdout + 1)])
                model = pca.calibrate(model, [measured_samples(r, skip=skip, stop=stop_time) for r in held],
                                      far=alpha)
        except ValueError as err:
            raise FitError(f"fit-fdi on {scenario}: {err}") from None
        fitted = [pca.stack((w - model.mean) / model.scale, lags) for w in windows]
        fit_rate = float(np.mean(pca.statistics(model, np.vstack(fitted))["T"] > model.T_limit))
        path = None
        if out is not None:
            path = write_ssv(out, model.to_parameters() | {"holdoff": float(holdoff)}, name="fdi_pca")
            written = True
    finally:
        restore(keep=written and out is not None and out.resolve() == (params_dir() / "fdi_pca.ssv").resolve())
    if verbose:
        report(model, fit_rate=fit_rate)
        print(f"wrote {path}" if path is not None else "fdi_pca: no --out given, parameter set not written")
    model_path = None
    if model_out is not None:
        model_path = calibrate_fdi_model_hook(records, model_out)
        if verbose and model_path is not None:
            print(f"wrote {model_path}")
    elif verbose:
        print("fdi_model not calibrated (no --model-out given)")
    return FitResult(model=model, path=path, model_path=model_path, samples=samples, fit_rate=fit_rate)


def _stand_in_placeholder():
    """Make sure the canonical fdi_pca set exists in the current format while recording.

    A scenario that binds ``build/params/fdi_pca.ssv`` asks the artefact hook
    for it when it is missing, and the hook runs this fitting: without a file
    in place, fitting on such a scenario would recurse; a set written before
    the block gained its current parameters (no ``T1_threshold``) would not
    load at all. Returns ``restore(keep)``: with ``keep`` false it puts back
    what was there before (nothing, or the old file).
    """
    from cosim.errors import CosimError
    from cosim.ssv import read_ssv, write_ssv
    target = params_dir() / "fdi_pca.ssv"
    try:
        if "T1_threshold" in read_ssv(target):
            return lambda keep: None
        before = target.read_bytes()
    except CosimError:
        before = None
    write_ssv(target, pca.placeholder_model().to_parameters(), name="fdi_pca placeholder")

    def restore(keep: bool) -> None:
        if keep:
            return
        if before is None:
            target.unlink(missing_ok=True)
        else:
            target.write_bytes(before)
    return restore


def register(subparsers) -> None:
    """Add ``fit-fdi [--out FILE.ssv] [--model-out FILE.ssv] [--runs N] [--alpha A] [--dp N] ...``."""
    p = subparsers.add_parser(
        "fit-fdi", help="fit the PCA detector (and calibrate fdi_model) on fault-free runs; writes SSP "
                        "parameter sets",
        description="Fit fdi_pca (the paper's PCA parity space; --lags for dynamic PCA, --threshold "
                    "empirical for limits fitted on held-out laps) and calibrate fdi_model on fault-free "
                    "laps. Without --out and --model-out it writes params/fdi_pca.ssv and params/fdi_model.ssv "
                    "of the build root (armcosim where), the sets the shipped scenarios bind; with either, "
                    "exactly the files named.")
    p.add_argument("--out", default=None, type=OutputFile(*SSV, what="parameter set"), metavar="FILE.ssv",
                   help="fdi_pca parameter set (default, when --model-out is not given either: "
                        "params/fdi_pca.ssv of the build root)")
    p.add_argument("--model-out", default=None, type=OutputFile(*SSV, what="parameter set"), metavar="FILE.ssv",
                   help="fdi_model parameter set (default, when --out is not given either: "
                        "params/fdi_model.ssv of the build root)")
    p.add_argument("--runs", type=int, default=5, help="fault-free laps, one noise seed each (default 5)")
    p.add_argument("--alpha", type=float, default=pca.ALPHA_DEFAULT,
                   help="significance level; with --threshold empirical the target false-alarm rate "
                        "(default 0.1)")
    p.add_argument("--dp", type=int, default=pca.DP_DEFAULT, help="kept principal components (default 3)")
    p.add_argument("--lags", type=int, default=0,
                   help=f"dynamic PCA lags 0..{pca.LAGS_MAX} (default 0: the paper's static PCA)")
    p.add_argument("--threshold", choices=THRESHOLDS, default="chi2",
                   help="chi2: limits at level alpha (the paper, default); empirical: 1 - alpha quantiles "
                        "on held-out fault-free laps")
    p.add_argument("--holdout", type=int, default=5,
                   help="held-out laps for --threshold empirical (default 5; aim for holdout x 578 x "
                        "alpha >= 20)")
    p.add_argument("--holdoff", type=float, default=0.0,
                   help="start-up hold-off written into the set: no alarm before this time, s (default 0)")
    p.add_argument("--scenario", default="fdi_paper", help="scenario with a sensors component (default fdi_paper)")
    p.add_argument("--skip", type=float, default=SKIP,
                   help=f"leave out the start-up transient before this time, s (default {SKIP})")
    p.set_defaults(func=_main)


def _main(args) -> int:
    fit_fdi(out=args.out, runs=args.runs, alpha=args.alpha, dp=args.dp, scenario=args.scenario,
            skip=args.skip, model_out=args.model_out, lags=args.lags, threshold=args.threshold,
            holdout=args.holdout, holdoff=args.holdoff)
    return 0
