"""Detection metrics of an FDI run: ``evaluate(results) -> Metrics``, ``armcosim evaluate``.

The truth comes from the run itself: ``sensors.fault_active[1..6]``. The
detector's ``<detector>.alarm`` and ``<detector>.sensor`` are compared with it
at the detector's sample instants only (rows at ``k * 10 ms``; the first row
of a repeated time), so a results file recorded at 1 ms counts each sample
once.

Per sample
----------
* detection rate: share of faulty samples (any channel faulty) with an alarm;
* false-alarm rate: share of fault-free samples with an alarm;
* isolation accuracy: share of alarmed faulty samples whose ``sensor`` is a
  faulty channel;
* confusion matrix (7 x 7): rows the true channel (0 = none), columns the
  named one (0 = no alarm); samples with several faulty channels at once are
  left out of it and counted in :attr:`Metrics.multi_fault_samples`.

Per fault episode (a maximal run of samples with one channel faulty)
---------------------------------------------------------------------
* detection delay: time from the episode's first sample to its first alarm;
* isolation delay: the same to the first alarm naming that channel;
  ``None`` when it never happens within the episode.
"""
from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Sample period of the sensors and detectors (s).
SAMPLE_PERIOD = 0.01
CHANNELS = 6


class EvaluateError(ValueError):
    """The results cannot be evaluated (missing file or columns); the message says why."""


def sample_rows(time, ts: float = SAMPLE_PERIOD) -> np.ndarray:
    """Indices of the rows recorded at sample instants ``k * ts`` (first one if repeated)."""
    time = np.asarray(time, dtype=float)
    k = np.round(time / ts)
    idx = np.flatnonzero(np.abs(time - k * ts) <= 1e-6 * ts)
    _, first = np.unique(k[idx], return_index=True)
    return idx[first]


class CsvResults:
    """A results CSV (first column ``time``) with the interface of a results object.

    Attributes
    ----------
    time : numpy.ndarray
    columns : list of str
    """

    def __init__(self, path):
        self.path = Path(path)
        try:
            with open(self.path, newline="") as fh:
                rows = list(csv.reader(fh))
        except FileNotFoundError:
            raise EvaluateError(f"{self.path}: results file not found") from None
        if not rows or not rows[0] or rows[0][0].strip() != "time":
            raise EvaluateError(f"{self.path}: not a results CSV (the first column must be 'time')")
        self.columns = [c.strip() for c in rows[0]]
        try:
            data = np.array([[_number(v) for v in row] for row in rows[1:] if row], dtype=float)
        except ValueError as err:
            raise EvaluateError(f"{self.path}: {err}") from None
        self._data = data.reshape(-1, len(self.columns))
        self.time = self._data[:, 0]

    def __getitem__(self, name):
        try:
            return self._data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(name) from None


def _number(text: str) -> float:
    t = text.strip().lower()
    if t in ("true", "false"):
        return 1.0 if t == "true" else 0.0
    try:
        return float(t)
    except ValueError:
        raise ValueError(f"value {text!r} is not a number") from None


@dataclass(frozen=True)
class Episode:
    """One fault episode on one channel."""

    channel: int
    t_on: float
    t_off: float          # time of the first sample after the episode (or the last sample + Ts)
    samples: int
    delay: float | None
    isolation_delay: float | None

    @property
    def detected(self) -> bool:
        return self.delay is not None


@dataclass
class Metrics:
    """Per-sample and per-episode detection metrics (see the module docstring)."""

    detector: str
    n_samples: int
    n_faulty: int
    n_fault_free: int
    detection_rate: float
    false_alarm_rate: float
    isolation_accuracy: float
    confusion: np.ndarray
    detection_rate_by_channel: dict = field(default_factory=dict)
    episodes: list = field(default_factory=list)
    multi_fault_samples: int = 0

    @property
    def labels(self) -> list[str]:
        """Row and column labels of :attr:`confusion`."""
        return ["none"] + [f"z[{i}]" for i in range(1, CHANNELS + 1)]

    def to_dict(self) -> dict:
        """Plain values (for tables, JSON, campaign frames)."""
        return {"detector": self.detector, "n_samples": self.n_samples, "n_faulty": self.n_faulty,
                "n_fault_free": self.n_fault_free, "detection_rate": self.detection_rate,
                "false_alarm_rate": self.false_alarm_rate,
                "isolation_accuracy": self.isolation_accuracy,
                "confusion": self.confusion.tolist(),
                "detection_rate_by_channel": dict(self.detection_rate_by_channel),
                "multi_fault_samples": self.multi_fault_samples,
                "episodes": [vars(e) | {"detected": e.detected} for e in self.episodes]}

    def table(self) -> str:
        """A human-readable report."""
        pct = lambda v: "   n/a" if math.isnan(v) else f"{100 * v:6.2f} %"  # noqa: E731
        lines = [f"detector {self.detector}: {self.n_samples} samples, {self.n_faulty} faulty, "
                 f"{self.n_fault_free} fault-free",
                 f"  detection rate      {pct(self.detection_rate)}",
                 f"  false-alarm rate    {pct(self.false_alarm_rate)}",
                 f"  isolation accuracy  {pct(self.isolation_accuracy)}"]
        for c, r in sorted(self.detection_rate_by_channel.items()):
            lines.append(f"  detection rate z[{c}] {pct(r)}")
        lines.append("confusion (rows: true channel, columns: named channel)")
        lines.append("          " + "".join(f"{lab:>7}" for lab in self.labels))
        for lab, row in zip(self.labels, self.confusion):
            lines.append(f"  {lab:>7} " + "".join(f"{int(v):7d}" for v in row))
        if self.multi_fault_samples:
            lines.append(f"  ({self.multi_fault_samples} samples with several faulty channels left out)")
        if self.episodes:
            lines.append("episodes")
            for e in self.episodes:
                d = "missed" if e.delay is None else f"{1000 * e.delay:.0f} ms"
                i = "never" if e.isolation_delay is None else f"{1000 * e.isolation_delay:.0f} ms"
                lines.append(f"  z[{e.channel}] {e.t_on:7.3f}-{e.t_off:7.3f} s ({e.samples} samples): "
                             f"detected after {d}, isolated after {i}")
        return "\n".join(lines)


