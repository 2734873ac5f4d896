"""Summary tables (and, through :mod:`workflows.campaign.figures`, figures) of a campaign.

Every figure is an average over the runs of a group of the per-run metrics
of :func:`workflows.evaluate.evaluate` (definitions: ``docs/FDI.md``):
false alarms after start-up (nominal and post-fault windows together) and in
the post-fault window alone, the time for the alarm to end after ``t_off``,
detection over all and over visible faulty samples, isolation (named set =
faulty set), the share naming a healthy channel, per-channel isolation, and
for two faults at once the share of faulty samples with both named.
"Detection at a fixed false-alarm rate" uses, per detector and algorithm, the
threshold at which the pooled fault-free samples after start-up alarm at
the rate ``far`` (:mod:`workflows.campaign.sweep`).

Files
-----
``summary.md``: the tables below, the detectability floor and the drift floor;
``summary.csv``: per detector, algorithm, onset, kind and size (single
faults); ``summary_by_sensor.csv``: per channel as well; ``summary_pairs.csv``:
the two-fault runs; figures in ``figures/`` (:mod:`workflows.campaign.figures`).

A run counts as *detected* when a sustained alarm (3 consecutive alarmed
samples) starts inside its (first) fault episode.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from workflows.campaign.sweep import Samples, fixed_far_thresholds

#: Per-group figures (means over the group's successful runs, unless named otherwise).
MEANS = ("detection_rate", "detection_rate_visible", "isolation_accuracy", "healthy_named", "false_alarm_rate",
         "false_alarm_post", "false_alarm_startup", "all_named", "healthy_named_multi", "detection_1",
         "isolation_1", "detection_2", "isolation_2")
SUMMARY_FIELDS = ("detector", "algorithm", "onset", "kind", "size_noise", "runs", "failed") + MEANS + (
    "detected", "delay_median", "delay_p90", "alarm_end_median", "alarm_end_max", "detection_at_far",
    "isolation_at_far")


def _finite(values):
    v = np.array([x for x in values if x is not None], dtype=float)
    return v[~np.isnan(v)]


def _nanmean(values):
    v = _finite(values)
    return float(v.mean()) if v.size else float("nan")


def _quantile(values, q):
    v = _finite(values)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else float("nan")


def _max(values):
    v = _finite(values)
    return float(v.max()) if v.size else float("nan")


def _sort_key(item):
    return tuple((0, v) if isinstance(v, (int, float)) else (1, str(v)) for v in item[0])


def group_rows(runs: list, samples: Samples | None, by: tuple, thresholds: dict, where=None) -> list[dict]:
    """Aggregate the runs selected by ``where(run)`` over everything not in ``by`` (:data:`SUMMARY_FIELDS`)."""
    groups = defaultdict(list)
    for i, r in enumerate(runs):
        if where is None or where(r):
            groups[tuple(r[k] for k in by)].append(i)
    out = []
    for gkey, rows in sorted(groups.items(), key=_sort_key):
        rs = [runs[i] for i in rows]
        ok = [r for r in rs if r["status"] == "ok"]
        row = dict(zip(by, gkey))
        row.update(runs=len(rs), failed=len(rs) - len(ok))
        row.update({name: _nanmean(r.get(name) for r in ok) for name in MEANS})
        row.update(detected=_nanmean(float(bool(r["detected"])) for r in ok),
                   delay_median=_quantile((r["delay"] for r in ok), 0.5),
                   delay_p90=_quantile((r["delay"] for r in ok), 0.9),
                   alarm_end_median=_quantile((r.get("alarm_end") for r in ok), 0.5),
                   alarm_end_max=_max(r.get("alarm_end") for r in ok),
                   detection_at_far=float("nan"), isolation_at_far=float("nan"))
        if "size_signal" not in by and "sensor" in by:
            row["size_signal"] = _nanmean(r["size_signal"] for r in rs)
        if samples is not None and ok:
            c = thresholds.get((rs[0]["detector"], rs[0].get("algorithm", "gauss-seidel")), float("nan"))
            m = samples.of({i for i in rows if runs[i]["status"] == "ok"}) & (samples.truth > 0)
            if m.any() and math.isfinite(c):
                hit = samples.T[m] > c
                row["detection_at_far"] = float(hit.mean())
                right = samples.isolated[m][hit] == samples.truth[m][hit]
                row["isolation_at_far"] = float(right.mean()) if right.size else float("nan")
        out.append(row)
    return out


def single(r) -> bool:
    """A run with one faulty channel."""
    return not r.get("sensor2")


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


def _pct(v):
    return "n/a" if v is None or math.isnan(v) else f"{100 * v:.1f}"


def _ms(v):
    if v is None or math.isnan(v):
        return "n/a"
    return "not over" if math.isinf(v) else f"{1000 * v:.0f}"


def _size(r):
    return "n/a" if r["kind"] == "stuck" else f"{r['size_noise']:g}"


def _table(head: list, rows: list) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + \
        ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]


def singles_markdown(rows: list, far: float) -> list[str]:
    """The single-fault table (rates in %, delays in ms)."""
    head = ["detector", "algorithm", "kind", "size (noise std)", "runs", "failed", "detection %",
            "detection % (visible)", "isolation %", "healthy named %", "false alarms % after start-up",
            "false alarms % post-fault", "alarm over after t_off, median / worst ms", "detected runs %",
            "median delay ms", f"detection % at FAR {100 * far:g} %"]
    return _table(head, [[r["detector"], r["algorithm"], r["kind"], _size(r), r["runs"], r["failed"],
                          _pct(r["detection_rate"]), _pct(r["detection_rate_visible"]),
                          _pct(r["isolation_accuracy"]), _pct(r["healthy_named"]), _pct(r["false_alarm_rate"]),
                          _pct(r["false_alarm_post"]),
                          f"{_ms(r['alarm_end_median'])} / {_ms(r['alarm_end_max'])}", _pct(r["detected"]),
                          _ms(r["delay_median"]), _pct(r["detection_at_far"])] for r in rows])


def channels_markdown(fine: list) -> list[str]:
    """Isolation per faulty channel: one column per channel."""
    table = defaultdict(dict)
    for r in fine:
        table[(r["detector"], r["algorithm"], r["kind"], r["size_noise"])][r["sensor"]] = r["isolation_1"]
    channels = sorted({r["sensor"] for r in fine})
    head = ["detector", "algorithm", "kind", "size (noise std)"] + [f"z[{c}]" for c in channels]
    rows = [[d, a, k, "n/a" if k == "stuck" else f"{s:g}"] + [_pct(v.get(c, float("nan"))) for c in channels]
            for (d, a, k, s), v in sorted(table.items(), key=lambda kv: tuple(str(x) for x in kv[0][:3])
                                          + (kv[0][3],))]
    return _table(head, rows)


def pairs_markdown(rows: list) -> list[str]:
    """The two-fault table."""
    head = ["detector", "algorithm", "pair", "kind", "size (noise std)", "runs", "failed",
            "both named % (faulty samples from 100 ms)", "healthy named % (same samples)", "detection %",
            "isolation % first / second", "false alarms % after start-up"]
    return _table(head, [[r["detector"], r["algorithm"], f"z[{r['sensor']}]+z[{r['sensor2']}]", r["kind"],
                          _size(r), r["runs"], r["failed"], _pct(r["all_named"]), _pct(r["healthy_named_multi"]),
                          _pct(r["detection_rate"]), f"{_pct(r['isolation_1'])} / {_pct(r['isolation_2'])}",
                          _pct(r["false_alarm_rate"])] for r in rows])


def floor_markdown(floor: dict) -> list[str]:
    """The detectability floor per detector system (noise stds)."""
    if not floor:
        return []
    first = next(iter(floor.values()))
    head = ["system of", *(f"z[{c}]" for c in range(1, len(first["bias_noise"]) + 1))]
    rows = [[det, *(f"{m:.2f} ({lo:.2f}-{hi:.2f})" for m, lo, hi in zip(f["bias_noise"], f["low"], f["high"]))]
            for det, f in floor.items()]
    return ([f"## Detectability floor: smallest bias seen within {first['window']} samples "
             f"({1000 * first['window'] * first['ts']:.0f} ms) with probability {first['power']:g} at a "
             f"false-alarm probability {first['alpha']:g} (noise stds; median and range over onsets)", "",
             "No detector can do better on these data (models/detectability.py; docs/FDI.md); a detection "
             "curve far right of it is the detector's weakness, not a physical limit. Torque balance to "
             f"{first['sigma_tau']:g} N.m, jerk std {first['sigma_jerk']:.3g} rad/s^3.", ""]
            + _table(head, rows) + [""])


def drift_floor_markdown(drift_floor: dict, fine: list) -> list[str]:
    """The earliest detection of each drift rate any test could make, per channel, beside the
    campaign's median delay of the drifts after start-up (ms)."""
    if not drift_floor:
        return []
    first = next(iter(next(iter(drift_floor.values())).values()))
    n = len(first["delay"])
    measured = {(r["detector"], r["algorithm"], r["sensor"], float(r["size_noise"])): r["delay_median"]
                for r in fine if r["kind"] == "drift" and r["onset"] == "after start-up"}
    algorithms = sorted({a for _, a, _, _ in measured})
    rows = []
    for det, by_rate in drift_floor.items():
        for rate, f in by_rate.items():
            cells = []
            for c in range(1, n + 1):
                keys = [(det, a, c, float(rate)) for a in algorithms]
                ran = any(key in measured for key in keys)
                ours = f" ({', '.join(_ms(measured.get(key)) for key in keys)})" if ran else ""
                cells.append(_ms(f["delay"][c - 1]) + ours)
            rows.append([det, rate, *cells])
    return (["## Drift floor: earliest detection any test could make (ms after onset)", "",
             f"With the onset known, at a false-alarm probability {first['alpha']:g} and probability "
             f"{first['power']:g} (median over onsets; n/a: not within {first['horizon']:g} s); in "
             f"brackets the campaign's median delay ({', '.join(algorithms) or 'no runs'}). At that "
             "false-alarm rate no detector's median delay lies below the floor but by chance (an alarm "
             "that happened to coincide with the onset); one far above it is the detector's weakness "
             "(models/detectability.py, drift_floor; docs/FDI.md).", ""]
            + _table(["system of", "rate (noise std/s)", *(f"z[{c}]" for c in range(1, n + 1))], rows) + [""])


