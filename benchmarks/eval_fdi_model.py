"""The issue-9 target table of fdi_model, open loop and closed loop, under both master algorithms.

One command prints every target of issue #9 that concerns ``fdi_model`` with
the measured value, the target and pass/fail::

    python benchmarks/eval_fdi_model.py                 # default: a few minutes
    python benchmarks/eval_fdi_model.py --full          # more seeds, every kind and pair in closed loop
    python benchmarks/eval_fdi_model.py --quick         # smoke run
    python benchmarks/eval_fdi_model.py --set fdi.alpha=1e-4 --out r.json
    python benchmarks/eval_fdi_model.py --seeds 201-205 --windows 0.9:1.8,3.2:4.1   # a set of your own

Open loop (the ``fdi_model`` scenario: controller on the true state)
--------------------------------------------------------------------
Fault-free laps are recorded once per master algorithm and noise seed through
the FMUs and the co-simulation master (the ``fdi_model`` scenario with every
fault slot off); faults are then injected into the recorded measurements in
numpy with the sensors block's semantics (bias ``+ size``, drift
``+ size (t - t_on)``, stuck: the first faulty sample held, gain
``x (1 + size)``, on ``t_on <= t < t_off``), which is exact because the
controller does not see the measurements. The detector's block functions then
run over all cases at once (:func:`models.fdi_model.run`), called as the FMU
wrapper calls them under that master: under Jacobi the outputs at a sample
instant are read before the new inputs are set (``timing="jacobi"``).
``--cosim`` reruns a few cases through the FMUs and checks that the detector's
outputs agree sample for sample with this replay.

Closed loop (the ``fdi_closed_loop`` scenario: controller fed ``zhat``)
-----------------------------------------------------------------------
Run through the master, each fault (and two at once) with ``fdi.accommodate``
true and false, plus fault-free references; RMS tracking error
``sqrt(mean(e1^2 + e2^2) / 2)`` (deg) over ``t > 1 s``.

Metrics are :mod:`workflows.evaluate`'s (``compute`` on the sampled series;
start-up 0.5 s, sustained alarm = 3 samples, post-fault window 0.5 s,
visible = effect above 3 noise std; docs/FDI.md). Each target is measured on
the *tuning* set (seeds and fault windows the detector was tuned on) and on a
*held-out* set (other seeds, other onset and clear times), reported
separately.

The module also keeps the numpy replicas of the closed loop the unit tests use
(:func:`simulate_lap`, :func:`measure`, :func:`simulate_closed_loop`): no FMUs
needed there.
"""
from __future__ import annotations

import argparse
import copy
import difflib
import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import arm  # noqa: E402
from models.channels import LAP, LAP_SAMPLES, SAMPLE_PERIOD, SIGMA_DEFAULT  # noqa: E402
from models.fdi_model import (calibrate_fdi_model, fdi_model_block, parameter_vector,  # noqa: E402
                              run)
from models.plant import plant_block  # noqa: E402

TS = SAMPLE_PERIOD   # detector / sensor sample period (s)
H = 0.001            # plant and controller step (s)
N_LAP = LAP_SAMPLES  # samples in one lap (LAP = 6.28 s)
SIGMA = np.array(SIGMA_DEFAULT)
ALGORITHMS = ("gauss-seidel", "jacobi")
#: Fault kinds of the target table: name -> (sensors' kind code, size of channel c).
KINDS = {
    "bias10": (1, lambda c: 10 * SIGMA[c]),
    "bias5": (1, lambda c: 5 * SIGMA[c]),
    "stuck": (3, lambda c: 0.0),
    "drift10": (2, lambda c: 10 * SIGMA[c]),        # 10 noise std per second
    "gain1.2": (4, lambda c: 0.2),
}
CAL_SEEDS = tuple(range(1001, 1006))      # as fit-fdi (SEED_BASE + 1..5)


@dataclass(frozen=True)
class CaseSet:
    """Seeds and fault windows ``[(t_on, t_off), ...]`` (s) of one evaluation set."""

    name: str
    seeds: tuple
    windows: tuple
    pair_window: tuple
    loop_window: tuple


TUNING = CaseSet("tuning", tuple(range(1, 6)), ((1.0, 2.0), (3.5, 4.5)), (2.0, 3.0), (2.0, 3.0))
HELD_OUT = CaseSet("held-out", tuple(range(101, 106)), ((0.7, 1.5), (2.63, 3.87), (5.01, 5.72)),
                   (3.33, 4.61), (3.61, 4.42))
#: Channel pairs with two simultaneous 10-sigma biases (0-based): every pair.
PAIRS = tuple((a, b) for a in range(6) for b in range(a + 1, 6))


# ====================================================================== fault-free laps
def _scenario_hash(name):
    """Content hash of a shipped scenario and the FMUs whose outputs the laps hold."""
    import cosim
    from workflows.paths import build_root
    h = hashlib.sha256(Path(cosim.describe(name).origin).read_bytes())
    for fmu in ("arm2dof", "adaptive", "trajectory", "sensors"):
        path = Path(build_root()) / "fmus" / f"{fmu}.fmu"
        h.update(path.read_bytes() if path.exists() else b"")
    return h.hexdigest()[:16]


def record_laps(algorithm, seeds, cache_dir=None):
    """Fault-free laps of the ``fdi_model`` scenario through the master, one per seed.

    Returns ``dict(time (n), Z (R, n, 6), TAU (R, n, 2), REF (R, n, 6))`` at the
    sample instants: the measurements and the torque the detector received, and
    the plant's outputs (the fault-free reference of the visibility rule).
    Cached in ``cache_dir`` by scenario and FMU content.
    """
    import cosim
    from workflows.evaluate import lap_rows
    cosim.load("fdi_model")             # builds what is missing, so the hash sees the FMUs
    key = _scenario_hash("fdi_model")
    cols = ([f"sensors.z[{i}]" for i in range(1, 7)] + ["controller.tau[1]", "controller.tau[2]"]
            + [f"plant.{s}[{i}]" for s in ("q", "dq", "ddq") for i in (1, 2)])
    laps = []
    for seed in seeds:
        path = Path(cache_dir) / f"lap_{algorithm}_{seed}_{key}.npz" if cache_dir else None
        if path is not None and path.exists():
            laps.append(dict(np.load(path)))
            continue
        system = cosim.load("fdi_model")
        for i in range(1, 5):
            system.set(f"sensors.fault[{i}].sensor", 0)
        system.set("sensors.seed", int(seed))
        res = system.simulate(stop_time=LAP, algorithm=algorithm, record=cols, progress=False,
                              timing=False)
        rows = lap_rows(res.time)
        lap = {"time": res.time[rows],
               "data": np.column_stack([np.asarray(res[c], float)[rows] for c in cols])}
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, **lap)
        laps.append(lap)
    data = np.stack([lap["data"] for lap in laps])
    return {"time": laps[0]["time"], "Z": data[:, :, 0:6], "TAU": data[:, :, 6:8],
            "REF": data[:, :, 8:14]}


