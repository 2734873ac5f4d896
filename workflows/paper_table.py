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
  is opposite.
* The paper's claims about its controllers (:data:`CLAIMS`, :func:`paper_claims`):
  each checked on our rows, yes or no with the numbers, on the RMS after the
  transient and on the final sample. No claim is "informative" or optional:
  the report and the README print every one.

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


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims about its controllers, as a rule on our rows.

    ``rule(value) -> (holds, numbers)`` takes a function giving a scenario's error
    measure (deg) and returns whether the claim holds and the numbers it compared.
    """

    key: str
    text: str
    source: str
    rows: tuple
    rule: object = field(repr=False, compare=False)


def _lt(a, b):
    return lambda v: (v(a) < v(b), f"{a} {v(a):.4g} vs {b} {v(b):.4g}")


def _gt(a, b):
    return lambda v: (v(a) > v(b), f"{a} {v(a):.4g} vs {b} {v(b):.4g}")


def _pd_worst(v):
    others = {n: v(n) for n in RANKED[1:]}
    worst = max(others, key=others.get)
    ratio = v("pd") / others[worst] if others[worst] > 0 else math.inf
    return ratio >= 10.0, f"pd {v('pd'):.4g} = {ratio:.3g} x the next worst ({worst} {others[worst]:.4g})"


def _as_good(a, b, factor=2.0):
    def rule(v):
        hi, lo = max(v(a), v(b)), min(v(a), v(b))
        ratio = hi / lo if lo > 0 else math.inf
        return ratio <= factor, f"{a} {v(a):.4g} vs {b} {v(b):.4g} ({ratio:.3g} x)"
    return rule


#: The paper's claims about its controllers (section V.C, and the order its own numbers show),
#: in the paper's order. ``source`` says where each comes from.
CLAIMS = (
    Claim("pd_worst", "PD is worst, by an order of magnitude (>= 10x every other controller)",
          f"its numbers: PD {max(map(abs, PAPER['pd'])):g} deg, every other row <= "
          f"{max(abs(x) for n in RANKED[1:] for x in PAPER[n]):g} deg", RANKED, _pd_worst),
    Claim("ct_exact_beats_pd", "computed torque with the exact model is better than PD",
          "V.C: \"better than that using a PD controller\"", ("ct_exact", "pd"), _lt("ct_exact", "pd")),
    Claim("nn_beats_ct_exact", "the proposed model (nn) is better than computed torque with the exact model",
          "V.C: \"but is not as good as the proposed model\"", ("nn", "ct_exact"), _lt("nn", "ct_exact")),
    Claim("mismatch_worse", "computed torque with the mismatched model (M x 0.4) is worse than with the exact one",
          "V.C / I: \"needs the exact model to have good performance\"", ("ct_mismatch", "ct_exact"),
          _gt("ct_mismatch", "ct_exact")),
    Claim("adaptive_beats_pd", "adaptive is better than PD", "V.C: \"better than the PD controller\"",
          ("adaptive", "pd"), _lt("adaptive", "pd")),
    Claim("adaptive_beats_ct_mismatch", "adaptive is better than computed torque with the mismatched model",
          "V.C: \"and computed torque model\"", ("adaptive", "ct_mismatch"), _lt("adaptive", "ct_mismatch")),
    Claim("adaptive_beats_ct_exact", "adaptive is better than computed torque with the exact model",
          "V.C: \"and computed torque model\"", ("adaptive", "ct_exact"), _lt("adaptive", "ct_exact")),
    Claim("adaptive_as_good_as_nn", "adaptive is as good as the proposed model (nn): within 2x of it",
          "V.C: \"as good as the proposed model\"", ("adaptive", "nn"), _as_good("adaptive", "nn")),
)


@dataclass
class ClaimResult:
    """A claim checked on our rows: on the RMS after the transient and on the final sample.

    ``holds`` / ``holds_final`` are None when a row it needs is missing or failed.
    """

    claim: Claim
    holds: bool | None
    detail: str
    holds_final: bool | None
    detail_final: str

    @property
    def key(self) -> str:
        return self.claim.key


def paper_claims(rows: dict) -> list[ClaimResult]:
    """Every claim of :data:`CLAIMS` on ``rows`` (scenario -> :class:`Row`).

    Each is decided on the RMS of the error vector after the transient
    (:attr:`Row.rms_norm`, what one final sample estimates badly) and, as the
    paper measured, on the final sample (:attr:`Row.final_norm`).
    """
    out = []
    for claim in CLAIMS:
        results = []
        for measure in ("rms_norm", "final_norm"):
            if all(rows.get(n) is not None and rows[n].ok for n in claim.rows):
                holds, detail = claim.rule(lambda n, m=measure: getattr(rows[n], m))
                results.append((bool(holds), detail))
            else:
                missing = [n for n in claim.rows if rows.get(n) is None or not rows[n].ok]
                results.append((None, f"no result for {', '.join(missing)}"))
        out.append(ClaimResult(claim, results[0][0], results[0][1], results[1][0], results[1][1]))
    return out


def claims_summary(claims: list[ClaimResult]) -> str:
    """One sentence: how many of the claims hold, and which do not (on the RMS after the transient)."""
    decided = [c for c in claims if c.holds is not None]
    failing = [c.claim.text for c in decided if not c.holds]
    head = f"{sum(c.holds for c in decided)} of {len(decided)} of the paper's claims hold"
    return head + (f"; not: {'; '.join(failing)}" if failing else "") + "."


def apply_verdicts(rows: dict) -> None:
    """Fill each row's ``verdict`` (:func:`verdict`); the claims are reported on their own."""
    for row in rows.values():
        row.verdict = verdict(row)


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