def write_report(out_dir, runs: list, samples_path, *, far: float = 0.01, figures: bool = True,
                 floor: dict | None = None, drift_floor: dict | None = None, counts: str = "") -> dict:
    """Write the summary files (and figures); returns their paths by name."""
    out_dir = Path(out_dir)
    samples = Samples(runs, samples_path)
    thresholds = fixed_far_thresholds(runs, samples, far)
    coarse = group_rows(runs, samples, ("detector", "algorithm", "onset", "kind", "size_noise"), thresholds, single)
    fine = group_rows(runs, samples, ("detector", "algorithm", "onset", "sensor", "kind", "size_noise"),
                      thresholds, single)
    pairs = group_rows(runs, samples, ("detector", "algorithm", "sensor", "sensor2", "kind", "size_noise"),
                       thresholds, lambda r: not single(r) and r["onset"] == "after start-up")
    paths = {"summary": _write_csv(out_dir / "summary.csv", coarse, SUMMARY_FIELDS),
             "summary_by_sensor": _write_csv(out_dir / "summary_by_sensor.csv", fine,
                                             SUMMARY_FIELDS[:3] + ("sensor",) + SUMMARY_FIELDS[3:5]
                                             + ("size_signal",) + SUMMARY_FIELDS[5:]),
             "summary_pairs": _write_csv(out_dir / "summary_pairs.csv", pairs,
                                         ("detector", "algorithm", "sensor", "sensor2") + SUMMARY_FIELDS[3:])}
    after = [r for r in coarse if r["onset"] == "after start-up"]
    during = [r for r in coarse if r["onset"] == "start-up"]
    lines = ["# Campaign summary", "", counts + ".", "",
             "Per-run metrics of `workflows.evaluate` (docs/FDI.md), averaged over seeds and channels: "
             "false alarms after start-up = nominal and post-fault windows; post-fault = the 0.5 s after "
             "t_off; delays to the first of 3 consecutive alarmed samples; visible = fault effect above 3 "
             "noise std; isolation = named set equal to the faulty set.", ""]
    if after:
        lines += ["## Single faults after start-up", ""] + singles_markdown(after, far) + [""]
    if during:
        lines += ["## Single faults during start-up", ""] + singles_markdown(during, far) + [""]
    iso = [r for r in fine if r["onset"] == "after start-up"]
    if iso:
        lines += ["## Isolation per faulty channel (single faults after start-up; % of its alarmed samples "
                  "naming it)", ""] + channels_markdown(iso) + [""]
    if pairs:
        lines += ["## Two faults at once (after start-up)", ""] + pairs_markdown(pairs) + [""]
    lines += floor_markdown(floor or {})
    lines += drift_floor_markdown(drift_floor or {}, fine)
    if figures and not after:
        lines += ["No figures: they show single faults after start-up, and this grid has none "
                  "(every onset is before --skip, or every fault is a pair).", ""]
    lines.append(f"Thresholds at a false-alarm rate of {far:g} (pooled fault-free samples after start-up): "
                 + ", ".join(f"{d} ({a}) T > {c:.4g}" for (d, a), c in thresholds.items()))
    md = out_dir / "summary.md"
    md.write_text("\n".join(lines) + "\n")
    paths["summary_md"] = md
    if figures and after:
        from workflows.campaign import figures as drawing
        paths.update(drawing.draw(out_dir / "figures", runs, samples, coarse, fine, far, floor or {},
                                  drift_floor or {}))
    return paths


def read_summary_text(out_dir) -> str:
    """The Markdown summary written by :func:`write_report`."""
    return (Path(out_dir) / "summary.md").read_text().rstrip()
