"""Offline RLS training of the regressor controller (``armcosim train``; paper eqs. 7-9, fig. 3).

The plant FMU is driven by the exciting torque of
:func:`models.rls.excitation_torque` (PD tracking of a random joint multisine
around the hanging posture); ``q, q', q'', tau`` are recorded every
``interval`` seconds, optionally corrupted by sensor noise, turned into
regression rows ``tau = Y(q, q', q', q'') theta`` and fed to recursive least
squares from a random start. The trained theta is written as an SSP parameter
set setting ``theta0[1..5]`` of the adaptive block (the nn scenario's start),
with a plot of the convergence beside it.

Test rig, step by step (one FMU instance, fmpy's FMU2Slave)::

    at t_k = k h:  read q, q'  ->  tau = excitation(t_k, q, q')  ->  set tau
                   read q'' (the plant's feedthrough with this tau)  ->  record
                   doStep(t_k, h)                    (tau held over the step)

so every recorded row satisfies the equation of motion exactly: with
noise-free data the estimate is exact up to rounding.
"""
from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.outputs import FIGURES, SSV, OutputFile, atomic_output
from models import arm, rls
from workflows.errors import TrainError

#: Communication step of the test rig (s): the torque is held over it.
RIG_STEP = 0.01
#: Default time between recorded samples (s). Samples far enough apart are
#: far from collinear, so three of them already pin the five parameters.
DEFAULT_INTERVAL = 0.1
DEFAULT_SAMPLES = 100
#: Range of the random start estimate (each component uniform in it).
THETA_START_RANGE = (0.0, 5.0)
THETA_NAMES = [f"theta0[{i}]" for i in range(1, 6)]




@dataclass
class TrainResult:
    """What :func:`train` made.

    Attributes
    ----------
    theta : ndarray, shape (5,)
        Trained regressor parameters (written as ``theta0[1..5]``).
    theta_start : ndarray, shape (5,)
        The random start.
    theta_true : ndarray, shape (5,)
        The plant's true parameters (for reporting only; training never sees them).
    history : models.rls.RLSHistory
    data : dict of str to ndarray
        Recorded ``t`` (N,), ``q``, ``dq``, ``ddq``, ``tau`` (N, 2), after noise.
    ssv : pathlib.Path
    plot : pathlib.Path or None
    options : dict
    """

    theta: np.ndarray
    theta_start: np.ndarray
    theta_true: np.ndarray
    history: rls.RLSHistory
    data: dict
    ssv: Path
    plot: Path | None
    options: dict = field(default_factory=dict)

    def steps_to(self, tol: float = 1e-8) -> int | None:
        """Steps after which the residual stays below ``tol``."""
        return self.history.steps_to(tol)

    def __fspath__(self) -> str:
        """A result is path-like: the written ``.ssv`` (what the artefact hook expects)."""
        return str(self.ssv)


def default_out() -> Path:
    """``params/nn_theta.ssv`` of the build root (:func:`cosim.locations.build_root`)."""
    from workflows.paths import params_dir
    return params_dir() / "nn_theta.ssv"


def plant_fmu() -> Path:
    """Path of arm2dof.fmu, built (or taken from the cache) if missing."""
    from workflows.artifacts import ensure
    return Path(ensure("fmu:arm2dof"))


