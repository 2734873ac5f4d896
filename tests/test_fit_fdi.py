"""Tests of workflows.fit_fdi with a stand-in system (no FMUs), and one real run (slow)."""
from __future__ import annotations

import argparse
import sys
import types

import numpy as np
import pytest

from cosim.observers import Results
from cosim.ssv import read_ssv
from models import pca
from workflows import fit_fdi as ff


class FakeSystem:
    """Records what is set; simulates a 3-factor signal plus seed-dependent noise at 1 ms."""

    calls: list = []

    def __init__(self, scenario):
        self.scenario = scenario
        self.values = {}
        FakeSystem.calls.append(self)

    def set(self, name, value):
        self.values[name] = value
        return self

    def simulate(self, stop_time):
        t = np.arange(int(round(stop_time / 0.001)) + 1) * 0.001
        k = np.floor(t / 0.01 + 1e-9) * 0.01                        # held at the sample instants
        f = np.column_stack([np.sin(k), np.cos(2 * k), np.sin(3 * k + 1)])
        z = f @ pca.PLACEHOLDER_LOADINGS.T
        noise = np.random.default_rng(self.values["sensors.seed"]).normal(size=(len(np.unique(k)), 6))
        z = z + 0.05 * noise[np.round(k / 0.01).astype(int)]
        cols = [f"sensors.z[{i}]" for i in range(1, 7)] + ["controller.tau[1]"]
        return Results(t, np.column_stack([z, np.zeros_like(t)]), cols)


@pytest.fixture
def build_root(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "build"))
    monkeypatch.setitem(sys.modules, "models.fdi_model", types.ModuleType("models.fdi_model"))
    FakeSystem.calls = []
    return tmp_path / "build"


def test_fit_writes_the_fitted_model_and_reports(build_root, capsys):
    result = ff.fit_fdi(runs=3, load=FakeSystem, stop_time=2.0, skip=0.0)
    assert result.path == build_root / "params" / "fdi_pca.ssv"
    assert read_ssv(result.path) == result.model.to_parameters() | {"holdoff": 0.0}
    assert result.samples.shape == (3 * 200, 6)                     # sample instants in [0, 2)
    assert result.model.n_samples == 600
    out = capsys.readouterr().out
    for text in ("eigenvalues of the correlation matrix", "share of variance kept by 3 components",
                 "parity matrix V (6 x 3)", "T limit (chi-square(3), alpha = 0.1): 6.2514",
                 "Q limit (Jackson-Mudholkar, alpha = 0.1)", "at alpha = 0.01: T 11.3449"):
        assert text in out


def test_start_up_transient_is_left_out_by_default(build_root):
    result = ff.fit_fdi(runs=1, load=FakeSystem, stop_time=2.0, verbose=False)
    assert ff.SKIP == 0.5
    assert result.samples.shape == (150, 6)                         # t = 0.5 .. 1.99
    first = FakeSystem.calls[0].simulate(2.0)
    np.testing.assert_array_equal(result.samples[0], [first[f"sensors.z[{i}]"][500] for i in range(1, 7)])


def test_runs_are_fault_free_with_distinct_seeds(build_root):
    ff.fit_fdi(runs=4, load=FakeSystem, stop_time=1.0, verbose=False)
    seeds = [s.values["sensors.seed"] for s in FakeSystem.calls]
    assert seeds == [ff.SEED_BASE + i for i in (1, 2, 3, 4)]
    for s in FakeSystem.calls:
        assert s.scenario == "fdi_paper"
        assert all(s.values[f"sensors.fault[{i}].sensor"] == 0 for i in range(1, 5))


def test_fit_matches_a_direct_fit_of_the_samples(build_root):
    result = ff.fit_fdi(runs=2, alpha=0.01, dp=2, load=FakeSystem, stop_time=1.0, verbose=False)
    direct = pca.fit(result.samples, dp=2, alpha=0.01)
    np.testing.assert_array_equal(direct.V, result.model.V)
    assert result.model.T_limit == pytest.approx(pca.chi2_limit(4, 0.01))


def test_out_elsewhere_leaves_no_placeholder_behind(build_root, tmp_path):
    target = tmp_path / "elsewhere" / "mine.ssv"
    result = ff.fit_fdi(out=target, runs=1, load=FakeSystem, stop_time=1.0, verbose=False)
    assert result.path == target and target.exists()
    assert not (build_root / "params" / "fdi_pca.ssv").exists()


