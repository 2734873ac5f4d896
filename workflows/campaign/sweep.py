"""The offline threshold sweep of a campaign: per-sample statistics joined to their runs.

Both detectors alarm when ``T > T_limit`` and name ``argmax_k DF_k``
(``fdi_pca``: ``T_limit`` the chi-square quantile at ``alpha``, or a fitted
quantile; ``fdi_model``: at ``alpha / 6``), so sweeping ``alpha`` is sweeping
the threshold ``c`` on the recorded per-sample ``T``: at threshold ``c`` a
sample alarms when ``T > c`` and names its recorded ``isolated`` channel.
``samples.parquet`` holds ``T``, ``isolated`` and the truth of every sample,
so a whole ROC curve comes from one campaign, with no rerun per ``alpha``.
The sweep is exact for a memoryless detector (``fdi_pca`` with its default
settings); one with memory (``fdi_model``, or ``fdi_pca`` with lags,
hold-off or accommodation feeding a closed loop) feeds its past decisions
back, so its curve away from its own threshold is the open-loop
approximation; ``sweep_mismatch`` in ``campaign.parquet`` counts the samples
where the recorded alarm differs from ``T > T_limit``.

False alarms of the sweep are counted on the fault-free samples *after the
start-up window* of their run, as :mod:`workflows.evaluate` counts them.
"""
from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq


class Samples:
    """The evaluated samples of a campaign, joined to their runs.

    Attributes
    ----------
    run : numpy.ndarray
        Index into ``runs`` of each sample's run (-1: a run not in ``runs``).
    t, T, isolated, truth : numpy.ndarray
        Time, statistic, argmax channel, true (first) faulty channel (0 = none).
    after : numpy.ndarray of bool
        The sample lies after its run's start-up window (``t >= skip``).
    """

    def __init__(self, runs: list, path):
        table = pq.read_table(path, columns=["key", "t", "T", "isolated", "truth"])
        index = {r["key"]: i for i, r in enumerate(runs)}
        keys = table.column("key").to_pylist()
        self.run = np.array([index.get(k, -1) for k in keys], dtype=int)
        self.t = table.column("t").to_numpy()
        self.T = table.column("T").to_numpy()
        self.isolated = table.column("isolated").to_numpy().astype(int)
        self.truth = table.column("truth").to_numpy().astype(int)
        skip = np.array([r.get("skip", 0.0) for r in runs] + [0.0], dtype=float)
        self.after = self.t >= skip[self.run] - 1e-9

    def of(self, rows: set) -> np.ndarray:
        """Mask of the samples of the runs ``rows`` (indices)."""
        return np.isin(self.run, np.fromiter(rows, dtype=int, count=len(rows)))

    def free(self, rows: set) -> np.ndarray:
        """Mask of the fault-free samples after start-up of the runs ``rows``."""
        return self.of(rows) & (self.truth == 0) & self.after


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


def fixed_far_thresholds(runs: list, samples: Samples, far: float) -> dict:
    """Per detector and algorithm: the threshold giving the false-alarm rate ``far`` on its pooled
    fault-free samples after start-up (an empirical calibration, beside the nominal ``alpha``)."""
    out = {}
    for det, alg in sorted({(r["detector"], r.get("algorithm", "gauss-seidel")) for r in runs}):
        rows = {i for i, r in enumerate(runs) if r["detector"] == det and r.get("algorithm", "gauss-seidel") == alg
                and r["status"] == "ok"}
        out[(det, alg)] = threshold_at_far(samples.T[samples.free(rows)], far) if rows else float("nan")
    return out