def record_excitation(fmu_path, samples: int = DEFAULT_SAMPLES, interval: float = DEFAULT_INTERVAL,
                      seed: int = 0, plant_values: dict | None = None):
    """Drive the plant FMU with the exciting torque and record it.

    Parameters
    ----------
    fmu_path : path
        arm2dof.fmu.
    samples : int
        Number of recorded samples.
    interval : float
        Time between samples (s); a whole multiple of :data:`RIG_STEP`.
    seed : int
        Seed of the excitation's phases.
    plant_values : dict, optional
        Start values for the plant (e.g. other masses); ``q0`` defaults to
        the hanging posture :data:`models.rls.REST`.

    Returns
    -------
    dict of str to ndarray
        ``t`` (N,), ``q``, ``dq``, ``ddq``, ``tau`` (N, 2): true signals.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    per_sample = int(round(interval / RIG_STEP))
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    values = {"q0[1]": rls.REST[0], "q0[2]": rls.REST[1], **(plant_values or {})}
    unknown = sorted(set(values) - set(vr))
    if unknown:
        raise TrainError(f"{fmu_path}: plant has no variable {', '.join(unknown)}")
    names = {k: [vr[f"{k}[{i}]"] for i in (1, 2)] for k in ("q", "dq", "ddq", "tau")}
    phases = rls.excitation_phases(seed)
    directory = extract(str(fmu_path))
    rows = {k: [] for k in ("t", "q", "dq", "ddq", "tau")}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr[k] for k in values], [float(v) for v in values.values()])
        fmu.exitInitializationMode()
        for k in range(samples * per_sample):
            t = k * RIG_STEP
            q, dq = np.array(fmu.getReal(names["q"])), np.array(fmu.getReal(names["dq"]))
            tau = rls.excitation_torque(t, q, dq, phases)
            fmu.setReal(names["tau"], list(tau))
            if k % per_sample == 0:
                rows["t"].append(t)
                rows["q"].append(q)
                rows["dq"].append(dq)
                rows["ddq"].append(np.array(fmu.getReal(names["ddq"])))
                rows["tau"].append(tau)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=RIG_STEP)
        fmu.terminate()
    finally:
        fmu.freeInstance()
        shutil.rmtree(directory, ignore_errors=True)
    return {k: np.array(v) for k, v in rows.items()}


def noise_levels(noise, option: str = "--noise") -> tuple[float, float, float]:
    """Noise std for (q, dq, ddq) from one number (all three) or three numbers.

    ``option`` is the command-line option the value came from, for the message.

    Raises
    ------
    TrainError
        For a negative or non-finite std or a count other than 1 or 3.
    """
    given = [float(v) for v in np.atleast_1d(np.asarray(noise, float))]
    if len(given) not in (1, 3) or not all(0 <= v < np.inf for v in given):
        raise TrainError(f"train: {option} {' '.join(f'{v:g}' for v in given)}: give one std >= 0 for "
                         "q, dq and ddq, or three (rad, rad/s, rad/s2)")
    return tuple(given * 3 if len(given) == 1 else given)


def _check_options(forgetting, samples, interval, seed=0):
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise TrainError(f"train: --seed {seed} must be an integer >= 0")
    if not 0 < forgetting <= 1:
        raise TrainError(f"train: --forgetting {forgetting} must lie in (0, 1]; use 1 for none")
    if samples < 3:
        raise TrainError(f"train: --samples {samples} is too few: five parameters need at least "
                         "three samples (two equations each)")
    steps = interval / RIG_STEP
    if not interval > 0 or abs(steps - round(steps)) > 1e-9:  # (nan is not > 0)
        raise TrainError(f"train: --interval {interval} must be a positive multiple of the rig step "
                         f"{RIG_STEP} s")


def _estimate(clean, sigma, forgetting, seed, p0, plant_values):
    """Noise, random start, regression and RLS on recorded data (shared by train and the sweep)."""
    start_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    data = dict(clean)
    for k, s in zip(("q", "dq", "ddq"), sigma):
        if s > 0:
            data[k] = data[k] + noise_rng.normal(0.0, s, data[k].shape)
    plant = {**arm.NOMINAL, **(plant_values or {})}
    theta_true = np.array(arm.theta(plant["m1"], plant["m2"], plant["l1"], plant["l2"]), float).ravel()
    theta_start = start_rng.uniform(*THETA_START_RANGE, 5)
    Y, tau = rls.regression_rows(data["q"], data["dq"], data["ddq"], data["tau"], plant["g"])
    history = rls.run_rls(Y, tau, theta_start, p0=p0, forgetting=forgetting, theta_true=theta_true)
    return data, theta_start, theta_true, history


def train(out=None, *, noise: float = 0.0, forgetting: float = 1.0, seed: int = 0,
          samples: int = DEFAULT_SAMPLES, interval: float = DEFAULT_INTERVAL, plot="default",
          p0: float = rls.P0_DEFAULT, fmu_path=None, plant_values: dict | None = None,
          quiet: bool = True) -> TrainResult:
    """Record excitation data from the plant FMU, run RLS, write the trained theta.

    Parameters
    ----------
    out : path, optional
        The ``.ssv`` to write (default :func:`default_out`).
    noise : float or sequence of 3 floats
        Standard deviation of Gaussian noise added to the recorded q, q', q''
        (rad, rad/s, rad/s^2): one number for all three, or one each.
    forgetting : float
        RLS forgetting factor in (0, 1]; 1 = none.
    seed : int
        Seeds the excitation phases, the random start and the noise.
    samples : int
        Number of recorded samples (RLS steps).
    interval : float
        Time between samples (s).
    plot : path, "default" or None
        Convergence plot; "default" puts ``rls_convergence.png`` beside the
        ``.ssv``, None skips it.
    p0 : float
        Initial RLS covariance scale.
    fmu_path : path, optional
        Plant FMU (default: built or found by ``workflows.artifacts.ensure``).
    plant_values : dict, optional
        Start values for the plant FMU (e.g. ``{"m2": 1.5}``).
    quiet : bool
        If False, print the convergence table and the result to stdout.

    Returns
    -------
    TrainResult

    Raises
    ------
    TrainError
        For options out of range.
    """
    from cosim.ssv import write_ssv

    sigma = noise_levels(noise)
    _check_options(forgetting, samples, interval, seed)
    out = Path(out) if out is not None else default_out()
    fmu_path = Path(fmu_path) if fmu_path is not None else plant_fmu()
    clean = record_excitation(fmu_path, samples, interval, seed, plant_values)
    data, theta_start, theta_true, history = _estimate(clean, sigma, forgetting, seed, p0, plant_values)
    theta = history.final_theta
    write_ssv(out, {n: float(v) for n, v in zip(THETA_NAMES, theta)}, name="nn_theta")
    plot_path = out.with_name("rls_convergence.png") if plot == "default" else plot
    if plot_path is not None:
        plot_path = plot_convergence(history, plot_path, title=_title(sigma, forgetting, samples, interval))
    result = TrainResult(theta, theta_start, theta_true, history, data, out, plot_path,
                         dict(noise=sigma, forgetting=forgetting, seed=seed, samples=samples,
                              interval=interval, p0=p0, fmu=str(fmu_path)))
    if not quiet:
        print(report(result))
    return result


def noise_sweep(levels, *, seeds=range(5), forgetting=(1.0,), samples: int = DEFAULT_SAMPLES,
                interval: float = DEFAULT_INTERVAL, p0: float = rls.P0_DEFAULT, fmu_path=None) -> list[dict]:
    """What sensor noise does to the trained theta: RLS over several seeds per noise level.

    The excitation is recorded once per seed; each noise level (one std for
    q, q', q'', or a triple) and forgetting factor then reuses it.

    Parameters
    ----------
    levels : sequence
        Noise levels, each as accepted by ``train(noise=...)``.
    seeds : iterable of int
        Seeds (excitation, random start and noise) averaged over.
    forgetting : sequence of float
        Forgetting factors to compare.
    samples, interval, p0, fmu_path
        As for :func:`train`.

    Returns
    -------
    list of dict
        One row per (level, forgetting): ``noise`` (the triple), ``forgetting``,
        ``error`` (mean |theta - theta_true|), ``bias`` (largest |mean error| of a
        component), ``spread`` (largest std of a component over the seeds),
        ``residual`` (mean final RMS residual, N.m), ``theta`` (mean estimate).
    """
    sigmas = [noise_levels(v, "--sweep") for v in levels]
    for lam in forgetting:
        _check_options(lam, samples, interval)
    fmu_path = Path(fmu_path) if fmu_path is not None else plant_fmu()
    recorded = {s: record_excitation(fmu_path, samples, interval, s) for s in seeds}
    rows = []
    for sigma in sigmas:
        for lam in forgetting:
            err, res = [], []
            for s, clean in recorded.items():
                _, _, true, h = _estimate(clean, sigma, lam, s, p0, None)
                err.append(h.final_theta - true)
                res.append(h.final_residual)
            err = np.array(err)
            rows.append(dict(noise=sigma, forgetting=lam, error=float(np.linalg.norm(err, axis=1).mean()),
                             bias=float(np.abs(err.mean(axis=0)).max()), spread=float(err.std(axis=0).max()),
                             residual=float(np.mean(res)), theta=true + err.mean(axis=0)))
    return rows


def sweep_table(rows) -> str:
    """The rows of :func:`noise_sweep` as a compact text table."""
    lines = [f"{'noise std (q, dq, ddq)':>26} {'lambda':>7} {'|theta-true|':>13} {'bias':>9} "
             f"{'spread':>9} {'residual':>9}  mean theta"]
    for r in rows:
        lines.append(f"{'%g, %g, %g' % r['noise']:>26} {r['forgetting']:7.3g} {r['error']:13.2e} "
                     f"{r['bias']:9.1e} {r['spread']:9.1e} {r['residual']:9.2e}  "
                     + " ".join(f"{v:.4f}" for v in r["theta"]))
    return "\n".join(lines)


def _title(sigma, forgetting, samples, interval):
    noise = "none" if not any(sigma) else ("%g" % sigma[0] if len(set(sigma)) == 1
                                           else "q %g, dq %g, ddq %g" % sigma)
    return (f"offline RLS: {samples} samples every {interval:g} s, noise std {noise}, "
            f"forgetting {forgetting:g}")


def plot_convergence(history: rls.RLSHistory, path, title: str = "") -> Path:
    """The paper's fig. 3: error per RLS step (log scale), and theta per step.

    Returns
    -------
    pathlib.Path
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    floor = 1e-17                                   # exact zeros cannot be drawn on a log axis
    steps = np.arange(len(history.residual))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.semilogy(steps[1:], np.maximum(history.error, floor), "o-", ms=3,
                 label="prediction error of the new sample |tau_k - Y_k theta_(k-1)|")
    ax1.semilogy(steps, np.maximum(history.residual, floor), "s-", ms=3,
                 label="RMS residual over all samples")
    if history.theta_error is not None:
        ax1.semilogy(steps, np.maximum(history.theta_error, floor), "^-", ms=3,
                     label="|theta_k - theta_true|")
    ax1.axhline(1e-8, color="grey", ls=":", lw=1)
    ax1.set_xlabel("RLS step (sample)")
    ax1.set_ylabel("error")
    ax1.legend(fontsize=7)
    ax1.grid(True, which="both", alpha=0.3)
    for i in range(history.theta.shape[1]):
        ax2.plot(steps, history.theta[:, i], label=f"theta[{i + 1}] = {arm.THETA_NAMES[i]}")
    ax2.set_xlabel("RLS step (sample)")
    ax2.set_ylabel("estimate")
    ax2.legend(fontsize=7)
    ax2.grid(True, alpha=0.3)
    shown = min(len(steps) - 1, 20)
    ax2.set_xlim(0, max(shown, 1))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    try:
        with atomic_output(path) as tmp:
            fig.savefig(tmp, dpi=110, format=(path.suffix[1:] or "png").lower())
    finally:
        plt.close(fig)
    return path


def report(result: TrainResult, rows: int = 10) -> str:
    """Compact convergence table and the result, as printed by ``armcosim train``."""
    h = result.history
    lines = [f"{'step':>5} {'pred. error':>12} {'residual':>12} {'|theta-true|':>13}  theta"]
    n = len(h.residual) - 1
    shown = list(range(min(rows, n) + 1)) + ([n] if n > rows else [])
    for k in shown:
        if k == n and n > rows:
            lines.append(f"{'...':>5} ({n - rows - 1} more steps)")
        err = f"{h.error[k - 1]:12.3e}" if k > 0 else f"{'':>12}"
        terr = f"{h.theta_error[k]:13.3e}" if h.theta_error is not None else f"{'':>13}"
        lines.append(f"{k:5d} {err} {h.residual[k]:12.3e} {terr}  "
                     + " ".join(f"{v:8.5f}" for v in h.theta[k]))
    steps = result.steps_to(1e-8)
    lines += [
        "",
        "theta  = [" + " ".join(f"{v:.10g}" for v in result.theta) + "]",
        "true   = [" + " ".join(f"{v:.10g}" for v in result.theta_true) + "]",
        f"residual {h.final_residual:.3e} N.m (RMS over {n} samples); "
        + (f"below 1e-8 after {steps} steps" if steps is not None else "never below 1e-8"),
        f"wrote {result.ssv}" + (f" and {result.plot}" if result.plot else ""),
    ]
    return "\n".join(lines)


def register(subparsers) -> None:
    """Add ``train [--out FILE.ssv] [--noise SIGMA] [--forgetting LAMBDA] ...``."""
    p = subparsers.add_parser(
        "train", help="offline RLS training of the regressor ('neural network') controller",
        description="Drive the plant FMU with an exciting torque, record q, dq, ddq, tau, run "
                    "recursive least squares from a random theta and write theta0[1..5] as an "
                    "SSP parameter set for the adaptive block.")
    p.add_argument("--out", metavar="FILE.ssv", default=None, type=OutputFile(*SSV, what="parameter set"),
                   help="parameter set to write (default: params/nn_theta.ssv of the build root, see armcosim where)")
    p.add_argument("--noise", metavar="SIGMA", type=float, nargs="+", default=[0.0],
                   help="std of Gaussian noise added to the recorded q, dq, ddq: one value for all "
                        "three or three values (default 0)")
    p.add_argument("--forgetting", metavar="LAMBDA", type=float, default=1.0,
                   help="RLS forgetting factor in (0, 1] (default 1: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of excitation, random start and noise")
    p.add_argument("--samples", metavar="N", type=int, default=DEFAULT_SAMPLES,
                   help=f"recorded samples = RLS steps (default {DEFAULT_SAMPLES})")
    p.add_argument("--interval", metavar="DT", type=float, default=DEFAULT_INTERVAL,
                   help=f"time between samples in s (default {DEFAULT_INTERVAL})")
    p.add_argument("--plot", metavar="FILE.png", default="default",
                   type=OutputFile(*FIGURES, what="figure", keep=("default",)),
                   help="convergence plot (default rls_convergence.png beside the .ssv)")
    p.add_argument("--no-plot", action="store_true", help="do not draw the convergence plot")
    p.add_argument("--sweep", metavar="SIGMA", type=float, nargs="+", default=None,
                   help="instead of training: print what these noise stds (on q, dq, ddq) do to the "
                        "estimate, averaged over 5 seeds, with and without the --forgetting factor")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``armcosim train`` from parsed arguments."""
    if args.sweep is not None:
        factors = sorted({1.0, args.forgetting}, reverse=True)
        print(sweep_table(noise_sweep(args.sweep, forgetting=factors, samples=args.samples,
                                      interval=args.interval)))
        return 0
    train(args.out, noise=args.noise, forgetting=args.forgetting, seed=args.seed,
          samples=args.samples, interval=args.interval, plot=None if args.no_plot else args.plot,
          quiet=False)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import argparse
    parser = argparse.ArgumentParser(prog="train")
    register(parser.add_subparsers(dest="command", required=True))
    a = parser.parse_args(["train", *sys.argv[1:]])
    sys.exit(a.func(a))
