"""Tracking-error table of the paper's scenarios, beside the paper's numbers.

Definitions (also in ``docs/REPRODUCTION.md``)
-----------------------------------------------
* Error: ``e = qd - q`` in degrees (``trajectory.qd[i] - plant.q[i]``).
* Final error, "the last sample of the lap": the paper samples one lap of
  2 pi s at 10 ms, n = 628 samples ``k = 0 .. 627`` at ``t_k = k * 10 ms``,
  so its last sample is ``k = 627``, **t = 6.27 s** (the row at 6.28 s is the
  first sample of the next lap, the 629th). For a shortened run the last
  sample is the last 10 ms instant strictly before the stop time
  (:func:`last_sample_time`).
* RMS and max ``|e|`` after the transient: over the 10 ms samples with
  ``TRANSIENT < t <= t_last`` (:data:`TRANSIENT` = 1 s; for runs shorter than
  ``2 * TRANSIENT`` the cut is half the run).
* Verdict per row (:func:`verdict`): ``match`` when both joints are within
  :data:`MATCH_TOL` (0.05 deg) of the paper, ``differs >2x`` when either
  joint's magnitude is more than twice or less than half the paper's,
  ``within 2x`` otherwise; ``; sign differs`` is appended when a joint's sign
  is opposite; then the ranking checks the row takes part in
  (:func:`ranking_checks`): ``ranking ok`` or ``ranking differs`` (required
  checks), and the name of any failing informative check.

The paper's numbers (:data:`PAPER`) are reference columns only; they never
enter the measured columns.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.channels import LAP, SAMPLE_PERIOD  # noqa: F401  (LAP re-exported for the report)
from workflows.evaluate import sample_rows

#: End of the initial transient left out of RMS and max |e| (s).
TRANSIENT = 1.0
#: Agreement required for "match" (deg per joint); the PD row must meet it (docs/REPRODUCTION.md).
MATCH_TOL = 0.05

#: The paper's steady-state errors ``qd - q`` (deg) per scenario (docs/blocks.md, *Scenarios*;
#: paper section V). Reference values only.
PAPER = {
    "pd": (7.5256, 2.7662),
    "ct_exact": (-0.1913, -0.3656),
    "ct_mismatch": (-0.4831, -0.9453),
    "adaptive": (-0.1036, -0.1363),
    "nn": (-0.1600, 0.0337),
}
#: Controller scenarios that take part in the ranking, in the paper's order.
RANKED = ("pd", "ct_exact", "ct_mismatch", "adaptive", "nn")


def last_sample_time(stop_time: float, ts: float = SAMPLE_PERIOD) -> float:
    """Time of the last sample of a run: the last ``k * ts`` strictly before ``stop_time``.

    >>> round(last_sample_time(6.28), 9)
    6.27
    """
    k = math.ceil(round(stop_time / ts, 6)) - 1
    return k * ts


def transient_cut(stop_time: float) -> float:
    """Start of the evaluated window: :data:`TRANSIENT`, or half the run if that is shorter than 2 s."""
    return min(TRANSIENT, 0.5 * stop_time)


@dataclass
class Row:
    """One scenario's tracking errors (deg) and, once compared, its verdict.

    Attributes
    ----------
    scenario : str
    final, rms, max_abs : tuple of float
        Per joint: error at the last sample, RMS and max ``|e|`` after the transient.
    t_last, t_cut : float
        Time of the final sample and of the transient cut (s).
    paper : tuple of float or None
        The paper's final errors (reference).
    verdict : str
    note : str
        Why a run failed, or what the row is.
    """

    scenario: str
    final: tuple = (math.nan, math.nan)
    rms: tuple = (math.nan, math.nan)
    max_abs: tuple = (math.nan, math.nan)
    t_last: float = math.nan
    t_cut: float = math.nan
    paper: tuple | None = None
    verdict: str = ""
    note: str = ""

    @property
    def rms_norm(self) -> float:
        """RMS of the error vector over both joints (deg)."""
        return float(math.hypot(*self.rms))

    @property
    def final_norm(self) -> float:
        """Largest final error magnitude over the joints (deg)."""
        return float(max(abs(v) for v in self.final))

    @property
    def ok(self) -> bool:
        """The run produced finite numbers."""
        return all(math.isfinite(v) for v in self.final + self.rms)


def joint_errors(results, component: str = "trajectory", plant: str = "plant") -> np.ndarray:
    """``qd - q`` in degrees, shape (rows, 2), from a results object.

    Raises
    ------
    KeyError
        If the results lack ``trajectory.qd[i]`` or ``plant.q[i]``.
    """
    cols = []
    for j in (1, 2):
        qd = np.asarray(results[f"{component}.qd[{j}]"], float)
        q = np.asarray(results[f"{plant}.q[{j}]"], float)
        cols.append(np.degrees(qd - q))
    return np.column_stack(cols)


def tracking_row(scenario: str, results, stop_time: float, *, transient: float | None = None,
                 paper_key: str | None = None) -> Row:
    """Measure one run (see the module docstring for the definitions).

    Parameters
    ----------
    scenario : str
        Row name.
    results : results object
        With ``time``, ``trajectory.qd[1..2]`` and ``plant.q[1..2]``.
    stop_time : float
        The run's stop time (s); fixes the last sample.
    transient : float, optional
        Transient cut (s); default :func:`transient_cut`.
    paper_key : str, optional
        Scenario whose paper numbers are the reference (default ``scenario``).
    """
    t_last = last_sample_time(stop_time)
    cut = transient_cut(stop_time) if transient is None else float(transient)
    time = np.asarray(results.time, float)
    rows = sample_rows(time, SAMPLE_PERIOD)
    t = time[rows]
    e = joint_errors(results)[rows]
    at = np.flatnonzero(np.abs(t - t_last) <= 1e-6 * SAMPLE_PERIOD)
    window = (t > cut + 1e-9) & (t <= t_last + 1e-9)
    row = Row(scenario, t_last=t_last, t_cut=cut, paper=PAPER.get(paper_key or scenario))
    if at.size == 0 or not window.any():
        row.note = f"no sample at t = {t_last:g} s (results end at {time[-1]:g} s)"
        return row
    row.final = tuple(float(v) for v in e[at[0]])
    row.rms = tuple(float(v) for v in np.sqrt(np.mean(e[window] ** 2, axis=0)))
    row.max_abs = tuple(float(v) for v in np.max(np.abs(e[window]), axis=0))
    return row


def verdict(row: Row) -> str:
    """``match`` / ``within 2x`` / ``differs >2x`` against the paper (see the module docstring)."""
    if not row.ok:
        return "failed"
    if row.paper is None:
        return "n/a (no paper number)"
    ours, ref = np.asarray(row.final), np.asarray(row.paper)
    if np.all(np.abs(ours - ref) <= MATCH_TOL):
        out = "match"
    else:
        ratio = np.abs(ours) / np.abs(ref)
        out = "differs >2x" if np.any((ratio > 2.0) | (ratio < 0.5)) else "within 2x"
    if np.any(np.sign(ours) * np.sign(ref) < 0):
        out += "; sign differs"
    return out


@dataclass
class Check:
    """One ranking rule: its name, whether it holds, the numbers it compared, the rows involved."""

    name: str
    passed: bool
    detail: str
    rows: tuple = field(default_factory=tuple)
    required: bool = True


def ranking_checks(rows: dict, measure: str = "rms_norm") -> list[Check]:
    """The paper's ranking as checks on ``measure`` (``rms_norm`` or ``final_norm``).

    1. PD worst by an order of magnitude: PD >= 10 x every other controller.
    2. Model mismatch worse than the exact model: ct_mismatch > ct_exact.
    3. Adaptive and nn better than the controllers without an exact model (pd, ct_mismatch).
    4. Adaptive and nn better than ct_exact too (the paper's order; an exact
       computed-torque controller has zero error unless disturbed, so this one
       is reported, not required).

    Rows missing from ``rows`` or failed leave their checks out.
    """
    def val(name):
        r = rows.get(name)
        return getattr(r, measure) if r is not None and r.ok else None

    checks = []
    pd = val("pd")
    others = {n: val(n) for n in RANKED[1:] if val(n) is not None}
    if pd is not None and others:
        worst = max(others, key=others.get)
        ratio = pd / others[worst] if others[worst] > 0 else math.inf
        checks.append(Check("PD worst by >= 10x", ratio >= 10.0,
                            f"pd {pd:.4g} deg = {ratio:.3g} x the next worst ({worst} {others[worst]:.4g})",
                            ("pd",) + tuple(others)))
    if val("ct_exact") is not None and val("ct_mismatch") is not None:
        checks.append(Check("ct_mismatch worse than ct_exact", val("ct_mismatch") > val("ct_exact"),
                            f"ct_mismatch {val('ct_mismatch'):.4g} vs ct_exact {val('ct_exact'):.4g}",
                            ("ct_exact", "ct_mismatch")))
    for best in ("adaptive", "nn"):
        if val(best) is None:
            continue
        rivals = [n for n in ("pd", "ct_mismatch") if val(n) is not None]
        if rivals:
            checks.append(Check(f"{best} better than {' and '.join(rivals)}",
                                all(val(best) < val(n) for n in rivals),
                                f"{best} {val(best):.4g} vs " + ", ".join(f"{n} {val(n):.4g}" for n in rivals),
                                (best,) + tuple(rivals)))
        if val("ct_exact") is not None:
            checks.append(Check(f"{best} better than ct_exact", val(best) < val("ct_exact"),
                                f"{best} {val(best):.4g} vs ct_exact {val('ct_exact'):.4g}",
                                (best, "ct_exact"), required=False))
    return checks


def apply_verdicts(rows: dict, checks: list[Check]) -> None:
    """Fill each row's ``verdict``: :func:`verdict` plus ``ranking ok`` / ``ranking differs``.

    Only required checks decide ``ranking ok``; a failing informative check
    (adaptive/nn vs ct_exact) is named after it.
    """
    for name, row in rows.items():
        v = verdict(row)
        required = [c for c in checks if name in c.rows and c.required]
        informative = [c.name for c in checks if name in c.rows and not c.required and not c.passed]
        if required and row.ok:
            v += "; ranking ok" if all(c.passed for c in required) else "; ranking differs"
        if informative and row.ok:
            v += " (informative check fails: " + ", ".join(informative) + ")"
        row.verdict = v


# ------------------------------------------------------------------ output
COLUMNS = ["scenario", "final_e1_deg", "final_e2_deg", "paper_e1_deg", "paper_e2_deg",
           "rms_e1_deg", "rms_e2_deg", "max_e1_deg", "max_e2_deg", "t_last_s", "t_cut_s",
           "verdict", "note"]


def _record(row: Row) -> list:
    paper = row.paper or ("", "")
    return [row.scenario, *row.final, *paper, *row.rms, *row.max_abs, row.t_last, row.t_cut,
            row.verdict, row.note]


def write_csv(rows, path) -> Path:
    """Write the table as CSV (:data:`COLUMNS`; empty paper cells where the paper has no number)."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow(["" if isinstance(v, float) and math.isnan(v) else v for v in _record(row)])
    return path