def _column(results, name, origin):
    try:
        return np.asarray(results[name], dtype=float)
    except KeyError:
        raise EvaluateError(f"{origin}: no column {name!r}; record it (component and variable "
                            "names as in the scenario), or name the detector with --detector") from None


def _rate(hits, total):
    return float(hits) / total if total else float("nan")


def _episodes(t, truth, alarm, named, ts):
    out = []
    for c in range(CHANNELS):
        on = truth[:, c]
        edges = np.diff(np.concatenate([[0], on.astype(int), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            hit = np.flatnonzero(alarm[a:b])
            iso = np.flatnonzero(alarm[a:b] & (named[a:b] == c + 1))
            t_end = t[b] if b < len(t) else t[b - 1] + ts
            out.append(Episode(channel=c + 1, t_on=float(t[a]), t_off=float(t_end), samples=int(b - a),
                               delay=float(t[a + hit[0]] - t[a]) if hit.size else None,
                               isolation_delay=float(t[a + iso[0]] - t[a]) if iso.size else None))
    return sorted(out, key=lambda e: (e.t_on, e.channel))


def evaluate(results, detector: str = "fdi", *, truth: str = "sensors",
             ts: float = SAMPLE_PERIOD) -> Metrics:
    """Detection metrics of one run.

    Parameters
    ----------
    results : results object or path
        Anything with ``time``, ``columns`` and ``results[name]`` (the master's
        results), or the path of a results CSV.
    detector : str
        Component name of the detector (its ``alarm`` and ``sensor`` are read).
    truth : str
        Component name of the sensors (its ``fault_active[1..6]`` are the truth).
    ts : float
        Sample period of the detector (s).

    Returns
    -------
    Metrics

    Raises
    ------
    EvaluateError
        Missing file or columns, or a ``sensor`` value outside 0..6.
    """
    if isinstance(results, (str, Path)):
        results = CsvResults(results)
    origin = str(getattr(results, "path", "results"))
    rows = sample_rows(results.time, ts)
    if rows.size == 0:
        raise EvaluateError(f"{origin}: no rows at the sample instants k * {ts:g} s")
    t = np.asarray(results.time, dtype=float)[rows]
    truth_m = np.column_stack([_column(results, f"{truth}.fault_active[{i}]", origin)[rows] > 0.5
                               for i in range(1, CHANNELS + 1)])
    alarm = _column(results, f"{detector}.alarm", origin)[rows] > 0.5
    sensor = np.rint(_column(results, f"{detector}.sensor", origin)[rows]).astype(int)
    bad = np.flatnonzero((sensor < 0) | (sensor > CHANNELS))
    if bad.size:
        raise EvaluateError(f"{origin}: {detector}.sensor = {sensor[bad[0]]} at t = {t[bad[0]]:g} s "
                            f"is not a channel 0..{CHANNELS}")
    named = np.where(alarm, sensor, 0)
    faulty = truth_m.any(axis=1)
    n_active = truth_m.sum(axis=1)
    right = np.zeros(len(t), bool)
    right[named > 0] = truth_m[np.flatnonzero(named > 0), named[named > 0] - 1]
    confusion = np.zeros((CHANNELS + 1, CHANNELS + 1), dtype=int)
    single = n_active <= 1
    true_label = np.where(faulty, truth_m.argmax(axis=1) + 1, 0)
    np.add.at(confusion, (true_label[single], named[single]), 1)
    by_channel = {c + 1: _rate((alarm & truth_m[:, c]).sum(), truth_m[:, c].sum())
                  for c in range(CHANNELS) if truth_m[:, c].any()}
    return Metrics(
        detector=detector, n_samples=len(t), n_faulty=int(faulty.sum()),
        n_fault_free=int((~faulty).sum()),
        detection_rate=_rate((alarm & faulty).sum(), faulty.sum()),
        false_alarm_rate=_rate((alarm & ~faulty).sum(), (~faulty).sum()),
        isolation_accuracy=_rate((alarm & faulty & right).sum(), (alarm & faulty).sum()),
        confusion=confusion, detection_rate_by_channel=by_channel,
        episodes=_episodes(t, truth_m, alarm, named, ts),
        multi_fault_samples=int((~single).sum()))


def register(subparsers) -> None:
    """Add ``evaluate RESULTS.csv [--detector fdi]``."""
    p = subparsers.add_parser("evaluate", help="detection, false-alarm and isolation rates, confusion "
                                               "matrix and delays of a recorded FDI run")
    p.add_argument("results", metavar="RESULTS.csv")
    p.add_argument("--detector", default="fdi", help="detector component (default fdi)")
    p.add_argument("--truth", default="sensors", help="sensors component carrying fault_active (default sensors)")
    p.set_defaults(func=_main)


def _main(args) -> int:
    try:
        metrics = evaluate(args.results, args.detector, truth=args.truth)
    except EvaluateError as err:                # one line, no traceback (CONVENTIONS.md)
        print(f"armcosim: error: {err}", file=sys.stderr)
        return 1
    print(metrics.table())
    return 0
