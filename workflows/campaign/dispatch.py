"""Running a campaign's tasks: serially in this process, or on a Dask cluster.

A *task* is ``(data, specs)``: the ``.ssp`` bytes of one detector's system and
a chunk of run specs for it (:func:`workflows.campaign.worker.run_chunk`).
Every finished record is handed to ``on_record`` at once (the caller stores
it), so an interrupted campaign keeps everything finished so far.

Dask
----
Without ``scheduler`` a :class:`distributed.LocalCluster` is started on this
machine: ``workers`` processes (default: the number of cores) with one thread
each (the FMUs are C code called through ctypes; processes keep runs
independent and use every core). With ``scheduler`` (``tcp://HOST:PORT``) an
existing cluster is used; its workers need armcosim installed (the Python
packages, not the build directory: each system's bytes are scattered to
every worker once and passed to its tasks by reference).
"""
from __future__ import annotations

import logging
import math
import os
import sys

from workflows.campaign.grid import CampaignError
from workflows.campaign.worker import run_chunk, run_spec

#: Largest number of runs in one Dask task.
MAX_CHUNK = 40
#: Guided chunking: a task takes the remaining runs / (GUIDED * workers).
GUIDED = 2


def split(work: list, n_workers: int, chunk: int | None = None) -> list:
    """``[(data, specs), ...]`` -> tasks ``[(data, chunk of specs), ...]``, never mixing systems.

    ``n_workers`` is the number of task slots (worker threads) of the cluster.

    With ``chunk`` every task has that many runs. Otherwise the chunks are
    *guided*: each task takes ``remaining / (GUIDED * n_workers)`` runs
    (at most :data:`MAX_CHUNK`), so the first tasks are large (little
    per-task overhead) and the last ones single runs (no worker idles long
    at the end while another finishes a big chunk).
    """
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise CampaignError(f"campaign: --chunk {chunk} must be a positive integer")
    remaining = sum(len(specs) for _, specs in work)
    tasks = []
    for data, specs in work:
        i = 0
        while i < len(specs):
            size = int(chunk) if chunk is not None else \
                max(1, min(MAX_CHUNK, math.ceil(remaining / (GUIDED * max(1, n_workers)))))
            tasks.append((data, specs[i:i + size]))
            i += size
            remaining -= len(tasks[-1][1])
    return tasks


def _bar(total: int, progress, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, disable=(not progress) if progress is not None else None, unit="run",
                desc=desc, file=sys.stderr, dynamic_ncols=True)


def run_serial(work: list, on_record, *, progress=None) -> int:
    """Run every spec in this process; returns 1 (the worker count)."""
    total = sum(len(specs) for _, specs in work)
    with _bar(total, progress, "campaign (serial)") as bar:
        for data, specs in work:
            for spec in specs:
                on_record(run_spec(spec, data))
                bar.update(1)
    return 1


def _failed(spec: dict, err: BaseException) -> dict:
    return dict(spec["coords"], key=spec["key"], status="failed", seconds=float("nan"), host="", pid=-1,
                error=f"{type(err).__name__} (task lost): {str(err).strip()[:500]}")


#: Dask settings of the local cluster (see :func:`local_cluster`).
QUIET_DASK = {"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "100ms",
              "distributed.worker.memory.monitor-interval": "1s",
              "distributed.admin.system-monitor.interval": "2s"}


def local_cluster(workers: int):
    """A :class:`distributed.LocalCluster` of ``workers`` processes, one thread each.

    Dask's own background work is turned down, since on a small machine it
    takes CPU from the runs: the workers' statistical profiler (a thread
    sampling every stack every 10 ms; about 9 % of a run's time here) is
    off, and the event-loop tick, memory monitor and system monitor run less
    often (:data:`QUIET_DASK`; idle overhead 0.08 -> 0.03 cores on 2 workers).
    """
    import dask
    from distributed import LocalCluster
    with dask.config.set(QUIET_DASK):
        return LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=logging.ERROR)


def _cluster(scheduler, workers):
    from distributed import Client
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as err:
            raise CampaignError(f"campaign: cannot reach the Dask scheduler {scheduler}: {err}; "
                                "check the address (tcp://HOST:PORT) and that it is running") from None
    n = workers or os.cpu_count() or 1
    if int(n) != n or n < 1:
        raise CampaignError(f"campaign: --workers {workers} must be a positive integer")
    cluster = local_cluster(int(n))
    return Client(cluster), cluster


def run_dask(work: list, on_record, *, scheduler=None, workers=None, chunk=None, progress=None) -> int:
    """Run every spec on a Dask cluster; returns the number of workers used.

    A task that fails as a whole (a worker lost) gives a failed record for
    each of its runs; the rest go on.
    """
    from distributed import as_completed
    total = sum(len(specs) for _, specs in work)
    client, cluster = _cluster(scheduler, workers)
    futures = []
    try:
        nthreads = client.nthreads()                 # worker address -> threads (task slots)
        if not nthreads:
            print(f"campaign: the Dask scheduler {scheduler} has no workers yet; the runs wait for them",
                  file=sys.stderr)
        n_workers = max(1, len(nthreads))
        slots = max(n_workers, sum(nthreads.values()))
        blobs = {}
        for data, _ in work:
            if id(data) not in blobs:
                blobs[id(data)] = client.scatter(data, broadcast=True, hash=True)
        tasks = split(work, slots, chunk)
        chunk_of = {}
        for data, specs in tasks:
            fut = client.submit(run_chunk, blobs[id(data)], specs, pure=False)
            chunk_of[fut.key] = specs
            futures.append(fut)
        with _bar(total, progress, f"campaign ({n_workers} workers)") as bar:
            for fut in as_completed(futures):
                try:
                    records = fut.result()
                except Exception as err:     # the task itself was lost: its runs fail, the rest go on
                    records = [_failed(spec, err) for spec in chunk_of[fut.key]]
                for record in records:
                    on_record(record)
                bar.update(len(records))
        return n_workers
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        client.close()
        if cluster is not None:
            cluster.close()
