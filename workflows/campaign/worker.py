"""What a campaign worker does: load a shipped system from its bytes, run specs, evaluate.

Workers need no shared filesystem: the client exports each detector's system
as a self-contained ``.ssp`` (FMUs and parameter sets inside) and sends its
bytes; :func:`system_from_bytes` writes them once per worker process to a
local temporary directory (named by the hash, written atomically, so several
processes on one machine share the file) and keeps the loaded system.

A *spec* is a plain dict made by :mod:`workflows.campaign.run` (``key``,
``sets``, ``stop_time``, ``skip``, ``algorithm``, ``channels``, ``t_on``,
``sigma``, ``lags`` and the grid coordinates); :func:`run_spec` returns the run's
*record*: the coordinates, the metrics of :func:`workflows.evaluate.evaluate`
on the whole run (start-up window ``t < skip`` apart, noise stds ``sigma``
for the visibility rule, the sensors' recorded inputs as the fault-free
reference at the lags ``lags`` the reference lap fitted under the run's
algorithm, :func:`reference_lap`), and the per-sample arrays needed to sweep the threshold offline.
A run that raises is recorded with ``status = "failed"`` and its error text;
it never raises.
"""
from __future__ import annotations

import hashlib
import math
import os
from collections import OrderedDict
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from models.channels import CHANNELS, N_CHANNELS, SAMPLE_PERIOD
from workflows.evaluate import Rules, best_lags, columns_at, compute, first_channel, lap_rows, series_of

_SYSTEMS: dict = {}

#: Recorded columns of a run (everything the metrics and the offline sweep need); the
#: detector's ``faulty[1..6]`` are added when it has them (:func:`record_columns`). The order
#: makes each group the metrics read at once one stretch of columns, read as a view
#: (:func:`workflows.evaluate.columns_at`): the truth, z and reference; the verdict; T and DF.
_TRUTH = [f"sensors.fault_active[{i}]" for i in range(1, N_CHANNELS + 1)]
_VERDICT = ["fdi.sensor", "fdi.alarm"]
_STATISTIC = ["fdi.T"] + [f"fdi.DF[{i}]" for i in range(1, N_CHANNELS + 1)] + ["fdi.T_limit"]
RECORD = (_TRUTH + [f"sensors.z[{i}]" for i in range(1, N_CHANNELS + 1)]
          + [f"sensors.{s}" for s in CHANNELS]                 # the true values the sensors sampled
          + _VERDICT + _STATISTIC)
FAULTY = [f"fdi.faulty[{i}]" for i in range(1, N_CHANNELS + 1)]
#: The columns :func:`samples_of` reads, in its order.
_SAMPLED = _STATISTIC[:-1]


def record_columns(system) -> list[str]:
    """:data:`RECORD`, plus ``fdi.faulty[1..6]`` if the system's detector has them."""
    names = set(system.variables("fdi", "output"))
    if not all(n.split(".", 1)[1] in names for n in FAULTY):
        return list(RECORD)
    at = RECORD.index(_VERDICT[-1]) + 1
    return RECORD[:at] + FAULTY + RECORD[at:]


def sample_points(system) -> int:
    """Base steps per detector sample (``SAMPLE_PERIOD``): the run records only those points (and the
    last), which is every row the metrics read (:func:`workflows.evaluate.lap_rows`); 1 if the base
    step does not divide the sample period."""
    from cosim.algorithm import make_grid, to_ns
    h = make_grid(system.loaded, None, None, None).h_ns
    period = to_ns(SAMPLE_PERIOD)
    return period // h if period % h == 0 else 1


def system_hash(data: bytes) -> str:
    """Short content hash of an exported system."""
    return hashlib.sha256(data).hexdigest()[:16]


#: the last few ``.ssp`` bytes objects seen -> their hash (a worker gets the same scattered object for
#: every task: hashing a megabyte per run cost half a millisecond); the objects are kept, so an id is
#: never reused while it is a key
_BY_ID: "OrderedDict[int, tuple[bytes, str]]" = OrderedDict()
_BY_ID_SIZE = 8


def _loaded(data: bytes) -> tuple:
    """``(system, recorded columns, sample points)`` of ``data``, loaded once per process."""
    seen = _BY_ID.get(id(data))
    if seen is not None and seen[0] is data:
        return _SYSTEMS[seen[1]]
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
        system = cosim.load(path)
        _SYSTEMS[sha] = (system, record_columns(system), sample_points(system))
    _BY_ID[id(data)] = (data, sha)
    while len(_BY_ID) > _BY_ID_SIZE:
        _BY_ID.popitem(last=False)
    return _SYSTEMS[sha]


def system_from_bytes(data: bytes):
    """The system exported as ``data`` (``.ssp`` bytes), loaded once per process.

    Returns
    -------
    cosim.api.System
        A fresh copy (sets on it do not leak into later runs).
    """
    return _loaded(data)[0].copy()


