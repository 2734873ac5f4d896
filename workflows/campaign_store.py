"""Where a campaign keeps its runs: one JSON record per run, merged into Parquet.

Layout of the output directory::

    runs/<key>.json     one record per finished run, written as it completes
    campaign.parquet    one row per run of the grid: coordinates, status, metrics
    samples.parquet     one row per evaluated sample of each successful run:
                        key, t, T, T_limit, isolated, truth, alarm (the offline
                        threshold sweep of the ROC curves reads this)

A record is written to a temporary name and renamed, so a campaign killed at
any moment leaves only complete records; a record that cannot be read is
treated as missing. Records with ``status == "ok"`` are reused by a later
campaign on the same directory; failed ones are run again (a failure may
have been a lost worker), and their new record replaces the old.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

#: Columns of campaign.parquet, in order (the record's other fields are left out).
COLUMNS = ("key", "detector", "scenario", "sensor", "kind", "size_noise", "size_signal", "size_abs",
           "seed", "t_on", "t_off", "stop_time", "skip", "status", "error", "seconds",
           "n_samples", "n_faulty", "n_fault_free", "detection_rate", "false_alarm_rate",
           "isolation_accuracy", "detected", "delay", "isolation_delay", "T_limit",
           "sweep_mismatch", "host", "pid")
_TYPES = {"key": pa.string(), "detector": pa.string(), "scenario": pa.string(), "kind": pa.string(),
          "status": pa.string(), "error": pa.string(), "host": pa.string(), "sensor": pa.int64(),
          "seed": pa.int64(), "n_samples": pa.int64(), "n_faulty": pa.int64(),
          "n_fault_free": pa.int64(), "sweep_mismatch": pa.int64(), "pid": pa.int64(),
          "detected": pa.bool_()}


def runs_dir(out_dir) -> Path:
    """The per-run records' directory."""
    return Path(out_dir) / "runs"


def write_record(out_dir, record: dict) -> Path:
    """Store one run's record atomically; returns its path."""
    folder = runs_dir(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{record['key']}.json"
    tmp = folder / f".{record['key']}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, allow_nan=True))
    os.replace(tmp, path)
    return path


def read_record(out_dir, key: str) -> dict | None:
    """The stored record of ``key``, or None if missing or unreadable."""
    try:
        record = json.loads((runs_dir(out_dir) / f"{key}.json").read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("key") == key else None


def finished(out_dir, keys) -> dict:
    """Stored successful records among ``keys``: key -> record."""
    out = {}
    for key in keys:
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
    keys, parts = [], {n: [] for n in ("t", "T", "isolated", "truth", "alarm")}
    limits = []
    for r in records:
        s = r.get("samples")
        if r.get("status") != "ok" or not s:
            continue
        n = len(s["t"])
        keys.extend([r["key"]] * n)
        limits.extend([r["T_limit"]] * n)
        for name in parts:
            parts[name].extend(s[name])
    return pa.table({"key": pa.array(keys, pa.string()), "t": pa.array(parts["t"], pa.float64()),
                     "T": pa.array(parts["T"], pa.float64()), "T_limit": pa.array(limits, pa.float64()),
                     "isolated": pa.array(parts["isolated"], pa.int8()),
                     "truth": pa.array(parts["truth"], pa.int8()),
                     "alarm": pa.array(np.asarray(parts["alarm"], bool), pa.bool_())})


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