def inject(z, t, faults):
    """Faulty copy of measurements ``z`` (n, 6) and the truth mask, as the sensors block does.

    ``faults``: sequence of ``(channel 0..5, kind code, size, t_on, t_off)``.
    """
    z = np.array(z, float)
    truth = np.zeros(z.shape, bool)
    for c, kind, size, t_on, t_off in faults:
        on = (t >= t_on - 1e-9) & (t < t_off - 1e-9)
        truth[:, c] |= on
        x = z[on, c]
        if kind == 1:
            z[on, c] = x + size
        elif kind == 2:
            z[on, c] = x + size * (t[on] - t_on)
        elif kind == 3:
            z[on, c] = x[0] if x.size else x
        elif kind == 4:
            z[on, c] = x * (1 + size)
        else:
            raise ValueError(f"unknown fault kind {kind}")
    return z, truth


# ====================================================================== metrics
def metrics_of(t, truth, res, r, z, z_free, lag=0):
    """workflows.evaluate's metrics of replayed run ``r`` (exact effects: reference = fault-free z).

    ``lag`` (samples): compare the detector's outputs at ``k + lag`` with the truth at ``k``.
    Under a Jacobi master the detector's inputs at ``t_k`` hold the sample of ``t_{k-1}`` (every
    connection one communication step late), so no detector can answer before ``lag = 1``; the
    aligned figures measure the detector, the literal ones (``lag = 0``) the whole chain.
    """
    from workflows.evaluate import Series, compute
    n = len(t) - lag
    faulty = res.get("faulty")
    series = Series(t=t[:n], truth=truth[:n], alarm=res["alarm"][r][lag:], sensor=res["sensor"][r][lag:],
                    faulty=None if faulty is None else faulty[r][lag:], z=z[:n], reference=z_free[:n])
    return compute(series, detector="fdi_model", sigma=SIGMA)


def _pool(metrics):
    """Pool per-run metrics into the table's figures (sample-weighted)."""
    out = {}

    def wmean(values, weights):
        v, w = np.asarray(values, float), np.asarray(weights, float)
        ok = np.isfinite(v) & (w > 0)
        return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")

    out["detection"] = wmean([m.detection_rate for m in metrics], [m.n_faulty for m in metrics])
    n_alarmed = [m.detection_rate * m.n_faulty for m in metrics]
    out["isolation"] = wmean([m.isolation_accuracy for m in metrics], n_alarmed)
    out["detection_visible"] = wmean([m.detection_rate_visible for m in metrics],
                                     [m.n_visible for m in metrics])
    out["isolation_visible"] = wmean([m.isolation_accuracy_visible for m in metrics],
                                     [m.detection_rate_visible * m.n_visible for m in metrics])
    eps = [e for m in metrics for e in m.episodes]
    delays = [e.delay for e in eps]
    out["delay_max_ms"] = (float("inf") if any(d is None for d in delays)
                           else 1e3 * max(delays)) if delays else float("nan")
    ends = [e.alarm_end for e in eps if e.post_samples]
    out["alarm_end_max_ms"] = (float("inf") if any(v is None for v in ends)
                               else 1e3 * max(ends)) if ends else float("nan")
    free = [(m.false_alarm_rate, m.window_samples["nominal"] + m.window_samples["post"])
            for m in metrics]
    out["false_alarms"] = wmean(*zip(*free))
    out["false_alarms_post"] = wmean([m.false_alarm_rate_post for m in metrics],
                                     [m.window_samples["post"] for m in metrics])
    out["false_alarms_nominal"] = wmean([m.false_alarm_rate_nominal for m in metrics],
                                        [m.window_samples["nominal"] for m in metrics])
    return out


# ====================================================================== open-loop table
def _batch(laps, set_, kinds, channels):
    """Cases of one set: single faults (kind x channel x seed) on ``set_.windows``, pairs of
    10-sigma biases on ``set_.pair_window``, and the fault-free laps."""
    cases = []
    for r in range(len(set_.seeds)):
        cases.append(("free", None, r, []))
        for kind in kinds:
            code, size = KINDS[kind]
            for c in channels:
                cases.append((kind, (c,), r, [(c, code, size(c), a, b) for a, b in set_.windows]))
        for a, b in PAIRS:
            cases.append(("pair", (a, b), r, [(c, 1, 10 * SIGMA[c], *set_.pair_window)
                                             for c in (a, b)]))
    return cases


#: Input latency of the detector (samples) under each master algorithm, for aligned figures.
LATENCY = {"gauss-seidel": 0, "jacobi": 1}


