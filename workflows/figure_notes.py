"""What the paper's figures show that a reader would stop at, as sentences computed from the runs.

``report.md`` prints these under its figures, so every oddity a figure shows
(a start-up transient that dwarfs the final error, a detector alarming with no
fault during start-up, wrong or late isolations, a closed-loop spike) is named
in words with its numbers, whatever the current blocks make of the runs.
Each function takes one run's results and returns a sentence, or None when
there is nothing to say.
"""
from __future__ import annotations

import numpy as np

from workflows import paper_table
from workflows.evaluate import STARTUP, series_of

#: The transient "dwarfs" what follows when it is this many times the error after it.
DWARFS = 4.0


def _times(t, mask, limit=3) -> str:
    """``t = 0.03, 0.21 .. 0.25 s``: the spans where ``mask`` holds (at most ``limit``)."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return ""
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts, ends = np.r_[idx[0], idx[breaks + 1]], np.r_[idx[breaks], idx[-1]]
    parts = [f"{t[a]:.2f}" if a == b else f"{t[a]:.2f} .. {t[b]:.2f}" for a, b in zip(starts, ends)]
    more = f" and {len(parts) - limit} more spans" if len(parts) > limit else ""
    return "t = " + ", ".join(parts[:limit]) + f" s{more}"


def transient(label: str, res) -> str | None:
    """The start-up transient, when it dwarfs the error after it (the figure then has a zoom inset)."""
    e = paper_table.joint_errors(res)
    t = np.asarray(res.time, float)
    cut = paper_table.transient_cut(float(t[-1]))
    after = t > cut
    if not after.any() or not np.isfinite(e).all():
        return None
    whole, late = float(np.max(np.abs(e))), float(np.max(np.abs(e[after])))
    if whole < DWARFS * late:
        return None
    i, j = np.unravel_index(np.argmax(np.abs(e)), e.shape)
    return (f"{label}: the error starts at {e[0, 0]:.3g} / {e[0, 1]:.3g} deg (q1 / q2) and peaks at "
            f"{e[i, j]:.3g} deg on q{j + 1} (t = {t[i]:.2f} s); after t = {cut:g} s it stays within "
            f"{late:.3g} deg ({whole / late:.0f}x smaller, the zoom inset), which is what the table's RMS "
            "and final columns measure.")


def startup_alarms(label: str, res, detector: str = "fdi", faulted=None) -> str | None:
    """A detector alarming from t = 0 in a fault-free run: how long, how high, and which faults of
    ``faulted`` (the same scenario with faults) start inside that window."""
    s, _ = series_of(res, detector)
    if not s.alarm.size or not s.alarm[0] or s.truth.any():
        return None
    end = int(np.argmin(s.alarm)) if not s.alarm.all() else len(s.alarm)
    t_end = float(s.t[end - 1])
    text = f"{label}: with no fault at all the detector alarms from t = 0 to {t_end:.2f} s"
    stat = f"{detector}.T"
    if stat in res.columns:
        rows = np.searchsorted(np.asarray(res.time), s.t)
        T, lim = np.asarray(res[stat])[rows], np.asarray(res[f"{detector}.T_limit"])[rows]
        text += f" (T up to {T[:end].max():.3g} against a limit of {lim[0]:.3g})"
    text += ": the start-up transient of the 95 % initial state, not a fault"
    if faulted is not None:
        f, _ = series_of(faulted, detector)
        inside = [c + 1 for c in range(f.truth.shape[1]) if (f.truth[:, c] & (f.t <= t_end)).any()]
        if inside:
            chans = ", ".join(f"z[{c}]" for c in inside)
            text += (f". The fault on {chans} starts inside that window, so its detection there is partly "
                     "the transient's (docs/FDI.md leaves the first 0.5 s out of the false-alarm rate)")
    return text + "."


def isolations(label: str, res, detector: str = "fdi", startup: float = STARTUP) -> str | None:
    """Wrong isolations during faults, and alarms naming a channel with no fault after start-up."""
    s, _ = series_of(res, detector)
    faulty = s.truth.any(axis=1)
    true_ch = np.where(faulty, s.truth.argmax(axis=1) + 1, 0)
    parts = []
    during = s.alarm & faulty
    wrong = during & (s.sensor != true_ch)
    if wrong.any():
        named = sorted({int(c) for c in s.sensor[wrong]})
        parts.append(f"{wrong.sum()} of its {during.sum()} alarmed faulty samples name another channel "
                     f"({', '.join(f'z[{c}]' for c in named)}) at {_times(s.t, wrong)}")
    missed = faulty & ~s.alarm
    if missed.any():
        chans = sorted({int(c) for c in true_ch[missed]})
        parts.append(f"it misses {missed.sum()} of {faulty.sum()} faulty samples "
                     f"({', '.join(f'z[{c}]' for c in chans)}) at {_times(s.t, missed)}")
    calm = ~faulty & (s.t >= startup)
    false = s.alarm & calm
    if false.any():
        named = np.bincount(s.sensor[false], minlength=7)
        top = int(np.argmax(named[1:]) + 1)
        parts.append(f"after start-up it alarms on {false.sum()} of {calm.sum()} fault-free samples "
                     f"({100 * false.sum() / calm.sum():.1f} %), naming z[{top}] on {named[top]} of "
                     f"them, the last at t = {s.t[np.flatnonzero(false)[-1]]:.2f} s")
    return f"{label}: " + "; ".join(parts) + "." if parts else None


def closed_loop(label: str, res, startup: float = 1.0) -> str | None:
    """A closed loop's largest error in its first ``startup`` s and after it, and whether a fault was on."""
    e = paper_table.joint_errors(res)
    t = np.asarray(res.time, float)
    if not len(t) or not np.isfinite(e).all():
        return None
    early = t < startup
    i, j = np.unravel_index(np.argmax(np.abs(np.where(early[:, None], e, 0))), e.shape)
    from workflows.figures import fault_spans
    spans = fault_spans(res)
    during = next((f"inside the fault window [{a:.2f}, {b:.2f}) s" for a, b in spans if a <= t[i] < b),
                  "with no fault active")
    late = ~early
    k, m = np.unravel_index(np.argmax(np.abs(np.where(late[:, None], e, 0))), e.shape)
    return (f"{label}: the largest error in the first {startup:g} s is {e[i, j]:.3g} deg on q{j + 1} at "
            f"t = {t[i]:.2f} s, {during}; after it, {e[k, m]:.3g} deg on q{m + 1} at t = {t[k]:.2f} s.")


__all__ = ["transient", "startup_alarms", "isolations", "closed_loop"]
