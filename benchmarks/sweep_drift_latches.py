"""Slow drifts on every channel: does fdi_model's alarm end after them?

    python benchmarks/sweep_drift_latches.py [--timing jacobi] [--seeds 16] [--set NAME=VALUE]

The tests' 6 s lap (``eval_fdi_model.simulate_lap``, 600 samples at 10 ms), replayed on
the numpy block (``models.fdi_model.run``): every channel x {5, 10} noise stds per second x
three windows (samples 70-150, 60-200 and 300-420: early after the 0.5 s start-up, long,
and late in the lap), on seeds 920 onwards. A run *latches* when a sustained alarm (3
alarmed samples in a row) is left from 200 ms after the drift ends to the end of the lap.
Prints per case the latched runs and the mean share of the drift's samples whose faulty
set is exactly the drifting channel, then the total. Unseen by the tuning: the eval's laps
and seeds are others (``benchmarks/eval_fdi_model.py``).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import eval_fdi_model as harness  # noqa: E402
from models.fdi_model import fdi_model_block, run  # noqa: E402
from workflows.evaluate import SUSTAIN, sustained_start  # noqa: E402

N = 600
RATES = (5.0, 10.0)
WINDOWS = ((70, 150), (60, 200), (300, 420))
RECOVERY = 20       # samples (200 ms) after the drift before a sustained alarm counts


def _latched(alarm):
    """A sustained alarm (``SUSTAIN`` alarmed samples in a row, evaluate's rule) in ``alarm``."""
    return sustained_start(alarm, SUSTAIN) is not None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timing", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    ap.add_argument("--seeds", type=int, default=16, help="number of seeds from 920 (default 16)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a detector parameter")
    args = ap.parse_args(argv)
    params = harness.detector_overrides(ap, args.set, fdi_model_block())
    t0 = time.time()
    lap = harness.simulate_lap(n_samples=N)
    t = np.arange(N) * harness.TS
    sigma = np.asarray(harness.SIGMA)
    seeds = range(920, 920 + args.seeds)
    cases = [(c, rate, w) for c in range(6) for rate in RATES for w in WINDOWS]
    Z = []
    for c, rate, (on, off) in cases:
        for s in seeds:
            z = harness.measure(lap, np.random.default_rng(s))[0]
            z[on:off, c] += rate * sigma[c] * (t[on:off] - t[on])
            Z.append(z)
    res = run(fdi_model_block(), np.stack(Z), lap["tau"], params, timing=args.timing)
    total = 0
    print(f"drifts on the 6 s lap, {args.timing}, seeds {seeds.start}-{seeds.stop - 1}")
    for i, (c, rate, (on, off)) in enumerate(cases):
        rows = range(i * len(seeds), (i + 1) * len(seeds))
        latched = [seeds[r - rows.start] for r in rows if _latched(res["alarm"][r][off + RECOVERY:])]
        alone = np.arange(6) == c
        isolated = np.mean([np.mean([(f == alone).all() for f in res["faulty"][r][on:off]]) for r in rows])
        total += len(latched)
        print(f"z{c + 1} {rate:4.0f} sd/s [{on},{off}] latched {len(latched):2d}/{len(seeds)} "
              f"isolated {isolated:.3f}  {latched if latched else ''}")
    print(f"total latched {total} of {len(cases) * len(seeds)} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