def open_loop(block, params, laps, set_, algorithm, kinds, channels, chunk=60):
    """Run every case of ``set_`` under ``algorithm``.

    Returns ``(aligned, literal)``: the pooled figures with the detector's outputs compared
    with the truth one input latency later (:data:`LATENCY`, see :func:`metrics_of`), and as
    recorded; the same table twice under Gauss-Seidel.
    """
    from workflows.evaluate import in_startup
    lags = sorted({LATENCY[algorithm], 0}, reverse=True)
    t = laps["time"]
    cases = _batch(laps, set_, kinds, channels)
    found = {lag: {} for lag in lags}
    free_alarms = []     # (seed, instant) of every alarmed sample of the fault-free laps after start-up
    for start in range(0, len(cases), chunk):
        part = cases[start:start + chunk]
        Z, truths = zip(*[inject(laps["Z"][r], t, faults) for _, _, r, faults in part])
        res = run(block, np.stack(Z), np.stack([laps["TAU"][r] for _, _, r, _ in part]), params,
                  TS, timing=algorithm)
        for i, (kind, chans, r, _) in enumerate(part):
            if kind == "free":
                free_alarms += [(set_.seeds[r], float(v)) for v in t[res["alarm"][i] & ~in_startup(t)]]
            for lag in lags:
                m = metrics_of(t, truths[i], res, i, Z[i], laps["Z"][r], lag)
                found[lag].setdefault((kind, chans), []).append((m, res["faulty"][i], truths[i]))
    tables = []
    for lag in lags:
        table = {}
        for (kind, chans), runs in found[lag].items():
            fig = _pool([m for m, _, _ in runs])
            if kind == "pair":
                fig.update(_pair_figures(t, runs, set_.pair_window, lag))
            table[(kind, chans)] = fig
        table[("free", None)]["alarmed_at"] = free_alarms
        tables.append(table)
    return tables[0], tables[-1]


def _alarmed_at(instants, most=12):
    """Where the fault-free laps alarmed, ``(seed, instant)`` pairs grouped by seed: the fault runs
    of a seed see the same data outside their fault windows, so a lone fault-free blip can fail
    every row's nominal false-alarm check of a small set."""
    if not instants:
        return ""
    by_seed = {}
    for seed, t in instants:
        by_seed.setdefault(seed, []).append(f"{t:.2f}")
    text = "; ".join(f"seed {seed} at {', '.join(ts)} s" for seed, ts in list(by_seed.items())[:most])
    return (f" (alarmed: {text}{'; ...' if len(by_seed) > most else ''}; the fault runs of that seed "
            "see the same data outside their fault windows, and count such samples as nominal false "
            "alarms where they recur)")


#: The two-fault figures start this long (s) after the pair's onset.
PAIR_SETTLE = 0.1


def _pair_figures(t, runs, window, lag=0, settle=PAIR_SETTLE):
    """Two simultaneous faults: share of faulty samples >= ``settle`` s after onset with both
    channels flagged; share of faulty samples with a healthy channel flagged (outputs compared
    ``lag`` samples late, as :func:`metrics_of`)."""
    n = len(t) - lag
    late = (t[:n] >= window[0] + settle - 1e-9) & (t[:n] < window[1] - 1e-9)
    both = healthy = n_late = n_on = 0
    for _, faulty, truth in runs:
        faulty, truth = faulty[lag:], truth[:n]
        on = truth.any(axis=1)
        both += int(np.all(faulty[late] | ~truth[late], axis=1).sum())
        healthy += int(np.any(faulty[on] & ~truth[on], axis=1).sum())
        n_late += int(late.sum())
        n_on += int(on.sum())
    return {"both_flagged": both / n_late, "healthy_flagged": healthy / n_on}


# ====================================================================== closed loop
def closed_loop_run(algorithm, faults, accommodate, seed, params=None):
    """One ``fdi_closed_loop`` run through the master.

    ``faults``: ``(channel 0..5, kind code, size, t_on, t_off)``; returns
    ``dict(completed, t_end, rms_deg, metrics)``.
    """
    import cosim
    from cosim.errors import CosimError
    from workflows.evaluate import evaluate
    system = cosim.load("fdi_closed_loop")
    for i in range(1, 5):
        system.set(f"sensors.fault[{i}].sensor", 0)
    for i, (c, kind, size, t_on, t_off) in enumerate(faults, 1):
        for name, value in (("sensor", c + 1), ("kind", kind), ("size", size), ("t_on", t_on),
                            ("t_off", t_off)):
            system.set(f"sensors.fault[{i}].{name}", value)
    system.set("sensors.seed", int(seed))
    system.set("fdi.accommodate", bool(accommodate))
    for name, value in (params or {}).items():
        system.set(f"fdi.{name}", value)
    try:
        res = system.simulate(stop_time=LAP, algorithm=algorithm, progress=False, timing=False)
        completed = True
    except CosimError as err:
        res, completed = err.partial, False
    t = res.time
    e = np.degrees(np.column_stack([res[f"trajectory.qd[{i}]"] - res[f"plant.q[{i}]"]
                                    for i in (1, 2)]))
    late = t > 1.0
    rms = float(np.sqrt(np.mean(e[late] ** 2))) if completed and late.any() else float("inf")
    metrics = evaluate(res, sigma=SIGMA) if completed else None
    return {"completed": completed, "t_end": float(t[-1]), "rms_deg": rms, "metrics": metrics}


def closed_loop(set_, algorithm, kinds, channels, pairs, seeds, params=None, progress=None):
    """The closed-loop table of one set under ``algorithm``."""
    rows = {}
    configs = [("free", ())] + [(k, (c,)) for k in kinds for c in channels] + \
        [("pair", p) for p in pairs]
    for kind, chans in configs:
        for seed in seeds:
            if kind == "free":
                faults = []
            elif kind == "pair":
                faults = [(c, 1, 10 * SIGMA[c], *set_.loop_window) for c in chans]
            else:
                code, size = KINDS[kind]
                faults = [(chans[0], code, size(chans[0]), *set_.loop_window)]
            on = closed_loop_run(algorithm, faults, True, seed, params)
            off = closed_loop_run(algorithm, faults, False, seed, params)
            rows.setdefault((kind, chans), []).append((on, off))
            if progress:
                progress(f"{set_.name} {algorithm} {kind} {chans} seed {seed}: rms on "
                         f"{on['rms_deg']:.3f} off {off['rms_deg']:.3f} deg")
    return rows


# ====================================================================== the table
TARGETS = {
    "bias10": "detection >= 99 %, isolation >= 99 %, delay <= 50 ms",
    "visible": "detection >= 95 %, isolation >= 95 % of visible samples",
    "bias5": "detection >= 90 % (where the detectability floor is below 5 sigma)",
    "false": "nominal false alarms <= 0.1 % per sample after start-up (FA_nom) and the alarm over "
             "<= 200 ms after t_off (end_ms); FA_all also counts the alarmed samples of that "
             "recovery and any later one in the 0.5 s post-fault window",
    "pair": "both flagged >= 90 % after 100 ms; healthy flagged <= 1 %; the alarm over <= 200 ms "
            "after t_off and nominal false alarms <= 0.1 %, as for one fault",
    "loop": "never diverges; RMS(t > 1 s) <= max(2x fault-free, 1.2x accommodate=false)",
}


