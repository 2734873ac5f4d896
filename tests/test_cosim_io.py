"""Results files, SSP write -> read identity, export, determinism, native == Python on a scenario."""

import os
import zipfile

import numpy as np
import pytest

import cosim
from cosim.observers import Results
from cosim.ssp import read_ssd, read_ssp, ssd_bytes, write_ssd
from tiny_systems import system_file

SCENARIOS = ["pd", "ct_exact", "ct_mismatch", "adaptive", "nn", "fdi_paper", "fdi_model", "fdi_closed_loop"]


def _results():
    t = np.arange(5) * 0.1
    data = np.column_stack([np.sin(t) / 3, [1, -2, 3, 4, 5], [0, 1, 1, 0, 1]])
    return Results(t, data, ["a.x", "a.n", "a.b"], ["Real", "Integer", "Boolean"])


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_results_round_trip(tmp_path, suffix):
    r = _results()
    p = r.save(tmp_path / f"r{suffix}")
    back = cosim.read_results(p)
    assert back.columns == r.columns
    assert np.array_equal(back.time, r.time) and np.array_equal(back.data, r.data)
    assert back["a.n"].dtype.kind == "i"
    if suffix == ".parquet":
        assert back["a.b"].dtype == bool


def test_csv_format(tmp_path):
    text = _results().to_csv(tmp_path / "r.csv").read_text().splitlines()
    assert text[0] == "time,a.x,a.n,a.b"
    assert text[2] == f"0.1,{float(np.sin(0.1) / 3)!r},-2,1"


def test_read_results_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t,a\n1,2\n")
    with pytest.raises(ValueError, match=r"bad\.csv: first column is \['t'\], expected 'time'"):
        cosim.read_results(p)
    p.write_text("time,a\n1,x\n")
    with pytest.raises(ValueError, match=r"bad\.csv: not a numeric results table \(line 2, column 'a': 'x'\)"):
        cosim.read_results(p)
    p.write_text("time,a\n0,1\n0,2\n")            # (a repeated instant is a row, e.g. at an event)
    assert list(cosim.read_results(p).time) == [0.0, 0.0]
    with pytest.raises(FileNotFoundError, match=r"none\.csv: results file not found"):
        cosim.read_results(tmp_path / "none.csv")
    with pytest.raises(KeyError, match=r"no recorded column .a\.y. \(closest: a\.x"):
        _results()["a.y"]


def test_a_parquet_results_file_is_held_to_the_csv_form(tmp_path):
    """(the CSV cases are in tests/test_hostile.py)"""
    import pyarrow as pa
    import pyarrow.parquet as pq
    q = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"time": [0.0, 0.2, 0.1], "a": [1.0, 2.0, 3.0]}), q)
    with pytest.raises(ValueError, match=r"bad\.parquet: time goes back on row 3 \(0\.1 s after 0\.2 s\)"):
        cosim.read_results(q)
    pq.write_table(pa.Table.from_arrays([pa.array([0.0]), pa.array([1.0]), pa.array([2.0])], ["time", "a", "a"]), q)
    with pytest.raises(ValueError, match=r"bad\.parquet: column 'a' appears twice \(columns 2 and 3\)"):
        cosim.read_results(q)


def test_column_numbers_index_the_raw_data():
    r = _results()
    numbers = r.column_numbers(list(reversed(r.columns)))
    np.testing.assert_array_equal(r.data[:, numbers], np.column_stack([r[c] for c in reversed(r.columns)]))
    with pytest.raises(KeyError, match=r"no recorded column 'a\.nope'"):
        r.column_numbers([r.columns[0], "a.nope"])


@pytest.mark.parametrize("name", SCENARIOS)
def test_ssd_write_read_identity(tmp_path, name):
    from cosim.api import SCENARIO_DIR

    d = read_ssd(SCENARIO_DIR / f"{name}.ssd", base=tmp_path)
    data = ssd_bytes(d)
    p = write_ssd(d, tmp_path / "x.ssd")
    d2 = read_ssd(p, base=tmp_path)
    assert ssd_bytes(d2) == data
    assert data == (SCENARIO_DIR / f"{name}.ssd").read_bytes()  # shipped files are what the writer writes
    assert d2.description and d2.sets


def test_ssp_export_is_self_contained_and_reproducible(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"],
                    stop=0.1, bindings={"g": {"k": 4.0}})
    s = cosim.load(p)
    s.set("r.rate", 0.5)
    a = s.export(tmp_path / "a.ssp")
    b = s.export(tmp_path / "b.ssp")
    assert a.read_bytes() == b.read_bytes()
    names = zipfile.ZipFile(a).namelist()
    assert names[0] == "SystemStructure.ssd" and "resources/ramp.fmu" in names and "resources/g.ssv" in names
    d = read_ssp(a)
    assert [c.source for c in d.components] == ["resources/ramp.fmu", "resources/gain.fmu"]
    r1, r2 = s.simulate(), cosim.load(a).simulate()
    assert np.array_equal(r1.data, r2.data)
    assert r2["g.y"][-1] == pytest.approx(4 * 0.5 * 0.1)


