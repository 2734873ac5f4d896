"""Tests of ``armcosim campaign``: Dask == serial, resume, failed runs, offline sweep, CLI errors.

The closed loop runs for real (short stop times, tiny grids) in a private
build root: FMUs from the build cache, the nn controller's theta0 written
directly as the true parameters (training is tested elsewhere), the
detectors fitted on one fault-free lap.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from standin_params import private_build_root
from workflows.campaign import store as campaign_store
from workflows.campaign import CampaignError, Grid, run_campaign
from workflows.campaign.grid import RunPoint, fault_size, parse_pairs, run_key, run_sets
from workflows.campaign.sweep import rates_at, sweep_thresholds, threshold_at_far

METRICS = ("status", "n_samples", "n_faulty", "n_fault_free", "detection_rate", "false_alarm_rate",
           "isolation_accuracy", "detected", "delay", "isolation_delay", "T_limit", "size_abs",
           "size_signal")
TINY = dict(seeds=(1, 2), sensors=(2, 5), kinds=("bias", "stuck"), sizes=(10,), pairs=(),
            detectors=("fdi_pca", "fdi_model"), algorithms=("gauss-seidel",), stop_time=1.5, onsets=(1.0,),
            duration=None, skip=0.5)
#: samples of a 1.5 s run (the end point t = 1.5 s is not one)
N_TINY = 150


@pytest.fixture(scope="module")
def build_root(tmp_path_factory):
    """A build root with the FMUs, theta0 = true parameters, and both fitted detector sets."""
    with private_build_root(tmp_path_factory) as root:
        from cosim.ssv import write_ssv
        from workflows.artifacts import ensure_fmus
        from workflows.fit_fdi import fit_fdi
        ensure_fmus(["arm2dof", "trajectory", "adaptive", "sensors", "fdi_pca", "fdi_model"], quiet=True)
        write_ssv(root / "params" / "nn_theta.ssv",
                  {f"theta0[{i}]": v for i, v in enumerate([1.0, 1.0, 1.0, 3.0, 3.0], start=1)},
                  name="nn_theta")
        fit_fdi(runs=1, verbose=False)
        yield root


@pytest.fixture
def env(build_root, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(build_root))
    return build_root


def _same(a, b):
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _by_key(result):
    return {r["key"]: r for r in result.runs}


def test_dask_local_cluster_gives_the_serial_metrics(env, tmp_path):
    grid = Grid(**TINY)
    serial = run_campaign(grid, tmp_path / "serial", serial=True, figures=False, verbose=False)
    dask = run_campaign(grid, tmp_path / "dask", workers=2, figures=False, verbose=False)
    assert dask.workers == 2 and serial.workers == 1
    assert serial.computed == dask.computed == len(grid.points()) == 16   # stuck: one size only
    a, b = _by_key(serial), _by_key(dask)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key]["status"] == "ok", a[key]["error"]
        for name in METRICS:
            assert _same(a[key][name], b[key][name]), (key, name)
    # the per-sample records are identical too
    import pyarrow.parquet as pq
    sa = pq.read_table(tmp_path / "serial" / "samples.parquet").sort_by([("key", "ascending"), ("t", "ascending")])
    sb = pq.read_table(tmp_path / "dask" / "samples.parquet").sort_by([("key", "ascending"), ("t", "ascending")])
    assert sa.equals(sb)


def test_reused_instances_and_sample_rows_give_the_plain_runs_records(env):
    """A worker runs on reset instances of its earlier runs and records only the sample rows; each record
    equals the one of a run on fresh instances recording every point."""
    from workflows.campaign import worker
    from workflows.campaign.run import _reference, export_systems, make_specs
    grid = Grid(**dict(TINY, kinds=("bias", "drift"), algorithms=("gauss-seidel", "jacobi")))
    systems = export_systems(grid.detectors)
    specs = make_specs(grid, systems, {d: _reference(d, data, grid) for d, (data, _) in systems.items()})
    for spec in specs[:3] + specs[-3:]:
        data = systems[spec["coords"]["detector"]][0]
        fast = worker.run_spec(spec, data)
        system = worker.system_from_bytes(data)
        for target, value in spec["sets"]:
            system.set(target, value)
        results = system.simulate(stop_time=spec["stop_time"], record=worker.record_columns(system),
                                  progress=False, algorithm=spec["algorithm"])
        plain = dict(worker._metrics(results, spec))
        # the reference lap's lag (one per master: Jacobi delivers the previous sample) is the one the run
        # itself would fit
        assert spec["lags"] == [{"gauss-seidel": 0, "jacobi": 1}[spec["algorithm"]]] * 6
        fitted = dict(worker._metrics(results, {k: v for k, v in spec.items() if k != "lags"}))
        assert fast["status"] == "ok", fast["error"]
        for name in plain:
            if name == "samples":
                assert all(np.array_equal(plain[name][k], fast[name][k]) for k in plain[name]), spec["key"]
            else:
                assert _same(plain[name], fast[name]), (spec["key"], name)
                assert _same(plain[name], fitted[name]), (spec["key"], name)
    assert worker.sample_points(worker.system_from_bytes(data)) == 10


def test_the_reference_lap_sizes_faults_from_gauss_seidel_whatever_the_masters(env):
    """A grid of Jacobi runs only sizes its faults as any other (the figures of the Gauss-Seidel
    lap); the lag is fitted under each of its masters."""
    from workflows.campaign.run import export_systems
    from workflows.campaign.worker import reference_lap
    data = export_systems(("fdi_pca",))["fdi_pca"][0]
    both = reference_lap(data, 2.0, 0.5, algorithms=("gauss-seidel", "jacobi"))
    jacobi = reference_lap(data, 2.0, 0.5, algorithms=("jacobi",))
    assert both["lags"] == {"gauss-seidel": [0] * 6, "jacobi": [1] * 6}
    assert jacobi["lags"] == {"jacobi": [1] * 6}
    assert {k: v for k, v in jacobi.items() if k != "lags"} == {k: v for k, v in both.items() if k != "lags"}


def test_existing_scheduler(env, tmp_path):
    from distributed import LocalCluster
    grid = Grid(**dict(TINY, seeds=(1,), kinds=("bias",), detectors=("fdi_pca",)))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        result = run_campaign(grid, tmp_path / "remote", scheduler=cluster.scheduler_address,
                              figures=False, verbose=False)
    assert result.computed == 2 and result.failed == 0 and result.workers == 1


def test_resume_after_a_forced_stop_recomputes_nothing_finished(env, tmp_path, monkeypatch):
    grid = Grid(**TINY)
    n = len(grid.points())
    out = tmp_path / "c"
    real_write = campaign_store.write_record
    written = []

    def write_then_stop(out_dir, record):          # Ctrl-C after the 5th stored run
        real_write(out_dir, record)
        written.append(record["key"])
        if len(written) == 5:
            raise KeyboardInterrupt
    monkeypatch.setattr(campaign_store, "write_record", write_then_stop)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(grid, out, serial=True, figures=False, verbose=False)
    monkeypatch.setattr(campaign_store, "write_record", real_write)
    assert len(list((out / "runs").glob("*.json"))) == 5

    resumed = run_campaign(grid, out, serial=True, figures=True, verbose=False)
    assert (resumed.computed, resumed.reused) == (n - 5, 5)
    for name in ("runs", "samples", "summary", "summary_md", "summary_pairs", "roc", "vs_size", "by_sensor",
                 "by_sensor_signal", "delays"):
        assert resumed.paths[name].is_file(), name

    again = run_campaign(grid, out, serial=True, figures=False, verbose=False)
    assert (again.computed, again.reused) == (0, n)

    gone = sorted((out / "runs").glob("*.json"))[:3]
    for p in gone:
        p.unlink()
    (out / "runs" / "broken.json").write_text("{")     # junk is ignored
    gone[0].with_suffix(".json").write_text("{not json")  # an unreadable record is recomputed
    partial = run_campaign(grid, out, serial=True, figures=False, verbose=False)
    assert (partial.computed, partial.reused) == (3, n - 3)
    ref = _by_key(resumed)
    for key, row in _by_key(partial).items():
        for name in METRICS:
            assert _same(row[name], ref[key][name]), (key, name)
    stored = campaign_store.read_runs(out)
    assert [r["key"] for r in stored] == [r["key"] for r in partial.runs]
    assert all(_same(a[k], b[k]) for a, b in zip(stored, partial.runs) for k in a)


def test_a_failed_run_is_reported_not_fatal(env, tmp_path):
    # seed -5 makes the sensors FMU refuse initialization
    grid = Grid(**dict(TINY, seeds=(1, -5), kinds=("bias",), detectors=("fdi_pca",)))
    result = run_campaign(grid, tmp_path / "f", workers=2, figures=True, verbose=False)
    failed = [r for r in result.runs if r["status"] == "failed"]
    assert result.failed == len(failed) == 2
    assert {r["seed"] for r in failed} == {-5}
    for r in failed:
        assert "seed=-5 must be an integer in 0..2147483647" in r["error"]
        assert r["error"].startswith("ModelError: ")
        assert math.isnan(r["detection_rate"])
    assert all(r["status"] == "ok" and r["n_samples"] == N_TINY for r in result.runs if r["seed"] == 1)
    stored = campaign_store.read_runs(tmp_path / "f")
    assert [r["status"] for r in stored].count("failed") == 2
    # failed runs are retried by the next campaign, finished ones are not
    again = run_campaign(grid, tmp_path / "f", serial=True, figures=False, verbose=False)
    assert (again.computed, again.reused, again.failed) == (2, 2, 2)


def test_a_lost_task_fails_its_runs_only(env, tmp_path, monkeypatch):
    """A task that dies as a whole (e.g. its worker is killed) gives failed records for its runs."""
    from distributed import LocalCluster
    from workflows.campaign import dispatch as campaign_exec
    real = campaign_exec.run_chunk

    def flaky(data, specs):                          # in-process workers see the patched function
        if any(s["coords"]["seed"] == 2 for s in specs):
            raise RuntimeError("worker lost")
        return real(data, specs)
    monkeypatch.setattr(campaign_exec, "run_chunk", flaky)
    grid = Grid(**dict(TINY, kinds=("bias",), detectors=("fdi_pca",)))
    with LocalCluster(n_workers=1, processes=False, threads_per_worker=1, dashboard_address=None) as cluster:
        result = run_campaign(grid, tmp_path / "lost", scheduler=cluster.scheduler_address, chunk=1,
                              figures=False, verbose=False)
    failed = [r for r in result.runs if r["status"] == "failed"]
    assert len(result.runs) == 4 and {r["seed"] for r in failed} == {2} and len(failed) == 2
    assert all(r["error"] == "RuntimeError (task lost): worker lost" for r in failed)
    assert all(r["status"] == "ok" for r in result.runs if r["seed"] == 1)


def test_offline_sweep_at_T_limit_gives_the_recorded_rates(env, tmp_path):
    """fdi_pca is memoryless: thresholding the stored T at T_limit reproduces the run's own metrics."""
    import pyarrow.parquet as pq
    grid = Grid(**dict(TINY, detectors=("fdi_pca",), kinds=("bias",)))
    result = run_campaign(grid, tmp_path / "s", serial=True, figures=False, verbose=False)
    samples = pq.read_table(result.paths["samples"]).to_pylist()
    for run in result.runs:
        mine = [s for s in samples if s["key"] == run["key"]]
        T = np.array([s["T"] for s in mine])
        t = np.array([s["t"] for s in mine])
        truth = np.array([s["truth"] for s in mine])
        assert len(mine) == run["n_samples"] and run["sweep_mismatch"] == 0
        far, det = rates_at(T[(truth == 0) & (t >= grid.skip - 1e-9)], T[truth > 0], [run["T_limit"]])
        assert far[0] == pytest.approx(run["false_alarm_rate"])         # after start-up
        assert det[0] == pytest.approx(run["detection_rate"])
        assert set(truth) == {0, run["sensor"]}
        assert min(s["t"] for s in mine if s["truth"]) == pytest.approx(grid.onsets[0])


