"""``armcosim reproduce``: the paper end to end, table and figures.

:func:`reproduce` builds the FMUs that are missing (:func:`workflows.artifacts.ensure_fmus`),
trains the nn controller offline (:func:`workflows.train.train`), fits the
detectors (:func:`workflows.fit_fdi.fit_fdi`), runs every paper scenario
through :mod:`cosim` and writes to the output directory:

* ``table.md``, ``table.csv``: per scenario the final error ``qd - q`` (deg)
  at the last sample of the lap, RMS and max ``|e|`` after the transient,
  beside the paper's numbers, with a verdict, and the paper's claims about
  its controllers, each yes or no with the numbers (definitions in
  :mod:`workflows.paper_table`); ``sensitivity.csv``: the same controllers
  with the nn scenario's disturbance ``d = [1, 1]`` N.m;
* the figures of :data:`workflows.figures.FIGURES`;
* ``report.md`` tying them together (:mod:`workflows.paper_report`).

The fitted parameter sets go where the shipped scenarios read them
(the build root's ``params/``, :mod:`cosim.locations`), so ``armcosim run nn`` afterwards uses them.
"""
from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from cosim.locations import using_build_root
from cosim.outputs import OutputDir, ensure_dir
from models.channels import LAP
from workflows.errors import EvaluateError, ReproduceError
from workflows import figures, paper_table
from workflows.paths import params_dir, results_dir

#: Name of the default output directory under the results root (:func:`cosim.locations.results_dir`).
DEFAULT_OUT = "paper"
#: Stop time of a ``--quick`` run (s).
QUICK_STOP = 2.0
#: Controller scenarios, in the paper's order.
CONTROLLERS = ("pd", "ct_exact", "ct_mismatch", "adaptive", "nn")
#: FDI scenarios.
FDI = ("fdi_paper", "fdi_model", "fdi_closed_loop")
#: Name of the fdi_closed_loop variant with the controller fed by raw ``z`` (fdi.accommodate false).
RAW = "fdi_closed_loop/raw_z"
#: The nn scenario's disturbance, applied to the other controllers in the sensitivity runs.
DISTURBANCE = {"plant.d[1]": 1.0, "plant.d[2]": 1.0}
#: Diagnostic runs that test the explanations in docs/REPRODUCTION.md:
#: label -> (scenario, values set (the key ``algorithm`` picks the master algorithm), what it shows).
DIAGNOSTICS = {
    "ct_exact, Jacobi": ("ct_exact", {"algorithm": "jacobi"},
                         "the exact model with one more communication step of delay (Jacobi): the "
                         "residual error of ct_exact comes from the 1 ms hold of the torque"),
    "nn, Gamma = 0": ("nn", {f"controller.Gamma[{i}]": 0.0 for i in range(1, 6)},
                      "the offline-trained network alone (no online adaptation) under d = [1, 1] N.m: "
                      "steady error about d / (K Lambda)"),
    "adaptive, Gamma = 0": ("adaptive", {f"controller.Gamma[{i}]": 0.0 for i in range(1, 6)},
                            "the wrong initial model (m1 = 0.8, m2 = 0.4) without adaptation"),
    "fdi_closed_loop, no faults": ("fdi_closed_loop", {f"sensors.fault[{i}].sensor": 0 for i in range(1, 5)},
                                   "the accommodated loop without any fault: does accommodation "
                                   "alone (false alarms, start-up transient) keep it stable?"),
}
#: Significance levels the PCA detector is evaluated at (paper: 0.1).
ALPHAS = (0.1, 0.01)


@dataclass
class Run:
    """One simulation: its results (partial if it failed) and what was set.

    Attributes
    ----------
    name : str
    results : results object or None
    error : str or None
        The one-line error of a failed run.
    sets : list of str
        What the scenario file sets, then what :func:`reproduce` set on top.
    seconds : float
    """

    name: str
    results: object = None
    error: str | None = None
    sets: list = field(default_factory=list)
    seconds: float = 0.0


def _say(msg: str) -> None:
    print(f"[reproduce] {msg}", file=sys.stderr, flush=True)


