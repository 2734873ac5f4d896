"""Headline figures of a run in any engine, for comparing engines (interop tests, benchmark).

A run from another engine (:func:`cosim.foreign.run`) has no row at the start
time; :func:`engine_rows` gives ours the same rows, so that both sides'
figures are computed on identical samples.
"""
from __future__ import annotations

from cosim.observers import Results
from workflows.evaluate import evaluate
from workflows.paper_table import tracking_row

#: Keys of :func:`headline`: tracking errors (deg) and, with a detector, detection rates.
TRACKING = ("final e1", "final e2", "rms e1", "rms e2")
DETECTION = ("detection", "false alarms", "isolation")


def engine_rows(res: Results) -> Results:
    """Our results without the row at the start time (the engines' rows: ``t = h .. n h``)."""
    return Results(res.time[1:], res.data[1:], res.columns, res.types)


def headline(res: Results, stop: float) -> dict:
    """A scenario's headline figures.

    Parameters
    ----------
    res : Results
        With ``trajectory.qd[i]``, ``plant.q[i]`` and, if there is a detector,
        ``fdi.alarm``, ``fdi.sensor``, ``sensors.fault_active[k]``.
    stop : float
        The run's stop time (fixes the last sample).

    Returns
    -------
    dict
        :data:`TRACKING` keys: ``qd - q`` (deg) at the last sample and its RMS
        after the transient (:func:`workflows.paper_table.tracking_row`); with a
        detector also :data:`DETECTION` keys (rates in 0..1, :func:`workflows.evaluate.evaluate`).
    """
    row = tracking_row("run", res, stop)
    out = dict(zip(TRACKING, (*row.final, *row.rms)))
    if "fdi.alarm" in res.columns:
        m = evaluate(res)
        out.update(zip(DETECTION, (m.detection_rate, m.false_alarm_rate, m.isolation_accuracy)))
    return out