def test_a_grid_of_start_up_faults_only_reports_without_figures(env, tmp_path):
    """Every figure shows single faults after start-up: a grid whose onsets are all inside the
    start-up writes its tables and says why there are no figures (it used to stop with a
    matplotlib ValueError after the runs were stored)."""
    grid = Grid(seeds=(1,), sensors=(2,), kinds=("bias",), sizes=(10,), pairs=(), detectors=("fdi_model",),
                algorithms=("gauss-seidel",), stop_time=1.5, onsets=(0.2,), duration=0.5, skip=0.5)
    result = run_campaign(grid, tmp_path / "s", serial=True, figures=True, verbose=False)
    assert result.failed == 0, [r["error"] for r in result.runs]
    text = (tmp_path / "s" / "summary.md").read_text()
    assert "## Single faults during start-up" in text
    assert "No figures: they show single faults after start-up, and this grid has none" in text
    assert not (tmp_path / "s" / "figures").exists()


def test_pairs_start_up_faults_and_both_masters(env, tmp_path):
    """The grid's other axes: two faults at once, an onset during start-up, the Jacobi master."""
    grid = Grid(seeds=(1,), sensors=(4,), kinds=("bias",), sizes=(10,), pairs=((2, 4),), pair_sizes=(10,),
                detectors=("fdi_pca",), algorithms=("gauss-seidel", "jacobi"), stop_time=2.0, onsets=(0.2, 1.0),
                duration=0.5, skip=0.5)
    assert grid.count_text() == ("1 detectors x 2 algorithms x 2 onsets x 2 faults (1 channels x (1 kinds x 1 "
                                 "sizes) = 1 single faults; 1 pairs x 1 kinds x 1 sizes = 1 two-fault cases) x "
                                 "1 seeds = 8 runs")
    result = run_campaign(grid, tmp_path / "p", serial=True, figures=True, verbose=False)
    assert result.failed == 0, [r["error"] for r in result.runs]
    runs = result.runs
    assert {(r["algorithm"], r["onset"], r["sensor2"]) for r in runs} == {
        (a, o, s) for a in ("gauss-seidel", "jacobi") for o in ("start-up", "after start-up") for s in (0, 4)}
    pair = [r for r in runs if r["sensor2"]]
    assert all(r["sensor"] == 2 and r["sensor2"] == 4 and not math.isnan(r["all_named"]) for r in pair)
    assert all(r["named_by"] == "faulty[k]" for r in runs)
    assert all(r["n_samples"] == 200 and r["n_visible"] > 0 for r in runs)
    late = [r for r in runs if r["onset"] == "after start-up" and not r["sensor2"]]
    assert all(r["t_off"] == pytest.approx(1.5) and 0 <= r["false_alarm_post"] <= 1 for r in late)
    text = (tmp_path / "p" / "summary.md").read_text()
    for heading in ("## Single faults after start-up", "## Single faults during start-up",
                    "## Isolation per faulty channel", "## Two faults at once", "## Detectability floor",
                    "false alarms % post-fault", "| fdi_pca | jacobi | z[2]+z[4] | bias | 10 |",
                    grid.count_text()):
        assert heading in text, heading
    import json
    floor = json.loads((tmp_path / "p" / "floor.json").read_text())["fdi_pca"]
    assert len(floor["bias_noise"]) == 6 and all(0 < v < 20 for v in floor["bias_noise"])
    # (no drift in the grid: no drift floor)
    assert not (tmp_path / "p" / "drift_floor.json").exists() and "## Drift floor" not in text


