"""Summary tables and figures of a campaign, from its Parquet files.

Threshold sweep (ROC)
---------------------
Both detectors alarm when ``T > T_limit`` and name ``argmax_k DF_k``
(``fdi_pca``: ``T_limit`` the chi-square quantile at ``alpha``; ``fdi_model``:
at ``alpha / 6``), so sweeping ``alpha`` is sweeping the threshold ``c`` on
the recorded per-sample ``T``: at threshold ``c`` a sample alarms when
``T > c`` and names its recorded ``isolated`` channel. ``samples.parquet``
holds ``T``, ``isolated`` and the truth of every evaluated sample, so the
whole curve comes from one campaign, with no rerun per ``alpha``; the point
at the detector's own ``T_limit`` is marked on it. Offline, the sweep is
exact for ``fdi_pca`` (memoryless). ``fdi_model`` feeds its previous
isolation back into its observers and suppresses alarms during a warm-up,
so its curve away from the nominal point is the open-loop approximation;
``sweep_mismatch`` in ``campaign.parquet`` counts the samples where the
recorded alarm differs from ``T > T_limit`` (0 after the warm-up).

"Detection at a fixed false-alarm rate" uses, per detector, the threshold
at which the pooled fault-free samples of the whole campaign alarm at the
rate ``far`` (an empirical calibration, beside the nominal ``alpha``).

Files
-----
``summary.csv`` / ``summary.md``: per detector, kind and size (noise stds),
over sensors and seeds; ``summary_by_sensor.csv``: per sensor as well;
``figures/roc.png``, ``figures/vs_size.png``, ``figures/by_sensor.png`` (per
channel, noise-std units), ``figures/by_sensor_signal.png`` (the same against
signal-std units), ``figures/delays.png``.

A run counts as *detected* when an alarm falls inside its fault episode
(:func:`workflows.evaluate.evaluate`), so a detector with a high false-alarm
rate "detects" small faults by chance, early: read ``detected`` and the
delays beside the false-alarm rate.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

SUMMARY_FIELDS = ("detector", "kind", "size_noise", "runs", "failed", "detection_rate", "false_alarm_rate",
                  "isolation_accuracy", "detected", "delay_median", "delay_p90", "detection_at_far",
                  "isolation_at_far")


class Samples:
    """The evaluated samples of a campaign, joined to their runs.

    Attributes
    ----------
    run : numpy.ndarray
        Index into ``runs`` of each sample's run.
    T, isolated, truth : numpy.ndarray
        Statistic, argmax channel, true faulty channel (0 = none).
    """

    def __init__(self, runs: list, path):
        table = pq.read_table(path, columns=["key", "T", "isolated", "truth"])
        index = {r["key"]: i for i, r in enumerate(runs)}
        keys = table.column("key").to_pylist()
        self.run = np.array([index.get(k, -1) for k in keys], dtype=int)
        self.T = table.column("T").to_numpy()
        self.isolated = table.column("isolated").to_numpy().astype(int)
        self.truth = table.column("truth").to_numpy().astype(int)

    def of(self, rows: set) -> np.ndarray:
        """Mask of the samples of the runs ``rows`` (indices)."""
        return np.isin(self.run, np.fromiter(rows, dtype=int, count=len(rows)))


def rates_at(T_free, T_faulty, thresholds) -> tuple[np.ndarray, np.ndarray]:
    """False-alarm and detection rate (``T > c``) for each threshold ``c``."""
    f, d = np.sort(np.asarray(T_free)), np.sort(np.asarray(T_faulty))
    c = np.asarray(thresholds, dtype=float)
    far = 1 - np.searchsorted(f, c, side="right") / f.size if f.size else np.full(c.shape, np.nan)
    det = 1 - np.searchsorted(d, c, side="right") / d.size if d.size else np.full(c.shape, np.nan)
    return far, det


def sweep_thresholds(T, n: int = 400) -> np.ndarray:
    """Thresholds covering every operating point of ``T`` (quantiles, plus both ends)."""
    T = np.asarray(T, dtype=float)
    T = T[np.isfinite(T)]
    if not T.size:
        return np.array([np.inf])
    q = np.unique(np.quantile(T, np.linspace(0, 1, n)))
    return np.concatenate([[q[0] - 1.0], q, [np.inf]])


def threshold_at_far(T_free, far: float) -> float:
    """The threshold at which a share ``far`` of the fault-free samples exceed it."""
    T_free = np.asarray(T_free, dtype=float)
    return float(np.quantile(T_free, 1 - far)) if T_free.size else float("nan")


def _nanmean(values):
    v = np.array([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _quantile(values, q):
    v = np.array([x for x in values if x is not None], dtype=float)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else float("nan")


def group_rows(runs: list, samples: Samples | None, by: tuple, thresholds: dict) -> list[dict]:
    """Aggregate runs over everything not in ``by`` (see :data:`SUMMARY_FIELDS`)."""
    groups = defaultdict(list)
    for i, r in enumerate(runs):
        groups[tuple(r[k] for k in by)].append(i)
    out = []
    for gkey, rows in sorted(groups.items(), key=lambda kv: tuple(str(v) if isinstance(v, str) else v
                                                                  for v in kv[0])):
        rs = [runs[i] for i in rows]
        ok = [r for r in rs if r["status"] == "ok"]
        row = dict(zip(by, gkey))
        row.update(runs=len(rs), failed=len(rs) - len(ok),
                   detection_rate=_nanmean(r["detection_rate"] for r in ok),
                   false_alarm_rate=_nanmean(r["false_alarm_rate"] for r in ok),
                   isolation_accuracy=_nanmean(r["isolation_accuracy"] for r in ok),
                   detected=_nanmean(float(bool(r["detected"])) for r in ok),
                   delay_median=_quantile((r["delay"] for r in ok), 0.5),
                   delay_p90=_quantile((r["delay"] for r in ok), 0.9),
                   detection_at_far=float("nan"), isolation_at_far=float("nan"))
        if "size_signal" not in by and "sensor" in by:
            row["size_signal"] = _nanmean(r["size_signal"] for r in rs)
        if samples is not None and ok:
            c = thresholds.get(rs[0]["detector"], float("nan"))
            m = samples.of({i for i in rows if runs[i]["status"] == "ok"}) & (samples.truth > 0)
            if m.any() and math.isfinite(c):
                hit = samples.T[m] > c
                row["detection_at_far"] = float(hit.mean())
                right = samples.isolated[m][hit] == samples.truth[m][hit]
                row["isolation_at_far"] = float(right.mean()) if right.size else float("nan")
        out.append(row)
    return out


def fixed_far_thresholds(runs: list, samples: Samples, far: float) -> dict:
    """Per detector: the threshold giving the false-alarm rate ``far`` on its pooled fault-free samples."""
    out = {}
    for det in sorted({r["detector"] for r in runs}):
        m = samples.of({i for i, r in enumerate(runs) if r["detector"] == det}) & (samples.truth == 0)
        out[det] = threshold_at_far(samples.T[m], far)
    return out


def _fmt(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _write_csv(path: Path, rows: list, fields) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in fields})
    return path


def summary_markdown(rows: list, far: float) -> str:
    """The summary as a Markdown table (rates in %, delays in ms)."""
    pct = lambda v: "n/a" if v is None or math.isnan(v) else f"{100 * v:.1f}"  # noqa: E731
    ms = lambda v: "n/a" if v is None or math.isnan(v) else f"{1000 * v:.0f}"  # noqa: E731
    head = ("| detector | kind | size (noise std) | runs | failed | detection % | false alarm % | "
            f"isolation % | detected runs % | median delay ms | detection % at FAR {100 * far:g} % | "
            f"isolation % at FAR {100 * far:g} % |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        size = "n/a" if r["kind"] == "stuck" else f"{r['size_noise']:g}"
        lines.append(f"| {r['detector']} | {r['kind']} | {size} | {r['runs']} | {r['failed']} | "
                     f"{pct(r['detection_rate'])} | {pct(r['false_alarm_rate'])} | "
                     f"{pct(r['isolation_accuracy'])} | {pct(r['detected'])} | {ms(r['delay_median'])} | "
                     f"{pct(r['detection_at_far'])} | {pct(r['isolation_at_far'])} |")
    return "\n".join(lines)


def write_report(out_dir, runs: list, samples_path, *, far: float = 0.01, figures: bool = True) -> dict:
    """Write the summary files (and figures); returns their paths by name."""
    out_dir = Path(out_dir)
    samples = Samples(runs, samples_path)
    thresholds = fixed_far_thresholds(runs, samples, far)
    coarse = group_rows(runs, samples, ("detector", "kind", "size_noise"), thresholds)
    fine = group_rows(runs, samples, ("detector", "sensor", "kind", "size_noise"), thresholds)
    paths = {"summary": _write_csv(out_dir / "summary.csv", coarse, SUMMARY_FIELDS),
             "summary_by_sensor": _write_csv(out_dir / "summary_by_sensor.csv", fine,
                                             ("detector", "sensor", "kind", "size_noise", "size_signal")
                                             + SUMMARY_FIELDS[3:])}
    md = out_dir / "summary.md"
    md.write_text(f"{summary_markdown(coarse, far)}\n\nThresholds at a false-alarm rate of {far:g} "
                  "(pooled fault-free samples): "
                  + ", ".join(f"{d} T > {c:.4g}" for d, c in thresholds.items()) + "\n")
    paths["summary_md"] = md
    if figures:
        from workflows import campaign_figures
        paths.update(campaign_figures.draw(out_dir / "figures", runs, samples, coarse, fine, far))
    return paths


def read_summary_text(out_dir) -> str:
    """The Markdown summary written by :func:`write_report`."""
    return (Path(out_dir) / "summary.md").read_text().rstrip()
