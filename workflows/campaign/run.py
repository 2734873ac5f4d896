"""Running a campaign: export the systems, the reference laps, the specs, the runs, the files.

:func:`run_campaign` is what ``armcosim campaign`` does (:mod:`workflows.campaign.cli`):

1. Each detector's system (every fault slot off, plus ``Grid.sets``) is
   exported as a self-contained ``.ssp``: its bytes travel to the workers,
   which need no shared filesystem (:mod:`workflows.campaign.worker`).
2. One fault-free lap per detector gives each channel's noise std, RMS and
   signal std, which turn sizes in noise-std units into fault parameters and
   into signal-std units (:mod:`workflows.campaign.grid`), and the nominal
   trajectory of the detectability floor (:mod:`models.detectability`,
   written to ``OUT/floor.json``; for drifts ``OUT/drift_floor.json``).
3. Runs whose record is already in ``OUT/runs/`` are skipped (resume); the
   others run serially or on Dask (:mod:`workflows.campaign.dispatch`), each
   record stored as soon as it arrives; a failed run is a record with its
   error, never fatal.
4. ``campaign.parquet`` (one row per run) and ``samples.parquet`` (per-sample
   ``T``, isolated channel and truth) are written
   (:mod:`workflows.campaign.store`), then the summary table and figures
   (:mod:`workflows.campaign.report`).
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

# Only the grid at import time: ``armcosim`` imports this package on every start, and the
# worker, store and Dask modules (numpy, pyarrow, distributed) are imported when a campaign
# runs.
from cosim.locations import results_dir
from cosim.outputs import ensure_dir
from workflows.campaign.grid import (DETECTORS, LAP, N_SLOTS, CampaignError, Grid, fault_size, run_key,
                                     run_sets)

__all__ = ["CampaignResult", "run_campaign", "export_systems", "make_specs", "floors", "drift_floors"]


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    out_dir : pathlib.Path
    runs : list of dict
        One row per run of the grid (the rows of ``campaign.parquet``).
    computed : int
        Runs executed by this call (the others came from stored records).
    reused : int
        Runs taken from stored records.
    failed : int
        Runs whose status is ``"failed"``.
    workers : int
        Workers the runs were spread over (1 when serial).
    seconds : float
        Wall time of the execution phase (cluster start included).
    paths : dict
        Written files: ``runs``, ``samples``, ``summary``, figures.
    """

    out_dir: Path
    runs: list
    computed: int
    reused: int
    failed: int
    workers: int
    seconds: float
    paths: dict = field(default_factory=dict)

    @property
    def throughput(self) -> float:
        """Computed runs per second of execution wall time."""
        return self.computed / self.seconds if self.seconds > 0 else float("nan")


def export_systems(detectors, sets=(), params=None) -> dict:
    """Each detector's base system as ``.ssp`` bytes: ``detector -> (bytes, hash)``.

    Every fault slot is switched off, ``params[detector]`` (an ``.ssv`` file:
    another parameter set of the ``fdi`` component, e.g. an empirically
    calibrated fdi_pca) and ``sets`` applied before the export.

    Raises
    ------
    cosim.errors.CosimError
        The scenario cannot be loaded (e.g. a missing parameter set), or a
        set names an unknown variable or a bad value.
    """
    import cosim
    from cosim.ssv import read_ssv
    from workflows.campaign.worker import system_hash
    params = dict(params or {})
    bad = [d for d in params if d not in detectors]
    if bad:
        raise CampaignError(f"campaign: --params {bad[0]}=...: {bad[0]!r} is not one of the campaign's detectors "
                            f"({', '.join(detectors)})")
    out = {}
    with tempfile.TemporaryDirectory(prefix="armcosim-campaign-") as tmp:
        for det in detectors:
            system = cosim.load(DETECTORS[det])
            for name, value in (read_ssv(params[det]).items() if det in params else ()):
                system.set(f"fdi.{name}", value)
            for i in range(1, N_SLOTS + 1):
                system.set(f"sensors.fault[{i}].sensor", 0)
            for target, value in sets:
                system.set(target, value)
            data = system.export(Path(tmp) / f"{det}.ssp").read_bytes()
            out[det] = (data, system_hash(data))
    return out


def _reference(detector: str, data: bytes, grid: Grid) -> dict:
    """The fault-free reference lap of one detector's system (see :mod:`workflows.campaign.grid`)."""
    from cosim.errors import CosimError
    from workflows.campaign.worker import reference_lap
    try:
        return reference_lap(data, max(LAP, grid.stop_time), grid.skip, algorithms=grid.algorithms)
    except CosimError as err:
        raise CampaignError(f"campaign: the fault-free reference lap of {detector} (scenario "
                            f"{DETECTORS[detector]}, with the --set values) failed: {err}") from None