def test_a_grid_with_drifts_reports_the_drift_floor_beside_its_delays(env, tmp_path):
    """OUT/drift_floor.json and its table: per rate and channel the earliest detection any test
    could make (models.detectability.drift_floor at power 0.5, over the faults' duration), with
    the campaign's median delay in brackets."""
    import json
    grid = Grid(seeds=(1,), sensors=(2,), kinds=("drift",), sizes=(10, 40), pairs=(), detectors=("fdi_model",),
                algorithms=("gauss-seidel",), stop_time=2.0, onsets=(1.0,), duration=0.5, skip=0.5)
    result = run_campaign(grid, tmp_path / "d", serial=True, figures=True, verbose=False)
    assert result.failed == 0, [r["error"] for r in result.runs]
    assert (tmp_path / "d" / "figures" / "delays.png").stat().st_size > 0
    floor = json.loads((tmp_path / "d" / "drift_floor.json").read_text())["fdi_model"]
    assert set(floor) == {"10", "40"}
    slow, fast = floor["10"], floor["40"]
    assert slow["power"] == 0.5 and slow["horizon"] == pytest.approx(0.5) and slow["rate"] == 10
    assert all(0 < f < s <= 0.5 for f, s in zip(fast["delay"], slow["delay"]))
    text = (tmp_path / "d" / "summary.md").read_text()
    assert "## Drift floor: earliest detection any test could make (ms after onset)" in text
    delays = {float(r["size_noise"]): r["delay"] for r in result.runs}     # (one seed: its median)
    for rate, f in floor.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| fdi_model | {rate} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2] == f"{1000 * f['delay'][0]:.0f}"                 # z[1]: no runs on it
        assert cells[3] == f"{1000 * f['delay'][1]:.0f} ({1000 * delays[float(rate)]:.0f})"
    # a drift shorter than a sample: its floor is "not within" that sample, not an error
    brief = Grid(**dict(vars(grid), duration=0.004, sizes=(10,)))
    result = run_campaign(brief, tmp_path / "b", serial=True, figures=False, verbose=False)
    assert result.failed == 0, [r["error"] for r in result.runs]
    short = json.loads((tmp_path / "b" / "drift_floor.json").read_text())["fdi_model"]["10"]
    assert short["delay"] == [None] * 6 and short["horizon"] == 0.004
    assert "| fdi_model | 10 | n/a | n/a (" in (tmp_path / "b" / "summary.md").read_text()    # z[2] ran
    # the delays figure's dotted line: the floor's median over the channels that ran
    from workflows.campaign.figures import drift_floor_ms
    both = {"fdi_model": {"10": {"delay": [0.2, 0.4, None, 0.1, 0.1, 0.1]}}}
    assert drift_floor_ms(both, "fdi_model", 10.0, [1, 2, 2, 3]) == pytest.approx(300.0)   # 3: none
    assert drift_floor_ms(both, "fdi_model", 5.0, [1]) is None and drift_floor_ms({}, "fdi_pca", 10, [1]) is None


