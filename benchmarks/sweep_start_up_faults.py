"""fdi_model on faults inside the start-up: every channel x kind x size, both master timings.

The start-up (``anchor_start`` = 0.5 s) is when each channel's own observer does not yet use
it: a fault beginning then, or present from the first sample, meets a detector that is
still learning the model's unknowns. Each case is one fault on one channel from ``--onset``
to each of ``--ends`` on the harness's short lap (3.2 s, :func:`models.fdi_model.run`),
on several seeds, under Gauss-Seidel and Jacobi timing. Printed per kind and channel
(averaged over ends and seeds):

- ``after``: share of the samples from 200 ms after the fault to the end of the lap with an
  alarm (the issue's target is none), and its largest value over the runs;
- ``det``: share of the faulty samples (from the third after onset, and after the 10
  warm-up samples) with an alarm; ``iso``: with the faulty channel in the set;
- ``healthy``: with a healthy channel in the set.

    python benchmarks/sweep_start_up_faults.py                    # from 0.2 s, as the campaign
    python benchmarks/sweep_start_up_faults.py --onset 0 --ends 0.4,1.05   # from the first sample

Sizes are in noise stds of the channel (bias, drift per s) or relative (gain); ``gross``
is a bias of 1000 noise stds.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import eval_fdi_model as harness  # noqa: E402
from models.fdi_model import fdi_model_block, run  # noqa: E402

N = 320                 # samples in the short lap (3.2 s)
WARMUP = 10             # samples with alarms suppressed
SETTLE = 3              # samples after onset before detection is judged
RECOVERY = 20           # samples (200 ms) after the fault before "after" is judged
#: name -> (kind code of eval_fdi_model.inject, size; in noise stds for bias and drift)
KINDS = {"bias10": (1, 10.0), "bias5": (1, 5.0), "drift10": (2, 10.0), "stuck": (3, 0.0),
         "gain1.2": (4, 0.2), "gross": (1, 1e3)}


def sweep(onset, ends, seeds, timings=("gauss-seidel", "jacobi")):
    """Rows ``(timing, kind, channel, after_mean, after_max, det, iso, healthy)``."""
    block, lap = fdi_model_block(), harness.simulate_lap(n_samples=N)
    t, sigma = lap["time"], harness.SIGMA
    names, Z = [], []
    for kind, (code, size) in KINDS.items():
        for c in range(6):
            for end in ends:
                for seed in seeds:
                    z = harness.measure(lap, np.random.default_rng(seed))[0]
                    value = size * sigma[c] if code in (1, 2) else size
                    Z.append(harness.inject(z, t, [(c, code, value, onset, end)])[0])
                    names.append((kind, c, end))
    Z = np.stack(Z)
    rows = []
    k_on = max(WARMUP, int(round(onset / 0.01)) + SETTLE)
    for timing in timings:
        res = run(block, Z, lap["tau"], timing=timing)
        table = {}
        for i, (kind, c, end) in enumerate(names):
            k_end = int(round(end / 0.01))
            others = np.delete(res["faulty"][i, k_on:k_end], c, axis=1)
            table.setdefault((kind, c), []).append((
                res["alarm"][i, k_end + RECOVERY:].mean(), res["alarm"][i, k_on:k_end].mean(),
                res["faulty"][i, k_on:k_end, c].mean(), others.any(axis=1).mean()))
        for (kind, c), v in table.items():
            v = np.array(v)
            rows.append((timing, kind, c, v[:, 0].mean(), v[:, 0].max(), v[:, 1].mean(),
                         v[:, 2].mean(), v[:, 3].mean()))
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--onset", type=float, default=0.2, help="fault onset, s (default 0.2)")
    p.add_argument("--ends", default="0.6,1.2", help="fault ends, s (default 0.6,1.2)")
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (from 11; default 3)")
    args = p.parse_args(argv)
    try:
        ends = [float(e) for e in args.ends.split(",")]
    except ValueError:
        p.error(f"--ends {args.ends!r}: expected seconds separated by commas, e.g. 0.6,1.2")
    if args.seeds < 1:
        p.error(f"--seeds {args.seeds}: need at least 1")
    if not 0 <= args.onset < min(ends) <= N * 0.01 - 0.3:
        p.error(f"need 0 <= --onset < every end <= {N * 0.01 - 0.3:g} s")
    start = time.perf_counter()
    rows = sweep(args.onset, ends, tuple(range(11, 11 + args.seeds)))
    print(f"faults from {args.onset:g} s to {', '.join(f'{e:g}' for e in ends)} s, seeds "
          f"11-{10 + args.seeds}, {time.perf_counter() - start:.0f} s")
    print(f"{'timing':13s}{'fault':9s}{'ch':4s}{'after %':>9s}{'(max)':>8s}{'det %':>8s}"
          f"{'iso %':>8s}{'healthy %':>11s}")
    for timing, kind, c, after, worst, det, iso, healthy in rows:
        print(f"{timing:13s}{kind:9s}z{c + 1:<3d}{100 * after:9.1f}{100 * worst:8.1f}"
              f"{100 * det:8.1f}{100 * iso:8.1f}{100 * healthy:11.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
