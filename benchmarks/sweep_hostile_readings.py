"""fdi_model under hostile readings: the whole class, with the block's own functions.

NaN, +inf and -inf on each channel (after the start-up and within it), NaN on every pair
of channels, all six NaN, NaN from the first sample, a dead bus (every reading held)
during and after the start-up, five readings held, a NaN torque, and a reading NaN on
every other sample; each on several seeds, under both master timings
(:func:`models.fdi_model.run`). A run is flagged when zhat or T is not finite, an alarm
is raised before the fault or lasts beyond 200 ms after it, the faulty set is the
faulty channels on less than 95 % of the fault (from its fourth sample), or zhat is not
z exactly with ``accommodate`` off.

    python benchmarks/sweep_hostile_readings.py            # seeds 11-13
    python benchmarks/sweep_hostile_readings.py --seeds 3  # faster

Prints the number of runs and every flagged one; exit status 1 if any is flagged (none
at the last measurement: 348 runs, 81 s; before a reading that was not a number kept its
channel faulty for ``n_frozen`` finite readings, the NaN on every other sample was in the
set on its NaN samples only).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import eval_fdi_model as harness  # noqa: E402
from models.fdi_model import fdi_model_block, run  # noqa: E402

N = 320                 # samples in the short lap (3.2 s)
SETTLE = 4              # samples after onset before the set is judged
RECOVERY = 20           # samples (200 ms) within which the alarm must end
WARMUP = 60             # samples before which no alarm is judged (start-up)


def _set(z, rows, cols, value):
    z[rows, cols] = value


def cases():
    """``name -> (faulty channels, first faulty sample, end, inject(z))``."""
    out = {}
    for c in range(6):
        for v in (np.nan, np.inf, -np.inf):
            for a, e in ((150, 230), (30, 90)):
                out[f"{v} z{c + 1} [{a},{e})"] = ([c], a, e, lambda z, c=c, v=v, a=a, e=e: _set(z, slice(a, e), c, v))
    for c1 in range(6):
        for c2 in range(c1 + 1, 6):
            out[f"nan z{c1 + 1}+z{c2 + 1}"] = ([c1, c2], 150, 230,
                                                lambda z, c1=c1, c2=c2: _set(z, slice(150, 230), [c1, c2], np.nan))
    out["nan on all six"] = (list(range(6)), 150, 230, lambda z: _set(z, slice(150, 230), slice(None), np.nan))
    out["nan z3 from the first sample"] = ([2], 0, 100, lambda z: _set(z, slice(0, 100), 2, np.nan))
    out["dead bus from 0.2 s"] = (list(range(6)), 20, 80, lambda z: _set(z, slice(20, 80), slice(None), z[20].copy()))
    out["dead bus [150,230)"] = (list(range(6)), 150, 230,
                                 lambda z: _set(z, slice(150, 230), slice(None), z[150].copy()))
    out["five readings held"] = ([0, 1, 2, 3, 4], 150, 230,
                                 lambda z: _set(z, slice(150, 230), slice(0, 5), z[150, :5].copy()))
    out["nan on every other sample of z2"] = ([1], 150, 230, lambda z: _set(z, slice(150, 230, 2), 1, np.nan))
    return out


def sweep(seeds):
    """Run every case on every seed under both timings; returns (runs, flagged rows)."""
    block, lap = fdi_model_block(), harness.simulate_lap(n_samples=N)
    flagged, n_runs = [], 0
    for timing in ("gauss-seidel", "jacobi"):
        names, Z, TAU = [], [], []
        for name, (channels, a, e, inject) in cases().items():
            for seed in seeds:
                z = harness.measure(lap, np.random.default_rng(seed))[0]
                inject(z)
                Z.append(z), TAU.append(lap["tau"]), names.append((name, channels, a, e, seed))
        for seed in seeds:
            tau = lap["tau"].copy()
            tau[150:160, 0] = np.nan
            Z.append(harness.measure(lap, np.random.default_rng(seed))[0]), TAU.append(tau)
            names.append(("nan torque 1", [], 150, 160, seed))
        Z, TAU = np.stack(Z), np.stack(TAU)
        res = run(block, Z, TAU, timing=timing)
        raw = run(block, Z, TAU, {"accommodate": False}, timing=timing)["zhat"]
        # (Jacobi reads the outputs one sample late)
        lag = int(timing == "jacobi")
        seen = Z if not lag else np.concatenate([Z[:, :1], Z[:, :-1]], axis=1)
        for i, (name, channels, a, e, seed) in enumerate(names):
            faulty, alarm = res["faulty"][i], res["alarm"][i]
            expected = np.zeros(6, bool)
            expected[channels] = True
            judged = channels and a >= WARMUP
            share = float((faulty[a + SETTLE + lag:e] == expected).all(axis=1).mean()) if judged else 1.0
            finite = bool(np.isfinite(res["zhat"][i]).all() and np.isfinite(res["T"][i]).all())
            after = float(alarm[e + RECOVERY:].mean())
            before = float(alarm[WARMUP:a].mean()) if a > WARMUP else 0.0
            exact = bool(np.array_equal(raw[i], seen[i], equal_nan=True))
            if not finite or after > 0 or before > 0 or share < 0.95 or not exact:
                flagged.append((timing, name, seed, share, finite, after, before, exact))
        n_runs += len(names)
    return n_runs, flagged


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (from 11; default 3)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds {args.seeds}: need at least 1")
    n_runs, flagged = sweep(tuple(range(11, 11 + args.seeds)))
    print(f"{n_runs} runs, {len(flagged)} flagged")
    for timing, name, seed, share, finite, after, before, exact in flagged:
        print(f"  {timing:12s} {name:32s} seed {seed}: set right {100 * share:5.1f} %, finite {finite}, "
              f"alarm after {100 * after:.1f} %, before {100 * before:.1f} %, raw zhat == z {exact}")
    return 1 if flagged else 0


if __name__ == "__main__":
    sys.exit(main())