def test_per_channel_figure_of_a_jacobi_only_grid_names_every_channel(tmp_path, monkeypatch):
    """by_sensor.png's legend named the channels from their Gauss-Seidel lines only: a grid run
    under Jacobi alone stopped the campaign with matplotlib's "number sections must be larger
    than 0" after every run had finished. Its title wraps to a single narrow panel."""
    import matplotlib.figure
    from workflows.campaign import figures
    rows = [{"onset": "after start-up", "detector": "fdi_pca", "kind": "gain", "sensor": s, "algorithm": "jacobi",
             "size_noise": 3.0, "detection_rate": 0.5} for s in (1, 4)]
    legends, titles = [], []
    monkeypatch.setattr(matplotlib.figure.Figure, "legend",
                        lambda fig, handles, labels, **kw: legends.append(list(labels)))
    real_suptitle = matplotlib.figure.Figure.suptitle
    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle",
                        lambda fig, text, **kw: titles.append(text) or real_suptitle(fig, text, **kw))
    path = figures.by_sensor(tmp_path / "by_sensor.png", rows)
    assert path.stat().st_size > 0
    assert legends == [["z[1]", "z[4]"]]
    assert len(titles) == 1 and len(titles[0].splitlines()) > 1
    assert max(len(line) for line in titles[0].splitlines()) < 60