def make_specs(grid: Grid, systems: dict, references: dict) -> list[dict]:
    """One spec per run of ``grid`` (see :mod:`workflows.campaign.worker`)."""
    specs = []
    for point in grid.points():
        ref = references[point.detector]
        sizes = [fault_size(point, ref["sigma"][c - 1], ref["rms"][c - 1], ref["std"][c - 1])
                 for c in point.channels]
        sets = run_sets(grid, point, [s for s, _ in sizes])
        key = run_key(systems[point.detector][1], point, sets, grid)
        t_off = grid.t_off(point.t_on)
        coords = {"detector": point.detector, "scenario": DETECTORS[point.detector],
                  "algorithm": point.algorithm, "sensor": point.sensor,
                  "sensor2": point.channels[1] if len(point.channels) > 1 else 0, "kind": point.kind,
                  "size_noise": point.size, "size_signal": sizes[0][1], "size_abs": sizes[0][0],
                  "seed": point.seed, "t_on": point.t_on, "t_off": None if grid.duration is None else t_off,
                  "onset": "start-up" if point.t_on < grid.skip - 1e-9 else "after start-up",
                  "stop_time": grid.stop_time, "skip": grid.skip, "system": systems[point.detector][1]}
        specs.append({"key": key, "sets": sets, "stop_time": grid.stop_time, "skip": grid.skip,
                      "algorithm": point.algorithm, "channels": list(point.channels), "t_on": point.t_on,
                      "sigma": list(ref["sigma"]), "lags": list(ref["lags"][point.algorithm]), "coords": coords})
    return specs


def floors(references: dict) -> dict:
    """The detectability floor of each detector's system (see :mod:`models.detectability`)."""
    from models import detectability
    out = {}
    for det, ref in references.items():
        tr = ref["trajectory"]
        out[det] = detectability.bias_floor(tr["t"], tr["x"], tr["tau"], ref["sigma"]).to_dict()
    return out


def drift_floors(references: dict, rates, horizon: float, power: float = 0.5) -> dict:
    """The earliest detection of a drift of each rate (noise stds per s) any test could make, per
    detector's system (:func:`models.detectability.drift_floor`): ``{det: {"rate": floor}}``.
    ``power`` 0.5 by default: the share of runs a median delay stands for."""
    from models import detectability
    out = {}
    for det, ref in references.items():
        tr = ref["trajectory"]
        out[det] = {f"{rate:g}": detectability.drift_floor(tr["t"], tr["x"], tr["tau"], ref["sigma"], rate=rate,
                                                           horizon=horizon, power=power).to_dict()
                    for rate in rates}
    return out


def _drift_horizon(grid: Grid) -> float:
    """How long a drift floor looks: the faults' duration, at most half the lap after start-up
    (so that onsets remain)."""
    after = grid.stop_time - grid.skip
    return min(grid.duration if grid.duration is not None else after, after / 2)