@pytest.mark.parametrize("name", ["fdi_closed_loop", "pd"])
def test_ssp_export_binds_each_connected_input_to_its_value_at_the_start(tmp_path, name):
    """Every connected input's binding is its source's value at the start of our own run (factor
    and offset applied): a master that settles the initial loop in fewer passes than it has hops
    (Ecos) starts from the same point. Our own run of the archive is unchanged, bit for bit."""
    s = cosim.load(name)
    run = s.simulate(stop_time=0.01)
    d = read_ssp(s.export(tmp_path / f"{name}.ssp"))
    bound = {c.name: {k: v for b in c.bindings for k, v in (b.values or {}).items()} for c in d.components}
    for c in d.connections:
        want = run[f"{c.start_element}.{c.start_connector}"][0] * (c.factor or 1.0) + (c.offset or 0.0)
        assert bound[c.end_element][c.end_connector] == want, (c.end_element, c.end_connector)
    again = cosim.load(tmp_path / f"{name}.ssp").simulate(stop_time=0.5)
    assert np.array_equal(again.data, s.simulate(stop_time=0.5).data)


def test_ssp_export_initial_inputs_apply_factor_and_offset_and_need_no_step(tmp_path, tiny_fmus):  # noqa: F811
    """An integrator starting at x0 = 3 feeds a gain through a connection with factor 2 and
    offset 1: the exported start value of g.u is 7. Without any step size in the system the
    archive is still written, without initial inputs (a run then asks for a step)."""
    from cosim.ssp import write_ssd
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"i": "integrator", "g": "gain"}, ["i.y -> g.u"],
                    stop=0.1, bindings={"i": {"x0": 3.0}})
    d = read_ssd(p, base=tmp_path)
    d.connections[0].factor, d.connections[0].offset = 2.0, 1.0
    write_ssd(d, p)
    s = cosim.load(p)
    assert s.initial_inputs() == {"g": {"u": 7.0}}
    bound = {c.name: {k: v for b in c.bindings for k, v in (b.values or {}).items()}
             for c in read_ssp(s.export(tmp_path / "a.ssp")).components}
    assert bound["g"]["u"] == 7.0 and bound["i"]["x0"] == 3.0
    d.step_size = None
    write_ssd(d, p)
    stepless = cosim.load(p)
    assert stepless.initial_inputs() == {}
    assert "u" not in {k for b in read_ssp(stepless.export(tmp_path / "b.ssp")).component("g").bindings
                       for k in (b.values or {})}


def _need_scenario_fmus():
    return cosim.load("pd")


def test_native_equals_python_on_pd():
    s = _need_scenario_fmus()
    for alg in ("gauss-seidel", "jacobi"):
        a = s.simulate(stop_time=1.0, algorithm=alg)
        b = s.simulate(stop_time=1.0, algorithm=alg, native=False)
        assert np.array_equal(a.data, b.data), alg


def test_determinism_identical_files(tmp_path):
    s = _need_scenario_fmus()
    s.simulate(stop_time=1.0, out=tmp_path / "a.csv")
    s.simulate(stop_time=1.0, out=tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios_native_equals_python(name):
    s = cosim.load(name)
    out = []
    for native in (True, False):
        try:
            out.append((s.simulate(native=native), None))
        except cosim.ModelError as exc:   # a diverging loop must fail the same way on both paths
            out.append((exc.partial, str(exc)))
    (a, ea), (b, eb) = out
    assert ea == eb
    assert np.array_equal(a.data, b.data)


def test_pd_matches_paper():
    s = _need_scenario_fmus()
    r = s.simulate()
    e = np.degrees([r["controller.e[1]"][-1], r["controller.e[2]"][-1]])
    assert abs(e[0] - 7.5256) < 0.05 and abs(e[1] - 2.7662) < 0.05


def test_initialization_failure_names_component():
    s = _need_scenario_fmus().copy()
    s.set("trajectory.a", 3.0)   # the path leaves the workspace: refused at initialization
    with pytest.raises(cosim.ModelError, match=r"component 'trajectory': fmi2ExitInitializationMode returned Error") as ei:
        s.simulate(stop_time=0.1)
    assert len(ei.value.partial) == 0 and not ei.value.partial.complete


@pytest.mark.parametrize("name", ["nn", "fdi_paper", "fdi_model", "fdi_closed_loop"])
def test_fdi_scenarios_with_standin_parameters(tmp_path, monkeypatch, name):
    from tiny_systems import standin_build

    monkeypatch.setenv("ARMCOSIM_BUILD", str(standin_build(tmp_path / "build")))
    monkeypatch.setenv("ARMCOSIM_NO_ENSURE", "1")
    s = cosim.load(name)
    a = s.simulate(stop_time=0.2)
    b = s.simulate(stop_time=0.2, native=False)
    assert np.array_equal(a.data, b.data)
    assert s.start_value("plant.d[1]") == 1.0          # the input's start value from the binding
    if name != "nn":
        assert s.start_value("sensors.fault[1].t_off") == pytest.approx(1.05)
        assert a["sensors.fault_active[2]"][0] and not a["sensors.fault_active[4]"][0]


def test_concurrent_first_use_of_caches(tmp_path, tiny_fmus):  # noqa: F811
    """Several processes unpacking the same .ssp/FMUs and compiling the core at once (Dask workers)."""
    import subprocess
    import sys

    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "g": "gain"}, ["r.y -> g.u"], stop=0.1)
    ssp = cosim.load(p).export(tmp_path / "s.ssp")
    env = dict(os.environ, ARMCOSIM_CACHE=str(tmp_path / "cache"))
    code = f"import cosim; print(len(cosim.load({str(ssp)!r}).simulate()))"
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(4)]
    for proc in procs:
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0 and out.strip() == "11", err
