"""Campaign throughput on Dask: 1 vs 2 workers, and the cost per run of a large campaign.

Usage::

    python benchmarks/bench_campaign.py                 # throughput with 1 and 2 workers, scaling
    python benchmarks/bench_campaign.py --runs 1000     # also a campaign of >= 1000 runs
    python benchmarks/bench_campaign.py --workers 1,2,4 --seeds 3 --stop-time 6.28
    python benchmarks/bench_campaign.py --repeat 0 --pairs 30   # only the per-run cost, in pairs

Each measurement runs a fresh campaign (its own output directory, nothing to
resume) on a local Dask cluster of N worker processes (one thread each),
started as ``armcosim campaign`` starts it
(:func:`workflows.campaign.dispatch.local_cluster`) and warmed up (every worker
has imported armcosim and loaded both systems) *before* the clock starts:
the figure is the steady-state throughput of the campaign itself (runs
dispatched, simulated, evaluated, and stored by the client), not the
cluster's start-up, which is printed separately. Runs are full laps (6.28 s)
of both detectors' scenarios over every sensor, fault kind and size unless
the options say otherwise.

Cost per run against the C loop: before the rounds, one run of each
detector's scenario in the hand-written C loop over the same FMUs
(``benchmarks/c_loop.c``) and in ours (``System.simulate`` as a worker calls
it, without the metrics), in CPU time; every run records its own CPU time in
its worker (``cpu_seconds``), so "CPU per campaign run / the C loop's lap"
does not depend on what else the machine runs.

First, the per-run cost measured in pairs (``--pairs``, :func:`paired_cost`): a C-loop lap and
a campaign run in this process, one right after the other, so both see the same load; the
median of the pairs' ratios is the figure to compare against the goal (1.25x).

A shared 2-core machine is noisy (other jobs take a core for seconds at a
time), so each worker count is measured ``--repeat`` times, interleaved
(1, 2, 1, 2, ...), and every measurement reports the *other load*: the CPU
the machine spent outside this benchmark (``/proc/stat`` busy time minus the
CPU of the client process and of the worker processes), in cores. The
headline scaling pairs the rounds where that load stayed below
:data:`QUIET` cores in both measurements; the medians and best rounds over
all rounds are printed as well.

The build root (``$ARMCOSIM_BUILD``, default ``build``) must hold or be able
to make the FMUs and parameter sets the ``fdi_paper`` and ``fdi_model``
scenarios use.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from workflows.campaign import Grid, run_campaign  # noqa: E402
from workflows.campaign.dispatch import local_cluster  # noqa: E402

#: A measurement is "quiet" when other jobs used less than this many cores meanwhile.
QUIET = 0.15


def grid_for(seeds: int, stop_time: float) -> Grid:
    """The default campaign's grid (both detectors and masters, every channel, kind and size, the
    pairs, both onsets) with ``seeds`` seeds: 744 runs per seed."""
    onsets = tuple(t for t in Grid().onsets if t < stop_time)
    return Grid(seeds=range(1, seeds + 1), stop_time=stop_time, onsets=onsets)


_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def machine_busy() -> float:
    """CPU seconds the whole machine has been busy (``/proc/stat``; NaN elsewhere)."""
    try:
        with open("/proc/stat") as fh:
            v = [int(x) for x in fh.readline().split()[1:9]]
    except OSError:
        return math.nan
    return (sum(v) - v[3] - v[4]) / _TICK                # all but idle and iowait


def process_cpu(pids) -> float:
    """CPU seconds (user + system) used so far by the processes ``pids``."""
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / _TICK
        except OSError:
            return math.nan
    return total


def measure(grid: Grid, workers: int, out: Path, chunk=None) -> dict:
    """Run ``grid`` on a fresh, warmed-up local cluster of ``workers`` processes."""
    from distributed import Client
    t0 = time.perf_counter()
    with local_cluster(workers) as cluster, Client(cluster) as client:
        start_up = time.perf_counter() - t0
        warm = Grid(seeds=range(10_001, 10_001 + workers), sensors=(2,), kinds=("bias",), sizes=(10.0,), pairs=(),
                    detectors=grid.detectors, algorithms=grid.algorithms, stop_time=min(grid.stop_time, 1.0),
                    onsets=(0.75,))
        run_campaign(warm, out / "warm", scheduler=cluster.scheduler_address, chunk=1, figures=False,
                     verbose=False, progress=False)
        worker_pids = list(client.run(os.getpid).values())
        helpers = [os.getpid()] + [p for p in client.run(os.getppid).values() if p != os.getpid()]
        ours = worker_pids + helpers                  # workers; client (with the scheduler) and nannies
        busy0, cpu0, t1 = machine_busy(), process_cpu(ours), time.perf_counter()
        help0 = process_cpu(helpers)
        result = run_campaign(grid, out / "campaign", scheduler=cluster.scheduler_address, chunk=chunk,
                              figures=False, verbose=False, progress=False)
        end_to_end = time.perf_counter() - t1
        other = ((machine_busy() - busy0) - (process_cpu(ours) - cpu0)) / end_to_end
        helper_load = (process_cpu(helpers) - help0) / end_to_end
    ok = [r for r in result.runs if r["status"] == "ok"]
    cpu = {}
    for det in grid.detectors:
        for alg in grid.algorithms:
            mine = [r for r in ok if r["detector"] == det and r["algorithm"] == alg]
            if mine:
                cpu[det, alg] = (statistics.median(r["cpu_seconds"] for r in mine),
                                 statistics.median(r["cpu_metrics"] for r in mine))
    return {"workers": workers, "runs": result.computed, "failed": result.failed, "seconds": result.seconds,
            "cpu": cpu,
            "throughput": result.throughput, "start_up": start_up, "end_to_end": end_to_end,
            "other_load": max(0.0, other), "helper_load": helper_load,
            "busy": sum(r["seconds"] for r in ok) / (workers * result.seconds) if result.seconds else math.nan,
            "run_seconds": statistics.fmean(r["seconds"] for r in ok) if ok else math.nan}


def reference_laps(detectors, algorithms, stop_time: float) -> dict:
    """Per detector's scenario, CPU seconds of one run of ``stop_time`` (best of bench_master.REPEAT):
    the hand-written C loop over the same FMUs (benchmarks/c_loop.c, Gauss-Seidel), and ours under each
    algorithm (System.simulate as a campaign worker calls it, without the metrics)."""
    import cosim
    from bench_master import bench_c_loop
    from workflows.campaign.grid import DETECTORS
    from workflows.campaign.worker import record_columns, sample_points
    out = {}
    for det in detectors:
        system = cosim.load(DETECTORS[det])
        h = system.loaded.description.step_size or 1e-3
        n = round(stop_time / h)
        _, c_cpu = bench_c_loop(system, n, h, cpu=True)
        out[det] = {"c_loop": c_cpu * n}
        for alg in algorithms:
            ours = []
            for _ in range(5):
                c0 = time.thread_time()
                system.simulate(stop_time=n * h, record=record_columns(system), record_every=sample_points(system),
                                progress=False, reuse=True, algorithm=alg)
                ours.append(time.thread_time() - c0)
            out[det][alg] = min(ours)
    return out


def paired_cost(grid: Grid, pairs: int) -> dict:
    """Per detector: CPU of a campaign run in this process over the C loop's lap, measured in pairs.

    Each pair is one lap of the hand-written C loop (Gauss-Seidel, benchmarks/c_loop.c) and, right
    after it, one Gauss-Seidel campaign run (:func:`workflows.campaign.worker.run_spec`, exactly what
    a worker runs: the system's copy, the sets, the run, the metrics) of the grid's specs in turn.
    The two halves of a pair see the same machine load, so the median of the pairs' ratios holds
    still where the campaign rounds' figures (the C loop measured once before the campaign) do not.

    Returns
    -------
    dict
        ``detector -> (ratios, metric shares)``: per pair, run CPU / C loop CPU and the share of
        the run's CPU spent on the metrics.
    """
    import cosim
    from bench_master import bench_c_loop
    from workflows.campaign.grid import DETECTORS
    from workflows.campaign.run import _reference, export_systems, make_specs
    from workflows.campaign.worker import run_spec
    out = {}
    for det in grid.detectors:
        one = dataclasses.replace(grid, detectors=(det,), algorithms=("gauss-seidel",))
        systems = export_systems(one.detectors, one.sets)
        data = systems[det][0]
        specs = make_specs(one, systems, {det: _reference(det, data, one)})
        system = cosim.load(DETECTORS[det])
        h = system.loaded.description.step_size or 1e-3
        n = round(grid.stop_time / h)
        run_spec(specs[0], data)                                   # warm: the worker's system is loaded
        ratios, shares = [], []
        for i in range(pairs):
            c_loop = bench_c_loop(system, n, h, cpu=True, repeat=1)[1] * n
            record = run_spec(specs[(i * 7919) % len(specs)], data)    # a spread of faults, kinds, sizes
            if record["status"] != "ok":
                raise RuntimeError(f"{det}: {record['error']}")
            ratios.append(record["cpu_seconds"] / c_loop)
            shares.append(record["cpu_metrics"] / record["cpu_seconds"])
        out[det] = (ratios, shares)
    return out


def _line(m: dict) -> str:
    return (f"  {m['workers']} worker(s): {m['runs']} runs in {m['seconds']:.2f} s = "
            f"{m['throughput']:.1f} runs/s ({1000 * m['seconds'] / m['runs']:.1f} ms wall per run, "
            f"{1000 * m['run_seconds']:.1f} ms per run inside a worker, workers busy {100 * m['busy']:.0f} %; "
            f"{m['failed']} failed; client process (preparation, scheduler, nannies, records, merge) "
            f"{m['helper_load']:.2f} cores, other jobs "
            f"{m['other_load']:.2f} cores; cluster start-up {m['start_up']:.1f} s, not timed)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    p.add_argument("--seeds", type=int, default=1, help="seeds of the throughput grid (744 runs each; default 1)")
    p.add_argument("--stop-time", type=float, default=6.28, help="run length, s (default 6.28, one lap)")
    p.add_argument("--runs", type=int, default=None,
                   help="also run a campaign of at least this many runs and report its cost per run")
    p.add_argument("--chunk", type=int, default=None, help="runs per Dask task (default: automatic)")
    p.add_argument("--repeat", type=int, default=3, help="measurements per worker count, interleaved (default 3)")
    p.add_argument("--pairs", type=int, default=30,
                   help="C-loop lap / campaign run pairs of the per-run cost measurement (default 30; 0: skip)")
    args = p.parse_args(argv)
    counts = [int(s) for s in args.workers.split(",") if s.strip()]
    print(f"cores: {os.cpu_count()}; build root: {os.environ.get('ARMCOSIM_BUILD', 'build')}")
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        grid = grid_for(args.seeds, args.stop_time)
        if args.pairs:
            print(f"cost per run, in this process: {args.pairs} pairs of (one C-loop lap, one Gauss-Seidel "
                  "campaign run), median and quartiles of the pairs' CPU ratios (goal <= 1.25x):")
            for det, (ratios, shares) in paired_cost(grid, args.pairs).items():
                q1, med, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
                bare = statistics.median(r * (1 - f) for r, f in zip(ratios, shares))
                print(f"  {det}: a campaign run / the C loop's lap {med:.2f}x (quartiles {q1:.2f}x .. "
                      f"{q3:.2f}x); metrics {100 * statistics.median(shares):.0f} % of a run "
                      f"(without them {bare:.2f}x)", flush=True)
        print(f"throughput: runs of {args.stop_time:g} s, {grid.count_text()}")
        if args.repeat < 1:
            return 0
        by_count = {n: [] for n in counts}
        laps = []
        for r in range(args.repeat):
            print(f" round {r + 1}")
            laps.append(reference_laps(grid.detectors, grid.algorithms, args.stop_time))
            print("  one lap's CPU time (best of 5): " + "; ".join(
                f"{det}: the C loop over its FMUs {1e3 * v['c_loop']:.2f} ms, ours (simulate, no metrics) "
                + ", ".join(f"{alg} {1e3 * v[alg]:.2f} ms" for alg in grid.algorithms)
                for det, v in laps[-1].items()))
            for n in counts:
                by_count[n].append(measure(grid, n, Path(tmp) / f"w{n}-r{r}", args.chunk))
                print(_line(by_count[n][-1]), flush=True)
                print("    CPU per run in the worker, median: " + "; ".join(
                    f"{det} {alg} {1e3 * c:.2f} ms (metrics {1e3 * mc:.2f})"
                    for (det, alg), (c, mc) in by_count[n][-1]["cpu"].items()), flush=True)
        print("CPU per campaign run in a worker / one lap, per round (a Jacobi lap evaluates the FMUs' "
              "outputs with the held inputs and again with the new ones: the peer is our own Jacobi lap; "
              "Gauss-Seidel runs against the C loop, goal <= 1.25x):")
        for det in grid.detectors:
            for alg in grid.algorithms:
                peer = "c_loop" if alg == "gauss-seidel" else alg
                for n, ms in by_count.items():
                    got = [(m["cpu"][det, alg], lap[det][peer]) for m, lap in zip(ms, laps) if (det, alg) in m["cpu"]]
                    if got:
                        print(f"  {det}, {alg}, {n} worker(s), / {'the C loop' if peer == 'c_loop' else 'ours'}: "
                              + ", ".join(f"{c / lap:.2f}x" for (c, _), lap in got) + "; without the metrics "
                              + ", ".join(f"{(c - mc) / lap:.2f}x" for (c, mc), lap in got))
        median = {n: statistics.median(m["throughput"] for m in ms) for n, ms in by_count.items()}
        print("median throughput: " + ", ".join(f"{n} worker(s) {median[n]:.1f} runs/s" for n in counts))
        best = {n: max(m["throughput"] for m in ms) for n, ms in by_count.items()}
        print("best round:        " + ", ".join(f"{n} worker(s) {best[n]:.1f} runs/s" for n in counts))
        base = counts[0]
        for n in counts[1:]:
            goal = " (goal >= 1.8x on 2 cores)" if (base, n) == (1, 2) else ""
            paired = [(b["throughput"] / a["throughput"], max(a["other_load"], b["other_load"]) < QUIET)
                      for a, b in zip(by_count[base], by_count[n])]
            quiet = [r for r, q in paired if q]
            print(f"scaling {base} -> {n} workers, per round: "
                  + ", ".join(f"{r:.2f}x{'' if q else ' (other load)'}" for r, q in paired))
            print(f"scaling {base} -> {n} workers: "
                  + (f"{statistics.median(quiet):.2f}x (median of {len(quiet)} quiet rounds){goal}"
                     if quiet else f"no quiet round (other jobs used >= {QUIET} cores){goal}")
                  + f"; all rounds: {median[n] / median[base]:.2f}x (medians), "
                  f"{best[n] / best[base]:.2f}x (best rounds)")
        if args.runs:
            seeds = math.ceil(args.runs / len(grid_for(1, args.stop_time).points()))
            big = grid_for(seeds, args.stop_time)
            n = max(counts)
            print(f"large campaign: {len(big.points())} runs (the smallest whole grid with >= {args.runs}; "
                  f"{seeds} seeds) on {n} workers")
            m = measure(big, n, Path(tmp) / "big", args.chunk)
            print(_line(m))
            print(f"cost per run: {1000 * m['seconds'] / m['runs']:.1f} ms wall on {n} workers, "
                  f"{1000 * m['seconds'] * n / m['runs']:.1f} worker-ms per run; end to end (export, "
                  f"reference laps, runs, Parquet merge, summary; no figures, cluster running) "
                  f"{m['end_to_end']:.1f} s = {1000 * m['end_to_end'] / m['runs']:.1f} ms per run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