def _f(v, digits=4):
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def markdown(rows, checks=None) -> str:
    """The table (and the ranking checks) as Markdown."""
    lines = ["| scenario | final e1 (deg) | final e2 (deg) | paper e1 | paper e2 | RMS e1 | RMS e2 "
             "| max e1 | max e2 | verdict |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        paper = r.paper or (None, None)
        verdict_text = r.verdict + (f" ({r.note})" if r.note else "")
        lines.append(f"| {r.scenario} | {_f(r.final[0])} | {_f(r.final[1])} | {_f(paper[0])} | "
                     f"{_f(paper[1])} | {_f(r.rms[0])} | {_f(r.rms[1])} | {_f(r.max_abs[0])} | "
                     f"{_f(r.max_abs[1])} | {verdict_text} |")
    if checks:
        lines += ["", "| ranking check | holds | numbers |", "|---|---|---|"]
        for c in checks:
            tag = ("yes" if c.passed else "NO") + ("" if c.required else " (informative)")
            lines.append(f"| {c.name} | {tag} | {c.detail} |")
    return "\n".join(lines) + "\n"


def text(rows, checks=None) -> str:
    """The table as fixed-width text for the terminal."""
    head = (f"{'scenario':<22}{'final e1':>9}{'e2':>9}  {'paper e1':>9}{'e2':>9}  {'RMS e1':>8}{'e2':>8}"
            f"  {'max e1':>8}{'e2':>8}  verdict")
    out = [head, "-" * len(head)]
    for r in rows:
        paper = r.paper or (None, None)
        out.append(f"{r.scenario:<22}{_f(r.final[0]):>9}{_f(r.final[1]):>9}  {_f(paper[0]):>9}"
                   f"{_f(paper[1]):>9}  {_f(r.rms[0]):>8}{_f(r.rms[1]):>8}  {_f(r.max_abs[0]):>8}"
                   f"{_f(r.max_abs[1]):>8}  {r.verdict}{' (' + r.note + ')' if r.note else ''}")
    for c in checks or []:
        out.append(f"  ranking: {c.name}: {'yes' if c.passed else 'NO'}"
                   f"{'' if c.required else ' (informative)'} -- {c.detail}")
    return "\n".join(out)