def test_params_bind_another_parameter_set(env, tmp_path):
    from cosim.ssv import write_ssv
    deaf = write_ssv(tmp_path / "deaf.ssv", {"T_threshold": 1e12}, name="fdi_pca")
    grid = Grid(**dict(TINY, seeds=(1,), kinds=("bias",), detectors=("fdi_pca",)))
    plain = run_campaign(grid, tmp_path / "a", serial=True, figures=False, verbose=False)
    result = run_campaign(grid, tmp_path / "b", serial=True, figures=False, verbose=False,
                          params={"fdi_pca": deaf})
    assert {r["key"] for r in plain.runs}.isdisjoint(r["key"] for r in result.runs)   # another system
    assert all(r["detection_rate"] == 0 and r["false_alarm_rate"] == 0 and r["T_limit"] == 1e12
               for r in result.runs)


def test_sizes_in_noise_and_signal_units():
    sigma, rms, std = 0.01, 2.0, 0.5
    assert fault_size(RunPoint("fdi_pca", (2,), "bias", 10, 1), sigma, rms, std) == pytest.approx((0.1, 0.2))
    assert fault_size(RunPoint("fdi_pca", (2,), "drift", 10, 1), sigma, rms, std) == pytest.approx((0.1, 0.2))
    assert fault_size(RunPoint("fdi_pca", (2,), "gain", 10, 1), sigma, rms, std) == pytest.approx((0.05, 0.2))
    size, signal = fault_size(RunPoint("fdi_pca", (2,), "stuck", 0, 1), sigma, rms, std)
    assert size == 0 and math.isnan(signal)


