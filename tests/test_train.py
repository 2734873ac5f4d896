"""Offline RLS training against the plant FMU, and ``armcosim train``."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cosim.ssv import read_ssv
from models import arm
from workflows import train as tr

THETA_TRUE = np.array([1.0, 1.0, 1.0, 3.0, 3.0])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noise_free_plant_data_recovers_theta_within_a_handful_of_samples(tmp_path, plant_fmu, seed):
    res = tr.train(tmp_path / "nn_theta.ssv", seed=seed, samples=30, fmu_path=plant_fmu, plot=None)
    assert np.abs(res.theta_start - THETA_TRUE).max() > 0.5        # a real random start
    steps = res.steps_to(1e-8)
    assert steps is not None and steps <= 5, steps
    assert res.history.final_residual < 1e-8
    np.testing.assert_allclose(res.theta, THETA_TRUE, atol=1e-10)
    saved = read_ssv(res)                                           # the result is path-like
    assert saved == {f"theta0[{i}]": float(res.theta[i - 1]) for i in range(1, 6)}


def test_recorded_rows_satisfy_the_equation_of_motion(tmp_path, plant_fmu):
    data = tr.record_excitation(plant_fmu, samples=20, seed=4)
    q, dq, ddq = (ca.SX.sym(n, 2) for n in ("q", "dq", "ddq"))
    inv = ca.Function("inv", [q, dq, ddq], [arm.inverse_dynamics(q, dq, ddq, *arm.NOMINAL.values())])
    for k in range(20):
        tau = np.array(inv(data["q"][k], data["dq"][k], data["ddq"][k])).ravel()
        np.testing.assert_allclose(tau, data["tau"][k], rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(data["t"], np.arange(20) * tr.DEFAULT_INTERVAL, atol=1e-12)
    # the arm moves without running away: swings around the hanging posture
    assert np.ptp(data["q"][:, 0]) > 0.5 and np.ptp(data["q"][:, 1]) > 0.5
    assert np.abs(data["dq"]).max() < 20


def test_other_plant_masses_are_identified(tmp_path, plant_fmu):
    res = tr.train(tmp_path / "t.ssv", samples=10, fmu_path=plant_fmu, plot=None,
                   plant_values={"m1": 1.4, "m2": 2.5, "l2": 0.7})
    expect = np.array(arm.theta(1.4, 2.5, 1.0, 0.7)).ravel()
    np.testing.assert_allclose(res.theta, expect, atol=1e-10)
    np.testing.assert_allclose(res.theta_true, expect)


def test_noise_biases_the_estimate_in_proportion(tmp_path, plant_fmu):
    errors = []
    for sigma in (1e-4, 1e-2):
        res = tr.train(tmp_path / "t.ssv", noise=sigma, samples=100, fmu_path=plant_fmu, plot=None)
        errors.append(np.linalg.norm(res.theta - THETA_TRUE))
        assert res.history.final_residual > sigma            # noise cannot be fitted away
    assert 1e-6 < errors[0] < 1e-2
    assert 20 < errors[1] / errors[0] < 500                  # about linear in sigma


def test_per_signal_noise_levels(tmp_path, plant_fmu):
    clean = tr.train(tmp_path / "a.ssv", samples=10, fmu_path=plant_fmu, plot=None)
    noisy = tr.train(tmp_path / "b.ssv", noise=(0.0, 0.0, 0.05), samples=10, fmu_path=plant_fmu, plot=None)
    np.testing.assert_array_equal(noisy.data["q"], clean.data["q"])
    np.testing.assert_array_equal(noisy.data["dq"], clean.data["dq"])
    assert 0.01 < np.std(noisy.data["ddq"] - clean.data["ddq"]) < 0.1


def test_plot_is_written_beside_the_ssv(tmp_path, plant_fmu):
    res = tr.train(tmp_path / "sub" / "nn.ssv", samples=8, fmu_path=plant_fmu)
    assert res.plot == tmp_path / "sub" / "rls_convergence.png"
    assert res.plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kw, match", [
    (dict(forgetting=0.0), r"train: --forgetting 0.0 must lie in \(0, 1\]; use 1 for none"),
    (dict(samples=2), r"train: --samples 2 is too few: five parameters need at least three samples"),
    (dict(noise=-1.0), r"train: --noise -1: give one std >= 0 for q, dq and ddq, or three"),
    (dict(noise=(0.1, 0.2)), r"train: --noise 0.1 0.2: give one std"),
    (dict(noise=float("inf")), r"train: --noise inf: give one std >= 0"),
    (dict(seed=-1), r"train: --seed -1 must be an integer >= 0"),
    (dict(interval=0.015), r"train: --interval 0.015 must be a positive multiple of the rig step 0.01 s"),
    (dict(plant_values={"mass2": 1.0}), r"arm2dof.fmu: plant has no variable mass2"),
])
def test_bad_options_are_refused(tmp_path, plant_fmu, kw, match):
    with pytest.raises(tr.TrainError, match=match):
        tr.train(tmp_path / "x.ssv", fmu_path=plant_fmu, plot=None, **kw)
    assert not (tmp_path / "x.ssv").exists()


def test_a_bad_sweep_level_names_the_sweep_option(plant_fmu):
    """(it named --noise, an option the user had not given)"""
    with pytest.raises(tr.TrainError, match=r"train: --sweep -1: give one std >= 0"):
        tr.noise_sweep([0.0, -1.0], fmu_path=plant_fmu)


def test_cli_writes_default_parameter_set_under_armcosim_build(tmp_path, monkeypatch, capsys, plant_fmu):
    from cosim.cli import main
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "b"))
    (tmp_path / "b" / "fmus").mkdir(parents=True)
    (tmp_path / "b" / "fmus" / "arm2dof.fmu").write_bytes(plant_fmu.read_bytes())
    assert main(["train", "--samples", "12", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "below 1e-8 after 3 steps" in out
    assert "theta  = [1 1 1 3 3]" in out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["step", "pred.", "error"] and lines[1].split()[0] == "0"
    saved = read_ssv(tmp_path / "b" / "params" / "nn_theta.ssv")
    np.testing.assert_allclose([saved[f"theta0[{i}]"] for i in range(1, 6)], THETA_TRUE, atol=1e-10)
    assert (tmp_path / "b" / "params" / "rls_convergence.png").exists()


def test_cli_reports_bad_option_on_one_line(tmp_path, monkeypatch, capsys):
    from cosim.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--forgetting", "1.5", "--out", str(tmp_path / "x.ssv")]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" not in line]
    assert err == ["armcosim: error: train: --forgetting 1.5 must lie in (0, 1]; use 1 for none"]


def test_artifact_hook_trains_when_the_parameter_set_is_missing(tmp_path, monkeypatch, plant_fmu):
    from workflows.artifacts import ensure
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "b"))
    path = ensure("params:nn_theta")
    assert path == tmp_path / "b" / "params" / "nn_theta.ssv"
    saved = read_ssv(path)
    np.testing.assert_allclose([saved[f"theta0[{i}]"] for i in range(1, 6)], THETA_TRUE, atol=1e-10)


def test_noise_sweep_reuses_the_recording_and_grows_with_noise(tmp_path, plant_fmu):
    rows = tr.noise_sweep([0.0, (1e-3, 5e-3, 5e-2), 1e-2], seeds=[0, 1], forgetting=(1.0, 0.95),
                          samples=40, fmu_path=plant_fmu)
    assert [(r["noise"], r["forgetting"]) for r in rows] == [
        ((0.0, 0.0, 0.0), 1.0), ((0.0, 0.0, 0.0), 0.95), ((1e-3, 5e-3, 5e-2), 1.0),
        ((1e-3, 5e-3, 5e-2), 0.95), ((1e-2, 1e-2, 1e-2), 1.0), ((1e-2, 1e-2, 1e-2), 0.95)]
    assert rows[0]["error"] < 1e-10 and rows[1]["error"] < 1e-10
    assert rows[0]["error"] < rows[2]["error"] and rows[2]["error"] > 1e-4
    # the sweep's estimate is the one a single training run with that seed gives
    one = [tr.train(tmp_path / "s.ssv", noise=1e-2, seed=s, samples=40, fmu_path=plant_fmu, plot=None)
           for s in (0, 1)]
    mean = np.mean([r.theta for r in one], axis=0)
    np.testing.assert_allclose(rows[4]["theta"], mean, rtol=1e-12)
    table = tr.sweep_table(rows)
    assert table.splitlines()[0].split()[:4] == ["noise", "std", "(q,", "dq,"]
    assert len(table.splitlines()) == 7


def test_cli_sweep_prints_a_table_and_writes_nothing(tmp_path, monkeypatch, capsys, plant_fmu):
    from cosim.cli import main
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "b"))
    (tmp_path / "b" / "fmus").mkdir(parents=True)
    (tmp_path / "b" / "fmus" / "arm2dof.fmu").write_bytes(plant_fmu.read_bytes())
    assert main(["train", "--sweep", "0", "1e-3", "--forgetting", "0.9", "--samples", "20"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5 and [ln.split()[3] for ln in lines[1:]] == ["1", "0.9", "1", "0.9"]
    assert not (tmp_path / "b" / "params").exists()