@pytest.fixture
def calibrating(monkeypatch):
    """models.fdi_model with a calibration hook."""
    monkeypatch.setattr(sys.modules["models.fdi_model"], "calibrate_fdi_model",
                        lambda records: {"scale[1]": 2.0}, raising=False)


@pytest.mark.parametrize("out, model_out, written", [
    ("mine.ssv", None, {"mine.ssv"}),
    (None, "model.ssv", {"model.ssv"}),
    ("mine.ssv", "model.ssv", {"mine.ssv", "model.ssv"}),
])
def test_out_writes_only_where_told(build_root, tmp_path, calibrating, capsys, out, model_out, written):
    where = tmp_path / "here"
    result = ff.fit_fdi(out=out and where / out, model_out=model_out and where / model_out, runs=1,
                        load=FakeSystem, stop_time=1.0)
    assert {p.name for p in where.iterdir()} == written
    assert not (build_root / "params").exists() or not any((build_root / "params").iterdir())
    assert (result.path is not None) == (out is not None)
    assert (result.model_path is not None) == (model_out is not None)
    text = capsys.readouterr().out
    if model_out is None:
        assert "fdi_model not calibrated (no --model-out given)" in text
    if out is None:
        assert "fdi_pca: no --out given, parameter set not written" in text


def test_an_old_canonical_set_is_put_back_after_fitting_elsewhere(build_root, tmp_path):
    from cosim.ssv import write_ssv
    old = write_ssv(build_root / "params" / "fdi_pca.ssv", {"P[1,1]": 0.5}, name="fdi_pca")
    before = old.read_bytes()
    seen = []

    class Checking(FakeSystem):
        def __init__(self, scenario):
            seen.append("T1_threshold" in read_ssv(old))             # a loadable stand-in while recording
            super().__init__(scenario)

    ff.fit_fdi(out=tmp_path / "new.ssv", runs=1, load=Checking, stop_time=1.0, verbose=False)
    assert seen == [True] and old.read_bytes() == before


def test_lags_and_holdoff_go_into_the_set(build_root):
    result = ff.fit_fdi(runs=2, lags=1, dp=7, holdoff=0.4, load=FakeSystem, stop_time=1.0, verbose=False)
    values = read_ssv(result.path)
    assert values["lags"] == 1 and values["holdoff"] == 0.4
    assert result.model.lags == 1 and result.model.n_samples == 2 * (50 - 1)   # t = 0.5 .. 0.99 s per run
    assert values["V[12,5]"] == result.model.V[11, 4] and values["V[13,1]"] == 0.0


def test_empirical_threshold_on_held_out_laps(build_root, capsys):
    result = ff.fit_fdi(runs=2, alpha=0.05, threshold="empirical", holdout=3, load=FakeSystem, stop_time=2.0,
                        skip=0.0)
    seeds = [s.values["sensors.seed"] for s in FakeSystem.calls]
    assert seeds == [ff.SEED_BASE + 1, ff.SEED_BASE + 2] + [ff.HOLDOUT_SEED_BASE + i for i in (1, 2, 3)]
    held = [ff.measured_samples(s.simulate(2.0), skip=0.0, stop=2.0) for s in FakeSystem.calls[2:]]
    m = result.model
    assert m.threshold == "empirical" and m.far == 0.05
    T = pca.statistics(m, (np.vstack(held) - m.mean) / m.scale)["T"]
    assert m.T_limit == pytest.approx(np.quantile(T, 0.95))
    assert np.mean(T > m.T_limit) == pytest.approx(0.05, abs=0.002)
    out = capsys.readouterr().out
    assert "limits: fitted 0.95 quantiles on held-out fault-free laps (false-alarm rate 0.05)" in out
    assert "T exceeds its limit on" in out and "(stated: 5 %)" in out


def test_the_scenario_finds_a_parameter_set_while_fitting(build_root):
    seen = []

    class Checking(FakeSystem):
        def __init__(self, scenario):
            seen.append((build_root / "params" / "fdi_pca.ssv").exists())
            super().__init__(scenario)

    ff.fit_fdi(runs=1, load=Checking, stop_time=1.0, verbose=False)
    assert seen == [True]                                           # no recursion through ensure()


def test_failed_fit_removes_the_placeholder(build_root):
    class Broken(FakeSystem):
        def simulate(self, stop_time):
            return Results([0.0, 0.01], np.zeros((2, 1)), ["plant.q[1]"])

    with pytest.raises(ff.FitError, match=r"no column sensors\.z\[1\]; record the outputs of component 'sensors'"):
        ff.fit_fdi(runs=1, load=Broken, verbose=False)
    assert not (build_root / "params" / "fdi_pca.ssv").exists()