def simulate(name: str, stop_time: float, *, system=None, sets: dict | None = None,
             extra: list | None = None, label: str | None = None,
             algorithm: str = "gauss-seidel") -> Run:
    """Run a shipped scenario (or a prepared ``system``) and never raise on a model failure.

    Parameters
    ----------
    name : str
        Shipped scenario name (loaded with :func:`cosim.load` unless ``system`` is given).
    stop_time : float
    system : cosim.System, optional
    sets : dict, optional
        ``component.variable -> value`` applied with ``System.set``.
    extra : list of str, optional
        What else was changed (for the report).
    label : str, optional
        Run name (default ``name``).
    algorithm : str
        Master algorithm (``gauss-seidel``, the scenarios' default, or ``jacobi``).
    """
    import cosim
    from cosim.errors import CosimError

    label = label or name
    t0 = time.perf_counter()
    described = list(cosim.describe(name).sets) if system is None else list(system.description.sets)
    run = Run(label, sets=described + [f"{k} = {v:.10g}" for k, v in (sets or {}).items()] + list(extra or [])
              + ([f"master algorithm: {algorithm}"] if algorithm != "gauss-seidel" else []))
    _say(f"running {label} to t = {stop_time:g} s")
    try:
        system = system if system is not None else cosim.load(name)
        for k, v in (sets or {}).items():
            system.set(k, v)
        run.results = system.simulate(stop_time=stop_time, algorithm=algorithm, progress=False,
                                      timing=False)
    except CosimError as err:
        run.results = getattr(err, "partial", None)
        run.error = str(err).splitlines()[0]
        _say(f"  {label} FAILED: {run.error}")
    run.seconds = time.perf_counter() - t0
    return run


# ------------------------------------------------------------------ steps
def _train():
    """Run the offline RLS training (:func:`workflows.train.train`); return ``(summary, TrainResult)``."""
    from workflows.train import train
    _say("training the nn controller (offline RLS, workflows.train)")
    result = train(plot=None)
    h = result.history
    summary = {"random start theta": result.theta_start, "trained theta": result.theta,
               "true theta (never seen by the training)": result.theta_true,
               "RLS steps (samples)": len(h.residual) - 1,
               "final RMS residual (N.m)": h.final_residual,
               "steps until the residual stays below 1e-8": result.steps_to(1e-8),
               "parameter set": result.ssv}
    return summary, result


def _fit(quick: bool, stop_time: float):
    """Fit the detectors: five full laps, or with ``quick`` one run of ``stop_time``."""
    _say("fitting the detectors on fault-free runs (fit_fdi)")
    from workflows.fit_fdi import SKIP, fit_fdi
    if quick:
        return fit_fdi(runs=1, stop_time=stop_time, skip=min(SKIP, 0.25 * stop_time), verbose=False)
    return fit_fdi(verbose=False)


def _alpha_sets(fit, alpha: float) -> dict:
    """``fdi.T_threshold`` / ``fdi.Q_threshold`` of the fitted PCA model at level ``alpha``."""
    from models import pca
    m = fit.model
    return {"fdi.T_threshold": float(pca.chi2_limit(m.m - m.dp, alpha)),
            "fdi.Q_threshold": float(pca.jackson_mudholkar_limit(m.eigenvalues[m.dp:], alpha))}


def _metrics(run: Run):
    """FDI metrics of a run's ``fdi`` component, or None if the run failed."""
    from workflows.evaluate import evaluate
    if run.results is None or run.error:
        return None
    try:
        return evaluate(run.results, "fdi")
    except EvaluateError as err:
        run.error = f"evaluate: {err}"
        return None


# ------------------------------------------------------------------ main
@dataclass
class Reproduction:
    """Everything :func:`reproduce` measured (also written to ``out_dir``)."""

    out_dir: Path
    stop_time: float
    rows: list
    claims: list
    sensitivity: list
    sensitivity_claims: list
    diagnostics: list
    pd_at_stop: object
    runs: dict
    metrics: dict
    training: dict
    fit: object
    figures: dict
    seconds: float = 0.0


def reproduce(out_dir=None, stop_time: float | None = None, quick: bool = False, *,
              train: bool = True, fit: bool = True, build: bool = True) -> Reproduction:
    """Reproduce the paper: build, train, fit, run every scenario, write table, figures, report.

    Parameters
    ----------
    out_dir : path, optional
        Output directory (created); default ``results/paper`` of the checkout or the per-user
        data directory (:func:`cosim.locations.results_dir`).
    stop_time : float, optional
        Run length (s); default one lap (6.28 s), or :data:`QUICK_STOP` with ``quick``.
    quick : bool
        Shortened run for tests and CI: stop at 2 s and fit the detectors on
        one run of the same length (a full run fits on five full laps,
        whatever the stop time). Its FMUs, trained and fitted parameter sets
        go to ``out_dir/build``, so the real ones in the build root stay.
    train, fit, build : bool
        Skip the offline training / detector fitting / FMU building (then
        the existing parameter sets and FMUs are used).

    Returns
    -------
    Reproduction

    Raises
    ------
    ReproduceError
        A non-positive stop time, or an output path that is a file.
    """
    t_start = time.perf_counter()
    stop = float(stop_time) if stop_time is not None else (QUICK_STOP if quick else LAP)
    if not stop > paper_table.SAMPLE_PERIOD:
        raise ReproduceError(f"reproduce: --stop-time {stop:g} must exceed one sample "
                             f"({paper_table.SAMPLE_PERIOD:g} s); one lap is {LAP} s")
    out = Path(out_dir) if out_dir is not None else results_dir(DEFAULT_OUT)
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"reproduce: --out {out} is a file; give a directory")
    ensure_dir(out)
    with using_build_root(out / "build" if quick else None):
        return _run_all(out, stop, quick, t_start, train=train, fit=fit, build=build,
                        stop_given=stop_time is not None)


