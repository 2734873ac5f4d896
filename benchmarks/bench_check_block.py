"""Time from a foreign controller's .fmu to check-block's verdict (target: under 10 s).

    python benchmarks/bench_check_block.py [--repeat N]

Builds the test suite's foreign controllers (pythonfmu ``pypd``, hand-written C
``cpd``) into a temporary directory, then times ``armcosim check-block
controller FILE.fmu`` end to end (a fresh process: interpreter start, CLI,
static checks, the child processes, two behavioural runs of the pd scenario),
with our own ``pd.fmu`` as the peer measured in the same run. Prints the median
and range of ``--repeat`` runs and each FMU's ratio to the peer.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def _time(fmu: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "cosim", "check-block", "controller", str(fmu)],
                          capture_output=True, text=True)
    return time.perf_counter() - t0, proc.returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    from foreign_fmus import build_cpd, build_pythonfmu

    from workflows.artifacts import ensure

    with tempfile.TemporaryDirectory() as tmp:
        fmus = {"pd.fmu (ours, peer)": Path(ensure("fmu:pd")), "pypd.fmu (pythonfmu)": build_pythonfmu("pypd", tmp),
                "cpd.fmu (hand-written C)": build_cpd(tmp)}
        _time(fmus["pd.fmu (ours, peer)"])   # warm the build root and the caches once
        times = {}
        for name, fmu in fmus.items():
            runs = [_time(fmu) for _ in range(args.repeat)]
            assert all(code == 0 for _, code in runs), f"{name}: check-block did not pass"
            times[name] = [t for t, _ in runs]
    peer = statistics.median(times["pd.fmu (ours, peer)"])
    print(f"check-block controller FILE.fmu, .fmu to verdict (median of {args.repeat}, fresh process each):")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:<26} {med:6.2f} s  (range {min(ts):.2f}-{max(ts):.2f} s)  {med / peer:5.2f}x the peer"
              f"  {'under' if max(ts) < 10 else 'OVER'} the 10 s target")
    return 0


if __name__ == "__main__":
    sys.exit(main())