def test_grid_points_and_keys():
    grid = Grid(seeds=(1, 2), sensors=(1, 3), kinds=("bias", "stuck"), sizes=(2, 5), pairs=((1, 2),),
                pair_kinds=("bias",), pair_sizes=(10,), detectors=("fdi_pca",),
                algorithms=("gauss-seidel", "jacobi"), onsets=(0.2, 1.25), stop_time=2.0)
    faults = grid.faults()
    assert len(faults) == 2 * 2 + 2 + 1                               # stuck once per sensor, one pair
    assert len(grid.points()) == 2 * 2 * len(faults) * 2              # algorithms x onsets x faults x seeds
    assert grid.count_text().endswith(f"= {len(grid.points())} runs")
    p = grid.points()[0]
    sets = run_sets(grid, p, 0.1)
    assert ("sensors.fault[1].sensor", p.sensor) in sets and ("sensors.seed", p.seed) in sets
    assert ("sensors.fault[4].sensor", 0) in sets and ("sensors.fault[2].sensor", 0) in sets
    assert ("sensors.fault[1].t_off", p.t_on + 1.5) in sets           # default duration
    key = run_key("abc", p, sets, grid)
    assert key == run_key("abc", p, sets, grid)
    assert key != run_key("abd", p, sets, grid)                      # another system
    assert key != run_key("abc", p, run_sets(grid, p, 0.2), grid)     # another size
    other = RunPoint(p.detector, p.channels, p.kind, p.size, p.seed, "jacobi", p.t_on)
    assert key != run_key("abc", other, sets, grid)                  # another master algorithm
    pair = next(q for q in grid.points() if len(q.channels) == 2)
    sets = dict(run_sets(grid, pair, [0.1, 0.2]))
    assert (sets["sensors.fault[1].sensor"], sets["sensors.fault[2].sensor"]) == (1, 2)
    assert (sets["sensors.fault[1].size"], sets["sensors.fault[2].size"]) == (0.1, 0.2)
    assert sets["sensors.fault[3].sensor"] == 0
    assert Grid(duration=None).t_off(1.0) == 1e30