def _pct(x):
    return "  n/a " if not np.isfinite(x) else f"{100 * x:6.2f}"


def drift_floor_of(laps, set_, alpha):
    """The drift floor (:func:`models.detectability.drift_floor`) of the table's drift on the
    set's first lap, at the set's onsets and the detector's ``alpha``."""
    from models.detectability import drift_floor
    rate = KINDS["drift10"][1](0) / SIGMA[0]
    horizon = min(b - a for a, b in set_.windows)
    return drift_floor(laps["time"], laps["REF"][0], laps["TAU"][0], SIGMA, rate=rate, alpha=alpha,
                       horizon=horizon, onsets=[a for a, _ in set_.windows])


def print_drift_floor(table, floor, channels, out=print):
    """One line per channel: the earliest detection of the table's drift any test can make,
    against the visible-sample rule and the run's delay."""
    from workflows.evaluate import VISIBLE_K
    visible_ms = 1e3 * VISIBLE_K / floor.rate
    out(f"drift floor (models.detectability.drift_floor; onset known, alpha {floor.alpha:g}, power "
        f"{floor.power:g}): the earliest any test detects a {floor.rate:g} sigma/s drift, against "
        f"visible from {visible_ms:.0f} ms and this table's delay (max over seeds and windows):")
    def earliest(c):
        if np.isnan(floor.high[c]):
            return f"not within {1e3 * floor.horizon:.0f} ms"
        return f"{1e3 * floor.high[c]:.0f} ms ({floor.rate * floor.high[c]:.1f} sigma)"
    out("  " + ", ".join(f"z{c + 1} {earliest(c)} vs {table[('drift10', (c,))]['delay_max_ms']:.0f}"
                         for c in channels))


def print_open_loop(table, set_, algorithm, kinds, channels, out=print):
    """Print the open-loop figures with pass/fail; return the list of failed checks."""
    failed = []

    def verdict(ok, what):
        if ok is None:          # nothing to judge (no visible sample: windows too short)
            return "n/a"
        if not ok:
            failed.append(f"{set_.name}/{algorithm}: {what}")
        return "pass" if ok else "FAIL"

    out(f"\n== open loop, {set_.name} set (seeds {set_.seeds[0]}..{set_.seeds[-1]}, fault windows "
        f"{', '.join(f'[{a:g}, {b:g})' for a, b in set_.windows)} s), {algorithm}")
    out("kind     chan  detect%  isol%  vis.det%  vis.iso%  delay_ms  FA_nom%  FA_all%  end_ms  verdict")
    for kind in kinds:
        for c in channels:
            f = table[(kind, (c,))]
            if kind == "bias10":
                ok = f["detection"] >= 0.99 and f["isolation"] >= 0.99 and f["delay_max_ms"] <= 50
            elif kind == "bias5":
                ok = f["detection"] >= 0.90
            else:
                ok = (None if np.isnan(f["detection_visible"])
                      else f["detection_visible"] >= 0.95 and f["isolation_visible"] >= 0.95)
            ok_fa = f["false_alarms_nominal"] <= 1e-3 and f["alarm_end_max_ms"] <= 200
            out(f"{kind:8s} z[{c + 1}] {_pct(f['detection'])} {_pct(f['isolation'])} "
                f"{_pct(f['detection_visible'])}   {_pct(f['isolation_visible'])}"
                f"   {f['delay_max_ms']:7.0f}  {100 * f['false_alarms_nominal']:6.3f}   "
                f"{100 * f['false_alarms']:6.3f}  {f['alarm_end_max_ms']:6.0f}  "
                f"{verdict(ok, f'{kind} z[{c + 1}]')}/{verdict(ok_fa, f'{kind} z[{c + 1}] false alarms')}")
    free = table[("free", None)]
    out(f"fault-free laps: false alarms after start-up {100 * free['false_alarms']:.3f} % "
        f"{verdict(free['false_alarms'] <= 1e-3, 'fault-free false alarms')}" + _alarmed_at(free["alarmed_at"]))
    worst_both = min(table[("pair", p)]["both_flagged"] for p in PAIRS)
    worst_healthy = max(table[("pair", p)]["healthy_flagged"] for p in PAIRS)
    out("two simultaneous 10-sigma biases, both flagged % (healthy flagged %): " + ", ".join(
        f"z{a + 1}+z{b + 1} {100 * table[('pair', (a, b))]['both_flagged']:.1f} "
        f"({100 * table[('pair', (a, b))]['healthy_flagged']:.1f})" for a, b in PAIRS))
    out(f"  worst: both {100 * worst_both:.1f} %, healthy {100 * worst_healthy:.2f} % "
        f"{verdict(worst_both >= 0.9 and worst_healthy <= 0.01, 'two faults')}")
    # (the recovery of a pair is held to the single faults' rule: both faults end together)
    worst_end = max(table[("pair", p)]["alarm_end_max_ms"] for p in PAIRS)
    worst_fa = max(table[("pair", p)]["false_alarms_nominal"] for p in PAIRS)
    out(f"  after two faults: alarm over <= {worst_end:.0f} ms after t_off, false alarms outside the "
        f"post-fault window <= {100 * worst_fa:.3f} % "
        f"{verdict(worst_end <= 200 and worst_fa <= 1e-3, 'two faults false alarms')}")
    return failed


def print_literal(literal, aligned, out=print):
    """One line: the key figures as recorded, without the input-latency alignment."""
    def worst(table, kind, key, pick=min):
        return pick(v[key] for (k, _), v in table.items() if k == kind)
    out(f"  as recorded (no latency alignment): bias10 detection >= "
        f"{100 * worst(literal, 'bias10', 'detection'):.1f} % (aligned "
        f"{100 * worst(aligned, 'bias10', 'detection'):.1f} %), delay <= "
        f"{worst(literal, 'bias10', 'delay_max_ms', max):.0f} ms, false alarms after start-up "
        f"(fault runs) <= {100 * worst(literal, 'bias10', 'false_alarms', max):.2f} % (aligned "
        f"{100 * worst(aligned, 'bias10', 'false_alarms', max):.2f} %), alarm over <= "
        f"{worst(literal, 'bias10', 'alarm_end_max_ms', max):.0f} ms after t_off")