def test_fdi_model_hook_is_called_when_present(build_root, monkeypatch):
    got = {}

    def calibrate_fdi_model(records):
        got["records"] = records
        return {"scale[1]": 2.5, "scale[2]": 1.0}

    monkeypatch.setattr(sys.modules["models.fdi_model"], "calibrate_fdi_model", calibrate_fdi_model,
                        raising=False)
    result = ff.fit_fdi(runs=2, load=FakeSystem, stop_time=1.0, verbose=False)
    assert result.model_path == build_root / "params" / "fdi_model.ssv"
    assert read_ssv(result.model_path) == {"scale[1]": 2.5, "scale[2]": 1.0}
    assert len(got["records"]) == 2 and "controller.tau[1]" in got["records"][0].columns


def test_fdi_model_hook_absent(build_root, capsys):
    result = ff.fit_fdi(runs=1, load=FakeSystem, stop_time=1.0, verbose=False)
    assert result.model_path is None
    assert "no calibrate_fdi_model(records): fdi_model not calibrated" in capsys.readouterr().err


def test_window_without_samples_is_explained(build_root):
    with pytest.raises(ff.FitError, match=r"fit-fdi: 0 samples between skip=3 s and stop_time=2 s; "
                                          r"lower --skip or record longer runs"):
        ff.fit_fdi(runs=1, load=FakeSystem, stop_time=2.0, skip=3.0, verbose=False)


@pytest.mark.parametrize("kwargs, message", [
    ({"runs": 0}, r"fit-fdi: --runs 0 must be a positive integer"),
    ({"alpha": 0.0}, r"fit-fdi: --alpha 0\.0 must lie strictly between 0 and 1"),
    ({"dp": 6}, r"fit-fdi: --dp 6 must be an integer 1\.\.5"),
    ({"dp": 12, "lags": 1}, r"fit-fdi: --dp 12 must be an integer 1\.\.11"),
    ({"lags": 3}, r"fit-fdi: --lags 3 must be an integer 0\.\.2"),
    ({"threshold": "t"}, r"fit-fdi: --threshold 't': choose chi2 or empirical"),
    ({"threshold": "empirical", "holdout": 0}, r"fit-fdi: --holdout 0 must be a positive integer"),
    ({"holdoff": -1.0}, r"fit-fdi: --holdoff -1\.0 must be a time >= 0 s"),
    ({"skip": float("nan")}, r"fit-fdi: --skip nan must be a time >= 0 s"),
])
def test_bad_options(build_root, kwargs, message):
    with pytest.raises(ff.FitError, match=message):
        ff.fit_fdi(load=FakeSystem, **kwargs)


def test_cli_options(build_root):
    parser = argparse.ArgumentParser()
    ff.register(parser.add_subparsers())
    args = parser.parse_args(["fit-fdi", "--out", "x.ssv", "--runs", "2", "--alpha", "0.01", "--dp", "2"])
    assert (args.out, args.runs, args.alpha, args.dp, args.func) == ("x.ssv", 2, 0.01, 2, ff._main)
    args = parser.parse_args(["fit-fdi"])
    assert (args.out, args.runs, args.alpha, args.dp) == (None, 5, 0.1, 3)
    assert (args.model_out, args.lags, args.threshold, args.holdout, args.holdoff) == (None, 0, "chi2", 5, 0.0)
    args = parser.parse_args(["fit-fdi", "--lags", "2", "--threshold", "empirical", "--holdout", "8",
                              "--holdoff", "0.5", "--model-out", "m.ssv"])
    assert (args.model_out, args.lags, args.threshold, args.holdout, args.holdoff) == \
        ("m.ssv", 2, "empirical", 8, 0.5)


@pytest.mark.slow
def test_fit_on_the_real_closed_loop(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "build"))
    result = ff.fit_fdi(runs=1, verbose=False, model_out=tmp_path / "fdi_model.ssv")
    lam = result.model.eigenvalues
    assert result.samples.shape == (628 - 50, 6)
    assert result.model.explained > 0.95                            # docs/NOTES.md: about 99 %
    assert lam[0] == pytest.approx(2.97, rel=0.15)


def test_cli_error_is_one_line(build_root, capsys):
    from cosim.cli import main
    assert main(["fit-fdi", "--runs", "0"]) == 1
    errors = [l for l in capsys.readouterr().err.splitlines() if "warning" not in l]
    assert errors == ["armcosim: error: fit-fdi: --runs 0 must be a positive integer"]