def run_settings(data: bytes) -> tuple[list[str], int]:
    """The recorded columns (:func:`record_columns`) and :func:`sample_points` of the system ``data``."""
    return _loaded(data)[1:]


def samples_of(results, rows=None, truth=None) -> dict:
    """Per-sample arrays for the offline threshold sweep (every sample of the run).

    ``rows`` are the record's :func:`workflows.evaluate.lap_rows` if the caller has them, and
    ``truth`` its ``(n, 6)`` bool faulty channels at those rows (read here if not given).

    Returns
    -------
    dict of numpy.ndarray
        ``t``; ``T`` (detector statistic); ``isolated`` (argmax of ``DF``,
        1-based: the channel the detector names whenever it alarms);
        ``truth`` (first faulty channel, 0 = none); ``alarm`` (the FMU's own alarm).
    """
    rows = lap_rows(results.time, SAMPLE_PERIOD) if rows is None else rows
    x = columns_at(results, _SAMPLED, rows)
    if truth is None:
        truth = columns_at(results, _TRUTH, rows) > 0.5
    alarm = columns_at(results, ["fdi.alarm"], rows)[:, 0]
    return {"t": np.asarray(results.time, dtype=float)[rows], "T": x[:, 0],
            "isolated": (np.argmax(x[:, 1:], axis=1) + 1).astype(np.int8),
            "truth": first_channel(truth).astype(np.int8),
            "alarm": (alarm > 0.5).astype(np.int8)}


def _nan(v):
    return float("nan") if v is None else float(v)


#: The last record time axis seen and its sample rows: a campaign's runs of one system share them.
_LAST_ROWS: list = [None, None]


def _rows_of(time) -> np.ndarray:
    """:func:`workflows.evaluate.lap_rows` of ``time``, reused while the time axis is the same."""
    time = np.asarray(time, dtype=float)
    last, rows = _LAST_ROWS
    if last is not None and last.shape == time.shape and np.array_equal(last, time):
        return rows
    rows = lap_rows(time, SAMPLE_PERIOD)
    rows.flags.writeable = False
    _LAST_ROWS[:] = [time.copy(), rows]
    return rows


def _metrics(results, spec) -> dict:
    """The run's record fields from :func:`workflows.evaluate.evaluate` (see :mod:`workflows.campaign.store`)."""
    rows = _rows_of(results.time)
    # evaluate's steps, without its checks of sigma and lags (the reference lap fitted them)
    series, ref = series_of(results, "fdi", "sensors", SAMPLE_PERIOD, "sensors", rows)
    m = compute(series, "fdi", Rules(startup=spec["skip"]), sigma=spec.get("sigma"), reference=ref,
                lags=spec.get("lags"))
    channels = spec["channels"]
    episode = next((e for e in m.episodes if e.channel == channels[0]
                    and e.t_on >= spec["t_on"] - 1e-9), None)
    ch = [m.channels.get(c) for c in channels] + [None] * (2 - len(channels))
    samples = samples_of(results, rows, series.truth)
    t_limit = np.asarray(results["fdi.T_limit"], dtype=float)
    T, alarm = samples["T"], samples["alarm"].astype(bool)
    limit = float(t_limit[-1]) if t_limit.size else float("nan")
    end = None if episode is None or not episode.post_samples else \
        (math.inf if episode.alarm_end is None else episode.alarm_end)
    return {"n_samples": m.n_samples, "n_faulty": m.n_faulty, "n_fault_free": m.n_fault_free,
            "detection_rate": m.detection_rate, "detection_rate_visible": m.detection_rate_visible,
            "n_visible": m.n_visible, "false_alarm_rate": m.false_alarm_rate,
            "false_alarm_startup": m.false_alarm_rate_startup, "false_alarm_nominal": m.false_alarm_rate_nominal,
            "false_alarm_post": m.false_alarm_rate_post, "isolation_accuracy": m.isolation_accuracy,
            "isolation_accuracy_visible": m.isolation_accuracy_visible,
            "healthy_named": m.healthy_named, "all_named": m.all_named_multi,
            "healthy_named_multi": m.healthy_named_multi,
            "detection_1": _nan(ch[0] and ch[0].detection_rate), "isolation_1": _nan(ch[0] and ch[0].isolation_accuracy),
            "detection_2": _nan(ch[1] and ch[1].detection_rate), "isolation_2": _nan(ch[1] and ch[1].isolation_accuracy),
            "detected": bool(episode is not None and episode.detected),
            "delay": None if episode is None else episode.delay,
            "isolation_delay": None if episode is None else episode.isolation_delay,
            "alarm_end": end, "named_by": m.named_by, "T_limit": limit,
            # samples where "alarm = T > T_limit" does not hold (e.g. a warm-up suppression):
            "sweep_mismatch": int(np.count_nonzero(alarm != (T > limit))),
            "samples": samples}


