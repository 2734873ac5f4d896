"""fdi_model's false-alarm rate on fault-free laps, over many seeds, with its uncertainty.

    python benchmarks/fault_free_rate.py [--seeds 401-440] [--algorithms gauss-seidel,jacobi]
                                         [--set NAME=VALUE [--recalibrate]] [--cache DIR]

Issue #9's target is a *rate*: false alarms <= 0.1 % per sample after the start-up. An
evaluation set of five seeds holds about 2900 such samples, where a single alarmed
sample is 0.035 %, and a set's fault runs repeat its fault-free data outside their
windows: one unlucky seed fails the check of every row (``eval_fdi_model.py`` names the
fault-free alarms behind such failures). This measures the rate itself. The fault-free
laps (co-simulated as ``eval_fdi_model.py`` records them, cached in ``--cache``) are
replayed on the numpy block with the calibration ``armcosim fit-fdi`` makes; per master
algorithm it prints the alarmed samples after the start-up and their rate with a 95 %
Clopper-Pearson interval, the verdict against the target (below it, consistent with it,
or above it at that confidence), the channels the alarms named, the alarms per seed, and
the share of five-seed sets drawn from these seeds whose rate exceeds the target (what a
fresh evaluation set's fault-free check meets by chance).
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
from models.fdi_model import fdi_model_block  # noqa: E402
from workflows.evaluate import STARTUP, in_startup  # noqa: E402

TARGET = 1e-3       # issue #9: false alarms per sample after the start-up
CONFIDENCE = 0.95
SET_SIZE = 5        # seeds of an evaluation set (tuning, held-out, the fresh sets)
DRAWS = 20000       # random five-seed sets for the chance of a failed check


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact two-sided interval of a binomial rate from ``k`` events in ``n`` trials."""
    from scipy.stats import beta
    a = 1 - confidence
    low = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return low, high


def verdict(low: float, high: float, target: float = TARGET) -> str:
    """Where the interval lies against the target."""
    if high <= target:
        return "below the target"
    if low > target:
        return "ABOVE the target"
    return "consistent with the target (the interval holds it)"


def chance_of_failed_set(per_seed, samples_per_seed: int, size: int = SET_SIZE, draws: int = DRAWS,
                         target: float = TARGET, rng=None) -> float:
    """Share of ``size``-seed sets drawn without replacement whose rate exceeds ``target``."""
    per_seed = np.asarray(per_seed)
    if len(per_seed) < size:
        return float("nan")
    rng = np.random.default_rng(0) if rng is None else rng
    picks = np.argsort(rng.random((draws, len(per_seed))), axis=1)[:, :size]
    return float(np.mean(per_seed[picks].sum(axis=1) > target * size * samples_per_seed))


def measure(block, algorithm, seeds, params, cache):
    """``(alarmed per seed, samples per seed, channels named at alarmed samples)`` after the start-up."""
    laps = harness.record_laps(algorithm, seeds, cache)
    res = harness.run(block, laps["Z"], laps["TAU"], params, harness.TS, timing=algorithm)
    after = ~in_startup(laps["time"])
    alarm = np.asarray(res["alarm"], bool)[:, after]
    named = np.asarray(res["sensor"], int)[:, after][alarm]
    return alarm.sum(axis=1), int(after.sum()), np.bincount(named, minlength=7)[1:]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="401-440", help="sensor seeds, e.g. 401-440 or 7,11,13 (default 401-440)")
    ap.add_argument("--algorithms", default=",".join(harness.ALGORITHMS))
    harness.add_override_options(ap)
    ap.add_argument("--cache", type=Path, default=Path("build/eval_fdi_model"),
                    help="where recorded fault-free laps are kept")
    args = ap.parse_args(argv)
    seeds = harness.parse_seeds(ap, args.seeds)
    algorithms = args.algorithms.split(",")
    unknown = [a for a in algorithms if a not in harness.ALGORITHMS]
    if unknown:
        ap.error(f"--algorithms {args.algorithms!r}: no algorithm {', '.join(map(repr, unknown))}; "
                 f"the algorithms are {', '.join(harness.ALGORITHMS)}")
    harness.cache_directory(ap, args.cache)
    block = fdi_model_block()
    overrides = harness.detector_overrides(ap, args.set, block)
    t0 = time.time()
    _, params = harness.detector_params(args.cache, overrides, args.recalibrate)
    print(f"fdi_model, fault-free laps, seeds {args.seeds} ({len(seeds)} laps), samples after the "
          f"{STARTUP:g} s start-up; target <= {100 * TARGET:g} % per sample, {100 * CONFIDENCE:g} % "
          "Clopper-Pearson intervals")
    for algorithm in algorithms:
        per_seed, n_seed, named = measure(block, algorithm, seeds, params, args.cache)
        k, n = int(per_seed.sum()), n_seed * len(seeds)
        low, high = clopper_pearson(k, n)
        print(f"\n{algorithm}: {k} alarmed of {n} samples = {100 * k / n:.3f} % "
              f"[{100 * low:.3f}, {100 * high:.3f}] %: {verdict(low, high)}")
        print("  channels named: " + ", ".join(f"z{c + 1} {v}" for c, v in enumerate(named) if v) if k else
              "  channels named: none")
        hist = np.bincount(per_seed)
        print("  seeds by alarmed samples: " + ", ".join(f"{i}: {v}" for i, v in enumerate(hist) if v))
        print(f"  {SET_SIZE}-seed sets of these laps above the target: "
              f"{100 * chance_of_failed_set(per_seed, n_seed):.1f} %")
    print(f"\ntotal {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