def print_closed_loop(rows, set_, algorithm, out=print):
    """Print the closed-loop figures with pass/fail; return the failed checks."""
    failed = []
    free = rows[("free", ())]
    rms_free = float(np.mean([on["rms_deg"] for on, _ in free]))
    out(f"\n== closed loop (fdi_closed_loop), {set_.name} set, fault window "
        f"[{set_.loop_window[0]:g}, {set_.loop_window[1]:g}) s, {algorithm}: fault-free RMS "
        f"{rms_free:.4f} deg (accommodate=false {np.mean([off['rms_deg'] for _, off in free]):.4f})")
    out("fault          RMS on   RMS off  bound    det%   FA%    verdict")
    for (kind, chans), runs in rows.items():
        if kind == "free":
            continue
        for on, off in runs:
            bound = max(2 * rms_free, 1.2 * off["rms_deg"])
            ok = on["completed"] and on["rms_deg"] <= bound
            m = on["metrics"]
            name = f"{kind} " + "+".join(f"z{c + 1}" for c in chans)
            det = _pct(m.detection_rate) if m else "  -   "
            fa = f"{100 * m.false_alarm_rate:5.2f}" if m else "  -  "
            out(f"{name:14s} {on['rms_deg']:7.4f}  {off['rms_deg']:7.4f}  {bound:7.4f}  {det} {fa}  "
                f"{'pass' if ok else 'FAIL'}{'' if on['completed'] else ' (diverged at t = %.3f s)' % on['t_end']}")
            if not ok:
                failed.append(f"{set_.name}/{algorithm}: closed loop {name}")
    return failed


def calibration(cache_dir, base=None):
    """The detector's residual scales, calibrated as ``armcosim fit-fdi`` does (GS laps,
    seeds 1001..1005), so the table measures what users get; for the parameters ``base``
    (``--recalibrate``: the ``--set`` values) instead of the defaults if given."""
    laps = record_laps("gauss-seidel", CAL_SEEDS, cache_dir)
    recs = []
    for r in range(len(CAL_SEEDS)):
        rec = {"time": laps["time"]}
        rec.update({f"sensors.z[{i + 1}]": laps["Z"][r, :, i] for i in range(6)})
        rec.update({f"controller.tau[{i + 1}]": laps["TAU"][r, :, i] for i in range(2)})
        recs.append(rec)
    return calibrate_fdi_model(recs, base=base)