def _run_all(out: Path, stop: float, quick: bool, t_start: float, *, train: bool, fit: bool,
             build: bool, stop_given: bool) -> Reproduction:
    """The body of :func:`reproduce`, run inside the chosen build root."""
    from workflows import paper_report

    if build:
        from workflows.artifacts import ensure_fmus
        _say("building missing FMUs")
        ensure_fmus(quiet=True)
    training, trained = _train() if train else ({"note": "not retrained (--no-train): existing "
                                                           f"{params_dir() / 'nn_theta.ssv'}"}, None)
    fit_result = _fit(quick, stop) if fit else None

    runs = {n: simulate(n, stop) for n in CONTROLLERS + FDI}
    # without accommodation: the detector's zhat is then z exactly, the controller fed raw z
    runs[RAW] = simulate("fdi_closed_loop", stop, sets={"fdi.accommodate": False}, label=RAW)
    runs["fdi_paper/fault_free"] = simulate(
        "fdi_paper", stop, sets={f"sensors.fault[{i}].sensor": 0 for i in range(1, 5)},
        label="fdi_paper/fault_free")
    metrics = {"fdi_paper (fdi_pca, alpha 0.1)": _metrics(runs["fdi_paper"])}
    if fit_result is not None:
        for alpha in ALPHAS[1:]:
            label = f"fdi_paper/alpha_{alpha:g}"
            runs[label] = simulate("fdi_paper", stop, sets=_alpha_sets(fit_result, alpha), label=label,
                                   extra=[f"fdi: thresholds of the fitted model at alpha = {alpha:g}"])
            metrics[f"fdi_paper (fdi_pca, alpha {alpha:g})"] = _metrics(runs[label])
    metrics["fdi_model (fdi_model)"] = _metrics(runs["fdi_model"])
    sens_runs = {n: simulate(n, stop, sets=DISTURBANCE, label=f"{n}+d") for n in CONTROLLERS[:-1]}
    for label, (scenario, values, _) in DIAGNOSTICS.items():
        values = dict(values)
        algorithm = values.pop("algorithm", "gauss-seidel")
        runs[label] = simulate(scenario, stop, sets=values, label=label, algorithm=algorithm)

    rows = {n: _row(runs[n], stop, paper_key=n) for n in CONTROLLERS + FDI + (RAW,)}
    claims = paper_table.paper_claims({n: rows[n] for n in CONTROLLERS})
    paper_table.apply_verdicts(rows)
    sens = {n: _row(r, stop, paper_key=n) for n, r in sens_runs.items()}
    sens["nn"] = copy.copy(rows["nn"])            # nn already runs with d = [1, 1]
    sens_claims = paper_table.paper_claims(sens)
    paper_table.apply_verdicts(sens)

    # the other reading of "the last sample": the row at the stop time (the next lap's first sample)
    pd_at_stop = None
    if runs["pd"].results is not None and not runs["pd"].error:
        pd_at_stop = paper_table.tracking_row("pd at the stop time", runs["pd"].results,
                                              stop + paper_table.SAMPLE_PERIOD, paper_key="pd")
        pd_at_stop.verdict = paper_table.verdict(pd_at_stop)
    row_list = list(rows.values())
    paper_table.write_csv(row_list, out / "table.csv")
    (out / "table.md").write_text(paper_table.markdown(row_list, claims))
    diagnostics = [_row(runs[label], stop, paper_key=scenario)
                   for label, (scenario, _, _) in DIAGNOSTICS.items()]
    for row, (_, _, what) in zip(diagnostics, DIAGNOSTICS.values()):
        row.verdict = paper_table.verdict(row)
        row.note = row.note or what
    paper_table.write_csv(list(sens.values()) + diagnostics, out / "sensitivity.csv")
    print(paper_table.text(row_list, claims))

    _say("drawing figures")
    figs = _figures(out, runs, trained)
    rep = Reproduction(out_dir=out, stop_time=stop, rows=row_list, claims=claims,
                       sensitivity=list(sens.values()), sensitivity_claims=sens_claims,
                       diagnostics=diagnostics, pd_at_stop=pd_at_stop, runs=runs,
                       metrics=metrics, training=training, fit=fit_result, figures=figs)
    rep.seconds = time.perf_counter() - t_start
    paper_report.write_report(rep, out / "report.md", quick=quick, stop_given=stop_given)
    _say(f"wrote {out}/report.md, table.md, table.csv and {len(figs)} figures in {rep.seconds:.1f} s")
    return rep


