"""``report.md`` of :func:`workflows.reproduce.reproduce`: table, figures, FDI metrics, settings, commands."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from workflows import figures, paper_table


def _pct(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f} %"


def _fmt(v) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(f"{float(x):.6g}" for x in np.ravel(v)) + "]"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _command(rep, quick: bool, stop_given: bool) -> str:
    from workflows.paths import results_dir
    from workflows.reproduce import DEFAULT_OUT

    default = Path(rep.out_dir).resolve() == results_dir(DEFAULT_OUT).resolve()
    cmd = "armcosim reproduce" + ("" if default else f" --out {rep.out_dir}")
    if quick:
        cmd += " --quick"
    if stop_given:
        cmd += f" --stop-time {rep.stop_time:g}"
    return cmd


def _metrics_section(rep) -> list[str]:
    lines = ["## Fault detection and isolation (workflows.evaluate)", "",
             "Per sample at the detector's 10 ms instants; the truth is `sensors.fault_active`. "
             "False alarms after the 0.5 s start-up window; isolation accuracy is the share of alarmed faulty "
             "samples naming exactly the faulty channels; delays to the first of 3 consecutive alarmed "
             "samples (docs/FDI.md).", "",
             "| run (detector) | detection rate | false-alarm rate | isolation accuracy | episodes: "
             "detected after / isolated after |",
             "|---|---:|---:|---:|---|"]
    for label, m in rep.metrics.items():
        if m is None:
            lines.append(f"| {label} | failed | | | |")
            continue
        eps = "; ".join(f"z[{e.channel}] {'missed' if e.delay is None else f'{1000 * e.delay:.0f} ms'} / "
                        f"{'never' if e.isolation_delay is None else f'{1000 * e.isolation_delay:.0f} ms'}"
                        for e in m.episodes)
        lines.append(f"| {label} | {_pct(m.detection_rate)} | {_pct(m.false_alarm_rate)} | "
                     f"{_pct(m.isolation_accuracy)} | {eps} |")
    lines.append("")
    if rep.fit is not None:
        m = rep.fit.model
        lines += [f"fdi_pca fitted on {m.n_samples} fault-free samples: eigenvalues of the correlation "
                  f"matrix {_fmt(m.eigenvalues)}, {m.dp} components keep {100 * m.explained:.2f} % "
                  f"of the variance; T limit (chi-square({m.m - m.dp}), alpha {m.alpha:g}) "
                  f"{m.T_limit:.4g}, Q limit {m.Q_limit:.4g}. The nominal alpha is the false-alarm rate "
                  "the chi-square test promises for white Gaussian residuals; the parity residual here "
                  "is the path's curvature (docs/FDI.md), so the measured false-alarm rate "
                  "above is the one to quote.", ""]
    for label, m in rep.metrics.items():
        if m is not None:
            lines += [f"<details><summary>{label}: full metrics</summary>", "", "```", m.table(), "```",
                      "", "</details>", ""]
    return lines


def _settings_section(rep) -> list[str]:
    lines = ["## What each run set", ""]
    for name, run in rep.runs.items():
        status = f" -- **failed**: {run.error}" if run.error else f" ({run.seconds:.2f} s)"
        lines.append(f"- **{name}**{status}")
        lines += [f"  - {s}" for s in run.sets]
    return lines + [""]


def _commands_section(rep, cmd: str) -> list[str]:
    stop = rep.stop_time
    st = "" if abs(stop - paper_table.LAP) < 1e-12 else f" --stop-time {stop:g}"
    lines = ["## Commands", "", "Everything above:", "", "```", cmd, "```", "",
             "One scenario at a time (after `armcosim train` and `armcosim fit-fdi`):", "", "```"]
    for name in ("pd", "ct_exact", "ct_mismatch", "adaptive", "nn", "fdi_paper", "fdi_model",
                 "fdi_closed_loop"):
        lines.append(f"armcosim run {name}{st} --out results/runs/{name}.csv")
    lines.append(f"armcosim run pd{st} --set plant.d[1]=1 --set plant.d[2]=1 --out results/runs/pd+d.csv   "
                 "# sensitivity rows")
    alpha_run = rep.runs.get("fdi_paper/alpha_0.01")
    if alpha_run is not None:
        sets = " ".join(f"--set {s.replace(' = ', '=')}" for s in alpha_run.sets if s.startswith("fdi.")
                        and "=" in s)
        lines.append(f"armcosim run fdi_paper{st} {sets} --out results/runs/fdi_paper_alpha001.csv")
    lines.append("armcosim evaluate results/runs/fdi_paper.csv")
    lines += [f"armcosim run fdi_closed_loop{st} --set fdi.accommodate=false --out results/runs/raw_z.csv",
              "```", "",
              "(`fdi_closed_loop/raw_z`: with `accommodate` false the detector's `zhat` is `z` "
              "exactly, so the controller is fed the raw measurements.)", ""]
    return lines


def _figure_notes(rep) -> list[str]:
    """What the figures show that a reader would stop at (:mod:`workflows.figure_notes`), per figure."""
    from workflows import figure_notes as notes
    from workflows.errors import EvaluateError
    from workflows.reproduce import RAW

    def res(name):
        run = rep.runs.get(name)
        return run.results if run is not None and run.results is not None and not run.error else None

    wanted = [(notes.transient, f"fig. {fig}, {name}", (name,), {})
              for fig, name in (("4", "nn"), ("5", "pd"), ("6", "ct_exact"), ("6", "ct_mismatch"), ("7", "adaptive"))]
    wanted.append((notes.startup_alarms, "fig. 8, fdi_paper without faults (fdi_pca)", ("fdi_paper/fault_free",),
                   {"faulted": res("fdi_paper")}))
    wanted += [(notes.isolations, f"fig. 9, {label}", (name,), {}) for label, name in (
        ("fdi_paper (fdi_pca, alpha 0.1)", "fdi_paper"), ("fdi_paper (fdi_pca, alpha 0.01)", "fdi_paper/alpha_0.01"),
        ("fdi_model", "fdi_model"))]
    for name, label in (("fdi_closed_loop", "controller fed by zhat"), (RAW, "controller fed by raw z")):
        wanted += [(notes.closed_loop, f"fig. 10, {name} ({label})", (name,), {}),
                   (notes.isolations, f"fig. 10, {name}: the detector", (name,), {})]
    lines = []
    for fn, label, names, kw in wanted:
        runs = [res(n) for n in names]
        if any(r is None for r in runs):
            continue
        try:
            text = fn(label, *runs, **kw)
        except EvaluateError:            # a run without the columns the note needs
            continue
        if text:
            lines.append(f"- {text}")
    if not lines:
        return []
    return ["## What the figures show", "", "Computed from the runs above (`workflows/figure_notes.py`): what a "
            "reader of each figure would stop at, in numbers.", ""] + lines + [""]


def write_report(rep, path, *, quick: bool = False, stop_given: bool = False) -> Path:
    """Write ``report.md`` for a :class:`workflows.reproduce.Reproduction`."""
    cmd = _command(rep, quick, stop_given)
    lap = abs(rep.stop_time - paper_table.LAP) < 1e-12
    last = paper_table.last_sample_time(rep.stop_time)
    cut = paper_table.transient_cut(rep.stop_time)
    lines = ["# Reproduction of Gu, Meng & Cook (2000): motion control under sensor failure", "",
             f"Made by `{cmd}` in {rep.seconds:.1f} s; every run {rep.stop_time:g} s "
             + ("(one lap, 628 samples at 10 ms)." if lap else
                "(**shortened run**: the numbers are not comparable with the paper's lap)."), ""]
    lines += ["## Tracking error beside the paper", "",
              f"Final error `qd - q` (deg) at the last sample of the lap, t = {last:.2f} s "
              f"(sample k = {round(last / paper_table.SAMPLE_PERIOD)} of k = 0..; the paper's "
              f"n = 628 samples end at k = 627, t = 6.27 s); RMS and max |e| over the 10 ms samples "
              f"with {cut:g} s < t <= {last:.2f} s (after the transient). The paper columns are its "
              "published numbers (reference only). Verdict: `match` = within "
              f"{paper_table.MATCH_TOL} deg on both joints, `within 2x`, or `differs >2x`. "
              "docs/REPRODUCTION.md explains every row more than 2x off.", "",
              paper_table.markdown(rep.rows).rstrip(), "",
              "### The paper's claims about its controllers", "",
              "Each claim the paper makes about its controllers, checked on our rows: on the RMS of the "
              "error after the transient (norm over both joints, deg) and on the final sample (largest joint "
              f"error, deg). {paper_table.claims_summary(rep.claims)}", "",
              paper_table.claims_markdown(rep.claims).rstrip(), ""]
    if rep.pd_at_stop is not None and rep.pd_at_stop.ok:
        r = rep.pd_at_stop
        lines += [f"The other reading of the last sample, the row at the stop time t = {r.t_last:.2f} s "
                  f"(the first sample of the next lap), gives PD {r.final[0]:.4f}, {r.final[1]:.4f} deg "
                  f"against the paper's {r.paper[0]}, {r.paper[1]}: {r.verdict}.", ""]
    lines += ["### Sensitivity: every controller with the nn scenario's disturbance d = [1, 1] N.m", "",
              "The paper applied the disturbance only in the nn run as far as its text says; these "
              "runs show what the other rows would be if it had applied it to all of them "
              "(`sensitivity.csv`).", "",
              paper_table.markdown(rep.sensitivity).rstrip(), "",
              f"The claims on these runs: {paper_table.claims_summary(rep.sensitivity_claims)}", "",
              paper_table.claims_markdown(rep.sensitivity_claims).rstrip(), "",
              "### Diagnostic runs (they test the explanations in docs/REPRODUCTION.md)", "",
              paper_table.markdown(rep.diagnostics), ""]
    lines += ["## Offline RLS training of the nn controller", ""]
    lines += [f"- {k}: {_fmt(v)}" for k, v in rep.training.items()] or ["- (no summary)"]
    lines.append("")
    lines += _metrics_section(rep)
    lines += ["## Figures", ""]
    for fname, caption in figures.FIGURES.items():
        if fname in rep.figures:
            lines += [f"**{caption}**", "", f"![{caption}]({fname})", ""]
        else:
            lines += [f"**{caption}**: not drawn (a run it needs failed, see below).", ""]
    lines += _figure_notes(rep)
    failed = [r for r in rep.runs.values() if r.error]
    if failed:
        lines += ["## Failed runs", ""] + [f"- {r.name}: {r.error}" for r in failed] + [""]
    lines += _settings_section(rep)
    lines += _commands_section(rep, cmd)
    path = Path(path)
    path.write_text("\n".join(lines))
    return path