def test_default_grid_is_the_issue_s():
    grid = Grid()
    assert grid.algorithms == ("gauss-seidel", "jacobi") and len(grid.pairs) == 15
    assert min(grid.sizes) == 3 and set(grid.kinds) == {"bias", "drift", "stuck", "gain"}
    assert any(t < grid.skip for t in grid.onsets) and any(t > grid.skip for t in grid.onsets)
    assert len(grid.points()) == 2 * 2 * 2 * (6 * (3 * 4 + 1) + 15) * 5


def test_readme_quotes_the_computed_count():
    """The README's campaign size is the line the default campaign prints, not typed arithmetic."""
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert Grid().count_text() + "." in readme


def test_parse_pairs():
    assert parse_pairs("all")[:2] == [(1, 2), (1, 3)] and len(parse_pairs("all")) == 15
    assert parse_pairs("none") == [] and parse_pairs("2+4, 1+6") == [(2, 4), (1, 6)]
    with pytest.raises(CampaignError, match=r"--pairs '2-4': expected 'all', 'none' or channel pairs"):
        parse_pairs("2-4")


@pytest.mark.parametrize("kwargs, message", [
    (dict(kinds=("bogus",)), "unknown fault kind 'bogus'; choose among bias, drift, stuck, gain"),
    (dict(sensors=(7,)), "sensor 7 is not a channel; choose among 1..6"),
    (dict(detectors=("pca",)), "unknown detector 'pca'; choose among fdi_pca, fdi_model"),
    (dict(sizes=(-1,)), "fault size -1 must be a positive number of noise stds"),
    (dict(stop_time=2.0, onsets=(3.0,)), r"--t-on 3 must lie inside the run \[0, 2\) s"),
    (dict(seeds=()), "the grid has no seeds"),
    (dict(algorithms=("euler",)), "unknown master algorithm 'euler'; choose among gauss-seidel, jacobi"),
    (dict(pairs=((2, 2),)), r"pair \(2, 2\) must name two different channels"),
    (dict(sensors=(), pairs=()), "the grid has no faults; give --sensors or --pairs"),
    (dict(duration=-1.0), "--duration -1 must be positive"),
])
def test_bad_grids(kwargs, message):
    with pytest.raises(CampaignError, match=message):
        Grid(**kwargs)


def test_guided_chunks_cover_every_run_once_and_shrink():
    from workflows.campaign.dispatch import MAX_CHUNK, split
    a, b = b"system a", b"system b"
    work = [(a, list(range(300))), (b, list(range(300, 312)))]
    tasks = split(work, n_workers=2)
    assert [x for _, specs in tasks for x in specs] == list(range(312))
    assert all(data is (a if specs[0] < 300 else b) for data, specs in tasks)
    assert all(x < 300 for data, specs in tasks if data is a for x in specs)
    sizes = [len(specs) for _, specs in tasks]
    assert sizes[0] == MAX_CHUNK and sizes[-1] == 1 and max(sizes) <= MAX_CHUNK
    assert [len(specs) for _, specs in split(work, 2, chunk=7)][:3] == [7, 7, 7]
    with pytest.raises(CampaignError, match="--chunk 0 must be a positive integer"):
        split(work, 2, chunk=0)


def test_sweep_helpers():
    free, faulty = np.array([0.0, 1.0, 2.0, 3.0]), np.array([2.5, 3.5])
    far, det = rates_at(free, faulty, [-1.0, 1.5, 3.0, np.inf])
    assert far.tolist() == [1.0, 0.5, 0.0, 0.0] and det.tolist() == [1.0, 1.0, 0.5, 0.0]
    thr = sweep_thresholds(np.r_[free, faulty])
    assert thr[0] < free.min() and thr[-1] == np.inf
    T = np.random.default_rng(0).chisquare(3, 100_000)
    assert np.mean(T > threshold_at_far(T, 0.01)) == pytest.approx(0.01, abs=1e-3)


