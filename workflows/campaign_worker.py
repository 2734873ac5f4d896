"""What a campaign worker does: load a shipped system from its bytes, run specs, evaluate.

Workers need no shared filesystem: the client exports each detector's system
as a self-contained ``.ssp`` (FMUs and parameter sets inside) and sends its
bytes; :func:`system_from_bytes` writes them once per worker process to a
local temporary directory (named by the hash, written atomically, so several
processes on one machine share the file) and keeps the loaded system.

A *spec* is a plain dict made by :mod:`workflows.campaign` (``key``,
``sets``, ``stop_time``, ``skip``, ``sensor``, ``t_on`` and the grid
coordinates); :func:`run_spec` returns the run's *record*: the coordinates,
the metrics of :func:`workflows.evaluate.evaluate`, and the per-sample arrays
needed to sweep the threshold offline. A run that raises is recorded with
``status = "failed"`` and its error text; it never raises.
"""
from __future__ import annotations

import hashlib
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from workflows.evaluate import CHANNELS, SAMPLE_PERIOD, evaluate, lap_rows, sample_rows

_SYSTEMS: dict = {}

#: Recorded columns of a run (everything the metrics and the offline sweep need).
RECORD = ([f"sensors.fault_active[{i}]" for i in range(1, CHANNELS + 1)]
          + ["fdi.alarm", "fdi.sensor", "fdi.T", "fdi.T_limit"]
          + [f"fdi.DF[{i}]" for i in range(1, CHANNELS + 1)])


def system_hash(data: bytes) -> str:
    """Short content hash of an exported system."""
    return hashlib.sha256(data).hexdigest()[:16]


def system_from_bytes(data: bytes):
    """The system exported as ``data`` (``.ssp`` bytes), loaded once per process.

    Returns
    -------
    cosim.api.System
        A fresh copy (sets on it do not leak into later runs).
    """
    sha = system_hash(data)
    if sha not in _SYSTEMS:
        import cosim
        folder = Path(tempfile.gettempdir()) / "armcosim-campaign"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{sha}.ssp"
        if not path.is_file() or path.stat().st_size != len(data):
            tmp = folder / f".{sha}.{os.getpid()}.tmp"
            tmp.write_bytes(data)
            os.replace(tmp, path)
        _SYSTEMS[sha] = cosim.load(path)
    return _SYSTEMS[sha].copy()


class _Window:
    """Rows of a results object with ``time >= start`` (the interface :func:`evaluate` reads)."""

    def __init__(self, results, start: float):
        self._res = results
        self._rows = np.flatnonzero(np.asarray(results.time) >= start - 1e-9)
        self.time = np.asarray(results.time)[self._rows]
        self.columns = list(results.columns)

    def __getitem__(self, name):
        return np.asarray(self._res[name])[self._rows]


def samples_of(window) -> dict:
    """Per-sample arrays for the offline threshold sweep.

    Returns
    -------
    dict of numpy.ndarray
        ``t``; ``T`` (detector statistic); ``isolated`` (argmax of ``DF``,
        1-based: the channel the detector names whenever it alarms);
        ``truth`` (faulty channel, 0 = none); ``alarm`` (the FMU's own alarm).
    """
    rows = lap_rows(window.time, SAMPLE_PERIOD)
    col = lambda n: np.asarray(window[n], dtype=float)[rows]  # noqa: E731
    df = np.column_stack([col(f"fdi.DF[{i}]") for i in range(1, CHANNELS + 1)])
    truth = np.column_stack([col(f"sensors.fault_active[{i}]") > 0.5 for i in range(1, CHANNELS + 1)])
    return {"t": np.asarray(window.time, dtype=float)[rows], "T": col("fdi.T"),
            "isolated": (np.argmax(df, axis=1) + 1).astype(np.int8),
            "truth": np.where(truth.any(axis=1), truth.argmax(axis=1) + 1, 0).astype(np.int8),
            "alarm": (col("fdi.alarm") > 0.5).astype(np.int8)}


def _metrics(results, spec) -> dict:
    window = _Window(results, spec["skip"])
    m = evaluate(window, detector="fdi")
    episode = next((e for e in m.episodes if e.channel == spec["sensor"]
                    and e.t_on >= spec["t_on"] - 1e-9), None)
    samples = samples_of(window)
    t_limit = np.asarray(window["fdi.T_limit"], dtype=float)
    T, alarm = samples["T"], samples["alarm"].astype(bool)
    limit = float(t_limit[-1]) if t_limit.size else float("nan")
    return {"n_samples": m.n_samples, "n_faulty": m.n_faulty, "n_fault_free": m.n_fault_free,
            "detection_rate": m.detection_rate, "false_alarm_rate": m.false_alarm_rate,
            "isolation_accuracy": m.isolation_accuracy,
            "detected": bool(episode is not None and episode.detected),
            "delay": None if episode is None else episode.delay,
            "isolation_delay": None if episode is None else episode.isolation_delay,
            "T_limit": limit,
            # samples where "alarm = T > T_limit" does not hold (e.g. a warm-up suppression):
            "sweep_mismatch": int(np.sum(alarm != (T > limit))),
            "samples": samples}


def run_spec(spec: dict, data: bytes) -> dict:
    """Run one spec on the system ``data``; never raises (a failure is a record).

    Returns
    -------
    dict
        ``spec["coords"]`` plus ``key``, ``status`` (``"ok"``/``"failed"``),
        ``error``, ``seconds``, ``host``, and the metrics of :func:`_metrics`.
    """
    start = time.perf_counter()
    record = dict(spec["coords"], key=spec["key"], status="ok", error="", host=socket.gethostname(),
                  pid=os.getpid())
    try:
        system = system_from_bytes(data)
        for target, value in spec["sets"]:
            system.set(target, value)
        results = system.simulate(stop_time=spec["stop_time"], record=RECORD, progress=False,
                                  timing=False)
        record.update(_metrics(results, spec))
    except Exception as err:                     # a failed run is a record, never fatal
        text = str(err).strip().splitlines()
        record.update(status="failed", error=f"{type(err).__name__}: {text[0] if text else ''}"[:2000])
    record["seconds"] = time.perf_counter() - start
    return record


def run_chunk(data: bytes, specs: list) -> list:
    """Run several specs on one system (one Dask task); one record per spec."""
    return [run_spec(spec, data) for spec in specs]


def reference_lap(data: bytes, stop_time: float, skip: float, seed: int = 1) -> dict:
    """Per-channel noise std, fault-free RMS and std of the system ``data``.

    One fault-free lap (every slot off) with noise seed ``seed``; the
    channels ``sensors.z[1..6]`` at the sample instants ``skip <= t <= stop_time``.

    Returns
    -------
    dict
        ``sigma``, ``rms``, ``std``: lists of six floats.
    """
    system = system_from_bytes(data)
    for i in range(1, 5):
        system.set(f"sensors.fault[{i}].sensor", 0)
    system.set("sensors.seed", seed)
    names = [f"sensors.z[{i}]" for i in range(1, CHANNELS + 1)]
    res = system.simulate(stop_time=stop_time, record=names, progress=False, timing=False)
    window = _Window(res, skip)
    rows = sample_rows(window.time, SAMPLE_PERIOD)
    z = np.column_stack([np.asarray(window[n], dtype=float)[rows] for n in names])
    sigma = [float(system.start_value(f"sensors.sigma[{i}]")) for i in range(1, CHANNELS + 1)]
    return {"sigma": sigma, "rms": np.sqrt(np.mean(z**2, axis=0)).tolist(), "std": z.std(axis=0).tolist()}