def cosim_check(block, params, algorithm, cache_dir, cases=((1, "bias10"), (3, "stuck"))):
    """Replay vs. FMUs: a few open-loop faults through the master; the detector's outputs
    must equal the replay's sample for sample. Returns the number of differing samples."""
    import cosim
    from workflows.evaluate import lap_rows
    laps = record_laps(algorithm, (TUNING.seeds[0],), cache_dir)
    t = laps["time"]
    diff = 0
    for c, kind in cases:
        code, size = KINDS[kind]
        faults = [(c, code, size(c), *TUNING.windows[0])]
        z, _ = inject(laps["Z"][0], t, faults)
        res = run(block, z[None], laps["TAU"][:1], params, TS, timing=algorithm)
        system = cosim.load("fdi_model")
        for i in range(1, 5):
            system.set(f"sensors.fault[{i}].sensor", 0)
        system.set("sensors.seed", TUNING.seeds[0])
        for name, value in (("sensor", c + 1), ("kind", code), ("size", size(c)),
                            ("t_on", faults[0][3]), ("t_off", faults[0][4])):
            system.set(f"sensors.fault[1].{name}", value)
        for name, value in params.items():
            system.set(f"fdi.{name}", value)
        out = system.simulate(stop_time=LAP, algorithm=algorithm, progress=False, timing=False)
        rows = lap_rows(out.time)
        alarm = np.asarray(out["fdi.alarm"])[rows] > 0.5
        # stuck under Jacobi: the held value is the committed sample, not the one read
        n = int((alarm != res["alarm"][0]).sum())
        print(f"  cosim check {algorithm} {kind} z[{c + 1}]: {n} of {len(rows)} alarm samples "
              "differ from the replay")
        diff += n if kind != "stuck" or algorithm == "gauss-seidel" else 0
    return diff


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true",
                    help="full table: closed loop with every kind, channel and pair, 2 seeds")
    ap.add_argument("--quick", action="store_true", help="smoke run (2 seeds, few cases)")
    ap.add_argument("--sets", default="tuning,held-out", help="evaluation sets to run")
    ap.add_argument("--seeds", help="an evaluation set of your own: sensor seeds, e.g. 201-205 or 7,11,13 "
                    "(with --windows; replaces --sets)")
    ap.add_argument("--windows", help="its fault windows t_on:t_off,... in s, e.g. 0.9:1.8,3.2:4.1; the "
                    "first holds the two-fault and closed-loop cases")
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS))
    ap.add_argument("--no-closed-loop", action="store_true", help="open-loop table only")
    add_override_options(ap, prefix="fdi.")
    ap.add_argument("--cosim", action="store_true",
                    help="check the numpy replay against the FMUs on a few cases")
    ap.add_argument("--cache", type=Path, default=Path("build/eval_fdi_model"),
                    help="where recorded fault-free laps are kept")
    ap.add_argument("--out", type=Path, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    t0 = time.time()
    sets = {s.name: s for s in (TUNING, HELD_OUT)}
    if args.seeds or args.windows:
        chosen = [custom_set(ap, args.seeds, args.windows)]
    else:
        unknown = [n for n in args.sets.split(",") if n not in sets]
        if unknown:
            ap.error(f"--sets {args.sets!r}: no set {', '.join(map(repr, unknown))}; the sets are "
                     f"{', '.join(sets)}")
        chosen = [sets[n] for n in args.sets.split(",")]
    algorithms = args.algorithms.split(",")
    kinds, channels = list(KINDS), list(range(6))
    loop_kinds, loop_pairs, loop_seeds = ["bias10", "stuck"], [(1, 3)], 1
    if args.full:
        loop_kinds, loop_pairs, loop_seeds = list(KINDS), [(1, 3), (0, 2), (4, 5), (1, 5)], 2
    if args.quick:
        chosen = [replace_seeds(s, s.seeds[:2]) for s in chosen]
        loop_kinds, loop_pairs = ["bias10"], [(1, 3)]
    print("targets (issue #9):")
    for key, text in TARGETS.items():
        print(f"  {key:8s} {text}")
    print("Jacobi figures are aligned to the master's one-sample input latency (see metrics_of); "
          "the key figures as recorded follow each Jacobi table.")
    block = fdi_model_block()
    overrides = detector_overrides(ap, args.set, block, prefix="fdi.")
    cache_directory(ap, args.cache)
    scales, params = detector_params(args.cache, overrides, args.recalibrate)
    print("calibration (fit-fdi's laps" + (", for the --set values" if args.recalibrate else "") + "):",
          {k: round(v, 4) for k, v in scales.items()})
    failed, report = [], {"params": params}
    alpha = float(parameter_vector(block, params)[block.index("p", "alpha")])
    for set_ in chosen:
        for algorithm in algorithms:
            laps = record_laps(algorithm, set_.seeds, args.cache)
            table, literal = open_loop(block, params, laps, set_, algorithm, kinds, channels)
            failed += print_open_loop(table, set_, algorithm, kinds, channels)
            if "drift10" in kinds:
                floor = drift_floor_of(laps, set_, alpha)
                print_drift_floor(table, floor, channels)
                report[f"drift-floor/{set_.name}/{algorithm}"] = floor.to_dict()
            if LATENCY[algorithm]:
                print_literal(literal, table)
            report[f"open/{set_.name}/{algorithm}"] = {f"{k}/{c}": v for (k, c), v in table.items()}
            report[f"open-literal/{set_.name}/{algorithm}"] = {f"{k}/{c}": v
                                                               for (k, c), v in literal.items()}
    if not args.no_closed_loop:
        for set_ in chosen:
            for algorithm in algorithms:
                rows = closed_loop(set_, algorithm, loop_kinds, channels, loop_pairs,
                                   set_.seeds[:loop_seeds], params)
                failed += print_closed_loop(rows, set_, algorithm)
                report[f"loop/{set_.name}/{algorithm}"] = {
                    f"{k}/{c}": [{"on": on["rms_deg"], "off": off["rms_deg"],
                                  "completed": on["completed"]} for on, off in v]
                    for (k, c), v in rows.items()}
    if args.cosim:
        for algorithm in algorithms:
            if cosim_check(block, params, algorithm, args.cache):
                failed.append(f"cosim check {algorithm}: replay and FMUs differ")
    print(f"\n{len(failed)} failed checks" + (":\n  " + "\n  ".join(failed) if failed else ""))
    print(f"total {time.time() - t0:.0f} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1, default=float))
    return failed


def add_override_options(parser, prefix=""):
    """``--set [prefix]NAME=VALUE`` (repeatable) and ``--recalibrate``, as the fdi_model
    benchmarks take them (:func:`detector_overrides`, :func:`detector_params`)."""
    parser.add_argument("--set", action="append", default=[], metavar=f"{prefix}NAME=VALUE",
                        help="override a detector parameter (after the default calibration; see "
                             "--recalibrate)")
    parser.add_argument("--recalibrate", action="store_true",
                        help="calibrate the residual scales for the --set values (a parameter of the "
                             "observers changes the residuals' spread) instead of the defaults")


def detector_params(cache_dir, overrides, recalibrate=False):
    """``(scales, params)``: the calibrated residual scales (for ``overrides`` if ``recalibrate``,
    else for the defaults) and the detector parameters, the scales with ``overrides`` on top."""
    scales = calibration(cache_dir, overrides if recalibrate else None)
    return scales, {**scales, **overrides}


def detector_overrides(parser, items, block, prefix=""):
    """``{name: value}`` from ``--set [prefix]NAME=VALUE`` items, checked against ``block``'s
    parameters; a malformed item or an unknown name ends the program through ``parser.error``
    (exit 2, the item and what would fix it)."""
    names = [v.name for v in block.parameters]
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().removeprefix(prefix)
        try:
            number = float(value)
        except ValueError:
            number = None
        if not sep or number is None:
            parser.error(f"--set {item!r}: expected {prefix}NAME=NUMBER, e.g. --set {prefix}alpha=1e-4")
        if name not in names:
            close = difflib.get_close_matches(name, names, n=3)
            parser.error(f"--set {item!r}: {block.name} has no parameter {name!r}"
                         + (f" (did you mean {', '.join(close)}?)" if close
                            else "; its parameters are listed in docs/blocks.md"))
        out[name] = number
    return out


def parse_seeds(parser, seeds):
    """The seeds of ``--seeds`` (``201-205``, ``7,11,13`` or both) as a list; a malformed item ends
    the program through ``parser.error`` (exit 2)."""
    try:
        chosen = []
        for item in seeds.split(","):
            first, dash, last = item.strip().partition("-")
            if dash and int(last) < int(first):
                parser.error(f"--seeds {seeds!r}: the range {item.strip()!r} is empty (write it low-high)")
            chosen += list(range(int(first), int(last) + 1)) if dash else [int(first)]
    except ValueError:
        parser.error(f"--seeds {seeds!r}: expected integers or ranges, e.g. 201-205 or 7,11,13")
    if not chosen or any(s < 0 for s in chosen):
        parser.error(f"--seeds {seeds!r}: expected at least one seed >= 0")
    return chosen


def cache_directory(parser, path):
    """``--cache`` made if missing; one that cannot be made ends the program through
    ``parser.error`` (exit 2) before any lap runs."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--cache {str(path)!r}: cannot make the directory for the recorded laps "
                     f"({exc.strerror or exc}); pass a writable one")
    return path


def custom_set(parser, seeds, windows):
    """The evaluation set of ``--seeds`` and ``--windows``; a malformed or missing item ends the
    program through ``parser.error`` (exit 2, the item and what would fix it). Windows start
    after the start-up window, end within the lap and leave a post-fault window between them."""
    from workflows.evaluate import POST_WINDOW, STARTUP
    if not seeds or not windows:
        parser.error("--seeds and --windows go together, e.g. --seeds 201-205 --windows 0.9:1.8,3.2:4.1")
    chosen = parse_seeds(parser, seeds)
    spans = []
    for item in windows.split(","):
        try:
            on, off = (float(x) for x in item.split(":"))
        except ValueError:
            parser.error(f"--windows {windows!r}: {item!r} is not t_on:t_off in seconds, e.g. 0.9:1.8")
        if not (STARTUP <= on < off <= LAP):
            parser.error(f"--windows {windows!r}: {item!r} must satisfy {STARTUP:g} <= t_on < t_off <= "
                         f"{LAP:g} (after the start-up window, within the lap)")
        if off - on < TS - 1e-9:
            parser.error(f"--windows {windows!r}: {item!r} is shorter than one sample ({TS:g} s); "
                         "a fault needs at least one")
        spans.append((on, off))
    spans.sort()
    if spans[0][1] - spans[0][0] < PAIR_SETTLE + TS - 1e-9:
        parser.error(f"--windows {windows!r}: the first window holds the two-fault case, judged from "
                     f"{PAIR_SETTLE:g} s after its onset: make it at least {PAIR_SETTLE + TS:g} s long")
    for (_, off), (on, _) in zip(spans, spans[1:]):
        if on < off + POST_WINDOW:
            parser.error(f"--windows {windows!r}: windows must be {POST_WINDOW:g} s apart (a post-fault "
                         "window between them), not overlap")
    return CaseSet("custom", tuple(chosen), tuple(spans), spans[0], spans[0])


def replace_seeds(set_, seeds):
    from dataclasses import replace
    return replace(set_, seeds=tuple(seeds))


# ====================================================================== numpy replicas (tests)
def desired_functions(a=1.5, b=1.0, omega=1.0, l1=1.0, l2=1.0):
    """CasADi function t -> (qd, dqd, ddqd) for the ellipse, elbow branch +acos."""
    t = ca.SX.sym("t")
    x, y = a * ca.cos(omega * t), b * ca.sin(omega * t)
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    q2 = ca.acos(c2)
    q1 = ca.atan2(y, x) - ca.atan2(l2 * ca.sin(q2), l1 + l2 * ca.cos(q2))
    qd = ca.vertcat(q1, q2)
    dqd = ca.jacobian(qd, t)
    ddqd = ca.jacobian(dqd, t)
    return ca.Function("desired", [t], [qd, dqd, ddqd])


def _adaptive_controller(theta0=(1.0, 1.0, 1.0, 3.0, 3.0)):
    """The nn scenario's controller: models.controllers.adaptive_block with theta0 as trained."""
    from models.controllers import adaptive_block
    blk = adaptive_block()
    p = np.array(blk.default_vector("p"))
    for i, v in enumerate(theta0):
        p[blk.index("p", f"theta0[{i + 1}]")] = v
    th, u = ca.SX.sym("th", 5), ca.SX.sym("u", len(blk.inputs))
    y = blk.outputs_function(0, th, ca.DM(0, 1), u, p)
    return ca.Function("adaptive", [th, u], [y[0:2], blk.derivatives(0, th, ca.DM(0, 1), u, p)]), \
        np.array(blk.initial(0, np.zeros(5), ca.DM(0, 1), np.zeros(len(blk.inputs)), p)[0]).ravel()


def _plant_step():
    """``f(x, u)`` (plant derivatives) and one RK4 step of ``H`` with the input held."""
    plant = plant_block()
    p_plant = ca.DM(plant.default_vector("p"))
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [plant.derivatives(0, xs, ca.DM(0, 1), us, p_plant)])
    k1 = f(xs, us)
    k2 = f(xs + H / 2 * k1, us)
    k3 = f(xs + H / 2 * k2, us)
    k4 = f(xs + H * k3, us)
    return f, ca.Function("step", [xs, us], [xs + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4), k1])


