"""Biases of 3-5 noise stds on every channel: does fdi_model's alarm end after them?

    python benchmarks/sweep_near_threshold_biases.py [--timing jacobi] [--seeds 16] [--set NAME=VALUE]

Issue #9's headline case ("after a near-threshold fault clears, it alarms on every
remaining sample"). The tests' 6 s lap (``eval_fdi_model.simulate_lap``, 600 samples at
10 ms), replayed on the numpy block (``models.fdi_model.run``): every channel x {3, 4, 5}
noise stds x two windows (samples 150-230, the window of
``tests/test_fdi_model.py``'s latching tests, and 300-420), on seeds 300 onwards (the
tests' seeds). A run *latches* when a sustained alarm (3 alarmed samples in a row,
``workflows.evaluate``'s rule) is left from 200 ms after the bias ends to the end of the
lap. Prints per case the latched runs, how long their alarm outlasted the bias (the last
alarmed sample, mean and max, ms after the end) and the channel they named most, then the
total. docs/NOTES.md ("near-threshold latches") says why the remaining ones are an
ambiguity of the data rather than a rule to fix.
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
SIZES = (3.0, 4.0, 5.0)
WINDOWS = ((150, 230), (300, 420))
RECOVERY = 20       # samples (200 ms) after the bias before a sustained alarm counts
SEED0 = 300


def latch_of(alarm, sensor, off):
    """``(outlasted_ms, most_named)`` of a run whose alarm is sustained after ``off + RECOVERY``,
    else None: the last alarmed sample's distance from ``off`` and the channel (1..6) named
    most after the recovery window."""
    after = np.asarray(alarm[off + RECOVERY:], bool)
    if sustained_start(after, SUSTAIN) is None:
        return None
    last = off + RECOVERY + int(np.flatnonzero(after)[-1])
    named = np.bincount(np.asarray(sensor[off + RECOVERY:])[after], minlength=7)[1:]
    return 1e3 * harness.TS * (last + 1 - off), int(named.argmax()) + 1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timing", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    ap.add_argument("--seeds", type=int, default=16, help=f"number of seeds from {SEED0} (default 16)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a detector parameter")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds {args.seeds}: give at least 1")
    params = harness.detector_overrides(ap, args.set, fdi_model_block())
    t0 = time.time()
    lap = harness.simulate_lap(n_samples=N)
    sigma = np.asarray(harness.SIGMA)
    seeds = range(SEED0, SEED0 + args.seeds)
    cases = [(c, size, w) for c in range(6) for size in SIZES for w in WINDOWS]
    Z = [harness.measure(lap, np.random.default_rng(s), faults=[(c, size * sigma[c], on, off)])[0]
         for c, size, (on, off) in cases for s in seeds]
    res = run(fdi_model_block(), np.stack(Z), lap["tau"], params, timing=args.timing)
    total = 0
    print(f"biases on the 6 s lap, {args.timing}, seeds {seeds.start}-{seeds.stop - 1}")
    for i, (c, size, (on, off)) in enumerate(cases):
        rows = range(i * len(seeds), (i + 1) * len(seeds))
        latches = {seeds[r - rows.start]: latch_of(res["alarm"][r], res["sensor"][r], off) for r in rows}
        latches = {s: v for s, v in latches.items() if v is not None}
        total += len(latches)
        line = f"z{c + 1} {size:3.0f} sd [{on},{off}] latched {len(latches):2d}/{len(seeds)}"
        if latches:
            ms = [v[0] for v in latches.values()]
            named = np.bincount([v[1] for v in latches.values()], minlength=7)[1:]
            line += (f"  outlasted mean {np.mean(ms):4.0f} ms, max {max(ms):4.0f} ms; "
                     f"named z{int(named.argmax()) + 1}  {sorted(latches)}")
        print(line)
    print(f"total latched {total} of {len(cases) * len(seeds)} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
