"""The targets of issue #9 for a detector, measured through the FMUs and the co-simulation master.

Usage::

    python benchmarks/eval_fdi.py --detector fdi_pca                     # both masters, 5 seeds
    python benchmarks/eval_fdi.py --detector fdi_pca --params my.ssv --stated 0.01
    python benchmarks/eval_fdi.py --detector fdi_model --stated 2e-4
    python benchmarks/eval_fdi.py --detector fdi_pca --closed-loop        # also the closed loop

Every case is a run of the detector's scenario (``fdi_pca``: ``fdi_paper``,
``fdi_model``: ``fdi_model``; ``--params`` binds another parameter set to its
``fdi`` component) with the fault from ``t_on = 2.5 s`` for 1.5 s (after the
start-up window), on every channel, with ``--seeds`` noise seeds, under each
master ``--algorithms``; the runs go through the campaign's worker
(:func:`workflows.campaign.worker.run_spec`, the metrics of
:mod:`workflows.evaluate`; definitions in docs/FDI.md), on a local Dask
cluster unless ``--serial``.

======================  =================================================================
case                    fault
======================  =================================================================
bias 10 sigma           ``10 sigma_k`` on channel k
bias 5 sigma            ``5 sigma_k``, compared with the detectability floor of channel k
stuck                   held at its value at ``t_on``
drift 10 sigma/s        ``10 sigma_k`` per second
gain 1.2                the channel times 1.2
two faults              10 sigma biases on both channels of each of the 15 pairs
fault-free              none (false alarms)
======================  =================================================================

The table gives, per master, the issue's target, the measured figure and a
verdict; "false alarms at the stated level" compares the false-alarm rate
after start-up (nominal and post-fault windows, every run) with ``--stated``
(the detector's nominal rate: ``alpha`` of fdi_pca's fit, 0.1 by default;
fdi_model's ``alpha``) within +-50 %.

``--closed-loop`` (fdi_pca only: fdi_model has the shipped ``fdi_closed_loop``)
puts the detector in the ``fdi_closed_loop`` scenario (the controller fed by
``fdi.zhat[1..4]``; the detector's parameter set as in its own scenario) and
runs the 10-sigma bias, stuck, drift and gain cases on channels 1..4 and the
pair z2+z4, each with ``accommodate`` true and false, and reports divergence
and the RMS tracking error after 1 s against max(2 x fault-free, 1.2 x
accommodate=false).
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.channels import LAP, N_CHANNELS  # noqa: E402
from workflows.campaign.grid import DETECTORS, KINDS, Grid, RunPoint, run_key, run_sets  # noqa: E402
from workflows.campaign.run import export_systems  # noqa: E402
from workflows.campaign.worker import reference_lap  # noqa: E402

T_ON, DURATION, STOP, SKIP = 2.5, 1.5, LAP, 0.5
#: Channel numbers 1..6 (z[k]).
CHANNEL_NUMBERS = range(1, N_CHANNELS + 1)
#: case -> (kind, size, size unit): "noise" sizes are in noise stds, "relative" ones the gain - 1.
CASES = {"bias 10 sigma": ("bias", 10.0, "noise"), "bias 5 sigma": ("bias", 5.0, "noise"),
         "stuck": ("stuck", 0.0, "noise"), "drift 10 sigma/s": ("drift", 10.0, "noise"),
         "gain 1.2": ("gain", 0.2, "relative")}


def _absolute(kind, size, unit, sigma):
    return size if unit == "relative" or kind == "stuck" else size * sigma


def make_specs(detector, data, sha, ref, algorithms, seeds):
    """Specs (for :func:`workflows.campaign.worker.run_spec`) of every case; ``case`` in the coords."""
    grid = Grid(seeds=seeds, detectors=(detector,), algorithms=algorithms, onsets=(T_ON,), duration=DURATION,
                stop_time=STOP, skip=SKIP, sensors=(1,), pairs=())
    cases = [(name, (c,), kind, size, unit) for name, (kind, size, unit) in CASES.items() for c in CHANNEL_NUMBERS]
    cases += [("two faults", pair, "bias", 10.0, "noise") for pair in
              [(a, b) for a in CHANNEL_NUMBERS for b in CHANNEL_NUMBERS if a < b]]
    cases.append(("fault-free", (), "bias", 0.0, "noise"))
    specs = []
    for alg in algorithms:
        for name, channels, kind, size, unit in cases:
            for seed in seeds:
                point = RunPoint(detector, channels or (1,), kind, size, seed, alg, T_ON)
                sets = run_sets(grid, point, [_absolute(kind, size, unit, ref["sigma"][c - 1]) for c in channels]
                                or [0.0])
                if not channels:                      # fault-free: slot 1 off as well
                    sets = [s for s in sets if not s[0].startswith("sensors.fault[1].")]
                    sets.append(("sensors.fault[1].sensor", 0))
                specs.append({"key": run_key(sha, point, sets + [("case", name)], grid), "sets": sets,
                              "stop_time": STOP, "skip": SKIP, "algorithm": alg,
                              "channels": list(channels or (1,)), "t_on": T_ON, "sigma": list(ref["sigma"]),
                              "lags": list(ref["lags"][alg]), "coords": {"case": name, "algorithm": alg, "channels": list(channels),
                                         "seed": seed, "detector": detector}})
    return specs


def run(specs, data, serial, workers):
    from workflows.campaign import dispatch as campaign_exec
    records = []
    work = [(data, specs)]
    if serial:
        campaign_exec.run_serial(work, records.append, progress=None)
    else:
        campaign_exec.run_dask(work, records.append, workers=workers, progress=None)
    return records


def _mean(values):
    v = np.array([x for x in values if x is not None and not math.isnan(x)], float)
    return float(v.mean()) if v.size else float("nan")


def _pct(v):
    return "n/a" if math.isnan(v) else f"{100 * v:.1f} %"


def _ms(v):
    return "missed" if math.isinf(v) else "n/a" if math.isnan(v) else f"{1000 * v:.0f} ms"


def _min(d):
    """Smallest value of a dict of figures, NaN (no sample) counting as 0."""
    return min((0.0 if math.isnan(v) else v) for v in d.values())


def _verdict(ok, false_alarms=0.0):
    """Met / not met; a detection figure met at a high false-alarm rate says so."""
    if not ok:
        return "**not met**"
    return "met" if false_alarms <= 0.01 else f"met, but at {_pct(false_alarms)} false alarms"


def table(records, floor, stated, algorithms):
    """The target table (Markdown lines) from the run records."""
    lines = ["| master | target | measured | verdict |", "|---|---|---|---|"]
    ok = [r for r in records if r["status"] == "ok"]
    failed = len(records) - len(ok)
    for alg in algorithms:
        mine = [r for r in ok if r["algorithm"] == alg]

        def per_channel(case, field):
            return {c: _mean(r[field] for r in mine if r["case"] == case and r["channels"] == [c]) for c in CHANNEL_NUMBERS}

        fa = _mean(r["false_alarm_rate"] for r in mine)

        det, iso = per_channel("bias 10 sigma", "detection_1"), per_channel("bias 10 sigma", "isolation_1")
        delays = [r["delay"] for r in mine if r["case"] == "bias 10 sigma"]
        worst = max((d if d is not None else math.inf) for d in delays) if delays else math.nan
        med = float(np.median([d if d is not None else math.inf for d in delays])) if delays else math.nan
        lines.append(f"| {alg} | 10-sigma bias: detection >= 99 % on every channel | min {_pct(_min(det))} "
                     f"({', '.join(f'z{c} {_pct(v)}' for c, v in det.items())}) | {_verdict(_min(det) >= 0.99, fa)} |")
        lines.append(f"| {alg} | 10-sigma bias: isolation >= 99 % | min {_pct(_min(iso))} "
                     f"({', '.join(f'z{c} {_pct(v)}' for c, v in iso.items())}) | {_verdict(_min(iso) >= 0.99, fa)} |")
        lines.append(f"| {alg} | 10-sigma bias: delay <= 50 ms | median {_ms(med)}, worst {_ms(worst)} | "
                     f"{_verdict(worst <= 0.05, fa)} |")
        for case in ("stuck", "drift 10 sigma/s", "gain 1.2"):
            d = per_channel(case, "detection_rate_visible")
            i = per_channel(case, "isolation_accuracy_visible")
            lines.append(f"| {alg} | {case}: detection and isolation >= 95 % of visible samples | detection min "
                         f"{_pct(_min(d))}, isolation min {_pct(_min(i))} "
                         f"({', '.join(f'z{c} {_pct(d[c])}/{_pct(i[c])}' for c in CHANNEL_NUMBERS)}) | "
                         f"{_verdict(_min(d) >= 0.95 and _min(i) >= 0.95, fa)} |")
        d5 = per_channel("bias 5 sigma", "detection_1")
        below = [c for c in CHANNEL_NUMBERS if floor["bias_noise"][c - 1] < 5]
        floors = ", ".join(f"z{c} {f:.2f}" for c, f in zip(CHANNEL_NUMBERS, floor["bias_noise"]))
        lines.append(f"| {alg} | 5-sigma bias: >= 90 % where the floor is below 5 sigma (floor: {floors}) | "
                     f"{', '.join(f'z{c} {_pct(d5[c])}' for c in CHANNEL_NUMBERS)} | "
                     f"{_verdict(all(d5[c] >= 0.9 for c in below), fa)} |")
        post = _mean(r["false_alarm_post"] for r in mine if r["case"] != "fault-free")
        ends = [r["alarm_end"] for r in mine if r["case"] != "fault-free" and r["alarm_end"] is not None]
        worst_end = max(ends) if ends else math.nan
        lines.append(f"| {alg} | false alarms <= 0.1 % per sample after start-up, incl. post-fault | "
                     f"{_pct(fa)} (post-fault window {_pct(post)}) | {_verdict(fa <= 1e-3)} |")
        lines.append(f"| {alg} | alarm over within 200 ms of t_off | worst "
                     f"{'not over' if math.isinf(worst_end) else f'{1000 * worst_end:.0f} ms'} | "
                     f"{_verdict(worst_end <= 0.2)} |")
        lines.append(f"| {alg} | false alarms at the stated {stated:g} within +-50 % | {_pct(fa)} | "
                     f"{_verdict(0.5 * stated <= fa <= 1.5 * stated)} |")
        both = [r["all_named"] for r in mine if r["case"] == "two faults"]
        healthy = [r["healthy_named_multi"] for r in mine if r["case"] == "two faults"]
        lines.append(f"| {alg} | two 10-sigma biases: both flagged >= 90 % after 100 ms | mean {_pct(_mean(both))}, "
                     f"worst pair {_pct(min(both) if both else math.nan)} | {_verdict(bool(both) and min(both) >= 0.9, fa)} |")
        lines.append(f"| {alg} | two 10-sigma biases: a healthy channel flagged <= 1 % | mean {_pct(_mean(healthy))}, "
                     f"worst {_pct(max(healthy) if healthy else math.nan)} | "
                     f"{_verdict(bool(healthy) and max(healthy) <= 0.01)} |")
    if failed:
        lines.append(f"\n{failed} runs failed: {sorted({r['error'] for r in records if r['status'] != 'ok'})[:3]}")
    return lines


# ---------------------------------------------------------------- closed loop
def closed_loop_system(detector: str, params=None):
    """``fdi_closed_loop`` with ``detector`` in the fdi slot (its own scenario's parameter set)."""
    import cosim
    from cosim.ssv import read_ssv
    from cosim.system import load_system
    desc = copy.deepcopy(cosim.describe("fdi_closed_loop"))
    own = cosim.describe(DETECTORS[detector]).component("fdi")
    desc.components[[c.name for c in desc.components].index("fdi")] = copy.deepcopy(own)
    inputs = {"fdi_pca": ("z[",), "fdi_model": ("z[", "tau[")}[detector]
    desc.connections = [c for c in desc.connections
                        if c.end_element != "fdi" or c.end_connector.startswith(inputs)]
    system = cosim.System(load_system(desc))
    for name, value in (read_ssv(params).items() if params else ()):
        system.set(f"fdi.{name}", value)
    return system


def closed_loop(detector, params, sigma):
    """Rows ``(case, RMS accommodated, RMS raw, verdict)`` of the closed-loop targets."""
    from cosim.errors import ModelError
    from workflows.paper_table import joint_errors
    base = closed_loop_system(detector, params)
    for i in range(1, 5):
        base.set(f"sensors.fault[{i}].sensor", 0)

    def rms(faults, accommodate):
        s = base.copy()
        s.set("fdi.accommodate", accommodate)
        for i, (c, kind, size) in enumerate(faults, start=1):
            for k, v in (("sensor", c), ("kind", KINDS[kind]), ("size", size), ("t_on", T_ON),
                         ("t_off", T_ON + DURATION)):
                s.set(f"sensors.fault[{i}].{k}", v)
        try:
            r = s.simulate(stop_time=STOP, progress=False, timing=False)
        except ModelError as err:
            return math.nan, f"diverged ({str(err).splitlines()[0][:80]})"
        e = joint_errors(r)[np.asarray(r.time) > 1.0]
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), ""

    free, _ = rms([], True)
    cases = [(f"{name} on z{c}", [(c, kind, _absolute(kind, size, unit, sigma[c - 1]))])
             for name, (kind, size, unit) in CASES.items() if name != "bias 5 sigma" for c in range(1, 5)]
    cases.append(("10-sigma biases on z2+z4", [(2, "bias", 10 * sigma[1]), (4, "bias", 10 * sigma[3])]))
    rows = [("fault-free", free, math.nan, "")]
    for name, faults in cases:
        acc, err_a = rms(faults, True)
        raw, err_r = rms(faults, False)
        bound = max(2 * free, 1.2 * raw) if not math.isnan(raw) else 2 * free
        ok = not err_a and acc <= bound
        rows.append((name, acc, raw, (err_a or err_r or "") + (" met" if ok else " **not met**")
                     + f" (bound {bound:.3f} deg)"))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--detector", choices=list(DETECTORS), default="fdi_pca")
    p.add_argument("--params", default=None, help="parameter set of the detector's fdi component")
    p.add_argument("--stated", type=float, default=None,
                   help="the detector's stated false-alarm rate (default: 0.1 for fdi_pca, its alpha for fdi_model)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--algorithms", default="gauss-seidel,jacobi")
    p.add_argument("--serial", action="store_true")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--closed-loop", action="store_true", help="also the closed loop (fdi_pca)")
    args = p.parse_args(argv)
    from models.detectability import bias_floor
    algorithms = tuple(a.strip() for a in args.algorithms.split(",") if a.strip())
    systems = export_systems((args.detector,), (), {args.detector: args.params} if args.params else None)
    data, sha = systems[args.detector]
    ref = reference_lap(data, STOP, SKIP, algorithms=algorithms)
    tr = ref["trajectory"]
    floor = bias_floor(tr["t"], tr["x"], tr["tau"], ref["sigma"]).to_dict()
    stated = args.stated
    if stated is None:
        import cosim
        stated = 0.1 if args.detector == "fdi_pca" else float(cosim.load(DETECTORS[args.detector]).start_value("fdi.alpha"))
    specs = make_specs(args.detector, data, sha, ref, algorithms, tuple(range(1, args.seeds + 1)))
    t0 = time.perf_counter()
    print(f"{args.detector}: {len(specs)} runs ({len(CASES)} single-fault cases x 6 channels + 15 pairs + "
          f"fault-free, x {args.seeds} seeds x {len(algorithms)} masters)", file=sys.stderr)
    records = run(specs, data, args.serial, args.workers)           # each record carries its spec's coords
    print(f"# {args.detector}: the issue's targets ({args.seeds} seeds; {time.perf_counter() - t0:.0f} s)\n")
    print("\n".join(table(records, floor, stated, algorithms)))
    if args.closed_loop:
        print("\nClosed loop (fdi_closed_loop with this detector; RMS of the joint error after 1 s, deg):\n")
        print("| case | accommodate=true | accommodate=false | verdict |\n|---|---:|---:|---|")
        for name, acc, raw, verdict in closed_loop(args.detector, args.params, ref["sigma"]):
            print(f"| {name} | {acc:.3f} | {'' if math.isnan(raw) else f'{raw:.3f}'} | {verdict} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