def markdown(rows, claims=None) -> str:
    """The table (and the paper's claims, :func:`claims_markdown`) as Markdown."""
    lines = ["| scenario | final e1 (deg) | final e2 (deg) | paper e1 | paper e2 | RMS e1 | RMS e2 "
             "| max e1 | max e2 | verdict |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        paper = r.paper or (None, None)
        verdict_text = r.verdict + (f" ({r.note})" if r.note else "")
        lines.append(f"| {r.scenario} | {_f(r.final[0])} | {_f(r.final[1])} | {_f(paper[0])} | "
                     f"{_f(paper[1])} | {_f(r.rms[0])} | {_f(r.rms[1])} | {_f(r.max_abs[0])} | "
                     f"{_f(r.max_abs[1])} | {verdict_text} |")
    if claims:
        lines += ["", claims_markdown(claims).rstrip("\n")]
    return "\n".join(lines) + "\n"


def claims_markdown(claims) -> str:
    """The claims as a Markdown table: the claim, yes/no on the RMS after the transient and on the
    final sample, with the numbers compared (deg)."""
    def yes(v):
        return "n/a" if v is None else ("yes" if v else "**NO**")
    lines = ["| the paper's claim | holds (RMS after the transient) | holds (final sample) | where the paper "
             "says it |", "|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.claim.text} | {yes(c.holds)}: {c.detail} | {yes(c.holds_final)}: {c.detail_final} "
                     f"| {c.claim.source} |")
    return "\n".join(lines) + "\n"


def text(rows, claims=None) -> str:
    """The table as fixed-width text for the terminal."""
    head = (f"{'scenario':<22}{'final e1':>9}{'e2':>9}  {'paper e1':>9}{'e2':>9}  {'RMS e1':>8}{'e2':>8}"
            f"  {'max e1':>8}{'e2':>8}  verdict")
    out = [head, "-" * len(head)]
    for r in rows:
        paper = r.paper or (None, None)
        out.append(f"{r.scenario:<22}{_f(r.final[0]):>9}{_f(r.final[1]):>9}  {_f(paper[0]):>9}"
                   f"{_f(paper[1]):>9}  {_f(r.rms[0]):>8}{_f(r.rms[1]):>8}  {_f(r.max_abs[0]):>8}"
                   f"{_f(r.max_abs[1]):>8}  {r.verdict}{' (' + r.note + ')' if r.note else ''}")
    for c in claims or []:
        yn = {None: "n/a", True: "yes", False: "NO"}
        out.append(f"  claim: {c.claim.text}: {yn[c.holds]} (RMS: {c.detail}); {yn[c.holds_final]} (final)")
    if claims:
        out.append(f"  {claims_summary(claims)}")
    return "\n".join(out)