def run_campaign(grid: Grid, out_dir=None, scheduler: str | None = None, workers: int | None = None,
                 *, serial: bool = False, chunk: int | None = None, progress: bool | None = None,
                 figures: bool = True, far: float = 0.01, verbose: bool = True,
                 params: dict | None = None) -> CampaignResult:
    """Run (or resume) a campaign and write its Parquet files, summary and figures.

    Parameters
    ----------
    grid : Grid
        The runs (see :class:`workflows.campaign.grid.Grid`).
    out_dir : path, optional
        Output directory (default ``results/campaign`` of the checkout or the per-user data
        directory, :func:`cosim.locations.results_dir`); records of finished
        runs in ``OUT/runs/`` are reused.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores).
    serial : bool
        Run in this process without Dask (debugging; same results).
    chunk : int, optional
        Runs per Dask task (default: automatic).
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    figures : bool
        Draw the figures (ROC, detection/isolation against size, delays).
    far : float
        False-alarm rate at which "detection at a fixed false-alarm rate" is
        reported (threshold set on the pooled fault-free samples).
    verbose : bool
        Print the summary table and the written paths.
    params : dict, optional
        ``detector -> .ssv path``: a parameter set for that detector's ``fdi``
        component (see :func:`export_systems`).

    Returns
    -------
    CampaignResult

    Raises
    ------
    CampaignError
        Bad options; cosim.errors.CosimError when a scenario cannot be loaded.
    KeyboardInterrupt
        Passed on after the cluster is shut down; every run finished so far
        is stored, and calling again with the same grid continues.

    Notes
    -----
    A script that starts the local cluster (no ``scheduler``, not
    ``serial``) must call this under ``if __name__ == "__main__":``: Dask
    starts its worker processes with ``spawn``, which re-imports the main
    module.
    """
    from workflows.campaign import dispatch, report, store
    if not 0 < far < 1:
        raise CampaignError(f"campaign: --far {far:g} must lie strictly between 0 and 1")
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise CampaignError(f"campaign: --chunk {chunk} must be a positive integer")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise CampaignError(f"campaign: --workers {workers} must be a positive integer")
    out_dir = Path(out_dir) if out_dir is not None else results_dir("campaign")
    systems = export_systems(grid.detectors, grid.sets, params)
    references = {det: _reference(det, data, grid) for det, (data, _) in systems.items()}
    specs = make_specs(grid, systems, references)
    keys = [s["key"] for s in specs]
    if len(set(keys)) != len(keys):
        raise CampaignError("campaign: the grid has duplicate points (repeated seeds, sensors, kinds, "
                            "sizes or detectors); list each value once")
    done = store.finished(out_dir, keys)
    todo = [s for s in specs if s["key"] not in done]
    ensure_dir(out_dir)
    (out_dir / "reference.json").write_text(json.dumps(references, indent=1))
    floor = floors(references)
    (out_dir / "floor.json").write_text(json.dumps(floor, indent=1))
    drift_floor = {}
    if "drift" in grid.kinds and grid.sensors:
        drift_floor = drift_floors(references, grid.sizes, _drift_horizon(grid))
        (out_dir / "drift_floor.json").write_text(json.dumps(drift_floor, indent=1, allow_nan=False))
    fresh = {}

    def on_record(record):
        store.write_record(out_dir, record)
        fresh[record["key"]] = record

    work = [(systems[det][0], [s for s in todo if s["coords"]["detector"] == det]) for det in grid.detectors]
    work = [(data, chunk_specs) for data, chunk_specs in work if chunk_specs]
    if verbose:
        print(f"campaign: {grid.count_text()}; {len(done)} already stored in {out_dir / 'runs'}, "
              f"{len(todo)} to run", file=sys.stderr)
    start = time.perf_counter()
    n_workers = 0
    if todo:
        if serial:
            n_workers = dispatch.run_serial(work, on_record, progress=progress)
        else:
            n_workers = dispatch.run_dask(work, on_record, scheduler=scheduler, workers=workers,
                                               chunk=chunk, progress=progress)
    seconds = time.perf_counter() - start
    records = [done.get(k) or fresh[k] for k in keys]
    runs_path, samples_path = store.merge(out_dir, records)
    runs = store.runs_table(records).to_pylist()
    result = CampaignResult(out_dir=out_dir, runs=runs, computed=len(todo), reused=len(done),
                            failed=sum(r["status"] != "ok" for r in runs), workers=n_workers,
                            seconds=seconds, paths={"runs": runs_path, "samples": samples_path})
    result.paths.update(report.write_report(out_dir, runs, samples_path, far=far, figures=figures,
                                                     floor=floor, drift_floor=drift_floor,
                                                     counts=grid.count_text()))
    if verbose:
        _print_outcome(result)
    return result


def _print_outcome(result: CampaignResult) -> None:
    from workflows.campaign import report
    print(report.read_summary_text(result.out_dir))
    rate = (f", {result.throughput:.1f} runs/s on {result.workers} worker{'s' if result.workers != 1 else ''}"
            if result.computed else "")
    print(f"campaign: {result.computed} runs computed in {result.seconds:.1f} s{rate}, "
          f"{result.reused} reused, {result.failed} failed", file=sys.stderr)
    failed = [r for r in result.runs if r["status"] != "ok"]
    for r in failed[:5]:
        where = f"sensors {r['sensor']}+{r['sensor2']}" if r["sensor2"] else f"sensor {r['sensor']}"
        print(f"  failed: {r['detector']} ({r['algorithm']}) {where} {r['kind']} size {r['size_noise']:g} "
              f"onset {r['t_on']:g} s seed {r['seed']}: {r['error']}", file=sys.stderr)
    if len(failed) > 5:
        print(f"  ... and {len(failed) - 5} more failed runs (status and error in campaign.parquet)",
              file=sys.stderr)
    for name, path in result.paths.items():
        print(f"  {name}: {path}", file=sys.stderr)