@pytest.mark.parametrize("argv, message", [
    (["--kinds", "bias,bogus"], "campaign: unknown fault kind 'bogus'; choose among bias, drift, stuck, gain"),
    (["--sizes", "2,x"], "campaign: --sizes '2,x': expected a comma-separated list of numbers"),
    (["--seeds", "0"], "campaign: --seeds 0 must be a positive integer"),
    (["--stop-time", "2", "--t-on", "5"], "campaign: --t-on 5 must lie inside the run [0, 2) s"),
    (["--pairs", "1"], "campaign: --pairs '1': expected 'all', 'none' or channel pairs such as 2+4,1+6"),
    (["--algorithms", "gs"], "campaign: unknown master algorithm 'gs'"),
    (["--set", "sensors.nothing=1", "--serial"], "component 'sensors' has no variable 'nothing'"),
    (["--workers", "0"], "campaign: --workers 0 must be a positive integer"),
    (["--set", "sensors.sigma[1]=-1", "--serial", "--detectors", "fdi_pca"],
     "campaign: the fault-free reference lap of fdi_pca (scenario fdi_paper, with the --set values) failed: "),
    (["--chunk", "0"], "campaign: --chunk 0 must be a positive integer"),
    (["--params", "fdi_x=a.ssv", "--serial"], "campaign: --params fdi_x=...: 'fdi_x' is not one of the campaign's "
                                              "detectors (fdi_pca, fdi_model)"),
    (["--params", "fdi_pca"], "campaign: --params 'fdi_pca': expected DETECTOR=FILE.ssv"),
    (["--params", "fdi_pca=/nonexistent/p.ssv", "--serial"], "/nonexistent/p.ssv: parameter set not found"),
    (["--far", "2"], "campaign: --far 2 must lie strictly between 0 and 1"),
])
def test_cli_errors_are_one_line(env, tmp_path, capsys, argv, message):
    from cosim.cli import main
    assert main(["campaign", "--out", str(tmp_path / "c"), *argv]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if "warning" not in line.lower()]
    assert len(errors) == 1 and errors[0].startswith("armcosim: error: ") and message in errors[0]


def test_cli_bad_scheduler_address(env, tmp_path, capsys):
    from cosim.cli import main
    assert main(["campaign", "--seeds", "1", "--sensors", "2", "--kinds", "bias", "--sizes", "10",
                 "--detectors", "fdi_pca", "--stop-time", "1.5", "--t-on", "1", "--out", str(tmp_path / "c"),
                 "--scheduler", "foo://nowhere"]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("armcosim: error: campaign: cannot reach the Dask scheduler foo://nowhere: ")
    assert "check the address (tcp://HOST:PORT)" in err


def test_cli_ctrl_c_says_how_to_continue(env, tmp_path, capsys, monkeypatch):
    from cosim.cli import main
    from workflows.campaign import cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "run_campaign", interrupted)
    assert main(["campaign", "--out", str(tmp_path / "c")]) == 130
    err = capsys.readouterr().err.strip()
    assert err == (f"armcosim: campaign interrupted; finished runs are stored in {tmp_path / 'c' / 'runs'}: "
                   "run the same command again to continue")


def test_cli_runs_a_tiny_campaign(env, tmp_path, capsys):
    from cosim.cli import main
    out = tmp_path / "cli"
    assert main(["campaign", "--seeds", "1", "--sensors", "4", "--kinds", "bias", "--sizes", "20",
                 "--pairs", "none", "--algorithms", "gauss-seidel", "--detectors", "fdi_model",
                 "--stop-time", "1.5", "--t-on", "1", "--duration", "0", "--serial",
                 "--out", str(out), "--no-figures"]) == 0
    text = capsys.readouterr()
    assert "| fdi_model | gauss-seidel | bias | 20 | 1 | 0 |" in text.out
    assert "1 runs computed" in text.err and "= 1 runs;" in text.err
    (row,) = campaign_store.read_runs(out)
    assert row["status"] == "ok" and row["n_samples"] == N_TINY and row["sensor"] == 4