def _desired_grid(n_steps):
    tgrid = np.arange(n_steps) * H
    des = desired_functions().map(n_steps)(tgrid.reshape(1, -1))
    qd_all, dqd_all, ddqd_all = (np.array(des[i]) for i in range(3))
    qd_all[0] = np.unwrap(qd_all[0])
    return tgrid, qd_all, dqd_all, ddqd_all


def simulate_lap(n_samples=N_LAP, d=(1.0, 1.0), start_fraction=0.95, Kp=200.0, Kv=10.0,
                 torque_lag=False, controller="adaptive"):
    """One lap of the closed loop on the true state in numpy; the sampled truth at 10 ms.

    Returns
    -------
    dict
        ``time`` (n), ``q``, ``dq``, ``ddq``, ``tau``, ``qd`` (n x 2) at the sample
        instants; ``controller`` is ``"adaptive"`` (the nn scenario: Slotine-Li from
        theta = [1 1 1 3 3], adaptation on) or ``"ct"`` (exact computed torque, Kp, Kv);
        ``ddq`` is the plant's acceleration under the torque applied at the instant
        (with ``torque_lag``, under the torque of the step before, while ``tau`` is
        still the new command).
    """
    f, step = _plant_step()
    xs = ca.SX.sym("x", 4)
    qd, dqd, ddqd = ca.SX.sym("qd", 2), ca.SX.sym("dqd", 2), ca.SX.sym("ddqd", 2)
    q, dq = xs[0:2], xs[2:4]
    m = [arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2")]
    v = ddqd + Kv * (dqd - dq) + Kp * (qd - q)
    ctl = ca.Function("ct", [xs, qd, dqd, ddqd],
                      [arm.inverse_dynamics(q, dq, v, *m, arm.NOMINAL["g"])])
    per = round(TS / H)
    n_steps = n_samples * per
    tgrid, qd_all, dqd_all, ddqd_all = _desired_grid(n_steps)
    x = np.concatenate([start_fraction * qd_all[:, 0], start_fraction * dqd_all[:, 0]])
    dist = np.asarray(d, float)
    out = {k: [] for k in ("time", "q", "dq", "ddq", "tau", "qd")}
    tau_prev = None
    if controller == "adaptive":
        adaptive, theta = _adaptive_controller()
    for n in range(n_steps):
        if controller == "adaptive":
            uc = np.concatenate([qd_all[:, n], dqd_all[:, n], ddqd_all[:, n], x[0:2], x[2:4]])
            tau, dtheta = (np.array(v).ravel() for v in adaptive(theta, uc))
            theta = theta + H * dtheta
        else:
            tau = np.array(ctl(x, qd_all[:, n], dqd_all[:, n], ddqd_all[:, n])).ravel()
        x_next, xdot = step(x, np.concatenate([tau, dist]))
        if n % per == 0:
            if torque_lag and tau_prev is not None:
                xdot = f(x, np.concatenate([tau_prev, dist]))
            out["time"].append(tgrid[n])
            out["q"].append(x[0:2].copy())
            out["dq"].append(x[2:4].copy())
            out["ddq"].append(np.array(xdot).ravel()[2:4])
            out["tau"].append(tau)
            out["qd"].append(qd_all[:, n])
        x = np.array(x_next).ravel()
        tau_prev = tau
    return {k: np.array(v) for k, v in out.items()}


def measure(truth, rng, sigma=SIGMA_DEFAULT, faults=()):
    """Noisy channels ``z`` (n x 6) and the truth mask (n x 6) of a :func:`simulate_lap` lap.

    ``faults`` is a sequence of ``(channel 0..5, size, k_on, k_off)`` biases.
    """
    clean = np.hstack([truth["q"], truth["dq"], truth["ddq"]])
    z = clean + rng.standard_normal(clean.shape) * np.asarray(sigma)
    active = np.zeros(clean.shape, bool)
    for c, size, k_on, k_off in faults:
        z[k_on:k_off, c] += size
        active[k_on:k_off, c] = True
    return z, active


def records_from(truth, Z):
    """Fault-free runs as the record dicts calibrate_fdi_model takes."""
    recs = []
    for z in Z:
        r = {"time": truth["time"]}
        for i in range(6):
            r[f"sensors.z[{i + 1}]"] = z[:, i]
        for i in range(2):
            r[f"controller.tau[{i + 1}]"] = truth["tau"][:, i]
        recs.append(r)
    return recs


def simulate_closed_loop(block, params=None, faults=(), seed=0, n_samples=N_LAP, d=(1.0, 1.0),
                         start_fraction=0.95, sigma=SIGMA_DEFAULT):
    """The fdi_closed_loop scenario in numpy: the adaptive controller fed the detector's zhat.

    Mirrors the co-simulation's semantics under Gauss-Seidel: at a sample instant the
    sensors sample the plant's outputs as delivered under the torque of the step before
    (the acceleration before the controller's step response to the new zhat), the
    detector gets that same torque (its torque input is where the master breaks the
    algebraic loop), and the controller's new torque acts from the instant on.
    ``faults`` are ``(channel 0..5, size, k_on, k_off[, kind])``: biases, or with kind
    ``"stuck"`` the channel's reading at ``k_on`` held (size unused), with ``"value"`` the
    reading replaced by ``size`` (e.g. NaN: a dead sensor's driver). Returns the sampled
    truth, the detector's outputs (``run`` layout, one run), the joint errors ``qd - q``
    (rad) at every 1 ms step and the truth mask.
    """
    f, step = _plant_step()
    adaptive, theta = _adaptive_controller()
    per = round(TS / H)
    n_steps = n_samples * per
    _, qd_all, dqd_all, ddqd_all = _desired_grid(n_steps)
    x = np.concatenate([start_fraction * qd_all[:, 0], start_fraction * dqd_all[:, 0]])
    dist = np.asarray(d, float)
    p = parameter_vector(block, params)
    nz = len(block.discrete_states)
    zs = np.array(block.initial(0, [], np.zeros(nz), np.zeros(len(block.inputs)), p)[1]).ravel()
    rng = np.random.default_rng(seed)
    col = {v.name: i for i, v in enumerate(block.outputs)}
    ys, truth, errors, active, states = [], [], [], [], []
    uc0 = np.concatenate([qd_all[:, 0], dqd_all[:, 0], ddqd_all[:, 0], x])
    tau = np.array(adaptive(theta, uc0)[0]).ravel()
    zhat, held = None, {}
    for n in range(n_steps):
        if n % per == 0:
            k = n // per
            clean = np.concatenate([x, np.array(f(x, np.concatenate([tau, dist]))).ravel()[2:4]])
            z = clean + rng.standard_normal(6) * np.asarray(sigma)
            act = np.zeros(6, bool)
            for c, size, k_on, k_off, *kind in faults:
                if k_on <= k < k_off:
                    if kind == ["stuck"]:
                        z[c] = held.setdefault(c, z[c])
                    elif kind == ["value"]:
                        z[c] = size
                    else:
                        z[c] += size
                    act[c] = True
            u = np.concatenate([z, tau])
            zs = np.array(block.update(k * TS, [], zs, u, p)).ravel()
            y = np.array(block.outputs_function(k * TS, [], zs, u, p)).ravel()
            zhat = y[col["zhat[1]"]:col["zhat[1]"] + 6]
            ys.append(y)
            states.append(zs)
            truth.append(clean)
            active.append(act)
        uc = np.concatenate([qd_all[:, n], dqd_all[:, n], ddqd_all[:, n], zhat[0:4]])
        tau, dtheta = (np.array(v).ravel() for v in adaptive(theta, uc))
        theta = theta + H * dtheta
        errors.append(qd_all[:, n] - x[0:2])
        x = np.array(step(x, np.concatenate([tau, dist]))[0]).ravel()
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e3:
            break
    ys = np.array(ys)[None]
    res = {"alarm": ys[:, :, col["alarm"]] > 0.5, "sensor": ys[:, :, col["sensor"]].round().astype(int),
           "DF": ys[:, :, col["DF[1]"]:col["DF[1]"] + 6], "zhat": ys[:, :, col["zhat[1]"]:col["zhat[1]"] + 6],
           "states": np.array(states)}
    if "faulty[1]" in col:
        res["faulty"] = ys[:, :, col["faulty[1]"]:col["faulty[1]"] + 6] > 0.5
    return np.array(truth), res, np.array(errors), np.array(active)[None]


if __name__ == "__main__":
    sys.exit(1 if main() else 0)
