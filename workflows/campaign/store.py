"""Where a campaign keeps its runs: one JSON record per run, merged into Parquet.

Layout of the output directory::

    runs/<key>.json     one record per finished run, written as it completes
    campaign.parquet    one row per run of the grid: coordinates, status, metrics
    samples.parquet     one row per evaluated sample of each successful run:
                        key, t, T, T_limit, isolated, truth, alarm (the offline
                        threshold sweep of the ROC curves reads this)

A record's per-sample arrays are stored in it as base64 of their bytes
(``{"dtype": ..., "data": ...}``: exact, and cheap for the client to write).
A record is written to a temporary name and renamed, so a campaign killed at
any moment leaves only complete records; a record that cannot be read is
treated as missing. Records with ``status == "ok"`` are reused by a later
campaign on the same directory; failed ones are run again (a failure may
have been a lost worker), and their new record replaces the old.
"""
from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

#: Columns of campaign.parquet, in order (the record's other fields are left out); the metrics
#: are :func:`workflows.evaluate.evaluate`'s (``docs/FDI.md``): ``*_1`` / ``*_2`` are the figures
#: of the first / second faulty channel, ``all_named`` / ``healthy_named_multi`` the shares of the
#: two-fault samples (from 100 ms after onset) naming both / a healthy channel, ``alarm_end`` is
#: inf when the alarm did not end; ``seconds`` / ``cpu_seconds`` are the run's wall / CPU time in its
#: worker (simulation and metrics), ``cpu_metrics`` the CPU time of the metrics alone.
COLUMNS = ("key", "detector", "scenario", "algorithm", "sensor", "sensor2", "kind", "size_noise",
           "size_signal", "size_abs", "seed", "t_on", "t_off", "onset", "stop_time", "skip", "status", "error",
           "seconds", "cpu_seconds", "cpu_metrics", "n_samples", "n_faulty", "n_fault_free", "detection_rate", "detection_rate_visible",
           "n_visible", "false_alarm_rate", "false_alarm_startup", "false_alarm_nominal", "false_alarm_post",
           "isolation_accuracy", "isolation_accuracy_visible", "healthy_named", "all_named", "healthy_named_multi",
           "detection_1",
           "isolation_1", "detection_2", "isolation_2", "detected", "delay", "isolation_delay", "alarm_end",
           "named_by", "T_limit", "sweep_mismatch", "system", "host", "pid")
_TYPES = {"key": pa.string(), "system": pa.string(), "detector": pa.string(), "scenario": pa.string(),
          "kind": pa.string(), "algorithm": pa.string(), "onset": pa.string(), "named_by": pa.string(),
          "status": pa.string(), "error": pa.string(), "host": pa.string(), "sensor": pa.int64(),
          "sensor2": pa.int64(), "seed": pa.int64(), "n_samples": pa.int64(), "n_faulty": pa.int64(),
          "n_fault_free": pa.int64(), "n_visible": pa.int64(), "sweep_mismatch": pa.int64(), "pid": pa.int64(),
          "detected": pa.bool_()}


def runs_dir(out_dir) -> Path:
    """The per-run records' directory."""
    return Path(out_dir) / "runs"


def _encode(samples: dict) -> dict:
    return {k: {"dtype": str(np.asarray(v).dtype),
                "data": base64.b64encode(np.ascontiguousarray(v).tobytes()).decode("ascii")}
            for k, v in samples.items()}


def _decode(samples: dict) -> dict:
    return {k: np.frombuffer(base64.b64decode(v["data"]), dtype=np.dtype(v["dtype"])) for k, v in samples.items()}


def write_record(out_dir, record: dict) -> Path:
    """Store one run's record atomically; returns its path."""
    folder = runs_dir(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{record['key']}.json"
    tmp = folder / f".{record['key']}.{os.getpid()}.tmp"
    stored = dict(record)
    if stored.get("samples") is not None:
        stored["samples"] = _encode(stored["samples"])
    tmp.write_text(json.dumps(stored, allow_nan=True))
    os.replace(tmp, path)
    return path


def read_record(out_dir, key: str) -> dict | None:
    """The stored record of ``key``, or None if missing or unreadable."""
    try:
        record = json.loads((runs_dir(out_dir) / f"{key}.json").read_text())
        if record.get("samples") is not None:
            record["samples"] = _decode(record["samples"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return record if record.get("key") == key else None


def finished(out_dir, keys) -> dict:
    """Stored successful records among ``keys``: key -> record."""
    try:
        present = {e.name[:-5] for e in os.scandir(runs_dir(out_dir)) if e.name.endswith(".json")}
    except OSError:
        return {}
    out = {}
    for key in (k for k in keys if k in present):
        record = read_record(out_dir, key)
        if record is not None and record.get("status") == "ok":
            out[key] = record
    return out


def _value(record, name):
    v = record.get(name)
    if name in _TYPES:
        return v
    return float("nan") if v is None else float(v)


def runs_table(records: list) -> pa.Table:
    """The one-row-per-run table of ``records`` (columns :data:`COLUMNS`)."""
    cols = {name: [_value(r, name) for r in records] for name in COLUMNS}
    return pa.table({name: pa.array(values, type=_TYPES.get(name, pa.float64()))
                     for name, values in cols.items()})


def samples_table(records: list) -> pa.Table:
    """The per-sample table of the successful ``records``."""
    ok = [r for r in records if r.get("status") == "ok" and r.get("samples") is not None]
    n = [len(r["samples"]["t"]) for r in ok]
    cat = lambda name, dtype: (np.concatenate([np.asarray(r["samples"][name], dtype) for r in ok])  # noqa: E731
                               if ok else np.zeros(0, dtype))
    # each run's key repeated for its samples, by index in Arrow (a Python string per sample was most of a merge)
    keys = pa.array([r["key"] for r in ok], pa.string()).take(pa.array(np.repeat(np.arange(len(ok)), n)))
    return pa.table({"key": keys,
                     "t": cat("t", np.float64), "T": cat("T", np.float64),
                     "T_limit": np.repeat(np.array([r["T_limit"] for r in ok], float), n),
                     "isolated": cat("isolated", np.int8), "truth": cat("truth", np.int8),
                     "alarm": cat("alarm", bool)})


def merge(out_dir, records: list) -> tuple[Path, Path]:
    """Write campaign.parquet and samples.parquet for ``records``; returns both paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs, samples = out_dir / "campaign.parquet", out_dir / "samples.parquet"
    pq.write_table(runs_table(records), runs)
    pq.write_table(samples_table(records), samples)
    return runs, samples


def read_runs(path) -> list[dict]:
    """campaign.parquet (or its directory) as a list of row dicts (a missed delay is NaN)."""
    path = Path(path)
    if path.is_dir():
        path = path / "campaign.parquet"
    return pq.read_table(path).to_pylist()
