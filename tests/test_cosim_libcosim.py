"""Cross-check with libcosim: our exported .ssp runs unchanged in libcosimpy and
our Jacobi mode reproduces its results. Tolerance: exact (0.0) — both use
integer-nanosecond time, the same call order and the same doStep arguments.
libcosim runs in a child process (it segfaults on some inputs)."""

import numpy as np

import cosim
from cosim import foreign
from tiny_systems import system_file

TOLERANCE = 0.0


def compare(ssp, step, n, tmp_path):
    lc = foreign.run("libcosim", ssp, step, n * step, timeout=300)
    assert lc.complete, lc.error
    ours = cosim.load(ssp).simulate(stop_time=n * step, step=step, algorithm="jacobi")
    cols = [c for c in ours.columns if c in lc.columns]
    assert cols
    np.testing.assert_array_equal(lc.time, ours.time[1:])
    for c in cols:
        np.testing.assert_allclose(ours[c][1:], lc[c], rtol=0, atol=TOLERANCE, err_msg=c)
    return ours, lc


def test_tiny_multirate_system_matches(tmp_path, tiny_fmus):  # noqa: F811
    p = system_file(tmp_path / "s.ssd", tiny_fmus, {"r": "ramp", "s": "sampler", "g": "gain", "i": "integrator"},
                    ["r.y -> s.u", "s.y -> g.u", "g.y -> i.u"], stop=0.2, step=0.01, steps={"s": 0.05},
                    bindings={"s": {"Ts": 0.05}, "g": {"k": 3.0}})
    s = cosim.load(p)
    ssp = s.export(tmp_path / "s.ssp")
    compare(ssp, 0.01, 20, tmp_path)


def test_pd_scenario_matches(tmp_path):
    s = cosim.load("pd")
    ssp = s.export(tmp_path / "pd.ssp")
    ours, lc = compare(ssp, 0.001, 500, tmp_path)
    # and Gauss-Seidel differs from it (no one-step delay)
    gs = s.simulate(stop_time=0.5)
    assert not np.array_equal(gs["plant.q[1]"][1:], lc["plant.q[1]"])


def test_five_fmu_multirate_fdi_system_matches(tmp_path, monkeypatch):
    from tiny_systems import standin_build

    monkeypatch.setenv("ARMCOSIM_BUILD", str(standin_build(tmp_path / "build")))
    monkeypatch.setenv("ARMCOSIM_NO_ENSURE", "1")
    s = cosim.load("fdi_paper")
    ssp = s.export(tmp_path / "fdi.ssp")
    compare(ssp, 0.001, 400, tmp_path)