def _row(run: Run, stop: float, paper_key: str):
    """The table row of a run (blank numbers and the error as note if it failed)."""
    if run.results is None:
        row = paper_table.Row(run.name, paper=paper_table.PAPER.get(paper_key))
    else:
        row = paper_table.tracking_row(run.name, run.results, stop, paper_key=paper_key)
    if run.error:
        row.note = run.error
        row.final = row.rms = row.max_abs = (float("nan"),) * 2
    return row


def _figures(out: Path, runs: dict, trained) -> dict:
    """Draw every figure of :data:`workflows.figures.FIGURES` that its runs allow; name -> path."""
    made = {}

    def res(name):
        r = runs.get(name)
        return r.results if r is not None and r.results is not None else None

    def draw(fname, fn, *args, **kw):
        if any(a is None for a in args):
            _say(f"  {fname}: skipped (a run it needs failed)")
            return
        made[fname] = fn(*args, out / fname, **kw)

    draw("fig02_path.png", figures.path_figure, res("pd"))
    if trained is not None:
        from workflows.train import plot_convergence
        made["fig03_rls.png"] = plot_convergence(trained.history, out / "fig03_rls.png",
                                                 title="offline RLS training from a random start")
    else:
        _say("  fig03_rls.png: skipped (training skipped)")
    draw("fig04_nn.png", figures.controller_figure, res("nn"), title="neural network (nn)")
    draw("fig05_pd.png", figures.controller_figure, res("pd"), title="PD", with_path=False)
    draw("fig06_ct.png", figures.pair_figure, res("ct_exact"), res("ct_mismatch"),
         titles=("computed torque, exact model", "computed torque, M x 0.4"))
    draw("fig07_adaptive.png", figures.controller_figure, res("adaptive"), title="adaptive")
    draw("fig08_normal.png", figures.sensors_figure, res("fdi_paper/fault_free"),
         title="sensor data under normal operation (fdi_pca)")
    draw("fig09_faulty.png", figures.sensors_figure, res("fdi_paper"),
         title="sensor data under faults (fdi_pca)")
    iso = {k: v for k, v in (("fdi_paper: fdi_pca, alpha 0.1", res("fdi_paper")),
                             ("fdi_paper: fdi_pca, alpha 0.01", res("fdi_paper/alpha_0.01")),
                             ("fdi_model: fdi_model", res("fdi_model"))) if v is not None}
    if iso:
        made["fig09_isolation.png"] = figures.isolation_figure(iso, out / "fig09_isolation.png")
    notes = [f"FAILED: {runs[n].error}" if n in runs and runs[n].error else None
             for n in ("fdi_closed_loop", RAW)]
    made["fig10_closed_loop.png"] = figures.closed_loop_figure(res("fdi_closed_loop"), res(RAW),
                                                               out / "fig10_closed_loop.png", notes=notes)
    return made


# ------------------------------------------------------------------ CLI
def register(subparsers) -> None:
    """Add ``reproduce [--out DIR] [--quick] [--stop-time T]``."""
    p = subparsers.add_parser(
        "reproduce", help="reproduce the paper: train, fit, run every scenario; table beside the paper's "
                          "numbers, figures, report",
        description="Build the FMUs that are missing, train the nn controller (offline RLS), fit both detectors "
                    "on fault-free laps, run every paper scenario and the diagnostic variants, and write "
                    "table.md/.csv (with the paper's claims checked, yes or no), sensitivity.csv, the paper's "
                    "figures 2-10 and report.md to DIR. The trained and fitted parameter sets go to the build "
                    "root, where the shipped scenarios read them (except with --quick). "
                    "docs/REPRODUCTION.md explains every number.")
    p.add_argument("--out", default=str(results_dir(DEFAULT_OUT)), metavar="DIR", type=OutputDir(),
                   help="output directory (default: %(default)s; see armcosim where)")
    p.add_argument("--quick", action="store_true",
                   help=f"shortened run for tests and CI (stop at {QUICK_STOP:g} s, fit on one short run; "
                        "its parameter sets go to DIR/build, the real ones stay)")
    p.add_argument("--stop-time", type=float, default=None, metavar="T",
                   help=f"run length in s (default one lap, {LAP} s)")
    p.add_argument("--no-train", action="store_true", help="use the existing params/nn_theta.ssv of the build root")
    p.add_argument("--no-fit", action="store_true", help="use the existing fitted detector parameter sets")
    p.set_defaults(func=_main)


def _main(args) -> int:
    reproduce(args.out, stop_time=args.stop_time, quick=args.quick, train=not args.no_train,
              fit=not args.no_fit)
    return 0