def run_spec(spec: dict, data: bytes) -> dict:
    """Run one spec on the system ``data``; never raises (a failure is a record).

    Returns
    -------
    dict
        ``spec["coords"]`` plus ``key``, ``status`` (``"ok"``/``"failed"``),
        ``error``, ``seconds`` and ``cpu_seconds`` (wall and CPU time of this run in this thread),
        ``cpu_metrics`` (the CPU time of that spent on the metrics), ``host``, and the metrics of
        :func:`_metrics`.
    """
    start, cpu = time.perf_counter(), time.thread_time()
    record = dict(spec["coords"], key=spec["key"], status="ok", error="", host=socket.gethostname(),
                  pid=os.getpid())
    try:
        base, columns, every = _loaded(data)
        system = base.copy()
        for target, value in spec["sets"]:
            system.set(target, value)
        results = system.simulate(stop_time=spec["stop_time"], record=columns, progress=False,
                                  algorithm=spec.get("algorithm", "gauss-seidel"), record_every=every, reuse=True)
        metrics_cpu = time.thread_time()
        record.update(_metrics(results, spec))
        record["cpu_metrics"] = time.thread_time() - metrics_cpu
    except Exception as err:                     # a failed run is a record, never fatal
        text = str(err).strip().splitlines()
        record.update(status="failed", error=f"{type(err).__name__}: {text[0] if text else ''}"[:2000])
    record["seconds"] = time.perf_counter() - start
    record["cpu_seconds"] = time.thread_time() - cpu
    return record


def run_chunk(data: bytes, specs: list) -> list:
    """Run several specs on one system (one Dask task); one record per spec."""
    return [run_spec(spec, data) for spec in specs]


def reference_lap(data: bytes, stop_time: float, skip: float, seed: int = 1,
                  algorithms=("gauss-seidel",)) -> dict:
    """Per-channel noise std, fault-free RMS and std of the system ``data``, and its nominal trajectory.

    One fault-free lap (every slot off) with noise seed ``seed``; the
    channels ``sensors.z[1..6]`` at the sample instants ``skip <= t < stop_time``.
    The figures come from the Gauss-Seidel lap; under each of ``algorithms``
    (one more lap per other master), the lag of the sensors' inputs behind ``z`` that the metrics use
    (:func:`workflows.evaluate.best_lags` on these samples): a run's lag is a
    property of the system and the master, so the campaign fits it once here
    instead of in every run.

    Returns
    -------
    dict
        ``sigma``, ``rms``, ``std``: lists of six floats; ``trajectory``: the
        true ``q, dq, ddq`` (the sensors' inputs) and ``controller.tau`` at
        every sample instant (``t``, ``x`` n x 6, ``tau`` n x 2, as lists), the
        nominal trajectory of the detectability floor; ``lags``: algorithm -> six ints.
    """
    system = system_from_bytes(data)
    for i in range(1, 5):
        system.set(f"sensors.fault[{i}].sensor", 0)
    system.set("sensors.seed", seed)
    names = [f"sensors.z[{i}]" for i in range(1, N_CHANNELS + 1)]
    truth = [f"sensors.{s}" for s in CHANNELS]
    tau = ["controller.tau[1]", "controller.tau[2]"]
    laps = {}

    def lap(algorithm):           # the sample instants and the recorded columns, one run per master
        if algorithm not in laps:
            res = system.simulate(stop_time=stop_time, record=names + truth + tau, progress=False, timing=False,
                                  algorithm=algorithm)
            rows = lap_rows(res.time, SAMPLE_PERIOD)
            laps[algorithm] = np.asarray(res.time)[rows], columns_at(res, names + truth + tau, rows)
        return laps[algorithm]

    # the figures come from the Gauss-Seidel lap whatever the grid's masters (they size the faults)
    t, x = lap("gauss-seidel")
    n = N_CHANNELS
    calm = t >= skip - 1e-9
    z = x[calm, :n]
    sigma = [float(system.start_value(f"sensors.sigma[{i}]")) for i in range(1, n + 1)]
    out = {"sigma": sigma, "rms": np.sqrt(np.mean(z**2, axis=0)).tolist(), "std": z.std(axis=0).tolist(),
           "trajectory": {"t": t.tolist(), "x": x[:, n:2 * n].tolist(), "tau": x[:, 2 * n:].tolist()}}
    lags = {}
    for algorithm in algorithms:
        t, x = lap(algorithm)
        lags[algorithm] = best_lags(x[:, :n], x[:, n:2 * n], t >= skip - 1e-9)
    return dict(out, lags=lags)
